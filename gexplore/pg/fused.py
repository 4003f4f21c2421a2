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

from gexplore.processes import chain as bc
from gexplore import processes as ex
from gexplore.processes import diagonal_chain as coherence
from gexplore.numerics.linalg import small_vecmat
from gexplore.pg.scores import kalman_observer
from gexplore.core.rollout import Observer, rollout

EPISODE_AXIS = "episode"   # the vmap axis of an iteration's episodes (collectives in observers)


def _is_chain(scheme) -> bool:
    return scheme is ex.beta_chain or scheme is coherence.diagonal_chain


def sample_episodes(env, key, policy, params, mean, scale_tril, horizon: int, num: int,
                    scheme: ex.ExplorationScheme = ex.beta_chain, *, chain_kind: int | None = None,
                    observer=None):
    """``num`` episodes of the one rollout (leaves (num, T, ...)), rewards after an
    episode's end (the rollout's mask) set to 0 (a no-op on envs that never end).

    Keys: ``reset_key, noise_key = split(key)``; episode i resets from
    ``split(reset_key, num)[i]``. The chain (:data:`~gexplore.processes.chain.beta_chain`, or
    the per-dimension :data:`~gexplore.processes.diagonal_chain.diagonal_chain`) takes all ``num``
    episodes' normals from ``noise_key`` in one call
    (:func:`gexplore.processes.chain.chain_normals`) and advances inside the rollout's time
    loop (:func:`gexplore.processes.chain.chain_driver`); other schemes draw their path in
    the rollout from the episode's key. ``chain_kind``: ``scheme`` is a condition set's
    :func:`~gexplore.processes.piecewise.switch_scheme` whose kind ``chain_kind`` is the chain;
    its episodes then get the chain's paths (the numbers of the plain beta grid).
    ``observer`` (:class:`gexplore.core.rollout.Observer`): run in each episode's time loop,
    vmapped over the episodes with axis name :data:`EPISODE_AXIS`; then returns
    (episodes, its final carries (num, ...), its outputs (num, T, ...)).
    """
    reset_key, noise_key = jax.random.split(key)
    keys = jax.random.split(reset_key, num)
    dtype = jnp.asarray(mean).dtype
    mean = jnp.asarray(mean, dtype)
    scale_tril = jnp.asarray(scale_tril, dtype)
    run = lambda k, path: rollout(env, k, policy, params, mean, scale_tril, horizon, scheme, keep_features=True,
                                  keep_thetas=True, path=path, observer=observer)
    batch = lambda f, *args: jax.vmap(f, axis_name=EPISODE_AXIS)(*args)
    if _is_chain(scheme):
        eps = bc.chain_normals(noise_key, mean, horizon, num)
        out = batch(lambda k, e: run(k, bc.chain_driver(e, params, mean, scale_tril)), keys, eps)
    elif chain_kind is not None:   # chain paths where the condition is the chain, else the scheme's own
        thetas = bc.chain_paths(noise_key, params.params[chain_kind], mean, scale_tril, horizon, num)

        def other(k):
            return ex.sample_scheme(jax.random.split(k)[1], scheme, params, mean, None, horizon,
                                    scale_tril=scale_tril)

        o_thetas, o_noise = jax.vmap(other)(keys)
        is_chain = params.index == chain_kind
        path = (jnp.where(is_chain, thetas, o_thetas), jnp.where(is_chain, jnp.zeros_like(o_noise), o_noise))
        out = batch(run, keys, path)
    else:
        out = batch(lambda k: run(k, None), keys)
    eps, *seen = (out,) if observer is None else out
    eps = eps._replace(rewards=eps.rewards * eps.mask)
    return eps if observer is None else (eps, *seen)


class ChainStats(NamedTuple):
    """Per-episode sums of the fused chain iteration (:func:`chain_gradient_observer`):
    kalman: the filter's carry; prev_theta (P,) theta_{t-1}; prefix (P,) the prefix
    score G_t = sum_{j<=t} g_j; grad (P,) sum_t (r_t - b_t) G_t; reward () sum of the
    masked rewards; floored () floored innovations; prev_action (A,) the masked a_{t-1};
    prev_mask () m_{t-1}; sq_diff () sum of m_t m_{t-1} |a_t - a_{t-1}|^2; pairs ()
    sum of m_t m_{t-1}; t () int32 the step."""

    kalman: object
    prev_theta: jax.Array
    prefix: jax.Array
    grad: jax.Array
    reward: jax.Array
    floored: jax.Array
    prev_action: jax.Array
    prev_mask: jax.Array
    sq_diff: jax.Array
    pairs: jax.Array
    t: jax.Array


