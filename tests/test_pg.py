"""The generalized policy gradient (Sec. 2.1): prefix forms, limits, unbiasedness."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from gexplore.envs.point_mass import PointMass
from gexplore import pg
from gexplore.processes.chain import correlation_matrix

from gexplore.core import policies
from gexplore.core import rollout as _ro
from gexplore.processes.chain import beta_chain
from gexplore.processes import likelihood
from gexplore.processes import chain as chain_process


def rollout(env, key, params, mean, cov, T, scheme=beta_chain):
    """One episode of the one rollout under a = s^T theta (one action: actions (T,))."""
    policy = policies.identity(env.observation_size, 1)
    ep = _ro.rollout(env, key, policy, params, mean, jnp.linalg.cholesky(cov), T, scheme)
    return ep._replace(actions=ep.actions[..., 0])


COV = jnp.array([[1.5, 0.3], [0.3, 0.6]])
MEAN = jnp.array([-0.4, -0.8])


def episode(beta, T=8, seed=0, mean=MEAN, cov=COV):
    return rollout(PointMass(), jax.random.PRNGKey(seed), jnp.float32(beta), mean, cov, T)


def prefix_logdensity(mu, S, a, cov, beta, t):
    """log N(a_0..a_t; S mu, Sigma) with Sigma_jk = s_j^T cov s_k (1-beta)^|j-k|."""
    S_t, a_t = S[: t + 1], a[: t + 1]
    sigma = (S_t @ cov @ S_t.T) * correlation_matrix(beta, t + 1)
    return jax.scipy.stats.multivariate_normal.logpdf(a_t, S_t @ mu, sigma)


# grad_mu log p(a_0..a_t | s_0..s_t), one program per t for every beta
_prefix_score = jax.jit(jax.grad(prefix_logdensity), static_argnums=5)


@pytest.mark.parametrize("beta", [0.2, 0.7, 1.0])
def test_cholesky_prefix_form_equals_autodiff_of_prefix_log_densities(beta):
    ep = episode(beta, T=6)
    g = chain_process.prefix_scores_cholesky(ep.features, ep.actions, MEAN, COV, beta)
    for t in range(6):
        auto = _prefix_score(MEAN, ep.features, ep.actions, COV, jnp.float32(beta), t)
        np.testing.assert_allclose(g[: t + 1].sum(0), auto, rtol=2e-3, atol=2e-3)


@pytest.mark.parametrize("beta", [0.05, 0.5, 1.0])
def test_kalman_form_equals_cholesky_form(beta):
    ep = episode(beta, T=20)
    chol = chain_process.prefix_scores_cholesky(ep.features, ep.actions, MEAN, COV, beta)
    kal = chain_process.prefix_scores_kalman(ep.features, ep.actions, MEAN, COV, beta)
    scale = np.abs(np.cumsum(chol, 0)).max()
    np.testing.assert_allclose(np.cumsum(kal, 0), np.cumsum(chol, 0), atol=1e-3 * scale)


def test_kalman_log_density_increments_sum_to_the_joint_log_density():
    ep = episode(0.3, T=10)
    _, logp = chain_process.kalman_filter(ep.features, ep.actions, MEAN, COV, 0.3)
    full = prefix_logdensity(MEAN, ep.features, ep.actions, COV, 0.3, 9)
    np.testing.assert_allclose(logp.sum(), full, rtol=1e-3)


def test_beta_one_equals_gpomdp_closed_form():
    ep = episode(1.0, T=15)
    ours = chain_process.episode_scores(ep, MEAN, COV, 1.0, "action", 1e-6)
    np.testing.assert_allclose(ours, likelihood.gpomdp_scores(ep.features, ep.actions, MEAN, COV), rtol=1e-4, atol=1e-5)


def test_beta_zero_equals_pepg_with_the_inverse_parameter_covariance():
    ep = episode(0.0, T=15)
    ours = chain_process.episode_scores(ep, MEAN, COV, 0.0, "action", 1e-6)
    expected = np.zeros((15, 2))
    expected[0] = np.linalg.solve(np.asarray(COV), np.asarray(ep.thetas[0] - MEAN))
    np.testing.assert_allclose(ours, expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(likelihood.pepg_scores(ep.thetas, MEAN, COV), expected, rtol=1e-5, atol=1e-6)


def test_parameter_path_scores_equal_autodiff_of_the_path_log_density():
    beta = 0.4
    ep = episode(beta, T=6)

    def logp(mu):
        th = ep.thetas
        out = jax.scipy.stats.multivariate_normal.logpdf(th[0], mu, COV)
        prev = (1 - beta) * th[:-1] + beta * mu
        return out + jax.scipy.stats.multivariate_normal.logpdf(th[1:], prev, (2 * beta - beta**2) * COV).sum()

    g = chain_process.prefix_scores_parameter(ep.thetas, MEAN, COV, beta)
    np.testing.assert_allclose(g.sum(0), jax.grad(logp)(MEAN), rtol=1e-3, atol=1e-3)


def float64_cholesky_scores(S, a, mu, cov, beta):
    S, a, mu, cov = (np.asarray(x, np.float64) for x in (S, a, mu, cov))
    T = len(a)
    lag = np.abs(np.subtract.outer(np.arange(T), np.arange(T)))
    L = np.linalg.cholesky((S @ cov @ S.T) * (1 - beta) ** lag)
    z = scipy.linalg.solve_triangular(L, a - S @ mu, lower=True)
    return z[:, None] * scipy.linalg.solve_triangular(L, S, lower=True)


@pytest.mark.parametrize("beta", [1e-3, 1e-6])
def test_tiny_beta_float32_scores_match_float64_reference(beta):
    ep = episode(beta, T=50, mean=jnp.zeros(2), cov=jnp.eye(2))
    ref = np.cumsum(float64_cholesky_scores(ep.features, ep.actions, np.zeros(2), np.eye(2), beta), 0)
    ours = np.cumsum(chain_process.episode_scores(ep, jnp.zeros(2), jnp.eye(2), jnp.float32(beta), "action", 1e-6), 0)
    assert np.all(np.isfinite(ours))
    # the float64 reference sees the float32 episode; 1e-2 covers the conditioning (~1/beta)
    np.testing.assert_allclose(ours, ref, atol=1e-2 * np.abs(ref).max())


@pytest.mark.parametrize("beta", [0.0, 1e-9, 5e-7])
def test_below_beta_switch_the_gradient_uses_parameter_scores_and_is_finite(beta):
    keys = jax.random.split(jax.random.PRNGKey(1), 7)
    eps = jax.vmap(lambda k: rollout(PointMass(), k, jnp.float32(beta), MEAN, COV, 50))(keys)
    grad = pg.gradient(eps, MEAN, COV, jnp.float32(beta), "action", 1e-6)
    same = pg.gradient(eps, MEAN, COV, jnp.float32(beta), "parameter", 1e-6)
    assert np.all(np.isfinite(grad))
    np.testing.assert_allclose(grad, same, rtol=1e-6)


def test_baseline_is_the_per_step_mean_over_the_iterations_episodes():
    rewards = jnp.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0]])
    baseline = rewards.mean(0)
    # advantages [[-1, 0, 1], [1, 0, -1]]; R_j sums them from j to the end
    np.testing.assert_allclose(pg.returns_to_go(rewards, baseline), [[0.0, 1.0, 1.0], [0.0, -1.0, -1.0]])


# ------------------------------------------------------------ unbiasedness

HORIZON = 5
BATCHES, PER_BATCH = 200, 500


@functools.partial(jax.jit, static_argnames="estimator")
def _batch_estimates(beta, estimator):
    """Score-function estimates, one per batch of PER_BATCH episodes: (BATCHES, 2); one
    program for every beta."""
    env = PointMass()

    def one(key):
        keys = jax.random.split(key, PER_BATCH)
        eps = jax.vmap(lambda k: rollout(env, k, beta, MEAN, COV, HORIZON))(keys)
        return pg.gradient(eps, MEAN, COV, beta, estimator, 1e-6)

    return jax.vmap(one)(jax.random.split(jax.random.PRNGKey(11), BATCHES))


@jax.jit
def _pathwise_gradients(beta):
    """Independent estimate: the chain is mu + a zero-mean chain, so grad J is the mean
    of autodiff gradients of the episode return through the dynamics (reparameterised);
    100 000 episodes, one program for every beta."""
    env = PointMass()

    def ret(mu, key):
        ep = rollout(env, key, beta, mu, COV, HORIZON)
        return ep.rewards.sum()

    return jax.vmap(jax.grad(ret), in_axes=(None, 0))(MEAN, jax.random.split(jax.random.PRNGKey(7), 100_000))


@pytest.mark.parametrize("beta,estimator", [(0.3, "action"), (1.0, "action"), (0.3, "parameter"), (0.0, "action")])
def test_estimator_is_unbiased_for_the_true_gradient_on_a_short_horizon(beta, estimator):
    score = np.asarray(_batch_estimates(jnp.float32(beta), estimator))
    path = np.asarray(_pathwise_gradients(jnp.float32(beta)))
    diff = score.mean(0) - path.mean(0)
    se = np.sqrt(score.var(0, ddof=1) / len(score) + path.var(0, ddof=1) / len(path))
    # the per-batch baseline costs a bias of order 1/PER_BATCH, far below 1 SE here
    assert np.all(np.abs(diff) < 4 * se), (diff, se)


# ------------------------------------------------------------------ health


def _batch(beta=0.5, n=6, T=20, seed=3):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return jax.vmap(lambda k: rollout(PointMass(), k, jnp.float32(beta), MEAN, COV, T))(keys)


def test_a_nan_reward_skips_the_step_and_flags_it_with_a_finite_grad_norm():
    eps = _batch()
    eps = eps._replace(rewards=eps.rewards.at[2, 5].set(jnp.nan))
    grad = pg.gradient(eps, MEAN, COV, jnp.float32(0.5))
    assert not np.all(np.isfinite(grad))
    state = pg.init_state(jax.random.PRNGKey(0), MEAN, 0.1)
    new, metrics = pg.update(state, jax.random.PRNGKey(1), eps, grad, 0.1)
    assert float(metrics["health_nonfinite_grad"]) == 1.0
    np.testing.assert_array_equal(new.mean, MEAN)
    assert np.isfinite(metrics["grad_norm"])


def test_the_grad_norm_of_a_skipped_step_is_the_norm_of_its_finite_entries():
    state = pg.init_state(jax.random.PRNGKey(0), MEAN, 0.1)
    _, metrics = pg.update(state, jax.random.PRNGKey(1), _batch(), jnp.array([jnp.inf, -3.0]), 0.1)
    assert float(metrics["health_nonfinite_grad"]) == 1.0
    assert float(metrics["grad_norm"]) == pytest.approx(3.0)


def test_a_finite_gradient_is_applied_and_not_flagged():
    eps = _batch()
    grad = pg.gradient(eps, MEAN, COV, jnp.float32(0.5))
    state = pg.init_state(jax.random.PRNGKey(0), MEAN, 0.1)
    new, metrics = pg.update(state, jax.random.PRNGKey(1), eps, grad, 0.1)
    assert float(metrics["health_nonfinite_grad"]) == 0.0
    np.testing.assert_allclose(new.mean, MEAN + 0.1 * grad, rtol=1e-6)
    assert float(metrics["grad_norm"]) == pytest.approx(float(jnp.linalg.norm(grad)), rel=1e-6)


def test_floored_kalman_innovations_are_counted_when_the_action_form_runs_at_beta_zero():
    _, floor = pg.gradient_and_floor(_batch(beta=0.0, T=50), MEAN, COV, jnp.float32(0.0), "action", 0.0)
    assert 0.0 < float(floor) <= 1.0


def test_no_kalman_innovation_is_floored_for_a_well_conditioned_chain():
    _, floor = pg.gradient_and_floor(_batch(beta=0.5, T=50), MEAN, COV, jnp.float32(0.5), "action", 1e-6)
    assert float(floor) == 0.0


def test_below_beta_switch_the_unused_kalman_form_counts_no_floored_innovation():
    _, floor = pg.gradient_and_floor(_batch(beta=0.0, T=50), MEAN, COV, jnp.float32(0.0), "action", 1e-6)
    assert float(floor) == 0.0


# ------------------------------------------- the estimate inside the rollouts' time loop


def assert_fused_iteration_matches_its_episodes(env, policy, key, beta, mean, cov, episodes, horizon):
    """pg.chain_iteration_gradient against sample_episodes + gradient_and_floor + update on
    the same key; returns the episodes."""
    cfg = pg.PGConfig()
    chol = jnp.linalg.cholesky(cov)
    eps, grad, stats = jax.jit(lambda k: pg.chain_iteration_gradient(
        env, k, policy, beta, mean, cov, chol, episodes, horizon, cfg))(key)
    alone = pg.sample_episodes(env, key, policy, beta, mean, chol, episodes, horizon)
    np.testing.assert_allclose(eps.thetas, alone.thetas, rtol=1e-6, atol=1e-6)
    want, floor = pg.gradient_and_floor(alone, mean, cov, beta, cfg.estimator, cfg.beta_switch)
    np.testing.assert_allclose(grad, want, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(want))))
    _, metrics = pg.update(pg.init_state(key, mean, 0.1), key, alone, want, 0.1)
    for name in ("reward", "return", "rms_action_diff"):
        np.testing.assert_allclose(stats[name], metrics[name], rtol=1e-5, err_msg=name)
    np.testing.assert_allclose(stats["health_innovation_floor"], floor)
    return alone


@pytest.mark.parametrize("beta", [0.0, 0.3, 1.0])
def test_the_fused_chain_iteration_gives_the_gradient_and_metrics_of_its_episodes(beta):
    env = PointMass()
    assert_fused_iteration_matches_its_episodes(env, pg.linear_policy(env), jax.random.PRNGKey(3), jnp.float32(beta),
                                                jnp.array([0.3, -0.2]), COV, 20, 5)
