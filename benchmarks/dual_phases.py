"""Where the REPS dual spends its time: its sub-phases per cell, at several vmap widths.

On the first-update replays of ``benchmarks/reps_speed`` (Fig. 3a, n = 3000 samples,
k = 100 RFF value features), each piece of :func:`gexplore.reps.solve_dual` is timed as
its own ``jax.jit(jax.vmap(...))`` over C cells, best of ``--repeats`` calls, on the
inputs it sees inside the solver (the whitened rows, the solved v):

* ``whiten``: :func:`gexplore.reps.dual.whiten_rows` (the QR factor and the rows)
* ``newton``: the whole Newton loop (``newton_dual``)
* ``dual_terms``: one value, gradient and Hessian (one Newton step's X^T P X)
* ``spd_solve``: one (k x k) Schur system by ``solve_spd_clamped``
* ``backtrack``: one line search at the Newton step from v = 0
* ``eta_bisect``: the final eta by bisection (``log_eta_for_kl``, 60 halvings)
* ``finish``: eta by bisection, the gradient, one more Newton step (the weight-error
  estimate), the weights and the health
* ``solve_dual``: the whole dual (one plain vmap)
* ``solve_dual_grouped``: the same in groups of 7 cells (:func:`gexplore.numerics.batching.grouped`)

Each width also prints the most Newton steps of any of its cells (``health.iterations``).

Prints one JSON line per width and phase (``per_cell_ms``) and a table.

    python -m benchmarks.dual_phases [--widths 7,70] [--repeats 3] [--phases whiten,newton]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from benchmarks.reps_speed import make_batches
from gexplore.numerics.batching import grouped
from gexplore.numerics.linalg import solve_spd_clamped
from gexplore.reps import dual as D

PHASES = ("whiten", "newton", "dual_terms", "spd_solve", "backtrack", "eta_bisect", "finish", "solve_dual",
          "solve_dual_grouped")


def prepared(cfg, phi, phi_next, rewards, mask):
    """The solver's own inputs of one cell: (z, scale, dphi, m)."""
    n = phi.shape[0] * phi.shape[1]
    k = phi.shape[-1]
    m = mask.reshape(n).astype(phi.dtype)
    dphi = jnp.where(m[:, None] > 0, (phi_next - phi).reshape(n, k), 0.0)
    z, scale = D.standardise_rewards(rewards.reshape(n), m)
    return z, scale, dphi, m


