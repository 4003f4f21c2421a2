"""PPO (Schulman et al. 2017) on any brax ``Env``, with the exploration of
:mod:`gexplore.ppo.exploration`, as an :class:`~gexplore.core.experiment.Experiment`.

One trial is a pure function of its key and its hyper-parameters (beta, the learning
rate alpha); the sweep vmaps it over the grid beta x alpha x trial and scans
:func:`make_experiment`'s ``iteration`` over the iterations, so a whole grid is one
XLA program. One iteration:

1. ``episodes`` envs each run one episode of ``horizon`` steps from a reset, under the
   current policy a_t = mu_w(s_t) + noise_t (the one rollout of
   :func:`gexplore.core.rollout.rollout`, the noise's path generated in its time loop).
   An env of brax's or Playground's registry ends where it reports ``done`` (it is
   absorbing from there, :class:`gexplore.registry.Absorbing`); steps after the end are
   masked out of every loss, and their observations and actions are zeroed first, so
   that a non-finite state an episode ended in (Playground ends an episode whose
   physics state became NaN) reaches no loss, advantage or observation statistic.
2. The critic's values V(s_t), GAE advantages and targets (:mod:`gexplore.ppo.loss`;
   ``ppo.advantage``, ``ppo.time_limit``) and the behaviour policy's log-densities
   log pi_old(a_t | .) (:mod:`gexplore.ppo.likelihood`). With ``ppo.advantage_timing =
   "minibatch"`` the advantages and targets are computed anew at each minibatch step
   from the current critic instead.
3. ``ppo.epochs`` passes over the episodes in ``ppo.minibatches`` minibatches of whole
   episodes (so the exact density sees every episode from its first step): the clipped
   loss, its gradient clipped to ``ppo.max_grad_norm`` and one Adam step of size alpha
   (``optax.inject_hyperparams``, so alpha is a traced grid axis). A minibatch whose
   gradient is not finite is not applied (counted: ``health_nonfinite_grad``).
4. The running observation statistics absorb the iteration's observations, after the
   update (so the ratio of the first minibatch is exactly 1) or, with
   ``ppo.obs_stats_update = "before"``, before it (the networks of the update then see
   the new statistics, the behaviour densities the rollout's).

Metrics per iteration (each ()): ``reward`` (the average reward per step of the
iteration's episodes, 0 after an end), ``return`` (the average episode return),
``episode_length`` (live steps), ``rms_action_diff`` (root-mean-square of a_{t+1} - a_t,
the paper's jerk measure, on the applied actions), ``action_std`` (the mean per-step
marginal std of the actions), ``policy_loss``, ``value_loss``, ``entropy``,
``approx_kl``, ``clip_fraction`` (means over the iteration's minibatches), and the
health measures ``health_grad_clipped``, ``health_nonfinite_grad`` (fractions of the
minibatch updates), ``health_innovation_floor`` (fraction of live steps whose
Kalman innovation variance was floored in the behaviour densities) and
``health_nonfinite_obs`` (fraction of the iteration's episodes with a non-finite
observation: episodes the env ended in a NaN or inf state). With
``ppo.eval_episodes`` = N > 0 also ``eval_reward`` and ``eval_return``, those of N
episodes of the mean policy a_t = mu_w(s_t) (no noise) under the networks and
statistics of the iteration's exploring episodes, reset from
:func:`~gexplore.core.rollout.evaluation_key` of their key, so that every other
metric is the same with or without them.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gexplore.core.experiment import Experiment, at_full_precision
from gexplore.core.obs_stats import ObsStats, init_stats, standardised, update_stats
from gexplore.core.policies import env_sizes
from gexplore.core.rollout import evaluation_key, evaluation_metrics, rms_action_diff, rollout, zero_masked
from gexplore.errors import ConfigError
from gexplore.ppo.config import PARAMETER_SPACE, PPOConfig
from gexplore.ppo.exploration import NetworkPolicy, init_log_std, noise_driver
from gexplore.ppo.likelihood import colored_whitener, episode_log_prob, marginal_variance, step_entropy
from gexplore.ppo.loss import clipped_surrogate, gae, masked_mean
from gexplore.ppo.networks import Actor, Critic

__all__ = ["PPOState", "Batch", "SUMMARY_CURVES", "make_experiment", "env_steps_per_iteration", "optimizer",
           "EndsAtDone"]

# the metrics summary.json reports per iteration (those the run has: eval_return with ppo.eval_episodes)
SUMMARY_CURVES = ("reward", "return", "eval_return", "action_std", "approx_kl", "clip_fraction")


class PPOState(NamedTuple):
    """Carry of one trial: ``params`` {"actor", "critic", "log_std"}, the optax state,
    the observation statistics and the trial's PRNG key."""

    params: Any
    opt_state: Any
    norm: ObsStats
    key: jax.Array


