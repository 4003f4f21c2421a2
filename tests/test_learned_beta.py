"""The policy gradient with learned coherence (pg.learn_beta): config, grid, updates."""

import numpy as np
import pytest

from gexplore import report, sweep
from gexplore.config import ConfigError, load_config, make_config

SMALL = dict(trials=2, iterations=4, episodes=4, horizon=10, figures=[], alpha=[0.01])


def learned(pg=None, **kw):
    return make_config(**{**SMALL, **kw, "pg": {"learn_beta": True, **(pg or {})}})


@pytest.mark.parametrize("override,field", [
    ("pg.beta_min=0", "pg.beta_min"),
    ("pg.beta_min=1", "pg.beta_min"),
    ("pg.beta_alpha=[0.1, -1]", "pg.beta_alpha"),
    ("pg.beta_init_margin=0.5", "pg.beta_init_margin"),
    ("pg.beta_init_margin=0.2", "pg.beta_init_margin"),   # inert: only its default loads
    ("pg.beta_objective=\"speed\"", "pg.beta_objective"),
    ("pg.beta_per_parameter=true", "pg.beta_per_parameter"),
])
def test_bad_learned_beta_settings_are_an_error_naming_the_field(override, field):
    with pytest.raises(ConfigError, match=field):
        load_config(None, [override])


def test_learned_beta_needs_the_chain_and_not_a_list_of_conditions():
    with pytest.raises(ConfigError, match="pg.learn_beta"):
        load_config(None, ["pg.learn_beta=true", "figures=[\"fig1b\"]",
                           "pg.conditions=[{scheme=\"white\"}]"])


@pytest.fixture(scope="module")
def scalar_run():
    return sweep.run(learned(beta=[0.0, 0.3], pg={"beta_alpha": [0.001, 0.1]}), progress=False)[0]


def test_results_hold_learned_beta_per_beta_alpha_beta_alpha_trial_iteration(scalar_run):
    lb = scalar_run["learned_beta"]
    assert lb.dims == ("beta", "alpha", "beta_alpha", "trial", "iteration")
    assert lb.values.shape == (2, 1, 2, 2, 4)
    assert scalar_run["reward"].dims == lb.dims


def test_the_beta_axis_is_the_initial_value_of_the_learned_beta(scalar_run):
    first = scalar_run["learned_beta"].sel(beta=0.3).values[..., 0]
    np.testing.assert_allclose(first, 0.3, rtol=1e-5)
    np.testing.assert_array_equal(scalar_run["beta_init_moved"].sel(beta=0.3).values, 0.0)


def test_an_initial_beta_below_beta_min_starts_at_beta_min_and_is_flagged(scalar_run):
    first = scalar_run["learned_beta"].sel(beta=0.0).values[..., 0]
    np.testing.assert_allclose(first, 0.01, rtol=1e-6)
    np.testing.assert_array_equal(scalar_run["beta_init_moved"].sel(beta=0.0).values, 1.0)


def test_a_larger_beta_step_size_moves_beta_further(scalar_run):
    lb = scalar_run["learned_beta"].sel(beta=0.3, alpha=0.01)
    drift = lambda ba: np.abs(lb.sel(beta_alpha=ba).values[:, -1] - 0.3).mean()
    assert drift(0.1) > 10 * drift(0.001) > 0.0


@pytest.mark.slow  # moved out of the default run to keep it under 15 minutes on 2 cores
def test_with_a_vanishing_beta_step_size_the_learner_is_the_fixed_beta_policy_gradient():
    ours = sweep.run(learned(beta=[0.3], pg={"beta_alpha": [1e-12]}), progress=False)[0]
    fixed = sweep.run(make_config(**{**SMALL, "beta": [0.3]}), progress=False)[0]
    np.testing.assert_allclose(ours["reward"].values[:, :, 0], fixed["reward"].values, rtol=1e-3, atol=1e-4)


def test_grids_differing_only_in_the_beta_step_sizes_compile_once(scalar_run):
    before = sweep.COMPILE_COUNT["grid"]
    sweep.run(learned(beta=[0.1, 0.5], pg={"beta_alpha": [0.02, 0.3]}), progress=False)
    assert sweep.COMPILE_COUNT["grid"] == before


def test_per_parameter_beta_learns_one_coherence_per_parameter_dimension():
    res = sweep.run(learned(beta=[0.3], pg={"beta_alpha": [0.1], "beta_per_parameter": True}), progress=False)[0]
    lb = res["learned_beta"]
    assert lb.dims == ("beta", "alpha", "beta_alpha", "trial", "iteration", "learned_beta_dim0")
    assert lb.values.shape[-1] == 2  # the point mass's two gains
    np.testing.assert_allclose(lb.values[..., 0, :], 0.3, rtol=1e-5)
    last = lb.values[..., -1, :]
    assert np.all(np.abs(last[..., 0] - last[..., 1]) > 0.0)  # each entry follows its own gradient


def test_the_report_gives_one_row_per_initial_beta_at_its_best_step_sizes(scalar_run):
    rows = report.best_rows(scalar_run)
    assert [r["beta"] for r in rows] == [0.0, 0.3]
    best = scalar_run["reward"].sel(beta=0.3).values[..., -1].mean(-1).max()
    assert rows[1]["final"] == pytest.approx(float(best))
