"""PPO's grid on a CPU: run time against the chunk size, and the automatic choice.

Runs one PPO config (default: brax's reacher at the sizes of the reacher grids in
docs/BEYOND.md, section 9, shortened to ``--iterations``) through
``gexplore.sweep.run`` once per chunk size in ``--chunks`` and once with the chunk
size left to the sweep (``auto``), one after the other in one process, each ``--repeats``
times (the program compiled once), and prints one JSON line per chunk size: its compile
seconds, the median run seconds of its repeats and run milliseconds per cell and
iteration; then a last line with the best chunk size measured and the ratio of the
automatic choice's run time to the best one's (``auto_over_best``; the target in
docs/PERFORMANCE.md). Every run computes the same cells with the same keys::

    python -m benchmarks.ppo_cpu_chunks [--chunks 1,2,5,10] [--iterations 7] [--repeats 3] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import statistics

import jax

from gexplore import sweep
from gexplore.config import load_config

# benchmarks/ppo_grid.sh's reacher settings (AS_BRAX aside), 10 seeds of white noise
REACHER = ["task=brax:reacher", 'env.backend="mjx"', "trials=10", "episodes=128", "horizon=50",
           "alpha=[3e-4]", "ppo.hidden_sizes=[64,64]", "ppo.minibatches=4", "ppo.discount=0.95",
           "ppo.entropy_coef=1e-3", "ppo.reward_scale=5.0", "ppo.clip=0.3", 'ppo.exploration="white"',
           "beta=[1.0]", "figures=[]"]


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/ppo_inverted_pendulum_smoke.toml")
    p.add_argument("--chunks", default="1,2,5,10", help="comma-separated chunk sizes (cells)")
    p.add_argument("--iterations", type=int, default=7)
    p.add_argument("--repeats", type=int, default=3, help="runs per chunk size; the median run time is reported")
    p.add_argument("--no-reacher", action="store_true",
                   help="run the config as given, without the reacher settings")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="a config override")
    return p.parse_args(argv)


def measure(cfg, chunk_size, repeats: int) -> dict:
    summaries = [sweep.run(cfg, progress=False, chunk_size=chunk_size)[1] for _ in range(repeats)]
    summary = summaries[0]
    run_s = statistics.median(s["run_s"] for s in summaries)
    cells = summary["cells"]
    iterations = cfg.iterations
    return {"benchmark": "ppo_cpu_chunks", "device": jax.devices()[0].device_kind,
            "chunk": "auto" if chunk_size is None else chunk_size, "chunk_size": summary["chunk_size"],
            "cells": cells, "compile_s": round(summary["compile_s"], 2), "run_s": round(run_s, 2),
            "runs_s": [round(s["run_s"], 2) for s in summaries],
            "run_ms_per_cell_iteration": round(1e3 * run_s / (cells * iterations), 2)}


def main(argv=None) -> None:
    args = parse(argv)
    overrides = ([] if args.no_reacher else REACHER) + [f"iterations={args.iterations}"] + args.overrides
    cfg = load_config(args.config, overrides)
    rows = []
    for size in [int(c) for c in args.chunks.split(",")] + [None]:
        row = measure(cfg, size, args.repeats)
        rows.append(row)
        print(json.dumps(row), flush=True)
    given = [r for r in rows if r["chunk"] != "auto"]
    best = min(given, key=lambda r: r["run_s"])
    print(json.dumps({"benchmark": "ppo_cpu_chunks_summary", "best_chunk": best["chunk"], "best_run_s": best["run_s"],
                      "auto_chunk": rows[-1]["chunk_size"], "auto_run_s": rows[-1]["run_s"],
                      "auto_over_best": round(rows[-1]["run_s"] / best["run_s"], 3)}), flush=True)


if __name__ == "__main__":
    main()
