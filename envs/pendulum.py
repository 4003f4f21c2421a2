"""The torque-driven pendulum tasks of Sec. 3.3 (balancing) and 3.5 (swing-up) as brax Envs.

Physics (both tasks, SI units). A point mass m = 10 kg on a massless rod of
l = 0.5 m; the angle x is measured from upright, so with inertia I = m l^2 (+ 1e-6, see
``envs/pendulum.xml``)::

    I xddot = m g l sin(x) - c xdot + u,     c = 0.36 N m s (friction 0.36 xdot), g = 9.81

integrated with semi-implicit (symplectic) Euler, MuJoCo's ``Euler`` integrator with
``eulerdamp`` disabled, in ``substeps`` equal sub-steps of one control step dt = 0.05 s::

    xdot' = xdot + h xddot(x, xdot, u),   x' = x + h xdot',   h = dt / substeps

The default is one sub-step (h = dt), the paper's time step. mgl = 49 N m exceeds the
swing-up torque limit of 30 N m, so that task needs a counter-swing.

Two backends compute the same update, chosen by ``backend``:
``"analytic"`` (jax.numpy, the state is the array [x, xdot]) and ``"mjx"`` (MuJoCo MJX on
``envs/pendulum.xml``, the state is an ``mjx.Data``). They agree to rounding: about
5e-4 rad after 50 steps in float32 (the upright pendulum amplifies rounding), 1e-9 in
float64 (``tests/test_pendulum.py``).

Actions. ``action`` (shape (1,) or ()) is the chosen torque a_t; it is clipped to
[-torque_limit, torque_limit] before anything else, as part of the physics (a motor
cannot exceed its limit). With ``delay=True`` (balancing only) the torque applied
during the step is u = 0.5 a_t + 0.5 a_{t-1} (a control delay of half a step), with
both actions clipped and a_{-1} = 0 after a reset; a_{t-1} is kept in
``state.info["prev_action"]``. Without delay u = a_t.

Reward of a step, on the state s_t the action is taken in and the clipped a_t::

    r(s_t, a_t) = -(10 d_t^2 + 0.1 xdot_t^2 + 0.001 a_t^2)

The paper prints the cost 10x^2 + 0.1xdot^2 + 0.001a^2 as the "reward"; we use its
negative. For balancing d_t = x_t; for the swing-up d_t is the angle from upright
wrapped to [-pi, pi) (the paper says only that "the rest is identical"; the wrapped
angle makes the cost symmetric at the ends of the projection interval).

Balancing (:class:`PendulumBalance`): x0 ~ N(0, 0.2^2), xdot0 ~ N(0, 0.5^2),
|a| <= 40, termination 10% per step. The angle is limited to [-1, 1] rad by a hard,
inelastic stop: after every sub-step an angle beyond the limit is set to the limit and
a velocity pointing further out is set to 0 (a velocity pointing back in is kept), so
the pendulum can rest against the stop and be pushed back. The same projection is
applied to both backends (MJX joint limits would use a soft constraint instead).

Swing-up (:class:`PendulumSwingUp`): x0 ~ N(pi, 0.2^2), xdot0 = 0, |a| <= 30,
termination 2% per step, and the angle is projected (wrapped) onto [-pi/2, 3pi/2)
after every sub-step and at reset; the velocity is untouched.

Termination. Each step ends the episode with probability ``termination_prob``, drawn
from a key carried in ``state.info["key"]``; ``done`` is then 1. A terminated episode
is a reset to the initial-state distribution (this is how REPS reads it: the expected
next-state features are (1-p) phi(s') + p E_{s0}[phi(s0)]). The env does not reset
itself: on ``done`` it still returns the physical successor s' in ``obs``, and the
caller (a rollout, or brax's ``AutoResetWrapper``) starts the next episode with
``reset``. Stepping on after ``done`` simply continues the physics.

``state.info`` holds ``"key"`` (the termination key), ``"prev_action"`` (a_{t-1},
clipped) and ``"action"`` (the clipped a_t of the last step, 0 after reset).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

from gexplore.fields import check_fields, field

XML_PATH = Path(__file__).resolve().parent / "pendulum.xml"
BACKENDS = ("analytic", "mjx")
# Inertia about the centre of mass (kg m^2); the MJCF needs a positive value, the
# analytic backend adds the same to m l^2 so that both integrate the same equation.
CM_INERTIA = 1e-6


@dataclasses.dataclass(frozen=True)
class PendulumConfig:
    """Settings shared by both pendulum tasks (Sec. 3.3). Units SI, angles in rad.

    mass, length: point mass m on a massless rod of length l.
    friction: c of the friction torque -c xdot.
    gravity: g. dt: control step. substeps: Euler sub-steps per control step (>= 1).
    torque_limit: actions are clipped to [-torque_limit, torque_limit].
    termination_prob: probability in [0, 1) that a step ends the episode.
    x0_mean, x0_std, v0_mean, v0_std: initial state x0 ~ N(x0_mean, x0_std^2),
      xdot0 ~ N(v0_mean, v0_std^2).
    cost_weights: (w_x, w_v, w_a) of r = -(w_x d^2 + w_v xdot^2 + w_a a^2).
    backend: ``"analytic"`` or ``"mjx"``.
    """

    mass: float = field(10.0, low=0.0, low_open=True, unit="kg", doc="point mass m on a massless rod")
    length: float = field(0.5, low=0.0, low_open=True, unit="m", doc="rod length l")
    friction: float = field(0.36, low=0.0, unit="N m s/rad", doc="c of the friction torque -c xdot")
    gravity: float = field(9.81, low=0.0, unit="m/s^2", doc="g")
    dt: float = field(0.05, low=0.0, low_open=True, unit="s", doc="control step")
    substeps: int = field(1, low=1, doc="Euler sub-steps per control step")
    torque_limit: float = field(40.0, low=0.0, low_open=True, unit="N m",
                                doc="actions are clipped to [-torque_limit, torque_limit]")
    termination_prob: float = field(0.1, low=0.0, high=1.0, high_open=True,
                                    doc="probability that a step ends the episode")
    x0_mean: float = field(0.0, unit="rad", doc="mean of the initial angle")
    x0_std: float = field(0.2, low=0.0, unit="rad", doc="std of the initial angle")
    v0_mean: float = field(0.0, unit="rad/s", doc="mean of the initial angular velocity")
    v0_std: float = field(0.5, low=0.0, unit="rad/s", doc="std of the initial angular velocity")
    cost_weights: tuple[float, float, float] = field((10.0, 0.1, 0.001), low=0.0, length=3,
                                                     doc="(w_x, w_v, w_a) of r = -(w_x d^2 + w_v xdot^2 + w_a a^2)")
    backend: str = field("analytic", choices=BACKENDS, doc="physics: the analytic dynamics or MuJoCo MJX")

    def validate(self, prefix: str = "env") -> None:
        """Raises ``ConfigError`` naming the first field outside its allowed range."""
        check_fields(self, prefix)


@dataclasses.dataclass(frozen=True)
class BalanceConfig(PendulumConfig):
    """Balancing (Sec. 3.3): x from upright, hard stop at |x| = angle_limit.

    angle_limit: the stop (rad, > 0). delay: apply 0.5 a_t + 0.5 a_{t-1}.
    """

    angle_limit: float = field(1.0, low=0.0, low_open=True, unit="rad", doc="the hard stop at |x| = angle_limit")
    delay: bool = field(False, doc="apply 0.5 a_t + 0.5 a_{t-1}")


@dataclasses.dataclass(frozen=True)
class SwingUpConfig(PendulumConfig):
    """Underpowered swing-up (Sec. 3.5): starts hanging, x wrapped onto [-pi/2, 3pi/2)."""

    torque_limit: float = field(30.0, low=0.0, low_open=True, unit="N m",
                                doc="actions are clipped to [-torque_limit, torque_limit]")
    termination_prob: float = field(0.02, low=0.0, high=1.0, high_open=True,
                                    doc="probability that a step ends the episode")
    x0_mean: float = field(math.pi, unit="rad", doc="mean of the initial angle (hanging)")
    x0_std: float = field(0.2, low=0.0, unit="rad", doc="std of the initial angle")
    v0_std: float = field(0.0, low=0.0, unit="rad/s", doc="std of the initial angular velocity")


def wrap_angle(x: jax.Array, low: float = -0.5 * math.pi) -> jax.Array:
    """x wrapped onto [low, low + 2 pi); any shape."""
    return jnp.mod(x - low, 2.0 * math.pi) + low


def quadratic_reward(angle, velocity, action, weights) -> jax.Array:
    """r = -(w_x angle^2 + w_v velocity^2 + w_a action^2); scalars or equal shapes."""
    wx, wv, wa = weights
    return -(wx * angle**2 + wv * velocity**2 + wa * action**2)


class _Pendulum(Env):
    """Shared machinery of the two tasks; subclasses define ``_project`` and ``_angle``."""

    config_class = PendulumConfig

    def __init__(self, config: PendulumConfig | None = None, backend: str | None = None):
        config = self.config_class() if config is None else config
        if not isinstance(config, self.config_class):
            raise TypeError(
                f"{type(self).__name__} takes a {self.config_class.__name__}, got {type(config).__name__}"
            )
        if backend is not None:
            config = dataclasses.replace(config, backend=backend)
        config.validate()
        self.config = config
        self._delay = bool(getattr(config, "delay", False))
        if config.backend == "mjx":
            self._mjx_model, self._mjx_data0 = _build_mjx(config)

    # ------------------------------------------------------------------ brax API

    def reset(self, rng: jax.Array) -> State:
        c = self.config
        kx, kv, kterm = jax.random.split(rng, 3)
        x = c.x0_mean + c.x0_std * jax.random.normal(kx, ())
        v = c.v0_mean + c.v0_std * jax.random.normal(kv, ())
        x, v = self._project(x, v)
        obs = jnp.stack([x, v])
        zero = jnp.zeros((), obs.dtype)
        info = {"key": kterm, "prev_action": zero, "action": zero}
        return State(pipeline_state=self._pack(x, v), obs=obs, reward=zero, done=zero, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        dtype = state.obs.dtype
        a = jnp.clip(jnp.reshape(action, ()).astype(dtype), -c.torque_limit, c.torque_limit)
        torque = 0.5 * a + 0.5 * state.info["prev_action"] if self._delay else a
        x, v = state.obs[0], state.obs[1]
        reward = quadratic_reward(self._angle(x), v, a, c.cost_weights).astype(dtype)
        ps = state.pipeline_state
        for _ in range(c.substeps):
            ps = self._substep(ps, torque)
        nx, nv = self._unpack(ps)
        key, sub = jax.random.split(state.info["key"])
        done = (jax.random.uniform(sub, ()) < c.termination_prob).astype(dtype)
        info = {**state.info, "key": key, "prev_action": a, "action": a}
        return state.replace(
            pipeline_state=ps, obs=jnp.stack([nx, nv]).astype(dtype), reward=reward, done=done, info=info
        )

    @property
    def observation_size(self) -> int:
        return 2

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return self.config.backend

    @property
    def termination_prob(self) -> float:
        return self.config.termination_prob

    # --------------------------------------------------------------- physics

    def _substep(self, ps, torque):
        """One Euler sub-step followed by the task's projection (limit or wrap)."""
        if self.config.backend == "analytic":
            x, v = _euler_analytic(self.config, ps[0], ps[1], torque)
            return jnp.stack(self._project(x, v))
        from mujoco import mjx

        d = mjx.step(self._mjx_model, ps.replace(ctrl=jnp.reshape(torque, (1,)).astype(ps.ctrl.dtype)))
        x, v = self._project(d.qpos[0], d.qvel[0])
        return d.replace(qpos=d.qpos.at[0].set(x), qvel=d.qvel.at[0].set(v))

    def _pack(self, x, v):
        if self.config.backend == "analytic":
            return jnp.stack([x, v])
        d = self._mjx_data0
        return d.replace(qpos=d.qpos.at[0].set(x), qvel=d.qvel.at[0].set(v))

    def _unpack(self, ps):
        if self.config.backend == "analytic":
            return ps[0], ps[1]
        return ps.qpos[0], ps.qvel[0]

    def _project(self, x, v):
        raise NotImplementedError

    def _angle(self, x):
        raise NotImplementedError


