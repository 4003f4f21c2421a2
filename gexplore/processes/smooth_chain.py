"""A smoother exploration process: the AR(2) parameter chain with a double root.

With x_t = theta_t - mu and a root r in [0, 1]::

    x_{t+1} = 2 r x_t - r^2 x_{t-1} + c L eps_t,   c^2 = (1 - r^2)^3 / (1 + r^2),

(the sampled critically damped second-order Gauss-Markov process) has the stationary
marginal N(mu, Sigma), Sigma = L L^T, and the autocorrelation
rho(k) = r^k (1 + k (1 - r^2) / (1 + r^2)). The state is (theta_t, theta_{t-1}); it
starts from the stationary joint, Cov(x_0, x_{-1}) = rho(1) Sigma, so every step of
the episode, t = 0 included, is N(mu, Sigma).

The grid's parameter is ``beta``, the coherence of the first-order chain (Eq. 5) with
the same integrated correlation time tau = sum_{k in Z} rho(k) (AR(1):
(2 - beta) / beta; here (1 + r)^3 / ((1 + r^2)(1 - r))); r is the root in [0, 1] of
r^3 + (2 beta - 1) r^2 + (beta + 1) r + (beta - 1) = 0 (:func:`root`). beta = 1 is
white parameter noise and beta = 0 one draw per episode, as for the chain. At equal
tau the increments are smaller: Var(x_{t+1} - x_t) = 2 (1 - rho(1)) Sigma with
1 - rho(1) = (1 - r)^2 / (1 + r^2), against 2 beta Sigma for the chain (about
2 beta^2 Sigma for small beta). Derivations: docs/BEYOND.md, "Smoother exploration".
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.numerics.kalman import filter_over_outputs, kalman_observe, symmetrised
from gexplore.processes.base import ExplorationScheme, Process, check_beta
from gexplore.processes.chain import BETA


class SmoothChainParams(NamedTuple):
    """``beta`` (): in [0, 1], the coherence of the first-order chain whose integrated
    correlation time this process matches (module docstring)."""

    beta: jax.Array


class SmoothChainState(NamedTuple):
    """``theta`` (d,) the parameters in force at step t; ``previous`` (d,) theta_{t-1}."""

    theta: jax.Array
    previous: jax.Array


class Coefficients(NamedTuple):
    """Of one beta, each (): ``r`` the double root, ``rho1`` = rho(1) = 2r / (1 + r^2),
    ``c2`` = c^2 = (1 - r^2)^3 / (1 + r^2), the innovation variance (in units of Sigma)."""

    r: jax.Array
    rho1: jax.Array
    c2: jax.Array


def _cubic(r, beta):
    return ((r + (2.0 * beta - 1.0)) * r + (beta + 1.0)) * r + (beta - 1.0)


def root(beta: jax.Array) -> jax.Array:
    """The root r in [0, 1] with tau(r) = (2 - beta) / beta; same shape as ``beta``.

    The cubic r^3 + (2b - 1) r^2 + (b + 1) r + (b - 1) has a positive derivative on the
    real line for b in [0, 1] (its discriminant 16 b^2 - 28 b - 8 < 0), so a single real
    root: Cardano's formula, then two Newton steps. beta = 0 gives r = 1 and beta = 1
    gives r = 0, set exactly (the limits of one draw per episode and of white noise).
    """
    beta = jnp.asarray(beta, jnp.result_type(beta, float))
    a = 2.0 * beta - 1.0
    p = (beta + 1.0) - a * a / 3.0
    q = 2.0 * a**3 / 27.0 - a * (beta + 1.0) / 3.0 + (beta - 1.0)
    disc = jnp.sqrt(q * q / 4.0 + p**3 / 27.0)
    r = jnp.cbrt(-0.5 * q + disc) + jnp.cbrt(-0.5 * q - disc) - a / 3.0
    for _ in range(2):
        slope = (3.0 * r + 2.0 * (2.0 * beta - 1.0)) * r + (beta + 1.0)
        r = r - _cubic(r, beta) / slope
    return jnp.where(beta <= 0.0, 1.0, jnp.where(beta >= 1.0, 0.0, r))


def coefficients(beta: jax.Array) -> Coefficients:
    """The process's coefficients (r, rho(1), c^2) for a matched coherence ``beta`` ()."""
    r = root(beta)
    r2 = r * r
    return Coefficients(r=r, rho1=2.0 * r / (1.0 + r2), c2=jnp.maximum((1.0 - r2) ** 3 / (1.0 + r2), 0.0))


