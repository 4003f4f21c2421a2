"""A learner that diverges while finite: counted in the health block, warned about, and
never the best step size."""

import numpy as np
import pytest

from gexplore import report, sweep
from gexplore.config import Config, ConfigError, load_config, make_config
from gexplore.records.results import (DIVERGENCE_FACTOR, best_step_size, divergence, diverged_cells, health_summary,
                                      health_warnings, make_results, summarize_conditions)

DIMS = ("beta", "alpha", "trial", "iteration")
COORDS = {"beta": [0.0], "alpha": [0.1, 0.01], "trial": [0, 1], "iteration": [1, 2, 3]}


def results(reward, grad_norm=None, factor=None):
    """A (beta 1, alpha 2, trial 2, iteration 3) run from per-alpha curves (each trial the same)."""
    def grid(curves):
        return np.broadcast_to(np.asarray(curves, float)[None, :, None, :], (1, 2, 2, 3)).copy()

    data = {"reward": (DIMS, grid(reward))}
    if grad_norm is not None:
        data["grad_norm"] = (DIMS, grid(grad_norm))
    config = {} if factor is None else {"divergence_factor": factor}
    return make_results(data, COORDS, config, {})


# alpha = 0.01 has the higher final reward, but its gradient norm leaves the band (10 -> 2e4)
LEARNS = [[-1.0, -0.9, -0.8], [-1.0, -0.5, -0.1]]
GRADS = [[10.0, 8.0, 6.0], [10.0, 1e3, 2e4]]


def test_an_update_beyond_the_factor_times_the_first_iteration_has_diverged():
    events = divergence(results(LEARNS, GRADS))
    assert events.sel(alpha=0.01).values.tolist() == [[[False, False, True]] * 2]
    assert not events.sel(alpha=0.1).values.any()


def test_the_reward_alone_is_watched_where_a_learner_records_no_gradient():
    events = divergence(results([[-1.0, -2.0, -3.0], [-1.0, -50.0, -5e3]]))  # e.g. REPS: reward only
    assert events.sel(alpha=0.01).values[0, 0].tolist() == [False, False, True]
    assert not events.sel(alpha=0.1).values.any()


def test_non_finite_values_are_not_counted_as_divergence():
    assert not divergence(results([[-1.0, np.nan, np.inf], [-1.0, -np.inf, -1.0]])).values.any()


def test_a_run_that_starts_at_zero_has_no_band():
    assert not divergence(results([[0.0, 5.0, 5e4], [0.0, 1.0, 1.0]])).values.any()


def test_the_factor_is_read_from_the_run_s_config():
    assert divergence(results(LEARNS, GRADS)).values.any()  # default 1e3: 2e4 > 1e4
    assert not divergence(results(LEARNS, GRADS, factor=1e4)).values.any()
    assert not divergence(results(LEARNS, GRADS, factor=float("inf"))).values.any()


def test_the_default_factor_of_the_records_is_the_config_s():
    assert Config().divergence_factor == DIVERGENCE_FACTOR


def test_the_best_step_size_is_never_a_diverged_cell():
    res = results(LEARNS, GRADS)
    assert best_step_size(res["reward"])["alpha"].item() == 0.01  # without the rule: the higher final reward
    assert best_step_size(res["reward"], excluded=diverged_cells(res))["alpha"].item() == 0.1
    conditions = summarize_conditions(res["reward"], diverged=diverged_cells(res))
    assert [(c["alpha"], c["best_alpha_for_beta"], c["diverged"]) for c in conditions] == \
        [(0.1, True, False), (0.01, False, True)]


def test_the_report_quotes_the_best_cell_that_did_not_diverge():
    (cell,) = report.best_cells(results(LEARNS, GRADS))
    assert cell[1] == 0.1


def test_the_health_block_counts_diverged_updates_trials_and_cells():
    health = health_summary(results(LEARNS, GRADS), "beta")
    assert health["conditions"][0]["diverged"] == {"updates": 12, "events": 2, "fraction": 2 / 12, "trials": 2,
                                                   "cells": [{"alpha": 0.01}]}
    assert health["divergence"]["factor"] == 1e3 and health["divergence"]["metrics"] == ["reward", "grad_norm"]


def test_a_diverged_condition_gets_a_warning_line_naming_its_step_size():
    lines = health_warnings(health_summary(results(LEARNS, GRADS), "beta"))
    assert lines == ["warning: beta=0: diverged (|reward| or |grad_norm| beyond 1000 x the first iteration's) "
                     "in 2 of 12 updates (17%), 2 trial(s), at alpha=0.01"]


def test_a_clean_run_has_no_warning():
    assert health_warnings(health_summary(results(LEARNS, [[10.0, 8.0, 6.0], [10.0, 9.0, 7.0]]), "beta")) == []


@pytest.mark.parametrize("value", [1.0, 0.5, -3.0, float("nan")])
def test_a_divergence_factor_of_at_most_one_is_an_error_naming_the_field(value):
    with pytest.raises(ConfigError, match=r"divergence_factor must be a number > 1"):
        make_config(divergence_factor=value)


def test_the_default_fig1a_run_does_not_diverge():
    _, summary = sweep.run(load_config(None, ["trials=2", "figures=[]"]), progress=False)
    assert [c["diverged"]["events"] for c in summary["health"]["conditions"]] == [0] * 6
    assert not any(c["diverged"] for c in summary["conditions"])


@pytest.mark.slow  # brax's MJX reacher compiles for over a minute on two cores
def test_the_reacher_config_diverges_at_the_largest_step_size():
    # brax's reacher at alpha = 1e-2 under its first settings (Sigma_theta = I, the paper's
    # step): reward and gradient norm grow without bound, every value finite
    cfg = load_config("brax_reacher_pg", ["trials=2", "iterations=3", "beta=[0]", "alpha=[1e-2, 1e-4]",
                                          "pg.param_std=1.0", "pg.gradient_scale=none"])
    _, summary = sweep.run(cfg, progress=False)
    (cond,) = summary["health"]["conditions"]
    assert cond["diverged"]["events"] >= 1 and cond["diverged"]["cells"] == [{"alpha": 0.01}]
    assert summary["nonfinite"] == []  # every value finite: only the band sees it
    assert [c["alpha"] for c in summary["conditions"] if c["best_alpha_for_beta"]] == [1e-4]


def test_runs_that_differ_only_in_the_divergence_factor_share_one_compiled_program():
    small = dict(trials=2, iterations=3, episodes=3, horizon=10, figures=[], beta=[0.0, 1.0], alpha=[0.1])
    sweep.run(make_config(**small), progress=False)
    before = sweep.COMPILE_COUNT["grid"]
    sweep.run(make_config(**small, divergence_factor=1e6), progress=False)
    assert sweep.COMPILE_COUNT["grid"] == before
