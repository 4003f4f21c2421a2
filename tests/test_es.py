"""The ES learner (gexplore.es): ES over all the weights of an MLP with the beta chain of
Eq. 5 within the episode. At beta = 0 with antithetic pairs its gradient is the textbook
ES estimate; at beta in (0, 1) its parameter-path score is autodiff of the chain's path
density; it learns; bad settings are named errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import rankdata

from gexplore import registry, sweep
from gexplore.config import ConfigError, load_config, make_config
from gexplore.core.experiment import run_trial
from gexplore.es import (centered_ranks, chain_path_driver, credit_weights, es_gradient, es_network, path_gradient,
                         path_key, sample_episodes)
from gexplore.processes.base import driven_path, sample_scheme
from gexplore.processes.chain import beta_chain, path_log_density

SMOKE = "configs/es_inverted_pendulum_smoke.toml"


def es_config(**over):
    fields = dict(task="point_mass", learner="es", trials=1, iterations=2, episodes=8, horizon=12, beta=[0.0],
                  alpha=[0.05], figures=[], es={"hidden_sizes": [5], "output": "linear", "noise_std": 0.3})
    fields.update(over)
    return make_config(**fields)


@pytest.fixture(scope="module")
def batch():
    """One batch of 8 episodes (4 antithetic pairs) on the point mass at beta = 0 with
    the learner's gradient, one compiled program."""
    cfg = es_config()
    env = registry.make_env(cfg)
    net = es_network(cfg.es, env)
    mean = net.init_theta(jax.random.PRNGKey(1))
    sigma = 0.3

    def one(beta):
        episodes, keys, signs, _ = sample_episodes(env, jax.random.PRNGKey(2), net, lambda s: s, beta, mean, sigma,
                                                   cfg.horizon, cfg.episodes, True)
        return episodes, keys, signs, es_gradient(episodes, keys, signs, beta, mean, sigma, cfg.horizon, cfg.es)

    out = jax.jit(one)(0.0)
    return cfg, mean, sigma, out


def test_at_beta_0_with_antithetic_pairs_the_gradient_is_the_textbook_es_estimate(batch):
    cfg, mean, sigma, (episodes, keys, signs, grad) = batch
    returns = np.asarray(episodes.rewards).sum(-1)                         # (E,)
    shaped = (rankdata(returns) - 1) / (len(returns) - 1) - 0.5             # centred ranks, ties averaged
    # eps_i of episode i: the normal its chain draws theta_0 from, mirrored for the second of a pair
    eps = np.asarray(jax.vmap(lambda k: jax.random.normal(jax.random.split(path_key(k))[0], mean.shape))(keys))
    eps = eps * np.asarray(signs)[:, None]
    direct = (shaped[:, None] * eps).sum(0) / (len(returns) * sigma)
    np.testing.assert_allclose(np.asarray(grad), direct, rtol=1e-4, atol=1e-6)
    assert np.linalg.norm(direct) > 0.1


@jax.jit
def paths_of(key, beta, mean, scale):
    """(the driver's path with sign +1, with sign -1, sample_scheme's path) (T = 9, d)."""
    plus = driven_path(chain_path_driver(key, beta, mean, scale, 9, 1.0))
    minus = driven_path(chain_path_driver(key, beta, mean, scale, 9, -1.0))
    return plus, minus, sample_scheme(key, beta_chain, beta, mean, None, 9, scale_tril=scale)[0]


def test_antithetic_episodes_mirror_the_whole_parameter_path_about_the_mean():
    mean = jnp.arange(6.0) / 6
    plus, minus, _ = paths_of(jax.random.PRNGKey(3), 0.3, mean, jnp.full((6,), 0.2))
    np.testing.assert_allclose(np.asarray(minus), np.asarray(2 * mean - plus), atol=1e-6)


def test_the_path_in_the_rollout_is_the_chains_own_sampler_on_the_same_key():
    plus, _, own = paths_of(jax.random.PRNGKey(4), 0.3, jnp.arange(6.0) / 6, jnp.full((6,), 0.2))
    np.testing.assert_array_equal(np.asarray(plus), np.asarray(own))


@jax.jit
def score_and_autodiff(beta):
    """(path_gradient, jax.grad of the weighted path log density) on a small case:
    P = 7 weights, T = 6 steps, two antithetic pairs, random weights w (E, T)."""
    P, T, sigma = 7, 6, 0.4
    mean = jax.random.normal(jax.random.PRNGKey(5), (P,))
    keys = jnp.repeat(jax.random.split(jax.random.PRNGKey(6), 2), 2, axis=0)
    signs = jnp.asarray([1.0, -1.0, 1.0, -1.0])
    weights = jax.random.normal(jax.random.PRNGKey(7), (4, T))
    grad = path_gradient(keys, signs, beta, mean, sigma, weights, T)
    scale = jnp.full((P,), sigma)
    paths = jax.vmap(lambda k, s: driven_path(chain_path_driver(path_key(k), beta, mean, scale, T, s)))(keys, signs)
    cov = sigma**2 * jnp.eye(P)

    def objective(mu):   # (1/E) sum_i sum_t w_it log p(theta_it | theta_i,<t), the paths held fixed
        logp = jax.vmap(lambda th: path_log_density(th, mu, cov, beta))(paths)
        return jnp.sum(weights * logp) / 4

    return grad, jax.grad(objective)(mean)