def autocorrelation(beta: jax.Array, lags: jax.Array) -> jax.Array:
    """rho(k) = r^k (1 + k (1 - r^2) / (1 + r^2)) at integer ``lags`` k >= 0 (any shape)."""
    r = root(beta)
    k = jnp.asarray(lags).astype(r.dtype)
    power = jnp.where(k == 0, 1.0, r ** jnp.where(k == 0, 1.0, k))
    return power * (1.0 + k * (1.0 - r * r) / (1.0 + r * r))


def correlation_time(beta: jax.Array) -> jax.Array:
    """tau = sum_{k in Z} rho(k) = (1 + r)^3 / ((1 + r^2)(1 - r)): inf at beta = 0."""
    r = root(beta)
    return (1.0 + r) ** 3 / ((1.0 + r * r) * (1.0 - r))


def correlation_matrix(beta: jax.Array, num_steps: int) -> jax.Array:
    """(T, T) temporal correlation E_jk = rho(|j - k|) of the process (unit diagonal).

    Cov(theta_j, theta_k) = E_jk Sigma, so the actions of a rollout of the REPS policy
    are N(F mu, (F D F^T) o E + sigma^2 I): the matrix to pass where
    :mod:`gexplore.reps.mlfit` takes the chain's E (its dense path).
    """
    check_beta(beta)
    t = jnp.arange(num_steps)
    return autocorrelation(beta, jnp.abs(t[:, None] - t[None, :]))


def _scaled(scale_tril: jax.Array, eps: jax.Array) -> jax.Array:
    return scale_tril * eps if scale_tril.ndim == 1 else scale_tril @ eps


def smooth_init(key: jax.Array, params: SmoothChainParams, mean: jax.Array,
                scale_tril: jax.Array) -> SmoothChainState:
    """(theta_0, theta_{-1}) from the stationary joint: x_0 = L z_0,
    x_{-1} = rho(1) x_0 + sqrt(1 - rho(1)^2) L z_1. ``scale_tril``: (d, d) the lower
    factor L of Sigma, or (d,) its diagonal. z_0 is drawn from ``key`` as
    :func:`gexplore.processes.chain.chain_init` draws it (the same theta_0 for the same
    key), z_1 from ``fold_in(key, 1)``; each step draws eps_t as ``chain_step`` does."""
    check_beta(params.beta, "beta (smooth_chain matched coherence)")
    co = coefficients(jnp.asarray(params.beta, mean.dtype))
    x0 = _scaled(scale_tril, jax.random.normal(key, mean.shape, mean.dtype))
    z1 = jax.random.normal(jax.random.fold_in(key, 1), mean.shape, mean.dtype)
    x_prev = co.rho1 * x0 + jnp.sqrt(jnp.maximum(1.0 - co.rho1**2, 0.0)) * _scaled(scale_tril, z1)
    return SmoothChainState(theta=mean + x0, previous=mean + x_prev)


def smooth_step(key: jax.Array, state: SmoothChainState, params: SmoothChainParams, mean: jax.Array,
                scale_tril: jax.Array) -> SmoothChainState:
    """theta_{t+1} = 2r theta_t - r^2 theta_{t-1} + (1 - r)^2 mu + c L eps_t."""
    co = coefficients(jnp.asarray(params.beta, mean.dtype))
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    theta = (2.0 * co.r * state.theta - co.r**2 * state.previous + (1.0 - co.r) ** 2 * mean
             + jnp.sqrt(co.c2) * _scaled(scale_tril, eps))
    return SmoothChainState(theta=theta, previous=state.theta)


smooth_chain = ExplorationScheme(init=smooth_init, step=smooth_step)


# ---------------------------------------------------------------- likelihood


def action_covariance(features: jax.Array, cov: jax.Array, beta: jax.Array) -> jax.Array:
    """(T, T) covariance of the actions a_t = s_t^T theta_t given the states:
    (S Sigma S^T) o E with E = :func:`correlation_matrix`. ``features`` S (T, d)."""
    return (features @ cov @ features.T) * correlation_matrix(beta, features.shape[0]).astype(features.dtype)


class _Carry(NamedTuple):
    m: jax.Array  # (2d,) predicted mean of (theta_t, theta_{t-1}) given a_0..a_{t-1}
    P: jax.Array  # (2d, 2d) its covariance
    M: jax.Array  # (2d, d) sensitivity d m / d mu


