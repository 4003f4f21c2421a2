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
With ``pg.gradient_scale = "return_std"`` the step is alpha grad J / sigma_R, sigma_R
the standard deviation of the iteration's episode returns (:func:`scaled_gradient`, the
step of Augmented Random Search).

With ``pg.eval_episodes`` = N > 0 each iteration also runs N episodes of the mean policy
theta_t = mu for every t (no exploration, no action noise) at the mu of its exploring
episodes, before the update; they never enter grad J, count in the env steps and give
the metrics ``eval_reward`` and ``eval_return`` (:mod:`gexplore.pg.evaluation`). With
``pg.obs_norm`` the features are phi((s - m) / max(sd, ``pg.obs_std_floor``)), m and
sd (ds,) the running mean and std of the observations (ds entries each) of the earlier
iterations' exploring episodes, m = 0 and sd = 1 at the first (carried in
:class:`PGState`); within an iteration the features are a fixed function of s, so the
likelihood stays exact, and mu is in the normalised coordinates.

The estimators of the prefix scores (Cholesky, whitened, Kalman and parameter-path
forms), when each is used and their numerics are derived in ``docs/PG.md``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gexplore import processes as ex
from gexplore.processes.base import at_beta
from gexplore.processes.table import get_process
from gexplore.core import policies
from gexplore.core.experiment import Experiment, at_full_precision
from gexplore.core.obs_stats import ObsStats, init_stats, update_stats
from gexplore.pg.evaluation import evaluate, normalised_policy
from gexplore.pg.fused import SwitchSampling, chain_iteration_gradient, sample_episodes
from gexplore.core.rollout import Rollouts, rms_action_diff
from gexplore.pg.scores import gradient_from_scores
from gexplore.pg.config import PGConfig


# ------------------------------------------------------------------------ learner

# the metrics summary.json reports per iteration (those the run has: eval_return with pg.eval_episodes)
SUMMARY_CURVES = ("return", "eval_return")


class PGState(NamedTuple):
    """Carry of one trial: ``mean`` (d,), optax state, the trial's PRNG key and, with
    ``pg.obs_norm``, ``norm`` the running statistics of the observations of the
    iterations so far (:class:`~gexplore.core.obs_stats.ObsStats`; None without)."""

    mean: jax.Array
    opt_state: optax.OptState
    key: jax.Array
    norm: ObsStats | None = None


def optimizer(alpha):
    """optax SGD with the step size ``alpha`` injected (traced); ascent: updates from -grad."""
    return optax.inject_hyperparams(optax.sgd)(learning_rate=alpha)


# ------------------------------------------------------------- conditions


def scheme_sampler(scheme, horizon: int) -> ex.ExplorationScheme:
    """The sampler (:class:`~gexplore.processes.base.ExplorationScheme`) of a process or
    its name, for episodes of ``horizon`` steps."""
    return get_process(scheme).sampler(horizon)


def scheme_params(scheme, values: dict, dtype=jnp.float32, dt: float | None = None, action_size: int = 1):
    """The parameter pytree of a process (or its name) from ``Condition.values`` (the
    chain: beta). ``dt`` (the env's step in s) is needed by the OU process only. With
    ``action_size`` A > 1 the action noise's ``noise_std`` is broadcast to (A,): every
    action output gets its own noise of that scale."""
    return get_process(scheme).params(values, dtype, dt, action_size)


class ConditionSet(NamedTuple):
    """The conditions of ``pg.conditions`` as one switch over the processes present.

    labels: (C,) condition labels. kinds: the distinct processes' names, in order of
    first use. sampling: the :class:`~gexplore.pg.fused.SwitchSampling` of
    :func:`sample_episodes` (its scheme a
    :func:`~gexplore.processes.piecewise.switch_scheme` over the kinds). params(c): the
    :class:`~gexplore.processes.piecewise.SwitchParams` of condition index c (a traced
    int32), selected from constant per-condition tables. scores(episodes, mean, c):
    (E, T, d) prefix scores of condition c's process with the covariance Sigma_theta
    given to :func:`condition_set`; scores_and_floor(episodes, mean, c): those scores
    and the floored-innovation fraction. used_parameter(c): () bool, the process's
    ``uses_parameter_scores``. The constant linear algebra (Sigma_theta^{-1}, each
    process's ``constants``, e.g. colored noise's whitener) is done on the host when the
    set is built.
    """

    labels: tuple[str, ...]
    kinds: tuple[str, ...]
    sampling: SwitchSampling
    params: Callable
    scores: Callable
    used_parameter: Callable
    scores_and_floor: Callable

    @property
    def scheme(self) -> ex.ExplorationScheme:
        return self.sampling.scheme