class Batch(NamedTuple):
    """One iteration's episodes for the update (leaves (E, T, ...) unless said): ``obs``
    the normalised s_t, ``actions`` a_t (A,), ``old_logp`` log pi_old(a_t | .),
    ``advantages``, ``targets`` R_t, ``mask`` the live steps, ``rewards`` the scaled
    rewards, ``ended`` d_t, ``truncated`` u_t (:mod:`gexplore.ppo.loss`), ``last_obs``
    (E, obs) the normalised s_T."""

    obs: jax.Array
    actions: jax.Array
    old_logp: jax.Array
    advantages: jax.Array
    targets: jax.Array
    mask: jax.Array
    rewards: jax.Array
    ended: jax.Array
    truncated: jax.Array
    last_obs: jax.Array


class EndsAtDone:
    """An absorbing env (:class:`gexplore.registry.Absorbing`, ``done`` never set) seen
    with ``done`` = its ``info["absorbed"]``, so the rollout's mask ends the episode
    at the step that ended it; other attributes are the env's."""

    def __init__(self, env):
        self.env = env

    def reset(self, rng):
        return self.env.reset(rng)

    def step(self, state, action):
        nxt = self.env.step(state, action)
        return nxt.replace(done=nxt.info["absorbed"].astype(nxt.done.dtype))

    def __getattr__(self, name):
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)


def optimizer(ppo: PPOConfig, alpha):
    """Global-norm clip (where ``ppo.max_grad_norm`` is finite), then Adam with the step
    size ``alpha`` injected (traced)."""
    adam = optax.inject_hyperparams(optax.adam)(learning_rate=alpha)
    if np.isfinite(ppo.max_grad_norm):
        return optax.chain(optax.clip_by_global_norm(ppo.max_grad_norm), adam)
    return optax.chain(optax.identity(), adam)


def env_steps_per_iteration(cfg) -> int:
    """Env steps one trial takes per iteration: ``(episodes + ppo.eval_episodes) x horizon``."""
    return (cfg.episodes + cfg.ppo.eval_episodes) * cfg.horizon


# On a CPU the time per env step of a PPO program rises with the envs that step together,
# threefold from 128 to 640 (brax's reacher on MJX, 2 cores: docs/PERFORMANCE.md, "PPO on
# a CPU"); the automatic chunk keeps a chunk's envs at or below this many.
CPU_ENVS_PER_CHUNK = 128


