"""Where the run time of the tactile hand's physics goes: MuJoCo's forward dynamics by phase.

The phases of ``mjx.forward`` in its order (position, position sensors, velocity,
velocity sensors, actuation, acceleration, constraint solver, acceleration sensors) are
timed as prefixes: the integration alone, then the integration after the phases up to
each one; the last prefix is the hand's physics slot (one of the 26 of a policy step in
:func:`gexplore.envs.hand.env.advance`), and the difference of two prefixes is a phase.
Each prefix runs ``--batch`` states at once, ``--steps`` times in a ``lax.scan`` that
carries the integrated state, as a rollout does; the states start at the grips'
forwarded start states (:attr:`TactileHand.start_data`), three grips in turn. Prints one
JSON line per prefix: microseconds per slot (best of ``--repeats``) and the difference to
the prefix before it (the phase, when all prefixes run). ``--option FIELD=VALUE`` times a
model with another solver option (a what-if: the physics changes). ``--solver-iterations
STEPS`` also counts the constraint solver's Newton iterations per cell and slot over
STEPS policy steps of random PD targets: under ``vmap`` MJX's solver loop runs until the
batch's slowest cell is done, so its cost follows the largest count, not the mean::

    python -m benchmarks.investigations.hand_forward_phases [--batch 750] [--steps 26] [--solver-iterations 5]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from gexplore.config import load_config, make_env
from gexplore.envs.hand import env as hand_env
from gexplore.envs.hand.env import integrator


PHASES = ("fwd_position", "sensor_pos", "fwd_velocity", "sensor_vel", "fwd_actuation",
          "fwd_acceleration", "solve", "sensor_acc")


def prefixes(m):
    """name -> f(m, d) -> d: the integration after the phases of ``mjx.forward`` up to
    and including `name` (``integrate`` alone first; the last is the hand's slot)."""
    integrate = integrator(m)

    def prefix(k):
        def f(m, d):
            for name in PHASES[:k]:
                d = getattr(mjx, name)(m, d)
            return integrate(m, d)
        return f

    return {"integrate": prefix(0), **{name: prefix(k + 1) for k, name in enumerate(PHASES)}}


def timed(f, m, d, steps: int, repeats: int) -> float:
    """Best seconds of one call of `steps` chained applications of `f` over the batch:
    each application starts from the state the last one integrated, as in a rollout
    (a carry that did not move would let XLA hoist the phases out of the loop)."""

    def chained(d):
        def body(d, _):
            return jax.vmap(f, in_axes=(None, 0))(m, d), None

        return jax.lax.scan(body, d, None, length=steps)[0]

    compiled = jax.jit(chained).lower(d).compile()
    jax.block_until_ready(compiled(d))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(d))
        best = min(best, time.perf_counter() - t0)
    return best


@contextlib.contextmanager
def counting_solver_iterations(counts: list):
    """While active, every ``jax.lax.while_loop`` whose result has ``solver_niter`` (MJX's
    constraint solver) reports each cell's Newton iterations into `counts` when it runs.
    Instrumentation for this script only: the loop itself is unchanged."""
    original = jax.lax.while_loop

    def counted(cond, body, init):
        out = original(cond, body, init)
        if hasattr(out, "solver_niter"):
            jax.debug.callback(lambda n: counts.append(np.asarray(n)), out.solver_niter)
        return out

    jax.lax.while_loop = counted
    try:
        yield
    finally:
        jax.lax.while_loop = original


def solver_iterations(env, d, policy_steps: int, seed: int = 0) -> dict:
    """Newton iterations per cell and physics slot over `policy_steps` policy steps of
    uniformly random PD targets in the env's action range, from the states `d`."""
    counts: list = []
    lo, hi = env.physics.action_low, env.physics.action_high
    target = jax.random.uniform(jax.random.PRNGKey(seed), (d.qpos.shape[0], 3), minval=lo, maxval=hi)
    with counting_solver_iterations(counts):
        step = jax.jit(jax.vmap(lambda d, t: hand_env.advance(env.mjx_model, d, t, env.physics, env.layout)))
        for _ in range(policy_steps):
            d = jax.block_until_ready(step(d, target))
    n = np.concatenate([np.ravel(c) for c in counts]).astype(int)
    return {"solver_iterations": "per cell and slot", "slots": int(n.size), "mean": round(float(n.mean()), 3),
            "max": int(n.max()), "histogram": np.bincount(n).tolist()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/fig6_hand.toml")
    ap.add_argument("--batch", type=int, default=750)
    ap.add_argument("--steps", type=int, default=26)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--prefixes", default="all", help="comma-separated prefix names, all, or none")
    ap.add_argument("--solver-iterations", type=int, default=0, metavar="STEPS",
                    help="also count the solver's Newton iterations per cell over STEPS policy steps")
    ap.add_argument("--option", action="append", default=[], metavar="FIELD=VALUE",
                    help="time a model whose mjx opt.FIELD is VALUE (a what-if: results change)")
    args = ap.parse_args(argv)
    if args.solver_iterations and args.batch > 60:
        # one host callback per cell and slot: at 750 cells on the 2-core CPU a run stalled
        ap.error(f"--solver-iterations counts with one host callback per cell and slot; use --batch <= 60, got {args.batch}")
    cfg = load_config(args.config, [])
    env = make_env(cfg)
    m = env.mjx_model
    for item in args.option:
        field, _, value = item.partition("=")
        if not hasattr(m.opt, field) or not value:
            ap.error(f"--option: {item!r} is not FIELD=VALUE of an mjx opt field")
        old = getattr(m.opt, field)          # a Python int (iterations) or a () array (tolerances)
        new = jnp.asarray(float(value), old.dtype) if isinstance(old, jax.Array) else type(old)(float(value))
        m = m.tree_replace({f"opt.{field}": new})
    start = env.start_data
    grips = np.arange(args.batch) % np.asarray(start.qpos).shape[0]
    d = jax.device_put(jax.tree.map(lambda x: jnp.asarray(x)[grips], start))
    d = jax.jit(jax.vmap(mjx.forward, in_axes=(None, 0)))(m, d)
    table = prefixes(m)
    chosen = {"all": list(table), "none": []}.get(args.prefixes, args.prefixes.split(","))
    unknown = sorted(set(chosen) - set(table))
    if unknown:
        ap.error(f"--prefixes: unknown {unknown}; allowed: all, none or {', '.join(table)}")
    device = jax.devices()[0].device_kind
    rows = {}
    for name in chosen:
        rows[name] = 1e6 * timed(table[name], m, d, args.steps, args.repeats) / args.steps
    if args.solver_iterations:
        print(json.dumps({"batch": args.batch, "device": device, **solver_iterations(env, d, args.solver_iterations)}))
    previous = 0.0
    for name, us in rows.items():
        row = {"up_to": name, "device": device, "batch": args.batch, "options": args.option,
               "us_per_slot": round(us, 1), "since_previous_us": round(us - previous, 1)}
        previous = us
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
