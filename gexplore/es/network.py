"""The ES learner's policy: an MLP whose weights, all of them, are one flat vector theta.

a = out(W_L h_{L-1} + b_L), h_k = act(W_k h_{k-1} + b_k), h_0 = the (normalised)
observation, with flax ``Dense`` layers; ``out`` is tanh (actions in [-1, 1]) or the
identity. theta (P,) is ``jax.flatten_util.ravel_pytree`` of the flax parameters, so
the exploration chain of Eq. 5 runs over every weight and bias at once.

:class:`NetworkPolicy` has the shape of :class:`gexplore.core.policies.LinearPolicy`
that :func:`gexplore.core.rollout.rollout` reads (``features``, ``action_size``,
``act(theta, phi)``): its ``features`` are the normalised observation, its ``act`` the
network at the unflattened theta.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

ACTIVATION_FNS = {"tanh": jnp.tanh, "relu": jax.nn.relu, "swish": jax.nn.swish}


class MLP(nn.Module):
    """Dense layers of ``hidden_sizes`` with ``activation``, then ``action_size``
    outputs through ``output`` ("tanh" or "linear"); (..., ds) -> (..., A)."""

    hidden_sizes: Sequence[int]
    action_size: int
    activation: str = "tanh"
    output: str = "tanh"

    @nn.compact
    def __call__(self, x):
        act = ACTIVATION_FNS[self.activation]
        for width in self.hidden_sizes:
            x = act(nn.Dense(width)(x))
        x = nn.Dense(self.action_size)(x)
        return jnp.tanh(x) if self.output == "tanh" else x


class Network(NamedTuple):
    """An MLP and the map between its flax parameters and theta.

    module: the :class:`MLP`. unravel: theta (P,) -> flax parameters. num_params: P.
    observation_size, action_size: ds, A.
    """

    module: MLP
    unravel: Callable
    num_params: int
    observation_size: int
    action_size: int

    def init_theta(self, key: jax.Array, dtype=jnp.float32) -> jax.Array:
        """theta (P,) of flax's default initialisation (LeCun-normal kernels, zero
        biases) drawn from ``key``."""
        params = self.module.init(key, jnp.zeros((self.observation_size,), dtype))
        return ravel_pytree(params)[0].astype(dtype)

    def apply(self, theta: jax.Array, obs: jax.Array) -> jax.Array:
        """The actions (..., A) of the network with weights theta (P,) at ``obs`` (..., ds)."""
        return self.module.apply(self.unravel(theta), obs)


def network(observation_size: int, action_size: int, hidden_sizes: Sequence[int], activation: str = "tanh",
            output: str = "tanh", dtype=jnp.float32) -> Network:
    """The :class:`Network` of an MLP for an env of these sizes (shapes traced once
    with ``jax.eval_shape``; no random numbers drawn)."""
    module = MLP(tuple(int(h) for h in hidden_sizes), int(action_size), activation, output)
    shapes = jax.eval_shape(module.init, jax.random.PRNGKey(0), jnp.zeros((observation_size,), dtype))
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, dtype), shapes)
    flat, unravel = ravel_pytree(zeros)
    return Network(module, unravel, int(flat.shape[0]), int(observation_size), int(action_size))


class NetworkPolicy(NamedTuple):
    """The rollout's policy (:func:`gexplore.core.rollout.rollout`): ``features`` the
    observation normaliser phi(s) (ds,) -> (ds,), ``act(theta, phi)`` the network."""

    features: Callable[[jax.Array], jax.Array]
    net: Network

    @property
    def action_size(self) -> int:
        return self.net.action_size

    @property
    def num_features(self) -> int:
        return self.net.observation_size

    @property
    def num_params(self) -> int:
        return self.net.num_params

    def act(self, theta: jax.Array, phi: jax.Array) -> jax.Array:
        """a (A,) = MLP_theta(phi)."""
        return self.net.apply(theta, phi)
