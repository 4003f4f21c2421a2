"""Generalized weighted maximum likelihood (Sec. 2.2, Eq. 13-18, notes §4).

For the policy a = f(s)^T theta with theta following the beta chain around N(mu, D),
the actions of one rollout are N(F mu, Sigma + sigma^2 I) with
Sigma_jk = f_j^T D f_k (1-beta)^|j-k| (Eq. 17). Importance weights rescale the
covariance to Sigma~ = W^{-1/2} C W^{-1/2}, C = (F D F^T) o E + sigma^2 I, worked with in
precision form Sigma~^{-1} = W^{1/2} C^{-1} W^{1/2} so that a weight of 0 is harmless.

* mu* is generalised least squares (Eq. 18 with the inverse the print lacks),
  :func:`gls_mean`. At beta = 1 it is weighted least squares.
* D* maximises the same likelihood over log D numerically (:func:`fit_covariance`):
  up to terms constant in D, -1/2 sum_i [log det C_i + r_i^T W_i^{1/2} C_i^{-1} W_i^{1/2} r_i].
  This is the paper's form (the log-det term is *unweighted*); ``likelihood="weighted"``
  is ordinary weighted ML at beta = 1.
* mu and D are alternated by coordinate ascent on that objective, ``rounds`` times
  (:func:`weighted_ml`).
* Three exact evaluations of the same likelihood: a Kalman filter over the chain
  (O(H d^2), for d <= 8 policy features), the Cholesky factor of the dense H x H C
  (O(H^3) per evaluation) and, for D = lambda I and the paper's likelihood, each
  rollout's eigenbasis (:mod:`gexplore.reps.spectral`: one O(H^3) eigh per ML step,
  then O(H) per evaluation of the D fit). Tests show they agree. ``method = "auto"``
  picks the Kalman form for d <= 8 under the chain, else the eigenbasis where it
  applies, else the dense form (:func:`ml_method`).
* The process of theta: every ``beta`` argument below is beta () for the chain
  (E_jk = (1 - beta)^|j-k|) or a :class:`gexplore.processes.base.Bound`: any process
  at its parameters, E its ``correlation`` (:func:`temporal_correlation`). A process
  without a Kalman ``whiten`` (the smooth chain) is evaluated by the dense path only
  (``method = "auto"`` picks it, ``"kalman"`` is an error).

The safeguards (the noise floor, the mean ridge, the log D bounds) are listed with
their defaults in ``docs/REPRODUCTION.md``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.processes.base import Bound, Process
from gexplore.processes.chain import CHAIN
from gexplore.numerics.linalg import cholesky, cholesky_clamped, full_precision, solve_lower, solve_spd_clamped
from gexplore.reps import spectral
from gexplore.reps.spectral import noise_floor_rel
from gexplore.numerics.solvers import minimize_few

D_FORMS = ("diag", "spherical")
LIKELIHOODS = ("paper", "weighted")


METHODS = ("auto", "kalman", "dense", "spectral")
KALMAN_MAX_DIM = 8


NOISE_FLOOR = 100.0   # default relative noise floor, in units of the float eps


def action_noise(features, d_diag, sigma, mask, noise_floor: float = NOISE_FLOOR) -> jax.Array:
    """sigma_eff^2 = max(sigma^2, tau mean_valid f_j^T D f_j), tau = ``noise_floor`` float eps; ().

    The floor keeps C's Cholesky defined for every D; it is inactive at the paper's
    settings. ``features`` (H, d), ``d_diag`` (d,), ``sigma`` (), ``mask`` (H,).
    """
    valid = mask > 0
    diag = jnp.sum(features**2 * d_diag, axis=-1)
    count = jnp.maximum(jnp.sum(valid), 1)
    floor = noise_floor_rel(diag.dtype, noise_floor) * jnp.sum(jnp.where(valid, diag, 0.0)) / count
    return jnp.maximum(sigma**2, floor)


def noise_floor_fraction(features, mask, d_diag, sigma, noise_floor: float = NOISE_FLOOR) -> jax.Array:
    """Fraction () of the rollouts whose :func:`action_noise` is raised by the floor
    (sigma_eff^2 > sigma^2); ``features`` (M, H, d), ``mask`` (M, H), ``d_diag`` (d,)."""
    noise = jax.vmap(action_noise, in_axes=(0, None, None, 0, None))(features, d_diag, sigma, mask, noise_floor)
    return jnp.mean((noise > sigma**2).astype(features.dtype))


def action_covariance(features, d_diag, sigma, corr, mask, noise_floor: float = NOISE_FLOOR) -> jax.Array:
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
    return jnp.where(both, fdf + action_noise(features, d_diag, sigma, mask, noise_floor) * eye, eye)



def _process(beta) -> tuple[Process, object]:
    """(the process, its parameters) of a ``beta`` argument (module docstring)."""
    return (beta.process, beta.params) if isinstance(beta, Bound) else (CHAIN, beta)


def temporal_correlation(beta, num_steps: int, dtype) -> jax.Array:
    """E (H, H) of Eq. 17 for the process of theta: ``beta`` () the chain's coherence,
    E_jk = (1 - beta)^|j-k|, or a :class:`~gexplore.processes.base.Bound` process at its
    parameters, E = its ``correlation``."""
    process, params = _process(beta)
    return process.correlation(params, num_steps).astype(dtype)


def resolve_method(method: str, dim: int, beta=None) -> str:
    """``method`` for a fit that knows nothing of D's form: ``"auto"`` is the Kalman form
    (d <= 8, a process with a Kalman ``whiten``: the chain) or the dense one;
    ``"spectral"`` is kept (D = lambda I assumed)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    process, _ = _process(beta)
    if process.whiten is None:
        if method == "kalman":
            raise ValueError(f"method 'kalman' needs a process with a Kalman whitening; {process.name!r} has none "
                             "(use method 'dense', 'spectral' or 'auto')")
        return "dense" if method == "auto" else method
    if method == "auto":
        return "kalman" if dim <= KALMAN_MAX_DIM else "dense"
    return method


