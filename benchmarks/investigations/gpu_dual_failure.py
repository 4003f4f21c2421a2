"""Which stage of the REPS dual goes non-finite on a GPU (Fig. 3a, iteration 1)?

Builds the iteration-1 replays of the Fig. 3a grid (configs/fig3a_balance.toml: the
Experiment's ``init(key, hyper)`` with the sweep's per-cell keys, fold_in(split(
PRNGKey(seed))[0], trial), beta outer and trial inner) on the CPU, so that every
backend sees the same float32 inputs, then on each backend (cpu, and gpu where there is
one) under jit + vmap over the cells:

1. ``library``: ``reps.solve_dual`` as the learner calls it; a fallback of
   ``finish_dual`` (non-finite result) shows as kl == 0.
2. ``staged``: a copy of the same pipeline, stage by stage, with diagnostics per cell:
   standardise -> whiten (cov, Cholesky pivots, L^{-1} rows) -> Newton (incl. its
   solve_spd) -> bisection (log eta) -> back-substitution v = s L^{-T} v' -> finish.
   It reports the first stage that produces a non-finite value, the smallest raw
   Cholesky pivot relative to the whitening floor f, how many pivots were clamped, and
   |L^{-T} v'|.
3. ``fixed=NAME``: the staged pipeline with each candidate fix of :data:`FIXES`, and
   its agreement with the CPU's library solution:
   floor   squared whitening pivots clamped to f instead of tiny;
   bounded that, and |L_ij| <= sqrt(a_ii) (a Gill-Murray-style modified Cholesky);
   highest the Cholesky / triangular-solve / covariance products with an explicit
           precision=HIGHEST; mulsum: the same products without a dot;
   qr      L = R^T of a Householder QR of [centred / sqrt(n); sqrt(f) I], so that
           S = C^T C / n is never formed (the recommended fix: see below).
4. A cross-check (the whitening matrix from backend A factorised on backend B, three
   ways), a micro test of float32 products against float64, and (``--sweep-iterations
   N``) the sweep's own program (gexplore.sweep.grid_program) with a fix patched into
   reps' whiten_rows (``--fix``, default qr),
   plus the unpatched program with ``--sweep-baseline``; ``--fix auto`` picks the fix
   with no fallback closest to the CPU library solution instead.

Why (measured on one H200, jax 0.11.2, and on the CPU here): S, the centred
covariance of phi' - phi, has ~68 of its 100 eigenvalues at 0, so ~68 Schur
complements of S + f I equal f (exact minimum 1.00004..1.06 f over the 70 cells), and
f = 1e-6 max diag S is only ~8 float32 ulps of max diag S. Forming S and eliminating
in float32 leaves errors of that size; the CPU happens to stay above f, the GPU drops
below f in 58 of 70 cells and to <= 0 in 26, where the clamp to tiny makes
1/sqrt(tiny) ~ 1e19 and the whitening overflows (first non-finite stage: the whitening
Cholesky in 24 cells, the whitened rows in 2), so finish_dual falls back (kl = 0).
Clamps only hide this (floor: 12 left; bounded: 0 left, but the answer changes where
they act); the QR never squares the conditioning (its L is within 1.3e-5 of the float64
factor, the float32 Cholesky's within 5.6e-3).

Also the replays built on the default device (the GPU) are run through ``library``, to
show whether GPU-built replays fail more than CPU-built ones. Prints progress lines and
one JSON line at the end (``--json PATH`` also writes it to a file).

    python -m benchmarks.investigations.gpu_dual_failure                 # all 70 cells
    python -m benchmarks.investigations.gpu_dual_failure --trials 2      # 14 cells, quick CPU check
    python -m benchmarks.investigations.gpu_dual_failure --sweep-iterations 30 --sweep-baseline  # on a GPU
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

import jax  # noqa: E402

jax.config.update("jax_default_matmul_precision", "highest")   # as gexplore's solvers run (gexplore.numerics.linalg)
import jax.numpy as jnp  # noqa: E402

from gexplore import registry
from gexplore.core import features as feats
from gexplore import reps  # noqa: E402
from gexplore.config import load_config, make_env  # noqa: E402
from gexplore.numerics.linalg import equilibrated, householder_lower  # noqa: E402

STAGES = ("standardise", "whiten_chol", "whiten_rows", "newton", "bisection", "backsub", "finish")


# ------------------------------------------------------------------ replays


def cell_inputs(cfg, trials: int | None, betas):
    """(keys (C, 2), beta (C,)) in the sweep's order: beta outer, trial inner."""
    trials = cfg.trials if trials is None else trials
    betas = list(cfg.beta) if betas is None else betas
    stream = jax.random.split(jax.random.PRNGKey(cfg.seed))[0]
    b, t = np.meshgrid(np.asarray(betas, float), np.arange(trials), indexing="ij")
    keys = jax.vmap(lambda i: jax.random.fold_in(stream, i))(jnp.asarray(t.ravel().astype(np.int32)))
    return np.asarray(keys), b.ravel().astype(np.float32), t.ravel()


