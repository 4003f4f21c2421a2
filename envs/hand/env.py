"""`TactileHand`: the in-hand grip-switching task of paper Sec. 3.7 in MJX.

The model (hand.xml) is a downward-pointing hand: a fixed-target thumb opposed to an
index and a middle finger, each a proximal motor hinge plus a passive, springy distal
hinge, holding a 50 g box under gravity. Only the three fingertip-block contacts exist
(three sphere-box slots).

Timing (paper: "The internal PD controller of the hand runs at 100Hz, the desired joint
position is set by the learned policy at 20Hz"):

    physics step       2 ms   (mjx.step)
    PD tick           10 ms   torque computed from the state, held for 5 physics steps
    policy step       50 ms   targets held for 5 PD ticks = one `step` call
    rollout          1.5 s    30 policy steps (`HORIZON`)

Action (2,): PD targets (rad) of the index and middle proximal joints, in
[action_low, action_high] = [-0.3, 1.0] by default. Values outside are clipped to that
range (the joints' travel; the model itself has no joint-limit constraints, which would
add solver rows). The thumb's proximal joint is held by the same PD loop at the fixed
target `thumb_target`.

Observation (2,): the index and middle proximal joint angles (rad).

Reward (paper Sec. 3.7):
    r = -sum (z - z_d)^2 - w_j sum (j - j_d)^2 - w_c * #(tips whose contact is wrong)
with z the (3, 18) tactile arrays, j the six hinge angles, z_d, j_d and the contact
pattern of the target grip (grips.json); w_j = 3000, w_c = 150 by default.

Flags in `state.info` (both latch: once set they stay set for the rollout):
  dropped   the block centre is more than `drop_depth` (3 cm) below the grasp centre or
            more than `drop_radius` (5 cm) from it horizontally. There is no floor, so
            a dropped block keeps falling; the episode goes on and the reward (wrong
            contacts, empty tactile arrays) penalises it.
  unstable  the physics produced a non-finite state, a block faster than
            `max_block_speed` (25 m/s; free fall reaches 14.7 m/s in 1.5 s) or a joint
            speed above `max_joint_speed`. From that step on the env returns the last
            finite state unchanged (obs and reward stay finite) and `done` = 1: a learner
            should drop such rollouts rather than learn from them.

`done` is the unstable flag only: ending episodes on a drop would hide the drop's
negative rewards from a learner summing a masked return.

PD loop: tau = kp (target - q) - kd qd, clipped to +-1 N m, computed from the state at
each tick and held (zero-order hold) for the tick's 5 physics steps. Index and middle:
kp 1.5 N m/rad, kd 0.1 N m s/rad; thumb: kp 3.0, kd 0.15 at target 0.6 rad. With the
proximal armature of 0.002 kg m^2 (hand.xml) the loops are damped at ratio ~0.9 and
settle in ~0.15 s (3 policy steps); the discrete 10 ms loop is stable at these gains.
Grip forces (recorded grips): thumb ~6.7 N against ~3.3 N per finger in the
three-finger grip, ~4.4 N per tip in a two-finger grip. Held with constant targets
for a 1.5 s rollout, the three-finger grip drifts 0.5 mm and turns 0.014 rad; a
two-finger grip creeps (MuJoCo's soft friction; C MuJoCo gives the same): the block
slides 1.8 mm and turns 0.19 rad about the pinch line.

Known issue (jaxlib 0.10.2, XLA:CPU on a 2-core machine): the vmapped rollout at width
1024 deadlocks in XLA's CPU runtime unless XLA_FLAGS contains
--xla_cpu_enable_concurrency_optimized_scheduler=false, which ``python -m gexplore.sweep``
adds for MJX configs (gexplore.sweep.cli_xla_flags); widths up to 256 run without it.

Why `brax.envs.base.Env` driving `mujoco.mjx` directly rather than `PipelineEnv`: the
nested 2 ms / 10 ms / 50 ms loops need the PD torque recomputed inside the frame loop,
and brax's MJX pipeline state adds world-frame transforms we do not use; driving mjx
directly keeps `pipeline_state` a plain `mjx.Data` and the step one scan.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from gexplore.envs.hand import grips as grips_lib
from gexplore.envs.hand import tactile as tactile_lib
from gexplore.errors import ConfigError
from gexplore.fields import check_fields, field

HORIZON = 30
FINGERS = ("thumb", "index", "middle")
HINGES = tuple(f"{f}_{p}" for f in FINGERS for p in ("proximal", "distal"))


def _check_range(name, value, low, high, low_open=False, high_open=False):
    """Raises ValueError naming `name` and the range unless low <(=) value <(=) high."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number; got {value!r}") from None
    ok = math.isfinite(v) and (v > low if low_open else v >= low) and (v < high if high_open else v <= high)
    if not ok:
        lb = "(" if low_open else "["
        rb = ")" if high_open else "]"
        raise ValueError(f"{name} must be in {lb}{low}, {high}{rb}; got {value!r}")