def _euler_analytic(c: PendulumConfig, x, v, torque):
    """Semi-implicit Euler: v' = v + h a(x, v, u), x' = x + h v' (MuJoCo Euler, no eulerdamp)."""
    h = c.dt / c.substeps
    inertia = c.mass * c.length**2 + CM_INERTIA
    acc = (c.mass * c.gravity * c.length * jnp.sin(x) - c.friction * v + torque) / inertia
    v = v + h * acc
    return x + h * v, v


def _build_mjx(c: PendulumConfig):
    """The MJX model of ``pendulum.xml`` with the config's physics written in, and a blank Data."""
    import mujoco
    from mujoco import mjx

    model = mujoco.MjModel.from_xml_path(str(XML_PATH))
    body = model.body("pole").id
    model.body_mass[body] = c.mass
    model.body_ipos[body] = (0.0, 0.0, c.length)
    model.body_inertia[body] = (CM_INERTIA, CM_INERTIA, CM_INERTIA)
    model.dof_damping[0] = c.friction
    model.opt.gravity[:] = (0.0, 0.0, -c.gravity)
    model.opt.timestep = c.dt / c.substeps
    mujoco.mj_setConst(model, mujoco.MjData(model))
    mjx_model = mjx.put_model(model)
    return mjx_model, mjx.make_data(mjx_model)


class PendulumBalance(_Pendulum):
    """Inverted-pendulum balancing (Sec. 3.3); ``obs`` = s = [x, xdot], x from upright.

    ``PendulumBalance(BalanceConfig(delay=True), backend="mjx")``; the ``backend``
    argument, when given, overrides ``config.backend``.
    """

    config_class = BalanceConfig

    def _project(self, x, v):
        lim = self.config.angle_limit
        outward = (x > lim) & (v > 0) | (x < -lim) & (v < 0)
        return jnp.clip(x, -lim, lim), jnp.where(outward, jnp.zeros_like(v), v)

    def _angle(self, x):
        return x


class PendulumSwingUp(_Pendulum):
    """Underpowered swing-up (Sec. 3.5); ``obs`` = [x, xdot] with x in [-pi/2, 3pi/2)."""

    config_class = SwingUpConfig

    def _project(self, x, v):
        return wrap_angle(x), v

    def _angle(self, x):
        return wrap_angle(x, -math.pi)
