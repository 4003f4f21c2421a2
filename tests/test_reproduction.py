"""Full reproductions (slow; ``pytest -m slow``): the paper's grids at full size."""

import pytest

from gexplore.config import load_config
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


def test_full_fig1b_grid_is_finite_with_a_scheme_per_condition():
    _, summary = run(load_config("configs/fig1b_baselines.toml"), progress=False)
    assert summary["nonfinite"] == []
    assert all("scheme" in c for c in summary["conditions"])
