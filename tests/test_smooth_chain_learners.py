"""The smooth chain inside the learners: REPS (``reps.scheme``) and the PG's plain beta
grid (``pg.scheme``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from gexplore import registry
from gexplore import reps
from gexplore.processes.base import Bound, sample_scheme
from gexplore.processes import smooth_chain as sc
from gexplore.config import CONFIG_DIR, ConfigError, load_config, make_config
from gexplore.envs.pendulum import PendulumBalance
from gexplore.core.experiment import run_trial
from gexplore.reps import mlfit

M, H, D = 4, 9, 2
SIGMA = 0.7
LENGTHS = (9, 7, 9, 4)   # valid steps per rollout; the rest is padding


def _reps_case(beta=0.3, dtype=jnp.float64):
    """x64 rollouts whose parameters follow the smooth chain; (features, actions, mask,
    mean, d_diag), rollouts padded after LENGTHS."""
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(5), 3)
    features = jax.random.normal(k1, (M, H, D), dtype) * jnp.asarray([2.0, 0.5], dtype)
    mean = jnp.asarray([0.3, -1.2], dtype)
    d_diag = jnp.asarray([1.5, 4.0], dtype)
    thetas = jax.vmap(lambda k: sample_scheme(k, sc.smooth_chain, sc.SmoothChainParams(jnp.asarray(beta, dtype)),
                                                   mean, None, H, scale_tril=jnp.sqrt(d_diag))[0])(
        jax.random.split(k2, M))
    actions = jnp.sum(features * thetas, -1) + SIGMA * jax.random.normal(k3, (M, H), dtype)
    mask = (jnp.arange(H)[None, :] < jnp.asarray(LENGTHS)[:, None]).astype(dtype)
    return features, actions, mask, mean, d_diag


def _dense_log_likelihood(features, actions, mask, mu, d_diag, beta):
    """sum over rollouts of log N(a_i; F_i mu, (F_i D F_i^T) o E + sigma^2 I), E the
    smooth chain's, on each rollout's valid steps (NumPy / SciPy)."""
    total = 0.0
    corr = np.asarray(sc.correlation_matrix(beta, H))
    for f, a, m in zip(*(np.asarray(x) for x in (features, actions, mask))):
        n = int(m.sum())
        f, a = f[:n], a[:n]
        cov = (f * np.asarray(d_diag)) @ f.T * corr[:n, :n] + SIGMA**2 * np.eye(n)
        total += scipy.stats.multivariate_normal(f @ np.asarray(mu), cov).logpdf(a)
    return total


def test_the_ml_objective_under_the_smooth_chain_is_the_dense_gaussian_with_its_correlation():
    with jax.enable_x64(True):
        features, actions, mask, mean, d_diag = _reps_case()
        weights = jnp.ones((M, H), jnp.float64)
        smooth = mlfit.ml_objective(d_diag, jnp.float64(SIGMA), features, actions, weights, mask, mean,
                                    Bound(sc.SMOOTH_CHAIN, sc.SmoothChainParams(jnp.float64(0.3))))
        chain = mlfit.ml_objective(d_diag, jnp.float64(SIGMA), features, actions, weights, mask, mean,
                                   jnp.float64(0.3))
        count = sum(LENGTHS)
        expected = -_dense_log_likelihood(features, actions, mask, mean, d_diag, 0.3) / count - 0.5 * np.log(2 * np.pi)
        np.testing.assert_allclose(float(smooth), expected, rtol=1e-10)
        assert abs(float(chain) - expected) > 1e-3       # the chain's E is another likelihood


def test_the_gls_mean_under_the_smooth_chain_maximises_the_dense_gaussian_likelihood():
    with jax.enable_x64(True):
        features, actions, mask, mean, d_diag = _reps_case()
        mu = mlfit.gls_mean(features, actions, jnp.ones((M, H), jnp.float64), mask, d_diag, jnp.float64(SIGMA),
                            Bound(sc.SMOOTH_CHAIN, sc.SmoothChainParams(jnp.float64(0.3))), jnp.zeros(D, jnp.float64),
                            ridge=0.0)
        def log_likelihood(m):   # the dense Gaussian of each rollout's valid steps
            return sum(jax.scipy.stats.multivariate_normal.logpdf(
                a[:n], f[:n] @ m, (f[:n] * d_diag) @ f[:n].T * sc.correlation_matrix(0.3, n) + SIGMA**2 * jnp.eye(n))
                for f, a, n in zip(features, actions, LENGTHS))

        grad = jax.grad(log_likelihood)(mu)
        np.testing.assert_allclose(np.asarray(grad), 0.0, atol=1e-9)


def test_the_kalman_method_refuses_the_smooth_chain():
    features, actions, mask, mean, d_diag = _reps_case(dtype=jnp.float32)
    with pytest.raises(ValueError, match="method 'kalman' needs a process with a Kalman whitening"):
        mlfit.ml_objective(d_diag, 0.7, features, actions, jnp.ones((M, H)), mask, mean,
                           Bound(sc.SMOOTH_CHAIN, sc.SmoothChainParams(jnp.float32(0.3))), method="kalman")


SMALL_FIG4 = ["trials=1", "iterations=2", "beta=[0.3]", "reps.initial_rollouts=6", "reps.new_rollouts=3",
              "reps.horizon=20", "reps.num_features=10", "reps.reset_samples=10"]


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_reps_with_the_smooth_chain_runs_fig4_and_gives_finite_metrics():
    cfg = load_config(CONFIG_DIR / "fig4_swingup.toml", SMALL_FIG4 + ["reps.scheme=smooth_chain"])
    exp = registry.make_experiment(cfg)
    metrics = jax.jit(lambda b: run_trial(exp, jax.random.PRNGKey(0), {"beta": b}))(jnp.float32(0.3))
    for name in ("reward", "kl", "eta", "rms_action_diff", "policy_mean", "policy_var", "ml_objective"):
        assert np.all(np.isfinite(np.asarray(metrics[name]))), name
    assert np.all(np.asarray(metrics["ml_ok"]) == 1.0)


@pytest.mark.parametrize("override, field", [(["reps.scheme=smooth_chain", "reps.method=kalman"], "reps.method"),
                                             (["reps.scheme=ou"], "reps.scheme")])
def test_a_reps_scheme_or_method_that_cannot_serve_is_a_config_error_naming_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config(CONFIG_DIR / "fig4_swingup.toml", override)


@pytest.mark.parametrize("scheme", ["chain", "smooth_chain"])
def test_reps_rollouts_have_the_schemes_lag_one_parameter_correlation(scheme):
    beta, num = 0.3, 2000
    cfg = reps.balancing_config(horizon=10, scheme=scheme)
    env = PendulumBalance()
    policy = reps.make_policy(cfg, env.observation_size)
    mean, d = jnp.asarray([1.0, -2.0]), jnp.asarray([4.0, 0.25])
    ro = jax.jit(lambda k: reps.policy_rollouts(env, k, num, policy, cfg, jnp.float32(beta), mean, d,
                                                keep_thetas=True))(jax.random.PRNGKey(1))
    x = (np.asarray(ro.thetas, np.float64) - np.asarray(mean)) / np.sqrt(np.asarray(d))   # (num, H, 2)
    lag1 = np.mean(x[:, 1:] * x[:, :-1]) / np.mean(x**2)
    expected = float(sc.coefficients(beta).rho1) if scheme == "smooth_chain" else 1.0 - beta
    # SE of a correlation ~ (1 - rho^2) / sqrt(n) with n >= num x 2 independent pairs: 5 SE
    assert abs(lag1 - expected) < 5 * (1 - expected**2) / np.sqrt(2 * num)


# ------------------------------------------------------------------ the PG's plain grid

TINY_PG = dict(iterations=2, episodes=3, horizon=10, alpha=[0.1], beta=[0.3], figures=[])


def _pg_trial(cfg, hyper):
    exp = registry.make_experiment(cfg)
    return jax.jit(lambda h: run_trial(exp, jax.random.PRNGKey(0), h))(hyper)


def test_the_pg_beta_grid_under_pg_scheme_smooth_chain_is_the_smooth_chain_condition():
    plain = _pg_trial(make_config(**TINY_PG, pg={"scheme": "smooth_chain"}), {"beta": 0.3, "alpha": 0.1})
    cond = _pg_trial(make_config(**TINY_PG, pg={"conditions": [{"scheme": "smooth_chain", "beta": 0.3}]}),
                     {"condition": 0.0, "alpha": 0.1})
    chain = _pg_trial(make_config(**TINY_PG), {"beta": 0.3, "alpha": 0.1})
    for name in ("reward", "grad_norm", "rms_action_diff"):
        np.testing.assert_allclose(np.asarray(plain[name]), np.asarray(cond[name]), rtol=1e-5, err_msg=name)
    assert not np.allclose(np.asarray(plain["rms_action_diff"]), np.asarray(chain["rms_action_diff"]))


def test_pg_scheme_with_conditions_or_an_unknown_scheme_is_a_config_error_naming_it():
    with pytest.raises(ConfigError, match=r"pg\.scheme"):
        make_config(**TINY_PG, pg={"scheme": "smooth_chain", "conditions": [{"scheme": "chain", "beta": 0.3}]})
    with pytest.raises(ConfigError, match=r"pg\.scheme"):
        make_config(**TINY_PG, pg={"scheme": "ou"})