def make_prepare(cfg):
    """prepare(key, beta) -> (rewards (n,), phi (n, k), phi_next (n, k), mask (n,)) of iteration 1."""
    env = make_env(cfg)
    exp = registry.make_experiment(cfg)
    p = float(getattr(env, "termination_prob", 0.0))

    def prepare(key, beta):
        state = exp.init(key, {"beta": beta})
        rp = state.replay
        phi = feats.pendulum_rff(state.rff, rp.obs)
        phi_next = reps.reset_aware_next_features(feats.pendulum_rff(state.rff, rp.next_obs), state.phi0, p)
        k = phi.shape[-1]
        return rp.rewards.reshape(-1), phi.reshape(-1, k), phi_next.reshape(-1, k), rp.mask.reshape(-1)

    return prepare


# ------------------------------------------------------------------ staged copy of solve_dual
#
# The same arithmetic as gexplore.reps.dual.solve_dual / gexplore.numerics.linalg, written out here
# (not imported: private helpers move) with counters. ``pivot_floor`` is the candidate
# fix: None = the library's clamp to the smallest normal number; a value = clamp each
# squared pivot to that value.


HIGHEST = jax.lax.Precision.HIGHEST


def matvec(mode):
    """A @ x as the library writes it ("dot": precision from jax_default_matmul_precision),
    with an explicit precision=HIGHEST ("highest"), or without a dot at all ("mulsum")."""
    if mode == "dot":
        return lambda A, x: A @ x
    if mode == "highest":
        return lambda A, x: jnp.matmul(A, x, precision=HIGHEST)
    if mode == "mulsum":
        return lambda A, x: jnp.sum(A * x[None, :], axis=1) if x.ndim == 1 else jnp.sum(A[:, :, None] * x[None], axis=1)
    raise ValueError(mode)


def cholesky_diag(a, pivot_floor=None, bounded=False, mode="dot"):
    """(L, raw pivots v_jj before the clamp) for symmetric positive definite a (n, n).

    pivot_floor None and bounded False: gexplore.numerics.linalg.cholesky (squared pivots clamped
    to tiny). pivot_floor: squared pivots clamped to it instead. bounded: also
    pivot^2 >= max_{i>j} v_i^2 / a_ii, so that |L_ij| <= sqrt(a_ii), the bound every
    exact Cholesky factor of a PSD matrix obeys (sum_k L_ik^2 = a_ii); inactive for an
    exactly PSD a, it makes L L^T = a + a non-negative diagonal where rounding broke
    it (a modified Cholesky in the manner of Gill & Murray).
    """
    n = a.shape[-1]
    tiny = jnp.finfo(a.dtype).tiny
    clamp = tiny if pivot_floor is None else jnp.maximum(pivot_floor, tiny)
    idx = jnp.arange(n)
    diag = jnp.maximum(jnp.diagonal(a), tiny)
    mv = matvec(mode)

    def column(chol, j):
        v = a[:, j] - mv(chol, chol[j, :])
        sq = jnp.maximum(v[j], clamp)
        if bounded:
            sq = jnp.maximum(sq, jnp.max(jnp.where(idx > j, v * v / diag, 0.0)))
        pivot = jnp.sqrt(sq)
        col = jnp.where(idx > j, v / pivot, 0.0).at[j].set(pivot)
        return chol.at[:, j].set(col), v[j]

    chol, raw = jax.lax.scan(column, jnp.zeros_like(a), idx)
    return chol, raw


def solve_lower(chol, b, transpose=False, mode="dot"):
    vector = b.ndim == 1
    mv = matvec(mode)
    rhs = b[:, None] if vector else b
    n = chol.shape[0]
    order = jnp.arange(n)[::-1] if transpose else jnp.arange(n)

    def row(x, j):
        coeff = chol[:, j] if transpose else chol[j, :]
        value = (rhs[j] - (coeff @ x if mode == "dot" else mv(x.T, coeff))) / chol[j, j]
        return x.at[j].set(value), None

    x, _ = jax.lax.scan(row, jnp.zeros_like(rhs), order)
    return x[:, 0] if vector else x


def solve_spd(a, b, mode="dot"):
    """gexplore.numerics.linalg.solve_spd, returning also the smallest raw pivot of its Cholesky."""
    scaled, scale = equilibrated(a)
    chol, raw = cholesky_diag(scaled, mode=mode)
    rhs = b * (scale if b.ndim == 1 else scale[:, None])
    y = solve_lower(chol, solve_lower(chol, rhs, mode=mode), transpose=True, mode=mode)
    return y * (scale if b.ndim == 1 else scale[:, None]), jnp.min(raw)


