"""Fig. 1a grid: gexplore (one jitted, vmapped program) against a plain NumPy loop.

Runs the full default grid (6 beta x 5 alpha x 20 trials x 15 iterations x 7 episodes
x 50 steps = 3.15 M env steps) through the library, then the NumPy reference of
``benchmarks/numpy_fig1a.py`` (Python loops over conditions, trials, iterations and
steps; vectorised over the episodes of an iteration), in the same process, and prints
one JSON line::

    {"jax_compile_s", "jax_run_s", "numpy_s", "speedup_run", "speedup_total",
     "env_steps_per_s", ...}

``jax_run_s`` is the median of ``--repeats`` executions of the compiled program (the
first one included); ``speedup_total`` counts compilation once. Targets on a 2-core CPU:
``speedup_run >= 20`` and ``speedup_total >= 2``. Runs unchanged on a GPU (the JAX side
uses the default device; the NumPy side always runs on the host CPU).

    python -m benchmarks.fig1a_speed [--repeats 3] [--trials 20]
"""

from __future__ import annotations

import os

# The NumPy reference factorises 50 x 50 matrices one at a time; BLAS threads only
# slow it down, so pin them before NumPy loads (JAX does not use OpenBLAS).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402

from benchmarks import numpy_fig1a  # noqa: E402
from gexplore.config import load_config  # noqa: E402
from gexplore.sweep import run  # noqa: E402


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--trials", type=int, default=20)
    args = p.parse_args(argv)

    cfg = load_config(None, [f"trials={args.trials}", "figures=[]"])
    runs = []
    _, first = run(cfg, progress=False)
    runs.append(first["run_s"])
    for _ in range(args.repeats - 1):
        _, again = run(cfg, progress=False)
        runs.append(again["run_s"])
    jax_run_s = statistics.median(runs)

    start = time.perf_counter()
    numpy_fig1a.run_grid(cfg.beta, cfg.alpha, cfg.trials, cfg.iterations, cfg.episodes, cfg.horizon, cfg.seed)
    numpy_s = time.perf_counter() - start

    steps = first["env_steps"]
    out = {
        "benchmark": "fig1a_speed",
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
        "env_steps": steps,
        "jax_compile_s": first["compile_s"],
        "jax_run_s": jax_run_s,
        "jax_run_s_all": runs,
        "numpy_s": numpy_s,
        "speedup_run": numpy_s / jax_run_s,
        "speedup_total": numpy_s / (first["compile_s"] + jax_run_s),
        "env_steps_per_s": steps / jax_run_s,
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
