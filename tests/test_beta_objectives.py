"""What the learned beta ascends (pg.beta_objective): the return after one update
(lookahead) and its hypergradient, by differentiation through the chain's path, the
rollout, the scores and the update; the projected step on beta."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import registry, sweep
from gexplore.config import ConfigError, make_config
from gexplore.envs.point_mass import PointMass
from gexplore.pg import learned_beta as lb
from gexplore.pg import learner as _pg
from gexplore.pg.hypergradient import gradient_and_tangents, hypergradient
from gexplore.pg.lookahead import batch_gradient, lookahead_gradient, lookahead_value, unit_features
from gexplore.pg.fused import sample_episodes
from gexplore.processes.chain import CHAIN

HORIZON, EPISODES, ALPHA = 20, 5, 0.05
MEAN = jnp.array([-0.3, -0.6])


@pytest.fixture(scope="module")
def setup():
    cfg = make_config(horizon=HORIZON, episodes=EPISODES, pg={"learn_beta": True})
    env = registry.make_env(cfg)
    policy = _pg.linear_policy(env)
    cov, scale_tril, precision = _pg.parameter_covariance(cfg.pg, policy.num_params, jnp.float32)
    batch = batch_gradient(env, policy, CHAIN, cov, scale_tril, precision, HORIZON, EPISODES, cfg.pg)
    return dict(cfg=cfg, env=env, policy=policy, cov=cov, scale_tril=scale_tril, precision=precision, batch=batch)


def test_unit_features_leave_the_action_scores_unchanged(setup):
    s = setup

    def both(key):
        eps = sample_episodes(s["env"], key, s["policy"], 0.3, MEAN, s["scale_tril"], HORIZON, EPISODES, CHAIN)
        eps = eps._replace(features=eps.features * 1e-3, actions=eps.actions * 1e-3)  # a small state
        scores = lambda e: CHAIN.scores(e, MEAN, s["cov"], 0.3, "action", 1e-6, s["precision"], None)[0]
        return scores(eps), scores(unit_features(eps))

    plain, unit = jax.jit(both)(jax.random.PRNGKey(3))
    np.testing.assert_allclose(unit, plain, rtol=2e-3, atol=1e-3 * float(jnp.max(jnp.abs(plain))))


N_KEYS, BETA, DELTA = 400, 0.5, 0.02


@pytest.fixture(scope="module")
def compiled(setup):
    """The learner's pieces, each compiled once for a batch of N_KEYS keys: the batch
    with its beta-tangents (forward mode) and the look-ahead gradient (reverse)."""
    batch = setup["batch"]
    over = lambda f: jax.jit(jax.vmap(f, in_axes=(None, 0, 0)))
    look = lookahead_gradient(batch)
    tangents = over(gradient_and_tangents(batch))
    return dict(batch=lambda b, m, k: tangents(b, m, k)[0], tangents=tangents,
                look=over(lambda b, m, k: look(b, m, ALPHA, *jax.random.split(k))))


@pytest.fixture(scope="module")
def per_key(compiled):
    """Per key k = (k1, k2): the look-ahead's dL/dbeta; a central difference of
    L = J(mu + alpha g(k1), beta; k2) on the same keys; the hypergradient from the
    batches of k1 at mu and k2 at mu' (beta fixed); dR/dbeta at fixed mu (k1)."""
    keys = jax.random.split(jax.random.PRNGKey(9), N_KEYS)
    k1, k2 = jax.vmap(jax.random.split)(keys).transpose(1, 0, 2)
    means = jnp.broadcast_to(MEAN, (N_KEYS, 2))
    beta = jnp.float32(BETA)
    look, _ = compiled["look"](beta, means, keys)

    def value(b):
        after = means + ALPHA * compiled["batch"](b, means, k1).step
        return compiled["batch"](b, after, k2).value

    fd = (value(beta + DELTA) - value(beta - DELTA)) / (2 * DELTA)
    now, dgrad, dvalue = compiled["tangents"](beta, means, k1)
    after, _, dvalue_after = compiled["tangents"](beta, means + ALPHA * now.step, k2)
    hyper = jax.vmap(hypergradient, in_axes=(0, 0, 0, None))(after.grad, dvalue_after, dgrad, ALPHA)
    return {name: np.asarray(v, np.float64) for name, v in
            dict(look=look, fd=fd, hyper=hyper, dvalue=dvalue).items()}


