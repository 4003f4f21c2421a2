"""REPS on the tactile hand (gexplore.reps.hand, paper Sec. 3.7): features, grouping, the
block-structured dual and ML fit against gexplore.reps, unstable-rollout masking, the
experiment under jit and vmap, config validation.

The fast tests drive the learner with a tiny analytic stand-in for the hand (same
reset_with / step / info interface); the real MJX hand runs in the slow test.
"""

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore.core import features as feats
from gexplore.numerics import linalg
from gexplore import reps
from gexplore.reps import hand, hand_dual, hand_fit
from gexplore.config import ConfigError, load_config, make_config
from gexplore.core.experiment import run_trial, warm_carry
from gexplore.records.outputs import env_steps_budget

ROOT = Path(__file__).resolve().parent.parent
GOAL_Q = jnp.array([[0.6, 0.6], [-0.1, 0.6], [0.6, -0.1]])


class ToyState(NamedTuple):
    obs: jax.Array
    reward: jax.Array
    info: dict


class ToyHand:
    """Two first-order joints following clipped targets; 'unstable' (latched, NaN
    obs/reward from then on) once |action| > 3, 'dropped' once a joint goes below -0.25."""

    def reset_with(self, rng, start, target):
        q = GOAL_Q[start]
        info = {"pd_target": q, "dropped": jnp.zeros((), bool), "unstable": jnp.zeros((), bool),
                "target_grip": jnp.asarray(target, jnp.int32)}
        return ToyState(q, -jnp.sum((q - GOAL_Q[target]) ** 2), info)

    def step(self, state, action):
        target = jnp.clip(action, -0.3, 1.0)
        q = state.obs + 0.5 * (target - state.obs)
        unstable = state.info["unstable"] | jnp.any(jnp.abs(action) > 3.0)
        reward = -jnp.sum((q - GOAL_Q[state.info["target_grip"]]) ** 2)
        q = jnp.where(unstable, jnp.nan, q)
        reward = jnp.where(unstable, jnp.nan, reward)
        info = dict(state.info, pd_target=target, unstable=unstable,
                    dropped=state.info["dropped"] | jnp.any(q < -0.25))
        return ToyState(q, reward, info)


TINY = hand.hand_config(initial_rollouts=6, new_rollouts=3, horizon=5, num_features=8,
                        dual_maxiter=30, d_maxiter=20)


_UPDATE = jax.jit(lambda rp, rff, beta, mean, lam: hand.hand_update(rp, rff, beta, mean, lam, TINY))


def tiny_replay(key, cfg=TINY, beta=0.5, lam=0.25):
    rff = feats.init_rff(jax.random.PRNGKey(7), cfg.num_features, cfg.bandwidths)
    mean = 0.1 * jax.random.normal(jax.random.PRNGKey(8), (2, 3, cfg.num_features))
    lam = jnp.full((2,), lam)
    replay = hand.sample_hand_rollouts(ToyHand(), key, cfg.initial_rollouts, beta, mean, lam, cfg.horizon, rff)
    return replay, rff, mean, lam


def test_features_are_rff_times_a_one_hot_of_the_target():
    rff = feats.init_rff(jax.random.PRNGKey(0), 500, (0.25, 0.25))
    obs = jax.random.uniform(jax.random.PRNGKey(1), (4, 7, 2), minval=-0.3, maxval=1.0)
    goal = jnp.array([0, 1, 2, 1])[:, None] * jnp.ones((1, 7), jnp.int32)
    f = hand.hand_features(rff, obs, goal)
    assert f.shape == (4, 7, 1500)
    base = feats.rff(rff, obs)
    for i, g in enumerate([0, 1, 2, 1]):
        blocks = f[i].reshape(7, 3, 500)
        np.testing.assert_allclose(blocks[:, g], base[i], rtol=1e-6)
        assert float(jnp.max(jnp.abs(jnp.delete(blocks, g, axis=1)))) == 0.0


def test_grouped_pairs_use_each_target_equally_often():
    start, target = hand.grouped_grip_pairs(jax.random.PRNGKey(3), 30)
    assert start.shape == target.shape == (3, 10)
    for g in range(3):
        assert np.all(np.asarray(target[g]) == g)
        assert np.all(np.asarray(start[g]) != g)
        assert sorted(np.bincount(np.asarray(start[g]), minlength=3)[[i for i in range(3) if i != g]]) == [5, 5]


