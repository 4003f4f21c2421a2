"""Relative entropy policy search with generalized exploration (Sec. 2.2, Eq. 8-18).

One REPS iteration on a replay of the most recent rollouts:

1. **Dual** (Eq. 8-12, notes §4). With value features phi and reset-aware expected next
   features phi'_i = (1 - p) phi(s'_i) + p E_{s0}[phi(s0)] (an episode ends with
   probability p per step, read as a reset to the initial-state distribution), the
   sample-based dual is::

       g(eta, v) = eta eps + eta log mean_i exp(delta_i / eta),
       delta_i   = r_i + v^T (phi'_i - phi_i),

   minimised over (log eta, v) by L-BFGS-B (:func:`solve_dual`). The weights
   w_i ∝ exp(delta_i / eta) are normalised to mean one over the valid samples, and at
   the optimum the KL divergence of the reweighting from the sampling distribution,
   mean_i w_i log w_i, equals eps whenever the bound is active.

2. **Generalized weighted maximum likelihood** (Eq. 13-18, notes §4). For the policy
   a = f(s)^T theta with theta following the beta chain around N(mu, D), the actions of
   one rollout are N(F mu, Sigma + sigma^2 I) with Sigma_jk = f_j^T D f_k (1-beta)^|j-k|
   (Eq. 17). Importance weights rescale the covariance to Sigma~ = W^{-1/2} C W^{-1/2},
   C = (F D F^T) o E + sigma^2 I, worked with in precision form
   Sigma~^{-1} = W^{1/2} C^{-1} W^{1/2} so that a weight of 0 is harmless.

   * mu* is generalised least squares (Eq. 18 with the inverse the print lacks):
     mu* = (sum_i F_i^T Sigma~_i^{-1} F_i)^{-1} sum_i F_i^T Sigma~_i^{-1} a_i
     (:func:`gls_mean`). At beta = 1, C is diagonal (c_j = f_j^T D f_j + sigma^2) and
     mu* is weighted least squares with per-sample precision w_j / c_j.
   * D* maximises the same likelihood, sum_i log N(a_i; F_i mu, Sigma~_i), over log D
     by L-BFGS-B (:func:`fit_covariance`): up to terms constant in D it is
     -1/2 sum_i [log det C_i + r_i^T W_i^{1/2} C_i^{-1} W_i^{1/2} r_i], r_i = a_i - F_i mu,
     since log det Sigma~ = log det C - sum log w. This is the paper's form: the
     log-det term is *unweighted*. ``likelihood="weighted"`` replaces log det C by
     sum_j w_j log [L]_jj^2 (L = chol C: the weighted sum of the sequential conditional
     log-variances), which at beta = 1 is ordinary weighted ML,
     sum_j w_j log N(a_j; f_j^T mu, c_j). The two D* differ wherever the action
     variance depends on the state.
   * Alternation: mu and D are fitted by coordinate ascent on that one objective,
     ``ml_rounds`` times (default 1): mu <- GLS(D_old); then per round
     D <- argmax L(mu, .), mu <- GLS(D). Each step cannot decrease the likelihood (the
     mean step is exact given D, the D step starts from the current D), so the final
     mu is consistent with the D it is used with.
   * D is diagonal (``d_form="diag"``, the balancing task: init diag(120^2, 9^2),
     sigma = 1) or spherical, D = lambda I (``"spherical"``, the swing-up: one
     parameter, sigma = 0.05 lambda via ``sigma_scale``).

3. **Rollouts and replay.** Each rollout is one episode: a fresh parameter path from
   the beta chain (gexplore.exploration.sample_path) starting at its stationary
   distribution, run until the env's termination (done) or the horizon cap H.
   Rollouts are padded to H with a mask (1 up to and including the terminating step).
   The cap is a documented choice: 50 steps for balancing (p = 0.1, so 0.9^50 = 0.5% of
   rollouts are cut) and 200 for the swing-up (p = 0.02: 0.98^200 = 1.8% cut). A cut
   is treated as a reset: the last step keeps its reset-aware next features and the
   next rollout starts from the initial-state distribution. The replay is a
   fixed-size stack of the most recent rollouts, oldest first (60 = 3 x 20 for
   balancing, 75 = 50 + 25 for the swing-up); each iteration drops the oldest
   ``new_rollouts`` and appends the new ones.

Actions. ``actions`` are the policy's a = f(s)^T theta before the env clips them (the
likelihood of Eq. 15 models those); rewards and ``rms_action_diff`` (Fig. 4b) use the
clipped torque the env applied (``state.info["action"]``).

Numerical safeguards (degenerate batches never give NaN):

* The dual works in standardised units: rewards are centred and divided by their
  (masked) standard deviation s (s = 1 if all rewards are equal), and
  (eta, v) = s (eta', v'). The solution is the same (g shifts by the mean and scales
  by s), but the solver sees O(1) numbers whatever the reward scale (1e6 included).
  eta' starts at 1 (eta = s, a data-derived start) and is bounded to
  [1e-4, 1e4] (``eta_bounds``); v' starts at 0 and carries a ridge 1e-6 |v'|^2 / 2
  (``dual_ridge``) that keeps the dual bounded when the features do not span the
  data (it does not move the eta-stationarity that makes KL = eps). The masked
  log-mean-exp is written out with a finite shift, masked entries are zeroed
  before use, so garbage in masked slots cannot leak. All rewards equal: v = 0,
  eta at its lower bound, uniform weights, KL 0. KL bound unattainable
  (eps > log n): eta at its lower bound, the weight on the best samples, KL = log n_best
  at most. A non-finite solver result falls back to uniform weights.
* C has the diagonal noise max(sigma^2, tau mean diag(F D F^T o E)), tau = 100 x
  float eps (1.2e-5 in float32), so its Cholesky exists for every D; the floor is
  inactive at the paper's settings (sigma = 1 against D of order 10^2..10^4 is far
  above it). log D is bounded to ``log_d_bounds`` (default [-15, 15]).
* mu* solves (M + rho I) mu = c + rho mu_old, rho = ``mean_ridge`` x tr(M)/d with
  mean_ridge = 1e-6: negligible when M is well conditioned, and a pull towards the
  current mean in directions the weighted data do not determine (e.g. all weight
  on one short rollout with more policy features than steps). A non-finite fit keeps
  the previous mu and D.

The solver (L-BFGS-B from jaxopt, which runs under jit and vmap) sits behind the one
function :func:`minimize`, so that a move to ``optax.lbfgs`` touches one place.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import jaxopt

from gexplore import features as feats
from gexplore.experiment import Experiment
from gexplore.exploration import chain_init, chain_step, correlation_matrix

D_FORMS = ("diag", "spherical")
POLICIES = ("linear", "rbf")
LIKELIHOODS = ("paper", "weighted")


# ================================================================== solver


class SolverResult(NamedTuple):
    """``params`` (pytree like the init), ``value`` () at them, ``iterations`` ()."""

    params: object
    value: jax.Array
    iterations: jax.Array


def minimize(fun: Callable, init, lower, upper, maxiter: int, tol: float) -> SolverResult:
    """Minimises ``fun(params)`` within box bounds by L-BFGS; jit- and vmap-able.

    ``init``, ``lower``, ``upper`` are pytrees of the same structure. Entries with two
    finite bounds are optimised through x = lo + (hi - lo) sigmoid(y) (so the bounds
    are approached, never crossed); entries with an infinite bound are free. The
    start is moved 1e-6 of the range inside the box. The single place where the
    optimiser library is used: jaxopt's L-BFGS, whose loops contain no LAPACK calls
    (its L-BFGS-B solves small linear systems with them; see ``cholesky`` below for why
    that matters on a CPU).
    """
    def split(lo, hi):
        bounded = jnp.isfinite(lo) & jnp.isfinite(hi)
        return bounded, jnp.where(bounded, lo, 0.0), jnp.where(bounded, hi - lo, 1.0)

    def to_free(x, lo, hi):
        bounded, base, width = split(lo, hi)
        u = jnp.clip((x - base) / width, 1e-6, 1.0 - 1e-6)
        return jnp.where(bounded, jnp.log(u) - jnp.log1p(-u), x)

    def to_box(y, lo, hi):
        bounded, base, width = split(lo, hi)
        return jnp.where(bounded, base + width * jax.nn.sigmoid(y), y)

    box = lambda y: jax.tree.map(to_box, y, lower, upper)
    solver = jaxopt.LBFGS(
        fun=lambda y: fun(box(y)), maxiter=maxiter, tol=tol, maxls=20, stop_if_linesearch_fails=True,
        implicit_diff=False, unroll=False,
    )
    out = solver.run(jax.tree.map(to_free, init, lower, upper))
    return SolverResult(params=box(out.params), value=out.state.value, iterations=out.state.iter_num)


# ================================================================== dual


class DualSolution(NamedTuple):
    """Solution of the REPS dual for n samples.

    eta: () temperature. v: (k,) value-function weights (V(s) = v^T phi(s)).
    weights: (n,) w_i ∝ exp(delta_i / eta), mean one over the valid samples, 0 at
      masked ones. kl: () mean_i w_i log w_i, the KL of the reweighting.
    """

    eta: jax.Array
    v: jax.Array
    weights: jax.Array
    kl: jax.Array


def _as_mask(mask, n, dtype):
    if mask is None:
        return jnp.ones((n,), dtype)
    return (jnp.asarray(mask) > 0).astype(dtype)


def masked_log_mean_exp(a: jax.Array, mask: jax.Array) -> jax.Array:
    """log( sum_i m_i exp(a_i) / sum_i m_i ) with a finite shift; (n,), (n,) -> ().

    Masked entries contribute nothing, also to the gradient; -inf if no entry is valid.
    """
    valid = mask > 0
    a = jnp.where(valid, a, -jnp.inf)
    shift = jax.lax.stop_gradient(jnp.max(a))
    shift = jnp.where(jnp.isfinite(shift), shift, 0.0)
    total = jnp.sum(jnp.where(valid, jnp.exp(a - shift), 0.0))
    return shift + jnp.log(total) - jnp.log(jnp.sum(mask))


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


def solve_dual(
    rewards: jax.Array,
    features: jax.Array,
    next_features: jax.Array,
    epsilon,
    mask: jax.Array | None = None,
    *,
    eta_bounds: tuple[float, float] = (1e-4, 1e4),
    dual_ridge: float = 1e-6,
    whiten_floor: float = 1e-6,
    maxiter: int = 100,
    tol: float = 1e-5,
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
      dual_ridge: ridge on v in standardised units (see module docstring).
      maxiter, tol: L-BFGS-B settings (tol on the projected gradient, standardised).

    Returns:
      :class:`DualSolution` with eta (), v (k,), weights (n,), kl ().
      Jittable and vmappable (epsilon may be traced).
    """
    n, k = features.shape
    dtype = jnp.result_type(rewards.dtype, features.dtype, jnp.float32)
    m = _as_mask(mask, n, dtype)
    valid = m > 0
    count = jnp.maximum(jnp.sum(m), 1.0)
    r = jnp.where(valid, rewards.astype(dtype), 0.0)
    dphi = jnp.where(valid[:, None], (next_features - features).astype(dtype), 0.0)
    r_mean = jnp.sum(r) / count
    r_std = jnp.sqrt(jnp.sum(jnp.where(valid, (r - r_mean) ** 2, 0.0)) / count)
    scale = jnp.where(r_std > 0, r_std, 1.0)
    z = jnp.where(valid, (r - r_mean) / scale, 0.0)
    # Whitening of the feature differences: with S the centred covariance of
    # phi' - phi (the dual is invariant to a shift of delta) and L = chol(S + f I),
    # f = ``whiten_floor`` x max diag S, the solver works with v' = L^T v / scale, so
    # that its Hessian starts near the identity.
    centred = jnp.where(valid[:, None], dphi - jnp.sum(dphi, axis=0) / count, 0.0)
    cov = centred.T @ centred / count
    floor = whiten_floor * jnp.maximum(jnp.max(jnp.diagonal(cov)), jnp.finfo(dtype).tiny)
    chol = cholesky(cov + floor * jnp.eye(k, dtype=dtype))
    dphi = solve_lower(chol, dphi.T).T            # rows: L^{-1} (phi'_i - phi_i)
    eps = jnp.asarray(epsilon, dtype)

    def exponents(params):
        return (z + dphi @ params["v"]) / jnp.exp(params["log_eta"])

    def objective(params):
        eta = jnp.exp(params["log_eta"])
        lme = masked_log_mean_exp(exponents(params), m)
        return eta * eps + eta * lme + 0.5 * dual_ridge * jnp.sum(params["v"] ** 2)

    init = {"log_eta": jnp.zeros((), dtype), "v": jnp.zeros((k,), dtype)}
    lower = {"log_eta": jnp.asarray(math.log(eta_bounds[0]), dtype), "v": jnp.full((k,), -jnp.inf, dtype)}
    upper = {"log_eta": jnp.asarray(math.log(eta_bounds[1]), dtype), "v": jnp.full((k,), jnp.inf, dtype)}
    params = minimize(objective, init, lower, upper, maxiter, tol).params
    params = {**params, "log_eta": _polish_log_eta(z + dphi @ params["v"], m, eps, lower["log_eta"], upper["log_eta"])}

    a = jnp.where(valid, exponents(params), -jnp.inf)
    log_w = a - (masked_log_mean_exp(a, m))          # log w_i, mean_i w_i = 1
    log_w = jnp.where(valid, log_w, 0.0)
    weights = jnp.where(valid, jnp.exp(log_w), 0.0)
    kl = jnp.sum(jnp.where(valid, weights * log_w, 0.0)) / count
    eta = scale * jnp.exp(params["log_eta"])
    v = scale * solve_lower(chol, params["v"], transpose=True)
    ok = jnp.isfinite(kl) & jnp.all(jnp.isfinite(weights)) & jnp.isfinite(eta) & jnp.all(jnp.isfinite(v))
    return DualSolution(
        eta=jnp.where(ok, eta, scale * eta_bounds[1]),
        v=jnp.where(ok, v, 0.0),
        weights=jnp.where(ok, weights, m),
        kl=jnp.where(ok, kl, 0.0),
    )


