"""Batched rollouts: env x linear policy x parameter exploration, one ``lax.scan``.

A rollout runs ``horizon`` steps of a brax ``Env`` under the linear policy
a_t = f(s_t)^T theta_t (Sec. 2.1; f = identity on the point mass), with theta_t drawn
from an :class:`~gexplore.exploration.ExplorationScheme` (the beta chain of Eq. 5 by
default). Action-space schemes (white, coherent, OU, colored noise) keep theta_t = mu
and add their noise: a_t = f(s_t)^T mu + n_t. Shapes below: T = horizon, d = number
of policy features.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from gexplore.exploration import ExplorationScheme, action_offset, beta_chain


class Episode(NamedTuple):
    """One episode. ``obs`` (T, ds): s_t, the state the action a_t is taken in;
    ``features`` (T, d): f(s_t); ``actions`` (T,); ``rewards`` (T,): r_t returned by
    ``env.step(s_t, a_t)``; ``thetas`` (T, d): the parameters theta_t that chose a_t."""

    obs: jax.Array
    features: jax.Array
    actions: jax.Array
    rewards: jax.Array
    thetas: jax.Array


def rollout(
    env,
    key: jax.Array,
    beta: jax.Array,
    mean: jax.Array,
    cov: jax.Array,
    horizon: int,
    feature_fn: Callable[[jax.Array], jax.Array] = lambda s: s,
    scheme: ExplorationScheme = beta_chain,
    scale_tril: jax.Array | None = None,
) -> Episode:
    """One episode of ``horizon`` steps; pure, so ``jax.vmap`` over keys gives a batch.

    Args:
      env: a brax ``Env`` with a scalar action (``action_size == 1``).
      key: PRNG key of the episode (initial state and exploration noise).
      beta: coherence in [0, 1] for the beta chain; for another ``scheme``, its
        parameter pytree (e.g. ``PiecewiseParams(n=5)``), passed to init/step as is.
      mean: (d,) mean mu of the parameter distribution.
      cov: (d, d) its covariance Sigma_theta.
      horizon: T, static.
      feature_fn: f, maps an observation (ds,) to policy features (d,).
      scheme: the exploration process producing theta_t.
      scale_tril: optional (d, d) lower Cholesky factor of ``cov``; pass it when
        ``cov`` is a constant so the factorisation is done once, outside the program.
    """
    reset_key, theta_key, step_key = jax.random.split(key, 3)
    env_state = env.reset(reset_key)
    scale_tril = jnp.linalg.cholesky(cov) if scale_tril is None else scale_tril
    chain = scheme.init(theta_key, beta, mean, scale_tril)

    def body(carry, k):
        env_state, chain = carry
        f = feature_fn(env_state.obs)
        action = f @ chain.theta
        noise = action_offset(chain)
        if noise is not None:  # static: the state type decides
            action = action + noise
        next_state = env.step(env_state, action[None])
        step = Episode(env_state.obs, f, action, next_state.reward, chain.theta)
        return (next_state, scheme.step(k, chain, beta, mean, scale_tril)), step

    _, episode = jax.lax.scan(body, (env_state, chain), jax.random.split(step_key, horizon))
    return episode
