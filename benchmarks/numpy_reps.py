"""Plain NumPy/SciPy reference of one generalized-REPS update (van Hoof, Tanneberg & Peters 2017).

An independent implementation (NumPy + SciPy, float64, no JAX, no gexplore imports)
of ``gexplore.reps.reps_update``, used as a speed and correctness reference by
``benchmarks/reps_speed.py``. Same inputs, same problem, different solvers:

* **Dual** (Eq. 8-12, notes §4). Valid samples only. Rewards are standardised
  (z = (r - mean) / s, s the population std, 1 if all rewards are equal); the feature
  differences phi' - phi are whitened by L = chol(S + f I), S their centred covariance,
  f = ``whiten_floor`` (1e-6) x max diag S, x_i = L^{-1} (phi'_i - phi_i). The
  standardised dual with ridge

      g(eta, v) = eta eps + eta log mean_i exp((z_i + x_i^T v) / eta) + ridge |v|^2 / 2,

  ridge = ``dual_ridge`` (1e-3), eta in ``eta_bounds`` (1e-4, 1e4), is minimised by
  ``scipy.optimize.minimize(method="trust-exact")`` over (log eta, v) with the exact
  gradient and Hessian, started from v = 0 and the eta that solves KL = eps for it
  (gexplore: a fixed number of damped Newton steps in (eta, v)). eta is then polished
  for fixed v by ``scipy.optimize.brentq`` on log eta, KL(eta) = eps (the exact
  minimiser in eta; the bound if eps is outside the attainable range), and the weights
  w_i ∝ exp(delta_i / eta) are normalised to mean one over the valid samples (0 at
  masked ones). Returned in data units: eta = s eta', v = s L^{-T} v'.
* **ML fit** (Eq. 13-18). Per rollout C = (F D F^T) o E + sigma_eff^2 I on the valid
  steps, identity rows/columns on padded ones, E_jk = (1-beta)^|j-k|,
  sigma_eff^2 = max(sigma^2, tau mean_valid f_j^T D f_j), tau = ``noise_floor_rel``
  (gexplore: 100 x the working float eps, i.e. 1.2e-5 in float32; the benchmark passes
  the value of the JAX run's dtype). mu is generalised least squares in precision form,
  (sum_i F_i^T W^{1/2} C_i^{-1} W^{1/2} F_i + rho I) mu = sum_i F_i^T W^{1/2} C_i^{-1} W^{1/2} a_i
  + rho mu_old, rho = ``mean_ridge`` (1e-6) x tr(M) / d. D maximises the paper's
  likelihood (unweighted log det):

      J(log D) = 1/(2N) sum_i [log det C_i + u_i^T C_i^{-1} u_i],  u_i = W_i^{1/2} (a_i - F_i mu),

  N the number of valid steps, by ``scipy.optimize.minimize(method="L-BFGS-B")`` over
  log D within ``log_d_bounds`` (-15, 15) with the exact gradient
  dJ/dD_k = 1/(2N) sum_i [tr(C_i^{-1} G_ik) - q_i^T G_ik q_i], q_i = C_i^{-1} u_i,
  G_ik = dC_i/dD_k. The covariances are dense (batched ``np.linalg`` Cholesky and
  inverse over the rollouts; gexplore uses an equivalent Kalman filter for d <= 8).
  D is diagonal (``d_form="diag"``) or lambda I (``"spherical"``, sigma =
  ``sigma_scale`` x lambda if set). Order as in gexplore: mu <- GLS(D_old), then
  ``rounds`` x {D <- argmin J(mu, .), mu <- GLS(D)}. Only ``likelihood="paper"``.

The ML fit is vectorised over the rollouts of one batch; the benchmark calls
:func:`update` once per grid cell in a Python loop.

Tolerances: the defaults of :class:`Settings` (``dual_gtol`` = ``d_gtol`` = 1e-10, far
tighter than gexplore's float32 results) make this the *reference* against which the
accuracy of gexplore and of the timed baseline is measured. ``benchmarks/reps_speed.py``
times the *matched* baseline: the same code with ``dual_gtol`` (trust-exact gradient
norm) and ``d_gtol`` (L-BFGS-B projected gradient, in the units of gexplore's
``d_tol``: J per valid step over log D) loosened as far as its errors against the
reference stay within gexplore's (see that script for the rule and the values).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.optimize
from scipy.linalg import solve_triangular

FLOAT32_EPS = float(np.finfo(np.float32).eps)


@dataclasses.dataclass(frozen=True)
class Settings:
    """The constants of gexplore.reps (REPSConfig / MLSettings / solve_dual defaults)."""

    eta_bounds: tuple[float, float] = (1e-4, 1e4)
    dual_ridge: float = 1e-3
    whiten_floor: float = 1e-6
    d_form: str = "diag"
    sigma: float = 1.0
    sigma_scale: float | None = None
    likelihood: str = "paper"
    rounds: int = 1
    log_d_bounds: tuple[float, float] = (-15.0, 15.0)
    mean_ridge: float = 1e-6
    noise_floor_rel: float = 100.0 * FLOAT32_EPS
    # solver tolerances: the tight reference (reps_speed.py loosens them to gexplore's accuracy)
    dual_gtol: float = 1e-10
    dual_maxiter: int = 200
    d_maxiter: int = 500
    d_gtol: float = 1e-10


# ================================================================== dual


def _log_mean_exp(a: np.ndarray) -> float:
    top = np.max(a)
    return float(top + np.log(np.mean(np.exp(a - top))))


def _kl(delta: np.ndarray, log_eta: float) -> float:
    a = delta / math.exp(log_eta)
    log_w = a - _log_mean_exp(a)
    return float(np.mean(np.exp(log_w) * log_w))


def _polish_log_eta(delta, eps, lo, hi) -> float:
    """log eta with KL(eta) = eps (KL falls monotonically in eta); a bound if out of range."""
    f = lambda t: _kl(delta, t) - eps
    f_lo, f_hi = f(lo), f(hi)
    if f_lo <= 0.0:
        return lo
    if f_hi >= 0.0:
        return hi
    return scipy.optimize.brentq(f, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps, maxiter=200)


def _dual_fgh(params, z, x, eps, ridge):
    """Value, gradient and Hessian of the standardised dual in (t = log eta, v)."""
    t, v = params[0], params[1:]
    eta = math.exp(t)
    u = (z + x @ v) / eta
    lme = _log_mean_exp(u)
    p = np.exp(u - lme) / u.shape[0]
    xbar, ubar = x.T @ p, p @ u
    xc, uc = x - xbar, u - ubar
    pxc = p[:, None] * xc
    value = eta * eps + eta * lme + 0.5 * ridge * v @ v
    g_eta = eps + lme - ubar                      # = eps - KL(p)
    h_ee = p @ uc**2 / eta
    h_ve = -(pxc.T @ uc) / eta
    h_vv = xc.T @ pxc / eta
    h_vv[np.diag_indices_from(h_vv)] += ridge
    k = v.shape[0]
    grad = np.empty(k + 1)
    grad[0] = eta * g_eta                         # chain rule to t = log eta
    grad[1:] = xbar + ridge * v
    hess = np.empty((k + 1, k + 1))
    hess[0, 0] = eta**2 * h_ee + eta * g_eta
    hess[0, 1:] = hess[1:, 0] = eta * h_ve
    hess[1:, 1:] = h_vv
    return value, grad, hess


def solve_dual(rewards, features, next_features, epsilon, mask, s: Settings = Settings()) -> dict:
    """REPS dual on flat samples: rewards (n,), features / next_features (n, k), mask (n,).

    Returns dict(eta, v (k,), weights (n,), kl, iterations, grad_norm).
    """
    valid = np.asarray(mask) > 0
    n_valid = max(int(valid.sum()), 1)
    r = np.asarray(rewards, float)[valid]
    dphi = (np.asarray(next_features, float) - np.asarray(features, float))[valid]
    k = dphi.shape[1]
    r_std = float(np.sqrt(np.mean((r - r.mean()) ** 2)))
    scale = r_std if r_std > 0 else 1.0
    z = (r - r.mean()) / scale
    centred = dphi - dphi.mean(axis=0)
    cov = centred.T @ centred / n_valid
    floor = s.whiten_floor * max(float(np.max(np.diag(cov))), np.finfo(float).tiny)
    chol = np.linalg.cholesky(cov + floor * np.eye(k))
    x = solve_triangular(chol, dphi.T, lower=True).T
    lo, hi = math.log(s.eta_bounds[0]), math.log(s.eta_bounds[1])
    eps = float(epsilon)

    t0 = _polish_log_eta(z, eps, lo, hi)
    cache = {}

    def fgh(p):
        key = p.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = _dual_fgh(p, z, x, eps, s.dual_ridge)
        return cache[key]

    res = scipy.optimize.minimize(
        lambda p: fgh(p)[0], np.concatenate([[t0], np.zeros(k)]), jac=lambda p: fgh(p)[1],
        hess=lambda p: fgh(p)[2], method="trust-exact", options=dict(gtol=s.dual_gtol, maxiter=s.dual_maxiter),
    )
    v = res.x[1:]
    if not lo <= res.x[0] <= hi:
        # eta left its box: the bounded problem's minimum has eta at a bound; refit v there
        t_b = min(max(res.x[0], lo), hi)
        sub = scipy.optimize.minimize(
            lambda w: fgh(np.concatenate([[t_b], w]))[0], v, jac=lambda w: fgh(np.concatenate([[t_b], w]))[1][1:],
            hess=lambda w: fgh(np.concatenate([[t_b], w]))[2][1:, 1:], method="trust-exact",
            options=dict(gtol=s.dual_gtol, maxiter=s.dual_maxiter),
        )
        v = sub.x
    delta = z + x @ v
    log_eta = _polish_log_eta(delta, eps, lo, hi)
    a = (delta - delta.max()) / math.exp(log_eta)
    log_w = a - _log_mean_exp(a)
    w_valid = np.exp(log_w)
    kl = float(np.mean(w_valid * log_w))
    weights = np.zeros(valid.shape)
    weights[valid] = w_valid
    _, grad, _ = _dual_fgh(np.concatenate([[log_eta], v]), z, x, eps, s.dual_ridge)
    return dict(
        eta=scale * math.exp(log_eta),
        v=scale * solve_triangular(chol, v, lower=True, trans="T"),
        weights=weights,
        kl=kl,
        iterations=int(res.nit),
        grad_norm=float(np.linalg.norm(grad[1:])),
    )


# ================================================================== weighted ML


def correlation_matrix(beta, h) -> np.ndarray:
    lag = np.abs(np.subtract.outer(np.arange(h), np.arange(h)))
    return np.where(lag == 0, 1.0, (1.0 - beta) ** lag)


def noise_std(d, s: Settings) -> float:
    return s.sigma if s.sigma_scale is None else s.sigma_scale * float(np.mean(d))


def _covariances(F, M, d, s: Settings, corr):
    """C (R, H, H), sigma_eff^2 (R,) and whether the floor is active (R,)."""
    valid = M > 0
    both = valid[:, :, None] & valid[:, None, :]
    fdf = np.einsum("rjk,rlk->rjl", F * d, F) * corr
    diag = np.sum(F**2 * d, axis=-1)
    count = np.maximum(valid.sum(axis=1), 1)
    floor = s.noise_floor_rel * np.sum(np.where(valid, diag, 0.0), axis=1) / count
    sigma = noise_std(d, s)
    noise = np.maximum(sigma**2, floor)
    h = F.shape[1]
    eye = np.eye(h)
    C = np.where(both, fdf + noise[:, None, None] * eye, eye)
    return C, noise, floor > sigma**2


def gls_mean(F, A, W, M, d, beta, prior, s: Settings) -> np.ndarray:
    """mu* of Eq. 18 (with the inverse), precision form; F (R, H, d), A/W/M (R, H)."""
    corr = correlation_matrix(beta, F.shape[1])
    C, _, _ = _covariances(F, M, d, s, corr)
    sw = np.sqrt(np.where(M > 0, np.maximum(W, 0.0), 0.0))
    y = np.concatenate([sw[..., None] * F, (sw * A)[..., None]], axis=-1)   # (R, H, d+1)
    cy = np.linalg.solve(C, y)
    dim = F.shape[-1]
    normal = np.einsum("rhd,rhe->de", y[..., :dim], cy[..., :dim])
    rhs = np.einsum("rhd,rh->d", y[..., :dim], cy[..., dim])
    normal = 0.5 * (normal + normal.T)
    rho = s.mean_ridge * np.trace(normal) / dim + np.finfo(float).tiny
    return np.linalg.solve(normal + rho * np.eye(dim), rhs + rho * prior)


def ml_objective(d, F, A, W, M, mu, beta, s: Settings, grad: bool = False):
    """J(D) = 1/(2N) sum_i [log det C_i + u_i^T C_i^{-1} u_i] and optionally dJ/dD (d,)."""
    if s.likelihood != "paper":
        raise NotImplementedError("the NumPy reference implements likelihood='paper' only")
    valid = M > 0
    corr = correlation_matrix(beta, F.shape[1])
    C, noise, floored = _covariances(F, M, d, s, corr)
    u = np.sqrt(np.where(valid, np.maximum(W, 0.0), 0.0)) * (A - F @ mu)
    chol = np.linalg.cholesky(C)
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)))
    cinv = np.linalg.inv(C)
    q = np.einsum("rjl,rl->rj", cinv, u)
    count = max(float(valid.sum()), 1.0)
    value = 0.5 * (logdet + np.sum(q * u)) / count
    if not grad:
        return value
    Fv = np.where(valid[..., None], F, 0.0)
    # tr(C^-1 ((f_k f_k^T) o E)) - q^T ((f_k f_k^T) o E) q, per rollout and k
    tr_fdf = np.einsum("rjl,rjk,rlk->rk", cinv * corr, Fv, Fv)
    qf = q[..., None] * Fv                                               # (R, H, d)
    quad_fdf = np.einsum("rjk,jl,rlk->rk", qf, corr, qf)
    # the noise term: d sigma_eff^2 / dD_k times (tr C^-1 - |q|^2) over valid steps
    tr_inv = np.sum(np.where(valid, np.diagonal(cinv, axis1=1, axis2=2), 0.0), axis=1)
    q2 = np.sum(np.where(valid, q**2, 0.0), axis=1)
    dim = F.shape[-1]
    n_i = np.maximum(valid.sum(axis=1), 1)
    d_floor = s.noise_floor_rel * np.sum(Fv**2, axis=1) / n_i[:, None]  # (R, d)
    if s.sigma_scale is None:
        d_sigma2 = np.zeros(dim)
    else:
        d_sigma2 = np.full(dim, 2.0 * noise_std(d, s) * s.sigma_scale / dim)
    d_noise = np.where(floored[:, None], d_floor, d_sigma2[None, :])
    g = 0.5 * np.sum(tr_fdf - quad_fdf + d_noise * (tr_inv - q2)[:, None], axis=0) / count
    return value, g


def fit_covariance(F, A, W, M, mu, beta, d_init, s: Settings) -> tuple[np.ndarray, dict]:
    """D* = argmin_D J(D) over log D in log_d_bounds by L-BFGS-B, mu fixed."""
    dim = F.shape[-1]
    if s.d_form == "diag":
        x0 = np.log(d_init)
        expand = lambda x: np.exp(x)
        chain = lambda d, g: d * g
    else:
        x0 = np.array([math.log(float(np.mean(d_init)))])
        expand = lambda x: np.full(dim, math.exp(x[0]))
        chain = lambda d, g: np.array([np.sum(d * g)])

    def fun(x):
        d = expand(x)
        value, g = ml_objective(d, F, A, W, M, mu, beta, s, grad=True)
        return value, chain(d, g)

    res = scipy.optimize.minimize(
        fun, np.clip(x0, *s.log_d_bounds), jac=True, method="L-BFGS-B", bounds=[s.log_d_bounds] * x0.shape[0],
        options=dict(maxiter=s.d_maxiter, ftol=1e-15, gtol=s.d_gtol, maxcor=20),
    )
    return expand(res.x), dict(d_iterations=int(res.nit), d_grad_norm=float(np.max(np.abs(res.jac))))


def weighted_ml(F, A, W, M, beta, mean, d_diag, s: Settings) -> dict:
    """mu <- GLS(D_old); ``rounds`` x {D <- argmin J; mu <- GLS(D)}. Returns dict(mean, d, objective, ...)."""
    mu = gls_mean(F, A, W, M, d_diag, beta, mean, s)
    d = np.asarray(d_diag, float)
    info = {}
    for _ in range(s.rounds):
        d, info = fit_covariance(F, A, W, M, mu, beta, d, s)
        mu = gls_mean(F, A, W, M, d, beta, mu, s)
    obj = ml_objective(d, F, A, W, M, mu, beta, s)
    return dict(mean=mu, d=d, objective=float(obj), **info)


# ================================================================== update


def update(
    value_features, next_value_features, rewards, policy_features, actions, mask,
    beta, mean, d_diag, epsilon, settings: Settings = Settings(),
) -> dict:
    """One REPS update, the arguments of gexplore.reps.reps_update as NumPy arrays.

    value_features, next_value_features (R, H, k); rewards, actions, mask (R, H);
    policy_features (R, H, d); beta, epsilon scalars; mean, d_diag (d,).

    Returns dict(eta, v (k,), weights (R, H), kl, mean (d,), d (d,), objective, and
    solver diagnostics).
    """
    f64 = lambda a: np.asarray(a, dtype=np.float64)
    vf, nvf, r = f64(value_features), f64(next_value_features), f64(rewards)
    F, A, M = f64(policy_features), f64(actions), f64(mask)
    shape = r.shape
    k = vf.shape[-1]
    dual = solve_dual(r.reshape(-1), vf.reshape(-1, k), nvf.reshape(-1, k), epsilon, M.reshape(-1), settings)
    W = dual["weights"].reshape(shape)
    ml = weighted_ml(F, A, W, M, float(beta), f64(mean), f64(d_diag), settings)
    return dict(
        eta=dual["eta"], v=dual["v"], weights=W, kl=dual["kl"],
        dual_iterations=dual["iterations"], dual_grad_norm=dual["grad_norm"], **ml,
    )
