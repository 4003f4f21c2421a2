"""The NumPy reference of Fig. 1a (benchmarks/numpy_fig1a.py) against gexplore.

JAX stays in its default float32 mode here (``jax_enable_x64`` is global, so it is not
switched on); inputs to both implementations are built in float32, which NumPy casts
to float64 exactly, so any difference comes from JAX's float32 arithmetic alone.
"""

from __future__ import annotations

import importlib

import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import pg
from gexplore.processes import chain as chain_process

@pytest.fixture(scope="module")
def ref():
    return importlib.import_module("benchmarks.numpy_fig1a")


def _episode(seed: int, T: int = 12):
    """A small random episode in float32: features S (T, 2), actions a (T,), mean mu (2,)."""
    rng = np.random.default_rng(seed)
    S = rng.normal(size=(T, 2)).astype(np.float32)
    mu = rng.normal(size=2).astype(np.float32)
    thetas = (mu + rng.normal(size=(T, 2))).astype(np.float32)
    a = np.sum(S * thetas, axis=-1).astype(np.float32)
    return S, a, mu, thetas


@pytest.mark.parametrize("beta", [0.1, 0.5, 1.0])
def test_prefix_scores_match_gexplore(ref, beta):
    S, a, mu, _ = _episode(seed=int(beta * 10))
    T = S.shape[0]
    g = ref.prefix_scores_cholesky(S, a, mu, beta)
    args = (jnp.asarray(S), jnp.asarray(a), jnp.asarray(mu), jnp.eye(2, dtype=jnp.float32), jnp.float32(beta))
    chol = np.asarray(chain_process.prefix_scores_cholesky(*args), dtype=np.float64)
    kalman = np.asarray(chain_process.prefix_scores_kalman(*args), dtype=np.float64)

    # Tolerance: the float32 Cholesky factorisation and triangular solves (or the
    # Kalman recursion, an equivalent sequential factorisation) are backward stable,
    # so the relative forward error of z and G is at most of order T * kappa(L) * u,
    # with u = float32 unit roundoff and kappa(L) = sqrt(kappa(Sigma)). A factor 4 on
    # that bound leaves room for the extra rounding of the products z_j G_j; for this
    # episode it is ~1e-4 of max|g|, while observed differences are ~1e-7 and any
    # error in the formula would give O(1) relative differences.
    sigma = (S.astype(np.float64) @ S.T.astype(np.float64)) * ref.correlation_matrix(beta, T)
    kappa = np.linalg.cond(sigma)
    assert kappa < 1e4, "test episode too ill-conditioned for a float32 comparison"
    tol = 4.0 * T * np.sqrt(kappa) * np.finfo(np.float32).eps * np.max(np.abs(g))
    np.testing.assert_allclose(chol, g, rtol=0, atol=tol)
    np.testing.assert_allclose(kalman, g, rtol=0, atol=tol)


@pytest.mark.parametrize("beta", [0.1, 0.5, 1.0])
def test_prefix_scores_are_prefix_likelihood_gradients(ref, beta):
    # sum_{j<=t} g_j = grad_mu log N(a_{0..t}; S_{0..t} mu, Sigma_{0..t}), whose closed
    # form is S_{0..t}^T Sigma_{0..t}^{-1} (a_{0..t} - S_{0..t} mu); float64 throughout.
    S, a, mu, _ = _episode(seed=100 + int(beta * 10))
    S, a, mu = S.astype(np.float64), a.astype(np.float64), mu.astype(np.float64)
    T = S.shape[0]
    cum = np.cumsum(ref.prefix_scores_cholesky(S, a, mu, beta), axis=0)
    sigma = (S @ S.T) * ref.correlation_matrix(beta, T)
    for t in range(T):
        n = t + 1
        expected = S[:n].T @ np.linalg.solve(sigma[:n, :n], a[:n] - S[:n] @ mu)
        np.testing.assert_allclose(cum[t], expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("beta", [0.0, 0.3, 1.0])
def test_parameter_scores_match_gexplore(ref, beta):
    _, _, mu, thetas = _episode(seed=7)
    g = ref.prefix_scores_parameter(thetas, mu, beta)
    jax_g = chain_process.prefix_scores_parameter(jnp.asarray(thetas), jnp.asarray(mu), jnp.eye(2, dtype=jnp.float32),
                                       jnp.float32(beta))
    # A few float32 roundings of O(1) numbers: 1e-5 absolute is ~100 ulps.
    np.testing.assert_allclose(np.asarray(jax_g, dtype=np.float64), g, rtol=0, atol=1e-5)


def test_small_grid_agrees_with_gexplore(ref):
    from gexplore.config import make_config
    from gexplore.sweep import run

    trials, iterations = 8, 5
    numpy_reward = ref.run_grid([0.5], [0.03], trials, iterations=iterations, seed=0)
    results, _ = run(make_config(trials=trials, iterations=iterations, beta=[0.5], alpha=[0.03], figures=[]),
                     progress=False)
    jax_reward = np.asarray(results["reward"].values, dtype=np.float64)
    assert numpy_reward.shape == jax_reward.shape == (1, 1, trials, iterations)
    assert np.all(np.isfinite(numpy_reward))

    # The random streams differ, so compare the mean final reward over trials
    # statistically: the difference of two independent means must lie within 4
    # combined standard errors.
    final_np = numpy_reward[0, 0, :, -1]
    final_jax = jax_reward[0, 0, :, -1]
    se = np.sqrt(final_np.var(ddof=1) / trials + final_jax.var(ddof=1) / trials)
    diff = final_np.mean() - final_jax.mean()
    assert abs(diff) <= 4.0 * se, (
        f"numpy {final_np.mean():.4f} vs gexplore {final_jax.mean():.4f}: |diff| {abs(diff):.4f} > 4 SE {4 * se:.4f}")


@pytest.mark.parametrize("beta", [0.1, 0.5, 1.0])
def test_kalman_scores_equal_cholesky_scores(ref, beta):
    # The vectorised mode's Kalman filter against the loop mode's Cholesky form, float64.
    S, a, mu, _ = (x.astype(np.float64) for x in _episode(seed=200 + int(beta * 10)))
    np.testing.assert_allclose(ref.kalman_scores(S, a, mu, beta), ref.prefix_scores_cholesky(S, a, mu, beta),
                               rtol=1e-9, atol=1e-9)


def test_vectorised_grid_gives_the_loop_grids_numbers_on_the_same_draws(ref):
    # Both modes draw the same normals per trial; the Kalman and Cholesky forms of the
    # scores differ by float64 rounding only, so the reward curves agree to ~1e-13.
    betas, alphas = (0.5, 0.0, 1.0, 0.1), (0.03, 0.003)
    loop = ref.run_grid(betas, alphas, trials=2, iterations=3, seed=3)
    vectorised = ref.run_grid_vectorised(betas, alphas, trials=2, iterations=3, seed=3)
    assert vectorised.shape == loop.shape == (4, 2, 2, 3)
    np.testing.assert_allclose(vectorised, loop, rtol=1e-9, atol=1e-9)
    assert not np.allclose(loop[:, 0], loop[:, 1]), "the step sizes should change the curves"
