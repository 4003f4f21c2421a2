"""Does ``health_dual_unconverged`` mean what it says? The hand's dual on real replays.

For each replay of a file written by ``benchmarks.hand_replays`` (real MJX rollouts of
``configs/fig6_hand.toml``), the dual of that update is solved

* by the float64 SciPy reference (``benchmarks.hand_dual_reference``, gradient norm
  ~1e-9), which gives the converged weights w*;
* by gexplore's solver (float32, the config's settings: ``solve_block_dual``), timed;
* at points off the solution: the solver stopped after 1, 2, 3 and 4 Newton steps; the
  L-BFGS that solved this dual before (jaxopt, jointly in (log eta, v'), eta then
  re-solved by bisection) after 10, 30, 100 (its former default) and 200 iterations,
  timed; and the solution's v' moved along random directions by 1e-3 ... 1e0 of its
  norm.

At each point it prints the true error of the weights, sum |w - w*| / sum w*, against
the estimate that the health reads (``health.weight_error``, one more Newton step, eta
eliminated: :func:`gexplore.reps.dual.newton_weight_error`) and whether
``health_dual_unconverged`` fires (estimate > ``dual_weight_tol``), and then counts the
points with a true error above 1 % where it does not fire (``missed``) and those within
0.1 % where it fires (``false_alarms``). The gradient norm, which the flag read before,
is printed beside it.

    python -m benchmarks.hand_dual_health --replays FILE.npz [--updates 0,2,5] [--ridge 1e-3] [--dual-tol 1e-3]

with FILE.npz from ``python -m benchmarks.hand_replays --out FILE.npz --updates 6``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import hand_dual_reference
from benchmarks.hand_replays import load
from gexplore.reps import dual as D
from gexplore.numerics.solvers import minimize
from gexplore.reps import hand, hand_dual

LBFGS_ITERATIONS = (10, 30, 100, 200)
LBFGS_TOL = 1e-5      # the former dual_tol of the hand
SCALES = (1e-3, 3e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0)
TRUNCATED = (1, 2, 3, 4)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--replays", required=True)
    p.add_argument("--ridge", type=float, default=None, help="dual_ridge (default: the config's)")
    p.add_argument("--dual-tol", type=float, default=None, help="dual_tol (default: the config's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--updates", default=None, help="comma-separated update indices to check (default: all)")
    args = p.parse_args(argv)
    betas, updates, replays, rffs, cfg = load(args.replays)
    if args.dual_tol is not None:
        cfg = dataclasses.replace(cfg, dual_tol=args.dual_tol)
    ridge = float(cfg.dual_ridge if args.ridge is None else args.ridge)
    eps = float(cfg.epsilon)
    tol = cfg.dual_weight_tol

    @jax.jit
    def inputs_of(replay, rff):
        return hand.update_inputs(replay, rff, cfg)

    def problem(inp):
        G = inp.mask.shape[0]
        return hand_dual.block_problem(inp.rewards, inp.dphi, eps, inp.mask.reshape(G, -1),
                                       eta_bounds=cfg.eta_bounds, dual_ridge=ridge, whiten_floor=cfg.whiten_floor,
                                       reset=inp.reset, start_features=inp.start_features,
                                       standardise=cfg.standardise_rewards)

    @jax.jit
    def solved(inp):
        prob = problem(inp)
        out = D.newton_dual(prob.z, prob.rows, prob.mask, prob.eps, prob.lo, prob.hi, ridge, cfg.dual_maxiter,
                            cfg.dual_tol, eta_steps=cfg.dual_eta_steps)
        return out

    @jax.jit
    def truncated(inp):
        prob = problem(inp)
        outs = []
        for n in TRUNCATED:
            out = D.newton_dual(prob.z, prob.rows, prob.mask, prob.eps, prob.lo, prob.hi, ridge, n, cfg.dual_tol,
                                eta_steps=cfg.dual_eta_steps)
            outs.append(hand_dual.finish_block_dual(prob, out, cfg.eta_bounds, tol, cfg.dual_tol))
        return outs

    @jax.jit
    def at(inp, v, eta):
        prob = problem(inp)
        zero = jnp.zeros((), jnp.int32)
        out = D.NewtonResult(v, eta, zero, zero, jnp.zeros((), bool), zero)
        return hand_dual.finish_block_dual(prob, out, cfg.eta_bounds, tol, cfg.dual_tol)

    @functools.partial(jax.jit, static_argnums=1)
    def lbfgs(inp, maxiter):
        # the solver this one replaced: jaxopt's L-BFGS jointly in (log eta, v'), eta then
        # re-solved by bisection (gexplore.reps.hand_dual before the Newton steps)
        prob = problem(inp)
        log_lo, log_hi = jnp.log(prob.lo), jnp.log(prob.hi)

        def dual(params):
            log_eta, v = params
            eta = jnp.exp(log_eta)
            delta = prob.z + prob.rows.apply(v)
            return eta * prob.eps + eta * D.masked_log_mean_exp(delta / eta, prob.mask) + 0.5 * ridge * jnp.sum(v**2)

        k = prob.shape[0] * prob.shape[2]
        inf = jnp.full((k,), jnp.inf, prob.z.dtype)
        init = (D.log_eta_for_kl(prob.z, prob.mask, prob.eps, log_lo, log_hi), jnp.zeros((k,), prob.z.dtype))
        fit = minimize(dual, init, (log_lo, -inf), (log_hi, inf), maxiter, LBFGS_TOL)
        v = fit.params[1]
        eta = jnp.exp(D.log_eta_for_kl(prob.z + prob.rows.apply(v), prob.mask, prob.eps, log_lo, log_hi))
        zero = jnp.zeros((), jnp.int32)
        out = D.NewtonResult(v, eta, zero, zero, jnp.zeros((), bool), zero)
        return hand_dual.finish_block_dual(prob, out, cfg.eta_bounds, tol, cfg.dual_tol)

    solve = jax.jit(lambda inp: hand.hand_dual(inp, cfg, dual_ridge=ridge))
    rng = np.random.default_rng(args.seed)
    rows, solver_s, lbfgs_s = [], [], {n: [] for n in LBFGS_ITERATIONS}
    U = len(updates)
    for i, replay in enumerate(replays):
        beta, update = float(betas[i // U]), int(updates[i % U])
        if args.updates is not None and update not in [int(u) for u in args.updates.split(",")]:
            continue
        inp = inputs_of(replay, rffs[i // U])
        G = inp.mask.shape[0]
        host = jax.tree.map(lambda a: None if a is None else np.asarray(a, float), inp)
        start = time.perf_counter()
        ref = hand_dual_reference.solve(host.rewards, host.dphi, eps, host.mask.reshape(G, -1), dual_ridge=ridge,
                                        whiten_floor=cfg.whiten_floor, eta_bounds=cfg.eta_bounds, reset=host.reset,
                                        start_features=host.start_features)
        ref_s = time.perf_counter() - start
        w_ref = ref["weights"]
        sol = jax.block_until_ready(solve(inp))
        start = time.perf_counter()
        sol = jax.block_until_ready(solve(inp))
        solve_s = time.perf_counter() - start
        solver_s.append(solve_s)

        def row(kind, size, s):
            h = s.health
            true = hand_dual_reference.relative_l1(np.asarray(s.weights).reshape(w_ref.shape), w_ref)
            est = float(h.weight_error)
            rows.append({"beta": beta, "update": update, "point": kind, "size": size, "true_error": true,
                         "estimate": est, "fires": bool(est > tol), "grad_norm": float(h.grad_norm),
                         "kl": float(s.kl), "iterations": float(h.iterations)})
            print(json.dumps(rows[-1]), flush=True)

        row("solver", None, sol)
        print(json.dumps({"beta": beta, "update": update, "reference_s": ref_s, "reference_grad_norm": ref["grad_norm"],
                          "reference_iterations": ref["iterations"], "solver_s": solve_s}), flush=True)
        for n, s in zip(TRUNCATED, truncated(inp)):
            row("newton_steps", n, s)
        for n in LBFGS_ITERATIONS:
            s = jax.block_until_ready(lbfgs(inp, n))
            start = time.perf_counter()
            s = jax.block_until_ready(lbfgs(inp, n))
            lbfgs_s[n].append(time.perf_counter() - start)
            row("lbfgs_iterations", n, s)
        out = solved(inp)
        norm = float(jnp.linalg.norm(out.v))
        for scale in SCALES:
            direction = rng.normal(size=out.v.shape)
            v = out.v + jnp.asarray(scale * norm * direction / np.linalg.norm(direction), out.v.dtype)
            row("perturbed", scale, at(inp, v, out.eta))
    missed = [r for r in rows if r["true_error"] > 1e-2 and not r["fires"]]
    false = [r for r in rows if r["true_error"] <= 1e-3 and r["fires"]]
    between = [r for r in rows if 1e-3 < r["true_error"] <= 1e-2]
    ratio = [r["estimate"] / r["true_error"] for r in rows if r["true_error"] > 1e-4]
    summary = {
        "points": len(rows), "weight_tol": tol, "ridge": ridge,
        "above_1pc": sum(r["true_error"] > 1e-2 for r in rows), "missed": len(missed),
        "within_0.1pc": sum(r["true_error"] <= 1e-3 for r in rows), "false_alarms": len(false),
        "between": len(between), "between_fired": sum(r["fires"] for r in between),
        "estimate_over_true": {"min": float(min(ratio)), "median": float(np.median(ratio)),
                               "max": float(max(ratio))} if ratio else None,
        "solver_true_error_max": max(r["true_error"] for r in rows if r["point"] == "solver"),
        "solver_fired": sum(r["fires"] for r in rows if r["point"] == "solver"),
        "dual_dimension": 1 + int(np.prod(jax.tree.leaves(solved(inputs_of(replays[0], rffs[0])).v)[0].shape)),
        "solver_s_median": float(np.median(solver_s)),
        "lbfgs_s_median": {str(n): float(np.median(t)) for n, t in lbfgs_s.items()},
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
    }
    print(json.dumps(summary))
    return rows, summary


if __name__ == "__main__":
    main()
