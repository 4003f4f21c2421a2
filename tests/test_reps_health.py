"""REPS solver health: each diagnostic fires on a case built to trigger it and stays
quiet on a well-posed one."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore.numerics import linalg
from gexplore import reps


def _dual_batch(n=200, k=3, seed=0):
    key = jax.random.split(jax.random.PRNGKey(seed), 3)
    phi = jax.random.normal(key[0], (n, k))
    nxt = jax.random.normal(key[1], (n, k))
    r = jax.random.normal(key[2], (n,)) + phi[:, 0]
    return r, phi, nxt


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_a_well_posed_dual_is_healthy():
    r, phi, nxt = _dual_batch()
    h = reps.solve_dual(r, phi, nxt, 0.5).health
    assert float(h.converged) == 1.0 and float(h.fallback) == 0.0 and float(h.eta_at_bound) == 0.0
    assert float(h.residual) < 0.05
    assert float(h.clamped_pivots) == 0.0


def test_an_infeasible_feature_constraint_leaves_a_large_residual():
    # phi' - phi > 0 in every sample: no reweighting makes its weighted mean zero
    r, phi, _ = _dual_batch()
    nxt = phi + jnp.array([1.0, 0.0, 0.0]) + 0.1 * jnp.abs(jax.random.normal(jax.random.PRNGKey(9), phi.shape))
    h = reps.solve_dual(r, phi, nxt, 0.5).health
    assert float(h.residual) > 0.5


def test_an_unattainable_kl_bound_puts_eta_at_its_lower_bound():
    r, phi, nxt = _dual_batch(n=20)
    h = reps.solve_dual(r, phi, nxt, 10.0).health    # eps > log 20
    assert float(h.eta_at_bound) == 1.0


def test_a_non_finite_dual_is_reported_as_a_fallback():
    r, phi, nxt = _dual_batch()
    sol = reps.solve_dual(r.at[3].set(jnp.inf), phi, nxt, 0.5)
    assert float(sol.health.fallback) == 1.0
    np.testing.assert_allclose(sol.weights, 1.0)


def test_too_few_newton_steps_are_reported_as_unconverged():
    r, phi, nxt = _dual_batch()
    assert float(reps.solve_dual(r, phi, nxt, 0.5, maxiter=1).health.converged) == 0.0


def test_a_matrix_that_is_not_positive_definite_counts_its_clamped_pivots():
    a = jnp.array([[1.0, 2.0], [2.0, 1.0]])
    assert int(linalg.cholesky_clamped(a)[1]) == 1
    assert int(linalg.cholesky_clamped(jnp.eye(3))[1]) == 0


def _ml_batch(actions_scale=1.0, seed=0, m=6, h=10, d=2):
    key = jax.random.split(jax.random.PRNGKey(seed), 2)
    f = jax.random.normal(key[0], (m, h, d))
    a = actions_scale * jax.random.normal(key[1], (m, h))
    return f, a, jnp.ones((m, h)), jnp.ones((m, h))


def test_a_well_posed_ml_fit_is_healthy():
    f, a, w, mask = _ml_batch()
    fit = reps.weighted_ml(f, a, w, mask, 0.5, jnp.zeros(2), jnp.ones(2), reps.MLSettings(sigma=0.5))
    assert float(fit.ok) == 1.0 and float(fit.converged) == 1.0 and float(fit.d_at_bound) == 0.0


def test_actions_that_the_mean_explains_exactly_push_d_to_its_lower_bound():
    f, _, w, mask = _ml_batch()
    a = f @ jnp.array([0.3, -0.2])                     # no spread around the mean
    settings = reps.MLSettings(sigma=1e-3, log_d_bounds=(-6.0, 6.0), maxiter=200)
    fit = reps.weighted_ml(f, a, w, mask, 1.0, jnp.zeros(2), jnp.ones(2), settings)
    assert float(fit.d_at_bound) == 1.0


def test_non_finite_actions_make_the_ml_fit_fall_back():
    f, a, w, mask = _ml_batch()
    fit = reps.weighted_ml(f, a.at[0, 0].set(jnp.nan), w, mask, 0.5, jnp.zeros(2), jnp.ones(2), reps.MLSettings())
    assert float(fit.ok) == 0.0
    np.testing.assert_allclose(fit.d, 1.0)


def test_a_d_fit_cut_short_is_reported_as_unconverged():
    f, a, w, mask = _ml_batch()
    fit = reps.weighted_ml(f, a, w, mask, 0.5, jnp.zeros(2), jnp.full(2, 50.0), reps.MLSettings(sigma=0.5, maxiter=1))
    assert float(fit.converged) == 0.0


def test_the_noise_floor_is_not_counted_where_sigma_dominates():
    f, a, w, mask = _ml_batch()
    fit = reps.weighted_ml(f, a, w, mask, 0.5, jnp.zeros(2), jnp.ones(2), reps.MLSettings(sigma=0.5))
    assert float(fit.noise_floored) == 0.0
    assert reps.health_metrics(reps.solve_dual(*_dual_batch(), 0.5), fit)["health_noise_floor"] == 0.0


def test_the_noise_floor_is_counted_where_it_raises_the_action_noise():
    # actions of spread 1e3 with sigma = 1e-3: D of order 1e6 puts tau f^T D f (tau = 100 eps
    # = 1.2e-5 in float32) far above sigma^2 = 1e-6 in every rollout
    f, a, w, mask = _ml_batch(actions_scale=1e3)
    fit = reps.weighted_ml(f, a, w, mask, 0.5, jnp.zeros(2), jnp.full(2, 1e6), reps.MLSettings(sigma=1e-3))
    assert float(fit.noise_floored) == 1.0
    assert float(reps.health_metrics(reps.solve_dual(*_dual_batch(), 0.5), fit)["health_noise_floor"]) == 1.0
    unfloored = reps.weighted_ml(f, a, w, mask, 0.5, jnp.zeros(2), jnp.full(2, 1e6),
                                 reps.MLSettings(sigma=1e-3, noise_floor=0.0))
    assert float(unfloored.noise_floored) == 0.0


def test_a_dual_at_its_float32_floor_stops_early_and_says_it_stalled():
    # a gradient tolerance float32 cannot reach: the steps go on until no step length
    # lowers the dual, and stop there rather than run to maxiter
    r, phi, nxt = _dual_batch()
    h = reps.solve_dual(r, phi, nxt, 0.5, tol=1e-12, maxiter=200).health
    assert float(h.stalled) == 1.0 and float(h.iterations) < 200
    assert float(reps.solve_dual(r, phi, nxt, 0.5).health.stalled) == 0.0
