"""One REPS update (dual + ML fit) over the Fig. 3a grid: gexplore against a NumPy/SciPy loop.

Builds one batch of realistic data per grid cell: the first update of a trial of
``configs/fig3a_balance.toml`` (``--task swingup``: ``configs/fig4_swingup.toml``).
Cell (trial t, beta b) runs the experiment's own ``init`` (value features drawn from
the trial's key, E_{s0}[phi(s0)] from the reset distribution, R rollouts of the
initial policy mean 0, D = d_init at coherence b) and computes the value features,
reset-aware next features and policy features exactly as one ``iteration`` does. The
default grid is the figure's 7 betas x 10 trials = 70 cells, ordered trial-major
(``--cells N`` takes the first N, adding trials as needed), so that the first 7 cells
cover every beta.

Measured, all in one run:

* ``jax_s``: ``jax.jit(jax.vmap(gexplore.reps.reps_update))`` over all cells, one
  call, best of ``--repeats`` after one compiling call (compilation excluded),
  ``block_until_ready``. Default device (runs unchanged on a GPU). ``jax_s_7``: the
  same for the first 7 cells (one per beta), its own program; ``per_cell_ratio`` =
  (jax_s / cells) / (jax_s_7 / 7), the growth of the per-cell cost with the vmap
  width (target <= 1.25).
* ``numpy_s``: ``benchmarks/numpy_reps.update`` (float64, host CPU) looped over all
  cells at the *matched* tolerances below, timed on all of them (no extrapolation);
  ``numpy_s_per_cell_7`` / ``numpy_s_per_cell`` (the first 7 cells / all cells) show
  that the loop's cost is linear in the cells. ``speedup`` = numpy_s / jax_s.
  ``numpy_tight_s``: the same loop at the reference tolerances (``speedup_vs_tight``).
* ``accuracy``: the error of gexplore and of the matched NumPy update against a tight
  reference, ``numpy_reps`` at its default tolerances (trust-exact dual to a gradient
  norm of 1e-10 plus a Brent polish of eta; L-BFGS-B D fit to a projected gradient of
  1e-10), on the same replay batch of every cell. Dual: ``eta_rel``, ``v_rel``
  (|v - v_ref| / |v_ref|), ``weights_rel_max`` (max |w - w_ref| / max w_ref),
  ``weights_l1_rel`` (sum |w - w_ref| / sum w_ref); ML fit: ``mean_in_sd`` (max
  |mu - mu_ref| / sqrt(D_ref)) and ``log_d_abs`` (max |log D - log D_ref|); each as
  the median and the maximum over the cells.
* Matched tolerances (``numpy_tolerances``): the NumPy update is made no more accurate
  than needed to match gexplore. On the first ``--calibration-cells`` cells (7, one per
  beta) the dual's ``dual_gtol`` is the loosest of ``DUAL_LADDER`` whose dual errors
  (median and maximum over those cells, every dual metric) are all no larger than
  gexplore's; then, with those weights, ``d_gtol`` is the loosest of ``D_LADDER`` whose
  ML errors (``mean_in_sd``, ``log_d_abs``) are no larger than gexplore's. gexplore's
  own settings are ``dual_maxiter`` (30) fixed Newton steps (``dual_tol`` 1e-3 is only
  reported) and an L-BFGS D fit to ``d_tol`` 1e-4 (at most ``d_maxiter`` 50) in float32;
  its errors against the float64 reference are mostly float32 rounding, not the
  tolerances, so the matched NumPy tolerances follow from the accuracy, not from
  copying the tolerance values. The chosen values, the ladders' errors and both
  accuracies are in the JSON.
* ``agreement``: gexplore (float32) against the float64 reference on the first
  ``--agreement-cells`` cells (7, one per beta), maxima over those cells; ``failed``
  names the metrics outside ``TOLERANCES``, ``ok`` is true if none is. Each tolerance
  is in the unit in which the update's output is used:

  - ``kl_abs`` |KL_jax - KL_np| <= 1e-3 nats: the reweighting's KL is the bound
    epsilon = 0.5 at the optimum, so this is 0.2 % of the step the bound allows.
  - ``eta_rel`` <= 1e-2, relative: eta scales every log weight.
  - ``weights_rel_max`` = max |w_jax - w_np| / max w_np and ``weights_l1_rel`` =
    sum |w_jax - w_np| / sum w_np, both <= 1e-2: the weights are what the ML fit sees,
    to 1 % of their size.
  - ``mean_in_sd`` = max |mu_jax - mu_np| / sqrt(D_np) <= 1e-2: the policy mean in units
    of the exploration sd it is sampled with. (A relative error of the mean,
    ``mean_rel``, is reported without a tolerance: entries of the mean near zero make it
    large where the policies are the same, 0.083 at beta = 1 on one H100 with
    ``mean_in_sd`` 2.8e-4.)
  - ``log_sd_abs`` = max |log sqrt(D_jax) - log sqrt(D_np)| <= 1e-2 over the entries
    where neither log D is within ``BOUND_MARGIN`` of a ``log_d_bounds`` edge: the
    exploration sd to 1 % relative. At a bound the value is the bound's, not a fitted
    one; ``d_bound_mismatch`` counts entries at a bound in one fit only (reported).
    ``log_d_abs`` (log D over all entries) is reported without a tolerance.

  Together the last two bound the KL between the two fitted policies to about
  0.5 (1e-2)^2 + 2 (1e-2)^2 = 2.5e-4 nats per entry; ``policy_kl`` reports it (summed
  over entries, no tolerance). eta, |v| (``v_rel``) and ``weights_max_abs`` (in units of
  the mean weight 1) are reported without a tolerance; ``ml_objective_gap``: the NumPy
  objective J (per valid step) at JAX's (mu, D) minus at NumPy's, both with NumPy's
  weights. ``same_weights_*`` isolate the ML fit: the reference's fit from JAX's own
  weights against JAX's fit. ``per_beta`` lists the main differences per cell.

  Measured on the 2-core CPU (float32, 70 cells; ``python -m benchmarks.reps_speed``):
  ``ok`` true, the largest value of each checked metric over the 7 cells ``kl_abs``
  4.8e-7, ``eta_rel`` 2.2e-5, ``weights_rel_max`` 1.8e-4, ``weights_l1_rel`` 8.0e-5,
  ``mean_in_sd`` 2.1e-4, ``log_sd_abs`` 6.6e-4 (no entry at a bound), ``policy_kl``
  8.1e-7 nats; with ``--x64`` JAX and NumPy agree to 1e-9 on the weights, so the
  float32 gap is precision: the whitening covariance of the 100 RFF differences has
  condition ~6e6 (``whiten_floor`` 1e-6 binds), float32 rounding of it moves the
  small-eigenvalue directions in which the ridge acts, and the weights follow. At
  beta = 0 the D likelihood is flat (theta is constant per rollout), which is where
  log D agrees least (docs/PERFORMANCE.md, item 13).

``--chunk N`` (not the default) runs ``jax.lax.map`` over chunks of N cells, each a
vmap, instead of one vmap over all cells (both programs; ignored where N does not
divide their cells).

Prints one JSON line ``{"benchmark": "reps_update", "cells", "jax_s", "jax_s_7",
"per_cell_ratio", "numpy_s", "speedup", "numpy_tolerances", "accuracy", "agreement",
"device", ...}``.

    python -m benchmarks.reps_speed [--cells 70] [--repeats 3] [--task balance|swingup]
                                    [--calibration-cells 7] [--agreement-cells 7]
                                    [--chunk N] [--x64] [--seed 0]
"""

