"""Where one REPS iteration of the tactile hand (Fig. 6) spends its time, per phase and width.

The phases of one ``iteration`` of :func:`gexplore.reps.hand.make_experiment`, each
timed as its own ``jax.jit(jax.vmap(...))`` over C cells on the state after the
experiment's ``init`` and warm-up iterations (the grouped replay of R rollouts):

* ``rollouts``: ``new_rollouts`` MJX rollouts of the policy (grouped grip pairs)
* ``features``: :func:`gexplore.reps.hand.update_inputs` (features, differences, Gram
  matrices); every phase below includes it
* ``dual``: the block dual (:func:`gexplore.reps.hand.hand_dual`)
* ``gls``: one GLS mean of both outputs (:func:`gexplore.reps.hand_fit.block_gls_mean`),
  uniform weights
* ``lam_fit``: one lambda fit of both outputs (:func:`gexplore.reps.hand_fit.fit_lambda`)
  at the current mean, uniform weights
* ``ml``: the ML fit of both outputs (:func:`gexplore.reps.hand_fit.hand_ml`, vmapped over
  the two outputs) with uniform weights
* ``update``: :func:`gexplore.reps.hand.hand_update`, features + block dual + ML fit
  on the dual's weights
* ``iteration``: the whole iteration (update, rollouts, replay push)

Compile seconds apart from the best of ``--repeats`` calls; ``per_cell_ms`` = time / C.
Prints one JSON line per width and a table.

    python -m benchmarks.hand_phases [--config configs/fig6_hand.toml] [--widths 1,5,25] [--repeats 2]
"""

from __future__ import annotations

from gexplore.sweep import add_cpu_scheduler_flag  # noqa: E402

add_cpu_scheduler_flag()  # the MJX hand rollout needs it on the CPU (gexplore.sweep.cli_xla_flags)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from benchmarks.reps_phases import cli, first_recorded, profile_phases  # noqa: E402
from gexplore.reps import hand, hand_fit  # noqa: E402

PHASES = ("rollouts", "features", "dual", "gls", "lam_fit", "ml", "update", "iteration")


def phase_functions(cfg, env, experiment):
    """{phase: f(state, hyper)} for one cell; vmapped by the caller."""
    r = cfg.reps

    def rollouts(state, hyper):
        return hand.sample_hand_rollouts(env, state.key, r.new_rollouts, hyper["beta"], state.mean, state.lam,
                                         r.horizon, state.rff)

    def inputs(state):
        return hand.update_inputs(state.replay, state.rff, r)

    def uniform(inp):
        return inp.mask / jnp.maximum(jnp.mean(inp.mask), 1e-9)

    def features(state, hyper):
        return inputs(state)

    def dual(state, hyper):
        return hand.hand_dual(inputs(state), r)

    def gls(state, hyper):
        inp = inputs(state)
        w = uniform(inp)
        return jax.vmap(lambda a, mu, lam: hand_fit.block_gls_mean(
            inp.phi, a, w, inp.mask, lam, r.sigma_scale * lam, hyper["beta"], mu, r.mean_ridge, r.noise_floor))(
            inp.actions, state.mean, state.lam)

    def lam_fit(state, hyper):
        inp = inputs(state)
        w = uniform(inp)
        return jax.vmap(lambda a, mu, lam: hand_fit.fit_lambda(hand_fit.lambda_objective(
            inp.phi, inp.gram, a, w, inp.mask, hyper["beta"], mu, r), lam, r))(inp.actions, state.mean, state.lam)

    def ml(state, hyper):
        inp = inputs(state)
        w = uniform(inp)
        return jax.vmap(lambda a, mu, lam: hand_fit.hand_ml(inp.phi, inp.gram, a, w, inp.mask, hyper["beta"], mu, lam,
                                                        r))(inp.actions, state.mean, state.lam)

    def update(state, hyper):
        return hand.hand_update(state.replay, state.rff, hyper["beta"], state.mean, state.lam, r)

    return {"rollouts": rollouts, "features": features, "dual": dual, "gls": gls, "lam_fit": lam_fit, "ml": ml,
            "update": update, "iteration": lambda state, hyper: experiment.iteration(state, first_recorded(experiment, hyper))}


def profile(cfg, widths, phases, repeats: int) -> list[dict]:
    return profile_phases(cfg, widths, phases, repeats, "hand_phases", hand.make_experiment, phase_functions)


def main(argv=None) -> int:
    return cli(argv, __doc__.splitlines()[0], "configs/fig6_hand.toml", "1,5,25", 2, PHASES, profile)


if __name__ == "__main__":
    raise SystemExit(main())