def kalman_filter(features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array,
                  ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(g (T, d), log-density increments (T,), floored (T,) bool) by a Kalman filter on
    the augmented state y_t = (theta_t, theta_{t-1}) (2d,).

    y_{t+1} = F y_t + B mu + w_t with F = [[2r I, -r^2 I], [I, 0]], B = [(1 - r)^2 I; 0],
    w_t ~ N(0, blockdiag(c^2 Sigma, 0)); y_0 ~ N((mu, mu), [[Sigma, rho1 Sigma],
    [rho1 Sigma, Sigma]]); observation a_t = s_t^T theta_t exactly. With the innovation
    e_t = a_t - s_t^T m_t and its variance S_t = s_t^T P_t[:d, :d] s_t,
    log p(a_0..a_t | s) = sum_{j<=t} log N(e_j; 0, S_j) and the prefix-score increment is
    g_t = e_t / S_t s_t^T (d m_t / d mu)[:d] (S_t does not depend on mu). Joseph-form
    update; S_t is floored at the dtype's smallest normal float, and ``floored`` says
    where (as :func:`gexplore.numerics.kalman.chain_filter`). ``features`` (T, d),
    ``actions`` (T,), ``mean`` (d,), ``cov`` Sigma (d, d), ``beta`` () matched coherence.
    """
    dtype = features.dtype
    d = mean.shape[0]
    co = coefficients(jnp.asarray(beta, dtype))
    eye = jnp.eye(d, dtype=dtype)
    zero = jnp.zeros((d, d), dtype)
    F = jnp.block([[2.0 * co.r * eye, -(co.r**2) * eye], [eye, zero]])
    B = jnp.concatenate([(1.0 - co.r) ** 2 * eye, zero], axis=0)
    Q = jnp.block([[co.c2 * cov, zero], [zero, zero]])

    def body(c: _Carry, inputs):
        s, a = inputs
        h = jnp.concatenate([s, jnp.zeros_like(s)])
        o = kalman_observe(h, a, c.m, c.P, c.M)
        P_next = F @ symmetrised(o.P) @ F.T + Q
        nxt = _Carry(m=F @ o.m + B @ mean, P=0.5 * (P_next + P_next.T), M=F @ o.M + B)
        return nxt, (o.g, o.logp, o.floored)

    P0 = jnp.block([[cov, co.rho1 * cov], [co.rho1 * cov, cov]])
    init = _Carry(m=jnp.concatenate([mean, mean]), P=P0, M=jnp.concatenate([eye, eye], axis=0))
    _, out = jax.lax.scan(body, init, (features, actions))
    return out


def log_likelihood(features, actions, mean, cov, beta) -> jax.Array:
    """log p(a_0..a_{T-1} | s) () of an episode's actions, by :func:`kalman_filter`."""
    return jnp.sum(kalman_filter(features, actions, mean, cov, beta)[1])


def parameter_scores(thetas: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array,
                     precision: jax.Array | None = None) -> jax.Array:
    """Increments (T, d) of grad_mu log p(theta_0..theta_t) of the parameter path.

    With x_t = theta_t - mu: theta_0 ~ N(mu, Sigma), theta_1 | theta_0 ~
    N(mu + rho1 x_0, (1 - rho1^2) Sigma), and for t >= 2 theta_t | past ~
    N(mu + 2r x_{t-1} - r^2 x_{t-2}, c^2 Sigma). So g_0 = Sigma^{-1} x_0,
    g_1 = Sigma^{-1}(x_1 - rho1 x_0) / (1 + rho1), and
    g_t = Sigma^{-1}(x_t - 2r x_{t-1} + r^2 x_{t-2}) (1 - r)^2 / c^2. At beta = 0 (c = 0,
    a constant path) the increments after g_0 are 0: PEPG. ``precision`` (d, d), if
    given, is Sigma^{-1}.
    """
    co = coefficients(jnp.asarray(beta, thetas.dtype))
    x = thetas - mean
    first = (x[1:2] - co.rho1 * x[:1]) / (1.0 + co.rho1)
    weight = jnp.where(co.c2 > 0.0, (1.0 - co.r) ** 2 / jnp.where(co.c2 > 0.0, co.c2, 1.0), 0.0)
    rest = (x[2:] - 2.0 * co.r * x[1:-1] + co.r**2 * x[:-2]) * weight
    raw = jnp.concatenate([x[:1], first, rest], axis=0)[: thetas.shape[0]]
    if precision is None:
        return jnp.linalg.solve(cov, raw.T).T
    return raw @ precision


def path_log_likelihood(thetas: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array) -> jax.Array:
    """log p(theta_0..theta_{T-1}) () of a parameter path (T, d), 0 < beta; the
    density whose mu-gradient :func:`parameter_scores` gives."""
    return jnp.sum(path_log_density(thetas, mean, cov, SmoothChainParams(beta)))


def path_log_density(thetas: jax.Array, mean: jax.Array, cov: jax.Array, params: SmoothChainParams) -> jax.Array:
    """log p(theta_t | theta_<t) (T,) of a parameter path (T, d): theta_0 ~ N(mu, Sigma),
    theta_1 | theta_0 ~ N(mu + rho1 x_0, (1 - rho1^2) Sigma), theta_t | past ~
    N(mu + 2r x_{t-1} - r^2 x_{t-2}, c^2 Sigma) with x = theta - mu; 0 < beta."""
    co = coefficients(jnp.asarray(params.beta, thetas.dtype))
    x = thetas - mean
    chol = jnp.linalg.cholesky(cov)
    d = thetas.shape[-1]
    innov = jnp.concatenate([x[:1], x[1:2] - co.rho1 * x[:1], x[2:] - 2.0 * co.r * x[1:-1] + co.r**2 * x[:-2]],
                            axis=0)[: thetas.shape[0]]
    scale = jnp.concatenate([jnp.ones((1,), thetas.dtype), jnp.reshape(1.0 - co.rho1**2, (1,)),
                             jnp.full((max(thetas.shape[0] - 2, 0),), co.c2, thetas.dtype)])[: thetas.shape[0]]
    z = jax.scipy.linalg.solve_triangular(chol, innov.T, lower=True)
    return -0.5 * (jnp.sum(z * z, axis=0) / scale + d * jnp.log(2.0 * jnp.pi * scale)
                   + 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol))))


