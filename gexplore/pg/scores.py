"""The policy gradient's estimator (Sec. 2.1): scores of any process, returns to go.

The prefix-score increments of a batch of episodes come from the exploration process
(:attr:`gexplore.processes.base.Process.scores`, looked up by name in
:mod:`gexplore.processes.table`); this module turns them into the gradient: returns
to go against a per-step baseline (the mean reward of the iteration's episodes at
each step). Derivations are in ``docs/PG.md``; :mod:`gexplore.pg` offers these names.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gexplore.core.rollout import Rollouts
from gexplore.processes.chain import episode_scores_and_floor
from gexplore.processes.table import get_process


def scheme_scores(
    scheme, episodes: Rollouts, mean: jax.Array, cov: jax.Array, params,
    estimator: str = "action", beta_switch: float = 1e-6, *,
    precision: jax.Array | None = None, constants=None,
) -> jax.Array:
    """Prefix-score increments (E, T, d) of a batch of episodes under ``scheme`` (a
    process or its name).

    ``episodes`` holds arrays with a leading (E,) axis; ``params`` is the process's
    parameter pytree (the chain: beta). ``estimator``/``beta_switch`` choose between
    a process's action and parameter-path forms. Optional constants computed outside
    the program: ``precision`` (d, d) = Sigma_theta^{-1} for the parameter-path forms,
    ``constants`` what the process's ``constants`` gives (colored noise: its whitener
    (T, T)). Without them the linear algebra runs in the program. The condition grid
    passes them: on XLA's CPU backend, batched LAPACK calls in branches that run
    concurrently can wait on each other's thread-pool work forever (seen with jax
    0.10.2 on 2 cores), and a switch over processes has such branches.
    """
    return scheme_scores_and_floor(scheme, episodes, mean, cov, params, estimator, beta_switch,
                                   precision=precision, constants=constants)[0]


def scheme_scores_and_floor(
    scheme, episodes: Rollouts, mean: jax.Array, cov: jax.Array, params,
    estimator: str = "action", beta_switch: float = 1e-6, *,
    precision: jax.Array | None = None, constants=None,
) -> tuple[jax.Array, jax.Array]:
    """(:func:`scheme_scores` (E, T, d), the fraction () of (episode, step) Kalman
    innovations whose variance was floored; 0 for forms without a filter)."""
    return get_process(scheme).scores(episodes, mean, cov, params, estimator, beta_switch, precision, constants)


def uses_parameter_scores(scheme, params, estimator: str = "action", beta_switch: float = 1e-6) -> jax.Array:
    """() bool: whether :func:`scheme_scores` used a parameter-path form (the process's
    ``uses_parameter_scores``; never for action noise)."""
    return get_process(scheme).uses_parameter_scores(params, estimator, beta_switch)


# ----------------------------------------------------------------------- estimator


def returns_to_go(rewards: jax.Array, baseline: jax.Array) -> jax.Array:
    """R_j = sum_{t>=j} (r_t - b_t); ``rewards`` (..., T), ``baseline`` (T,) -> (..., T)."""
    adv = rewards - baseline
    return jnp.flip(jnp.cumsum(jnp.flip(adv, -1), -1), -1)


def gradient(
    episodes: Rollouts, mean: jax.Array, cov: jax.Array, beta: jax.Array,
    estimator: str = "action", beta_switch: float = 1e-6, precision: jax.Array | None = None,
) -> jax.Array:
    """The generalized policy gradient (Sec. 2.1) of the chain from a batch of episodes.

    ``episodes`` holds arrays with a leading (E,) axis. Baseline b_t = mean over the E
    episodes of r_t. Returns (d,): mean over episodes of sum_j g_j R_j. ``precision``
    (d, d), if given, is Sigma_theta^{-1} (saves a solve per episode).
    """
    return gradient_and_floor(episodes, mean, cov, beta, estimator, beta_switch, precision)[0]


def gradient_and_floor(
    episodes: Rollouts, mean: jax.Array, cov: jax.Array, beta: jax.Array,
    estimator: str = "action", beta_switch: float = 1e-6, precision: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(:func:`gradient` (d,), the fraction () of the batch's (episode, step) Kalman
    innovations whose variance was floored; the ``health_innovation_floor`` metric)."""
    scores, floor = jax.vmap(
        lambda ep: episode_scores_and_floor(ep, mean, cov, beta, estimator, beta_switch, precision))(episodes)
    return gradient_from_scores(scores, episodes.rewards), jnp.mean(floor)


def gradient_from_scores(scores: jax.Array, rewards: jax.Array) -> jax.Array:
    """mean_e sum_j g_ej R_ej (d,) from scores (E, T, d) and rewards (E, T), with the
    per-step baseline b_t = mean_e r_et and R_ej = sum_{t>=j} (r_et - b_t)."""
    baseline = jnp.mean(rewards, axis=0)
    R = returns_to_go(rewards, baseline)
    return jnp.mean(jnp.sum(scores * R[..., None], axis=-2), axis=0)


def scheme_gradient(
    scheme, episodes: Rollouts, mean: jax.Array, cov: jax.Array, params,
    estimator: str = "action", beta_switch: float = 1e-6,
) -> jax.Array:
    """The policy gradient (d,) of Sec. 2.1 for any process (``gradient`` for the chain)."""
    return gradient_from_scores(scheme_scores(scheme, episodes, mean, cov, params, estimator, beta_switch),
                                episodes.rewards)
