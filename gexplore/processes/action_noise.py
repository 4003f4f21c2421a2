"""Action-space exploration baselines: white, AR(1) (coherent and Ornstein-Uhlenbeck)
and colored (1/f^c) noise, added to the action a_t = s_t^T mu + n_t (Sec. 3.1 of the
paper, and two from deep RL).

Each takes its own parameters as a NamedTuple of (traced) scalars, is pure, jittable
and vmappable over them, and starts from its stationary distribution at t = 0, so
every step of an episode has the same marginal (no reset of the noise to 0, no buffer
edge inside an episode). The noise has the shape of ``noise_std``: () for one action,
(A,) for A actions with independent noise per action.

==============  =========================  ==========================================
scheme          parameters                 process (t = 0 .. T-1)
==============  =========================  ==========================================
white_noise     noise_std sigma            n_t ~ N(0, sigma^2) i.i.d.
coherent_noise  noise_std, beta in (0, 1]  n_0 ~ N(0, sigma^2), n_{t+1} = (1-beta) n_t
                                           + sqrt(2 beta - beta^2) sigma eps_t
ou_noise        noise_std, reversion_rate  Ornstein-Uhlenbeck dn = -kappa n dt +
                kappa (1/s), dt (s)        sigma sqrt(2 kappa) dW sampled exactly:
                                           AR(1) with rho = exp(-kappa dt)
colored_noise   noise_std, color_exponent  n = sigma x, x stationary Gaussian of
                c in [0, 2]                spectral density ~ 1/f^c, drawn for the
                                           whole episode at t = 0
==============  =========================  ==========================================

Temporal correlations: white I; coherent (1-beta)^|j-k|; OU exp(-kappa dt |j-k|)
(:func:`ar1_correlation`); colored :func:`colored_correlation`. The PG's scores:
the O(T) AR(1) form (:func:`prefix_scores_ar1`) for white, coherent and OU noise,
and a whitener computed once on the host for colored noise (:func:`noise_whitener`).
:data:`WHITE`, :data:`COHERENT`, :data:`OU` and :data:`COLORED` are the processes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

import numpy as np
import scipy.linalg

from gexplore.processes.base import ExplorationScheme, ParamField, Process, action_covariance, check_range
from gexplore.processes.chain import correlation_matrix
from gexplore.processes.likelihood import over_outputs, prefix_scores_from_cholesky, prefix_scores_whitened


class NoiseState(NamedTuple):
    """State of an action-noise scheme: ``theta`` (d,) the unperturbed mean mu, and
    ``noise`` (shape of ``noise_std``: () or (A,)) the additive action noise n_t of the
    current step, independent across actions."""

    theta: jax.Array
    noise: jax.Array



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




# ---------------------------------------------------------------- likelihood


def prefix_scores_ar1(features: jax.Array, actions: jax.Array, mean: jax.Array, noise_std: jax.Array,
                      rho: jax.Array) -> jax.Array:
    """Prefix-score increments g (T, d) under stationary AR(1) action noise, O(T).

    a_t = s_t^T mu + n_t with n_0 ~ N(0, sigma^2), n_{t+1} = rho n_t + sqrt(1 - rho^2)
    sigma eps_t, i.e. Sigma_a = sigma^2 rho^|j-k| (white: rho = 0; coherent: rho =
    1 - beta; OU: rho = exp(-kappa dt)); rho in [0, 1). With n_j = a_j - s_j^T mu:
    g_0 = n_0 / sigma^2 s_0 and g_j = (n_j - rho n_{j-1}) / ((1 - rho^2) sigma^2)
    (s_j - rho s_{j-1}), the Cholesky form of
    :func:`gexplore.processes.likelihood.prefix_scores_gaussian` for this covariance
    written out. ``features`` (T, d), ``actions`` (T,), ``mean`` (d,); or ``actions``
    (T, A), ``mean`` (P,) and ``noise_std`` () or (A,): per output, (T, P).
    """
    rho = jnp.asarray(rho, features.dtype)
    ds = features.at[1:].add(-rho * features[:-1])

    def one(a, mu, std):
        var = jnp.asarray(std, features.dtype) ** 2
        n = a - features @ mu
        innov = n.at[1:].add(-rho * n[:-1])
        innov_var = jnp.full_like(n, (1.0 - rho**2) * var).at[0].set(var)
        return (innov / innov_var)[:, None] * ds

    return over_outputs(one, actions, mean, jnp.asarray(noise_std, features.dtype))


def _ar1_scores(rho_of):
    def scores(episodes, mean, cov, params, estimator, beta_switch, precision=None, constants=None):
        del cov, estimator, beta_switch, precision, constants
        r = jnp.asarray(rho_of(params), episodes.features.dtype)
        out = jax.vmap(lambda ep: prefix_scores_ar1(ep.features, ep.actions, mean, params.noise_std, r))(episodes)
        return out, jnp.zeros((), out.dtype)

    return scores


def _colored_scores(episodes, mean, cov, params, estimator, beta_switch, precision=None, constants=None):
    """Colored noise's scores: by the host's whitener (``constants``) where given, else
    a Cholesky factor of the correlation computed in the program (sigma per output
    scales z and so the scores by 1 / sigma^2)."""
    del cov, estimator, beta_switch, precision
    per_episode = lambda fn: jax.vmap(fn)(episodes)
    if constants is not None:
        out = per_episode(lambda ep: prefix_scores_whitened(ep.features, ep.actions, mean, constants))
        return out, jnp.zeros((), out.dtype)
    dtype = episodes.features.dtype
    K = colored_correlation(params.color_exponent, episodes.rewards.shape[-1]).astype(dtype)
    chol = jnp.linalg.cholesky(K)
    std = jnp.asarray(params.noise_std, dtype)
    scale = jnp.repeat(jnp.broadcast_to(std, (max(std.size, 1),)) ** -2, episodes.features.shape[-1])
    out = per_episode(lambda ep: prefix_scores_from_cholesky(ep.features, ep.actions, mean, chol)) * scale
    return out, jnp.zeros((), out.dtype)


def noise_whitener(process: Process, values: dict, num_steps: int, dt: float | None = None) -> np.ndarray:
    """W = chol(Sigma_a)^{-1} (T, T), float64, of an action-noise process's covariance
    sigma^2 E at ``values`` (its fields; ``dt`` the env step, for OU). Computed on the
    host once per run: Sigma_a depends on the process's parameters only."""
    params = process.params(values, jnp.float32, dt, 1)
    features = jnp.zeros((num_steps, 1), jnp.float32)
    sigma = np.asarray(action_covariance(process, params, features, jnp.eye(1)), np.float64)
    chol = np.linalg.cholesky(sigma)
    return scipy.linalg.solve_triangular(chol, np.eye(num_steps), lower=True)


