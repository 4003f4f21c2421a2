"""What choosing the linear algebra's platform branch with ``jax.lax.platform_dependent`` costs.

:mod:`gexplore.numerics.linalg` runs its Cholesky factorisations and triangular solves
as jnp scans on the CPU and as XLA's calls elsewhere, chosen while a program is traced
(:func:`gexplore.numerics.linalg.per_platform`). ``jax.lax.platform_dependent`` would
choose at lowering instead, but it traces, lowers and compiles both branches. This times
one REPS program (the balancing experiment of Fig. 3a, ``--cells`` cells of beta = 1/2
over ``--iterations`` iterations, ``jax.jit(jax.vmap(run_trial))``) with each chooser,
each in a fresh process, and prints one JSON line per chooser: seconds to trace
(``trace_s``), lower (``lower_s``) and compile (``compile_s``), and the mean reward of
the run (the same under both)::

    python -m benchmarks.investigations.platform_branch_cost [--cells 12] [--iterations 12] [--repeats 1]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from functools import partial

import jax
import jax.numpy as jnp

from gexplore import reps
from gexplore.core.experiment import run_trial
from gexplore.envs.pendulum import PendulumBalance
from gexplore.numerics import linalg

CHOOSERS = ("per_platform", "platform_dependent")


def measure(chooser: str, cells: int, iterations: int) -> dict:
    """Times the program in this process with ``chooser`` (one of :data:`CHOOSERS`)."""
    if chooser == "platform_dependent":
        def choose(cpu, default):
            return lambda *args, **kw: jax.lax.platform_dependent(*args, cpu=partial(cpu, **kw),
                                                                  default=partial(default, **kw))

        linalg.per_platform = choose
    exp = reps.make_experiment(reps.balancing_config(), PendulumBalance(), iterations)
    keys = jax.random.split(jax.random.PRNGKey(0), cells)
    hyper = {"beta": jnp.full(cells, 0.5), "epsilon": jnp.full(cells, 0.5)}
    fn = jax.jit(jax.vmap(partial(run_trial, exp)))
    t0 = time.perf_counter()
    traced = fn.trace(keys, hyper)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    reward = float(compiled(keys, hyper)["reward"].mean())
    return {"chooser": chooser, "cells": cells, "iterations": iterations, "trace_s": round(t1 - t0, 2),
            "lower_s": round(t2 - t1, 2), "compile_s": round(t3 - t2, 2), "mean_reward": reward}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", type=int, default=12)
    p.add_argument("--iterations", type=int, default=12)
    p.add_argument("--repeats", type=int, default=1, help="fresh processes per chooser, alternating")
    p.add_argument("--only", choices=CHOOSERS, help=argparse.SUPPRESS)  # one measurement in this process
    args = p.parse_args(argv)
    if args.only:
        print(json.dumps(measure(args.only, args.cells, args.iterations)))
        return 0
    for _ in range(args.repeats):
        for chooser in CHOOSERS:
            out = subprocess.run([sys.executable, "-m", "benchmarks.investigations.platform_branch_cost",
                                  "--only", chooser, "--cells", str(args.cells), "--iterations", str(args.iterations)],
                                 capture_output=True, text=True, check=True)
            print(out.stdout.strip().splitlines()[-1], flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
