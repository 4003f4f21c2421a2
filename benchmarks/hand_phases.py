"""Where one REPS iteration of the tactile hand (Fig. 6) spends its time, per phase and width.

The phases of one ``iteration`` of :func:`gexplore.reps.hand.make_experiment`, each
timed as its own ``jax.jit(jax.vmap(...))`` over C cells on the state after the
experiment's ``init`` (the grouped replay of R rollouts):

* ``rollouts``: ``new_rollouts`` MJX rollouts of the policy (grouped grip pairs)
* ``ml``: the ML fit of both outputs (:func:`gexplore.reps.hand.hand_ml`, vmapped over
  the two outputs) with uniform weights
* ``update``: :func:`gexplore.reps.hand.hand_update`, features + block dual + ML fit;
  ``update - ml`` is the features and the dual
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

from benchmarks.reps_phases import cli, profile_phases  # noqa: E402
from gexplore import features as feats  # noqa: E402
from gexplore.reps import hand  # noqa: E402

PHASES = ("rollouts", "ml", "update", "iteration")


def phase_functions(cfg, env, experiment):
    """{phase: f(state, hyper)} for one cell; vmapped by the caller."""
    r = cfg.reps

    def rollouts(state, hyper):
        return hand.sample_hand_rollouts(env, state.key, r.new_rollouts, hyper["beta"], state.mean, state.lam,
                                         r.horizon, state.rff)

    def ml(state, hyper):
        rp = state.replay
        mask = (rp.mask > 0).astype(rp.rewards.dtype)
        phi = feats.rff(state.rff, rp.obs) * mask[..., None]
        gram = jnp.einsum("gmhk,gmjk->gmhj", phi, phi)
        weights = mask / jnp.maximum(jnp.mean(mask), 1e-9)
        actions = jnp.moveaxis(rp.actions * mask[..., None], -1, 0)
        return jax.vmap(lambda a, mu, lam: hand.hand_ml(phi, gram, a, weights, mask, hyper["beta"], mu, lam, r))(
            actions, state.mean, state.lam)

    def update(state, hyper):
        return hand.hand_update(state.replay, state.rff, hyper["beta"], state.mean, state.lam, r)

    return {"rollouts": rollouts, "ml": ml, "update": update,
            "iteration": lambda state, hyper: experiment.iteration(state, hyper)}


def profile(cfg, widths, phases, repeats: int) -> list[dict]:
    return profile_phases(cfg, widths, phases, repeats, "hand_phases", hand.make_experiment, phase_functions)


def main(argv=None) -> int:
    return cli(argv, __doc__.splitlines()[0], "configs/fig6_hand.toml", "1,5,25", 2, PHASES, profile)


if __name__ == "__main__":
    raise SystemExit(main())
