"""Exploration processes: the Gaussian Markov chain of Eq. 5 and its baselines.

The chain (Sec. 2, Eq. 5, with f(beta)^2 = 2/beta - 1 written out)::

    theta_0     ~ N(mu, Sigma)
    theta_{t+1} = (1 - beta) theta_t + beta mu + sqrt(2 beta - beta^2) chol(Sigma) eps_t

keeps every theta_t marginally N(mu, Sigma) (Eq. 3) and gives
Corr(theta_t, theta_{t+k}) = (1 - beta)^k. beta = 1 draws fresh parameters every step
(step-based exploration); beta = 0 keeps one draw for the episode (episode-based).

The scheme follows optax's shape: a NamedTuple of two pure functions, ``init`` and
``step``, over an explicit state pytree; beta is a traced value, so a grid over beta
is a ``jax.vmap``. Values of beta outside [0, 1] are an error where they can be checked
(concrete inputs), never clipped.

Baselines (Sec. 3.1 of the paper, and two from deep RL), behind the same interface.
Each takes its own parameters as a NamedTuple of (traced) scalars in place of beta, is
pure, jittable and vmappable over those parameters, and starts from its stationary
distribution at the first step of the episode (t = 0), so every step of an episode has
the same marginal distribution (no reset of the noise to 0, no buffer edge inside an
episode). The action taken is ``s_t^T state.theta + state.noise`` (``noise`` only on
action-space schemes; see :func:`action_offset`).

==============  =========================  ==========================================
scheme          parameters                 process (t = 0 .. T-1)
==============  =========================  ==========================================
white_noise     noise_std sigma            theta_t = mu, n_t ~ N(0, sigma^2) i.i.d.
coherent_noise  noise_std, beta in (0, 1]  theta_t = mu, n_0 ~ N(0, sigma^2),
                                           n_{t+1} = (1-beta) n_t
                                           + sqrt(2 beta - beta^2) sigma eps_t
ou_noise        noise_std, reversion_rate  theta_t = mu, Ornstein-Uhlenbeck
                kappa (1/s), dt (s)        dn = -kappa n dt + sigma sqrt(2 kappa) dW,
                                           sampled exactly at the steps: AR(1) with
                                           rho = exp(-kappa dt), stationary std sigma
colored_noise   noise_std, color_exponent  theta_t = mu, n = sigma x with x a
                c in [0, 2]                stationary Gaussian sequence of power
                                           spectral density ~ 1/f^c (see
                                           :func:`colored_spectrum`), drawn for the
                                           whole episode at t = 0
piecewise       n (steps per block, >= 1)  theta redrawn from N(mu, Sigma) at
                                           t = 0, n, 2n, ...; held in between
smooth_chain    beta in [0, 1] (matched    AR(2) on theta with a double root, the
                coherence)                 chain's correlation time at that beta
                                           (:mod:`gexplore.smooth_chain`)
==============  =========================  ==========================================

Their temporal correlations: white I; coherent (1-beta)^|j-k| (the same E as the chain,
:func:`correlation_matrix`); OU exp(-kappa dt |j-k|) (:func:`ar1_correlation`);
colored :func:`colored_correlation`; piecewise 1[j, k in the same block] on theta
(:func:`piecewise_correlation`). :func:`switch_scheme` puts several schemes behind one
index, so a grid over schemes is one program.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np


class ChainState(NamedTuple):
    """State of the chain: ``theta`` (dim,), the parameters in force at this step."""

    theta: jax.Array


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

    init: Callable[..., ChainState]
    step: Callable[..., ChainState]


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


def _scaled(scale_tril: jax.Array, eps: jax.Array) -> jax.Array:
    """L eps for a (d, d) factor, or diag(L) * eps for its (d,) diagonal."""
    return scale_tril * eps if scale_tril.ndim == 1 else scale_tril @ eps


def chain_init(key: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array) -> ChainState:
    """theta_0 ~ N(mean, L L^T). ``beta`` is unused but kept for a uniform signature.

    ``scale_tril``: (d, d) the lower factor L, or (d,) its diagonal when L is diagonal.
    """
    del beta
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    return ChainState(theta=mean + _scaled(scale_tril, eps))


def chain_step(
    key: jax.Array, state: ChainState, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array
) -> ChainState:
    """One transition of Eq. 5: theta' = (1-b) theta + b mu + sqrt(2b - b^2) L eps.

    ``scale_tril`` as in :func:`chain_init`.
    """
    beta = jnp.asarray(beta, mean.dtype)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    scale = jnp.sqrt(jnp.maximum(2.0 * beta - beta**2, 0.0))
    theta = (1.0 - beta) * state.theta + beta * mean + scale * _scaled(scale_tril, eps)
    return ChainState(theta=theta)


beta_chain = ExplorationScheme(init=chain_init, step=chain_step)


def sample_path(
    key: jax.Array, beta: jax.Array, mean: jax.Array, cov: jax.Array | None, num_steps: int, *,
    scale_tril: jax.Array | None = None,
) -> jax.Array:
    """One parameter path theta_0 ... theta_{T-1} of the chain of Eq. 5.

    Args:
      key: PRNG key.
      beta: coherence in [0, 1] (scalar, may be traced).
      mean: (dim,) the mean mu.
      cov: (dim, dim) the marginal covariance Sigma (Lambda^{-1} in the paper); may be
        None when ``scale_tril`` is given.
      num_steps: T, static.
      scale_tril: optional factor of Sigma: (dim, dim) lower Cholesky factor, or (dim,)
        the square root of a diagonal Sigma.

    Returns:
      (num_steps, dim) array; row t is theta_t. :func:`sample_scheme` with
      :data:`beta_chain` (the same draws).
    """
    check_beta(beta)
    return sample_scheme(key, beta_chain, beta, mean, cov, num_steps, scale_tril=scale_tril)[0]


def correlation_matrix(beta: jax.Array, num_steps: int) -> jax.Array:
    """The temporal correlation E of the chain: E_jk = (1 - beta)^|j-k| (Eq. 16).

    Args:
      beta: coherence in [0, 1] (scalar, may be traced).
      num_steps: T, static.

    Returns:
      (T, T) symmetric matrix with unit diagonal (also at beta = 1, where 0^0 = 1).
    """
    check_beta(beta)
    t = jnp.arange(num_steps)
    lag = jnp.abs(t[:, None] - t[None, :])
    base = 1.0 - jnp.asarray(beta, jnp.result_type(float))
    return jnp.where(lag == 0, 1.0, base ** lag.astype(base.dtype))


# ====================================================================== baselines
#
# Shapes: d = number of policy parameters, T = steps per episode. Scalars are 0-d
# arrays and may be traced (vmap over a scheme's parameters).


def action_offset(state) -> jax.Array | None:
    """The additive action noise ``state.noise`` () of a state, or None for a purely
    parameter-space state (:class:`ChainState`, :class:`PiecewiseState`)."""
    return getattr(state, "noise", None)


def _noise_or_zero(state, dtype) -> jax.Array:
    noise = action_offset(state)
    return jnp.zeros((), dtype) if noise is None else jnp.asarray(noise, dtype)


def _concrete(value) -> np.ndarray | None:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def check_range(value, name: str, low: float, high: float = np.inf, *, low_open: bool = False,
                high_open: bool = False, integer: bool = False) -> None:
    """Raises ``ValueError`` naming ``name`` and the allowed range if a concrete value
    is not finite or lies outside it (traced values pass through, as in
    :func:`check_beta`); nothing is clipped."""
    values = _concrete(value)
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


class NoiseState(NamedTuple):
    """State of an action-noise scheme: ``theta`` (d,) the unperturbed mean mu, and
    ``noise`` (shape of ``noise_std``: () or (A,)) the additive action noise n_t of the
    current step, independent across actions."""

    theta: jax.Array
    noise: jax.Array


class PiecewiseState(NamedTuple):
    """State of the piecewise-constant scheme: ``theta`` (d,) the parameters in force,
    ``t`` () int32 the index of the current step within the episode."""

    theta: jax.Array
    t: jax.Array


class ColoredNoiseState(NamedTuple):
    """State of colored action noise: ``theta`` (d,) = mu, ``noise`` () or (A,) = path[t],
    ``t`` () int32 the current step, ``path`` (T,) or (T, A) the episode's noise sequence."""

    theta: jax.Array
    noise: jax.Array
    t: jax.Array
    path: jax.Array