def chain_gradient_observer(mean, cov, beta, pg, action_size: int = 1, precision=None):
    """The chain's gradient estimate (Sec. 2.1) as a :class:`gexplore.core.rollout.Observer`
    of the episodes of :func:`sample_episodes` (vmapped with :data:`EPISODE_AXIS`).

    Per step: the prefix-score increment g_t (the Kalman form of
    :func:`gexplore.pg.scores.kalman_observer`, or the parameter-path form of
    :func:`gexplore.pg.scores.prefix_scores_parameter` below ``pg.beta_switch`` or with the parameter
    estimator), the prefix score G_t, and G_t (r_t - b_t) with the baseline b_t the
    mean of r_t over the iteration's episodes. Since sum_j g_j R_j = sum_t (r_t - b_t)
    G_t with R_j = sum_{t>=j} (r_t - b_t), the mean over episodes of the final
    ``grad`` is :func:`gexplore.pg.scores.gradient_from_scores` of those scores, computed in the
    rollout's own time loop. Its final carry is a :class:`ChainStats`; no per-step
    output. ``precision``: Sigma_theta^{-1} (P, P), default inv(cov).
    """
    dtype = mean.dtype
    beta = jnp.asarray(beta, dtype)
    precision = jnp.linalg.inv(cov) if precision is None else precision
    use_param = jnp.asarray(pg.estimator == "parameter") | (beta < pg.beta_switch)
    kalman = None if pg.estimator == "parameter" else kalman_observer(mean, cov, beta, action_size)
    zero = jnp.zeros((), dtype)
    init = ChainStats(None if kalman is None else kalman.init, mean, jnp.zeros_like(mean), jnp.zeros_like(mean),
                      zero, zero, jnp.zeros((action_size,), dtype), zero, zero, zero, jnp.zeros((), jnp.int32))

    def step(c: ChainStats, row):
        theta = row.thetas
        raw = jnp.where(c.t == 0, theta - mean, (theta - (1.0 - beta) * c.prev_theta - beta * mean) / (2.0 - beta))
        g = small_vecmat(raw, precision)     # = precision raw (symmetric)
        kc, floored = c.kalman, zero
        if kalman is not None:
            kc, (g_action, fl) = kalman.step(c.kalman, row)
            g = jnp.where(use_param, g, g_action)
            floored = jnp.where(use_param, 0.0, fl.astype(dtype))
        prefix = c.prefix + g
        r = row.rewards * row.mask
        b = jax.lax.pmean(r, EPISODE_AXIS)
        m = row.mask
        a = jnp.where(m > 0, jnp.reshape(row.actions, (-1,)), 0.0)
        both = m * c.prev_mask
        diff = a - c.prev_action
        return ChainStats(kc, theta, prefix, c.grad + (r - b) * prefix, c.reward + r, c.floored + floored, a, m,
                          c.sq_diff + both * jnp.sum(diff * diff), c.pairs + both, c.t + 1), None

    return Observer(init, step)


def chain_iteration_gradient(env, key, policy, beta, mean, cov, scale_tril, horizon: int, num: int,
                             pg, precision=None):
    """(episodes, gradient (P,), metrics of :func:`gexplore.pg.update` from the episodes) of one
    iteration on the chain at ``beta``, the estimate computed inside the rollouts' time
    loop (:func:`chain_gradient_observer`); equal to :func:`gexplore.pg.scores.gradient_and_floor` (and
    :func:`gexplore.pg.update`'s metrics) on the same episodes."""
    A = policy.action_size
    observer = chain_gradient_observer(mean, cov, beta, pg, A, precision)
    episodes, stats, _ = sample_episodes(env, key, policy, beta, mean, scale_tril, horizon, num, observer=observer)
    steps = num * horizon
    stats_metrics = {
        "reward": jnp.sum(stats.reward) / steps,
        "return": jnp.mean(stats.reward),
        "rms_action_diff": jnp.sqrt(jnp.sum(stats.sq_diff) / jnp.maximum(jnp.sum(stats.pairs) * A, 1.0)),
        "health_innovation_floor": jnp.sum(stats.floored) / steps,
    }
    return episodes, jnp.mean(stats.grad, axis=0), stats_metrics
