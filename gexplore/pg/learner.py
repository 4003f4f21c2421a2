"""The generalized policy gradient of Sec. 2.1 for a linear Gaussian policy.

Policy: a_t = s_t^T theta_t with theta_t following the beta chain of Eq. 5 around the
learned mean mu, marginal covariance Sigma_theta (Lambda^{-1} in the paper). With A =
``env.action_size`` actions, a_t = s_t^T Theta_t, Theta (observation size, A), and
theta = vec(Theta), mu, Sigma_theta = param_std^2 I over its P entries
(:mod:`gexplore.core.policies`); the outputs are then independent and every score below is
computed per output (:func:`gexplore.pg.scores.over_outputs`). Episodes come from the one
rollout (:mod:`gexplore.core.rollout`); rewards after an episode's end (its mask) count 0. The
gradient of the expected return J = E[sum_t r_t] is estimated as (Sec. 2.1)::

    grad J ~ mean_episodes sum_t grad_mu log pi(a_0..a_t | s_0..s_t) (r_t - b_t)
           = mean_episodes sum_j g_j R_j,        R_j = sum_{t>=j} (r_t - b_t),

where g_j is the increment of the prefix score at step j. The baseline b_t is the
per-step mean of r_t over the iteration's episodes ("the average reward of that
iteration", Sec. 3.1). The update is mu <- mu + alpha grad J, through optax with the
step size injected as a traced hyper-parameter, so alpha is a grid axis like beta.

The estimators of the prefix scores (Cholesky, whitened, Kalman and parameter-path
forms), when each is used and their numerics are derived in ``docs/PG.md``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import scipy.linalg

from gexplore import processes as ex
from gexplore.processes import smooth_chain as smooth
from gexplore.core import policies
from gexplore.core.experiment import Experiment, at_full_precision
from gexplore.pg.fused import chain_iteration_gradient, sample_episodes
from gexplore.core.rollout import Rollouts, rms_action_diff
from gexplore.pg.scores import (SCHEMES, SCHEME_FIELDS, action_covariance, gradient_from_scores, scheme_scores_and_floor,
                                uses_parameter_scores)
from gexplore.pg.config import PGConfig


# ------------------------------------------------------------------------ learner


class PGState(NamedTuple):
    """Carry of one trial: ``mean`` (d,), optax state, and the trial's PRNG key."""

    mean: jax.Array
    opt_state: optax.OptState
    key: jax.Array


def optimizer(alpha):
    """optax SGD with the step size ``alpha`` injected (traced); ascent: updates from -grad."""
    return optax.inject_hyperparams(optax.sgd)(learning_rate=alpha)


# ------------------------------------------------------------- conditions


def noise_whitener(scheme: str, values: dict, num_steps: int, dt: float | None = None) -> np.ndarray:
    """W = chol(Sigma_a)^{-1} (T, T), float64, of an action-noise scheme's covariance,
    from its ``Condition.values`` (``dt``: the env step, for OU). Computed on the host
    once per run: Sigma_a depends on the scheme's parameters only."""
    params = scheme_params(scheme, values, jnp.float32, dt)
    features = jnp.zeros((num_steps, 1), jnp.float32)
    sigma = np.asarray(action_covariance(scheme, params, features, jnp.eye(1)), np.float64)
    chol = np.linalg.cholesky(sigma)
    return scipy.linalg.solve_triangular(chol, np.eye(num_steps), lower=True)


def scheme_sampler(scheme: str, horizon: int) -> ex.ExplorationScheme:
    """The :class:`~gexplore.processes.base.ExplorationScheme` of a scheme name."""
    samplers = {
        "chain": ex.beta_chain, "white": ex.white_noise, "coherent": ex.coherent_noise,
        "piecewise": ex.piecewise_constant, "ou": ex.ou_noise, "smooth_chain": smooth.smooth_chain,
    }
    if scheme == "colored":
        return ex.colored_noise(horizon)
    if scheme not in samplers:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    return samplers[scheme]


# Valid stand-in values for the parameters of a scheme in the rows of other schemes.
_STAND_IN = {"beta": 1.0, "n": 1, "noise_std": 1.0, "color_exponent": 0.0, "reversion_rate": 1.0}


