"""Tests of the tactile hand env (envs/hand, paper Sec. 3.7).

MJX compiles of this contact model take tens of seconds on a CPU, so the module
shares three compiled programs: a vmapped reset, a vmapped 30-step rollout (batch
`B`), and a vmapped contact readout. Every rollout test reads the outputs of the
one batch below; each lane is one scenario.
"""

import json

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from gexplore.envs.hand import env as env_lib
from gexplore.envs.hand import grips as grips_lib
from gexplore.envs.hand import tactile as tactile_lib
from gexplore.envs.hand.env import HORIZON, HandPhysics, TactileHand

B = 8
# lane: (start grip, target grip, constant action)
LANES = {
    "hold_three": (0, 0, (0.6, 0.6)),
    "open_all": (0, 0, (-0.3, -0.3)),
    "squeeze": (0, 0, (1.0, 1.0)),
    "lift_index": (0, 1, (-0.1, 0.6)),
    "lift_middle": (0, 2, (0.6, -0.1)),
    "regrip_from_1": (1, 0, (0.6, 0.6)),
    "out_of_range": (0, 0, (5.0, -5.0)),
    "in_range_equivalent": (0, 0, (1.0, -0.3)),
}
LANE = {name: i for i, name in enumerate(LANES)}
assert len(LANES) == B


@pytest.fixture(scope="module")
def env():
    return TactileHand()


@pytest.fixture(scope="module")
def programs(env):
    reset = jax.jit(jax.vmap(env.reset_with))

    def rollout(state, actions):
        def body(s, a):
            s = env.step(s, a)
            return s, s

        return jax.lax.scan(body, state, actions)

    # vmap over the batch; the scan inside runs over time (axis 1 of `actions`)
    return reset, jax.jit(jax.vmap(rollout))


@pytest.fixture(scope="module")
def batch(programs):
    reset, rollout = programs
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    start = jnp.array([v[0] for v in LANES.values()], jnp.int32)
    target = jnp.array([v[1] for v in LANES.values()], jnp.int32)
    actions = jnp.broadcast_to(
        jnp.array([v[2] for v in LANES.values()], jnp.float32)[:, None, :], (B, HORIZON, 2)
    )
    s0 = reset(keys, start, target)
    final, traj = rollout(s0, actions)
    return s0, final, jax.device_get(traj)


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_three_finger_grip_holds_block_for_a_rollout(batch):
    s0, _, traj = batch
    i = LANE["hold_three"]
    pos = traj.info["block_pos"][i]  # (30, 3)
    assert not traj.info["dropped"][i].any()
    assert not traj.info["unstable"][i].any()
    assert traj.info["contact"][i].all()  # all three tips touch at every step
    drift = np.linalg.norm(pos - np.asarray(s0.info["block_pos"][i]), axis=-1)
    assert drift.max() < 2e-3, drift.max()


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_lifting_one_finger_keeps_the_block_in_a_two_finger_grip(batch):
    _, _, traj = batch
    for lane, touching in (("lift_index", [True, False, True]), ("lift_middle", [True, True, False])):
        i = LANE[lane]
        assert not traj.info["dropped"][i].any(), lane
        np.testing.assert_array_equal(traj.info["contact"][i, -1], touching)


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_opening_the_fingers_drops_the_block(batch):
    _, _, traj = batch
    i = LANE["open_all"]
    assert traj.info["dropped"][i, -1]
    assert not traj.info["unstable"][i].any()
    assert traj.info["block_pos"][i, -1, 2] < 0.0  # fell through where the palm holds it
    # the hold lane is the control: same start, closed targets, not dropped
    assert not traj.info["dropped"][LANE["hold_three"], -1]


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_no_contact_gives_all_zero_tactile(batch):
    _, _, traj = batch
    i = LANE["open_all"]
    assert not traj.info["contact"][i, -1].any()
    np.testing.assert_array_equal(traj.info["tactile"][i, -1], np.zeros((3, 18)))
    # a lifted finger's array is zero while the others read a grip
    j = LANE["lift_index"]
    np.testing.assert_array_equal(traj.info["tactile"][j, -1, 1], np.zeros(18))
    assert traj.info["tactile"][j, -1, 0].max() > 1.0


