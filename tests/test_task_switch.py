"""``--set task=...`` starts ``[env]`` from the new task's defaults; ``env.*`` given
explicitly still applies and is checked against the new task."""

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest

import gexplore
from gexplore import registry
from gexplore.config import ConfigError, apply_overrides, load_config
from gexplore.registry import EnvKwargs, GivenEnv, PlaygroundKwargs

ROOT = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class CartConfig:
    push: float = 1.0

    def validate(self, prefix="env"):
        if not self.push > 0:
            raise ConfigError(f"{prefix}.push must be > 0, got {self.push}")


@pytest.fixture
def cart_task(monkeypatch):
    """A task ``test_switch_cart`` registered for this test only."""
    monkeypatch.setattr(registry, "_TASKS", dict(registry._TASKS))
    gexplore.register_task("test_switch_cart", lambda c: None, CartConfig)
    return "test_switch_cart"


def test_a_switch_to_a_brax_task_drops_the_point_mass_env_table():
    cfg = load_config(None, ["task=brax:inverted_pendulum"])
    assert cfg.task == "brax:inverted_pendulum" and cfg.env == EnvKwargs({})


@pytest.mark.parametrize("order", [["task=brax:reacher", "env.backend=mjx"], ["env.backend=mjx", "task=brax:reacher"]])
def test_env_fields_given_with_the_switch_apply_before_or_after_it(order):
    assert load_config(None, order).env == EnvKwargs({"backend": "mjx"})


def test_a_switch_to_a_registered_task_starts_from_its_defaults(cart_task):
    assert load_config(None, [f"task={cart_task}"]).env == CartConfig()
    assert load_config(None, [f"task={cart_task}", "env.push=0.5"]).env == CartConfig(push=0.5)


def test_env_fields_of_the_old_task_are_checked_against_the_new_one(cart_task):
    with pytest.raises(ConfigError, match=r"unknown key 'mass' in \[env\]; allowed: \['push'\]"):
        load_config(None, [f"task={cart_task}", "env.mass=1.0"])
    with pytest.raises(ConfigError, match=r"env.push must be > 0"):
        load_config(None, [f"task={cart_task}", "env.push=-1"])


def test_a_switch_to_custom_asks_for_the_env_object_not_for_point_mass_settings():
    assert load_config(None, ["task=custom"]).env == GivenEnv()


def test_naming_the_file_s_own_task_keeps_its_env_table(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('task = "point_mass"\nfigures = []\n\n[env]\nmass = 3.0\n')
    assert load_config(path, ["task=point_mass"]).env.mass == 3.0
    assert apply_overrides({"task": "point_mass", "env": {"mass": 3.0}}, ["task=pendulum_balance"]).get("env") is None


def test_cli_switch_to_a_brax_task_checks_only_the_given_env_fields_and_writes_nothing(tmp_path):
    out = tmp_path / "x"
    proc = subprocess.run([sys.executable, "-m", "gexplore.sweep", "--set", "task=brax:inverted_pendulum",
                           "--set", "env.bogus=1", "--set", "figures=[]", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600, env={**os.environ})
    assert proc.returncode == 2
    assert "does not take these keyword arguments {'bogus': 1}" in proc.stderr, proc.stderr
    assert not out.exists()


def test_a_playground_env_table_runs_mjx_unless_it_names_impl():
    # Playground's DM Control ports default to MuJoCo Warp; gexplore's grid is one XLA program
    assert PlaygroundKwargs.from_table({}).to_table() == {"impl": "jax"}
    assert PlaygroundKwargs.from_table({"impl": "warp", "ctrl_dt": 0.02}).to_table() == {"ctrl_dt": 0.02,
                                                                                        "impl": "warp"}
