"""The point-mass task of Sec. 3.1 as a brax ``Env``.

State s = [x, xdot] of a 1 kg mass; action a is a force (N), unbounded. One step of
dt = 0.1 s, semi-implicit Euler with friction -0.5 xdot::

    xdot' = clip(xdot + dt (a - c xdot) / m, -10, 10)
    x'    = clip(x + dt xdot', -20, 20)

Initial state x0 ~ N(-7.5, 5^2), xdot0 ~ N(0, 0.5^2). Reward
r(s) = -(3/200) s^T s + exp(-s^T s / 8), taken on the state the action leads to:
``step(state_t, a_t).reward = r(s_{t+1})``, so every reward of an episode depends on
the action that precedes it. The episode is a fixed horizon (50 steps in the paper);
the env never sets ``done``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State



@dataclasses.dataclass(frozen=True)
class PointMassConfig:
    """Physical settings of the point mass (Sec. 3.1). Units SI."""

    mass: float = 1.0
    dt: float = 0.1
    friction: float = 0.5
    x_limit: float = 20.0
    v_limit: float = 10.0
    x0_mean: float = -7.5
    x0_std: float = 5.0
    v0_mean: float = 0.0
    v0_std: float = 0.5

    def validate(self, prefix: str = "env") -> None:
        for name in ("mass", "dt", "x_limit", "v_limit"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"{prefix}.{name} must be > 0, got {value}")
        for name in ("friction", "x0_std", "v0_std"):
            value = getattr(self, name)
            if not value >= 0:
                raise ValueError(f"{prefix}.{name} must be >= 0, got {value}")


def reward(s: jax.Array) -> jax.Array:
    """r(s) = -(3/200) s^T s + exp(-s^T s / 8) (Sec. 3.1); s is (..., 2), returns (...)."""
    sq = jnp.sum(s * s, axis=-1)
    return -(3.0 / 200.0) * sq + jnp.exp(-sq / 8.0)


class PointMass(Env):
    """Point mass pushed towards the phase-space origin (Sec. 3.1).

    ``obs`` is s = [x, xdot] (2,); ``action`` is the force, shape (1,).
    """

    def __init__(self, config: PointMassConfig = PointMassConfig()):
        config.validate()
        self.config = config

    def reset(self, rng: jax.Array) -> State:
        c = self.config
        z = jax.random.normal(rng, (2,))          # x0 and xdot0 in one call
        obs = jnp.asarray([c.x0_mean, c.v0_mean], z.dtype) + jnp.asarray([c.x0_std, c.v0_std], z.dtype) * z
        zero = jnp.zeros((), obs.dtype)
        return State(pipeline_state=None, obs=obs, reward=zero, done=zero)

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        x, v = state.obs[0], state.obs[1]
        force = jnp.reshape(action, ())
        v = jnp.clip(v + c.dt * (force - c.friction * v) / c.mass, -c.v_limit, c.v_limit)
        x = jnp.clip(x + c.dt * v, -c.x_limit, c.x_limit)
        obs = jnp.stack([x, v])
        return state.replace(obs=obs, reward=reward(obs))

    @property
    def observation_size(self) -> int:
        return 2

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "analytic"