def test_known_contact_lights_the_nearest_elements_most():
    settings = tactile_lib.TactileSettings()
    elements = tactile_lib.element_positions(0.01, -1.0, settings)  # (18, 3)
    rng = np.random.default_rng(0)
    # contact points on the pad: random element neighbourhoods, projected to the sphere
    points = elements[rng.integers(0, 18, 12)] + rng.normal(0, 0.002, (12, 3))
    points = 0.01 * points / np.linalg.norm(points, axis=1, keepdims=True)

    @jax.jit
    def one(point):
        return tactile_lib.tactile_values(
            jnp.zeros((1, 3)),
            jnp.eye(3)[None],
            jnp.asarray(elements)[None],
            point[None],
            jnp.array([2.0]),
            jnp.array([[True]]),
            settings,
        )[0]

    for p in points:
        values = np.asarray(one(jnp.asarray(p, jnp.float32)))
        dist = np.linalg.norm(elements - p, axis=1)
        order = np.argsort(dist)
        assert np.argmax(values) == order[0]
        # values fall off with distance (nearest first)
        assert np.all(np.diff(values[order]) <= 1e-6)
        assert values[order[-1]] < 0.05 * values[order[0]]


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_tactile_values_stay_in_zero_to_seven(batch):
    _, _, traj = batch
    tac = traj.info["tactile"]
    assert tac.min() >= 0.0 and tac.max() <= 7.0
    # a firm grip reads inside the range without saturating the whole pad
    hold = tac[LANE["hold_three"], -1]
    assert 1.0 < hold.max() < 7.0
    # a huge force saturates at exactly the clip value
    settings = tactile_lib.TactileSettings()
    elements = jnp.asarray(tactile_lib.element_positions(0.01, -1.0, settings))[None]
    big = tactile_lib.tactile_values(
        jnp.zeros((1, 3)), jnp.eye(3)[None], elements, elements[:, 8], jnp.array([1e4]), jnp.array([[True]]), settings
    )
    assert float(big.max()) == 7.0 and float(big.min()) >= 0.0


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_contact_readout_normal_force_matches_c_mujoco(env):
    """The one private-path function against C MuJoCo's mj_contactForce."""
    mj = env.mj_model
    grips = env.grips
    template = mjx.make_data(env.mjx_model)
    # the three recorded grips, the thumb turned 5 mrad (~0.35 mm at the tip) further in
    qpos = grips.qpos.copy()
    qpos[:, env.layout.hinge_qpos[0]] += 0.005

    @jax.jit
    @jax.vmap
    def readout(q, v, u):
        d = mjx.forward(env.mjx_model, template.replace(qpos=q, qvel=v, ctrl=u))
        return tactile_lib.contact_readout(env.mjx_model, d)

    r = jax.device_get(readout(jnp.asarray(qpos, jnp.float32), jnp.asarray(grips.qvel, jnp.float32),
                               jnp.asarray(grips.ctrl, jnp.float32)))
    n_checked = 0
    for g in range(3):
        d = mujoco.MjData(mj)
        d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[g], grips.qvel[g], grips.ctrl[g]
        mujoco.mj_forward(mj, d)
        c_force = {}
        for k in range(d.ncon):
            f = np.zeros(6)
            mujoco.mj_contactForce(mj, d, k, f)
            c_force[frozenset(d.contact.geom[k])] = (f[0], d.contact.pos[k])
        for slot in range(r.dist.shape[1]):
            key = frozenset(r.geom[g, slot].tolist())
            if r.dist[g, slot] < 0:
                f_c, pos_c = c_force.pop(key)
                np.testing.assert_allclose(r.normal_force[g, slot], f_c, rtol=2e-3, atol=2e-3)
                np.testing.assert_allclose(r.pos[g, slot], pos_c, atol=1e-5)
                n_checked += 1
            else:
                assert r.normal_force[g, slot] == 0.0
                assert key not in c_force
        assert not c_force  # C MuJoCo found no contact that MJX missed
    assert n_checked == 3 + 2 + 2


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_reset_and_step_run_under_jit_and_vmap_with_static_shapes(env, programs, batch):
    reset, rollout = programs
    s0, final, traj = batch
    chex.assert_shape(s0.obs, (B, 2))
    chex.assert_shape(traj.obs, (B, HORIZON, 2))
    chex.assert_shape(traj.reward, (B, HORIZON))
    chex.assert_shape(traj.info["tactile"], (B, HORIZON, 3, 18))
    chex.assert_shape(traj.info["contact"], (B, HORIZON, 3))
    chex.assert_shape(traj.info["joints"], (B, HORIZON, 6))
    chex.assert_shape(traj.info["block_pos"], (B, HORIZON, 3))
    chex.assert_shape(traj.info["block_quat"], (B, HORIZON, 4))
    chex.assert_shape(traj.info["dropped"], (B, HORIZON))
    # a step maps a state to a state of the same structure, shapes and dtypes
    out = jax.eval_shape(jax.vmap(env.step), s0, jnp.zeros((B, 2)))
    chex.assert_trees_all_equal_shapes_and_dtypes(out, jax.eval_shape(lambda s: s, s0))
    chex.assert_tree_all_finite((traj.obs, traj.reward, traj.info["tactile"]))
    # new values of the same shapes reuse the compiled programs
    keys = jax.random.split(jax.random.PRNGKey(1), B)
    start, target = grips_lib.balanced_grip_pairs(jax.random.PRNGKey(2), B)
    s1 = reset(keys, start, target)
    rollout(s1, jnp.full((B, HORIZON, 2), 0.5, jnp.float32))
    assert reset._cache_size() == 1
    assert rollout._cache_size() == 1


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_out_of_range_action_is_clipped_to_the_joint_range(batch):
    _, _, traj = batch
    a, b = LANE["out_of_range"], LANE["in_range_equivalent"]
    np.testing.assert_array_equal(traj.info["pd_target"][a, -1], np.float32([1.0, -0.3]))
    np.testing.assert_array_equal(traj.obs[a], traj.obs[b])


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_reward_is_highest_in_the_target_grip_and_penalises_wrong_contacts(env, batch):
    s0, _, traj = batch
    # a reset in the target grip sits on its recorded targets: reward ~ 0
    i = LANE["hold_three"]
    assert float(s0.reward[i]) > -1.0
    # the drop pays at least w_c for each of the three wrong contacts
    assert traj.reward[LANE["open_all"], -1] <= -3 * env.w_contact
    # starting away from the target costs more than holding it
    assert traj.reward[LANE["regrip_from_1"], 0] < traj.reward[i, 0]
    r, terms = env_lib.hand_reward(
        jnp.zeros((3, 18)), jnp.zeros(6), jnp.array([True, False, False]),
        jnp.ones((3, 18)), jnp.full(6, 0.1), jnp.array([True, True, True]), 3000.0, 150.0,
    )
    np.testing.assert_allclose(terms["reward_tactile"], -54.0)
    np.testing.assert_allclose(terms["reward_joint"], -3000.0 * 6 * 0.01, rtol=1e-5)
    np.testing.assert_allclose(terms["reward_contact"], -300.0)
    np.testing.assert_allclose(r, -54.0 - 180.0 - 300.0, rtol=1e-5)


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_unstable_state_is_flagged_frozen_and_done(programs, batch):
    _, rollout = programs
    s0, _, _ = batch
    qvel = np.array(s0.pipeline_state.qvel)
    qvel[1, 0] = np.nan  # lane 1: non-finite state
    qvel[2, 6] = 100.0  # lane 2: block flung off at 100 m/s
    bad = s0.replace(pipeline_state=s0.pipeline_state.replace(qvel=jnp.asarray(qvel)))
    final, traj = rollout(bad, jnp.full((B, HORIZON, 2), 0.6, jnp.float32))
    unstable = np.asarray(traj.info["unstable"])
    assert unstable[1].all() and unstable[2].all()
    assert not unstable[[0, 3, 4, 5, 6, 7]].any()
    np.testing.assert_array_equal(np.asarray(traj.done)[:, -1], unstable[:, -1].astype(np.float32))
    chex.assert_tree_all_finite((traj.obs[2], traj.reward[2]))
    # frozen: the flung lane's obs stays at its reset value
    np.testing.assert_array_equal(traj.obs[2, -1], s0.obs[2])


