"""Generalized REPS (Sec. 2.2): dual, weighted maximum likelihood, rollouts, learner."""

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import gexplore  # noqa: F401
from gexplore.envs.pendulum import PendulumBalance
from gexplore.core import features as feats
from gexplore.numerics import linalg
from gexplore import reps, sweep
from gexplore.records.outputs import env_steps_budget
from gexplore.numerics import solvers
from gexplore.config import CONFIG_DIR, ConfigError, load_config
from gexplore.core.experiment import run_trial
from gexplore.core import policies, rollout
from gexplore.core.rollout import sample_rollouts

# ------------------------------------------------------------------ test data


def dual_batch(n=2000, k=100, seed=0):
    """Rewards, value features and reset-aware next features of random pendulum-like data."""
    keys = jax.random.split(jax.random.PRNGKey(seed), 4)
    s = jax.random.normal(keys[0], (n, 2)) * jnp.array([0.3, 1.0])
    s_next = s + 0.05 * jnp.stack([s[:, 1], 4.0 * s[:, 0]], axis=1) + 0.02 * jax.random.normal(keys[1], (n, 2))
    params = feats.init_rff(keys[2], k, feats.PENDULUM_RFF_BANDWIDTHS)
    phi0 = jnp.mean(feats.pendulum_rff(params, 0.2 * jax.random.normal(keys[3], (500, 2))), axis=0)
    rewards = -(10 * s[:, 0] ** 2 + 0.1 * s[:, 1] ** 2)
    phi = feats.pendulum_rff(params, s)
    phi_next = reps.reset_aware_next_features(feats.pendulum_rff(params, s_next), phi0, 0.1)
    return rewards, phi, phi_next


def ml_batch(m=6, h=10, d=2, seed=0, dtype=jnp.float32):
    """Rollouts of a linear policy with random lengths: features, actions, weights, mask."""
    keys = jax.random.split(jax.random.PRNGKey(seed), 4)
    features = jax.random.normal(keys[0], (m, h, d), dtype)
    actions = 5.0 * jax.random.normal(keys[1], (m, h), dtype) + features @ jnp.arange(1.0, d + 1.0, dtype=dtype)
    weights = jax.random.uniform(keys[2], (m, h), dtype, 0.1, 3.0)
    lengths = jax.random.randint(keys[3], (m,), 1, h + 1).at[0].set(h)
    mask = (jnp.arange(h)[None, :] < lengths[:, None]).astype(dtype)
    weights = weights * mask
    return features, actions, weights / (jnp.sum(weights) / jnp.sum(mask)), mask


def dense_covariance(f, d, sigma, beta):
    """C = (F D F^T) o E + sigma^2 I of one unpadded rollout, in NumPy."""
    h = f.shape[0]
    e = (1.0 - beta) ** np.abs(np.subtract.outer(np.arange(h), np.arange(h)))
    return (f * d) @ f.T * e + sigma**2 * np.eye(h)


# ------------------------------------------------------------------ linear algebra


def test_cholesky_and_triangular_solves_match_numpy():
    a = jax.random.normal(jax.random.PRNGKey(0), (30, 30))
    spd = a @ a.T + 30.0 * jnp.eye(30)
    b = jax.random.normal(jax.random.PRNGKey(1), (30, 5))
    chol = linalg.cholesky(spd)
    np.testing.assert_allclose(np.asarray(chol), np.linalg.cholesky(np.asarray(spd)), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(linalg.solve_lower(chol, b)), np.linalg.solve(np.asarray(chol), np.asarray(b)), atol=1e-4)
    np.testing.assert_allclose(
        np.asarray(linalg.solve_lower(chol, b[:, 0], transpose=True)), np.linalg.solve(np.asarray(chol).T, np.asarray(b[:, 0])), atol=1e-4
    )
    np.testing.assert_allclose(np.asarray(linalg.solve_spd(spd, b)), np.linalg.solve(np.asarray(spd), np.asarray(b)), atol=1e-4)


def nearly_rank_deficient():
    """(m (300, 20) float64, its QR factor L = R^T with a positive diagonal)."""
    rng = np.random.default_rng(0)
    m = rng.normal(size=(300, 20))
    m[:, -1] = m[:, 0] + 1e-4 * m[:, 1]         # condition ~1e5: a Cholesky of m^T m in float32 would lose it
    r = np.linalg.qr(m, mode="r")
    return m, (r * np.sign(np.diag(r))[:, None]).T


@pytest.mark.parametrize("block", [1, 3, 8, 64])
def test_blocked_householder_factor_matches_numpy_qr_of_a_nearly_rank_deficient_matrix(block):
    m, expected = nearly_rank_deficient()
    got = np.asarray(linalg.householder_lower(jnp.asarray(m, jnp.float32), block=block))
    np.testing.assert_allclose(got, expected, atol=2e-5 * np.abs(expected).max())


def test_xla_qr_factor_matches_numpy_qr_of_a_nearly_rank_deficient_matrix():
    m, expected = nearly_rank_deficient()
    got = np.asarray(linalg.qr_lower(jnp.asarray(m, jnp.float32)))
    np.testing.assert_allclose(got, expected, atol=2e-5 * np.abs(expected).max())


@pytest.mark.parametrize("passes", [2, 3])
def test_cholesky_qr_factor_matches_numpy_qr_of_a_nearly_rank_deficient_matrix(passes):
    m, expected = nearly_rank_deficient()
    chol, _, clamped = linalg.cholesky_qr_lower(jnp.asarray(m, jnp.float32), passes)
    np.testing.assert_allclose(np.asarray(chol), expected, atol=2e-5 * np.abs(expected).max())
    assert int(clamped) == 0


