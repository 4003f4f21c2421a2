"""ES over all weights with the beta chain: the episodes' noise paths and the gradient.

Exploration (Eq. 5 over the P weights of the network, Sigma_theta = sigma^2 I)::

    theta_0 = mu + sigma eps_0,   theta_t = (1 - beta) theta_{t-1} + beta mu + sqrt(2 beta - beta^2) sigma eps_t,

drawn step by step inside the rollout by the chain's own sampler
(:data:`gexplore.processes.chain.beta_chain`, one PRNG key per step, the keys of
:func:`gexplore.processes.base.sample_scheme`), so no (T, P) path is ever stored.
beta = 0 keeps theta_0 for the whole episode (the episode noise of ES / ARS); beta = 1
draws fresh weights every step. An antithetic pair shares its keys and mirrors the
whole path about mu, theta^-_t = 2 mu - theta^+_t (the chain driven by -eps).

Gradient (the parameter-path score of Sec. 2.1's likelihood ratio; docs/PG.md), with
the score increments of :func:`gexplore.processes.chain.online_scores`::

    g_0 = Sigma^{-1} (theta_0 - mu) = eps_0 / sigma,
    g_t = Sigma^{-1} (theta_t - (1 - beta) theta_{t-1} - beta mu) / (2 - beta)
        = sqrt(beta / (2 - beta)) eps_t / sigma,                                  t >= 1,
    grad J ~ (1 / E) sum_i sum_t w_it g_it.

The weights w (E, T) are the shaped returns (:mod:`gexplore.es.shaping`): with
``credit = "causal"`` w_it = u_t(R_.t)_i, the shaped return to go R_it = sum_{t'>=t} r_it'
(the policy gradient's causality: theta_t acts on rewards from t on), with
``"episode"`` w_it = u(R_.0)_i for every t (the score of the whole path times the
episode's shaped return). Steps after an episode's end (the rollout's mask) weigh 0.
At beta = 0 only g_0 is non-zero and both give the textbook estimate
sum_i u_i eps_i / (E sigma) (Salimans et al. 2017, with antithetic pairs).

The gradient pass regenerates each episode's path from its keys in a second scan over
the T steps (memory O(E P), not O(E T P)), since w needs the rewards of the whole
episode. Shapes: E episodes, T = horizon, P weights.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.processes.base import PathDriver
from gexplore.processes.chain import beta_chain, online_scores
from gexplore.es.shaping import shaped


class PathRow(NamedTuple):
    """One step's parameters, as :func:`gexplore.processes.chain.online_scores` reads them."""

    thetas: jax.Array


