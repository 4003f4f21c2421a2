"""Where the compile time of the PPO smoke run goes: brax's physics, the exact likelihood, the rest.

Lowers and compiles the grid program of ``configs/ppo_inverted_pendulum_smoke.toml``
(``gexplore.sweep.compiled_program``'s program, with the learner's CPU tuning) under
variants that remove one part at a time, and prints one JSON line per variant: its
overrides, the seconds to trace and lower (``lower_s``) and to compile (``compile_s``):

* ``smoke``: the config as shipped (chain, exact ratio, brax's ``inverted_pendulum`` on
  its generalized backend);
* ``marginal``: ``ppo.likelihood = "marginal"`` (no Kalman filter of actions in the
  behaviour densities nor in the loss and its gradient);
* ``white``: ``ppo.exploration = "white"`` (no chain, no filter);
* ``point_mass`` / ``point_mass_white``: the same two on the built-in point mass (an
  analytic jax.numpy step in place of brax's pipeline);
* any ``--case NAME=OVERRIDE,OVERRIDE`` given.

The differences between variants are the shares of the parts removed (compile times
of separate programs: XLA's time is not additive exactly). Then, on the command line,
``python -m gexplore.sweep`` adds the start of Python, jax and brax, building the env and
the experiment, and the run itself::

    python -m benchmarks.investigations.ppo_smoke_compile [--config CONFIG] [--only smoke,white]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from gexplore import registry
from gexplore.config import load_config
from gexplore.engine import xla_cpu
from gexplore.sweep import grid_program, make_grid

CASES = {
    "smoke": [],
    "marginal": ['ppo.likelihood="marginal"'],
    "white": ['ppo.exploration="white"', "beta=[1.0]"],
    "point_mass": ["task=point_mass"],
    "point_mass_white": ["task=point_mass", 'ppo.exploration="white"', "beta=[1.0]"],
}


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/ppo_inverted_pendulum_smoke.toml")
    p.add_argument("--only", default=None, help="comma-separated variant names to run (default: all)")
    p.add_argument("--case", action="append", default=[], metavar="NAME=OVERRIDE,...",
                   help="an extra variant: its name and --set overrides joined by commas")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="an override for every variant")
    return p.parse_args(argv)


def timed_compile(cfg) -> dict:
    """Seconds to build the experiment, to lower and to compile the grid program of ``cfg``."""
    t0 = time.perf_counter()
    experiment = registry.make_experiment(cfg)
    size = make_grid(cfg, experiment).size
    build_s = time.perf_counter() - t0
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    keys = jax.ShapeDtypeStruct((size, 2), jnp.uint32)
    hyper = {n: jax.ShapeDtypeStruct((size,), dtype) for n in (*experiment.axes, *experiment.hyper_fields)}
    names = xla_cpu.for_learner(registry.learner(cfg.learner))
    jitted = jax.jit(grid_program(experiment, progress=True))
    t0 = time.perf_counter()
    with xla_cpu.lowering(names):
        lowered = jitted.lower(keys, hyper)
    lower_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    lowered.compile(compiler_options=xla_cpu.compiler_options(names) or None)
    compile_s = time.perf_counter() - t0
    return {"cells": size, "build_s": round(build_s, 2), "lower_s": round(lower_s, 2), "compile_s": round(compile_s, 2)}


def main(argv=None):
    args = parse(argv)
    cases = dict(CASES)
    for text in args.case:
        name, _, rest = text.partition("=")
        cases[name] = [s for s in rest.split(",") if s]
    if args.only:
        cases = {k: cases[k] for k in args.only.split(",")}
    for name, overrides in cases.items():
        cfg = load_config(args.config, [*args.overrides, *overrides])
        print(json.dumps({"case": name, "overrides": [*args.overrides, *overrides], **timed_compile(cfg),
                          "device": jax.devices()[0].platform}), flush=True)


if __name__ == "__main__":
    main()
