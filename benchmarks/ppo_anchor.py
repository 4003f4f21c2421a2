"""The deep-RL anchor of the PPO learner: brax's own PPO beside gexplore's white-noise PPO, in one run.

Runs ``brax.training.agents.ppo.train`` (one trainer call per seed) and gexplore's PPO
with ``ppo.exploration = "white"`` (all seeds as the trials of one program,
:func:`gexplore.sweep.run`) on the same env, budget, network sizes and PPO settings,
and prints one JSON line: per learner the final return (mean and SE over seeds), its
curve, env steps per second with compilation excluded and the compile time apart, and
the difference of the two final returns with the verdict whether it lies within 2 SE::

    python -m benchmarks.ppo_anchor --task brax:inverted_pendulum --backend mjx \\
        --envs 64 --horizon 1000 --iterations 45 --minibatches 8 --hidden 64 64 \\
        --learning-rate 3e-4 --discount 0.97 --clip 0.3 --entropy-cost 0.01 \\
        --reward-scale 10 --max-grad-norm inf --seeds 10

(brax's tuned settings for ``inverted_pendulum`` with an episode-long unroll, at a
budget where it reached its plateau on the CPU: docs/BEYOND.md, section 9;
``benchmarks/ppo_grid.sh`` runs it.)

Budget: ``--iterations`` N updates, each on ``--envs`` E episodes (envs) of
``--horizon`` H steps, so N x E x H env steps: brax's ``num_timesteps``. brax's PPO
gets ``num_envs = E``, ``unroll_length = H``, ``batch_size x num_minibatches = E``
(``num_minibatches = --minibatches``), so each of its training steps is one unroll of
H steps in each of the E envs and its minibatches are whole unrolls, as gexplore's are
whole episodes; ``num_evals`` - 1 (``--num-evals``) must divide N.

The final return of each learner is the average undiscounted return of episodes of H
steps from a reset, run by the stochastic policy after the N-th update:
brax's evaluator on ``--num-eval-envs`` envs (default E; ``deterministic_eval = False``,
so the actions are sampled as in training), gexplore's E exploring episodes of an
(N+1)-th iteration (the program runs N + 1 iterations; the last one's update is not
counted in the budget). Its episodes end at ``done`` and score 0 from there
(:class:`gexplore.registry.Absorbing`), as brax's evaluator stops adding rewards at
``done``. The curves pair brax's k-th evaluation (after k N / (num_evals - 1)
updates) with gexplore's iteration of the same number of updates before it.

The two learners share no random numbers, so the difference of their final returns is
unpaired: gexplore minus brax, SE sqrt(SE_g^2 + SE_b^2), verdict ``within_2se``.

brax's trainer compiles anew at every call, so its seeds cost a compile each; where one
command may not run long, the sides and brax's seeds run apart and are merged::

    python -m benchmarks.ppo_anchor ... --side gexplore > g.json
    python -m benchmarks.ppo_anchor ... --side brax --seeds 5 > b0.json
    python -m benchmarks.ppo_anchor ... --side brax --seeds 5 --first-seed 5 > b5.json
    python -m benchmarks.ppo_anchor --combine g.json b0.json b5.json

(each line carries its per-seed final returns and curves; ``--combine`` checks that the
runs share their settings and that no seed repeats, and prints the line of a run of
both sides; ``--combine ... --at-updates U`` judges the returns after U updates, an
evaluation point of the runs, instead of the final ones).

Throughput: gexplore's env steps per second are those of the whole program (all
seeds, N + 1 iterations, the env steps of the iterations' episodes) over its run
time, its compile time apart (``gexplore.sweep``'s summary). brax's are per trainer
call (one seed), from its own ``training/walltime`` at the evaluations: the epochs
after the first (which holds the compile), so ``--num-evals`` >= 3 gives a value;
``compile_s`` is the first epoch's time minus its env steps at that rate (the first
evaluation's compile is in ``eval_s``, the time outside the training epochs).
``wall_s`` is each side's whole wall time (brax: all seeds, one after the other,
each compiling anew).

Matched (gexplore field = brax argument): ``horizon`` = ``episode_length`` =
``unroll_length``; ``episodes`` = ``num_envs`` = ``batch_size x num_minibatches``;
``ppo.minibatches`` = ``num_minibatches``; ``ppo.epochs`` = ``num_updates_per_batch``;
``alpha`` = ``learning_rate`` (Adam, no schedule); ``ppo.discount`` = ``discounting``;
``ppo.gae_lambda`` = ``gae_lambda``; ``ppo.clip`` = ``clipping_epsilon``;
``ppo.entropy_coef`` = ``entropy_cost``; ``ppo.value_coef`` = ``vf_loss_coefficient``
(both losses are ``coef x 0.5 x mean squared error``); ``ppo.reward_scale`` =
``reward_scaling``; ``ppo.max_grad_norm`` = ``max_grad_norm`` (inf: None);
``ppo.normalize_advantages`` = ``normalize_advantage``; ``ppo.normalize_observations``
= ``normalize_observations``; the networks: ``ppo.hidden_sizes`` for both the policy
and the value MLP, ``ppo.activation``, a Gaussian policy without tanh squashing
(``distribution_type = "normal"``) with a learned state-independent log std starting
at ``ppo.init_std`` (``noise_std_type = "log"``), hidden kernels LeCun normal (flax's
default, gexplore's), the mean's kernel variance-scaled by 1e-4 (gexplore's mean
layer), biases zero.

Not matched, by the two programs' design:

* brax's envs reset themselves and run on across unrolls: after an early ``done`` the
  rest of the unroll belongs to a new episode, and every env step of its budget is a
  live step. gexplore resets every env at each iteration and its episodes are
  absorbing, so its E x H steps include the absorbed ones after an early end (at the
  same budget brax sees more live transitions where episodes end early).
* Four estimates that gexplore makes one way by default and brax another; ``--as-brax``
  makes gexplore's the same as brax's (:data:`AS_BRAX`), each also has its own flag:

  - the policy's advantage (``--advantage``): brax's is r_t + gamma R_{t+1} - V(s_t),
    R the lambda-returns (``ppo.advantage = "vtrace"``), gexplore's GAE's A_t;
  - at the time limit (``--time-limit``) brax zeroes the last step's advantage and
    TD error (``truncation``, ``ppo.time_limit = "drop"``); gexplore bootstraps the
    value of the state after the last step;
  - brax computes advantages and targets at each minibatch step from the current
    critic (``--advantage-timing``, ``ppo.advantage_timing = "minibatch"``); gexplore
    once per iteration, before its update;
  - brax updates the observation statistics with an unroll's observations before its
    update (``--obs-stats-update``, ``ppo.obs_stats_update = "before"``; the behaviour
    log-densities were computed with the earlier statistics); gexplore after its
    update, so an iteration's ratio starts at exactly 1.

  gexplore's part of the JSON line records them (``estimates``).
* brax's normaliser divides by a std clipped to [1e-6, 1e6] (``std_eps`` 0); gexplore
  by sqrt(var + ``ppo.obs_var_eps``).
* Advantages are standardised over a minibatch's steps (brax: all; gexplore: the live
  ones); brax's epsilon 1e-8, gexplore's ``ppo.advantage_eps``.
* brax draws its minibatches by permuting the unrolls of all envs; gexplore permutes
  episodes; the random streams differ throughout.
* brax computes its entropy bonus from the policy's distribution per step, gexplore
  from the per-step marginal (the same for white noise).

brax 0.14.2's PPO calls ``jax.device_put_replicated``, which jax 0.10.2 and 0.11 no
longer have (``benchmarks/investigations/brax_device_put_replicated.py``): while its
trainer runs, :func:`replicated_put` stands in for it (the same values through
``jax.pmap`` of the identity over a stacked tree), and is removed afterwards.

Playground tasks (``--task playground:<name>``, with ``pip install playground``) give
brax's trainer the env through ``mujoco_playground.wrapper.wrap_for_brax_training`` and
both learners Playground's config overrides ``impl = "jax"``
(:class:`gexplore.registry.PlaygroundKwargs`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.ars_anchor import seed_runs, steps_to_fraction
from gexplore.config import load_config
from gexplore.ppo.config import ACTIVATIONS, ADVANTAGE_TIMINGS, ADVANTAGES, OBS_STATS_UPDATES, TIME_LIMITS
from gexplore.records.results import standard_error
from gexplore.sweep import run

BASE_CONFIG = "configs/ppo_inverted_pendulum_smoke.toml"
# gexplore's estimates that brax's PPO makes otherwise (module docstring, "Not matched"):
# the gexplore-side settings of --as-brax, recorded in gexplore's part of the line
AS_BRAX = {"advantage": "vtrace", "time_limit": "drop", "advantage_timing": "minibatch", "obs_stats_update": "before"}


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="brax:inverted_pendulum", help="brax:<name> or playground:<name>")
    p.add_argument("--backend", default="mjx", help="brax tasks: the env's backend (env.backend)")
    p.add_argument("--horizon", type=int, default=1000, help="episode length H (horizon, episode_length, unroll_length)")
    p.add_argument("--envs", type=int, default=256, help="parallel envs E (episodes, num_envs)")
    p.add_argument("--iterations", type=int, default=30, help="updates N; the budget is N x E x H env steps")
    p.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="ppo.hidden_sizes (policy and value)")
    p.add_argument("--activation", default="tanh", choices=ACTIVATIONS)
    p.add_argument("--learning-rate", type=float, default=3e-4, help="alpha = learning_rate")
    p.add_argument("--epochs", type=int, default=4, help="ppo.epochs = num_updates_per_batch")
    p.add_argument("--minibatches", type=int, default=4, help="ppo.minibatches = num_minibatches (divides E)")
    p.add_argument("--discount", type=float, default=0.99)
    p.add_argument("--gae-lambda", type=float, default=0.95)
    p.add_argument("--clip", type=float, default=0.2)
    p.add_argument("--entropy-cost", type=float, default=0.0)
    p.add_argument("--value-coef", type=float, default=0.5)
    p.add_argument("--reward-scale", type=float, default=1.0)
    p.add_argument("--max-grad-norm", type=float, default=0.5, help="inf: no clip")
    p.add_argument("--init-std", type=float, default=1.0)
    p.add_argument("--normalize-observations", type=int, default=1, choices=(0, 1))
    p.add_argument("--advantage", default="gae", choices=ADVANTAGES, help="gexplore: ppo.advantage")
    p.add_argument("--time-limit", default="bootstrap", choices=TIME_LIMITS, help="gexplore: ppo.time_limit")
    p.add_argument("--advantage-timing", default="iteration", choices=ADVANTAGE_TIMINGS,
                   help="gexplore: ppo.advantage_timing")
    p.add_argument("--obs-stats-update", default="after", choices=OBS_STATS_UPDATES,
                   help="gexplore: ppo.obs_stats_update")
    p.add_argument("--as-brax", action="store_true",
                   help="gexplore computes its estimates as brax's PPO: " + ", ".join(f"{k} = {v}" for k, v in AS_BRAX.items()))
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="gexplore's run seed (its trials are seeds 0..S-1 of it)")
    p.add_argument("--num-evals", type=int, default=4, help="brax's evaluations, the first before training")
    p.add_argument("--num-eval-envs", type=int, default=None, help="brax's evaluation episodes (default: E)")
    p.add_argument("--side", default="both", choices=("both", "gexplore", "brax"), help="which learner(s) to run")
    p.add_argument("--first-seed", type=int, default=0, help="brax's seeds are first-seed .. first-seed + seeds - 1")
    p.add_argument("--combine", nargs="+", default=None, metavar="JSON",
                   help="merge the JSON lines of earlier runs (module docstring) instead of running")
    p.add_argument("--at-updates", type=int, default=None, metavar="U",
                   help="with --combine: judge the return after U updates (an evaluation point of the runs) "
                        "instead of the final one")
    args = p.parse_args(argv)
    if args.combine is not None:
        return args
    if args.as_brax:
        for name, value in AS_BRAX.items():
            setattr(args, name, value)
    if args.envs % args.minibatches:
        p.error(f"--minibatches ({args.minibatches}) must divide --envs ({args.envs})")
    if args.num_evals < 2 or args.iterations % (args.num_evals - 1):
        p.error(f"--num-evals - 1 ({args.num_evals - 1}) must be >= 1 and divide --iterations ({args.iterations})")
    return args


def replicated_put(tree, devices, axis_name: str = "i"):
    """What ``jax.device_put_replicated(tree, devices)`` gave: every leaf stacked once per
    device along a new leading axis, each slice on its device. The copy is a ``jax.pmap``
    over ``axis_name``, brax's own pmap axis (``_PMAP_AXIS_NAME`` of its trainers): jax
    0.10 keys a compiled program on the mesh axis names of its arguments, so arrays
    from a pmap of another name make brax's training epoch and evaluator compile again
    at their next call."""
    stacked = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * len(devices)), tree)
    return jax.pmap(lambda v: v, axis_name=axis_name, devices=devices)(stacked)


@contextlib.contextmanager
def device_put_replicated():
    """``jax.device_put_replicated`` = :func:`replicated_put` inside the block, where the
    installed jax lacks it; removed again at the end."""
    if hasattr(jax, "device_put_replicated"):
        yield
        return
    jax.device_put_replicated = replicated_put
    try:
        yield
    finally:
        del jax.device_put_replicated


def gexplore_overrides(args) -> list[str]:
    """The ``--set`` overrides of the base config for gexplore's side."""
    sets = [f"task={args.task}"]
    if args.task.startswith("brax:"):
        sets.append(f'env.backend="{args.backend}"')
    sets += [f"trials={args.seeds}", f"seed={args.seed}", f"iterations={args.iterations + 1}",
             f"episodes={args.envs}", f"horizon={args.horizon}", "beta=[1.0]", f"alpha=[{args.learning_rate!r}]",
             'experiment="ppo_anchor_white"', 'ppo.exploration="white"',
             f"ppo.hidden_sizes={list(args.hidden)}", f'ppo.activation="{args.activation}"',
             f"ppo.epochs={args.epochs}", f"ppo.minibatches={args.minibatches}",
             f"ppo.discount={args.discount!r}", f"ppo.gae_lambda={args.gae_lambda!r}", f"ppo.clip={args.clip!r}",
             f"ppo.entropy_coef={args.entropy_cost!r}", f"ppo.value_coef={args.value_coef!r}",
             f"ppo.reward_scale={args.reward_scale!r}",
             f"ppo.max_grad_norm={'inf' if math.isinf(args.max_grad_norm) else repr(args.max_grad_norm)}",
             f"ppo.init_std={args.init_std!r}",
             f"ppo.normalize_observations={'true' if args.normalize_observations else 'false'}"]
    sets += [f'ppo.{name}="{getattr(args, name)}"' for name in AS_BRAX
             if name != "obs_stats_update" or args.normalize_observations]
    return sets


