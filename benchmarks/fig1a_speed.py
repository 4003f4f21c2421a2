"""Fig. 1a grid: gexplore (one jitted, vmapped program) against two NumPy baselines.

Runs the full default grid (6 beta x 5 alpha x 20 trials x 15 iterations x 7 episodes
x 50 steps = 3.15 M env steps) through the library, then both modes of the NumPy
reference ``benchmarks/numpy_fig1a.py`` in the same process:

* ``loop``: Python loops over conditions, trials, iterations and steps, vectorised
  over the episodes of an iteration, one O(T^3) Cholesky factorisation per episode;
* ``vectorised``: every cell (beta x alpha x trial) and episode as array rows, the
  Kalman form of the likelihood (as gexplore), Python loops over iterations and
  steps only.

Prints one JSON line::

    {"jax_compile_s", "jax_run_s", "numpy_s", "numpy_vectorised_s", "speedup_run",
     "speedup_run_vectorised", "speedup_total", "env_steps_per_s", "agreement", ...}

``jax_run_s`` is the median of ``--repeats`` executions of the compiled program (the
first one included); the NumPy loop is timed once (``--numpy-repeats`` for the
median of more), the vectorised mode as the median of ``--vectorised-repeats`` (3). ``speedup_run`` = numpy_s / jax_run_s (the loop),
``speedup_run_vectorised`` = numpy_vectorised_s / jax_run_s; ``speedup_total`` counts
compilation once (against the loop). Targets on a 2-core CPU: ``speedup_run >= 20``,
``speedup_run_vectorised >= 3`` and ``speedup_total >= 2``.

``agreement``: ``modes_max_abs_diff``, the largest difference of the two NumPy modes'
reward curves (the same draws: rounding only); ``final_reward_max_z``, over the
(beta, alpha) cells, the largest |mean_trials final reward (gexplore) - same (NumPy)|
in units of its standard error (different random streams: about N(0, 1) per cell;
the largest of 30 is below ~3.5 when the two agree). Runs unchanged on a GPU (the JAX
side uses the default device; NumPy always runs on the host CPU).

    python -m benchmarks.fig1a_speed [--repeats 3] [--numpy-repeats 1] [--vectorised-repeats 3]
                                     [--trials 20]

``--phases`` prints instead one JSON line of the time of one iteration's phases over
the whole grid (each a jitted sub-program compiled as the sweep compiles the policy
gradient's, :mod:`gexplore.engine.xla_cpu`; min and median of ``--repeats`` runs, ms):
the chain's normals, the resets and key splits, the fused episodes + filter +
gradient loop, the update, the whole iteration (docs/PERFORMANCE.md, "Fig. 1a: where
the time goes").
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
import numpy as np  # noqa: E402

from benchmarks import numpy_fig1a  # noqa: E402
from gexplore import registry  # noqa: E402
from gexplore.config import load_config  # noqa: E402
from gexplore.sweep import run  # noqa: E402


def _timed(fn, repeats: int):
    """(median seconds of ``repeats`` calls of fn(), its last result)."""
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def phases(cfg, repeats: int) -> dict:
    """{phase: (min ms, median ms)} of one iteration over the whole grid."""
    import jax.numpy as jnp

    from gexplore.processes import chain as bc
    from gexplore import pg
    from gexplore.engine import xla_cpu
    from gexplore.sweep import make_grid, run_keys

    env, exp = registry.make_env(cfg), registry.make_experiment(cfg)
    hyper_np, trial = make_grid(cfg, exp).flat()
    keys = jax.vmap(lambda t: jax.random.fold_in(run_keys(cfg.seed)[0], t))(jnp.asarray(trial))
    hyper = {k: jnp.asarray(v, jnp.float32) for k, v in hyper_np.items()}
    policy = pg.linear_policy(env)
    cov, tril, prec = pg.parameter_covariance(cfg.pg, policy.num_params, jnp.float32)
    carry = jax.vmap(exp.init)(keys, hyper)
    T, E = cfg.horizon, cfg.episodes

    def fused(s, h):
        return pg.chain_iteration_gradient(env, s.key, policy, h["beta"], s.mean, cov, tril, T, E, cfg.pg, prec)

    _, grad, stats = jax.jit(jax.vmap(fused))(carry, hyper)
    stats = {k: v for k, v in stats.items() if k != "health_innovation_floor"}
    parts = {
        "normals": (lambda c: bc.chain_normals(c.key, c.mean, T, E), (carry,)),
        "resets_and_key_splits": (lambda c: jax.vmap(env.reset)(jax.random.split(jax.random.split(
            jax.random.split(c.key)[1])[0], E)).obs, (carry,)),
        "episodes_filter_gradient": (lambda c, h: fused(c, h)[1:], (carry, hyper)),
        "update": (lambda c, g, h, st: pg.update(c, c.key, None, g, h["alpha"], episode_metrics=st),
                   (carry, grad, hyper, stats)),
        "iteration": (exp.iteration, (carry, hyper)),
    }
    out, tuning = {}, xla_cpu.for_learner(registry.learner("pg"))
    for name, (fn, args) in parts.items():
        f = xla_cpu.compiled(jax.jit(jax.vmap(fn)), *args, names=tuning)   # as the sweep compiles
        out[name] = ms_min_median(f, args, repeats)
    return out


def ms_min_median(fn, args, repeats: int) -> tuple[float, float]:
    """(min, median) ms of ``repeats`` calls of the compiled ``fn(*args)`` after one warm-up."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(1e3 * (time.perf_counter() - start))
    return min(times), statistics.median(times)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--numpy-repeats", type=int, default=1)
    p.add_argument("--vectorised-repeats", type=int, default=3)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--phases", action="store_true")
    args = p.parse_args(argv)

    cfg = load_config(None, [f"trials={args.trials}", "figures=[]"])
    if args.phases:
        out = {"benchmark": "fig1a_phases", "ms_min_median": phases(cfg, args.repeats)}
        print(json.dumps(out))
        return out
    runs = []
    results, first = run(cfg, progress=False)
    runs.append(first["run_s"])
    for _ in range(args.repeats - 1):
        _, again = run(cfg, progress=False)
        runs.append(again["run_s"])
    jax_run_s = statistics.median(runs)

    grid_args = (cfg.beta, cfg.alpha, cfg.trials, cfg.iterations, cfg.episodes, cfg.horizon, cfg.seed)
    numpy_s, loop = _timed(lambda: numpy_fig1a.run_grid(*grid_args), args.numpy_repeats)
    numpy_vec_s, vectorised = _timed(lambda: numpy_fig1a.run_grid_vectorised(*grid_args), args.vectorised_repeats)

    final_jax = np.asarray(results["reward"].values, np.float64)[..., -1]   # (beta, alpha, trial)
    final_np = vectorised[..., -1]
    se = np.sqrt(final_jax.var(axis=-1, ddof=1) / cfg.trials + final_np.var(axis=-1, ddof=1) / cfg.trials)
    z = np.abs(final_jax.mean(axis=-1) - final_np.mean(axis=-1)) / np.maximum(se, 1e-300)

    steps = first["env_steps"]
    out = {
        "benchmark": "fig1a_speed",
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
        "env_steps": steps,
        "jax_compile_s": first["compile_s"],
        "jax_run_s": jax_run_s,
        "jax_run_s_all": runs,
        "numpy_s": numpy_s,
        "numpy_vectorised_s": numpy_vec_s,
        "numpy_repeats": {"loop": args.numpy_repeats, "vectorised": args.vectorised_repeats},
        "speedup_run": numpy_s / jax_run_s,
        "speedup_run_vectorised": numpy_vec_s / jax_run_s,
        "speedup_total": numpy_s / (first["compile_s"] + jax_run_s),
        "env_steps_per_s": steps / jax_run_s,
        "agreement": {
            "modes_max_abs_diff": float(np.max(np.abs(vectorised - loop))),
            "final_reward_max_z": float(np.max(z)),
        },
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