from __future__ import annotations

import os

# The NumPy reference works on 50 x 50 (swing-up: 200 x 200) matrices per rollout;
# BLAS threads gain little at that size and cost a lot on a shared CPU, so pin them
# before NumPy loads (JAX does not use OpenBLAS).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import numpy_reps  # noqa: E402
from gexplore.core import features as feats
from gexplore import reps  # noqa: E402
from gexplore.config import load_config, make_env  # noqa: E402

CONFIGS = {"balance": "configs/fig3a_balance.toml", "swingup": "configs/fig4_swingup.toml"}

# Agreement tolerances (float32 JAX against the float64 NumPy reference), each in the
# unit in which the update is used (the module docstring says what each compares):
# weights relative to their own size, eta relative, KL in nats, and the fitted policy
# N(mu, D) in units of its own exploration sd.
TOLERANCES = {
    "kl_abs": 1e-3,            # nats: 0.2 % of the bound epsilon = 0.5
    "eta_rel": 1e-2,           # relative
    "weights_rel_max": 1e-2,   # of the largest weight
    "weights_l1_rel": 1e-2,    # sum |w - w_ref| / sum w_ref
    "mean_in_sd": 1e-2,        # max |mu - mu_ref| / sqrt(D_ref): a hundredth of the exploration sd
    "log_sd_abs": 1e-2,        # max |log sqrt(D) - log sqrt(D_ref)| over entries off the log D bounds
}
# log D within this distance of a log_d_bounds edge counts as at the bound
BOUND_MARGIN = 1e-3


