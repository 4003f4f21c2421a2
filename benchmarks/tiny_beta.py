"""Accuracy of the float32 action-likelihood scores as beta -> 0.

For each beta, 20 point-mass episodes are sampled in float64; their prefix scores are
computed by the Kalman form in float32 and compared with the float64 Cholesky form
(notes §2). Prints one JSON line per beta with the median and maximum relative error
of the cumulative scores. This is the measurement behind ``PGConfig.beta_switch``.

    python -m benchmarks.tiny_beta
"""

from __future__ import annotations

import json

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from gexplore.envs.point_mass import PointMass  # noqa: E402
from gexplore.processes.chain import prefix_scores_cholesky, prefix_scores_kalman  # noqa: E402
from gexplore.core.policies import identity  # noqa: E402
from gexplore.core.rollout import rollout  # noqa: E402

BETAS = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)


def relative_errors(beta: float, episodes: int = 20) -> np.ndarray:
    env = PointMass()
    mean, cov = jnp.zeros(2), jnp.eye(2)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    errors = []
    for seed in range(episodes):
        ep = rollout(env, jax.random.PRNGKey(seed), identity(2, 1), jnp.asarray(beta), mean, jnp.linalg.cholesky(cov), 50)
        ref = np.cumsum(prefix_scores_cholesky(ep.features, ep.actions, mean, cov, beta), axis=0)
        low = np.cumsum(prefix_scores_kalman(f32(ep.features), f32(ep.actions), f32(mean), f32(cov), f32(beta)), axis=0)
        errors.append(np.abs(low - ref).max() / np.abs(ref).max())
    return np.asarray(errors)


def main() -> None:
    for beta in BETAS:
        err = relative_errors(beta)
        print(json.dumps({"benchmark": "tiny_beta", "beta": beta, "median_rel_err": float(np.median(err)),
                          "max_rel_err": float(err.max()), "finite": bool(np.all(np.isfinite(err)))}))


if __name__ == "__main__":
    main()
