"""Every process of the table: its scores are the gradients of its own densities."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import processes
from gexplore.core.rollout import Rollouts
from gexplore.processes import likelihood

VALUES = {"chain": {"beta": 0.4}, "smooth_chain": {"beta": 0.4}, "piecewise": {"n": 3},
          "white": {"noise_std": 0.7}, "coherent": {"noise_std": 0.7, "beta": 0.3},
          "ou": {"noise_std": 0.7, "reversion_rate": 2.0}, "colored": {"noise_std": 0.7, "color_exponent": 1.0}}
T, D, DT = 9, 3, 0.1


def _episode(process, params, seed=0):
    """(one episode as Rollouts (T, ...), mean (D,), cov (D, D)) drawn from the process, float64."""
    k_path, k_feat = jax.random.split(jax.random.PRNGKey(seed))
    mean = jnp.linspace(-1.0, 1.0, D)
    cov = jnp.diag(jnp.linspace(0.5, 2.0, D))
    thetas, noise = processes.sample_scheme(k_path, process.sampler(T), params, mean, cov, T)
    features = jax.random.normal(k_feat, (T, D))
    actions = jnp.sum(features * thetas, axis=-1) + noise
    zeros = jnp.zeros((T,))
    ep = Rollouts(obs=features, next_obs=features, features=features, actions=actions, applied=actions,
                  rewards=zeros, mask=jnp.ones((T,)), thetas=thetas)
    return ep, mean, cov


@pytest.mark.parametrize("name", ["chain", "smooth_chain", "piecewise"])
def test_parameter_scores_equal_autodiff_of_the_path_density(name):
    with jax.enable_x64(True):
        process = processes.get_process(name)
        params = process.params(VALUES[name], jnp.float64, DT, 1)
        ep, mean, cov = _episode(process, params)
        got = process.scores(jax.tree.map(lambda x: x[None], ep), mean, cov, params, "parameter", 1e-6, None, None)[0]
        want = jax.jit(jax.jacrev(lambda mu: process.path_log_density(ep.thetas, mu, cov, params)))(mean)  # (T, D)
        np.testing.assert_allclose(np.asarray(got[0]), np.asarray(want), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("name", ["chain", "smooth_chain", "white", "coherent", "ou", "colored"])
def test_action_scores_equal_autodiff_of_the_prefix_action_densities(name):
    with jax.enable_x64(True):
        process = processes.get_process(name)
        params = process.params(VALUES[name], jnp.float64, DT, 1)
        ep, mean, cov = _episode(process, params, seed=1)
        got = process.scores(jax.tree.map(lambda x: x[None], ep), mean, cov, params, "action", 1e-6, None, None)[0]
        cov_a = processes.action_covariance(process, params, ep.features, cov)

        def prefix_log_densities(mu):
            loc = ep.features @ mu
            return jnp.stack([jax.scipy.stats.multivariate_normal.logpdf(ep.actions[: t + 1], loc[: t + 1],
                                                                         cov_a[: t + 1, : t + 1]) for t in range(T)])

        want = jax.jit(jax.jacrev(prefix_log_densities))(mean)   # (T, D): grad of log p(a_0..a_t)
        np.testing.assert_allclose(np.cumsum(np.asarray(got[0]), axis=0), np.asarray(want), rtol=1e-6, atol=1e-8)
        # the process's fast form is the general Cholesky form of its action covariance
        general = likelihood.prefix_scores_gaussian(ep.features, ep.actions, mean, cov_a)
        np.testing.assert_allclose(np.asarray(got[0]), np.asarray(general), rtol=1e-8, atol=1e-10)


def test_every_process_of_the_table_names_its_fields_with_a_range():
    for name, process in processes.PROCESSES.items():
        assert process.name == name and process.space in ("parameter", "action")
        for field in process.fields:
            field.check(VALUES[name][field.name], name)
            with pytest.raises(ValueError, match=f"{name}.{field.name} must be"):
                field.check(field.low - 1.0 if np.isfinite(field.low) else np.nan, name)


def test_an_unknown_name_lists_the_registered_processes():
    with pytest.raises(ValueError, match="chain.*smooth_chain"):
        processes.get_process("brownian")
