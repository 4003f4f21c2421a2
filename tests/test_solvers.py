"""The few-parameter minimiser behind the D fit (gexplore.numerics.solvers.minimize_few)."""

import jax
import jax.numpy as jnp
import numpy as np

from gexplore.numerics import solvers

INF = jnp.full(2, jnp.inf)


def scaled_quadratic(x, centre, scale):
    return jnp.sum(scale * (x - centre) ** 2)


def test_minimize_few_finds_the_minima_of_a_vmapped_batch_of_badly_scaled_quadratics():
    centres = jnp.array([[1.0, -2.0], [3.0, 0.5], [-1.0, 4.0]])
    scales = jnp.array([[1.0, 1e-3], [1e2, 1.0], [1e-2, 10.0]])
    solve = jax.vmap(lambda c, s: solvers.minimize_few(lambda x: scaled_quadratic(x, c, s), jnp.zeros(2), -INF, INF,
                                                      50, 1e-6))
    out = jax.jit(solve)(centres, scales)
    assert bool(jnp.all(out.converged))
    np.testing.assert_allclose(np.asarray(out.params), np.asarray(centres), atol=1e-3)


def test_forward_and_reverse_mode_gradients_give_the_same_solution():
    fun = lambda x: jnp.sum(jnp.exp(x) - x * jnp.array([2.0, 0.5]))      # minimum at log(2), log(0.5)
    fwd = solvers.minimize_few(fun, jnp.zeros(2), -INF, INF, 50, 1e-6, forward_mode=True)
    rev = solvers.minimize_few(fun, jnp.zeros(2), -INF, INF, 50, 1e-6, forward_mode=False)
    np.testing.assert_allclose(np.asarray(fwd.params), np.log([2.0, 0.5]), atol=1e-4)
    np.testing.assert_allclose(np.asarray(fwd.params), np.asarray(rev.params), atol=1e-5)


def test_a_bound_holds_a_coordinate_that_the_objective_drives_outwards():
    fun = lambda x: jnp.sum((x - jnp.array([5.0, 0.5])) ** 2)
    out = solvers.minimize_few(fun, jnp.zeros(2), jnp.full(2, -1.0), jnp.full(2, 1.0), 50, 1e-6)
    np.testing.assert_allclose(np.asarray(out.params), [1.0, 0.5], atol=1e-5)
    assert bool(out.converged)                       # the held coordinate's gradient does not count


@jax.custom_jvp
def _square_with_biased_slope(x):
    return jnp.sum(x**2)


@_square_with_biased_slope.defjvp
def _biased_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    return jnp.sum(x**2), jnp.vdot(2.0 * x + 0.01, t)


def test_a_gradient_that_disagrees_with_the_values_stops_early_and_is_reported_unconverged():
    # as rounding does to the D likelihood at beta = 0 in float32: at the values' minimum
    # the gradient is 0.01, and no step along it decreases the values
    out = solvers.minimize_few(_square_with_biased_slope, jnp.zeros(2), -INF, INF, 50, 1e-6)
    assert not bool(out.converged)
    assert int(out.evaluations) <= 12 and float(out.value) == 0.0
