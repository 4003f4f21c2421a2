"""Relative entropy policy search with generalized exploration (Sec. 2.2, Eq. 8-18).

One REPS iteration on a replay of the most recent rollouts:

1. **Dual** (Eq. 8-12, notes §4). With value features phi and reset-aware expected next
   features phi'_i = (1 - p) phi(s'_i) + p E_{s0}[phi(s0)] (an episode ends with
   probability p per step, read as a reset to the initial-state distribution), the
   sample-based dual is::

       g(eta, v) = eta eps + eta log mean_i exp(delta_i / eta),
       delta_i   = r_i + v^T (phi'_i - phi_i),

   minimised over (log eta, v) (:func:`solve_dual`). The weights w_i ∝ exp(delta_i / eta)
   are normalised to mean one over the valid samples; the KL divergence of the
   reweighting from the sampling distribution, mean_i w_i log w_i, equals eps at the
   optimum whenever the bound is attainable.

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
     numerically (:func:`fit_covariance`): up to terms constant in D it is
     -1/2 sum_i [log det C_i + r_i^T W_i^{1/2} C_i^{-1} W_i^{1/2} r_i], r_i = a_i - F_i mu,
     since log det Sigma~ = log det C - sum log w. This is the paper's form: the
     log-det term is *unweighted*. ``likelihood="weighted"`` replaces log det C by
     sum_j w_j log [L]_jj^2 (L = chol C: the weighted sum of the sequential conditional
     log-variances), which at beta = 1 is ordinary weighted ML,
     sum_j w_j log N(a_j; f_j^T mu, c_j). The two D* differ wherever the action
     variance depends on the state.
   * Alternation: mu and D are fitted by coordinate ascent on that one objective,
     ``ml_rounds`` times (default 1): mu <- GLS(D_old); then per round
     D <- argmax L(mu, .), mu <- GLS(D). No step decreases the likelihood (the mean
     step is exact given D, the D step starts from the current D), and the final mu
     is the GLS mean for the D it is used with.
   * D is diagonal (``d_form="diag"``, the balancing task: init diag(120^2, 9^2),
     sigma = 1) or spherical, D = lambda I (``"spherical"``, the swing-up: one
     parameter, sigma = 0.05 lambda via ``sigma_scale``).
   * Two exact evaluations of the same likelihood: a Kalman filter over the chain
     (the actions are a linear-Gaussian state-space model with hidden theta_t;
     O(H d^2) per rollout, used for d <= 8 policy features, e.g. balancing) and the
     Cholesky factor of the dense H x H matrix C (O(H^3), used for more features, e.g.
     the swing-up's 63). Tests show they agree.

3. **Rollouts and replay.** Each rollout is one episode: a fresh parameter path of the
   beta chain (Eq. 5, started from its stationary distribution), run until the env's
   termination (done) or the horizon cap H. Rollouts are padded to H with a mask (1 up
   to and including the terminating step). The cap is a documented choice: 50 steps
   for balancing (p = 0.1, so 0.9^50 = 0.5% of rollouts are cut) and 200 for the
   swing-up (p = 0.02: 0.98^200 = 1.8% cut). A cut is treated as a reset: the last step
   keeps its reset-aware next features and the next rollout starts from the
   initial-state distribution. The replay is a fixed-size stack of the most recent
   rollouts, oldest first (60 = 3 x 20 for balancing, 75 = 50 + 25 for the swing-up);
   each iteration drops the oldest ``new_rollouts`` and appends the new ones.

Actions. ``actions`` are the policy's a = f(s)^T theta before the env clips them (the
likelihood of Eq. 15 models those); rewards and ``rms_action_diff`` (Fig. 4b) use the
clipped torque the env applied (``state.info["action"]``).

Numerical safeguards (degenerate batches never give NaN):

* The dual works in standardised units: rewards are centred and divided by their
  (masked) standard deviation s (s = 1 if all rewards are equal), so
  (eta, v) = s (eta', v') and the solver sees O(1) numbers whatever the reward scale
  (1e6 included). The feature differences are whitened by the Cholesky factor of
  their centred covariance plus ``whiten_floor`` (1e-6) x its largest diagonal entry,
  so the problem in v' is well scaled. eta' is bounded to [1e-4, 1e4]
  (``eta_bounds``); v' starts at 0 (eta' at its exact value for v' = 0) and carries a ridge ``dual_ridge`` |v'|^2 / 2 (1e-3 in these whitened units): without
  it, batches whose feature differences nearly separate (e.g. a pendulum resting
  against its stop) make the dual unbounded below and drive v to infinity. The ridge
  relaxes the feature constraint of Eq. 12 slightly and does not affect the KL.
  The dual is minimised jointly over (eta', v') by a fixed number (``dual_maxiter``,
  30) of damped Newton steps with the exact Hessian (a weighted covariance,
  :func:`_dual_terms`) and a backtracking search over 16 step lengths; then eta is
  polished by bisection for fixed v: KL(eta) = eps is the exact minimiser in eta, so
  the returned KL equals eps to float precision. Weights are computed from
  delta - max(delta) so that their relative precision survives eta -> 0. The masked
  log-mean-exp is written out with a finite shift, and masked entries are zeroed
  before use, so garbage (NaN included) in masked slots cannot leak.
  All rewards equal and no feature drift: uniform weights, KL 0, eta at its lower
  bound (with drift, the weights move only to meet the feature constraint). A KL bound that
  cannot be reached (eps > log n): eta at its lower bound, the weight on the best
  samples. A non-finite result falls back to uniform weights.
* C's noise is sigma_eff^2 = max(sigma^2, tau mean_j f_j^T D f_j), tau = 100 x float
  eps (1.2e-5 in float32), so its Cholesky exists for every D; at the paper's
  settings the floor is far below sigma^2 (balancing: about 7e-3 against 1). log D is
  bounded to ``log_d_bounds`` (default [-15, 15]).
* mu* solves (M + rho I) mu = c + rho mu_old, rho = ``mean_ridge`` x tr(M)/d with
  mean_ridge = 1e-6: negligible when M is well conditioned, and a pull towards the
  current mean in directions the weighted data do not determine (e.g. all weight
  on one short rollout with more policy features than steps). A non-finite fit keeps
  the previous mu and D. The system is solved for mu - mu_old (features the data
  never touch keep mu_old exactly) and equilibrated to unit diagonal
  (:func:`solve_spd`), so RBF features that the data barely reach do not break the
  float32 factorisation.

The D fit uses L-BFGS from jaxopt (it runs under jit and vmap) behind the one
function :func:`minimize`, so that a move to ``optax.lbfgs`` touches one place. The
dual has its own Newton solver: its Hessian is cheap and exact, and a fixed step
count gives every cell of a vmapped grid the same cost and a solution that does not
depend on how the samples are padded or scaled. The
linear algebra is written as jax.numpy scans (:func:`cholesky`, :func:`solve_lower`),
see the note above :func:`cholesky`.
"""

