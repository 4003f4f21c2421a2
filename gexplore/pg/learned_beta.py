"""The policy gradient with the coherence learned jointly with the mean (``pg.learn_beta``).

mu takes the fixed-beta learner's step (Sec. 2.1, :func:`gexplore.pg.update`) from the
iteration's episodes: alpha g, or alpha g / sigma_R with ``pg.gradient_scale =
"return_std"`` (:func:`gexplore.pg.learner.scaled_gradient`; the look-ahead and the
hypergradient differentiate that step). beta is stepped by Adam (``beta_alpha`` its step size, a traced
grid axis) on beta itself, projected on [beta_min, 1] after each step
(``optax.projections.projection_box``), so a beta at either end moves as freely as one
inside (metric ``health_beta_projected``: the projection acted). What beta ascends is
``pg.beta_objective``:

* ``"return"``: dJ/dbeta at fixed mu by the likelihood-ratio estimate of the same exact
  likelihood, with the same per-step baseline b_t::

      dJ/dbeta ~ mean_e sum_j h_ej R_ej,

  h the increments of the prefix scores with respect to beta
  (:func:`gexplore.processes.diagonal_chain.episode_scores`: the action likelihood through
  its Kalman form, or the parameter path with ``estimator = "parameter"`` or below
  ``beta_switch``). Any env.
* ``"lookahead"``: dL/dbeta, L(beta) = E[J(mu + alpha g_beta, beta)] the return after
  this iteration's update, by autodiff through the chain's path, the rollout, the scores
  and the update, with E extra episodes at the updated mean (:mod:`gexplore.pg.lookahead`).
* ``"hypergradient"``: the same derivative for the previous update from this iteration's
  episodes, alpha g_k . dg_{k-1}/dbeta + dR_k/dbeta, dg/dbeta by forward mode; no
  extra episodes, no step at the first iteration (:mod:`gexplore.pg.hypergradient`).

The last two differentiate the env's step: a task that steps MuJoCo MJX (contacts) or
an env whose ``differentiable`` attribute is False is refused with a ConfigError naming
``pg.beta_objective`` (:func:`check_differentiable`); no score-function fallback. With
``pg.beta_per_parameter`` beta is (d,) and the chain is
:data:`gexplore.processes.diagonal_chain.DIAGONAL_CHAIN`. ``pg.eval_episodes`` adds the
fixed-beta learner's evaluation of the mean policy (:mod:`gexplore.pg.evaluation`);
``pg.obs_norm`` is refused by the config's validation: the look-ahead and the
hypergradient differentiate a policy built once with the experiment.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gexplore import registry
from gexplore.errors import ConfigError
from gexplore.processes import diagonal_chain as co
from gexplore.pg import learner as _pg
from gexplore.pg.evaluation import evaluate
from gexplore.pg.hypergradient import gradient_and_tangents, hypergradient
from gexplore.pg.lookahead import batch_gradient, lookahead_gradient
from gexplore.core.experiment import Experiment, at_full_precision
from gexplore.processes.chain import CHAIN

DIFFERENTIATED = ("lookahead", "hypergradient")   # the objectives that differentiate the env's step


class LearnedBetaState(NamedTuple):
    """Carry of one trial: ``mean`` mu (d,), ``beta`` (() or (d,)), their optax states,
    ``moved`` (shape of beta, bool: the initial beta was below beta_min and starts
    there), ``tangent`` (d,) + beta's shape: dg/dbeta of the last applied mu step
    (``"hypergradient"``; zeros otherwise and before the first step), ``has_tangent``
    () bool, and the trial's PRNG key."""

    mean: jax.Array
    beta: jax.Array
    opt_state: optax.OptState
    beta_opt_state: optax.OptState
    moved: jax.Array
    tangent: jax.Array
    has_tangent: jax.Array
    key: jax.Array


def beta_optimizer(beta_alpha):
    """optax Adam with the step size ``beta_alpha`` injected (traced); ascent: updates from -grad."""
    return optax.inject_hyperparams(optax.adam)(learning_rate=beta_alpha)