def test_the_duals_whitened_rows_match_float64_where_the_floor_binds():
    rng = np.random.default_rng(1)
    base = rng.normal(size=(400, 6))
    x = base @ rng.normal(size=(6, 30)) + 1e-5 * rng.normal(size=(400, 30))   # rank 6 + noise: the floor binds
    mask = np.ones(400)
    chol, rows = reps.whiten_rows(jnp.asarray(x, jnp.float32), jnp.asarray(mask, jnp.float32), 1e-6)
    c = x - x.mean(0)
    s = c.T @ c / 400
    ref = np.linalg.cholesky(s + 1e-6 * np.max(np.diag(s)) * np.eye(30))
    want = np.linalg.solve(ref, x.T).T
    np.testing.assert_allclose(np.asarray(rows), want, atol=1e-3 * np.abs(want).max())


def test_the_gpu_branch_of_cholesky_and_triangular_solves_equals_the_cpu_scans():
    a = jax.random.normal(jax.random.PRNGKey(0), (30, 30))
    a = a @ a.T + 30.0 * jnp.eye(30)
    b = jax.random.normal(jax.random.PRNGKey(1), (30, 4))
    chol, clamped = linalg._cholesky_xla(a)
    scan, _ = linalg._cholesky_scan(a)
    np.testing.assert_allclose(np.asarray(chol), np.asarray(scan), atol=1e-5)
    assert int(clamped) == 0
    for transpose in (False, True):
        np.testing.assert_allclose(np.asarray(linalg._solve_lower_xla(chol, b, transpose)),
                                   np.asarray(linalg._solve_lower_scan(scan, b, transpose)), atol=1e-5)


def test_a_failed_gpu_cholesky_is_counted_and_gives_a_finite_factor():
    chol, failed = linalg._cholesky_xla(jnp.array([[1.0, 2.0], [2.0, 1.0]]))
    assert int(failed) == 1
    assert bool(jnp.all(jnp.isfinite(chol)))


def test_gaussian_terms_gradient_matches_autodiff_of_the_dense_formula():
    with jax.enable_x64(True):
        a = jax.random.normal(jax.random.PRNGKey(2), (7, 7), jnp.float64)
        cov = a @ a.T + 7.0 * jnp.eye(7)
        u = jax.random.normal(jax.random.PRNGKey(3), (7,), jnp.float64)
        c = jax.random.uniform(jax.random.PRNGKey(4), (7,), jnp.float64)
        direction = jax.random.normal(jax.random.PRNGKey(5), (7, 7), jnp.float64)
        direction = direction + direction.T  # covariances move symmetrically

        def reference(t, u):
            chol = jnp.linalg.cholesky(cov + t * direction)
            z = jax.scipy.linalg.solve_triangular(chol, u, lower=True)
            return jnp.sum(c * 2 * jnp.log(jnp.diag(chol))) + 3.0 * jnp.sum(z * z)

        def ours(t, u):
            logdet, quad = reps.gaussian_terms(cov + t * direction, u, c)
            return logdet + 3.0 * quad

        for got, want in zip(jax.grad(ours, (0, 1))(0.1, u), jax.grad(reference, (0, 1))(0.1, u)):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-10)


# ------------------------------------------------------------------ dual


def test_dual_kl_of_the_reweighting_equals_epsilon():
    rewards, phi, phi_next = dual_batch()
    for eps in (0.1, 0.5):
        sol = jax.jit(reps.solve_dual)(rewards, phi, phi_next, eps)
        # eta is polished by bisection until KL(eta) = eps; float32 resolution of the
        # weights' mean (n = 2000 terms) is ~1e-6
        assert float(sol.kl) == pytest.approx(eps, abs=1e-4)
        w = np.asarray(sol.weights)
        assert float(np.mean(w * np.log(w))) == pytest.approx(eps, abs=1e-4)


@pytest.mark.parametrize("scale", [0.1, 3.0, 100.0])
def test_eta_by_newton_steps_from_a_nearby_start_matches_bisection(scale):
    # the line search's eta solve: from a start 1.5 away in log eta, the same root as
    # 60 bisection halvings, to float32 resolution
    delta = scale * jax.random.gumbel(jax.random.PRNGKey(1), (500,))
    mask = jnp.ones(500)
    lo, hi = jnp.log(1e-4), jnp.log(1e4)
    root = float(reps.log_eta_for_kl(delta, mask, 0.5, lo, hi))
    for start in (root - 1.5, root + 1.5):
        got, last = reps.log_eta_newton(delta, mask, 0.5, lo, hi, jnp.float32(start))
        assert float(got) == pytest.approx(root, abs=1e-5 * max(1.0, abs(root)))
        assert float(last) < 1e-4


def test_eta_by_newton_steps_stops_at_the_bound_of_an_unattainable_kl():
    delta = jax.random.normal(jax.random.PRNGKey(2), (20,))
    lo, hi = jnp.log(1e-4), jnp.log(1e4)
    got, _ = reps.log_eta_newton(delta, jnp.ones(20), 10.0, lo, hi, jnp.float32(0.0))   # eps > log 20
    assert float(got) == pytest.approx(float(lo))