class WhiteNoiseParams(NamedTuple):
    """``noise_std`` () or (A,): sigma > 0, the standard deviation of the action noise
    (its shape is the noise's: one entry per action output)."""

    noise_std: jax.Array


class CoherentNoiseParams(NamedTuple):
    """``noise_std`` (): sigma > 0; ``beta`` (): coherence in (0, 1] of the AR(1)
    noise (the same trade-off parameter as Eq. 5, applied to the action noise)."""

    noise_std: jax.Array
    beta: jax.Array


class OUParams(NamedTuple):
    """``noise_std`` (): stationary standard deviation sigma > 0; ``reversion_rate`` ():
    kappa > 0 in 1/s; ``dt`` (): the time between steps in s (the env's step)."""

    noise_std: jax.Array
    reversion_rate: jax.Array
    dt: jax.Array


class ColoredNoiseParams(NamedTuple):
    """``noise_std`` (): sigma > 0; ``color_exponent`` (): c in [0, 2], the exponent of
    the power spectral density ~ 1/f^c (0 white, 1 pink, 2 red/Brownian)."""

    noise_std: jax.Array
    color_exponent: jax.Array


class PiecewiseParams(NamedTuple):
    """``n`` (): integer >= 1, the number of steps each parameter draw is held."""

    n: jax.Array