from __future__ import annotations

import dataclasses
import functools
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

    ``init``, ``lower``, ``upper`` are pytrees of the same structure (bounds may be
    infinite). The objective sees the parameters clipped to the box, so the gradient
    vanishes beyond a bound and the result is returned clipped: a parameter that the
    objective drives outwards ends at its bound. (A sigmoid reparametrisation of the
    box was tried and rejected: it flattens the objective near wide bounds and the line
    search overshoots the minimum.) The single place where the optimiser library is
    used: jaxopt's L-BFGS with the zoom line search, whose loops contain no LAPACK
    calls (see ``cholesky`` below for why that matters on a CPU).
    """
    box = lambda y: jax.tree.map(jnp.clip, y, lower, upper)
    solver = jaxopt.LBFGS(
        fun=lambda y: fun(box(y)), maxiter=maxiter, tol=tol, maxls=30, stop_if_linesearch_fails=True,
        implicit_diff=False, unroll=False,
    )
    out = solver.run(box(init))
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
    dual_ridge: float = 1e-3,
    whiten_floor: float = 1e-6,
    maxiter: int = 30,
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
      maxiter: Newton steps (a fixed number: every cell of a grid costs the same).

    Returns:
      :class:`DualSolution` with eta (), v (k,), weights (n,), kl ().
      Jittable and vmappable (epsilon may be traced).
    """
    n = features.shape[0]
    dtype = jnp.result_type(rewards.dtype, features.dtype, jnp.float32)
    m = _as_mask(mask, n, dtype)
    valid = m > 0
    dphi = jnp.where(valid[:, None], (next_features - features).astype(dtype), 0.0)
    z, scale = standardise_rewards(rewards.astype(dtype), m)
    # Whitening of the feature differences: with S the centred covariance of
    # phi' - phi (the dual is invariant to a shift of delta) and L = chol(S + f I),
    # f = ``whiten_floor`` x max diag S, the solver works with v' = L^T v / scale, so
    # that its Hessian starts near the identity.
    chol, dphi = whiten_rows(dphi, m, whiten_floor)    # rows: L^{-1} (phi'_i - phi_i)
    eps = jnp.asarray(epsilon, dtype)
    lo, hi = (jnp.asarray(b, dtype) for b in eta_bounds)
    v, eta = _newton_dual(z, dphi, m, eps, lo, hi, dual_ridge, maxiter)
    delta = z + dphi @ v
    log_eta = log_eta_for_kl(delta, m, eps, jnp.log(lo), jnp.log(hi))
    v = scale * solve_lower(chol, v, transpose=True)
    return finish_dual(delta, m, log_eta, scale, v, eta_bounds[1])