def _dual_terms(z, x, mask, eta, v, eps, ridge):
    valid = mask > 0
    u = jnp.where(valid, (z + x @ v) / eta, -jnp.inf)
    lme = reps.masked_log_mean_exp(u, mask)
    p = jnp.where(valid, jnp.exp(u - lme), 0.0) / jnp.maximum(jnp.sum(mask), 1.0)
    u = jnp.where(valid, u, 0.0)
    xbar, ubar = x.T @ p, p @ u
    xc, uc = x - xbar, u - ubar
    pxc = p[:, None] * xc
    value = eta * eps + eta * lme + 0.5 * ridge * jnp.sum(v**2)
    grad = jnp.concatenate([(eps + lme - ubar)[None], xbar + ridge * v])
    h_vv = xc.T @ pxc / eta + ridge * jnp.eye(x.shape[1], dtype=x.dtype)
    h_ve = -(pxc.T @ uc) / eta
    h_ee = p @ uc**2 / eta
    hess = jnp.block([[h_ee[None, None], h_ve[None, :]], [h_ve[:, None], h_vv]])
    return value, grad, hess


def _dual_value(z, x, mask, eta, v, eps, ridge):
    u = (z + x @ v) / eta
    return eta * eps + eta * reps.masked_log_mean_exp(u, mask) + 0.5 * ridge * jnp.sum(v**2)


def newton_dual(z, x, mask, eps, lo, hi, ridge, iterations, steps=16, mode="dot"):
    """gexplore.reps.dual._newton_dual with counters: (v, eta, bad_steps, stalls, min_pivot)."""
    dtype = x.dtype
    k = x.shape[1]
    v0 = jnp.zeros((k,), dtype)
    eta0 = jnp.exp(reps.log_eta_for_kl(z, mask, eps, jnp.log(lo), jnp.log(hi)))
    lengths = 0.5 ** jnp.arange(steps, dtype=dtype)

    def body(_, carry):
        eta, v, bad, stall, minpiv = carry
        value, grad, hess = _dual_terms(z, x, mask, eta, v, eps, ridge)
        jitter = 1e-7 * jnp.maximum(jnp.max(jnp.diagonal(hess)), jnp.finfo(dtype).tiny)
        step, piv = solve_spd(hess + jitter * jnp.eye(k + 1, dtype=dtype), grad, mode)
        finite = jnp.all(jnp.isfinite(step))
        step = jnp.where(finite, step, 0.0)
        etas = jnp.clip(eta - lengths * step[0], lo, hi)
        vs = v[None, :] - lengths[:, None] * step[None, 1:]
        values = jax.vmap(_dual_value, in_axes=(None, None, None, 0, 0, None, None))(z, x, mask, etas, vs, eps, ridge)
        ok = jnp.isfinite(values) & (values <= value)
        first = jnp.argmax(ok)
        take = ok[first]
        return (jnp.where(take, etas[first], eta), jnp.where(take, vs[first], v),
                bad + (~finite), stall + (~take), jnp.minimum(minpiv, piv))

    init = (eta0, v0, jnp.int32(0), jnp.int32(0), jnp.asarray(jnp.inf, dtype))
    eta, v, bad, stall, minpiv = jax.lax.fori_loop(0, iterations, body, init)
    return v, eta, bad, stall, minpiv


FIXES = {
    # name: (squared pivots clamped to this x f instead of tiny, |L_ij| <= sqrt(a_ii) bound,
    #        how the Cholesky / triangular solves / covariance compute their products)
    "floor": (1.0, False, "dot"),
    "bounded": (1.0, True, "dot"),
    "highest": (None, False, "highest"),
    "mulsum": (None, False, "mulsum"),
    "qr": None,   # L = R^T from a Householder QR of [centred / sqrt(n); sqrt(f) I]: S never formed
}


def qr_whitening(x, mask, whiten_floor):
    """(L, f, centred): L = chol(S + f I) by :func:`householder_lower` of [C / sqrt(n); sqrt(f) I],
    C the centred rows of x (0 at masked rows), S = C^T C / n, f = whiten_floor x max diag S."""
    k = x.shape[-1]
    count = jnp.maximum(jnp.sum(mask), 1.0)
    centred = jnp.where(mask[:, None] > 0, x - jnp.sum(x, axis=0) / count, 0.0)
    floor = whiten_floor * jnp.maximum(jnp.max(jnp.sum(centred * centred, axis=0) / count), jnp.finfo(x.dtype).tiny)
    stacked = jnp.concatenate([centred / jnp.sqrt(count), jnp.sqrt(floor) * jnp.eye(k, dtype=x.dtype)], axis=0)
    return householder_lower(stacked), floor, centred


def fix_mode(fix):
    return "dot" if fix in (None, "qr") else FIXES[fix][2]


def covariance(centred, count, mode):
    if mode == "dot":
        return centred.T @ centred / count
    return jnp.matmul(centred.T, centred, precision=HIGHEST) / count


