"""The smooth (second-order) chain: its stationary law, correlation, smoothness, likelihood.

Statistical checks use N paths and 5 standard errors at that size (a sample mean has SE
s / sqrt(N), a sample covariance entry sqrt((S_ii S_jj + S_ij^2) / N), a sample
correlation rho about (1 - rho^2) / sqrt(N)).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import registry
from gexplore import processes as ex
from gexplore import pg
from gexplore.processes import smooth_chain as sc
from gexplore.config import ConfigError, make_config
from gexplore.core.rollout import Rollouts
from gexplore.processes import likelihood

N = 20_000
T = 12
MEAN = np.array([1.0, -2.0])
COV = np.array([[2.0, 0.6], [0.6, 0.5]])


@functools.partial(jax.jit, static_argnums=0)
def _draw(smooth, beta, seed):
    """N paths (N, T, d) of the smooth chain (or the first-order chain) at a traced beta."""
    scheme, params = (sc.smooth_chain, sc.SmoothChainParams(beta)) if smooth else (ex.beta_chain, beta)
    keys = jax.random.split(jax.random.PRNGKey(seed), N)
    return jax.vmap(lambda k: ex.sample_scheme(k, scheme, params, jnp.asarray(MEAN), jnp.asarray(COV), T)[0])(keys)


def _sample(smooth, beta, seed):
    return np.asarray(_draw(smooth, jnp.float32(beta), seed), np.float64)


@functools.lru_cache(maxsize=None)
def paths(beta, seed=0):
    return _sample(True, beta, seed)


# ------------------------------------------------------------------ the process


@pytest.mark.parametrize("beta", [0.05, 0.3, 0.8])
@pytest.mark.parametrize("t", [0, 1, 5, T - 1])
def test_every_step_is_marginally_n_mu_sigma(beta, t):
    x = paths(beta)[:, t]
    np.testing.assert_array_less(np.abs(x.mean(0) - MEAN), 5 * np.sqrt(np.diag(COV) / N))
    cov_se = np.sqrt((np.outer(np.diag(COV), np.diag(COV)) + COV**2) / N)
    np.testing.assert_array_less(np.abs(np.cov(x.T) - COV), 5 * cov_se)


def test_the_start_is_the_stationary_joint_of_the_augmented_state():
    key = jax.random.PRNGKey(3)
    params = sc.SmoothChainParams(jnp.float32(0.2))
    L = jnp.linalg.cholesky(jnp.asarray(COV, jnp.float32))
    states = jax.vmap(lambda k: sc.smooth_init(k, params, jnp.asarray(MEAN, jnp.float32), L))(
        jax.random.split(key, N))
    joint = np.concatenate([np.asarray(states.theta), np.asarray(states.previous)], axis=1)
    rho1 = float(sc.coefficients(0.2).rho1)
    want = np.block([[COV, rho1 * COV], [rho1 * COV, COV]])
    se = np.sqrt((np.outer(np.diag(want), np.diag(want)) + want**2) / N)
    np.testing.assert_array_less(np.abs(np.cov(joint.T) - want), 5 * se)


@pytest.mark.parametrize("beta", [0.05, 0.3, 0.8])
@pytest.mark.parametrize("lag", [1, 2, 4, 8])
def test_lag_k_correlation_is_the_closed_form(beta, lag):
    x = paths(beta)
    for i in range(2):
        rho = np.corrcoef(x[:, 1, i], x[:, 1 + lag, i])[0, 1]
        want = float(sc.autocorrelation(beta, lag))
        assert abs(rho - want) < 5 * max(1 - want**2, 1e-3) / np.sqrt(N), (i, rho, want)
    cross = np.mean((x[:, 1] - MEAN)[:, :, None] * (x[:, 1 + lag] - MEAN)[:, None, :], axis=0)
    np.testing.assert_allclose(cross, float(sc.autocorrelation(beta, lag)) * COV, atol=0.05)


@pytest.mark.parametrize("beta", [0.02, 0.3, 0.9])
def test_the_closed_form_solves_the_yule_walker_equations_of_the_double_root(beta):
    with jax.enable_x64(True):
        r = float(sc.root(jnp.float64(beta)))
        rho = np.asarray(sc.autocorrelation(jnp.float64(beta), jnp.arange(30)))
    assert rho[0] == 1.0
    np.testing.assert_allclose(rho[1], 2 * r / (1 + r * r), rtol=1e-12)
    np.testing.assert_allclose(rho[2:], 2 * r * rho[1:-1] - r * r * rho[:-2], rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("beta", [0.02, 0.1, 0.3, 0.7, 1.0])
def test_integrated_correlation_time_equals_the_first_order_chains_at_that_beta(beta):
    with jax.enable_x64(True):
        rho = np.asarray(sc.autocorrelation(jnp.float64(beta), jnp.arange(20_000)))
        tau = float(sc.correlation_time(jnp.float64(beta)))
    want = (2 - beta) / beta  # sum over k in Z of (1 - beta)^|k|
    np.testing.assert_allclose(2 * rho.sum() - 1, want, rtol=1e-9)
    np.testing.assert_allclose(tau, want, rtol=1e-9)


def test_root_matches_numpy_and_is_exact_at_the_ends():
    for beta in [1e-4, 0.01, 0.1, 0.5, 0.95]:
        roots = np.roots([1, 2 * beta - 1, beta + 1, beta - 1])
        want = roots[np.abs(roots.imag) < 1e-9].real[0]
        np.testing.assert_allclose(float(sc.root(jnp.float32(beta))), want, rtol=2e-6)
    assert float(sc.root(jnp.float32(0.0))) == 1.0 and float(sc.root(jnp.float32(1.0))) == 0.0


@pytest.mark.parametrize("beta", [0.05, 0.3, 0.5])
def test_increments_are_smaller_than_the_first_order_chains_at_equal_correlation_time(beta):
    smooth = np.diff(paths(beta), axis=1)[:, 3, 0]
    first = np.diff(_sample(False, beta, 1), axis=1)[:, 3, 0]
    var_s, var_f = smooth.var(), first.var()
    # closed forms: 2 (1 - rho(1)) Sigma against 2 beta Sigma
    want_s = 2 * (1 - float(sc.coefficients(beta).rho1)) * COV[0, 0]
    assert abs(var_s - want_s) < 5 * want_s * np.sqrt(2 / N)
    assert abs(var_f - 2 * beta * COV[0, 0]) < 5 * 2 * beta * COV[0, 0] * np.sqrt(2 / N)
    assert var_s + 5 * var_s * np.sqrt(2 / N) < var_f - 5 * var_f * np.sqrt(2 / N)


def test_the_lag_one_correlation_exceeds_the_chains_for_every_beta_strictly_inside_0_1():
    """1 - rho(1) < beta, i.e. Var(theta_{t+1} - theta_t) < 2 beta Sigma, on a fine grid."""
    with jax.enable_x64(True):
        beta = jnp.linspace(0.0, 1.0, 1001)[1:-1]
        gap = np.asarray(beta - (1.0 - sc.coefficients(beta).rho1))
    assert np.all(gap > 0)


def test_beta_zero_holds_one_draw_and_beta_one_draws_independently():
    held = paths(0.0)[:50]
    np.testing.assert_allclose(held, np.repeat(held[:, :1], T, axis=1), rtol=1e-6)
    x = paths(1.0)
    off = np.corrcoef(x[:, :, 0].T)[~np.eye(T, dtype=bool)]
    assert np.abs(off).max() < 5 / np.sqrt(N)


def test_the_scheme_vmaps_over_its_parameter_in_one_program():
    betas = jnp.asarray([0.1, 0.5, 0.9], jnp.float32)
    fn = jax.jit(jax.vmap(lambda b: ex.sample_scheme(jax.random.PRNGKey(0), sc.smooth_chain, sc.SmoothChainParams(b),
                                                     jnp.asarray(MEAN), jnp.asarray(COV), T)[0]))
    together = np.asarray(fn(betas))
    for i, b in enumerate(betas):
        alone = ex.sample_scheme(jax.random.PRNGKey(0), sc.smooth_chain, sc.SmoothChainParams(b),
                                 jnp.asarray(MEAN), jnp.asarray(COV), T)[0]
        np.testing.assert_allclose(together[i], alone, rtol=1e-5, atol=1e-6)


def test_the_first_parameters_are_the_chains_for_the_same_key():
    key, mean, L = jax.random.PRNGKey(4), jnp.asarray(MEAN, jnp.float32), jnp.linalg.cholesky(jnp.asarray(COV))
    smooth = sc.smooth_init(key, sc.SmoothChainParams(jnp.float32(0.3)), mean, L)
    np.testing.assert_array_equal(smooth.theta, ex.chain_init(key, 0.3, mean, L).theta)


def test_a_concrete_beta_outside_0_1_is_an_error_naming_it():
    with pytest.raises(ValueError, match="beta"):
        sc.smooth_init(jax.random.PRNGKey(0), sc.SmoothChainParams(1.5), jnp.zeros(2), jnp.eye(2))


# ------------------------------------------------------------------ likelihood

TL = 7


def _small_case(beta):
    """One x64 point-mass-like episode whose actions come from the smooth chain."""
    key = jax.random.PRNGKey(7)
    k1, k2 = jax.random.split(key)
    features = jax.random.normal(k1, (TL, 2), jnp.float64) * jnp.asarray([3.0, 0.7])
    mean = jnp.asarray([0.4, -0.3], jnp.float64)
    cov = jnp.asarray(COV, jnp.float64)
    thetas, _ = ex.sample_scheme(k2, sc.smooth_chain, sc.SmoothChainParams(jnp.float64(beta)), mean, cov, TL)
    return features, jnp.sum(features * thetas, axis=1), thetas, mean, cov


@pytest.mark.parametrize("beta", [0.05, 0.3, 0.9, 1.0])
def test_kalman_log_density_equals_the_dense_gaussian(beta):
    with jax.enable_x64(True):
        features, actions, _, mean, cov = _small_case(beta)
        dense = jax.scipy.stats.multivariate_normal.logpdf(actions, features @ mean,
                                                           sc.action_covariance(features, cov, beta))
        np.testing.assert_allclose(float(sc.log_likelihood(features, actions, mean, cov, beta)), float(dense),
                                   rtol=1e-9)


@pytest.mark.parametrize("beta", [0.05, 0.3, 0.9])
def test_kalman_prefix_scores_equal_autodiff_of_the_prefix_action_log_density(beta):
    with jax.enable_x64(True):
        features, actions, _, mean, cov = _small_case(beta)
        g = jax.jit(sc.kalman_filter)(features, actions, mean, cov, jnp.float64(beta))[0]
        cov_a = sc.action_covariance(features, cov, beta)

        def prefixes(m):  # (TL,) log p(a_0..a_t | s)
            return jnp.stack([jax.scipy.stats.multivariate_normal.logpdf(
                actions[: t + 1], features[: t + 1] @ m, cov_a[: t + 1, : t + 1]) for t in range(TL)])

        want = jax.jit(jax.jacobian(prefixes))(mean)
        np.testing.assert_allclose(np.cumsum(np.asarray(g), axis=0), want, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("beta", [0.05, 0.3, 0.9])
def test_path_log_density_is_the_dense_gaussian_and_its_scores_are_autodiff(beta):
    with jax.enable_x64(True):
        _, _, thetas, mean, cov = _small_case(beta)
        joint = jnp.kron(sc.correlation_matrix(beta, TL), cov)  # Cov(vec theta), rows t-major
        dense = jax.scipy.stats.multivariate_normal.logpdf(thetas.reshape(-1), jnp.tile(mean, TL), joint)
        np.testing.assert_allclose(float(sc.path_log_likelihood(thetas, mean, cov, beta)), float(dense), rtol=1e-9)
        g = sc.parameter_scores(thetas, mean, cov, jnp.float64(beta))
        prefixes = lambda m: jnp.stack([sc.path_log_likelihood(thetas[: t + 1], m, cov, beta) for t in range(TL)])
        want = jax.jit(jax.jacobian(prefixes))(mean)
        np.testing.assert_allclose(np.cumsum(np.asarray(g), axis=0), want, rtol=1e-8, atol=1e-10)
        precision = jnp.linalg.inv(cov)
        np.testing.assert_allclose(sc.parameter_scores(thetas, mean, cov, beta, precision), g, rtol=1e-10)


def test_path_scores_at_beta_zero_are_pepg():
    with jax.enable_x64(True):
        _, _, thetas, mean, cov = _small_case(0.0)
        g = sc.parameter_scores(thetas, mean, cov, jnp.float64(0.0))
        np.testing.assert_allclose(g, likelihood.pepg_scores(thetas, mean, cov), atol=1e-12)


def test_pg_scheme_scores_switch_to_the_path_form_below_beta_switch():
    with jax.enable_x64(True):
        features, actions, thetas, mean, cov = _small_case(0.3)
        ep = jax.tree.map(lambda a: a[None], Rollouts(obs=features, next_obs=features, features=features, actions=actions, applied=actions,
                                                           rewards=actions, mask=jnp.ones_like(actions), thetas=thetas))
        params = sc.SmoothChainParams(jnp.float64(0.3))
        action = pg.scheme_scores("smooth_chain", ep, mean, cov, params)[0]
        path = pg.scheme_scores("smooth_chain", ep, mean, cov, params, estimator="parameter")[0]
        # c^2 = 0.314 at beta = 0.3; the chain's innovation variance at 0.2 is 0.36
        switched = pg.scheme_scores("smooth_chain", ep, mean, cov, params, beta_switch=0.2)[0]
        np.testing.assert_allclose(action, sc.kalman_filter(features, actions, mean, cov, 0.3)[0], rtol=1e-12)
        np.testing.assert_allclose(path, sc.parameter_scores(thetas, mean, cov, 0.3), rtol=1e-12)
        np.testing.assert_allclose(switched, path, rtol=1e-12)
        assert bool(pg.uses_parameter_scores("smooth_chain", params, beta_switch=0.2))
        assert not bool(pg.uses_parameter_scores("smooth_chain", params, beta_switch=0.1))
        assert not bool(pg.uses_parameter_scores("smooth_chain", params))


def test_the_default_beta_switch_moves_the_smooth_chain_to_the_path_form_below_beta_0_004():
    used = lambda b: bool(sc.uses_parameter_scores(sc.SmoothChainParams(jnp.float32(b)), "action", 1e-6))
    assert used(0.0) and used(0.0039) and not used(0.0041) and not used(0.05)


# ------------------------------------------------------------------ REPS's ML fit


def test_rollout_actions_have_the_covariance_that_the_reps_fit_assumes():
    """Actions f_t^T theta_t of one fixed feature sequence: Cov = (F D F^T) o E."""
    d_diag = jnp.asarray([1.5, 0.4], jnp.float32)
    features = jax.random.normal(jax.random.PRNGKey(2), (T, 2), jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(5), N)
    thetas = jax.jit(jax.vmap(lambda k: ex.sample_scheme(k, sc.smooth_chain, sc.SmoothChainParams(jnp.float32(0.2)),
                                                         jnp.zeros(2), jnp.diag(d_diag), T)[0]))(keys)
    actions = np.asarray(jnp.sum(thetas * features, axis=-1), np.float64)
    from gexplore.reps.mlfit import action_covariance

    want = np.asarray(action_covariance(features, d_diag, 0.0, sc.correlation_matrix(0.2, T), jnp.ones(T)))
    se = np.sqrt((np.outer(np.diag(want), np.diag(want)) + want**2) / N)
    np.testing.assert_array_less(np.abs(np.cov(actions.T) - want), 5 * se + 1e-4)


@pytest.mark.slow
def test_a_dense_ml_fit_of_d_under_the_smooth_chains_correlation_recovers_d():
    """REPS's likelihood (Eq. 17) with E = smooth_chain.correlation_matrix, through
    mlfit.dense_whiten: the maximiser over a spherical D = lambda I is the true lambda
    within 10% (200 rollouts of 15 steps); the first-order chain's E at the same beta
    fits the same data worse."""
    from gexplore.reps.mlfit import dense_whiten

    M, H, d, lam, sigma, beta = 200, 15, 3, 2.0, 0.3, 0.2
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    features = jax.random.normal(k1, (M, H, d))
    thetas = jax.jit(jax.vmap(lambda k: ex.sample_scheme(k, sc.smooth_chain, sc.SmoothChainParams(jnp.float32(beta)),
                                                         jnp.zeros(d), lam * jnp.eye(d), H)[0]))(jax.random.split(k2, M))
    actions = jnp.sum(features * thetas, -1) + sigma * jax.random.normal(k3, (M, H))

    def nll(log_lam, corr):
        dd = jnp.full((d,), jnp.exp(log_lam))
        z, log_pivots = jax.vmap(lambda f, y: dense_whiten(f, y, jnp.ones(H), dd, sigma, corr))(features, actions)
        return 0.5 * jnp.sum(z**2 + log_pivots)

    grid = jnp.linspace(np.log(0.5), np.log(8.0), 81)
    smooth = jax.jit(jax.vmap(lambda g: nll(g, sc.correlation_matrix(beta, H))))(grid)
    first = jax.jit(jax.vmap(lambda g: nll(g, ex.correlation_matrix(beta, H))))(grid)
    assert abs(float(jnp.exp(grid[jnp.argmin(smooth)])) / lam - 1.0) < 0.1
    assert float(smooth.min()) < float(first.min())


# ------------------------------------------------------------------ configuration


def test_a_pg_condition_with_the_smooth_chain_builds_and_runs():
    from gexplore.core.experiment import run_trial

    cfg = make_config(iterations=2, episodes=3, horizon=10, alpha=[0.1], figures=[],
                      pg={"conditions": [{"scheme": "chain", "beta": 0.3},
                                         {"scheme": "smooth_chain", "beta": 0.3}]})
    exp = registry.make_experiment(cfg)
    assert exp.coords["condition"] == ("chain beta=0.3", "smooth_chain beta=0.3")
    metrics = jax.jit(lambda c: run_trial(exp, jax.random.PRNGKey(0), {"condition": c, "alpha": 0.1}))(1.0)
    assert np.all(np.isfinite(np.asarray(metrics["reward"])))
    assert float(metrics["rms_action_diff"][0]) > 0


@pytest.mark.parametrize("beta", [-0.1, 1.5])
def test_a_smooth_chain_condition_with_beta_outside_0_1_is_a_config_error(beta):
    with pytest.raises(ConfigError, match=r"pg\.conditions\[0\]\.beta must be \[0, 1\]"):
        make_config(figures=[], pg={"conditions": [{"scheme": "smooth_chain", "beta": beta}]})


def test_pg_scores_of_two_action_outputs_are_the_gradient_of_their_joint_log_likelihood():
    with jax.enable_x64(True):
        features, _, _, _, cov = _small_case(0.3)
        mean = jnp.asarray([0.4, -0.3, 1.1, 0.2], jnp.float64)        # vec(Theta), 2 features x 2 actions
        big = jnp.kron(jnp.eye(2), cov)                                # block diagonal over outputs
        path = jax.random.multivariate_normal(jax.random.PRNGKey(3), jnp.zeros(4), big, (TL,))
        actions = jnp.stack([jnp.sum(features * (mean[2 * k:2 * k + 2] + path[:, 2 * k:2 * k + 2]), axis=1)
                             for k in range(2)], axis=1)               # (T, 2): any actions will do
        ep = jax.tree.map(lambda a: a[None], Rollouts(
            obs=features, next_obs=features, features=features, actions=actions, applied=actions,
            rewards=actions[:, 0], mask=jnp.ones(TL), thetas=mean + path))
        params = sc.SmoothChainParams(jnp.float64(0.3))
        scores = pg.scheme_scores("smooth_chain", ep, mean, big, params)[0]    # (T, 4) increments

        def joint(mu):
            cov_a = sc.action_covariance(features, cov, 0.3)
            return sum(jax.scipy.stats.multivariate_normal.logpdf(actions[:, k], features @ mu[2 * k:2 * k + 2], cov_a)
                       for k in range(2))

        np.testing.assert_allclose(jnp.sum(scores, axis=0), jax.grad(joint)(mean), rtol=1e-8)
