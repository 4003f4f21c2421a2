"""The tactile hand's generalized weighted ML fit (Eq. 13-18) for D = lambda I.

Goal-block features make the GLS mean (Eq. 18) three K-dimensional problems per output
(:func:`block_gls_mean`); lambda is fitted by L-BFGS on :func:`spherical_objective`,
alternated with the mean in :func:`hand_ml` (docs/HAND_REPS.md). Used by
:mod:`gexplore.reps.hand`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from gexplore.exploration import correlation_matrix
from gexplore.linalg import blocked_solve_spd, full_precision
from gexplore.reps.mlfit import NOISE_FLOOR, MLFit, dense_whiten, fraction_at_bounds, gaussian_terms, noise_floor_rel
from gexplore.solvers import minimize

if TYPE_CHECKING:
    from gexplore.reps.hand import HandREPSConfig


@full_precision
def block_gls_mean(features, actions, weights, mask, lam, sigma, beta, prior_mean, ridge: float = 1e-6,
                   noise_floor: float = NOISE_FLOOR):
    """mu* of Eq. 18 (with the inverse) for D = lambda I and goal-block features.

    Args:
      features: (G, M, H, K) active-block features rff(s) of the M rollouts of each goal.
      actions: (G, M, H) one output's actions. weights, mask: (G, M, H).
      lam: () lambda. sigma: () noise std. beta: (). prior_mean: (G, K) the current mu.
      ridge: rho / (tr(normal) / (G K)), rho from the trace of the full 3 K x 3 K normal
        matrix, so the result equals ``gls_mean`` on the full features.

    Returns:
      ((G, K), ()): per block mu_g = (N_g + rho I)^{-1} (b_g + rho mu_old_g), and the
      number of Cholesky pivots clamped in the block solves;
      N_g = sum_{i in g} F_i^T W^{1/2} C_i^{-1} W^{1/2} F_i (the full normal matrix is
      block diagonal: rollout i touches block g only).
    """
    G, M, H, K = features.shape
    dtype = features.dtype
    corr = correlation_matrix(beta, H).astype(dtype)
    sw = jnp.sqrt(jnp.where(mask > 0, jnp.maximum(weights, 0.0), 0.0))
    y = jnp.concatenate([sw[..., None] * features, (sw * actions)[..., None]], axis=-1)
    d_diag = jnp.full((K,), lam, dtype)
    whiten = lambda f, yy, mm: dense_whiten(f, yy, mm, d_diag, sigma, corr, noise_floor)[0]
    zz = jax.vmap(jax.vmap(whiten))(features, y, mask)                     # (G, M, H, K+1)
    wf, wa = zz[..., :-1], zz[..., -1]
    normal = jnp.einsum("gmhd,gmhe->gde", wf, wf)
    rhs = jnp.einsum("gmhd,gmh->gd", wf, wa)
    rho = ridge * jnp.sum(jnp.trace(normal, axis1=1, axis2=2)) / (G * K) + jnp.finfo(dtype).tiny
    eye = jnp.eye(K, dtype=dtype)
    mu, clamped = jax.vmap(lambda n, b, p: blocked_solve_spd(n + rho * eye, b + rho * p))(normal, rhs, prior_mean)
    return mu, jnp.sum(clamped)


def spherical_objective(lam, sigma, gram, residuals, weights, mask, beta, likelihood: str = "paper",
                        noise_floor: float = NOISE_FLOOR):
    """``ml_objective`` for D = lambda I from the rollouts' Gram matrices.

    Args:
      lam: () lambda. sigma: () noise std (C adds the same floor as ``action_noise``).
      gram: (M, H, H) F_i F_i^T of each rollout (active block). residuals: (M, H)
        a - F_i mu. weights, mask: (M, H). beta: (). likelihood: "paper" | "weighted".
        noise_floor: as in :func:`gexplore.reps.mlfit.action_noise`.

    Returns:
      () 1/(2 N) sum_i [log det C_i + u_i^T C_i^{-1} u_i], u = W^{1/2} residuals,
      C_i = lambda gram_i o E + sigma_eff^2 I (identity rows on masked steps).
    """
    M, H, _ = gram.shape
    dtype = gram.dtype
    valid = mask > 0
    corr = correlation_matrix(beta, H).astype(dtype)
    eye = jnp.eye(H, dtype=dtype)

    def cov(g, v):
        diag = lam * jnp.diagonal(g)
        tau = noise_floor_rel(dtype, noise_floor)
        floor = tau * jnp.sum(jnp.where(v, diag, 0.0)) / jnp.maximum(jnp.sum(v), 1)
        noise = jnp.maximum(sigma**2, floor)
        both = v[:, None] & v[None, :]
        return jnp.where(both, lam * g * corr + noise * eye, eye)

    c_mat = jax.vmap(cov)(gram, valid)
    u = jnp.sqrt(jnp.where(valid, jnp.maximum(weights, 0.0), 0.0)) * jnp.where(valid, residuals, 0.0)
    vf = valid.astype(dtype)
    c = vf if likelihood == "paper" else vf * weights
    logdet, quad = jax.vmap(gaussian_terms)(c_mat, u, c)
    return 0.5 * (jnp.sum(logdet) + jnp.sum(quad)) / jnp.maximum(jnp.sum(vf), 1.0)


class HandFit(NamedTuple):
    """One output's fit: mean (G, K), lam (), objective (), ok () 1 if finite; its health:
    converged () 1 when every lambda fit met ``d_tol``, iterations () their total,
    lam_at_bound () 1 when log lambda sits at a ``log_d_bounds`` edge, clamped_pivots ()
    in the GLS block solves."""

    mean: jax.Array
    lam: jax.Array
    objective: jax.Array
    ok: jax.Array
    converged: jax.Array
    iterations: jax.Array
    lam_at_bound: jax.Array
    clamped_pivots: jax.Array


def lambda_objective(features, gram, actions, weights, mask, beta, mu, cfg: HandREPSConfig):
    """lam () -> the :func:`spherical_objective` of one output at mean mu (G, K).

    features: (G, M, H, K); gram: (G, M, H, H); actions, weights, mask: (G, M, H).
    """
    G, M = features.shape[:2]
    flat = lambda x: x.reshape((G * M,) + x.shape[2:])
    resid = actions - jnp.einsum("gmhk,gk->gmh", features, mu)
    args = flat(gram), flat(resid), flat(weights), flat(mask)
    return lambda l: spherical_objective(l, cfg.sigma_scale * l, *args, beta, cfg.likelihood, cfg.noise_floor)


def fit_lambda(objective, lam, cfg: HandREPSConfig):
    """argmin over log lambda in ``log_d_bounds`` of ``objective(lambda)`` from ``lam`` ();
    returns (lambda (), converged () bool, iterations ())."""
    dtype = jnp.result_type(lam)
    lo, hi = (jnp.full((1,), b, dtype) for b in cfg.log_d_bounds)
    fit = minimize(lambda y: objective(jnp.exp(y[0])), jnp.log(lam)[None], lo, hi, cfg.d_maxiter, cfg.d_tol)
    return jnp.exp(fit.params[0]), fit.converged, fit.iterations


@full_precision
def hand_ml(features, gram, actions, weights, mask, beta, mean, lam, cfg: HandREPSConfig) -> HandFit:
    """Generalized weighted ML (Eq. 13-18) of one output: GLS mean, lambda fit, alternated.

    Args:
      features: (G, M, H, K); gram: (G, M, H, H); actions: (G, M, H) of this output;
      weights, mask: (G, M, H); beta: (); mean: (G, K); lam: () the current policy.

    Returns:
      :class:`HandFit`; the previous (mean, lam) if the fit is not finite or no sample is valid.
    """
    dtype = features.dtype
    s = cfg.sigma_scale
    gls = lambda l, mu: block_gls_mean(features, actions, weights, mask, l, s * l, beta, mu, cfg.mean_ridge,
                                       cfg.noise_floor)
    objective = lambda mu: lambda_objective(features, gram, actions, weights, mask, beta, mu, cfg)
    mu, clamped = gls(lam, mean)
    l = lam
    converged, iterations = jnp.ones((), bool), jnp.zeros((), dtype)
    for _ in range(cfg.ml_rounds):
        l, conv, used = fit_lambda(objective(mu), l, cfg)
        converged, iterations = converged & conv, iterations + used
        mu, more = gls(l, mu)
        clamped = clamped + more
    obj = objective(mu)(l)
    ok = (jnp.all(jnp.isfinite(mu)) & jnp.isfinite(l) & jnp.isfinite(obj) & (jnp.sum(mask) > 0))
    return HandFit(mean=jnp.where(ok, mu, mean), lam=jnp.where(ok, l, lam), objective=obj,
                   ok=ok.astype(dtype), converged=converged.astype(dtype), iterations=iterations.astype(dtype),
                   lam_at_bound=fraction_at_bounds(jnp.log(l)[None], cfg.log_d_bounds),
                   clamped_pivots=clamped.astype(dtype))


def fit_health(fit: HandFit) -> MLFit:
    """Both outputs' fit health (leading axis 2) as one :class:`~gexplore.reps.mlfit.MLFit`
    for :func:`~gexplore.reps.learner.health_metrics`: ok and converged only if both
    are, iterations and clamped pivots summed, the fraction of lambdas at a bound."""
    return MLFit(
        mean=fit.mean, d=fit.lam, sigma=None, objective=fit.objective, ok=jnp.min(fit.ok),
        converged=jnp.min(fit.converged), iterations=jnp.sum(fit.iterations), d_at_bound=jnp.mean(fit.lam_at_bound),
        clamped_pivots=jnp.sum(fit.clamped_pivots),
    )
