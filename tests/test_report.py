"""report --compare: paired trial-by-trial differences where two runs share seed and trials."""

import io
import json
import math

import numpy as np
import xarray as xr
import pytest

from gexplore import report, sweep
from gexplore.config import make_config
from gexplore.records.outputs import print_table
from gexplore.records.results import load_results

SMALL = dict(trials=5, iterations=3, episodes=3, horizon=10, beta=[0.0, 1.0], figures=[])


def _write_run(folder, **kw):
    cfg = make_config(**{**SMALL, **kw})
    res, summary = sweep.run(cfg, progress=False)
    sweep.write_outputs(cfg, res, summary, folder)
    return folder


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run folders written by the sweep: the grids differ only in traced values (one compile)."""
    root = tmp_path_factory.mktemp("runs")
    return {
        "a": _write_run(root / "a", alpha=[0.1, 0.03]),
        "b": _write_run(root / "b", alpha=[0.01, 0.003]),
        "other_seed": _write_run(root / "other_seed", alpha=[0.01, 0.003], seed=1),
        "other_beta": _write_run(root / "other_beta", alpha=[0.01, 0.003], beta=[0.0, 0.5]),
    }


def _compare(capsys, a, b) -> list[dict]:
    assert report.main([str(a), "--compare", str(b), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    return [r for r in rows if "pairing" in r]


def _at_best_alpha(folder) -> np.ndarray:
    """reward (beta, trial, iteration) at each beta's step size of highest final mean."""
    v = load_results(folder)["reward"].values  # (beta, alpha, trial, iteration)
    best = v[..., -1].mean(axis=-1).argmax(axis=1)
    return np.stack([v[i, j] for i, j in enumerate(best)])


def test_runs_of_one_seed_are_compared_trial_by_trial_with_the_paired_standard_error(runs, capsys):
    rows = _compare(capsys, runs["a"], runs["b"])
    va, vb = _at_best_alpha(runs["a"]), _at_best_alpha(runs["b"])
    n = va.shape[1]
    assert [r["beta"] for r in rows] == [0.0, 1.0]
    for i, row in enumerate(rows):
        assert row["pairing"] == "paired" and row["trials"] == n
        for key, fa, fb in (("final", va[i, :, -1], vb[i, :, -1]),
                            ("mean_over_iterations", va[i].mean(-1), vb[i].mean(-1))):
            d = fa - fb
            assert row[key + "_diff"] == pytest.approx(d.mean(), rel=1e-5, abs=1e-6)
            assert row[key + "_diff_se"] == pytest.approx(np.std(d, ddof=1) / math.sqrt(n), rel=1e-5)
            unpaired = math.hypot(np.std(fa, ddof=1) / math.sqrt(n), np.std(fb, ddof=1) / math.sqrt(n))
            # trial k of both runs shares keys and initial states: the pairing removes that shared spread
            assert row[key + "_diff_se"] < unpaired, (key, row)


def test_runs_of_different_seeds_are_compared_unpaired(runs, capsys):
    rows = _compare(capsys, runs["b"], runs["other_seed"])
    va, vb = _at_best_alpha(runs["b"]), _at_best_alpha(runs["other_seed"])
    n = va.shape[1]
    for i, row in enumerate(rows):
        assert row["pairing"] == "unpaired"
        assert row["pairing_reason"] == "seeds differ: 0 vs 1"
        fa, fb = va[i, :, -1], vb[i, :, -1]
        se = math.hypot(np.std(fa, ddof=1) / math.sqrt(n), np.std(fb, ddof=1) / math.sqrt(n))
        assert row["final_diff_se"] == pytest.approx(se, rel=1e-5)
        assert row["final_z"] == pytest.approx((fa.mean() - fb.mean()) / se, rel=1e-4)


def test_runs_of_different_trial_counts_are_compared_unpaired(runs, tmp_path, capsys):
    fewer = _write_run(tmp_path / "fewer", alpha=[0.01, 0.003], trials=4)
    rows = _compare(capsys, runs["b"], fewer)
    assert {(r["pairing"], r["pairing_reason"]) for r in rows} == {("unpaired", "trial counts differ: 5 vs 4")}


def test_the_printed_comparison_says_which_pairing_it_used(runs, capsys):
    report.main([str(runs["a"]), "--compare", str(runs["b"])])
    paired = [line for line in capsys.readouterr().out.splitlines() if "minus" in line]
    assert len(paired) == 2 and all("(paired over 5 trials)" in line for line in paired)
    report.main([str(runs["b"]), "--compare", str(runs["other_seed"])])
    unpaired = [line for line in capsys.readouterr().out.splitlines() if "minus" in line]
    assert len(unpaired) == 2 and all("(unpaired: seeds differ: 0 vs 1)" in line for line in unpaired)


