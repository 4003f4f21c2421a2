"""The tactile hand's generalized weighted ML fit (Eq. 13-18) for D = lambda I.

Goal-block features make the GLS mean (Eq. 18) three K-dimensional problems per output
(:func:`block_gls_mean`). With D = lambda I every rollout's action covariance is
C_i = lambda A_i + sigma_eff^2 I, A_i = (F_i F_i^T) o E, so one eigendecomposition of
each A_i per update (:func:`gexplore.reps.spectral.rollout_spectra`) gives C_i for every
lambda: the lambda fit (projected BFGS on :func:`spectral_objective`) costs O(H) per
rollout and evaluation, and the GLS whitening is one product with Q_i^T. Both are alternated in :func:`hand_ml`
(docs/HAND_REPS.md). Used by :mod:`gexplore.reps.hand`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.processes.chain import correlation_matrix
from gexplore.numerics.linalg import blocked_solve_spd, full_precision
from gexplore.reps.mlfit import (
    NOISE_FLOOR, MLFit, fraction_at_bounds, gaussian_terms, spectra_of, spectra_of_gram,
)
from gexplore.reps.spectral import noise_floor_rel
from gexplore.reps.spectral import Spectra, projections, spectral_value, whiten
from gexplore.numerics.solvers import minimize_few
from gexplore.reps.config import REPSConfig


@full_precision
def block_gls_mean(features, actions, weights, mask, lam, sigma, beta, prior_mean, ridge: float = 1e-6,
                   noise_floor: float = NOISE_FLOOR, spectra: Spectra | None = None):
    """mu* of Eq. 18 (with the inverse) for D = lambda I and goal-block features.

    Args:
      features: (G, M, H, K) active-block features rff(s) of the M rollouts of each goal.
      actions: (G, M, H) one output's actions. weights, mask: (G, M, H).
      lam: () lambda. sigma: () noise std. beta: (). prior_mean: (G, K) the current mu.
      ridge: rho / (tr(normal) / (G K)), rho from the trace of the full 3 K x 3 K normal
        matrix, so the result equals ``gls_mean`` on the full features.
      spectra: :func:`gexplore.reps.mlfit.spectra_of` of these rollouts (leaves (G, M, ...)), or None
        to compute them here.

    Returns:
      ((G, K), ()): per block mu_g = (N_g + rho I)^{-1} (b_g + rho mu_old_g), and the
      number of Cholesky pivots clamped in the block solves;
      N_g = sum_{i in g} F_i^T W^{1/2} C_i^{-1} W^{1/2} F_i (the full normal matrix is
      block diagonal: rollout i touches block g only), C_i^{-1/2} applied as
      diag(c_i)^{-1/2} Q_i^T (:class:`Spectra`).
    """
    G, M, H, K = features.shape
    dtype = features.dtype
    if spectra is None:
        spectra = spectra_of(features, mask, beta)
    sw = jnp.sqrt(jnp.where(mask > 0, jnp.maximum(weights, 0.0), 0.0))
    y = jnp.concatenate([sw[..., None] * features, (sw * actions)[..., None]], axis=-1)
    zz = whiten(spectra, lam, sigma, y, noise_floor)                          # (G, M, H, K+1)
    wf, wa = zz[..., :-1], zz[..., -1]
    normal = jnp.einsum("gmhd,gmhe->gde", wf, wf)
    rhs = jnp.einsum("gmhd,gmh->gd", wf, wa)
    rho = ridge * jnp.sum(jnp.trace(normal, axis1=1, axis2=2)) / (G * K) + jnp.finfo(dtype).tiny
    eye = jnp.eye(K, dtype=dtype)
    mu, clamped = jax.vmap(lambda n, b, p: blocked_solve_spd(n + rho * eye, b + rho * p))(normal, rhs, prior_mean)
    return mu, jnp.sum(clamped)


def spectral_objective(lam, sigma, spectra: Spectra, residuals, weights, mask, noise_floor: float = NOISE_FLOOR):
    """:func:`spherical_objective` with ``likelihood = "paper"`` from the rollouts' :class:`Spectra`.

    Args:
      lam, sigma: (). spectra: leaves (M, ...). residuals, weights, mask: (M, H).

    Returns:
      () :func:`gexplore.reps.spectral.spectral_value`: O(M H^2) for the projections,
      which the lambda fit computes once (:func:`lambda_objective`).
    """
    return spectral_value(lam, sigma, spectra, projections(spectra, residuals, weights, mask), mask, noise_floor)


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


def lambda_objective(features, gram, actions, weights, mask, beta, mu, cfg: REPSConfig,
                     spectra: Spectra | None = None):
    """lam () -> the ML objective of one output at mean mu (G, K), :func:`spherical_objective`.

    features: (G, M, H, K); gram: (G, M, H, H); actions, weights, mask: (G, M, H).
    With ``likelihood = "paper"`` it is :func:`spectral_objective` on ``spectra`` (computed
    here if None): after one projection per rollout an evaluation costs O(M H); with
    ``"weighted"`` (per-step log-det weights, which no eigenbasis diagonalises) the
    Cholesky form, O(M H^3) per evaluation.
    """
    G, M = features.shape[:2]
    flat = lambda x: x.reshape((G * M,) + x.shape[2:])
    resid = actions - jnp.einsum("gmhk,gk->gmh", features, mu)
    s = cfg.sigma_scale
    if cfg.likelihood == "paper":
        if spectra is None:
            spectra = spectra_of_gram(gram, mask, beta)
        spectra = jax.tree.map(flat, spectra)
        qu = projections(spectra, flat(resid), flat(weights), flat(mask))
        return lambda l: spectral_value(l, s * l, spectra, qu, flat(mask), cfg.noise_floor)
    args = flat(gram), flat(resid), flat(weights), flat(mask)
    return lambda l: spherical_objective(l, s * l, *args, beta, cfg.likelihood, cfg.noise_floor)


def fit_lambda(objective, lam, cfg: REPSConfig):
    """argmin over log lambda in ``log_d_bounds`` of ``objective(lambda)`` from ``lam`` ();
    returns (lambda (), converged () bool, iterations ()).

    Projected BFGS in one variable (:func:`gexplore.numerics.solvers.minimize_few`: one value and
    gradient per loop iteration, at most ``d_maxiter`` accepted steps, stopped after
    ``d_max_rejections`` rejected trials or an accepted step below ``d_min_step``,
    converged when |d objective / d log lambda| <= ``d_tol``); forward-mode derivatives for the paper
    likelihood, reverse mode for the weighted one (its Cholesky terms define only a VJP).
    """
    dtype = jnp.result_type(lam)
    lo, hi = (jnp.full((1,), b, dtype) for b in cfg.log_d_bounds)
    fit = minimize_few(lambda y: objective(jnp.exp(y[0])), jnp.log(lam)[None], lo, hi, cfg.d_maxiter, cfg.d_tol,
                       max_rejections=cfg.d_max_rejections, min_step=cfg.d_min_step,
                       forward_mode=cfg.likelihood == "paper")
    return jnp.exp(fit.params[0]), fit.converged, fit.iterations


@full_precision
def hand_ml(features, gram, actions, weights, mask, beta, mean, lam, cfg: REPSConfig) -> HandFit:
    """Generalized weighted ML (Eq. 13-18) of one output: GLS mean, lambda fit, alternated.

    Args:
      features: (G, M, H, K); gram: (G, M, H, H); actions: (G, M, H) of this output;
      weights, mask: (G, M, H); beta: (); mean: (G, K); lam: () the current policy.

    Returns:
      :class:`HandFit`; the previous (mean, lam) if the fit is not finite or no sample is valid.
    """
    dtype = features.dtype
    s = cfg.sigma_scale
    spectra = spectra_of_gram(gram, mask, beta)
    gls = lambda l, mu: block_gls_mean(features, actions, weights, mask, l, s * l, beta, mu, cfg.mean_ridge,
                                       cfg.noise_floor, spectra)
    objective = lambda mu: lambda_objective(features, gram, actions, weights, mask, beta, mu, cfg, spectra)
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
