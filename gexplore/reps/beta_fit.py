"""The coherence fitted with D in the generalized weighted ML step (``reps.fit_beta``).

The paper's likelihood of a rollout's actions (Eq. 17) depends on beta through their
correlation E_jk = (1 - beta)^|j-k|. With ``fit_beta`` the D step of
:func:`gexplore.reps.mlfit.weighted_ml` maximises that likelihood over (log D, u)
jointly, with beta = beta_min + (1 - beta_min) sigmoid(u)
(:func:`gexplore.processes.diagonal_chain.beta_from_logit`) and u in the box that keeps
p = (beta - beta_min) / (1 - beta_min) within [margin, 1 - margin]; mu stays the GLS
step (:func:`gexplore.reps.mlfit.gls_mean`) at the current (D, beta). One scalar beta
is shared by all outputs, so with several actions the (D, u) fit is joint (the
outputs' likelihoods summed) and the GLS steps are per output.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.processes.base import Bound, Process, at_beta
from gexplore.processes.chain import CHAIN
from gexplore.processes.diagonal_chain import beta_from_logit
from gexplore.numerics.linalg import full_precision
from gexplore.reps.mlfit import (
    MLFit, MLSettings, covariance_clamped_pivots, finished_fit, fraction_at_bounds, gls_mean_clamped,
    ml_objective, noise_floor_fraction, noise_std, resolve_method,
)
from gexplore.numerics.solvers import minimize_few


def logit_bounds(beta_min: float, margin: float) -> tuple[float, float]:
    """(lo, hi) of u: p = sigmoid(u) in [margin, 1 - margin], i.e. beta within
    [beta_min + (1 - beta_min) margin, 1 - (1 - beta_min) margin]."""
    hi = math.log1p(-margin) - math.log(margin)
    return -hi, hi


class CoherenceFit(NamedTuple):
    """``logit`` () the fitted u, ``beta`` () = beta_from_logit(u), ``at_bound`` () 1 if
    u ended within 1e-3 of an edge of :func:`logit_bounds`."""

    logit: jax.Array
    beta: jax.Array
    at_bound: jax.Array


@full_precision
def weighted_ml_beta(features, actions, weights, mask, logit, mean, d_diag, settings: MLSettings,
                     beta_min: float, margin: float, process: Process = CHAIN) -> tuple[MLFit, CoherenceFit]:
    """Generalized weighted ML (Eq. 13-18) with beta fitted jointly with D.

    Args:
      features: (M, H, F) policy features; actions: (M, H) or (M, H, A); weights,
        mask: (M, H); logit: () the current u; mean, d_diag: (P,) over vec(Theta)
        (P = F A); settings: as :func:`gexplore.reps.mlfit.weighted_ml`;
        beta_min, margin: the box of u (:func:`logit_bounds`); process: the parameters'
        process, whose only field is its beta (default the chain of Eq. 5).

    Returns:
      (:class:`MLFit` as :func:`gexplore.reps.learner.weighted_ml_outputs` gives it,
      :class:`CoherenceFit`). Order: mu <- GLS(D_old, beta_old); ``rounds`` times
      {(D, beta) <- argmax; mu <- GLS(D, beta)}. A non-finite result keeps
      (mean, d_diag, logit).
    """
    s = settings
    dtype = features.dtype
    if actions.ndim == features.ndim - 1:
        actions = actions[..., None]
    A, F = actions.shape[-1], features.shape[-1]
    acts = jnp.moveaxis(actions, -1, 0)                                   # (A, M, H)
    mus, ds = mean.reshape(A, F), d_diag.reshape(A, F)
    method = resolve_method(s.method, F, Bound(process, at_beta(process, jnp.ones((), dtype))))
    k = F if s.d_form == "diag" else 1
    lo_u, hi_u = logit_bounds(beta_min, margin)
    logit = jnp.clip(jnp.asarray(logit, dtype), lo_u, hi_u)

    def per_output(fn, *args):
        return jax.vmap(fn)(acts, *args)

    def gls(d, mu, beta):
        return per_output(lambda a, dk, mk: gls_mean_clamped(
            features, a, weights, mask, dk, noise_std(dk, s), beta, mk, ridge=s.mean_ridge, method=method,
            noise_floor=s.noise_floor), d, mu)

    def objective(d, mu, beta):
        return jnp.sum(per_output(lambda a, dk, mk: ml_objective(
            dk, noise_std(dk, s), features, a, weights, mask, mk, beta, likelihood=s.likelihood, method=method,
            noise_floor=s.noise_floor), d, mu))

    def unpack(x):
        return jnp.broadcast_to(jnp.exp(x[:-1].reshape(A, k)), (A, F)), x[-1]

    def pack(d, u):
        log_d = jnp.log(d) if k == F else jnp.log(jnp.mean(d, axis=-1, keepdims=True))
        return jnp.concatenate([log_d.reshape(-1), u[None]])

    lo = jnp.concatenate([jnp.full((A * k,), s.log_d_bounds[0], dtype), jnp.full((1,), lo_u, dtype)])
    hi = jnp.concatenate([jnp.full((A * k,), s.log_d_bounds[1], dtype), jnp.full((1,), hi_u, dtype)])
    beta_of = lambda u: Bound(process, at_beta(process, beta_from_logit(u, beta_min)))

    mu, clamped = gls(ds, mus, beta_of(logit))
    clamped = jnp.sum(clamped)
    d, u = ds, logit
    converged = jnp.ones((), bool)
    iterations = jnp.zeros((), dtype)
    for _ in range(s.rounds):

        def fun(x, mu=mu):
            dx, ux = unpack(x)
            return objective(dx, mu, beta_of(ux))

        # forward-mode gradients through the Kalman filter; the dense form's custom_vjp needs reverse mode
        out = minimize_few(fun, pack(d, u), lo, hi, s.maxiter, s.tol, s.max_rejections, s.min_step,
                           forward_mode=None if method == "kalman" else False)
        d, u = unpack(out.params)
        converged = converged & out.converged
        iterations = iterations + out.iterations
        mu, more = gls(d, mu, beta_of(u))
        clamped = clamped + jnp.sum(more)
    beta = beta_of(u)
    sigma = jax.vmap(lambda dk: noise_std(dk, s))(d)
    obj = objective(d, mu, beta)
    if method == "dense":
        clamped = clamped + jnp.sum(jax.vmap(lambda dk, sk: covariance_clamped_pivots(
            features, mask, dk, sk, beta, noise_floor=s.noise_floor))(d, sigma))
    ok = jnp.all(jnp.isfinite(mu)) & jnp.all(jnp.isfinite(d)) & jnp.isfinite(obj) & jnp.isfinite(u)
    floored = jnp.mean(jax.vmap(lambda dk, sk: noise_floor_fraction(features, mask, dk, sk, noise_floor=s.noise_floor))(d, sigma))
    old_sigma = jax.vmap(lambda dk: noise_std(dk, s))(ds)
    fit = finished_fit(ok, (mu.reshape(-1), d.reshape(-1), sigma if A > 1 else sigma[0]),
                       (mus.reshape(-1), ds.reshape(-1), old_sigma if A > 1 else old_sigma[0]),
                       obj, converged, iterations, clamped, floored, s.log_d_bounds, dtype)
    u = jnp.where(ok, u, logit)
    return fit, CoherenceFit(logit=u, beta=beta_from_logit(u, beta_min),
                             at_bound=fraction_at_bounds(u[None], (lo_u, hi_u)))
