"""The contract every exploration process meets, and the one sampler of a path.

A process is an :class:`ExplorationScheme`: a NamedTuple of two pure functions in the
manner of optax's ``GradientTransformation``, ``init(key, params, mean, scale_tril) ->
state`` and ``step(key, state, params, mean, scale_tril) -> state``, over an explicit
state pytree whose ``theta`` (d,) holds the parameters in force (and ``noise`` the
additive action noise, for action-space processes). :func:`sample_scheme` draws a
whole episode's path; :class:`PathDriver` generates one inside a rollout's time loop.
Concrete parameter values outside their range are an error (:func:`check_range`,
:func:`check_beta`), never clipped.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

class ExplorationScheme(NamedTuple):
    """An exploration process with an optax-like pair of pure functions.

    ``init(key, beta, mean, scale_tril) -> state`` draws the state of step 0;
    ``step(key, state, beta, mean, scale_tril) -> state`` draws step t+1 given step t.
    ``mean`` is (dim,); ``scale_tril`` (dim, dim) is the lower Cholesky factor L of the
    parameter covariance Sigma = L L^T (or (dim,), the square roots of a diagonal
    Sigma), factorised once by the caller (:func:`sample_scheme`) so that no
    factorisation runs inside the time loop. For the beta chain ``beta`` is the
    scalar coherence in [0, 1]; for the other schemes this argument holds the scheme's
    parameter NamedTuple (e.g. :class:`PiecewiseParams`). Every state has ``theta``
    (dim,), the parameters in force at that step; action-space schemes also carry
    ``noise``, added to the action: a_t = f(s_t)^T theta_t + noise_t. The noise has the
    shape of the scheme's ``noise_std``: () for one action, (A,) for A actions with
    independent noise per action (pass ``noise_std`` broadcast to (A,)).
    """

    init: Callable
    step: Callable


def check_beta(beta, name: str = "beta") -> None:
    """Raises ``ValueError`` naming ``name`` if a concrete beta lies outside [0, 1].

    Traced values cannot be inspected and pass through; the sweep validates its grid
    before tracing.
    """
    try:
        values = np.asarray(beta, dtype=float)
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return
    if not np.all(np.isfinite(values)) or np.any(values < 0.0) or np.any(values > 1.0):
        raise ValueError(f"{name} must lie in [0, 1] (coherence of Eq. 5), got {values.tolist()}")


def times_factor(scale_tril: jax.Array, eps: jax.Array) -> jax.Array:
    """L eps for a (d, d) factor, or diag(L) * eps for its (d,) diagonal."""
    return scale_tril * eps if scale_tril.ndim == 1 else scale_tril @ eps


def action_offset(state) -> jax.Array | None:
    """The additive action noise ``state.noise`` () of a state, or None for a purely
    parameter-space state (:class:`ChainState`, :class:`PiecewiseState`)."""
    return getattr(state, "noise", None)


def noise_or_zero(state, dtype) -> jax.Array:
    noise = action_offset(state)
    return jnp.zeros((), dtype) if noise is None else jnp.asarray(noise, dtype)


def concrete(value) -> np.ndarray | None:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def check_range(value, name: str, low: float, high: float = np.inf, *, low_open: bool = False,
                high_open: bool = False, integer: bool = False) -> None:
    """Raises ``ValueError`` naming ``name`` and the allowed range if a concrete value
    is not finite or lies outside it (traced values pass through, as in
    :func:`check_beta`); nothing is clipped."""
    values = concrete(value)
    if values is None:
        return
    ok = np.isfinite(values)
    ok &= (values > low) if low_open else (values >= low)
    ok &= (values < high) if high_open else (values <= high)
    if integer:
        ok &= np.floor(values) == values
    if not np.all(ok):
        left = "(" if low_open else "["
        right = ")" if high_open or high == np.inf else "]"
        kind = "an integer in " if integer else "in "
        raise ValueError(f"{name} must be {kind}{left}{low:g}, {high:g}{right}, got {values.tolist()}")



class PathDriver(NamedTuple):
    """An exploration path generated inside a time loop from per-step inputs.

    ``init``: the carry before step 0; ``step(carry, x) -> (carry, theta (d,), noise)``
    gives step t's parameters and additive action noise from the carry and ``xs[t]``;
    ``xs``: the per-step inputs (leading axis T). :func:`gexplore.core.rollout.rollout`
    runs it in its own time loop (its ``path`` argument).
    """

    init: object
    step: Callable
    xs: object


def sample_scheme(
    key: jax.Array, scheme: ExplorationScheme, params, mean: jax.Array, cov: jax.Array | None, num_steps: int, *,
    scale_tril: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """The one sampler of an exploration path: (thetas (T, d), noise (T, ...)).

    Row t holds theta_t and the additive action noise n_t (zeros for parameter-space
    schemes; shape (T,) + the shape of the scheme's ``noise_std``, so (T,) for one
    action). ``cov`` (d, d) is Sigma (factorised here), or None when ``scale_tril`` is
    given: its (d, d) lower Cholesky factor, or (d,) the square roots of a diagonal
    Sigma (the REPS policies' D). Keys: ``init_key, step_key = split(key)``; step t
    uses ``split(step_key, T)[t]``. :func:`gexplore.core.rollout.rollout` draws the episode's
    path with this function before its time loop.
    """
    mean = jnp.asarray(mean)
    chex.assert_rank(mean, 1)
    if scale_tril is None:
        cov = jnp.asarray(cov, mean.dtype)
        chex.assert_shape(cov, (mean.shape[0], mean.shape[0]))
        scale_tril = jnp.linalg.cholesky(cov)
    scale_tril = jnp.asarray(scale_tril, mean.dtype)
    init_key, step_key = jax.random.split(key)
    state = scheme.init(init_key, params, mean, scale_tril)

    def body(state, k):
        return scheme.step(k, state, params, mean, scale_tril), (state.theta, noise_or_zero(state, mean.dtype))

    _, (thetas, noise) = jax.lax.scan(body, state, jax.random.split(step_key, num_steps))
    return thetas, noise