def scheme_params(scheme: str, values: dict, dtype=jnp.float32, dt: float | None = None, action_size: int = 1):
    """The parameter pytree of ``scheme`` from ``Condition.values`` (the chain: beta).

    ``dt`` (the env's step in s) is needed by the OU scheme only. With
    ``action_size`` A > 1 the action noise's ``noise_std`` is broadcast to (A,): every
    action output gets its own noise of that scale.
    """
    shape = () if action_size == 1 else (action_size,)
    f = lambda name: (jnp.broadcast_to(jnp.asarray(values[name], dtype), shape) if name == "noise_std"
                      else jnp.asarray(values[name], dtype))
    if scheme == "chain":
        return f("beta")
    if scheme == "white":
        return ex.WhiteNoiseParams(f("noise_std"))
    if scheme == "coherent":
        return ex.CoherentNoiseParams(f("noise_std"), f("beta"))
    if scheme == "piecewise":
        return ex.PiecewiseParams(jnp.asarray(values["n"], jnp.int32))
    if scheme == "smooth_chain":
        return smooth.SmoothChainParams(f("beta"))
    if scheme == "colored":
        return ex.ColoredNoiseParams(f("noise_std"), f("color_exponent"))
    if scheme == "ou":
        if dt is None:
            raise ValueError("scheme 'ou' needs the env's time step (env.dt)")
        return ex.OUParams(f("noise_std"), f("reversion_rate"), jnp.asarray(dt, dtype))
    raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")


class ConditionSet(NamedTuple):
    """The conditions of ``pg.conditions`` as one switch over the schemes present.

    labels: (C,) condition labels. kinds: the distinct schemes, in order of first use.
    scheme: :func:`~gexplore.processes.piecewise.switch_scheme` over them. params(c): the
    :class:`~gexplore.processes.piecewise.SwitchParams` of condition index c (a traced int32),
    selected from constant per-condition tables. scores(episodes, mean, c): (E, T, d)
    prefix scores of condition c's scheme (:func:`scheme_scores`) with the covariance
    Sigma_theta given to :func:`condition_set`; scores_and_floor(episodes, mean, c):
    those scores and the floored-innovation fraction of
    :func:`scheme_scores_and_floor`. used_parameter(c): () bool, as
    :func:`uses_parameter_scores`. chain_kind: the index in ``kinds`` of the chain, or None
    (its episodes take the chain's paths, :func:`sample_episodes`). The constant linear algebra (Sigma_theta^{-1}, the
    colored noise's whitening factors) is done on the host when the set is built.
    """

    labels: tuple[str, ...]
    kinds: tuple[str, ...]
    scheme: ex.ExplorationScheme
    params: Callable
    scores: Callable
    used_parameter: Callable
    scores_and_floor: Callable
    chain_kind: int | None = None


def condition_set(cfg, cov: jax.Array, dtype=jnp.float32, dt: float | None = None,
                  action_size: int = 1) -> ConditionSet:
    """Builds the :class:`ConditionSet` of ``cfg.pg.conditions`` (non-empty) for the
    parameter covariance ``cov`` Sigma_theta (P, P), a concrete array; ``dt`` the env's
    step (default ``cfg.env.dt``), ``action_size`` A (action noise per output)."""
    pg = cfg.pg
    conditions = pg.conditions
    kinds = tuple(dict.fromkeys(c.scheme for c in conditions))
    dt = getattr(cfg.env, "dt", None) if dt is None else dt
    index = jnp.asarray([kinds.index(c.scheme) for c in conditions], jnp.int32)
    tables = []
    for kind in kinds:
        rows = [scheme_params(kind, c.values(pg.action_noise_std) if c.scheme == kind
                              else {k: _STAND_IN[k] for k in SCHEME_FIELDS[kind]}, dtype, dt, action_size)
                for c in conditions]
        tables.append(jax.tree.map(lambda *xs: jnp.stack(xs), *rows))
    tables = tuple(tables)
    precision = jnp.asarray(np.linalg.inv(np.asarray(cov, np.float64)), dtype)
    whiteners = None
    if "colored" in kinds:  # (C, T, T); identity in the rows of other schemes
        whiteners = jnp.asarray(np.stack([
            noise_whitener("colored", c.values(pg.action_noise_std), cfg.horizon, dt) if c.scheme == "colored"
            else np.eye(cfg.horizon) for c in conditions]), dtype)

    def params(c) -> ex.SwitchParams:
        return ex.SwitchParams(index=index[c], params=tuple(jax.tree.map(lambda a: a[c], t) for t in tables))

    def scores_and_floor(episodes, mean, c):
        sp = params(c)
        whitener = None if whiteners is None else whiteners[c]
        branches = [
            (lambda i: lambda: scheme_scores_and_floor(kinds[i], episodes, mean, cov, sp.params[i], pg.estimator,
                                                       pg.beta_switch, precision=precision, whitener=whitener))(i)
            for i in range(len(kinds))
        ]
        return jax.lax.switch(sp.index, branches)

    def scores(episodes, mean, c):
        return scores_and_floor(episodes, mean, c)[0]

    def used_parameter(c):
        sp = params(c)
        flags = [uses_parameter_scores(k, sp.params[i], pg.estimator, pg.beta_switch) for i, k in enumerate(kinds)]
        return jnp.stack(flags)[sp.index]

    union = ex.switch_scheme(tuple(scheme_sampler(k, cfg.horizon) for k in kinds))
    return ConditionSet(labels=tuple(c.name() for c in conditions), kinds=kinds, scheme=union, params=params,
                        scores=scores, used_parameter=used_parameter, scores_and_floor=scores_and_floor,
                        chain_kind=kinds.index("chain") if "chain" in kinds else None)