def whitening_factor(a, floor, fix=None):
    """The whitening Cholesky of a = S + f I: the library's (fix None) or a candidate fix."""
    if fix is None:
        return cholesky_diag(a)
    rel, bounded, mode = FIXES[fix]
    return cholesky_diag(a, None if rel is None else rel * floor, bounded, mode)


def staged_dual(rewards, features, next_features, mask, epsilon, *, fix=None,
                eta_bounds=(1e-4, 1e4), dual_ridge=1e-3, whiten_floor=1e-6, maxiter=30):
    """solve_dual's stages with diagnostics; ``fix``: a key of :data:`FIXES` (None: as the library)."""
    dtype = jnp.float32
    m = (mask > 0).astype(dtype)
    valid = m > 0
    fin = lambda x: jnp.all(jnp.isfinite(x))
    dphi = jnp.where(valid[:, None], (next_features - features).astype(dtype), 0.0)
    z, scale = reps.standardise_rewards(rewards.astype(dtype), m)
    ok_std = fin(z) & fin(scale)
    # whiten_rows, written out
    k = dphi.shape[-1]
    count = jnp.maximum(jnp.sum(m), 1.0)
    centred = jnp.where(valid[:, None], dphi - jnp.sum(dphi, axis=0) / count, 0.0)
    mode = fix_mode(fix)
    if fix == "qr":
        chol, floor, _ = qr_whitening(dphi, m, whiten_floor)
        raw = jnp.diagonal(chol) ** 2
        cov = chol @ chol.T - floor * jnp.eye(k, dtype=dtype)     # for the returned matrix only
    else:
        cov = covariance(centred, count, mode)
        floor = whiten_floor * jnp.maximum(jnp.max(jnp.diagonal(cov)), jnp.finfo(dtype).tiny)
        chol, raw = whitening_factor(cov + floor * jnp.eye(k, dtype=dtype), floor, fix)
    ok_chol = fin(chol)
    x = solve_lower(chol, dphi.T, mode=mode).T
    ok_rows = fin(x)
    eps = jnp.asarray(epsilon, dtype)
    lo, hi = (jnp.asarray(b, dtype) for b in eta_bounds)
    v, eta, bad, stall, minpiv = newton_dual(z, x, m, eps, lo, hi, dual_ridge, maxiter, mode=mode)
    ok_newton = fin(v) & fin(eta)
    delta = z + x @ v
    log_eta = reps.log_eta_for_kl(delta, m, eps, jnp.log(lo), jnp.log(hi))
    ok_bis = fin(delta) & fin(log_eta)
    w = solve_lower(chol, v, transpose=True, mode=mode)
    v_out = scale * w
    ok_back = fin(v_out)
    sol = reps.finish_dual(delta, m, log_eta, scale, v_out, eta_bounds[1])
    ok_fin = (sol.kl != 0)
    oks = jnp.stack([ok_std, ok_chol, ok_rows, ok_newton, ok_bis, ok_back, ok_fin])
    diag = {
        "ok": oks,
        "min_raw_pivot_over_floor": jnp.min(raw) / floor,
        "pivots_below_floor": jnp.sum(raw < floor),
        "pivots_clamped": jnp.sum(raw <= jnp.finfo(dtype).tiny),
        "min_pivot_over_floor": jnp.min(jnp.diagonal(chol)) ** 2 / floor,
        "floor": floor,
        "max_abs_chol": jnp.max(jnp.abs(chol)),
        "max_abs_rows": jnp.max(jnp.abs(jnp.where(jnp.isfinite(x), x, 0.0))),
        "max_abs_vprime": jnp.max(jnp.abs(v)),
        "max_abs_v": jnp.max(jnp.abs(jnp.where(jnp.isfinite(w), w, 0.0))),
        "newton_bad_steps": bad,
        "newton_stalls": stall,
        "newton_min_spd_pivot": minpiv,
        "scale": scale,
    }
    return sol, diag, cov + floor * jnp.eye(k, dtype=dtype)


# ------------------------------------------------------------------ the fix, patched into the library


def fixed_factor(fix, whiten_floor, returns_count):
    """The whitening factor of ``fix`` as a ``factor=`` argument of reps.whiten_rows.

    It is handed a = S + f I with f = whiten_floor x max diag S, so f is recovered as
    whiten_floor / (1 + whiten_floor) x max diag a. ``returns_count``: the library's
    factor returns (L, clamped pivots) (newer layout) rather than L.
    """
    rel = whiten_floor / (1.0 + whiten_floor)

    def factor(a):
        floor = rel * jnp.max(jnp.diagonal(a))
        chol, raw = whitening_factor(a, floor, fix)
        count = jnp.sum(~(raw > jnp.finfo(a.dtype).tiny)).astype(jnp.int32)
        return (chol, count) if returns_count else chol

    return factor


