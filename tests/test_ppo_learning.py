"""PPO learns, and runs through the sweep. On the point mass, the chain's PPO with the exact (Kalman) ratio raises
the reward per step by a margin that the same program with its step size at 1e-12
(the gradient's steps zeroed; the observation statistics still move) does not reach."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import registry, sweep
from gexplore.config import make_config
from gexplore.core.experiment import run_trial

ITERATIONS, TRIALS = 40, 4


@pytest.mark.slow
def test_ppo_with_the_exact_chain_ratio_learns_on_the_point_mass():
    cfg = make_config(task="point_mass", learner="ppo", trials=TRIALS, iterations=ITERATIONS, episodes=16,
                      horizon=50, beta=[0.5], alpha=[3e-3], figures=["fig1a"],
                      ppo={"exploration": "chain", "likelihood": "exact", "base_std": 1.0, "hidden_sizes": [16, 16]})
    exp = registry.make_experiment(cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), TRIALS)
    alphas = jnp.asarray([3e-3] * TRIALS + [1e-12] * TRIALS)
    run = jax.jit(jax.vmap(lambda k, a: run_trial(exp, k, {"beta": jnp.float32(0.5), "alpha": a})))
    reward = np.asarray(run(jnp.concatenate([keys, keys]), alphas)["reward"])   # (2 TRIALS, ITERATIONS)
    gain = reward[:, -10:].mean(1) - reward[:, :10].mean(1)
    learned, zeroed = gain[:TRIALS].mean(), gain[TRIALS:].mean()
    # measured (2-core CPU, seed 0): gains +0.67 learned, +0.07 zeroed (reward per step)
    assert learned - zeroed > 0.2, (learned, zeroed)
    assert reward[:TRIALS, -10:].mean() > reward[TRIALS:, -10:].mean() + 0.2


@pytest.mark.slow
def test_a_ppo_grid_runs_through_the_sweep_with_a_row_per_beta():
    """beta x alpha x trial as one program: the summary holds every cell, the table's
    best step size per beta, and the per-iteration curves of the PPO's metrics."""
    cfg = make_config(task="point_mass", learner="ppo", trials=2, iterations=2, episodes=4, horizon=10,
                      beta=[0.2, 1.0], alpha=[1e-3, 3e-3], figures=[],
                      ppo={"hidden_sizes": [8], "minibatches": 2, "base_std": 0.1})
    results, summary = sweep.run(cfg, progress=False)
    assert dict(results["reward"].sizes) == {"beta": 2, "alpha": 2, "trial": 2, "iteration": 2}
    assert sorted(c["beta"] for c in summary["conditions"] if c["best_alpha_for_beta"]) == [0.2, 1.0]
    assert set(summary["per_iteration"]) >= {"reward", "action_std", "approx_kl"}
    assert summary["env_steps"] == 2 * 2 * 2 * 2 * 4 * 10