def cpu_chunk_cells(cfg) -> int:
    """On a CPU, the most cells of an automatically sized chunk: as many as keep their
    envs, ``episodes + ppo.eval_episodes`` per cell, within :data:`CPU_ENVS_PER_CHUNK`
    (at least one)."""
    return max(1, CPU_ENVS_PER_CHUNK // (cfg.episodes + cfg.ppo.eval_episodes))


def _check(cfg, env) -> None:
    ppo = cfg.ppo
    if cfg.episodes % ppo.minibatches:
        raise ConfigError(f"ppo.minibatches must divide episodes ({cfg.episodes}) into minibatches of whole "
                          f"episodes, got {ppo.minibatches}")
    if ppo.exploration != "chain" and len(cfg.beta) > 1:
        raise ConfigError(f"beta: ppo.exploration = {ppo.exploration!r} does not read beta; give one value, "
                          f"got {list(cfg.beta)}")
    if not (hasattr(env, "reset") and hasattr(env, "step")):
        raise ConfigError(f"task {cfg.task!r}: the env must be a brax Env, got {type(env).__name__}")


def make_experiment(cfg, env) -> Experiment:
    """The PPO experiment of ``cfg`` (learner ``"ppo"``) on the brax ``Env`` ``env``;
    axes ("beta", "alpha"), alpha the Adam step size. Module docstring for the metrics."""
    _check(cfg, env)
    ppo: PPOConfig = cfg.ppo
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    obs_size, A = env_sizes(env)
    E, H, M = cfg.episodes, cfg.horizon, ppo.minibatches
    F = ppo.hidden_sizes[-1]
    space = ppo.exploration in PARAMETER_SPACE
    env = EndsAtDone(env) if getattr(env, "absorbs_done", False) else env
    actor = Actor(tuple(ppo.hidden_sizes), A, ppo.activation)
    critic = Critic(tuple(ppo.hidden_sizes), ppo.activation)
    whitener = colored_whitener(ppo, H)
    whitener = None if whitener is None else jnp.asarray(whitener, dtype)
    norm_eps = ppo.obs_var_eps

    def log_prob(z, resid, log_std, beta):   # (E', T, ...) -> (E', T)
        return jax.vmap(lambda zz, rr: episode_log_prob(ppo, zz, rr, log_std, beta, whitener))(z, resid)

    def init(key, hyper):
        key, k_actor, k_critic = jax.random.split(key, 3)
        probe = jnp.zeros((obs_size,), dtype)
        params = {"actor": actor.init(k_actor, probe), "critic": critic.init(k_critic, probe),
                  "log_std": init_log_std(ppo, F, A, dtype)}
        params = jax.tree.map(lambda x: jnp.asarray(x, dtype), params)
        opt_state = optimizer(ppo, jnp.asarray(hyper["alpha"], dtype)).init(params)
        norm = init_stats(obs_size, dtype)
        return PPOState(params, opt_state, norm, key)

    def normalized(norm, obs):
        return standardised(norm, obs, norm_eps) if ppo.normalize_observations else obs

    def policy_of(params, norm) -> NetworkPolicy:
        return NetworkPolicy(lambda obs: actor.apply(params["actor"], normalized(norm, obs)), A, space)

    def collect(params, norm, key, beta):
        """The iteration's episodes under the policy with the statistics ``norm``: the
        batch's raw parts (obs and last_obs unnormalised, advantages and targets
        empty) and the iteration's metrics."""
        policy = policy_of(params, norm)
        zero = jnp.zeros((1,), dtype)

        def one(k):
            driver = noise_driver(jax.random.fold_in(k, 1), ppo, beta, params["log_std"], H, A)
            return rollout(env, k, policy, None, zero, zero, H, path=driver, keep_thetas=False,
                           return_final_state=True)

        episodes, final = jax.vmap(one)(jax.random.split(key, E))
        final_done = jnp.asarray(getattr(final, "done", jnp.zeros((E,), dtype)), dtype)
        mask = episodes.mask
        next_mask = jnp.concatenate([mask[:, 1:], mask[:, -1:] * (1.0 - final_done[:, None])], axis=1)
        ended = mask - next_mask
        truncated = jnp.zeros_like(mask)
        if ppo.time_limit == "drop":
            truncated = truncated.at[:, -1].set(next_mask[:, -1])
        # the steps after an end hold the state it ended in, which may be non-finite
        # (Playground ends an episode whose physics state became NaN): zeroed, so that no
        # loss, advantage or statistic sees them (they are masked out of all of them)
        mu, z = (zero_masked(x, mask) for x in episodes.features)
        obs, actions = zero_masked(episodes.obs, mask), zero_masked(episodes.actions, mask)
        last_obs = zero_masked(episodes.next_obs[:, -1], next_mask[:, -1])
        old_logp, floored = log_prob(z, actions - mu, params["log_std"], beta)
        empty = jnp.zeros_like(mask)
        raw = Batch(obs, actions, old_logp, empty, empty, mask,
                    episodes.rewards * ppo.reward_scale, ended, truncated, last_obs)
        stats = {
            "reward": jnp.mean(episodes.rewards),
            "return": jnp.mean(jnp.sum(episodes.rewards, axis=-1)),
            "episode_length": jnp.mean(jnp.sum(mask, axis=-1)),
            "rms_action_diff": rms_action_diff(episodes.applied, mask),
            "action_std": masked_mean(jnp.mean(jnp.sqrt(
                jax.vmap(lambda zz: marginal_variance(ppo, zz, params["log_std"], A))(z)), axis=-1), mask),
            "health_innovation_floor": masked_mean(floored.astype(dtype), mask),
            "health_nonfinite_obs": jnp.mean(1.0 - jnp.all(jnp.isfinite(episodes.next_obs), axis=(1, 2)).astype(dtype)),
        }
        return raw, stats

    def evaluate(params, norm, key):
        """``eval_reward`` and ``eval_return`` of ``ppo.eval_episodes`` episodes of the
        mean policy mu_w(s_t): theta_t = 0 (P,) and no action noise at every step."""
        noise_width = params["log_std"].shape[0] if space else 1
        path = (jnp.zeros((H, noise_width), dtype), jnp.zeros((H, A), dtype))
        zero = jnp.zeros((1,), dtype)
        policy = policy_of(params, norm)
        episodes = jax.vmap(lambda k: rollout(env, k, policy, None, zero, zero, H, path=path, keep_features=False,
                                              keep_thetas=False))(jax.random.split(key, ppo.eval_episodes))
        return evaluation_metrics(episodes.rewards, episodes.mask)

    def with_advantages(critic_params, batch: Batch) -> Batch:
        """``batch`` with the advantages and targets of the critic ``critic_params``."""
        values = critic.apply(critic_params, batch.obs)
        last_value = critic.apply(critic_params, batch.last_obs)
        adv, targets = jax.vmap(lambda r, v, lv, d, u: gae(r, v, lv, d, ppo.discount, ppo.gae_lambda, u,
                                                           ppo.advantage))(
            batch.rewards, values, last_value, batch.ended, batch.truncated)
        return batch._replace(advantages=adv, targets=targets)

    def learning_batch(params, norm, raw: Batch) -> Batch:
        """The raw batch normalised with ``norm``, with its advantages unless they are
        computed at each minibatch."""
        batch = raw._replace(obs=normalized(norm, raw.obs), last_obs=normalized(norm, raw.last_obs))
        return with_advantages(params["critic"], batch) if ppo.advantage_timing == "iteration" else batch

    def loss_fn(params, mb: Batch, beta):
        if ppo.advantage_timing == "minibatch":
            mb = with_advantages(jax.lax.stop_gradient(params["critic"]), mb)
        mu, z = actor.apply(params["actor"], mb.obs)
        z = jax.lax.stop_gradient(z)
        logp, _ = log_prob(z, mb.actions - mu, params["log_std"], beta)
        log_ratio = jnp.where(mb.mask > 0, logp - mb.old_logp, 0.0)
        adv = mb.advantages
        if ppo.normalize_advantages:
            centre = masked_mean(adv, mb.mask)
            spread = jnp.sqrt(masked_mean((adv - centre) ** 2, mb.mask))
            adv = (adv - centre) / (spread + ppo.advantage_eps)
        policy_loss, clip_fraction, approx_kl = clipped_surrogate(log_ratio, adv, mb.mask, ppo.clip)
        value = critic.apply(params["critic"], mb.obs)
        value_loss = 0.5 * masked_mean((value - mb.targets) ** 2, mb.mask)
        entropy = masked_mean(jax.vmap(lambda zz: step_entropy(ppo, zz, params["log_std"], A))(z), mb.mask)
        total = policy_loss + ppo.value_coef * value_loss - ppo.entropy_coef * entropy
        return total, {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy,
                       "approx_kl": approx_kl, "clip_fraction": clip_fraction}

    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def minibatch_step(carry, idx, batch, beta, alpha):
        params, opt_state = carry
        mb = jax.tree.map(lambda x: x[idx], batch)
        (_, aux), grads = grad_fn(params, mb, beta)
        norm = optax.global_norm(grads)
        finite = jnp.isfinite(norm)
        grads = jax.tree.map(lambda g: jnp.where(finite, g, 0.0), grads)
        updates, new_opt = optimizer(ppo, alpha).update(grads, opt_state, params)
        new_params = optax.apply_updates(params, updates)
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(finite, a, b), new, old)
        aux = {**aux, "health_grad_clipped": (finite & (norm > ppo.max_grad_norm)).astype(dtype),
               "health_nonfinite_grad": 1.0 - finite.astype(dtype)}
        return (keep(new_params, params), keep(new_opt, opt_state)), aux

    def iteration(state: PPOState, hyper):
        beta = jnp.asarray(hyper["beta"], dtype) if "beta" in hyper else jnp.asarray(cfg.beta[0], dtype)
        alpha = jnp.asarray(hyper["alpha"], dtype)
        key, k_roll, k_perm = jax.random.split(state.key, 3)
        raw, stats = collect(state.params, state.norm, k_roll, beta)
        if ppo.eval_episodes:
            stats = {**stats, **evaluate(state.params, state.norm, evaluation_key(k_roll))}
        norm = state.norm
        if ppo.normalize_observations:
            norm = update_stats(norm, raw.obs, raw.mask)
        batch = learning_batch(state.params, norm if ppo.obs_stats_update == "before" else state.norm, raw)

        def epoch(carry, k):
            order = jax.random.permutation(k, E).reshape(M, E // M)
            return jax.lax.scan(lambda c, idx: minibatch_step(c, idx, batch, beta, alpha), carry, order)

        (params, opt_state), aux = jax.lax.scan(epoch, (state.params, state.opt_state),
                                                jax.random.split(k_perm, ppo.epochs))
        metrics = {**stats, **{name: jnp.mean(v) for name, v in aux.items()}}
        return PPOState(params, opt_state, norm, key), metrics

    return at_full_precision(Experiment(axes=("beta", "alpha"), init=init, iteration=iteration,
                                        num_iterations=cfg.iterations))