@dataclasses.dataclass(frozen=True)
class HandPhysics:
    """Controller and safety constants of the hand (static: they shape the program),
    declared once: the env takes this, and the ``[env]`` table of a sweep
    (:class:`HandConfig`) holds these fields beside the reward weights.

    Attributes:
      kp_finger, kd_finger: PD gains of the index and middle proximal joints
        (N m / rad, N m s / rad). With the 0.002 kg m^2 armature: damping ratio ~0.9.
      kp_thumb, kd_thumb: PD gains of the thumb's proximal joint (stiffer: it opposes
        two fingers).
      thumb_target: the thumb's fixed PD target (rad).
      torque_limit: |PD torque| cap (N m).
      physics_steps_per_tick: 2 ms physics steps per PD tick (5 -> 100 Hz).
      ticks_per_step: PD ticks per policy step (5 -> 20 Hz).
      action_low, action_high: allowed PD targets of index and middle (rad).
      drop_depth, drop_radius: the `dropped` test (m, relative to the grasp centre).
      max_block_speed: block speed (m/s) above which the state counts as unstable.
      max_joint_speed: hinge speed (rad/s) above which the state counts as unstable.

    Those in `GRIP_SHAPING_PHYSICS` shape the recorded grips (`check_grips_match`).
    Checked by :meth:`validate` (the env calls it), not on construction.
    """

    kp_finger: float = field(1.5, low=0.0, high=100.0, low_open=True, unit="N m/rad",
                             doc="PD gain of the index and middle proximal joints")
    kd_finger: float = field(0.1, low=0.0, high=10.0, unit="N m s/rad",
                             doc="PD damping of the index and middle proximal joints")
    kp_thumb: float = field(3.0, low=0.0, high=100.0, low_open=True, unit="N m/rad",
                            doc="PD gain of the thumb's proximal joint")
    kd_thumb: float = field(0.15, low=0.0, high=10.0, unit="N m s/rad", doc="PD damping of the thumb's proximal joint")
    thumb_target: float = field(0.6, low=-0.3, high=1.0, unit="rad", doc="the thumb's fixed PD target")
    torque_limit: float = field(1.0, low=0.0, high=10.0, low_open=True, unit="N m", doc="|PD torque| cap")
    physics_steps_per_tick: int = field(5, low=1, high=100, doc="2 ms physics steps per PD tick")
    ticks_per_step: int = field(5, low=1, high=100, doc="PD ticks per policy step")
    action_low: float = field(-0.3, low=-0.5, high=1.2, unit="rad",
                              doc="lowest PD target of index and middle (< action_high)")
    action_high: float = field(1.0, low=-0.5, high=1.2, unit="rad", doc="highest PD target of index and middle")
    drop_depth: float = field(0.03, low=0.0, high=1.0, low_open=True, unit="m",
                              doc="depth below the grasp centre at which the block counts as dropped")
    drop_radius: float = field(0.05, low=0.0, high=1.0, low_open=True, unit="m",
                               doc="distance from the grasp centre at which the block counts as dropped")
    max_block_speed: float = field(25.0, low=0.0, high=1e4, low_open=True, unit="m/s",
                                   doc="block speed above which the state counts as unstable")
    max_joint_speed: float = field(500.0, low=0.0, high=1e5, low_open=True, unit="rad/s",
                                   doc="hinge speed above which the state counts as unstable")

    def validate(self, prefix: str = "physics") -> None:
        """Raises ConfigError naming `<prefix>.<field>` and its allowed range, or the
        rule action_low < action_high."""
        check_fields(self, prefix)
        if not self.action_low < self.action_high:
            raise ConfigError(f"{prefix}.action_low must be < {prefix}.action_high ({self.action_high!r}), "
                              f"got {self.action_low!r}")

    @property
    def physics_steps_per_policy_step(self) -> int:
        return self.physics_steps_per_tick * self.ticks_per_step


