"""The policy gradient with the coherence learned jointly with the mean (``pg.learn_beta``).

beta = beta_min + (1 - beta_min) sigmoid(u) (:mod:`gexplore.processes.diagonal_chain`) and u are
updated together with mu from the same episodes, by the likelihood-ratio gradient of
the same exact likelihood, with the same per-step baseline b_t (Sec. 2.1)::

    grad_mu J ~ mean_e sum_j g_ej R_ej,   grad_u J ~ dbeta/du * mean_e sum_j h_ej R_ej,

g and h the increments of the prefix scores with respect to mu and beta
(:func:`gexplore.processes.diagonal_chain.episode_scores`: the action likelihood through its Kalman
form, or the parameter path with ``estimator = "parameter"`` or below ``beta_switch``).
Each is applied by its own optax SGD step (ascent): mu with ``alpha``, u with
``beta_alpha``, both traced grid axes. With ``pg.beta_per_parameter`` beta and u are
(d,) and the chain is :data:`gexplore.processes.diagonal_chain.DIAGONAL_CHAIN`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gexplore.processes import diagonal_chain as co
from gexplore.pg import learner as _pg
from gexplore.core.experiment import Experiment, at_full_precision
from gexplore.processes.chain import CHAIN


class LearnedBetaState(NamedTuple):
    """Carry of one trial: ``mean`` mu (d,), ``logit`` u (() or (d,)), their optax
    states, ``moved`` (shape of u, bool: the initial beta was moved, see
    ``pg.beta_init_margin``) and the trial's PRNG key."""

    mean: jax.Array
    logit: jax.Array
    opt_state: optax.OptState
    beta_opt_state: optax.OptState
    moved: jax.Array
    key: jax.Array


def init_state(key: jax.Array, mean: jax.Array, beta0, alpha, beta_alpha, pg) -> LearnedBetaState:
    """The carry of a trial starting at ``mean`` (d,) and the initial coherence ``beta0`` ()."""
    shape = mean.shape if pg.beta_per_parameter else ()
    beta0 = jnp.broadcast_to(jnp.asarray(beta0, mean.dtype), shape)
    logit, moved = co.logit_from_beta(beta0, pg.beta_min, pg.beta_init_margin)
    return LearnedBetaState(
        mean=mean, logit=logit, opt_state=_pg.optimizer(jnp.asarray(alpha, mean.dtype)).init(mean),
        beta_opt_state=_pg.optimizer(jnp.asarray(beta_alpha, mean.dtype)).init(logit), moved=moved, key=key)


def make_experiment(cfg, env, cov: jax.Array, dtype, policy=None) -> Experiment:
    """One trial of the learner as an :class:`Experiment` with axes (beta, alpha, beta_alpha).

    ``cov`` Sigma_theta (P, P), a concrete array; ``policy`` the
    :class:`~gexplore.core.policies.LinearPolicy` (default :func:`gexplore.pg.linear_policy`). Metrics per iteration: those of
    :func:`gexplore.pg.update`, ``learned_beta`` (the beta in force for the
    iteration's episodes: () or, per parameter, (d,)), ``beta_grad_norm`` (norm of
    the gradient with respect to u) and ``beta_init_moved`` (0/1; the same in every
    iteration). A non-finite gradient of mu or of u skips that step, and
    ``health_nonfinite_grad`` is 1.0 if either was skipped.
    """
    pg = cfg.pg
    policy = _pg.linear_policy(env) if policy is None else policy
    d = cov.shape[0]
    scale_tril_np = np.linalg.cholesky(np.asarray(cov, np.float64))
    scale_tril = jnp.asarray(scale_tril_np, dtype)
    whitening = jnp.asarray(np.linalg.inv(scale_tril_np), dtype)
    process = co.DIAGONAL_CHAIN if pg.beta_per_parameter else CHAIN

    def init(key, hyper):
        return init_state(key, jnp.full((d,), pg.mean_init, dtype), hyper["beta"], hyper["alpha"],
                          hyper["beta_alpha"], pg)

    def iteration(state: LearnedBetaState, hyper):
        beta = co.beta_from_logit(state.logit, pg.beta_min)
        key, sample_key = jax.random.split(state.key)
        episodes = _pg.sample_episodes(env, sample_key, policy, beta, state.mean, scale_tril, cfg.horizon,
                                       cfg.episodes, process)
        g, h, floor = jax.vmap(lambda ep: co.episode_scores(ep, state.mean, scale_tril, whitening, beta,
                                                            pg.estimator, pg.beta_switch))(episodes)
        grad_mu = _pg.gradient_from_scores(g, episodes.rewards)
        grad_u = _pg.gradient_from_scores(h, episodes.rewards).reshape(state.logit.shape)
        grad_u = grad_u * co.dbeta_dlogit(state.logit, pg.beta_min)
        used = (pg.estimator == "parameter") | (jnp.min(beta) < pg.beta_switch)
        inner, metrics = _pg.update(_pg.PGState(state.mean, state.opt_state, key), key, episodes, grad_mu,
                                    hyper["alpha"], used_parameter=used, innovation_floor=jnp.mean(floor))
        finite = jnp.all(jnp.isfinite(grad_u))
        step = jnp.where(finite, grad_u, 0.0)
        updates, beta_opt_state = _pg.optimizer(hyper["beta_alpha"]).update(-step, state.beta_opt_state,
                                                                              state.logit)
        metrics.update(
            learned_beta=beta,
            beta_grad_norm=jnp.linalg.norm(jnp.where(jnp.isfinite(grad_u), grad_u, 0.0)),
            beta_init_moved=jnp.any(state.moved).astype(dtype),
            health_nonfinite_grad=jnp.maximum(metrics["health_nonfinite_grad"], 1.0 - finite.astype(dtype)),
        )
        new = LearnedBetaState(mean=inner.mean, logit=optax.apply_updates(state.logit, updates),
                               opt_state=inner.opt_state, beta_opt_state=beta_opt_state, moved=state.moved,
                               key=key)
        return new, metrics

    return at_full_precision(Experiment(axes=("beta", "alpha", "beta_alpha"), init=init, iteration=iteration,
                      num_iterations=cfg.iterations, coords={"beta_alpha": tuple(pg.beta_alpha)}))