def make_batches(task: str, cells: int, seed: int):
    """Inputs of reps_update for the first ``cells`` cells (trial-major), leaves (cells, ...)."""
    full = load_config(ROOT / CONFIGS[task], [f"seed={seed}"])
    cfg = full.reps
    env = make_env(full)
    betas = list(full.beta)
    trials = math.ceil(cells / len(betas))
    cell_beta = np.array([b for _ in range(trials) for b in betas][:cells])
    cell_trial = np.array([t for t in range(trials) for _ in betas][:cells])
    trial_keys = jax.random.split(jax.random.PRNGKey(seed), trials)
    exp = reps.make_experiment(cfg, env, num_iterations=full.iterations)
    p = float(env.termination_prob)
    f_policy = reps.policy_feature_fn(cfg, jnp.result_type(float))

    def one(key, beta):
        st = exp.init(key, {"beta": beta})
        rp = st.replay
        phi = feats.pendulum_rff(st.rff, rp.obs)
        phi_next = reps.reset_aware_next_features(feats.pendulum_rff(st.rff, rp.next_obs), st.phi0, p)
        return (phi, phi_next, rp.rewards, f_policy(rp.obs), rp.actions[..., 0], rp.mask, jnp.asarray(beta, phi.dtype),
                st.mean, st.d)

    dtype = jnp.result_type(float)
    batch = jax.jit(jax.vmap(one))(trial_keys[cell_trial], jnp.asarray(cell_beta, dtype))
    batch = jax.block_until_ready(batch)
    return cfg, batch, cell_beta, cell_trial


def numpy_settings(cfg, dtype) -> numpy_reps.Settings:
    """The reference's constants from the REPSConfig (and the JAX dtype's noise floor)."""
    ml = cfg.ml_settings()
    return numpy_reps.Settings(
        eta_bounds=tuple(cfg.eta_bounds), dual_ridge=cfg.dual_ridge, d_form=cfg.d_form, sigma=cfg.sigma,
        sigma_scale=cfg.sigma_scale, likelihood=cfg.likelihood, rounds=cfg.ml_rounds,
        log_d_bounds=tuple(cfg.log_d_bounds), mean_ridge=ml.mean_ridge,
        noise_floor_rel=100.0 * float(jnp.finfo(dtype).eps),
    )


# Tolerance ladders of the matched NumPy update, loosest first.
DUAL_LADDER = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 1e-4, 1e-6, 1e-8, 1e-10)
D_LADDER = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 1e-6, 1e-8, 1e-10)
DUAL_METRICS = ("eta_rel", "v_rel", "weights_rel_max", "weights_l1_rel")
ML_METRICS = ("mean_in_sd", "log_d_abs")


def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def dual_errors(eta, v, weights, ref) -> dict:
    """Errors of a dual solution (eta, v (k,), weights (R, H)) against a reference update."""
    w, w_ref = np.asarray(weights, float), ref["weights"]
    return {
        "eta_rel": rel(eta, ref["eta"]),
        "v_rel": float(np.linalg.norm(np.asarray(v, float) - ref["v"]) / np.linalg.norm(ref["v"])),
        "weights_rel_max": float(np.max(np.abs(w - w_ref)) / np.max(w_ref)),
        "weights_l1_rel": float(np.sum(np.abs(w - w_ref)) / np.sum(w_ref)),
    }


def ml_errors(mean, d, ref) -> dict:
    """Errors of an ML fit (mean (d,), D (d,)) against a reference update."""
    mean, d = np.asarray(mean, float), np.asarray(d, float)
    return {
        "mean_in_sd": float(np.max(np.abs(mean - ref["mean"]) / np.sqrt(ref["d"]))),
        "log_d_abs": float(np.max(np.abs(np.log(d) - np.log(ref["d"])))),
    }


