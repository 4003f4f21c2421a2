"""How the sweep scales: throughput against vmap width, and the dense beta landscape.

(a) ``width``: the point-mass PG (Fig. 1a settings) with W cells in one program, for W
    in ``--widths``; cells per second of the run (compiled once per width, timed on a
    second call).
(b) ``landscape``: ``configs/landscape.toml`` (51 beta x 5 alpha x 100 trials = 25,500
    cells) end to end through ``gexplore.sweep.run`` (grid, keys, chunk planning,
    sharding when several devices are visible), against a direct single-jit version of
    the same grid (``jax.jit(jax.vmap(run_trial))``, no chunking or sharding), run in
    the same process; ``overhead`` = direct cells/s over sweep cells/s - 1.
(c) on a GPU, the same script unchanged.

One JSON line per measurement:

    python -m benchmarks.scaling [--widths 1,16,256,4096] [--skip-landscape] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from functools import partial

import jax
import jax.numpy as jnp

from gexplore import sweep
from gexplore.config import load_config
from gexplore.core.experiment import run_trial


def device() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{d.device_kind} x{jax.device_count()}"


def width_point(width: int, repeats: int) -> dict:
    cfg = load_config(None, [f"trials={width}", "beta=[0.5]", "alpha=[0.03]", "figures=[]"])
    _, first = sweep.run(cfg, progress=False)
    runs = [sweep.run(cfg, progress=False)[1]["run_s"] for _ in range(repeats)]
    run_s = statistics.median(runs)
    return {"benchmark": "scaling_width", "device": device(), "width": width, "compile_s": first["compile_s"],
            "run_s": run_s, "cells_per_s": width / run_s, "env_steps_per_s": first["env_steps"] / run_s}


def direct_program(cfg):
    """The same grid as one plain jit of vmap(run_trial): no chunks, no sharding."""
    from gexplore.registry import make_experiment

    experiment = make_experiment(cfg)
    grid = sweep.make_grid(cfg, experiment)
    hyper_np, trial_idx = grid.flat()
    keys = jax.vmap(lambda t: jax.random.fold_in(sweep.run_keys(cfg.seed)[0], t))(jnp.asarray(trial_idx))
    hyper = {k: jnp.asarray(v, jnp.float32) for k, v in hyper_np.items()}
    fn = jax.jit(jax.vmap(partial(run_trial, experiment)))
    return fn, keys, hyper, grid.size


def landscape(repeats: int) -> dict:
    cfg = load_config("configs/landscape.toml", ["figures=[]"])
    t0 = time.perf_counter()
    _, first = sweep.run(cfg, progress=False)
    end_to_end = time.perf_counter() - t0
    sweep_runs = [sweep.run(cfg, progress=False)[1]["run_s"] for _ in range(repeats)]

    fn, keys, hyper, cells = direct_program(cfg)
    t0 = time.perf_counter()
    exe = fn.lower(keys, hyper).compile()
    direct_compile = time.perf_counter() - t0
    direct_runs = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        jax.block_until_ready(exe(keys, hyper))
        direct_runs.append(time.perf_counter() - t0)
    direct_run_s = statistics.median(direct_runs[1:])
    sweep_run_s = statistics.median(sweep_runs)
    return {"benchmark": "scaling_landscape", "device": device(), "cells": cells, "env_steps": first["env_steps"],
            "end_to_end_s": end_to_end, "compile_s": first["compile_s"], "run_s": sweep_run_s,
            "cells_per_s": cells / sweep_run_s, "direct_compile_s": direct_compile, "direct_run_s": direct_run_s,
            "direct_cells_per_s": cells / direct_run_s, "overhead": (cells / direct_run_s) / (cells / sweep_run_s) - 1,
            "chunks": first["chunks"], "devices": first["devices"]}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--widths", default="1,4,16,64,256,1024,4096")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-landscape", action="store_true")
    args = p.parse_args(argv)
    for w in [int(x) for x in args.widths.split(",") if x]:
        print(json.dumps(width_point(w, args.repeats)), flush=True)
    if not args.skip_landscape:
        print(json.dumps(landscape(args.repeats)), flush=True)


if __name__ == "__main__":
    main()
