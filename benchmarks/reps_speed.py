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

Measured:

* ``jax_s``: ``jax.jit(jax.vmap(gexplore.reps.reps_update))`` over all cells, one
  call, best of ``--repeats`` after one compiling call (compilation excluded),
  ``block_until_ready``. Default device (runs unchanged on a GPU).
* ``numpy_s_per_cell``: ``benchmarks/numpy_reps.update`` (float64, host CPU) looped
  over the first ``--numpy-cells`` cells (default 7, one per beta), total time
  divided by that count; ``numpy_s`` = that x cells (linear scaling, stated as
  ``numpy_scaled_from_cells`` in the JSON). ``speedup`` = numpy_s / jax_s.
* ``agreement`` on those cells (JAX float32 unless ``--x64``, NumPy float64), maxima
  over the cells: |KL_jax - KL_np|; eta, |v| (``v_rel``, no tolerance) and the policy
  mean relative to NumPy's (``mean_in_sd``: the mean's difference in units of
  sqrt(D_np)); weights as ``weights_rel_max`` = max |w_jax - w_np| / max w_np and
  ``weights_l1_rel`` = sum |w_jax - w_np| / sum w_np (``weights_max_abs``, in units of
  the mean weight 1, is reported without a tolerance); D as |log D_jax - log D_np|;
  ``ml_objective_gap``: the NumPy objective J (per valid step) at JAX's (mu, D) minus
  at NumPy's, both with NumPy's weights. ``same_weights_*`` isolate the ML fit: the
  reference's fit from JAX's own weights against JAX's fit. ``per_beta`` lists the
  main differences per cell (one cell per beta by default); ``failed`` names the
  metrics outside ``TOLERANCES``, ``ok`` is true if none is.

  Measured on the 2-core CPU (float32): the dual agrees to ~0.3-0.7% of the largest
  weight; with ``--x64`` JAX and NumPy agree to 1e-9 on the weights, so the float32
  gap is precision: the whitening covariance of the 100 RFF differences has condition
  ~6e6 (``whiten_floor`` 1e-6 binds), float32 rounding of it moves the small-eigenvalue
  directions in which the ridge acts, and the weights follow. At beta = 0 the D
  likelihood is flat (theta is constant per rollout) and float32 evaluates it only to
  ~1e-4 relative, so JAX's line search fails early and D can be off by ~0.1-0.25 in
  log D (mean_rel and log_d_abs exceed 1e-2 there; ``ok`` false); for beta >= 0.1 the
  ML fits agree to ~1e-3.

``--chunk N`` (not the default) runs ``jax.lax.map`` over chunks of N cells, each a
vmap, instead of one vmap over all cells (see the report: one vmap over 70 cells is
much slower than 10 chunks of 7 on a CPU).

Prints one JSON line ``{"benchmark": "reps_update", "cells", "jax_s", "numpy_s_per_cell",
"numpy_s", "speedup", "device", "agreement": {...}, ...}``.

    python -m benchmarks.reps_speed [--cells 70] [--numpy-cells 7] [--repeats 2] [--task balance|swingup]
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
from gexplore import features as feats  # noqa: E402
from gexplore import reps  # noqa: E402
from gexplore.config import load_config, make_env  # noqa: E402

CONFIGS = {"balance": "configs/fig3a_balance.toml", "swingup": "configs/fig4_swingup.toml"}