def test_dual_weights_have_mean_one_over_valid_samples_and_zero_on_masked():
    rewards, phi, phi_next = dual_batch()
    mask = (jnp.arange(rewards.shape[0]) % 3 != 0).astype(jnp.float32)
    sol = jax.jit(reps.solve_dual)(rewards, phi, phi_next, 0.5, mask)
    w = np.asarray(sol.weights)
    assert np.all(w[np.asarray(mask) == 0] == 0.0)
    assert w[np.asarray(mask) > 0].mean() == pytest.approx(1.0, rel=1e-5)
    assert w.max() > 2.0  # a real reweighting, not the uniform one


@pytest.mark.slow  # the balancing_runs fixture compiles and runs a 12-cell Fig. 3a program (about 40 s)
def test_dual_converges_in_every_update_of_a_fig3a_trial(balancing_runs):
    # late updates of Fig. 3a (small eta, weights on few samples) are where joint Newton
    # steps in (eta, v) stalled far from the optimum; 12 updates at three betas, 3 seeds
    m, _ = balancing_runs
    assert np.all(m["dual_grad_norm"] <= reps.balancing_config().dual_tol)
    assert np.all(m["health_dual_fallback"] == 0)


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_dual_solution_minimises_the_dual():
    # few features: the dual is bounded without the ridge, so a reference optimiser
    # can find its minimum
    with jax.enable_x64(True):
        rewards, phi, phi_next = (x.astype(jnp.float64) for x in dual_batch(n=600, k=3, seed=1))
        sol = reps.solve_dual(rewards, phi, phi_next, 0.5, dual_ridge=0.0)
        g = lambda eta, v: float(reps.dual_objective(eta, v, rewards, phi, phi_next, 0.5))
        best = g(sol.eta, sol.v)

        def fg(x):
            val, grad = jax.value_and_grad(lambda p: reps.dual_objective(jnp.exp(p[0]), p[1:], rewards, phi, phi_next, 0.5))(jnp.asarray(x))
            return float(val), np.asarray(grad)

        x0 = np.concatenate([[np.log(float(jnp.std(rewards)))], np.zeros(3)])
        ref = scipy.optimize.minimize(fg, x0, jac=True, method="BFGS", options={"gtol": 1e-9, "maxiter": 5000})
        assert ref.success
        assert best == pytest.approx(ref.fun, rel=1e-7)
        for factor in (0.9, 1.1):  # eta is the exact minimiser for its v
            assert g(sol.eta * factor, sol.v) > best


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_masked_samples_do_not_change_the_dual_solution_even_if_they_hold_nan():
    # float64: with 100 features the float32 solution moves by ~0.3% under any
    # change of summation order, which would hide what masking does
    with jax.enable_x64(True):
        rewards, phi, phi_next = (x.astype(jnp.float64) for x in dual_batch(n=1500))
        pad = 500
        padded = (
            jnp.concatenate([rewards, jnp.full((pad,), jnp.nan)]),
            jnp.concatenate([phi, jnp.full((pad, phi.shape[1]), 1e3)]),
            jnp.concatenate([phi_next, jnp.full((pad, phi.shape[1]), jnp.nan)]),
        )
        mask = jnp.concatenate([jnp.ones(1500), jnp.zeros(pad)])
        a = jax.jit(reps.solve_dual)(rewards, phi, phi_next, 0.5)
        b = jax.jit(reps.solve_dual)(*padded, 0.5, mask)
        np.testing.assert_allclose(np.asarray(b.weights[:1500]), np.asarray(a.weights), rtol=1e-7, atol=1e-9)
        assert float(b.eta) == pytest.approx(float(a.eta), rel=1e-7)
        assert np.all(np.asarray(b.weights[1500:]) == 0.0)


def test_dual_with_all_rewards_equal_and_no_feature_drift_returns_uniform_weights():
    _, phi, _ = dual_batch(n=500)
    sol = jax.jit(reps.solve_dual)(jnp.full((500,), -3.0), phi, phi, 0.5)
    np.testing.assert_allclose(np.asarray(sol.weights), 1.0, atol=1e-5)
    assert float(sol.kl) == pytest.approx(0.0, abs=1e-6)
    # nothing to gain: eta goes to its lower bound (1e-4 reward stds, std := 1 here)
    assert np.isfinite(float(sol.eta)) and float(sol.eta) < 2e-4


def test_dual_with_all_rewards_equal_reweights_only_to_meet_the_feature_constraint():
    _, phi, phi_next = dual_batch(n=500)
    sol = jax.jit(reps.solve_dual)(jnp.full((500,), -3.0), phi, phi_next, 0.5)
    w = np.asarray(sol.weights)
    assert np.all(np.isfinite(w)) and w.mean() == pytest.approx(1.0, rel=1e-5)
    assert 0.0 <= float(sol.kl) <= 0.5 + 1e-4
    # the reweighted feature drift is smaller than the unweighted one
    drift = np.asarray(phi_next - phi)
    assert np.linalg.norm(w @ drift) < np.linalg.norm(drift.sum(axis=0))


def test_dual_is_invariant_to_the_reward_scale_up_to_1e6():
    rewards, phi, phi_next = dual_batch(n=1500, seed=2)
    a = jax.jit(reps.solve_dual)(rewards, phi, phi_next, 0.5)
    b = jax.jit(reps.solve_dual)(1e6 * rewards - 1e6, phi, phi_next, 0.5)
    assert np.all(np.isfinite(np.asarray(b.weights))) and np.all(np.isfinite(np.asarray(b.v)))
    # float32 carries ~7 digits, so 1e6-scale rewards keep about 1e-6 relative detail
    np.testing.assert_allclose(np.asarray(b.weights), np.asarray(a.weights), rtol=1e-2, atol=1e-3)
    assert float(b.eta) == pytest.approx(1e6 * float(a.eta), rel=1e-2)
    assert float(b.kl) == pytest.approx(0.5, abs=1e-4)


