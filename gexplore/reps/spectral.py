"""The likelihood of Eq. 17 for D = lambda I in each rollout's eigenbasis.

With D = lambda I a rollout's action covariance is C_i = lambda A_i + sigma_eff^2 I,
A_i = (F_i F_i^T) o E, so one eigendecomposition A_i = Q_i diag(Lambda_i) Q_i^T
(:func:`rollout_spectra`) gives C_i for every lambda: log det C_i and u^T C_i^{-1} u
cost O(H) per rollout after one projection Q_i^T u (:func:`spectral_value`), and the GLS
whitening C_i^{-1/2} y is diag(c_i)^{-1/2} Q_i^T y (:func:`whiten`). The same numbers as
the Cholesky form of :mod:`gexplore.reps.mlfit` (tests), for the paper's likelihood
(unweighted log det, which an eigenbasis diagonalises; the "weighted" log det does not).
Used by the ML fits of the swing-up (``method = "spectral"``) and of the hand.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.numerics.linalg import full_precision


def noise_floor_rel(dtype, noise_floor: float) -> float:
    """tau = ``noise_floor`` x float eps (1.2e-5 in float32 at the default 100): the relative
    floor of the action noise (``gexplore.reps.mlfit.action_noise``)."""
    return noise_floor * float(jnp.finfo(dtype).eps)


class Spectra(NamedTuple):
    """Eigendecompositions A_i = Q_i diag(Lambda_i) Q_i^T of the rollouts' A_i = (F_i F_i^T) o E
    (valid steps), so that C_i(lambda) = Q_i diag(lambda Lambda_i + sigma_eff^2) Q_i^T.

    vectors: (..., H, H) Q_i (eigenvectors as columns). values: (..., H) Lambda_i.
    valid: (..., H) True for the directions of valid steps (a masked step's row of C is
    the identity's: eigenvalue 1 of C, whatever lambda). mean_diag: (...) the mean of
    diag(F_i F_i^T) over the valid steps (for the noise floor of ``action_noise``).
    """

    vectors: jax.Array
    values: jax.Array
    valid: jax.Array
    mean_diag: jax.Array


@full_precision
def rollout_spectra(gram, mask, corr) -> Spectra:
    """:class:`Spectra` of the rollouts' (F F^T) o E.

    Args:
      gram: (..., H, H) F_i F_i^T. mask: (..., H) valid steps.
      corr: (H, H) E of Eq. 17 (the chain's (1 - beta)^|j-k|, or the smooth chain's rho).

    Masked steps get the eigenvalue -(1 + tr A_i) (apart from the valid steps' spectrum,
    which is >= 0 up to rounding), so that eigh keeps their directions separate.
    One XLA eigh (LAPACK on the CPU) per rollout; it does not depend on lambda, the
    weights or the mean, so one ML step needs it once for every round.
    """
    H = gram.shape[-1]
    dtype = gram.dtype
    valid = mask > 0
    both = valid[..., :, None] & valid[..., None, :]
    a = jnp.where(both, gram * corr.astype(dtype), 0.0)
    diag = jnp.diagonal(gram, axis1=-2, axis2=-1)
    trace = jnp.sum(jnp.where(valid, diag, 0.0), axis=-1)
    scale = 1.0 + trace
    sentinel = jnp.where(valid, 0.0, -scale[..., None])
    values, vectors = jnp.linalg.eigh(a + sentinel[..., :, None] * jnp.eye(H, dtype=dtype))
    mean_diag = trace / jnp.maximum(jnp.sum(valid, axis=-1), 1)
    return Spectra(vectors=vectors, values=values, valid=values > -0.5 * scale[..., None], mean_diag=mean_diag)


def spectral_covariance(spectra: Spectra, lam, sigma, noise_floor: float) -> jax.Array:
    """(..., H) eigenvalues of C_i = lambda A_i + sigma_eff^2 I on valid directions, 1 on masked
    ones; sigma_eff^2 = max(sigma^2, tau lambda mean_diag) as ``action_noise``."""
    tau = noise_floor_rel(spectra.values.dtype, noise_floor)
    noise = jnp.maximum(sigma**2, tau * lam * spectra.mean_diag)
    return jnp.where(spectra.valid, lam * spectra.values + noise[..., None], 1.0)


def projections(spectra: Spectra, residuals, weights, mask) -> jax.Array:
    """(..., H) Q_i^T u_i with u = W^{1/2} residuals on valid steps (0 on masked ones);
    ``residuals``, ``weights``, ``mask`` (..., H)."""
    valid = mask > 0
    u = jnp.sqrt(jnp.where(valid, jnp.maximum(weights, 0.0), 0.0)) * jnp.where(valid, residuals, 0.0)
    return jnp.einsum("...hj,...h->...j", spectra.vectors, u)


def spectral_value(lam, sigma, spectra: Spectra, qu, mask, noise_floor: float) -> jax.Array:
    """() 1/(2 N) sum_i [sum_j log c_ij + sum_j (Q_i^T u_i)_j^2 / c_ij], N the valid steps:
    the paper's objective (``ml_objective`` with ``likelihood = "paper"``), c_i the
    eigenvalues of C_i (:func:`spectral_covariance`), ``qu`` (..., H) from :func:`projections`."""
    c = spectral_covariance(spectra, lam, sigma, noise_floor)
    logdet = jnp.sum(jnp.where(spectra.valid, jnp.log(c), 0.0))
    quad = jnp.sum(qu**2 / c)
    return 0.5 * (logdet + quad) / jnp.maximum(jnp.sum((mask > 0).astype(c.dtype)), 1.0)


def whiten(spectra: Spectra, lam, sigma, y, noise_floor: float) -> jax.Array:
    """diag(c_i)^{-1/2} Q_i^T y_i (..., H, m): whitened sequences with sum_h z^T z = y^T C^{-1} y;
    ``y`` (..., H, m)."""
    c = spectral_covariance(spectra, lam, sigma, noise_floor)
    return jnp.einsum("...hj,...hd->...jd", spectra.vectors, y) / jnp.sqrt(c)[..., None]
