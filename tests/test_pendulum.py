"""The pendulum tasks of Sec. 3.3 / 3.5: physics, backends, termination, limits."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore.envs.pendulum import (
    CM_INERTIA,
    BalanceConfig,
    PendulumBalance,
    PendulumSwingUp,
    wrap_angle,
)


def drive(env, key, torques):
    """Observations (T, 2) after each of the torques (T,), from env.reset(key)."""
    state = env.reset(key)

    def body(state, a):
        state = env.step(state, a[None])
        return state, state.obs

    return jax.lax.scan(body, state, torques)[1]


def drive_batch(env, n, steps, torque_std, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    torques = torque_std * jax.random.normal(jax.random.PRNGKey(seed + 1), (n, steps))
    return jax.jit(jax.vmap(lambda k, a: drive(env, k, a)))(keys, torques)


# Tolerance: STACK_FACTS measured at most 4.8e-4 rad between the backends over 1024
# float32 envs x 50 steps (the upright pendulum amplifies rounding). 2e-3 rad leaves a
# factor 4 for other seeds; a wrong sign, inertia or integrator is off by > 0.1 rad.
ANGLE_TOL = 2e-3
VELOCITY_TOL = 2e-2


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_mjx_and_analytic_swing_up_agree_over_50_random_torque_steps():
    obs = {b: drive_batch(PendulumSwingUp(backend=b), 64, 50, 30.0) for b in ("analytic", "mjx")}
    angle_gap = wrap_angle(obs["analytic"][..., 0] - obs["mjx"][..., 0], -math.pi)
    assert float(jnp.max(jnp.abs(angle_gap))) < ANGLE_TOL
    assert float(jnp.max(jnp.abs(obs["analytic"][..., 1] - obs["mjx"][..., 1]))) < VELOCITY_TOL
    # the torques moved the pendulum far from its start: the comparison is not vacuous
    assert float(jnp.max(jnp.abs(obs["analytic"][:, -1, 1]))) > 1.0


def test_mjx_and_analytic_balancing_with_delay_and_stop_agree():
    config = BalanceConfig(delay=True)
    obs = {b: drive_batch(PendulumBalance(config, backend=b), 64, 50, 60.0, seed=3) for b in ("analytic", "mjx")}
    assert float(jnp.max(jnp.abs(obs["analytic"][..., 0] - obs["mjx"][..., 0]))) < ANGLE_TOL
    assert float(jnp.max(jnp.abs(obs["analytic"][..., 1] - obs["mjx"][..., 1]))) < VELOCITY_TOL
    assert float(jnp.max(jnp.abs(obs["analytic"][..., 0]))) == pytest.approx(1.0)  # the stop was reached


def test_analytic_step_is_semi_implicit_euler_of_the_paper_pendulum():
    env = PendulumSwingUp()
    state = env.reset(jax.random.PRNGKey(0)).replace(obs=jnp.array([0.3, -1.2]), pipeline_state=jnp.array([0.3, -1.2]))
    nxt = env.step(state, jnp.array([7.0]))
    m, l, g, c, dt = 10.0, 0.5, 9.81, 0.36, 0.05
    acc = (m * g * l * math.sin(0.3) - c * (-1.2) + 7.0) / (m * l * l + CM_INERTIA)
    v = -1.2 + dt * acc
    np.testing.assert_allclose(np.asarray(nxt.obs), [0.3 + dt * v, v], rtol=1e-6)


def test_actions_are_clipped_to_the_torque_limit():
    env = PendulumBalance()
    state = env.reset(jax.random.PRNGKey(1))
    big, limit = env.step(state, jnp.array([1e4])), env.step(state, jnp.array([40.0]))
    np.testing.assert_array_equal(np.asarray(big.obs), np.asarray(limit.obs))
    assert float(big.info["action"]) == 40.0
    assert float(big.reward) == float(limit.reward)


def test_delay_applies_half_the_previous_action():
    delayed, plain = PendulumBalance(BalanceConfig(delay=True)), PendulumBalance()
    key = jax.random.PRNGKey(2)
    s_d = delayed.step(delayed.step(delayed.reset(key), jnp.array([10.0])), jnp.array([-4.0]))
    s_p = plain.step(plain.step(plain.reset(key), jnp.array([5.0])), jnp.array([3.0]))
    np.testing.assert_allclose(np.asarray(s_d.obs), np.asarray(s_p.obs), rtol=1e-6)
    assert float(s_d.info["prev_action"]) == -4.0


def test_balancing_stop_zeroes_outward_velocity_and_keeps_inward():
    env = PendulumBalance()
    base = env.reset(jax.random.PRNGKey(3))

    def at(x, v):
        return base.replace(obs=jnp.array([x, v]), pipeline_state=jnp.array([x, v]))

    out = env.step(at(0.99, 3.0), jnp.array([0.0]))
    np.testing.assert_allclose(np.asarray(out.obs), [1.0, 0.0])
    # at the stop gravity pulls with m g l sin(1) = 41.3 N m > 40 N m: it stays pinned
    pinned = env.step(at(1.0, 0.0), jnp.array([-40.0]))
    np.testing.assert_allclose(np.asarray(pinned.obs), [1.0, 0.0])
    inward = env.step(at(1.0, -3.0), jnp.array([0.0]))
    assert float(inward.obs[0]) < 1.0 and float(inward.obs[1]) < 0.0


def test_swing_up_angle_stays_in_the_projection_interval():
    obs = drive_batch(PendulumSwingUp(), 32, 200, 30.0, seed=5)
    x = np.asarray(obs[..., 0])
    assert x.min() >= -0.5 * math.pi and x.max() < 1.5 * math.pi
    assert x.min() < 0.0 and x.max() > math.pi  # it did swing past both ends of the start


def test_reward_is_the_negative_quadratic_cost_on_the_state_before_the_step():
    env = PendulumBalance()
    state = env.reset(jax.random.PRNGKey(4)).replace(obs=jnp.array([0.2, -0.5]), pipeline_state=jnp.array([0.2, -0.5]))
    r = env.step(state, jnp.array([3.0])).reward
    assert float(r) == pytest.approx(-(10 * 0.04 + 0.1 * 0.25 + 0.001 * 9.0), rel=1e-6)


def test_swing_up_cost_uses_the_angle_from_upright():
    env = PendulumSwingUp()
    x = 1.5 * math.pi - 0.1  # just short of the wrap point: 0.5 pi + 0.1 from upright
    state = env.reset(jax.random.PRNGKey(5)).replace(obs=jnp.array([x, 0.0]), pipeline_state=jnp.array([x, 0.0]))
    r = env.step(state, jnp.array([0.0])).reward
    assert float(r) == pytest.approx(-10 * (0.5 * math.pi + 0.1) ** 2, rel=1e-5)


@pytest.mark.parametrize("cls,p", [(PendulumBalance, 0.1), (PendulumSwingUp, 0.02)])
def test_termination_frequency_matches_the_per_step_probability(cls, p):
    env = cls()
    n, steps = 400, 100

    def dones(key):
        def body(state, _):
            state = env.step(state, jnp.zeros(1))
            return state, state.done

        return jax.lax.scan(body, env.reset(key), None, steps)[1]

    d = np.asarray(jax.jit(jax.vmap(dones))(jax.random.split(jax.random.PRNGKey(6), n)))
    std = math.sqrt(p * (1 - p) / d.size)
    assert abs(d.mean() - p) < 5 * std  # 40000 independent draws: 5 standard errors
    # no serial correlation: a termination does not make the next one likelier
    after = d[:, 1:][d[:, :-1] > 0]
    assert abs(after.mean() - p) < 5 * math.sqrt(p * (1 - p) / after.size)


def test_done_still_returns_the_physical_successor():
    env = PendulumBalance(BalanceConfig(termination_prob=0.9))
    state = env.reset(jax.random.PRNGKey(7))
    nxt = env.step(state, jnp.array([1.0]))
    ref = PendulumBalance(BalanceConfig(termination_prob=0.0)).step(state, jnp.array([1.0]))
    np.testing.assert_array_equal(np.asarray(nxt.obs), np.asarray(ref.obs))


def test_initial_states_follow_the_configured_distribution():
    obs = jax.vmap(PendulumBalance().reset)(jax.random.split(jax.random.PRNGKey(8), 20000)).obs
    np.testing.assert_allclose(np.asarray(obs.mean(0)), [0.0, 0.0], atol=0.02)
    np.testing.assert_allclose(np.asarray(obs.std(0)), [0.2, 0.5], rtol=0.03)
    hang = jax.vmap(PendulumSwingUp().reset)(jax.random.split(jax.random.PRNGKey(9), 2000)).obs
    assert abs(float(hang[:, 0].mean()) - math.pi) < 0.02 and float(jnp.abs(hang[:, 1]).max()) == 0.0


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"termination_prob": -0.1}, "termination_prob"),
        ({"termination_prob": 1.0}, "termination_prob"),
        ({"backend": "bullet"}, "backend"),
        ({"mass": 0.0}, "mass"),
        ({"substeps": 0}, "substeps"),
    ],
)
def test_bad_settings_raise_naming_the_field_and_allowed_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        PendulumBalance(BalanceConfig(**kwargs))


def test_unknown_backend_error_lists_the_backends():
    with pytest.raises(ValueError, match="analytic.*mjx"):
        PendulumSwingUp(backend="warp")