MAX_COLOR_EXPONENT = 2.0


def _check_noise_std(params) -> None:
    check_range(params.noise_std, "noise_std (action-noise standard deviation)", 0.0, low_open=True)


# ---------------------------------------------------------------- white noise


def white_init(key: jax.Array, params: WhiteNoiseParams, mean: jax.Array, scale_tril: jax.Array) -> NoiseState:
    """n_0 ~ N(0, sigma^2); theta = mu. ``scale_tril`` is unused (uniform signature)."""
    del scale_tril
    _check_noise_std(params)
    std = jnp.asarray(params.noise_std, mean.dtype)
    return NoiseState(theta=mean, noise=std * jax.random.normal(key, std.shape, mean.dtype))


def white_step(key: jax.Array, state: NoiseState, params: WhiteNoiseParams, mean: jax.Array,
               scale_tril: jax.Array) -> NoiseState:
    """A fresh n_{t+1} ~ N(0, sigma^2), independent of n_t."""
    del state
    return white_init(key, params, mean, scale_tril)


white_noise = ExplorationScheme(init=white_init, step=white_step)


# ------------------------------------------------------- AR(1): coherent and OU


def _ar1_next(key, noise, keep, fresh_var, std):
    eps = jax.random.normal(key, noise.shape, noise.dtype)
    return keep * noise + jnp.sqrt(jnp.maximum(fresh_var, 0.0)) * std * eps


def coherent_init(key: jax.Array, params: CoherentNoiseParams, mean: jax.Array, scale_tril: jax.Array) -> NoiseState:
    """n_0 ~ N(0, sigma^2), the stationary distribution of the AR(1); theta = mu."""
    del scale_tril
    _check_noise_std(params)
    check_range(params.beta, "beta (coherence of the action noise)", 0.0, 1.0, low_open=True)
    std = jnp.asarray(params.noise_std, mean.dtype)
    return NoiseState(theta=mean, noise=std * jax.random.normal(key, std.shape, mean.dtype))


