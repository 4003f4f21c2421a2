"""Generalized REPS on the pendulum tasks: config, rollouts with the replay, the update
and the :class:`~gexplore.experiment.Experiment` the sweep runs (Sec. 2.2, 3.3, 3.5).

One iteration on a replay of the most recent rollouts: the dual
(:func:`gexplore.reps.dual.solve_dual`) reweights the replay's samples, the generalized
weighted ML fit (:func:`gexplore.reps.mlfit.weighted_ml`) gives the new policy, and
``new_rollouts`` fresh rollouts of it replace the oldest in the replay.

Rollouts. Each rollout is one episode: a fresh parameter path of the beta chain (Eq. 5,
started from its stationary distribution; with ``scheme = "smooth_chain"`` the smooth
chain of :mod:`gexplore.smooth_chain` at the same beta, which the ML fit's E then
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
The rollouts are those of :func:`gexplore.rollout.rollout`; the policy is
a = f(s)^T Theta, Theta (F, A) with A = ``env.action_size`` and F the observation size
(``policy = "linear"``) or the RBF grid's size; mu and D are (P,) over vec(Theta)
(:mod:`gexplore.policies`). The weighted ML fit runs per output (the outputs are
independent under a diagonal D), vmapped over outputs (:func:`weighted_ml_outputs`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from gexplore import features as feats
from gexplore.batching import grouped
from gexplore import policies
from gexplore.smooth_chain import PARAMETER_CHAINS, parameter_chain
from gexplore.experiment import Experiment, at_full_precision
from gexplore.coherence import beta_from_logit, logit_from_beta
from gexplore.reps.beta_fit import CoherenceFit, weighted_ml_beta
from gexplore.reps.dual import DualSolution, reset_aware_next_features, solve_dual
from gexplore.reps.mlfit import D_FORMS, LIKELIHOODS, METHODS, MLFit, MLSettings, weighted_ml
from gexplore.rollout import (  # noqa: F401 (re-exported)
    Rollouts, average_reward, replay_push, rms_action_diff, rollout, sample_rollouts, zero_masked,
)

POLICIES = ("linear", "rbf")


# ================================================================== config and update


def field_checks(cfg, prefix: str):
    """``(fail, integer)`` for a config's ``validate``: ``fail(name, allowed, value)``
    raises ``ValueError("<prefix>.<name> must be <allowed>, got <value>")``;
    ``integer(name, low)`` fails unless ``cfg.<name>`` is an integer >= low."""

    def fail(name, allowed, value):
        raise ValueError(f"{prefix}.{name} must be {allowed}, got {value!r}")

    def integer(name, low):
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            fail(name, f"an integer >= {low}", value)

    return fail, integer


@dataclasses.dataclass(frozen=True)
class REPSConfig:
    """Settings of generalized REPS (Sec. 2.2, 3.3, 3.5). Defaults: balancing (Sec. 3.3).

    epsilon: KL bound (> 0; the paper: 0.5).
    initial_rollouts: rollouts before the first update = replay size R (60; 75 swing-up).
    new_rollouts: rollouts per iteration replacing the oldest (20; 25), <= R.
    horizon: cap H on the rollout length (50; 200), see module docstring.
    num_features: random Fourier features of the value function (100).
    bandwidths: their bandwidths for [cos x, sin x, xdot] ((0.35, 0.35, 6.5)).
    policy: ``"linear"`` (a = s^T theta) or ``"rbf"`` (the 9 x 7 grid of Sec. 3.5).
    d_form: ``"diag"`` or ``"spherical"`` (D = lambda I).
    d_init: initial diagonal of D: one entry per policy feature (shared by the actions),
      one per parameter of vec(Theta), or one entry for all (checked against the env's
      sizes by :func:`initial_d`)
      (diag(120^2, 9^2) balancing; lambda = 400 swing-up, our choice: the paper does not
      print it; it gives torques of about +-30 N m, the limit, under the initial policy).
    sigma: action-noise std of Eq. 15 (1), used when sigma_scale is None.
    sigma_scale: if set, sigma = sigma_scale x mean(D) (0.05 on the swing-up).
    likelihood: ``"paper"`` (unweighted log det) or ``"weighted"`` (ordinary weighted ML).
    ml_rounds: mu/D alternation rounds (>= 1).
    scheme: the process of theta: ``"chain"`` (Eq. 5, the paper's) or
      ``"smooth_chain"`` (the second-order chain matched in correlation time,
      :mod:`gexplore.smooth_chain`): the rollouts draw their parameter paths from it,
      and the ML fit (GLS mean, D objective, pivot counts) uses its E_jk = rho(|j-k|).
    method: how the ML fit evaluates the likelihood (the same numbers): ``"auto"``
      (Kalman filter over the chain for <= 8 policy features; else each rollout's
      eigenbasis where D = lambda I and the paper's likelihood, as on the swing-up;
      else the dense Cholesky factor), ``"kalman"`` (the chain only), ``"dense"`` or
      ``"spectral"`` (:mod:`gexplore.reps.spectral`; spherical D, paper likelihood,
      no ``fit_beta``). With ``fit_beta`` the joint fit is Kalman or dense.
    reset_samples: draws of the initial state for E_{s0}[phi(s0)].
    fit_beta: fit beta jointly with D in each ML step (:mod:`gexplore.reps.beta_fit`);
      the next rollouts' chain draws with the fitted beta, recorded as ``learned_beta``,
      and the grid's ``beta`` is the initial value (False).
    beta_min: lower bound of the fitted beta, in [0, 1): beta = beta_min +
      (1 - beta_min) sigmoid(u), u fitted (0.01).
    beta_margin: in (0, 0.5); u is kept where p = (beta - beta_min) / (1 - beta_min)
      lies in [beta_margin, 1 - beta_margin] (1e-3: beta in [0.011, 0.999]): an
      initial beta outside is moved in (``beta_init_moved``), a fit that ends at an
      edge is counted in ``health_beta_at_bound``.
    Safeguards (each changes results; ``docs/REPRODUCTION.md`` lists them beside the
    paper's Eq. 12-18, and the per-update health metrics count when they act):

    dual_ridge: ridge |v'|^2 / 2 on the dual's v in standardised, whitened units (1e-3):
      without it, replays whose feature differences nearly separate make the dual
      unbounded and drive v to infinity.
    standardise_rewards: solve the dual in units of the rewards' std (True), so that
      eta_bounds and dual_ridge mean the same at every reward scale.
    whiten_floor: the whitening covariance of the feature differences gets
      ``whiten_floor`` x its largest diagonal entry added (1e-6), so that features that
      never change still factorise.
    eta_bounds: bounds of eta in units of the rewards' std ((1e-4, 1e4)): wide enough
      that only an unattainable KL bound (eps > log n) or a vanishing drift reaches them.
    dual_maxiter: the most Newton steps of the dual (30; 5-25 are typical);
      ``health_dual_unconverged`` says when they were not enough.
    dual_tol: gradient norm of the standardised dual below which it counts as
      converged (1e-3); the Newton steps stop once it is ten times below (quadratic
      convergence makes that one step more).
    dual_eta_steps: safeguarded Newton steps that re-solve eta (KL = epsilon) for each
      line-search candidate of the dual, from the current eta (5; 3 reach float32
      resolution on the Fig. 3a replays); the returned eta is re-solved by bisection.
      ``dual_eta_unsettled`` counts accepted steps whose eta was still moving.
    mean_ridge: relative ridge of the GLS mean towards the current mean (1e-6):
      negligible for a well-posed fit, it fixes directions the weighted data do not
      determine.
    noise_floor: the action-noise variance of C is at least noise_floor x float eps x
      the mean of f^T D f (100): keeps C factorisable for every D, inactive at the
      paper's settings; where it acts (D of order 1 / (noise_floor x eps) and above) it
      changes the likelihood, and ``health_noise_floor`` counts it.
    log_d_bounds: bounds of log D (natural log, (-15, 15)): a D fit that runs to one is
      counted in ``health_d_at_bound``.
    d_maxiter, d_tol: BFGS iteration cap (50) and gradient tolerance (1e-4) of each D
      fit; ``health_ml_unconverged`` counts fits that stopped above the tolerance.
    d_max_rejections, d_min_step: the D fit also stops after this many rejected trial
      steps in all (10), or after an accepted step that moves no coordinate of log D
      by more than this (1e-6) (:func:`gexplore.solvers.minimize_few`); a fit stopped
      so above ``d_tol`` is counted in ``health_ml_unconverged`` too.
    """

    epsilon: float = 0.5
    initial_rollouts: int = 60
    new_rollouts: int = 20
    horizon: int = 50
    num_features: int = 100
    bandwidths: tuple[float, ...] = feats.PENDULUM_RFF_BANDWIDTHS
    policy: str = "linear"
    d_form: str = "diag"
    d_init: tuple[float, ...] = (120.0**2, 9.0**2)
    sigma: float = 1.0
    sigma_scale: float | None = None
    likelihood: str = "paper"
    ml_rounds: int = 1
    scheme: str = "chain"
    method: str = "auto"
    reset_samples: int = 1000
    dual_maxiter: int = 30
    d_maxiter: int = 50
    eta_bounds: tuple[float, float] = (1e-4, 1e4)
    dual_ridge: float = 1e-3
    standardise_rewards: bool = True
    whiten_floor: float = 1e-6
    dual_tol: float = 1e-3
    dual_eta_steps: int = 5
    mean_ridge: float = 1e-6
    noise_floor: float = 100.0
    log_d_bounds: tuple[float, float] = (-15.0, 15.0)
    d_tol: float = 1e-4
    d_max_rejections: int = 10
    d_min_step: float = 1e-6
    solver_group: int = 0
    fit_beta: bool = False
    beta_min: float = 0.01
    beta_margin: float = 1e-3

    @property
    def policy_dim(self) -> int:
        """Policy features F per action on the pendulum tasks (2 for the linear policy of
        [x, xdot], 63 for the RBF grid); on another env :func:`make_policy` decides."""
        return 2 if self.policy == "linear" else math.prod(feats.SWING_UP_GRID)

    def validate(self, prefix: str = "reps") -> None:
        """Raises ``ValueError`` naming the first field outside its allowed range."""

        fail, integer = field_checks(self, prefix)
        if not (self.epsilon > 0 and math.isfinite(self.epsilon)):
            fail("epsilon", "a finite number > 0", self.epsilon)
        for name, low in (("initial_rollouts", 1), ("new_rollouts", 1), ("horizon", 2), ("num_features", 1),
                          ("ml_rounds", 1), ("reset_samples", 1), ("dual_maxiter", 1),
                          ("dual_eta_steps", 1), ("d_maxiter", 1), ("d_max_rejections", 1),
                          ("solver_group", 0)):
            integer(name, low)
        if self.new_rollouts > self.initial_rollouts:
            fail("new_rollouts", f"<= initial_rollouts ({self.initial_rollouts})", self.new_rollouts)
        if len(self.bandwidths) != 3 or any(not (b > 0) for b in self.bandwidths):
            fail("bandwidths", "three numbers > 0 (for cos x, sin x, xdot)", self.bandwidths)
        if self.policy not in POLICIES:
            fail("policy", f"one of {POLICIES}", self.policy)
        if self.d_form not in D_FORMS:
            fail("d_form", f"one of {D_FORMS}", self.d_form)
        if self.likelihood not in LIKELIHOODS:
            fail("likelihood", f"one of {LIKELIHOODS}", self.likelihood)
        if self.scheme not in PARAMETER_CHAINS:
            fail("scheme", f"one of {PARAMETER_CHAINS}", self.scheme)
        if self.method not in METHODS:
            fail("method", f"one of {METHODS}", self.method)
        if self.scheme == "smooth_chain" and self.method == "kalman":
            fail("method", "'auto', 'dense' or 'spectral' with scheme = 'smooth_chain' (the Kalman form filters "
                 "the first-order chain)", self.method)
        if self.method == "spectral" and (self.d_form, self.likelihood, self.fit_beta) != ("spherical", "paper", False):
            fail("method", "'auto', 'kalman' or 'dense' unless d_form = 'spherical', likelihood = 'paper' and "
                 "fit_beta = false (the eigenbasis form needs D = lambda I and the unweighted log det)", self.method)
        if self.scheme == "smooth_chain" and self.fit_beta:
            fail("fit_beta", "false with scheme = 'smooth_chain' (the fitted beta is the first-order chain's)",
                 self.fit_beta)
        allowed_len = (1,) if self.d_form == "spherical" else (1, self.policy_dim)
        if len(self.d_init) not in allowed_len or any(not (d > 0 and math.isfinite(d)) for d in self.d_init):
            fail("d_init", f"{' or '.join(map(str, allowed_len))} finite numbers > 0", self.d_init)
        if not (self.sigma > 0 and math.isfinite(self.sigma)):
            fail("sigma", "a finite number > 0", self.sigma)
        if self.sigma_scale is not None and not (self.sigma_scale > 0 and math.isfinite(self.sigma_scale)):
            fail("sigma_scale", "None or a finite number > 0", self.sigma_scale)
        for name in ("dual_ridge", "whiten_floor", "mean_ridge", "noise_floor"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (value >= 0 and math.isfinite(value)):
                fail(name, "a finite number >= 0", value)
        for name in ("dual_tol", "d_tol", "d_min_step"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (value > 0 and math.isfinite(value)):
                fail(name, "a finite number > 0", value)
        for name in ("standardise_rewards", "fit_beta"):
            if not isinstance(getattr(self, name), bool):
                fail(name, "true or false", getattr(self, name))
        if isinstance(self.beta_min, bool) or not 0.0 <= self.beta_min < 1.0:
            fail("beta_min", "a number in [0, 1)", self.beta_min)
        if isinstance(self.beta_margin, bool) or not 0.0 < self.beta_margin < 0.5:
            fail("beta_margin", "a number in (0, 0.5)", self.beta_margin)
        lo, hi = self.eta_bounds
        if not (0 < lo < 1 < hi < math.inf):
            fail("eta_bounds", "(low, high) with 0 < low < 1 < high < inf", self.eta_bounds)
        lo, hi = self.log_d_bounds
        if not (-math.inf < lo < hi < math.inf):
            fail("log_d_bounds", "(low, high) finite with low < high", self.log_d_bounds)
        for d in self.d_init:
            if not lo <= math.log(d) <= hi:
                fail("d_init", f"within exp(log_d_bounds) = [{math.exp(lo):.3g}, {math.exp(hi):.3g}]", self.d_init)

    def ml_settings(self) -> MLSettings:
        return MLSettings(
            d_form=self.d_form,
            sigma=self.sigma,
            sigma_scale=self.sigma_scale,
            likelihood=self.likelihood,
            rounds=self.ml_rounds,
            log_d_bounds=self.log_d_bounds,
            maxiter=self.d_maxiter,
            tol=self.d_tol,
            max_rejections=self.d_max_rejections,
            min_step=self.d_min_step,
            mean_ridge=self.mean_ridge,
            noise_floor=self.noise_floor,
            method=self.method,
        )


def balancing_config(**overrides) -> REPSConfig:
    """The balancing task's settings (Sec. 3.3); the defaults of :class:`REPSConfig`."""
    return dataclasses.replace(REPSConfig(), **overrides)


def swing_up_config(**overrides) -> REPSConfig:
    """The swing-up's settings (Sec. 3.5): 75 = 50 + 25 rollouts, RBF policy, D = lambda I."""
    base = REPSConfig(
        initial_rollouts=75,
        new_rollouts=25,
        horizon=200,
        policy="rbf",
        d_form="spherical",
        d_init=(400.0,),
        sigma_scale=0.05,
    )
    return dataclasses.replace(base, **overrides)


def policy_feature_fn(cfg: REPSConfig, dtype=None) -> Callable:
    """f(s) of the policy: identity (linear policy) or the swing-up RBF grid; (2,) -> (d,)."""
    return make_policy(cfg, 2, 1, dtype).features


def make_policy(cfg: REPSConfig, observation_size: int, action_size: int = 1, dtype=None) -> policies.LinearPolicy:
    """The policy a = f(s)^T Theta of ``cfg.policy`` for an env's sizes: ``"linear"``,
    f(s) = s; ``"rbf"``, the swing-up's RBF grid over (angle, velocity), which needs a
    2-entry observation."""
    if cfg.policy == "linear":
        return policies.identity(observation_size, action_size)
    grid = feats.rbf_grid(dtype=dtype)
    if observation_size != grid.centers.shape[1]:
        raise ValueError(f"reps.policy = 'rbf' is the swing-up's grid over {grid.centers.shape[1]} state entries; "
                         f"the env's observations have {observation_size} (use policy = 'linear')")
    return policies.rbf(grid, action_size)


def initial_d(cfg: REPSConfig, policy: policies.LinearPolicy, dtype) -> jax.Array:
    """D_0 (P,) over vec(Theta) from ``cfg.d_init``: one entry for all, one per feature
    (the same for every action), or one per parameter (P = F A, vec(Theta) order)."""
    F, P = policy.num_features, policy.num_params
    n = len(cfg.d_init)
    if n not in (1, F, P):
        sizes = " or ".join(str(k) for k in dict.fromkeys((1, F, P)))
        raise ValueError(f"reps.d_init must have {sizes} entries for this env's policy "
                         f"({F} features x {policy.action_size} actions), got {cfg.d_init!r}")
    d = jnp.asarray(cfg.d_init, dtype)
    return jnp.broadcast_to(d, (P,)) if n in (1, P) else jnp.tile(d, policy.action_size)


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
    scheme, params = parameter_chain(cfg.scheme, beta)
    return sample_rollouts(env, key, num, policy, params, mean, jnp.sqrt(d), cfg.horizon, scheme,
                           keep_features=False, keep_thetas=keep_thetas)


class UpdateResult(NamedTuple):
    """dual: :class:`DualSolution` over the R x H samples (weights (R, H)); ml: :class:`MLFit`;
    coherence: the fitted beta (:class:`gexplore.reps.beta_fit.CoherenceFit`) with ``fit_beta``."""

    dual: DualSolution
    ml: MLFit
    coherence: CoherenceFit | None = None


def reps_update(
    value_features, next_value_features, rewards, policy_features, actions, mask,
    beta, mean, d_diag, epsilon, cfg: REPSConfig, logit=None,
) -> UpdateResult:
    """One REPS policy update (dual, then generalized weighted ML) on a replay.

    Args:
      value_features: (R, H, k) phi(s_t). next_value_features: (R, H, k) reset-aware.
      rewards: (R, H). policy_features: (R, H, F) f(s_t). actions: (R, H) or (R, H, A).
      mask: (R, H). beta: () the chain's coherence, or the smooth chain's parameters
        (:func:`gexplore.smooth_chain.parameter_chain`). mean, d_diag: (P,) the current
        policy over vec(Theta).
      epsilon: () KL bound.
      cfg: static settings.
      logit: () the current u of beta; with ``cfg.fit_beta`` (then required) beta is
        fitted with D from there (``beta`` is unused).

    Returns:
      :class:`UpdateResult`; ``dual.weights`` has shape (R, H).

    Under a vmap over cells it runs in groups of ``cfg.solver_group`` cells
    (:func:`gexplore.batching.grouped`).
    """
    update = grouped(functools.partial(_update, cfg=cfg), cfg.solver_group)
    return update(value_features, next_value_features, rewards, policy_features, actions, mask, beta, mean,
                  d_diag, epsilon, logit)


def _update(value_features, next_value_features, rewards, policy_features, actions, mask, beta, mean, d_diag,
            epsilon, logit, cfg: REPSConfig) -> UpdateResult:
    """:func:`reps_update` for one cell."""
    shape = rewards.shape
    k = value_features.shape[-1]
    dual = solve_dual(
        rewards.reshape(-1), value_features.reshape(-1, k), next_value_features.reshape(-1, k),
        epsilon, mask.reshape(-1), eta_bounds=cfg.eta_bounds, dual_ridge=cfg.dual_ridge,
        whiten_floor=cfg.whiten_floor, maxiter=cfg.dual_maxiter, standardise=cfg.standardise_rewards,
        tol=cfg.dual_tol, eta_steps=cfg.dual_eta_steps,
    )
    weights = dual.weights.reshape(shape)
    if cfg.fit_beta:
        ml, coherence = weighted_ml_beta(policy_features, actions, weights, mask, logit, mean, d_diag,
                                         cfg.ml_settings(), cfg.beta_min, cfg.beta_margin)
        return UpdateResult(dual=dual._replace(weights=weights), ml=ml, coherence=coherence)
    ml = weighted_ml_outputs(policy_features, actions, weights, mask, beta, mean, d_diag, cfg.ml_settings())
    return UpdateResult(dual=dual._replace(weights=weights), ml=ml)


def health_metrics(dual: DualSolution, ml: MLFit) -> dict:
    """Per-update solver health (scalars) from a dual and an ML fit.

    ``health_*`` entries are event measures in [0, 1] that the sweep's summary counts
    (gexplore.results): ``health_dual_fallback`` (non-finite dual, uniform weights
    used), ``health_dual_unconverged`` (gradient norm above ``dual_tol`` after the
    fixed Newton steps), ``health_eta_at_bound``, ``health_ml_fallback`` (non-finite fit,
    previous policy kept), ``health_ml_unconverged`` (a D fit stopped above ``d_tol``),
    ``health_d_at_bound`` (fraction of log D entries at a ``log_d_bounds`` edge),
    ``health_noise_floor`` (fraction of the replay's rollouts whose action noise the
    ``noise_floor`` raised above sigma^2 in the final fit; present where the fit
    reports it) and ``health_clamped_pivots`` (1 if any Cholesky pivot was clamped). The continuous
    diagnostics ``dual_residual`` (the feature constraint, :class:`DualHealth`),
    ``dual_grad_norm``, ``dual_iterations``, ``dual_stalled`` (1 where the dual's Newton
    steps stopped because no step length lowered it) and ``dual_eta_unsettled`` (its
    steps whose eta solve had not settled; both where reported), ``ml_iterations``
    and ``clamped_pivots`` (their count) go beside them.
    """
    h = dual.health
    clamped = h.clamped_pivots + ml.clamped_pivots
    floored = {} if ml.noise_floored is None else {"health_noise_floor": ml.noise_floored}
    stalled = {} if h.stalled is None else {"dual_stalled": h.stalled, "dual_eta_unsettled": h.eta_unsettled}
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
        "dual_iterations": h.iterations,
        **stalled,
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
    """Generalized REPS on a pendulum task as an :class:`~gexplore.experiment.Experiment`.

    Args:
      cfg: a :class:`REPSConfig`, or a full experiment config with a ``reps`` section
        (then ``env`` defaults to ``gexplore.registry.make_env(cfg)`` and
        ``num_iterations`` to its top-level ``iterations``).
      env: a brax Env (envs.pendulum); its ``termination_prob`` (0 if it has none)
        enters the reset-aware next features, its ``observation_size`` and
        ``action_size`` give the policy's sizes (:func:`make_policy`).
      num_iterations: learning iterations; required with a bare :class:`REPSConfig`.

    Returns:
      ``Experiment(axes=("beta",), init, iteration, num_iterations)``. ``init(key,
      hyper)`` draws the value features, E_{s0}[phi(s0)] and the initial R rollouts
      from the initial policy (mean 0, D = d_init). ``iteration(carry, hyper)``
      updates the policy on the replay, then samples ``new_rollouts`` with the new
      policy and pushes them into the replay. Metrics (all per iteration):
      ``reward`` (average reward per step of the new rollouts), ``kl``, ``eta``,
      ``rms_action_diff`` (of the new rollouts), ``episode_length`` (mean valid steps of
      the new rollouts), ``policy_mean`` (P,), ``policy_var`` (P,) the new D,
      ``ml_objective``, ``ml_ok`` (1 if the fit was finite) and ``initial_reward``
      (the same value every iteration: the initial rollouts' average reward). With
      ``fit_beta``: the initial rollouts draw with the grid's beta (moved into the
      box of ``beta_margin`` if outside), each update fits beta with D and the new
      rollouts draw with it; ``learned_beta`` () is that fitted beta,
      ``health_beta_at_bound`` (0/1) says whether its fit ended at an edge of the box,
      ``beta_init_moved`` (0/1, the same every iteration) whether the initial beta
      was moved.
    """
    if hasattr(cfg, "reps") and not isinstance(cfg, REPSConfig):
        full = cfg
        cfg = full.reps
        if env is None:
            from gexplore.registry import make_env

            env = make_env(full)
        if num_iterations is None:
            num_iterations = full.iterations
    if not isinstance(cfg, REPSConfig):
        raise TypeError(f"make_experiment takes a REPSConfig, got {type(cfg).__name__}")
    cfg.validate()
    if env is None:
        raise ValueError("make_experiment: env is required with a bare REPSConfig")
    if num_iterations is None:
        raise ValueError("make_experiment: num_iterations is required with a bare REPSConfig")
    num_iterations = int(num_iterations)
    if num_iterations < 1:
        raise ValueError(f"num_iterations must be an integer >= 1, got {num_iterations}")
    p = float(getattr(env, "termination_prob", 0.0))
    dtype = jnp.result_type(float)
    from gexplore.reps.any_env import env_features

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
        params = parameter_chain(cfg.scheme, beta)[1]
        rp = state.replay
        phi = value_features(state.rff, rp.obs)
        phi_next = reset_aware_next_features(value_features(state.rff, rp.next_obs), state.phi0, p)
        upd = reps_update(
            phi, phi_next, rp.rewards, f_policy(rp.obs),
            rp.actions, rp.mask, params, state.mean, state.d, cfg.epsilon, cfg, state.logit,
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
            "episode_length": jnp.mean(jnp.sum(new.mask, axis=-1)),
            "policy_mean": upd.ml.mean,
            "policy_var": upd.ml.d,
            "ml_objective": upd.ml.objective,
            "ml_ok": upd.ml.ok,
            "initial_reward": state.initial_reward,
            **health_metrics(upd.dual, upd.ml),
            **fitted,
        }
        carry = state._replace(key=key, mean=upd.ml.mean, d=upd.ml.d, replay=replay_push(rp, new))
        return carry, metrics

    return at_full_precision(Experiment(axes=("beta",), init=init, iteration=iteration, num_iterations=num_iterations))