def _stand_in(process) -> dict:
    return {f.name: f.stand_in for f in process.fields}


def condition_set(cfg, cov: jax.Array, dtype=jnp.float32, dt: float | None = None,
                  action_size: int = 1) -> ConditionSet:
    """Builds the :class:`ConditionSet` of ``cfg.pg.conditions`` (non-empty) for the
    parameter covariance ``cov`` Sigma_theta (P, P), a concrete array; ``dt`` the env's
    step (default ``cfg.env.dt``), ``action_size`` A (action noise per output)."""
    pg = cfg.pg
    conditions = pg.conditions
    kinds = tuple(dict.fromkeys(c.scheme for c in conditions))
    processes = tuple(get_process(k) for k in kinds)
    dt = getattr(cfg.env, "dt", None) if dt is None else dt
    index = jnp.asarray([kinds.index(c.scheme) for c in conditions], jnp.int32)

    def values(c, process):   # the condition's own values in the rows of its process, stand-ins elsewhere
        return c.values(pg.action_noise_std) if c.scheme == process.name else _stand_in(process)

    stack = lambda rows: jax.tree.map(lambda *xs: jnp.stack(xs), *rows)
    tables = tuple(stack([p.params(values(c, p), dtype, dt, action_size) for c in conditions]) for p in processes)
    constants = tuple(None if p.constants is None else
                      jnp.asarray(np.stack([p.constants(values(c, p), cfg.horizon, dt) for c in conditions]), dtype)
                      for p in processes)
    precision = jnp.asarray(np.linalg.inv(np.asarray(cov, np.float64)), dtype)

    def params(c) -> ex.SwitchParams:
        return ex.SwitchParams(index=index[c], params=tuple(jax.tree.map(lambda a: a[c], t) for t in tables))

    def scores_and_floor(episodes, mean, c):
        sp = params(c)
        branches = [
            (lambda i: lambda: processes[i].scores(episodes, mean, cov, sp.params[i], pg.estimator, pg.beta_switch,
                                                   precision, None if constants[i] is None else constants[i][c]))(i)
            for i in range(len(kinds))
        ]
        return jax.lax.switch(sp.index, branches)

    def scores(episodes, mean, c):
        return scores_and_floor(episodes, mean, c)[0]

    def used_parameter(c):
        sp = params(c)
        flags = [p.uses_parameter_scores(sp.params[i], pg.estimator, pg.beta_switch) for i, p in enumerate(processes)]
        return jnp.stack(flags)[sp.index]

    driven = [i for i, p in enumerate(processes) if p.driver is not None]
    sampling = SwitchSampling(ex.switch_scheme(tuple(p.sampler(cfg.horizon) for p in processes)),
                              driven[0] if driven else None, processes[driven[0]].driver if driven else None)
    return ConditionSet(labels=tuple(c.name() for c in conditions), kinds=kinds, sampling=sampling, params=params,
                        scores=scores, used_parameter=used_parameter, scores_and_floor=scores_and_floor)


def init_state(key: jax.Array, mean: jax.Array, alpha, norm: ObsStats | None = None) -> PGState:
    """The carry of a trial that starts at ``mean`` (d,) with step size ``alpha`` and the
    observation statistics ``norm`` (``pg.obs_norm``; None without)."""
    return PGState(mean=mean, opt_state=optimizer(jnp.asarray(alpha, mean.dtype)).init(mean), key=key, norm=norm)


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
    The carry's ``norm`` is passed on unchanged (:func:`observed` merges the episodes'
    observations into it).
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
    return state._replace(mean=mean, opt_state=opt_state, key=key), metrics


