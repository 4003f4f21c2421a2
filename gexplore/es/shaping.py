"""Fitness shaping of the ES learner: what each episode's return counts in the gradient.

``"centered_rank"`` (Salimans et al. 2017, OpenAI ES; Wierstra et al. 2014, NES): the
E returns of one step index are replaced by their ranks, scaled to [-0.5, 0.5],

    u_i = rank_i / (E - 1) - 1/2,   rank_i = #{j : R_j < R_i} + (#{j : R_j = R_i} - 1) / 2,

ties sharing their mean rank (so episodes with equal returns, e.g. all fallen by step
t, weigh the same). ``"none"``: u_i = R_i - mean_j R_j (the per-step mean baseline of
the policy gradient, :func:`gexplore.pg.scores.gradient_from_scores`). Either way
sum_i u_i = 0. Shapes: returns (E,) or (E, T) -> the same, shaped over the first axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def centered_ranks(returns: jax.Array) -> jax.Array:
    """u (E, ...) of ``returns`` (E, ...): centred ranks over axis 0, ties averaged
    (module docstring); E >= 2."""
    E = returns.shape[0]

    def one(r):   # (E,) -> (E,)
        s = jnp.sort(r)
        below = jnp.searchsorted(s, r, side="left")
        upto = jnp.searchsorted(s, r, side="right")
        rank = 0.5 * (below + upto - 1).astype(r.dtype)
        return rank / (E - 1) - 0.5

    flat = returns.reshape(E, -1)
    return jax.vmap(one, in_axes=1, out_axes=1)(flat).reshape(returns.shape)


def shaped(returns: jax.Array, shaping: str) -> jax.Array:
    """The shaped returns u (E, ...) of ``returns`` (E, ...) under ``shaping``
    (``"centered_rank"`` or ``"none"``), over axis 0."""
    if shaping == "centered_rank":
        return centered_ranks(returns)
    if shaping == "none":
        return returns - jnp.mean(returns, axis=0, keepdims=True)
    raise ValueError(f"es.shaping must be 'centered_rank' or 'none', got {shaping!r}")