def coherent_step(key: jax.Array, state: NoiseState, params: CoherentNoiseParams, mean: jax.Array,
                  scale_tril: jax.Array) -> NoiseState:
    """n_{t+1} = (1-beta) n_t + sqrt(2 beta - beta^2) sigma eps: Eq. 5 on the noise."""
    del scale_tril
    beta = jnp.asarray(params.beta, mean.dtype)
    std = jnp.asarray(params.noise_std, mean.dtype)
    return NoiseState(theta=mean, noise=_ar1_next(key, state.noise, 1.0 - beta, 2.0 * beta - beta**2, std))


coherent_noise = ExplorationScheme(init=coherent_init, step=coherent_step)


def ou_correlation_per_step(params: OUParams) -> jax.Array:
    """rho = exp(-kappa dt), the correlation of consecutive steps of the OU noise."""
    return jnp.exp(-jnp.asarray(params.reversion_rate) * jnp.asarray(params.dt))


def ou_init(key: jax.Array, params: OUParams, mean: jax.Array, scale_tril: jax.Array) -> NoiseState:
    """n_0 ~ N(0, sigma^2): the OU process's stationary law, not a reset to 0."""
    del scale_tril
    _check_noise_std(params)
    check_range(params.reversion_rate, "reversion_rate (OU kappa, 1/s)", 0.0, low_open=True)
    check_range(params.dt, "dt (OU time step, s)", 0.0, low_open=True)
    std = jnp.asarray(params.noise_std, mean.dtype)
    return NoiseState(theta=mean, noise=std * jax.random.normal(key, std.shape, mean.dtype))


def ou_step(key: jax.Array, state: NoiseState, params: OUParams, mean: jax.Array, scale_tril: jax.Array) -> NoiseState:
    """Exact transition of dn = -kappa n dt + sigma sqrt(2 kappa) dW over one step:
    n' = rho n + sqrt(1 - rho^2) sigma eps, rho = exp(-kappa dt)."""
    del scale_tril
    std = jnp.asarray(params.noise_std, mean.dtype)
    two_kdt = 2.0 * jnp.asarray(params.reversion_rate, mean.dtype) * jnp.asarray(params.dt, mean.dtype)
    rho = jnp.exp(-0.5 * two_kdt)
    return NoiseState(theta=mean, noise=_ar1_next(key, state.noise, rho, -jnp.expm1(-two_kdt), std))


ou_noise = ExplorationScheme(init=ou_init, step=ou_step)


def ar1_correlation(rho: jax.Array, num_steps: int) -> jax.Array:
    """(T, T) correlation rho^|j-k| of a stationary AR(1) (OU: rho = exp(-kappa dt)).

    ``rho`` in [0, 1); unit diagonal also at rho = 0. The coherent noise's correlation
    is :func:`correlation_matrix` with the same beta (rho = 1 - beta).
    """
    t = jnp.arange(num_steps)
    lag = jnp.abs(t[:, None] - t[None, :])
    rho = jnp.asarray(rho, jnp.result_type(float))
    return jnp.where(lag == 0, 1.0, rho ** lag.astype(rho.dtype))


# ------------------------------------------------------------- colored noise


def colored_spectrum(color_exponent: jax.Array, num_steps: int) -> jax.Array:
    """Weights w_k (T+1,), k = 0..T, of the colored-noise generator; they sum to 1.

    The sequence of T steps is the first half of a stationary circular sequence of
    period M = 2T (circulant embedding), so that its covariance is Toeplitz in the
    lag |j - k| < T (a stationary process, not a periodic one). Frequency k/M has
    power max(k, 1)^(-c): the zero frequency gets the power of the lowest resolved one
    (a low-frequency cutoff at 1/M, which keeps the variance finite and the covariance
    positive definite with condition number <= T^c). w_k = m_k power_k / Z with m_k = 2
    for 0 < k < T (frequencies +-k) and 1 for k = 0 and k = T (Nyquist); at c = 0 the
    sequence is white.
    """
    check_range(color_exponent, "color_exponent (1/f^c noise)", 0.0, MAX_COLOR_EXPONENT)
    c = jnp.asarray(color_exponent, jnp.result_type(float))
    k = jnp.arange(num_steps + 1)
    power = jnp.maximum(k, 1).astype(c.dtype) ** (-c)
    mult = jnp.where((k == 0) | (k == num_steps), 1.0, 2.0).astype(c.dtype)
    w = mult * power
    return w / jnp.sum(w)


