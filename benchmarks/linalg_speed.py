"""The REPS dual's dense linear algebra: gexplore's jnp forms against XLA's LAPACK calls.

Vmapped over ``--cells`` cells of the Fig. 3a sizes (3000 samples + 100 rows of the
whitening floor, 100 value features), each timed as ``jax.jit(jax.vmap(...))``, best
of ``--repeats`` calls after a compiling one, in milliseconds per cell:

* ``qr_blocked``: :func:`gexplore.numerics.linalg.householder_lower` (compact WY panels of 8)
* ``qr_unblocked``: the same with ``block=1`` (one rank-one update per column)
* ``qr_lapack``: ``jnp.linalg.qr(mode="r")``
* ``rows_scan``: :func:`gexplore.numerics.linalg.solve_lower` with 3000 right-hand sides
* ``rows_lapack``: ``jax.scipy.linalg.solve_triangular`` with 3000 right-hand sides
* ``rows_inverse``: ``x @ inverse_lower(L).T`` (what the dual does)
* ``spd_scan`` / ``spd_lapack``: a 101 x 101 SPD solve by
  :func:`gexplore.numerics.linalg.solve_spd` / ``jnp.linalg.cholesky`` + ``cho_solve``
* ``hessian``: the dual's Hessian product X^T diag(p) X (3000 x 100), with its GFLOP/s
* ``cholesky_qr``: :func:`gexplore.numerics.linalg.cholesky_qr_lower` (two passes, the factor and
  its inverse: what the dual's whitening uses), against ``qr_blocked`` + the inverse
  (``qr_blocked_inverse``)

``whitening_error`` (``--accuracy-cells`` first-update replays of ``benchmarks/reps_speed``,
Fig. 3a, where the whitening floor binds): max |rows - rows_ref| / max |rows_ref| of the
whitened feature differences (x L^{-T}, what the dual's Newton steps see) against the
float64 Cholesky of the same float32 matrix, for the Householder QR and for Cholesky QR;
median and maximum over the cells.

Prints one JSON line.

    python -m benchmarks.linalg_speed [--cells 7] [--repeats 5] [--accuracy-cells 14]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_solve, solve_triangular

from gexplore.numerics.linalg import cholesky_qr_lower, householder_lower, inverse_lower, solve_lower, solve_spd


def best_ms_per_cell(fn, args, cells: int, repeats: int) -> float:
    program = jax.jit(jax.vmap(fn))
    jax.block_until_ready(program(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(program(*args))
        best = min(best, time.perf_counter() - start)
    return 1e3 * best / cells


def lapack_lower(m):
    r = jnp.linalg.qr(m, mode="r")
    return (r * jnp.where(jnp.diagonal(r) < 0, -1.0, 1.0)[:, None]).T


def whitening_error(cells: int) -> dict:
    """Errors of the whitened rows by each form on the reps_speed replays (see docstring)."""
    import math

    import numpy as np

    from benchmarks.reps_speed import make_batches

    _, batch, _, _ = make_batches("balance", cells, 0)
    phi, phi_next, mask = batch[0], batch[1], batch[5]
    k = phi.shape[-1]

    def prepare(phi, phi_next, mask):
        m = mask.reshape(-1)
        x = jnp.where(m[:, None] > 0, (phi_next - phi).reshape(-1, k), 0.0)
        count = jnp.sum(m)
        centred = jnp.where(m[:, None] > 0, x - jnp.sum(x, 0) / count, 0.0)
        d = jnp.sqrt(jnp.max(jnp.sum(centred**2, 0) / count))
        return x / d, jnp.concatenate([centred / (d * jnp.sqrt(count)), math.sqrt(1e-6) * jnp.eye(k)], 0)

    def forms(x, stacked):
        return x @ inverse_lower(householder_lower(stacked)).T, x @ cholesky_qr_lower(stacked)[1].T

    x, stacked = jax.jit(jax.vmap(prepare))(phi, phi_next, mask)
    got = jax.jit(jax.vmap(forms))(x, stacked)
    errors = {"householder_qr": [], "cholesky_qr": []}
    for c in range(cells):
        m64 = np.asarray(stacked[c], np.float64)
        ref = np.linalg.solve(np.linalg.cholesky(m64.T @ m64), np.asarray(x[c], np.float64).T).T
        for name, rows in zip(errors, got):
            errors[name].append(float(np.max(np.abs(np.asarray(rows[c], np.float64) - ref)) / np.max(np.abs(ref))))
    return {name: {"median": float(np.median(e)), "max": float(np.max(e))} for name, e in errors.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=7)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--accuracy-cells", type=int, default=14)
    args = ap.parse_args(argv)
    c, n, k = args.cells, 3000, 100
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    stacked = jax.random.normal(keys[0], (c, n + k, k))
    rows = stacked[:, :n]
    chol = jax.vmap(householder_lower)(stacked) / jnp.sqrt(n)
    g = jax.random.normal(keys[1], (c, k + 1, 3 * (k + 1)))
    spd = jnp.einsum("cij,ckj->cik", g, g) / g.shape[-1] + jnp.eye(k + 1)
    rhs = jax.random.normal(keys[2], (c, k + 1))
    p = jnp.full((c, n), 1.0 / n)
    t = lambda fn, *a: round(best_ms_per_cell(fn, a, c, args.repeats), 3)
    out = {
        "benchmark": "linalg_speed", "cells": c, "device": jax.devices()[0].device_kind,
        "qr_blocked": t(householder_lower, stacked),
        "qr_unblocked": t(lambda m: householder_lower(m, block=1), stacked),
        "qr_lapack": t(lapack_lower, stacked),
        "rows_scan": t(lambda l, x: solve_lower(l, x.T).T, chol, rows),
        "rows_lapack": t(lambda l, x: solve_triangular(l, x.T, lower=True).T, chol, rows),
        "rows_inverse": t(lambda l, x: x @ inverse_lower(l).T, chol, rows),
        "spd_scan": t(solve_spd, spd, rhs),
        "spd_lapack": t(lambda a, b: cho_solve((jnp.linalg.cholesky(a), True), b), spd, rhs),
        "hessian": t(lambda x, w: x.T @ (w[:, None] * x), rows, p),
        "qr_blocked_inverse": t(lambda m: inverse_lower(householder_lower(m)), stacked),
        "cholesky_qr": t(lambda m: cholesky_qr_lower(m)[:2], stacked),
    }
    out["hessian_gflops"] = round(2 * n * k * k / (out["hessian"] * 1e-3) / 1e9, 1)
    if args.accuracy_cells > 0:
        out["whitening_error"] = whitening_error(args.accuracy_cells)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
