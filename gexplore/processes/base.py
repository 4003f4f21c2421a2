"""The contract every exploration process meets, and the one sampler of a path.

A process is a :class:`Process`: one self-contained value of pure functions, in the
manner of optax's ``GradientTransformation``, that says everything the learners need
of it: its parameter fields (:class:`ParamField`: range, doc; all traced), how to
build its parameter pytree, its sampler, its temporal correlation, the PG's prefix
scores of its likelihood, and, where it has them, its parameter-path density, a
sampler from given normals, scores computed inside the rollout's loop and the REPS
fit's Kalman whitening. :mod:`gexplore.processes.table` maps names to processes.

The sampler is an :class:`ExplorationScheme`, ``init(key, params, mean, scale_tril)
-> state`` and ``step(key, state, params, mean, scale_tril) -> state``, over an
explicit state pytree whose ``theta`` (d,) holds the parameters in force (and
``noise`` the additive action noise, for action-space processes). :func:`sample_scheme`
draws a whole episode's path; :class:`PathDriver` generates one inside a rollout's
time loop. Concrete parameter values outside their range are an error
(:func:`check_range`, :func:`check_beta`), never clipped.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

class ExplorationScheme(NamedTuple):
    """A process's sampler (:attr:`Process.sampler`): a pair of pure functions.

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


def path_normals(key: jax.Array, mean: jax.Array, num_steps: int, num: int) -> jax.Array:
    """The standard normals (num, T, d) that drive ``num`` paths: one random call for
    the whole batch, ``jax.random.normal(key, (num, T, d))``."""
    return jax.random.normal(key, (num, num_steps) + mean.shape, mean.dtype)


def driven_path(driver: PathDriver) -> jax.Array:
    """The parameters theta_0..theta_{T-1} (T, d) a :class:`PathDriver` generates."""

    def body(carry, x):
        carry, theta, _ = driver.step(carry, x)
        return carry, theta

    return jax.lax.scan(body, driver.init, driver.xs)[1]


def driven_paths(driver: Callable, key: jax.Array, params, mean: jax.Array, scale_tril: jax.Array, num_steps: int,
                 num: int) -> jax.Array:
    """``num`` paths (num, T, d) of a process's ``driver(eps, params, mean, scale_tril)``
    from one draw of normals (:func:`path_normals`)."""
    eps = path_normals(key, mean, num_steps, num)
    return jax.vmap(lambda e: driven_path(driver(e, params, mean, scale_tril)))(eps)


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



# ------------------------------------------------------------------ processes


