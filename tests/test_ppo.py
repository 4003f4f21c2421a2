"""The PPO learner's action densities, its settings and its registration.

The exact density of an episode's actions (the Kalman filter of actions with z(s_t) as
the observation row) is checked against the joint Gaussian density of all the
episode's actions, evaluated directly from their covariance with NumPy (float64), and
its gradients against those of the joint density's dense form.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State
from scipy.stats import multivariate_normal

from gexplore import registry
from gexplore.config import make_config
from gexplore.core.experiment import run_trial
from gexplore.errors import ConfigError
from gexplore.ppo.config import PPOConfig
from gexplore.ppo.likelihood import colored_whitener, episode_log_prob
from gexplore.ppo.loss import gae
from gexplore.ppo.networks import Actor
from gexplore.core.obs_stats import init_stats, update_stats, variance
from gexplore.processes.action_noise import colored_correlation
from gexplore.processes.chain import correlation_matrix
from gexplore.processes.piecewise import piecewise_correlation

T, OBS, A = 7, 3, 2
HIDDEN = (5, 3)            # F = 3 features z(s) per output


@pytest.fixture(scope="module")
def episode():
    """A small actor and one episode: z (T, F), residuals a - mu (T, A), log_std (P,)."""
    with jax.enable_x64(True):
        actor = Actor(HIDDEN, A)
        obs = jax.random.normal(jax.random.PRNGKey(0), (T, OBS), jnp.float64)
        params = jax.jit(actor.init)(jax.random.PRNGKey(1), obs[0])
        actions = jax.random.normal(jax.random.PRNGKey(2), (T, A), jnp.float64)
        F = HIDDEN[-1]
        log_std = jnp.log(jnp.linspace(0.5, 1.5, F * A))
        return actor, params, obs, actions, log_std


def _joint_cov(z, log_std, corr, base_std=0.0):
    """Covariance (T, T) per output k of z_t^T theta_tk: (Z Sigma_k Z^T) o E (+ base^2 I)."""
    F = z.shape[1]
    sig2 = np.exp(2.0 * np.asarray(log_std)).reshape(A, F)
    return [(z @ np.diag(sig2[k]) @ z.T) * corr + base_std**2 * np.eye(len(z)) for k in range(A)]


def _direct_log_density(resid, covs, upto=None):
    upto = len(resid) if upto is None else upto
    return sum(multivariate_normal(np.zeros(upto), c[:upto, :upto]).logpdf(resid[:upto, k])
               for k, c in enumerate(covs))


def _parts(episode):
    actor, params, obs, actions, log_std = episode
    mu, z = jax.jit(actor.apply)(params, obs)
    return np.asarray(z), np.asarray(actions - mu)


CASES = [
    ("chain", 0.3, {}, lambda beta, n: correlation_matrix(beta, n)),
    ("chain", 1.0, {}, lambda beta, n: correlation_matrix(beta, n)),
    ("chain", 0.05, {"base_std": 0.2}, lambda beta, n: correlation_matrix(beta, n)),
    ("piecewise", 0.0, {"block_length": 3}, lambda beta, n: piecewise_correlation(3, n)),
]


@pytest.mark.parametrize("scheme,beta,extra,corr", CASES, ids=["chain0.3", "chain1", "chain_base", "piecewise3"])
def test_exact_density_is_the_joint_gaussian_of_the_episode(episode, scheme, beta, extra, corr):
    """Every prefix sum_{t<=tau} log p(a_t | a_<t) equals log N(a_0..a_tau) of the joint
    Gaussian (its covariance built directly), so each term is the conditional density."""
    ppo = PPOConfig(exploration=scheme, likelihood="exact", **extra)
    with jax.enable_x64(True):
        z, resid = _parts(episode)
        logp, floored = jax.jit(lambda z, r, s: episode_log_prob(ppo, z, r, s, beta))(
            jnp.asarray(z), jnp.asarray(resid), episode[4])
        covs = _joint_cov(z, episode[4], np.asarray(corr(beta, T)), ppo.base_std)
        prefix = np.cumsum(np.asarray(logp))
        direct = [_direct_log_density(resid, covs, tau + 1) for tau in range(T)]
    assert not np.any(np.asarray(floored))
    np.testing.assert_allclose(prefix, direct, rtol=1e-9, atol=1e-9)


def test_colored_exact_density_is_the_joint_gaussian(episode):
    ppo = PPOConfig(exploration="colored", likelihood="exact")
    with jax.enable_x64(True):
        _, resid = _parts(episode)
        log_std = jnp.log(jnp.asarray([0.7, 1.3]))
        W = jnp.asarray(colored_whitener(ppo, T))
        logp, _ = jax.jit(lambda r, s, w: episode_log_prob(ppo, jnp.zeros((T, 3)), r, s, 1.0, w))(
            jnp.asarray(resid), log_std, W)
        K = np.asarray(colored_correlation(1.0, T), np.float64)
        covs = [np.exp(2 * float(s)) * K for s in log_std]
    # rtol 1e-6: the whitener is float64, of the correlation gexplore builds in float32
    np.testing.assert_allclose(np.sum(np.asarray(logp)), _direct_log_density(resid, covs), rtol=1e-6)


def test_exact_density_gradients_agree_with_the_joint_density(episode):
    """jax.grad of the Kalman form and of the dense joint Gaussian (Cholesky of the
    episode's action covariance), w.r.t. the actor's parameters and log_std, agree;
    z(s) has its gradient stopped in both, as in the PPO loss."""
    actor, params, obs, actions, log_std = episode
    ppo = PPOConfig(exploration="chain", likelihood="exact")
    beta = 0.4

    def kalman(params, log_std):
        mu, z = actor.apply(params, obs)
        z = jax.lax.stop_gradient(z)
        return jnp.sum(episode_log_prob(ppo, z, actions - mu, log_std, beta)[0])

    def dense(params, log_std):
        mu, z = actor.apply(params, obs)
        z = jax.lax.stop_gradient(z)
        corr = correlation_matrix(beta, T)
        sig2 = jnp.exp(2.0 * log_std).reshape(A, -1)
        total = 0.0
        for k in range(A):
            cov = (z @ jnp.diag(sig2[k]) @ z.T) * corr
            total += jax.scipy.stats.multivariate_normal.logpdf(actions[:, k] - mu[:, k], jnp.zeros(T), cov)
        return total

    with jax.enable_x64(True):
        value_k, grad_k = jax.jit(jax.value_and_grad(kalman, argnums=(0, 1)))(params, log_std)
        value_d, grad_d = jax.jit(jax.value_and_grad(dense, argnums=(0, 1)))(params, log_std)
    np.testing.assert_allclose(value_k, value_d, rtol=1e-9)
    for gk, gd in zip(jax.tree.leaves(grad_k), jax.tree.leaves(grad_d)):
        np.testing.assert_allclose(gk, gd, rtol=1e-7, atol=1e-9)
    assert float(jnp.max(jnp.abs(grad_k[1]))) > 0.0


def test_exact_density_at_beta_one_is_the_marginal(episode):
    """beta = 1 draws a fresh theta every step: the exact and the per-step (gSDE) forms agree."""
    with jax.enable_x64(True):
        z, resid = (jnp.asarray(x) for x in _parts(episode))

        @jax.jit
        def forms(z, resid, log_std):
            exact, marginal = PPOConfig(likelihood="exact"), PPOConfig(likelihood="marginal")
            return (episode_log_prob(exact, z, resid, log_std, 1.0)[0],
                    episode_log_prob(marginal, z, resid, log_std, 1.0)[0],
                    episode_log_prob(exact, z, resid, log_std, 0.2)[0])

        exact, marginal, coherent = forms(z, resid, episode[4])
    np.testing.assert_allclose(exact, marginal, rtol=1e-10)
    assert np.max(np.abs(np.asarray(coherent - marginal))) > 1e-3


def test_observation_statistics_match_numpy_over_batches():
    rng = np.random.default_rng(0)
    batches = [rng.normal(2.0, 3.0, (4, 5, 2)) for _ in range(3)]
    masks = [np.ones((4, 5)), (rng.uniform(size=(4, 5)) > 0.3).astype(float), np.ones((4, 5))]
    norm = init_stats(2, jnp.float32)
    for b, m in zip(batches, masks):
        norm = update_stats(norm, jnp.asarray(b, jnp.float32), jnp.asarray(m, jnp.float32))
    seen = np.concatenate([b[m > 0] for b, m in zip(batches, masks)])
    np.testing.assert_allclose(norm.mean, seen.mean(0), rtol=1e-5)
    np.testing.assert_allclose(variance(norm), seen.var(0), rtol=1e-4)
    assert float(norm.count) == len(seen)


def test_rows_of_weight_zero_count_nothing_even_when_not_finite():
    """A masked row (weight 0) leaves the statistics as they are without it, NaN or not."""
    rows = jnp.asarray([[1.0, 2.0], [3.0, 5.0], [jnp.nan, jnp.inf]], jnp.float32)
    with_nan = update_stats(init_stats(2, jnp.float32), rows, jnp.asarray([1.0, 1.0, 0.0]))
    without = update_stats(init_stats(2, jnp.float32), rows[:2], jnp.asarray([1.0, 1.0]))
    for a, b in zip(with_nan, without):
        np.testing.assert_array_equal(a, b)


class Blowup(Env):
    """obs (2,) counts up by about 1 a step; the step from obs 3 turns it NaN and sets
    done, as Playground's envs end an episode whose physics state became NaN."""

    def reset(self, rng):
        zero = jnp.zeros(())
        return State(pipeline_state=None, obs=jnp.zeros(2), reward=zero, done=zero, info={})

    def step(self, state, action):
        obs = jnp.where(state.obs[0] >= 2.5, jnp.nan, state.obs + 1.0 + 0.1 * action[0])
        return state.replace(obs=obs, reward=jnp.ones(()), done=jnp.any(jnp.isnan(obs)).astype(jnp.float32))

    observation_size, action_size, backend = 2, 1, "analytic"


# the chain's case runs the Kalman filter over the ended steps too; white adds a compile
@pytest.mark.parametrize("exploration", [pytest.param("white", marks=pytest.mark.slow), "chain"])
def test_an_episode_that_ends_in_a_non_finite_state_is_counted_and_poisons_no_later_update(exploration):
    """The NaN state an episode ended in stays behind the end (registry.Absorbing); it
    reaches no loss, advantage or observation statistic: every update is applied, the
    next iteration's episodes run as long, and ``health_nonfinite_obs`` counts them."""
    cfg = make_config(**dict(PPO_CONFIG, iterations=2, horizon=6),
                      ppo={"exploration": exploration, "hidden_sizes": [4], "minibatches": 2,
                           "base_std": 0.1 if exploration == "chain" else 0.0})
    exp = registry.make_experiment(cfg, env=registry.Absorbing(Blowup()))
    out = jax.jit(lambda k: run_trial(exp, k, {"beta": jnp.float32(0.5), "alpha": jnp.float32(3e-2)}))(
        jax.random.PRNGKey(0))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in out.values())
    np.testing.assert_array_equal(out["health_nonfinite_grad"], 0.0)
    np.testing.assert_array_equal(out["health_nonfinite_obs"], 1.0)
    np.testing.assert_array_equal(out["episode_length"], 4.0)


