"""State features: random Fourier features (Eq. 19), RBF grids (Sec. 3.5), one-hot products.

All feature maps are pure functions of the state and broadcast over leading axes:
an input of shape (..., m) gives features of shape (..., k).

Random Fourier features (Rahimi & Recht; Sec. 3.3, Eq. 19)::

    phi_i(z) = sqrt(2 / k) cos(z^T omega_i + b_i),  omega_i ~ N(0, B^{-1}),  b_i ~ U[0, 2 pi)

with B = diag(bandwidth^2), so that sum_i phi_i(z) phi_i(z') approximates the Gaussian
kernel exp(-sum_d (z_d - z'_d)^2 / (2 bandwidth_d^2)). The paper prints the factor
50^{-1/2} for its k = 100 features: that is sqrt(2 / k), the factor that makes the
approximation unbiased, and the one used here for every k. On the pendulum the input is
z = [cos x, sin x, xdot] (:func:`angle_embedding`), bandwidths (0.35, 0.35, 6.5); the
frequencies and phases are drawn once per trial from that trial's key.

RBF grid (Sec. 3.5): exponential radial basis functions
f_j(s) = exp(-1/2 sum_d ((s_d - c_jd) / bandwidth_d)^2), unnormalised, centred on a
regular grid. The swing-up uses 9 x 7 centres over positions [-pi/2, 3pi/2] (the
projection interval, end points included) and velocities [-9, 9] rad/s, with
bandwidths 0.35 and 6.5. The velocity range is ours (the paper does not print it):
9 rad/s is about the speed the loss-free pendulum reaches at the bottom when it falls
from upright, sqrt(4 g / l) = 8.86 rad/s, so the grid covers every swing the task
needs.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp

SWING_UP_POSITIONS = (-0.5 * math.pi, 1.5 * math.pi)
SWING_UP_VELOCITIES = (-9.0, 9.0)
SWING_UP_GRID = (9, 7)
SWING_UP_BANDWIDTHS = (0.35, 6.5)
PENDULUM_RFF_BANDWIDTHS = (0.35, 0.35, 6.5)


class RFFParams(NamedTuple):
    """Random Fourier features: ``omega`` (m, k) frequencies, ``phase`` (k,) in [0, 2 pi)."""

    omega: jax.Array
    phase: jax.Array


def init_rff(key: jax.Array, num_features: int, bandwidths: Sequence[float], dtype=None) -> RFFParams:
    """Draws the k features of Eq. 19 for inputs of dimension m = len(bandwidths).

    Args:
      key: PRNG key (one per trial).
      num_features: k, static.
      bandwidths: (m,) kernel bandwidths, all > 0; omega_i ~ N(0, diag(bandwidths)^-2).
      dtype: float dtype (default: JAX's default float).

    Returns:
      :class:`RFFParams` with ``omega`` (m, k) and ``phase`` (k,).
    """
    if num_features < 1:
        raise ValueError(f"num_features must be an integer >= 1, got {num_features}")
    bw = jnp.asarray(bandwidths, dtype=dtype if dtype is not None else jnp.result_type(float))
    if bw.ndim != 1:
        raise ValueError(f"bandwidths must be a flat sequence, got shape {bw.shape}")
    k_omega, k_phase = jax.random.split(key)
    omega = jax.random.normal(k_omega, (bw.shape[0], num_features), bw.dtype) / bw[:, None]
    phase = jax.random.uniform(k_phase, (num_features,), bw.dtype, 0.0, 2.0 * math.pi)
    return RFFParams(omega=omega, phase=phase)


def rff(params: RFFParams, z: jax.Array) -> jax.Array:
    """Eq. 19: phi(z) = sqrt(2/k) cos(z omega + b); ``z`` (..., m) -> (..., k)."""
    m, k = params.omega.shape
    if z.shape[-1] != m:
        raise ValueError(f"rff: inputs have {z.shape[-1]} entries, the features were drawn for {m}")
    return jnp.sqrt(2.0 / k) * jnp.cos(z @ params.omega + params.phase)


def angle_embedding(s: jax.Array) -> jax.Array:
    """[x, xdot] -> [cos x, sin x, xdot], the input of the pendulum's RFF; (..., 2) -> (..., 3)."""
    x, v = s[..., 0], s[..., 1]
    return jnp.stack([jnp.cos(x), jnp.sin(x), v], axis=-1)


def pendulum_rff(params: RFFParams, s: jax.Array) -> jax.Array:
    """The value features of Sec. 3.3: rff of [cos x, sin x, xdot]; (..., 2) -> (..., k)."""
    return rff(params, angle_embedding(s))


class RBFGrid(NamedTuple):
    """An RBF grid: ``centers`` (k, m) and ``bandwidths`` (m,)."""

    centers: jax.Array
    bandwidths: jax.Array


def rbf_grid(
    counts: Sequence[int] = SWING_UP_GRID,
    ranges: Sequence[tuple[float, float]] = (SWING_UP_POSITIONS, SWING_UP_VELOCITIES),
    bandwidths: Sequence[float] = SWING_UP_BANDWIDTHS,
    dtype=None,
) -> RBFGrid:
    """Centres on a regular grid (end points included), the first dimension slowest.

    Args:
      counts: (m,) centres per dimension; default the swing-up's (9, 7).
      ranges: (m,) (low, high) per dimension; default positions [-pi/2, 3pi/2],
        velocities [-9, 9].
      bandwidths: (m,) widths; default (0.35, 6.5).

    Returns:
      :class:`RBFGrid` with ``centers`` (prod(counts), m), ``bandwidths`` (m,).
    """
    if not (len(counts) == len(ranges) == len(bandwidths)):
        raise ValueError(
            f"rbf_grid: counts, ranges and bandwidths must have one entry per dimension, "
            f"got {len(counts)}, {len(ranges)}, {len(bandwidths)}"
        )
    if any(c < 1 for c in counts) or any(not b > 0 for b in bandwidths):
        raise ValueError(f"rbf_grid: counts must be >= 1 and bandwidths > 0, got {counts}, {bandwidths}")
    dtype = dtype if dtype is not None else jnp.result_type(float)
    axes = [jnp.linspace(lo, hi, n, dtype=dtype) for (lo, hi), n in zip(ranges, counts)]
    mesh = jnp.meshgrid(*axes, indexing="ij")
    centers = jnp.stack([g.reshape(-1) for g in mesh], axis=-1)
    return RBFGrid(centers=centers, bandwidths=jnp.asarray(bandwidths, dtype))


def rbf(grid: RBFGrid, s: jax.Array) -> jax.Array:
    """f_j(s) = exp(-1/2 sum_d ((s_d - c_jd) / bw_d)^2); ``s`` (..., m) -> (..., k)."""
    diff = (s[..., None, :] - grid.centers) / grid.bandwidths
    return jnp.exp(-0.5 * jnp.sum(diff * diff, axis=-1))


def one_hot_product(features: jax.Array, goal: jax.Array, num_goals: int) -> jax.Array:
    """features (x) one-hot(goal): the features copied into the block of the active goal.

    Args:
      features: (..., k).
      goal: (...) integer goal index in [0, num_goals).
      num_goals: static number of goals G.

    Returns:
      (..., G k); entries [g k : (g + 1) k] equal ``features`` where goal == g, else 0.
    """
    hot = jax.nn.one_hot(goal, num_goals, dtype=features.dtype)
    out = hot[..., :, None] * features[..., None, :]
    return out.reshape(*features.shape[:-1], num_goals * features.shape[-1])
