"""Does XLA's CPU LAPACK hang inside wide vmapped solver loops? A minimal reproduction.

The REPS learners once replaced every Cholesky and triangular solve by ``lax.scan``
loops because, with jaxlib 0.10 on a 2-core CPU, batched LAPACK calls inside vmapped
loops were seen to hang. This script builds the pattern of one REPS iteration with
XLA's own decompositions and nothing else: a vmap over ``--cells`` cells of

* a ``fori_loop`` of Newton steps, each a Cholesky of a (k+1) x (k+1) system and two
  triangular solves (the dual), and, independent of it,
* a ``while_loop`` with a data-dependent stop, each step a Cholesky of an H x H matrix
  and triangular solves with many right-hand sides (an L-BFGS fit of D),

and runs it in a fresh subprocess per setting of XLA's CPU scheduler flag
(``--xla_cpu_enable_concurrency_optimized_scheduler``: unset, true, false), each with
a ``--timeout``. A run that does not finish in time counts as a hang.

Prints one JSON line per setting: ``{"scheduler_flag", "finished", "seconds", "jax"}``
and a summary line. Exit status 0 whether or not a hang is seen (it is a measurement).

    python -m benchmarks.investigations.cpu_lapack_hang [--cells 70] [--repeats 5] [--timeout 120]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

FLAG = "xla_cpu_enable_concurrency_optimized_scheduler"


def workload(cells: int, repeats: int, k: int = 100, horizon: int = 50, steps: int = 30) -> float:
    """Seconds for ``repeats`` calls of the vmapped two-branch program (compile included)."""
    import jax
    import jax.numpy as jnp
    from jax.scipy.linalg import cho_solve, solve_triangular

    def newton(a, b):
        def body(_, x):
            m = a + jnp.outer(x, x) * 1e-3
            c = jnp.linalg.cholesky(m)
            return x - 0.5 * cho_solve((c, True), m @ x - b)

        return jax.lax.fori_loop(0, steps, body, jnp.zeros_like(b))

    def fit(cov, rhs):
        def cond(state):
            i, scale, _ = state
            return (i < steps) & (scale > 1e-3)

        def body(state):
            i, scale, acc = state
            c = jnp.linalg.cholesky(cov + scale * jnp.eye(cov.shape[0]))
            z = solve_triangular(c, rhs, lower=True)
            return i + 1, scale * 0.5, acc + jnp.sum(z * z)

        return jax.lax.while_loop(cond, body, (0, jnp.ones(()), jnp.zeros(())))[2]

    def cell(key):
        k1, k2, k3 = jax.random.split(key, 3)
        g = jax.random.normal(k1, (k + 1, 3 * (k + 1)))
        a = g @ g.T / g.shape[1] + jnp.eye(k + 1)
        h = jax.random.normal(k2, (horizon, 2 * horizon))
        cov = h @ h.T / h.shape[1] + jnp.eye(horizon)
        return newton(a, jax.random.normal(k3, (k + 1,))), fit(cov, jnp.eye(horizon))

    program = jax.jit(jax.vmap(cell))
    keys = jax.random.split(jax.random.PRNGKey(0), cells)
    start = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(program(keys))
    return time.perf_counter() - start


def run_setting(setting: str | None, cells: int, repeats: int, timeout: float) -> dict:
    env = dict(os.environ)
    flags = " ".join(f for f in env.get("XLA_FLAGS", "").split() if FLAG not in f)
    if setting is not None:
        flags = f"{flags} --{FLAG}={setting}".strip()
    env["XLA_FLAGS"] = flags
    env["JAX_PLATFORMS"] = "cpu"
    code = (f"from benchmarks.investigations.cpu_lapack_hang import workload; import json, jax; "
            f"print(json.dumps({{'seconds': workload({cells}, {repeats}), 'jax': jax.__version__}}))")
    start = time.perf_counter()
    try:
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout,
                             cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    except subprocess.TimeoutExpired:
        return {"scheduler_flag": setting or "unset", "finished": False, "seconds": round(time.perf_counter() - start, 1)}
    if out.returncode != 0:
        return {"scheduler_flag": setting or "unset", "finished": False, "error": out.stderr.strip()[-500:]}
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return {"scheduler_flag": setting or "unset", "finished": True, "seconds": round(result["seconds"], 2),
            "jax": result["jax"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=70)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args(argv)
    rows = []
    for setting in (None, "true", "false"):
        row = run_setting(setting, args.cells, args.repeats, args.timeout)
        row.update(cells=args.cells, repeats=args.repeats, cpus=os.cpu_count())
        print(json.dumps(row), flush=True)
        rows.append(row)
    hung = [r["scheduler_flag"] for r in rows if not r["finished"]]
    print(json.dumps({"benchmark": "cpu_lapack_hang", "hung": hung, "cpus": os.cpu_count()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
