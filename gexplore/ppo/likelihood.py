"""Log-densities of an episode's actions under the PPO policy (the ratio's terms).

One episode: ``z`` (T, F) the actor's last hidden layer z(s_t) (gradient stopped by
the caller), ``resid`` (T, A) = a_t - mu_w(s_t), ``log_std`` as in
:mod:`gexplore.ppo.exploration`. Every function returns (log p_t (T,), floored (T,)):
the log-density of step t's action (summed over the A outputs) and where the Kalman
filter floored an innovation variance (:func:`gexplore.numerics.kalman.kalman_observe`).

``"exact"``: log p(a_t | a_0..a_{t-1}, s_0..s_t), so that sum_t log p_t is the joint
log-density of the episode's actions.

* chain: per output k, a_tk - mu_k(s_t) = z_t^T theta_tk (+ v_tk, v ~ N(0, base_std^2))
  with theta_k following Eq. 5 around 0 with Sigma_k = diag(sigma_k^2): the chain's
  Kalman filter (:func:`gexplore.numerics.kalman.chain_filter`) with z_t as its
  observation row gives log N(e_t; 0, S_t), e_t the innovation and S_t its variance.
* piecewise: the same filter with the coherence of each step's transition 1 where a
  block starts (t + 1 a multiple of n) and 0 inside a block.
* colored: resid_k = sigma_k x_k, x ~ N(0, K) (K the colored correlation, T x T): with
  W = chol(K)^{-1} (computed once on the host), w = W resid_k / sigma_k,
  log p_t = log N(w_t; 0, 1) + log W_tt - log sigma_k.

``"marginal"``: log p(a_t | s_t), the per-step marginal: N(0, z_t^T Sigma_k z_t
(+ base_std^2)) per output in parameter space (gSDE's density), N(0, sigma_k^2) for
action noise. White noise's steps are independent, so both forms are one.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from gexplore.numerics.kalman import chain_filter, chain_filter_step, filter_over_outputs
from gexplore.processes.action_noise import COLORED, noise_whitener
from gexplore.ppo.config import PARAMETER_SPACE, PPOConfig

__all__ = ["colored_whitener", "episode_log_prob", "marginal_variance", "step_entropy"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def colored_whitener(ppo: PPOConfig, horizon: int) -> np.ndarray | None:
    """W = chol(K)^{-1} (T, T), float64, of the colored noise's correlation at
    ``ppo.color_exponent`` (None for the other schemes): a constant of the run."""
    if ppo.exploration != "colored":
        return None
    return noise_whitener(COLORED, {"noise_std": 1.0, "color_exponent": ppo.color_exponent}, horizon)


def marginal_variance(ppo: PPOConfig, z: jax.Array, log_std: jax.Array, action_size: int) -> jax.Array:
    """(T, A) variance of each action given its state: z_t^T diag(sigma_k^2) z_t
    (+ base_std^2) in parameter space, sigma_k^2 for action noise."""
    var = jnp.exp(2.0 * log_std)
    if ppo.exploration in PARAMETER_SPACE:
        return (z**2) @ var.reshape(action_size, -1).T + ppo.base_std**2
    return jnp.broadcast_to(var, (z.shape[0], action_size))


def step_entropy(ppo: PPOConfig, z: jax.Array, log_std: jax.Array, action_size: int) -> jax.Array:
    """(T,) entropy of each step's marginal action density (summed over outputs)."""
    var = marginal_variance(ppo, z, log_std, action_size)
    return jnp.sum(0.5 * (jnp.log(var) + _LOG_2PI + 1.0), axis=-1)


def _gaussian(resid, var):
    return jnp.sum(-0.5 * (_LOG_2PI + jnp.log(var) + resid**2 / var), axis=-1)


def _piecewise_filter(features, actions, mean, cov, n, noise=None):
    """The chain's filter of one output with the coherence of step t's transition 1 where
    t + 1 starts a block of n steps and 0 inside a block: (g, logp, floored) (T, ...)."""
    T = features.shape[0]
    dtype = features.dtype
    starts = (jnp.mod(jnp.arange(1, T + 1), jnp.asarray(n, jnp.int32)) == 0).astype(dtype)
    init, _ = chain_filter_step(mean, cov, jnp.ones((), dtype), noise)

    def step(carry, inputs):
        s, a, fresh = inputs
        _, advance = chain_filter_step(mean, cov, fresh, noise)
        return advance(carry, (s, a))

    _, (g, logp, floored) = jax.lax.scan(step, init, (features, actions, starts))
    return g, logp, floored


def episode_log_prob(ppo: PPOConfig, z: jax.Array, resid: jax.Array, log_std: jax.Array, beta,
                     whitener: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """(log p_t (T,), floored (T,) bool) of one episode under ``ppo.exploration`` and
    ``ppo.likelihood`` (module docstring). ``z`` (T, F), ``resid`` (T, A), ``log_std``
    (P,) or (A,), ``beta`` () the chain's coherence, ``whitener`` (T, T) for colored
    noise's exact form (:func:`colored_whitener`). Differentiable in ``resid`` and
    ``log_std``."""
    T, A = resid.shape
    dtype = resid.dtype
    no_floor = jnp.zeros((T,), bool)
    exact = ppo.likelihood == "exact"
    if ppo.exploration == "white" or not exact:
        return _gaussian(resid, marginal_variance(ppo, z, log_std, A)), no_floor
    if ppo.exploration == "colored":
        W = jnp.asarray(whitener, dtype)
        sigma_log = log_std
        w = (W @ resid) * jnp.exp(-sigma_log)
        logp = -0.5 * (_LOG_2PI + w**2) + jnp.log(jnp.diagonal(W))[:, None] - sigma_log
        return jnp.sum(logp, axis=-1), no_floor
    P = log_std.shape[0]
    cov = jnp.diag(jnp.exp(2.0 * log_std))
    noise = jnp.asarray(ppo.base_std**2, dtype) if ppo.base_std > 0 else None
    if ppo.exploration == "chain":
        one = functools.partial(chain_filter, noise=noise)
        _, logp, floored = filter_over_outputs(one, z, resid, jnp.zeros((P,), dtype), cov, beta)
    else:
        one = functools.partial(_piecewise_filter, noise=noise)
        _, logp, floored = filter_over_outputs(one, z, resid, jnp.zeros((P,), dtype), cov, ppo.block_length)
    return logp, floored