def test_blocked_cholesky_and_solve_equal_the_reps_scans():
    x = jax.random.normal(jax.random.PRNGKey(0), (70, 150))
    a = x @ x.T / 150 + 0.1 * jnp.eye(70)
    chol = linalg.blocked_cholesky(a, block=16)
    np.testing.assert_allclose(chol, linalg.cholesky(a), atol=1e-5)
    b = jax.random.normal(jax.random.PRNGKey(1), (70, 5))
    np.testing.assert_allclose(linalg.blocked_solve_lower(chol, b, block=16), linalg.solve_lower(chol, b), atol=1e-4)


def _small_problem(G=3, M=4, H=5, K=3, seed=0):
    k = jax.random.split(jax.random.PRNGKey(seed), 6)
    f = jax.random.normal(k[0], (G, M, H, K))
    a = jax.random.normal(k[1], (G, M, H))
    w = jnp.exp(jax.random.normal(k[2], (G, M, H)))
    mask = jnp.ones((G, M, H)).at[0, 1, 3:].set(0.0)
    prior = jax.random.normal(k[3], (G, K))
    full = jax.vmap(lambda fg, g: feats.one_hot_product(fg, jnp.full(fg.shape[:-1], g), G))(f, jnp.arange(G))
    return f, a, w, mask, prior, full.reshape(G * M, H, G * K)


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
@pytest.mark.parametrize("beta", [0.2, 1.0])
def test_block_gls_equals_reps_gls_mean_on_the_full_features(beta):
    f, a, w, mask, prior, full = _small_problem()
    G, M, H, K = f.shape
    lam, sigma = 0.7, 0.035
    ours, _ = hand_fit.block_gls_mean(f, a, w, mask, lam, sigma, beta, prior, ridge=1e-3)
    ref = reps.gls_mean(full, a.reshape(G * M, H), w.reshape(G * M, H), mask.reshape(G * M, H),
                        jnp.full((G * K,), lam), sigma, beta, prior.reshape(-1), ridge=1e-3, method="dense")
    np.testing.assert_allclose(ours.reshape(-1), ref, rtol=2e-4, atol=2e-5)


