"""A user's own task: an env object of their own, brax's registry, and registering a task.

The env below is defined here, as a user would: nothing of gexplore is touched but
``make_config``, ``run`` and the public registry functions.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

import gexplore
from gexplore.config import ConfigError, config_from_dict, load_config, make_config
from gexplore.core.policies import LinearPolicy
from gexplore.core.rollout import rollout
from gexplore.processes.base import at_beta
from gexplore.processes.table import get_process
from gexplore.registry import make_experiment
from gexplore.reps.config import REPSConfig
from gexplore.reps.learner import reps_update
from gexplore.sweep import run


class Point(Env):
    """A unit mass in ``dims`` dimensions pushed by a force per dimension; obs [pos, vel]
    (2 dims,), action (dims,), reward -|pos|^2 after the step."""

    def __init__(self, dims: int = 2, dt: float = 0.1):
        self.dims, self.dt = dims, dt

    def reset(self, rng):
        pos = 2.0 * jax.random.normal(rng, (self.dims,))
        zero = jnp.zeros(())
        return State(pipeline_state=None, obs=jnp.concatenate([pos, jnp.zeros(self.dims)]), reward=zero, done=zero)

    def step(self, state, action):
        pos, vel = state.obs[: self.dims], state.obs[self.dims:]
        vel = vel + self.dt * jnp.reshape(action, (self.dims,))
        pos = pos + self.dt * vel
        return state.replace(obs=jnp.concatenate([pos, vel]), reward=-jnp.sum(pos**2))

    @property
    def observation_size(self):
        return 2 * self.dims

    @property
    def action_size(self):
        return self.dims

    @property
    def backend(self):
        return "analytic"


PG = dict(learner="pg", trials=2, iterations=2, episodes=3, horizon=10, beta=[0.0, 0.5], alpha=[0.01], figures=[])
REPS = dict(learner="reps", trials=1, iterations=1, beta=[0.0, 0.5], figures=[],
            reps=dict(initial_rollouts=4, new_rollouts=2, horizon=5, num_features=8, reset_samples=10))


def test_a_pg_grid_runs_on_a_users_own_env_with_two_actions():
    results, _ = run(make_config(**PG), env=Point(dims=2), progress=False)
    assert results["reward"].dims == ("beta", "alpha", "trial", "iteration")
    assert np.all(np.isfinite(results["reward"].values))


@pytest.mark.slow  # the REPS program compiles for about a minute on two cores
def test_a_reps_grid_runs_on_a_users_own_env_with_two_actions():
    results, _ = run(make_config(**REPS), env=Point(dims=2), progress=False)
    assert results["reward"].dims == ("beta", "trial", "iteration")
    assert np.all(np.isfinite(results["reward"].values))
    assert results["policy_mean"].shape[-1] == 4 * 2  # vec(Theta): 4 observation entries x 2 actions


def test_a_pg_grid_on_a_users_own_env_takes_the_policy_size_from_the_env():
    # three observation entries: a point mass config would give two
    results, _ = run(make_config(**PG), env=Point(dims=1), progress=False)
    assert results["reward"].shape == (2, 1, 2, 2)
    assert np.all(np.isfinite(results["reward"].values))


@pytest.mark.slow  # the REPS program compiles for about a minute on two cores
def test_a_reps_grid_on_a_users_own_env_learns_a_policy_of_the_envs_size():
    results, _ = run(make_config(**REPS), env=Point(dims=1), progress=False)
    assert results["policy_mean"].shape[-1] == 2
    assert np.all(np.isfinite(results["reward"].values))


def test_the_default_configs_need_no_task_settings_for_an_env_passed_in():
    make_config(learner="pg", trials=2, beta=[0.0, 0.5])
    make_config(learner="reps", trials=2, beta=[0.0, 0.5])


def test_a_run_on_an_env_object_names_its_task_custom_and_records_the_envs_class():
    results, _ = run(make_config(**PG), env=Point(dims=1), progress=False)
    saved = results.attrs["config"]
    assert '"custom"' in saved and "test_own_task.Point" in saved


def test_a_run_on_an_env_object_names_its_experiment_after_the_envs_class():
    results, summary = run(make_config(**PG), env=Point(dims=1), progress=False)
    assert summary["experiment"] == "custom_Point" and '"experiment": "custom_Point"' in results.attrs["config"]


def test_a_run_on_an_env_object_keeps_an_experiment_name_of_the_callers_own():
    _, summary = run(make_config(**PG, experiment="my_point"), env=Point(dims=1), progress=False)
    assert summary["experiment"] == "my_point"


def test_a_custom_config_loaded_from_a_file_asks_for_the_env_object(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('task = "custom"\nlearner = "pg"\nfigures = []\n\n[env]\nenv_class = "mine.Cart"\n')
    cfg = load_config(path)
    with pytest.raises(ConfigError, match=r"task 'custom' runs an env object \(a mine.Cart\).*env="):
        run(cfg, progress=False)


@pytest.mark.parametrize("name", ["nope", "brax:nope"])
def test_an_unknown_task_is_an_error_naming_the_field_and_listing_the_registered(name):
    with pytest.raises(ConfigError, match=r"task.*(registered|registry holds).*point_mass|inverted_pendulum") as err:
        make_config(task=name)
    assert name.split(":")[-1] in str(err.value)


def test_an_unknown_learner_is_an_error_listing_the_registered():
    with pytest.raises(ConfigError, match=r"^learner must be a registered learner, got 'nope'; registered: .*'pg'"):
        make_config(learner="nope")


@dataclasses.dataclass(frozen=True)
class PointConfig:
    dims: int = 1
    dt: float = 0.1

    def validate(self, prefix="env"):
        if self.dims < 1:
            raise ValueError(f"{prefix}.dims must be >= 1, got {self.dims}")


def test_a_task_registered_by_third_party_code_runs_from_its_config(tmp_path):
    gexplore.register_task("test_own_point", lambda c: Point(c.dims, c.dt), PointConfig)
    path = tmp_path / "c.toml"
    path.write_text('task = "test_own_point"\nlearner = "pg"\ntrials = 2\niterations = 2\nepisodes = 3\n'
                    'horizon = 10\nbeta = [0.0, 0.5]\nalpha = [0.01]\nfigures = []\n\n[env]\ndt = 0.05\n')
    cfg = load_config(path)
    assert cfg.env == PointConfig(dt=0.05)
    results, _ = run(cfg, progress=False)
    assert results["reward"].shape == (2, 1, 2, 2)
    with pytest.raises(ConfigError, match=r"env.dims must be >= 1"):
        make_config(task="test_own_point", env={"dims": 0})


def test_a_brax_task_takes_the_env_table_as_keyword_arguments():
    cfg = make_config(task="brax:inverted_pendulum", env={"backend": "mjx"}, figures=[])
    assert config_from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match=r"does not take these keyword arguments"):
        from gexplore.registry import make_env

        make_env(make_config(task="brax:inverted_pendulum", env={"bogus": 1}, figures=[]))


@pytest.mark.parametrize("backend", ["spring", pytest.param("mjx", marks=pytest.mark.slow)])
def test_brax_inverted_pendulum_runs_two_iterations(backend):
    # the shipped config's MJX physics compiles for about a minute on two cores
    cfg = load_config("brax_inverted_pendulum_pg", ["trials=1", "iterations=2", "episodes=2", "horizon=20",
                                                    "beta=[0.0, 0.5]", "alpha=[0.001]", "figures=[]",
                                                    f"env.backend={backend}"])
    results, summary = run(cfg, progress=False)
    reward = results["reward"].values
    assert reward.shape == (2, 1, 1, 2)
    # 1 per step until the pole falls, 0 after (absorbing): a fraction of the horizon
    assert np.all((reward >= 0.0) & (reward <= 1.0))
    assert summary["env_steps"] == 2 * 2 * 2 * 20


@pytest.mark.slow  # imports MuJoCo Playground and compiles its MJX cart-pole: about a minute
def test_a_playground_task_runs_with_the_env_table_as_config_overrides():
    pytest.importorskip("mujoco_playground")
    cfg = make_config(task="playground:CartpoleBalance", env={"impl": "jax"}, learner="pg", trials=1, iterations=2,
                      episodes=2, horizon=20, beta=[0.0, 0.5], alpha=[0.001], figures=[])
    results, _ = run(cfg, progress=False)
    reward = results["reward"].values
    assert reward.shape == (2, 1, 1, 2) and np.all(np.isfinite(reward))


@dataclasses.dataclass(frozen=True)
class ConstantConfig:
    offset: float = 0.0

    def validate(self, prefix="constant"):
        if not self.offset >= 0.0:
            raise ValueError(f"{prefix}.offset must be >= 0, got {self.offset}")


def make_constant_experiment(cfg, env=None):
    from gexplore.core.experiment import Experiment

    def init(key, hyper):
        return jnp.zeros(())

    def iteration(carry, hyper):
        return carry + 1.0, {"reward": hyper["beta"] + cfg.constant.offset + 0.0 * carry}

    return Experiment(axes=("beta",), init=init, iteration=iteration, num_iterations=cfg.iterations)


def test_a_learner_registered_by_third_party_code_reads_its_own_section():
    gexplore.register_learner("constant", make_constant_experiment, ConstantConfig,
                              unused_fields={"alpha": "no step size"}, env_steps_per_iteration=lambda cfg: 0)
    cfg = make_config(learner="constant", trials=2, iterations=3, beta=[0.0, 0.5], figures=[],
                      constant={"offset": 1.0})
    assert cfg.constant == ConstantConfig(offset=1.0)
    assert config_from_dict(cfg.to_dict()) == cfg and "alpha" not in cfg.to_dict()
    results, summary = run(cfg, progress=False)
    np.testing.assert_allclose(results["reward"].sel(beta=0.5).values, 1.5)
    assert summary["env_steps"] == 0
    with pytest.raises(ConfigError, match=r"^alpha must be left out: it is unused by the constant learner"):
        make_config(learner="constant", alpha=[0.1])


class Countdown(Env):
    """obs x counts up by one per step; reward 1 per step; done once x reaches 3."""

    def reset(self, rng):
        zero = jnp.zeros(())
        return State(pipeline_state=None, obs=jnp.zeros(1), reward=zero, done=zero, info={})

    def step(self, state, action):
        obs = state.obs + 1.0
        return state.replace(obs=obs, reward=jnp.ones(()), done=(obs[0] >= 3.0).astype(jnp.float32))

    observation_size, action_size, backend = 1, 1, "analytic"


def test_an_absorbing_env_stays_at_its_ending_state_with_reward_zero_and_no_done():
    from gexplore.registry import Absorbing

    env = Absorbing(Countdown())
    state = env.reset(jax.random.PRNGKey(0))
    obs, rewards, dones = [], [], []
    for _ in range(5):
        state = jax.jit(env.step)(state, jnp.zeros(1))
        obs.append(float(state.obs[0]))
        rewards.append(float(state.reward))
        dones.append(float(state.done))
    assert obs == [1.0, 2.0, 3.0, 3.0, 3.0]
    assert rewards == [1.0, 1.0, 1.0, 0.0, 0.0]
    assert dones == [0.0] * 5 and float(state.info["absorbed"]) == 1.0


def _reps_metric_names(env) -> set:
    """The metrics of one REPS iteration on ``env``, traced (not compiled)."""
    from gexplore.registry import make_experiment

    experiment = make_experiment(make_config(**REPS), env=env)
    hyper = {"beta": jnp.float32(0.5)}
    carry = jax.eval_shape(experiment.init, jax.random.PRNGKey(0), hyper)
    return set(jax.eval_shape(experiment.iteration, carry, hyper)[1])


def test_reps_reports_the_episode_length_where_done_ends_episodes_and_not_behind_an_absorbing_wrapper():
    from gexplore.registry import Absorbing

    assert "episode_length" in _reps_metric_names(Countdown())
    assert "episode_length" not in _reps_metric_names(Absorbing(Countdown()))


@pytest.mark.slow  # the REPS program compiles for about a minute on two cores
def test_reps_episode_length_counts_the_steps_up_to_the_one_that_set_done():
    results, summary = run(make_config(**REPS), env=Countdown(), progress=False)
    np.testing.assert_array_equal(results["episode_length"].values, 3.0)
    assert summary["per_iteration"]["episode_length"] == {"0": [3.0], "0.5": [3.0]}


def _countdown_rollout(env):
    policy = LinearPolicy(features=lambda s: s, num_features=1, action_size=1)
    return rollout(env, jax.random.PRNGKey(0), policy, at_beta(get_process("chain"), 0.5), jnp.zeros(1), jnp.ones(1), 5)


def test_a_rollout_on_an_absorbing_env_marks_the_steps_taken_before_its_end():
    from gexplore.registry import Absorbing

    assert np.asarray(_countdown_rollout(Absorbing(Countdown())).acting).tolist() == [1.0, 1.0, 1.0, 0.0, 0.0]
    assert _countdown_rollout(Countdown()).acting is None


def test_an_ml_fit_up_to_the_end_is_refused_on_an_env_that_does_not_absorb_it():
    cfg = make_config(**{**REPS, "reps": {**REPS["reps"], "ml_samples": "before_end"}})
    with pytest.raises(ConfigError, match="reps.ml_samples"):
        make_experiment(cfg, env=Countdown())


def test_an_ml_fit_up_to_the_end_reads_no_action_after_the_end():
    k = jax.random.split(jax.random.PRNGKey(1), 5)
    R, H = 6, 8
    phi, nxt = jax.random.normal(k[0], (R, H, 5)), jax.random.normal(k[1], (R, H, 5))
    f = jax.random.normal(k[2], (R, H, 2))
    actions = jax.random.normal(k[3], (R, H, 1))
    acting = (jnp.arange(H)[None, :] < jnp.arange(2, 2 + R)[:, None]).astype(jnp.float32)
    after_end = actions + 5.0 * (1.0 - acting)[..., None] * jax.random.normal(k[4], (R, H, 1))
    cfg = REPSConfig(d_init=(1.0, 1.0))
    update = jax.jit(lambda a, fit_mask: reps_update(phi, nxt, jnp.sum(phi, -1), f, a, jnp.ones((R, H)),
                                                     jnp.float32(0.5), jnp.zeros(2), jnp.ones(2), 0.5, cfg,
                                                     fit_mask=fit_mask).ml.mean)
    np.testing.assert_allclose(update(after_end, acting), update(actions, acting), rtol=1e-5, atol=1e-6)
    assert not np.allclose(update(after_end, jnp.ones((R, H))), update(actions, jnp.ones((R, H))), atol=1e-3)
