"""The beta chain of Eq. 5: marginals, autocorrelation, and the two extremes."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore.processes.chain import beta_chain, correlation_matrix, sample_path

N = 20_000  # paths per check; tolerances below are 5 standard errors at this size
T = 12
MEAN = np.array([1.0, -2.0])
COV = np.array([[2.0, 0.6], [0.6, 0.5]])


@functools.lru_cache(maxsize=None)
def paths(beta, n=N, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return np.asarray(jax.jit(jax.vmap(lambda k: sample_path(k, beta, jnp.asarray(MEAN), jnp.asarray(COV), T)))(keys))


@pytest.mark.parametrize("beta", [0.0, 0.1, 0.5, 1.0])
@pytest.mark.parametrize("t", [0, T - 1])
def test_every_step_is_marginally_n_mu_sigma(beta, t):
    x = paths(beta)[:, t]
    mean_se = np.sqrt(np.diag(COV) / N)
    np.testing.assert_array_less(np.abs(x.mean(0) - MEAN), 5 * mean_se)
    cov_se = np.sqrt((np.outer(np.diag(COV), np.diag(COV)) + COV**2) / N)
    np.testing.assert_array_less(np.abs(np.cov(x.T) - COV), 5 * cov_se)


@pytest.mark.parametrize("beta", [0.1, 0.5, 1.0])
@pytest.mark.parametrize("lag", [1, 3, 6])
def test_lag_k_autocorrelation_is_one_minus_beta_to_the_k(beta, lag):
    x = paths(beta)
    a, b = x[:, 2, 0], x[:, 2 + lag, 0]
    rho = np.corrcoef(a, b)[0, 1]
    expected = (1 - beta) ** lag
    assert abs(rho - expected) < 5 * max(1 - expected**2, 1e-3) / np.sqrt(N)


def test_beta_one_draws_independent_parameters_each_step():
    x = paths(1.0, n=5000)
    corr = np.corrcoef(x[:, :, 0].T)
    off = corr[~np.eye(T, dtype=bool)]
    assert np.abs(off).max() < 5 / np.sqrt(5000)


def test_beta_zero_keeps_one_draw_for_the_episode():
    x = paths(0.0, n=50)
    np.testing.assert_array_equal(x, np.repeat(x[:, :1], T, axis=1))


def test_correlation_matrix_entries_are_one_minus_beta_to_the_lag():
    E = np.asarray(correlation_matrix(0.3, 5))
    j, k = np.indices((5, 5))
    np.testing.assert_allclose(E, 0.7 ** np.abs(j - k), rtol=1e-6)


def test_correlation_matrix_is_identity_at_beta_one_and_ones_at_zero():
    np.testing.assert_array_equal(correlation_matrix(1.0, 4), np.eye(4))
    np.testing.assert_array_equal(correlation_matrix(0.0, 4), np.ones((4, 4)))


def test_correlation_matrix_matches_the_sampled_chain():
    x = paths(0.4)[:, :, 1]
    emp = np.corrcoef(x.T)
    np.testing.assert_allclose(emp, correlation_matrix(0.4, T), atol=5 / np.sqrt(N))


def test_beta_is_a_traced_value_that_vmaps_in_one_program():
    betas = jnp.array([0.0, 0.25, 1.0])
    fn = jax.jit(jax.vmap(lambda b: correlation_matrix(b, 3)))
    out = fn(betas)
    assert out.shape == (3, 3, 3)
    np.testing.assert_allclose(out[1], correlation_matrix(0.25, 3))


def test_scheme_init_and_step_are_pure_functions_of_their_inputs():
    key = jax.random.PRNGKey(3)
    s0 = beta_chain.init(key, 0.5, jnp.zeros(2), jnp.eye(2))
    a = beta_chain.step(key, s0, 0.5, jnp.zeros(2), jnp.eye(2))
    b = beta_chain.step(key, s0, 0.5, jnp.zeros(2), jnp.eye(2))
    np.testing.assert_array_equal(a.theta, b.theta)


@pytest.mark.parametrize("beta", [1.5, -0.1, float("nan")])
def test_beta_outside_unit_interval_is_an_error_naming_beta(beta):
    with pytest.raises(ValueError, match="beta"):
        sample_path(jax.random.PRNGKey(0), beta, jnp.zeros(2), jnp.eye(2), 3)
    with pytest.raises(ValueError, match="beta"):
        correlation_matrix(beta, 3)


# ------------------------------------------------- the batch draw of the PG's episodes


@pytest.mark.parametrize("beta", [0.0, 0.3, 1.0])
def test_the_chain_driven_by_given_normals_is_the_chain_step_recursion_on_them(beta):
    from gexplore.processes.chain import chain_path_from_normals

    L = jnp.linalg.cholesky(jnp.asarray(COV, jnp.float32))
    mean = jnp.asarray(MEAN, jnp.float32)
    eps = jax.random.normal(jax.random.PRNGKey(4), (T, 2))
    want = [mean + L @ eps[0]]
    for t in range(1, T):
        k = (1 - beta) * (want[-1] - mean)
        want.append(mean + k + np.sqrt(2 * beta - beta**2) * (L @ eps[t]))
    np.testing.assert_allclose(chain_path_from_normals(eps, jnp.float32(beta), mean, L), np.stack(want),
                               rtol=1e-5, atol=1e-5)