def test_unattainable_kl_bound_drives_eta_to_its_lower_bound():
    rewards, phi, phi_next = dual_batch(n=400, seed=3)
    sol = jax.jit(reps.solve_dual)(rewards, phi, phi_next, 50.0)  # > log(400) = 6
    w = np.asarray(sol.weights)
    assert np.all(np.isfinite(w)) and w.mean() == pytest.approx(1.0, rel=1e-5)
    assert float(sol.eta) == pytest.approx(1e-4 * float(jnp.std(rewards)), rel=1e-3)
    assert float(sol.kl) <= math.log(400) + 1e-4
    assert w.max() > 100.0  # the weight sits on a few best samples


def test_solve_dual_runs_under_jit_and_vmap_over_epsilon():
    rewards, phi, phi_next = dual_batch(n=800)
    eps = jnp.array([0.1, 0.5, 1.0])
    sol = jax.jit(jax.vmap(reps.solve_dual, in_axes=(None, None, None, 0)))(rewards, phi, phi_next, eps)
    assert sol.weights.shape == (3, 800) and sol.v.shape == (3, 100)
    np.testing.assert_allclose(np.asarray(sol.kl), np.asarray(eps), atol=1e-4)


# ------------------------------------------------------------------ weighted maximum likelihood


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_gls_mean_is_weighted_least_squares_at_beta_one():
    with jax.enable_x64(True):
        f, a, w, mask = ml_batch(dtype=jnp.float64)
        d, sigma = jnp.array([3.0, 0.5]), 1.0
        mu = reps.gls_mean(f, a, w, mask, d, sigma, 1.0, jnp.zeros(2), ridge=0.0)
        # closed form: precision w_j / c_j with c_j = f_j^T D f_j + sigma^2 (C is diagonal)
        fn, an, wn = (np.asarray(x).reshape(-1, *x.shape[2:]) for x in (f, a, w))
        prec = wn / (np.sum(fn**2 * np.asarray(d), axis=1) + sigma**2)
        want = np.linalg.solve((fn * prec[:, None]).T @ fn, (fn * prec[:, None]).T @ an)
        np.testing.assert_allclose(np.asarray(mu), want, rtol=1e-10)
        # with D -> 0 every c_j = sigma^2: plain weighted least squares with weights w
        mu0 = reps.gls_mean(f, a, w, mask, jnp.array([1e-12, 1e-12]), sigma, 1.0, jnp.zeros(2), ridge=0.0)
        plain = np.linalg.solve((fn * wn[:, None]).T @ fn, (fn * wn[:, None]).T @ an)
        np.testing.assert_allclose(np.asarray(mu0), plain, rtol=1e-8)


def test_gls_mean_maximises_the_papers_weighted_likelihood():
    with jax.enable_x64(True):
        f, a, w, mask = ml_batch(m=4, h=6, seed=4, dtype=jnp.float64)
        d, sigma, beta = np.array([2.0, 0.7]), 1.0, 0.4
        rollouts = []
        for i in range(4):
            n = int(np.asarray(mask[i]).sum())
            fi, ai, wi = (np.asarray(x[i])[:n] for x in (f, a, w))
            c = dense_covariance(fi, d, sigma, beta)
            sigma_tilde = c / np.sqrt(np.outer(wi, wi))  # the paper's rescaled covariance
            rollouts.append((fi, ai, sigma_tilde))

        def neg_log_lik(mu):
            total = 0.0
            for fi, ai, st in rollouts:
                r = ai - fi @ mu
                total += 0.5 * (np.linalg.slogdet(st)[1] + r @ np.linalg.solve(st, r))
            return total

        brute = scipy.optimize.minimize(neg_log_lik, np.zeros(2), method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 4000}).x
        mu = reps.gls_mean(f, a, w, mask, jnp.asarray(d), sigma, beta, jnp.zeros(2), ridge=0.0)
        np.testing.assert_allclose(np.asarray(mu), brute, rtol=1e-6, atol=1e-7)


def test_ml_objective_is_the_dense_likelihood_with_an_unweighted_log_det():
    with jax.enable_x64(True):
        f, a, w, mask = ml_batch(seed=5, dtype=jnp.float64)
        d, sigma, beta, mu = np.array([2.0, 0.7]), 1.3, 0.25, np.array([0.5, -1.0])
        total, count = 0.0, 0
        for i in range(f.shape[0]):
            n = int(np.asarray(mask[i]).sum())
            fi, ai, wi = (np.asarray(x[i])[:n] for x in (f, a, w))
            c = dense_covariance(fi, d, sigma, beta)
            u = np.sqrt(wi) * (ai - fi @ mu)
            total += np.linalg.slogdet(c)[1] + u @ np.linalg.solve(c, u)
            count += n
        for method in ("kalman", "dense"):
            got = reps.ml_objective(jnp.asarray(d), sigma, f, a, w, mask, jnp.asarray(mu), beta, "paper", method)
            assert float(got) == pytest.approx(0.5 * total / count, rel=1e-10)


