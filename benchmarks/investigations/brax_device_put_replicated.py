"""Which of brax's trainers run with the installed jax? A minimal reproduction.

brax 0.14.2's PPO, SAC and APG trainers (and ``brax.training.pmap.bcast_local_devices``)
call ``jax.device_put_replicated``, which the installed jax may no longer have (it is
absent from jax 0.10.2 and 0.11.2): they fail with ``AttributeError`` before training.
Its ARS trainer does not call it. This script checks both with the smallest call that
reaches the line: ``bcast_local_devices`` of one array, and one epoch of brax's ARS on
``inverted_pendulum`` (10 steps per episode, generalized backend, so that it compiles
quickly).

Prints one JSON line: the jax and brax versions, whether jax has
``device_put_replicated``, and for each call ``"ok"`` or the error it raised. Exit status
0 either way (it is a measurement).

    python -m benchmarks.investigations.brax_device_put_replicated
"""

from __future__ import annotations

import importlib.metadata
import json

import jax
import jax.numpy as jnp


def attempt(fn) -> str:
    try:
        fn()
        return "ok"
    except Exception as err:  # the measurement is which error, if any
        return f"{type(err).__name__}: {err}"


def main():
    import brax.envs
    from brax.training import pmap
    from brax.training.agents.ars import train as ars

    env = brax.envs.get_environment("inverted_pendulum", backend="generalized")
    out = {
        "jax": jax.__version__,
        "brax": importlib.metadata.version("brax"),
        "jax_has_device_put_replicated": hasattr(jax, "device_put_replicated"),
        "brax.training.pmap.bcast_local_devices": attempt(lambda: pmap.bcast_local_devices(jnp.zeros(3))),
        "brax.training.agents.ars.train": attempt(lambda: ars.train(env, num_timesteps=10, episode_length=10,
                                                                    number_of_directions=2, top_directions=2,
                                                                    num_eval_envs=2)),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
