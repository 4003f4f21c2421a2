"""The one Kalman filter of actions under a linear-Gaussian parameter process.

An episode's actions a_t = h_t^T x_t observe, exactly (no observation noise), a state
x_t that follows a linear-Gaussian process whose mean depends on the policy mean mu.
:func:`kalman_observe` is the measurement update every filter of gexplore shares (the
chain of Eq. 5 here, the smooth chain in :mod:`gexplore.processes.smooth_chain`):
the innovation e_t = a_t - h_t^T m_t, its variance S_t = h_t^T P_t h_t, the
log-density increment log N(e_t; 0, S_t), and the prefix-score increment
g_t = e_t / S_t h_t^T (d m_t / d mu) (S_t does not depend on mu). The covariance
update is in Joseph form, which keeps P symmetric positive semi-definite in floating
point; S_t is floored at the dtype's smallest normal float, and the filters say where.

:func:`chain_filter` is the filter of the chain's theta_t (Eq. 5); :func:`filter_over_outputs`
runs a one-output filter per action output of a policy a = phi(s)^T Theta whose
parameter covariance is block diagonal over outputs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.numerics.linalg import (SMALL_STATE, entries, from_entries, join_outputs, joseph_update, minus, outer,
                                      output_blocks, plus, scaled, small_matvec, small_vecmat, transposed)

__all__ = ["FilterCarry", "Observation", "chain_filter", "chain_filter_step", "filter_over_outputs", "kalman_observe",
           "symmetrised"]


class FilterCarry(NamedTuple):      # arrays, or their entries (:func:`chain_filter_step`)
    m: jax.Array  # (d,) predicted mean of theta_t given a_0..a_{t-1}
    P: jax.Array  # (d, d) its covariance
    M: jax.Array  # (d, d) sensitivity d m / d mu


def filter_over_outputs(filter_one, features, actions, mean, cov, beta):
    """``filter_one(features (T, F), a (T,), mu (F,), cov (F, F), beta)`` -> (g (T, F),
    logp (T,), floored (T,)) run on each action output's block: ``actions`` (T,) or
    (T, A), ``mean`` (P,), ``cov`` (P, P) block diagonal over outputs. Returns g (T, P)
    in vec(Theta) order, logp summed over outputs, floored where any output's was."""
    if actions.ndim == 2 and actions.shape[-1] == 1:
        actions = actions[:, 0]
    if actions.ndim == 1:
        return filter_one(features, actions, mean, cov, beta)
    A = actions.shape[-1]
    g, logp, floored = jax.vmap(lambda a, m, c: filter_one(features, a, m, c, beta), in_axes=(1, 0, 0))(
        actions, mean.reshape(A, -1), output_blocks(cov, A))
    return join_outputs(g), jnp.sum(logp, axis=0), jnp.any(floored, axis=0)


class Observation(NamedTuple):
    """One measurement update (:func:`kalman_observe`). ``g`` (d,): the prefix-score
    increment e / S h^T M (None without a sensitivity M); ``logp`` (): log N(e; 0, S)
    (per column for several sequences); ``floored`` () bool: S was below the dtype's
    smallest normal float and raised to it; ``e`` () or (k,): the innovation;
    ``S`` (): its variance; ``m``, ``M``, ``P``: the posterior mean (n,) or (n, k),
    sensitivity (n, d) (None without M) and covariance (n, n), Joseph form, not
    symmetrised (the filters symmetrise their prediction where they need it)."""

    g: object
    logp: jax.Array
    floored: jax.Array
    e: jax.Array
    S: jax.Array
    m: object
    M: object
    P: object


