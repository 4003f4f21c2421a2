"""Plain NumPy reference of the Fig. 1a experiment (van Hoof, Tanneberg & Peters 2017).

An independent implementation (NumPy + SciPy, no JAX, no gexplore imports) of the
generalized policy gradient on the point mass, used as a speed and correctness
reference for the JAX engine in ``gexplore/``. It follows the same semantics:

* Point mass (``envs/point_mass.py``): s = [x, xdot], x0 ~ N(-7.5, 5^2),
  xdot0 ~ N(0, 0.5^2); xdot' = clip(xdot + dt (a - 0.5 xdot) / m, -10, 10),
  x' = clip(x + dt xdot', -20, 20), dt = 0.1, m = 1; the reward of step t is
  r(s_{t+1}) = -(3/200) |s_{t+1}|^2 + exp(-|s_{t+1}|^2 / 8); 50 steps.
* Policy a_t = s_t^T theta_t with the beta chain of Eq. 5 (Sigma_theta = I):
  theta_0 ~ N(mu, I), theta_{t+1} = (1-beta) theta_t + beta mu + sqrt(2beta-beta^2) eps_t.
* Gradient: b_t = mean over the iteration's episodes of r_t, R_j = sum_{t>=j}(r_t - b_t),
  grad = mean over episodes of sum_j g_j R_j, with the prefix-score increments g_j from
  the action likelihood (:func:`prefix_scores_cholesky`) for beta >= ``BETA_SWITCH``
  and from the parameter path (:func:`prefix_scores_parameter`) below it.
* Update mu <- mu + alpha grad (plain gradient ascent) from mu = 0; a non-finite
  gradient leaves mu unchanged for that iteration, as in gexplore.
* Metric per iteration: the average reward per step over that iteration's episodes,
  before the update.

Two modes, same numbers on the same draws:

* ``loop`` (:func:`run_grid`): Python loops over grid cells, trials, iterations and
  time steps, vectorised over the episodes of an iteration; the action likelihood in
  its O(T^3) Cholesky form (:func:`prefix_scores_cholesky`), one factorisation per
  episode.
* ``vectorised`` (:func:`run_grid_vectorised`): every cell (beta x alpha x trial) and
  episode is one row of NumPy arrays; Python loops only over iterations and time
  steps. The action likelihood in the Kalman form gexplore uses
  (:func:`kalman_step`, O(T d^3) per episode: a Kalman filter on the chain with a
  sensitivity recursion for d m_t / d mu and a Joseph-form covariance update, the
  innovation variance floored at the smallest normal float; :func:`kalman_scores`
  runs it on given episodes), and the parameter-path scores for the cells with
  beta < ``BETA_SWITCH``. The chain, the point mass and the filter advance in the
  same time loop.

Everything runs in float64. Random numbers come from ``numpy.random.default_rng``:
trial k of every cell uses the k-th child of ``SeedSequence(seed)`` and, per
iteration, draws x_0 (E,), xdot_0 (E,) and the chain's noise (T, E, d) in that order,
so (as in gexplore) all cells share common random numbers per trial. The vectorised
mode draws each trial's stream for all iterations up front, which gives the same
numbers (a Generator's normals are drawn sequentially), so both modes see identical
draws and agree to rounding. The draws differ from JAX's; only the statistics are
comparable with gexplore.

Run ``python -m benchmarks.numpy_fig1a [--mode loop|vectorised]`` for the full grid (6
betas x 5 alphas x 20 trials x 15 iterations x 7 episodes x 50 steps); it prints one
JSON line ``{"mode": ..., "numpy_s": ..., "env_steps": ..., "env_steps_per_s": ...}``.
"""

from __future__ import annotations

import os

# The loop mode is a single-threaded loop over 50 x 50 factorisations and the
# vectorised mode works on arrays of a few thousand rows; BLAS threads gain nothing at
# that size and cost a lot on a shared CPU. Only takes effect if NumPy
# has not been imported yet (i.e. when run as a script).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import time

import numpy as np
from scipy.linalg import solve_triangular

# Point mass (Sec. 3.1), the defaults of envs.point_mass.PointMassConfig.
MASS = 1.0
DT = 0.1
FRICTION = 0.5
X_LIMIT = 20.0
V_LIMIT = 10.0
X0_MEAN, X0_STD = -7.5, 5.0
V0_MEAN, V0_STD = 0.0, 0.5

