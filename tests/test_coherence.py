"""Learned and per-parameter coherence: the chain with diagonal B, its exact likelihood
and the scores with respect to beta (gexplore.processes.diagonal_chain)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore.envs.point_mass import PointMass
from gexplore.processes import diagonal_chain as co
from gexplore import processes as ex
from gexplore import pg

from gexplore.core import policies
from gexplore.core import rollout as _ro
from gexplore.processes.chain import beta_chain
from gexplore.processes import chain as chain_process


def rollout(env, key, params, mean, cov, T, scheme=beta_chain):
    """One episode of the one rollout under a = s^T theta (one action: actions (T,))."""
    policy = policies.identity(env.observation_size, 1)
    ep = _ro.rollout(env, key, policy, params, mean, jnp.linalg.cholesky(cov), T, scheme)
    return ep._replace(actions=ep.actions[..., 0])


COV = jnp.array([[1.5, 0.3], [0.3, 0.6]])
L = jnp.linalg.cholesky(COV)
W = jnp.linalg.inv(L)
MEAN = jnp.array([-0.4, -0.8])
VECTOR_BETA = jnp.array([0.2, 0.7])


def episode(beta, T=8, seed=0):
    scheme = co.diagonal_chain if jnp.ndim(beta) else ex.beta_chain
    return rollout(PointMass(), jax.random.PRNGKey(seed), jnp.asarray(beta, jnp.float32), MEAN, COV, T,
                   scheme=scheme)


def dense_logdensity(mu, beta, S, a):
    """log N(a; S mu, Sigma_a) with the dense covariance of coherence.action_covariance."""
    return jax.scipy.stats.multivariate_normal.logpdf(a, S @ mu, co.action_covariance(S, L, beta))


def dense_prefix_logdensities(mu, beta, S, a):
    """(T,): log N(a_0..a_t; S mu, Sigma_a[:t+1, :t+1]) for every t, from one dense
    Cholesky factor (its leading blocks factor the leading blocks of Sigma_a)."""
    chol = jnp.linalg.cholesky(co.action_covariance(S, L, beta))
    z = jax.scipy.linalg.solve_triangular(chol, a - S @ mu, lower=True)
    return jnp.cumsum(-0.5 * (jnp.log(2 * jnp.pi) + z * z) - jnp.log(jnp.diag(chol)))


# ------------------------------------------------------------- parametrisation


def test_the_logit_parametrisation_maps_back_to_the_initial_beta_inside_the_margin():
    beta = jnp.array([0.05, 0.2, 0.5, 0.9])
    u, moved = co.logit_from_beta(beta, 0.01, 0.01)
    np.testing.assert_allclose(co.beta_from_logit(u, 0.01), beta, rtol=1e-5)
    assert not np.any(moved)


def test_an_initial_beta_without_a_finite_logit_is_moved_by_the_margin_and_flagged():
    u, moved = co.logit_from_beta(jnp.array([0.0, 1.0]), 0.01, 0.01)
    np.testing.assert_array_equal(moved, [True, True])
    np.testing.assert_allclose(co.beta_from_logit(u, 0.01), [0.01 + 0.01 * 0.99, 1.0 - 0.01 * 0.99], rtol=1e-5)


def test_learned_beta_stays_in_its_bounds_for_any_logit():
    beta = co.beta_from_logit(jnp.array([-30.0, -3.0, 0.0, 3.0, 30.0]), 0.05)
    assert np.all((beta >= 0.05) & (beta <= 1.0))


def test_dbeta_dlogit_equals_autodiff():
    u = jnp.array([-2.0, 0.3, 1.5])
    auto = jax.vmap(jax.grad(lambda x: co.beta_from_logit(x, 0.1)))(u)
    np.testing.assert_allclose(co.dbeta_dlogit(u, 0.1), auto, rtol=1e-6)


# ------------------------------------------------------------- the chain


def test_equal_coherences_give_the_beta_chain_draw_for_draw():
    key = jax.random.PRNGKey(3)
    ours, _ = ex.sample_scheme(key, co.diagonal_chain, jnp.float32(0.3), MEAN, COV, 12)
    np.testing.assert_allclose(ours, ex.sample_path(key, jnp.float32(0.3), MEAN, COV, 12), rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def diagonal_paths():
    keys = jax.random.split(jax.random.PRNGKey(5), 40_000)
    paths = jax.jit(jax.vmap(lambda k: ex.sample_scheme(k, co.diagonal_chain, VECTOR_BETA, MEAN, COV, 6)[0]))(keys)
    return np.asarray(paths, np.float64)  # (N, T, d)


def test_per_parameter_chain_has_the_marginal_n_mu_sigma_at_every_step(diagonal_paths):
    n = diagonal_paths.shape[0]
    for t in range(diagonal_paths.shape[1]):
        x = diagonal_paths[:, t]
        assert np.all(np.abs(x.mean(0) - np.asarray(MEAN)) < 4 * np.sqrt(np.diag(np.asarray(COV)) / n))
        np.testing.assert_allclose(np.cov(x.T), COV, atol=0.04)


@pytest.mark.parametrize("lag", [1, 2, 4])
def test_per_parameter_chain_lag_covariance_is_l_times_i_minus_b_to_the_lag_times_l_transposed(diagonal_paths, lag):
    x = diagonal_paths - np.asarray(MEAN)
    emp = np.einsum("ni,nj->ij", x[:, 0], x[:, lag]) / x.shape[0]
    expected = np.asarray(co.lag_covariance(L, VECTOR_BETA, lag))
    np.testing.assert_allclose(emp, expected, atol=0.04)
    # the two dimensions decorrelate at different rates: a diagonal B, not a scalar one
    assert not np.allclose(expected, (1 - 0.2) ** lag * np.asarray(COV), atol=0.05)


# ------------------------------------------------------------- the likelihood


def test_whitened_kalman_form_equals_the_chain_kalman_filter_at_a_scalar_beta():
    ep = episode(0.3, T=20)
    g, _, logp, _ = co.kalman_scores(ep.features, ep.actions, MEAN, L, jnp.float32(0.3))
    g_ref, logp_ref = chain_process.kalman_filter(ep.features, ep.actions, MEAN, COV, 0.3)
    scale = np.abs(np.cumsum(g_ref, 0)).max()
    np.testing.assert_allclose(np.cumsum(g, 0), np.cumsum(g_ref, 0), atol=1e-4 * scale)
    np.testing.assert_allclose(logp, logp_ref, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("beta", [0.3, VECTOR_BETA], ids=["scalar", "per_parameter"])
def test_kalman_log_density_equals_the_dense_gaussian_log_density(beta):
    ep = episode(beta, T=10)
    _, _, logp, _ = co.kalman_scores(ep.features, ep.actions, MEAN, L, jnp.asarray(beta))
    full = dense_logdensity(MEAN, jnp.asarray(beta), ep.features, ep.actions)
    np.testing.assert_allclose(logp.sum(), full, rtol=1e-3)


@pytest.mark.parametrize("beta", [0.05, 0.3, 0.9, VECTOR_BETA], ids=["0.05", "0.3", "0.9", "per_parameter"])
def test_beta_score_prefixes_equal_autodiff_of_the_prefix_log_densities(beta):
    beta = jnp.asarray(beta, jnp.float32)
    ep = episode(beta, T=6)
    g, h, logp, _ = co.kalman_scores(ep.features, ep.actions, MEAN, L, beta)
    prefixes = jax.jit(jax.jacobian(dense_prefix_logdensities, (0, 1)))
    auto_mu, auto_beta = prefixes(MEAN, beta, ep.features, ep.actions)  # (T, d), (T,) or (T, d)
    np.testing.assert_allclose(np.cumsum(logp), dense_prefix_logdensities(MEAN, beta, ep.features, ep.actions),
                               rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.cumsum(h, 0), np.reshape(auto_beta, h.shape), rtol=3e-3, atol=3e-3)
    np.testing.assert_allclose(np.cumsum(g, 0), auto_mu, rtol=3e-3, atol=3e-3)


@pytest.mark.parametrize("beta", [0.3, VECTOR_BETA], ids=["scalar", "per_parameter"])
def test_parameter_path_scores_equal_autodiff_of_the_path_log_density(beta):
    beta = jnp.asarray(beta, jnp.float32)
    ep = episode(beta, T=6)

    def logp(mu, b):
        z = (ep.thetas - mu) @ W.T
        b = jnp.broadcast_to(b, (2,))
        r = z[1:] - (1 - b) * z[:-1]
        return (jax.scipy.stats.norm.logpdf(z[0]).sum()
                + jax.scipy.stats.norm.logpdf(r, 0.0, jnp.sqrt(2 * b - b * b)).sum())

    g, h = co.parameter_scores(ep.thetas, MEAN, W, beta)
    np.testing.assert_allclose(g.sum(0), jax.grad(logp, 0)(MEAN, beta), rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(h.sum(0), jnp.atleast_1d(jax.grad(logp, 1)(MEAN, beta)), rtol=1e-3, atol=1e-3)


def test_parameter_path_mu_scores_at_a_scalar_beta_equal_the_pg_form():
    ep = episode(0.4, T=10)
    g, _ = co.parameter_scores(ep.thetas, MEAN, W, jnp.float32(0.4))
    np.testing.assert_allclose(g, chain_process.prefix_scores_parameter(ep.thetas, MEAN, COV, 0.4), rtol=1e-4, atol=1e-5)


# ------------------------------------------------------------ unbiasedness

HORIZON = 5


def _beta_gradient_estimates(beta, estimator, batches=100, per_batch=500):
    """Likelihood-ratio estimates of d E[return] / d beta, one per batch: (batches, k)."""
    env = PointMass()
    scheme = co.diagonal_chain if beta.ndim else ex.beta_chain

    def one(key):
        eps = jax.vmap(lambda k: rollout(env, k, beta, MEAN, COV, HORIZON, scheme=scheme))(
            jax.random.split(key, per_batch))
        _, h, _ = jax.vmap(lambda ep: co.episode_scores(ep, MEAN, L, W, beta, estimator, 1e-6))(eps)
        return pg.gradient_from_scores(h, eps.rewards)

    return np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(11), batches)))


def _finite_differences(beta, delta=0.01, n=100_000):
    """Central differences of the episode return with common random numbers (the same
    keys, hence the same initial states and noise, at beta +- delta): (n, k)."""
    env = PointMass()
    scheme = co.diagonal_chain if beta.ndim else ex.beta_chain
    steps = jnp.eye(beta.size, dtype=beta.dtype).reshape((beta.size,) + beta.shape) * delta

    def ret(b, key):
        return rollout(env, key, b, MEAN, COV, HORIZON, scheme=scheme).rewards.sum()

    def per_key(key):
        return jax.vmap(lambda e: (ret(beta + e, key) - ret(beta - e, key)) / (2 * delta))(steps)

    return np.asarray(jax.jit(jax.vmap(per_key))(jax.random.split(jax.random.PRNGKey(7), n)))


@pytest.mark.parametrize("beta,estimator", [
    (0.3, "action"),
    pytest.param((0.2, 0.6), "action", marks=pytest.mark.slow),
    pytest.param(0.3, "parameter", marks=pytest.mark.slow),
    pytest.param((0.2, 0.6), "parameter", marks=pytest.mark.slow),
], ids=["scalar-action", "per_parameter-action", "scalar-parameter", "per_parameter-parameter"])
@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_mean_beta_gradient_matches_finite_differences_of_the_expected_return(beta, estimator):
    beta = jnp.asarray(beta, jnp.float32)
    score = _beta_gradient_estimates(beta, estimator)
    fd = _finite_differences(beta)
    diff = score.mean(0) - fd.mean(0)
    se = np.sqrt(score.var(0, ddof=1) / len(score) + fd.var(0, ddof=1) / len(fd))
    assert np.all(np.abs(diff) < 4 * se), (score.mean(0), fd.mean(0), se)
