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

Everything runs in float64 with Python loops over grid cells, trials, iterations and
time steps, vectorised over the episodes of an iteration. Random numbers come from
``numpy.random.default_rng``: trial k of every cell uses the k-th child of
``SeedSequence(seed)``, so (as in gexplore) all cells share common random numbers per
trial. The draws differ from JAX's; only the statistics are comparable.

Run ``python -m benchmarks.numpy_fig1a`` for the full grid (6 betas x 5 alphas x 20
trials x 15 iterations x 7 episodes x 50 steps); it prints one JSON line
``{"numpy_s": ..., "env_steps": ..., "env_steps_per_s": ...}``.
"""

from __future__ import annotations

import os

# The reference is a single-threaded loop over 50 x 50 factorisations; BLAS threads
# gain nothing at that size and cost a lot on a shared CPU. Only takes effect if NumPy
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


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--trials", type=int, default=TRIALS)
    p.add_argument("--iterations", type=int, default=ITERATIONS)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    run_grid(BETAS, ALPHAS, args.trials, args.iterations, EPISODES, HORIZON, args.seed)
    seconds = time.perf_counter() - t0
    steps = len(BETAS) * len(ALPHAS) * args.trials * args.iterations * EPISODES * HORIZON
    result = {"numpy_s": round(seconds, 3), "env_steps": steps, "env_steps_per_s": round(steps / seconds, 1)}
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()