def _reweighting_kl(delta, mask, log_eta):
    """KL of w ∝ exp(delta / eta) from uniform over the valid samples; ()."""
    a = jnp.where(mask > 0, delta / jnp.exp(log_eta), -jnp.inf)
    log_w = jnp.where(mask > 0, a - masked_log_mean_exp(a, mask), 0.0)
    return jnp.sum(jnp.where(mask > 0, jnp.exp(log_w) * log_w, 0.0)) / jnp.maximum(jnp.sum(mask), 1.0)


def _polish_log_eta(delta, mask, epsilon, low, high, steps: int = 60):
    """The exact minimiser over log eta of the dual for fixed v: KL(eta) = eps by bisection.

    KL(eta) falls monotonically from its eta -> 0 value to 0, so bisection on
    [low, high] finds the root, or the bound when eps lies outside the attainable
    range. 60 halvings of an interval of width ~18 reach float64 resolution.
    """

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        too_peaked = _reweighting_kl(delta, mask, mid) > epsilon
        return jnp.where(too_peaked, mid, lo), jnp.where(too_peaked, hi, mid)

    lo, hi = jax.lax.fori_loop(0, steps, body, (low, high))
    return 0.5 * (lo + hi)


def reset_aware_next_features(next_phi: jax.Array, initial_phi_mean: jax.Array, termination_prob) -> jax.Array:
    """(1 - p) phi(s') + p E_{s0}[phi(s0)]; next_phi (..., k), initial_phi_mean (k,) -> (..., k)."""
    return (1.0 - termination_prob) * next_phi + termination_prob * initial_phi_mean


