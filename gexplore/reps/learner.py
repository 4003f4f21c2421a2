"""Generalized REPS on the pendulum tasks: config, rollouts with the replay, the update
and the :class:`~gexplore.core.experiment.Experiment` the sweep runs (Sec. 2.2, 3.3, 3.5).

One iteration on a replay of the most recent rollouts: the dual
(:func:`gexplore.reps.dual.solve_dual`) reweights the replay's samples, the generalized
weighted ML fit (:func:`gexplore.reps.mlfit.weighted_ml`) gives the new policy, and
``new_rollouts`` fresh rollouts of it replace the oldest in the replay.

Rollouts. Each rollout is one episode: a fresh parameter path of the beta chain (Eq. 5,
started from its stationary distribution; with ``scheme = "smooth_chain"`` the smooth
chain of :mod:`gexplore.processes.smooth_chain` at the same beta, which the ML fit's E then
follows), run until the env's termination (done) or
the horizon cap H. Rollouts are padded to H with a mask (1 up to and including the
terminating step). The cap is a documented choice: 50 steps for balancing (p = 0.1, so
0.9^50 = 0.5% of rollouts are cut) and 200 for the swing-up (p = 0.02: 0.98^200 = 1.8%
cut). A cut is treated as a reset: the last step keeps its reset-aware next features
and the next rollout starts from the initial-state distribution. The replay is a
fixed-size stack of the most recent rollouts, oldest first (60 = 3 x 20 for balancing,
75 = 50 + 25 for the swing-up).

Actions. ``actions`` (R, H, A) are the policy's a = f(s)^T Theta before the env clips
them (the likelihood of Eq. 15 models those); rewards and ``rms_action_diff`` (Fig. 4b)
use what the env applied (the pendulum's clipped torque, ``state.info["action"]``).
The rollouts are those of :func:`gexplore.core.rollout.rollout`; the policy is
a = f(s)^T Theta, Theta (F, A) with A = ``env.action_size`` and F the observation size
(``policy = "linear"``) or the RBF grid's size; mu and D are (P,) over vec(Theta)
(:mod:`gexplore.core.policies`). The weighted ML fit runs per output (the outputs are
independent under a diagonal D), vmapped over outputs (:func:`weighted_ml_outputs`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.core import features as feats
from gexplore.errors import ConfigError
from gexplore.numerics.batching import grouped
from gexplore.core import policies
from gexplore.processes.base import Bound, at_beta
from gexplore.processes.table import get_process
from gexplore.core.experiment import Experiment, at_full_precision, hyper_value
from gexplore.fields import field_values, one_value, hyper_fields
from gexplore.processes.diagonal_chain import beta_from_logit, logit_from_beta
from gexplore.reps.beta_fit import CoherenceFit, weighted_ml_beta
from gexplore.reps.dual import DualSolution, reset_aware_next_features, solve_dual
from gexplore.reps.any_env import env_features
from gexplore.reps.config import REPSConfig, experiment_inputs, initial_d, make_policy
from gexplore.reps.mlfit import MLFit, MLSettings, weighted_ml
from gexplore.core.rollout import Rollouts, average_reward, replay_push, rms_action_diff, sample_rollouts

def weighted_ml_outputs(features, actions, weights, mask, beta, mean, d_diag, settings: MLSettings) -> MLFit:
    """Generalized weighted ML (:func:`gexplore.reps.mlfit.weighted_ml`) for A outputs.

    ``actions`` (M, H) (one output) or (M, H, A); ``mean``, ``d_diag`` (P,) over
    vec(Theta) (P = F A); ``features`` (M, H, F) shared by the outputs. Under a diagonal
    D the outputs' actions are independent given the states, so the likelihood is the
    sum of per-output likelihoods and each output is fitted alone (vmapped; with
    ``d_form = "spherical"`` that is D = lambda_k I per output, and sigma per output).
    Returns an :class:`MLFit` with mean, d (P,) in vec(Theta) order, sigma (A,),
    objective () the sum over outputs, ok / converged () 1 only if every output's is,
    iterations and clamped pivots summed, d_at_bound and noise_floored averaged.
    """
    if actions.ndim == features.ndim and actions.shape[-1] == 1:
        actions = actions[..., 0]
    if actions.ndim == features.ndim - 1:
        return weighted_ml(features, actions, weights, mask, beta, mean, d_diag, settings)
    A = actions.shape[-1]
    fit = jax.vmap(lambda a, mu, d: weighted_ml(features, a, weights, mask, beta, mu, d, settings))(
        jnp.moveaxis(actions, -1, 0), mean.reshape(A, -1), d_diag.reshape(A, -1))
    return MLFit(
        mean=fit.mean.reshape(-1), d=fit.d.reshape(-1), sigma=fit.sigma, objective=jnp.sum(fit.objective),
        ok=jnp.min(fit.ok), converged=jnp.min(fit.converged), iterations=jnp.sum(fit.iterations),
        d_at_bound=jnp.mean(fit.d_at_bound), clamped_pivots=jnp.sum(fit.clamped_pivots),
        noise_floored=jnp.mean(fit.noise_floored),
    )


def policy_rollouts(env, key, num: int, policy: policies.LinearPolicy, cfg: REPSConfig, beta, mean, d,
                    keep_thetas: bool = False) -> Rollouts:
    """``num`` rollouts of horizon ``cfg.horizon`` whose parameters follow ``cfg.scheme``
    at coherence ``beta`` () around N(``mean`` (P,), diag(``d`` (P,))); features not kept."""
    process = get_process(cfg.scheme)
    return sample_rollouts(env, key, num, policy, at_beta(process, beta), mean, jnp.sqrt(d), cfg.horizon,
                           process.sampler(cfg.horizon), keep_features=False, keep_thetas=keep_thetas)


class UpdateResult(NamedTuple):
    """dual: :class:`DualSolution` over the R x H samples (weights (R, H)); ml: :class:`MLFit`;
    coherence: the fitted beta (:class:`gexplore.reps.beta_fit.CoherenceFit`) with ``fit_beta``."""

    dual: DualSolution
    ml: MLFit
    coherence: CoherenceFit | None = None


def reps_update(
    value_features, next_value_features, rewards, policy_features, actions, mask,
    beta, mean, d_diag, epsilon, cfg: REPSConfig, logit=None, dual_ridge=None, fit_mask=None,
) -> UpdateResult:
    """One REPS policy update (dual, then generalized weighted ML) on a replay.

    Args:
      value_features: (R, H, k) phi(s_t). next_value_features: (R, H, k) reset-aware.
      rewards: (R, H). policy_features: (R, H, F) f(s_t). actions: (R, H) or (R, H, A).
      mask: (R, H). beta: () the chain's coherence, or a
        :class:`gexplore.processes.base.Bound` process of ``cfg.scheme`` at its parameters (the ML
        fit's ``beta``, :mod:`gexplore.reps.mlfit`). mean, d_diag: (P,) the current
        policy over vec(Theta).
      epsilon: () KL bound.
      cfg: static settings.
      logit: () the current u of beta; with ``cfg.fit_beta`` (then required) beta is
        fitted with D from there (``beta`` is unused).
      dual_ridge: () the dual's ridge; None: ``cfg.dual_ridge`` (one value).
      fit_mask: (R, H) or None; where given, the ML fit reads only the samples where
        ``mask * fit_mask`` is 1 (``cfg.ml_samples = "before_end"``); the dual reads ``mask``.

    Returns:
      :class:`UpdateResult`; ``dual.weights`` has shape (R, H).

    Under a vmap over cells it runs in groups of ``cfg.solver_group`` cells
    (:func:`gexplore.numerics.batching.grouped`).
    """
    update = grouped(functools.partial(_update, cfg=cfg), cfg.solver_group)
    return update(value_features, next_value_features, rewards, policy_features, actions, mask, beta, mean,
                  d_diag, epsilon, logit, dual_ridge, fit_mask)


def _update(value_features, next_value_features, rewards, policy_features, actions, mask, beta, mean, d_diag,
            epsilon, logit, dual_ridge, fit_mask, cfg: REPSConfig) -> UpdateResult:
    """:func:`reps_update` for one cell."""
    dual_ridge = one_value(cfg, "dual_ridge") if dual_ridge is None else dual_ridge
    shape = rewards.shape
    k = value_features.shape[-1]
    dual = solve_dual(
        rewards.reshape(-1), value_features.reshape(-1, k), next_value_features.reshape(-1, k),
        epsilon, mask.reshape(-1), eta_bounds=cfg.eta_bounds, dual_ridge=dual_ridge,
        whiten_floor=cfg.whiten_floor, maxiter=cfg.dual_maxiter, standardise=cfg.standardise_rewards,
        tol=cfg.dual_tol, eta_steps=cfg.dual_eta_steps, weight_tol=cfg.dual_weight_tol,
    )
    weights = dual.weights.reshape(shape)
    if fit_mask is not None:
        mask = mask * fit_mask
        weights = weights * fit_mask
    if cfg.fit_beta:
        ml, coherence = weighted_ml_beta(policy_features, actions, weights, mask, logit, mean, d_diag,
                                         cfg.ml_settings(), cfg.beta_min, cfg.beta_margin, get_process(cfg.scheme))
        return UpdateResult(dual=dual._replace(weights=weights), ml=ml, coherence=coherence)
    ml = weighted_ml_outputs(policy_features, actions, weights, mask, beta, mean, d_diag, cfg.ml_settings())
    return UpdateResult(dual=dual._replace(weights=weights), ml=ml)


def health_metrics(dual: DualSolution, ml: MLFit) -> dict:
    """Per-update solver health (scalars) from a dual and an ML fit.

    ``health_*`` entries are event measures in [0, 1] that the sweep's summary counts
    (gexplore.records.results): ``health_dual_fallback`` (non-finite dual, uniform weights
    used), ``health_dual_unconverged`` (the estimated relative L1 error of the
    weights, ``dual_weight_error``, above ``dual_weight_tol``), ``health_eta_at_bound``, ``health_ml_fallback`` (non-finite fit,
    previous policy kept), ``health_ml_unconverged`` (a D fit stopped above ``d_tol``),
    ``health_d_at_bound`` (fraction of log D entries at a ``log_d_bounds`` edge),
    ``health_noise_floor`` (fraction of the replay's rollouts whose action noise the
    ``noise_floor`` raised above sigma^2 in the final fit; present where the fit
    reports it) and ``health_clamped_pivots`` (1 if any Cholesky pivot was clamped). The continuous
    diagnostics ``dual_residual`` (the feature constraint relative to the unweighted
    drift, :class:`DualHealth`; not meaningful where that drift is ~0, as on the
    tactile hand), ``dual_grad_norm``, ``dual_weight_error``, ``dual_iterations``, ``dual_stalled`` (1 where the dual's Newton
    steps stopped because no step length lowered it) and ``dual_eta_unsettled`` (its
    steps whose eta solve had not settled), ``ml_iterations``
    and ``clamped_pivots`` (their count) go beside them.
    """
    h = dual.health
    clamped = h.clamped_pivots + ml.clamped_pivots
    floored = {} if ml.noise_floored is None else {"health_noise_floor": ml.noise_floored}
    return {
        "health_dual_fallback": h.fallback,
        "health_dual_unconverged": 1.0 - h.converged,
        "health_eta_at_bound": h.eta_at_bound,
        "health_ml_fallback": 1.0 - ml.ok,
        "health_ml_unconverged": 1.0 - ml.converged,
        "health_d_at_bound": ml.d_at_bound,
        **floored,
        "health_clamped_pivots": (clamped > 0).astype(clamped.dtype),
        "dual_residual": h.residual,
        "dual_grad_norm": h.grad_norm,
        "dual_weight_error": h.weight_error,
        "dual_iterations": h.iterations,
        "dual_stalled": h.stalled,
        "dual_eta_unsettled": h.eta_unsettled,
        "ml_iterations": ml.iterations,
        "clamped_pivots": clamped,
    }


class REPSState(NamedTuple):
    """Carry of one trial: ``key``; policy ``mean`` (P,), ``d`` (P,); value-feature
    ``rff`` params; ``phi0`` (k,) = E_{s0}[phi(s0)]; ``replay`` (:class:`Rollouts`, R
    rollouts); ``initial_reward`` () of the initial rollouts; with ``fit_beta``,
    ``logit`` () u of the beta in force and ``moved`` () 1 if the initial beta was
    moved into the box of u."""

    key: jax.Array
    mean: jax.Array
    d: jax.Array
    rff: feats.RFFParams
    phi0: jax.Array
    replay: Rollouts
    initial_reward: jax.Array
    logit: jax.Array | None = None
    moved: jax.Array | None = None


# per-iteration metrics that summary.json reports as curves (mean over trials per beta)
SUMMARY_CURVES = ("kl", "eta", "episode_length", "kept_fraction", "unstable_rollouts")


def env_steps_per_iteration(cfg) -> int:
    """Env steps one trial simulates per iteration: new_rollouts x horizon (padded steps included)."""
    return cfg.reps.new_rollouts * cfg.reps.horizon


def make_experiment(cfg, env=None, num_iterations: int | None = None) -> Experiment:
    """Generalized REPS on a pendulum task as an :class:`~gexplore.core.experiment.Experiment`.

    Args:
      cfg: a :class:`REPSConfig`, or a full experiment config with a ``reps`` section
        (then ``env`` defaults to ``gexplore.registry.make_env(cfg)`` and
        ``num_iterations`` to its top-level ``iterations``).
      env: a brax Env (envs.pendulum); its ``termination_prob`` (0 if it has none)
        enters the reset-aware next features, its ``observation_size`` and
        ``action_size`` give the policy's sizes (:func:`make_policy`).
      num_iterations: learning iterations; required with a bare :class:`REPSConfig`.

    Returns:
      ``Experiment(axes=("beta",), init, iteration, num_iterations, hyper_fields)``: the
      ``epsilon`` and ``dual_ridge`` that list several values are grid axes, read from
      ``hyper`` (:func:`gexplore.fields.hyper_fields`); one value is a constant of the
      program. ``init(key,
      hyper)`` draws the value features, E_{s0}[phi(s0)] and the initial R rollouts
      from the initial policy (mean 0, D = d_init). ``iteration(carry, hyper)``
      updates the policy on the replay, then samples ``new_rollouts`` with the new
      policy and pushes them into the replay. Metrics (all per iteration):
      ``reward`` (average reward per step of the new rollouts), ``kl``, ``eta``,
      ``rms_action_diff`` (of the new rollouts), ``episode_length`` (mean valid steps of
      the new rollouts: the steps up to the one that set ``done``; not reported on an
      env whose ``absorbs_done`` is true, such as ``gexplore.registry.Absorbing``, which
      hides ``done`` and so would report the horizon for every rollout), ``policy_mean`` (P,), ``policy_var`` (P,) the new D,
      ``ml_objective``, ``ml_ok`` (1 if the fit was finite) and ``initial_reward``
      (the same value every iteration: the initial rollouts' average reward). With
      ``fit_beta``: the initial rollouts draw with the grid's beta (moved into the
      box of ``beta_margin`` if outside), each update fits beta with D and the new
      rollouts draw with it; ``learned_beta`` () is that fitted beta,
      ``health_beta_at_bound`` (0/1) says whether its fit ended at an edge of the box,
      ``beta_init_moved`` (0/1, the same every iteration) whether the initial beta
      was moved.
    """
    cfg, env, num_iterations, _ = experiment_inputs(cfg, env, num_iterations, task=None)
    p = float(getattr(env, "termination_prob", 0.0))
    counts_length = not getattr(env, "absorbs_done", False)  # its mask marks where done ended the episode
    if cfg.ml_samples == "before_end" and not getattr(env, "absorbs_done", False):
        raise ConfigError('reps.ml_samples = "before_end" needs an env that absorbs its end (a brax or Playground '
                          'task, gexplore.registry.Absorbing); this env does not: use "all"')
    dtype = jnp.result_type(float)
    value = env_features(cfg, env, dtype)  # the value features (RFF) and their bandwidths
    bandwidths, value_features = value.bandwidths, value.value
    policy = make_policy(cfg, *policies.env_sizes(env), dtype)
    f_policy = policy.features
    dim = policy.num_params
    d_start = initial_d(cfg, policy, dtype)

    def sample(key, beta, mean, d, num):
        return policy_rollouts(env, key, num, policy, cfg, beta, mean, d)

    def init(key, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        k_rff, k_s0, k_roll, key = jax.random.split(key, 4)
        rff_params = feats.init_rff(k_rff, cfg.num_features, bandwidths, dtype)
        s0 = jax.vmap(env.reset)(jax.random.split(k_s0, cfg.reset_samples)).obs
        phi0 = jnp.mean(value_features(rff_params, s0), axis=0)
        mean = jnp.zeros((dim,), dtype)
        d = d_start
        logit = moved = None
        if cfg.fit_beta:
            logit, moved = logit_from_beta(beta, cfg.beta_min, cfg.beta_margin)
            beta = beta_from_logit(logit, cfg.beta_min)
        replay = sample(k_roll, beta, mean, d, cfg.initial_rollouts)
        return REPSState(key, mean, d, rff_params, phi0, replay, average_reward(replay.rewards, replay.mask),
                         logit, None if moved is None else moved.astype(dtype))

    def iteration(state: REPSState, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        epsilon = hyper_value(hyper, "epsilon", field_values(cfg, "epsilon"), dtype)
        # dual_ridge of one value: read in the update, a constant of the program
        ridge = jnp.asarray(hyper["dual_ridge"], dtype) if "dual_ridge" in hyper else None
        process = get_process(cfg.scheme)
        params = Bound(process, at_beta(process, beta, dtype))
        rp = state.replay
        phi = value_features(state.rff, rp.obs)
        phi_next = reset_aware_next_features(value_features(state.rff, rp.next_obs), state.phi0, p)
        upd = reps_update(
            phi, phi_next, rp.rewards, f_policy(rp.obs),
            rp.actions, rp.mask, params, state.mean, state.d, epsilon, cfg, state.logit, ridge,
            rp.acting if cfg.ml_samples == "before_end" else None,
        )
        fitted = {}
        if cfg.fit_beta:
            beta = upd.coherence.beta
            fitted = {"learned_beta": beta, "health_beta_at_bound": upd.coherence.at_bound,
                      "beta_init_moved": state.moved}
            state = state._replace(logit=upd.coherence.logit)
        key, k_new = jax.random.split(state.key)
        new = sample(k_new, beta, upd.ml.mean, upd.ml.d, cfg.new_rollouts)
        metrics = {
            "reward": average_reward(new.rewards, new.mask),
            "kl": upd.dual.kl,
            "eta": upd.dual.eta,
            "rms_action_diff": rms_action_diff(new.applied, new.mask),
            "policy_mean": upd.ml.mean,
            "policy_var": upd.ml.d,
            "ml_objective": upd.ml.objective,
            "ml_ok": upd.ml.ok,
            "initial_reward": state.initial_reward,
            **health_metrics(upd.dual, upd.ml),
            **fitted,
        }
        if counts_length:
            metrics["episode_length"] = jnp.mean(jnp.sum(new.mask, axis=-1))
        carry = state._replace(key=key, mean=upd.ml.mean, d=upd.ml.d, replay=replay_push(rp, new))
        return carry, metrics

    return at_full_precision(Experiment(axes=("beta",), init=init, iteration=iteration, num_iterations=num_iterations,
                                        hyper_fields=hyper_fields(cfg),
                                        init_env_steps=cfg.initial_rollouts * cfg.horizon))