def scaled_gradient(grad: jax.Array, rewards: jax.Array, pg: PGConfig) -> tuple[jax.Array, jax.Array | None]:
    """The gradient the step applies, and whether the floor acted.

    ``pg.gradient_scale = "none"``: (``grad``, None). ``"return_std"``: (``grad`` /
    max(sigma_R, ``pg.return_std_floor``), () 1.0 where sigma_R was below the floor),
    with sigma_R = std_e sum_t r_et the spread of the iteration's episode returns
    (``rewards`` (E, T), masked), the step of Augmented Random Search (Mania et al.
    2018, Alg. 1, V1-t): alpha then sets the step's size in units of the parameters'
    noise, whatever the reward's scale. ``grad`` (P,).
    """
    if pg.gradient_scale == "none":
        return grad, None
    sigma = jnp.std(jnp.sum(rewards, axis=-1))
    floored = sigma < pg.return_std_floor
    return grad / jnp.maximum(sigma, pg.return_std_floor), floored.astype(grad.dtype)


def _scaled_update(state, key, episodes, grad, alpha, pg, **kwargs):
    """:func:`update` with the gradient of :func:`scaled_gradient`; with ``"return_std"``
    the metrics gain ``health_return_std_floor`` (0/1)."""
    grad, floored = scaled_gradient(grad, episodes.rewards, pg)
    state, metrics = update(state, key, episodes, grad, alpha, **kwargs)
    if floored is not None:
        metrics = {**metrics, "health_return_std_floor": floored}
    return state, metrics


def iteration_policy(policy: policies.LinearPolicy, state: PGState, pg: PGConfig):
    """(The policy of an iteration, floored (ds,) bool or None): ``policy`` itself
    without observation statistics in the carry; with them (``pg.obs_norm``) its
    features of (s - m) / max(sd, ``pg.obs_std_floor``) and where the floor acted
    (:func:`gexplore.pg.evaluation.normalised_policy`)."""
    if state.norm is None:
        return policy, None
    return normalised_policy(policy, state.norm, pg.obs_std_floor)


def observed(env, new: PGState, metrics: dict, state: PGState, episodes: Rollouts, policy, floored, sample_key,
             horizon: int, pg: PGConfig) -> tuple[PGState, dict]:
    """The carry ``new`` and ``metrics`` of an iteration from ``state`` with what it
    observed besides its gradient. With ``pg.eval_episodes`` > 0: ``eval_reward`` and
    ``eval_return`` of that many episodes of the mean policy at ``state.mean`` (the mu
    of the exploring episodes, before the update) under ``policy``, reset from
    :func:`~gexplore.core.rollout.evaluation_key` of ``sample_key``. With observation
    statistics in the carry: ``health_obs_std_floor`` (fraction of the (ds,) ``floored``
    entries) and the statistics merged with the exploring ``episodes``' observations
    (E, T, ds), weighted by their mask (E, T); the evaluation episodes do not enter them."""
    if pg.eval_episodes:
        metrics = {**metrics, **evaluate(env, sample_key, policy, state.mean, horizon, pg.eval_episodes)}
    if state.norm is not None:
        metrics = {**metrics, "health_obs_std_floor": jnp.mean(floored.astype(state.mean.dtype))}
        new = new._replace(norm=update_stats(state.norm, episodes.obs, episodes.mask))
    return new, metrics