# ----------------------------------------------------------------- settings

PPO_CONFIG = dict(task="point_mass", learner="ppo", trials=1, iterations=1, episodes=4, horizon=5, beta=[0.5],
                  alpha=[1e-3], figures=["fig1a"])


@pytest.mark.parametrize("ppo,message", [
    ({"exploration": "pink"}, "ppo.exploration"),
    ({"likelihood": "joint"}, "ppo.likelihood"),
    ({"clip": 0.0}, "ppo.clip"),
    ({"discount": 1.5}, "ppo.discount"),
    ({"hidden_sizes": []}, "ppo.hidden_sizes"),
    ({"hidden_sizes": [0]}, "ppo.hidden_sizes"),
    ({"epochs": 0}, "ppo.epochs"),
    ({"init_std": -1.0}, "ppo.init_std"),
    ({"exploration": "white", "likelihood": "marginal"}, "ppo.likelihood"),
    ({"exploration": "chain", "block_length": 8}, "ppo.block_length"),
    ({"exploration": "white", "base_std": 0.1}, "ppo.base_std"),
    ({"exploration": "colored", "color_exponent": 3.0}, "ppo.color_exponent"),
])
def test_bad_fields_are_named(ppo, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        make_config(**PPO_CONFIG, ppo=ppo)


def test_minibatches_must_divide_the_episodes():
    cfg = make_config(**PPO_CONFIG, ppo={"minibatches": 3})
    with pytest.raises(ConfigError, match=r"ppo\.minibatches"):
        registry.make_experiment(cfg)


def test_a_beta_grid_needs_the_chain():
    cfg = make_config(**{**PPO_CONFIG, "beta": [0.1, 1.0]}, ppo={"exploration": "white"})
    with pytest.raises(ConfigError, match="beta: ppo.exploration = 'white'"):
        registry.make_experiment(cfg)


def test_ppo_is_a_registered_learner_with_its_section():
    cfg = make_config(**PPO_CONFIG, ppo={"exploration": "piecewise", "block_length": 3})
    assert "ppo" in registry.learner_names()
    assert cfg.ppo == dataclasses.replace(PPOConfig(), exploration="piecewise", block_length=3)
    with pytest.raises(ConfigError, match="analysis"):
        make_config(**PPO_CONFIG, analysis={"episodes": 3})


def test_gae_matches_the_direct_sums_and_does_not_bootstrap_past_an_end():
    """A_t = sum_k (gamma lambda)^k delta_{t+k} within the episode; at the step that ended
    it the next value is not used; at the horizon V(s_T) is."""
    rng = np.random.default_rng(1)
    r, v = rng.normal(size=6), rng.normal(size=6)
    last, gamma, lam = 0.7, 0.9, 0.8
    for end in (None, 3):
        ended = np.zeros(6)
        if end is not None:
            ended[end] = 1.0
        nxt = np.append(v[1:], last) * (1.0 - ended)
        delta = r + gamma * nxt - v
        expected = np.zeros(6)
        for t in range(6):
            acc, k = 0.0, t
            while k < 6:
                acc += (gamma * lam) ** (k - t) * delta[k]
                if ended[k]:
                    break
                k += 1
            expected[t] = acc
        adv, targets = gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(last), jnp.asarray(ended), gamma, lam)
        np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(targets, expected + v, rtol=1e-5, atol=1e-6)