def episode_keys(key: jax.Array, num_episodes: int, antithetic: bool) -> tuple[jax.Array, jax.Array]:
    """(keys (E, 2), signs (E,)): each episode's key (its reset and, through
    :func:`path_key`, its noise path) and the sign of its noise. Antithetic: episodes
    2k and 2k + 1 share key k and have signs +1, -1; else E keys, all +1."""
    if antithetic:
        pairs = jax.random.split(key, num_episodes // 2)
        keys = jnp.repeat(pairs, 2, axis=0)
        signs = jnp.tile(jnp.asarray([1.0, -1.0]), num_episodes // 2)
        return keys, signs
    return jax.random.split(key, num_episodes), jnp.ones((num_episodes,))


def path_key(key: jax.Array) -> jax.Array:
    """The key of an episode's noise path: the one :func:`gexplore.core.rollout.rollout`
    would draw its own path from (``split(key)[1]``; its reset uses ``split(key)[0]``)."""
    return jax.random.split(key)[1]


def chain_path_driver(key: jax.Array, beta, mean: jax.Array, scale: jax.Array, horizon: int,
                      sign=1.0) -> PathDriver:
    """The chain of Eq. 5 as a :class:`~gexplore.processes.base.PathDriver` that draws
    step t's normal from its own key inside the time loop.

    The keys are :func:`gexplore.processes.base.sample_scheme`'s (``init_key, step_key =
    split(key)``, step t ``split(step_key, T)[t]``), so with ``sign = 1`` the path is
    the one ``sample_scheme(key, beta_chain, ...)`` gives; with ``sign = -1`` it is
    mirrored, theta_t = 2 mu - theta^+_t. ``mean`` mu (P,), ``scale`` (P,) the square
    roots of a diagonal Sigma_theta (sigma for every weight), ``beta`` () in [0, 1].
    """
    state, keys = path_start(key, beta, mean, scale, horizon)
    return PathDriver(state, path_step(beta, mean, scale, sign), keys)


def path_start(key: jax.Array, beta, mean: jax.Array, scale: jax.Array, horizon: int):
    """(the chain's state at step 0, the T step keys) of :func:`chain_path_driver`."""
    init_key, step_key = jax.random.split(key)
    return beta_chain.init(init_key, beta, mean, scale), jax.random.split(step_key, horizon)


def path_step(beta, mean: jax.Array, scale: jax.Array, sign=1.0):
    """``step(state, key) -> (state, theta_t (P,), 0)`` of :func:`chain_path_driver`:
    emits the parameters in force (mirrored where ``sign`` < 0), then advances the
    chain with :data:`gexplore.processes.chain.beta_chain`."""
    mirrored = jnp.asarray(sign) < 0

    def step(state, k):
        theta = jnp.where(mirrored, 2.0 * mean - state.theta, state.theta)
        return beta_chain.step(k, state, beta, mean, scale), theta, jnp.zeros((), mean.dtype)

    return step


def returns_to_go(rewards: jax.Array) -> jax.Array:
    """R_t = sum_{t'>=t} r_t'; (..., T) -> (..., T)."""
    return jnp.flip(jnp.cumsum(jnp.flip(rewards, -1), -1), -1)


def credit_weights(rewards: jax.Array, mask: jax.Array, shaping: str, credit: str) -> jax.Array:
    """w (E, T) of the module docstring from ``rewards`` and ``mask`` (E, T): rewards
    after an episode's end count 0 and its steps after the end weigh 0."""
    alive = (mask > 0).astype(rewards.dtype)
    togo = returns_to_go(rewards * alive)
    if credit == "causal":
        w = shaped(togo, shaping)
    elif credit == "episode":
        w = jnp.broadcast_to(shaped(togo[:, 0], shaping)[:, None], togo.shape)
    else:
        raise ValueError(f"es.credit must be 'causal' or 'episode', got {credit!r}")
    return w * alive


def path_gradient(keys: jax.Array, signs: jax.Array, beta, mean: jax.Array, sigma, weights: jax.Array,
                  horizon: int) -> jax.Array:
    """grad J (P,) = (1 / E) sum_i sum_t w_it g_it (module docstring), the paths
    regenerated from ``keys`` (E, 2) through :func:`path_key` and ``signs`` (E,), the
    increments g_it by :func:`gexplore.processes.chain.online_scores` (parameter-path
    form, precision sigma^-2), ``weights`` w (E, T)."""
    dtype = mean.dtype
    sigma = jnp.asarray(sigma, dtype)
    scale = jnp.full(mean.shape, sigma, dtype)
    chains, step_keys = jax.vmap(lambda k: path_start(path_key(k), beta, mean, scale, horizon))(keys)
    score_init, score_step = online_scores(mean, None, beta, "parameter", 0.0, precision=1.0 / sigma**2)
    E = keys.shape[0]
    scores0 = jax.tree.map(lambda x: jnp.broadcast_to(x, (E,) + jnp.shape(x)), score_init)

    def one(chain, scores, k, sign):
        chain, theta, _ = path_step(beta, mean, scale, sign)(chain, k)
        scores, (g, _) = score_step(scores, PathRow(theta))
        return chain, scores, g

    def body(carry, x):
        chain, scores, grad = carry
        k, w = x
        chain, scores, g = jax.vmap(one)(chain, scores, k, signs)
        return (chain, scores, grad + w @ g), None

    xs = (jnp.swapaxes(step_keys, 0, 1), jnp.swapaxes(weights, 0, 1).astype(dtype))
    (_, _, grad), _ = jax.lax.scan(body, (chains, scores0, jnp.zeros_like(mean)), xs)
    return grad / E
