"""Coherence as a quantity to learn: its parametrisation, the per-parameter chain, and
the exact likelihood's scores with respect to beta.

The chain with one coherence per parameter dimension, B = diag(beta_1..beta_d), is
built in the whitened coordinates z = L^{-1}(theta - mu), Sigma = L L^T::

    z_0 ~ N(0, I),   z_{t+1} = (I - B) z_t + (2B - B^2)^{1/2} eps_t,   theta_t = mu + L z_t,

so every z_t ~ N(0, I), every theta_t ~ N(mu, Sigma), and
Cov(theta_t, theta_{t+k}) = L (I - B)^k L^T, for any Sigma and B in [0, 1]^d. Equal
entries give Eq. 5 exactly (the same draws as :func:`gexplore.processes.chain.chain_step`).
The direct form theta_{t+1} - mu = (I - B)(theta_t - mu) + w would need
Cov(w) = Sigma - (I - B) Sigma (I - B) to be PSD: true for diagonal Sigma (where it
equals this chain) or equal betas, false in general (docs/BEYOND.md).

Shapes: T steps, d parameters; ``beta`` is () (one coherence) or (d,) (one per
parameter), and k = 1 or d is the number of coherence parameters.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.processes.base import ExplorationScheme, Process
from gexplore.processes.chain import BETA, chain_driver, correlation_matrix
from gexplore.numerics.kalman import kalman_observe, symmetrised
from gexplore.numerics.linalg import output_blocks

# ------------------------------------------------------------- parametrisation


def beta_from_logit(logit: jax.Array, beta_min: float) -> jax.Array:
    """beta = beta_min + (1 - beta_min) sigmoid(u), in [beta_min, 1]; same shape as ``logit`` u."""
    return beta_min + (1.0 - beta_min) * jax.nn.sigmoid(logit)


def dbeta_dlogit(logit: jax.Array, beta_min: float) -> jax.Array:
    """d beta / d u = (1 - beta_min) sigmoid(u) (1 - sigmoid(u)), elementwise."""
    p = jax.nn.sigmoid(logit)
    return (1.0 - beta_min) * p * (1.0 - p)


def logit_from_beta(beta: jax.Array, beta_min: float, margin: float) -> tuple[jax.Array, jax.Array]:
    """(u, moved): the logit of an initial beta and whether it had to be moved.

    p = (beta - beta_min) / (1 - beta_min) is moved into [margin, 1 - margin] so that
    u = logit(p) is finite (beta = 1 or beta <= beta_min have no finite logit);
    ``moved`` (bool, shape of ``beta``) says where that acted (``pg.beta_init_margin``).
    """
    p = (beta - beta_min) / (1.0 - beta_min)
    q = jnp.clip(p, margin, 1.0 - margin)
    return jnp.log(q) - jnp.log1p(-q), q != p


# ------------------------------------------------------------- the chain


class WhitenedChainState(NamedTuple):
    """``theta`` (d,) the parameters in force; ``z`` (d,) = L^{-1}(theta - mu)."""

    theta: jax.Array
    z: jax.Array


def _times_factor(scale_tril: jax.Array, z: jax.Array) -> jax.Array:
    return scale_tril * z if scale_tril.ndim == 1 else scale_tril @ z


def diagonal_init(key: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array) -> WhitenedChainState:
    """z_0 ~ N(0, I), theta_0 = mu + L z_0 (``scale_tril`` L (d, d) or its diagonal (d,))."""
    del beta
    z = jax.random.normal(key, mean.shape, mean.dtype)
    return WhitenedChainState(theta=mean + _times_factor(scale_tril, z), z=z)


def diagonal_step(key: jax.Array, state: WhitenedChainState, beta: jax.Array, mean: jax.Array,
                  scale_tril: jax.Array) -> WhitenedChainState:
    """z' = (1 - beta) z + sqrt(2 beta - beta^2) eps per dimension; theta' = mu + L z'.

    ``beta`` () or (d,), each entry in [0, 1].
    """
    b = jnp.broadcast_to(jnp.asarray(beta, mean.dtype), mean.shape)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    z = (1.0 - b) * state.z + jnp.sqrt(jnp.maximum(2.0 * b - b * b, 0.0)) * eps
    return WhitenedChainState(theta=mean + _times_factor(scale_tril, z), z=z)


diagonal_chain = ExplorationScheme(init=diagonal_init, step=diagonal_step)


def lag_covariance(scale_tril: jax.Array, beta: jax.Array, lag: int) -> jax.Array:
    """Cov(theta_t, theta_{t+lag}) = L (I - B)^lag L^T (d, d); lag 0 gives Sigma."""
    d = scale_tril.shape[0]
    keep = jnp.broadcast_to(1.0 - jnp.asarray(beta, scale_tril.dtype), (d,))
    return (scale_tril * keep**lag) @ scale_tril.T


def action_covariance(features: jax.Array, scale_tril: jax.Array, beta: jax.Array) -> jax.Array:
    """The (T, T) covariance of an episode's actions a_t = s_t^T theta_t given its
    ``features`` S (T, d): Sigma_jk = sum_i (L^T s_j)_i (L^T s_k)_i (1 - beta_i)^|j-k|.
    The dense reference of :func:`kalman_scores` (O(T^2 d))."""
    T, d = features.shape
    w = features @ scale_tril  # (T, d)
    keep = jnp.broadcast_to(1.0 - jnp.asarray(beta, features.dtype), (d,))
    lag = jnp.abs(jnp.arange(T)[:, None] - jnp.arange(T)[None, :])
    corr = jnp.where(lag[None] == 0, 1.0, keep[:, None, None] ** lag[None].astype(features.dtype))  # (d, T, T)
    return jnp.einsum("ji,ki,ijk->jk", w, w, corr)


# ------------------------------------------------------------- the likelihood


class _Carry(NamedTuple):
    m: jax.Array  # (d,) predicted mean of z_t given a_0..a_{t-1}
    P: jax.Array  # (d, d) its covariance
    M: jax.Array  # (d, d) d m / d mu
    dm: jax.Array  # (k, d) d m / d beta_k
    dP: jax.Array  # (k, d, d) d P / d beta_k


def _directions(beta: jax.Array, d: int, dtype) -> tuple[jax.Array, jax.Array]:
    """(beta broadcast to (d,), D (k, d)): row k says which entries of B move with beta_k."""
    beta = jnp.asarray(beta, dtype)
    D = jnp.eye(d, dtype=dtype) if beta.ndim == 1 else jnp.ones((1, d), dtype)
    return jnp.broadcast_to(beta, (d,)), D


def kalman_scores(features: jax.Array, actions: jax.Array, mean: jax.Array, scale_tril: jax.Array,
                  beta: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Exact prefix scores of the actions with respect to mu and beta, by a Kalman filter.

    State z_t (whitened parameters), z_{t+1} = A z_t + w_t with A = I - B and
    Cov(w_t) = Q = 2B - B^2; observation a_t = s_t^T mu + (L^T s_t)^T z_t, exact.
    With innovation e_t and its variance S_t, log p(a_0..a_t) = sum_{j<=t} log N(e_j; 0,
    S_j) (Sec. 2.1's prefix likelihood). Besides d m_t / d mu (as in
    :func:`gexplore.pg.kalman_filter`) the filter carries d m_t / d beta_k and
    d P_t / d beta_k, so that

        h_t = d log N(e_t; 0, S_t) / d beta_k = -dS/(2S) (1 - e^2/S) - e de/S,

    with de = -(L^T s)^T dm, dS = (L^T s)^T dP (L^T s), and through the update
    dm+ = dm + dK e + K de, dP+ = J dP J^T (J = I - K (L^T s)^T, K the gain), then
    dm' = dA m+ + A dm+, dP' = dA P+ A + A P+ dA + A dP+ A + dQ with
    dA = -diag(D_k), dQ = diag(D_k (2 - 2 beta)).

    ``features`` S (T, d), ``actions`` a (T,), ``mean`` mu (d,), ``scale_tril`` L (d, d),
    ``beta`` () or (d,). Returns (g (T, d) mu-score increments, h (T, k) beta-score
    increments, log-density increments (T,), floored (T,) bool: S_t was raised to the
    smallest normal float, as in :func:`gexplore.pg.kalman_filter`).

    Several actions: ``actions`` (T, A), ``mean`` (P,) = vec(M), ``scale_tril`` (P, P)
    block diagonal over outputs, ``beta`` () or (P,): one filter per output on its
    block (outputs independent, as in :mod:`gexplore.pg.scores`); g (T, P) and, per
    parameter, h (T, P) in vec(Theta) order; a scalar beta's h summed over outputs,
    (T, 1); logp summed; floored where any output's was.
    """
    if actions.ndim == 2 and actions.shape[-1] == 1:
        actions = actions[:, 0]
    if actions.ndim == 1:
        return _kalman_scores_one(features, actions, mean, scale_tril, beta)
    A = actions.shape[-1]
    beta = jnp.asarray(beta, features.dtype)
    betas = beta.reshape(A, -1) if beta.ndim == 1 else jnp.broadcast_to(beta, (A,))
    g, h, logp, floored = jax.vmap(lambda a, m, L, b: _kalman_scores_one(features, a, m, L, b), in_axes=(1, 0, 0, 0))(
        actions, mean.reshape(A, -1), output_blocks(scale_tril, A), betas)
    join = lambda x: jnp.moveaxis(x, 0, -2).reshape(x.shape[1], -1)
    h = join(h) if beta.ndim == 1 else jnp.sum(h, axis=0)
    return join(g), h, jnp.sum(logp, axis=0), jnp.any(floored, axis=0)


