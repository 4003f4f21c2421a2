"""Throughput of the tactile hand env (envs/hand) under jit + vmap.

For each batch width, one XLA program runs `width` rollouts of 30 policy steps
(25 physics steps of 2 ms each, so 750 physics steps per rollout) from balanced
(start, target) grips with uniformly random PD targets in the action range. Compile
time (lower + compile) is reported apart from the run time of the compiled program
(best of `--repeats` runs, each with a fresh key; with repeats > 1 the first run also
serves as the warm-up). Prints one JSON line per width:

  {"benchmark": "hand_speed", "device": ..., "batch": ..., "compile_s": ...,
   "run_s": ..., "physics_steps_per_s": ..., "policy_steps_per_s": ...}

Runs on whatever `jax.devices()[0]` is (CPU or GPU), unchanged.

  python -m benchmarks.hand_speed                 # widths 30, 256, 1024
  python -m benchmarks.hand_speed --batches 30    # a quick run
"""

from __future__ import annotations

import argparse
import json
import os
import time

# The MJX rollout at width 1024 hangs under XLA's concurrency-optimised CPU scheduler
# (gexplore.sweep.cli_xla_flags); set the flag for this process before jax starts.
from gexplore.sweep import add_cpu_scheduler_flag  # noqa: E402

add_cpu_scheduler_flag()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from gexplore.envs.hand.env import HORIZON, TactileHand
from gexplore.envs.hand.grips import balanced_grip_pairs


def make_program(env: TactileHand, batch: int):
    """A jitted function key -> (total reward, dropped count, unstable count)."""
    low, high = env.physics.action_low, env.physics.action_high

    def rollout(key, start, target):
        k_reset, k_act = jax.random.split(key)
        state = env.reset_with(k_reset, start, target)
        actions = jax.random.uniform(k_act, (HORIZON, 2), minval=low, maxval=high)

        def body(s, a):
            s = env.step(s, a)
            return s, s.reward

        state, rewards = jax.lax.scan(body, state, actions)
        return jnp.sum(rewards), state.info["dropped"], state.info["unstable"]

    def program(key):
        k_pairs, k_roll = jax.random.split(key)
        start, target = balanced_grip_pairs(k_pairs, batch)
        ret, dropped, unstable = jax.vmap(rollout)(jax.random.split(k_roll, batch), start, target)
        return jnp.mean(ret), jnp.sum(dropped), jnp.sum(unstable)

    return jax.jit(program)


def bench(env: TactileHand, batch: int, repeats: int, device) -> dict:
    key = jax.device_put(jax.random.PRNGKey(0), device)
    program = make_program(env, batch)
    t0 = time.perf_counter()
    compiled = program.lower(key).compile()
    compile_s = time.perf_counter() - t0
    run_s = float("inf")
    for r in range(repeats):
        k = jax.random.fold_in(key, r + 1)
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(k))
        run_s = min(run_s, time.perf_counter() - t0)
    policy_steps = batch * HORIZON
    physics_steps = policy_steps * env.physics.physics_steps_per_policy_step
    return {
        "benchmark": "hand_speed",
        "device": f"{device.platform}:{device.device_kind}",
        "batch": batch,
        "compile_s": round(compile_s, 3),
        "run_s": round(run_s, 4),
        "physics_steps_per_s": round(physics_steps / run_s, 1),
        "policy_steps_per_s": round(policy_steps / run_s, 1),
        "horizon": HORIZON,
        "physics_steps_per_policy_step": env.physics.physics_steps_per_policy_step,
        "mean_return": round(float(out[0]), 2),
        "dropped": int(out[1]),
        "unstable": int(out[2]),
        "jax": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Tactile hand env throughput (one JSON line per width).")
    parser.add_argument("--batches", type=int, nargs="+", default=[30, 256, 1024], help="vmap widths")
    parser.add_argument("--repeats", type=int, default=1, help="timed runs per width (best is reported)")
    args = parser.parse_args(argv)
    if any(b < 1 for b in args.batches):
        parser.error("--batches must be integers >= 1")
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    device = jax.devices()[0]
    env = TactileHand()
    with jax.default_device(device):
        for batch in args.batches:
            print(json.dumps(bench(env, batch, args.repeats, device)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