# Agreement tolerances (float32 JAX against float64 NumPy; see the module docstring).
TOLERANCES = {
    "kl_abs": 1e-3,
    "eta_rel": 1e-2,
    "weights_rel_max": 1e-2,
    "weights_l1_rel": 1e-2,
    "mean_rel": 1e-2,
    "log_d_abs": 1e-2,
}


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
    exp = reps.make_experiment(cfg, env)
    p = float(env.termination_prob)
    f_policy = reps.policy_feature_fn(cfg, jnp.result_type(float))

    def one(key, beta):
        st = exp.init(key, {"beta": beta})
        rp = st.replay
        phi = feats.pendulum_rff(st.rff, rp.obs)
        phi_next = reps.reset_aware_next_features(feats.pendulum_rff(st.rff, rp.next_obs), st.phi0, p)
        return (phi, phi_next, rp.rewards, f_policy(rp.obs), rp.actions, rp.mask, jnp.asarray(beta, phi.dtype),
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


def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", type=int, default=70)
    p.add_argument("--numpy-cells", type=int, default=7)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--task", choices=sorted(CONFIGS), default="balance")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=0, help="lax.map over chunks of this many cells (0: one vmap)")
    p.add_argument("--x64", action="store_true", help="run the JAX side in float64 (an agreement check)")
    args = p.parse_args(argv)
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    n_np = max(1, min(args.numpy_cells, args.cells))

    wall = time.perf_counter()
    cfg, batch, cell_beta, _ = make_batches(args.task, args.cells, args.seed)
    dtype = batch[0].dtype
    eps = jnp.asarray(cfg.epsilon, dtype)

    update = jax.vmap(functools.partial(reps.reps_update, cfg=cfg), in_axes=(0,) * 9 + (None,))
    if args.chunk and args.chunk < args.cells:
        if args.cells % args.chunk:
            p.error(f"--chunk {args.chunk} must divide --cells {args.cells}")

        def mapped(*xs):
            parts = [x.reshape(-1, args.chunk, *x.shape[1:]) for x in xs[:-1]]
            out = jax.lax.map(lambda ys: update(*ys, xs[-1]), parts)
            return jax.tree.map(lambda y: y.reshape(-1, *y.shape[2:]), out)

        fn = jax.jit(mapped)
    else:
        fn = jax.jit(update)
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*batch, eps))
    compile_s = time.perf_counter() - start
    runs = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*batch, eps))
        runs.append(time.perf_counter() - start)
    jax_s = min(runs)

    settings = numpy_settings(cfg, dtype)
    host = [np.asarray(x) for x in batch]
    start = time.perf_counter()
    ref = [
        numpy_reps.update(*(x[c] for x in host), float(cfg.epsilon), settings)
        for c in range(n_np)
    ]
    numpy_s_per_cell = (time.perf_counter() - start) / n_np

    dual, ml = jax.tree.map(np.asarray, out.dual), jax.tree.map(np.asarray, out.ml)
    per_cell = []
    for c, r in enumerate(ref):
        F, A, M = host[3][c], host[4][c], host[5][c]
        beta = float(cell_beta[c])
        W, Wj = r["weights"], dual.weights[c].astype(float)
        mu_j, d_j = ml.mean[c].astype(float), ml.d[c].astype(float)
        # the ML fit alone: the reference's fit from JAX's weights against JAX's fit
        same = numpy_reps.weighted_ml(F, A, Wj, M, beta, host[7][c], host[8][c], settings)
        j_at = lambda w, mu, d: numpy_reps.ml_objective(d, F, A, w, M, mu, beta, settings)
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
            "ml_objective_gap": float(j_at(W, mu_j, d_j) - r["objective"]),
            "same_weights_mean_rel": rel(mu_j, same["mean"]),
            "same_weights_log_d_abs": float(np.max(np.abs(np.log(d_j) - np.log(same["d"])))),
            "same_weights_objective_gap": float(j_at(Wj, mu_j, d_j) - same["objective"]),
        })
    agreement = {key: max(cell[key] for cell in per_cell) for key in per_cell[0]}
    agreement["failed"] = [key for key, tol in TOLERANCES.items() if not agreement[key] <= tol]
    agreement["ok"] = not agreement["failed"]
    agreement["tolerances"] = TOLERANCES
    agreement["cells"] = n_np
    agreement["per_beta"] = {
        f"{cell_beta[c]:g}": {key: float(f"{per_cell[c][key]:.3g}") for key in ("weights_rel_max", "mean_rel", "log_d_abs",
                                                                       "same_weights_log_d_abs")}
        for c in range(n_np)
    }

    numpy_s = numpy_s_per_cell * args.cells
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
        "jax_chunk": args.chunk if args.chunk and args.chunk < args.cells else args.cells,
        "numpy_s_per_cell": numpy_s_per_cell,
        "numpy_s": numpy_s,
        "numpy_scaled_from_cells": n_np,
        "speedup": numpy_s / jax_s,
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
        "agreement": agreement,
        "wall_s": time.perf_counter() - wall,
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