# ================================================================== weighted ML


def _noise_floor_rel(dtype) -> float:
    return 100.0 * float(jnp.finfo(dtype).eps)


def action_covariance(features, d_diag, sigma, corr, mask) -> jax.Array:
    """C = (F D F^T) o E + sigma_eff^2 I on valid steps, identity on padded ones (Eq. 17).

    Args:
      features: (H, d) policy features f(s_j) of one rollout.
      d_diag: (d,) diagonal of D.
      sigma: () action-noise std of Eq. 15.
      corr: (H, H) E_jk = (1 - beta)^|j-k|.
      mask: (H,) 1 on valid steps.

    Returns:
      (H, H) symmetric positive definite C. sigma_eff^2 = max(sigma^2, tau mean_valid
      diag(F D F^T)), tau = 100 float eps, so the Cholesky exists for every D.
    """
    valid = mask > 0
    both = valid[:, None] & valid[None, :]
    fdf = (features * d_diag) @ features.T * corr
    diag = jnp.diagonal(fdf)
    count = jnp.maximum(jnp.sum(valid), 1)
    floor = _noise_floor_rel(fdf.dtype) * jnp.sum(jnp.where(valid, diag, 0.0)) / count
    noise = jnp.maximum(sigma**2, floor)
    eye = jnp.eye(features.shape[0], dtype=fdf.dtype)
    return jnp.where(both, fdf + noise * eye, eye)