def project(beta: jax.Array, beta_min: float) -> jax.Array:
    """beta projected on [beta_min, 1] (the projected step's projection)."""
    return optax.projections.projection_box(beta, beta_min, 1.0)


def init_state(key: jax.Array, mean: jax.Array, beta0, alpha, beta_alpha, pg) -> LearnedBetaState:
    """The carry of a trial starting at ``mean`` (d,) and the initial coherence ``beta0`` ()."""
    shape = mean.shape if pg.beta_per_parameter else ()
    beta0 = jnp.broadcast_to(jnp.asarray(beta0, mean.dtype), shape)
    beta = project(beta0, pg.beta_min)
    return LearnedBetaState(
        mean=mean, beta=beta, opt_state=_pg.optimizer(jnp.asarray(alpha, mean.dtype)).init(mean),
        beta_opt_state=beta_optimizer(jnp.asarray(beta_alpha, mean.dtype)).init(beta), moved=beta != beta0,
        tangent=jnp.zeros(mean.shape + shape, mean.dtype), has_tangent=jnp.zeros((), bool), key=key)


def beta_step(beta: jax.Array, grad: jax.Array, opt_state, beta_alpha, beta_min: float, apply):
    """(beta, opt_state, projected () bool): one projected Adam ascent step along ``grad``
    (beta's shape), or beta and the state unchanged where ``apply`` () is False."""
    updates, new_state = beta_optimizer(beta_alpha).update(-grad, opt_state, beta)
    free = optax.apply_updates(beta, updates)
    new = project(free, beta_min)
    keep = lambda a, b: jnp.where(apply, a, b)
    return (keep(new, beta), jax.tree.map(keep, new_state, opt_state),
            apply & jnp.any(new != free))


def check_differentiable(cfg, env) -> None:
    """Raises a ConfigError naming ``pg.beta_objective`` where it differentiates the env's
    step (:data:`DIFFERENTIATED`) and the env's step is not differentiable: the task steps
    MuJoCo MJX (:func:`gexplore.registry.uses_mjx`; contacts) or the env says so
    (``differentiable = False``)."""
    objective = cfg.pg.beta_objective
    if objective not in DIFFERENTIATED:
        return
    if registry.uses_mjx(cfg) or getattr(env, "differentiable", True) is False:
        raise ConfigError(f"pg.beta_objective = {objective!r} differentiates the env's step, and the step of task "
                          f"{cfg.task!r} is not differentiable (MuJoCo MJX or differentiable = False); "
                          f"use pg.beta_objective = 'return'")


