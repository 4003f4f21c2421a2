"""Configs hold only what their learner uses, and a run's config.toml loads back equal."""

import dataclasses
import tomllib

import pytest

from gexplore.config import CONFIG_DIR, ConfigError, load_config

CONFIGS = sorted(CONFIG_DIR.glob("*.toml"))
REPS_CONFIGS = [p for p in CONFIGS if tomllib.loads(p.read_text()).get("learner") == "reps"]
PG_ONLY = ("episodes", "horizon", "alpha", "analysis")


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_every_shipped_config_loads_and_its_written_config_loads_back_equal(path, tmp_path):
    cfg = load_config(path)
    written = tmp_path / "config.toml"
    written.write_text(cfg.to_toml())  # a run folder's config.toml
    assert load_config(written) == cfg


@pytest.mark.parametrize("path", REPS_CONFIGS, ids=lambda p: p.stem)
def test_a_reps_run_config_leaves_out_the_pg_only_fields(path):
    cfg = load_config(path)
    for data in (cfg.to_dict(), tomllib.loads(cfg.to_toml())):
        assert not set(PG_ONLY) & set(data)
        assert "pg" not in data
        assert {"iterations", "trials", "seed", "beta", "reps"} <= set(data)


def test_a_pg_run_config_keeps_its_fields_and_no_reps_section():
    data = load_config().to_dict()
    assert set(PG_ONLY) <= set(data)
    assert "reps" not in data


@pytest.mark.parametrize("override,field", [
    ("alpha=[0.1]", "alpha"),
    ("horizon=50", "horizon"),
    ("episodes=3", "episodes"),
    ("analysis.episodes=10", "analysis"),
])
def test_set_of_a_pg_only_field_on_a_reps_config_is_an_error_naming_it(override, field):
    with pytest.raises(ConfigError, match=rf"^{field} must be left out: it is unused by the reps learner"):
        load_config(CONFIG_DIR / "fig3a_balance.toml", [override])


def test_a_reps_config_file_with_a_top_level_horizon_is_an_error(tmp_path):
    text = (CONFIG_DIR / "fig4_swingup.toml").read_text().replace("figures =", "horizon = 50\nfigures =", 1)
    (tmp_path / "c.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"^horizon must be left out: it is unused by the reps learner.*reps\.horizon"):
        load_config(tmp_path / "c.toml")


def test_a_reps_config_built_with_a_pg_only_value_fails_validation():
    cfg = load_config(CONFIG_DIR / "fig3a_balance.toml")
    with pytest.raises(ConfigError, match="^horizon must be left out"):
        dataclasses.replace(cfg, horizon=200).validate()


def test_an_unknown_key_in_the_reps_section_is_an_error_naming_it():
    with pytest.raises(ConfigError, match=r"unknown key 'bogus' in \[reps\]"):
        load_config(CONFIG_DIR / "fig3a_balance.toml", ["reps.bogus=1"])


# REPS reads the top-level iterations; [reps] has no iterations of its own (since
# REPSConfig dropped that field), so setting it there is an error, not a silent no-op.
@pytest.mark.parametrize("task,figure", [("pendulum_balance", "fig3a"), ("tactile_hand", "fig6")])
def test_iterations_in_the_reps_section_is_an_error_pointing_to_the_top_level(task, figure, tmp_path):
    (tmp_path / "c.toml").write_text(f'task = "{task}"\nlearner = "reps"\nfigures = ["{figure}"]\n\n[reps]\niterations = 3\n')
    with pytest.raises(ConfigError, match=r"unknown key 'iterations' in \[reps\].*iterations is a top-level field"):
        load_config(tmp_path / "c.toml")


def test_shipped_configs_are_package_data_found_through_importlib_resources(tmp_path, monkeypatch):
    import importlib.resources

    shipped = importlib.resources.files("gexplore.configs")
    names = sorted(p.name for p in shipped.iterdir() if p.name.endswith(".toml"))
    assert "fig1a_linear_pg.toml" in names and "fig3a_balance.toml" in names
    monkeypatch.chdir(tmp_path)  # no configs/ folder here
    assert load_config() == load_config(shipped / "fig1a_linear_pg.toml")
    assert load_config("configs/fig3a_balance.toml") == load_config("fig3a_balance")
    assert load_config("fig3a_balance").experiment == "fig3a_balance"


def test_a_config_that_is_neither_a_file_nor_shipped_is_a_named_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match="config file not found: configs/fig9.toml"):
        load_config("configs/fig9.toml")


@pytest.mark.parametrize("override,message", [
    ("reps.d_max_rejections=0", r"^reps.d_max_rejections must be an integer >= 1, got 0"),
    ("reps.d_min_step=0.0", r"^reps.d_min_step must be a finite number > 0, got 0.0"),
    ("reps.dual_eta_steps=0", r"^reps.dual_eta_steps must be an integer >= 1, got 0"),
])
def test_the_reps_solvers_stopping_rules_are_validated_config_fields(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(CONFIG_DIR / "fig3a_balance.toml", [override])
