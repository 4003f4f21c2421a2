"""The PPO learner's networks (flax linen).

Actor: s (ds,) -> hidden layers h_1 .. h_L -> z = h_L (F,), mu_w(s) = W z + b (A,).
z is the *state-dependent features* of the exploration noise (gSDE's latent): the
chain's action noise is z(s_t)^T theta_t (:mod:`gexplore.ppo.exploration`), with the
gradient of z stopped there. Critic: s -> hidden layers -> V(s) (). Two separate MLPs
of the same widths. Initialisation: flax's default (LeCun normal) for the hidden
layers; the mean's layer is scaled by 0.01 so that the initial mean actions are near 0
(as CleanRL's and brax's PPO start), the value layer by 1.

The networks see the observations standardised by their running statistics,
(s - m) / sqrt(sd^2 + eps) (:func:`gexplore.core.obs_stats.standardised`).
"""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = ["ACTIVATION", "Actor", "Critic", "hidden_layers"]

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