def whiten_rows(x, mask, whiten_floor, factor=None, solve=None):
    """(L, rows of x times L^{-T}): L = chol(S + f I) of the centred covariance S of x.

    x: (n, k) (0 at masked rows); mask: (n,); f = ``whiten_floor`` x max diag S.
    ``factor`` / ``solve`` (defaults: :func:`cholesky`, :func:`solve_lower`) may be
    blocked forms of the same factorisation (gexplore.hand). Returns L (k, k), (n, k).
    """
    factor = cholesky if factor is None else factor
    solve = solve_lower if solve is None else solve
    k = x.shape[-1]
    count = jnp.maximum(jnp.sum(mask), 1.0)
    centred = jnp.where(mask[:, None] > 0, x - jnp.sum(x, axis=0) / count, 0.0)
    cov = centred.T @ centred / count
    floor = whiten_floor * jnp.maximum(jnp.max(jnp.diagonal(cov)), jnp.finfo(x.dtype).tiny)
    chol = factor(cov + floor * jnp.eye(k, dtype=x.dtype))
    return chol, solve(chol, x.T).T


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
      samples, v = 0, eta = scale x eta_high and kl = 0.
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
    return DualSolution(
        eta=jnp.where(ok, eta, scale * eta_high),
        v=jnp.where(ok, v, 0.0),
        weights=jnp.where(ok, weights, mask),
        kl=jnp.where(ok, kl, 0.0),
    )


