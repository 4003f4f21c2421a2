"""The Gaussian Markov chain of Eq. 5 (Sec. 2), with f(beta)^2 = 2/beta - 1 written out::

    theta_0     ~ N(mu, Sigma)
    theta_{t+1} = (1 - beta) theta_t + beta mu + sqrt(2 beta - beta^2) chol(Sigma) eps_t

Every theta_t is marginally N(mu, Sigma) (Eq. 3) and Corr(theta_t, theta_{t+k}) =
(1 - beta)^k. beta = 1 draws fresh parameters every step (step-based exploration);
beta = 0 keeps one draw for the episode (episode-based). beta is traced, so a grid
over beta is a ``jax.vmap``.

The likelihood of a batch of episodes (Sec. 2.1, derivations in ``docs/PG.md``): the
exact prefix action likelihood by a Kalman filter (:func:`kalman_filter`, equal to the
Cholesky form :func:`prefix_scores_cholesky`), the parameter-path form
(:func:`prefix_scores_parameter`) used below ``pg.beta_switch``, the same computed
inside the rollout's loop (:func:`online_scores`), and the REPS fit's whitening of
actions with observation noise (:func:`kalman_whiten`). :data:`CHAIN` is the process.

Two samplers of the same law: :data:`beta_chain` (``init``/``step``, drawing each
step's normal from its own key) and, for a batch of episodes, one normal draw
advanced in the rollout's loop (:func:`chain_normals`, :func:`chain_driver`, a
:class:`~gexplore.processes.base.PathDriver`; another random stream, no random-number
generation inside the time loop). Shapes: T steps, d = P parameters.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.numerics.kalman import chain_filter, chain_filter_step, filter_over_outputs, kalman_observe
from gexplore.numerics.linalg import output_blocks, small_matvec, small_vecmat
from gexplore.processes.base import (ExplorationScheme, ParamField, PathDriver, Process, check_beta, driven_path,
                                     driven_paths, path_normals, sample_scheme, times_factor)
from gexplore.processes.likelihood import over_outputs, prefix_scores_gaussian, times_precision


class ChainState(NamedTuple):
    """State of the chain: ``theta`` (dim,), the parameters in force at this step."""

    theta: jax.Array



def chain_init(key: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array) -> ChainState:
    """theta_0 ~ N(mean, L L^T). ``beta`` is unused but kept for a uniform signature.

    ``scale_tril``: (d, d) the lower factor L, or (d,) its diagonal when L is diagonal.
    """
    del beta
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    return ChainState(theta=mean + times_factor(scale_tril, eps))


def chain_step(
    key: jax.Array, state: ChainState, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array
) -> ChainState:
    """One transition of Eq. 5: theta' = (1-b) theta + b mu + sqrt(2b - b^2) L eps.

    ``scale_tril`` as in :func:`chain_init`.
    """
    beta = jnp.asarray(beta, mean.dtype)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    scale = jnp.sqrt(jnp.maximum(2.0 * beta - beta**2, 0.0))
    theta = (1.0 - beta) * state.theta + beta * mean + scale * times_factor(scale_tril, eps)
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


def chain_driver(eps: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array) -> PathDriver:
    """The chain of Eq. 5 driven by given standard normals ``eps`` (T, d), in whitened
    form: z_0 = eps_0, z_t = (1 - beta) z_{t-1} + sqrt(2 beta - beta^2) eps_t,
    theta_t = mu + L z_t (in exact arithmetic :func:`gexplore.processes.chain.chain_step`'s recursion on the
    same normals), as a :class:`PathDriver` (noise 0).

    ``beta`` () or (d,) (one coherence per whitened dimension, as
    :data:`gexplore.processes.diagonal_chain.diagonal_chain`), each in [0, 1]; ``mean`` (d,);
    ``scale_tril`` L (d, d) or its diagonal (d,).
    """
    b = jnp.broadcast_to(jnp.asarray(beta, mean.dtype), mean.shape)
    keep, scale = 1.0 - b, jnp.sqrt(jnp.maximum(2.0 * b - b * b, 0.0))

    def times_factor(z):
        return scale_tril * z if scale_tril.ndim == 1 else small_matvec(scale_tril, z)

    def step(z, t):
        # eps is indexed here, not scanned over: under vmap its time axis is not the
        # leading one, and a scan over it would first transpose the whole batch
        e = jax.lax.dynamic_index_in_dim(eps, t, 0, keepdims=False)
        first = t == 0
        z = jnp.where(first, 0.0, keep) * z + jnp.where(first, 1.0, scale) * e
        return z, mean + times_factor(z), jnp.zeros((), mean.dtype)

    return PathDriver(jnp.zeros_like(mean), step, jnp.arange(eps.shape[0]))


def chain_path_from_normals(eps: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array) -> jax.Array:
    """The path theta_0..theta_{T-1} (T, d) of :func:`chain_driver` on ``eps`` (T, d)."""
    return driven_path(chain_driver(eps, beta, mean, scale_tril))


chain_normals = path_normals


def chain_paths(key: jax.Array, beta: jax.Array, mean: jax.Array, scale_tril: jax.Array, num_steps: int,
                num: int) -> jax.Array:
    """``num`` independent paths (num, T, d) of the chain of Eq. 5 from one draw of
    num x T x d standard normals (:func:`gexplore.processes.base.driven_paths`).

    The same law as ``num`` calls of :func:`sample_path`, but another random stream:
    one random call for the whole batch instead of one key per step, which keeps the
    random-number generation out of the time loop (the policy gradient's episodes).
    """
    check_beta(beta)
    return driven_paths(chain_driver, key, beta, mean, scale_tril, num_steps, num)


# ---------------------------------------------------------------- likelihood


def prefix_scores_cholesky(
    features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array
) -> jax.Array:
    """Prefix-score increments g (T, d) by the Cholesky form (docs/PG.md), beta > 0.

    ``features`` S (T, d), ``actions`` a (T,), ``mean`` mu (d,), ``cov`` Sigma_theta
    (d, d). grad_mu log p(a_0..a_t | s_0..s_t) = sum_{j<=t} g_j because L is lower
    triangular and its leading blocks are the Cholesky factors of Sigma's leading blocks.
    ``actions`` (T, A) with ``mean`` (P,), ``cov`` (P, P): per output, (T, P).
    """
    corr = correlation_matrix(beta, features.shape[0])

    def one(a, mu, c):
        return prefix_scores_gaussian(features, a, mu, (features @ c @ features.T) * corr)

    return over_outputs(one, actions, mean, cov)


def kalman_filter(
    features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array,
    *, with_floor: bool = False,
) -> tuple[jax.Array, ...]:
    """Kalman filter over the chain, returning (g (T, d), log-density increments (T,)).

    State-space form: theta_{t+1} = (1-beta) theta_t + beta mu + w_t,
    w_t ~ N(0, (2 beta - beta^2) Sigma_theta); a_t = s_t^T theta_t exactly. The
    innovation e_t = a_t - s_t^T m_t has variance S_t = s_t^T P_t s_t, and
    log p(a_0..a_t) = sum_{j<=t} log N(e_j; 0, S_j); since S_t does not depend on mu,
    g_t = e_t / S_t * s_t^T (d m_t / d mu) (:func:`gexplore.numerics.kalman.kalman_observe`).

    S_t is floored at the smallest normal float of the dtype (it reaches 0 or below
    only when the action covariance is singular in floating point). With
    ``with_floor=True`` a third output, (T,) bool, says at which steps the floor acted.

    ``actions`` (T, A), ``mean`` (P,), ``cov`` (P, P): one filter per output on its
    block; g (T, P) in vec(Theta) order, the log-density increments summed over
    outputs, the floor flag set where it acted for any output.
    """
    g, logp, floored = filter_over_outputs(chain_filter, features, actions, mean, cov, beta)
    return (g, logp, floored) if with_floor else (g, logp)


def prefix_scores_kalman(features, actions, mean, cov, beta) -> jax.Array:
    """Prefix-score increments g (T, d) by the Kalman filter; equal to the Cholesky form."""
    return kalman_filter(features, actions, mean, cov, beta)[0]


def prefix_scores_parameter(thetas: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array,
                            precision: jax.Array | None = None) -> jax.Array:
    """Increments (T, d) of grad_mu log p(theta_0..theta_t) (docs/PG.md).

    g_0 = Sigma^{-1}(theta_0 - mu); g_j = Sigma^{-1}(theta_j - (1-beta) theta_{j-1}
    - beta mu) / (2 - beta). At beta = 0 only g_0 is non-zero: PEPG. ``precision``
    (d, d), if given, is Sigma^{-1} and replaces the solve with ``cov``.
    """
    beta = jnp.asarray(beta, thetas.dtype)
    innov = thetas[1:] - (1.0 - beta) * thetas[:-1] - beta * mean
    raw = jnp.concatenate([(thetas[0] - mean)[None], innov / (2.0 - beta)], axis=0)
    return times_precision(raw, cov, precision)


def path_log_density(thetas: jax.Array, mean: jax.Array, cov: jax.Array, beta: jax.Array) -> jax.Array:
    """log p(theta_t | theta_{t-1}) (T,) of a path (T, d) of Eq. 5 (t = 0: log
    N(theta_0; mu, Sigma)), 0 < beta; the density whose mu-gradient
    :func:`prefix_scores_parameter` gives."""
    beta = jnp.asarray(beta, thetas.dtype)
    chol = jnp.linalg.cholesky(cov)
    fresh = 2.0 * beta - beta**2
    d = thetas.shape[-1]
    innov = jnp.concatenate([(thetas[0] - mean)[None],
                             thetas[1:] - (1.0 - beta) * thetas[:-1] - beta * mean], axis=0)
    scale = jnp.ones(thetas.shape[0], thetas.dtype).at[1:].set(fresh)
    z = jax.scipy.linalg.solve_triangular(chol, innov.T, lower=True)
    return -0.5 * (jnp.sum(z * z, axis=0) / scale + d * jnp.log(2.0 * jnp.pi * scale)
                   + 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol))))


def episode_scores_and_floor(
    episode, mean: jax.Array, cov: jax.Array, beta: jax.Array, estimator: str, beta_switch: float,
    precision: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(prefix-score increments (T, d) of one episode under ``estimator``, the fraction
    () of its steps at which the Kalman innovation variance was floored): the Kalman
    action form, or the parameter-path form with ``estimator = "parameter"`` or below
    ``beta_switch`` (the fraction is then 0)."""
    param = prefix_scores_parameter(episode.thetas, mean, cov, beta, precision)
    zero = jnp.zeros((), param.dtype)
    if estimator == "parameter":
        return param, zero
    action, _, floored = kalman_filter(episode.features, episode.actions, mean, cov, beta, with_floor=True)
    use_param = beta < beta_switch
    return (jnp.where(use_param, param, action),
            jnp.where(use_param, zero, jnp.mean(floored.astype(param.dtype))))


def episode_scores(episode, mean, cov, beta, estimator: str, beta_switch: float, precision=None) -> jax.Array:
    """The prefix-score increments (T, d) of :func:`episode_scores_and_floor`."""
    return episode_scores_and_floor(episode, mean, cov, beta, estimator, beta_switch, precision)[0]


def uses_parameter_scores(beta, estimator: str = "action", beta_switch: float = 1e-6) -> jax.Array:
    """() bool: the parameter-path form is used (the parameter estimator, or beta below
    ``beta_switch``)."""
    return jnp.asarray((estimator == "parameter") | (jnp.asarray(beta) < beta_switch))


def kalman_steps(mean: jax.Array, cov: jax.Array, beta: jax.Array, action_size: int = 1):
    """(init, step(carry, (s (F,), a () or (A,))) -> (carry, (g (P,), floored ()))): the
    chain's Kalman filter one step at a time, one filter per output on the blocks of
    ``cov`` (P, P) (block diagonal over the ``action_size`` outputs)."""
    if action_size == 1:
        init, step = chain_filter_step(mean, cov, beta)

        def one(c, inputs):
            s, a = inputs
            c, (g, _, floored) = step(c, (s, jnp.reshape(a, ())))
            return c, (g, floored)

        return init, one
    means, covs = mean.reshape(action_size, -1), output_blocks(cov, action_size)
    init = jax.vmap(lambda m, c: chain_filter_step(m, c, beta)[0])(means, covs)

    def many(c, inputs):
        s, a = inputs

        def per(ci, m, cv, ai):
            return chain_filter_step(m, cv, beta)[1](ci, (s, ai))

        c, (g, _, floored) = jax.vmap(per)(c, means, covs, a)
        return c, (g.reshape(-1), jnp.any(floored))

    return init, many


class OnlineCarry(NamedTuple):
    """Carry of :func:`online_scores`: ``kalman`` the filter's (None with the parameter
    estimator), ``prev_theta`` (P,) theta_{t-1}, ``t`` () int32 the step."""

    kalman: object
    prev_theta: jax.Array
    t: jax.Array


def online_scores(mean, cov, beta, estimator: str, beta_switch: float, action_size: int = 1, precision=None):
    """(init, step(carry, row) -> (carry, (g (P,), floored ()))): the increments of
    :func:`episode_scores_and_floor` one step at a time inside the rollout's loop
    (``row`` has ``features``, ``actions``, ``thetas`` of step t). ``precision``:
    Sigma^{-1} (P, P), default inv(cov); or, for a diagonal Sigma, its inverse's
    diagonal (P,) or one value (), so that a long parameter vector (the ES learner's
    network weights, :mod:`gexplore.es`) needs no (P, P) matrix. With ``estimator =
    "parameter"`` the step reads ``row.thetas`` only and ``cov`` may then be None when
    ``precision`` is given."""
    dtype = mean.dtype
    beta = jnp.asarray(beta, dtype)
    precision = jnp.linalg.inv(cov) if precision is None else precision
    use_param = jnp.asarray(estimator == "parameter") | (beta < beta_switch)
    kalman = None if estimator == "parameter" else kalman_steps(mean, cov, beta, action_size)
    zero = jnp.zeros((), dtype)
    init = OnlineCarry(None if kalman is None else kalman[0], mean, jnp.zeros((), jnp.int32))

    def step(c: OnlineCarry, row):
        theta = row.thetas
        raw = jnp.where(c.t == 0, theta - mean, (theta - (1.0 - beta) * c.prev_theta - beta * mean) / (2.0 - beta))
        # = precision raw (symmetric); a diagonal precision scales entry by entry
        g = raw * precision if jnp.ndim(precision) < 2 else small_vecmat(raw, precision)
        kc, floored = c.kalman, zero
        if kalman is not None:
            kc, (g_action, fl) = kalman[1](c.kalman, (row.features, row.actions))
            g = jnp.where(use_param, g, g_action)
            floored = jnp.where(use_param, 0.0, fl.astype(dtype))
        return OnlineCarry(kc, theta, c.t + 1), (g, floored)

    return init, step


def kalman_whiten(features, y, mask, d_diag, noise, beta):
    """L^{-1} y and log diag(L)^2 for L = chol(C), by a Kalman filter over the beta chain.

    The actions of a rollout are a linear-Gaussian state-space model: hidden
    x_t = theta_t - mu with x_0 ~ N(0, D), x_{t+1} = (1-beta) x_t + N(0, (2 beta - beta^2) D)
    (Eq. 5), observations f_t^T x_t + N(0, sigma_eff^2). Its covariance is C of Eq. 17, and
    the filter's standardised innovations of any sequence y are L^{-1} y, its innovation
    variances the squared Cholesky pivots [L]_jj^2. Padded steps are not observed (the
    state still moves through them, so the correlation of valid steps keeps its lag)
    and give z = 0, log pivot 0, as the identity rows of C do. O(H d^2 m) instead of
    the O(H^3) of the Cholesky form; the REPS fit uses it for few policy features.

    Args:
      features: (H, d). y: (H,) or (H, m) sequences to whiten. mask: (H,).
      d_diag: (d,). noise: () sigma_eff^2. beta: () coherence.

    Returns:
      (z like y, log_pivots (H,)).
    """
    vector = y.ndim == 1
    obs = y[:, None] if vector else y
    dtype = features.dtype
    keep = 1.0 - jnp.asarray(beta, dtype)
    fresh = (1.0 - keep**2) * jnp.diag(d_diag)

    def step(carry, inputs):
        mean, cov = carry                       # (d, m), (d, d): prior of x_t
        f, target, valid = inputs
        # Joseph form: cov - g pf^T cancels in float32 where D >> sigma_eff^2 (the balancing
        # task's D ~ 1e4, sigma 1: at beta = 0 it made the objective noisy at 5e-3 per
        # step, more than its curvature in log D)
        o = kalman_observe(f, target, mean, cov, noise=noise)
        mean = jnp.where(valid, o.m, mean)
        cov = jnp.where(valid, o.P, cov)
        z = jnp.where(valid, o.e / jnp.sqrt(o.S), 0.0)
        log_pivot = jnp.where(valid, jnp.log(o.S), 0.0)
        return (keep * mean, keep**2 * cov + fresh), (z, log_pivot)

    init = (jnp.zeros((features.shape[1], obs.shape[1]), dtype), jnp.diag(d_diag).astype(dtype))
    _, (z, log_pivots) = jax.lax.scan(step, init, (features, obs, mask > 0))
    return (z[:, 0] if vector else z), log_pivots


# ------------------------------------------------------------------- process


def _scores(episodes, mean, cov, beta, estimator, beta_switch, precision=None, constants=None):
    del constants
    scores, floor = jax.vmap(lambda ep: episode_scores_and_floor(ep, mean, cov, beta, estimator, beta_switch,
                                                                 precision))(episodes)
    return scores, jnp.mean(floor)


BETA = ParamField("beta", "coherence of Eq. 5: 1 fresh parameters every step, 0 one draw per episode",
                  0.0, 1.0, symbol="beta")

CHAIN = Process(
    name="chain", space="parameter", fields=(BETA,),
    params=lambda values, dtype, dt=None, action_size=1: jnp.asarray(values["beta"], dtype),
    sampler=lambda horizon: beta_chain,
    correlation=correlation_matrix,
    scores=_scores,
    uses_parameter_scores=uses_parameter_scores,
    path_log_density=lambda thetas, mean, cov, beta: path_log_density(thetas, mean, cov, beta),
    driver=chain_driver,
    online=online_scores,
    whiten=kalman_whiten,
)
"""The beta chain of Eq. 5 as a :class:`~gexplore.processes.base.Process`; its
parameters are the bare coherence beta ()."""