class ParamField(NamedTuple):
    """One parameter of a process, as a condition sets it (``[[pg.conditions]]``).

    ``name``; ``doc`` a one-line description with the unit; the allowed range
    [``low``, ``high``] (open ends where ``low_open`` / ``high_open``; ``integer``
    for whole numbers); ``symbol`` its name in default labels; ``fallback`` the
    name of a ``[pg]`` field that gives its value when a condition leaves it out
    (None: required); ``stand_in`` a valid value for the rows of other processes
    in a condition grid. Every field is traced (a grid over its values is one
    program).
    """

    name: str
    doc: str
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    symbol: str | None = None
    fallback: str | None = None
    stand_in: float = 1.0

    def range_text(self) -> str:
        """The allowed range as the error messages give it, e.g. ``[0, 1]``."""
        kind = "an integer in " if self.integer else ""
        left = "(" if self.low_open or self.low == -math.inf else "["
        right = ")" if self.high_open or self.high == math.inf else "]"
        return f"{kind}{left}{self.low:g}, {self.high:g}{right}"

    def check(self, value, prefix: str, where: str = "") -> None:
        """Raises ``ValueError`` naming ``prefix.name``, the range and ``where`` (e.g.
        `` for scheme 'ou'``) if ``value`` is outside the range (or not finite, or not
        whole where ``integer``)."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{prefix}.{self.name} must be a number in {self.range_text()}{where}, "
                             f"got {value!r}") from None
        ok = math.isfinite(v) and (v > self.low if self.low_open else v >= self.low)
        ok = ok and (v < self.high if self.high_open else v <= self.high)
        ok = ok and (not self.integer or v == math.floor(v))
        if not ok:
            raise ValueError(f"{prefix}.{self.name} must be {self.range_text()}{where} ({self.doc}), got {value}")


class Process(NamedTuple):
    """An exploration process as one value of pure functions (module docstring).

    Shapes: T steps, d = P parameters (vec(Theta)), E episodes, A actions.

    name: its name in configs and the table.
    space: ``"parameter"`` (theta_t follows the process around mu, the actions
      a_t = s_t^T theta_t) or ``"action"`` (theta_t = mu, a_t = s_t^T mu + n_t).
    fields: its :class:`ParamField` s, in summary order.
    params(values, dtype, dt, action_size) -> its parameter pytree, from a mapping
      of field values (traced or concrete); ``dt`` the env's step in s, ``action_size``
      A (action noise gets one entry per action).
    sampler(horizon) -> :class:`ExplorationScheme`.
    correlation(params, T) -> (T, T): the temporal correlation E of theta_t
      (parameter space; Cov(theta_j, theta_k) = E_jk Sigma) or of n_t (action space;
      Cov(n_j, n_k) = noise_std^2 E_jk).
    scores(episodes, mean, cov, params, estimator, beta_switch, precision, constants)
      -> (prefix-score increments (E, T, P), fraction () of floored Kalman
      innovations): the PG's scores of a batch of episodes (:class:`gexplore.core.rollout.Rollouts`
      with a leading (E,) axis); ``precision`` Sigma^{-1} (P, P) or None,
      ``constants`` what :attr:`constants` computed, or None.
    uses_parameter_scores(params, estimator, beta_switch) -> () bool: whether
      ``scores`` used a parameter-path form.
    constants(values, horizon, dt) -> a pytree computed on the host once per run
      (e.g. a whitener), or None: the process has none.
    path_log_density(thetas (T, d), mean, cov, params) -> (T,): the log-density
      increments log p(theta_t | theta_<t) of a parameter path, or None (action space).
    driver(eps (T, d), params, mean, scale_tril) -> :class:`PathDriver`: the path
      from given standard normals (one random call for a batch), or None.
    online(mean, cov, params, estimator, beta_switch, action_size, precision) ->
      (init, step(carry, row) -> (carry, (g (P,), floored ()))): the prefix-score
      increments computed inside the rollout's loop, or None.
    whiten(features (H, d), y (H,) or (H, m), mask (H,), d_diag (d,), noise (), params)
      -> (L^{-1} y, log diag(L)^2 (H,)) for L = chol(C) of the REPS fit's action
      covariance C (Eq. 17) by a Kalman filter, or None (the fit's dense form).
    """

    name: str
    space: str
    fields: tuple[ParamField, ...]
    params: Callable
    sampler: Callable
    correlation: Callable
    scores: Callable
    uses_parameter_scores: Callable
    constants: Callable | None = None
    path_log_density: Callable | None = None
    driver: Callable | None = None
    online: Callable | None = None
    whiten: Callable | None = None

    def field_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)


def at_beta(process: Process, beta, dtype=None):
    """The parameters of a process whose only field is ``beta`` at that value."""
    return process.params({"beta": beta}, dtype or jnp.asarray(beta).dtype, None, 1)


def action_covariance(process: Process, params, features: jax.Array, cov: jax.Array) -> jax.Array:
    """The (T, T) covariance Sigma_a of an episode's actions given its states under
    ``process`` at ``params``: (S Sigma S^T) o E in parameter space, noise_std^2 E in
    action space (E = ``process.correlation``). ``features`` S (T, d), ``cov`` Sigma
    (d, d); one action output."""
    T = features.shape[0]
    corr = process.correlation(params, T).astype(features.dtype)
    if process.space == "parameter":
        return (features @ cov @ features.T) * corr
    return jnp.asarray(params.noise_std, features.dtype) ** 2 * corr


@functools.partial(jax.tree_util.register_dataclass, data_fields=["params"], meta_fields=["process"])
@dataclasses.dataclass(frozen=True)
class Bound:
    """A process at its parameters, for code that takes one pytree: ``params`` are
    its leaves, ``process`` rides along as static data (hashable)."""

    process: Process
    params: object
