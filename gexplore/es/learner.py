"""The ES learner (``learner = "es"``): one trial of parameter-space ES over all the
weights of an MLP policy, the beta chain of Eq. 5 exploring within each episode.

Each iteration draws ``episodes`` episodes of ``horizon`` steps on any brax ``Env``
(:func:`gexplore.core.rollout.rollout`, with the network policy of
:mod:`gexplore.es.network` and the chain's path drawn step by step,
:func:`gexplore.es.gradient.chain_path_driver`), in antithetic pairs by default;
shapes the returns (:mod:`gexplore.es.shaping`); estimates the gradient from the
parameter-path score (:func:`gexplore.es.gradient.path_gradient`); and takes one optax
step (Adam or SGD, ``es.optimizer``) of rate alpha, mu <- mu + alpha-scaled step of
grad J. The observation statistics are then merged with the iteration's observations
(:mod:`gexplore.core.obs_stats`). The grid axes are beta and alpha (and ``es.noise_std``
where it lists several values), all traced: the whole grid is one XLA program.

Metrics per iteration (each a scalar): ``reward`` (mean reward per step over the
episodes' steps, steps after an episode's end counting 0), ``return`` (mean episode
return), ``grad_norm``, ``rms_action_diff`` (root-mean-square of a_{t+1} - a_t, the
paper's Fig. 4b measure), ``mean_norm`` (|mu|), ``health_nonfinite_grad`` (0/1: a
gradient with a NaN or inf entry is not applied) and, with ``es.obs_norm``,
``health_obs_std_floor`` (fraction of observation entries whose running std was floored).
With ``es.eval_episodes`` > 0, ``eval_reward`` and ``eval_return`` are those of as many
episodes of the mean policy theta_t = mu before the update (no exploration noise; their
keys from ``fold_in`` of the iteration's sampling key, so that the exploring episodes'
draws do not depend on them), run in the same vmapped rollout as the exploring ones.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from gexplore.core.experiment import Experiment, at_full_precision, hyper_value
from gexplore.core.policies import env_sizes
from gexplore.core.rollout import evaluation_metrics, rms_action_diff, rollout, zero_masked
from gexplore.errors import ConfigError
from gexplore.es.config import ESConfig
from gexplore.es.gradient import chain_path_driver, credit_weights, episode_keys, path_gradient, path_key
from gexplore.es.network import Network, NetworkPolicy, network
from gexplore.core.obs_stats import ObsStats, init_stats, normaliser, update_stats
from gexplore.fields import field_values, hyper_fields

SUMMARY_CURVES = ("return", "eval_return", "grad_norm", "rms_action_diff")
OPTAX_RULES = {"adam": optax.adam, "sgd": optax.sgd}


class ESState(NamedTuple):
    """Carry of one trial: ``mean`` mu (P,), the optax state, the observation
    statistics and the trial's PRNG key."""

    mean: jax.Array
    opt_state: optax.OptState
    obs: ObsStats
    key: jax.Array


def optimizer(name: str, alpha) -> optax.GradientTransformation:
    """optax ``name`` (``"adam"`` or ``"sgd"``) with the learning rate ``alpha`` injected
    (traced, so alpha is a grid axis); ascent: the updates are taken from -grad."""
    return optax.inject_hyperparams(OPTAX_RULES[name])(learning_rate=alpha)


def es_network(es: ESConfig, env, dtype=jnp.float32) -> Network:
    """The MLP of ``es`` for the sizes of ``env``."""
    ds, A = env_sizes(env)
    return network(ds, A, es.hidden_sizes, es.activation, es.output, dtype)


def check_episodes(cfg) -> None:
    """A :class:`ConfigError` naming ``episodes`` unless it suits ``cfg.es``: at least 2
    (the shaping compares episodes), even with ``es.antithetic``."""
    if cfg.episodes < 2:
        raise ConfigError(f"episodes must be an integer >= 2 with learner 'es' (returns are shaped over the "
                          f"iteration's episodes), got {cfg.episodes}")
    if cfg.es.antithetic and cfg.episodes % 2:
        raise ConfigError(f"episodes must be even with es.antithetic = true (mirrored pairs of noise paths), "
                          f"got {cfg.episodes}")


