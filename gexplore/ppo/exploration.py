"""The PPO policy's exploration: a_t = mu_w(s_t) + noise_t, one process of the table.

Shapes: A actions, F = width of the actor's last hidden layer z(s), P = F A.

==========  ==================================================  =====================
scheme      noise_t                                             process of the table
==========  ==================================================  =====================
white       sigma * eps_t, eps_t ~ N(0, I) i.i.d.; sigma (A,)   ``white``
chain       Theta_t^T z(s_t) (+ base_std eps_t), vec(Theta_t)   ``chain`` (Eq. 5),
            theta_t (P,) the chain of Eq. 5 around 0 with        beta the grid's
            coherence beta and Sigma = diag(sigma^2), sigma (P,)
piecewise   the same, theta redrawn every n steps               ``piecewise``
colored     sigma * x_t, x stationary 1/f^c noise; sigma (A,)   ``colored``
==========  ==================================================  =====================

(vec(Theta) output by output, as :mod:`gexplore.core.policies`: theta[k F + i] =
Theta[i, k].) beta = 1 draws a fresh theta every step: gSDE (Raffin et al. 2021)
resampled every step; piecewise is gSDE with ``sde_sample_freq = n``; colored at c = 1
is pink noise (Eberhard et al. 2023). Every process starts from its stationary law at
the episode's first step. The learned scales are ``log_std``: (A,) for white and
colored noise, (P,) for the parameter-space schemes.

The path is generated inside the rollout's time loop from one key per step
(:func:`noise_driver`, a :class:`~gexplore.processes.base.PathDriver` over the process's
own sampler), so no (T, P) path of a batch is ever held in memory.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from gexplore.processes.base import PathDriver, at_beta
from gexplore.processes.table import get_process
from gexplore.ppo.config import PARAMETER_SPACE, PPOConfig

__all__ = ["NetworkPolicy", "noise_size", "init_log_std", "scheme_params", "noise_driver"]


class NetworkPolicy(NamedTuple):
    """The duck type of :class:`gexplore.core.policies.LinearPolicy` that
    :func:`gexplore.core.rollout.rollout` runs: ``features(s) -> (mu (A,), z (F,))``
    (the actor on the normalised observation) and ``act(theta, (mu, z))`` =
    mu + Theta^T z for the parameter-space schemes, mu for action noise (added by the
    rollout)."""

    features: Callable
    action_size: int
    parameter_space: bool

    def act(self, theta, phi):
        mu, z = phi
        if not self.parameter_space:
            return mu
        return mu + theta.reshape(self.action_size, -1) @ z


def noise_size(ppo: PPOConfig, num_features: int, action_size: int) -> int:
    """Entries of ``log_std``: P = F A in parameter space, A for action noise."""
    return num_features * action_size if ppo.exploration in PARAMETER_SPACE else action_size


def init_log_std(ppo: PPOConfig, num_features: int, action_size: int, dtype) -> jax.Array:
    """log sigma at the start: log init_std (action noise), log(init_std / sqrt(F))
    (parameter space, so that an action's std is init_std |z| / sqrt(F))."""
    size = noise_size(ppo, num_features, action_size)
    scale = ppo.init_std / math.sqrt(num_features) if ppo.exploration in PARAMETER_SPACE else ppo.init_std
    return jnp.full((size,), math.log(scale), dtype)


def scheme_params(ppo: PPOConfig, beta, std: jax.Array, dtype):
    """The parameter pytree of the scheme's process: the chain's beta (), piecewise's
    n, white's and colored noise's noise_std (std (A,), () for one action)."""
    name = ppo.exploration
    process = get_process(name)
    if name == "chain":
        return at_beta(process, jnp.asarray(beta, dtype), dtype)
    if name == "piecewise":
        return process.params({"n": ppo.block_length}, dtype)
    A = std.shape[0]
    noise_std = std[0] if A == 1 else std
    values = {"noise_std": noise_std}
    if name == "colored":
        values["color_exponent"] = ppo.color_exponent
    return process.params(values, dtype, None, A)


def noise_driver(key: jax.Array, ppo: PPOConfig, beta, log_std: jax.Array, horizon: int,
                 action_size: int) -> PathDriver:
    """The exploration path of one episode as a :class:`PathDriver`: the process's
    ``init`` from the first key, its ``step`` from one key per step, each step giving
    (theta_t (P,) or (1,), noise_t (A,)). ``log_std`` is taken as a constant (the
    behaviour policy's). With ``ppo.base_std`` > 0 the parameter-space schemes add
    base_std * eps_t, eps_t ~ N(0, I_A), to the action."""
    dtype = log_std.dtype
    std = jnp.exp(jax.lax.stop_gradient(log_std))
    process = get_process(ppo.exploration)
    scheme = process.sampler(horizon)
    params = scheme_params(ppo, beta, std, dtype)
    space = ppo.exploration in PARAMETER_SPACE
    mean = jnp.zeros(std.shape if space else (1,), dtype)
    init_key, base_key, step_key = jax.random.split(key, 3)
    state = scheme.init(init_key, params, mean, std)
    keys = jnp.stack([jax.random.split(step_key, horizon), jax.random.split(base_key, horizon)], axis=1)

    def step(state, k):
        theta = state.theta
        if space:
            noise = jnp.zeros((action_size,), dtype)
            if ppo.base_std > 0:
                noise = ppo.base_std * jax.random.normal(k[1], (action_size,), dtype)
        else:
            noise = jnp.reshape(state.noise, (action_size,)).astype(dtype)
        return scheme.step(k[0], state, params, mean, std), theta, noise

    return PathDriver(state, step, keys)