def test_papers_d_objective_ignores_the_weights_when_residuals_vanish():
    f, _, w, mask = ml_batch(seed=6)
    mu = jnp.array([1.0, -2.0])
    a = f @ mu  # actions exactly on the mean policy: only the log-det term is left
    d = jnp.array([2.0, 0.5])
    other = w * jnp.linspace(0.2, 3.0, w.size).reshape(w.shape)
    paper = [float(reps.ml_objective(d, 1.0, f, a, ww, mask, mu, 0.5, "paper")) for ww in (w, other)]
    weighted = [float(reps.ml_objective(d, 1.0, f, a, ww, mask, mu, 0.5, "weighted")) for ww in (w, other)]
    assert paper[0] == pytest.approx(paper[1], rel=1e-6)
    assert abs(weighted[0] - weighted[1]) > 1e-2 * abs(weighted[0])


def test_weighted_switch_is_ordinary_weighted_ml_at_beta_one():
    with jax.enable_x64(True):
        f, a, w, mask = ml_batch(seed=7, dtype=jnp.float64)
        d, sigma, mu = jnp.array([2.0, 0.7]), 1.0, jnp.array([0.5, -1.0])
        fn, an, wn, mn = (np.asarray(x).reshape(-1, *x.shape[2:]) for x in (f, a, w, mask))
        c = np.sum(fn**2 * np.asarray(d), axis=1) + sigma**2
        r = an - fn @ np.asarray(mu)
        want = 0.5 * np.sum(mn * wn * (np.log(c) + r**2 / c)) / mn.sum()
        got = reps.ml_objective(d, sigma, f, a, w, mask, mu, 1.0, "weighted")
        assert float(got) == pytest.approx(want, rel=1e-10)


@pytest.mark.slow  # builds a Fig. 3a replay (about 40 s)
def test_float32_kalman_likelihood_follows_float64_on_a_balancing_replay_at_beta_zero():
    # D ~ 4e4 against an action noise of 1, one theta per rollout, the dual's weights:
    # the objective changes by ~1e-2 per step over +-0.3 in log D; without the Joseph
    # form float32 rounding moved it by 13% of that
    from gexplore.config import make_env

    full = load_config(CONFIG_DIR / "fig3a_balance.toml", [])
    cfg, env = full.reps, make_env(full)
    state = reps.make_experiment(cfg, env, num_iterations=1).init(jax.random.PRNGKey(0), {"beta": jnp.float32(0.0)})
    rp = state.replay
    phi = feats.pendulum_rff(state.rff, rp.obs)
    nxt = reps.reset_aware_next_features(feats.pendulum_rff(state.rff, rp.next_obs), state.phi0,
                                         float(env.termination_prob))
    k = phi.shape[-1]
    w = reps.solve_dual(rp.rewards.reshape(-1), phi.reshape(-1, k), nxt.reshape(-1, k), 0.5,
                        rp.mask.reshape(-1)).weights.reshape(rp.rewards.shape)
    data = (reps.policy_feature_fn(cfg, jnp.float32)(rp.obs), rp.actions[..., 0], w, rp.mask)
    d0, shifts = np.array([4e4, 330.0]), np.linspace(-0.3, 0.3, 7)

    def profile(dtype):
        args = [jnp.asarray(x, dtype) for x in data]
        zero = jnp.asarray(0.0, dtype)
        mu = reps.gls_mean(*args, jnp.asarray(d0, dtype), 1.0, zero, jnp.zeros(2, dtype), method="kalman")
        j = [float(reps.ml_objective(jnp.asarray(d0 * np.exp([t, 0.0]), dtype), 1.0, *args, mu, zero,
                                     method="kalman")) for t in shifts]
        return np.asarray(j) - j[3]

    with jax.enable_x64(True):
        want = profile(jnp.float64)
    np.testing.assert_allclose(profile(jnp.float32), want, atol=0.05 * np.abs(want).max())


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_kalman_and_dense_evaluations_of_the_likelihood_agree():
    with jax.enable_x64(True):
        f, a, w, mask = ml_batch(seed=8, dtype=jnp.float64)
        d, mu = jnp.array([3.0, 0.4]), jnp.array([0.3, 0.2])
        for beta in (0.0, 0.3, 1.0):
            for likelihood in ("paper", "weighted"):
                objective = lambda method: jax.value_and_grad(
                    lambda ld: reps.ml_objective(jnp.exp(ld), 1.0, f, a, w, mask, mu, beta, likelihood, method)
                )(jnp.log(d))
                (v1, g1), (v2, g2) = objective("kalman"), objective("dense")
                assert float(v1) == pytest.approx(float(v2), rel=1e-10)
                np.testing.assert_allclose(np.asarray(g1), np.asarray(g2), rtol=1e-8, atol=1e-12)
            gls = [reps.gls_mean(f, a, w, mask, d, 1.0, beta, mu, method=m) for m in ("kalman", "dense")]
            np.testing.assert_allclose(np.asarray(gls[0]), np.asarray(gls[1]), rtol=1e-9)


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_fit_covariance_finds_the_likelihood_maximum():
    f, a, w, mask = ml_batch(m=12, h=10, seed=9)
    mu = reps.gls_mean(f, a, w, mask, jnp.array([1.0, 1.0]), 1.0, 0.5, jnp.zeros(2))
    settings = reps.MLSettings()
    d_star = jax.jit(lambda: reps.fit_covariance(f, a, w, mask, mu, 0.5, jnp.array([1.0, 1.0]), settings))()
    obj = lambda d: float(reps.ml_objective(d, 1.0, f, a, w, mask, mu, 0.5))
    best = obj(d_star)
    for scale in ([1.2, 1.0], [0.8, 1.0], [1.0, 1.2], [1.0, 0.8]):
        assert obj(d_star * jnp.asarray(scale)) > best
    # the fixed-point start (D = 1) was not already optimal
    assert obj(jnp.array([1.0, 1.0])) > best + 1e-3


