"""Results on disk: results.nc round trip, summary.csv, older results.npz folders, and the
one best-step-size rule."""

import json

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from gexplore import report
from gexplore.records.results import (RESULTS_FILE, at_best_step_size, best_alpha_curves, best_step_size, config_of,
                                      convert_legacy_results, load_results, make_results, provenance_of,
                                      save_results, summarize_conditions, write_summary_csv)

DIMS = ("beta", "alpha", "trial", "iteration")
COORDS = {"beta": np.array([0.0, 0.5]), "alpha": np.array([0.1, 0.01, 0.001]), "trial": np.arange(2),
          "iteration": np.arange(1, 4)}


def reward_with_final(final) -> np.ndarray:
    """reward (beta, alpha, trial, iteration) whose last iteration is ``final`` (beta, alpha, trial)."""
    r = np.zeros((2, 3, 2, 3))
    r[..., -1] = final
    return r


def sample_results() -> xr.Dataset:
    rng = np.random.default_rng(0)
    reward = rng.normal(size=(2, 3, 2, 3)).astype(np.float32)
    reward[1, 2, 0, 1] = np.nan
    labelled = xr.DataArray(rng.normal(size=(2, 4)), dims=("condition", "step"),
                            coords={"condition": np.array(["white", "chain beta=0.5"]), "step": np.arange(4)})
    ds = make_results({"reward": (DIMS, reward), "kl": (DIMS, rng.random((2, 3, 2, 3)))}, COORDS,
                      config={"experiment": "demo", "seed": 3, "beta": [0.0, 0.5]},
                      provenance={"seeds": {"seed": 3}, "device": {"platform": "cpu"}})
    return ds.assign(labelled=labelled)


def test_results_load_back_identical_from_results_nc(tmp_path):
    ds = sample_results()
    path = save_results(ds, tmp_path)
    assert path == tmp_path / RESULTS_FILE
    loaded = load_results(tmp_path)
    xr.testing.assert_identical(loaded, ds)
    assert loaded["reward"].dtype == np.float32
    assert config_of(loaded) == {"experiment": "demo", "seed": 3, "beta": [0.0, 0.5]}
    assert provenance_of(loaded)["seeds"] == {"seed": 3}


def test_summary_csv_has_one_row_per_condition_with_its_statistics(tmp_path):
    reward = xr.DataArray(reward_with_final(np.arange(12.0).reshape(2, 3, 2)), dims=DIMS, coords=COORDS)
    conditions = summarize_conditions(reward)
    table = pd.read_csv(write_summary_csv(conditions, tmp_path / "summary.csv"))
    assert len(table) == 2 * 3
    assert list(table.columns) == ["beta", "alpha", "final_mean", "final_se", "mean_over_iterations",
                                   "best_alpha_for_beta"]
    row = table[(table.beta == 0.5) & (table.alpha == 0.01)].iloc[0]
    assert row.final_mean == pytest.approx(8.5)  # trials 8 and 9
    assert table.groupby("beta").best_alpha_for_beta.sum().tolist() == [1, 1]


def test_best_step_size_is_the_highest_final_mean_and_a_nonfinite_mean_never_wins():
    final = np.array([
        [[5.0, np.nan], [2.0, 2.0], [1.0, 3.0]],         # beta 0: alpha 0.1 highest, but one trial NaN
        [[np.nan, 0.0], [np.inf, 0.0], [-1.0, -np.inf]],  # beta 0.5: no finite final mean at all
    ])
    reward = xr.DataArray(reward_with_final(final), dims=DIMS, coords=COORDS)
    best = best_step_size(reward)["alpha"]
    assert best.dims == ("beta",)
    assert best.sel(beta=0.0) == 0.01  # 2.0 ties 1 + 3 / 2 = 2.0: the first wins
    assert best.sel(beta=0.5) == 0.1  # all non-finite: the first step size
    assert at_best_step_size(reward, reward).dims == ("beta", "trial", "iteration")