def _never(params, estimator="action", beta_switch=1e-6):
    return jnp.asarray(False)


def _noise_std(values, dtype, action_size):
    shape = () if action_size == 1 else (action_size,)
    return jnp.broadcast_to(jnp.asarray(values["noise_std"], dtype), shape)


NOISE_STD = ParamField("noise_std", "action-noise standard deviation (stationary, for OU)", 0.0, low_open=True,
                       symbol="sigma", fallback="action_noise_std")

WHITE = Process(
    name="white", space="action", fields=(NOISE_STD,),
    params=lambda values, dtype, dt=None, action_size=1: WhiteNoiseParams(_noise_std(values, dtype, action_size)),
    sampler=lambda horizon: white_noise,
    correlation=lambda params, T: jnp.eye(T, dtype=jnp.result_type(float)),
    scores=_ar1_scores(lambda p: 0.0),
    uses_parameter_scores=_never,
)

COHERENT = Process(
    name="coherent", space="action",
    fields=(NOISE_STD, ParamField("beta", "coherence of the AR(1) action noise", 0.0, 1.0, low_open=True,
                                  symbol="beta")),
    params=lambda values, dtype, dt=None, action_size=1: CoherentNoiseParams(
        _noise_std(values, dtype, action_size), jnp.asarray(values["beta"], dtype)),
    sampler=lambda horizon: coherent_noise,
    correlation=lambda params, T: correlation_matrix(params.beta, T),
    scores=_ar1_scores(lambda p: 1.0 - jnp.asarray(p.beta)),
    uses_parameter_scores=_never,
)


def _ou_params(values, dtype, dt=None, action_size=1) -> OUParams:
    if dt is None:
        raise ValueError("process 'ou' needs the env's time step (env.dt)")
    return OUParams(_noise_std(values, dtype, action_size), jnp.asarray(values["reversion_rate"], dtype),
                    jnp.asarray(dt, dtype))


OU = Process(
    name="ou", space="action",
    fields=(NOISE_STD, ParamField("reversion_rate", "OU mean-reversion rate kappa, 1/s", 0.0, low_open=True,
                                  symbol="kappa")),
    params=_ou_params,
    sampler=lambda horizon: ou_noise,
    correlation=lambda params, T: ar1_correlation(ou_correlation_per_step(params), T),
    scores=_ar1_scores(ou_correlation_per_step),
    uses_parameter_scores=_never,
)

COLORED = Process(
    name="colored", space="action",
    fields=(NOISE_STD, ParamField("color_exponent", "exponent c of the power spectral density ~ 1/f^c",
                                  0.0, MAX_COLOR_EXPONENT, symbol="c", stand_in=0.0)),
    params=lambda values, dtype, dt=None, action_size=1: ColoredNoiseParams(
        _noise_std(values, dtype, action_size), jnp.asarray(values["color_exponent"], dtype)),
    sampler=colored_noise,
    correlation=lambda params, T: colored_correlation(params.color_exponent, T),
    scores=_colored_scores,
    uses_parameter_scores=_never,
)
COLORED = COLORED._replace(
    constants=lambda values, horizon, dt=None: noise_whitener(COLORED, values, horizon, dt))
