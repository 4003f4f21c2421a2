"""A float64 NumPy/SciPy reference of the tactile hand's block dual, for checks.

The problem of :func:`gexplore.reps.hand_dual.solve_block_dual`, set up independently
in float64: rewards standardised over the valid samples, the feature differences
whitened per goal block (L_g = chol(S_g + f_g I), S_g the block's centred covariance,
f_g = ``whiten_floor`` x max diag S_g), the full (G K,) row of sample i of goal g
x_i = e_g (x) L_g^{-1} dphi_i + reset_i c (c the whitened start-feature blocks), and

    g(eta, v) = eta eps + eta log mean_i exp((z_i + x_i^T v) / eta) + ridge |v|^2 / 2

minimised over (log eta, v) by SciPy's ``trust-krylov`` (exact Hessian-vector
products) to a gradient norm of ``gtol`` (1e-8: float64 rounding of the 2,700-sample
sums keeps it from going much lower), then eta re-solved for that v by
``brentq`` on KL(eta) = eps. Returns the weights (G, N) with mean one over the valid
samples, as the solver does.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import scipy.optimize


def _log_mean_exp(a):
    top = np.max(a)
    return top + math.log(np.mean(np.exp(a - top)))


def whitened(dphi, mask, whiten_floor, start_features=None):
    """(x (n_valid, G K) full whitened rows, c (G K,) or None, block of each row (n_valid,))."""
    G, N, K = dphi.shape
    rows, blocks, chols = [], [], []
    for g in range(G):
        d = np.asarray(dphi[g], float)[np.asarray(mask[g]) > 0]
        centred = d - d.mean(axis=0)
        cov = centred.T @ centred / max(len(d), 1)
        floor = whiten_floor * max(float(np.max(np.diag(cov))), np.finfo(float).tiny)
        chol = np.linalg.cholesky(cov + floor * np.eye(K))
        chols.append(chol)
        xg = np.zeros((len(d), G * K))
        xg[:, g * K:(g + 1) * K] = scipy.linalg.solve_triangular(chol, d.T, lower=True).T
        rows.append(xg)
        blocks.append(np.full(len(d), g))
    c = None
    if start_features is not None:
        c = np.concatenate([scipy.linalg.solve_triangular(chols[g], np.asarray(start_features[g], float), lower=True)
                            for g in range(G)])
    return np.concatenate(rows), c, np.concatenate(blocks)


def solve(rewards, dphi, epsilon, mask, *, dual_ridge, whiten_floor, eta_bounds=(1e-4, 1e4), reset=None,
          start_features=None, gtol=1e-8) -> dict:
    """The block dual in float64: rewards (G, N), dphi (G, N, K), mask (G, N), reset (G, N)
    or None, start_features (G, K) with reset. Returns dict(weights (G, N), eta (std
    units), kl, grad_norm, iterations)."""
    mask = np.asarray(mask) > 0
    r = np.asarray(rewards, float)[mask]
    std = float(np.sqrt(np.mean((r - r.mean()) ** 2)))
    z = (r - r.mean()) / (std if std > 0 else 1.0)
    x, c, _ = whitened(dphi, mask, whiten_floor, start_features if reset is not None else None)
    if reset is not None:
        x = x + np.asarray(reset, float)[mask][:, None] * c[None, :]
    eps, ridge = float(epsilon), float(dual_ridge)
    lo, hi = math.log(eta_bounds[0]), math.log(eta_bounds[1])

    def parts(params):
        t, v = params[0], params[1:]
        eta = math.exp(t)
        u = (z + x @ v) / eta
        lme = _log_mean_exp(u)
        p = np.exp(u - lme) / u.shape[0]
        return t, v, eta, u, lme, p

    def fun(params):
        t, v, eta, u, lme, p = parts(params)
        value = eta * eps + eta * lme + 0.5 * ridge * v @ v
        grad = np.concatenate([[eta * (eps + lme - p @ u)], x.T @ p + ridge * v])
        return value, grad

    def hessp(params, d):
        t, v, eta, u, lme, p = parts(params)
        xbar, ubar = x.T @ p, p @ u
        g_eta = eps + lme - ubar
        dt, dv = d[0], d[1:]
        y = (x - xbar) @ dv                                   # (n,) centred x^T dv
        uc = u - ubar
        h_ee = p @ uc**2 / eta
        h_ve_dv = -(p * uc) @ y / eta                         # h_ev dv
        hv = x.T @ (p * y) / eta - xbar * (p @ y) / eta + ridge * dv
        h_ve = -(x.T @ (p * uc) - xbar * (p @ uc)) / eta
        out_t = (eta**2 * h_ee + eta * g_eta) * dt + eta * h_ve_dv
        return np.concatenate([[out_t], hv + eta * h_ve * dt])

    def kl(delta, t):
        a = delta / math.exp(t)
        log_w = a - _log_mean_exp(a)
        return float(np.mean(np.exp(log_w) * log_w))

    def eta_for(delta):
        f = lambda t: kl(delta, t) - eps
        if f(lo) <= 0.0:
            return lo
        if f(hi) >= 0.0:
            return hi
        return scipy.optimize.brentq(f, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps, maxiter=200)

    start = np.concatenate([[eta_for(z)], np.zeros(x.shape[1])])
    res = scipy.optimize.minimize(fun, start, jac=True, hessp=hessp, method="trust-krylov",
                                  options=dict(gtol=gtol, maxiter=100))
    v = res.x[1:]
    delta = z + x @ v
    t = eta_for(delta)
    if not lo < t < hi:
        raise ValueError("eta at a bound: this reference handles interior solutions only")
    a = (delta - delta.max()) / math.exp(t)
    log_w = a - _log_mean_exp(a)
    weights = np.zeros(mask.shape)
    weights[mask] = np.exp(log_w)
    _, grad = fun(np.concatenate([[t], v]))
    return dict(weights=weights, eta=math.exp(t), kl=float(np.mean(np.exp(log_w) * log_w)),
                grad_norm=float(np.linalg.norm(grad)), iterations=int(res.nit))


def relative_l1(w, w_ref) -> float:
    """sum |w - w_ref| / sum w_ref."""
    w, w_ref = np.asarray(w, float), np.asarray(w_ref, float)
    return float(np.sum(np.abs(w - w_ref)) / np.sum(w_ref))