def _kalman_scores_one(features, actions, mean, scale_tril, beta):
    """:func:`kalman_scores` of one output."""
    dtype = features.dtype
    d = mean.shape[0]
    b, D = _directions(beta, d, dtype)
    k = D.shape[0]
    keep = 1.0 - b
    AA = jnp.outer(keep, keep)
    eye = jnp.eye(d, dtype=dtype)
    dQ = jax.vmap(jnp.diag)(D * (2.0 - 2.0 * b))  # (k, d, d)
    white = features @ scale_tril  # (T, d): rows (L^T s_t)^T

    def body(c: _Carry, inputs):
        s, w, a = inputs
        # a - s^T mu = w^T z + 0 observes the whitened state z; d e / d mu = -(s + M^T w)
        o = kalman_observe(w, a - s @ mean, c.m, c.P, c.M)
        e, S = o.e, o.S
        g = (e / S) * s + o.g
        K = c.P @ w / S
        J = eye - jnp.outer(K, w)
        dS = jnp.einsum("i,kij,j->k", w, c.dP, w)
        de = -(c.dm @ w)
        h = -0.5 * dS / S * (1.0 - e * e / S) - e * de / S
        dK = (c.dP @ w - dS[:, None] * K[None, :]) / S
        m_post = o.m
        M_post = o.M - jnp.outer(K, s)
        P_post = symmetrised(o.P)
        dm_post = c.dm + dK * e + de[:, None] * K[None, :]
        dP_post = jnp.einsum("ij,kjl,ml->kim", J, c.dP, J)
        dAP = -D[:, :, None] * keep[None, None, :] * P_post[None]
        nxt = _Carry(
            m=keep * m_post,
            P=AA * P_post + jnp.diag(2.0 * b - b * b),
            M=keep[:, None] * M_post,
            dm=-D * m_post[None, :] + keep[None, :] * dm_post,
            dP=dAP + jnp.swapaxes(dAP, 1, 2) + AA[None] * dP_post + dQ,
        )
        return nxt, (g, h, o.logp, o.floored)

    zeros = jnp.zeros((d,), dtype)
    init = _Carry(m=zeros, P=eye, M=jnp.zeros((d, d), dtype), dm=jnp.zeros((k, d), dtype),
                  dP=jnp.zeros((k, d, d), dtype))
    _, (g, h, logp, floored) = jax.lax.scan(body, init, (features, white, actions))
    return g, h, logp, floored


