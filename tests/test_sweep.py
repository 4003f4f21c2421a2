"""The sweep: one compiled program per shape, determinism, outputs, and input errors."""

import json

import numpy as np
import pandas as pd
import pytest

from gexplore.records import outputs
from gexplore import sweep
from gexplore.config import ConfigError, load_config, make_config
from gexplore.records.results import load_results

SMALL = dict(trials=2, iterations=3, episodes=3, horizon=10, figures=[])


def small(**kw):
    return make_config(**{**SMALL, **kw})


def test_grids_differing_only_in_traced_values_compile_once():
    sweep.run(small(beta=[0.0, 1.0], alpha=[0.01, 0.1]), progress=False)
    before = sweep.COMPILE_COUNT["grid"]
    sweep.run(small(beta=[0.3, 0.7], alpha=[0.003, 0.03], seed=5), progress=False)
    assert sweep.COMPILE_COUNT["grid"] == before


def test_a_new_shape_compiles_a_new_program():
    sweep.run(small(beta=[0.5], alpha=[0.01]), progress=False)
    before = sweep.COMPILE_COUNT["grid"]
    sweep.run(small(beta=[0.5], alpha=[0.01], episodes=4), progress=False)
    assert sweep.COMPILE_COUNT["grid"] == before + 1


def test_same_seed_gives_the_same_numbers():
    a, _ = sweep.run(small(beta=[0.2, 0.9], alpha=[0.01]), progress=False)
    b, _ = sweep.run(small(beta=[0.2, 0.9], alpha=[0.01]), progress=False)
    np.testing.assert_array_equal(a["reward"].values, b["reward"].values)


def test_another_seed_gives_other_numbers():
    a, _ = sweep.run(small(beta=[0.5], alpha=[0.01]), progress=False)
    b, _ = sweep.run(small(beta=[0.5], alpha=[0.01], seed=1), progress=False)
    assert not np.allclose(a["reward"].values, b["reward"].values)


def test_a_cell_gives_the_same_numbers_alone_and_inside_a_grid():
    alone, _ = sweep.run(small(beta=[0.5], alpha=[0.03]), progress=False)
    grid, _ = sweep.run(small(beta=[0.0, 0.5, 1.0], alpha=[0.1, 0.03]), progress=False)
    np.testing.assert_allclose(alone["reward"].sel(beta=0.5, alpha=0.03).values,
                               grid["reward"].sel(beta=0.5, alpha=0.03).values, rtol=1e-5, atol=1e-6)


def test_results_are_labelled_by_beta_alpha_trial_iteration():
    res, _ = sweep.run(small(beta=[0.0, 1.0], alpha=[0.1, 0.01, 0.001]), progress=False)
    reward = res["reward"]
    assert reward.dims == ("beta", "alpha", "trial", "iteration")
    assert reward.values.shape == (2, 3, 2, 3)
    np.testing.assert_array_equal(reward.coords["alpha"], [0.1, 0.01, 0.001])


def test_summary_has_the_schema_later_experiments_rely_on():
    _, summary = sweep.run(small(beta=[0.0, 1.0], alpha=[0.1, 0.01]), progress=False)
    for key, kind in [("experiment", str), ("wall_s", float), ("compile_s", float), ("env_steps", int)]:
        assert isinstance(summary[key], kind), key
    assert summary["env_steps"] == 2 * 2 * 2 * 3 * 3 * 10
    assert len(summary["conditions"]) == 4
    for cond in summary["conditions"]:
        assert set(cond) >= {"beta", "alpha", "final_mean", "final_se", "mean_over_iterations", "best_alpha_for_beta"}
    for beta in (0.0, 1.0):
        assert sum(c["best_alpha_for_beta"] for c in summary["conditions"] if c["beta"] == beta) == 1


def test_summary_final_mean_is_the_trial_mean_of_the_last_iteration():
    res, summary = sweep.run(small(trials=3, beta=[0.5], alpha=[0.01]), progress=False)
    last = res["reward"].values[0, 0, :, -1]
    cond = summary["conditions"][0]
    assert cond["final_mean"] == pytest.approx(float(last.mean()), rel=1e-6)
    assert cond["final_se"] == pytest.approx(float(last.std(ddof=1) / np.sqrt(3)), rel=1e-5)


