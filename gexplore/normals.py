"""``jax.random.normal``'s numbers for a threefry key, with the hash written out (faster on the CPU).

XLA's CPU lowering of jax's Threefry-2x32 runs its 20 rounds as a five-trip loop whose
every trip copies the whole counter array; here the rounds are unrolled, so that a draw
of a few hundred thousand normals is one fused loop (docs/PERFORMANCE.md, "Fig. 1a:
where the time goes"). ``tests/test_exploration.py`` checks the numbers equal
``jax.random.normal``'s bit for bit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_THREEFRY_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def _threefry2x32(k0, k1, x0, x1):
    """The Threefry-2x32 block cipher (20 rounds) of counters (x0, x1) under key
    (k0, k1), written out round by round (uint32 arrays)."""
    ks = (k0, k1, k0 ^ k1 ^ jnp.uint32(0x1BD11BDA))
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for i in range(5):
        for r in _THREEFRY_ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = (x1 << jnp.uint32(r)) | (x1 >> jnp.uint32(32 - r))
            x1 = x1 ^ x0
        x0, x1 = x0 + ks[(i + 1) % 3], x1 + ks[(i + 2) % 3] + jnp.uint32(i + 1)
    return x0, x1


def _raw_threefry_key(key):
    """The (2,) uint32 data of a default (threefry) key, or None for another kind."""
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        if "threefry" not in str(jax.random.key_impl(key)):
            return None
        key = jax.random.key_data(key)
    return key if key.shape == (2,) and key.dtype == jnp.uint32 else None


def standard_normal(key: jax.Array, shape: tuple[int, ...], dtype=jnp.float32) -> jax.Array:
    """``jax.random.normal(key, shape, dtype)``, the same numbers, faster on the CPU.

    For a threefry key (the default) in jax's partitionable mode (the default since
    jax 0.5) and float32, the Threefry-2x32 hash of each element's index is evaluated
    here with its 20 rounds written out: XLA's CPU lowering of jax's own runs them as a
    five-trip loop, whose per-trip copies of the whole counter array make it several
    times slower. The uniform-to-normal map is jax's (sqrt(2) erfinv(u), u uniform on
    (-1, 1)). Any other key, mode or dtype calls ``jax.random.normal``.
    """
    raw = _raw_threefry_key(key)
    size = int(np.prod(shape))
    if raw is None or not jax.config.jax_threefry_partitionable or jnp.dtype(dtype) != jnp.float32 \
            or size >= 2**32:
        return jax.random.normal(key, shape, dtype)
    lo = jnp.arange(size, dtype=jnp.uint32)
    b0, b1 = _threefry2x32(raw[0], raw[1], jnp.zeros_like(lo), lo)
    bits = (b0 ^ b1).reshape(shape)
    unit = jax.lax.bitcast_convert_type((bits >> jnp.uint32(9)) | jnp.uint32(0x3F800000), jnp.float32) - 1.0
    low = np.nextafter(np.float32(-1.0), np.float32(0.0))
    u = jnp.maximum(low, unit * (np.float32(1.0) - low) + low)
    return np.float32(np.sqrt(2.0)) * jax.lax.erf_inv(u)