def test_with_return_std_the_lookahead_steps_mu_by_the_scaled_gradient(setup):
    """pg.gradient_scale = "return_std": the batch's step is g / sigma_R, and the look-ahead
    is the return of the second batch at mu + alpha g / sigma_R (the learner's update)."""
    s = setup
    pg = make_config(pg={"learn_beta": True, "gradient_scale": "return_std"}).pg
    batch = batch_gradient(s["env"], s["policy"], CHAIN, s["cov"], s["scale_tril"], s["precision"], HORIZON,
                           EPISODES, pg)
    key, next_key = jax.random.split(jax.random.PRNGKey(4))

    def both(beta):
        value, now = lookahead_value(batch)(beta, MEAN, ALPHA, key, next_key)
        return value, now, batch(beta, MEAN + ALPHA * now.grad / jnp.std(jnp.sum(now.episodes.rewards, -1)),
                                 next_key).value

    value, now, by_hand = jax.jit(both)(jnp.float32(0.5))
    np.testing.assert_allclose(now.step, now.grad / np.std(np.sum(now.episodes.rewards, -1)), rtol=1e-5)
    assert not np.allclose(now.step, now.grad)
    np.testing.assert_allclose(value, by_hand, rtol=1e-5)


def test_dg_dbeta_by_forward_mode_equals_a_finite_difference_on_the_same_key(compiled):
    keys = jax.random.split(jax.random.PRNGKey(5), N_KEYS)
    means = jnp.broadcast_to(MEAN, (N_KEYS, 2))
    beta, delta = jnp.float32(0.4), 1e-2
    _, dgrad, _ = compiled["tangents"](beta, means, keys)
    fd = (compiled["batch"](beta + delta, means, keys).step - compiled["batch"](beta - delta, means, keys).step) / (2 * delta)
    scale = np.abs(np.asarray(fd)).max(axis=1, keepdims=True)
    np.testing.assert_allclose(dgrad[:20], fd[:20], rtol=0.03, atol=0.03 * scale[:20].max())


def _within(a, b, n_se=4.0):
    diff = a - b
    se = diff.std(ddof=1) / np.sqrt(len(diff))
    assert abs(diff.mean()) < n_se * se + 1e-9, (a.mean(), b.mean(), se)


@pytest.mark.slow  # compiles the reverse pass through two batches (about 25 s on 2 cores)
def test_the_mean_lookahead_gradient_matches_a_finite_difference_of_l_with_common_random_numbers(per_key):
    _within(per_key["look"], per_key["fd"])


@pytest.mark.slow  # compiles the reverse pass through two batches (about 25 s on 2 cores)
def test_the_hypergradient_has_the_mean_of_the_lookahead_gradient(per_key):
    _within(per_key["hyper"], per_key["look"])


@pytest.mark.slow  # compiles the reverse pass through two batches (about 25 s on 2 cores)
def test_the_lookahead_gradient_is_not_the_return_gradient_at_fixed_mu(per_key):
    """The look-ahead adds the effect of beta on the update: here it differs from
    dJ/dbeta at fixed mu (the "return" objective, pathwise) by many SE."""
    diff = per_key["look"] - per_key["dvalue"]
    assert abs(diff.mean()) > 4 * diff.std(ddof=1) / np.sqrt(len(diff)), (per_key["look"].mean(),
                                                                          per_key["dvalue"].mean())