class HandLayout(NamedTuple):
    """Static indices into the model (numpy, baked into the program).

    hinge_qpos: (6,) qpos addresses of the hinges, order `HINGES`.
    hinge_dof: (6,) qvel addresses of the hinges.
    proximal_qpos, proximal_dof: (3,) the proximal joints (thumb, index, middle).
    block_qpos: int, first qpos address of the block's free joint (pos 3, quat 4).
    block_dof: int, first qvel address of the block's free joint (lin 3, ang 3).
    tip_geoms: (3,) tip geom ids (thumb, index, middle).
    tip_radius: (3,) tip sphere radii.
    grasp_centre: (3,) the block's initial position in hand.xml (world frame).
    """

    hinge_qpos: np.ndarray
    hinge_dof: np.ndarray
    proximal_qpos: np.ndarray
    proximal_dof: np.ndarray
    block_qpos: int
    block_dof: int
    tip_geoms: np.ndarray
    tip_radius: np.ndarray
    grasp_centre: np.ndarray


def load_mj_model(path: str = grips_lib.XML_PATH) -> mujoco.MjModel:
    """The C MuJoCo model of the hand."""
    return mujoco.MjModel.from_xml_path(path)


def hand_layout(mj: mujoco.MjModel) -> HandLayout:
    """Looks up the static indices of `HandLayout` by name."""
    hinge_qpos = np.array([mj.jnt_qposadr[mj.joint(n).id] for n in HINGES])
    hinge_dof = np.array([mj.jnt_dofadr[mj.joint(n).id] for n in HINGES])
    block_j = mj.joint("block").id
    tips = np.array([mj.geom(f"{f}_tip").id for f in FINGERS])
    return HandLayout(
        hinge_qpos=hinge_qpos,
        hinge_dof=hinge_dof,
        proximal_qpos=hinge_qpos[0::2],
        proximal_dof=hinge_dof[0::2],
        block_qpos=int(mj.jnt_qposadr[block_j]),
        block_dof=int(mj.jnt_dofadr[block_j]),
        tip_geoms=tips,
        tip_radius=np.array(mj.geom_size[tips, 0]),
        grasp_centre=np.array(mj.body("block").pos),
    )


def tactile_elements(layout: HandLayout, settings: tactile_lib.TactileSettings) -> np.ndarray:
    """(3, 18, 3) element positions of (thumb, index, middle) in their tip frames."""
    signs = (1.0, -1.0, -1.0)  # the thumb closes along its local +x, the others along -x
    return np.stack(
        [tactile_lib.element_positions(float(r), s, settings) for r, s in zip(layout.tip_radius, signs)]
    )


def pd_torque(q: jax.Array, qd: jax.Array, target: jax.Array, physics: HandPhysics) -> jax.Array:
    """PD torques of the three proximal joints (thumb, index, middle).

    Args:
      q, qd: (3,) proximal joint angles (rad) and speeds (rad/s).
      target: (3,) PD targets (rad).

    Returns:
      (3,) torques (N m), clipped to +-torque_limit.
    """
    kp = jnp.array([physics.kp_thumb, physics.kp_finger, physics.kp_finger], q.dtype)
    kd = jnp.array([physics.kd_thumb, physics.kd_finger, physics.kd_finger], q.dtype)
    tau = kp * (target - q) - kd * qd
    return jnp.clip(tau, -physics.torque_limit, physics.torque_limit)


# The fields of mjx.Data that MJX's Euler and implicit-fast integration changes.
INTEGRATED = ("qpos", "qvel", "act", "time", "qacc_warmstart")


def integrator(m: mjx.Model):
    """The integration half of `mjx.step` for the model's integrator: `f(m, d)` on
    forwarded data (`mjx.step(m, d)` is `f(m, mjx.forward(m, d))`); it changes the
    fields :data:`INTEGRATED` only."""
    kinds = {int(mujoco.mjtIntegrator.mjINT_EULER): mjx.euler, int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST): mjx.implicit}
    kind = int(m.opt.integrator)
    if kind not in kinds:
        raise ValueError(f"opt.integrator: the hand integrates with euler or implicitfast, got {kind}")
    return kinds[kind]