def se(x) -> float:
    """The SE over seeds of ``x`` (S,): :func:`gexplore.records.results.standard_error`, NaN for one seed."""
    return float(standard_error(np.asarray(x, float), 0))


def gexplore_side(args) -> dict:
    """gexplore's white-noise PPO, every seed one trial of one program (N + 1 iterations)."""
    cfg = load_config(BASE_CONFIG, gexplore_overrides(args))
    t0 = time.perf_counter()
    results, summary = run(cfg, progress=False)
    wall = time.perf_counter() - t0
    returns = results["return"].isel(beta=0, alpha=0).transpose("trial", "iteration").values  # (S, N + 1)
    every = args.iterations // (args.num_evals - 1)
    at = np.arange(0, args.iterations + 1, every)   # updates before each evaluation point
    steps_per_update = args.envs * args.horizon
    finals = returns[:, -1]
    env_steps = args.seeds * (args.iterations + 1) * steps_per_update
    return {"final_return": float(finals.mean()), "final_return_se": se(finals),
            "finals": finals.tolist(), "seed_ids": list(range(args.seeds)),
            "final_per_step": float(finals.mean() / args.horizon),
            "eval_steps": (at * steps_per_update).tolist(), "eval_return_mean": returns[:, at].mean(axis=0).round(2).tolist(),
            "eval_returns": returns[:, at].round(4).tolist(),
            "steps_to_90pct_final": steps_to_fraction(returns[:, at], at * steps_per_update),
            "health": {name: m["fraction"] for cond in summary["health"]["conditions"]
                       for name, m in cond["metrics"].items()},  # fraction of updates with the event
            "compile_s": round(summary["compile_s"], 2), "run_s": round(summary["run_s"], 2),
            "env_steps_run": env_steps, "env_steps_per_s": round(env_steps / summary["run_s"]),
            "wall_s": round(wall, 1), "estimates": {name: getattr(args, name) for name in AS_BRAX}}


