"""Small dense linear algebra for the REPS solvers: Cholesky, triangular and SPD solves.

Matrices here are small (2..200 rows; the hand's 500 x 500 blocks are factorised in
blocks on top of these, :mod:`gexplore.reps.hand`) and batched by vmap over a grid.
All functions take one matrix; vmap them for batches.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# Why scans:
#
# Cholesky factorisations and triangular solves as lax.scan loops in plain jax.numpy
# instead of LAPACK custom calls. With jaxlib 0.10 on a CPU, batched LAPACK kernels
# split their batch over XLA's intra-op thread pool and wait for it; inside vmapped
# solver loops on a 2-core machine they were seen to deadlock. The scans here are
# free of that, batch under vmap like any jnp code, run unchanged on a GPU, and are
# not slower for the 2..200-sized matrices of these tasks (XLA's CPU triangular solve
# with many right-hand sides is an order of magnitude slower than a scan).


def cholesky_clamped(a: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(L, clamped): the lower Cholesky factor of a symmetric positive definite ``a``
    (n, n) and the number () of pivots that were clamped.

    Column by column (n scan steps of O(n^2)). A pivot that rounding (or a matrix that
    is not positive definite) makes <= the smallest normal number is clamped to that
    number instead of giving NaN; ``clamped`` counts them, so that a caller can report
    the factorisation as unreliable (the solves that use L then reach ~1e19).
    """
    n = a.shape[-1]
    tiny = jnp.finfo(a.dtype).tiny
    idx = jnp.arange(n)

    def column(carry, j):
        chol, clamped = carry
        v = a[:, j] - chol @ chol[j, :]          # columns >= j of chol are still zero
        clamped = clamped + (~(v[j] > tiny)).astype(jnp.int32)
        pivot = jnp.sqrt(jnp.maximum(v[j], tiny))
        col = jnp.where(idx > j, v / pivot, 0.0).at[j].set(pivot)
        return (chol.at[:, j].set(col), clamped), None

    (chol, clamped), _ = jax.lax.scan(column, (jnp.zeros_like(a), jnp.zeros((), jnp.int32)), idx)
    return chol, clamped


def cholesky(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive definite ``a`` (n, n); L L^T = a.

    :func:`cholesky_clamped` without the count of clamped pivots.
    """
    return cholesky_clamped(a)[0]


def householder_lower(m: jax.Array) -> jax.Array:
    """L = R^T with a positive diagonal, from the Householder QR of ``m`` (N, k), N >= k.

    L L^T = m^T m, without forming m^T m: the factor is as accurate as m's singular
    values (float eps x |m|), where a Cholesky of m^T m is only as accurate as their
    squares. k scan steps of O(N k). Returns (k, k).
    """
    n_rows, k = m.shape
    rows = jnp.arange(n_rows)

    def step(a, j):
        col = jnp.where(rows >= j, a[:, j], 0.0)
        norm = jnp.sqrt(jnp.sum(col * col))
        alpha = -jnp.where(a[j, j] >= 0, 1.0, -1.0) * norm
        v = col.at[j].add(-alpha)
        vv = jnp.sum(v * v)
        scale = jnp.where(vv > 0, 2.0 / vv, 0.0)
        return a - scale * jnp.outer(v, v @ a), None

    a, _ = jax.lax.scan(step, m, jnp.arange(k))
    r = jnp.triu(a[:k])
    sign = jnp.where(jnp.diagonal(r) < 0, -1.0, 1.0)
    return (r * sign[:, None]).T


def solve_lower(chol: jax.Array, b: jax.Array, transpose: bool = False) -> jax.Array:
    """L^{-1} b, or L^{-T} b with ``transpose``, for lower-triangular ``chol`` (n, n).

    ``b`` is (n,) or (n, m); n scan steps of O(n m).
    """
    vector = b.ndim == 1
    rhs = b[:, None] if vector else b
    n = chol.shape[0]
    order = jnp.arange(n)[::-1] if transpose else jnp.arange(n)

    def row(x, j):
        coeff = chol[:, j] if transpose else chol[j, :]   # entries on solved rows only
        value = (rhs[j] - coeff @ x) / chol[j, j]
        return x.at[j].set(value), None

    x, _ = jax.lax.scan(row, jnp.zeros_like(rhs), order)
    return x[:, 0] if vector else x


def solve_spd_clamped(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(a^{-1} b, clamped pivots ()) for symmetric positive semi-definite ``a`` (n, n);
    ``b`` (n,) or (n, m).

    Equilibrated: with s = diag(a)^{-1/2} the factorised matrix is s a s (unit diagonal)
    plus 10 float eps on its diagonal (1.2e-6 in float32), so that ill-conditioned
    normal matrices (RBF features that the data barely touch) factorise without
    pivots lost to rounding. A zero diagonal entry (a feature the data never touch)
    gives 0 in the solution.
    """
    dtype = a.dtype
    diag = jnp.diagonal(a)
    floor = jnp.finfo(dtype).tiny + jnp.finfo(dtype).eps * jnp.max(jnp.abs(diag))
    scale = jnp.where(diag > floor, jax.lax.rsqrt(jnp.maximum(diag, floor)), 0.0)
    scaled = a * scale[:, None] * scale[None, :]
    n = a.shape[-1]
    jitter = 10.0 * jnp.finfo(dtype).eps
    scaled = scaled + jnp.where(scale > 0, jitter, 1.0) * jnp.eye(n, dtype=dtype)
    chol, clamped = cholesky_clamped(scaled)
    rhs = b * (scale if b.ndim == 1 else scale[:, None])
    y = solve_lower(chol, solve_lower(chol, rhs), transpose=True)
    return y * (scale if b.ndim == 1 else scale[:, None]), clamped


def solve_spd(a: jax.Array, b: jax.Array) -> jax.Array:
    """a^{-1} b for symmetric positive semi-definite ``a``: :func:`solve_spd_clamped`
    without the count."""
    return solve_spd_clamped(a, b)[0]