def _gae_inputs():
    rng = np.random.default_rng(2)
    return rng.normal(size=6), rng.normal(size=6), 0.7, 0.9, 0.8


def test_a_dropped_time_limit_step_has_no_advantage_its_own_value_as_target_and_no_bootstrap():
    """time_limit = "drop": delta_{T-1} = 0, so A_{T-1} = 0, R_{T-1} = V(s_{T-1}), the
    earlier steps' sums stop before it, and V(s_T) enters nothing."""
    r, v, last, gamma, lam = _gae_inputs()
    truncated = np.zeros(6)
    truncated[-1] = 1.0
    delta = r + gamma * np.append(v[1:], last) - v
    delta[-1] = 0.0
    expected = np.array([sum((gamma * lam) ** (k - t) * delta[k] for k in range(t, 6)) for t in range(6)])
    for bootstrap in (last, -50.0):
        adv, targets = gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(bootstrap), jnp.zeros(6), gamma, lam,
                           jnp.asarray(truncated))
        np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(targets, expected + v, rtol=1e-5, atol=1e-6)
    assert float(adv[-1]) == 0.0


def test_the_vtrace_advantage_is_the_reward_plus_the_next_target_less_the_value():
    """advantage = "vtrace": A_t = r_t + gamma (1 - d_t) R_{t+1} - V(s_t), R the GAE
    targets and R_T = V(s_T); the targets are GAE's."""
    r, v, last, gamma, lam = _gae_inputs()
    ended = np.zeros(6)
    ended[3] = 1.0
    args = (jnp.asarray(r), jnp.asarray(v), jnp.asarray(last), jnp.asarray(ended), gamma, lam)
    _, targets = gae(*args)
    adv, vtrace_targets = gae(*args, advantage="vtrace")
    expected = r + gamma * (1.0 - ended) * np.append(np.asarray(targets)[1:], last) - v
    np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(vtrace_targets, targets, rtol=1e-6)