@pytest.mark.slow  # the batch fixture compiles the hand's reset and rollout (about 40 s)
def test_grips_file_matches_what_the_env_loads(env, batch):
    with open(grips_lib.GRIPS_PATH, encoding="utf-8") as f:
        raw = json.load(f)  # plain JSON: no pickle involved
    for field in ("pd_targets", "qpos", "qvel", "ctrl", "joints", "tactile"):
        np.testing.assert_array_equal(getattr(env.grips, field), np.asarray(raw[field]))
    np.testing.assert_array_equal(env.grips.contact, np.asarray(raw["contact"], bool))
    np.testing.assert_array_equal(env.grips.contact, make_grips_expected())
    assert raw["model_sha256"] == grips_lib.xml_sha256()
    assert raw["settings"] == env_lib.settings_record(env.physics, env.tactile_settings)
    # a reset in grip g reproduces the recorded state, tactile arrays and joints
    s0, _, _ = batch
    for lane in ("hold_three", "regrip_from_1"):
        i = LANE[lane]
        g = LANES[lane][0]
        np.testing.assert_allclose(s0.pipeline_state.qpos[i], env.grips.qpos[g], atol=1e-7)
        np.testing.assert_allclose(s0.info["tactile"][i], env.grips.tactile[g], atol=1e-4)
        np.testing.assert_allclose(s0.info["joints"][i], env.grips.joints[g], atol=1e-7)
        np.testing.assert_array_equal(s0.info["contact"][i], env.grips.contact[g])


