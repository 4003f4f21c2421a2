"""Solver health: the ``health`` block of summary.json and the warnings after a run."""

import json

import numpy as np
import pytest

from gexplore import sweep
from gexplore.records.results import health_summary, health_warnings, make_results

DIMS = ("beta", "alpha", "trial", "iteration")
COORDS = {"beta": np.array([0.0, 1.0]), "alpha": np.array([0.1, 0.01, 0.001]), "trial": np.arange(4),
          "iteration": np.arange(1, 6)}
SHAPE = (2, 3, 4, 5)  # 3 alphas x 4 trials x 5 iterations = 60 updates per beta


def results_with(**metrics):
    data = {"reward": (DIMS, np.zeros(SHAPE))}
    data.update({name: (DIMS, np.asarray(v, float)) for name, v in metrics.items()})
    return make_results(data, COORDS, config={}, provenance={})


def flags_in_beta0(positions, value=1.0) -> np.ndarray:
    x = np.zeros(SHAPE)
    for idx in positions:
        x[(0, *idx)] = value
    return x


def entry(health, beta):
    return next(c for c in health["conditions"] if c["beta"] == beta)


def test_health_block_counts_the_updates_with_events_per_condition():
    x = flags_in_beta0([(0, 0, 0), (1, 2, 3), (2, 3, 4)])
    x[0, 2, 0, 1] = 0.25  # a fraction is an event too
    health = health_summary(results_with(health_x=x), "beta")
    assert health["axis"] == "beta" and health["metrics"] == ["health_x"]
    assert entry(health, 0.0)["metrics"]["health_x"] == {
        "updates": 60, "events": 4, "fraction": 4 / 60, "mean": pytest.approx(3.25 / 60), "nonfinite": 0}
    assert entry(health, 1.0)["metrics"]["health_x"] == {
        "updates": 60, "events": 0, "fraction": 0.0, "mean": 0.0, "nonfinite": 0}


def test_nan_in_a_health_metric_is_counted_as_an_event_and_reported():
    x = flags_in_beta0([(0, 0, 0), (1, 1, 1)], value=np.nan)
    x[0, 2, 2, 2] = 1.0
    m = entry(health_summary(results_with(health_x=x), "beta"), 0.0)["metrics"]["health_x"]
    assert m["events"] == 3 and m["nonfinite"] == 2
    assert m["mean"] == pytest.approx(1.0 / 58)  # over the finite values; the NaNs are counted above


def test_nonfinite_rewards_are_counted_per_condition():
    res = results_with(health_x=np.zeros(SHAPE))
    res["reward"].values[1, 0, 0, 0] = np.inf
    res["reward"].values[1, 2, 3, 4] = np.nan
    health = health_summary(res, "beta")
    assert entry(health, 0.0)["nonfinite_reward"] == 0
    assert entry(health, 1.0)["nonfinite_reward"] == 2


def test_continuous_diagnostics_get_their_max_and_mean():
    residual = np.full(SHAPE, 1e-6)
    residual[1, 0, 0, 0] = 1e-2
    health = health_summary(results_with(dual_residual=residual), "beta")
    assert entry(health, 1.0)["diagnostics"]["dual_residual"]["max"] == pytest.approx(1e-2)
    assert entry(health, 1.0)["diagnostics"]["dual_residual"]["mean"] == pytest.approx((59e-6 + 1e-2) / 60)
    assert entry(health, 0.0)["diagnostics"]["dual_residual"]["max"] == pytest.approx(1e-6)


def test_warning_names_the_condition_each_metric_and_its_counts():
    x = flags_in_beta0([(0, 0, 0), (1, 2, 3), (2, 3, 4)])
    y = flags_in_beta0([(0, 1, 1)])
    lines = health_warnings(health_summary(results_with(health_x=x, health_y=y), "beta"))
    assert lines == ["warning: beta=0: health_x in 3 of 60 updates (5%), health_y in 1 of 60 updates (2%)"]


def test_warning_reports_nonfinite_values_and_rewards():
    res = results_with(health_x=flags_in_beta0([(0, 0, 0)], value=np.nan))
    res["reward"].values[0, 0, 0, 0] = np.nan
    (line,) = health_warnings(health_summary(res, "beta"))
    assert line == ("warning: beta=0: health_x in 1 of 60 updates (2%, 1 not finite), "
                    "reward not finite in 1 of 60 updates (2%)")


def test_clean_results_give_no_warning(capsys):
    health = health_summary(results_with(health_x=np.zeros(SHAPE)), "beta")
    assert health_warnings(health) == []
    assert sweep.print_health_warnings({"health": health}) == []
    assert capsys.readouterr() == ("", "")


def test_the_cli_prints_the_warnings_to_stderr(capsys):
    health = health_summary(results_with(health_x=flags_in_beta0([(0, 0, 0)])), "beta")
    sweep.print_health_warnings({"health": health})
    out, err = capsys.readouterr()
    assert out == "" and err == "warning: beta=0: health_x in 1 of 60 updates (2%)\n"


def test_a_pg_run_writes_a_health_block_with_no_skipped_steps(tmp_path, capsys):
    code = sweep.main(["--out", str(tmp_path), "--quiet", "--set", "trials=2", "--set", "iterations=3",
                       "--set", "episodes=3", "--set", "horizon=10", "--set", "figures=[]",
                       "--set", "beta=[0.0, 1.0]", "--set", "alpha=[0.01, 0.1]"])
    assert code == 0
    health = json.loads((tmp_path / "summary.json").read_text())["health"]
    assert health["axis"] == "beta"
    assert [c["beta"] for c in health["conditions"]] == [0.0, 1.0]
    for cond in health["conditions"]:
        assert cond["metrics"]["health_nonfinite_grad"] == {
            "updates": 2 * 2 * 3, "events": 0, "fraction": 0.0, "mean": 0.0, "nonfinite": 0}
        assert cond["nonfinite_reward"] == 0
    assert "warning:" not in capsys.readouterr().err


def test_a_label_axis_names_its_condition_by_label():
    coords = {**{k: v for k, v in COORDS.items() if k != "beta"}, "condition": np.array(["white", "chain beta=0.5"])}
    dims = ("condition",) + DIMS[1:]
    x = np.zeros(SHAPE)
    x[1, 0, 0, 0] = 1.0
    res = make_results({"reward": (dims, np.zeros(SHAPE)), "health_x": (dims, x)}, coords, config={}, provenance={})
    assert health_warnings(health_summary(res, "condition")) == [
        "warning: condition=chain beta=0.5: health_x in 1 of 60 updates (2%)"]