def _trial_metrics(exploration, **extra):
    """The metrics (2, ...) of a 2-iteration PPO trial on the point mass."""
    settings = dict(PPO_CONFIG, iterations=2, episodes=4, horizon=6)
    cfg = make_config(**settings, ppo={"exploration": exploration, "hidden_sizes": [4], "minibatches": 2,
                                       "base_std": 0.1 if exploration == "chain" else 0.0, **extra})
    exp = registry.make_experiment(cfg)
    out = jax.jit(lambda k: run_trial(exp, k, {"beta": jnp.float32(0.5), "alpha": jnp.float32(3e-2)}))(
        jax.random.PRNGKey(0))
    return {name: np.asarray(v) for name, v in out.items()}


@pytest.fixture(scope="module")
def textbook_rewards():
    return _trial_metrics("white")["reward"]


@pytest.mark.parametrize("estimate", [{"advantage": "vtrace"}, {"time_limit": "drop"},
                                      {"advantage_timing": "minibatch"}, {"obs_stats_update": "before"}])
def test_each_brax_estimate_changes_the_update_and_not_the_episodes_before_it(estimate, textbook_rewards):
    """The first iteration's episodes are the same under every estimate (they come before
    any update); the second's differ, because the update did."""
    changed = _trial_metrics("white", **estimate)["reward"]
    assert textbook_rewards[0] == changed[0]
    assert textbook_rewards[1] != changed[1]