def parameter_scores(thetas: jax.Array, mean: jax.Array, whitening: jax.Array,
                     beta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Prefix scores of the parameter path theta_0..theta_t with respect to mu and beta.

    With z_t = W (theta_t - mu) (``whitening`` W = L^{-1}, (d, d)), c = 2 beta - beta^2
    and r_j = z_j - (1 - beta) z_{j-1} (j >= 1), the path density is
    N(z_0; 0, I) prod_j N(r_j; 0, diag(c)) (times the constant |W|), so
    g_0 = W^T z_0, g_j = W^T (r_j / (2 - beta)) and, per dimension,
    h_j = -c'/(2c) - r_j z_{j-1}/c + r_j^2 c'/(2c^2) with c' = 2 - 2 beta (h_0 = 0;
    summed over dimensions for a scalar beta). Equal entries give
    :func:`gexplore.pg.prefix_scores_parameter`. ``thetas`` (T, d); returns (g (T, d),
    h (T, k)). Needs beta > 0 (c = 0 at beta = 0).
    """
    dtype = thetas.dtype
    d = mean.shape[0]
    b, D = _directions(beta, d, dtype)
    z = (thetas - mean) @ whitening.T
    r = z[1:] - (1.0 - b) * z[:-1]
    c = 2.0 * b - b * b
    dc = 2.0 - 2.0 * b
    raw = jnp.concatenate([z[:1], r / (2.0 - b)], axis=0)
    per_dim = -0.5 * dc / c - r * z[:-1] / c + 0.5 * r * r * dc / (c * c)  # (T-1, d)
    h = jnp.concatenate([jnp.zeros((1, d), dtype), per_dim], axis=0) @ D.T
    return raw @ whitening, h


def episode_scores(episode, mean: jax.Array, scale_tril: jax.Array, whitening: jax.Array, beta: jax.Array,
                   estimator: str, beta_switch: float) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(g (T, d), h (T, k), floored fraction ()) of one episode under ``estimator``.

    ``"action"``: :func:`kalman_scores`, unless the smallest entry of beta is below
    ``beta_switch``, where the parameter-path form is used (as in
    :func:`gexplore.pg.episode_scores`); ``"parameter"``: :func:`parameter_scores`.
    The floored fraction is 0 whenever the Kalman form is not used.
    """
    g_par, h_par = parameter_scores(episode.thetas, mean, whitening, beta)
    zero = jnp.zeros((), g_par.dtype)
    if estimator == "parameter":
        return g_par, h_par, zero
    g, h, _, floored = kalman_scores(episode.features, episode.actions, mean, scale_tril, beta)
    use_param = jnp.min(jnp.asarray(beta)) < beta_switch
    return (jnp.where(use_param, g_par, g), jnp.where(use_param, h_par, h),
            jnp.where(use_param, zero, jnp.mean(floored.astype(g.dtype))))