def kalman_whiten(features, y, mask, d_diag, noise, beta):
    """(L^{-1} y, log diag(L)^2 (H,)) for L = chol(C) by the process's Kalman ``whiten``
    (the chain: :func:`gexplore.processes.chain.kalman_whiten`); ``beta`` as in
    :func:`temporal_correlation`."""
    process, params = _process(beta)
    return process.whiten(features, y, mask, d_diag, noise, params)


def ml_method(settings: MLSettings, dim: int, beta=None) -> str:
    """The likelihood form the ML fit of ``settings`` uses for ``dim`` policy features.

    ``"auto"``: the Kalman filter for d <= 8 under the chain; otherwise the eigenbasis
    (``"spectral"``) when D = lambda I (``d_form = "spherical"``) and the paper's
    likelihood; otherwise the dense Cholesky form. An explicit ``"spectral"`` needs
    both (ValueError naming the field otherwise).
    """
    method = resolve_method(settings.method, dim, beta)
    spectral_ok = settings.d_form == "spherical" and settings.likelihood == "paper"
    if method == "spectral" and not spectral_ok:
        raise ValueError("method 'spectral' needs d_form = 'spherical' and likelihood = 'paper', got "
                         f"d_form = {settings.d_form!r}, likelihood = {settings.likelihood!r}")
    if settings.method == "auto" and method == "dense" and spectral_ok:
        return "spectral"
    return method


def dense_whiten(features, y, mask, d_diag, noise_sigma, corr, noise_floor: float = NOISE_FLOOR):
    """The same as :func:`kalman_whiten` by the Cholesky factor of the dense C (O(H^3)).

    ``noise_sigma`` is sigma (C adds :func:`action_noise`); ``corr`` (H, H) is E.
    """
    chol = cholesky(action_covariance(features, d_diag, noise_sigma, corr, mask, noise_floor))
    return solve_lower(chol, y), 2.0 * jnp.log(jnp.diagonal(chol))


