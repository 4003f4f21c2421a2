"""Full reproductions (slow; ``pytest -m slow``): the paper's grids at full size."""

import pytest

from gexplore.config import load_config
from gexplore.records.results import at_best_step_size
from gexplore.sweep import run

pytestmark = pytest.mark.slow


def test_full_fig1a_grid_is_finite_and_lower_beta_spreads_x_more():
    results, summary = run(load_config(), progress=False)
    assert summary["nonfinite"] == []
    assert len(summary["conditions"]) == 30
    std = results["x_std_initial"]
    growth = (std.values[:, :, -1] - std.values[:, :, 0]).mean(axis=1)  # (beta,)
    betas = std["beta"].values.tolist()
    tail = [growth[betas.index(b)] for b in (0.1, 0.3, 0.5, 0.7, 1.0)]
    assert all(a > b for a, b in zip(tail, tail[1:]))


def test_full_fig1a_grid_learns_at_every_beta():
    # at each beta's best step size the mean reward per step rises from about -2.5..-1.2
    # in the first iteration to about 0.5 in the last; a zeroed gradient keeps it where it starts
    results, _ = run(load_config(), progress=False)
    reward = at_best_step_size(results["reward"], results["reward"]).mean("trial")
    gain = reward.isel(iteration=-1) - reward.isel(iteration=0)
    assert bool((gain > 1.0).all()), gain.values


def test_full_fig1b_grid_is_finite_with_a_scheme_per_condition():
    _, summary = run(load_config("configs/fig1b_baselines.toml"), progress=False)
    assert summary["nonfinite"] == []
    assert all("scheme" in c for c in summary["conditions"])