def test_a_projected_step_moves_beta_off_its_upper_end_and_stays_there_under_an_upward_gradient():
    state = lb.beta_optimizer(0.05).init(jnp.float32(1.0))
    down, _, projected = lb.beta_step(jnp.float32(1.0), jnp.float32(-3.0), state, 0.05, 0.01, jnp.bool_(True))
    assert float(down) == pytest.approx(0.95, abs=1e-4) and not bool(projected)
    up, _, projected = lb.beta_step(jnp.float32(1.0), jnp.float32(3.0), state, 0.05, 0.01, jnp.bool_(True))
    assert float(up) == 1.0 and bool(projected)


def test_a_step_not_applied_leaves_beta_and_the_optimiser_state_as_they_are():
    state = lb.beta_optimizer(0.05).init(jnp.float32(0.5))
    beta, new_state, projected = lb.beta_step(jnp.float32(0.5), jnp.float32(-3.0), state, 0.05, 0.01,
                                              jnp.bool_(False))
    assert float(beta) == 0.5 and not bool(projected)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(new_state), jax.tree.leaves(state)))


class _Stepless(PointMass):
    differentiable = False


@pytest.mark.parametrize("objective", ["lookahead", "hypergradient"])
def test_an_objective_that_differentiates_the_step_refuses_an_env_that_is_not_differentiable(objective):
    cfg = make_config(pg={"learn_beta": True, "beta_objective": objective})
    cov = jnp.eye(2)
    with pytest.raises(ConfigError, match="pg.beta_objective"):
        lb.make_experiment(cfg, _Stepless(), cov, jnp.float32)
    lb.make_experiment(make_config(pg={"learn_beta": True}), _Stepless(), cov, jnp.float32)  # "return" runs


SMALL = dict(trials=2, iterations=4, episodes=4, horizon=10, figures=[], alpha=[0.05], beta=[1.0, 0.3])


@pytest.fixture(scope="module")
def hyper_run():   # a compiled learner: for the slow tests
    return sweep.run(make_config(**SMALL, pg={"learn_beta": True, "beta_objective": "hypergradient",
                                              "beta_alpha": [0.05]}), progress=False)[0]


@pytest.mark.slow  # a compiled learner of its own
def test_the_hypergradient_takes_no_beta_step_at_the_first_iteration_and_then_moves(hyper_run):
    lbeta = hyper_run["learned_beta"].sel(beta=0.3).values   # (alpha, beta_alpha, trial, iteration)
    np.testing.assert_allclose(lbeta[..., 1], 0.3, rtol=1e-6)
    assert np.all(lbeta[..., 2] != lbeta[..., 1])


def test_a_learned_beta_starts_at_its_initial_value_in_beta_min_1_and_below_beta_min_at_beta_min():
    pg = make_config(pg={"learn_beta": True}).pg
    start = lambda b: lb.init_state(jax.random.PRNGKey(0), jnp.zeros(2), b, 0.1, 0.05, pg)
    for beta0, beta, moved in [(1.0, 1.0, False), (0.3, 0.3, False), (0.0, 0.01, True)]:
        state = start(beta0)
        assert float(state.beta) == pytest.approx(beta, rel=1e-6) and bool(state.moved) == moved


@pytest.mark.slow  # a second compiled learner; the check runs it at full size
def test_the_lookahead_learner_runs_in_the_sweep_and_keeps_beta_in_its_bounds():
    res = sweep.run(make_config(**SMALL, pg={"learn_beta": True, "beta_objective": "lookahead",
                                            "beta_alpha": [0.05]}), progress=False)[0]
    lbeta = res["learned_beta"].values
    assert np.all((lbeta >= 0.01) & (lbeta <= 1.0)) and np.all(np.isfinite(res["reward"].values))


def test_the_lookahead_counts_its_second_batch_of_episodes_in_the_env_steps():
    steps = lambda objective: _pg.env_steps_per_iteration(
        make_config(episodes=7, horizon=50, pg={"learn_beta": True, "beta_objective": objective}))
    assert (steps("return"), steps("hypergradient"), steps("lookahead")) == (350, 350, 700)
