"""The network-policy anchor of the ES learner: brax's evolution strategies.

Runs ``brax.training.agents.es`` (Salimans et al. 2017: antithetic parameter noise held
for the episode, so beta = 0 by construction; Adam; fitness shaping) on a brax env with
the episode length, env-step budget, population and hidden layers of a gexplore ES
config, one trainer run per seed, and prints one JSON line per setting: the final
evaluation return (brax's evaluator, ``num_eval_envs`` episodes) as mean and standard
error over the seeds, the env steps to reach 90 % of the final mean
(:func:`benchmarks.ars_anchor.steps_to_fraction`) and the wall time::

    python -m benchmarks.es_anchor --env inverted_pendulum --episode-length 1000 \\
        --num-timesteps 1600000 --population 16 --hidden 64 64 --seeds 10

gexplore's side is ``python -m benchmarks.ars_anchor --gexplore-run RUN`` on the
ES run folder (per beta at its best step size; beta = 0 is the matching cell).

What differs from gexplore's ES, by brax's design: its policy samples each action
from a tanh-squashed normal whose mean and scale the network outputs (action noise on
top of the parameter noise; ``--deterministic-eval`` makes only the evaluation
noise-free), its hidden layers use ``--activation`` (gexplore's default tanh; brax's
relu), it shapes the returns of whole episodes only (``--fitness-shaping``, default
centred ranks as gexplore's), it counts the env steps of its episodes before ``done``
(gexplore's absorbing envs count episodes x horizon), and ``--population`` counts
antithetic pairs (gexplore's ``episodes`` is twice that).
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import time

import jax

from benchmarks.ars_anchor import seed_runs

ACTIVATIONS = ("tanh", "relu", "swish")
SHAPINGS = ("CENTERED_RANK", "ORIGINAL", "WIERSTRA")


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="inverted_pendulum", help="brax env name")
    p.add_argument("--backend", default="mjx")
    p.add_argument("--episode-length", type=int, default=1000, help="the gexplore config's horizon")
    p.add_argument("--num-timesteps", type=int, default=1_600_000,
                   help="env steps per run (gexplore: iterations x episodes x horizon)")
    p.add_argument("--population", type=int, default=16, help="antithetic pairs per epoch (gexplore: episodes / 2)")
    p.add_argument("--hidden", type=int, nargs="*", default=[64, 64], help="hidden layer sizes (es.hidden_sizes)")
    p.add_argument("--activation", default="tanh", choices=ACTIVATIONS, help="es.activation")
    p.add_argument("--learning-rate", type=float, nargs="+", default=[0.01], help="grid of Adam rates (alpha)")
    p.add_argument("--perturbation-std", type=float, nargs="+", default=[0.05], help="grid of sigmas (es.noise_std)")
    p.add_argument("--fitness-shaping", default="CENTERED_RANK", choices=SHAPINGS)
    p.add_argument("--normalize-observations", type=int, default=1, choices=(0, 1), help="es.obs_norm")
    p.add_argument("--deterministic-eval", type=int, default=1, choices=(0, 1))
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--num-evals", type=int, default=6, help="evaluations over the run (the last at the end)")
    p.add_argument("--num-eval-envs", type=int, default=128)
    return p.parse_args(argv)


def network_factory(hidden, activation: str):
    """brax's ES networks with these hidden layer sizes and activation."""
    import flax.linen as nn
    from brax.training.agents.es import networks

    act = {"tanh": nn.tanh, "relu": nn.relu, "swish": nn.swish}[activation]
    return functools.partial(networks.make_es_networks, hidden_layer_sizes=tuple(hidden), activation=act)


def main(argv=None):
    args = parse(argv)
    import brax.envs
    from brax.training.agents.es import train as es

    env = brax.envs.get_environment(args.env, backend=args.backend)
    factory = network_factory(args.hidden, args.activation)
    shaping = es.FitnessShaping[args.fitness_shaping]
    for rate, std in itertools.product(args.learning_rate, args.perturbation_std):
        t0 = time.time()
        fields = seed_runs(lambda seed, progress: es.train(
            env, num_timesteps=args.num_timesteps, episode_length=args.episode_length,
            population_size=args.population, learning_rate=rate, perturbation_std=std,
            fitness_shaping=shaping, normalize_observations=bool(args.normalize_observations),
            deterministic_eval=bool(args.deterministic_eval), network_factory=factory, seed=seed,
            num_evals=args.num_evals, num_eval_envs=args.num_eval_envs, progress_fn=progress),
            args.seeds, args.episode_length)
        print(json.dumps({
            "env": args.env, "episode_length": args.episode_length, "num_timesteps": args.num_timesteps,
            "population": args.population, "hidden": list(args.hidden), "activation": args.activation,
            "learning_rate": rate, "perturbation_std": std, "fitness_shaping": args.fitness_shaping,
            "normalize_observations": bool(args.normalize_observations), "seeds": args.seeds, **fields,
            "wall_s": round(time.time() - t0, 1), "device": str(jax.devices()[0].platform),
        }), flush=True)


if __name__ == "__main__":
    main()