def _observing_iteration(env, base: policies.LinearPolicy, horizon: int, pg: PGConfig, step) -> Callable:
    """The iteration of a fixed-beta experiment from ``step(state, hyper, key,
    sample_key, acting) -> (carry, metrics, episodes)``, the update from the exploring
    episodes under the policy ``acting``: the keys ``key, sample_key = split(state.key)``,
    ``acting`` the :func:`iteration_policy` of ``base``, and what :func:`observed` adds."""

    def iteration(state: PGState, hyper):
        key, sample_key = jax.random.split(state.key)
        policy, floored = iteration_policy(base, state, pg)
        new, metrics, episodes = step(state, hyper, key, sample_key, policy)
        return observed(env, new, metrics, state, episodes, policy, floored, sample_key, horizon, pg)

    return iteration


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
    ``health_innovation_floor`` (fraction of floored Kalman innovations), and with
    ``pg.gradient_scale = "return_std"`` ``health_return_std_floor`` (0/1); with
    ``pg.eval_episodes`` > 0 ``eval_reward`` and ``eval_return`` (the mean policy's,
    :func:`observed`), with ``pg.obs_norm`` ``health_obs_std_floor``; see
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

    norm = init_stats(policies.env_sizes(env)[0], dtype) if pg.obs_norm else None

    def init(key, hyper):
        return init_state(key, jnp.full((d,), pg.mean_init, dtype), hyper["alpha"], norm)

    if pg.conditions:
        return _condition_experiment(cfg, env, policy, init, cov, dtype)
    if pg.learn_beta:
        raise ValueError("pg.learn_beta: the learned-beta experiment is gexplore.pg.learned_beta.make_experiment "
                         "(gexplore.pg.make_experiment picks it)")

    process = get_process(pg.scheme)

    def step(state: PGState, hyper, key, sample_key, acting):
        params = at_beta(process, jnp.asarray(hyper["beta"], dtype), dtype)
        used = process.uses_parameter_scores(params, pg.estimator, pg.beta_switch)
        if process.online is not None:   # the estimate is computed inside the rollouts' time loop
            episodes, grad, stats = chain_iteration_gradient(env, sample_key, acting, params, state.mean, cov,
                                                             scale_tril, cfg.horizon, cfg.episodes, pg, precision,
                                                             process)
            return (*_scaled_update(state, key, episodes, grad, hyper["alpha"], pg, used_parameter=used,
                                    innovation_floor=stats.pop("health_innovation_floor"), episode_metrics=stats),
                    episodes)
        episodes = sample_episodes(env, sample_key, acting, params, state.mean, scale_tril, cfg.horizon,
                                   cfg.episodes, process)
        scores, floor = process.scores(episodes, state.mean, cov, params, pg.estimator, pg.beta_switch, precision,
                                       None)
        grad = gradient_from_scores(scores, episodes.rewards)
        return (*_scaled_update(state, key, episodes, grad, hyper["alpha"], pg, used_parameter=used,
                                innovation_floor=floor), episodes)

    iteration = _observing_iteration(env, policy, cfg.horizon, pg, step)
    return at_full_precision(
        Experiment(axes=("beta", "alpha"), init=init, iteration=iteration, num_iterations=cfg.iterations))


def _condition_experiment(cfg, env, policy, init, cov, dtype) -> Experiment:
    conds = condition_set(cfg, cov, dtype, getattr(env, "dt", None), policy.action_size)
    scale_tril = jnp.asarray(np.linalg.cholesky(np.asarray(cov, np.float64)), dtype)
    pg = cfg.pg

    def step(state: PGState, hyper, key, sample_key, acting):
        c = _condition_index(hyper)
        params = conds.params(c)
        episodes = sample_episodes(env, sample_key, acting, params, state.mean, scale_tril, cfg.horizon,
                                   cfg.episodes, conds.sampling)
        scores, floor = conds.scores_and_floor(episodes, state.mean, c)
        grad = gradient_from_scores(scores, episodes.rewards)
        return (*_scaled_update(state, key, episodes, grad, hyper["alpha"], pg,
                                used_parameter=conds.used_parameter(c), innovation_floor=floor), episodes)

    iteration = _observing_iteration(env, policy, cfg.horizon, pg, step)

    def condition_fields(index: dict) -> dict:
        cond = pg.conditions[index["condition"]]
        return {"scheme": cond.scheme, **cond.values(pg.action_noise_std)}

    return at_full_precision(Experiment(axes=("condition", "alpha"), init=init, iteration=iteration,
                                        num_iterations=cfg.iterations, coords={"condition": conds.labels},
                                        condition_fields=condition_fields))


def env_steps_per_iteration(cfg) -> int:
    """Env steps one trial takes per iteration: its episodes (twice as many with the
    learned beta's ``"lookahead"`` objective: its second batch at the updated mean) and
    the ``pg.eval_episodes`` episodes of the mean policy."""
    lookahead = cfg.pg.learn_beta and cfg.pg.beta_objective == "lookahead"
    return (cfg.episodes * (2 if lookahead else 1) + cfg.pg.eval_episodes) * cfg.horizon


# the Fig. 2 analysis and the summary extras (registered for the pg learner in gexplore.registry)