def uses_parameter_scores(params: SmoothChainParams, estimator: str, beta_switch: float) -> jax.Array:
    """() bool: whether :func:`episode_scores_and_floor` uses the parameter-path form.

    With ``estimator = "parameter"``, or when the innovation variance c^2 (units of
    Sigma) is below the first-order chain's at ``beta_switch``, 2 b - b^2 with
    b = ``pg.beta_switch``: the noise-free Kalman form then loses accuracy as the
    chain's does below ``beta_switch``. c^2 ~ 32 beta^3 for small beta, so the default
    b = 1e-6 switches below beta = 0.0040. On 20 point-mass episodes the float32 action
    scores are within 4e-6 (relative) of float64 at beta = 0.1, within 0.5% for beta in
    [0.003, 0.01], 1.3% at 1e-3, and not all finite at 3e-4
    (``python -m benchmarks.smooth_tiny_beta``).
    """
    b = jnp.asarray(beta_switch, jnp.result_type(float))
    c2 = coefficients(jnp.asarray(params.beta, b.dtype)).c2
    return jnp.asarray(estimator == "parameter") | (c2 < 2.0 * b - b * b)


def episode_scores_and_floor(episode, mean: jax.Array, cov: jax.Array, params: SmoothChainParams,
                             estimator: str, beta_switch: float, precision: jax.Array | None = None,
                             ) -> tuple[jax.Array, jax.Array]:
    """(prefix-score increments (T, d), fraction () of floored Kalman innovations) of one
    episode (:class:`gexplore.core.rollout.Rollouts`, actions (T,) or (T, A), one Kalman
    filter per output as :func:`gexplore.numerics.kalman.filter_over_outputs`): the Kalman action form, or the
    parameter-path form where :func:`uses_parameter_scores` says so (the fraction is
    then 0), as for the first-order chain."""
    beta = jnp.asarray(params.beta, episode.features.dtype)
    param = parameter_scores(episode.thetas, mean, cov, beta, precision)
    zero = jnp.zeros((), param.dtype)
    if estimator == "parameter":
        return param, zero
    action, _, floored = filter_over_outputs(kalman_filter, episode.features, episode.actions, mean, cov, beta)
    use_param = uses_parameter_scores(params, estimator, beta_switch)
    return (jnp.where(use_param, param, action),
            jnp.where(use_param, zero, jnp.mean(floored.astype(param.dtype))))


def _scores(episodes, mean, cov, params, estimator, beta_switch, precision=None, constants=None):
    del constants
    scores, floor = jax.vmap(lambda ep: episode_scores_and_floor(ep, mean, cov, params, estimator, beta_switch,
                                                                 precision))(episodes)
    return scores, jnp.mean(floor)


SMOOTH_CHAIN = Process(
    name="smooth_chain", space="parameter",
    fields=(BETA._replace(doc="coherence of the first-order chain whose correlation time this matches"),),
    params=lambda values, dtype, dt=None, action_size=1: SmoothChainParams(jnp.asarray(values["beta"], dtype)),
    sampler=lambda horizon: smooth_chain,
    correlation=lambda params, T: correlation_matrix(params.beta, T),
    scores=_scores,
    uses_parameter_scores=uses_parameter_scores,
    path_log_density=path_log_density,
)
"""The smooth chain as a :class:`~gexplore.processes.base.Process` (parameters
:class:`SmoothChainParams`)."""