def advance(
    m: mjx.Model, d: mjx.Data, target: jax.Array, physics: HandPhysics, layout: HandLayout
) -> mjx.Data:
    """One policy step of physics: `ticks_per_step` PD ticks of `physics_steps_per_tick`
    mjx steps each, with the PD torque held between ticks; ends with `mjx.forward` so
    that contacts and forces in the result belong to its pose.

    The N = ticks x steps mjx steps and the final forward run as one loop of N + 1
    slots, each a forward followed (in the first N) by the integration: the program
    then holds one copy of MuJoCo's forward dynamics instead of two, which is most of
    what a rollout program traces and compiles. The operations and their order are
    those of N `mjx.step` calls and one `mjx.forward`.

    Args:
      m: mjx model. d: mjx data (unbatched).
      target: (3,) PD targets of the thumb, index and middle proximal joints (rad).

    Returns:
      The data 25 physics steps (50 ms) later.
    """
    integrate = integrator(m)
    steps = physics.physics_steps_per_tick
    n = steps * physics.ticks_per_step

    def slot(d, j):
        tau = pd_torque(d.qpos[layout.proximal_qpos], d.qvel[layout.proximal_dof], target, physics)
        d = d.replace(ctrl=jnp.where((j % steps == 0) & (j < n), tau.astype(d.ctrl.dtype), d.ctrl))
        d = mjx.forward(m, d)
        stepped = integrate(m, d)
        return stepped.replace(**{f: jnp.where(j < n, getattr(stepped, f), getattr(d, f)) for f in INTEGRATED}), None

    d, _ = jax.lax.scan(slot, d, jnp.arange(n + 1))
    return d


