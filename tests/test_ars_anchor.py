"""benchmarks/ars_anchor.py: learning speed as env steps to 90 % of a final return, and
gexplore's side of the anchor read from a run folder."""

import importlib

import numpy as np
import pytest

from gexplore import sweep
from gexplore.config import make_config
from gexplore.records.outputs import write_outputs
from gexplore.report import best_cells

@pytest.fixture(scope="module")
def anchor():
    return importlib.import_module("benchmarks.ars_anchor")


def test_steps_to_fraction_is_the_first_evaluation_of_the_mean_curve_at_90_percent_of_its_end(anchor):
    curves = np.array([[10.0, 80.0, 95.0, 100.0], [30.0, 90.0, 85.0, 100.0]])   # mean 20, 85, 90, 100
    steps = np.array([1000.0, 2000.0, 3000.0, 4000.0])
    assert anchor.steps_to_fraction(curves, steps) == 3000.0


def test_for_negative_returns_the_threshold_is_90_percent_of_the_way_from_the_start(anchor):
    assert anchor.threshold(-10.0, -2.0) == pytest.approx(-2.8)
    assert anchor.threshold(0.3, 1.0) == pytest.approx(0.9)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = make_config(trials=2, iterations=3, episodes=3, horizon=10, beta=[0.0, 1.0], alpha=[0.1, 0.01],
                      figures=[])
    results, summary = sweep.run(cfg, progress=False)
    out = tmp_path_factory.mktemp("run")
    write_outputs(cfg, results, summary, out)
    return out, results


def test_gexplore_rows_give_each_beta_at_its_best_step_size(anchor, run):
    out, results = run
    rows = anchor.gexplore_rows(str(out))
    assert [r["beta"] for r in rows] == [0.0, 1.0]
    for row, (_, alpha, reward, _) in zip(rows, best_cells(results)):
        assert row["alpha"] == alpha
        np.testing.assert_allclose(row["final_per_step"], reward[:, -1].mean(), rtol=1e-6)
        assert row["env_steps_per_trial"] == 3 * 3 * 10


def test_the_best_beta_is_paired_with_itself_at_zero(anchor, run):
    rows = anchor.gexplore_rows(str(run[0]))
    best = max(rows, key=lambda r: r["final_per_step"])
    assert best["final_minus_best"] == 0.0
    assert best["steps_to_90pct_best_final"] is not None


def test_select_mean_judges_each_beta_at_its_step_size_of_highest_mean_over_iterations(anchor, run):
    out, results = run
    rows = anchor.gexplore_rows(str(out), select="mean")
    means = results["reward"].mean(("trial", "iteration"))
    for row in rows:
        per = means.sel(beta=row["beta"])
        assert row["alpha"] == float(per["alpha"][int(per.argmax())])
        np.testing.assert_allclose(row["mean_over_iterations"], float(per.max()), rtol=1e-6)


def test_metric_eval_reward_judges_a_run_by_its_mean_policy_episodes(anchor, tmp_path):
    cfg = make_config(trials=2, iterations=3, episodes=3, horizon=10, beta=[0.0, 1.0], alpha=[0.1, 0.01],
                      figures=[], pg={"eval_episodes": 2})
    results, summary = sweep.run(cfg, progress=False)
    write_outputs(cfg, results, summary, tmp_path)
    rows = anchor.gexplore_rows(str(tmp_path), metric="eval_reward")
    cells = best_cells(results.assign(reward=results["eval_reward"]))
    for row, (_, alpha, reward, _) in zip(rows, cells):
        assert row["metric"] == "eval_reward" and row["alpha"] == alpha
        np.testing.assert_allclose(row["final_per_step"], reward[:, -1].mean(), rtol=1e-6)
    assert rows[0]["env_steps_per_trial"] == 3 * (3 + 2) * 10


def test_metric_eval_reward_of_a_run_without_evaluation_episodes_is_an_error_naming_the_option(anchor, run):
    with pytest.raises(SystemExit, match="--metric eval_reward"):
        anchor.gexplore_rows(str(run[0]), metric="eval_reward")


def test_window_gives_each_betas_mean_over_its_last_iterations_paired_against_the_best(anchor, run):
    out, results = run
    rows = anchor.gexplore_rows(str(out), window=2)
    best = max(rows, key=lambda r: r["final_per_step"])
    for row, (_, _, reward, _) in zip(rows, best_cells(results)):
        np.testing.assert_allclose(row["last_2_per_step"], reward[:, -2:].mean(), rtol=1e-6)
    assert best["last_2_minus_best"] == 0.0
    with pytest.raises(SystemExit, match="--window must lie in"):
        anchor.gexplore_rows(str(out), window=4)