def _whiten(method, noise_floor, features, y, mask, d_diag, sigma, beta, corr):
    """(L^{-1} y, log pivots) of one rollout by the Kalman or the dense form."""
    if method == "kalman":
        return kalman_whiten(features, y, mask, d_diag, action_noise(features, d_diag, sigma, mask, noise_floor), beta)
    return dense_whiten(features, y, mask, d_diag, sigma, corr, noise_floor)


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


def spectra_of(features, mask, beta) -> spectral.Spectra:
    """:func:`gexplore.reps.spectral.rollout_spectra` of the rollouts' (F F^T) o E:
    ``features`` (..., H, d), ``mask`` (..., H), ``beta`` as in :func:`gls_mean`."""
    return spectra_of_gram(jnp.einsum("...hk,...jk->...hj", features, features), mask, beta)


def spectra_of_gram(gram, mask, beta) -> spectral.Spectra:
    """The same from the rollouts' Gram matrices F F^T, ``gram`` (..., H, H)."""
    return spectral.rollout_spectra(gram, mask, temporal_correlation(beta, gram.shape[-1], gram.dtype))


@full_precision
def gls_mean(
    features, actions, weights, mask, d_diag, sigma, beta, prior_mean, ridge: float = 1e-6, method: str = "auto",
    noise_floor: float = NOISE_FLOOR, _with_clamped: bool = False, spectra: spectral.Spectra | None = None,
) -> jax.Array:
    """mu* of Eq. 18 (with the inverse): generalised least squares in precision form.

    Args:
      features: (M, H, d) policy features per rollout and step.
      actions: (M, H) policy actions a = f^T theta.
      weights: (M, H) REPS weights w (mean one over valid samples; 0 allowed).
      mask: (M, H) valid steps.
      d_diag: (d,) diagonal of D. sigma: () noise std. beta: () coherence, or the
        process at its parameters (module docstring).
      prior_mean: (d,) the current mean, the target of the tiny ridge.
      ridge: rho / (tr(M) / d).
      method: ``"kalman"``, ``"dense"``, ``"spectral"`` (D = lambda I, lambda the mean
        of ``d_diag``) or ``"auto"`` (Kalman for d <= 8 under the chain, else dense);
        same result.
      noise_floor: tau of :func:`action_noise` in float eps.
      spectra: with ``"spectral"``, :func:`spectra_of` these rollouts (computed here if None).

    Returns:
      (d,) mu* = (sum_i F_i^T W^{1/2} C_i^{-1} W^{1/2} F_i + rho I)^{-1}
                 (sum_i F_i^T W^{1/2} C_i^{-1} W^{1/2} a_i + rho mu_old).
    """
    dim = features.shape[-1]
    method = resolve_method(method, dim, beta)
    sw = _sqrt_weights(weights, mask)
    y = jnp.concatenate([sw[..., None] * features, (sw * actions)[..., None]], axis=-1)
    if method == "spectral":
        spectra = spectra_of(features, mask, beta) if spectra is None else spectra
        z = spectral.whiten(spectra, jnp.mean(d_diag), sigma, y, noise_floor)
    else:
        corr = temporal_correlation(beta, features.shape[1], features.dtype)
        z, _ = jax.vmap(functools.partial(_whiten, method, noise_floor), in_axes=(0, 0, 0, None, None, None, None))(
            features, y, mask, d_diag, sigma, beta, corr
        )
    wf, wa = z[..., :-1], z[..., -1]
    normal = jnp.einsum("ihd,ihe->de", wf, wf)
    rhs = jnp.einsum("ihd,ih->d", wf, wa)
    rho = ridge * jnp.trace(normal) / dim + jnp.finfo(normal.dtype).tiny
    # (M + rho I)^{-1} (c + rho mu_old) = mu_old + (M + rho I)^{-1} (c - M mu_old): solved
    # in the second form, so that features the data never touch keep mu_old exactly
    step, clamped = solve_spd_clamped(normal + rho * jnp.eye(dim, dtype=normal.dtype), rhs - normal @ prior_mean)
    return (prior_mean + step, clamped) if _with_clamped else prior_mean + step


