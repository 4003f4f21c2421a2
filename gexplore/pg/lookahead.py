"""The return after one update as a function of the coherence, and its beta-gradient.

The sweep rewards learning speed, S(beta) = (1/K) sum_k J(mu_k(beta), beta), and beta
enters it through the quality of every update mu_{k+1} = mu_k + alpha g_beta(mu_k). The
one-step look-ahead objective (``pg.beta_objective = "lookahead"``) is::

    L(beta) = E[ J(mu + alpha g_beta, beta) ],
    dL/dbeta = E[ grad_mu J(mu') . alpha dg_beta/dbeta + dJ/dbeta (mu', beta) ],   mu' = mu + alpha g_beta,

with g_beta the policy gradient of Sec. 2.1 (:func:`gexplore.pg.scores.gradient_from_scores`
of the process's prefix scores) from E episodes at (mu, beta); with
``pg.gradient_scale = "return_std"`` the step is alpha g_beta / sigma_R (the fixed-beta
learner's), sigma_R the spread of the same episodes' returns, and g_beta / sigma_R
takes g_beta's place in L. Both expectations are taken
by the reparametrised path: an episode's parameters are theta_t = mu + L z_t(beta, eps)
from fixed standard normals eps (:func:`gexplore.processes.chain.chain_driver`), its
initial state is fixed by its key, so with the env step differentiable the whole map
beta -> episodes -> scores -> g_beta -> mu' -> a second batch of E episodes at (mu', beta)
-> their mean return is a differentiable function of beta for fixed random numbers, and
its ``jax.grad`` is an unbiased estimate of dL/dbeta (docs/BEYOND.md, section 7). The
first batch is the iteration's own (its g_beta is the mu step); the second is the extra
cost, E more episodes per iteration, and the reverse pass through both.

The scores see each step's features s_t and actions a_t divided by c_t = max_i |s_ti|
(:func:`unit_features`), a constant of the differentiation: the prefix likelihood of
exact observations a_t = s_t^T theta_t conditions on the same events at any positive
scale per step, so the mu-scores (e_t / S_t) s_t^T M_t, with e_t and S_t scaling as c_t
and c_t^2, are unchanged, and so are their derivatives. Where a learned policy drives the
point mass to the origin, s_t falls to 1e-15 and below, S_t to 1e-30, and the reverse
pass through e_t / S_t overflows float32 without this.

Shapes: P parameters, E episodes, T steps; beta () or (P,) (per parameter).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from gexplore.core.rollout import Rollouts
from gexplore.pg.fused import sample_episodes
from gexplore.pg.learner import scaled_gradient
from gexplore.pg.scores import gradient_from_scores


class Batch(NamedTuple):
    """One iteration's batch: ``episodes`` (leaves (E, T, ...)), ``grad`` (P,) the policy
    gradient g_beta, ``step`` (P,) the direction of the mu step (g_beta, or g_beta /
    sigma_R with ``pg.gradient_scale = "return_std"``,
    :func:`gexplore.pg.learner.scaled_gradient`), ``floor`` () the fraction of floored
    Kalman innovations, ``value`` () the mean episode return."""

    episodes: Rollouts
    grad: jax.Array
    step: jax.Array
    floor: jax.Array
    value: jax.Array


def unit_features(episodes: Rollouts) -> Rollouts:
    """``episodes`` with features (E, T, F) and actions (E, T, A) of each step divided by
    c_t = max_i |s_ti| (1 where that is below the dtype's smallest normal float), c_t held
    constant under differentiation (``jax.lax.stop_gradient``); the action-form prefix
    scores of the result equal those of ``episodes`` (module docstring)."""
    top = jnp.max(jnp.abs(episodes.features), axis=-1, keepdims=True)
    scale = jax.lax.stop_gradient(jnp.where(top >= jnp.finfo(top.dtype).tiny, 1.0 / top, 1.0))
    return episodes._replace(features=episodes.features * scale, actions=episodes.actions * scale)


def batch_gradient(env, policy, process, cov, scale_tril, precision, horizon: int, num: int, pg) -> Callable:
    """``f(beta, mean, key) -> Batch``: ``num`` episodes of ``horizon`` steps at (mean (P,),
    beta) drawn from ``key`` (:func:`gexplore.pg.fused.sample_episodes`, the driven path of
    ``process``) and their policy gradient from ``process.scores`` (``pg.estimator``,
    ``pg.beta_switch``), on :func:`unit_features`; differentiable in beta and mean where
    the env step is."""

    def f(beta, mean, key) -> Batch:
        episodes = sample_episodes(env, key, policy, beta, mean, scale_tril, horizon, num, process)
        scores, floor = process.scores(unit_features(episodes), mean, cov, beta, pg.estimator, pg.beta_switch,
                                       precision, None)
        grad = gradient_from_scores(scores, episodes.rewards)
        step, _ = scaled_gradient(grad, episodes.rewards, pg)
        return Batch(episodes, grad, step, floor, jnp.mean(jnp.sum(episodes.rewards, axis=-1)))

    return f


def finite_or_zero(grad: jax.Array) -> jax.Array:
    """``grad`` where all its entries are finite, else zeros (the learner's skipped step)."""
    return jnp.where(jnp.all(jnp.isfinite(grad)), grad, 0.0)


def lookahead_value(batch: Callable) -> Callable:
    """``L_hat(beta, mean, alpha, key, next_key) -> (value, Batch)``: the mean return of
    the batch from ``next_key`` at (mean + alpha step_beta, beta), step_beta the mu step's
    direction (``Batch.step``: g_beta, or g_beta / sigma_R, sigma_R differentiated with
    the rest) of the batch from ``key`` at (mean, beta) (skipped if not finite); the Batch from ``key``
    rides along. ``batch`` is :func:`batch_gradient`'s function. For fixed keys a
    differentiable function of beta whose gradient has mean dL/dbeta."""

    def value(beta, mean, alpha, key, next_key):
        now = batch(beta, mean, key)
        after = mean + alpha * finite_or_zero(now.step)
        return batch(beta, after, next_key).value, now

    return value


def lookahead_gradient(batch: Callable) -> Callable:
    """``(beta, mean, alpha, key, next_key) -> (dL_hat/dbeta (shape of beta), Batch from key)``:
    ``jax.grad`` of :func:`lookahead_value` with respect to beta."""
    grad = jax.grad(lookahead_value(batch), has_aux=True)

    def f(beta, mean, alpha, key, next_key):
        return grad(beta, mean, alpha, key, next_key)

    return f