def _colored_basis(num_steps: int, dtype) -> tuple[jax.Array, jax.Array]:
    """(cos, sin), each (T, T+1): entries cos/sin(pi k t / T) of frequency k/(2T)."""
    t = jnp.arange(num_steps, dtype=dtype)[:, None]
    k = jnp.arange(num_steps + 1, dtype=dtype)[None, :]
    angle = jnp.pi * t * k / num_steps
    return jnp.cos(angle), jnp.sin(angle)


def colored_correlation(color_exponent: jax.Array, num_steps: int) -> jax.Array:
    """(T, T) correlation of the colored noise: K_jl = sum_k w_k cos(pi k (j-l) / T).

    Toeplitz with unit diagonal (the weights of :func:`colored_spectrum` sum to 1);
    the identity at c = 0.
    """
    w = colored_spectrum(color_exponent, num_steps)
    cos, _ = _colored_basis(num_steps, w.dtype)
    acf = cos @ w  # (T,) autocorrelation at lags 0..T-1
    t = jnp.arange(num_steps)
    return acf[jnp.abs(t[:, None] - t[None, :])]


def colored_noise(num_steps: int) -> ExplorationScheme:
    """Colored (1/f^c) action noise for episodes of ``num_steps`` steps (static).

    At t = 0 the whole episode's sequence is drawn (aligned with the episode, never
    cut at a buffer edge inside it): x_t = sum_k sqrt(w_k) (a_k cos(pi k t / T) +
    b_k sin(pi k t / T)) with a, b ~ N(0, I), w from :func:`colored_spectrum`, and
    n_t = sigma x_t. Then Cov(n_j, n_l) = sigma^2 K_jl (:func:`colored_correlation`):
    stationary from the first step on, marginal N(0, sigma^2) at every step.
    """

    def init(key: jax.Array, params: ColoredNoiseParams, mean: jax.Array,
             scale_tril: jax.Array) -> ColoredNoiseState:
        del scale_tril
        _check_noise_std(params)
        std = jnp.asarray(params.noise_std, mean.dtype)
        w = colored_spectrum(params.color_exponent, num_steps).astype(mean.dtype)
        cos, sin = _colored_basis(num_steps, mean.dtype)
        ab = jax.random.normal(key, (2, num_steps + 1) + std.shape, mean.dtype)
        ab = ab * jnp.sqrt(w).reshape((num_steps + 1,) + (1,) * std.ndim)
        path = std * (jnp.tensordot(cos, ab[0], 1) + jnp.tensordot(sin, ab[1], 1))
        return ColoredNoiseState(theta=mean, noise=path[0], t=jnp.zeros((), jnp.int32), path=path)

    def step(key: jax.Array, state: ColoredNoiseState, params: ColoredNoiseParams, mean: jax.Array,
             scale_tril: jax.Array) -> ColoredNoiseState:
        del key, params, scale_tril
        t = state.t + 1
        return state._replace(theta=mean, t=t, noise=state.path[jnp.minimum(t, num_steps - 1)])

    return ExplorationScheme(init=init, step=step)


# ------------------------------------------------------- piecewise constant


def _check_block(params: PiecewiseParams) -> None:
    check_range(params.n, "n (piecewise block length, steps)", 1.0, integer=True)


def piecewise_init(key: jax.Array, params: PiecewiseParams, mean: jax.Array,
                   scale_tril: jax.Array) -> PiecewiseState:
    """theta_0 ~ N(mu, Sigma) (the same draw as :func:`chain_init` for the same key)."""
    _check_block(params)
    return PiecewiseState(theta=chain_init(key, None, mean, scale_tril).theta, t=jnp.zeros((), jnp.int32))


