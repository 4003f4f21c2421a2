"""Running observation statistics, the observation normalisation of the MLP learners.

m and sd^2 are the mean and variance of every observation of the earlier iterations;
before any data, m = 0 and sd = 1. Two normalisations read them: ES's
(s - m) / max(sd, floor) (Augmented Random Search V2, Mania et al. 2018;
:func:`normaliser`) and PPO's (s - m) / sqrt(sd^2 + eps) (:func:`standardised`). The
statistics are merged batch by batch (Chan et al.'s parallel form of Welford's
update): for counts n_a, n_b, means m_a, m_b and sums of squared deviations M_a, M_b,

    n = n_a + n_b,  m = m_a + (m_b - m_a) n_b / n,  M = M_a + M_b + (m_b - m_a)^2 n_a n_b / n.

Shapes: ds observation entries; a batch (..., ds) with a weight (...) per row (the
rollout's mask, so steps after an episode's end count 0, even where they are NaN).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class ObsStats(NamedTuple):
    """``count`` () rows seen, ``mean`` (ds,), ``m2`` (ds,) their summed squared deviations."""

    count: jax.Array
    mean: jax.Array
    m2: jax.Array


def init_stats(size: int, dtype=jnp.float32) -> ObsStats:
    """No observations yet."""
    return ObsStats(jnp.zeros((), dtype), jnp.zeros((size,), dtype), jnp.zeros((size,), dtype))


def update_stats(stats: ObsStats, obs: jax.Array, weight: jax.Array) -> ObsStats:
    """``stats`` merged with the rows of ``obs`` (..., ds) weighted by ``weight`` (...)."""
    x = obs.reshape(-1, obs.shape[-1])
    w = weight.reshape(-1).astype(x.dtype)
    x = jnp.where(w[:, None] > 0, x, 0.0)   # a row of weight 0 counts nothing, even a non-finite one
    n_b = jnp.sum(w)
    mean_b = jnp.sum(w[:, None] * x, axis=0) / jnp.maximum(n_b, 1.0)
    m2_b = jnp.sum(w[:, None] * (x - mean_b) ** 2, axis=0)
    n = stats.count + n_b
    delta = mean_b - stats.mean
    frac = jnp.where(n > 0, n_b / jnp.maximum(n, 1.0), 0.0)
    mean = stats.mean + delta * frac
    m2 = stats.m2 + m2_b + delta**2 * stats.count * frac
    return ObsStats(n, mean, m2)


def normaliser(stats: ObsStats, std_floor: float) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(mean (ds,), std (ds,), floored (ds,) bool) the policy uses: the running mean and
    max(sd, ``std_floor``), sd^2 = m2 / count; mean 0, std 1 (nothing floored) before
    any observation. ``floored`` says where the floor acted."""
    seen = stats.count > 0
    sd = jnp.sqrt(stats.m2 / jnp.maximum(stats.count, 1.0))
    floored = seen & (sd < std_floor)
    std = jnp.where(seen, jnp.maximum(sd, std_floor), 1.0)
    return jnp.where(seen, stats.mean, 0.0), std, floored


def variance(stats: ObsStats) -> jax.Array:
    """sd^2 (ds,) = m2 / count; 1 before any observation."""
    return jnp.where(stats.count > 0, stats.m2 / jnp.maximum(stats.count, 1.0), 1.0)


def standardised(stats: ObsStats, obs: jax.Array, eps: float) -> jax.Array:
    """(obs - m) / sqrt(sd^2 + eps) for ``obs`` (..., ds): m = 0 and sd = 1 before any
    observation."""
    return (obs - stats.mean) / jnp.sqrt(variance(stats) + eps)