@jax.jit
def _d_fit_and_lbfgs_reference(f, a, w, mask, beta):
    """(the D fit, the jaxopt L-BFGS fit of the same objective, the objective) at ``beta``:
    one program for every beta."""
    mu = reps.gls_mean(f, a, w, mask, jnp.array([1.0, 1.0]), 1.0, beta, jnp.zeros(2))
    d_star = reps.fit_covariance(f, a, w, mask, mu, beta, jnp.array([1.0, 1.0]), reps.MLSettings())
    obj = lambda log_d: reps.ml_objective(jnp.exp(log_d), 1.0, f, a, w, mask, mu, beta)
    ref = solvers.minimize(obj, jnp.zeros(2), jnp.full(2, -15.0), jnp.full(2, 15.0), 50, 1e-4)
    return d_star, ref, obj(jnp.log(d_star))


# each beta compiles a program of its own; the default run checks 0.5
@pytest.mark.parametrize("beta", [pytest.param(0.0, marks=pytest.mark.slow), 0.5,
                                  pytest.param(1.0, marks=pytest.mark.slow)])
def test_d_fit_reaches_the_objective_of_an_lbfgs_fit_with_a_zoom_line_search(beta):
    # the jaxopt L-BFGS (gexplore.numerics.solvers.minimize) that fitted D before minimize_few
    f, a, w, mask = ml_batch(m=12, h=10, seed=11)
    d_star, ref, value = _d_fit_and_lbfgs_reference(f, a, w, mask, jnp.float32(beta))
    assert bool(ref.converged)
    assert float(value) <= float(ref.value) + 1e-6 * abs(float(ref.value))
    np.testing.assert_allclose(np.log(np.asarray(d_star)), np.asarray(ref.params), atol=1e-2)


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_kalman_and_dense_d_fits_agree():
    f, a, w, mask = ml_batch(m=12, h=10, seed=12)
    mu = reps.gls_mean(f, a, w, mask, jnp.array([1.0, 1.0]), 1.0, 0.3, jnp.zeros(2))
    fits = [reps.fit_covariance(f, a, w, mask, mu, 0.3, jnp.array([1.0, 1.0]), reps.MLSettings(method=m))
            for m in ("kalman", "dense")]
    np.testing.assert_allclose(np.asarray(fits[0]), np.asarray(fits[1]), rtol=2e-3)


@pytest.mark.slow  # four programs of its own (18 s); the default run checks each step of the fit apart
def test_mean_and_covariance_alternation_does_not_decrease_the_likelihood():
    f, a, w, mask = ml_batch(m=12, h=10, seed=10)
    d0, mu0 = jnp.array([1.0, 1.0]), jnp.zeros(2)
    before = float(reps.ml_objective(d0, 1.0, f, a, w, mask, mu0, 0.5))
    after_mean = float(reps.ml_objective(d0, 1.0, f, a, w, mask, reps.gls_mean(f, a, w, mask, d0, 1.0, 0.5, mu0), 0.5))
    fits = [reps.weighted_ml(f, a, w, mask, 0.5, mu0, d0, reps.MLSettings(rounds=r)) for r in (1, 2)]
    objectives = [float(fit.objective) for fit in fits]
    assert before >= after_mean >= objectives[0] - 1e-6 >= objectives[1] - 2e-6


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_padded_steps_do_not_change_the_fit():
    f, a, w, mask = ml_batch(m=5, h=8, seed=11)
    pad = 6
    f2 = jnp.concatenate([f, 50.0 * jnp.ones((5, pad, 2))], axis=1)
    a2 = jnp.concatenate([a, 1e3 * jnp.ones((5, pad))], axis=1)
    w2 = jnp.concatenate([w, 7.0 * jnp.ones((5, pad))], axis=1)
    m2 = jnp.concatenate([mask, jnp.zeros((5, pad))], axis=1)
    d = jnp.array([2.0, 0.5])
    for method in ("kalman", "dense"):
        np.testing.assert_allclose(
            np.asarray(reps.gls_mean(f2, a2, w2, m2, d, 1.0, 0.3, jnp.zeros(2), method=method)),
            np.asarray(reps.gls_mean(f, a, w, mask, d, 1.0, 0.3, jnp.zeros(2), method=method)),
            rtol=1e-5,
        )
        assert float(reps.ml_objective(d, 1.0, f2, a2, w2, m2, jnp.ones(2), 0.3, "paper", method)) == pytest.approx(
            float(reps.ml_objective(d, 1.0, f, a, w, mask, jnp.ones(2), 0.3, "paper", method)), rel=1e-5
        )


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_single_rollout_carrying_all_the_weight_fits_that_rollout():
    f, a, w, mask = ml_batch(m=8, h=10, seed=12)
    only = w * (jnp.arange(8) == 0)[:, None]
    only = only / (jnp.sum(only) / jnp.sum(mask))
    fit = reps.weighted_ml(f, a, only, mask, 0.5, jnp.zeros(2), jnp.array([4.0, 4.0]), reps.MLSettings())
    assert float(fit.ok) == 1.0 and np.all(np.isfinite(np.asarray(fit.d)))
    alone = reps.gls_mean(f[:1], a[:1], only[:1], mask[:1], fit.d, 1.0, 0.5, jnp.zeros(2))
    np.testing.assert_allclose(np.asarray(fit.mean), np.asarray(alone), rtol=1e-4, atol=1e-5)