@pytest.mark.parametrize("likelihood", ["paper", "weighted"])
def test_spherical_objective_equals_reps_ml_objective(likelihood):
    f, a, w, mask, prior, full = _small_problem(seed=1)
    G, M, H, K = f.shape
    lam, beta = 0.5, 0.4
    resid = a - jnp.einsum("gmhk,gk->gmh", f, prior)
    gram = jnp.einsum("gmhk,gmjk->gmhj", f, f).reshape(G * M, H, H)
    ours = jax.jit(hand_fit.spherical_objective, static_argnums=7)(
        lam, 0.05 * lam, gram, resid.reshape(G * M, H), w.reshape(G * M, H), mask.reshape(G * M, H), beta, likelihood)
    ref = jax.jit(reps.ml_objective, static_argnums=(8, 9))(
        jnp.full((G * K,), lam), 0.05 * lam, full, a.reshape(G * M, H), w.reshape(G * M, H), mask.reshape(G * M, H),
        prior.reshape(-1), beta, likelihood, "dense")
    np.testing.assert_allclose(ours, ref, rtol=1e-5)


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_block_dual_reaches_the_kl_bound_and_matches_reps_solve_dual():
    G, N, K = 3, 40, 4
    k = jax.random.split(jax.random.PRNGKey(5), 3)
    x = jax.random.normal(k[0], (G, N, K))
    r = 3.0 * jax.random.normal(k[1], (G, N)) + x[..., 0]
    mask = jnp.ones((G, N)).at[1, :5].set(0.0)
    ours = hand_dual.solve_block_dual(r, x, 0.5, mask, maxiter=200)
    np.testing.assert_allclose(ours.kl, 0.5, atol=1e-3)
    full = jax.vmap(lambda xg, g: feats.one_hot_product(xg, jnp.full((N,), g), G))(x, jnp.arange(G)).reshape(-1, G * K)
    ref = reps.solve_dual(r.reshape(-1), jnp.zeros_like(full), full, 0.5, mask.reshape(-1), maxiter=50)
    g_ours = reps.dual_objective(ours.eta, ours.v.reshape(-1), r.reshape(-1), jnp.zeros_like(full), full, 0.5,
                                 mask.reshape(-1))
    g_ref = reps.dual_objective(ref.eta, ref.v, r.reshape(-1), jnp.zeros_like(full), full, 0.5, mask.reshape(-1))
    assert float(g_ours) <= float(g_ref) + 1e-3 * abs(float(g_ref))
    np.testing.assert_allclose(ours.weights.reshape(-1), ref.weights, rtol=0.05, atol=0.02)


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_block_dual_with_resets_matches_reps_solve_dual_on_the_full_features():
    # a reset sample's full feature difference is E[phi(s0, g0)] - phi(s_i): the start
    # distribution's blocks in every block, minus its own features in its own block
    G, N, K = 3, 40, 4
    k = jax.random.split(jax.random.PRNGKey(6), 4)
    phi = jax.random.normal(k[0], (G, N, K))
    nxt = jax.random.normal(k[1], (G, N, K))
    reset = (jnp.arange(N) % 8 == 7).astype(jnp.float32)[None].repeat(G, 0)
    start = jax.random.normal(k[2], (G, K)) / G
    r = 3.0 * jax.random.normal(k[3], (G, N)) + phi[..., 0]
    mask = jnp.ones((G, N))
    block_dphi = nxt * (1.0 - reset)[..., None] - phi
    ours = hand_dual.solve_block_dual(r, block_dphi, 0.5, mask, maxiter=300, reset=reset, start_features=start)
    onehot = lambda y: jax.vmap(lambda yg, g: feats.one_hot_product(yg, jnp.full((N,), g), G))(y, jnp.arange(G))
    full_phi = onehot(phi).reshape(-1, G * K)
    full_next = onehot(nxt * (1.0 - reset)[..., None]).reshape(-1, G * K) + reset.reshape(-1, 1) * start.reshape(1, -1)
    ref = reps.solve_dual(r.reshape(-1), full_phi, full_next, 0.5, mask.reshape(-1), maxiter=50)
    np.testing.assert_allclose(ours.kl, 0.5, atol=1e-3)
    np.testing.assert_allclose(ours.weights.reshape(-1), ref.weights, rtol=0.05, atol=0.02)
    assert float(ours.health.converged) == 1.0
    assert float(ours.health.residual) < 0.2


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_unstable_rollout_is_masked_and_planted_nan_does_not_reach_the_update():
    cfg = TINY
    replay, rff, mean, lam = tiny_replay(jax.random.PRNGKey(0))
    # make rollout (1, 0) unstable after the fact, with NaN in every number it holds
    bad = replay._replace(
        mask=replay.mask.at[1, 0].set(0.0),
        unstable=replay.unstable.at[1, 0].set(1.0),
        obs=replay.obs.at[1, 0].set(jnp.nan), next_obs=replay.next_obs.at[1, 0].set(jnp.inf),
        actions=replay.actions.at[1, 0].set(jnp.nan), rewards=replay.rewards.at[1, 0].set(jnp.nan),
    )
    zeros = bad._replace(obs=replay.obs.at[1, 0].set(0.0), next_obs=replay.next_obs.at[1, 0].set(0.0),
                         actions=replay.actions.at[1, 0].set(0.0), rewards=replay.rewards.at[1, 0].set(0.0))
    out, ref = _UPDATE(bad, rff, 0.5, mean, lam), _UPDATE(zeros, rff, 0.5, mean, lam)
    assert np.all(np.asarray(out.dual.weights[1, 0]) == 0.0)
    assert np.all(np.isfinite(out.dual.weights)) and np.all(np.isfinite(out.fit.mean))
    assert np.all(np.asarray(out.fit.ok) == 1.0)
    np.testing.assert_array_equal(out.dual.weights, ref.dual.weights)
    np.testing.assert_array_equal(out.fit.mean, ref.fit.mean)
    # KL = epsilon unless the bound is not attainable: in this tiny replay (24 value
    # parameters, ~25 valid samples) the dual's minimum has eta at its lower bound, and
    # the health says so (the L-BFGS once used here stopped far from that minimum)
    if float(out.dual.health.eta_at_bound) == 0.0:
        np.testing.assert_allclose(out.dual.kl, cfg.epsilon, atol=1e-3)
    else:
        assert float(out.dual.kl) < cfg.epsilon