class patched_whitening:
    """Context manager: while open, reps' whiten_rows (in the module of reps.solve_dual)
    factorises with the whitening factor of ``fix`` (:data:`FIXES`), and for the
    "highest" / "mulsum" fixes also solves L^{-1} rows that way. The Newton solves and
    the back-substitution stay the library's. Works with either signature of
    whiten_rows (with or without ``clamped=``)."""

    def __init__(self, fix):
        import inspect

        self.module = sys.modules[reps.solve_dual.__module__]
        orig = self.module.whiten_rows
        returns_count = "clamped" in inspect.signature(orig).parameters
        mode = fix_mode(fix)

        def whiten_rows(x, mask, whiten_floor, factor=None, solve=None, **kw):
            if fix == "qr" and factor is None:
                chol, _, _ = qr_whitening(x, mask, whiten_floor)
                rows = (solve or self.module.solve_lower)(chol, x.T).T
                if kw.get("clamped"):
                    return chol, rows, jnp.zeros((), jnp.int32)
                return chol, rows
            factor = fixed_factor(fix, whiten_floor, returns_count) if factor is None else factor
            if solve is None and mode != "dot":
                solve = lambda chol, b: solve_lower(chol, b, mode=mode)
            return orig(x, mask, whiten_floor, factor, solve, **kw)

        self.orig, self.new = orig, whiten_rows

    def __enter__(self):
        self.module.whiten_rows = self.new

    def __exit__(self, *exc):
        self.module.whiten_rows = self.orig


def sweep_fallbacks(cfg, keys, betas, iterations, patch, log, label):
    """The sweep's own program (gexplore.sweep.grid_program) for ``iterations``: KL == 0 counts."""
    from gexplore import sweep

    exp = reps.make_experiment(cfg.reps, registry.make_env(cfg), num_iterations=iterations)
    t = time.perf_counter()
    ctx = patched_whitening(patch) if patch is not None else None
    if ctx is not None:
        ctx.__enter__()
    try:
        program = jax.jit(sweep.grid_program(exp, progress=False))
        exe = program.lower(jnp.asarray(keys), {"beta": jnp.asarray(betas)}).compile()
    finally:
        if ctx is not None:
            ctx.__exit__()
    compile_s = time.perf_counter() - t
    out = jax.block_until_ready(exe(jnp.asarray(keys), {"beta": jnp.asarray(betas)}))
    kl, eta = np.asarray(out["kl"]), np.asarray(out["eta"])
    zero = kl == 0
    by_beta = {f"{b:g}": int(zero[:, betas == b].sum()) for b in np.unique(betas)}
    res = {"updates": int(kl.size), "kl_zero": int(zero.sum()), "kl_zero_iteration1": int(zero[0].sum()),
           "kl_zero_by_beta": by_beta,
           "eta_at_kl_zero": [float(eta[zero].min()), float(eta[zero].max())] if zero.any() else [],
           "kl_nonzero_range": [float(kl[~zero].min()), float(kl[~zero].max())] if (~zero).any() else [],
           "compile_s": round(compile_s, 1), "run_s": round(time.perf_counter() - t - compile_s, 1)}
    log(f"[sweep {label}] " + json.dumps(res))
    return res


def hlo_summary(compiled_text: str) -> dict:
    """Counts of what the compiled program's dots became (cuBLAS calls and their algorithms)."""
    import re

    return {
        "cublas_calls": len(re.findall(r'custom_call_target="__cublas', compiled_text)),
        "triton_gemm_fusions": len(re.findall(r'"kind":"__triton_gemm"', compiled_text)),
        "algorithms": sorted(set(re.findall(r'algorithm[=:]\s*"?([A-Za-z0-9_]+)', compiled_text))),
        "operand_precisions": sorted(set(re.findall(r'operand_precision=\{([^}]*)\}', compiled_text))),
        "ftz_or_fast": sorted(set(re.findall(r'(xla_gpu_ftz|fast_math|approx)', compiled_text))),
    }


# ------------------------------------------------------------------ driver


def first_bad(ok_row) -> str:
    for name, ok in zip(STAGES, ok_row):
        if not ok:
            return name
    return "none"


def summarise(label, sol, diag, log):
    kl = np.asarray(sol.kl)
    fallback = kl == 0
    out = {"cells": int(kl.size), "fallback": int(fallback.sum()), "fallback_cells": np.flatnonzero(fallback).tolist()}
    if diag is not None:
        oks = np.asarray(diag["ok"])
        stages = [first_bad(r) for r in oks]
        out["first_bad_stage"] = {s: stages.count(s) for s in STAGES + ("none",) if stages.count(s)}
        for name in ("min_raw_pivot_over_floor", "min_pivot_over_floor", "max_abs_chol", "max_abs_v",
                     "newton_min_spd_pivot"):
            arr = np.asarray(diag[name], float)
            out[name] = {"min": float(np.min(arr)), "max": float(np.max(arr))}
            if fallback.any():
                out[name]["fallback_max"] = float(np.max(arr[fallback]))
                out[name]["fallback_min"] = float(np.min(arr[fallback]))
        for name in ("pivots_below_floor", "pivots_clamped", "newton_bad_steps", "newton_stalls"):
            arr = np.asarray(diag[name])
            out[name] = {"cells_nonzero": int((arr > 0).sum()), "max": int(arr.max())}
    log(f"[{label}] " + json.dumps(out))
    return out


