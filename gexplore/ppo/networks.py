"""The PPO learner's networks (flax linen) and its running observation normaliser.

Actor: s (ds,) -> hidden layers h_1 .. h_L -> z = h_L (F,), mu_w(s) = W z + b (A,).
z is the *state-dependent features* of the exploration noise (gSDE's latent): the
chain's action noise is z(s_t)^T theta_t (:mod:`gexplore.ppo.exploration`), with the
gradient of z stopped there. Critic: s -> hidden layers -> V(s) (). Two separate MLPs
of the same widths. Initialisation: flax's default (LeCun normal) for the hidden
layers; the mean's layer is scaled by 0.01 so that the initial mean actions are near 0
(as CleanRL's and brax's PPO start), the value layer by 1.

The normaliser keeps the running mean and variance of the observations (all steps of
earlier iterations, count-weighted as Chan et al.'s parallel algorithm merges batches);
the networks see (s - m) / sqrt(v + eps).
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = ["ACTIVATION", "Actor", "Critic", "ObsNorm", "obs_norm_init", "obs_norm_update", "normalized"]

ACTIVATION: dict[str, Callable] = {"tanh": jnp.tanh, "relu": jax.nn.relu, "swish": jax.nn.swish}


def hidden_layers(s, hidden_sizes: Sequence[int], activation: str):
    """The MLP trunk inside a compact module: s (..., ds) -> (..., hidden_sizes[-1])."""
    h = s
    for width in hidden_sizes:
        h = ACTIVATION[activation](nn.Dense(width)(h))
    return h


class Actor(nn.Module):
    """s (..., ds) -> (mu (..., A), z (..., F)), z the last hidden layer."""

    hidden_sizes: Sequence[int]
    action_size: int
    activation: str = "tanh"

    @nn.compact
    def __call__(self, s):
        h = hidden_layers(s, self.hidden_sizes, self.activation)
        mu = nn.Dense(self.action_size, kernel_init=nn.initializers.variance_scaling(1e-4, "fan_in", "normal"))(h)
        return mu, h


class Critic(nn.Module):
    """s (..., ds) -> V(s) (...)."""

    hidden_sizes: Sequence[int]
    activation: str = "tanh"

    @nn.compact
    def __call__(self, s):
        return nn.Dense(1)(hidden_layers(s, self.hidden_sizes, self.activation))[..., 0]


class ObsNorm(NamedTuple):
    """Running statistics of the observations: ``mean`` (ds,), ``var`` (ds,), ``count`` ()."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array


def obs_norm_init(size: int, dtype) -> ObsNorm:
    """No observation seen yet: mean 0, variance 1, count 0."""
    return ObsNorm(jnp.zeros((size,), dtype), jnp.ones((size,), dtype), jnp.zeros((), dtype))


def obs_norm_update(norm: ObsNorm, obs: jax.Array, weight: jax.Array) -> ObsNorm:
    """The statistics after the observations ``obs`` (..., ds) with weights ``weight``
    (...) (the mask of live steps): the batch's weighted mean and variance merged with
    the running ones (Chan et al. 1979). A batch of weight 0 changes nothing."""
    w = weight.reshape(-1).astype(obs.dtype)
    x = obs.reshape(-1, obs.shape[-1])
    n = jnp.sum(w)
    safe_n = jnp.maximum(n, 1.0)
    batch_mean = jnp.sum(w[:, None] * x, axis=0) / safe_n
    batch_var = jnp.sum(w[:, None] * (x - batch_mean) ** 2, axis=0) / safe_n
    total = norm.count + n
    safe_total = jnp.maximum(total, 1.0)
    delta = batch_mean - norm.mean
    mean = norm.mean + delta * n / safe_total
    m2 = norm.var * norm.count + batch_var * n + delta**2 * norm.count * n / safe_total
    var = jnp.where(total > 0, m2 / safe_total, norm.var)
    # before the first batch the variance is the placeholder 1, whose count is 0
    return ObsNorm(jnp.where(n > 0, mean, norm.mean), jnp.where(n > 0, var, norm.var), total)


def normalized(norm: ObsNorm | None, obs: jax.Array, eps: float) -> jax.Array:
    """(obs - mean) / sqrt(var + eps); ``obs`` unchanged with ``norm`` None."""
    if norm is None:
        return obs
    return (obs - norm.mean) / jnp.sqrt(norm.var + eps)
