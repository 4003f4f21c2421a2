"""The PG's evaluation episodes of the mean policy (pg.eval_episodes) and its observation
normalisation (pg.obs_norm, as ARS V2): the evaluation never changes what the exploring
episodes draw and follows theta_t = mu; the normalisation starts at m = 0, sd = 1 and
carries the masked mean and variance of the earlier observations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import registry, sweep
from gexplore.config import ConfigError, make_config
from gexplore.core.experiment import run_trial
from gexplore.pg import learner as pg_learner
from gexplore.pg.fused import sample_episodes

TINY = dict(trials=1, iterations=3, episodes=4, horizon=12, alpha=[0.05], beta=[0.3], figures=[])
KEY = jax.random.PRNGKey(3)
# a point mass that always starts at the same state: its episodes under a fixed policy are deterministic
FIXED_START = {"x0_std": 0.0, "v0_std": 0.0}
# a swing-up whose episodes end often within 12 steps (masks of many lengths)
ENDING = {"termination_prob": 0.2}


def trial(hyper=None, **fields):
    """The metrics (iteration, ...) of one trial of the config ``TINY`` with ``fields``."""
    cfg = make_config(**{**TINY, **fields})
    hyper = {"beta": 0.3, "alpha": 0.05} if hyper is None else hyper
    exp = registry.make_experiment(cfg)
    return {k: np.asarray(v) for k, v in jax.jit(lambda h: run_trial(exp, KEY, h))(hyper).items()}


def assert_same(a: dict, b: dict, names):
    for name in names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


# ------------------------------------------------------------------- evaluation episodes

CASES = {   # the fused chain, the offline scores, the condition grid, the learned beta
    "chain": ({}, None),
    "smooth_chain": ({"scheme": "smooth_chain"}, None),
    "conditions": ({"conditions": [{"scheme": "chain", "beta": 0.1}, {"scheme": "white"}]},
                   {"condition": 1.0, "alpha": 0.05}),
    "learn_beta": ({"learn_beta": True}, {"beta": 0.3, "alpha": 0.05, "beta_alpha": 0.05}),
}


@pytest.mark.parametrize("case", CASES)
def test_evaluation_episodes_leave_every_exploring_metric_identical_and_add_eval_metrics(case):
    pg, hyper = CASES[case]
    plain = trial(hyper, pg=pg)
    evaluated = trial(hyper, pg={**pg, "eval_episodes": 3})
    assert set(evaluated) == set(plain) | {"eval_reward", "eval_return"}
    assert_same(plain, evaluated, plain)
    assert evaluated["eval_return"].shape == (TINY["iterations"],)
    assert np.all(np.isfinite(evaluated["eval_return"]))


def mean_policy_return(env, mean, horizon):
    """The return of one episode of a_t = s_t^T mu from the env's (fixed) start, step by step."""
    state = env.reset(jax.random.PRNGKey(0))
    total = 0.0
    for _ in range(horizon):
        state = env.step(state, jnp.reshape(state.obs @ mean, (1,)))
        total += float(state.reward)
    return total


def test_the_evaluation_episodes_follow_the_mean_policy_of_the_iteration_before_its_update():
    cfg = make_config(**{**TINY, "iterations": 2}, env=FIXED_START, pg={"mean_init": -0.3, "eval_episodes": 2})
    exp = registry.make_experiment(cfg)
    env = registry.make_env(cfg)
    hyper = {"beta": 0.3, "alpha": 0.05}
    state = exp.init(KEY, hyper)
    step = jax.jit(exp.iteration)
    for _ in range(2):
        new, metrics = step(state, hyper)
        want = mean_policy_return(env, np.asarray(state.mean), cfg.horizon)
        np.testing.assert_allclose(float(metrics["eval_return"]), want, rtol=1e-5)
        np.testing.assert_allclose(float(metrics["eval_reward"]), want / cfg.horizon, rtol=1e-5)
        assert not np.allclose(np.asarray(new.mean), np.asarray(state.mean))   # the mean moved: a new mean next
        state = new


@pytest.mark.parametrize("pg, per_iteration", [({"eval_episodes": 3}, (4 + 3) * 12),
                                               ({"eval_episodes": 3, "learn_beta": True,
                                                 "beta_objective": "lookahead"}, (2 * 4 + 3) * 12),
                                               ({}, 4 * 12)])
