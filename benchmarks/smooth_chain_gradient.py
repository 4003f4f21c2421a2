"""The PG estimate at the initial policy: smooth chain against chain at matched beta.

On the Fig. 1a point mass at mu = 0 (Sigma = I, 50 steps), for each beta, 2000
batches of 7 episodes (the Fig. 1a batch) give 2000 gradient estimates under each
scheme (the prefix action-likelihood scores and per-step baseline of gexplore.pg). Prints one JSON line
per (beta, scheme): the mean gradient (d,), the RMS deviation of one batch's estimate
from it, and their ratio |mean| / RMS deviation (the signal-to-noise of one update),
plus the mean return of the noisy initial policy.

    python -m benchmarks.smooth_chain_gradient
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np

from gexplore import pg
from gexplore.processes.base import at_beta
from gexplore.processes.table import get_process
from gexplore.envs.point_mass import PointMass
from gexplore.core.policies import identity
from gexplore.core.rollout import rollout

BETAS = (0.05, 0.1, 0.3, 0.5)
BATCHES, EPISODES, HORIZON = 2000, 7, 50


def estimates(scheme_name: str, beta: float, seed: int = 0):
    env = PointMass()
    mean, cov = jnp.zeros(2), jnp.eye(2)
    process = get_process(scheme_name)
    scheme, params = process.sampler(HORIZON), at_beta(process, jnp.float32(beta))

    def batch(key):
        eps = jax.vmap(lambda k: rollout(env, k, identity(2, 1), params, mean, jnp.linalg.cholesky(cov), HORIZON, scheme))(
            jax.random.split(key, EPISODES))
        grad = pg.scheme_gradient(scheme_name, eps, mean, cov, params)
        return grad, jnp.mean(jnp.sum(eps.rewards, axis=-1))

    keys = jax.random.split(jax.random.PRNGKey(seed), BATCHES)
    grads, returns = jax.jit(jax.vmap(batch))(keys)
    return np.asarray(grads, np.float64), np.asarray(returns, np.float64)


def main() -> None:
    for beta in BETAS:
        for name in ("chain", "smooth_chain"):
            g, ret = estimates(name, beta)
            m = g.mean(0)
            rms_dev = float(np.sqrt(np.mean(np.sum((g - m) ** 2, axis=1))))
            print(json.dumps({"beta": beta, "scheme": name, "mean_grad": m.round(2).tolist(),
                              "mean_grad_se": (g.std(0, ddof=1) / np.sqrt(len(g))).round(2).tolist(),
                              "rms_deviation": round(rms_dev, 2),
                              "signal_to_noise": round(float(np.linalg.norm(m)) / rms_dev, 4),
                              "mean_return": round(float(ret.mean()), 2)}))


if __name__ == "__main__":
    main()