# Learner (configs/fig1a_linear_pg.toml).
BETA_SWITCH = 1e-6
DIM = 2  # policy features f(s) = s

# The Fig. 1a grid.
BETAS = (0.0, 0.1, 0.3, 0.5, 0.7, 1.0)
ALPHAS = (0.1, 0.03, 0.01, 0.003, 0.001)
TRIALS = 20
ITERATIONS = 15
EPISODES = 7
HORIZON = 50


# ------------------------------------------------------------------------ task


def reward(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """r(s) = -(3/200) s^T s + exp(-s^T s / 8) for s = [x, v] (elementwise over arrays)."""
    sq = x * x + v * v
    return -(3.0 / 200.0) * sq + np.exp(-sq / 8.0)


def sample_thetas(rng: np.random.Generator, mu: np.ndarray, beta: float, episodes: int, horizon: int) -> np.ndarray:
    """Parameter paths of the beta chain, (episodes, horizon, d), Sigma_theta = I."""
    eps = rng.standard_normal((horizon, episodes, mu.shape[0]))
    keep = 1.0 - beta
    scale = np.sqrt(max(2.0 * beta - beta * beta, 0.0))
    drift = beta * mu
    thetas = np.empty_like(eps)
    thetas[0] = mu + eps[0]
    for t in range(1, horizon):
        thetas[t] = keep * thetas[t - 1] + drift + scale * eps[t]
    return thetas.transpose(1, 0, 2)


def rollout(rng: np.random.Generator, mu: np.ndarray, beta: float, episodes: int, horizon: int):
    """``episodes`` episodes of the point mass under the linear policy, vectorised over episodes.

    Returns (features S (E, T, 2) = s_t, actions a (E, T), rewards r (E, T) = r(s_{t+1}),
    thetas (E, T, 2)).
    """
    x = X0_MEAN + X0_STD * rng.standard_normal(episodes)
    v = V0_MEAN + V0_STD * rng.standard_normal(episodes)
    thetas = sample_thetas(rng, mu, beta, episodes, horizon)
    th_x = np.ascontiguousarray(thetas[:, :, 0].T)  # (T, E)
    th_v = np.ascontiguousarray(thetas[:, :, 1].T)
    xs = np.empty((horizon + 1, episodes))
    vs = np.empty((horizon + 1, episodes))
    acts = np.empty((horizon, episodes))
    xs[0], vs[0] = x, v
    for t in range(horizon):
        a = x * th_x[t] + v * th_v[t]
        # clip(y, -c, c) as two ufuncs: same values, less call overhead than np.clip
        v = np.minimum(np.maximum(v + DT * (a - FRICTION * v) / MASS, -V_LIMIT), V_LIMIT)
        x = np.minimum(np.maximum(x + DT * v, -X_LIMIT), X_LIMIT)
        acts[t] = a
        xs[t + 1], vs[t + 1] = x, v
    features = np.stack([xs[:-1].T, vs[:-1].T], axis=-1)
    rewards = reward(xs[1:], vs[1:]).T
    return features, acts.T, rewards, thetas


# ---------------------------------------------------------------------- scores


def correlation_matrix(beta: float, horizon: int) -> np.ndarray:
    """E_jk = (1 - beta)^|j-k|, (T, T), unit diagonal also at beta = 1."""
    t = np.arange(horizon)
    lag = np.abs(t[:, None] - t[None, :])
    corr = (1.0 - float(beta)) ** lag.astype(float)
    np.fill_diagonal(corr, 1.0)
    return corr


def prefix_scores_cholesky(S, a, mu, beta, corr: np.ndarray | None = None) -> np.ndarray:
    """Prefix-score increments g (..., T, d) of the action likelihood, beta > 0.

    ``S`` (..., T, d) features s_t, ``a`` (..., T) actions, ``mu`` (d,) the mean;
    Sigma_theta = I. The actions of an episode are N(S mu, Sigma) with
    Sigma_jk = s_j^T s_k (1-beta)^|j-k|; with L = chol(Sigma), z = L^{-1}(a - S mu) and
    G = L^{-1} S, g_j = z_j G_j, and sum_{j<=t} g_j = grad_mu log p(a_0..a_t | s_0..s_t).
    One Cholesky factorisation per episode; an episode whose Sigma is not numerically
    positive definite gets NaN scores. ``corr`` may pass a precomputed
    :func:`correlation_matrix`.
    """
    S = np.asarray(S, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    mu = np.asarray(mu, dtype=np.float64)
    T, d = S.shape[-2:]
    if corr is None:
        corr = correlation_matrix(beta, T)
    batch = S.shape[:-2]
    S2 = S.reshape(-1, T, d)
    resid = (a.reshape(-1, T) - S2 @ mu)[..., None]
    rhs = np.concatenate([resid, S2], axis=-1)  # (B, T, 1 + d): solve for z and G at once
    sigma = (S2 @ S2.transpose(0, 2, 1)) * corr
    out = np.empty_like(S2)
    for i in range(S2.shape[0]):
        try:
            chol = np.linalg.cholesky(sigma[i])
        except np.linalg.LinAlgError:
            out[i] = np.nan
            continue
        sol = solve_triangular(chol, rhs[i], lower=True, check_finite=False)
        out[i] = sol[:, :1] * sol[:, 1:]
    return out.reshape(batch + (T, d))


def prefix_scores_parameter(thetas, mu, beta) -> np.ndarray:
    """Increments (..., T, d) of grad_mu log p(theta_0..theta_t), Sigma_theta = I.

    g_0 = theta_0 - mu, g_j = (theta_j - (1-beta) theta_{j-1} - beta mu) / (2 - beta);
    at beta = 0 only g_0 is non-zero (PEPG).
    """
    thetas = np.asarray(thetas, dtype=np.float64)
    mu = np.asarray(mu, dtype=np.float64)
    g = np.empty_like(thetas)
    g[..., 0, :] = thetas[..., 0, :] - mu
    g[..., 1:, :] = (thetas[..., 1:, :] - (1.0 - beta) * thetas[..., :-1, :] - beta * mu) / (2.0 - beta)
    return g


def gradient(scores: np.ndarray, rewards: np.ndarray) -> np.ndarray:
    """mean_e sum_j g_ej R_ej with R_ej = sum_{t>=j}(r_et - b_t), b_t = mean_e r_et; (d,)."""
    adv = rewards - rewards.mean(axis=0)
    R = np.cumsum(adv[:, ::-1], axis=1)[:, ::-1]
    return np.einsum("etd,et->d", scores, R) / rewards.shape[0]


# ---------------------------------------------------------------------- learner


def run_trial(rng: np.random.Generator, beta: float, alpha: float, iterations: int, episodes: int,
              horizon: int, corr: np.ndarray | None = None) -> np.ndarray:
    """One learning run from mu = 0; returns the average reward per step of each iteration."""
    if corr is None:
        corr = correlation_matrix(beta, horizon)
    mu = np.zeros(DIM)
    curve = np.empty(iterations)
    for it in range(iterations):
        S, a, r, thetas = rollout(rng, mu, beta, episodes, horizon)
        curve[it] = r.mean()
        if beta < BETA_SWITCH:
            g = prefix_scores_parameter(thetas, mu, beta)
        else:
            g = prefix_scores_cholesky(S, a, mu, beta, corr)
        grad = gradient(g, r)
        if np.all(np.isfinite(grad)):
            mu = mu + alpha * grad
    return curve


def run_grid(betas, alphas, trials, iterations=ITERATIONS, episodes=EPISODES, horizon=HORIZON,
             seed=0) -> np.ndarray:
    """Average reward per step, shape (len(betas), len(alphas), trials, iterations).

    Trial k of every (beta, alpha) cell draws from ``default_rng(SeedSequence(seed)
    .spawn(trials)[k])``: common random numbers across cells.
    """
    children = np.random.SeedSequence(seed).spawn(trials)
    out = np.empty((len(betas), len(alphas), trials, iterations))
    for bi, beta in enumerate(betas):
        beta = float(beta)
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must lie in [0, 1], got {beta}")
        corr = correlation_matrix(beta, horizon)
        for ai, alpha in enumerate(alphas):
            for k in range(trials):
                rng = np.random.default_rng(children[k])
                out[bi, ai, k] = run_trial(rng, beta, float(alpha), iterations, episodes, horizon, corr)
    return out


# ------------------------------------------------------------- vectorised mode


def trial_draws(seed: int, trials: int, iterations: int, episodes: int, horizon: int):
    """Each trial's standard normals for all its iterations, in the loop mode's order.

    Returns (x0 (K, I, E), v0 (K, I, E), eps (K, I, T, E, d)): per iteration the loop
    mode draws x_0 (E,), xdot_0 (E,), then the chain's noise (T, E, d).
    """
    children = np.random.SeedSequence(seed).spawn(trials)
    per_iteration = 2 * episodes + horizon * episodes * DIM
    flat = np.stack([np.random.default_rng(c).standard_normal(iterations * per_iteration) for c in children])
    flat = flat.reshape(trials, iterations, per_iteration)
    x0 = flat[..., :episodes]
    v0 = flat[..., episodes:2 * episodes]
    eps = flat[..., 2 * episodes:].reshape(trials, iterations, horizon, episodes, DIM)
    return x0, v0, eps


def kalman_step(m, P, M, s, a, mu, keep, beta, fresh):
    """One step of the Kalman filter of the action likelihood, batched over rows.

    Hidden theta_t (chain of Eq. 5, Sigma_theta = I), observation a_t = s_t^T theta_t.
    ``m`` (N, d) predicted mean of theta_t, ``P`` (N, d, d) its covariance, ``M``
    (N, d, d) the sensitivity d m_t / d mu; ``s`` (N, d), ``a`` (N,), ``mu`` (N, d);
    ``keep`` = 1 - beta, ``beta``, ``fresh`` = 2 beta - beta^2, each (N,). Returns the
    score increment g_t = e_t / S_t (s_t^T M_t) (N, d), the next (m, P, M) and whether
    the innovation variance S_t = s_t^T P_t s_t was floored (N,).
    """
    Ps = np.einsum("nij,nj->ni", P, s)
    S_raw = np.einsum("ni,ni->n", s, Ps)
    S = np.maximum(S_raw, np.finfo(np.float64).tiny)
    e = a - np.einsum("ni,ni->n", s, m)
    sM = np.einsum("ni,nij->nj", s, M)
    g = (e / S)[:, None] * sM
    K = Ps / S[:, None]
    A = np.eye(s.shape[-1]) - K[:, :, None] * s[:, None, :]
    m_post = m + K * e[:, None]
    M_post = M - K[:, :, None] * sM[:, None, :]
    P_post = A @ P @ A.transpose(0, 2, 1)
    P_post = 0.5 * (P_post + P_post.transpose(0, 2, 1))
    k1, k2 = keep[:, None], keep[:, None, None]
    m = k1 * m_post + beta[:, None] * mu
    P = k2**2 * P_post + fresh[:, None, None] * np.eye(s.shape[-1])
    M = k2 * M_post + beta[:, None, None] * np.eye(s.shape[-1])
    return g, m, P, M, S_raw < np.finfo(np.float64).tiny


def kalman_scores(S, a, mu, beta) -> np.ndarray:
    """Prefix-score increments (..., T, d) of the action likelihood by the Kalman filter.

    ``S`` (..., T, d), ``a`` (..., T), ``mu`` (..., d) broadcastable to S's batch,
    ``beta`` broadcastable to it; Sigma_theta = I. Equal to
    :func:`prefix_scores_cholesky` for beta > 0 (the filter factorises the same
    covariance sequentially).
    """
    S = np.asarray(S, np.float64)
    batch, (T, d) = S.shape[:-2], S.shape[-2:]
    rows = int(np.prod(batch))
    S2 = S.reshape(rows, T, d)
    a2 = np.broadcast_to(np.asarray(a, np.float64), batch + (T,)).reshape(rows, T)
    mu2 = np.broadcast_to(np.asarray(mu, np.float64), batch + (d,)).reshape(rows, d)
    b = np.broadcast_to(np.asarray(beta, np.float64), batch).reshape(rows)
    keep, fresh = 1.0 - b, 2.0 * b - b * b
    eye = np.broadcast_to(np.eye(d), (rows, d, d))
    m, P, M = mu2.copy(), eye.copy(), eye.copy()
    out = np.empty((rows, T, d))
    for t in range(T):
        out[:, t], m, P, M, _ = kalman_step(m, P, M, S2[:, t], a2[:, t], mu2, keep, b, fresh)
    return out.reshape(batch + (T, d))


class _Kalman2:
    """The filter of :func:`kalman_step` for d = 2 with every matrix entry its own
    contiguous (N,) array (P symmetric: p00, p01, p11; M: m00, m01, m10, m11; m: m0,
    m1): the same arithmetic, without NumPy's slow batched products of 2 x 2 blocks."""

    def __init__(self, mu0, mu1, beta):
        n = mu0.shape[0]
        one, zero = np.ones(n), np.zeros(n)
        self.mu0, self.mu1, self.beta = mu0, mu1, beta
        self.keep, self.fresh = 1.0 - beta, 2.0 * beta - beta * beta
        self.m0, self.m1 = mu0.copy(), mu1.copy()
        self.p00, self.p01, self.p11 = one.copy(), zero.copy(), one.copy()
        self.M00, self.M01, self.M10, self.M11 = one.copy(), zero.copy(), zero.copy(), one.copy()

    def step(self, s0, s1, a):
        """Score increments (g0, g1) of step t and the advance to step t+1."""
        ps0 = self.p00 * s0 + self.p01 * s1
        ps1 = self.p01 * s0 + self.p11 * s1
        S = np.maximum(s0 * ps0 + s1 * ps1, TINY)
        e = a - s0 * self.m0 - s1 * self.m1
        sM0 = s0 * self.M00 + s1 * self.M10
        sM1 = s0 * self.M01 + s1 * self.M11
        c = e / S
        g0, g1 = c * sM0, c * sM1
        k0, k1 = ps0 / S, ps1 / S
        # Joseph form A P A^T, A = I - k s^T, symmetrised
        a00, a01, a10, a11 = 1.0 - k0 * s0, -k0 * s1, -k1 * s0, 1.0 - k1 * s1
        b00 = a00 * self.p00 + a01 * self.p01
        b01 = a00 * self.p01 + a01 * self.p11
        b10 = a10 * self.p00 + a11 * self.p01
        b11 = a10 * self.p01 + a11 * self.p11
        q00 = b00 * a00 + b01 * a01
        q01 = 0.5 * (b00 * a10 + b01 * a11 + b10 * a00 + b11 * a01)
        q11 = b10 * a10 + b11 * a11
        keep, beta, keep2 = self.keep, self.beta, self.keep * self.keep
        self.m0 = keep * (self.m0 + k0 * e) + beta * self.mu0
        self.m1 = keep * (self.m1 + k1 * e) + beta * self.mu1
        self.M00 = keep * (self.M00 - k0 * sM0) + beta
        self.M01 = keep * (self.M01 - k0 * sM1)
        self.M10 = keep * (self.M10 - k1 * sM0)
        self.M11 = keep * (self.M11 - k1 * sM1) + beta
        self.p00 = keep2 * q00 + self.fresh
        self.p01 = keep2 * q01
        self.p11 = keep2 * q11 + self.fresh
        return g0, g1


TINY = np.finfo(np.float64).tiny


def run_grid_vectorised(betas, alphas, trials, iterations=ITERATIONS, episodes=EPISODES, horizon=HORIZON,
                        seed=0) -> np.ndarray:
    """:func:`run_grid` with every cell and episode as array rows; same draws, same shape.

    Rows are the (beta, alpha, trial) cells, columns the E episodes; the cells with
    beta < ``BETA_SWITCH`` (parameter-path scores) are put first so that the Kalman
    cells are one contiguous block. Per iteration one loop over the T steps advances
    the chain, the point mass and the Kalman filter (:class:`_Kalman2`, the arithmetic
    of :func:`kalman_step`). Returns the average reward per step, (len(betas),
    len(alphas), trials, iterations).
    """
    betas = np.asarray(betas, np.float64)
    alphas = np.asarray(alphas, np.float64)
    if np.any(~((betas >= 0.0) & (betas <= 1.0))):
        raise ValueError(f"beta must lie in [0, 1], got {betas.tolist()}")
    nb, na, K, E, T = len(betas), len(alphas), trials, episodes, horizon
    x0_all, v0_all, eps_all = trial_draws(seed, trials, iterations, episodes, horizon)
    grid = (nb, na, K)
    beta = np.broadcast_to(betas[:, None, None], grid).reshape(-1)
    order = np.argsort(beta >= BETA_SWITCH, kind="stable")     # parameter-path cells first
    beta = beta[order]
    alpha = np.broadcast_to(alphas[None, :, None], grid).reshape(-1)[order]
    trial = np.broadcast_to(np.arange(K)[None, None, :], grid).reshape(-1)[order]
    C = beta.shape[0]
    nP = int(np.sum(beta < BETA_SWITCH))                          # cells [0, nP): parameter path
    keep = (1.0 - beta)[:, None]
    scale = np.sqrt(np.maximum(2.0 * beta - beta * beta, 0.0))[:, None]
    beta_rows = np.repeat(beta[nP:], E)                           # per Kalman row (cell, episode)

    mu = np.zeros((C, DIM))
    out = np.empty((C, iterations))
    for it in range(iterations):
        x = X0_MEAN + X0_STD * x0_all[trial, it]                 # (C, E)
        v = V0_MEAN + V0_STD * v0_all[trial, it]
        eps = eps_all[trial, it]                                  # (C, T, E, d)
        eps0 = np.ascontiguousarray(eps[..., 0].transpose(1, 0, 2))   # (T, C, E)
        eps1 = np.ascontiguousarray(eps[..., 1].transpose(1, 0, 2))
        mu0, mu1 = mu[:, :1], mu[:, 1:]
        th0, th1 = mu0 + eps0[0], mu1 + eps1[0]
        drift0, drift1 = beta[:, None] * mu0, beta[:, None] * mu1
        kal = _Kalman2(np.repeat(mu[nP:, 0], E), np.repeat(mu[nP:, 1], E), beta_rows)
        thetas = np.empty((T, 2, C, E))
        g = np.empty((T, 2, C - nP, E))
        rewards = np.empty((T, C, E))
        for t in range(T):
            if t > 0:
                th0 = keep * th0 + drift0 + scale * eps0[t]
                th1 = keep * th1 + drift1 + scale * eps1[t]
            thetas[t, 0], thetas[t, 1] = th0, th1
            a = x * th0 + v * th1
            g0, g1 = kal.step(x[nP:].reshape(-1), v[nP:].reshape(-1), a[nP:].reshape(-1))
            g[t, 0], g[t, 1] = g0.reshape(-1, E), g1.reshape(-1, E)
            v = np.minimum(np.maximum(v + DT * (a - FRICTION * v) / MASS, -V_LIMIT), V_LIMIT)
            x = np.minimum(np.maximum(x + DT * v, -X_LIMIT), X_LIMIT)
            rewards[t] = reward(x, v)
        out[:, it] = rewards.mean(axis=(0, 2))
        scores = np.empty((T, 2, C, E))
        scores[:, :, nP:] = g
        if nP:
            th, b = thetas[:, :, :nP], beta[:nP][:, None]
            m = mu[:nP].T[:, :, None]                              # (2, nP, 1)
            scores[0, :, :nP] = th[0] - m
            scores[1:, :, :nP] = (th[1:] - (1.0 - b) * th[:-1] - b * m) / (2.0 - b)
        adv = rewards - rewards.mean(axis=2, keepdims=True)      # (T, C, E)
        R = np.cumsum(adv[::-1], axis=0)[::-1]
        grad = np.einsum("tdce,tce->cd", scores, R) / E
        finite = np.all(np.isfinite(grad), axis=-1, keepdims=True)
        mu = mu + np.where(finite, alpha[:, None] * grad, 0.0)
    result = np.empty_like(out)
    result[order] = out
    return result.reshape(nb, na, K, iterations)


MODES = {"loop": run_grid, "vectorised": run_grid_vectorised}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--mode", choices=sorted(MODES), default="loop")
    p.add_argument("--trials", type=int, default=TRIALS)
    p.add_argument("--iterations", type=int, default=ITERATIONS)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    MODES[args.mode](BETAS, ALPHAS, args.trials, args.iterations, EPISODES, HORIZON, args.seed)
    seconds = time.perf_counter() - t0
    steps = len(BETAS) * len(ALPHAS) * args.trials * args.iterations * EPISODES * HORIZON
    result = {"mode": args.mode, "numpy_s": round(seconds, 3), "env_steps": steps,
              "env_steps_per_s": round(steps / seconds, 1)}
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()