# ------------------------------------------------------------ small dense linear algebra
#
# Cholesky factorisations and triangular solves as lax.scan loops in plain jax.numpy
# instead of LAPACK custom calls. With jaxlib 0.10 on a CPU, batched LAPACK kernels
# split their batch over XLA's intra-op thread pool and wait for it; inside vmapped
# solver loops on a 2-core machine they were seen to deadlock. The scans here are
# free of that, batch under vmap like any jnp code, run unchanged on a GPU, and are
# not slower for the 2..200-sized matrices of these tasks (XLA's CPU triangular solve
# with many right-hand sides is an order of magnitude slower than a scan).


def cholesky(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive definite ``a`` (n, n); L L^T = a.

    Column by column (n scan steps of O(n^2)); a pivot that rounding makes
    non-positive is clamped to the smallest normal number instead of giving NaN.
    """
    n = a.shape[-1]
    tiny = jnp.finfo(a.dtype).tiny
    idx = jnp.arange(n)

    def column(chol, j):
        v = a[:, j] - chol @ chol[j, :]          # columns >= j of chol are still zero
        pivot = jnp.sqrt(jnp.maximum(v[j], tiny))
        col = jnp.where(idx > j, v / pivot, 0.0).at[j].set(pivot)
        return chol.at[:, j].set(col), None

    chol, _ = jax.lax.scan(column, jnp.zeros_like(a), idx)
    return chol


def solve_lower(chol: jax.Array, b: jax.Array, transpose: bool = False) -> jax.Array:
    """L^{-1} b, or L^{-T} b with ``transpose``, for lower-triangular ``chol`` (n, n).

    ``b`` is (n,) or (n, m); n scan steps of O(n m).
    """
    vector = b.ndim == 1
    rhs = b[:, None] if vector else b
    n = chol.shape[0]
    order = jnp.arange(n)[::-1] if transpose else jnp.arange(n)

    def row(x, j):
        coeff = chol[:, j] if transpose else chol[j, :]   # entries on solved rows only
        value = (rhs[j] - coeff @ x) / chol[j, j]
        return x.at[j].set(value), None

    x, _ = jax.lax.scan(row, jnp.zeros_like(rhs), order)
    return x[:, 0] if vector else x


def solve_spd(a: jax.Array, b: jax.Array) -> jax.Array:
    """a^{-1} b for symmetric positive definite ``a`` (n, n); ``b`` (n,) or (n, m)."""
    chol = cholesky(a)
    return solve_lower(chol, solve_lower(chol, b), transpose=True)


def _whitened(features, actions, weights, mask, d_diag, sigma, corr):
    """L^{-1} W^{1/2} F (H, d) and L^{-1} W^{1/2} a (H,) for one rollout, L = chol C."""
    c = action_covariance(features, d_diag, sigma, corr, mask)
    chol = cholesky(c)
    sw = jnp.sqrt(jnp.where(mask > 0, jnp.maximum(weights, 0.0), 0.0))
    out = solve_lower(chol, jnp.concatenate([sw[:, None] * features, (sw * actions)[:, None]], axis=1))
    return out[:, :-1], out[:, -1]


@jax.custom_vjp
def gaussian_terms(cov: jax.Array, u: jax.Array, logdet_weights: jax.Array):
    """(sum_j c_j log [L]_jj^2, u^T C^{-1} u) with L = chol(C), and a cheap exact gradient.

    Args:
      cov: (H, H) symmetric positive definite C. u: (H,).
      logdet_weights: (H,) c; all ones gives log det C (padded identity rows add 0).

    Returns:
      ((), ()) the weighted log-det and the quadratic form. The gradient with respect
      to C is M^T diag(c) M (M = L^{-1}; C^{-1} for c = 1, because
      sum_j c_j log L_jj^2 = sum_j (c_j - c_{j+1}) log det C_{1:j} and the leading
      blocks of M invert those of L) minus q q^T (q = C^{-1} u); with respect to u it
      is 2 q; c gets no gradient. Autodiff through the Cholesky factorisation gives
      the same numbers but is two orders of magnitude slower on a CPU.
    """
    return _gaussian_terms_fwd(cov, u, logdet_weights)[0]


def _gaussian_terms_fwd(cov, u, logdet_weights):
    chol = cholesky(cov)
    logdet = jnp.sum(logdet_weights * 2.0 * jnp.log(jnp.diagonal(chol)))
    z = solve_lower(chol, u)
    return (logdet, jnp.sum(z * z)), (chol, z, logdet_weights)


def _gaussian_terms_bwd(res, cotangent):
    chol, z, c = res
    g_logdet, g_quad = cotangent
    m = solve_lower(chol, jnp.eye(chol.shape[0], dtype=chol.dtype))     # L^{-1}
    q = solve_lower(chol, z, transpose=True)                              # C^{-1} u
    grad_cov = g_logdet * (m.T * c) @ m - g_quad * jnp.outer(q, q)
    return grad_cov, 2.0 * g_quad * q, jnp.zeros_like(c)


gaussian_terms.defvjp(_gaussian_terms_fwd, _gaussian_terms_bwd)


def gls_mean(features, actions, weights, mask, d_diag, sigma, corr, prior_mean, ridge: float = 1e-6) -> jax.Array:
    """mu* of Eq. 18 (with the inverse): generalised least squares in precision form.

    Args:
      features: (M, H, d) policy features per rollout and step.
      actions: (M, H) policy actions a = f^T theta.
      weights: (M, H) REPS weights w (mean one over valid samples; 0 allowed).
      mask: (M, H) valid steps.
      d_diag: (d,) diagonal of D. sigma: () noise std. corr: (H, H) E.
      prior_mean: (d,) the current mean, the target of the tiny ridge.
      ridge: rho / (tr(M) / d).

    Returns:
      (d,) mu* = (sum_i F_i^T W^{1/2} C_i^{-1} W^{1/2} F_i + rho I)^{-1}
                 (sum_i F_i^T W^{1/2} C_i^{-1} W^{1/2} a_i + rho mu_old).
    """
    wf, wa = jax.vmap(_whitened, in_axes=(0, 0, 0, 0, None, None, None))(
        features, actions, weights, mask, d_diag, sigma, corr
    )
    normal = jnp.einsum("ihd,ihe->de", wf, wf)
    rhs = jnp.einsum("ihd,ih->d", wf, wa)
    d = normal.shape[0]
    rho = ridge * jnp.trace(normal) / d + jnp.finfo(normal.dtype).tiny
    return solve_spd(normal + rho * jnp.eye(d, dtype=normal.dtype), rhs + rho * prior_mean)


def ml_objective(
    d_diag, sigma, features, actions, weights, mask, mean, corr, likelihood: str = "paper"
) -> jax.Array:
    """Negative log-likelihood of the actions per valid step, up to constants in D.

    Args as :func:`gls_mean`, with ``mean`` (d,) fixed. ``likelihood``:
      ``"paper"``: 1/(2N) sum_i [log det C_i + r_i^T W^{1/2} C_i^{-1} W^{1/2} r_i] (log det
      unweighted, notes §4); ``"weighted"``: log det C_i replaced by
      sum_j w_ij log [L_i]_jj^2 (ordinary weighted ML at beta = 1).
      N = number of valid steps.

    Returns:
      () the objective; minimise it over D.
    """
    if likelihood not in LIKELIHOODS:
        raise ValueError(f"likelihood must be one of {LIKELIHOODS}, got {likelihood!r}")
    valid = (mask > 0).astype(features.dtype)
    sw = jnp.sqrt(valid * jnp.maximum(weights, 0.0))
    u = sw * (actions - features @ mean)
    c = valid if likelihood == "paper" else valid * weights
    cov = jax.vmap(action_covariance, in_axes=(0, None, None, None, 0))(features, d_diag, sigma, corr, mask)
    logdet, quad = jax.vmap(gaussian_terms)(cov, u, c)
    count = jnp.maximum(jnp.sum(valid), 1.0)
    return 0.5 * (jnp.sum(logdet) + jnp.sum(quad)) / count


class MLSettings(NamedTuple):
    """Static settings of the ML fit (see :class:`REPSConfig` for their meaning)."""

    d_form: str = "diag"
    sigma: float = 1.0
    sigma_scale: float | None = None
    likelihood: str = "paper"
    rounds: int = 1
    log_d_bounds: tuple[float, float] = (-15.0, 15.0)
    maxiter: int = 50
    tol: float = 1e-4
    mean_ridge: float = 1e-6


def noise_std(d_diag, settings: MLSettings) -> jax.Array:
    """sigma of Eq. 15: fixed, or ``sigma_scale`` x mean(D) (= 0.05 lambda on the swing-up)."""
    if settings.sigma_scale is None:
        return jnp.asarray(settings.sigma, d_diag.dtype)
    return settings.sigma_scale * jnp.mean(d_diag)


def _expand_d(log_d, dim):
    return jnp.broadcast_to(jnp.exp(log_d), (dim,))


def fit_covariance(features, actions, weights, mask, mean, corr, d_init, settings: MLSettings) -> jax.Array:
    """D* = argmax of the likelihood over log D (diag: d numbers; spherical: one), mean fixed.

    Shapes as :func:`gls_mean`; ``d_init`` (d,) is the start. Returns D* (d,).
    """
    dim = features.shape[-1]
    dtype = features.dtype
    if settings.d_form == "diag":
        init = jnp.log(d_init)
    else:
        init = jnp.log(jnp.mean(d_init))[None]
    lo = jnp.full(init.shape, settings.log_d_bounds[0], dtype)
    hi = jnp.full(init.shape, settings.log_d_bounds[1], dtype)

    def objective(log_d):
        d = _expand_d(log_d, dim)
        return ml_objective(d, noise_std(d, settings), features, actions, weights, mask, mean, corr, settings.likelihood)

    out = minimize(objective, init, lo, hi, settings.maxiter, settings.tol)
    return _expand_d(out.params, dim)


class MLFit(NamedTuple):
    """mean (d,), d (d,) diagonal of D, sigma (), objective () at (mean, d), ok () 1 if finite."""

    mean: jax.Array
    d: jax.Array
    sigma: jax.Array
    objective: jax.Array
    ok: jax.Array


def weighted_ml(features, actions, weights, mask, beta, mean, d_diag, settings: MLSettings) -> MLFit:
    """Generalized weighted ML (Eq. 13-18): mu by GLS, D numerically, alternated.

    Args:
      features: (M, H, d) policy features; actions: (M, H); weights: (M, H);
      mask: (M, H); beta: () coherence; mean: (d,) and d_diag: (d,) the current policy.

    Returns:
      :class:`MLFit`. Order: mu <- GLS(D_old); ``rounds`` times {D <- argmax; mu <- GLS(D)}.
      A non-finite result keeps (mean, d_diag).
    """
    horizon = features.shape[1]
    corr = correlation_matrix(beta, horizon).astype(features.dtype)
    ridge = settings.mean_ridge
    gls = lambda d, mu: gls_mean(features, actions, weights, mask, d, noise_std(d, settings), corr, mu, ridge)
    mu = gls(d_diag, mean)
    d = d_diag
    for _ in range(settings.rounds):
        d = fit_covariance(features, actions, weights, mask, mu, corr, d, settings)
        mu = gls(d, mu)
    sigma = noise_std(d, settings)
    obj = ml_objective(d, sigma, features, actions, weights, mask, mu, corr, settings.likelihood)
    ok = jnp.all(jnp.isfinite(mu)) & jnp.all(jnp.isfinite(d)) & jnp.isfinite(obj)
    return MLFit(
        mean=jnp.where(ok, mu, mean),
        d=jnp.where(ok, d, d_diag),
        sigma=jnp.where(ok, sigma, noise_std(d_diag, settings)),
        objective=obj,
        ok=ok.astype(features.dtype),
    )


# ================================================================== rollouts and replay


class Rollouts(NamedTuple):
    """A stack of M rollouts padded to H steps (any leading batch shape ``...``).

    obs: (..., H, ds) s_t. next_obs: (..., H, ds) the physical successor s_{t+1}.
    actions: (..., H) policy actions f(s_t)^T theta_t (unclipped).
    torques: (..., H) the clipped torque the env applied for a_t.
    rewards: (..., H) r(s_t, a_t). mask: (..., H) 1 up to and including the step
    that terminated the episode, 0 after it.
    """

    obs: jax.Array
    next_obs: jax.Array
    actions: jax.Array
    torques: jax.Array
    rewards: jax.Array
    mask: jax.Array


def parameter_path(key, beta, mean, d_diag, horizon: int) -> jax.Array:
    """theta_0 .. theta_{H-1} of the beta chain (Eq. 5) for diagonal D; (H, d).

    The same chain as gexplore.exploration.sample_path (its chain_init / chain_step),
    with the Cholesky factor of the diagonal D written down as diag(sqrt(D)).
    """
    scale_tril = jnp.diag(jnp.sqrt(d_diag))
    init_key, step_key = jax.random.split(key)
    state = chain_init(init_key, beta, mean, scale_tril)

    def body(state, k):
        return chain_step(k, state, beta, mean, scale_tril), state.theta

    _, path = jax.lax.scan(body, state, jax.random.split(step_key, horizon))
    return path


def rollout(env, key, beta, mean, d_diag, horizon: int, policy_features: Callable) -> Rollouts:
    """One episode of at most ``horizon`` steps with a fresh beta-chain parameter path.

    Args:
      env: a brax Env with scalar action whose ``done`` marks a reset (envs.pendulum).
      key: PRNG key. beta: () coherence. mean: (d,), d_diag: (d,) the policy N(mu, D).
      horizon: H, static. policy_features: f, (ds,) -> (d,).

    Returns:
      :class:`Rollouts` of one episode (leaves (H, ...)).
    """
    reset_key, path_key = jax.random.split(key)
    state = env.reset(reset_key)
    thetas = parameter_path(path_key, beta, mean, d_diag, horizon)
    dtype = state.obs.dtype

    def body(carry, theta):
        state, alive = carry
        action = policy_features(state.obs) @ theta
        nxt = env.step(state, action[None])
        torque = nxt.info.get("action", action) if isinstance(nxt.info, dict) else action
        out = (state.obs, nxt.obs, action, torque, nxt.reward, alive)
        return (nxt, alive * (1.0 - nxt.done)), out

    _, (obs, next_obs, actions, torques, rewards, mask) = jax.lax.scan(
        body, (state, jnp.ones((), dtype)), thetas.astype(dtype)
    )
    return Rollouts(obs, next_obs, actions, torques, rewards, mask)


def sample_rollouts(env, key, num, beta, mean, d_diag, horizon: int, policy_features: Callable) -> Rollouts:
    """``num`` independent rollouts (leaves (num, H, ...))."""
    keys = jax.random.split(key, num)
    return jax.vmap(lambda k: rollout(env, k, beta, mean, d_diag, horizon, policy_features))(keys)


def replay_push(replay: Rollouts, new: Rollouts) -> Rollouts:
    """Drops the oldest rollouts and appends ``new``: (R, ...) + (m, ...) -> (R, ...), oldest first."""
    m = jax.tree.leaves(new)[0].shape[0]
    return jax.tree.map(lambda old, nw: jnp.concatenate([old[m:], nw], axis=0), replay, new)


def average_reward(rollouts: Rollouts) -> jax.Array:
    """Average reward per valid step over all rollouts; ()."""
    return jnp.sum(rollouts.rewards * rollouts.mask) / jnp.maximum(jnp.sum(rollouts.mask), 1.0)


def rms_action_diff(rollouts: Rollouts) -> jax.Array:
    """Root-mean-square of a_{t+1} - a_t (applied torques) within episodes (Fig. 4b); ()."""
    diff = jnp.diff(rollouts.torques, axis=-1)
    both = rollouts.mask[..., 1:] * rollouts.mask[..., :-1]
    return jnp.sqrt(jnp.sum(both * diff**2) / jnp.maximum(jnp.sum(both), 1.0))


# ================================================================== config and update


@dataclasses.dataclass(frozen=True)
class REPSConfig:
    """Settings of generalized REPS (Sec. 2.2, 3.3, 3.5). Defaults: balancing (Sec. 3.3).

    epsilon: KL bound (> 0; the paper: 0.5).
    initial_rollouts: rollouts before the first update = replay size R (60; 75 swing-up).
    new_rollouts: rollouts per iteration replacing the oldest (20; 25), <= R.
    horizon: cap H on the rollout length (50; 200), see module docstring.
    num_features: random Fourier features of the value function (100).
    bandwidths: their bandwidths for [cos x, sin x, xdot] ((0.35, 0.35, 6.5)).
    policy: ``"linear"`` (a = s^T theta) or ``"rbf"`` (the 9 x 7 grid of Sec. 3.5).
    d_form: ``"diag"`` or ``"spherical"`` (D = lambda I).
    d_init: initial diagonal of D: one entry per policy feature, or one entry for all
      (diag(120^2, 9^2) balancing; lambda = 400 swing-up, our choice: the paper does not
      print it; it gives torques of about +-30 N m, the limit, under the initial policy).
    sigma: action-noise std of Eq. 15 (1), used when sigma_scale is None.
    sigma_scale: if set, sigma = sigma_scale x mean(D) (0.05 on the swing-up).
    likelihood: ``"paper"`` (unweighted log det) or ``"weighted"`` (ordinary weighted ML).
    ml_rounds: mu/D alternation rounds (>= 1).
    iterations: learning iterations (30 balancing, 15 swing-up: our choice, the paper
      does not print them; both leave room to see convergence).
    reset_samples: draws of the initial state for E_{s0}[phi(s0)].
    dual_maxiter, d_maxiter: L-BFGS-B iteration caps of the dual and the D fit.
    eta_bounds: bounds of eta in units of the rewards' std.
    log_d_bounds: bounds of log D (natural log).
    """

    epsilon: float = 0.5
    initial_rollouts: int = 60
    new_rollouts: int = 20
    horizon: int = 50
    num_features: int = 100
    bandwidths: tuple[float, ...] = feats.PENDULUM_RFF_BANDWIDTHS
    policy: str = "linear"
    d_form: str = "diag"
    d_init: tuple[float, ...] = (120.0**2, 9.0**2)
    sigma: float = 1.0
    sigma_scale: float | None = None
    likelihood: str = "paper"
    ml_rounds: int = 1
    iterations: int = 30
    reset_samples: int = 1000
    dual_maxiter: int = 100
    d_maxiter: int = 50
    eta_bounds: tuple[float, float] = (1e-4, 1e4)
    log_d_bounds: tuple[float, float] = (-15.0, 15.0)

    @property
    def policy_dim(self) -> int:
        return 2 if self.policy == "linear" else math.prod(feats.SWING_UP_GRID)

    def validate(self, prefix: str = "reps") -> None:
        """Raises ``ValueError`` naming the first field outside its allowed range."""

        def fail(name, allowed, value):
            raise ValueError(f"{prefix}.{name} must be {allowed}, got {value!r}")

        def integer(name, low):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                fail(name, f"an integer >= {low}", value)

        if not (self.epsilon > 0 and math.isfinite(self.epsilon)):
            fail("epsilon", "a finite number > 0", self.epsilon)
        for name, low in (("initial_rollouts", 1), ("new_rollouts", 1), ("horizon", 2), ("num_features", 1),
                          ("ml_rounds", 1), ("iterations", 1), ("reset_samples", 1), ("dual_maxiter", 1),
                          ("d_maxiter", 1)):
            integer(name, low)
        if self.new_rollouts > self.initial_rollouts:
            fail("new_rollouts", f"<= initial_rollouts ({self.initial_rollouts})", self.new_rollouts)
        if len(self.bandwidths) != 3 or any(not (b > 0) for b in self.bandwidths):
            fail("bandwidths", "three numbers > 0 (for cos x, sin x, xdot)", self.bandwidths)
        if self.policy not in POLICIES:
            fail("policy", f"one of {POLICIES}", self.policy)
        if self.d_form not in D_FORMS:
            fail("d_form", f"one of {D_FORMS}", self.d_form)
        if self.likelihood not in LIKELIHOODS:
            fail("likelihood", f"one of {LIKELIHOODS}", self.likelihood)
        allowed_len = (1,) if self.d_form == "spherical" else (1, self.policy_dim)
        if len(self.d_init) not in allowed_len or any(not (d > 0 and math.isfinite(d)) for d in self.d_init):
            fail("d_init", f"{' or '.join(map(str, allowed_len))} finite numbers > 0", self.d_init)
        if not (self.sigma > 0 and math.isfinite(self.sigma)):
            fail("sigma", "a finite number > 0", self.sigma)
        if self.sigma_scale is not None and not (self.sigma_scale > 0 and math.isfinite(self.sigma_scale)):
            fail("sigma_scale", "None or a finite number > 0", self.sigma_scale)
        lo, hi = self.eta_bounds
        if not (0 < lo < 1 < hi < math.inf):
            fail("eta_bounds", "(low, high) with 0 < low < 1 < high < inf", self.eta_bounds)
        lo, hi = self.log_d_bounds
        if not (-math.inf < lo < hi < math.inf):
            fail("log_d_bounds", "(low, high) finite with low < high", self.log_d_bounds)
        for d in self.d_init:
            if not lo <= math.log(d) <= hi:
                fail("d_init", f"within exp(log_d_bounds) = [{math.exp(lo):.3g}, {math.exp(hi):.3g}]", self.d_init)

    def ml_settings(self) -> MLSettings:
        return MLSettings(
            d_form=self.d_form,
            sigma=self.sigma,
            sigma_scale=self.sigma_scale,
            likelihood=self.likelihood,
            rounds=self.ml_rounds,
            log_d_bounds=self.log_d_bounds,
            maxiter=self.d_maxiter,
        )


def balancing_config(**overrides) -> REPSConfig:
    """The balancing task's settings (Sec. 3.3); the defaults of :class:`REPSConfig`."""
    return dataclasses.replace(REPSConfig(), **overrides)


def swing_up_config(**overrides) -> REPSConfig:
    """The swing-up's settings (Sec. 3.5): 75 = 50 + 25 rollouts, RBF policy, D = lambda I."""
    base = REPSConfig(
        initial_rollouts=75,
        new_rollouts=25,
        horizon=200,
        policy="rbf",
        d_form="spherical",
        d_init=(400.0,),
        sigma_scale=0.05,
        iterations=15,
    )
    return dataclasses.replace(base, **overrides)


def policy_feature_fn(cfg: REPSConfig, dtype=None) -> Callable:
    """f(s) of the policy: identity (linear policy) or the swing-up RBF grid; (2,) -> (d,)."""
    if cfg.policy == "linear":
        return lambda s: s
    grid = feats.rbf_grid(dtype=dtype)
    return lambda s: feats.rbf(grid, s)


class UpdateResult(NamedTuple):
    """dual: :class:`DualSolution` over the R x H samples (weights (R, H)); ml: :class:`MLFit`."""

    dual: DualSolution
    ml: MLFit


def reps_update(
    value_features, next_value_features, rewards, policy_features, actions, mask,
    beta, mean, d_diag, epsilon, cfg: REPSConfig,
) -> UpdateResult:
    """One REPS policy update (dual, then generalized weighted ML) on a replay.

    Args:
      value_features: (R, H, k) phi(s_t). next_value_features: (R, H, k) reset-aware.
      rewards: (R, H). policy_features: (R, H, d) f(s_t). actions: (R, H). mask: (R, H).
      beta: (). mean, d_diag: (d,) the current policy. epsilon: () KL bound.
      cfg: static settings.

    Returns:
      :class:`UpdateResult`; ``dual.weights`` has shape (R, H).
    """
    shape = rewards.shape
    k = value_features.shape[-1]
    dual = solve_dual(
        rewards.reshape(-1), value_features.reshape(-1, k), next_value_features.reshape(-1, k),
        epsilon, mask.reshape(-1), eta_bounds=cfg.eta_bounds, maxiter=cfg.dual_maxiter,
    )
    weights = dual.weights.reshape(shape)
    ml = weighted_ml(policy_features, actions, weights, mask, beta, mean, d_diag, cfg.ml_settings())
    return UpdateResult(dual=dual._replace(weights=weights), ml=ml)


class REPSState(NamedTuple):
    """Carry of one trial: ``key``; policy ``mean`` (d,), ``d`` (d,); value-feature
    ``rff`` params; ``phi0`` (k,) = E_{s0}[phi(s0)]; ``replay`` (:class:`Rollouts`, R
    rollouts); ``initial_reward`` () of the initial rollouts."""

    key: jax.Array
    mean: jax.Array
    d: jax.Array
    rff: feats.RFFParams
    phi0: jax.Array
    replay: Rollouts
    initial_reward: jax.Array


def make_experiment(cfg, env=None, num_iterations: int | None = None) -> Experiment:
    """Generalized REPS on a pendulum task as an :class:`~gexplore.experiment.Experiment`.

    Args:
      cfg: a :class:`REPSConfig`, or a full experiment config with a ``reps`` section
        (then ``env`` defaults to ``gexplore.config.make_env(cfg)`` and
        ``num_iterations`` to ``cfg.iterations``).
      env: the brax Env (envs.pendulum); its ``termination_prob`` enters the
        reset-aware next features.
      num_iterations: default ``cfg.iterations``.

    Returns:
      ``Experiment(axes=("beta",), init, iteration, num_iterations)``. ``init(key,
      hyper)`` draws the value features, E_{s0}[phi(s0)] and the initial R rollouts
      from the initial policy (mean 0, D = d_init). ``iteration(carry, hyper)``
      updates the policy on the replay, then samples ``new_rollouts`` with the new
      policy and pushes them into the replay. Metrics (all per iteration):
      ``reward`` (average reward per step of the new rollouts), ``kl``, ``eta``,
      ``rms_action_diff`` (of the new rollouts), ``episode_length`` (mean valid steps of
      the new rollouts), ``policy_mean`` (d,), ``policy_var`` (d,) the new D,
      ``ml_objective``, ``ml_ok`` (1 if the fit was finite) and ``initial_reward``
      (the same value every iteration: the initial rollouts' average reward).
    """
    if hasattr(cfg, "reps") and not isinstance(cfg, REPSConfig):
        full = cfg
        cfg = full.reps
        if env is None:
            from gexplore.config import make_env

            env = make_env(full)
        if num_iterations is None:
            num_iterations = full.iterations
    if not isinstance(cfg, REPSConfig):
        raise TypeError(f"make_experiment takes a REPSConfig, got {type(cfg).__name__}")
    cfg.validate()
    if env is None:
        raise ValueError("make_experiment: env is required with a bare REPSConfig")
    num_iterations = cfg.iterations if num_iterations is None else int(num_iterations)
    if num_iterations < 1:
        raise ValueError(f"num_iterations must be an integer >= 1, got {num_iterations}")
    p = float(getattr(env, "termination_prob", 0.0))
    dtype = jnp.result_type(float)
    f_policy = policy_feature_fn(cfg, dtype)
    dim = cfg.policy_dim

    def sample(key, beta, mean, d, num):
        return sample_rollouts(env, key, num, beta, mean, d, cfg.horizon, f_policy)

    def init(key, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        k_rff, k_s0, k_roll, key = jax.random.split(key, 4)
        rff_params = feats.init_rff(k_rff, cfg.num_features, cfg.bandwidths, dtype)
        s0 = jax.vmap(env.reset)(jax.random.split(k_s0, cfg.reset_samples)).obs
        phi0 = jnp.mean(feats.pendulum_rff(rff_params, s0), axis=0)
        mean = jnp.zeros((dim,), dtype)
        d = jnp.broadcast_to(jnp.asarray(cfg.d_init, dtype), (dim,))
        replay = sample(k_roll, beta, mean, d, cfg.initial_rollouts)
        return REPSState(key, mean, d, rff_params, phi0, replay, average_reward(replay))

    def iteration(state: REPSState, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        rp = state.replay
        phi = feats.pendulum_rff(state.rff, rp.obs)
        phi_next = reset_aware_next_features(feats.pendulum_rff(state.rff, rp.next_obs), state.phi0, p)
        upd = reps_update(
            phi, phi_next, rp.rewards, f_policy(rp.obs),
            rp.actions, rp.mask, beta, state.mean, state.d, cfg.epsilon, cfg,
        )
        key, k_new = jax.random.split(state.key)
        new = sample(k_new, beta, upd.ml.mean, upd.ml.d, cfg.new_rollouts)
        metrics = {
            "reward": average_reward(new),
            "kl": upd.dual.kl,
            "eta": upd.dual.eta,
            "rms_action_diff": rms_action_diff(new),
            "episode_length": jnp.mean(jnp.sum(new.mask, axis=-1)),
            "policy_mean": upd.ml.mean,
            "policy_var": upd.ml.d,
            "ml_objective": upd.ml.objective,
            "ml_ok": upd.ml.ok,
            "initial_reward": state.initial_reward,
        }
        carry = state._replace(key=key, mean=upd.ml.mean, d=upd.ml.d, replay=replay_push(rp, new))
        return carry, metrics

    return Experiment(axes=("beta",), init=init, iteration=iteration, num_iterations=num_iterations)