def make_experiment(cfg, env, cov: jax.Array, dtype, policy=None) -> Experiment:
    """One trial of the learner as an :class:`Experiment` with axes (beta, alpha, beta_alpha).

    ``cov`` Sigma_theta (P, P), a concrete array; ``policy`` the
    :class:`~gexplore.core.policies.LinearPolicy` (default :func:`gexplore.pg.linear_policy`). Metrics per iteration: those of
    :func:`gexplore.pg.update`, ``learned_beta`` (the beta in force for the
    iteration's episodes: () or, per parameter, (d,)), ``beta_grad_norm`` (norm of
    the gradient with respect to beta), ``beta_init_moved`` (0/1; the same in every
    iteration) and ``health_beta_projected`` (0/1: the projection on [beta_min, 1]
    acted on this iteration's beta step). A non-finite gradient of mu or of beta skips
    that step, and ``health_nonfinite_grad`` is 1.0 if either was skipped. With
    ``pg.eval_episodes`` > 0 also ``eval_reward`` and ``eval_return``, those of as many
    episodes of the mean policy theta_t = mu before the update (no noise; keys from
    :func:`gexplore.core.rollout.evaluation_key` of the iteration's sampling key).
    """
    pg = cfg.pg
    check_differentiable(cfg, env)
    policy = _pg.linear_policy(env) if policy is None else policy
    d = cov.shape[0]
    cov_np = np.asarray(cov, np.float64)
    scale_tril_np = np.linalg.cholesky(cov_np)
    scale_tril = jnp.asarray(scale_tril_np, dtype)
    whitening = jnp.asarray(np.linalg.inv(scale_tril_np), dtype)
    precision = jnp.asarray(np.linalg.inv(cov_np), dtype)
    process = co.DIAGONAL_CHAIN if pg.beta_per_parameter else CHAIN
    batch = batch_gradient(env, policy, process, jnp.asarray(cov_np, dtype), scale_tril, precision, cfg.horizon,
                           cfg.episodes, pg)
    look = lookahead_gradient(batch)
    tangents = gradient_and_tangents(batch)

    def init(key, hyper):
        return init_state(key, jnp.full((d,), pg.mean_init, dtype), hyper["beta"], hyper["alpha"],
                          hyper["beta_alpha"], pg)

    def return_gradient(state, sample_key):
        episodes = _pg.sample_episodes(env, sample_key, policy, state.beta, state.mean, scale_tril, cfg.horizon,
                                       cfg.episodes, process)
        g, h, floor = jax.vmap(lambda ep: co.episode_scores(ep, state.mean, scale_tril, whitening, state.beta,
                                                            pg.estimator, pg.beta_switch))(episodes)
        grad_beta = _pg.gradient_from_scores(h, episodes.rewards).reshape(state.beta.shape)
        return episodes, _pg.gradient_from_scores(g, episodes.rewards), jnp.mean(floor), grad_beta

    def iteration(state: LearnedBetaState, hyper):
        beta, alpha = state.beta, hyper["alpha"]
        key, sample_key = jax.random.split(state.key)
        tangent, has_tangent, apply = state.tangent, state.has_tangent, jnp.ones((), bool)
        if pg.beta_objective == "return":
            episodes, grad_mu, floor, grad_beta = return_gradient(state, sample_key)
        elif pg.beta_objective == "lookahead":
            grad_beta, now = look(beta, state.mean, alpha, sample_key, jax.random.fold_in(sample_key, 1))
            episodes, grad_mu, floor = now.episodes, now.grad, now.floor
        else:
            now, dgrad, dvalue = tangents(beta, state.mean, sample_key)
            episodes, grad_mu, floor = now.episodes, now.grad, now.floor
            grad_beta = hypergradient(grad_mu, dvalue, state.tangent, alpha)
            apply = state.has_tangent
            has_tangent = jnp.all(jnp.isfinite(grad_mu)) & jnp.all(jnp.isfinite(dgrad))
            tangent = jnp.where(has_tangent, dgrad, 0.0)
        used = (pg.estimator == "parameter") | (jnp.min(beta) < pg.beta_switch)
        step, floored = _pg.scaled_gradient(grad_mu, episodes.rewards, pg)
        inner, metrics = _pg.update(_pg.PGState(state.mean, state.opt_state, key), key, episodes, step, alpha,
                                    used_parameter=used, innovation_floor=floor)
        if floored is not None:
            metrics["health_return_std_floor"] = floored
        finite = jnp.all(jnp.isfinite(grad_beta))
        new_beta, beta_opt_state, projected = beta_step(beta, jnp.where(finite, grad_beta, 0.0),
                                                        state.beta_opt_state, hyper["beta_alpha"], pg.beta_min,
                                                        apply & finite)
        metrics.update(
            learned_beta=beta,
            beta_grad_norm=jnp.linalg.norm(jnp.where(jnp.isfinite(grad_beta), grad_beta, 0.0)),
            beta_init_moved=jnp.any(state.moved).astype(dtype),
            health_beta_projected=projected.astype(dtype),
            health_nonfinite_grad=jnp.maximum(metrics["health_nonfinite_grad"], 1.0 - finite.astype(dtype)),
        )
        if pg.eval_episodes:
            metrics.update(evaluate(env, sample_key, policy, state.mean, cfg.horizon, pg.eval_episodes))
        new = LearnedBetaState(mean=inner.mean, beta=new_beta, opt_state=inner.opt_state,
                               beta_opt_state=beta_opt_state, moved=state.moved, tangent=tangent,
                               has_tangent=has_tangent, key=key)
        return new, metrics

    return at_full_precision(Experiment(axes=("beta", "alpha", "beta_alpha"), init=init, iteration=iteration,
                      num_iterations=cfg.iterations, coords={"beta_alpha": tuple(pg.beta_alpha)}))