def kalman_observe(h, a, m, P, M=None, noise=None) -> Observation:
    """The measurement update of a scalar observation a = h^T x + v of x ~ N(m, P),
    v ~ N(0, ``noise``) (exact without ``noise``), whose mean may depend on mu through
    M = d m / d mu. e = a - h^T m, S = h^T P h (+ noise), K = P h / S; m + K e and
    the covariance (I - K h^T) P (I - h K^T) (+ noise K K^T) in Joseph form; with M,
    g = e / S h^T M and M - K h^T M. ``h`` (n,), ``P`` (n, n), ``M`` (n, d) as arrays
    or all as entries (:func:`gexplore.numerics.linalg.entries`, n <= SMALL_STATE);
    ``a`` () with ``m`` (n,), or k sequences observed at once, ``a`` (k,) with ``m``
    (n, k) (arrays). Every Kalman filter of gexplore (the chain's, the smooth chain's,
    the diagonal chain's, the REPS fit's whitening) runs this update."""
    tiny = jnp.finfo(jax.tree.leaves(P)[0].dtype).tiny
    Ph = small_matvec(P, h)
    S_raw = small_vecmat(h, Ph)
    if noise is None:
        S = jnp.maximum(S_raw, tiny)
    else:   # S >= noise > 0: the floor is for exact observations
        S_raw = S = S_raw + noise
    e = a - small_vecmat(h, m)
    logp = -0.5 * (jnp.log(2.0 * jnp.pi * S) + e * e / S)
    K = jax.tree.map(lambda v: v / S, Ph)
    P_post = joseph_update(P, h, K, noise)   # A P A^T (+ noise K K^T) with A = I - K h^T
    m_post = plus(m, scaled(e, K)) if jnp.ndim(e) == 0 else m + outer(K, e)
    g = M_post = None
    if M is not None:
        hM = small_vecmat(h, M)
        g = scaled(e / S, hM)
        M_post = minus(M, outer(K, hM))
    return Observation(g, logp, S_raw < tiny, e, S, m_post, M_post, P_post)


def symmetrised(P):
    """(P + P^T) / 2 of an array or entries."""
    return jax.tree.map(lambda u, v: 0.5 * (u + v), P, transposed(P))


def chain_filter_step(mean, cov, beta, noise=None):
    """(init carry, step(carry, (s (F,), a ())) -> (carry, (g (F,), logp (), floored ())))
    of the chain's filter of one output: the update of :func:`kalman_observe`, then the
    prediction theta_{t+1} = (1-beta) theta_t + beta mu + w_t. For F <= SMALL_STATE
    the carry holds its state as entries (:func:`gexplore.numerics.linalg.entries`).
    ``noise`` (), if given: the actions are a_t = s_t^T theta_t + v_t with white
    v_t ~ N(0, noise) (the PPO learner's ``ppo.base_std``); None: exact observations."""
    beta = jnp.asarray(beta, mean.dtype)
    eye = jnp.eye(mean.shape[0], dtype=mean.dtype)
    keep = 1.0 - beta
    fresh = 2.0 * beta - beta**2
    small = mean.shape[0] <= SMALL_STATE
    as_state = entries if small else (lambda x: x)
    mean_s, cov_s, eye_s = as_state(mean), as_state(cov), as_state(eye)

    def step(c: FilterCarry, inputs):
        s, a = inputs
        o = kalman_observe(as_state(s), a, c.m, c.P, c.M, noise)
        nxt = FilterCarry(
            m=jax.tree.map(lambda u, v: keep * u + beta * v, o.m, mean_s),
            P=jax.tree.map(lambda u, v: keep**2 * u + fresh * v, symmetrised(o.P), cov_s),
            M=jax.tree.map(lambda u, v: keep * u + beta * v, o.M, eye_s),
        )
        return nxt, (from_entries(o.g) if small else o.g, o.logp, o.floored)

    return FilterCarry(m=mean_s, P=cov_s, M=eye_s), step


def chain_filter(features, actions, mean, cov, beta, noise=None):
    """The chain's filter of one output: (g (T, F), logp (T,), floored (T,)); ``noise``
    as in :func:`chain_filter_step`."""
    init, step = chain_filter_step(mean, cov.astype(mean.dtype), jnp.asarray(beta, features.dtype), noise)
    _, (g, logp, floored) = jax.lax.scan(step, init, (features, actions))
    return g, logp, floored