def gls_mean_clamped(*args, **kwargs) -> tuple[jax.Array, jax.Array]:
    """(:func:`gls_mean`, the number () of pivots clamped in its normal-matrix solve)."""
    return gls_mean(*args, **kwargs, _with_clamped=True)


@full_precision
def ml_objective(
    d_diag, sigma, features, actions, weights, mask, mean, beta, likelihood: str = "paper", method: str = "auto",
    noise_floor: float = NOISE_FLOOR, spectra: spectral.Spectra | None = None,
) -> jax.Array:
    """Negative log-likelihood of the actions per valid step, up to constants in D.

    Args as :func:`gls_mean`, with ``mean`` (d,) fixed. ``likelihood``:
      ``"paper"``: 1/(2N) sum_i [log det C_i + r_i^T W^{1/2} C_i^{-1} W^{1/2} r_i] (log det
      unweighted, notes §4); ``"weighted"``: log det C_i replaced by
      sum_j w_ij log [L_i]_jj^2 (ordinary weighted ML at beta = 1).
      N = number of valid steps. ``noise_floor`` as in :func:`action_noise`.
      ``method = "spectral"`` (D = lambda I, the paper's likelihood only) evaluates it in
      the rollouts' eigenbasis, ``spectra`` (:func:`spectra_of`, computed if None).

    Returns:
      () the objective; minimise it over D.
    """
    if likelihood not in LIKELIHOODS:
        raise ValueError(f"likelihood must be one of {LIKELIHOODS}, got {likelihood!r}")
    method = resolve_method(method, features.shape[-1], beta)
    if method == "spectral":
        if likelihood != "paper":
            raise ValueError(f"method 'spectral' evaluates likelihood 'paper' only, got likelihood {likelihood!r}")
        spectra = spectra_of(features, mask, beta) if spectra is None else spectra
        qu = spectral.projections(spectra, actions - features @ mean, weights, mask)
        return spectral.spectral_value(jnp.mean(d_diag), sigma, spectra, qu, mask, noise_floor)
    valid = (mask > 0).astype(features.dtype)
    u = _sqrt_weights(weights, mask) * (actions - features @ mean)
    c = valid if likelihood == "paper" else valid * weights
    if method == "kalman":
        noise = jax.vmap(action_noise, in_axes=(0, None, None, 0, None))(features, d_diag, sigma, mask, noise_floor)
        z, log_pivots = jax.vmap(kalman_whiten, in_axes=(0, 0, 0, None, 0, None))(
            features, u, mask, d_diag, noise, beta
        )
        logdet, quad = jnp.sum(c * log_pivots), jnp.sum(z**2)
    else:
        corr = temporal_correlation(beta, features.shape[1], features.dtype)
        cov = jax.vmap(action_covariance, in_axes=(0, None, None, None, 0, None))(
            features, d_diag, sigma, corr, mask, noise_floor
        )
        logdet, quad = jax.vmap(gaussian_terms)(cov, u, c)
        logdet, quad = jnp.sum(logdet), jnp.sum(quad)
    count = jnp.maximum(jnp.sum(valid), 1.0)
    return 0.5 * (logdet + quad) / count


class MLSettings(NamedTuple):
    """Static settings of the ML fit (see :class:`gexplore.reps.REPSConfig` for their meaning)."""

    d_form: str = "diag"
    sigma: float = 1.0
    sigma_scale: float | None = None
    likelihood: str = "paper"
    rounds: int = 1
    log_d_bounds: tuple[float, float] = (-15.0, 15.0)
    maxiter: int = 50
    tol: float = 1e-4
    max_rejections: int = 10
    min_step: float = 1e-6
    mean_ridge: float = 1e-6
    method: str = "auto"
    noise_floor: float = NOISE_FLOOR


