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

from gexplore.fields import check_fields, field


@dataclasses.dataclass(frozen=True)
class PointMassConfig:
    """Physical settings of the point mass (Sec. 3.1). Units SI."""

    mass: float = field(1.0, low=0.0, low_open=True, unit="kg", doc="mass m")
    dt: float = field(0.1, low=0.0, low_open=True, unit="s", doc="step of the semi-implicit Euler update")
    friction: float = field(0.5, low=0.0, unit="N s/m", doc="c of the friction force -c xdot")
    x_limit: float = field(20.0, low=0.0, low_open=True, unit="m", doc="x is clipped to [-x_limit, x_limit]")
    v_limit: float = field(10.0, low=0.0, low_open=True, unit="m/s", doc="xdot is clipped to [-v_limit, v_limit]")
    x0_mean: float = field(-7.5, unit="m", doc="mean of the initial x")
    x0_std: float = field(5.0, low=0.0, unit="m", doc="std of the initial x")
    v0_mean: float = field(0.0, unit="m/s", doc="mean of the initial xdot")
    v0_std: float = field(0.5, low=0.0, unit="m/s", doc="std of the initial xdot")

    def validate(self, prefix: str = "env") -> None:
        check_fields(self, prefix)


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
