"""The look-ahead's beta-gradient without extra rollouts: a hypergradient.

With mu_{k+1} = mu_k + alpha g_k(beta) (Sec. 2.1's update), the derivative of the return
after update k (:mod:`gexplore.pg.lookahead`) is::

    dL_k/dbeta = grad_mu J(mu_{k+1}) . alpha dg_k/dbeta + dJ/dbeta (mu_{k+1}, beta).

Iteration k+1's own episodes estimate both terms at mu_{k+1}: grad_mu J by its policy
gradient g_{k+1}, dJ/dbeta by the pathwise derivative of its mean return. dg_k/dbeta is
kept from iteration k, computed by one forward-mode pass (``jax.jacfwd``) through the
chain's reparametrised path, the rollout and the scores on iteration k's random
numbers (the chain's normals do not depend on beta). So::

    h_{k+1} = alpha g_{k+1} . dg_k/dbeta + dR_{k+1}/dbeta,

``pg.beta_objective = "hypergradient"``, one iteration late but with no episodes beyond
the iteration's own. With independent batches at iterations k and k+1 and beta held
fixed its mean is dL_k/dbeta, the look-ahead's. With ``pg.gradient_scale = "return_std"``
the step is alpha g_k / sigma_R,k and its derivative d(g_k / sigma_R,k)/dbeta takes the
place of dg_k/dbeta (g_{k+1} stays the unscaled estimate of grad_mu J). Shapes: P parameters, beta () or (P,);
tangents dg/dbeta (P,) + beta's shape.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp


def gradient_and_tangents(batch: Callable) -> Callable:
    """``f(beta, mean, key) -> (Batch, dstep/dbeta (P,) + beta.shape, d value/dbeta (beta.shape))``
    for ``batch`` of :func:`gexplore.pg.lookahead.batch_gradient`: the batch, the
    derivative of its mu step's direction (``Batch.step``: g, or g / sigma_R with
    ``pg.gradient_scale = "return_std"``) and of its mean return with respect to beta at
    fixed random numbers (forward mode)."""

    def outputs(beta, mean, key):
        b = batch(beta, mean, key)
        return (b.step, b.value), b

    jac = jax.jacfwd(outputs, has_aux=True)

    def f(beta, mean, key):
        (dgrad, dvalue), b = jac(beta, mean, key)
        return b, dgrad, dvalue

    return f


def hypergradient(grad_now: jax.Array, dvalue_now: jax.Array, previous_tangent: jax.Array, alpha) -> jax.Array:
    """h = alpha g_now . dg_prev/dbeta + dR_now/dbeta (beta's shape).

    ``grad_now`` (P,) g_{k+1}, the policy gradient (an estimate of grad_mu J, never
    scaled); ``dvalue_now`` (beta's shape) the pathwise dR_{k+1}/dbeta;
    ``previous_tangent`` (P,) + beta's shape, the derivative of the step direction of
    the update that led to mu_{k+1} (dg_k/dbeta, or d(g_k / sigma_R)/dbeta with
    ``pg.gradient_scale = "return_std"``; zeros where there was none); ``alpha`` () that
    update's step size."""
    return alpha * jnp.tensordot(grad_now, previous_tangent, axes=1) + dvalue_now