def sample_episodes(env, key: jax.Array, net: Network, normalise, beta, mean: jax.Array, sigma, horizon: int,
                    num_episodes: int, antithetic: bool, num_eval: int = 0):
    """(Rollouts with a leading (E,) axis, keys (E, 2), signs (E,), evaluation Rollouts
    (num_eval, ...) or None): the iteration's episodes, the chain's path of each drawn
    inside its rollout from :func:`path_key` of its key
    (:func:`gexplore.es.gradient.chain_path_driver`), and ``num_eval`` episodes of the
    mean policy theta_t = mu (the same path at sigma = 0), their keys split from
    ``fold_in(key, 1)``. Both run in one vmapped rollout (one compiled env step).
    ``normalise``: the policy's phi(s)."""
    keys, signs = episode_keys(key, num_episodes, antithetic)
    signs = signs.astype(mean.dtype)
    stds = jnp.full((num_episodes,), sigma, mean.dtype)
    if num_eval:
        keys = jnp.concatenate([keys, jax.random.split(jax.random.fold_in(key, 1), num_eval)])
        signs = jnp.concatenate([signs, jnp.ones((num_eval,), mean.dtype)])
        stds = jnp.concatenate([stds, jnp.zeros((num_eval,), mean.dtype)])
    policy = NetworkPolicy(normalise, net)

    def one(k, sign, std):
        scale = jnp.full(mean.shape, std, mean.dtype)
        driver = chain_path_driver(path_key(k), beta, mean, scale, horizon, sign)
        return rollout(env, k, policy, None, mean, scale, horizon, path=driver, keep_features=False,
                       keep_thetas=False)

    episodes = jax.vmap(one)(keys, signs, stds)
    part = lambda lo, hi: jax.tree.map(lambda x: x[lo:hi], episodes)
    evaluation = part(num_episodes, num_episodes + num_eval) if num_eval else None
    return part(0, num_episodes), keys[:num_episodes], signs[:num_episodes], evaluation


def env_steps_per_iteration(cfg) -> int:
    """Env steps one trial takes per iteration: the exploring episodes and the
    evaluation episodes of the mean policy (``es.eval_episodes``)."""
    return (cfg.episodes + cfg.es.eval_episodes) * cfg.horizon


def es_gradient(episodes, keys, signs, beta, mean, sigma, horizon: int, es: ESConfig) -> jax.Array:
    """grad J (P,) of a batch of episodes (:func:`gexplore.es.gradient.path_gradient`
    with the weights of ``es.shaping`` and ``es.credit``)."""
    weights = credit_weights(episodes.rewards, episodes.mask, es.shaping, es.credit)
    return path_gradient(keys, signs, beta, mean, sigma, weights, horizon)


def make_experiment(cfg, env) -> Experiment:
    """The experiment of one trial of ``cfg`` (learner ``"es"``) on the brax ``Env`` ``env``.

    Axes ("beta", "alpha"), then ``es.noise_std`` where it lists several values
    (``hyper_fields``). ``init`` draws the network's initial weights (flax's default
    initialisation) from the trial's key, so every beta and alpha of a trial starts
    from the same mu; ``iteration`` is the module docstring's.
    """
    es = cfg.es
    check_episodes(cfg)
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    net = es_network(es, env, dtype)
    sigmas = field_values(es, "noise_std")
    horizon, num_episodes = cfg.horizon, cfg.episodes

    def init(key, hyper):
        init_key, key = jax.random.split(key)
        mean = net.init_theta(init_key, dtype)
        opt_state = optimizer(es.optimizer, jnp.asarray(hyper["alpha"], dtype)).init(mean)
        return ESState(mean, opt_state, init_stats(net.observation_size, dtype), key)

    def iteration(state: ESState, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        alpha = jnp.asarray(hyper["alpha"], dtype)
        sigma = jnp.asarray(hyper_value(hyper, "noise_std", sigmas, dtype), dtype)
        key, sample_key = jax.random.split(state.key)
        if es.obs_norm:
            m, sd, floored = normaliser(state.obs, es.obs_std_floor)
            normalise = lambda s: (s - m) / sd
        else:
            floored, normalise = None, lambda s: s
        episodes, keys, signs, evaluation = sample_episodes(env, sample_key, net, normalise, beta, state.mean, sigma,
                                                            horizon, num_episodes, es.antithetic, es.eval_episodes)
        grad = es_gradient(episodes, keys, signs, beta, state.mean, sigma, horizon, es)
        finite_entries = jnp.isfinite(grad)
        finite = jnp.all(finite_entries)
        step = jnp.where(finite, grad, 0.0)
        updates, opt_state = optimizer(es.optimizer, alpha).update(-step, state.opt_state, state.mean)
        mean = optax.apply_updates(state.mean, updates)
        obs = update_stats(state.obs, episodes.obs, episodes.mask) if es.obs_norm else state.obs
        rewards = zero_masked(episodes.rewards, episodes.mask)
        metrics = {
            "reward": jnp.mean(rewards),
            "return": jnp.mean(jnp.sum(rewards, axis=-1)),
            "grad_norm": jnp.linalg.norm(jnp.where(finite_entries, grad, 0.0)),
            "rms_action_diff": rms_action_diff(episodes.actions, episodes.mask),
            "mean_norm": jnp.linalg.norm(mean),
            "health_nonfinite_grad": 1.0 - finite.astype(dtype),
        }
        if floored is not None:
            metrics["health_obs_std_floor"] = jnp.mean(floored.astype(dtype))
        if evaluation is not None:
            metrics.update(evaluation_metrics(evaluation.rewards, evaluation.mask))
        return ESState(mean, opt_state, obs, key), metrics

    return at_full_precision(Experiment(axes=("beta", "alpha"), init=init, iteration=iteration,
                                        num_iterations=cfg.iterations, hyper_fields=hyper_fields(es)))
