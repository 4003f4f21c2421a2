"""Generalized advantage estimation and PPO's clipped loss.

GAE (Schulman et al. 2016, Eq. 16), over a fixed horizon T with an end mask:
delta_t = r_t + gamma (1 - d_t) V(s_{t+1}) - V(s_t), A_t = delta_t + gamma lambda
(1 - d_t) A_{t+1}, A_T = 0, d_t = 1 at the step that ended the episode (no bootstrap
from a failure), V(s_T) bootstrapped at the horizon (a time limit, not an end).
Targets of the value: R_t = A_t + V(s_t).

Two variants, as brax's PPO computes them (``ppo.time_limit``, ``ppo.advantage``):

* a truncated step u_t = 1 (the last step of an episode that reached the horizon
  alive, ``time_limit = "drop"``) has delta_t = 0 and cuts the recursion there, so its
  advantage is 0 and its target its own value, and V(s_T) is never used;
* ``advantage = "vtrace"``: the policy's advantage is r_t + gamma (1 - d_t) R_{t+1} -
  V(s_t) = delta_t + gamma (1 - d_t) A_{t+1} (IMPALA's policy-gradient advantage,
  Espeholt et al. 2018, on-policy), the targets R_t unchanged.

Clipped surrogate (Schulman et al. 2017, Eq. 7), with r_t = exp(log pi(a_t | .) -
log pi_old(a_t | .)) the ratio of the densities of :mod:`gexplore.ppo.likelihood`:
L = -E[min(r_t A_t, clip(r_t, 1 - eps, 1 + eps) A_t)] + c_V E[(V(s_t) - R_t)^2 / 2]
- c_H E[H_t], the expectations over the live steps (mask 1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gexplore.ppo.config import ADVANTAGES

__all__ = ["gae", "masked_mean", "clipped_surrogate"]


def gae(rewards: jax.Array, values: jax.Array, last_value: jax.Array, ended: jax.Array, discount: float,
        lam: float, truncated: jax.Array | None = None,
        advantage: str = "gae") -> tuple[jax.Array, jax.Array]:
    """(advantages (T,), value targets (T,)) of one episode: ``rewards``, ``values``
    V(s_t), ``ended`` d_t, ``truncated`` u_t (T,; None: no step is dropped);
    ``last_value`` V(s_T) (); ``advantage`` one of :data:`ADVANTAGES`."""
    if advantage not in ADVANTAGES:
        raise ValueError(f"advantage must be one of {ADVANTAGES}, got {advantage!r}")
    next_values = jnp.concatenate([values[1:], last_value[None]])
    keep = 1.0 - ended
    cut = jnp.ones_like(values) if truncated is None else 1.0 - truncated
    deltas = (rewards + discount * keep * next_values - values) * cut

    def back(adv, x):
        delta, k = x
        adv = delta + discount * lam * k * adv
        return adv, adv

    _, adv = jax.lax.scan(back, jnp.zeros((), values.dtype), (deltas, keep * cut), reverse=True)
    targets = adv + values
    if advantage == "vtrace":
        adv = (deltas + discount * keep * jnp.concatenate([adv[1:], jnp.zeros((1,), adv.dtype)])) * cut
    return adv, targets


def masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean of ``x`` over the entries where ``mask`` is 1 (0 for an empty mask)."""
    return jnp.sum(jnp.where(mask > 0, x, 0.0)) / jnp.maximum(jnp.sum(mask), 1.0)


def clipped_surrogate(log_ratio: jax.Array, advantages: jax.Array, mask: jax.Array, clip: float):
    """(-E[min(r A, clip(r) A)], clip fraction, approximate KL E[(r - 1) - log r])
    over the live steps; all arrays the same shape."""
    ratio = jnp.exp(log_ratio)
    unclipped = ratio * advantages
    clipped = jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * advantages
    loss = -masked_mean(jnp.minimum(unclipped, clipped), mask)
    clip_frac = masked_mean((jnp.abs(ratio - 1.0) > clip).astype(log_ratio.dtype), mask)
    approx_kl = masked_mean((ratio - 1.0) - log_ratio, mask)
    return loss, clip_frac, approx_kl
