"""Gaussian action likelihoods that every process's scores build on (Sec. 2.1).

An episode's actions given its states are Gaussian under every process of gexplore:
a ~ N(S mu, Sigma_a) with ``features`` S (T, d) and the process's action covariance
Sigma_a (T, T) (:func:`action_covariance`). The prefix-score increments g (T, d) of
grad_mu log p(a_0..a_t | s_0..s_t) = sum_{j<=t} g_j follow from the lower Cholesky
factor of Sigma_a (:func:`prefix_scores_gaussian`); the processes give faster forms
of the same numbers (a Kalman filter, an O(T) AR(1) form, a precomputed whitener).

Several actions. ``actions`` (T,) is one output; (T, A) are A outputs of the policy
a = phi(s)^T Theta (:mod:`gexplore.core.policies`), with ``mean`` (P,) = vec(M) and a
parameter covariance (P, P) block diagonal over outputs. The outputs' action sequences
are then independent, and the action-form scores are computed per output
(:func:`over_outputs`) and stacked in vec(Theta) order, (T, P).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gexplore.numerics.linalg import join_outputs, output_blocks


def over_outputs(score, actions: jax.Array, mean: jax.Array, *blocks):
    """``score(a (T,), mu (F,), *blocks)`` -> (T, F) applied per action output, joined.

    ``actions`` (T,) or (T, A); ``mean`` (P,) = vec(M), P = F A. Each of ``blocks`` is
    either a (P, P) matrix over vec(Theta), of which output k gets its (F, F) diagonal
    block (:func:`gexplore.numerics.linalg.output_blocks`), or a scalar / (A,) vector,
    of which output k gets entry k. Returns (T, P): output k's scores in columns
    k F .. (k+1) F - 1 (vec(Theta) order). With one output (A = 1 or actions (T,))
    ``score`` is called once on the arrays as given.
    """
    if actions.ndim == 2 and actions.shape[-1] == 1:
        actions = actions[:, 0]
    if actions.ndim == 1:
        blocks = tuple(jnp.reshape(b, ()) if jnp.ndim(b) == 1 else b for b in blocks)
        return score(actions, mean, *blocks)
    A = actions.shape[-1]
    per = tuple(output_blocks(b, A) if jnp.ndim(b) == 2 else jnp.broadcast_to(jnp.asarray(b), (A,))
                for b in blocks)
    out = jax.vmap(score, in_axes=(1, 0) + (0,) * len(per))(actions, mean.reshape(A, -1), *per)
    return join_outputs(out)


def prefix_scores_gaussian(features: jax.Array, actions: jax.Array, mean: jax.Array,
                           action_cov: jax.Array) -> jax.Array:
    """Prefix-score increments g (T, d) of a ~ N(S mu, Sigma_a) for any positive
    definite ``action_cov`` Sigma_a (T, T) (Sec. 2.1 with the process's covariance).

    ``features`` S (T, d), ``actions`` a (T,), ``mean`` mu (d,). With L = chol(Sigma_a),
    z = L^{-1}(a - S mu) and G = L^{-1} S, g_j = z_j G_j and
    grad_mu log p(a_0..a_t | s_0..s_t) = sum_{j<=t} g_j. ``actions`` (T, A) with
    ``mean`` (P,): A independent outputs with the same Sigma_a, scores (T, P).
    """
    return prefix_scores_from_cholesky(features, actions, mean, jnp.linalg.cholesky(action_cov))


def prefix_scores_from_cholesky(features: jax.Array, actions: jax.Array, mean: jax.Array,
                                chol: jax.Array) -> jax.Array:
    """:func:`prefix_scores_gaussian` given the lower Cholesky factor (T, T) of Sigma_a,
    so that a factor that does not depend on the states is computed once per batch."""
    solve = lambda b: jax.scipy.linalg.solve_triangular(chol, b, lower=True)
    G = solve(features)
    return over_outputs(lambda a, mu: solve(a - features @ mu)[:, None] * G, actions, mean)


def prefix_scores_whitened(features: jax.Array, actions: jax.Array, mean: jax.Array,
                           whitener: jax.Array) -> jax.Array:
    """:func:`prefix_scores_gaussian` given W = L^{-1} (T, T), the inverse of the lower
    Cholesky factor of Sigma_a: z = W (a - S mu), G = W S, g_j = z_j G_j. Matrix
    products only, for a Sigma_a that is a constant of the run."""
    G = whitener @ features
    return over_outputs(lambda a, mu: (whitener @ (a - features @ mu))[:, None] * G, actions, mean)


def times_precision(raw: jax.Array, cov: jax.Array, precision: jax.Array | None) -> jax.Array:
    """Rows of ``raw`` (T, d) times Sigma^{-1}: a solve with ``cov`` (d, d), or a
    product with ``precision`` (d, d) = Sigma^{-1} where given."""
    if precision is None:
        return jnp.linalg.solve(cov, raw.T).T
    return raw @ precision


def gpomdp_scores(features: jax.Array, actions: jax.Array, mean: jax.Array, cov: jax.Array) -> jax.Array:
    """G(PO)MDP increments (T, d) of the marginal policy N(a; s^T mu, s^T Sigma s), fresh
    parameters every step (per output for ``actions`` (T, A): (T, P))."""

    def one(a, mu, c):
        var = jnp.einsum("td,de,te->t", features, c, features)
        return ((a - features @ mu) / var)[:, None] * features

    return over_outputs(one, actions, mean, cov)


def pepg_scores(thetas: jax.Array, mean: jax.Array, cov: jax.Array) -> jax.Array:
    """PEPG increments (T, d): Sigma^{-1}(theta_0 - mu) at t = 0, zero after (one
    parameter draw per episode)."""
    first = jnp.linalg.solve(cov, thetas[0] - mean)
    return jnp.zeros_like(thetas).at[0].set(first)