def compare(sol, ref, both):
    """Max relative difference of eta / max abs difference of KL and weights on ``both`` cells."""
    if not both.any():
        return {}
    eta, eta_ref = np.asarray(sol.eta)[both], np.asarray(ref.eta)[both]
    w, w_ref = np.asarray(sol.weights)[both], np.asarray(ref.weights)[both]
    return {
        "cells": int(both.sum()),
        "eta_max_rel_diff": float(np.max(np.abs(eta - eta_ref) / np.abs(eta_ref))),
        "kl_max_abs_diff": float(np.max(np.abs(np.asarray(sol.kl)[both] - np.asarray(ref.kl)[both]))),
        "weights_max_abs_diff": float(np.max(np.abs(w - w_ref))),
        "weights_median_abs_diff": float(np.median(np.abs(w - w_ref))),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "fig3a_balance.toml"))
    ap.add_argument("--trials", type=int, default=None, help="trials per beta (default: the config's)")
    ap.add_argument("--betas", type=float, nargs="*", default=None, help="default: the config's")
    ap.add_argument("--fix", default="qr", choices=["auto"] + sorted(FIXES),
                    help="the fix patched into the sweep check (all are run stage by stage): floor = squared "
                         "whitening pivots >= f; bounded = that and |L_ij| <= sqrt(a_ii); highest = the "
                         "products of the Cholesky, triangular solves and covariance with an explicit "
                         "precision=HIGHEST; mulsum = those products without dot (multiply and sum). auto: "
                         "the one with no fallback on the default backend closest to the cpu solution")
    ap.add_argument("--sweep-baseline", action="store_true", help="also run the unpatched sweep program")
    ap.add_argument("--backends", nargs="*", default=None, help="default: cpu and the default backend")
    ap.add_argument("--json", default=None, help="also write the final JSON line here")
    ap.add_argument("--hlo", default=None, help="write the compiled HLO of reps.solve_dual per backend into DIR")
    ap.add_argument("--sweep-iterations", type=int, default=0,
                    help="also run the sweep's program for N iterations, unpatched and with the fix (0: skip)")
    args = ap.parse_args(argv)
    log = lambda msg: print(msg, flush=True)
    t0 = time.perf_counter()

    cfg = load_config(args.config)
    keys, betas, trials = cell_inputs(cfg, args.trials, args.betas)
    eps = cfg.reps.epsilon
    rc = cfg.reps
    kw = dict(eta_bounds=rc.eta_bounds, dual_ridge=rc.dual_ridge, maxiter=rc.dual_maxiter)
    default = jax.default_backend()
    backends = args.backends or (["cpu"] + ([default] if default != "cpu" else []))
    devices = {b: jax.devices(b)[0] for b in backends}
    log(f"[setup] {len(betas)} cells, jax {jax.__version__}, backends {backends}, devices "
        f"{ {b: str(getattr(d, 'device_kind', d)) for b, d in devices.items()} }, "
        f"matmul precision {jax.config.jax_default_matmul_precision}")

    prepare = jax.jit(jax.vmap(make_prepare(cfg)))
    cpu = jax.devices("cpu")[0]
    inputs_cpu = jax.device_get(prepare(jax.device_put(keys, cpu), jax.device_put(betas, cpu)))
    log(f"[replays] built on cpu in {time.perf_counter() - t0:.1f} s; valid samples per cell "
        f"{int(np.min(inputs_cpu[3].sum(-1)))}..{int(np.max(inputs_cpu[3].sum(-1)))}")

    library = jax.jit(jax.vmap(lambda r, f, nf, m: reps.solve_dual(r, f, nf, eps, m, **kw)))
    staged = jax.jit(jax.vmap(lambda r, f, nf, m: staged_dual(r, f, nf, m, eps, **kw)))
    fixed = {name: jax.jit(jax.vmap(lambda r, f, nf, m, name=name: staged_dual(r, f, nf, m, eps, fix=name, **kw)))
             for name in FIXES}

    # float64 reference of the whitening matrices (host numpy, from the cpu-built inputs)
    r, f, nf, m = (np.asarray(a, np.float64) for a in inputs_cpu)
    dphi = np.where(m[..., None] > 0, nf - f, 0.0)
    cnt = np.maximum(m.sum(-1), 1.0)[:, None, None]
    cen = np.where(m[..., None] > 0, dphi - dphi.sum(1, keepdims=True) / cnt, 0.0)
    cov64 = np.einsum("cni,cnj->cij", cen, cen) / cnt
    floor64 = 1e-6 * np.max(np.diagonal(cov64, axis1=1, axis2=2), axis=-1)
    eig = np.linalg.eigvalsh(cov64 + floor64[:, None, None] * np.eye(cov64.shape[-1]))
    result = {"cells": int(len(betas)), "float64_whitening": {
        "cond_max": float(np.max(eig[:, -1] / eig[:, 0])), "cond_min": float(np.min(eig[:, -1] / eig[:, 0])),
        "eigs_below_2f_median": float(np.median(np.sum(eig < 2 * floor64[:, None], axis=-1)))}}
    log(f"[float64] {json.dumps(result['float64_whitening'])}")

    sols, mats = {}, {}
    for b in backends:
        dev = devices[b]
        x = jax.device_put(inputs_cpu, dev)
        t = time.perf_counter()
        lib = jax.block_until_ready(library(*x))
        st, dg, mat = jax.block_until_ready(staged(*x))
        fixed_out = {name: jax.block_until_ready(fn(*x)) for name, fn in fixed.items()}
        log(f"[{b}] {2 + len(fixed)} pipelines in {time.perf_counter() - t:.1f} s (compile included)")
        res = {
            "library": summarise(f"{b} library", lib, None, log),
            "staged": summarise(f"{b} staged", st, dg, log),
        }
        for name, (fx, dgf, _) in fixed_out.items():
            res[f"fixed_{name}"] = summarise(f"{b} fixed={name}", fx, dgf, log)
        res["staged_matches_library"] = res["staged"]["fallback_cells"] == res["library"]["fallback_cells"]
        if b != "cpu":
            # the replays as the sweep builds them: on this backend
            xb = prepare(jax.device_put(keys, dev), jax.device_put(betas, dev))
            valid = np.asarray(inputs_cpu[3]) > 0
            diff = max(float(np.max(np.abs(np.where(valid.reshape(valid.shape + (1,) * (np.ndim(a) - 2)),
                                                    np.asarray(a) - np.asarray(c), 0.0))))
                       for a, c in zip(xb[:3], inputs_cpu[:3]))
            libb = jax.block_until_ready(library(*xb))
            res["replays_built_here"] = {"max_abs_diff_vs_cpu_replays": diff,
                                         "library_fallback": int((np.asarray(libb.kl) == 0).sum())}
            for name, fn in fixed.items():
                res["replays_built_here"][f"fixed_{name}_fallback"] = int((np.asarray(fn(*xb)[0].kl) == 0).sum())
            log(f"[{b} replays built on {b}] " + json.dumps(res["replays_built_here"]))
        mats[b] = np.asarray(mat)
        if args.hlo:
            text = library.lower(*x).compile().as_text()
            Path(args.hlo).mkdir(parents=True, exist_ok=True)
            (Path(args.hlo) / f"solve_dual_{b}.hlo.txt").write_text(text)
            res["hlo"] = hlo_summary(text)
            log(f"[{b} hlo] " + json.dumps(res["hlo"]))
        sols[b] = (lib, {name: out[0] for name, out in fixed_out.items()})
        result[b] = res

    cpu_lib = sols["cpu"][0]
    ok_ref = np.asarray(cpu_lib.kl) != 0
    for b in backends:
        lib, fxs = sols[b]
        agree = {"library": compare(lib, cpu_lib, ok_ref & (np.asarray(lib.kl) != 0))}
        for name, fx in fxs.items():
            agree[f"fixed_{name}"] = compare(fx, cpu_lib, ok_ref & (np.asarray(fx.kl) != 0))
        result[b]["vs_cpu_library"] = agree
        log(f"[{b} agreement with the cpu library solution] " + json.dumps(agree))

    # cross-check: the whitening matrix as computed on backend A, factorised on backend B
    chol_only = {mode: jax.jit(jax.vmap(lambda a, mode=mode: cholesky_diag(a, mode=mode)[1]))
                 for mode in ("dot", "highest", "mulsum")}
    cross = {}
    for a_b, a in mats.items():
        fl = 1e-6 * np.max(np.diagonal(a, axis1=1, axis2=2), axis=-1)  # f, to float32 rounding
        lam = np.linalg.eigvalsh(a.astype(np.float64))[:, 0]
        asym = np.max(np.abs(a - np.swapaxes(a, 1, 2)), axis=(1, 2)) / fl
        entry = {"float64_min_eig_over_f": [float(np.min(lam / fl)), float(np.max(lam / fl))],
                 "cells_float64_min_eig_below_0": int(np.sum(lam <= 0)),
                 "max_asymmetry_over_f": float(np.max(asym)),
                 "max_abs_diff_vs_cpu_matrix": float(np.max(np.abs(a - mats["cpu"])))}
        for c_b in backends:
            for mode, fn in chol_only.items():
                raw = np.asarray(fn(jax.device_put(a, devices[c_b])))
                entry[f"factorised_on_{c_b}_{mode}"] = {
                    "min_raw_pivot_over_f": float(np.min(raw / fl[:, None])),
                    "cells_with_pivot_below_f": int(np.sum(np.any(raw < fl[:, None], axis=-1))),
                    "cells_with_pivot_clamped": int(np.sum(np.any(raw <= np.finfo(np.float32).tiny, axis=-1)))}
        cross[f"matrix_from_{a_b}"] = entry
        log(f"[cross matrix from {a_b}] " + json.dumps(entry))
    result["cross"] = cross

    # micro test: float32 products on each backend against float64 (numpy), in units of
    # eps x (|A| |x|): a batched mat-vec as in the Cholesky, and the covariance gemm
    rng = np.random.default_rng(0)
    A = mats["cpu"]
    xv = rng.standard_normal(A.shape[:2]).astype(np.float32)
    ref_mv = np.einsum("cij,cj->ci", A.astype(np.float64), xv.astype(np.float64))
    bound_mv = np.einsum("cij,cj->ci", np.abs(A).astype(np.float64), np.abs(xv).astype(np.float64))
    cen32 = cen.astype(np.float32)
    ref_cov = np.einsum("cni,cnj->cij", cen32.astype(np.float64), cen32.astype(np.float64))
    bound_cov = np.einsum("cni,cnj->cij", np.abs(cen32).astype(np.float64), np.abs(cen32).astype(np.float64))
    eps32 = float(np.finfo(np.float32).eps)
    micro = {}
    for b in backends:
        for mode in ("dot", "highest", "mulsum"):
            mv = jax.jit(jax.vmap(matvec(mode)))
            got = np.asarray(mv(jax.device_put(A, devices[b]), jax.device_put(xv, devices[b])), np.float64)
            micro[f"{b}_matvec_{mode}"] = float(np.max(np.abs(got - ref_mv) / bound_mv) / eps32)
        for mode in ("dot", "highest"):
            cv = jax.jit(jax.vmap(lambda c, mode=mode: covariance(c, 1.0, mode)))
            got = np.asarray(cv(jax.device_put(cen32, devices[b])), np.float64)
            micro[f"{b}_cov_{mode}"] = float(np.max(np.abs(got - ref_cov) / np.maximum(bound_cov, 1e-30)) / eps32)
    result["micro_error_in_eps"] = micro
    log("[micro: max |f32 - f64| / (eps |A||x|)] " + json.dumps(micro))

    if args.sweep_iterations:
        fix = args.fix
        if fix == "auto":
            dflt = [b for b in backends if b != "cpu"] or ["cpu"]
            r = result[dflt[0]]
            score = lambda name: (r[f"fixed_{name}"]["fallback"],
                                  r["vs_cpu_library"][f"fixed_{name}"].get("weights_max_abs_diff", np.inf))
            fix = min(FIXES, key=score)
            log(f"[sweep] auto fix: {fix} (fallback, max weight diff vs cpu: {score(fix)})")
        result["sweep_fix"] = fix
        sweep_res = {}
        for label, patch in ((f"fixed={fix}", fix),) + ((("library", None),) if args.sweep_baseline else ()):
            sweep_res[label] = sweep_fallbacks(cfg, keys, betas, args.sweep_iterations, patch, log, label)
        result["sweep"] = sweep_res

    counts = {"cells": result["cells"], "sweep_fix": result.get("sweep_fix")}
    for b in backends:
        counts[b] = {"library_fallback": result[b]["library"]["fallback"],
                     "staged_fallback": result[b]["staged"]["fallback"],
                     "first_bad_stage": result[b]["staged"]["first_bad_stage"]}
        for name in FIXES:
            counts[b][f"fixed_{name}_fallback"] = result[b][f"fixed_{name}"]["fallback"]
        if "replays_built_here" in result[b]:
            counts[b]["replays_built_here"] = result[b]["replays_built_here"]
        counts[b]["weights_max_abs_diff_vs_cpu"] = {k: v.get("weights_max_abs_diff")
                                                    for k, v in result[b]["vs_cpu_library"].items()}
    counts["micro_error_in_eps"] = result["micro_error_in_eps"]
    if "sweep" in result:
        counts["sweep_on_default_backend"] = {k: {"updates": v["updates"], "kl_zero": v["kl_zero"],
                                                  "kl_zero_iteration1": v["kl_zero_iteration1"]}
                                              for k, v in result["sweep"].items()}
    counts["seconds"] = round(time.perf_counter() - t0, 1)
    line = json.dumps(counts)
    print(line, flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"counts": counts, "detail": result}, indent=1))
    return counts


if __name__ == "__main__":
    main()
