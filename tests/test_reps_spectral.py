"""The eigenbasis form of the ML fit (gexplore.reps.spectral, ``method = "spectral"``):
the same likelihood, GLS mean and D fit as the dense Cholesky form for D = lambda I,
picked by ``method = "auto"`` where it applies, refused where it does not."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import reps
from gexplore.reps import mlfit
from gexplore.processes.base import Bound
from gexplore.processes.smooth_chain import SMOOTH_CHAIN, SmoothChainParams

PROCESSES = [0.0, 0.3, 1.0, Bound(SMOOTH_CHAIN, SmoothChainParams(0.3))]


def spherical_batch(m=5, h=9, d=12, seed=0, dtype=jnp.float32):
    """Rollouts of a 12-feature policy with random lengths; padded steps hold garbage."""
    keys = jax.random.split(jax.random.PRNGKey(seed), 4)
    features = jax.random.normal(keys[0], (m, h, d), dtype) / np.sqrt(d)
    actions = 2.0 * jax.random.normal(keys[1], (m, h), dtype) + features @ jnp.linspace(-1.0, 1.0, d, dtype=dtype)
    weights = jax.random.uniform(keys[2], (m, h), dtype, 0.1, 3.0)
    lengths = jax.random.randint(keys[3], (m,), 1, h + 1).at[0].set(h)
    mask = (jnp.arange(h)[None, :] < lengths[:, None]).astype(dtype)
    padded = mask[..., None] == 0
    return (jnp.where(padded, 50.0, features), jnp.where(mask > 0, actions, 1e3), jnp.where(mask > 0, weights, 7.0),
            mask)


def _process(beta, dtype):
    if isinstance(beta, Bound):
        return Bound(beta.process, SmoothChainParams(jnp.asarray(beta.params.beta, dtype)))
    return beta


@functools.partial(jax.jit, static_argnames="method")
def _objective_and_gradient(ll, f, a, w, mask, mu, process, method):
    """The paper's objective at D = exp(ll) I, sigma = 0.05 exp(ll), and its ll-derivative."""
    return jax.value_and_grad(lambda x: mlfit.ml_objective(jnp.full(f.shape[-1], jnp.exp(x)), 0.05 * jnp.exp(x), f, a,
                                                           w, mask, mu, process, "paper", method))(ll)


@pytest.mark.parametrize("beta", PROCESSES)
def test_spectral_objective_and_its_gradient_equal_the_dense_form(beta):
    with jax.enable_x64(True):
        f, a, w, mask = spherical_batch(dtype=jnp.float64)
        process = _process(beta, jnp.float64)
        mu = jnp.linspace(0.5, -0.5, f.shape[-1])
        for lam in (0.05, 1.0, 20.0):
            ll = jnp.log(lam)
            (v1, g1), (v2, g2) = (_objective_and_gradient(ll, f, a, w, mask, mu, process, m) for m in ("spectral", "dense"))
            assert float(v1) == pytest.approx(float(v2), rel=1e-9)
            assert float(g1) == pytest.approx(float(g2), rel=1e-7, abs=1e-10)


@pytest.mark.parametrize("beta", PROCESSES)
def test_spectral_gls_mean_equals_the_dense_gls_mean(beta):
    with jax.enable_x64(True):
        f, a, w, mask = spherical_batch(seed=1, dtype=jnp.float64)
        process = _process(beta, jnp.float64)
        d = jnp.full(f.shape[-1], 0.8)
        prior = jnp.zeros(f.shape[-1])
        means = [mlfit.gls_mean(f, a, w, mask, d, 0.04, process, prior, method=m) for m in ("spectral", "dense")]
        np.testing.assert_allclose(np.asarray(means[0]), np.asarray(means[1]), rtol=1e-8, atol=1e-10)


def test_auto_method_picks_the_eigenbasis_for_a_spherical_d_and_the_papers_likelihood():
    spherical = reps.MLSettings(d_form="spherical", sigma_scale=0.05)
    assert mlfit.ml_method(spherical, 12, 0.3) == "spectral"
    assert mlfit.ml_method(spherical, 12, Bound(SMOOTH_CHAIN, SmoothChainParams(0.3))) == "spectral"
    assert mlfit.ml_method(spherical, 2, 0.3) == "kalman"
    assert mlfit.ml_method(spherical._replace(likelihood="weighted"), 12, 0.3) == "dense"
    assert mlfit.ml_method(reps.MLSettings(d_form="diag"), 12, 0.3) == "dense"


def test_weighted_ml_in_the_eigenbasis_matches_the_dense_fit():
    f, a, w, mask = spherical_batch(m=8, seed=2)
    settings = reps.MLSettings(d_form="spherical", sigma_scale=0.05, rounds=2)
    mean0, d0 = jnp.zeros(f.shape[-1]), jnp.full(f.shape[-1], 0.5)
    fits = [jax.jit(lambda m=m: reps.weighted_ml(f, a, w, mask, 0.3, mean0, d0, settings._replace(method=m)))()
            for m in ("auto", "dense")]
    assert float(fits[0].ok) == 1.0 and float(fits[0].converged) == 1.0
    np.testing.assert_allclose(np.asarray(fits[0].d), np.asarray(fits[1].d), rtol=1e-3)
    np.testing.assert_allclose(np.asarray(fits[0].mean), np.asarray(fits[1].mean), rtol=1e-3, atol=1e-4)
    assert float(fits[0].objective) == pytest.approx(float(fits[1].objective), rel=1e-4)
    assert float(fits[0].d[0]) != pytest.approx(0.5, rel=1e-2)   # the fit moved lambda


def test_spectral_method_is_refused_for_a_diagonal_d():
    with pytest.raises(ValueError, match="method 'spectral' needs d_form = 'spherical'"):
        mlfit.ml_method(reps.MLSettings(d_form="diag", method="spectral"), 12, 0.3)


@pytest.mark.parametrize("kwargs", [{"d_form": "diag"}, {"likelihood": "weighted", "d_form": "spherical"},
                                    {"fit_beta": True, "d_form": "spherical"}])
def test_config_refuses_the_spectral_method_where_it_does_not_apply(kwargs):
    with pytest.raises(ValueError, match=r"reps\.method"):
        reps.swing_up_config(method="spectral", **kwargs).validate()


def test_spectral_objective_refuses_the_weighted_likelihood():
    f, a, w, mask = spherical_batch()
    with pytest.raises(ValueError, match="evaluates likelihood 'paper' only"):
        mlfit.ml_objective(jnp.ones(f.shape[-1]), 0.05, f, a, w, mask, jnp.zeros(f.shape[-1]), 0.3, "weighted",
                           "spectral")