def test_env_unstable_rollout_gets_mask_zero_and_zeros():
    cfg = TINY
    rff = feats.init_rff(jax.random.PRNGKey(7), cfg.num_features, cfg.bandwidths)
    # a huge lambda makes |a| > 3 (ToyHand's instability) likely in some rollouts
    replay, _, _, _ = tiny_replay(jax.random.PRNGKey(1), lam=4.0)
    unstable = np.asarray(replay.unstable) > 0
    assert unstable.any() and not unstable.all()
    assert np.all(np.asarray(replay.mask)[unstable] == 0) and np.all(np.asarray(replay.mask)[~unstable] == 1)
    for leaf in (replay.obs, replay.next_obs, replay.actions, replay.rewards):
        assert np.all(np.isfinite(leaf)) and np.all(np.asarray(leaf)[unstable] == 0)
    del rff


def test_an_all_unstable_batch_keeps_the_policy():
    replay, rff, mean, lam = tiny_replay(jax.random.PRNGKey(0))
    nan = replay._replace(mask=jnp.zeros_like(replay.mask), rewards=jnp.full_like(replay.rewards, jnp.nan),
                          obs=jnp.full_like(replay.obs, jnp.nan))
    out = _UPDATE(nan, rff, 0.3, mean, lam)
    np.testing.assert_array_equal(out.fit.mean, mean)
    np.testing.assert_array_equal(out.fit.lam, lam)
    assert np.all(np.asarray(out.dual.weights) == 0.0)


@pytest.mark.slow  # kept out of the default run for its time; `pytest -m slow` runs it
def test_iteration_runs_under_jit_and_vmap_over_beta_with_finite_metrics():
    exp = hand.make_experiment(TINY, env=ToyHand(), num_iterations=2)
    assert exp.axes == ("beta",)
    betas = jnp.array([0.0, 0.5, 1.0])
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    metrics = jax.jit(jax.vmap(lambda k, b: run_trial(exp, k, {"beta": b})))(keys, betas)
    for name in ("reward", "kl", "eta", "kept_fraction", "unstable_rollouts", "rms_action_diff", "ml_ok"):
        assert metrics[name].shape[:2] == (3, 2), name
        assert np.all(np.isfinite(metrics[name])), name
    # KL = epsilon wherever the dual says its solution is inside the eta bounds and
    # converged; where eta sits at a bound (rewards that barely differ on the stand-in
    # hand) the bound holds the KL below epsilon, and the update says so
    kl = np.asarray(metrics["kl"])
    inside = (np.asarray(metrics["health_eta_at_bound"]) == 0) & (np.asarray(metrics["health_dual_unconverged"]) == 0)
    assert inside.any()
    np.testing.assert_allclose(kl[inside], TINY.epsilon, atol=1e-3)
    assert np.all(kl[~inside] <= TINY.epsilon + 1e-3)
    assert np.all((metrics["kept_fraction"] >= 0) & (metrics["kept_fraction"] <= 1))


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match=r"reps\.new_rollouts.*multiple of 3"):
        hand.check_hand_section(hand.hand_config(new_rollouts=4))
    with pytest.raises(ValueError, match=r"reps\.bandwidths"):
        hand.hand_config(bandwidths=(0.2, -1.0)).validate()
    with pytest.raises(ValueError, match=r"reps\.d_form must be \"spherical\""):
        hand.check_hand_section(hand.hand_config(d_form="diag"))
    with pytest.raises(ValueError, match=r"reps\.fit_beta is read only with a task other than"):
        hand.check_hand_section(hand.hand_config(fit_beta=True))
    from gexplore.envs.hand.env import HandConfig

    with pytest.raises(ValueError, match=r"env\.kp_finger.*\(0, 100\]"):
        HandConfig(kp_finger=-1.0).validate()
    with pytest.raises(ValueError, match=r"env\.w_joint"):
        HandConfig(w_joint=-5.0).validate()
    with pytest.raises(ValueError, match=r"env\.kp_finger.*recorded"):
        HandConfig(kp_finger=2.0).validate()
    HandConfig(kp_finger=2.0, strict_grips=False).validate()
    from gexplore.envs.hand.env import HandPhysics

    # the physics fields are HandPhysics's, declared once: the env gets them as they are
    assert HandConfig(kp_finger=2.0, strict_grips=False).physics() == HandPhysics(kp_finger=2.0)
    with pytest.raises(ConfigError, match=r"reps\.epsilon"):
        make_config(task="tactile_hand", learner="reps", reps={"epsilon": -1.0}, figures=["fig6"])
    with pytest.raises(ConfigError, match=r"env\.drop_depth"):
        make_config(task="tactile_hand", learner="reps", env={"drop_depth": 0.0}, figures=["fig6"])