@pytest.mark.parametrize("beta", [0.2, 0.7])
def test_the_parameter_path_score_is_autodiff_of_the_chains_path_density(beta):
    grad, autodiff = score_and_autodiff(beta)
    np.testing.assert_allclose(np.asarray(grad), np.asarray(autodiff), rtol=2e-4, atol=2e-4)
    assert np.linalg.norm(np.asarray(autodiff)) > 0.1


def test_centred_ranks_span_minus_half_to_half_and_share_ties():
    u = np.asarray(centered_ranks(jnp.asarray([3.0, 1.0, 3.0, 0.0, 5.0])))
    np.testing.assert_allclose(u, [0.125, -0.25, 0.125, -0.5, 0.5])


def test_causal_credit_weighs_each_step_by_the_shaped_return_to_go_and_ended_steps_by_zero():
    rewards = jnp.asarray([[1.0, 0.0, 2.0], [0.0, 3.0, 0.0], [1.0, 1.0, 5.0]])
    mask = jnp.asarray([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    w = np.asarray(credit_weights(rewards, mask, "centered_rank", "causal"))
    togo = np.asarray([[3.0, 2.0, 2.0], [3.0, 3.0, 0.0], [7.0, 6.0, 5.0]])
    expected = np.stack([(rankdata(togo[:, t]) - 1) / 2 - 0.5 for t in range(3)], axis=1) * np.asarray(mask)
    np.testing.assert_allclose(w, expected)
    episode = np.asarray(credit_weights(rewards, mask, "centered_rank", "episode"))
    np.testing.assert_allclose(episode, expected[:, :1] * np.asarray(mask))


def test_a_sweep_of_es_is_one_program_for_any_beta_alpha_and_noise_std_with_a_curve_per_beta():
    cfg = es_config(trials=2, beta=[0.0, 1.0], es={"hidden_sizes": [5], "output": "linear",
                                                   "noise_std": [0.1, 0.3], "eval_episodes": 2})
    before = sweep.COMPILE_COUNT["grid"]
    results, summary = sweep.run(cfg, progress=False, log=lambda *a, **k: None)
    again, _ = sweep.run(es_config(trials=2, beta=[0.3, 0.7], alpha=[0.2], seed=1,
                                   es={"hidden_sizes": [5], "output": "linear", "noise_std": [0.05, 0.2],
                                       "eval_episodes": 2}),
                         progress=False, log=lambda *a, **k: None)
    assert sweep.COMPILE_COUNT["grid"] - before == 1
    assert dict(results["reward"].sizes) == {"beta": 2, "alpha": 1, "noise_std": 2, "trial": 2, "iteration": 2}
    assert set(summary["per_iteration"]["return"]) == set(summary["per_iteration"]["eval_return"]) == {"0", "1"}
    assert summary["env_steps"] == 8 * 2 * (8 + 2) * 12     # cells x iterations x (episodes + eval) x horizon
    assert np.isfinite(again["reward"].values).all() and not summary["nonfinite"]


@pytest.mark.slow
def test_es_learns_on_the_point_mass_where_a_zeroed_gradient_does_not():
    cfg = es_config(iterations=40, episodes=16, horizon=50, es={"hidden_sizes": [8], "output": "linear",
                                                                "noise_std": 0.1})
    exp = registry.make_experiment(cfg)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(jnp.arange(8))
    alphas = jnp.asarray([0.1] * 4 + [0.0] * 4)          # alpha = 0: Adam's step, and so the gradient, zeroed
    betas = jnp.asarray([0.0, 0.5] * 4)
    reward = np.asarray(jax.jit(jax.vmap(lambda k, a, b: run_trial(exp, k, {"beta": b, "alpha": a})["reward"]))(
        keys, alphas, betas))
    gain = reward[:, -5:].mean(1) - reward[:, :5].mean(1)
    assert gain[:4].min() > 0.4, gain       # each learning trial, at beta 0 and 0.5
    assert np.abs(gain[4:]).max() < 0.4, gain


@pytest.mark.parametrize("overrides,message", [
    (["es.noise_std=0.0"], r"^es\.noise_std must be a finite number > 0, got 0\.0"),
    (["es.hidden_sizes=[16, 0]"], r"^es\.hidden_sizes\[1\] must be an integer >= 1, got 0"),
    (["es.shaping=\"fitness\""], r"^es\.shaping must be one of"),
    (["es.credit=\"future\""], r"^es\.credit must be one of"),
    (["es.obs_norm=false", "es.obs_std_floor=0.1"], r"^es\.obs_std_floor is read only with es\.obs_norm = true"),
    (["analysis.episodes=5"], r"^analysis must be left out: it is unused by the es learner"),
    (["pg.param_std=0.5"], r"section \[pg\] given but learner is 'es'"),
])
def test_a_bad_es_setting_is_an_error_naming_the_field(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(SMOKE, overrides)


@pytest.mark.parametrize("episodes,message", [(7, r"^episodes must be even with es\.antithetic = true"),
                                              (1, r"^episodes must be an integer >= 2 with learner 'es'")])
def test_episodes_that_cannot_be_shaped_or_paired_are_an_error_naming_episodes(episodes, message):
    with pytest.raises(ConfigError, match=message):
        registry.make_experiment(es_config(episodes=episodes))
