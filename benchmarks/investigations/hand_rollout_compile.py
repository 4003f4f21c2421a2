"""Where the compile time of the tactile hand's MJX rollouts goes, and which XLA options move it.

One program: the ``new_rollouts`` rollouts of Fig. 6's iteration
(:func:`gexplore.reps.hand.sample_hand_rollouts`), ``jax.jit(jax.vmap(...))`` over
``--cells`` cells, compiled with the sweep's compiler options
(:func:`gexplore.engine.xla_gpu.compiler_options`). Each variant runs in a fresh process
with its flags appended to ``XLA_FLAGS`` and prints one JSON line: seconds to trace
(``trace_s``; the env's ``start_data`` apart, ``start_data_s``), lower (``lower_s``) and compile (``compile_s``), the best of
``--repeats`` runs (``run_s``), and the mean reward of the rollouts (``reward``: a
variant that changes it changes results, not only time)::

    python -m benchmarks.investigations.hand_rollout_compile [--cells 25] [--variants default,no_triton_gemm]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from gexplore.config import load_config, make_env
from gexplore.engine.xla_gpu import compiler_options
from gexplore.reps import hand

VARIANTS = {
    "default": "",
    "no_expensive_llvm_passes": "--xla_llvm_disable_expensive_passes=true",
    "no_triton_gemm": "--xla_gpu_enable_triton_gemm=false",
    "command_buffer_loops": "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,WHILE,CONDITIONAL",
    "backend_opt_level_1": "--xla_backend_optimization_level=1",
    "while_unroll_auto": "--xla_gpu_enable_while_loop_unrolling=WHILE_LOOP_UNROLLING_AUTO_UNROLL",
}


def program(cells: int, config: str):
    """The rollout program of `cells` cells: (config, env, jitted f, its arguments)."""
    cfg = load_config(config, [])
    r = cfg.reps
    env = make_env(cfg)
    betas = np.asarray(cfg.beta, np.float32)
    beta = jnp.asarray(betas[np.arange(cells) % len(betas)])
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cells)

    experiment = hand.make_experiment(cfg, env=env)

    def one(key, b):
        state = experiment.init(key, {"beta": b})          # features, mu = 0, lambda = d_init
        ro = hand.sample_hand_rollouts(env, state.key, r.new_rollouts, b, state.mean, state.lam, r.horizon, state.rff)
        return jnp.sum(ro.rewards * ro.mask) / jnp.maximum(jnp.sum(ro.mask), 1.0)

    return cfg, env, jax.jit(jax.vmap(one)), (keys, beta)


def measure(cells: int, repeats: int, config: str) -> dict:
    """Times the rollout program in this process."""
    _, env, jitted, (keys, beta) = program(cells, config)
    t_setup = time.perf_counter()
    jax.block_until_ready(getattr(env, "start_data", None))    # the grips' forwarded data, where the env has it
    t0 = time.perf_counter()
    traced = jitted.trace(keys, beta)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile(compiler_options())
    t3 = time.perf_counter()
    best, out = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(compiled(keys, beta))
        best = min(best, time.perf_counter() - start)
    return {"cells": cells, "device": jax.devices()[0].device_kind, "start_data_s": round(t0 - t_setup, 2),
            "trace_s": round(t1 - t0, 2),
            "lower_s": round(t2 - t1, 2), "compile_s": round(t3 - t2, 2), "run_s": round(best, 4),
            "reward": float(np.mean(np.asarray(out)))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=25)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--config", default="configs/fig6_hand.toml")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--measure", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.cells < 1:
        ap.error(f"--cells must be an integer >= 1, got {args.cells}")
    if args.measure is not None:
        row = {"variant": args.measure, "xla_flags": VARIANTS[args.measure],
               **measure(args.cells, args.repeats, args.config)}
        print(json.dumps(row), flush=True)
        return 0
    chosen = [v for v in args.variants.split(",") if v]
    unknown = sorted(set(chosen) - set(VARIANTS))
    if unknown:
        ap.error(f"--variants: unknown {unknown}; allowed: {', '.join(VARIANTS)}")
    for name in chosen:
        env = dict(os.environ)
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {VARIANTS[name]}".strip()
        cmd = [sys.executable, "-m", "benchmarks.investigations.hand_rollout_compile", "--measure", name,
               "--cells", str(args.cells), "--repeats", str(args.repeats), "--config", args.config]
        done = subprocess.run(cmd, env=env, capture_output=True, text=True)
        lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
        if done.returncode != 0 or not lines:
            print(json.dumps({"variant": name, "error": done.stderr.strip().splitlines()[-3:]}), flush=True)
        else:
            print(lines[-1], flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
