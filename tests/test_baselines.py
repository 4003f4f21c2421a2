"""The exploration baselines of Fig. 1b: their processes, exact gradients, and the grid.

Statistical checks use N paths and 5 standard errors at that size: the sample variance
of N(0, s^2) has SE s^2 sqrt(2 / (N - 1)), a sample correlation rho has SE about
(1 - rho^2) / sqrt(N), a sample mean SE s / sqrt(N).
"""

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import registry
from gexplore.envs.point_mass import PointMass, PointMassConfig
from gexplore import processes as ex
from gexplore import pg
from gexplore.config import ConfigError, load_config, make_config

from gexplore.core import policies
from gexplore.core.rollout import Rollouts
from gexplore.core import rollout as _ro
from gexplore.processes.chain import beta_chain
from gexplore import processes
from gexplore.processes import action_noise


def rollout(env, key, params, mean, cov, T, scheme=beta_chain):
    """One episode of the one rollout under a = s^T theta (one action: actions (T,))."""
    policy = policies.identity(env.observation_size, 1)
    ep = _ro.rollout(env, key, policy, params, mean, jnp.linalg.cholesky(cov), T, scheme)
    return ep._replace(actions=ep.actions[..., 0])


ROOT = Path(__file__).resolve().parent.parent
FIG1B = ROOT / "configs" / "fig1b_baselines.toml"

N = 20_000
T = 20
SIGMA = 2.0
MEAN = np.array([0.5, -1.0])
COV = np.array([[1.0, 0.3], [0.3, 2.0]])
OU = ex.OUParams(SIGMA, 0.15, 0.1)

# name -> (scheme, params, lag-k correlation of the action noise)
NOISE = {
    "white": (ex.white_noise, ex.WhiteNoiseParams(SIGMA), lambda k: float(k == 0)),
    "coherent": (ex.coherent_noise, ex.CoherentNoiseParams(SIGMA, 0.3), lambda k: 0.7**k),
    "ou": (ex.ou_noise, OU, lambda k: np.exp(-0.15 * 0.1 * k)),
    "pink": (ex.colored_noise(T), ex.ColoredNoiseParams(SIGMA, 1.0),
             lambda k: float(ex.colored_correlation(1.0, T)[0, k])),
    "red": (ex.colored_noise(T), ex.ColoredNoiseParams(SIGMA, 2.0),
            lambda k: float(ex.colored_correlation(2.0, T)[0, k])),
}


@functools.lru_cache(maxsize=None)
def draws(name, n=N):
    scheme, params = (NOISE[name][:2] if name in NOISE else (ex.piecewise_constant, ex.PiecewiseParams(4)))
    keys = jax.random.split(jax.random.PRNGKey(1), n)
    fn = jax.jit(jax.vmap(lambda k: ex.sample_scheme(k, scheme, params, jnp.asarray(MEAN), jnp.asarray(COV), T)))
    thetas, noise = fn(keys)
    return np.asarray(thetas), np.asarray(noise)


# ----------------------------------------------------------------- processes


@pytest.mark.parametrize("name", list(NOISE))
def test_action_noise_is_n_0_sigma2_at_the_first_and_last_step(name):
    thetas, noise = draws(name)
    np.testing.assert_array_equal(thetas, np.broadcast_to(MEAN.astype(np.float32), thetas.shape))
    for t in (0, T - 1):
        assert abs(noise[:, t].mean()) < 5 * SIGMA / np.sqrt(N)
        assert abs(noise[:, t].var() - SIGMA**2) < 5 * SIGMA**2 * np.sqrt(2 / (N - 1))


@pytest.mark.parametrize("name", list(NOISE))
@pytest.mark.parametrize("lag", [1, 3, 8])
def test_action_noise_correlation_depends_on_the_lag_only(name, lag):
    _, noise = draws(name)
    expected = NOISE[name][2](lag)
    tol = 5 * max(1 - expected**2, 1e-3) / np.sqrt(N)
    for start in (0, T - 1 - lag):  # from the episode's first step, and ending at its last
        rho = np.corrcoef(noise[:, start], noise[:, start + lag])[0, 1]
        assert abs(rho - expected) < tol, (start, rho, expected)


