"""Does gexplore's PPO learn? Each exploration setting against the same program with
its steps zeroed.

For each setting (``--set`` overrides of the point-mass PPO config below, one run per
``--case``), runs ``--trials`` trials at the step size ``--alpha`` and the same trials
(the same keys) at step size 1e-12, whose Adam steps are zero to float precision (the
observation statistics still move), all in one vmapped program, and prints one JSON
line per case: the mean reward per step of the first and of the last 10 iterations,
learned and zeroed, and the gain (last - first) of each, means over trials with their
SE. ``docs/BEYOND.md`` section 9 quotes::

    python -m benchmarks.ppo_learning --case ppo.exploration=white \\
        --case ppo.exploration=chain --case ppo.exploration=chain,ppo.base_std=1.0

(the chain cases at beta = 0.5 with the exact ratio; a case is comma-separated
``--set`` items).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from gexplore import registry
from gexplore.config import apply_overrides, config_from_dict, make_config
from gexplore.core.experiment import run_trial

ZEROED_ALPHA = 1e-12
WINDOW = 10


def base_config(iterations: int, trials: int, alpha: float, beta: float):
    return make_config(task="point_mass", learner="ppo", trials=trials, iterations=iterations, episodes=16,
                       horizon=50, beta=[beta], alpha=[alpha], figures=["fig1a"],
                       ppo={"exploration": "chain", "likelihood": "exact", "hidden_sizes": [16, 16]})


def learned_and_zeroed(cfg, seed: int = 0) -> np.ndarray:
    """(2, trials, iterations) reward per step: at ``cfg.alpha[0]``, then at 1e-12."""
    exp = registry.make_experiment(cfg)
    keys = jax.random.split(jax.random.PRNGKey(seed), cfg.trials)
    alphas = jnp.asarray([cfg.alpha[0]] * cfg.trials + [ZEROED_ALPHA] * cfg.trials)
    beta = jnp.float32(cfg.beta[0])
    run = jax.jit(jax.vmap(lambda k, a: run_trial(exp, k, {"beta": beta, "alpha": a})))
    reward = np.asarray(run(jnp.concatenate([keys, keys]), alphas)["reward"])
    return reward.reshape(2, cfg.trials, -1)


def _mean_se(x) -> tuple[float, float]:
    x = np.asarray(x, float)
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", action="append", default=None, help="comma-separated --set items (repeatable)")
    p.add_argument("--iterations", type=int, default=40)
    p.add_argument("--trials", type=int, default=4)
    p.add_argument("--alpha", type=float, default=3e-3)
    p.add_argument("--beta", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    for case in args.case or ["ppo.exploration=chain"]:
        cfg = base_config(args.iterations, args.trials, args.alpha, args.beta)
        overrides = [item for item in case.split(",") if item]
        cfg = config_from_dict(apply_overrides(cfg.to_dict(), overrides))
        start = time.perf_counter()
        reward = learned_and_zeroed(cfg, args.seed)
        wall = time.perf_counter() - start
        first, last = reward[..., :WINDOW].mean(-1), reward[..., -WINDOW:].mean(-1)
        row = {"case": case, "beta": cfg.beta[0], "alpha": cfg.alpha[0], "trials": cfg.trials,
               "iterations": cfg.iterations, "wall_s": round(wall, 1)}
        for i, name in enumerate(("learned", "zeroed")):
            for label, values in (("first", first[i]), ("last", last[i]), ("gain", last[i] - first[i])):
                row[f"{name}_{label}"], row[f"{name}_{label}_se"] = _mean_se(values)
        row["gain_difference"], row["gain_difference_se"] = _mean_se((last - first)[0] - (last - first)[1])
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