def _dual_terms(z, x, mask, eta, v, eps, ridge):
    """Value, gradient and Hessian of the standardised dual in (eta, v); (), (k+1,), (k+1, k+1).

    g = eta eps + eta log mean_i exp(u_i) + ridge |v|^2 / 2, u_i = (z_i + x_i^T v) / eta.
    With p the normalised weights: dg/dv = x^T p + ridge v, dg/deta = eps - KL(p);
    d2g/dv2 = Cov_p(x) / eta + ridge I, d2g/dv deta = -Cov_p(x, u) / eta,
    d2g/deta2 = Var_p(u) / eta (the dual is jointly convex, so this is PSD).
    """
    valid = mask > 0
    u = jnp.where(valid, (z + x @ v) / eta, -jnp.inf)
    lme = masked_log_mean_exp(u, mask)
    p = jnp.where(valid, jnp.exp(u - lme), 0.0) / jnp.maximum(jnp.sum(mask), 1.0)
    u = jnp.where(valid, u, 0.0)
    xbar, ubar = x.T @ p, p @ u
    xc, uc = x - xbar, u - ubar
    pxc = p[:, None] * xc
    value = eta * eps + eta * lme + 0.5 * ridge * jnp.sum(v**2)
    grad = jnp.concatenate([(eps + lme - ubar)[None], xbar + ridge * v])
    h_vv = xc.T @ pxc / eta + ridge * jnp.eye(x.shape[1], dtype=x.dtype)
    h_ve = -(pxc.T @ uc) / eta
    h_ee = p @ uc**2 / eta
    hess = jnp.block([[h_ee[None, None], h_ve[None, :]], [h_ve[:, None], h_vv]])
    return value, grad, hess


def _dual_value(z, x, mask, eta, v, eps, ridge):
    u = (z + x @ v) / eta
    return eta * eps + eta * masked_log_mean_exp(u, mask) + 0.5 * ridge * jnp.sum(v**2)


def _newton_dual(z, x, mask, eps, lo, hi, ridge, iterations: int, steps: int = 16):
    """Minimises the standardised dual over eta in [lo, hi] and v by damped Newton steps.

    Starts from v = 0 and the exact eta for it. Each step solves the (k+1)-dimensional
    Newton system (with a relative jitter), then backtracks over the step lengths
    1, 1/2, ..., 2^-(steps-1), eta projected onto its bounds, and takes the first that
    does not increase g (none: stay). A fixed number of steps, so the cost is the same
    for every cell of a vmapped grid. Returns (v (k,), eta ()).
    """
    dtype = x.dtype
    k = x.shape[1]
    v0 = jnp.zeros((k,), dtype)
    eta0 = jnp.exp(log_eta_for_kl(z, mask, eps, jnp.log(lo), jnp.log(hi)))
    lengths = 0.5 ** jnp.arange(steps, dtype=dtype)

    def body(_, carry):
        eta, v = carry
        value, grad, hess = _dual_terms(z, x, mask, eta, v, eps, ridge)
        jitter = 1e-7 * jnp.maximum(jnp.max(jnp.diagonal(hess)), jnp.finfo(dtype).tiny)
        step = solve_spd(hess + jitter * jnp.eye(k + 1, dtype=dtype), grad)
        step = jnp.where(jnp.all(jnp.isfinite(step)), step, 0.0)
        etas = jnp.clip(eta - lengths * step[0], lo, hi)
        vs = v[None, :] - lengths[:, None] * step[None, 1:]
        values = jax.vmap(_dual_value, in_axes=(None, None, None, 0, 0, None, None))(z, x, mask, etas, vs, eps, ridge)
        ok = jnp.isfinite(values) & (values <= value)
        first = jnp.argmax(ok)
        take = ok[first]
        return jnp.where(take, etas[first], eta), jnp.where(take, vs[first], v)

    eta, v = jax.lax.fori_loop(0, iterations, body, (eta0, v0))
    return v, eta


def reweighting_kl(delta, mask, log_eta):
    """KL of w ∝ exp(delta / eta) from uniform over the valid samples (Eq. 9).

    delta, mask: (n,) (mask 1 for a valid sample); log_eta: () -> ().
    """
    a = jnp.where(mask > 0, delta / jnp.exp(log_eta), -jnp.inf)
    log_w = jnp.where(mask > 0, a - masked_log_mean_exp(a, mask), 0.0)
    return jnp.sum(jnp.where(mask > 0, jnp.exp(log_w) * log_w, 0.0)) / jnp.maximum(jnp.sum(mask), 1.0)