def phase_functions(cfg):
    eps = jnp.asarray(cfg.epsilon, jnp.float32)
    lo, hi = (jnp.asarray(b, jnp.float32) for b in cfg.eta_bounds)
    ridge, floor = cfg.dual_ridge, cfg.whiten_floor

    rows = lambda z, x, m: D.dense_rows(z, x, m, eps, ridge, lo, hi)

    def newton(z, x, m):
        return D.newton_dual(z, rows(z, x, m), m, eps, lo, hi, ridge, cfg.dual_maxiter, cfg.dual_tol,
                             eta_steps=cfg.dual_eta_steps)

    fns = {}
    fns["whiten"] = lambda z, dphi, m, x, v, eta: D.whiten_rows(dphi, m, floor)
    fns["newton"] = lambda z, dphi, m, x, v, eta: newton(z, x, m)
    fns["dual_terms"] = lambda z, dphi, m, x, v, eta: D._dual_terms(z, x, m, eta, v, eps, ridge)

    def spd(z, dphi, m, x, v, eta):
        _, grad, hess = D._dual_terms(z, x, m, eta, v, eps, ridge)
        return solve_spd_clamped(hess[1:, 1:], grad[1:])

    fns["spd_solve"] = spd

    def backtrack(z, dphi, m, x, v, eta):
        v0 = jnp.zeros_like(v)
        value, grad, hess = D._dual_terms(z, x, m, eta, v0, eps, ridge)
        step = grad[1:] / jnp.diagonal(hess)[1:]
        eta_of = lambda d, s: D.log_eta_newton(d, m, eps, jnp.log(lo), jnp.log(hi), s, cfg.dual_eta_steps)
        return D._backtrack(z, rows(z, x, m), m, eps, ridge, eta_of, eta, v0, value, step, 16, 4)

    fns["backtrack"] = backtrack
    fns["eta_bisect"] = lambda z, dphi, m, x, v, eta: D.log_eta_for_kl(z + x @ v, m, eps, jnp.log(lo), jnp.log(hi))

    def finish(z, dphi, m, x, v, eta):
        out = D.NewtonResult(v, eta, *(jnp.zeros((), jnp.int32),) * 2, jnp.zeros((), bool), jnp.zeros((), jnp.int32))
        return D.solved_dual(z, rows(z, x, m), m, eps, out, 1.0, lambda w: w, cfg.eta_bounds, cfg.dual_weight_tol,
                             0, cfg.dual_tol)

    fns["finish"] = finish
    return fns


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--widths", default="7,70")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--phases", default=",".join(PHASES))
    args = p.parse_args(argv)
    widths = [int(w) for w in args.widths.split(",")]
    phases = args.phases.split(",")
    cfg, batch, _, _ = make_batches("balance", max(widths), 0)
    phi, phi_next, rewards, _, _, mask = batch[:6]
    fns = phase_functions(cfg)

    def solver(phi, phi_next, rewards, mask):
        k = phi.shape[-1]
        return D.solve_dual(rewards.reshape(-1), phi.reshape(-1, k), phi_next.reshape(-1, k), cfg.epsilon,
                            mask.reshape(-1), eta_bounds=cfg.eta_bounds, dual_ridge=cfg.dual_ridge,
                            whiten_floor=cfg.whiten_floor, maxiter=cfg.dual_maxiter,
                            standardise=cfg.standardise_rewards, tol=cfg.dual_tol, eta_steps=cfg.dual_eta_steps)

    prep = jax.jit(jax.vmap(lambda a, b, r, mm: prepared(cfg, a, b, r, mm)))
    whiten = jax.jit(jax.vmap(lambda dphi, m: D.whiten_rows(dphi, m, cfg.whiten_floor)))
    rows = []
    for width in widths:
        sl = lambda a: a[:width]
        z, _, dphi, m = prep(sl(phi), sl(phi_next), sl(rewards), sl(mask))
        _, x = whiten(dphi, m)
        # v, eta in the whitened, standardised units the pieces see
        v, eta, *_ = jax.jit(jax.vmap(fns["newton"]))(z, dphi, m, x, x[:, 0], z[:, 0])
        args_ = (z, dphi, m, x, v, eta)
        steps = jax.jit(jax.vmap(solver))(sl(phi), sl(phi_next), sl(rewards), sl(mask)).health.iterations
        print(json.dumps({"width": width, "most_newton_steps": int(jnp.max(steps))}), flush=True)
        for name in phases:
            if name in ("solve_dual", "solve_dual_grouped"):
                fn = solver if name == "solve_dual" else grouped(solver, 7)
                fn, call_args = jax.jit(jax.vmap(fn)), (sl(phi), sl(phi_next), sl(rewards), sl(mask))
            else:
                fn, call_args = jax.jit(jax.vmap(fns[name])), args_
            start = time.perf_counter()
            jax.block_until_ready(fn(*call_args))
            compile_s = time.perf_counter() - start
            runs = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                jax.block_until_ready(fn(*call_args))
                runs.append(time.perf_counter() - start)
            row = {"width": width, "phase": name, "per_cell_ms": 1e3 * min(runs) / width, "compile_s": compile_s}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("| phase | " + " | ".join(f"W = {w}" for w in widths) + " |")
    print("| --- |" + " --- |" * len(widths))
    for name in phases:
        cells = [next(r["per_cell_ms"] for r in rows if r["width"] == w and r["phase"] == name) for w in widths]
        print(f"| {name} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
    return rows


if __name__ == "__main__":
    main()
