"""The two XLA CPU costs that :mod:`gexplore.engine.xla_cpu` avoids, each on its own.

1. ``threefry``: ``jax.random.bits`` and ``jax.random.normal`` for the chain's normals
   of one Fig. 1a iteration (600 cell keys, each (7, 50, 2)), vmapped and jitted,
   lowered as jax lowers them on the CPU (a rolled loop of five trips) and inside
   :func:`gexplore.engine.xla_cpu.straight_threefry` (the rounds in line). ``same_bits``
   says whether both give the same numbers.
2. ``no_ynn``: a 50-step ``lax.scan`` over 600 x 7 two-entry states whose step holds
   one small dot (a = theta^T phi), one two-entry reduction and one mean over the
   7 episodes (the pattern of the policy gradient's time loop), compiled as XLA's CPU
   backend compiles it (dots and reductions as YNNPACK calls) and with
   :data:`gexplore.engine.xla_cpu.NO_YNN`. ``max_abs_diff`` is the largest difference.

Prints one JSON line of min / median ms of ``--repeats`` calls of each::

    python -m benchmarks.xla_cpu_costs [--repeats 30]
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.fig1a_speed import ms_min_median
from gexplore.engine import xla_cpu


def _compiled(fn, args, names=()):
    """fn compiled with the tunings ``names``, through a new function object (jax
    reuses the lowering of a function it has lowered before)."""
    return xla_cpu.compiled(jax.jit(lambda *a: fn(*a)), *args, names=names)


def threefry(repeats: int) -> dict:
    keys = jax.vmap(jax.random.key)(jnp.arange(600))
    out = {}
    for name, draw in (("bits", jax.random.bits), ("normal", jax.random.normal)):
        fn = jax.vmap(lambda k, draw=draw: draw(k, (7, 50, 2)))
        rolled, straight = _compiled(fn, (keys,)), _compiled(fn, (keys,), ("threefry",))
        out[name] = {
            "rolled_ms": ms_min_median(rolled, (keys,), repeats),
            "straight_ms": ms_min_median(straight, (keys,), repeats),
            "same_bits": bool(np.array_equal(np.asarray(rolled(keys)), np.asarray(straight(keys)))),
            "rolled_has_loop": "while" in rolled.as_text(),
            "straight_has_loop": "while" in straight.as_text(),
        }
    return out


def small_loop(repeats: int) -> dict:
    rng = np.random.default_rng(0)
    theta = jnp.asarray(rng.standard_normal((600, 7, 50, 2)), jnp.float32)
    s0 = jnp.asarray(rng.standard_normal((600, 7, 2)), jnp.float32)

    def episode(s, thetas):
        def step(c, th):
            s, total = c
            a = th @ s                                   # a small dot
            s = jnp.stack([s[0] + 0.1 * s[1], s[1] + 0.1 * (a - 0.1 * s[1])])
            r = jnp.exp(-jnp.sum(s * s) / 8.0)           # a two-entry reduction
            b = jax.lax.pmean(r, "episode")              # the mean over the episodes
            return (s, total + (r - b)), None

        return jax.lax.scan(step, (s, jnp.zeros(())), thetas)[0][1]

    fn = jax.vmap(jax.vmap(episode, axis_name="episode"))
    default, no_ynn = _compiled(fn, (s0, theta)), _compiled(fn, (s0, theta), ("no_ynn",))
    return {
        "default_ms": ms_min_median(default, (s0, theta), repeats),
        "no_ynn_ms": ms_min_median(no_ynn, (s0, theta), repeats),
        "default_ynn_calls": default.as_text().count("__ynn_fusion"),
        "no_ynn_ynn_calls": no_ynn.as_text().count("__ynn_fusion"),
        "max_abs_diff": float(jnp.max(jnp.abs(default(s0, theta) - no_ynn(s0, theta)))),
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=30)
    args = p.parse_args(argv)
    out = {"benchmark": "xla_cpu_costs", "device": jax.devices()[0].platform, "jax": jax.__version__,
           "threefry": threefry(args.repeats), "no_ynn": small_loop(args.repeats)}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
