"""The REPS dual (Eq. 8-12) of the tactile hand for features in goal blocks.

v is (G, K), one block per target grip; the blocks couple only through the dual's
normaliser, so L-BFGS solves it (docs/HAND_REPS.md). Used by :mod:`gexplore.reps.hand`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from gexplore.numerics.linalg import blocked_cholesky_clamped, blocked_solve_lower, full_precision, solve_lower
from gexplore.reps.dual import (
    DualHealth, DualSolution, finish_dual, log_eta_for_kl, masked_log_mean_exp, standardise_rewards, whiten_rows,
)
from gexplore.numerics.solvers import minimize


@full_precision
def solve_block_dual(
    rewards: jax.Array, dphi: jax.Array, epsilon, mask: jax.Array, *,
    eta_bounds=(1e-4, 1e4), dual_ridge: float = 1e-3, whiten_floor: float = 1e-6, maxiter: int = 100,
    reset: jax.Array | None = None, start_features: jax.Array | None = None, standardise: bool = True,
    tol: float = 1e-5,
) -> DualSolution:
    """The REPS dual (Eq. 8-12) for features in goal blocks (docs/HAND_REPS.md).

    Args:
      rewards: (G, N) r of the N samples whose target is goal g.
      dphi: (G, N, K) the feature difference in the sample's own block g (the full
        3 K-dimensional difference is this row in block g, zeros elsewhere, plus the
        reset term below).
      epsilon: () KL bound. mask: (G, N) valid samples; masked entries may hold anything.
      eta_bounds: eta in units of the rewards' std. dual_ridge, whiten_floor: see
        docs/HAND_REPS.md. maxiter: L-BFGS iterations; tol: its gradient tolerance.
      reset: (G, N) 1 at samples whose successor is a reset (the last step of a
        rollout); None: none is. start_features: (G, K) with reset, the blocks of
        E[phi(s0, g0)] over the start distribution (block h: P(g0 = h) E[rff(s0) | h]);
        a reset sample's full difference gets this vector added in every block.
      standardise: solve in units of the rewards' std (True) or in their own.

    Returns:
      :class:`DualSolution` with eta (), v (G, K) per goal block, weights (G, N)
      (mean one over valid samples, 0 at masked ones), kl () and its
      :class:`~gexplore.reps.dual.DualHealth`, whose residual and gradient are those of
      the full (1 + G K)-dimensional dual. Jittable and vmappable; a non-finite result
      gives uniform weights on the valid samples.
    """
    G, N, K = dphi.shape
    dtype = jnp.result_type(rewards.dtype, dphi.dtype, jnp.float32)
    m = (mask > 0).astype(dtype)
    x = jnp.where(m[..., None] > 0, dphi.astype(dtype), 0.0)
    z, scale = standardise_rewards(rewards.astype(dtype), m)
    if not standardise:
        z, scale = jnp.where(m > 0, rewards.astype(dtype), 0.0), jnp.ones((), dtype)

    whiten = lambda xg, mg: whiten_rows(xg, mg, whiten_floor, blocked_cholesky_clamped, blocked_solve_lower, True)
    chol, xw, clamped = jax.vmap(whiten)(x, m)                            # (G, K, K), (G, N, K), (G,)
    if reset is None:
        rs, cw = jnp.zeros((G, N), dtype), jnp.zeros((G, K), dtype)
    else:
        rs = jnp.where(m > 0, reset.astype(dtype), 0.0)
        cw = jax.vmap(solve_lower)(chol, start_features.astype(dtype))    # (G, K) whitened start blocks
    eps = jnp.asarray(epsilon, dtype)
    log_lo, log_hi = (jnp.log(jnp.asarray(b, dtype)) for b in eta_bounds)
    zf, mf = z.reshape(-1), m.reshape(-1)

    def deltas(vw):
        return (z + jnp.einsum("gnk,gk->gn", xw, vw) + rs * jnp.sum(cw * vw)).reshape(-1)

    def dual(params):
        log_eta, vw = params
        eta = jnp.exp(log_eta)
        delta = deltas(vw)
        return eta * eps + eta * masked_log_mean_exp(delta / eta, mf) + 0.5 * dual_ridge * jnp.sum(vw**2)

    inf = jnp.full((G, K), jnp.inf, dtype)
    start = (log_eta_for_kl(zf, mf, eps, log_lo, log_hi), jnp.zeros((G, K), dtype))
    out = minimize(dual, start, (log_lo, -inf), (log_hi, inf), maxiter, tol)
    _, vw = out.params
    delta = deltas(vw)
    log_eta = log_eta_for_kl(delta, mf, eps, log_lo, log_hi)
    v = scale * jax.vmap(lambda c, w: solve_lower(c, w, transpose=True))(chol, vw)
    sol = finish_dual(delta, mf, log_eta, scale, v, eta_bounds[1])
    weights = sol.weights.reshape(G, N)
    # health at full size: the full gradient (eta entry projected onto its bounds) and
    # the constraint residual over all G K whitened feature differences
    g_eta, g_v = jax.grad(dual)((log_eta, vw))
    lo_b, hi_b = math.log(eta_bounds[0]), math.log(eta_bounds[1])
    at_bound = (log_eta <= lo_b + 1e-3) | (log_eta >= hi_b - 1e-3)
    held = ((log_eta <= lo_b + 1e-3) & (g_eta > 0)) | ((log_eta >= hi_b - 1e-3) & (g_eta < 0))
    grad_norm = jnp.sqrt(jnp.where(held, 0.0, g_eta) ** 2 + jnp.sum(g_v**2))
    count = jnp.maximum(jnp.sum(m), 1.0)

    def drift(w):
        return (jnp.einsum("gn,gnk->gk", w * m, xw) + jnp.sum(w * m * rs) * cw) / count

    residual = jnp.linalg.norm(drift(weights)) / (jnp.linalg.norm(drift(jnp.ones_like(m))) + jnp.finfo(dtype).tiny)
    health = DualHealth(
        residual=residual, grad_norm=grad_norm, iterations=out.iterations.astype(dtype),
        converged=out.converged.astype(dtype), eta_at_bound=at_bound.astype(dtype),
        fallback=sol.health.fallback, clamped_pivots=jnp.sum(clamped).astype(dtype),
    )
    return sol._replace(weights=weights, health=health)