def test_outputs_are_written_and_load_back_without_pickle(tmp_path):
    cfg = small(beta=[0.0, 0.5, 1.0], alpha=[0.01], figures=["fig1a", "fig2a", "fig2b"],
                analysis={"episodes": 5, "example_betas": [0.0, 1.0], "example_paths": 2})
    res, summary = sweep.run(cfg, progress=False)
    sweep.write_outputs(cfg, res, summary, tmp_path)
    for name in ["results.nc", "summary.csv", "summary.json", "config.toml", "config.json", "provenance.json",
                 "fig1a.png", "fig2a.png", "fig2b.png"]:
        assert (tmp_path / name).stat().st_size > 0, name
    loaded = load_results(tmp_path)
    np.testing.assert_array_equal(loaded["reward"].values, res["reward"].values)
    assert loaded["x_std_initial"].dims == ("beta", "trial", "step")
    assert loaded["x_examples"].dims == ("example_beta", "path", "step")
    np.testing.assert_array_equal(loaded["example_beta"], [0.0, 1.0])
    assert load_config(tmp_path / "config.toml") == cfg
    table = pd.read_csv(tmp_path / "summary.csv")  # one row per condition, as in summary.json
    assert table[["beta", "alpha"]].values.tolist() == [[c["beta"], c["alpha"]] for c in summary["conditions"]]
    assert table["final_mean"].tolist() == pytest.approx([c["final_mean"] for c in summary["conditions"]])
    prov = json.loads((tmp_path / "provenance.json").read_text())
    assert {"packages", "device", "git", "seeds"} <= set(prov)
    assert prov["packages"]["jax"]


def test_initial_policy_spread_grows_faster_for_lower_beta():
    cfg = small(trials=4, horizon=50, beta=[0.0, 1.0], alpha=[0.01], figures=["fig2b"],
                analysis={"episodes": 200, "example_betas": [0.0], "example_paths": 1})
    res, _ = sweep.run(cfg, progress=False)
    growth = res["x_std_initial"].values[:, :, -1] - res["x_std_initial"].values[:, :, 0]
    assert growth[0].mean() > growth[1].mean()


def test_nonfinite_values_are_reported_with_their_cell():
    res, summary = sweep.run(small(beta=[0.0, 1.0], alpha=[0.01]), progress=False)
    assert summary["nonfinite"] == []
    res["reward"].values[1, 0, 1, 2] = np.nan
    report = outputs.nonfinite_report(res)
    assert {"metric": "reward", "beta": 1.0, "alpha": 0.01, "trial": 1.0} in report


def test_default_config_file_matches_the_embedded_defaults():
    from gexplore.config import Config
    from gexplore.pg.config import PGConfig
    from gexplore.envs.point_mass import PointMassConfig

    import dataclasses
    assert load_config() == dataclasses.replace(Config(), pg=PGConfig(), env=PointMassConfig())


@pytest.mark.parametrize("override,field", [
    ("beta=[0.5, 1.5]", "beta[1]"),
    ("alpha=[-0.01]", "alpha[0]"),
    ("episodes=0", "episodes"),
    ("trials=0", "trials"),
    ("bogus=1", "bogus"),
    ("trials=\"many\"", "trials"),
    ("env.mass=-1", "env.mass"),
    ("env.wheels=4", "wheels"),
    ("pg.estimator=\"magic\"", "pg.estimator"),
    ("learner=\"sgd\"", "learner"),
])
def test_bad_input_is_an_error_naming_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_config(None, [override])


def test_set_accepts_lists_numbers_and_dotted_keys():
    cfg = load_config(None, ["beta=[0,0.5,1]", "trials=3", "pg.estimator=parameter", "env.friction=0.25"])
    assert cfg.beta == (0.0, 0.5, 1.0) and cfg.trials == 3
    assert cfg.pg.estimator == "parameter" and cfg.env.friction == 0.25


def test_report_compare_gives_the_difference_of_two_runs_and_its_z_score():
    from gexplore import report

    res, _ = sweep.run(small(beta=[0.0, 1.0], alpha=[0.01]), progress=False)
    rows = report.best_rows(res)
    shifted = [dict(r, final=r["final"] - 1.0) for r in rows]
    diffs = report.compare_rows(rows, shifted)
    for row, d in zip(rows, diffs):
        assert d["final_diff"] == pytest.approx(1.0)
        assert d["final_z"] == pytest.approx(1.0 / np.hypot(row["final_se"], row["final_se"]))
        assert d["mean_over_iterations_diff"] == 0.0
    with pytest.raises(ValueError, match="beta"):
        report.compare_rows(rows, rows[::-1])
