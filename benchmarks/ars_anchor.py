"""The linear-policy anchor of the brax tasks: brax's Augmented Random Search.

Runs ``brax.training.agents.ars`` (Mania et al. 2018; a = s^T W, W (observation size,
action size) from zeros, the policy class of gexplore's PG, with beta = 0 by
construction: one perturbation of W per episode) on a brax env with the episode length
and env-step budget of a gexplore config, one trainer run per seed, and prints one
JSON line per setting: the final evaluation return (brax's evaluator: ``num_eval_envs``
episodes of the mean policy, no noise) as mean and standard error over the seeds, its
per-step value (return / episode length), the env steps to reach 90 % of the final
mean (:func:`threshold`), and the wall time. ``docs/BEYOND.md`` section 3 quotes it
beside gexplore's best cell::

    python -m benchmarks.ars_anchor --env inverted_pendulum --episode-length 100 \\
        --num-timesteps 30000 --seeds 10

``--gexplore-run RUN`` prints instead, for a finished gexplore run folder, one JSON line
per beta at its best step size (``gexplore.report``'s choice): the final per-step reward
and return (mean, SE over trials), the paired difference of the final reward to the
best beta's (trial k of every cell draws the same keys), and the env steps per trial
until the mean curve first reaches 90 % of the best beta's final reward (for a final
reward <= 0, 90 % of the way to it from the first iteration's, :func:`threshold`): the
learning speed of ``docs/BEYOND.md`` section 3, and gexplore's side of the anchor::

    python -m benchmarks.ars_anchor --gexplore-run runs/brax_ip_pg [--select mean]

``--metric eval_reward`` judges a run with ``pg.eval_episodes`` by its mean policy's
noise-free episodes, as brax's evaluator judges ARS. ``--select mean`` judges each beta at its step size of highest mean reward over
iterations instead (where the final reward saturates, the best-final rule picks among
step sizes that end alike).

``--num-timesteps`` counts env steps as brax's trainer does: the steps of its training
episodes before each one's ``done`` (an episode that falls early costs fewer steps),
whereas a gexplore trial counts episodes x horizon (its envs are absorbing). Each
seed is one call of brax's trainer, which compiles its programs anew (about 1-2 minutes
a seed on a shared 2-core CPU; a GPU job for 30 seeds).

brax 0.14.2's ARS trainer does not call ``jax.device_put_replicated`` (its PPO, SAC and
APG do, and fail with jax >= 0.10.2: ``benchmarks/investigations/brax_device_put_replicated.py``),
so no workaround is needed for this anchor.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

from pathlib import Path

import jax
import numpy as np

from gexplore.config import load_config
from gexplore.records.results import load_results, standard_error
from gexplore.report import best_cells


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="inverted_pendulum", help="brax env name (backend mjx)")
    p.add_argument("--backend", default="mjx")
    p.add_argument("--episode-length", type=int, default=100, help="the gexplore config's horizon")
    p.add_argument("--num-timesteps", type=int, default=30000, help="env steps per run (gexplore: iterations x episodes x horizon)")
    p.add_argument("--directions", type=int, default=5, help="perturbations per epoch (2 episodes each, +/-)")
    p.add_argument("--top", type=int, default=5, help="best directions used in the step")
    p.add_argument("--step-size", type=float, nargs="+", default=[0.015], help="grid of ARS step sizes")
    p.add_argument("--noise-std", type=float, nargs="+", default=[0.025], help="grid of perturbation stds")
    p.add_argument("--normalize-observations", type=int, nargs="+", default=[1], choices=(0, 1),
                   help="1: ARS V2 (running observation statistics), 0: V1")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--num-evals", type=int, default=6, help="evaluations over the run (the last at the end)")
    p.add_argument("--num-eval-envs", type=int, default=128)
    p.add_argument("--gexplore-run", default=None, help="a finished gexplore run folder: print its best cells instead")
    p.add_argument("--metric", default="reward", choices=("reward", "eval_reward"),
                   help="with --gexplore-run: judge the exploring episodes' reward or, for a run with "
                        "pg.eval_episodes, the mean policy's (noise-free, as ARS's evaluation)")
    p.add_argument("--window", type=int, default=0, metavar="W",
                   help="with --gexplore-run: also each beta's mean over the last W iterations, paired against the best")
    p.add_argument("--select", default="final", choices=("final", "mean"),
                   help="with --gexplore-run: each beta's step size of highest final reward, or of highest mean over iterations")
    return p.parse_args(argv)


def threshold(start: float, final: float, fraction: float = 0.9) -> float:
    """The value a learning curve must reach: ``fraction`` of ``final`` where ``final`` > 0
    (inverted_pendulum); for a final return <= 0 (reacher's rewards are negative) the
    same fraction of the way from ``start`` (the first value) to ``final``."""
    return fraction * final if final > 0 else start + fraction * (final - start)


def steps_to_fraction(curves: np.ndarray, steps: np.ndarray, fraction: float = 0.9) -> float:
    """Env steps at which the mean over seeds of ``curves`` (seeds, evals) first reaches
    :func:`threshold` of its final value; ``steps`` (evals,) the mean steps of each evaluation."""
    mean = curves.mean(axis=0)
    hit = np.nonzero(mean >= threshold(mean[0], mean[-1], fraction))[0]
    return float(steps[hit[0]]) if len(hit) else float("nan")



def seed_runs(train, seeds: int, episode_length: int) -> dict:
    """Runs ``train(seed, progress_fn)`` (a brax trainer, its ``progress_fn`` receiving
    (env steps, metrics) at each evaluation) for seeds 0..seeds-1 and returns the
    anchor's summary fields: the final evaluation return's mean and SE over seeds (SE
    NaN for one seed), per step, the mean evaluation curve, every seed's curve
    (``eval_returns``, seeds x evaluations) and the env steps to 90 % of the final
    return (:func:`steps_to_fraction`)."""
    finals, curves, steps = [], [], []
    for seed in range(seeds):
        seen = []
        train(seed, lambda n, m: seen.append((n, float(m["eval/episode_reward"]))))
        steps.append([n for n, _ in seen])
        curves.append([r for _, r in seen])
        finals.append(seen[-1][1])
    finals, curves = np.asarray(finals), np.asarray(curves)
    mean_steps = np.asarray(steps, float).mean(axis=0)
    return {"final_return": float(finals.mean()), "final_return_se": float(standard_error(finals, 0)),
            "final_per_step": float(finals.mean() / episode_length),
            "eval_steps": mean_steps.round().tolist(), "eval_return_mean": curves.mean(axis=0).round(2).tolist(),
            "eval_returns": curves.round(4).tolist(), "steps_to_90pct_final": steps_to_fraction(curves, mean_steps)}


def speed_cells(results) -> list[tuple]:
    """:func:`gexplore.report.best_cells`' tuples, each beta (leading axis) at its step
    size of highest mean reward over trials and iterations (the learning speed) instead
    of highest final; cells with a non-finite mean are never chosen."""
    reward = results["reward"]
    lead = reward.dims[0]
    cells = []
    for i, label in enumerate(reward[lead].values):
        per = reward.isel({lead: i})
        speed = per.mean(("trial", "iteration")).values
        j = int(np.argmax(np.where(np.isfinite(speed), speed, -np.inf)))
        alpha = float(per["alpha"].values[j])
        cells.append((label.item(), alpha, per.isel(alpha=j).transpose("trial", "iteration").values, []))
    return cells


def gexplore_rows(run: str, fraction: float = 0.9, select: str = "final", metric: str = "reward",
                  window: int = 0) -> list[dict]:
    """Per beta (the run's leading axis) at its best step size (``select``: ``"final"``,
    gexplore.report's rule, or ``"mean"``, :func:`speed_cells`): final per-step reward and
    return, the paired final difference to the beta of best final, the paired
    difference in mean over iterations to the beta of the highest mean, and env steps
    to :func:`threshold` of the best final (``start`` the mean first-iteration reward
    over the betas; module docstring). ``metric``: ``"reward"`` (the exploring episodes')
    or ``"eval_reward"`` (the noise-free mean policy's of a run with ``pg.eval_episodes``),
    used for the choice of step size and for every number of the rows. ``window`` = W > 0
    adds ``last_W_per_step`` (each trial's mean over the last W iterations, mean and SE
    over trials) and ``last_W_minus_best`` (paired against the beta of best final): a
    steadier final where each iteration's value is a few episodes."""
    cfg = load_config(Path(run) / "config.toml")
    budget = json.loads((Path(run) / "summary.json").read_text())
    if "env_steps_at_start" not in budget:
        raise SystemExit(f"{run}/summary.json has no env_steps_at_start / env_steps_per_iteration (an earlier "
                         f"gexplore wrote it): rerun the sweep")
    at_start, per_iteration = budget["env_steps_at_start"], budget["env_steps_per_iteration"]
    horizon = cfg.reps.horizon if cfg.learner == "reps" else cfg.horizon
    results = load_results(run)
    if metric not in results:
        raise SystemExit(f"--metric {metric}: the run {run} has no such metric (eval_reward needs pg.eval_episodes > 0)")
    results = results.assign(reward=results[metric])
    cells = best_cells(results) if select == "final" else speed_cells(results)
    finals = [reward[:, -1].mean() for _, _, reward, _ in cells]
    best = int(np.argmax(finals))
    best_reward = cells[best][2]
    fastest_reward = cells[int(np.argmax([reward.mean() for _, _, reward, _ in cells]))][2]
    start = float(np.mean([reward[:, 0].mean() for _, _, reward, _ in cells]))
    level = threshold(start, finals[best], fraction)
    if not 0 <= window <= best_reward.shape[1]:
        raise SystemExit(f"--window must lie in [0, {best_reward.shape[1]}] (the run's iterations), got {window}")
    rows = []
    for label, alpha, reward, _ in cells:
        curve = reward.mean(axis=0)
        hit = np.nonzero(curve >= level)[0]
        diff = reward[:, -1] - best_reward[:, -1]
        speed_diff = reward.mean(axis=1) - fastest_reward.mean(axis=1)
        n = reward.shape[0]
        se = lambda x: float(np.std(x, ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
        rows.append({"beta": label, "alpha": alpha, "select": select, "metric": metric, "trials": n,
                     "final_per_step": float(curve[-1]), "final_per_step_se": se(reward[:, -1]),
                     "final_return": float(curve[-1] * horizon),
                     "final_minus_best": float(diff.mean()), "final_minus_best_se": se(diff),
                     "mean_over_iterations": float(curve.mean()), "mean_over_iterations_se": se(reward.mean(axis=1)),
                     "mean_minus_fastest": float(speed_diff.mean()), "mean_minus_fastest_se": se(speed_diff),
                     f"steps_to_{round(100 * fraction)}pct_best_final": int(at_start + (hit[0] + 1) * per_iteration) if len(hit) else None,
                     "env_steps_per_trial": int(at_start + reward.shape[1] * per_iteration)})
        if window:
            last, last_best = reward[:, -window:].mean(axis=1), best_reward[:, -window:].mean(axis=1)
            rows[-1].update({f"last_{window}_per_step": float(last.mean()), f"last_{window}_per_step_se": se(last),
                             f"last_{window}_minus_best": float((last - last_best).mean()),
                             f"last_{window}_minus_best_se": se(last - last_best)})
    return rows


def main(argv=None):
    args = parse(argv)
    if args.gexplore_run is not None:
        for row in gexplore_rows(args.gexplore_run, select=args.select, metric=args.metric, window=args.window):
            print(json.dumps(row))
        return
    import brax.envs
    from brax.training.agents.ars import train as ars

    env = brax.envs.get_environment(args.env, backend=args.backend)
    for step_size, noise_std, norm in itertools.product(args.step_size, args.noise_std, args.normalize_observations):
        t0 = time.time()
        fields = seed_runs(lambda seed, progress: ars.train(
            env, num_timesteps=args.num_timesteps, episode_length=args.episode_length,
            number_of_directions=args.directions, top_directions=args.top, step_size=step_size,
            exploration_noise_std=noise_std, normalize_observations=bool(norm), seed=seed,
            num_evals=args.num_evals, num_eval_envs=args.num_eval_envs, progress_fn=progress),
            args.seeds, args.episode_length)
        print(json.dumps({
            "env": args.env, "episode_length": args.episode_length, "num_timesteps": args.num_timesteps,
            "directions": args.directions, "top": args.top, "step_size": step_size, "noise_std": noise_std,
            "normalize_observations": bool(norm), "seeds": args.seeds, **fields,
            "wall_s": round(time.time() - t0, 1), "device": str(jax.devices()[0].platform),
        }), flush=True)


if __name__ == "__main__":
    main()
