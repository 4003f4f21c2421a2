"""Random Fourier features (Eq. 19), the swing-up RBF grid and one-hot products."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gexplore  # noqa: F401
from gexplore.core import features as feats


def gaussian_kernel(z1, z2, bandwidths):
    d = (z1[:, None, :] - z2[None, :, :]) / jnp.asarray(bandwidths)
    return jnp.exp(-0.5 * jnp.sum(d * d, axis=-1))


def test_rff_inner_products_approximate_the_gaussian_kernel():
    bw = (0.35, 0.35, 6.5)
    params = feats.init_rff(jax.random.PRNGKey(0), 20000, bw)
    s = jax.random.normal(jax.random.PRNGKey(1), (40, 2)) * jnp.array([0.4, 2.0])
    z = feats.angle_embedding(s)
    phi = feats.rff(params, z)
    approx, exact = phi @ phi.T, gaussian_kernel(z, z, bw)
    # each entry is a mean of k terms of variance <= 1, so its standard error is
    # <= 1/sqrt(k) = 0.007; 0.04 is over 5 standard errors for the worst of 1600 entries
    assert float(jnp.max(jnp.abs(approx - exact))) < 0.04
    assert float(jnp.min(exact)) < 0.2  # the test states span near and far pairs


def test_rff_uses_the_sqrt_2_over_k_scale_the_paper_prints_as_50_to_the_minus_half():
    params = feats.init_rff(jax.random.PRNGKey(2), 100, feats.PENDULUM_RFF_BANDWIDTHS)
    phi = feats.pendulum_rff(params, jnp.array([[0.1, 0.3], [2.0, -1.0]]))
    assert phi.shape == (2, 100)
    assert float(jnp.max(jnp.abs(phi))) <= 50 ** -0.5 + 1e-7
    assert float(jnp.max(jnp.abs(phi))) > 0.9 * 50 ** -0.5


def test_rff_frequencies_have_the_inverse_bandwidth_spread():
    bw = (0.35, 0.35, 6.5)
    params = feats.init_rff(jax.random.PRNGKey(3), 50000, bw)
    np.testing.assert_allclose(np.asarray(params.omega.std(axis=1)), 1.0 / np.array(bw), rtol=0.02)
    assert float(params.phase.min()) >= 0.0 and float(params.phase.max()) < 2 * math.pi


def test_rff_draw_is_a_function_of_the_key():
    a = feats.init_rff(jax.random.PRNGKey(4), 10, (1.0, 2.0))
    b = feats.init_rff(jax.random.PRNGKey(4), 10, (1.0, 2.0))
    c = feats.init_rff(jax.random.PRNGKey(5), 10, (1.0, 2.0))
    np.testing.assert_array_equal(np.asarray(a.omega), np.asarray(b.omega))
    assert not np.allclose(np.asarray(a.omega), np.asarray(c.omega))


def test_pendulum_value_features_are_periodic_in_the_angle():
    params = feats.init_rff(jax.random.PRNGKey(6), 100, feats.PENDULUM_RFF_BANDWIDTHS)
    s = jnp.array([[0.3, 1.0], [-2.0, 0.5]])
    shifted = s.at[:, 0].add(2 * math.pi)
    np.testing.assert_allclose(
        np.asarray(feats.pendulum_rff(params, s)), np.asarray(feats.pendulum_rff(params, shifted)), atol=2e-5
    )


def test_rff_rejects_inputs_of_the_wrong_dimension():
    params = feats.init_rff(jax.random.PRNGKey(7), 10, (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="3"):
        feats.rff(params, jnp.zeros((4, 2)))


def test_swing_up_rbf_grid_has_9_by_7_centres_on_the_documented_ranges():
    grid = feats.rbf_grid()
    assert grid.centers.shape == (63, 2)
    np.testing.assert_allclose(np.unique(np.asarray(grid.centers[:, 0])), np.linspace(-0.5 * math.pi, 1.5 * math.pi, 9), rtol=1e-6)
    np.testing.assert_allclose(np.unique(np.asarray(grid.centers[:, 1])), np.linspace(-9.0, 9.0, 7), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(grid.bandwidths), [0.35, 6.5])


def test_rbf_features_are_one_at_their_centre_and_follow_the_bandwidths():
    grid = feats.rbf_grid()
    centre = grid.centers[20]
    f = feats.rbf(grid, centre)
    assert f.shape == (63,) and float(f[20]) == pytest.approx(1.0)
    off = feats.rbf(grid, centre + jnp.array([0.35, 6.5]))
    assert float(off[20]) == pytest.approx(math.exp(-1.0), rel=1e-5)
    assert feats.rbf(grid, jnp.zeros((5, 3, 2))).shape == (5, 3, 63)


def test_one_hot_product_places_the_features_in_the_goal_block():
    phi = jnp.array([[1.0, 2.0], [3.0, 4.0]])
    out = feats.one_hot_product(phi, jnp.array([2, 0]), 3)
    np.testing.assert_array_equal(np.asarray(out), [[0, 0, 0, 0, 1, 2], [3, 4, 0, 0, 0, 0]])