def test_all_zero_weights_keep_the_current_mean():
    f, a, _, mask = ml_batch(seed=13)
    prior = jnp.array([3.0, -1.0])
    fit = reps.weighted_ml(f, a, jnp.zeros_like(mask), mask, 0.5, prior, jnp.array([4.0, 4.0]), reps.MLSettings())
    assert float(fit.ok) == 1.0
    np.testing.assert_allclose(np.asarray(fit.mean), np.asarray(prior), rtol=1e-6)
    assert np.all(np.isfinite(np.asarray(fit.d)))


# ------------------------------------------------------------------ rollouts and replay


def test_rollout_mask_ends_with_the_terminating_step():
    env = PendulumBalance()
    policy = policies.identity(2, 1)
    ro = jax.jit(lambda k: sample_rollouts(env, k, 2000, policy, 0.5, jnp.zeros(2), jnp.ones(2), 50))(
        jax.random.PRNGKey(15)
    )
    m = np.asarray(ro.mask)
    assert np.all(np.diff(m, axis=1) <= 0) and np.all(m[:, 0] == 1)  # a prefix of valid steps
    lengths = m.sum(axis=1)
    # geometric lengths with p = 0.1, capped at 50: mean (1 - 0.9^50) / 0.1 = 9.95, sd ~9.4
    assert abs(lengths.mean() - (1 - 0.9**50) / 0.1) < 5 * 9.4 / math.sqrt(2000)
    # consecutive valid steps chain: the next state of step t is the state of step t+1
    both = (m[:, 1:] * m[:, :-1]) > 0
    np.testing.assert_array_equal(np.asarray(ro.next_obs)[:, :-1][both], np.asarray(ro.obs)[:, 1:][both])


def test_replay_push_drops_the_oldest_and_appends_the_newest():
    def batch(values):
        v = jnp.asarray(values, jnp.float32)[:, None]
        ones = jnp.ones((len(values), 3))
        obs = v[..., None] * jnp.ones((1, 3, 2))
        return rollout.Rollouts(obs=obs, next_obs=obs, features=None, actions=(v * ones)[..., None],
                             applied=(v * ones)[..., None], rewards=v * ones, mask=ones, thetas=None)

    replay = batch([0, 1, 2, 3, 4, 5])
    replay = rollout.replay_push(replay, batch([6, 7]))
    replay = rollout.replay_push(replay, batch([8, 9]))
    np.testing.assert_array_equal(np.asarray(replay.rewards[:, 0]), [4, 5, 6, 7, 8, 9])
    np.testing.assert_array_equal(np.asarray(replay.obs[:, 0, 0]), [4, 5, 6, 7, 8, 9])


# ------------------------------------------------------------------ config


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"epsilon": 0.0}, "epsilon"),
        ({"d_form": "full"}, "d_form"),
        ({"new_rollouts": 61}, "new_rollouts"),
        ({"likelihood": "robust"}, "likelihood"),
        ({"sigma_scale": -1.0}, "sigma_scale"),
        ({"horizon": 1}, "horizon"),
    ],
)
def test_config_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"reps\.{field}"):
        reps.balancing_config(**kwargs).validate()


def test_the_pendulum_sizes_check_names_the_field():
    with pytest.raises(ValueError, match=r"reps\.d_init"):
        reps.check_pendulum_sizes(reps.balancing_config(d_init=(1.0, 2.0, 3.0)))
    with pytest.raises(ValueError, match=r"reps\.bandwidths"):
        reps.check_pendulum_sizes(reps.balancing_config(bandwidths=(0.35, 6.5)))


def test_swing_up_preset_follows_the_paper():
    cfg = reps.swing_up_config()
    cfg.validate()
    assert (cfg.initial_rollouts, cfg.new_rollouts, cfg.policy_dim) == (75, 25, 63)
    assert cfg.d_form == "spherical" and cfg.sigma_scale == 0.05


@pytest.mark.parametrize(
    "name, task, delay, rollouts",
    [("fig3a_balance", "pendulum_balance", False, (60, 20, 50)),
     ("fig3b_balance_delay", "pendulum_balance", True, (60, 20, 50)),
     ("fig4_swingup", "pendulum_swingup", None, (75, 25, 200))],
)
def test_pendulum_configs_hold_the_papers_settings(name, task, delay, rollouts):
    cfg = load_config(CONFIG_DIR / f"{name}.toml")
    assert (cfg.task, cfg.learner, cfg.trials) == (task, "reps", 10)
    assert {0.0, 0.1, 0.3, 0.5, 0.7, 1.0} <= set(cfg.beta)
    assert (cfg.reps.initial_rollouts, cfg.reps.new_rollouts, cfg.reps.horizon) == rollouts
    assert cfg.reps.epsilon == 0.5 and cfg.env.backend == "analytic"
    if delay is not None:
        assert cfg.env.delay is delay
    assert load_config(CONFIG_DIR / f"{name}.toml", ["env.backend=mjx"]).env.backend == "mjx"


def test_unknown_backend_is_refused_naming_the_field():
    with pytest.raises(ConfigError, match="env.backend"):
        load_config(CONFIG_DIR / "fig3a_balance.toml", ["env.backend=warp"])


# ------------------------------------------------------------------ the learner


ITERATIONS = 12
BETAS = (0.0, 0.5, 1.0)
SEEDS = 3
# the control cells of the same program: beta = 1/2 with the KL bound at 1e-6, one per seed
CONTROL_EPSILON = 1e-6


