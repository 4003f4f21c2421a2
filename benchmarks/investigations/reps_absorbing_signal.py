"""What REPS's first dual sees on brax's inverted_pendulum (docs/BEYOND.md section 3).

The REPS config of ``brax:inverted_pendulum`` does not learn (final reward <= 0.62 per
step). This builds its initial replay (the experiment's own ``init``: R rollouts of the
initial policy, one per cell and trial) for each ``--d-init`` and beta, solves the first
update's dual on it exactly as the learner does, and prints per setting (means over
``--trials`` trials):

* ``alive``: the fraction of the replay's samples before the pole falls (reward 1; the
  absorbing env gives reward 0 and s' = s after it, ``gexplore.registry.Absorbing``);
* ``return_cv``: the spread of the rollouts' returns (std / mean over the R rollouts);
* ``delta_reward_corr``: the correlation over the samples between the reward r and the
  Bellman error delta = r + v^T (phi' - phi) that the weights exp(delta / eta) reward,
  and ``value_share``: var(v^T (phi' - phi)) / var(delta), how much of delta is the
  value function's term;
* ``absorbed_weight``: the share of the weights on the samples after the fall (r = 0,
  s' = s), against their share 1 - ``alive`` of the samples;
* ``kl``, ``ess``: the dual's KL and the effective sample size of its weights / n;
* ``weight_return_corr``: the rank correlation over the R rollouts between a rollout's
  share of the weights and its return (what the ML step can learn from: near 0 means
  the weights do not prefer the rollouts that balanced longer);
* ``dual_grad_norm``: the dual's gradient at its solution.

    python -m benchmarks.investigations.reps_absorbing_signal [--d-init 25 1 0.01] [--beta 0 0.5 1] [--trials 3]
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

from gexplore import registry
from gexplore.config import load_config
from gexplore.reps.any_env import env_features
from gexplore.reps.dual import reset_aware_next_features, solve_dual

CONFIG = "configs/brax_inverted_pendulum_reps.toml"


def rank_corr(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation of two (n,) arrays (0 where either is constant)."""
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    if np.std(rx) == 0 or np.std(ry) == 0 or np.std(x) == 0 or np.std(y) == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])


def first_dual(cfg, env, experiment):
    """f(state) -> (rewards (R, H), mask (R, H), delta (R, H), weights (R, H), kl, grad_norm)."""
    r = cfg.reps
    p = float(getattr(env, "termination_prob", 0.0))
    value_features = env_features(r, env).value

    def f(state):
        rp = state.replay
        phi = value_features(state.rff, rp.obs)
        nxt = reset_aware_next_features(value_features(state.rff, rp.next_obs), state.phi0, p)
        k = phi.shape[-1]
        sol = solve_dual(rp.rewards.reshape(-1), phi.reshape(-1, k), nxt.reshape(-1, k), r.epsilon,
                         rp.mask.reshape(-1), eta_bounds=r.eta_bounds, dual_ridge=r.dual_ridge,
                         whiten_floor=r.whiten_floor, maxiter=r.dual_maxiter,
                         standardise=r.standardise_rewards, tol=r.dual_tol, eta_steps=r.dual_eta_steps,
                         weight_tol=r.dual_weight_tol)
        delta = rp.rewards + (nxt - phi) @ sol.v
        return rp.rewards, rp.mask, delta, sol.weights.reshape(rp.rewards.shape), sol.kl, sol.health.grad_norm

    return f


def setting_rows(d_init: float, betas, trials: int) -> list[dict]:
    """One row per beta: the first dual of ``trials`` trials at this ``d_init``, all
    betas and trials one vmapped program."""
    cfg = load_config(CONFIG, [f"reps.d_init=[{d_init}]", f"trials={trials}"])
    env = registry.make_env(cfg)
    experiment = registry.make_experiment(cfg)
    beta = np.repeat(np.asarray(betas, np.float32), trials)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), beta.size)
    state = jax.jit(jax.vmap(experiment.init))(keys, {"beta": jnp.asarray(beta)})
    rewards, mask, delta, weights, kl, grad = map(np.asarray, jax.jit(jax.vmap(first_dual(cfg, env, experiment)))(state))
    out = []
    for b in betas:
        rows = []
        for c in np.flatnonzero(beta == np.float32(b)):
            m = mask[c] > 0
            r, dl, w = rewards[c], delta[c], weights[c]
            returns = np.sum(np.where(m, r, 0.0), axis=1)
            share = np.sum(np.where(m, w, 0.0), axis=1)
            wv = w[m] / np.mean(w[m])
            value_term = dl[m] - r[m]
            rows.append({
                "alive": float(np.mean(r[m] > 0.5)),
                "return_cv": float(np.std(returns) / max(np.mean(returns), 1e-9)),
                "delta_reward_corr": float(np.corrcoef(r[m], dl[m])[0, 1]) if np.std(r[m]) > 0 else 0.0,
                "value_share": float(np.var(value_term) / max(np.var(dl[m]), 1e-30)),
                "absorbed_weight": float(np.sum(wv[r[m] < 0.5]) / np.sum(wv)),
                "kl": float(kl[c]),
                "ess": float(np.sum(wv) ** 2 / np.sum(wv ** 2) / wv.size),
                "weight_return_corr": rank_corr(share, returns),
                "dual_grad_norm": float(grad[c]),
            })
        out.append({"d_init": d_init, "beta": float(b), "trials": trials,
                    **{k: round(float(np.mean([row[k] for row in rows])), 4) for k in rows[0]}})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--d-init", type=float, nargs="+", default=[25.0, 1.0, 0.01])
    p.add_argument("--beta", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    p.add_argument("--trials", type=int, default=3)
    args = p.parse_args(argv)
    for d_init in args.d_init:
        for row in setting_rows(d_init, args.beta, args.trials):
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
