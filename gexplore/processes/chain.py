"""The Gaussian Markov chain of Eq. 5 (Sec. 2), with f(beta)^2 = 2/beta - 1 written out::

    theta_0     ~ N(mu, Sigma)
    theta_{t+1} = (1 - beta) theta_t + beta mu + sqrt(2 beta - beta^2) chol(Sigma) eps_t

Every theta_t is marginally N(mu, Sigma) (Eq. 3) and Corr(theta_t, theta_{t+k}) =
(1 - beta)^k. beta = 1 draws fresh parameters every step (step-based exploration);
beta = 0 keeps one draw for the episode (episode-based). beta is traced, so a grid
over beta is a ``jax.vmap``.

Two samplers of the same law: :data:`beta_chain` (``init``/``step``, drawing each
step's normal from its own key) and, for a batch of episodes, one normal draw
advanced in the rollout's loop (:func:`chain_normals`, :func:`chain_driver`, a
:class:`~gexplore.processes.base.PathDriver`; another random stream, no random-number
generation inside the time loop). Shapes: T steps, d = P parameters.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.numerics.linalg import small_matvec
from gexplore.processes.base import ExplorationScheme, PathDriver, check_beta, sample_scheme, times_factor


class ChainState(NamedTuple):
    """State of the chain: ``theta`` (dim,), the parameters in force at this step."""

    theta: jax.Array



def chain_init(key: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array) -> ChainState:
    """theta_0 ~ N(mean, L L^T). ``beta`` is unused but kept for a uniform signature.

    ``scale_tril``: (d, d) the lower factor L, or (d,) its diagonal when L is diagonal.
    """
    del beta
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    return ChainState(theta=mean + times_factor(scale_tril, eps))


def chain_step(
    key: jax.Array, state: ChainState, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array
) -> ChainState:
    """One transition of Eq. 5: theta' = (1-b) theta + b mu + sqrt(2b - b^2) L eps.

    ``scale_tril`` as in :func:`chain_init`.
    """
    beta = jnp.asarray(beta, mean.dtype)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    scale = jnp.sqrt(jnp.maximum(2.0 * beta - beta**2, 0.0))
    theta = (1.0 - beta) * state.theta + beta * mean + scale * times_factor(scale_tril, eps)
    return ChainState(theta=theta)


beta_chain = ExplorationScheme(init=chain_init, step=chain_step)


def sample_path(
    key: jax.Array, beta: jax.Array, mean: jax.Array, cov: jax.Array | None, num_steps: int, *,
    scale_tril: jax.Array | None = None,
) -> jax.Array:
    """One parameter path theta_0 ... theta_{T-1} of the chain of Eq. 5.

    Args:
      key: PRNG key.
      beta: coherence in [0, 1] (scalar, may be traced).
      mean: (dim,) the mean mu.
      cov: (dim, dim) the marginal covariance Sigma (Lambda^{-1} in the paper); may be
        None when ``scale_tril`` is given.
      num_steps: T, static.
      scale_tril: optional factor of Sigma: (dim, dim) lower Cholesky factor, or (dim,)
        the square root of a diagonal Sigma.

    Returns:
      (num_steps, dim) array; row t is theta_t. :func:`sample_scheme` with
      :data:`beta_chain` (the same draws).
    """
    check_beta(beta)
    return sample_scheme(key, beta_chain, beta, mean, cov, num_steps, scale_tril=scale_tril)[0]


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


def chain_driver(eps: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array) -> PathDriver:
    """The chain of Eq. 5 driven by given standard normals ``eps`` (T, d), in whitened
    form: z_0 = eps_0, z_t = (1 - beta) z_{t-1} + sqrt(2 beta - beta^2) eps_t,
    theta_t = mu + L z_t (in exact arithmetic :func:`gexplore.processes.chain.chain_step`'s recursion on the
    same normals), as a :class:`PathDriver` (noise 0).

    ``beta`` () or (d,) (one coherence per whitened dimension, as
    :data:`gexplore.processes.diagonal_chain.diagonal_chain`), each in [0, 1]; ``mean`` (d,);
    ``scale_tril`` L (d, d) or its diagonal (d,).
    """
    b = jnp.broadcast_to(jnp.asarray(beta, mean.dtype), mean.shape)
    keep, scale = 1.0 - b, jnp.sqrt(jnp.maximum(2.0 * b - b * b, 0.0))

    def times_factor(z):
        return scale_tril * z if scale_tril.ndim == 1 else small_matvec(scale_tril, z)

    def step(z, t):
        # eps is indexed here, not scanned over: under vmap its time axis is not the
        # leading one, and a scan over it would first transpose the whole batch
        e = jax.lax.dynamic_index_in_dim(eps, t, 0, keepdims=False)
        first = t == 0
        z = jnp.where(first, 0.0, keep) * z + jnp.where(first, 1.0, scale) * e
        return z, mean + times_factor(z), jnp.zeros((), mean.dtype)

    return PathDriver(jnp.zeros_like(mean), step, jnp.arange(eps.shape[0]))


def chain_path_from_normals(eps: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array) -> jax.Array:
    """The path theta_0..theta_{T-1} (T, d) of :func:`chain_driver` on ``eps`` (T, d)."""
    driver = chain_driver(eps, beta, mean, scale_tril)

    def body(z, x):
        z, theta, _ = driver.step(z, x)
        return z, theta

    return jax.lax.scan(body, driver.init, driver.xs)[1]


def chain_normals(key: jax.Array, mean: jax.Array, num_steps: int, num: int) -> jax.Array:
    """The standard normals (num, T, d) that drive ``num`` chain paths: one random call
    for the whole batch, ``jax.random.normal(key, (num, T, d))``."""
    return jax.random.normal(key, (num, num_steps) + mean.shape, mean.dtype)


def chain_paths(key: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array, num_steps: int,
                num: int) -> jax.Array:
    """``num`` independent paths (num, T, d) of the chain of Eq. 5 from one draw of
    num x T x d standard normals (:func:`chain_path_from_normals`).

    The same law as ``num`` calls of :func:`gexplore.processes.chain.sample_path`, but another random stream:
    one random call for the whole batch instead of one key per step, which keeps the
    random-number generation out of the time loop (the policy gradient's episodes).
    """
    check_beta(beta)
    eps = chain_normals(key, mean, num_steps, num)
    return jax.vmap(lambda e: chain_path_from_normals(e, beta, mean, scale_tril))(eps)
