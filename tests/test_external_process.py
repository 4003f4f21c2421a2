"""A process defined outside gexplore joins the table and runs in PG and REPS grids.

The process here is a parameter chain whose coherence changes halfway through the
episode: theta_{t+1} = (1 - b_t) theta_t + b_t mu + sqrt(2 b_t - b_t^2) L eps_t with
b_t = beta for the first half of the episode's transitions and beta / 2 after. It is
written against the public contract (:class:`gexplore.processes.base.Process`) and
registered with :func:`gexplore.register_process`; nothing in gexplore names it.
"""

import collections
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gexplore
from gexplore import processes, sweep
from gexplore.config import CONFIG_DIR, load_config
from gexplore.core.rollout import Rollouts
from gexplore.processes.base import ExplorationScheme, ParamField, Process, times_factor
from gexplore.processes.likelihood import over_outputs, prefix_scores_gaussian, times_precision

NAME = "halfway_chain"


class HalfwayParams(NamedTuple):
    beta: jax.Array   # () coherence of the first half


class HalfwayState(NamedTuple):
    theta: jax.Array  # (d,)
    t: jax.Array      # () int32


def transition_betas(params: HalfwayParams, T: int) -> jax.Array:
    """b_t (T - 1,) of the transitions t -> t + 1."""
    beta = jnp.asarray(params.beta)
    return jnp.where(jnp.arange(T - 1) + 1 < T // 2, beta, beta / 2.0)


def sampler(horizon: int) -> ExplorationScheme:
    def init(key, params, mean, scale_tril):
        eps = jax.random.normal(key, mean.shape, mean.dtype)
        return HalfwayState(mean + times_factor(scale_tril, eps), jnp.zeros((), jnp.int32))

    def step(key, state, params, mean, scale_tril):
        beta = jnp.asarray(params.beta, mean.dtype)
        b = jnp.where(state.t + 1 < horizon // 2, beta, beta / 2.0)
        eps = jax.random.normal(key, mean.shape, mean.dtype)
        theta = (1.0 - b) * state.theta + b * mean + jnp.sqrt(2.0 * b - b * b) * times_factor(scale_tril, eps)
        return HalfwayState(theta, state.t + 1)

    return ExplorationScheme(init, step)


def correlation(params: HalfwayParams, T: int) -> jax.Array:
    """E_jk = prod_{t = min(j,k)}^{max(j,k) - 1} (1 - b_t) (T, T)."""
    keep = 1.0 - transition_betas(params, T)
    j, k, t = jnp.arange(T)[:, None, None], jnp.arange(T)[None, :, None], jnp.arange(T - 1)[None, None, :]
    inside = (t >= jnp.minimum(j, k)) & (t < jnp.maximum(j, k))
    return jnp.prod(jnp.where(inside, keep, 1.0), axis=-1)


def path_scores(thetas, mean, cov, params, precision=None):
    """grad_mu log p(theta_t | theta_{t-1}) (T, d): Sigma^{-1} (theta_t - (1 - b) theta_{t-1} - b mu) / (2 - b)."""
    b = transition_betas(params, thetas.shape[0]).astype(thetas.dtype)[:, None]
    innov = (thetas[1:] - (1.0 - b) * thetas[:-1] - b * mean) / (2.0 - b)
    return times_precision(jnp.concatenate([(thetas[0] - mean)[None], innov], axis=0), cov, precision)


def path_log_density(thetas, mean, cov, params):
    b = transition_betas(params, thetas.shape[0]).astype(thetas.dtype)
    innov = jnp.concatenate([(thetas[0] - mean)[None], thetas[1:] - (1.0 - b)[:, None] * thetas[:-1]
                             - b[:, None] * mean], axis=0)
    scale = jnp.concatenate([jnp.ones((1,), thetas.dtype), 2.0 * b - b * b])
    return jax.vmap(lambda x, s: jax.scipy.stats.multivariate_normal.logpdf(x, jnp.zeros_like(x), s * cov))(
        innov, scale)


def scores(episodes, mean, cov, params, estimator, beta_switch, precision=None, constants=None):
    T = episodes.rewards.shape[-1]
    corr = correlation(params, T).astype(episodes.features.dtype)

    def action(ep):
        return over_outputs(lambda a, mu, c: prefix_scores_gaussian(ep.features, a, mu,
                                                                     (ep.features @ c @ ep.features.T) * corr),
                            ep.actions, mean, cov)

    param = jax.vmap(lambda ep: path_scores(ep.thetas, mean, cov, params, precision))(episodes)
    out = param if estimator == "parameter" else jnp.where(uses_parameter(params, estimator, beta_switch), param,
                                                           jax.vmap(action)(episodes))
    return out, jnp.zeros((), out.dtype)


def uses_parameter(params, estimator="action", beta_switch=1e-6):
    return jnp.asarray(estimator == "parameter") | (jnp.asarray(params.beta) / 2.0 < beta_switch)


CALLS = collections.Counter()   # which of the process's functions a learner asked for (counted as it traces)


def counted(name, fn):
    def call(*args, **kwargs):
        CALLS[name] += 1
        return fn(*args, **kwargs)

    return call


HALFWAY = Process(
    name=NAME, space="parameter",
    fields=(ParamField("beta", "coherence of the first half; beta / 2 after", 0.0, 1.0, symbol="beta"),),
    params=lambda values, dtype, dt=None, action_size=1: HalfwayParams(jnp.asarray(values["beta"], dtype)),
    sampler=counted("sampler", sampler), correlation=counted("correlation", correlation),
    scores=counted("scores", scores), uses_parameter_scores=uses_parameter, path_log_density=path_log_density,
)


@pytest.fixture
def registered():
    gexplore.register_process(HALFWAY)
    CALLS.clear()
    yield HALFWAY
    del processes.PROCESSES[NAME]


def _episode(key, T=8, d=3, dtype=jnp.float64):
    """One episode's (features (T, d), thetas (T, d), actions (T,)) of the process at beta 0.6."""
    k1, k2 = jax.random.split(key)
    mean = jnp.linspace(-1.0, 1.0, d, dtype=dtype)
    cov = jnp.diag(jnp.linspace(0.5, 2.0, d, dtype=dtype))
    params = HalfwayParams(jnp.asarray(0.6, dtype))
    thetas, _ = processes.sample_scheme(k1, sampler(T), params, mean, cov, T)
    features = jax.random.normal(k2, (T, d), dtype)
    return features, thetas, jnp.sum(features * thetas, axis=-1), mean, cov, params


def test_its_action_scores_equal_autodiff_of_its_prefix_action_densities():
    with jax.enable_x64(True):
        features, thetas, actions, mean, cov, params = _episode(jax.random.PRNGKey(0))
        T = actions.shape[0]
        batch = jax.tree.map(lambda x: x[None], _rollouts(features, thetas, actions))
        got = scores(batch, mean, cov, params, "action", 1e-6)[0][0]

        def prefix_log_densities(mu):
            cov_a = (features @ cov @ features.T) * correlation(params, T)
            return jnp.stack([jax.scipy.stats.multivariate_normal.logpdf(actions[: t + 1], features[: t + 1] @ mu,
                                                                         cov_a[: t + 1, : t + 1])
                              for t in range(T)])

        cumulative = jax.jit(jax.jacrev(prefix_log_densities))(mean)   # (T, d): grad of log p(a_0..a_t)
        np.testing.assert_allclose(np.cumsum(np.asarray(got), axis=0), np.asarray(cumulative), rtol=1e-8, atol=1e-9)


def test_its_parameter_scores_equal_autodiff_of_its_path_density():
    with jax.enable_x64(True):
        features, thetas, actions, mean, cov, params = _episode(jax.random.PRNGKey(1))
        batch = jax.tree.map(lambda x: x[None], _rollouts(features, thetas, actions))
        got = scores(batch, mean, cov, params, "parameter", 1e-6)[0][0]
        want = jax.jacrev(lambda mu: path_log_density(thetas, mu, cov, params))(mean)    # (T, d)
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-8, atol=1e-10)


def test_its_correlation_is_that_of_its_sampled_paths():
    T, n = 8, 20000
    params = HalfwayParams(jnp.float32(0.6))
    keys = jax.random.split(jax.random.PRNGKey(2), n)
    paths = jax.vmap(lambda k: processes.sample_scheme(k, sampler(T), params, jnp.zeros(1), jnp.eye(1), T)[0])(keys)
    empirical = np.corrcoef(np.asarray(paths[..., 0]).T)
    np.testing.assert_allclose(empirical, np.asarray(correlation(params, T)), atol=0.03)


def _rollouts(features, thetas, actions):
    T = actions.shape[0]
    zeros = jnp.zeros((T,), actions.dtype)
    fields = {name: None for name in Rollouts._fields}
    fields.update(features=features, thetas=thetas, actions=actions, rewards=zeros, mask=jnp.ones_like(zeros))
    for name, value in fields.items():
        if value is None:
            fields[name] = zeros
    return Rollouts(**fields)


def test_a_pg_grid_runs_it_by_name(registered):
    cfg = load_config(None, ["trials=2", "iterations=3", f"pg.scheme={NAME}", "beta=[0.2, 0.8]", "alpha=[0.05]"])
    results, summary = sweep.run(cfg, progress=False)
    reward = results["reward"]
    assert reward.sizes == {"beta": 2, "alpha": 1, "trial": 2, "iteration": 3}
    assert np.all(np.isfinite(reward.values))
    assert CALLS["sampler"] > 0 and CALLS["scores"] > 0          # the episodes and the gradient are its own


def test_a_pg_condition_grid_runs_it_beside_the_chain(registered):
    cfg = load_config(CONFIG_DIR / "fig1b_baselines.toml",
                      ["trials=2", "iterations=2", "alpha=[0.05]", "figures=[]",
                       f'pg.conditions=[{{scheme="{NAME}", beta=0.4}}, {{scheme="chain", beta=0.4}}]'])
    results, _ = sweep.run(cfg, progress=False)
    assert list(results["condition"].values) == [f"{NAME} beta=0.4", "chain beta=0.4"]
    assert np.all(np.isfinite(results["reward"].values))
    assert CALLS["sampler"] > 0 and CALLS["scores"] > 0


@pytest.mark.slow  # a REPS program of its own; the default run checks the PG grid by name
def test_a_reps_grid_runs_it_by_name(registered):
    tiny = ["trials=2", "iterations=2", "beta=[0.3]", "reps.initial_rollouts=6", "reps.new_rollouts=3",
            "reps.horizon=10", "reps.num_features=10", "reps.reset_samples=20", "figures=[]"]
    results = sweep.run(load_config(CONFIG_DIR / "fig3a_balance.toml", [*tiny, f"reps.scheme={NAME}"]),
                        progress=False)[0]
    assert np.all(np.isfinite(results["reward"].values))
    # the rollouts draw from its sampler, and the ML fit (dense: it has no Kalman whitening) takes its correlation
    assert CALLS["sampler"] > 0 and CALLS["correlation"] > 0


def test_a_name_taken_is_refused_unless_replaced(registered):
    with pytest.raises(ValueError, match="registered already"):
        gexplore.register_process(HALFWAY)
    assert gexplore.register_process(HALFWAY, replace=True) is HALFWAY