def log_eta_for_kl(delta, mask, epsilon, low, high, steps: int = 60):
    """The exact minimiser over log eta of the dual for fixed v: KL(eta) = eps by bisection.

    KL(eta) falls monotonically from its eta -> 0 value to 0, so bisection on
    [low, high] finds the root, or the bound when eps lies outside the attainable
    range. 60 halvings of an interval of width ~18 reach float64 resolution.
    Also the eta step of the hand's block dual (gexplore.hand).

    delta, mask: (n,); epsilon, low, high: () (low, high bound log eta) -> ().
    """

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        too_peaked = reweighting_kl(delta, mask, mid) > epsilon
        return jnp.where(too_peaked, mid, lo), jnp.where(too_peaked, hi, mid)

    lo, hi = jax.lax.fori_loop(0, steps, body, (low, high))
    return 0.5 * (lo + hi)


def reset_aware_next_features(next_phi: jax.Array, initial_phi_mean: jax.Array, termination_prob) -> jax.Array:
    """(1 - p) phi(s') + p E_{s0}[phi(s0)]; next_phi (..., k), initial_phi_mean (k,) -> (..., k)."""
    return (1.0 - termination_prob) * next_phi + termination_prob * initial_phi_mean


# ================================================================== weighted ML


METHODS = ("auto", "kalman", "dense")
KALMAN_MAX_DIM = 8


def _noise_floor_rel(dtype) -> float:
    return 100.0 * float(jnp.finfo(dtype).eps)


def action_noise(features, d_diag, sigma, mask) -> jax.Array:
    """sigma_eff^2 = max(sigma^2, tau mean_valid f_j^T D f_j), tau = 100 float eps; ().

    The floor keeps C's Cholesky defined for every D; it is inactive at the paper's
    settings. ``features`` (H, d), ``d_diag`` (d,), ``sigma`` (), ``mask`` (H,).
    """
    valid = mask > 0
    diag = jnp.sum(features**2 * d_diag, axis=-1)
    count = jnp.maximum(jnp.sum(valid), 1)
    floor = _noise_floor_rel(diag.dtype) * jnp.sum(jnp.where(valid, diag, 0.0)) / count
    return jnp.maximum(sigma**2, floor)


def action_covariance(features, d_diag, sigma, corr, mask) -> jax.Array:
    """C = (F D F^T) o E + sigma_eff^2 I on valid steps, identity on padded ones (Eq. 17).

    Args:
      features: (H, d) policy features f(s_j) of one rollout.
      d_diag: (d,) diagonal of D.
      sigma: () action-noise std of Eq. 15 (sigma_eff: :func:`action_noise`).
      corr: (H, H) E_jk = (1 - beta)^|j-k|.
      mask: (H,) 1 on valid steps.

    Returns:
      (H, H) symmetric positive definite C.
    """
    valid = mask > 0
    both = valid[:, None] & valid[None, :]
    fdf = (features * d_diag) @ features.T * corr
    eye = jnp.eye(features.shape[0], dtype=fdf.dtype)
    return jnp.where(both, fdf + action_noise(features, d_diag, sigma, mask) * eye, eye)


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
    """a^{-1} b for symmetric positive semi-definite ``a`` (n, n); ``b`` (n,) or (n, m).

    Equilibrated: with s = diag(a)^{-1/2} the factorised matrix is s a s (unit diagonal)
    plus 10 float eps on its diagonal (1.2e-6 in float32), so that ill-conditioned
    normal matrices (RBF features that the data barely touch) factorise without
    pivots lost to rounding. A zero diagonal entry (a feature the data never touch)
    gives 0 in the solution.
    """
    dtype = a.dtype
    diag = jnp.diagonal(a)
    floor = jnp.finfo(dtype).tiny + jnp.finfo(dtype).eps * jnp.max(jnp.abs(diag))
    scale = jnp.where(diag > floor, jax.lax.rsqrt(jnp.maximum(diag, floor)), 0.0)
    scaled = a * scale[:, None] * scale[None, :]
    n = a.shape[-1]
    jitter = 10.0 * jnp.finfo(dtype).eps
    scaled = scaled + jnp.where(scale > 0, jitter, 1.0) * jnp.eye(n, dtype=dtype)
    chol = cholesky(scaled)
    rhs = b * (scale if b.ndim == 1 else scale[:, None])
    y = solve_lower(chol, solve_lower(chol, rhs), transpose=True)
    return y * (scale if b.ndim == 1 else scale[:, None])


