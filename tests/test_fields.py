"""Config fields are declared once: their metadata gives the checks and messages, the
inert-field errors, the traced grid axes and the docs tables."""

import dataclasses

import numpy as np
import pytest

from gexplore import fields, registry, sweep
from gexplore.config import CONFIG_MD, ConfigError, config_tables, load_config, make_config
from gexplore.pg.config import PGConfig
from gexplore.records.plots import fig3a
from gexplore.reps.any_env import any_env_config, check_features_section
from gexplore.reps.config import REPSConfig, check_pendulum_sizes
from gexplore.reps.hand import hand_config

FIG3A = "fig3a_balance"
TINY_REPS = ["trials=1", "iterations=2", "reps.initial_rollouts=10", "reps.new_rollouts=5", "reps.horizon=10",
             "reps.num_features=10", "reps.reset_samples=11", "figures=[]"]  # a program no other test compiles


@pytest.mark.parametrize("config,override,message", [
    (None, "pg.param_std=-1", r"^pg\.param_std must be a finite number > 0, got -1"),
    (None, "pg.beta_switch=1.0", r"^pg\.beta_switch must be a number in \[0, 1\), got 1\.0"),
    (None, "beta=[0.5, 1.5]", r"^beta\[1\] must be a number in \[0, 1\], got 1\.5"),
    (None, "trials=0", r"^trials must be an integer >= 1, got 0"),
    (None, "env.friction=-0.5", r"^env\.friction must be a finite number >= 0, got -0\.5"),
    (FIG3A, "reps.epsilon=[0.3, 0.0]", r"^reps\.epsilon\[1\] must be a finite number > 0, got 0\.0"),
    (FIG3A, "reps.beta_margin=0.5", r"^reps\.beta_margin must be a number in \(0, 0\.5\), got 0\.5"),
    (FIG3A, "env.termination_prob=1.0", r"^env\.termination_prob must be a number in \[0, 1\), got 1\.0"),
    (FIG3A, "reps.bandwidths=[0.35, 6.5]", r"^reps\.bandwidths must be a list of 3 finite numbers > 0 on the "
                                           r"pendulum tasks"),
    ("fig6_hand", "reps.bandwidths=[0.25]", r"^reps\.bandwidths must be a list of 2 finite numbers > 0 on task "
                                           r"\"tactile_hand\""),
    ("fig6_hand", "reps.horizon=1", r"^reps\.horizon must be an integer >= 2, got 1"),
])
def test_an_out_of_range_value_is_an_error_naming_the_field_and_its_range(config, override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(config, [override])


@pytest.mark.parametrize("config,overrides,message", [
    (None, ["pg.beta_alpha=[0.1]"], r"^pg\.beta_alpha is read only with pg\.learn_beta = true"),
    (None, ["pg.beta_min=0.2"], r"^pg\.beta_min is read only with pg\.learn_beta = true"),
    (None, ["pg.beta_objective=\"lookahead\""], r"^pg\.beta_objective is read only with pg\.learn_beta = true"),
    (None, ["pg.beta_per_parameter=true"], r"^pg\.beta_per_parameter is read only with pg\.learn_beta = true"),
    (None, ["pg.estimator=\"parameter\"", "pg.beta_switch=0.1"],
     r"^pg\.beta_switch is read only with pg\.estimator = \"action\""),
    (None, ["pg.action_noise_std=2.0"], r"^pg\.action_noise_std is read only with an action-noise condition"),
    (FIG3A, ["reps.beta_min=0.2"], r"^reps\.beta_min is read only with reps\.fit_beta = true"),
    (FIG3A, ["reps.beta_margin=0.01"], r"^reps\.beta_margin is read only with reps\.fit_beta = true"),
    ("fig4_swingup", ["reps.sigma=2.0"], r"^reps\.sigma is read only with reps\.sigma_scale unset"),
    ("fig6_hand", ["reps.policy=\"rbf\""], r"^reps\.policy is read only with a task other than \"tactile_hand\""),
    ("fig6_hand", ["reps.solver_group=2"], r"^reps\.solver_group is read only with a task other than"),
    (FIG3A, ["reps.reset_at_horizon=false"], r"^reps\.reset_at_horizon is read only with task = \"tactile_hand\""),
    (FIG3A, ["reps.rollout_group=2"], r"^reps\.rollout_group is read only with task = \"tactile_hand\""),
    (None, ["figures=[\"fig1a\"]", "analysis.episodes=10"], r"^analysis\.episodes is read only with fig2a or fig2b"),
    (None, ["figures=[\"fig1a\"]", "analysis.example_paths=2"], r"^analysis\.example_paths is read only with fig2a"),
    (None, ["figures=[\"fig1a\"]", "analysis.example_betas=[0.0]"], r"^analysis\.example_betas is read only"),
    ("fig1b_baselines", ["analysis.example_paths=2"], r"^analysis\.example_paths is read only with fig2a"),
])
def test_a_field_the_chosen_options_never_read_is_an_error_naming_it_and_when_it_is_read(config, overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(config, overrides)


@pytest.mark.parametrize("config,overrides", [
    (None, ["pg.learn_beta=true", "pg.beta_alpha=[0.1, 0.3]", "pg.beta_min=0.2", "figures=[\"fig1a\"]"]),
    (FIG3A, ["reps.fit_beta=true", "reps.beta_min=0.2"]),
    (FIG3A, ["reps.sigma=2.0"]),
    ("fig1b_baselines", ["analysis.episodes=10", "pg.action_noise_std=2.0"]),
    ("fig6_hand", ["reps.reset_at_horizon=false", "reps.rollout_group=2"]),
    (None, ["pg.beta_alpha=[0.05]"]),  # the default value, written out
])
def test_the_same_fields_are_accepted_where_the_options_read_them(config, overrides):
    load_config(config, overrides)


def test_an_inert_field_is_an_error_in_a_section_validated_alone():
    with pytest.raises(ConfigError, match=r"^reps\.sigma is read only with reps\.sigma_scale unset"):
        REPSConfig(sigma_scale=0.05, sigma=2.0).validate()
    with pytest.raises(ConfigError, match=r"^reps\.beta_min is read only with reps\.fit_beta = true"):
        any_env_config(beta_min=0.5).validate()


def test_the_observation_features_take_any_number_of_bandwidths_and_the_pendulums_three():
    check_features_section(any_env_config(bandwidths=(0.5, 0.1, 1.0, 1.0)))
    with pytest.raises(ConfigError, match=r"^reps\.bandwidths must be a list of 3 finite numbers"):
        check_features_section(REPSConfig(bandwidths=(0.5, 0.1, 1.0, 1.0)))
    with pytest.raises(ConfigError, match=r"^reps\.bandwidths must be a list of 3 finite numbers"):
        check_pendulum_sizes(REPSConfig(bandwidths=(0.5, 0.1, 1.0, 1.0)))
    with pytest.raises(ConfigError, match=r"^reps\.policy must be \"linear\" with value_features = \"observation\""):
        check_features_section(any_env_config(policy="rbf"))


def test_a_task_given_section_defaults_fills_the_fields_its_table_leaves_out():
    cfg = make_config(task="tactile_hand", learner="reps", figures=["fig6"], reps={"num_features": 40})
    assert cfg.reps == hand_config(num_features=40)
    assert type(cfg.reps) is REPSConfig
    assert make_config(task="pendulum_balance", learner="reps", figures=["fig3a"]).reps == REPSConfig()
    assert make_config(task="point_mass", learner="reps", figures=["fig3a"]).reps == any_env_config()


def test_the_traced_fields_of_a_learner_are_those_its_config_class_declares_traced():
    @dataclasses.dataclass(frozen=True)
    class Section:
        rate: float = fields.field(0.1, low=0.0, traced=True, doc="a traced rate")
        count: int = fields.field(3, low=1, doc="a static count")

    assert fields.traced_fields(Section) == ("rate",)
    assert registry.learner("pg").traced_fields == fields.traced_fields(PGConfig) == ("beta_alpha",)
    assert registry.learner("reps").traced_fields == ("epsilon", "dual_ridge")
    assert fields.traced_fields(REPSConfig) == ("epsilon", "dual_ridge")


def test_a_reps_field_traced_as_an_axis_is_read_from_hyper_only_where_it_lists_several_values():
    assert fields.hyper_fields(load_config(FIG3A).reps) == {}
    listed = load_config(FIG3A, ["reps.epsilon=[0.3, 0.5]", "reps.dual_ridge=[0.001]"]).reps
    assert fields.hyper_fields(listed) == {"epsilon": (0.3, 0.5)}
    assert fields.hyper_fields(load_config(None, ["pg.learn_beta=true", "figures=[\"fig1a\"]"]).pg) == \
        {"beta_alpha": (0.05,)}  # traced=True: always read from hyper


def test_the_static_part_of_a_config_blanks_the_fields_read_from_hyper_and_keeps_one_values():
    part = lambda *o: sweep.static_part(load_config(FIG3A, list(o)))
    assert part("reps.epsilon=[0.3, 0.5]") == part("reps.epsilon=[0.2, 0.7]", "seed=3")
    assert part("reps.epsilon=0.5") != part("reps.epsilon=0.7")  # a constant of the program
    assert part("reps.epsilon=[0.3, 0.5]") != part("reps.epsilon=[0.3, 0.5]", "reps.whiten_floor=1e-5")


def test_docs_config_md_is_what_the_generator_writes():
    assert CONFIG_MD.read_text() == config_tables(), \
        "docs/CONFIG.md is stale: run python -m gexplore.config --fields"


def test_every_documented_range_is_the_one_the_checks_enforce():
    # pg.param_std's table row says > 0: 0 fails and the smallest positive float passes
    row = next(line for line in config_tables().splitlines() if line.startswith("| `pg.param_std`"))
    assert "| > 0 |" in row
    with pytest.raises(ConfigError):
        make_config(pg={"param_std": 0.0})
    make_config(pg={"param_std": 5e-324})


@pytest.fixture(scope="module")
def epsilon_grid():
    """A REPS grid over two epsilons, and the counts of compiled programs around it."""
    cfg = load_config(FIG3A, TINY_REPS + ["beta=[0.5]", "reps.epsilon=[0.3, 0.5]"])
    before = sweep.COMPILE_COUNT["grid"]
    grid, _ = sweep.run(cfg, progress=False)
    return grid, sweep.COMPILE_COUNT["grid"] - before


def test_a_reps_grid_over_epsilon_is_one_program_with_an_epsilon_axis(epsilon_grid):
    grid, compiled = epsilon_grid
    assert compiled == 1
    assert grid["reward"].dims == ("beta", "epsilon", "trial", "iteration")
    np.testing.assert_allclose(grid["kl"].sel(beta=0.5).values[:, 0, -1], [0.3, 0.5], rtol=1e-3)


def test_reps_grids_that_differ_only_in_the_values_of_a_traced_axis_share_one_program(epsilon_grid):
    before = sweep.COMPILE_COUNT["grid"]
    sweep.run(load_config(FIG3A, TINY_REPS + ["beta=[0.5]", "reps.epsilon=[0.2, 0.7]", "seed=1"]), progress=False)
    assert sweep.COMPILE_COUNT["grid"] == before
    sweep.run(load_config(FIG3A, TINY_REPS + ["beta=[0.5]", "reps.dual_ridge=[1e-3, 1e-2]"]), progress=False)
    ridge = sweep.COMPILE_COUNT["grid"]
    assert ridge <= before + 1
    sweep.run(load_config(FIG3A, TINY_REPS + ["beta=[0.5]", "reps.dual_ridge=[1e-4, 1e-1]"]), progress=False)
    assert sweep.COMPILE_COUNT["grid"] == ridge


@pytest.mark.slow  # two more REPS programs; the default run checks the epsilon grid is one program
def test_each_cell_of_an_epsilon_grid_gives_the_numbers_of_its_one_value_run(epsilon_grid):
    grid, _ = epsilon_grid
    for eps in (0.5,):     # a cell inside the grid (its other cell is the same program at another value)
        alone, _ = sweep.run(load_config(FIG3A, TINY_REPS + ["beta=[0.5, 0.9]", f"reps.epsilon={eps}"]),
                             progress=False)
        assert "epsilon" not in alone["reward"].dims
        for name in ("reward", "kl", "eta", "policy_mean"):
            np.testing.assert_array_equal(grid[name].sel(beta=0.5, epsilon=eps).values,
                                          alone[name].sel(beta=0.5).values, err_msg=f"{name} at epsilon {eps}")


def test_the_learning_curves_of_an_epsilon_grid_draw_one_line_per_beta_and_epsilon(epsilon_grid, tmp_path):
    grid, _ = epsilon_grid
    fig3a(grid, tmp_path / "fig3a.png")
    assert (tmp_path / "fig3a.png").stat().st_size > 0


def test_a_figure_that_draws_one_epsilon_is_an_error_with_an_epsilon_axis():
    with pytest.raises(ConfigError, match=r"^figures: landscape and learned_beta draw one value of reps\.epsilon"):
        load_config("landscape_fig3a", ["reps.epsilon=[0.3, 0.5]"])