def test_colored_correlation_is_the_inverse_fft_of_a_power_law_spectrum():
    c, M = 1.3, 2 * T
    power = np.maximum(np.fft.rfftfreq(M), 1.0 / M) ** (-c)  # low-frequency cutoff at 1/M
    acf = np.fft.ifft(np.concatenate([power, power[1:-1][::-1]])).real
    K = np.asarray(ex.colored_correlation(c, T))
    np.testing.assert_allclose(K[0], acf[:T] / acf[0], atol=1e-6)
    j, k = np.indices((T, T))
    np.testing.assert_allclose(K, (acf[:T] / acf[0])[np.abs(j - k)], atol=1e-6)


def test_colored_noise_with_exponent_zero_is_white():
    np.testing.assert_allclose(ex.colored_correlation(0.0, T), np.eye(T), atol=1e-6)


def test_piecewise_parameters_are_n_mu_sigma_held_for_n_steps_then_redrawn():
    thetas, noise = draws("piecewise")  # n = 4
    np.testing.assert_array_equal(noise, 0.0)
    for t in (0, T - 1):
        x = thetas[:, t]
        assert np.all(np.abs(x.mean(0) - MEAN) < 5 * np.sqrt(np.diag(COV) / N))
        cov_se = np.sqrt((np.outer(np.diag(COV), np.diag(COV)) + COV**2) / N)
        assert np.all(np.abs(np.cov(x.T) - COV) < 5 * cov_se)
    blocks = thetas.reshape(N, T // 4, 4, 2)
    np.testing.assert_array_equal(blocks, np.repeat(blocks[:, :, :1], 4, axis=2))
    rho = np.corrcoef(thetas[:, 3, 0], thetas[:, 4, 0])[0, 1]  # across a block edge
    assert abs(rho) < 5 / np.sqrt(N)
    np.testing.assert_array_equal(ex.piecewise_correlation(4, 8), np.kron(np.eye(2), np.ones((4, 4))))


SCHEME_GRIDS = {
    "white": (ex.white_noise, ex.WhiteNoiseParams(jnp.array([1.0, 3.0]))),
    "coherent": (ex.coherent_noise, ex.CoherentNoiseParams(jnp.array([1.0, 3.0]), jnp.array([0.2, 0.9]))),
    "ou": (ex.ou_noise, ex.OUParams(jnp.array([1.0, 3.0]), jnp.array([0.15, 2.0]), jnp.array([0.1, 0.1]))),
    "colored": (ex.colored_noise(T), ex.ColoredNoiseParams(jnp.array([1.0, 3.0]), jnp.array([0.5, 2.0]))),
    "piecewise": (ex.piecewise_constant, ex.PiecewiseParams(jnp.array([2, 7]))),
}


@pytest.mark.parametrize("name", list(SCHEME_GRIDS))
def test_a_scheme_vmaps_over_its_own_parameters_in_one_program(name):
    scheme, grid = SCHEME_GRIDS[name]
    key = jax.random.PRNGKey(4)
    run = lambda p: ex.sample_scheme(key, scheme, p, jnp.asarray(MEAN), jnp.asarray(COV), T)
    thetas, noise = jax.jit(jax.vmap(run))(grid)
    # float32 rounding, jitted against eager: colored noise sums 2(T+1) terms of size ~sigma
    atol = 2 * (T + 1) * 3.0 * np.finfo(np.float32).eps
    for i in range(2):
        one = run(jax.tree.map(lambda a: a[i], grid))
        np.testing.assert_allclose(thetas[i], one[0], rtol=1e-6, atol=atol)
        np.testing.assert_allclose(noise[i], one[1], rtol=1e-6, atol=atol)


def test_switch_scheme_draws_what_the_active_scheme_draws_alone():
    schemes = (ex.beta_chain, ex.white_noise, ex.piecewise_constant)
    params = (jnp.asarray(0.3), ex.WhiteNoiseParams(jnp.asarray(2.0)), ex.PiecewiseParams(jnp.asarray(3)))
    union = ex.switch_scheme(schemes)
    key = jax.random.PRNGKey(5)
    for i, scheme in enumerate(schemes):
        sp = ex.SwitchParams(index=jnp.asarray(i), params=params)
        got = ex.sample_scheme(key, union, sp, jnp.asarray(MEAN), jnp.asarray(COV), T)
        want = ex.sample_scheme(key, scheme, params[i], jnp.asarray(MEAN), jnp.asarray(COV), T)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


# ----------------------------------------------------------------- gradients

D, TG = 2, 7  # a small case for autodiff


def _small_case(scheme_name, params, seed=0):
    """Random states, and actions drawn from the scheme around mu, in float64."""
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    features = jax.random.normal(k1, (TG, D)) * jnp.array([3.0, 1.0])
    mean = jnp.array([0.4, -0.7])
    cov = jnp.array([[1.0, 0.2], [0.2, 0.5]])
    scheme = pg.scheme_sampler(scheme_name, TG)
    thetas, noise = ex.sample_scheme(k2, scheme, params, mean, cov, TG)
    actions = jnp.sum(features * thetas, axis=-1) + noise
    ep = Rollouts(obs=features, next_obs=features, features=features, actions=actions, applied=actions,
                  rewards=jnp.zeros(TG), mask=jnp.ones(TG), thetas=thetas)
    return jax.tree.map(lambda a: a[None], ep), mean, cov


def _action_prefix_logp(features, actions, cov_a):
    def logp(mean, t):
        m = features[: t + 1] @ mean
        return jax.scipy.stats.multivariate_normal.logpdf(actions[: t + 1], m, cov_a[: t + 1, : t + 1])
    return logp


def test_colored_scores_from_a_precomputed_whitener_equal_the_in_program_factorisation():
    with jax.enable_x64(True):
        params = ex.ColoredNoiseParams(jnp.asarray(1.5), jnp.asarray(1.7))
        ep, mean, cov = _small_case("colored", params, seed=3)
        W = action_noise.noise_whitener(processes.COLORED, {"noise_std": 1.5, "color_exponent": 1.7}, TG)
        fast = pg.scheme_scores("colored", ep, mean, cov, params, constants=jnp.asarray(W))
        np.testing.assert_allclose(fast, pg.scheme_scores("colored", ep, mean, cov, params), rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("n", [2, 3, TG])
def test_piecewise_scores_equal_autodiff_of_the_block_parameter_log_density(n):
    with jax.enable_x64(True):
        params = ex.PiecewiseParams(jnp.asarray(n))
        ep, mean, cov = _small_case("piecewise", params, seed=n)
        thetas = ep.thetas[0]
        g = pg.scheme_scores("piecewise", ep, mean, cov, params)[0]

        def logp(mu, t):  # the blocks begun by step t, each theta_b ~ N(mu, Sigma)
            starts = [j for j in range(0, t + 1, n)]
            return sum(jax.scipy.stats.multivariate_normal.logpdf(thetas[j], mu, cov) for j in starts)

        want = np.stack([jax.grad(logp)(mean, t) for t in range(TG)])
        np.testing.assert_allclose(np.cumsum(np.asarray(g), axis=0), want, rtol=1e-8, atol=1e-10)
        assert bool(pg.uses_parameter_scores("piecewise", params))


def test_piecewise_scores_with_n_1_equal_autodiff_of_the_action_log_density():
    with jax.enable_x64(True):
        params = ex.PiecewiseParams(jnp.asarray(1))
        ep, mean, cov = _small_case("piecewise", params, seed=7)
        g = pg.scheme_scores("piecewise", ep, mean, cov, params)[0]
        cov_a = processes.action_covariance(processes.PIECEWISE, params, ep.features[0], cov)
        np.testing.assert_allclose(cov_a, np.diag(np.diag(cov_a)))  # independent steps
        logp = _action_prefix_logp(ep.features[0], ep.actions[0], cov_a)
        want = np.stack([jax.grad(logp)(mean, t) for t in range(TG)])
        np.testing.assert_allclose(np.cumsum(np.asarray(g), axis=0), want, rtol=1e-8, atol=1e-10)


# --------------------------------------------------- equalities between schemes

ENV = PointMass(PointMassConfig())
TP = 50


def _episodes(scheme, params, mean, key=jax.random.PRNGKey(11), num=7):
    cov = jnp.eye(2)
    keys = jax.random.split(key, num)
    return jax.jit(jax.vmap(lambda k: rollout(ENV, k, params, mean, cov, TP, scheme=scheme)))(keys), cov


MU = jnp.array([-0.3, -0.8])


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_piecewise_with_n_1_equals_the_chain_at_beta_1():
    pw, cov = _episodes(ex.piecewise_constant, ex.PiecewiseParams(jnp.asarray(1)), MU)
    ch, _ = _episodes(ex.beta_chain, jnp.asarray(1.0), MU)
    np.testing.assert_allclose(pw.thetas, ch.thetas, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(pw.rewards, ch.rewards, rtol=1e-5, atol=1e-6)
    g_pw = pg.scheme_gradient("piecewise", pw, MU, cov, ex.PiecewiseParams(1))
    g_ch = pg.gradient(ch, MU, cov, 1.0)
    np.testing.assert_allclose(g_pw, g_ch, rtol=1e-4)


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_piecewise_with_n_T_equals_the_chain_at_beta_0():
    pw, cov = _episodes(ex.piecewise_constant, ex.PiecewiseParams(jnp.asarray(TP)), MU)
    ch, _ = _episodes(ex.beta_chain, jnp.asarray(0.0), MU)
    np.testing.assert_allclose(pw.thetas, ch.thetas, rtol=1e-6, atol=1e-6)
    g_pw = pg.scheme_gradient("piecewise", pw, MU, cov, ex.PiecewiseParams(TP))
    g_ch = pg.gradient(ch, MU, cov, 0.0)
    np.testing.assert_allclose(g_pw, g_ch, rtol=1e-5)


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_coherent_action_noise_with_beta_1_equals_white_noise():
    co, cov = _episodes(ex.coherent_noise, ex.CoherentNoiseParams(jnp.asarray(3.0), jnp.asarray(1.0)), MU)
    wh, _ = _episodes(ex.white_noise, ex.WhiteNoiseParams(jnp.asarray(3.0)), MU)
    np.testing.assert_allclose(co.actions, wh.actions, rtol=1e-6, atol=1e-6)
    g_co = pg.scheme_gradient("coherent", co, MU, cov, ex.CoherentNoiseParams(3.0, 1.0))
    g_wh = pg.scheme_gradient("white", wh, MU, cov, ex.WhiteNoiseParams(3.0))
    np.testing.assert_allclose(g_co, g_wh, rtol=1e-5)


# ------------------------------------------------------------------- errors


@pytest.mark.parametrize("condition, field", [
    ({"scheme": "piecewise", "n": 0}, "pg.conditions[0].n"),
    ({"scheme": "white", "noise_std": -1.0}, "pg.conditions[0].noise_std"),
    ({"scheme": "pink"}, "pg.conditions[0].scheme"),
    ({"scheme": "coherent", "beta": 0.0}, "pg.conditions[0].beta"),
    ({"scheme": "colored", "color_exponent": 2.5}, "pg.conditions[0].color_exponent"),
    ({"scheme": "ou", "reversion_rate": 0.0}, "pg.conditions[0].reversion_rate"),
    ({"scheme": "chain"}, "pg.conditions[0].beta"),
    ({"scheme": "white", "n": 3}, "pg.conditions[0].n"),
])
def test_bad_scheme_parameters_are_config_errors_naming_the_field(condition, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        make_config(pg={"conditions": [condition]})


def test_repeated_condition_labels_are_an_error():
    with pytest.raises(ConfigError, match=r"pg.conditions\[1\].label"):
        make_config(pg={"conditions": [{"scheme": "white"}, {"scheme": "white"}]})


@pytest.mark.parametrize("scheme, params, field", [
    (ex.piecewise_constant, ex.PiecewiseParams(0), "n"),
    (ex.white_noise, ex.WhiteNoiseParams(-1.0), "noise_std"),
    (ex.coherent_noise, ex.CoherentNoiseParams(1.0, 0.0), "beta"),
    (ex.colored_noise(4), ex.ColoredNoiseParams(1.0, 3.0), "color_exponent"),
    (ex.ou_noise, ex.OUParams(1.0, -0.1, 0.1), "reversion_rate"),
])
def test_bad_parameters_given_to_a_scheme_are_errors_naming_the_field(scheme, params, field):
    with pytest.raises(ValueError, match=field):
        ex.sample_scheme(jax.random.PRNGKey(0), scheme, params, jnp.zeros(2), jnp.eye(2), 4)


def test_default_action_noise_std_is_the_initial_policys_action_std_at_the_first_state():
    env = PointMassConfig()
    second_moment = env.x0_mean**2 + env.x0_std**2 + env.v0_mean**2 + env.v0_std**2  # E[s0^T I s0]
    assert abs(pg.PGConfig().action_noise_std - np.sqrt(second_moment)) < 0.005
    assert load_config(FIG1B).pg.action_noise_std == pg.PGConfig().action_noise_std


# ------------------------------------------------------------- the fig1b grid


def test_fig1b_config_loads_with_the_paper_baselines_and_the_fig1a_step_sizes():
    cfg = load_config(FIG1B)
    schemes = [c.scheme for c in cfg.pg.conditions]
    assert schemes[:3] == ["chain", "white", "coherent"]
    assert sorted(c.n for c in cfg.pg.conditions if c.scheme == "piecewise") == [2, 5, 10, 25]
    assert {"colored", "ou"} <= set(schemes)
    assert cfg.alpha == load_config().alpha and cfg.trials == 20
    assert registry.make_experiment(cfg).axes == ("condition", "alpha")


@pytest.fixture(scope="module")
def fig1b_two_trials():
    from gexplore.sweep import run

    cfg = load_config(FIG1B, ["trials=2", "analysis.episodes=10"])
    return cfg, *run(cfg, progress=False)


def test_two_trial_fig1b_run_has_a_scheme_in_every_summary_condition(fig1b_two_trials):
    cfg, _, summary = fig1b_two_trials
    conds = summary["conditions"]
    assert len(conds) == len(cfg.pg.conditions) * len(cfg.alpha)
    assert all(c["scheme"] in processes.process_names() for c in conds)
    assert {c["scheme"] for c in conds} == {c.scheme for c in cfg.pg.conditions}
    assert summary["nonfinite"] == []


def test_smoothness_metric_is_recorded_for_every_condition(fig1b_two_trials, tmp_path):
    cfg, results, summary = fig1b_two_trials
    rms = results["rms_action_diff"]
    assert rms.dims == ("condition", "alpha", "trial", "iteration")
    assert rms.values.shape[0] == len(cfg.pg.conditions)
    assert np.all(np.isfinite(rms.values)) and np.all(rms.values > 0)
    assert [e["condition"] for e in summary["smoothness"]] == rms["condition"].values.tolist()
    from gexplore.records.plots import fig1b

    fig1b(results, tmp_path / "fig1b.png")
    assert (tmp_path / "fig1b.png").stat().st_size > 0


def test_chain_condition_gives_the_numbers_of_the_beta_grid(fig1b_two_trials):
    from gexplore.sweep import run

    cfg, results, _ = fig1b_two_trials
    plain, _ = run(load_config(None, ["trials=2", "beta=[0.1]", "figures=[]"]), progress=False)
    label = next(c.name() for c in cfg.pg.conditions if c.scheme == "chain" and c.beta == 0.1)
    np.testing.assert_allclose(results["reward"].sel(condition=label).values,
                               plain["reward"].sel(beta=0.1).values, rtol=1e-5, atol=1e-5)
