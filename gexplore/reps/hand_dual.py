"""The REPS dual (Eq. 8-12) of the tactile hand for features in goal blocks.

v is (G, K), one block per target grip. The dual is the one of
:func:`gexplore.reps.dual.solve_dual` and is solved by the same Newton steps on v with
eta eliminated (:func:`gexplore.reps.dual.newton_dual`); only its Schur system uses the
block structure (:func:`block_rows`): the Hessian is G diagonal K x K blocks plus a
coupling of rank <= 4, solved by block Cholesky and the Woodbury identity
(docs/HAND_REPS.md). Used by :mod:`gexplore.reps.hand`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.numerics.linalg import (
    blocked_cholesky_clamped, blocked_solve_lower, equilibrated, full_precision, solve_lower,
)
from gexplore.reps.dual import (
    DualRows, DualSolution, NewtonResult, newton_dual, schur_free, solved_dual, standardise_rewards,
    whiten_rows,
)

# rank of the coupling of the goal blocks in the Schur system (its columns: the reset
# rows' weighted features a, the start-feature blocks c, the weighted mean xbar, the
# eta cross term h_ve)
COUPLING_RANK = 4


def small_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """a^{-1} b for a small square ``a`` (r, r) and ``b`` (r,), by Gaussian elimination
    with partial pivoting written out (r static; no LAPACK call, see
    :mod:`gexplore.numerics.linalg`)."""
    r = a.shape[0]
    m = jnp.concatenate([a, b[:, None]], axis=1)
    rows = jnp.arange(r)
    for j in range(r):
        pivot = jnp.argmax(jnp.where(rows >= j, jnp.abs(m[:, j]), -1.0))
        swap = rows.at[j].set(pivot).at[pivot].set(j)
        m = m[swap]
        m = m.at[j].set(m[j] / m[j, j])
        m = m - jnp.where(rows[:, None] == j, 0.0, m[:, j:j + 1] * m[j][None, :])
    return m[:, r]


def block_rows(z, xw, rs, cw, mask, eps, ridge, lo, hi) -> DualRows:
    """:class:`~gexplore.reps.dual.DualRows` of the hand's whitened feature differences.

    Sample i of goal g has the full (G K,) row x_i = e_g (x) xw_i + rs_i c: its own block's
    difference xw_i (K,) and, at a reset sample (rs_i = 1), the start-feature blocks c
    (G, K) in every block. v is flat (G K,). With p the weights, Cov_p(x) is then
    blockdiag_g(B_g) + a c^T + c a^T + rho c c^T - xbar xbar^T, with
    B_g = sum_{i in g} p_i xw_i xw_i^T, a = (sum_{i in g} p_i rs_i xw_i)_g, rho =
    sum_i p_i rs_i, so the Schur system S = Cov_p(x) / eta + ridge I - h_ve h_ve^T / h_ee
    is A + U C U^T: A = blockdiag(B_g / eta + ridge I) and U = [a, c, xbar, h_ve]
    (G K, 4). Its solve: one Cholesky per block (equilibrated as
    :func:`gexplore.numerics.linalg.solve_spd_clamped`) and the Woodbury identity
    S^{-1} g = A^{-1} g - A^{-1} U (I + C U^T A^{-1} U)^{-1} C U^T A^{-1} g, a 4 x 4 system.

    z, mask: (G N,) standardised rewards and valid samples; xw: (G, N, K) (0 at masked
    rows); rs: (G, N) reset flags (0 at masked rows); cw: (G, K); eps, ridge, lo, hi: ().
    """
    G, N, K = xw.shape
    dtype = xw.dtype
    valid = mask > 0

    def apply(v):
        vb = v.reshape(G, K)
        return (jnp.einsum("gnk,gk->gn", xw, vb) + rs * jnp.sum(cw * vb)).reshape(-1)

    def weighted(p):
        pb = p.reshape(G, N)
        return (jnp.einsum("gn,gnk->gk", pb, xw) + jnp.sum(pb * rs) * cw).reshape(-1)

    def newton(eta, v):
        u = jnp.where(valid, (z + apply(v)) / eta, -jnp.inf)
        shift = jnp.max(u)
        shift = jnp.where(jnp.isfinite(shift), shift, 0.0)
        e = jnp.where(valid, jnp.exp(u - shift), 0.0)
        total = jnp.sum(e)
        lme = shift + jnp.log(total) - jnp.log(jnp.maximum(jnp.sum(mask), 1.0))
        p = e / total
        u = jnp.where(valid, u, 0.0)
        ubar = p @ u
        xbar = weighted(p)
        value = eta * eps + eta * lme + 0.5 * ridge * jnp.sum(v**2)
        grad = jnp.concatenate([(eps + lme - ubar)[None], xbar + ridge * v])
        uc = u - ubar
        h_ee = (p @ uc**2) / eta
        h_ve = -weighted(p * uc) / eta                                       # -Cov_p(x, u) / eta
        pb = p.reshape(G, N)
        a = jnp.einsum("gn,gnk->gk", pb * rs, xw).reshape(-1)
        rho = jnp.sum(pb * rs)
        c = cw.reshape(-1)
        root = jnp.sqrt(pb)[..., None] * xw
        blocks = jnp.einsum("gnk,gnj->gkj", root, root) / eta                 # B_g / eta
        free = schur_free(eta, h_ee, lo, hi)
        # the dense solver's relative jitter: 1e-7 x the largest diagonal entry of H_vv
        diag = jnp.diagonal(blocks, axis1=1, axis2=2).reshape(-1) + (2 * a * c + rho * c**2 - xbar**2) / eta + ridge
        jitter = 1e-7 * jnp.maximum(jnp.max(diag), jnp.finfo(dtype).tiny)
        eye = jnp.eye(K, dtype=dtype)
        scaled, scale = jax.vmap(equilibrated)(blocks + (ridge + jitter) * eye)
        chol, clamped = jax.vmap(blocked_cholesky_clamped)(scaled)
        U = jnp.stack([a, c, xbar, h_ve], axis=1)                            # (G K, 4)
        rhs = jnp.concatenate([grad[1:, None], U], axis=1).reshape(G, K, 1 + COUPLING_RANK) * scale[..., None]
        half = jax.vmap(blocked_solve_lower)(chol, rhs)
        Y = (jax.vmap(lambda l, y: solve_lower(l, y, transpose=True))(chol, half) * scale[..., None]).reshape(G * K, -1)
        inv_eta = 1.0 / eta
        C = jnp.zeros((COUPLING_RANK, COUPLING_RANK), dtype)
        C = C.at[0, 1].set(inv_eta).at[1, 0].set(inv_eta).at[1, 1].set(rho * inv_eta).at[2, 2].set(-inv_eta)
        C = C.at[3, 3].set(jnp.where(free, -1.0 / jnp.where(free, h_ee, 1.0), 0.0))
        W = U.T @ Y[:, 1:]
        t = U.T @ Y[:, 0]
        step = Y[:, 0] - Y[:, 1:] @ small_solve(jnp.eye(COUPLING_RANK, dtype=dtype) + C @ W, C @ t)
        return value, grad, step, jnp.sum(clamped)

    return DualRows(apply=apply, weighted=weighted, newton=newton)


@full_precision
def solve_block_dual(
    rewards: jax.Array, dphi: jax.Array, epsilon, mask: jax.Array, *,
    eta_bounds=(1e-4, 1e4), dual_ridge: float = 1e-3, whiten_floor: float = 1e-6, maxiter: int = 30,
    reset: jax.Array | None = None, start_features: jax.Array | None = None, standardise: bool = True,
    tol: float = 1e-3, eta_steps: int = 5, weight_tol: float = 3e-3,
) -> DualSolution:
    """The REPS dual (Eq. 8-12) for features in goal blocks (docs/HAND_REPS.md).

    Args:
      rewards: (G, N) r of the N samples whose target is goal g.
      dphi: (G, N, K) the feature difference in the sample's own block g (the full
        G K-dimensional difference is this row in block g, zeros elsewhere, plus the
        reset term below).
      epsilon: () KL bound. mask: (G, N) valid samples; masked entries may hold anything.
      eta_bounds: eta in units of the rewards' std. dual_ridge, whiten_floor, maxiter,
        tol, eta_steps, weight_tol: as :func:`gexplore.reps.dual.solve_dual` (the
        whitening is per goal block).
      reset: (G, N) 1 at samples whose successor is a reset (the last step of a
        rollout); None: none is. start_features: (G, K) with reset, the blocks of
        E[phi(s0, g0)] over the start distribution (block h: P(g0 = h) E[rff(s0) | h]);
        a reset sample's full difference gets this vector added in every block.
      standardise: solve in units of the rewards' std (True) or in their own.

    Returns:
      :class:`DualSolution` with eta (), v (G, K) per goal block, weights (G, N)
      (mean one over valid samples, 0 at masked ones), kl () and its
      :class:`~gexplore.reps.dual.DualHealth`, all of the full (1 + G K)-dimensional
      dual. Jittable and vmappable; a non-finite result gives uniform weights on the
      valid samples.
    """
    prob = block_problem(rewards, dphi, epsilon, mask, eta_bounds=eta_bounds, dual_ridge=dual_ridge,
                         whiten_floor=whiten_floor, reset=reset, start_features=start_features, standardise=standardise)
    out = newton_dual(prob.z, prob.rows, prob.mask, prob.eps, prob.lo, prob.hi, dual_ridge, maxiter, tol,
                      eta_steps=eta_steps)
    return finish_block_dual(prob, out, eta_bounds, weight_tol, tol)


class BlockProblem(NamedTuple):
    """The standardised, whitened block dual: z, mask (G N,), rows
    (:func:`block_rows`), eps, lo, hi, scale (), chol (G, K, K) the per-block whitening
    factors, clamped () their clamped pivots, shape (G, N, K) static."""

    z: jax.Array
    mask: jax.Array
    rows: DualRows
    eps: jax.Array
    lo: jax.Array
    hi: jax.Array
    scale: jax.Array
    chol: jax.Array
    clamped: jax.Array
    shape: tuple


def block_problem(rewards, dphi, epsilon, mask, *, eta_bounds, dual_ridge, whiten_floor, reset=None,
                  start_features=None, standardise=True) -> BlockProblem:
    """The inputs of :func:`solve_block_dual` standardised and whitened per goal block
    (arguments as there)."""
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
    lo, hi = (jnp.asarray(b, dtype) for b in eta_bounds)
    zf, mf = z.reshape(-1), m.reshape(-1)
    rows = block_rows(zf, xw, rs, cw, mf, eps, dual_ridge, lo, hi)
    return BlockProblem(zf, mf, rows, eps, lo, hi, scale, chol, jnp.sum(clamped), (G, N, K))


def finish_block_dual(prob: BlockProblem, out: NewtonResult, eta_bounds, weight_tol, tol) -> DualSolution:
    """The :class:`DualSolution` (v (G, K) in reward units, weights (G, N)) at a Newton
    result ``out`` of ``prob`` (:func:`gexplore.reps.dual.solved_dual`)."""
    G, N, K = prob.shape
    back = lambda vw: prob.scale * jax.vmap(lambda c, w: solve_lower(c, w, transpose=True))(prob.chol,
                                                                                          vw.reshape(G, K))
    sol = solved_dual(prob.z, prob.rows, prob.mask, prob.eps, out, prob.scale, back, eta_bounds, weight_tol,
                      prob.clamped, tol)
    return sol._replace(weights=sol.weights.reshape(G, N))