@pytest.fixture(scope="module")
def balancing_runs(full_optimisation):
    """One XLA program: balancing REPS (Fig. 3a's settings) for 3 betas x 3 seeds x 12
    iterations at epsilon = 0.5, and per seed one control cell at beta = 1/2 whose KL
    bound is 1e-6 (epsilon traced, so both are one program). Returns (runs, controls),
    their metrics (SEEDS, len(BETAS), ITERATIONS, ...) and (SEEDS, 1, ITERATIONS, ...)."""
    cfg = reps.balancing_config()
    exp = reps.make_experiment(cfg, PendulumBalance(), ITERATIONS)
    betas = jnp.concatenate([jnp.tile(jnp.asarray(BETAS), SEEDS), jnp.full(SEEDS, 0.5)])
    epsilon = jnp.concatenate([jnp.full(SEEDS * len(BETAS), cfg.epsilon), jnp.full(SEEDS, CONTROL_EPSILON)])
    seed_keys = jax.random.split(jax.random.PRNGKey(16), SEEDS)
    keys = jnp.concatenate([jnp.repeat(seed_keys, len(BETAS), axis=0), seed_keys])
    # 12 x 12 cell-iterations: a program whose run outweighs its compile, compiled at
    # XLA's full optimisation (conftest.py turns most of it off for the other tests)
    with full_optimisation():
        metrics = jax.jit(jax.vmap(partial(run_trial, exp)))(keys, {"beta": betas, "epsilon": epsilon})
    n = SEEDS * len(BETAS)
    runs = {k: np.asarray(v)[:n].reshape(SEEDS, len(BETAS), ITERATIONS, *v.shape[2:]) for k, v in metrics.items()}
    controls = {k: np.asarray(v)[n:].reshape(SEEDS, 1, ITERATIONS, *v.shape[2:]) for k, v in metrics.items()}
    return runs, controls


@pytest.mark.slow  # the balancing_runs fixture compiles and runs a 12-cell Fig. 3a program (about 40 s)
def test_reps_iterations_run_under_jit_and_vmap_over_beta(balancing_runs):
    m, _ = balancing_runs
    assert m["reward"].shape == (SEEDS, len(BETAS), ITERATIONS)
    assert m["policy_mean"].shape == (SEEDS, len(BETAS), ITERATIONS, 2)
    for name in ("reward", "kl", "eta", "rms_action_diff", "policy_mean", "policy_var", "ml_objective"):
        assert np.all(np.isfinite(m[name])), name
    assert np.all(m["ml_ok"] == 1.0)
    np.testing.assert_allclose(m["kl"], 0.5, atol=1e-3)


def _balancing_gain(metrics, b: int) -> tuple[float, float]:
    """(initial reward, final reward) per step at beta index ``b``, means over seeds."""
    return float(metrics["initial_reward"][:, b, 0].mean()), float(metrics["reward"][:, b, -2:].mean())


@pytest.mark.slow  # the balancing_runs fixture compiles and runs a 12-cell Fig. 3a program (about 40 s)
def test_balancing_improves_at_beta_one_half(balancing_runs):
    initial, final = _balancing_gain(balancing_runs[0], BETAS.index(0.5))
    # the initial policy (mu = 0, D = diag(120^2, 9^2)) earns about -4 per step; a third
    # of that cost removed after eleven updates is far outside seed noise (~0.5)
    assert final > initial + abs(initial) / 3


@pytest.mark.slow  # the balancing_runs fixture compiles and runs a 12-cell Fig. 3a program (about 40 s)
def test_the_balancing_margin_is_missed_by_updates_that_barely_move(balancing_runs):
    # the same runs with the KL bound at 1e-6: each update stays at the old policy
    initial, final = _balancing_gain(balancing_runs[1], 0)
    assert not final > initial + abs(initial) / 3


@pytest.mark.slow
def test_swing_up_iterations_stay_finite_and_fit_at_every_beta():
    # the RBF features that the data barely reach make the GLS normal matrix
    # ill-conditioned; the fit must stay finite (ml_ok) in float32, beta = 1 included
    from gexplore.envs.pendulum import PendulumSwingUp

    exp = reps.make_experiment(reps.swing_up_config(), PendulumSwingUp(), 2)
    betas = jnp.asarray([0.3, 1.0])
    keys = jax.random.split(jax.random.PRNGKey(17), 2)
    metrics = jax.jit(jax.vmap(partial(run_trial, exp)))(keys, {"beta": betas})
    for value in metrics.values():
        assert np.all(np.isfinite(np.asarray(value)))
    np.testing.assert_array_equal(np.asarray(metrics["ml_ok"]), 1.0)



def test_a_reps_run_counts_its_initial_replay_in_the_env_steps():
    cfg = load_config(CONFIG_DIR / "fig3a_balance.toml",
                      ["trials=2", "iterations=2", "beta=[0.0, 0.3]", "reps.initial_rollouts=6", "reps.new_rollouts=3",
                       "reps.horizon=10", "reps.num_features=10", "reps.reset_samples=20", "figures=[]"])
    _, summary = sweep.run(cfg, progress=False)
    assert summary["env_steps"] == 2 * 2 * (6 * 10 + 2 * 3 * 10)   # cells x (initial replay + iterations)


def test_the_env_steps_count_the_initial_replay_a_pendulums_init_draws():
    cfg = load_config(CONFIG_DIR / "fig3a_balance.toml")
    exp = reps.make_experiment(cfg, env=PendulumBalance())
    assert (exp.warmup, exp.init_env_steps) == (0, 60 * 50)
    assert env_steps_budget(cfg, exp) == (60 * 50, 20 * 50)