def test_runs_of_different_grids_are_an_error_naming_the_axis(runs, capsys):
    with pytest.raises(ValueError, match=r"the runs' beta grids differ: \[0.0, 1.0\] vs \[0.0, 0.5\]"):
        report.compare_runs(load_results(runs["b"]), load_results(runs["other_beta"]))
    with pytest.raises(SystemExit) as stop:
        report.main([str(runs["b"]), "--compare", str(runs["other_beta"])])
    assert stop.value.code == 2
    assert "beta grids differ" in capsys.readouterr().err


def test_against_pairs_every_beta_with_one_cell_of_another_grid(runs, capsys):
    assert report.main([str(runs["b"]), "--compare", str(runs["other_beta"]), "--against", "0.5", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    rows = [r for r in rows if "pairing" in r]
    vb, vo = _at_best_alpha(runs["b"]), _at_best_alpha(runs["other_beta"])   # other_beta's betas: 0.0, 0.5
    assert [(r["beta"], r["other_beta"]) for r in rows] == [(0.0, 0.5), (1.0, 0.5)]
    for i, row in enumerate(rows):
        assert row["pairing"] == "paired"
        assert row["final_diff"] == pytest.approx((vb[i, :, -1] - vo[1, :, -1]).mean(), rel=1e-5, abs=1e-6)


def test_against_a_value_the_other_run_lacks_is_an_error_naming_its_values(runs, capsys):
    with pytest.raises(SystemExit) as stop:
        report.main([str(runs["b"]), "--compare", str(runs["other_beta"]), "--against", "0.7"])
    assert stop.value.code == 2
    assert "--against '0.7': the other run's beta has the values [0.0, 0.5]" in capsys.readouterr().err


def test_pairs_give_every_beta_minus_the_fastest_learner_trial_by_trial(runs, capsys):
    assert report.main([str(runs["a"]), "--pairs", "--json"]) == 0
    rows = [r for r in map(json.loads, capsys.readouterr().out.splitlines()) if "reference" in r]
    v = _at_best_alpha(runs["a"])                      # (beta, trial, iteration)
    ref = int(v.mean(axis=(1, 2)).argmax())
    assert [r["beta"] for r in rows] == [0.0, 1.0] and {r["reference"] for r in rows} == {[0.0, 1.0][ref]}
    for i, row in enumerate(rows):
        d = v[i].mean(-1) - v[ref].mean(-1)
        assert row["mean_over_iterations_diff"] == pytest.approx(d.mean(), rel=1e-5, abs=1e-6)
        assert row["final_diff"] == pytest.approx((v[i, :, -1] - v[ref, :, -1]).mean(), rel=1e-5, abs=1e-6)
        if i != ref:
            assert row["mean_over_iterations_diff_se"] == pytest.approx(np.std(d, ddof=1) / math.sqrt(d.size), rel=1e-5)


def test_pairs_against_a_named_reference_give_every_beta_minus_that_one(runs, capsys):
    v = _at_best_alpha(runs["a"])                      # (beta, trial, iteration)
    for ref, name in ((0, "0"), (1, "1.0")):
        assert report.main([str(runs["a"]), "--pairs", "--reference", name, "--json"]) == 0
        rows = [r for r in map(json.loads, capsys.readouterr().out.splitlines()) if "reference" in r]
        assert {r["reference"] for r in rows} == {[0.0, 1.0][ref]}
        finals = [r["final_diff"] for r in rows]
        assert finals == pytest.approx(list((v[:, :, -1] - v[ref, :, -1]).mean(axis=1)), rel=1e-5, abs=1e-6)


def test_a_reference_not_on_the_grid_is_an_error_naming_the_values(runs, capsys):
    with pytest.raises(SystemExit):
        report.main([str(runs["a"]), "--pairs", "--reference", "0.5"])
    assert "beta has the values [0.0, 1.0]" in capsys.readouterr().err


def test_draw_writes_the_named_figure_of_a_finished_run_into_its_folder(runs, capsys):
    (runs["a"] / "landscape.png").unlink(missing_ok=True)
    assert report.main([str(runs["a"]), "--draw", "landscape"]) == 0
    assert (runs["a"] / "landscape.png").stat().st_size > 0
    assert f"wrote {runs['a'] / 'landscape.png'}" in capsys.readouterr().out


def test_draw_refuses_an_unknown_figure_naming_the_choices(runs, capsys):
    with pytest.raises(SystemExit):
        report.main([str(runs["a"]), "--draw", "fig9"])
    assert "unknown figure(s) ['fig9']" in capsys.readouterr().err


def test_a_run_compared_with_itself_differs_by_zero_with_no_nan(runs, capsys):
    rows = _compare(capsys, runs["a"], runs["a"])
    assert rows and all(r["pairing"] == "paired" for r in rows)
    for row in rows:
        for key in ("final", "mean_over_iterations"):
            assert (row[key + "_diff"], row[key + "_diff_se"], row[key + "_z"]) == (0.0, 0.0, 0.0)
    report.main([str(runs["a"]), "--compare", str(runs["a"])])
    printed = [line for line in capsys.readouterr().out.splitlines() if "minus" in line]
    assert len(printed) == 2 and all("final +0.000 ± 0.000 (z +0.00)" in line for line in printed)
    assert not any("nan" in line.lower() for line in printed)


def test_the_standard_error_of_one_trial_prints_as_undefined(tmp_path, capsys):
    one = _write_run(tmp_path / "one", alpha=[0.01], trials=1)
    assert report.main([str(one), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert rows and all(r["final_se"] is None and r["mean_over_iterations_se"] is None for r in rows if "final" in r)
    report.main([str(one)])
    lines = [line for line in capsys.readouterr().out.splitlines() if "final" in line]
    assert lines and all("± n/a" in line and "± 0.000" not in line for line in lines)
    summary = json.loads((one / "summary.json").read_text())
    assert {c["final_se"] for c in summary["conditions"]} == {None}
    printed = io.StringIO()
    print_table(summary, file=printed)
    table = [line for line in printed.getvalue().splitlines() if "final" in line]
    assert table and all("± n/a" in line for line in table)


def test_a_grid_with_a_further_axis_is_reported_at_the_selected_value_of_it(runs, tmp_path, capsys):
    """A further grid axis (here a ridge made of a run and the run shifted by 1) is
    refused unselected, naming the axis and its values, and --select reports one value."""
    res = load_results(runs["a"])
    shifted = res.copy()
    shifted["reward"] = res["reward"] + 1.0
    grid = xr.concat([res, shifted], dim=xr.DataArray([1e-3, 1e-2], dims="dual_ridge", name="dual_ridge"))
    grid = grid.transpose("beta", "dual_ridge", ...)
    path = tmp_path / "results.nc"
    grid.to_netcdf(path, engine="h5netcdf")
    with pytest.raises(SystemExit):
        report.main([str(path)])
    assert "--select dual_ridge=V (dual_ridge in [0.001, 0.01])" in capsys.readouterr().err
    finals = {}
    for name, args in (("base", [str(runs["a"])]), ("shifted", [str(path), "--select", "dual_ridge=1e-2"])):
        assert report.main(args + ["--json"]) == 0
        finals[name] = [json.loads(line)["final"] for line in capsys.readouterr().out.splitlines()]
    assert np.allclose(np.array(finals["shifted"]) - np.array(finals["base"]), 1.0)


def test_trials_give_each_trials_final_and_best_reward_sorted_by_final(runs, capsys):
    assert report.main([str(runs["a"]), "--trials", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    rows = [r for r in rows if "trial_final" in r]
    v = _at_best_alpha(runs["a"])                                  # (beta, trial, iteration)
    assert len(rows) == v.shape[0]
    for i, row in enumerate(rows):
        t = np.asarray(row["trial"])
        np.testing.assert_allclose(row["trial_final"], v[i, t, -1], rtol=1e-6)
        np.testing.assert_allclose(row["trial_best"], v[i, t].max(axis=-1), rtol=1e-6)
        assert row["trial_final"] == sorted(row["trial_final"])
        assert all(1 <= k <= v.shape[-1] for k in row["trial_best_iteration"])


def test_curve_gives_the_mean_reward_at_every_kth_iteration_and_the_last(runs, capsys):
    assert report.main([str(runs["a"]), "--curve", "2", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    rows = [r for r in rows if "curve_iterations" in r]
    v = _at_best_alpha(runs["a"])                                  # (beta, trial, iteration)
    last = v.shape[-1] - 1
    assert len(rows) == v.shape[0]
    for i, row in enumerate(rows):
        assert row["curve_iterations"] == sorted(set(range(0, last + 1, 2)) | {last})
        np.testing.assert_allclose(row["reward_curve"], v[i][:, row["curve_iterations"]].mean(axis=0), rtol=1e-6)
        se = np.std(v[i][:, row["curve_iterations"]], axis=0, ddof=1) / math.sqrt(v.shape[1])
        np.testing.assert_allclose(row["reward_curve_se"], se, rtol=1e-5)


def test_a_curve_step_below_one_is_an_error_naming_the_option(runs, capsys):
    with pytest.raises(SystemExit):
        report.main([str(runs["a"]), "--curve", "0"])
    assert "--curve" in capsys.readouterr().err