def init_state(key: jax.Array, mean: jax.Array, alpha) -> PGState:
    """The carry of a trial that starts at ``mean`` (d,) with step size ``alpha``."""
    return PGState(mean=mean, opt_state=optimizer(jnp.asarray(alpha, mean.dtype)).init(mean), key=key)


def update(state: PGState, key: jax.Array, episodes: Rollouts, grad: jax.Array, alpha, *,
           used_parameter=False, innovation_floor=0.0, episode_metrics: dict | None = None) -> tuple[PGState, dict]:
    """One gradient-ascent step mu <- mu + alpha ``grad`` and the iteration's metrics.

    ``episodes`` (leading (E,) axis) are the iteration's episodes, ``grad`` (P,) their
    gradient (:func:`gradient_and_floor`), ``key`` the carry's next PRNG key;
    ``used_parameter`` and ``innovation_floor`` are passed through to the metrics.
    A ``grad`` with any NaN or inf entry is not applied: mu stays as it is, the
    iteration's ``health_nonfinite_grad`` is 1.0 and its ``grad_norm`` is the norm of
    the finite entries. Metrics (each a scalar): ``reward``, ``return``,
    ``grad_norm``, ``rms_action_diff``, ``used_parameter_scores``,
    ``health_nonfinite_grad``, ``health_innovation_floor`` (module docstring).
    ``episode_metrics``: ``reward``, ``return`` and ``rms_action_diff`` already
    computed from ``episodes`` (e.g. inside the rollouts' loop), used as given.
    """
    dtype = state.mean.dtype
    finite_entries = jnp.isfinite(grad)
    finite = jnp.all(finite_entries)
    step = jnp.where(finite, grad, 0.0)
    updates, opt_state = optimizer(alpha).update(-step, state.opt_state, state.mean)
    mean = optax.apply_updates(state.mean, updates)
    if episode_metrics is None:
        episode_metrics = {"reward": jnp.mean(episodes.rewards),
                           "return": jnp.mean(jnp.sum(episodes.rewards, axis=-1)),
                           "rms_action_diff": rms_action_diff(episodes.actions, episodes.mask)}
    metrics = {
        "reward": episode_metrics["reward"],
        "return": episode_metrics["return"],
        "grad_norm": jnp.linalg.norm(jnp.where(finite_entries, grad, 0.0)),
        "rms_action_diff": episode_metrics["rms_action_diff"],
        "used_parameter_scores": jnp.asarray(used_parameter, dtype),
        "health_nonfinite_grad": 1.0 - finite.astype(dtype),
        "health_innovation_floor": jnp.asarray(innovation_floor, dtype),
    }
    return PGState(mean=mean, opt_state=opt_state, key=key), metrics


def _condition_index(hyper) -> jax.Array:
    return jnp.round(hyper["condition"]).astype(jnp.int32)


def parameter_covariance(pg: PGConfig, d: int, dtype):
    """(Sigma_theta, its Cholesky factor, its inverse), each (d, d), computed on the host.

    ``d`` = P, the length of vec(Theta). Sigma_theta = param_std^2 I is a constant of
    the experiment; factorising it once here keeps every LAPACK call out of the
    compiled time and iteration loops.
    """
    cov = (pg.param_std**2) * np.eye(d)
    return (jnp.asarray(cov, dtype), jnp.asarray(np.linalg.cholesky(cov), dtype),
            jnp.asarray(np.linalg.inv(cov), dtype))


def linear_policy(env) -> policies.LinearPolicy:
    """The PG's policy on ``env``: a = s^T Theta, Theta (observation size, action size)."""
    return policies.identity(*policies.env_sizes(env))