def sd_agreement(mean, d, mean_ref, d_ref, log_d_bounds) -> dict:
    """The fitted policy against the reference's in units of its exploration sd.

    ``log_sd_abs``: max |log sqrt(D) - log sqrt(D_ref)| over the entries where neither
    log D is within ``BOUND_MARGIN`` of a ``log_d_bounds`` edge (0 if there is none);
    ``d_bound_mismatch``: entries at a bound in one fit and not in the other;
    ``policy_kl``: KL(N(mu, D) || N(mu_ref, D_ref)) over all entries (nats).
    """
    mean, d, mean_ref, d_ref = (np.asarray(x, float) for x in (mean, d, mean_ref, d_ref))
    lo, hi = log_d_bounds
    at = lambda x: (np.log(x) <= lo + BOUND_MARGIN) | (np.log(x) >= hi - BOUND_MARGIN)
    at_j, at_ref = at(np.broadcast_to(d, mean.shape)), at(np.broadcast_to(d_ref, mean.shape))
    free = ~at_j & ~at_ref
    diff = 0.5 * np.abs(np.log(np.broadcast_to(d, mean.shape)) - np.log(np.broadcast_to(d_ref, mean.shape)))
    ratio = np.broadcast_to(d / d_ref, mean.shape)
    kl = 0.5 * np.sum(ratio - 1.0 - np.log(ratio) + (mean - mean_ref) ** 2 / np.broadcast_to(d_ref, mean.shape))
    return {
        "log_sd_abs": float(np.max(diff[free])) if np.any(free) else 0.0,
        "d_bound_mismatch": float(np.sum(at_j != at_ref)),
        "policy_kl": float(kl),
    }


def summarise(errors: list[dict], keys) -> dict:
    """{metric: {"median", "max"}} over cells."""
    return {k: {"median": float(np.median([e[k] for e in errors])), "max": float(max(e[k] for e in errors))}
            for k in keys}


def within(candidate: dict, target: dict) -> bool:
    """Every metric's median and maximum no larger than the target's."""
    return all(candidate[k][q] <= target[k][q] for k in target for q in ("median", "max"))


def cell_args(host, c):
    """The numpy_reps.update arguments of cell c (all but epsilon and the settings)."""
    return tuple(x[c] for x in host)


def numpy_dual(args, epsilon, settings):
    vf, nvf, r, _, _, mask = args[:6]
    k = vf.shape[-1]
    return numpy_reps.solve_dual(r.reshape(-1), vf.reshape(-1, k), nvf.reshape(-1, k), epsilon, mask.reshape(-1),
                                 settings)


