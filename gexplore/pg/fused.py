"""The policy gradient's episodes, and its chain iteration in one time loop.

:func:`sample_episodes` draws an iteration's episodes (the chain's normals in one
call, :mod:`gexplore.processes.chain`). The estimate of :mod:`gexplore.pg` (Sec. 2.1) for the chain, computed inside the
rollout's time loop by an :class:`gexplore.core.rollout.Observer`: the Kalman form of the
prefix scores (or the parameter path below ``pg.beta_switch``), the prefix score G_t
and sum_t (r_t - b_t) G_t, which equals sum_j g_j R_j; the baseline b_t is the mean over
the iteration's episodes, a collective over their vmap axis :data:`EPISODE_AXIS`. No
per-step array leaves the loop (docs/PERFORMANCE.md, "Fig. 1a: where the time goes").
Shapes: P parameters, A actions, T steps.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore import processes as ex
from gexplore.processes.base import Process
from gexplore.processes.chain import CHAIN
from gexplore.core.rollout import Observer, rollout

EPISODE_AXIS = "episode"   # the vmap axis of an iteration's episodes (collectives in observers)


class SwitchSampling(NamedTuple):
    """How a condition grid samples: ``scheme`` the
    :func:`~gexplore.processes.piecewise.switch_scheme` over its processes (params:
    :class:`~gexplore.processes.piecewise.SwitchParams`); ``driver_kind`` the index of
    the first process with a ``driver`` (None: none has one) and ``driver`` that
    process's driver: its conditions' episodes take the driven paths, so that they
    have the numbers of the plain beta grid."""

    scheme: ex.ExplorationScheme
    driver_kind: int | None = None
    driver: object = None


def sample_episodes(env, key, policy, params, mean, scale_tril, horizon: int, num: int,
                    process: Process | SwitchSampling = CHAIN, *, observer=None):
    """``num`` episodes of the one rollout (leaves (num, T, ...)), rewards after an
    episode's end (the rollout's mask) set to 0 (a no-op on envs that never end).

    Keys: ``reset_key, noise_key = split(key)``; episode i resets from
    ``split(reset_key, num)[i]``. A process with a ``driver`` (the chain of Eq. 5, the
    per-dimension chain of :data:`~gexplore.processes.diagonal_chain.DIAGONAL_CHAIN`)
    takes all ``num`` episodes' normals from ``noise_key`` in one call
    (:func:`gexplore.processes.base.driven_paths`' normals) and advances inside the
    rollout's time loop; other processes draw their path in the rollout from the
    episode's key. ``process`` may be a condition grid's :class:`SwitchSampling`
    (``params`` its SwitchParams). ``observer`` (:class:`gexplore.core.rollout.Observer`):
    run in each episode's time loop, vmapped over the episodes with axis name
    :data:`EPISODE_AXIS`; then returns (episodes, its final carries (num, ...), its
    outputs (num, T, ...)).
    """
    reset_key, noise_key = jax.random.split(key)
    keys = jax.random.split(reset_key, num)
    dtype = jnp.asarray(mean).dtype
    mean = jnp.asarray(mean, dtype)
    scale_tril = jnp.asarray(scale_tril, dtype)
    switch = process if isinstance(process, SwitchSampling) else None
    scheme = switch.scheme if switch is not None else process.sampler(horizon)
    run = lambda k, path: rollout(env, k, policy, params, mean, scale_tril, horizon, scheme, keep_features=True,
                                  keep_thetas=True, path=path, observer=observer)
    batch = lambda f, *args: jax.vmap(f, axis_name=EPISODE_AXIS)(*args)
    if switch is None and process.driver is not None:
        eps = ex.path_normals(noise_key, mean, horizon, num)
        out = batch(lambda k, e: run(k, process.driver(e, params, mean, scale_tril)), keys, eps)
    elif switch is not None and switch.driver_kind is not None:
        # driven paths where the condition is the driven process, else the process's own
        thetas = ex.driven_paths(switch.driver, noise_key, params.params[switch.driver_kind], mean, scale_tril,
                                 horizon, num)

        def other(k):
            return ex.sample_scheme(jax.random.split(k)[1], scheme, params, mean, None, horizon,
                                    scale_tril=scale_tril)

        o_thetas, o_noise = jax.vmap(other)(keys)
        driven = params.index == switch.driver_kind
        path = (jnp.where(driven, thetas, o_thetas), jnp.where(driven, jnp.zeros_like(o_noise), o_noise))
        out = batch(run, keys, path)
    else:
        out = batch(lambda k: run(k, None), keys)
    eps, *seen = (out,) if observer is None else out
    eps = eps._replace(rewards=eps.rewards * eps.mask)
    return eps if observer is None else (eps, *seen)


class ChainStats(NamedTuple):
    """Per-episode sums of the fused iteration (:func:`chain_gradient_observer`):
    scores: the process's online carry; prefix (P,) the prefix score G_t =
    sum_{j<=t} g_j; grad (P,) sum_t (r_t - b_t) G_t; reward () sum of the masked
    rewards; floored () floored innovations; prev_action (A,) the masked a_{t-1};
    prev_mask () m_{t-1}; sq_diff () sum of m_t m_{t-1} |a_t - a_{t-1}|^2; pairs ()
    sum of m_t m_{t-1}."""

    scores: object
    prefix: jax.Array
    grad: jax.Array
    reward: jax.Array
    floored: jax.Array
    prev_action: jax.Array
    prev_mask: jax.Array
    sq_diff: jax.Array
    pairs: jax.Array


def chain_gradient_observer(mean, cov, params, pg, action_size: int = 1, precision=None, process: Process = CHAIN):
    """The gradient estimate (Sec. 2.1) of a process with ``online`` scores (the chain)
    as a :class:`gexplore.core.rollout.Observer` of the episodes of
    :func:`sample_episodes` (vmapped with :data:`EPISODE_AXIS`).

    Per step: the prefix-score increment g_t of the process's ``online`` scores (the
    chain: the Kalman form, or the parameter-path form below ``pg.beta_switch`` or with
    the parameter estimator), the prefix score G_t, and G_t (r_t - b_t) with the
    baseline b_t the mean of r_t over the iteration's episodes. Since sum_j g_j R_j =
    sum_t (r_t - b_t) G_t with R_j = sum_{t>=j} (r_t - b_t), the mean over episodes of
    the final ``grad`` is :func:`gexplore.pg.scores.gradient_from_scores` of those
    scores, computed in the rollout's own time loop. Its final carry is a
    :class:`ChainStats`; no per-step output. ``precision``: Sigma_theta^{-1} (P, P).
    """
    dtype = mean.dtype
    init_scores, score_step = process.online(mean, cov, params, pg.estimator, pg.beta_switch, action_size,
                                             precision)
    zero = jnp.zeros((), dtype)
    init = ChainStats(init_scores, jnp.zeros_like(mean), jnp.zeros_like(mean), zero, zero,
                      jnp.zeros((action_size,), dtype), zero, zero, zero)

    def step(c: ChainStats, row):
        sc, (g, floored) = score_step(c.scores, row)
        prefix = c.prefix + g
        r = row.rewards * row.mask
        b = jax.lax.pmean(r, EPISODE_AXIS)
        m = row.mask
        a = jnp.where(m > 0, jnp.reshape(row.actions, (-1,)), 0.0)
        both = m * c.prev_mask
        diff = a - c.prev_action
        return ChainStats(sc, prefix, c.grad + (r - b) * prefix, c.reward + r, c.floored + floored, a, m,
                          c.sq_diff + both * jnp.sum(diff * diff), c.pairs + both), None

    return Observer(init, step)


def chain_iteration_gradient(env, key, policy, beta, mean, cov, scale_tril, horizon: int, num: int,
                             pg, precision=None, process: Process = CHAIN):
    """(episodes, gradient (P,), metrics of :func:`gexplore.pg.update` from the episodes) of one
    iteration on the chain at ``beta``, the estimate computed inside the rollouts' time
    loop (:func:`chain_gradient_observer`); equal to :func:`gexplore.pg.scores.gradient_and_floor` (and
    :func:`gexplore.pg.update`'s metrics) on the same episodes."""
    A = policy.action_size
    observer = chain_gradient_observer(mean, cov, beta, pg, A, precision, process)
    episodes, stats, _ = sample_episodes(env, key, policy, beta, mean, scale_tril, horizon, num, process,
                                         observer=observer)
    steps = num * horizon
    stats_metrics = {
        "reward": jnp.sum(stats.reward) / steps,
        "return": jnp.mean(stats.reward),
        "rms_action_diff": jnp.sqrt(jnp.sum(stats.sq_diff) / jnp.maximum(jnp.sum(stats.pairs) * A, 1.0)),
        "health_innovation_floor": jnp.sum(stats.floored) / steps,
    }
    return episodes, jnp.mean(stats.grad, axis=0), stats_metrics