@pytest.fixture(scope="module")
def evaluated_trials():
    """The metrics of a trial with 3 evaluation episodes an iteration, per exploration."""
    return {name: _trial_metrics(name, eval_episodes=3) for name in ("white", "chain", "colored")}


@pytest.mark.parametrize("exploration", ["white", "chain"])   # action noise and parameter space
def test_evaluation_episodes_add_eval_metrics_and_leave_every_other_metric_identical(exploration,
                                                                                     evaluated_trials):
    plain = _trial_metrics(exploration)
    evaluated = evaluated_trials[exploration]
    assert set(evaluated) == set(plain) | {"eval_reward", "eval_return"}
    for name in plain:
        np.testing.assert_array_equal(plain[name], evaluated[name], err_msg=name)


def test_evaluation_episodes_follow_the_mean_action_whatever_the_noise(evaluated_trials):
    """Before any update every scheme has the same actor (its key does not depend on the
    scheme), so the noise-free episodes of the first iteration return the same under
    each, while the exploring episodes differ."""
    first = {name: (m["eval_return"][0], m["return"][0]) for name, m in evaluated_trials.items()}
    assert first["chain"][0] == pytest.approx(first["white"][0], rel=1e-6)
    assert first["colored"][0] == pytest.approx(first["white"][0], rel=1e-6)
    assert len({r for _, r in first.values()}) == 3
