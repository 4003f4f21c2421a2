"""REPS with the coherence fitted jointly with D (``reps.fit_beta``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import reps
from gexplore.config import CONFIG_DIR, load_config
from gexplore.processes.base import Bound
from gexplore.processes.chain import sample_path
from gexplore.processes.smooth_chain import SMOOTH_CHAIN, SmoothChainParams
from gexplore.reps.beta_fit import logit_bounds
from gexplore.reps.beta_fit import weighted_ml_beta as _weighted_ml_beta

weighted_ml_beta = jax.jit(_weighted_ml_beta, static_argnums=(7, 8, 9, 10))   # one program, compiled once per case

BETA, D_TRUE, SIGMA = 0.3, jnp.array([4.0, 1.0]), 0.5


def _chain_data(m=40, h=30, seed=0):
    """Actions a_t = f_t^T theta_t + N(0, sigma^2) of m rollouts, theta the beta chain."""
    k_f, k_theta, k_noise = jax.random.split(jax.random.PRNGKey(seed), 3)
    f = jax.random.normal(k_f, (m, h, 2))
    mean = jnp.array([1.0, -0.5])
    thetas = jax.vmap(lambda k: sample_path(k, BETA, mean, None, h, scale_tril=jnp.sqrt(D_TRUE)))(
        jax.random.split(k_theta, m))
    a = jnp.sum(f * thetas, axis=-1) + SIGMA * jax.random.normal(k_noise, (m, h))
    return f, a, jnp.ones((m, h)), jnp.ones((m, h)), mean


def test_fit_recovers_the_chains_beta_within_its_sampling_error():
    # standard error from the observed information: the inverse Hessian of the total
    # negative log-likelihood over (log D, beta) at the fit, the mean held at its GLS
    # value; the MLE is asymptotically normal with that spread, so 4 standard errors
    # leave a chance of about 6e-5 of a false failure
    f, a, w, mask, _ = _chain_data()
    settings = reps.MLSettings(sigma=SIGMA, maxiter=100)
    start = jnp.asarray(0.0)                              # beta of about 0.5
    fit, coh = weighted_ml_beta(f, a, w, mask, start, jnp.zeros(2), jnp.ones(2), settings, 0.01, 1e-3)
    assert float(fit.converged) == 1.0 and float(coh.at_bound) == 0.0

    def total_nll(x):
        return reps.ml_objective(jnp.exp(x[:2]), SIGMA, f, a, w, mask, fit.mean, x[2]) * mask.sum()

    x = jnp.concatenate([jnp.log(fit.d), coh.beta[None]])
    se = float(jnp.sqrt(jnp.linalg.inv(jax.jit(jax.hessian(total_nll))(x))[2, 2]))
    assert se < 0.05                                      # the test can tell 0.3 from its neighbours
    assert abs(float(coh.beta) - BETA) < 4 * se, (float(coh.beta), se)


# one output is the two-output case with one column: the default run checks two, the
# slow run both
@pytest.mark.parametrize("outputs", [pytest.param(1, marks=pytest.mark.slow), 2])
def test_fit_with_beta_gives_the_plain_fit_when_beta_cannot_move(outputs):
    # a box of u of width ~0 pins beta: the joint fit is then the per-output fit of D at that beta
    f, a, w, mask, _ = _chain_data(m=10, h=20)
    if outputs == 2:
        a = jnp.stack([a, 0.5 * a + 0.1], axis=-1)
    p = 2 * outputs
    settings = reps.MLSettings(sigma=SIGMA)
    margin = 0.5 - 1e-7
    lo, _ = logit_bounds(0.01, margin)
    fit, coh = weighted_ml_beta(f, a, w, mask, jnp.asarray(lo), jnp.zeros(p), jnp.ones(p), settings, 0.01, margin)
    plain = jax.jit(reps.weighted_ml_outputs, static_argnums=7)(f, a, w, mask, coh.beta, jnp.zeros(p), jnp.ones(p),
                                                                settings)
    np.testing.assert_allclose(fit.d, plain.d, rtol=1e-3)
    np.testing.assert_allclose(fit.mean, plain.mean, rtol=1e-3, atol=1e-4)


@pytest.mark.slow  # the chain's case is in the default run; this one compiles the smooth chain's fit
def test_fit_with_beta_under_the_smooth_chain_gives_its_plain_fit_when_beta_cannot_move():
    # the fitted beta is the process's own: under the smooth chain, the matched coherence
    f, a, w, mask, _ = _chain_data(m=10, h=20)
    settings = reps.MLSettings(sigma=SIGMA, method="dense")
    margin = 0.5 - 1e-7
    lo, _ = logit_bounds(0.01, margin)
    fit, coh = weighted_ml_beta(f, a, w, mask, jnp.asarray(lo), jnp.zeros(2), jnp.ones(2), settings, 0.01, margin,
                                SMOOTH_CHAIN)
    smooth = Bound(SMOOTH_CHAIN, SmoothChainParams(coh.beta))
    plain = jax.jit(reps.weighted_ml_outputs, static_argnums=7)(f, a, w, mask, smooth, jnp.zeros(2), jnp.ones(2),
                                                                settings)
    chain = jax.jit(reps.weighted_ml_outputs, static_argnums=7)(f, a, w, mask, coh.beta, jnp.zeros(2), jnp.ones(2),
                                                                settings)
    np.testing.assert_allclose(fit.d, plain.d, rtol=1e-3)
    assert not np.allclose(np.asarray(plain.d), np.asarray(chain.d), rtol=1e-3)   # the process matters


@pytest.mark.parametrize("kwargs, field", [({"fit_beta": 1}, "fit_beta"), ({"beta_min": 1.0}, "beta_min"),
                                           ({"beta_margin": 0.5}, "beta_margin")])
def test_fit_beta_settings_are_validated_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"reps.{field}"):
        reps.balancing_config(**kwargs).validate()


TINY = ["trials=2", "iterations=2", "beta=[0.0, 0.3]", "reps.initial_rollouts=6", "reps.new_rollouts=3",
        "reps.horizon=10", "reps.num_features=10", "reps.reset_samples=20"]


@pytest.fixture(scope="module")
def fitted_run():
    from gexplore import sweep

    cfg = load_config(CONFIG_DIR / "fig3a_balance.toml", [*TINY, "reps.fit_beta=true"])
    return sweep.run(cfg, progress=False)


def test_a_sweep_with_fit_beta_records_the_fitted_beta_per_iteration(fitted_run):
    results, summary = fitted_run
    lb = results["learned_beta"]
    assert lb.dims == results["kl"].dims and lb.sizes["iteration"] == 2 and lb.sizes["trial"] == 2
    assert np.all((lb.values >= 0.01) & (lb.values <= 1.0))
    # the grid's beta is the initial value: 0 lies below beta_min and is moved inside
    np.testing.assert_array_equal(results["beta_init_moved"].sel(beta=0.0).values, 1.0)
    np.testing.assert_array_equal(results["beta_init_moved"].sel(beta=0.3).values, 0.0)
    assert {"health_beta_at_bound", "health_noise_floor"} <= set(summary["health"]["metrics"])



def test_the_learned_beta_figure_needs_fit_beta_on_reps():
    from gexplore.config import ConfigError

    load_config(CONFIG_DIR / "fig3a_balance.toml", ["reps.fit_beta=true", 'figures=["learned_beta"]'])
    with pytest.raises(ConfigError, match="reps.fit_beta"):
        load_config(CONFIG_DIR / "fig3a_balance.toml", ['figures=["learned_beta"]'])


def test_the_learned_beta_figure_draws_a_fitted_beta(fitted_run, tmp_path):
    from gexplore.records import plots

    plots.learned_beta(fitted_run[0], tmp_path / "learned_beta.png")
    assert (tmp_path / "learned_beta.png").stat().st_size > 0
