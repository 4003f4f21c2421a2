"""The chain of Eq. 5 for a batch of episodes: one normal draw, advanced in the rollout's loop.

The policy gradient draws the standard normals of all episodes of an iteration in one
call (:func:`chain_normals`) and advances the chain from them inside the rollout's
time loop (:func:`chain_driver`, a :class:`gexplore.rollout.PathDriver`): the same law as
:func:`gexplore.exploration.sample_path`, another random stream, and no random-number
generation inside the time loop. Shapes: T steps, d = P parameters.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gexplore import exploration as ex
from gexplore.linalg import small_matvec
from gexplore.rollout import PathDriver


def chain_driver(eps: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array) -> PathDriver:
    """The chain of Eq. 5 driven by given standard normals ``eps`` (T, d), in whitened
    form: z_0 = eps_0, z_t = (1 - beta) z_{t-1} + sqrt(2 beta - beta^2) eps_t,
    theta_t = mu + L z_t (in exact arithmetic :func:`gexplore.exploration.chain_step`'s recursion on the
    same normals), as a :class:`PathDriver` (noise 0).

    ``beta`` () or (d,) (one coherence per whitened dimension, as
    :data:`gexplore.coherence.diagonal_chain`), each in [0, 1]; ``mean`` (d,);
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

    The same law as ``num`` calls of :func:`gexplore.exploration.sample_path`, but another random stream:
    one random call for the whole batch instead of one key per step, which keeps the
    random-number generation out of the time loop (the policy gradient's episodes).
    """
    ex.check_beta(beta)
    eps = chain_normals(key, mean, num_steps, num)
    return jax.vmap(lambda e: chain_path_from_normals(e, beta, mean, scale_tril))(eps)