def noise_std(d_diag, settings: MLSettings) -> jax.Array:
    """sigma of Eq. 15: fixed, or ``sigma_scale`` x mean(D) (= 0.05 lambda on the swing-up)."""
    if settings.sigma_scale is None:
        return jnp.asarray(settings.sigma, d_diag.dtype)
    return settings.sigma_scale * jnp.mean(d_diag)


def _expand_d(log_d, dim):
    return jnp.broadcast_to(jnp.exp(log_d), (dim,))


def _fit_covariance(features, actions, weights, mask, mean, beta, d_init, settings: MLSettings, spectra=None):
    dim = features.shape[-1]
    dtype = features.dtype
    method = ml_method(settings, dim, beta)
    if settings.d_form == "diag":
        init = jnp.log(d_init)
    else:
        init = jnp.log(jnp.mean(d_init))[None]
    lo = jnp.full(init.shape, settings.log_d_bounds[0], dtype)
    hi = jnp.full(init.shape, settings.log_d_bounds[1], dtype)

    if method == "spectral":
        spectra = spectra_of(features, mask, beta) if spectra is None else spectra
        qu = spectral.projections(spectra, actions - features @ mean, weights, mask)   # the mean is fixed

        def objective(log_d):
            lam = jnp.exp(log_d[0])
            return spectral.spectral_value(lam, noise_std(lam[None], settings), spectra, qu, mask,
                                           settings.noise_floor)
    else:
        def objective(log_d):
            d = _expand_d(log_d, dim)
            return ml_objective(
                d, noise_std(d, settings), features, actions, weights, mask, mean, beta, settings.likelihood,
                method, settings.noise_floor,
            )

    # forward-mode gradients through the Kalman filter and the eigenbasis; the dense form's
    # custom_vjp needs reverse mode
    forward = method in ("kalman", "spectral")
    out = minimize_few(objective, init, lo, hi, settings.maxiter, settings.tol, settings.max_rejections,
                       settings.min_step, forward_mode=forward)
    return _expand_d(out.params, dim), out


@full_precision
def fit_covariance(features, actions, weights, mask, mean, beta, d_init, settings: MLSettings) -> jax.Array:
    """D* = argmax of the likelihood over log D (diag: d numbers; spherical: one), mean fixed.

    By projected BFGS within ``log_d_bounds`` (:func:`gexplore.numerics.solvers.minimize_few`:
    forward-mode gradients, no nested line-search loop, so a vmapped grid of fits costs
    what its slowest fit costs; docs/PERFORMANCE.md). The likelihood's form is
    :func:`ml_method`'s.

    Shapes as :func:`gls_mean`; ``d_init`` (d,) is the start. Returns D* (d,).
    """
    return _fit_covariance(features, actions, weights, mask, mean, beta, d_init, settings)[0]


def fraction_at_bounds(log_values: jax.Array, bounds: tuple[float, float], slack: float = 1e-3) -> jax.Array:
    """Fraction () of the entries of ``log_values`` within ``slack`` of a bound's edge."""
    lo, hi = bounds
    at = (log_values <= lo + slack) | (log_values >= hi - slack)
    return jnp.mean(at.astype(log_values.dtype))


class MLFit(NamedTuple):
    """One generalized weighted ML fit and its health.

    mean (d,), d (d,) diagonal of D, sigma (), objective () at (mean, d), ok () 1 if
    finite (else the previous policy was kept: ``fallback`` = 1 - ok). converged () 1
    when every fit of D met its tolerance; iterations () their total;
    d_at_bound () fraction of log D entries at a ``log_d_bounds`` edge; clamped_pivots
    () pivots clamped in the GLS solves and in the final C factorisations;
    noise_floored () fraction of the rollouts whose action noise the ``noise_floor``
    raised above sigma^2 at the final (mean, d) (:func:`noise_floor_fraction`).
    """

    mean: jax.Array
    d: jax.Array
    sigma: jax.Array
    objective: jax.Array
    ok: jax.Array
    converged: jax.Array | None = None
    iterations: jax.Array | None = None
    d_at_bound: jax.Array | None = None
    clamped_pivots: jax.Array | None = None
    noise_floored: jax.Array | None = None