def fixed_beta_experiment(cfg, env) -> Experiment:
    """The Fig. 1a experiment of one trial as an :class:`Experiment` (axes beta, alpha; ``pg.scheme``).

    With ``cfg.pg.conditions`` (Fig. 1b) the axes are ("condition", "alpha"):
    ``hyper["condition"]`` is the index of a condition, whose scheme and parameters are
    selected inside the program (:class:`ConditionSet`), so the whole comparison is one
    compiled program; ``coords`` gives the labels and ``condition_fields`` the scheme
    and its parameters for the summary. The metrics are the same in both cases.

    ``cfg`` is a :class:`gexplore.config.Config` with ``learner == "pg"``; ``env`` a
    brax ``Env`` (default: the config's task, ``gexplore.config.make_env(cfg)``). The
    policy is a = s^T Theta with Theta of shape (env.observation_size, env.action_size)
    (:func:`linear_policy`), mu = vec(M) of P entries. Each iteration
    samples ``cfg.episodes`` episodes of ``cfg.horizon`` steps with the current mean,
    estimates the gradient and takes one optax step. Metrics per iteration:
    ``reward`` (average reward per step of the iteration's episodes), ``return``
    (average episode return), ``grad_norm``, ``rms_action_diff`` (root-mean-square of
    a_{t+1} - a_t), ``used_parameter_scores`` (0/1), and the health measures
    ``health_nonfinite_grad`` (0/1: the step was skipped) and
    ``health_innovation_floor`` (fraction of floored Kalman innovations); see
    :func:`update` and the module docstring. With ``cfg.pg.learn_beta`` the learner of
    :mod:`gexplore.pg.learned_beta` (axes beta, alpha, beta_alpha; beta learned).
    ``env`` (a brax ``Env``) replaces the env of ``cfg.task``; the policy has
    ``env.observation_size`` x ``env.action_size`` parameters (vec(Theta), :mod:`gexplore.core.policies`).
    """
    pg = cfg.pg
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    policy = linear_policy(env)
    d = policy.num_params
    cov, scale_tril, precision = parameter_covariance(pg, d, dtype)

    def init(key, hyper):
        return init_state(key, jnp.full((d,), pg.mean_init, dtype), hyper["alpha"])

    if pg.conditions:
        return _condition_experiment(cfg, env, policy, init, cov, dtype)
    if pg.learn_beta:
        raise ValueError("pg.learn_beta: the learned-beta experiment is gexplore.pg.learned_beta.make_experiment "
                         "(gexplore.pg.make_experiment picks it)")

    def iteration(state: PGState, hyper):
        scheme, params = smooth.parameter_chain(pg.scheme, jnp.asarray(hyper["beta"], dtype))
        key, sample_key = jax.random.split(state.key)
        used = uses_parameter_scores(pg.scheme, params, pg.estimator, pg.beta_switch)
        if pg.scheme == "chain":   # the estimate is computed inside the rollouts' time loop
            episodes, grad, stats = chain_iteration_gradient(env, sample_key, policy, params, state.mean, cov,
                                                             scale_tril, cfg.horizon, cfg.episodes, pg, precision)
            return update(state, key, episodes, grad, hyper["alpha"], used_parameter=used,
                          innovation_floor=stats.pop("health_innovation_floor"), episode_metrics=stats)
        episodes = sample_episodes(env, sample_key, policy, params, state.mean, scale_tril, cfg.horizon,
                                   cfg.episodes, scheme)
        scores, floor = scheme_scores_and_floor(pg.scheme, episodes, state.mean, cov, params, pg.estimator,
                                                pg.beta_switch, precision=precision)
        grad = gradient_from_scores(scores, episodes.rewards)
        return update(state, key, episodes, grad, hyper["alpha"], used_parameter=used, innovation_floor=floor)

    return at_full_precision(
        Experiment(axes=("beta", "alpha"), init=init, iteration=iteration, num_iterations=cfg.iterations))


def _condition_experiment(cfg, env, policy, init, cov, dtype) -> Experiment:
    conds = condition_set(cfg, cov, dtype, getattr(env, "dt", None), policy.action_size)
    scale_tril = jnp.asarray(np.linalg.cholesky(np.asarray(cov, np.float64)), dtype)
    pg = cfg.pg

    def iteration(state: PGState, hyper):
        c = _condition_index(hyper)
        params = conds.params(c)
        key, sample_key = jax.random.split(state.key)
        episodes = sample_episodes(env, sample_key, policy, params, state.mean, scale_tril, cfg.horizon,
                                   cfg.episodes, conds.scheme, chain_kind=conds.chain_kind)
        scores, floor = conds.scores_and_floor(episodes, state.mean, c)
        grad = gradient_from_scores(scores, episodes.rewards)
        return update(state, key, episodes, grad, hyper["alpha"], used_parameter=conds.used_parameter(c),
                      innovation_floor=floor)

    def condition_fields(index: dict) -> dict:
        cond = pg.conditions[index["condition"]]
        return {"scheme": cond.scheme, **cond.values(pg.action_noise_std)}

    return at_full_precision(Experiment(axes=("condition", "alpha"), init=init, iteration=iteration,
                                        num_iterations=cfg.iterations, coords={"condition": conds.labels},
                                        condition_fields=condition_fields))


def env_steps_per_iteration(cfg) -> int:
    """Env steps one trial takes per iteration."""
    return cfg.episodes * cfg.horizon


# the Fig. 2 analysis and the summary extras (registered for the pg learner in gexplore.registry)