def hand_reward(
    tactile: jax.Array,
    joints: jax.Array,
    contact: jax.Array,
    goal_tactile: jax.Array,
    goal_joints: jax.Array,
    goal_contact: jax.Array,
    w_joint: float,
    w_contact: float,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Reward of paper Sec. 3.7: r = -|z - z_d|^2 - w_j |j - j_d|^2 - w_c #wrong contacts.

    Args:
      tactile, goal_tactile: (3, 18) z and z_d.
      joints, goal_joints: (6,) j and j_d (rad).
      contact, goal_contact: (3,) bool tip contact states.

    Returns:
      reward (scalar) and its three (non-positive) terms.
    """
    r_tactile = -jnp.sum((tactile - goal_tactile) ** 2)
    r_joint = -w_joint * jnp.sum((joints - goal_joints) ** 2)
    r_contact = -w_contact * jnp.sum(contact != goal_contact).astype(tactile.dtype)
    terms = {"reward_tactile": r_tactile, "reward_joint": r_joint, "reward_contact": r_contact}
    return r_tactile + r_joint + r_contact, terms


class TactileHand(Env):
    """Grip switching with a tactile hand (paper Sec. 3.7), as a brax Env on MJX.

    Args:
      w_joint: joint-distance weight w_j (>= 0; paper 3000).
      w_contact: penalty w_c per tip with the wrong contact state (>= 0; paper 150).
      physics: `HandPhysics` (PD gains, timing, action range, flag thresholds).
      tactile: `tactile.TactileSettings` (RBF width, force scale, clip).
      grips: a `grips.GripSet`; default: the committed grips.json.
      strict_grips: refuse grips recorded with other physics/tactile settings or another
        hand.xml (their targets would not be reachable as recorded).

    `reset(rng)` draws the target grip uniformly and the start grip uniformly among the
    other two; `reset_with(rng, start_grip, target_grip)` takes them (traced int
    scalars; vmap it over `grips.balanced_grip_pairs` for equal target counts).

    State (unbatched shapes): pipeline_state mjx.Data; obs (2,) index and middle
    proximal angles; reward (); done () float, 1 once unstable; metrics
    {reward_tactile, reward_joint, reward_contact} (); info:
      tactile (3, 18)     tactile arrays of thumb, index, middle, in [0, 7]
      contact (3,) bool   tip touches the block
      normal_force (3,)   summed normal force per tip (N)
      joints (6,)         hinge angles (thumb, index, middle x proximal, distal), rad
      block_pos (3,)      block centre, world frame (m)
      block_quat (4,)     block orientation (w, x, y, z)
      dropped () bool     latched drop flag (module docstring)
      unstable () bool    latched instability flag (module docstring)
      start_grip, target_grip () int32
      pd_target (2,)      the clipped index and middle targets last applied (rad)
      steps () int32      policy steps taken
      rng (2,) uint32     the key given to reset
    """

    def __init__(
        self,
        w_joint: float = 3000.0,
        w_contact: float = 150.0,
        physics: HandPhysics | None = None,
        tactile: tactile_lib.TactileSettings | None = None,
        grips: grips_lib.GripSet | None = None,
        strict_grips: bool = True,
    ):
        _check_range("w_joint", w_joint, 0.0, 1e9)
        _check_range("w_contact", w_contact, 0.0, 1e9)
        self.w_joint = float(w_joint)
        self.w_contact = float(w_contact)
        self.physics = HandPhysics() if physics is None else physics
        self.tactile_settings = tactile_lib.TactileSettings() if tactile is None else tactile
        if not isinstance(self.physics, HandPhysics):
            raise ValueError(f"physics must be a HandPhysics; got {type(self.physics).__name__}")
        self.physics.validate("physics")
        if not isinstance(self.tactile_settings, tactile_lib.TactileSettings):
            raise ValueError(f"tactile must be a TactileSettings; got {type(self.tactile_settings).__name__}")
        self.mj_model = load_mj_model()
        self.layout = hand_layout(self.mj_model)
        self.mjx_model = mjx.put_model(self.mj_model)
        self.elements = tactile_elements(self.layout, self.tactile_settings)
        self.grips = grips_lib.load_grips() if grips is None else grips
        if strict_grips:
            check_grips_match(self.grips, self.physics, self.tactile_settings)
        self._template = mjx.make_data(self.mjx_model)
        self.dt = self.mj_model.opt.timestep * self.physics.physics_steps_per_policy_step
        self.horizon = HORIZON

    # brax Env interface -------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return 2

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> State:
        """A rollout start with a random (start, target) pair, start != target."""
        k_target, k_start, k_rest = jax.random.split(rng, 3)
        target = jax.random.randint(k_target, (), 0, grips_lib.N_GRIPS)
        start = (target + jax.random.randint(k_start, (), 1, grips_lib.N_GRIPS)) % grips_lib.N_GRIPS
        return self.reset_with(k_rest, start, target)

    def reset_with(self, rng: jax.Array, start_grip: jax.Array, target_grip: jax.Array) -> State:
        """A rollout start settled in `start_grip`, rewarded towards `target_grip`.

        Args:
          rng: PRNG key (kept in info for learners; the start state is deterministic:
            the recorded settled qpos, qvel and PD torques of the start grip).
          start_grip, target_grip: int scalars in {0, 1, 2} (see grips.GRIP_NAMES);
            traced values are fine (out-of-range values are clamped by the gather).
        """
        start_grip = jnp.asarray(start_grip, jnp.int32)
        target_grip = jnp.asarray(target_grip, jnp.int32)
        dtype = self._template.qpos.dtype
        d = jax.tree.map(lambda x: jnp.asarray(x)[start_grip], self.start_data)
        prev_target = jnp.asarray(self.grips.pd_targets, dtype)[start_grip, 1:]
        info = {
            "rng": rng,
            "start_grip": start_grip,
            "target_grip": target_grip,
            "steps": jnp.zeros((), jnp.int32),
            "pd_target": prev_target,
            "dropped": jnp.zeros((), bool),
            "unstable": jnp.zeros((), bool),
        }
        return self._observe(d, info, jnp.zeros((), bool), ~self._is_sane(d))

    @functools.cached_property
    def start_data(self) -> mjx.Data:
        """The forwarded data of the recorded grips (leaves with a leading (3,) grip axis):
        `mjx.forward` of their settled qpos, qvel and PD torques, computed once.

        `reset_with` gathers from it, so a rollout program holds no forward of its own
        for the reset, and every leaf of a batched start state is batched (a vmapped
        time loop then traces its body once).
        """
        # compiled ahead and called with concrete arrays, it runs at once even when first
        # needed inside a trace; one grip at a time (unbatched, it compiles in a third of
        # the time) and on the CPU (a GPU compiler autotunes the forward's many small
        # kernels: 44 s on one H200)
        on_cpu = jax.sharding.SingleDeviceSharding(jax.devices("cpu")[0])
        dtype = self._template.qpos.dtype
        forward = lambda m, d, q, v, c: mjx.forward(m, d.replace(qpos=q, qvel=v, ctrl=c))
        host = lambda tree: jax.tree.map(np.asarray, tree)                  # concrete, also inside a trace
        model, template = host(self.mjx_model), host(self._template)
        recorded = [np.asarray(a, dtype) for a in (self.grips.qpos, self.grips.qvel, self.grips.ctrl)]
        spec = lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype, sharding=on_cpu)
        args = lambda g: (model, template, *(a[g] for a in recorded))
        compiled = jax.jit(forward).lower(*jax.tree.map(spec, args(0))).compile()
        grips = [host(compiled(*args(g))) for g in range(grips_lib.N_GRIPS)]
        return jax.tree.map(lambda *leaves: np.stack(leaves), *grips)

    def step(self, state: State, action: jax.Array) -> State:
        """One policy step (50 ms): clip the two targets, run 5 PD ticks x 5 physics steps.

        Args:
          state: from `reset`, `reset_with` or `step`.
          action: (2,) PD targets of index and middle proximal joints (rad).
        """
        d0 = state.pipeline_state
        action = jnp.asarray(action, d0.qpos.dtype).reshape(2)
        finger_target = jnp.clip(action, self.physics.action_low, self.physics.action_high)
        target = jnp.concatenate([jnp.full((1,), self.physics.thumb_target, d0.qpos.dtype), finger_target])
        d1 = advance(self.mjx_model, d0, target, self.physics, self.layout)
        bad = state.info["unstable"] | ~self._is_sane(d1)
        d = jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), d0, d1)
        info = dict(state.info)
        info["steps"] = state.info["steps"] + 1
        info["pd_target"] = jnp.where(bad, state.info["pd_target"], finger_target)
        return self._observe(d, info, state.info["dropped"], bad)

    # helpers ------------------------------------------------------------------------
    def _is_sane(self, d: mjx.Data) -> jax.Array:
        """Finite state, block speed and joint speeds within the unstable thresholds."""
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        b = self.layout.block_dof
        speed = jnp.linalg.norm(d.qvel[b : b + 3])
        joint_speed = jnp.max(jnp.abs(d.qvel[self.layout.hinge_dof]))
        return finite & (speed <= self.physics.max_block_speed) & (joint_speed <= self.physics.max_joint_speed)

    def block_dropped(self, block_pos: jax.Array) -> jax.Array:
        """The drop test on a (3,) block centre (world frame); bool scalar."""
        c = jnp.asarray(self.layout.grasp_centre, block_pos.dtype)
        below = block_pos[2] < c[2] - self.physics.drop_depth
        away = jnp.linalg.norm(block_pos[:2] - c[:2]) > self.physics.drop_radius
        return below | away

    def _observe(self, d: mjx.Data, info: dict, dropped_before: jax.Array, unstable: jax.Array) -> State:
        """Builds the State (obs, reward, info) from forwarded data."""
        sensing = tactile_lib.sense(
            self.mjx_model,
            d,
            jnp.asarray(self.layout.tip_geoms),
            jnp.asarray(self.elements, d.qpos.dtype),
            self.tactile_settings,
        )
        joints = d.qpos[self.layout.hinge_qpos]
        bq = self.layout.block_qpos
        block_pos = d.qpos[bq : bq + 3]
        g = info["target_grip"]
        dtype = d.qpos.dtype
        reward, terms = hand_reward(
            sensing.tactile,
            joints,
            sensing.contact,
            jnp.asarray(self.grips.tactile, dtype)[g],
            jnp.asarray(self.grips.joints, dtype)[g],
            jnp.asarray(self.grips.contact)[g],
            self.w_joint,
            self.w_contact,
        )
        info = dict(info)
        info.update(
            tactile=sensing.tactile,
            contact=sensing.contact,
            normal_force=sensing.normal_force,
            joints=joints,
            block_pos=block_pos,
            block_quat=d.qpos[bq + 3 : bq + 7],
            dropped=dropped_before | self.block_dropped(block_pos),
            unstable=unstable,
        )
        obs = d.qpos[self.layout.proximal_qpos[1:]]
        return State(
            pipeline_state=d,
            obs=obs,
            reward=reward,
            done=unstable.astype(dtype),
            metrics=terms,
            info=info,
        )


# The physics settings that shape a recorded (settled) grip; the others (action range,
# flag thresholds) can change without re-recording.
GRIP_SHAPING_PHYSICS = (
    "kp_finger",
    "kd_finger",
    "kp_thumb",
    "kd_thumb",
    "thumb_target",
    "torque_limit",
    "physics_steps_per_tick",
)


def settings_record(physics: HandPhysics, tactile: tactile_lib.TactileSettings) -> dict[str, Any]:
    """The settings a grips file is recorded with (JSON-ready)."""
    return {"physics": dataclasses.asdict(physics), "tactile": dataclasses.asdict(tactile)}


def check_grips_match(
    grips: grips_lib.GripSet, physics: HandPhysics, tactile: tactile_lib.TactileSettings
) -> None:
    """Raises ValueError unless `grips` were recorded for this hand.xml, these tactile
    settings and these `GRIP_SHAPING_PHYSICS` settings."""
    if grips.model_sha256 != grips_lib.xml_sha256():
        raise ValueError(
            "grips were recorded for another hand.xml (model_sha256 differs); "
            "re-record them with `python -m gexplore.envs.hand.make_grips`"
        )
    want = settings_record(physics, tactile)
    for group, values in want.items():
        have: Mapping[str, Any] = grips.settings.get(group, {})
        for key, value in values.items():
            if group == "physics" and key not in GRIP_SHAPING_PHYSICS:
                continue
            if have.get(key) != value:
                raise ValueError(
                    f"grips were recorded with {group}.{key}={have.get(key)!r}, the env has "
                    f"{value!r}; re-record them with `python -m gexplore.envs.hand.make_grips` "
                    "or pass strict_grips=False"
                )


# ------------------------------------------------------------------ config for sweeps


@dataclasses.dataclass(frozen=True)
class HandConfig(HandPhysics):
    """The `[env]` table of a tactile-hand experiment (task "tactile_hand"): the fields
    of `HandPhysics` (the PD loop, the action range, the flag thresholds; declared
    there once) and these.

    Attributes (defaults: paper Sec. 3.7):
      w_joint: joint-distance weight w_j of the reward (>= 0; paper 3000).
      w_contact: wrong-contact penalty w_c per tip (>= 0; paper 150).
      strict_grips: refuse grips recorded with other settings: those of
        `GRIP_SHAPING_PHYSICS` must then equal the values grips.json was recorded with
        (else re-record it with `python -m gexplore.envs.hand.make_grips`).

    The tactile constants stay at `TactileSettings()` (the grips are recorded with them).
    """

    w_joint: float = field(3000.0, low=0.0, high=1e9, doc="joint-distance weight w_j of the reward (paper 3000)")
    w_contact: float = field(150.0, low=0.0, high=1e9, doc="wrong-contact penalty w_c per tip (paper 150)")
    strict_grips: bool = field(True, doc="refuse grips recorded with other settings")

    def physics(self) -> HandPhysics:
        """The `HandPhysics` of these settings."""
        return HandPhysics(**{f.name: getattr(self, f.name) for f in dataclasses.fields(HandPhysics)})

    def validate(self, prefix: str = "env") -> None:
        """Raises ConfigError naming `<prefix>.<field>` and its allowed range."""
        super().validate(prefix)
        if self.strict_grips:
            recorded = grips_lib.load_grips().settings.get("physics", {})
            for name in GRIP_SHAPING_PHYSICS:
                have = getattr(self, name)
                if name in recorded and recorded[name] != have:
                    raise ConfigError(
                        f"{prefix}.{name} must equal the value grips.json was recorded with "
                        f"({recorded[name]!r}) while {prefix}.strict_grips is true; got {have!r} "
                        "(re-record the grips with `python -m gexplore.envs.hand.make_grips`)"
                    )


class ConfiguredTactileHand(TactileHand):
    """`TactileHand` built from a `HandConfig` (the env class of task "tactile_hand").

    `ConfiguredTactileHand(HandConfig(...))`; the config is kept as `.config`.
    """

    def __init__(self, config: HandConfig | None = None):
        config = HandConfig() if config is None else config
        if not isinstance(config, HandConfig):
            raise ValueError(f"config must be a HandConfig; got {type(config).__name__}")
        config.validate("env")
        super().__init__(
            w_joint=config.w_joint,
            w_contact=config.w_contact,
            physics=config.physics(),
            strict_grips=config.strict_grips,
        )
        self.config = config
