"""``python -m gexplore.sweep`` end to end."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def run_cli(*args, cwd=ROOT, env=None):
    return subprocess.run([sys.executable, "-m", "gexplore.sweep", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600, env=env)


def test_cli_small_run_writes_results_summary_and_figures(tmp_path):
    out = tmp_path / "run"
    proc = run_cli("--set", "trials=2", "--set", "iterations=3", "--set", "beta=[0,0.5,1]",
                   "--set", "alpha=[0.1,0.01]", "--set", "analysis.episodes=10", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "iteration 3/3" in proc.stderr  # visible progress
    summary = json.loads((out / "summary.json").read_text())
    assert summary["experiment"] == "fig1a_linear_pg"
    assert len(summary["conditions"]) == 6
    for name in ("results.nc", "summary.csv", "fig1a.png", "fig2a.png", "fig2b.png", "config.toml",
                 "provenance.json"):
        assert (out / name).exists(), name


def test_cli_help_lists_the_options():
    proc = run_cli("--help")
    assert proc.returncode == 0
    for opt in ("--config", "--out", "--set"):
        assert opt in proc.stdout


def test_cli_help_lists_every_shipped_config_and_where_the_fields_are_documented():
    proc = run_cli("--help")
    text = " ".join(proc.stdout.split())
    assert proc.returncode == 0
    for config in sorted((ROOT / "configs").glob("*.toml")):
        assert config.stem in text, config.stem
    assert "docs/CONFIG.md" in text and "--list-fields" in text


def test_cli_list_fields_prints_each_sections_fields_with_type_and_default():
    proc = run_cli("--list-fields")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "  trials: int = 20" in lines and "  scheme: str = 'chain'" in lines
    assert any(line.startswith("[reps] (REPSConfig; tasks pendulum_balance") for line in lines)
    assert any(line.startswith("  defaults on task tactile_hand: initial_rollouts = 90") for line in lines)
    assert any(line.startswith("[env] of task point_mass (PointMassConfig)") for line in lines)


def test_cli_bad_value_exits_with_an_error_naming_the_field(tmp_path):
    proc = run_cli("--set", "beta=[1.5]", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2
    assert "beta[0]" in proc.stderr and "[0, 1]" in proc.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_cli_finds_the_shipped_configs_from_another_directory(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # this checkout's gexplore, run from elsewhere
    for args in ((), ("--config", "configs/fig3a_balance.toml")):
        proc = run_cli(*args, "--set", "trials=0", "--out", str(tmp_path / "x"), cwd=tmp_path, env=env)
        assert proc.returncode == 2, proc.stderr
        assert "trials must be" in proc.stderr and "not found" not in proc.stderr, proc.stderr