def calibrate(host, refs, jax_dual, jax_ml, cell_beta, epsilon, tight, cells):
    """Loosest ``dual_gtol`` and then ``d_gtol`` whose errors are within gexplore's (first ``cells`` cells)."""
    shape = host[2].shape[1:]
    jax_dual_err = summarise([dual_errors(jax_dual.eta[c], jax_dual.v[c], jax_dual.weights[c], refs[c])
                              for c in range(cells)], DUAL_METRICS)
    jax_ml_err = summarise([ml_errors(jax_ml.mean[c], jax_ml.d[c], refs[c]) for c in range(cells)], ML_METRICS)
    dual_trace, ml_trace = [], []
    dual_gtol, weights = DUAL_LADDER[-1], None
    for tol in DUAL_LADDER:
        s = dataclasses.replace(tight, dual_gtol=tol)
        sols = [numpy_dual(cell_args(host, c), epsilon, s) for c in range(cells)]
        err = summarise([dual_errors(x["eta"], x["v"], x["weights"].reshape(shape), refs[c])
                         for c, x in enumerate(sols)], DUAL_METRICS)
        dual_trace.append({"dual_gtol": tol, "errors": err})
        weights = [x["weights"].reshape(shape) for x in sols]
        if within(err, jax_dual_err):
            dual_gtol = tol
            break
    d_gtol = D_LADDER[-1]
    for tol in D_LADDER:
        s = dataclasses.replace(tight, dual_gtol=dual_gtol, d_gtol=tol)
        fits = []
        for c in range(cells):
            F, A, M, beta, mean, d0 = host[3][c], host[4][c], host[5][c], float(cell_beta[c]), host[7][c], host[8][c]
            fits.append(numpy_reps.weighted_ml(F, A, weights[c], M, beta, mean, d0, s))
        err = summarise([ml_errors(f["mean"], f["d"], refs[c]) for c, f in enumerate(fits)], ML_METRICS)
        ml_trace.append({"d_gtol": tol, "errors": err})
        if within(err, jax_ml_err):
            d_gtol = tol
            break
    return dual_gtol, d_gtol, {"cells": cells, "gexplore": {**jax_dual_err, **jax_ml_err},
                               "dual_ladder": dual_trace, "d_ladder": ml_trace}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", type=int, default=70)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--task", choices=sorted(CONFIGS), default="balance")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--calibration-cells", type=int, default=7)
    p.add_argument("--agreement-cells", type=int, default=7)
    p.add_argument("--chunk", type=int, default=0, help="lax.map over chunks of this many cells (0: one vmap)")
    p.add_argument("--x64", action="store_true", help="run the JAX side in float64 (an agreement check)")
    args = p.parse_args(argv)
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    small = min(7, args.cells)
    n_cal = max(1, min(args.calibration_cells, args.cells))
    n_agree = max(1, min(args.agreement_cells, args.cells))

    wall = time.perf_counter()
    cfg, batch, cell_beta, _ = make_batches(args.task, args.cells, args.seed)
    dtype = batch[0].dtype
    eps = jnp.asarray(cfg.epsilon, dtype)
    update = jax.vmap(functools.partial(reps.reps_update, cfg=cfg), in_axes=(0,) * 9 + (None,))

    def program(cells):
        chunk = args.chunk
        if not (chunk and chunk < cells and cells % chunk == 0):
            return jax.jit(update), cells

        def mapped(*xs):
            parts = [x.reshape(-1, chunk, *x.shape[1:]) for x in xs[:-1]]
            out = jax.lax.map(lambda ys: update(*ys, xs[-1]), parts)
            return jax.tree.map(lambda y: y.reshape(-1, *y.shape[2:]), out)

        return jax.jit(mapped), chunk

    def timed(cells):
        fn, chunk = program(cells)
        xs = [x[:cells] for x in batch]
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*xs, eps))
        compile_s = time.perf_counter() - start
        runs = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            out = jax.block_until_ready(fn(*xs, eps))
            runs.append(time.perf_counter() - start)
        return out, compile_s, runs, chunk

    out_small, compile_small, runs_small, _ = timed(small)
    out, compile_s, runs, chunk = timed(args.cells)
    jax_s, jax_s_small = min(runs), min(runs_small)
    del out_small

    # the tight reference on every cell, then the calibration and the matched loop
    tight = numpy_settings(cfg, dtype)
    host = [np.asarray(x) for x in batch]
    epsilon = float(cfg.epsilon)

    def numpy_loop(settings):
        results, stamps = [], []
        start = time.perf_counter()
        for c in range(args.cells):
            results.append(numpy_reps.update(*cell_args(host, c), epsilon, settings))
            stamps.append(time.perf_counter() - start)
        return results, stamps

    refs, tight_stamps = numpy_loop(tight)
    dual, ml = jax.tree.map(np.asarray, out.dual), jax.tree.map(np.asarray, out.ml)
    dual_gtol, d_gtol, calibration = calibrate(host, refs, dual, ml, cell_beta, epsilon, tight, n_cal)
    matched = dataclasses.replace(tight, dual_gtol=dual_gtol, d_gtol=d_gtol)
    mine, stamps = numpy_loop(matched)
    numpy_s, numpy_tight_s = stamps[-1], tight_stamps[-1]

    jax_err = [{**dual_errors(dual.eta[c], dual.v[c], dual.weights[c], refs[c]),
                **ml_errors(ml.mean[c], ml.d[c], refs[c])} for c in range(args.cells)]
    np_err = [{**dual_errors(m["eta"], m["v"], m["weights"], refs[c]), **ml_errors(m["mean"], m["d"], refs[c])}
              for c, m in enumerate(mine)]
    accuracy = {
        "cells": args.cells,
        "reference": {"dual_gtol": tight.dual_gtol, "d_gtol": tight.d_gtol, "dtype": "float64"},
        "gexplore": summarise(jax_err, DUAL_METRICS + ML_METRICS),
        "numpy": summarise(np_err, DUAL_METRICS + ML_METRICS),
    }
    iterations = lambda rs, key: float(np.mean([r[key] for r in rs]))

    per_cell = []
    for c in range(n_agree):
        r = refs[c]
        F, A, M = host[3][c], host[4][c], host[5][c]
        beta = float(cell_beta[c])
        W, Wj = r["weights"], dual.weights[c].astype(float)
        mu_j, d_j = ml.mean[c].astype(float), ml.d[c].astype(float)
        # the ML fit alone: the reference's fit from JAX's weights against JAX's fit
        same = numpy_reps.weighted_ml(F, A, Wj, M, beta, host[7][c], host[8][c], tight)
        j_at = lambda w, mu, d: numpy_reps.ml_objective(d, F, A, w, M, mu, beta, tight)
        per_cell.append({
            "kl_abs": abs(float(dual.kl[c]) - r["kl"]),
            "eta_rel": rel(dual.eta[c], r["eta"]),
            "v_rel": float(np.linalg.norm(dual.v[c] - r["v"]) / np.linalg.norm(r["v"])),
            "weights_rel_max": float(np.max(np.abs(Wj - W)) / np.max(W)),
            "weights_l1_rel": float(np.sum(np.abs(Wj - W)) / np.sum(W)),
            "weights_max_abs": float(np.max(np.abs(Wj - W))),
            "mean_rel": rel(mu_j, r["mean"]),
            "mean_in_sd": float(np.max(np.abs(mu_j - r["mean"]) / np.sqrt(r["d"]))),
            "log_d_abs": float(np.max(np.abs(np.log(d_j) - np.log(r["d"])))),
            **sd_agreement(mu_j, d_j, r["mean"], r["d"], cfg.log_d_bounds),
            "ml_objective_gap": float(j_at(W, mu_j, d_j) - r["objective"]),
            "same_weights_mean_rel": rel(mu_j, same["mean"]),
            "same_weights_log_d_abs": float(np.max(np.abs(np.log(d_j) - np.log(same["d"])))),
            "same_weights_objective_gap": float(j_at(Wj, mu_j, d_j) - same["objective"]),
        })
    agreement = {key: max(cell[key] for cell in per_cell) for key in per_cell[0]}
    agreement["failed"] = [key for key, tol in TOLERANCES.items() if not agreement[key] <= tol]
    agreement["ok"] = not agreement["failed"]
    agreement["tolerances"] = TOLERANCES
    agreement["cells"] = n_agree
    agreement["per_beta"] = {
        f"{cell_beta[c]:g}": {key: float(f"{per_cell[c][key]:.3g}") for key in ("weights_rel_max", "mean_in_sd", "log_sd_abs",
                                                                       "policy_kl", "same_weights_log_d_abs")}
        for c in range(n_agree)
    }

    result = {
        "benchmark": "reps_update",
        "task": args.task,
        "cells": args.cells,
        "rollouts": int(batch[2].shape[1]),
        "horizon": int(batch[2].shape[2]),
        "value_features": int(batch[0].shape[-1]),
        "policy_features": int(batch[3].shape[-1]),
        "jax_dtype": str(dtype),
        "jax_compile_s": compile_s,
        "jax_s": jax_s,
        "jax_s_all": runs,
        "jax_chunk": chunk,
        "jax_compile_s_7": compile_small,
        "jax_s_7": jax_s_small,
        "jax_s_7_all": runs_small,
        "per_cell_ratio": (jax_s / args.cells) / (jax_s_small / small),
        "numpy_s": numpy_s,
        "numpy_s_per_cell": numpy_s / args.cells,
        "numpy_s_per_cell_7": stamps[small - 1] / small,
        "numpy_cells_timed": args.cells,
        "numpy_tolerances": {"dual_gtol": dual_gtol, "d_gtol": d_gtol,
                             "dual_iterations_mean": iterations(mine, "dual_iterations"),
                             "d_iterations_mean": iterations(mine, "d_iterations")},
        "speedup": numpy_s / jax_s,
        "numpy_tight_s": numpy_tight_s,
        "numpy_tight_iterations": {"dual_iterations_mean": iterations(refs, "dual_iterations"),
                                   "d_iterations_mean": iterations(refs, "d_iterations")},
        "speedup_vs_tight": numpy_tight_s / jax_s,
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
        "accuracy": accuracy,
        "calibration": calibration,
        "agreement": agreement,
        "wall_s": time.perf_counter() - wall,
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
