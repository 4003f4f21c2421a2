"""The temperature eta of the REPS reweighting (Eq. 11): KL(w_eta) = epsilon.

For fixed value weights the dual is convex in eta and minimal where the KL of the
weights w_i ∝ exp(delta_i / eta) from uniform equals the bound (or at an eta bound);
:func:`log_eta_for_kl` finds that root by bisection, :func:`log_eta_newton` by
safeguarded Newton steps from a nearby start (the line search of
:func:`gexplore.reps.dual.newton_dual`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def masked_log_mean_exp(a: jax.Array, mask: jax.Array) -> jax.Array:
    """log( sum_i m_i exp(a_i) / sum_i m_i ) with a finite shift; (n,), (n,) -> ().

    Masked entries contribute nothing, also to the gradient; -inf if no entry is valid.
    """
    valid = mask > 0
    a = jnp.where(valid, a, -jnp.inf)
    shift = jax.lax.stop_gradient(jnp.max(a))
    shift = jnp.where(jnp.isfinite(shift), shift, 0.0)
    total = jnp.sum(jnp.where(valid, jnp.exp(a - shift), 0.0))
    return shift + jnp.log(total) - jnp.log(jnp.sum(mask))


def reweighting_kl(delta, mask, log_eta):
    """KL of w ∝ exp(delta / eta) from uniform over the valid samples (Eq. 9).

    delta, mask: (n,) (mask 1 for a valid sample); log_eta: () -> ().
    """
    a = jnp.where(mask > 0, delta / jnp.exp(log_eta), -jnp.inf)
    log_w = jnp.where(mask > 0, a - masked_log_mean_exp(a, mask), 0.0)
    return jnp.sum(jnp.where(mask > 0, jnp.exp(log_w) * log_w, 0.0)) / jnp.maximum(jnp.sum(mask), 1.0)


def log_eta_for_kl(delta, mask, epsilon, low, high, steps: int = 60):
    """The exact minimiser over log eta of the dual for fixed v: KL(eta) = eps by bisection.

    KL(eta) falls monotonically from its eta -> 0 value to 0, so bisection on
    [low, high] finds the root, or the bound when eps lies outside the attainable
    range. 60 halvings of an interval of width ~18 reach float64 resolution.
    Also the final eta of every dual (gexplore.reps.dual.solved_dual).

    delta, mask: (n,); epsilon, low, high: () (low, high bound log eta) -> ().
    """

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        too_peaked = reweighting_kl(delta, mask, mid) > epsilon
        return jnp.where(too_peaked, mid, lo), jnp.where(too_peaked, hi, mid)

    lo, hi = jax.lax.fori_loop(0, steps, body, (low, high))
    return 0.5 * (lo + hi)


_MAX_MOVE = 2.0   # the longest step of log_eta_newton in log eta


def log_eta_newton(delta, mask, epsilon, low, high, start, steps: int = 5):
    """log eta with KL(eta) = eps by safeguarded Newton steps from ``start``: (log eta, last step).

    The root that :func:`log_eta_for_kl` brackets, found from a nearby start. With
    t = log eta, u_i = delta_i / eta and p the normalised weights, KL(t) = E_p[u] -
    log mean_i exp(u_i) falls monotonically with dKL/dt = -Var_p(u); each step is a
    Newton step on log KL(t) - log eps (nearly linear in t where KL is small, where KL
    itself is not), inside the bracket [low, high] that the signs of KL - eps narrow.
    A step that leaves the bracket goes to its unevaluated end (a bound) or else to its
    midpoint. ``steps`` evaluations of KL and Var_p(u) over the n samples, against
    40-60 KL evaluations for the bisection; from a start within ~1 of the root in log
    eta, 4-5 steps reach float32 resolution.

    delta, mask: (n,); epsilon, low, high, start: () (low, high bound log eta).
    Returns (log eta (), |the last step| () in log eta: the distance still moved by the
    last evaluation, ~0 once converged).
    """
    valid = mask > 0
    count = jnp.maximum(jnp.sum(mask), 1.0)
    top = jnp.max(jnp.where(valid, delta, -jnp.inf))
    centred = jnp.where(valid, delta - jnp.where(jnp.isfinite(top), top, 0.0), 0.0)
    log_eps = jnp.log(epsilon)

    def body(_, carry):
        t, lo, hi, lo_seen, hi_seen, _ = carry
        # centred <= 0 with max 0, so a's largest entry is 0 and exp(a) needs no shift:
        # one exp per sample gives both the normaliser and the weights
        a = jnp.where(valid, centred * jnp.exp(-t), 0.0)
        e = jnp.where(valid, jnp.exp(a), 0.0)
        total = jnp.sum(e)
        p = e / total
        log_w = jnp.where(valid, a - jnp.log(total / count), 0.0)
        kl = jnp.sum(p * log_w)
        var = p @ (a - p @ a) ** 2
        peaked = kl > epsilon                    # the root lies above t
        lo, lo_seen = jnp.where(peaked, t, lo), lo_seen | peaked
        hi, hi_seen = jnp.where(peaked, hi, t), hi_seen | ~peaked
        newton = t + jnp.clip((jnp.log(kl) - log_eps) * kl / var, -_MAX_MOVE, _MAX_MOVE)
        inside = jnp.isfinite(newton) & (newton >= lo) & (newton <= hi)
        mid = 0.5 * (lo + hi)
        out = jnp.where(peaked, jnp.where(hi_seen, mid, hi), jnp.where(lo_seen, mid, lo))
        nxt = jnp.where(inside, newton, out)
        return nxt, lo, hi, lo_seen, hi_seen, jnp.abs(nxt - t)

    start = jnp.clip(start, low, high)
    false = jnp.zeros((), bool)
    init = (start, low, high, false, false, jnp.zeros((), start.dtype))
    t, _, _, _, _, last = jax.lax.fori_loop(0, steps, body, init)
    return t, last