def covariance_clamped_pivots(features, mask, d_diag, sigma, beta, noise_floor: float = NOISE_FLOOR) -> jax.Array:
    """Pivots () clamped when factorising each rollout's C (Eq. 17); features (M, H, d), mask (M, H);
    ``beta`` the chain's coherence or a process at its parameters (:func:`temporal_correlation`)."""
    corr = temporal_correlation(beta, features.shape[1], features.dtype)
    cov = jax.vmap(action_covariance, in_axes=(0, None, None, None, 0, None))(
        features, d_diag, sigma, corr, mask, noise_floor
    )
    return jnp.sum(jax.vmap(lambda c: cholesky_clamped(c)[1])(cov))


@full_precision
def weighted_ml(features, actions, weights, mask, beta, mean, d_diag, settings: MLSettings) -> MLFit:
    """Generalized weighted ML (Eq. 13-18): mu by GLS, D numerically, alternated.

    Args:
      features: (M, H, d) policy features; actions: (M, H); weights: (M, H);
      mask: (M, H); beta: () coherence, or a process at its parameters
      (:class:`~gexplore.processes.base.Bound`, module docstring);
      mean: (d,) and d_diag: (d,) the current policy.

    Returns:
      :class:`MLFit`. Order: mu <- GLS(D_old); ``rounds`` times {D <- argmax; mu <- GLS(D)}.
      A non-finite result keeps (mean, d_diag). In the eigenbasis form
      (:func:`ml_method`) ``clamped_pivots`` counts the GLS solves' only (no C is factorised).
    """
    s = settings
    dtype = features.dtype
    method = ml_method(s, features.shape[-1], beta)
    spectra = spectra_of(features, mask, beta) if method == "spectral" else None   # once for every round

    def gls(d, mu):
        return gls_mean_clamped(
            features, actions, weights, mask, d, noise_std(d, s), beta, mu, s.mean_ridge, method, s.noise_floor,
            spectra=spectra,
        )

    mu, clamped = gls(d_diag, mean)
    d = d_diag
    converged = jnp.ones((), bool)
    iterations = jnp.zeros((), dtype)
    for _ in range(s.rounds):
        d, out = _fit_covariance(features, actions, weights, mask, mu, beta, d, s, spectra)
        converged = converged & out.converged
        iterations = iterations + out.iterations
        mu, more = gls(d, mu)
        clamped = clamped + more
    sigma = noise_std(d, s)
    obj = ml_objective(d, sigma, features, actions, weights, mask, mu, beta, s.likelihood, method, s.noise_floor,
                       spectra)
    if method == "dense":
        clamped = clamped + covariance_clamped_pivots(features, mask, d, sigma, beta, s.noise_floor)
    ok = jnp.all(jnp.isfinite(mu)) & jnp.all(jnp.isfinite(d)) & jnp.isfinite(obj)
    return finished_fit(ok, (mu, d, sigma), (mean, d_diag, noise_std(d_diag, settings)), obj, converged, iterations,
                        clamped, noise_floor_fraction(features, mask, d, sigma, s.noise_floor), s.log_d_bounds, dtype)


def finished_fit(ok, fitted, previous, objective, converged, iterations, clamped, floored, log_d_bounds,
                 dtype) -> MLFit:
    """The :class:`MLFit` of an ML step: ``fitted`` (mean, d, sigma) where ``ok`` (every
    number finite), else ``previous`` (the fallback, counted by ``ok`` = 0); D's share at
    its ``log_d_bounds`` from the fitted d."""
    mean, d, sigma = (jnp.where(ok, f, p) for f, p in zip(fitted, previous))
    return MLFit(
        mean=mean, d=d, sigma=sigma, objective=objective, ok=ok.astype(dtype),
        converged=converged.astype(dtype), iterations=iterations.astype(dtype),
        d_at_bound=fraction_at_bounds(jnp.log(fitted[1]), log_d_bounds),
        clamped_pivots=clamped.astype(dtype), noise_floored=floored,
    )