def _resolve_method(method: str, dim: int) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "auto":
        return "kalman" if dim <= KALMAN_MAX_DIM else "dense"
    return method


def kalman_whiten(features, y, mask, d_diag, noise, beta):
    """L^{-1} y and log diag(L)^2 for L = chol(C), by a Kalman filter over the beta chain.

    The actions of a rollout are a linear-Gaussian state-space model: hidden
    x_t = theta_t - mu with x_0 ~ N(0, D), x_{t+1} = (1-beta) x_t + N(0, (2 beta - beta^2) D)
    (Eq. 5), observations f_t^T x_t + N(0, sigma_eff^2). Its covariance is C of Eq. 17, and
    the filter's standardised innovations of any sequence y are L^{-1} y, its innovation
    variances the squared Cholesky pivots [L]_jj^2. Padded steps are not observed (the
    state still moves through them, so the correlation of valid steps keeps its lag)
    and give z = 0, log pivot 0, as the identity rows of C do. O(H d^2 m) instead of
    the O(H^3) of the Cholesky form; used for few policy features.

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
        pf = cov @ f
        var = f @ pf + noise
        innov = target - f @ mean               # (m,)
        gain = pf / var
        post_mean = mean + gain[:, None] * innov[None, :]
        post_cov = cov - jnp.outer(gain, pf)
        post_cov = 0.5 * (post_cov + post_cov.T)
        mean = jnp.where(valid, post_mean, mean)
        cov = jnp.where(valid, post_cov, cov)
        z = jnp.where(valid, innov / jnp.sqrt(var), 0.0)
        log_pivot = jnp.where(valid, jnp.log(var), 0.0)
        return (keep * mean, keep**2 * cov + fresh), (z, log_pivot)

    init = (jnp.zeros((features.shape[1], obs.shape[1]), dtype), jnp.diag(d_diag).astype(dtype))
    _, (z, log_pivots) = jax.lax.scan(step, init, (features, obs, mask > 0))
    return (z[:, 0] if vector else z), log_pivots


def dense_whiten(features, y, mask, d_diag, noise_sigma, corr):
    """The same as :func:`kalman_whiten` by the Cholesky factor of the dense C (O(H^3)).

    ``noise_sigma`` is sigma (C adds :func:`action_noise`); ``corr`` (H, H) is E.
    """
    chol = cholesky(action_covariance(features, d_diag, noise_sigma, corr, mask))
    return solve_lower(chol, y), 2.0 * jnp.log(jnp.diagonal(chol))


def _whiten(method, features, y, mask, d_diag, sigma, beta, corr):
    if method == "kalman":
        return kalman_whiten(features, y, mask, d_diag, action_noise(features, d_diag, sigma, mask), beta)
    return dense_whiten(features, y, mask, d_diag, sigma, corr)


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
      is 2 q; c gets no gradient. It saves differentiating through the factorisation.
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


def _sqrt_weights(weights, mask):
    return jnp.sqrt(jnp.where(mask > 0, jnp.maximum(weights, 0.0), 0.0))


def gls_mean(
    features, actions, weights, mask, d_diag, sigma, beta, prior_mean, ridge: float = 1e-6, method: str = "auto"
) -> jax.Array:
    """mu* of Eq. 18 (with the inverse): generalised least squares in precision form.

    Args:
      features: (M, H, d) policy features per rollout and step.
      actions: (M, H) policy actions a = f^T theta.
      weights: (M, H) REPS weights w (mean one over valid samples; 0 allowed).
      mask: (M, H) valid steps.
      d_diag: (d,) diagonal of D. sigma: () noise std. beta: () coherence.
      prior_mean: (d,) the current mean, the target of the tiny ridge.
      ridge: rho / (tr(M) / d).
      method: ``"kalman"``, ``"dense"`` or ``"auto"`` (Kalman for d <= 8); same result.

    Returns:
      (d,) mu* = (sum_i F_i^T W^{1/2} C_i^{-1} W^{1/2} F_i + rho I)^{-1}
                 (sum_i F_i^T W^{1/2} C_i^{-1} W^{1/2} a_i + rho mu_old).
    """
    dim = features.shape[-1]
    method = _resolve_method(method, dim)
    corr = correlation_matrix(beta, features.shape[1]).astype(features.dtype)
    sw = _sqrt_weights(weights, mask)
    y = jnp.concatenate([sw[..., None] * features, (sw * actions)[..., None]], axis=-1)
    z, _ = jax.vmap(functools.partial(_whiten, method), in_axes=(0, 0, 0, None, None, None, None))(
        features, y, mask, d_diag, sigma, beta, corr
    )
    wf, wa = z[..., :-1], z[..., -1]
    normal = jnp.einsum("ihd,ihe->de", wf, wf)
    rhs = jnp.einsum("ihd,ih->d", wf, wa)
    rho = ridge * jnp.trace(normal) / dim + jnp.finfo(normal.dtype).tiny
    # (M + rho I)^{-1} (c + rho mu_old) = mu_old + (M + rho I)^{-1} (c - M mu_old): solved
    # in the second form, so that features the data never touch keep mu_old exactly
    step = solve_spd(normal + rho * jnp.eye(dim, dtype=normal.dtype), rhs - normal @ prior_mean)
    return prior_mean + step


def ml_objective(
    d_diag, sigma, features, actions, weights, mask, mean, beta, likelihood: str = "paper", method: str = "auto"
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
    method = _resolve_method(method, features.shape[-1])
    valid = (mask > 0).astype(features.dtype)
    u = _sqrt_weights(weights, mask) * (actions - features @ mean)
    c = valid if likelihood == "paper" else valid * weights
    if method == "kalman":
        noise = jax.vmap(action_noise, in_axes=(0, None, None, 0))(features, d_diag, sigma, mask)
        z, log_pivots = jax.vmap(kalman_whiten, in_axes=(0, 0, 0, None, 0, None))(
            features, u, mask, d_diag, noise, beta
        )
        logdet, quad = jnp.sum(c * log_pivots), jnp.sum(z**2)
    else:
        corr = correlation_matrix(beta, features.shape[1]).astype(features.dtype)
        cov = jax.vmap(action_covariance, in_axes=(0, None, None, None, 0))(features, d_diag, sigma, corr, mask)
        logdet, quad = jax.vmap(gaussian_terms)(cov, u, c)
        logdet, quad = jnp.sum(logdet), jnp.sum(quad)
    count = jnp.maximum(jnp.sum(valid), 1.0)
    return 0.5 * (logdet + quad) / count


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
    method: str = "auto"


def noise_std(d_diag, settings: MLSettings) -> jax.Array:
    """sigma of Eq. 15: fixed, or ``sigma_scale`` x mean(D) (= 0.05 lambda on the swing-up)."""
    if settings.sigma_scale is None:
        return jnp.asarray(settings.sigma, d_diag.dtype)
    return settings.sigma_scale * jnp.mean(d_diag)


def _expand_d(log_d, dim):
    return jnp.broadcast_to(jnp.exp(log_d), (dim,))


def fit_covariance(features, actions, weights, mask, mean, beta, d_init, settings: MLSettings) -> jax.Array:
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
        return ml_objective(
            d, noise_std(d, settings), features, actions, weights, mask, mean, beta, settings.likelihood, settings.method
        )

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
    s = settings
    gls = lambda d, mu: gls_mean(features, actions, weights, mask, d, noise_std(d, s), beta, mu, s.mean_ridge, s.method)
    mu = gls(d_diag, mean)
    d = d_diag
    for _ in range(s.rounds):
        d = fit_covariance(features, actions, weights, mask, mu, beta, d, s)
        mu = gls(d, mu)
    sigma = noise_std(d, s)
    obj = ml_objective(d, sigma, features, actions, weights, mask, mu, beta, s.likelihood, s.method)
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


def field_checks(cfg, prefix: str):
    """``(fail, integer)`` for a config's ``validate``: ``fail(name, allowed, value)``
    raises ``ValueError("<prefix>.<name> must be <allowed>, got <value>")``;
    ``integer(name, low)`` fails unless ``cfg.<name>`` is an integer >= low."""

    def fail(name, allowed, value):
        raise ValueError(f"{prefix}.{name} must be {allowed}, got {value!r}")

    def integer(name, low):
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            fail(name, f"an integer >= {low}", value)

    return fail, integer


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
    dual_maxiter: Newton steps of the dual; d_maxiter: L-BFGS iteration cap of the D fit.
    eta_bounds: bounds of eta in units of the rewards' std.
    dual_ridge: ridge on the dual's v in standardised, whitened units (module docstring).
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
    dual_maxiter: int = 30
    d_maxiter: int = 50
    eta_bounds: tuple[float, float] = (1e-4, 1e4)
    dual_ridge: float = 1e-3
    log_d_bounds: tuple[float, float] = (-15.0, 15.0)

    @property
    def policy_dim(self) -> int:
        return 2 if self.policy == "linear" else math.prod(feats.SWING_UP_GRID)

    def validate(self, prefix: str = "reps") -> None:
        """Raises ``ValueError`` naming the first field outside its allowed range."""

        fail, integer = field_checks(self, prefix)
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
        epsilon, mask.reshape(-1), eta_bounds=cfg.eta_bounds, dual_ridge=cfg.dual_ridge, maxiter=cfg.dual_maxiter,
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


# tasks whose REPS experiment is built elsewhere (their own features and rollouts):
# task name -> module with make_experiment(full_config)
TASK_EXPERIMENTS = {"tactile_hand": "gexplore.hand"}

# per-iteration metrics that summary.json reports as curves (mean over trials per beta)
SUMMARY_CURVES = ("kl", "eta", "episode_length", "kept_fraction", "unstable_rollouts")


def env_steps_per_iteration(cfg) -> int:
    """Env steps one trial simulates per iteration: new_rollouts x horizon (padded steps included)."""
    return cfg.reps.new_rollouts * cfg.reps.horizon


def summary_fields(cfg, results) -> dict:
    """``per_iteration``: for each metric of :data:`SUMMARY_CURVES` that the run has,
    its mean over trials per beta and iteration (``{metric: {beta: [..]}}``), so the KL
    of every update can be read from summary.json."""
    import numpy as np

    curves = {}
    for name in SUMMARY_CURVES:
        if name not in results.arrays:
            continue
        arr = results[name]
        values = np.moveaxis(arr.values, arr.dims.index("trial"), -2)  # (beta, trial, iteration)
        curves[name] = {
            f"{b:g}": [float(x) for x in np.mean(values[i], axis=0)] for i, b in enumerate(arr.coords["beta"])
        }
    return {"per_iteration": curves}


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
        if full.task in TASK_EXPERIMENTS:
            import importlib

            return importlib.import_module(TASK_EXPERIMENTS[full.task]).make_experiment(full)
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