def test_env_steps_per_iteration_count_the_evaluation_episodes(pg, per_iteration):
    assert pg_learner.env_steps_per_iteration(make_config(**TINY, pg=pg)) == per_iteration


def test_a_sweep_with_evaluation_episodes_reports_eval_return_per_iteration_and_counts_their_steps():
    cfg = make_config(**{**TINY, "iterations": 2, "beta": [0.3, 1.0]}, pg={"eval_episodes": 2})
    results, summary = sweep.run(cfg, progress=False, log=lambda *a, **k: None)
    assert set(summary["per_iteration"]["eval_return"]) == set(summary["per_iteration"]["return"]) == {"0.3", "1"}
    assert summary["env_steps"] == 2 * 2 * (4 + 2) * 12     # cells x iterations x (episodes + eval) x horizon
    assert "eval_reward" in results


# ------------------------------------------------------------------- observation normalisation

def test_with_obs_norm_the_first_iteration_is_the_unnormalised_one_and_the_second_differs():
    plain = trial(task="pendulum_swingup", iterations=2)
    normed = trial(task="pendulum_swingup", iterations=2, pg={"obs_norm": True})
    assert set(normed) == set(plain) | {"health_obs_std_floor"}
    for name in plain:
        np.testing.assert_array_equal(plain[name][0], normed[name][0], err_msg=name)
    assert not np.allclose(plain["grad_norm"][1], normed["grad_norm"][1])


def test_after_one_iteration_the_carry_holds_the_masked_mean_and_variance_of_its_observations():
    cfg = make_config(**TINY, task="pendulum_swingup", env=ENDING, pg={"obs_norm": True})
    exp = registry.make_experiment(cfg)
    env = registry.make_env(cfg)
    hyper = {"beta": 0.3, "alpha": 0.05}
    state = exp.init(KEY, hyper)
    new, _ = jax.jit(exp.iteration)(state, hyper)
    # the first iteration's exploring episodes, drawn again from its sampling key
    policy = pg_learner.linear_policy(env)
    _, scale_tril, _ = pg_learner.parameter_covariance(cfg.pg, policy.num_params, jnp.float32)
    episodes = sample_episodes(env, jax.random.split(state.key)[1], policy, jnp.float32(0.3), state.mean, scale_tril,
                               cfg.horizon, cfg.episodes)
    obs, mask = np.asarray(episodes.obs, np.float64), np.asarray(episodes.mask, np.float64)
    assert 0 < mask.sum() < mask.size                      # some episodes ended early
    rows, weights = obs.reshape(-1, 2), mask.reshape(-1)
    mean = np.average(rows, axis=0, weights=weights)
    var = np.average((rows - mean) ** 2, axis=0, weights=weights)
    assert float(new.norm.count) == weights.sum()
    np.testing.assert_allclose(np.asarray(new.norm.mean), mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(new.norm.m2) / weights.sum(), var, rtol=1e-4, atol=1e-6)


def test_a_running_std_below_obs_std_floor_is_floored_and_counted_from_the_second_iteration():
    normed = trial(pg={"obs_norm": True, "obs_std_floor": 1e3})
    np.testing.assert_array_equal(normed["health_obs_std_floor"], [0.0, 1.0, 1.0])


def test_with_obs_norm_and_eval_episodes_the_evaluation_does_not_enter_the_statistics():
    plain = trial(pg={"obs_norm": True})
    evaluated = trial(pg={"obs_norm": True, "eval_episodes": 3})
    assert_same(plain, evaluated, plain)


# ------------------------------------------------------------------- bad settings

@pytest.mark.parametrize("pg, message", [
    ({"eval_episodes": -1}, r"^pg\.eval_episodes must be an integer >= 0, got -1"),
    ({"obs_norm": True, "obs_std_floor": 0.0}, r"^pg\.obs_std_floor must be a finite number > 0, got 0\.0"),
    ({"obs_std_floor": 0.1}, r"^pg\.obs_std_floor is read only with pg\.obs_norm = true"),
    ({"obs_norm": True, "learn_beta": True}, r"^pg\.obs_norm = true is not supported with pg\.learn_beta = true"),
])
def test_a_bad_evaluation_or_normalisation_setting_is_an_error_naming_the_field(pg, message):
    with pytest.raises(ConfigError, match=message):
        make_config(**TINY, pg=pg)
