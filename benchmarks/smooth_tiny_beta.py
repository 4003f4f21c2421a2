"""Accuracy of the smooth chain's float32 Kalman action scores as beta -> 0.

For each beta, 20 point-mass episodes (mu = 0, Sigma = I, 50 steps) are sampled in
float64 under :mod:`gexplore.processes.smooth_chain`; their cumulative prefix scores by the
float32 Kalman filter on (theta_t, theta_{t-1}) are compared with the float64 dense
Cholesky form of the same likelihood. Prints one JSON line per beta: the innovation
variance c^2, the median and maximum relative error, and whether all were finite.
This is the measurement behind ``smooth_chain.uses_parameter_scores`` (the switch at
c^2 < 2 beta_switch - beta_switch^2, beta < 0.004 at the default 1e-6).

    python -m benchmarks.smooth_tiny_beta
"""

from __future__ import annotations

import json

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from gexplore.processes import smooth_chain as sc
from gexplore.envs.point_mass import PointMass  # noqa: E402
from gexplore.processes.likelihood import prefix_scores_gaussian  # noqa: E402
from gexplore.core.policies import identity  # noqa: E402
from gexplore.core.rollout import rollout  # noqa: E402

BETAS = (1e-1, 3e-2, 1e-2, 7e-3, 5e-3, 4e-3, 3e-3, 2e-3, 1e-3, 3e-4, 1e-4)


def relative_errors(beta: float, episodes: int = 20) -> np.ndarray:
    env = PointMass()
    mean, cov = jnp.zeros(2), jnp.eye(2)
    params = sc.SmoothChainParams(jnp.asarray(beta))
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    errors = []
    for seed in range(episodes):
        ep = rollout(env, jax.random.PRNGKey(seed), identity(2, 1), params, mean, jnp.linalg.cholesky(cov), 50, sc.smooth_chain)
        ep = ep._replace(actions=ep.actions[:, 0])  # one output
        cov_a = sc.action_covariance(ep.features, cov, beta)
        ref = np.cumsum(prefix_scores_gaussian(ep.features, ep.actions, mean, cov_a), axis=0)
        low = np.cumsum(sc.kalman_filter(f32(ep.features), f32(ep.actions), f32(mean), f32(cov), f32(beta))[0], axis=0)
        errors.append(np.abs(low - ref).max() / np.abs(ref).max())
    return np.asarray(errors)


def main() -> None:
    for beta in BETAS:
        err = relative_errors(beta)
        finite = bool(np.all(np.isfinite(err)))
        print(json.dumps({"beta": beta, "c2": float(sc.coefficients(beta).c2), "finite": finite,
                          "median_rel_error": float(np.median(err)) if finite else None,
                          "max_rel_error": float(np.max(err)) if finite else None}))


if __name__ == "__main__":
    main()
