"""The policy gradient's evaluation episodes and its observation normalisation.

Evaluation (``pg.eval_episodes`` = N > 0): each iteration also runs N episodes of the
mean policy, theta_t = mu for every t and no action noise (a_t = phi(s_t)^T M), at the
mean mu the iteration's exploring episodes used, before its update. They never enter
the gradient; their metrics are ``eval_reward`` (mean reward per step of the (N, T)
rewards, steps after an episode's end counting 0, as the PG's ``reward``) and
``eval_return`` (mean episode return). Their keys come from
:func:`gexplore.core.rollout.evaluation_key` of the iteration's sampling key, so that
the exploring episodes draw the same numbers with or without them.

Normalisation (``pg.obs_norm``): the policy's features are phi((s - m) / max(sd,
floor)), m (ds,) and sd^2 (ds,) the running mean and variance of every observation of
the earlier iterations' exploring episodes (weighted by their mask;
:mod:`gexplore.core.obs_stats`, Augmented Random Search V2, Mania et al. 2018), m = 0
and sd = 1 before any; the floor is ``pg.obs_std_floor`` (counted:
``health_obs_std_floor``, the fraction of the ds entries floored). Within an
iteration the features are a fixed function of s, so the scores of the episodes'
features are those of the exact likelihood; mu is in the normalised coordinates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gexplore.core.obs_stats import ObsStats, normaliser
from gexplore.core.policies import LinearPolicy
from gexplore.core.rollout import Rollouts, evaluation_key, evaluation_metrics, rollout

__all__ = ["mean_policy_episodes", "evaluate", "normalised_policy"]


def mean_policy_episodes(env, key: jax.Array, policy: LinearPolicy, mean: jax.Array, horizon: int,
                         num: int) -> Rollouts:
    """``num`` episodes (leaves (num, T, ...)) of the mean policy theta_t = ``mean`` (P,)
    with no action noise, episode i reset from ``split(key, num)[i]``; rewards after an
    episode's end (its mask) set to 0. Features and parameters are not kept."""
    dtype = mean.dtype
    path = (jnp.broadcast_to(mean, (horizon,) + mean.shape), jnp.zeros((horizon, policy.action_size), dtype))

    def one(k):
        return rollout(env, k, policy, None, mean, jnp.zeros_like(mean), horizon, path=path, keep_features=False,
                       keep_thetas=False)

    episodes = jax.vmap(one)(jax.random.split(key, num))
    return episodes._replace(rewards=episodes.rewards * episodes.mask)


def evaluate(env, sample_key: jax.Array, policy: LinearPolicy, mean: jax.Array, horizon: int, num: int) -> dict:
    """The :func:`~gexplore.core.rollout.evaluation_metrics` of ``num``
    :func:`mean_policy_episodes` at ``mean`` (P,), reset from
    :func:`~gexplore.core.rollout.evaluation_key` of the iteration's ``sample_key``."""
    episodes = mean_policy_episodes(env, evaluation_key(sample_key), policy, mean, horizon, num)
    return evaluation_metrics(episodes.rewards, episodes.mask)


def normalised_policy(policy: LinearPolicy, stats: ObsStats, std_floor: float) -> tuple[LinearPolicy, jax.Array]:
    """(``policy`` with features phi((s - m) / sd), floored (ds,) bool) for the
    statistics ``stats``: m and sd = max(sd, ``std_floor``) of
    :func:`gexplore.core.obs_stats.normaliser` (0 and 1 before any observation),
    ``floored`` where the floor acted."""
    m, sd, floored = normaliser(stats, std_floor)
    features = policy.features
    return policy._replace(features=lambda s: features((s - m) / sd)), floored