def test_both_reps_experiments_open_with_the_same_checks():
    from gexplore.envs.pendulum import PendulumBalance

    for build, cfg, env in [(hand.make_experiment, TINY, ToyHand()),
                            (reps.make_experiment, reps.balancing_config(), PendulumBalance())]:
        with pytest.raises(ValueError, match=r"^num_iterations must be an integer >= 1, got 0"):
            build(cfg, env=env, num_iterations=0)
        with pytest.raises(TypeError, match=r"^make_experiment takes a REPSConfig, got dict"):
            build({}, env=env, num_iterations=1)
    # a bare section is checked for the task its experiment runs
    with pytest.raises(ConfigError, match=r"^reps\.fit_beta is read only with a task other than"):
        hand.make_experiment(hand.hand_config(fit_beta=True), env=ToyHand(), num_iterations=1)
    with pytest.raises(ConfigError, match=r"^reps\.reset_at_horizon is read only with task = \"tactile_hand\""):
        reps.make_experiment(reps.balancing_config(reset_at_horizon=False), env=PendulumBalance(), num_iterations=1)


def test_fig6_config_loads_with_the_paper_settings():
    cfg = load_config(ROOT / "configs" / "fig6_hand.toml")
    assert cfg.reps == hand.hand_config()
    assert (cfg.trials, cfg.iterations, cfg.beta) == (5, 20, (0.0, 0.25, 0.5, 0.75, 1.0))
    r = cfg.reps
    assert (r.epsilon, r.initial_rollouts, r.new_rollouts, r.horizon, r.num_features) == (0.5, 90, 30, 30, 500)
    assert (cfg.env.w_joint, cfg.env.w_contact) == (3000.0, 150.0)
    assert reps.env_steps_per_iteration(cfg) == 30 * 30


@pytest.mark.slow
def test_real_hand_iteration_under_jit_and_vmap_over_beta():
    from gexplore.envs.hand.env import ConfiguredTactileHand, HandConfig

    exp = hand.make_experiment(TINY, env=ConfiguredTactileHand(HandConfig()), num_iterations=1)
    betas = jnp.array([0.0, 1.0])
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    metrics = jax.jit(jax.vmap(lambda k, b: run_trial(exp, k, {"beta": b})))(keys, betas)
    for name in ("reward", "kl", "eta", "kept_fraction", "unstable_rollouts", "rms_action_diff", "ml_ok"):
        assert np.all(np.isfinite(metrics[name])), name


def test_warm_up_fills_the_replay_with_the_initial_policy_before_the_first_update():
    exp = hand.make_experiment(TINY, env=ToyHand(), num_iterations=1)
    assert exp.warmup == TINY.initial_rollouts // TINY.new_rollouts
    state = jax.jit(lambda k: warm_carry(exp, k, {"beta": jnp.float32(0.5)}))(jax.random.PRNGKey(0))
    assert np.all(np.asarray(state.replay.mask) == 1.0)          # every slot holds a rollout
    np.testing.assert_array_equal(state.mean, np.zeros_like(state.mean))   # no update yet
    np.testing.assert_array_equal(state.lam, np.full(2, TINY.d_init[0], np.float32))


def test_warm_up_iterations_are_not_recorded_and_the_first_recorded_one_updates():
    exp = hand.make_experiment(TINY, env=ToyHand(), num_iterations=2)
    metrics = jax.jit(lambda k: run_trial(exp, k, {"beta": jnp.float32(0.5)}))(jax.random.PRNGKey(0))
    assert metrics["reward"].shape == (2,)
    assert np.all(np.asarray(metrics["kl"]) > 0.0)                # a dual was solved in each
    assert np.all(np.asarray(metrics["initial_reward"]) == np.asarray(metrics["initial_reward"])[0])


def test_the_env_steps_count_the_warm_up_iterations_that_fill_the_hands_replay():
    cfg = load_config(ROOT / "configs" / "fig6_hand.toml")
    exp = hand.make_experiment(cfg, env=ToyHand())
    assert (exp.warmup, exp.init_env_steps) == (3, 0)                   # R = 90 in 3 iterations of 30
    assert env_steps_budget(cfg, exp) == (3 * 30 * 30, 30 * 30)