def test_step_sizes_are_chosen_jointly_over_alpha_and_beta_alpha():
    # final mean (beta, alpha, beta_alpha); per beta the best pair is not the pair of
    # each axis' best marginal
    final_mean = np.array([[[1.0, 9.0], [5.0, 6.0]], [[np.nan, 0.0], [3.0, -1.0]]])
    reward = np.zeros((2, 2, 2, 2, 3))
    reward[..., -1] = final_mean[..., None]
    coords = {"beta": [0.0, 0.5], "alpha": [0.1, 0.01], "beta_alpha": [1.0, 0.1], "trial": [0, 1],
              "iteration": [1, 2, 3]}
    reward = xr.DataArray(reward, dims=("beta", "alpha", "beta_alpha", "trial", "iteration"), coords=coords)
    best = best_step_size(reward)
    assert best["alpha"].values.tolist() == [0.1, 0.01]
    assert best["beta_alpha"].values.tolist() == [0.1, 1.0]
    assert at_best_step_size(reward, reward).dims == ("beta", "trial", "iteration")
    flagged = [(c["beta"], c["alpha"], c["beta_alpha"]) for c in summarize_conditions(reward) if c["best_alpha_for_beta"]]
    assert flagged == [(0.0, 0.1, 0.1), (0.5, 0.01, 1.0)]


def test_summary_curves_and_report_pick_the_same_step_size():
    final = np.array([[[5.0, np.nan], [2.0, 2.5], [1.0, 4.0]], [[0.0, 0.0], [4.0, 4.0], [np.nan, np.nan]]])
    reward = xr.DataArray(reward_with_final(final), dims=DIMS, coords=COORDS)
    expected = {0.0: 0.001, 0.5: 0.01}
    flagged = {c["beta"]: c["alpha"] for c in summarize_conditions(reward) if c["best_alpha_for_beta"]}
    curves = {beta: alpha for beta, (alpha, _, _) in best_alpha_curves(reward).items()}
    cells = {beta: alpha for beta, alpha, _, _ in report.best_cells(xr.Dataset({"reward": reward}))}
    assert flagged == curves == cells == expected


def write_legacy_npz(folder, arrays, config, provenance):
    """A results.npz as gexplore wrote it before results.nc: the arrays plus one JSON entry
    ``__meta__`` of their dims and coords, config and provenance."""
    folder.mkdir(parents=True, exist_ok=True)
    meta = {"arrays": {name: {"dims": list(dims), "coords": {k: np.asarray(v).tolist() for k, v in coords.items()}}
                       for name, (_, dims, coords) in arrays.items()},
            "config": config, "provenance": provenance}
    np.savez(folder / "results.npz", **{name: v for name, (v, _, _) in arrays.items()},
             __meta__=np.array(json.dumps(meta)))


@pytest.fixture
def legacy_folder(tmp_path):
    steps = np.arange(5)
    arrays = {
        "reward": (np.arange(24.0).reshape(2, 3, 2, 2), DIMS, {**COORDS, "iteration": np.arange(1, 3)}),
        "x_std_initial": (np.ones((2, 2, 5)), ("beta", "trial", "step"),
                          {"beta": COORDS["beta"], "trial": np.arange(2), "step": steps}),
        "x_examples": (np.zeros((1, 3, 5)), ("beta", "path", "step"),  # the example betas: a subset
                       {"beta": np.array([0.5]), "path": np.arange(3), "step": steps}),
    }
    write_legacy_npz(tmp_path / "old", arrays, {"experiment": "old", "seed": 0}, {"seeds": {"seed": 0}})
    return tmp_path / "old"


def test_a_folder_of_an_older_run_loads_from_its_results_npz(legacy_folder):
    ds = load_results(legacy_folder)
    assert ds["reward"].dims == DIMS
    np.testing.assert_array_equal(ds["reward"].sel(beta=0.5, alpha=0.001).values, [[20.0, 21.0], [22.0, 23.0]])
    assert ds["x_examples"].dims == ("example_beta", "path", "step")
    np.testing.assert_array_equal(ds["example_beta"], [0.5])
    assert config_of(ds) == {"experiment": "old", "seed": 0}


def test_converting_an_older_run_writes_results_nc_that_loads_the_same(legacy_folder):
    before = load_results(legacy_folder)
    assert convert_legacy_results(legacy_folder) == legacy_folder / RESULTS_FILE
    xr.testing.assert_identical(load_results(legacy_folder / RESULTS_FILE), before)


def test_a_folder_without_results_is_an_error_naming_the_files(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"results\.nc.*results\.npz"):
        load_results(tmp_path)