def make_grips_expected():
    from gexplore.envs.hand.make_grips import EXPECTED_CONTACT

    return EXPECTED_CONTACT


def test_grips_recorded_with_other_settings_are_refused(env):
    with pytest.raises(ValueError, match="kp_finger"):
        TactileHand(physics=HandPhysics(kp_finger=2.0))
    # settings that do not shape a grip (the action range) need no re-recording
    TactileHand(physics=HandPhysics(action_low=-0.2))


def test_balanced_grip_pairs_use_each_target_equally_often():
    start, target = grips_lib.balanced_grip_pairs(jax.random.PRNGKey(3), 30)
    np.testing.assert_array_equal(np.bincount(np.asarray(target), minlength=3), [10, 10, 10])
    assert not np.any(np.asarray(start) == np.asarray(target))
    pairs = np.asarray(start) * 3 + np.asarray(target)
    np.testing.assert_array_equal(np.bincount(pairs, minlength=9)[[1, 2, 3, 5, 6, 7]], [5] * 6)


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: TactileHand(w_joint=-1.0), "w_joint"),
        (lambda: TactileHand(w_contact=float("nan")), "w_contact"),
        (lambda: TactileHand(physics=HandPhysics(kp_finger=0.0)), r"physics\.kp_finger"),
        (lambda: TactileHand(physics=HandPhysics(ticks_per_step=0)), r"physics\.ticks_per_step"),
        (lambda: HandPhysics(action_high=3.0).validate(), r"physics\.action_high"),
        (lambda: HandPhysics(action_low=0.5, action_high=0.2).validate(), r"physics\.action_low"),
        (lambda: tactile_lib.TactileSettings(sigma=-0.001), "sigma"),
        (lambda: tactile_lib.TactileSettings(max_value=0.0), "max_value"),
    ],
)
def test_bad_constructor_argument_raises_naming_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


@pytest.mark.slow  # compiles the policy step twice (about 40 s)
def test_a_policy_step_is_n_mjx_steps_with_pd_ticks_and_a_final_forward(env):
    m, physics, layout = env.mjx_model, env.physics, env.layout
    target = jnp.array([physics.thumb_target, 0.3, 0.5], jnp.float32)

    def by_steps(d):             # a loop of PD ticks, each a loop of mjx.step; then mjx.forward
        def tick(d, _):
            tau = env_lib.pd_torque(d.qpos[layout.proximal_qpos], d.qvel[layout.proximal_dof], target, physics)
            d = d.replace(ctrl=tau.astype(d.ctrl.dtype))
            return jax.lax.scan(lambda d, _: (mjx.step(m, d), None), d, None, length=physics.physics_steps_per_tick)
        d, _ = jax.lax.scan(tick, d, None, length=physics.ticks_per_step)
        return mjx.forward(m, d)

    d = env.reset_with(jax.random.PRNGKey(0), 0, 1).pipeline_state
    want = jax.jit(by_steps)(d)
    got = jax.jit(lambda d: env_lib.advance(m, d, target, physics, layout))(d)
    np.testing.assert_allclose(got.qpos, want.qpos, atol=1e-6)
    np.testing.assert_allclose(got.qvel, want.qvel, atol=1e-4)
    np.testing.assert_allclose(got.qfrc_constraint, want.qfrc_constraint, rtol=1e-3, atol=1e-3)
