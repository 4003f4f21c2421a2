"""The REPS dual (Sec. 2.2, Eq. 8-12, notes §4) and the sample reweighting it gives.

With value features phi and reset-aware expected next features
phi'_i = (1 - p) phi(s'_i) + p E_{s0}[phi(s0)] (an episode ends with probability p per
step, read as a reset to the initial-state distribution), the sample-based dual is::

    g(eta, v) = eta eps + eta log mean_i exp(delta_i / eta),
    delta_i   = r_i + v^T (phi'_i - phi_i),

minimised over (eta, v) by :func:`solve_dual`. The weights w_i ∝ exp(delta_i / eta) are
normalised to mean one over the valid samples; the KL of the reweighting from the
sampling distribution, mean_i w_i log w_i, equals eps at the optimum whenever the bound
is attainable.

The solver works in standardised units (rewards centred and divided by their std s,
feature differences whitened by the Cholesky factor of their covariance plus
``whiten_floor`` x its largest diagonal entry), runs damped Newton steps on v'
with a ridge ``dual_ridge`` |v'|^2 / 2: Newton steps on v with eta eliminated
(eta(v) makes KL = eps: by safeguarded Newton steps from the current eta for each
line-search candidate, by bisection for the result), at most ``maxiter`` of them,
stopping once the gradient is ten times below ``tol`` or no step length lowers g
(:func:`newton_dual`). How the solver reads the whitened feature differences is a
:class:`DualRows` value: one dense (n, k) array here (:func:`dense_rows`), the goal
blocks of the tactile hand in :mod:`gexplore.reps.hand_dual`. The health
(:class:`DualHealth`) says how far the returned weights are from the solution's by one
more Newton step (:func:`newton_weight_error`). The safeguards and their defaults are
listed in ``docs/REPRODUCTION.md`` (deviations from the paper); the derivation of the
Newton system is in :func:`_dual_terms`; the temperature's root finding in
:mod:`gexplore.reps.eta`.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from gexplore.numerics.linalg import cholesky_qr_lower, full_precision, inverse_lower, solve_lower, solve_spd_clamped
from gexplore.reps.eta import log_eta_for_kl, log_eta_newton, masked_log_mean_exp

# ================================================================== dual


class DualHealth(NamedTuple):
    """How well one dual was solved; every field ().

    residual: the feature constraint of Eq. 12 after solving, |mean_w x| / |mean x| with
      x the whitened feature differences L^{-1}(phi'_i - phi_i), mean_w the weighted and
      mean the unweighted mean over valid samples (0: the constraint holds exactly; 1:
      the reweighting did not reduce the feature drift; the ridge keeps it above 0).
      A ratio to the unweighted drift: it means little where that drift is itself ~0,
      as on the tactile hand (~4e-6 there, the ratio 72-306 at weights that are right);
      ``weight_error`` says how far the weights are off.
    grad_norm: norm of the gradient of the standardised, whitened dual (ridge
      included) at the returned (eta, v), the eta entry projected onto its bounds.
    iterations: solver iterations taken while the gradient norm was above ``tol``.
    converged: weight_error <= ``weight_tol`` (1.0 or 0.0).
    eta_at_bound: 1.0 when eta sits at an ``eta_bounds`` edge (within 1e-3 in log).
    fallback: 1.0 when the result was not finite and uniform weights were returned.
    clamped_pivots: pivots clamped in the whitening and the Newton factorisations.
    stalled: 1.0 when the Newton steps ended early, above the stop ``tol`` / 10, because
      no step length lowered the dual (in float32, a point at the dual's numerical
      floor); the result is the one further steps would give.
    eta_unsettled: accepted Newton steps whose line-search eta solve
      (:func:`log_eta_newton`, ``eta_steps`` steps) still moved log eta by more than
      1e-4 in its last step (the returned eta is re-solved by bisection).
    weight_error: the estimated error of the returned weights, sum_i |w_i - w*_i| /
      sum_i w_i with w* the weights one more Newton step (eta eliminated) gives
      (:func:`newton_weight_error`): near the optimum Newton's step is the distance to it
      up to its square, so this is the weights' relative L1 distance from the solved
      dual's (docs/HAND_REPS.md, "Dual health", calibrates it).
    """

    residual: jax.Array
    grad_norm: jax.Array
    iterations: jax.Array
    converged: jax.Array
    eta_at_bound: jax.Array
    fallback: jax.Array
    clamped_pivots: jax.Array
    stalled: jax.Array
    eta_unsettled: jax.Array
    weight_error: jax.Array


class DualSolution(NamedTuple):
    """Solution of the REPS dual for n samples.

    eta: () temperature. v: (k,) value-function weights (V(s) = v^T phi(s)).
    weights: (n,) w_i ∝ exp(delta_i / eta), mean one over the valid samples, 0 at
      masked ones. kl: () mean_i w_i log w_i, the KL of the reweighting.
    health: :class:`DualHealth` (None where a caller built the solution by hand).
    """

    eta: jax.Array
    v: jax.Array
    weights: jax.Array
    kl: jax.Array
    health: DualHealth | None = None


def _as_mask(mask, n, dtype):
    if mask is None:
        return jnp.ones((n,), dtype)
    return (jnp.asarray(mask) > 0).astype(dtype)


def dual_objective(eta, v, rewards, features, next_features, epsilon, mask=None) -> jax.Array:
    """The sample-based REPS dual g(eta, v) in the data's own units (no ridge).

    Args:
      eta: () > 0. v: (k,). rewards: (n,). features, next_features: (n, k), the latter
        reset-aware. epsilon: () KL bound. mask: (n,) or None (all valid).

    Returns:
      () g = eta eps + eta log mean_i exp((r_i + v^T (phi'_i - phi_i)) / eta).
    """
    mask = _as_mask(mask, rewards.shape[0], rewards.dtype)
    delta = rewards + (next_features - features) @ v
    return eta * epsilon + eta * masked_log_mean_exp(delta / eta, mask)


@full_precision
def solve_dual(
    rewards: jax.Array,
    features: jax.Array,
    next_features: jax.Array,
    epsilon,
    mask: jax.Array | None = None,
    *,
    eta_bounds: tuple[float, float] = (1e-4, 1e4),
    dual_ridge: float = 1e-3,
    whiten_floor: float = 1e-6,
    maxiter: int = 30,
    standardise: bool = True,
    tol: float = 1e-3,
    eta_steps: int = 5,
    weight_tol: float = 3e-3,
) -> DualSolution:
    """Solves the REPS dual (Sec. 2.2, notes §4) and returns the sample reweighting.

    Args:
      rewards: (n,) r_i.
      features: (n, k) phi(s_i).
      next_features: (n, k) expected next features, already reset-aware:
        (1 - p) phi(s'_i) + p E_{s0}[phi(s0)].
      epsilon: () KL bound (the paper: 0.5).
      mask: (n,) 1 for valid samples, 0 for padding (default: all valid). Masked
        entries may hold any values, NaN included.
      eta_bounds: bounds of eta in units of the rewards' standard deviation.
      dual_ridge: ridge on v in standardised, whitened units (see module docstring).
      whiten_floor: relative floor of the whitening covariance.
      maxiter: the most Newton steps; they stop earlier once the projected gradient
        norm is below ``tol`` / 10 (under vmap: in every cell).
      standardise: centre the rewards and divide them by their std (eta_bounds and the
        ridge are then in those units); False works in the rewards' own units.
      tol: the Newton steps stop once the projected gradient norm is below ``tol`` / 10
        (``health.iterations`` counts the steps taken above ``tol``).
      eta_steps: safeguarded Newton steps (:func:`log_eta_newton`) that re-solve eta
        for each line-search candidate, from the current eta; the eta returned is
        re-solved by bisection (``health.eta_unsettled`` counts the steps whose eta
        was still moving).
      weight_tol: the dual counts as converged (``health.converged``) when the
        estimated relative L1 error of its weights (``health.weight_error``) is at most
        this.

    Returns:
      :class:`DualSolution` with eta (), v (k,), weights (n,), kl () and its
      :class:`DualHealth`.
      Jittable and vmappable (epsilon may be traced).
    """
    n = features.shape[0]
    dtype = jnp.result_type(rewards.dtype, features.dtype, jnp.float32)
    m = _as_mask(mask, n, dtype)
    valid = m > 0
    dphi = jnp.where(valid[:, None], (next_features - features).astype(dtype), 0.0)
    z, scale = standardise_rewards(rewards.astype(dtype), m)
    if not standardise:
        z, scale = jnp.where(valid, rewards.astype(dtype), 0.0), jnp.ones((), dtype)
    # Whitening of the feature differences: with S the centred covariance of
    # phi' - phi (the dual is invariant to a shift of delta) and L = chol(S + f I),
    # f = ``whiten_floor`` x max diag S, the solver works with v' = L^T v / scale, so
    # that its Hessian starts near the identity.
    chol, dphi, white_clamped = whiten_rows(dphi, m, whiten_floor, clamped=True)   # rows: L^{-1} (phi'_i - phi_i)
    eps = jnp.asarray(epsilon, dtype)
    lo, hi = (jnp.asarray(b, dtype) for b in eta_bounds)
    rows = dense_rows(z, dphi, m, eps, dual_ridge, lo, hi)
    out = newton_dual(z, rows, m, eps, lo, hi, dual_ridge, maxiter, tol, eta_steps=eta_steps)
    return solved_dual(z, rows, m, eps, out, scale, lambda v: scale * solve_lower(chol, v, transpose=True),
                       eta_bounds, weight_tol, white_clamped, tol)


class DualRows(NamedTuple):
    """The whitened feature differences x (n, k) of one dual as its Newton solver reads them.

    apply: v (k,) -> x v (n,). weighted: p (n,) -> x^T p (k,).
    newton: (eta (), v (k,)) -> (value (), gradient (k+1,) in (eta, v), the Newton step
      (k,) on v with eta eliminated, pivots clamped in its solve ()) of the standardised
      dual with its ridge (:func:`_dual_terms`); the step solves the Schur system of
      :func:`newton_dual`.

    :func:`dense_rows` holds x as one (n, k) array; the tactile hand's goal blocks
    (gexplore.reps.hand_dual.block_rows) exploit its structure.
    """

    apply: Callable
    weighted: Callable
    newton: Callable


def schur_free(eta, h_ee, lo, hi):
    """() True where eta lies inside its bounds and the dual is curved in it, so that the
    Newton step eliminates eta (the Schur complement); False: eta held, H_vv alone."""
    return (eta > lo * (1 + 1e-3)) & (eta < hi * (1 - 1e-3)) & (h_ee > 0)


def dense_rows(z, x, mask, eps, ridge, lo, hi) -> DualRows:
    """:class:`DualRows` of a dense x (n, k): the k x k Schur system by :func:`solve_spd_clamped`."""
    k = x.shape[1]

    def newton(eta, v):
        value, grad, hess = _dual_terms(z, x, mask, eta, v, eps, ridge)
        h_ee, h_ve, h_vv = hess[0, 0], hess[1:, 0], hess[1:, 1:]
        free = schur_free(eta, h_ee, lo, hi)
        schur = h_vv - jnp.where(free, 1.0, 0.0) * jnp.outer(h_ve, h_ve) / jnp.where(free, h_ee, 1.0)
        jitter = 1e-7 * jnp.maximum(jnp.max(jnp.diagonal(h_vv)), jnp.finfo(x.dtype).tiny)
        step, clamped = solve_spd_clamped(schur + jitter * jnp.eye(k, dtype=x.dtype), grad[1:])
        return value, grad, step, clamped

    return DualRows(apply=lambda v: x @ v, weighted=lambda p: x.T @ p, newton=newton)


class NewtonResult(NamedTuple):
    """What :func:`newton_dual` returns: v (k,), eta (), steps taken while the gradient
    norm was above ``tol`` (), clamped pivots of its systems (), stalled () bool,
    accepted steps whose eta solve was still moving ()."""

    v: jax.Array
    eta: jax.Array
    used: jax.Array
    clamped: jax.Array
    stalled: jax.Array
    unsettled: jax.Array


def solved_dual(z, rows: DualRows, mask, eps, out: NewtonResult, scale, to_reward_units, eta_bounds, weight_tol,
                clamped, tol) -> DualSolution:
    """The :class:`DualSolution` and full :class:`DualHealth` at a Newton result.

    eta is re-solved by bisection for the final v (KL = eps), the gradient and one more
    Newton step are taken there (the step gives ``weight_error``,
    :func:`newton_weight_error`), and v goes back to reward units by
    ``to_reward_units`` (k,) -> (...). ``clamped``: pivots clamped before the solver
    (the whitening). z, mask: (n,); eps, scale: ().
    """
    dtype = z.dtype
    lo, hi = (jnp.asarray(b, dtype) for b in eta_bounds)
    delta = z + rows.apply(out.v)
    log_eta = log_eta_for_kl(delta, mask, eps, jnp.log(lo), jnp.log(hi))
    eta = jnp.exp(log_eta)
    _, grad, step, _ = rows.newton(eta, out.v)
    grad_norm = _projected_norm(grad, eta, lo, hi)
    step = jnp.where(jnp.all(jnp.isfinite(step)), step, 0.0)
    error = newton_weight_error(delta, rows.apply(step), mask, log_eta, eps, jnp.log(lo), jnp.log(hi))
    sol = finish_dual(delta, mask, log_eta, scale, to_reward_units(out.v), eta_bounds[1])
    health = dual_health(sol, rows.weighted, mask, log_eta, eta_bounds, grad_norm, out, error, weight_tol,
                         clamped + out.clamped)
    return sol._replace(health=health)


def newton_weight_error(delta, step_delta, mask, log_eta, eps, low, high) -> jax.Array:
    """sum_i |w_i - w'_i| / sum_i w_i: the weights at delta (n,) against those one Newton
    step on, at delta - step_delta (x times the step (n,)), eta re-solved there by
    bisection (KL = eps); log_eta () is the one of delta, low / high bound log eta.

    Near the optimum a Newton step lands within the square of the distance, so this
    estimates the weights' relative L1 distance from the dual's solution (in exact
    arithmetic; in float32 it has a floor of the gradient's rounding). ()
    """
    a = jnp.where(mask > 0, delta / jnp.exp(log_eta), -jnp.inf)
    w = jnp.where(mask > 0, jnp.exp(a - masked_log_mean_exp(a, mask)), 0.0)
    moved = delta - step_delta
    t = log_eta_for_kl(moved, mask, eps, low, high)
    b = jnp.where(mask > 0, moved / jnp.exp(t), -jnp.inf)
    w_new = jnp.where(mask > 0, jnp.exp(b - masked_log_mean_exp(b, mask)), 0.0)
    error = jnp.sum(jnp.abs(w - w_new)) / jnp.maximum(jnp.sum(w), jnp.finfo(delta.dtype).tiny)
    return jnp.where(jnp.isfinite(error), error, jnp.asarray(jnp.inf, delta.dtype))


def dual_health(sol: DualSolution, weighted, mask, log_eta, eta_bounds, grad_norm, out: NewtonResult, weight_error,
                weight_tol, clamped) -> DualHealth:
    """The :class:`DualHealth` of a finished dual.

    sol: from :func:`finish_dual` (its ``health`` holds the fallback flag). weighted:
    p (n,) -> x^T p (k,) for the whitened feature differences x (0 at masked rows)
    (:class:`DualRows`). mask: (n,). log_eta: () before the fallback. out: the Newton
    loop's result (its step count, stall and eta-settling counts). weight_error: ()
    (:func:`newton_weight_error`); converged where it is <= ``weight_tol``. Others ();
    ``eta_bounds`` a (low, high) pair of floats.
    """
    dtype = sol.weights.dtype
    count = jnp.maximum(jnp.sum(mask), 1.0)
    w = jnp.where(mask > 0, sol.weights, 0.0).reshape(-1)
    drift = jnp.linalg.norm(weighted(mask.reshape(-1).astype(dtype)) / count)
    left = jnp.linalg.norm(weighted(w) / count)
    residual = left / (drift + jnp.finfo(dtype).tiny)
    lo, hi = math.log(eta_bounds[0]), math.log(eta_bounds[1])
    at_bound = (log_eta <= lo + 1e-3) | (log_eta >= hi - 1e-3)
    return DualHealth(
        residual=residual.astype(dtype),
        grad_norm=jnp.asarray(grad_norm, dtype),
        iterations=jnp.asarray(out.used, dtype),
        converged=(weight_error <= weight_tol).astype(dtype),
        eta_at_bound=at_bound.astype(dtype),
        fallback=sol.health.fallback,
        clamped_pivots=jnp.asarray(clamped, dtype),
        stalled=out.stalled.astype(dtype),
        eta_unsettled=out.unsettled.astype(dtype),
        weight_error=jnp.asarray(weight_error, dtype),
    )


def _projected_norm(grad, eta, lo, hi):
    """|grad| (k+1,) with the eta entry set to 0 where a bound holds eta against it."""
    g_eta = grad[0]
    held = ((eta <= lo * (1 + 1e-3)) & (g_eta > 0)) | ((eta >= hi * (1 - 1e-3)) & (g_eta < 0))
    return jnp.linalg.norm(grad.at[0].set(jnp.where(held, 0.0, g_eta)))


def whiten_rows(x, mask, whiten_floor, factor=None, solve=None, clamped: bool = False):
    """(L, rows of x times L^{-T}): L L^T = S + f I, S the centred covariance of x.

    x: (n, k) (0 at masked rows); mask: (n,); f = ``whiten_floor`` x max diag S.
    By default L comes from two passes of shifted Cholesky QR of [C / sqrt(n); sqrt(f) I]
    (C the centred rows, :func:`gexplore.numerics.linalg.cholesky_qr_lower`), as accurate as its
    Householder QR and a few times faster: the feature differences of a replay are
    nearly rank-deficient (S's condition number ~1e7), and a plain float32 Cholesky of
    S + f I loses pivots of size f to rounding (on a GPU it did, in 26 of 70 Fig. 3a
    cells; ``benchmarks/investigations/gpu_dual_failure.py``).
    ``factor`` / ``solve`` (e.g. the blocked forms of gexplore.numerics.linalg, gexplore.reps.hand_dual) instead factorise
    S + f I directly; ``factor`` returns (L, clamped pivots). Returns L (k, k), (n, k),
    and with ``clamped`` also the number () of clamped pivots.
    """
    k = x.shape[-1]
    count = jnp.maximum(jnp.sum(mask), 1.0)
    centred = jnp.where(mask[:, None] > 0, x - jnp.sum(x, axis=0) / count, 0.0)
    top = jnp.max(jnp.sum(centred * centred, axis=0) / count)
    floor = whiten_floor * jnp.maximum(top, jnp.finfo(x.dtype).tiny)
    eye = jnp.eye(k, dtype=x.dtype)
    if factor is None:
        # in units of the largest column's rms d, so no square in the reflections underflows
        d = jnp.sqrt(jnp.maximum(top, jnp.finfo(x.dtype).tiny))
        stacked = jnp.concatenate([centred / (d * jnp.sqrt(count)), math.sqrt(whiten_floor) * eye], axis=0)
        chol, inv, n_clamped = cholesky_qr_lower(stacked)
        chol, rows = d * chol, x @ (inv / d).T
    else:
        chol, n_clamped = factor(centred.T @ centred / count + floor * eye)
        # the rows by one product with L^{-1}, not a triangular solve with n right-hand
        # sides (k dependent steps of O(n k))
        rows = x @ inverse_lower(chol).T if solve is None else solve(chol, x.T).T
    return (chol, rows, n_clamped) if clamped else (chol, rows)


def standardise_rewards(rewards: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(z, scale): rewards (...) centred and divided by their std over the valid samples.

    mask: same shape as rewards, 1 for valid. z is 0 at masked entries (NaN there
    included); scale () is the std, or 1 when all valid rewards are equal.
    """
    valid = mask > 0
    count = jnp.maximum(jnp.sum(mask), 1.0)
    r = jnp.where(valid, rewards, 0.0)
    r_mean = jnp.sum(r) / count
    r_std = jnp.sqrt(jnp.sum(jnp.where(valid, (r - r_mean) ** 2, 0.0)) / count)
    scale = jnp.where(r_std > 0, r_std, 1.0)
    return jnp.where(valid, (r - r_mean) / scale, 0.0), scale


def finish_dual(delta, mask, log_eta, scale, v, eta_high) -> DualSolution:
    """The reweighting (Eq. 11) at a solved standardised dual, as a :class:`DualSolution`.

    Args:
      delta: (n,) z_i + x_i^T v' at the solution (standardised units). mask: (n,).
      log_eta: () log eta in units of the rewards' std. scale: () that std.
      v: (...) the value weights, already in reward units. eta_high: the upper eta bound
        (units of the std).

    Returns:
      eta in reward units, v, weights (n,) with mean one over the valid samples (0 at
      masked ones) and their KL. A non-finite result gives uniform weights on the valid
      samples, v = 0, eta = scale x eta_high and kl = 0, and ``health.fallback`` = 1
      (the other health fields are NaN here: :func:`dual_health` fills them).
    """
    valid = mask > 0
    count = jnp.maximum(jnp.sum(mask), 1.0)
    # centre before dividing by eta: at eta ~ 1e-4 the exponents are ~1e4 and float32
    # would lose the weights' relative precision in a - max(a)
    top = jnp.max(jnp.where(valid, delta, -jnp.inf))
    delta = delta - jnp.where(jnp.isfinite(top), top, 0.0)
    a = jnp.where(valid, delta / jnp.exp(log_eta), -jnp.inf)
    log_w = jnp.where(valid, a - masked_log_mean_exp(a, mask), 0.0)   # log w_i, mean_i w_i = 1
    weights = jnp.where(valid, jnp.exp(log_w), 0.0)
    kl = jnp.sum(jnp.where(valid, weights * log_w, 0.0)) / count
    eta = scale * jnp.exp(log_eta)
    ok = jnp.isfinite(kl) & jnp.all(jnp.isfinite(weights)) & jnp.isfinite(eta) & jnp.all(jnp.isfinite(v))
    nan = jnp.full((), jnp.nan, eta.dtype)
    health = DualHealth(nan, nan, nan, nan, nan, (~ok).astype(eta.dtype), nan, nan, nan, nan)
    return DualSolution(
        eta=jnp.where(ok, eta, scale * eta_high),
        v=jnp.where(ok, v, 0.0),
        weights=jnp.where(ok, weights, mask),
        kl=jnp.where(ok, kl, 0.0),
        health=health,
    )


def _dual_terms(z, x, mask, eta, v, eps, ridge):
    """Value, gradient and Hessian of the standardised dual in (eta, v); (), (k+1,), (k+1, k+1).

    g = eta eps + eta log mean_i exp(u_i) + ridge |v|^2 / 2, u_i = (z_i + x_i^T v) / eta.
    With p the normalised weights: dg/dv = x^T p + ridge v, dg/deta = eps - KL(p);
    d2g/dv2 = Cov_p(x) / eta + ridge I, d2g/dv deta = -Cov_p(x, u) / eta,
    d2g/deta2 = Var_p(u) / eta (the dual is jointly convex, so this is PSD).
    """
    valid = mask > 0
    k = x.shape[1]
    u = jnp.where(valid, (z + x @ v) / eta, -jnp.inf)
    shift = jnp.max(u)
    shift = jnp.where(jnp.isfinite(shift), shift, 0.0)
    e = jnp.where(valid, jnp.exp(u - shift), 0.0)                  # one exp per sample
    total = jnp.sum(e)
    lme = shift + jnp.log(total) - jnp.log(jnp.maximum(jnp.sum(mask), 1.0))
    p = e / total
    u = jnp.where(valid, u, 0.0)
    xbar, ubar = x.T @ p, p @ u
    value = eta * eps + eta * lme + 0.5 * ridge * jnp.sum(v**2)
    grad = jnp.concatenate([(eps + lme - ubar)[None], xbar + ridge * v])
    # the whole Hessian from one product: with y_i = sqrt(p_i) [u_i - ubar, x_i - xbar],
    # y^T y = [[Var_p(u), Cov_p(u, x)], [Cov_p(x, u), Cov_p(x)]], so that x is read for
    # x v, x^T p and y only, not once per term
    y = jnp.sqrt(p)[:, None] * jnp.concatenate([(u - ubar)[:, None], x - xbar], axis=1)   # (n, k+1)
    sign = jnp.ones((k + 1,), x.dtype).at[0].set(-1.0)             # -Cov_p(x, u) / eta off the diagonal
    ridge_diag = jnp.full((k + 1,), ridge, x.dtype).at[0].set(0.0)
    hess = (y.T @ y) / eta * sign[:, None] * sign[None, :] + jnp.diag(ridge_diag)
    return value, grad, hess


def _dual_value(delta, mask, eta, v, eps, ridge):
    """The standardised dual with its ridge at delta = z + x v: (n,), (), (k,) -> ()."""
    return eta * eps + eta * masked_log_mean_exp(delta / eta, mask) + 0.5 * ridge * jnp.sum(v**2)


def _backtrack(z, rows: DualRows, mask, eps, ridge, eta_of, eta, v, value, step, steps: int, group: int):
    """The first of v - step, v - step / 2, ..., v - step / 2^(steps-1) whose dual value
    (eta re-solved by ``eta_of(delta, log eta) -> (log eta, last step)``) is finite and
    <= ``value``: (eta, v, True, its eta solve's last step), or (eta, v, False, 0) if
    none. delta is linear in the step length, delta = (z + x v) - a (x step), so x is
    read once per call; the candidates are tried ``group`` at a time (their eta solves
    side by side), in rounds until one is accepted; the choice is the one of trying
    them one by one."""
    dtype = z.dtype
    rounds = -(-steps // group)
    lengths = 0.5 ** jnp.arange(rounds * group, dtype=dtype).reshape(rounds, group)
    in_range = (jnp.arange(rounds * group) < steps).reshape(rounds, group)
    log_eta = jnp.log(eta)
    here, down = z + rows.apply(v), rows.apply(step)                          # (n,), (n,)

    def cond(carry):
        r, _, _, done, _ = carry
        return (r < rounds) & ~done

    def body(carry):
        r, best_eta, best_v, _, best_last = carry
        a = lengths[r]
        cands = v[None, :] - a[:, None] * step[None, :]                      # (group, k)
        deltas = here[None, :] - a[:, None] * down[None, :]                  # (group, n)
        cand_log_eta, last = jax.vmap(lambda d: eta_of(d, log_eta))(deltas)
        cand_eta = jnp.exp(cand_log_eta)
        new = jax.vmap(lambda d, e, c: _dual_value(d, mask, e, c, eps, ridge))(deltas, cand_eta, cands)
        ok = jnp.isfinite(new) & (new <= value) & in_range[r]
        pick = jnp.argmax(ok)
        hit = jnp.any(ok)
        return (r + 1, jnp.where(hit, cand_eta[pick], best_eta), jnp.where(hit, cands[pick], best_v), hit,
                jnp.where(hit, last[pick], best_last))

    init = (jnp.zeros((), jnp.int32), eta, v, jnp.zeros((), bool), jnp.zeros((), dtype))
    _, eta, v, ok, last = jax.lax.while_loop(cond, body, init)
    return eta, v, ok, last


def newton_dual(z, rows: DualRows, mask, eps, lo, hi, ridge, iterations: int, tol: float, steps: int = 16,
                bisection: int = 40, eta_steps: int = 5, group: int = 4) -> NewtonResult:
    """Minimises the standardised dual over eta in [lo, hi] and v: Newton on v, eta eliminated.

    For fixed v the dual is convex in eta and minimal where KL(p) = eps (or at a bound),
    so g is minimised over G(v) = g(eta(v), v), itself convex. Its gradient is the v
    part of g's gradient at eta(v), its Hessian the Schur complement
    H_vv - h_ve h_ev / h_ee (H_vv where eta sits at a bound). Each step solves that
    k-dimensional system (with a relative jitter), then backtracks over the step
    lengths 1, 1/2, ..., 2^-(steps-1), ``group`` at a time, with eta re-solved for every
    candidate (``eta_steps`` safeguarded Newton steps from the current eta,
    :func:`log_eta_newton`; the start at v = 0 by ``bisection`` halvings of
    [log lo, log hi]), and takes the first that does not increase g
    (:func:`_backtrack`). Where none does, the next step would repeat this one from
    the same point, so the loop stops there for that cell (``stalled``). Joint Newton
    steps in (eta, v), which this replaces, overshoot in eta wherever eta is small
    (late updates): the quadratic model of g in eta is poor there, and they stall far
    from the optimum. At most ``iterations`` steps; the loop ends once the projected
    gradient norm is <= ``tol`` / 10 or the cell stalled (a vmapped loop runs until
    every cell is there). The Schur system is ``rows.newton``'s (:class:`DualRows`:
    dense, or the hand's goal blocks). Returns a :class:`NewtonResult`; its
    ``unsettled`` counts the accepted steps whose eta solve still moved log eta by more
    than 1e-4 in its last step.
    """
    dtype = z.dtype
    k = rows.weighted(z).shape[0]
    log_lo, log_hi = jnp.log(lo), jnp.log(hi)
    eta_of = lambda delta, start: log_eta_newton(delta, mask, eps, log_lo, log_hi, start, eta_steps)
    v0 = jnp.zeros((k,), dtype)
    stop = tol / 10.0

    def cond(carry):
        i, _, _, _, _, gnorm, stalled, _ = carry
        return (i < iterations) & (gnorm > stop) & ~stalled

    def body(carry):
        i, eta, v, used, clamped, _, _, unsettled = carry
        value, grad, step, n_clamped = rows.newton(eta, v)
        gnorm = _projected_norm(grad, eta, lo, hi)
        step = jnp.where(jnp.all(jnp.isfinite(step)), step, 0.0)
        eta, v, moved, last = _backtrack(z, rows, mask, eps, ridge, eta_of, eta, v, value, step, steps, group)
        used = used + (jnp.linalg.norm(grad) > tol).astype(jnp.int32)
        unsettled = unsettled + (last > 1e-4).astype(jnp.int32)
        # no step length lowered g: the next step would start from the same point, take
        # the same Newton direction and be rejected again, so the cell stops here
        stalled = ~moved & (gnorm > stop)
        # a point whose gradient is already below the stop needs no further step
        gnorm = jnp.where(gnorm > stop, jnp.asarray(jnp.inf, dtype), gnorm)
        return i + 1, eta, v, used, clamped + n_clamped, gnorm, stalled, unsettled

    zero = jnp.zeros((), jnp.int32)
    eta0 = jnp.exp(log_eta_for_kl(z, mask, eps, log_lo, log_hi, bisection))
    init = (zero, eta0, v0, zero, zero, jnp.asarray(jnp.inf, dtype), jnp.zeros((), bool), zero)
    _, eta, v, used, clamped, _, stalled, unsettled = jax.lax.while_loop(cond, body, init)
    return NewtonResult(v, eta, used, clamped, stalled, unsettled)


def reset_aware_next_features(next_phi: jax.Array, initial_phi_mean: jax.Array, termination_prob) -> jax.Array:
    """(1 - p) phi(s') + p E_{s0}[phi(s0)]; next_phi (..., k), initial_phi_mean (k,) -> (..., k)."""
    return (1.0 - termination_prob) * next_phi + termination_prob * initial_phi_mean