def _scores(episodes, mean, cov, beta, estimator, beta_switch, precision=None, constants=None):
    del constants
    scale_tril = jnp.linalg.cholesky(cov)
    whitening = jnp.linalg.inv(scale_tril) if precision is None else scale_tril.T @ precision
    g, _, floor = jax.vmap(lambda ep: episode_scores(ep, mean, scale_tril, whitening, beta, estimator,
                                                     beta_switch))(episodes)
    return g, jnp.mean(floor)


def _correlation(beta, num_steps):
    if jnp.ndim(beta):
        raise ValueError("the diagonal chain with one beta per whitened direction has no single temporal "
                         "correlation; lag_covariance gives its covariance at each lag")
    return correlation_matrix(beta, num_steps)


DIAGONAL_CHAIN = Process(
    name="diagonal_chain", space="parameter",
    fields=(BETA._replace(doc="coherence per whitened parameter direction, () or (d,), each in [0, 1]"),),
    params=lambda values, dtype, dt=None, action_size=1: jnp.asarray(values["beta"], dtype),
    sampler=lambda horizon: diagonal_chain,
    correlation=_correlation,
    scores=_scores,
    uses_parameter_scores=lambda beta, estimator="action", beta_switch=1e-6: jnp.asarray(
        (estimator == "parameter") | (jnp.min(jnp.asarray(beta)) < beta_switch)),
    driver=chain_driver,
)
"""The chain with one coherence per whitened direction as a
:class:`~gexplore.processes.base.Process` (the learned-beta learner's with
``pg.beta_per_parameter``); not in the table of names, as a scalar beta makes it the
chain of Eq. 5."""