def brax_env(args):
    """brax's env and its training wrapper for the task (None: brax's own)."""
    prefix, _, name = args.task.partition(":")
    if prefix == "brax":
        import brax.envs

        return brax.envs.get_environment(name, backend=args.backend), None
    if prefix == "playground":
        from mujoco_playground import registry as pg_registry, wrapper

        return pg_registry.load(name, config_overrides={"impl": "jax"}), wrapper.wrap_for_brax_training
    raise SystemExit(f"--task must be brax:<name> or playground:<name>, got {args.task!r}")


def brax_side(args) -> dict:
    """brax's PPO, one trainer call per seed (:func:`benchmarks.ars_anchor.seed_runs`)."""
    import functools

    import flax.linen as nn
    from brax.training.agents.ppo import networks as ppo_networks, train as ppo

    env, wrap = brax_env(args)
    factory = functools.partial(
        ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=tuple(args.hidden),
        value_hidden_layer_sizes=tuple(args.hidden), activation={"tanh": nn.tanh, "relu": nn.relu, "swish": nn.swish}[args.activation],
        distribution_type="normal", noise_std_type="log", init_noise_std=args.init_std,
        policy_network_kernel_init_fn=jax.nn.initializers.lecun_normal,
        value_network_kernel_init_fn=jax.nn.initializers.lecun_normal,
        mean_kernel_init_fn=jax.nn.initializers.variance_scaling,
        mean_kernel_init_kwargs={"scale": 1e-4, "mode": "fan_in", "distribution": "normal"})
    steps_per_update = args.envs * args.horizon
    timings, finals = [], {}

    def train(seed, progress):
        seen = []

        def tap(n, metrics):
            seen.append((n, float(metrics.get("training/walltime", 0.0))))
            progress(n, metrics)
            finals[seed] = float(metrics["eval/episode_reward"])

        t0 = time.perf_counter()
        ppo.train(env, num_timesteps=args.iterations * steps_per_update, num_envs=args.envs,
                  episode_length=args.horizon, unroll_length=args.horizon, batch_size=args.envs // args.minibatches,
                  num_minibatches=args.minibatches, num_updates_per_batch=args.epochs,
                  learning_rate=args.learning_rate, entropy_cost=args.entropy_cost, discounting=args.discount,
                  gae_lambda=args.gae_lambda, clipping_epsilon=args.clip, vf_loss_coefficient=args.value_coef,
                  reward_scaling=args.reward_scale,
                  max_grad_norm=None if math.isinf(args.max_grad_norm) else args.max_grad_norm,
                  normalize_advantage=True, normalize_observations=bool(args.normalize_observations),
                  network_factory=factory, seed=seed, num_evals=args.num_evals,
                  num_eval_envs=args.num_eval_envs or args.envs, deterministic_eval=False,
                  wrap_env_fn=wrap, progress_fn=tap)
        timings.append((time.perf_counter() - t0, seen))

    t0 = time.perf_counter()
    with device_put_replicated():
        fields = seed_runs(lambda seed, progress: train(args.first_seed + seed, progress), args.seeds, args.horizon)
    wall = time.perf_counter() - t0
    epoch_steps = (args.iterations // (args.num_evals - 1)) * steps_per_update
    sps, compile_s, eval_s = [], [], []
    for total, seen in timings:
        walltimes = [w for _, w in seen[1:]]   # cumulative training time after each epoch
        if len(walltimes) >= 2:
            rate = (len(walltimes) - 1) * epoch_steps / (walltimes[-1] - walltimes[0])
            sps.append(rate)
            compile_s.append(walltimes[0] - epoch_steps / rate)
        eval_s.append(total - walltimes[-1])
    mean = lambda xs: round(float(np.mean(xs)), 2) if xs else None
    return {**fields, "finals": list(finals.values()), "seed_ids": list(finals),
            "env_steps_per_s": round(float(np.mean(sps))) if sps else None,
            "env_steps_per_s_per_seed": [round(x) for x in sps], "compile_s": mean(compile_s),
            "eval_s": mean(eval_s), "wall_s": round(wall, 1)}


def verdict(g: dict, b: dict) -> dict:
    diff = g["final_return"] - b["final_return"]
    spread = math.sqrt(g["final_return_se"] ** 2 + b["final_return_se"] ** 2)
    return {"gexplore_minus_brax": round(diff, 3), "se": round(spread, 3),
            "within_2se": bool(abs(diff) <= 2 * spread) if math.isfinite(spread) else None}


SETTINGS = ("task", "backend", "envs", "horizon", "updates", "env_steps_budget", "hidden", "learning_rate", "epochs",
            "minibatches", "settings", "device")
LEARNERS = ("gexplore_white", "brax_ppo")


def returns_at(part: dict, updates: int | None, steps_per_update: int) -> list[float]:
    """A learner's per-seed returns after ``updates`` updates (None: the final ones),
    from its per-seed curves (``eval_returns`` at ``eval_steps``)."""
    if updates is None:
        return part["finals"]
    points = [round(s / steps_per_update) for s in part["eval_steps"]]
    if updates not in points:
        raise SystemExit(f"--at-updates must be one of the evaluation points {points}, got {updates}")
    if "eval_returns" not in part:
        raise SystemExit("--at-updates: a run has no per-seed curves (eval_returns)")
    return [curve[points.index(updates)] for curve in part["eval_returns"]]


def combine(paths, updates: int | None = None) -> dict:
    """One line of both sides from JSON lines of runs of this script (``--combine``): each
    learner's per-seed final returns (after ``updates`` updates where given)
    concatenated, mean and SE over them, the verdict. The runs must share
    :data:`SETTINGS`; a seed may appear once per learner."""
    lines = [json.loads(line) for path in paths for line in open(path) if line.strip().startswith("{")]
    if not lines:
        raise SystemExit("--combine: no JSON lines in " + ", ".join(paths))
    first = lines[0]

    def shared(line, key):   # a setting left unset (None) is the same as one a run did not record
        value = line.get(key)
        return {k: v for k, v in value.items() if v is not None} if isinstance(value, dict) else value

    for line in lines[1:]:
        differ = [k for k in SETTINGS if shared(line, k) != shared(first, k)]
        if differ:
            raise SystemExit(f"--combine: the runs differ in {differ}")
    out = {k: first.get(k) for k in SETTINGS}
    steps_per_update = first["envs"] * first["horizon"]
    for name in LEARNERS:
        parts = [line[name] for line in lines if name in line]
        if not parts:
            raise SystemExit(f"--combine: no run of {name}")
        seeds = [s for part in parts for s in part["seed_ids"]]
        if len(set(seeds)) != len(seeds):
            raise SystemExit(f"--combine: {name} repeats seeds {sorted(seeds)}")
        finals = np.asarray([f for part in parts for f in returns_at(part, updates, steps_per_update)])
        out[name] = {"final_return": float(finals.mean()), "final_return_se": se(finals), "finals": finals.tolist(),
                     "seed_ids": seeds, "parts": parts}
    out["seeds"] = {name: len(out[name]["finals"]) for name in LEARNERS}
    out["difference"] = verdict(out["gexplore_white"], out["brax_ppo"])
    out["at_updates"] = first["updates"] if updates is None else updates
    return out


def main(argv=None):
    args = parse(argv)
    if args.combine is not None:
        print(json.dumps(combine(args.combine, args.at_updates)), flush=True)
        return
    out = {"task": args.task, "backend": args.backend if args.task.startswith("brax:") else None,
           "envs": args.envs, "horizon": args.horizon, "updates": args.iterations,
           "env_steps_budget": args.iterations * args.envs * args.horizon, "hidden": args.hidden,
           "learning_rate": args.learning_rate, "epochs": args.epochs, "minibatches": args.minibatches,
           "seeds": args.seeds, "device": str(jax.devices()[0].device_kind),
           "settings": {k: v for k, v in vars(args).items()
                        if k not in ("side", "first_seed", "combine", "at_updates", "seeds", "as_brax", *AS_BRAX)}}
    if args.side in ("both", "gexplore"):
        out["gexplore_white"] = gexplore_side(args)
    if args.side in ("both", "brax"):
        out["brax_ppo"] = brax_side(args)
    if args.side == "both":
        out["difference"] = verdict(out["gexplore_white"], out["brax_ppo"])
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
