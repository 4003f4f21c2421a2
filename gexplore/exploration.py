"""Exploration in parameter space: the Gaussian Markov chain of Eq. 5.

The chain (Sec. 2, Eq. 5, with f(beta)^2 = 2/beta - 1 written out)::

    theta_0     ~ N(mu, Sigma)
    theta_{t+1} = (1 - beta) theta_t + beta mu + sqrt(2 beta - beta^2) chol(Sigma) eps_t

keeps every theta_t marginally N(mu, Sigma) (Eq. 3) and gives
Corr(theta_t, theta_{t+k}) = (1 - beta)^k. beta = 1 draws fresh parameters every step
(step-based exploration); beta = 0 keeps one draw for the episode (episode-based).

The scheme follows optax's shape: a NamedTuple of two pure functions, ``init`` and
``step``, over an explicit state pytree; beta is a traced value, so a grid over beta
is a ``jax.vmap``. Values of beta outside [0, 1] are an error where they can be checked
(concrete inputs), never clipped.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np


class ChainState(NamedTuple):
    """State of the chain: ``theta`` (dim,), the parameters in force at this step."""

    theta: jax.Array


class ExplorationScheme(NamedTuple):
    """A parameter-exploration process with an optax-like pair of pure functions.

    ``init(key, beta, mean, cov) -> state`` draws theta_0; ``step(key, state, beta,
    mean, cov) -> state`` draws theta_{t+1} given theta_t. ``mean`` is (dim,), ``cov``
    is (dim, dim) and positive definite, ``beta`` a scalar in [0, 1].
    """

    init: Callable[..., ChainState]
    step: Callable[..., ChainState]


def check_beta(beta, name: str = "beta") -> None:
    """Raises ``ValueError`` naming ``name`` if a concrete beta lies outside [0, 1].

    Traced values cannot be inspected and pass through; the sweep validates its grid
    before tracing.
    """
    try:
        values = np.asarray(beta, dtype=float)
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return
    if not np.all(np.isfinite(values)) or np.any(values < 0.0) or np.any(values > 1.0):
        raise ValueError(f"{name} must lie in [0, 1] (coherence of Eq. 5), got {values.tolist()}")


def _chol(cov: jax.Array) -> jax.Array:
    return jnp.linalg.cholesky(cov)


def chain_init(key: jax.Array, beta: jax.Array, mean: jax.Array, cov: jax.Array) -> ChainState:
    """theta_0 ~ N(mean, cov). ``beta`` is unused but kept for a uniform signature."""
    del beta
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    return ChainState(theta=mean + _chol(cov) @ eps)


def chain_step(
    key: jax.Array, state: ChainState, beta: jax.Array, mean: jax.Array, cov: jax.Array
) -> ChainState:
    """One transition of Eq. 5: theta' = (1-b) theta + b mu + sqrt(2b - b^2) L eps."""
    beta = jnp.asarray(beta, mean.dtype)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    scale = jnp.sqrt(jnp.maximum(2.0 * beta - beta**2, 0.0))
    theta = (1.0 - beta) * state.theta + beta * mean + scale * (_chol(cov) @ eps)
    return ChainState(theta=theta)


beta_chain = ExplorationScheme(init=chain_init, step=chain_step)


def sample_path(
    key: jax.Array, beta: jax.Array, mean: jax.Array, cov: jax.Array, num_steps: int
) -> jax.Array:
    """One parameter path theta_0 ... theta_{T-1} of the chain of Eq. 5.

    Args:
      key: PRNG key.
      beta: coherence in [0, 1] (scalar, may be traced).
      mean: (dim,) the mean mu.
      cov: (dim, dim) the marginal covariance Sigma (Lambda^{-1} in the paper).
      num_steps: T, static.

    Returns:
      (num_steps, dim) array; row t is theta_t.
    """
    check_beta(beta)
    mean = jnp.asarray(mean)
    cov = jnp.asarray(cov, mean.dtype)
    chex.assert_rank(mean, 1)
    chex.assert_shape(cov, (mean.shape[0], mean.shape[0]))
    init_key, step_key = jax.random.split(key)
    state = chain_init(init_key, beta, mean, cov)

    def body(state, k):
        return chain_step(k, state, beta, mean, cov), state.theta

    _, path = jax.lax.scan(body, state, jax.random.split(step_key, num_steps))
    return path


def correlation_matrix(beta: jax.Array, num_steps: int) -> jax.Array:
    """The temporal correlation E of the chain: E_jk = (1 - beta)^|j-k| (Eq. 16).

    Args:
      beta: coherence in [0, 1] (scalar, may be traced).
      num_steps: T, static.

    Returns:
      (T, T) symmetric matrix with unit diagonal (also at beta = 1, where 0^0 = 1).
    """
    check_beta(beta)
    t = jnp.arange(num_steps)
    lag = jnp.abs(t[:, None] - t[None, :])
    base = 1.0 - jnp.asarray(beta, jnp.result_type(float))
    return jnp.where(lag == 0, 1.0, base ** lag.astype(base.dtype))