def piecewise_step(key: jax.Array, state: PiecewiseState, params: PiecewiseParams, mean: jax.Array,
                   scale_tril: jax.Array) -> PiecewiseState:
    """theta_{t+1} ~ N(mu, Sigma) afresh if t+1 is a multiple of n, else theta_t.

    Blocks start at t = 0, n, 2n, ... of the episode (the last one may be shorter).
    The fresh draw uses the same noise as :func:`chain_step` at beta = 1.
    """
    t = state.t + 1
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    fresh = mean + _scaled(scale_tril, eps)
    redraw = jnp.mod(t, jnp.asarray(params.n).astype(jnp.int32)) == 0
    return PiecewiseState(theta=jnp.where(redraw, fresh, state.theta), t=t)


piecewise_constant = ExplorationScheme(init=piecewise_init, step=piecewise_step)


def piecewise_correlation(n: jax.Array, num_steps: int) -> jax.Array:
    """(T, T) temporal correlation of theta under piecewise-constant exploration:
    E_jk = 1 if floor(j/n) == floor(k/n) (same block) else 0."""
    _check_block(PiecewiseParams(n))
    block = jnp.arange(num_steps) // jnp.asarray(n).astype(jnp.int32)
    return (block[:, None] == block[None, :]).astype(jnp.result_type(float))


# ------------------------------------------------------------ several schemes


class SwitchParams(NamedTuple):
    """``index`` () int32: the active scheme; ``params``: one parameter pytree per
    scheme of the switch (all must be valid; only ``params[index]`` shapes the draw)."""

    index: jax.Array
    params: tuple


class SwitchState(NamedTuple):
    """``theta`` (d,) and ``noise`` (() or (A,), zeros for a parameter scheme) of the
    active scheme; ``states``: every scheme's
    own state (the inactive ones are carried unchanged)."""

    theta: jax.Array
    noise: jax.Array
    states: tuple


def switch_scheme(schemes: tuple[ExplorationScheme, ...]) -> ExplorationScheme:
    """One scheme that behaves as ``schemes[params.index]``, with a traced index.

    All schemes are initialised from the same key (common random numbers); each step
    advances only the active one (``lax.switch``, which under ``vmap`` evaluates every
    branch and selects). A grid over conditions of different schemes is therefore one
    compiled program. The active scheme's draws equal those of the scheme used alone.
    """
    schemes = tuple(schemes)

    def view(index, states, dtype):
        theta = jnp.stack([s.theta for s in states])[index]
        noises = [_noise_or_zero(s, dtype) for s in states]
        shape = jnp.broadcast_shapes(*(n.shape for n in noises))
        noise = jnp.stack([jnp.broadcast_to(n, shape) for n in noises])[index]
        return theta, noise

    def init(key, params: SwitchParams, mean, scale_tril) -> SwitchState:
        states = tuple(s.init(key, p, mean, scale_tril) for s, p in zip(schemes, params.params))
        return SwitchState(*view(params.index, states, mean.dtype), states)

    def step(key, state: SwitchState, params: SwitchParams, mean, scale_tril) -> SwitchState:
        def branch(i):
            def advance(states):
                new = list(states)
                new[i] = schemes[i].step(key, states[i], params.params[i], mean, scale_tril)
                return tuple(new)
            return advance

        index = jnp.asarray(params.index, jnp.int32)
        states = jax.lax.switch(index, [branch(i) for i in range(len(schemes))], state.states)
        return SwitchState(*view(index, states, mean.dtype), states)

    return ExplorationScheme(init=init, step=step)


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
    uses ``split(step_key, T)[t]``. :func:`gexplore.rollout.rollout` draws the episode's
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
        return scheme.step(k, state, params, mean, scale_tril), (state.theta, _noise_or_zero(state, mean.dtype))

    _, (thetas, noise) = jax.lax.scan(body, state, jax.random.split(step_key, num_steps))
    return thetas, noise


def __getattr__(name: str):
    """The second-order chain, defined in :mod:`gexplore.smooth_chain`, also reachable
    here (``exploration.smooth_chain``, ``exploration.SmoothChainParams``)."""
    if name in ("smooth_chain", "SmoothChainParams", "SmoothChainState"):
        from gexplore import smooth_chain as module

        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
