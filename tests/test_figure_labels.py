"""Figures say what they show: titles and labels from the run, the paper's figure
named only for a run of that figure's shipped config."""

import json

import pytest
from matplotlib.figure import Figure

from gexplore.config import make_config
from gexplore.records import plots
from gexplore.sweep import run

TINY = dict(trials=2, iterations=2, episodes=2, horizon=5, beta=[0.0, 1.0], alpha=[0.1], figures=[])


@pytest.fixture(scope="module")
def fig1a_run():
    """A small run of the shipped Fig. 1a config (fewer trials, iterations and betas)."""
    return run(make_config(**TINY), progress=False)[0]


def _with_config(results, **changes):
    cfg = {**json.loads(results.attrs["config"]), **changes}
    out = results.copy()
    out.attrs = {**results.attrs, "config": json.dumps(cfg)}
    return out


def _titles(monkeypatch, results, figure, tmp_path) -> list[str]:
    """The suptitle and axes titles of ``figure`` drawn for ``results``."""
    drawn = []
    monkeypatch.setattr(Figure, "savefig", lambda fig, *a, **k: drawn.append(fig))
    plots.FIGURES[figure](results, tmp_path / f"{figure}.png")
    fig = drawn[-1]
    titles = [ax.get_title() for ax in fig.axes]
    return ([fig._suptitle.get_text()] if fig._suptitle is not None else []) + titles


def test_a_run_of_a_figures_shipped_config_names_the_paper_figure_and_the_run(fig1a_run):
    title = plots.figure_title(fig1a_run, "fig1a")
    assert title == "Fig. 1a: generalized PG (chain) on point mass"


def test_a_run_under_another_experiment_name_does_not_name_the_paper_figure(fig1a_run):
    assert plots.figure_title(_with_config(fig1a_run, experiment="mine"), "fig1a") == \
        "generalized PG (chain) on point mass"


def test_a_shipped_config_run_on_another_task_names_that_task_and_no_paper_figure(fig1a_run):
    other = _with_config(fig1a_run, task="brax:reacher", env={})
    assert plots.figure_title(other, "fig1a") == "generalized PG (chain) on brax:reacher"


def test_a_shipped_config_run_with_another_process_names_that_process_and_no_paper_figure(fig1a_run):
    cfg = json.loads(fig1a_run.attrs["config"])
    other = _with_config(fig1a_run, pg={**cfg["pg"], "scheme": "smooth_chain"})
    assert plots.figure_title(other, "fig1a") == "generalized PG (smooth_chain) on point mass"


def test_the_drawn_learning_curves_are_titled_with_the_run_and_labelled_with_the_metric(
        fig1a_run, monkeypatch, tmp_path):
    drawn = []
    monkeypatch.setattr(Figure, "savefig", lambda fig, *a, **k: drawn.append(fig))
    plots.fig4b(fig1a_run, tmp_path / "fig4b.png")
    ax = drawn[-1].axes[0]
    assert ax.get_title().splitlines() == ["generalized PG (chain) on point mass",
                                           "RMS of a(t+1) - a(t) (± 2 x SE over 2 trials)"]
    assert ax.get_ylabel() == "RMS of a(t+1) - a(t)"


def test_a_one_trial_run_is_drawn_without_error_bars_and_says_so(monkeypatch, tmp_path):
    one = run(make_config(**{**TINY, "trials": 1}), progress=False)[0]
    assert "one trial: no error bars" in _titles(monkeypatch, one, "fig1a", tmp_path)[0]


def test_the_fig2_entry_is_the_position_on_the_point_mass_and_named_obs0_elsewhere(fig1a_run):
    assert plots.observed_entry(fig1a_run) == "position x"
    assert plots.observed_entry(_with_config(fig1a_run, task="brax:reacher")) == "obs[0]"


def test_an_env_objects_run_is_titled_with_the_envs_class(fig1a_run):
    custom = _with_config(fig1a_run, experiment="custom_Cart", task="custom", env={"env_class": "mine.Cart"})
    assert plots.figure_title(custom, "fig1a") == "generalized PG (chain) on custom env Cart"


def test_parameter_processes_are_drawn_solid_action_noise_dashed_and_unknown_names_dotted():
    assert [plots.line_style(s) for s in ("chain", "piecewise", "smooth_chain")] == ["-", "-", "-"]
    assert [plots.line_style(s) for s in ("white", "coherent", "ou", "colored")] == ["--"] * 4
    assert plots.line_style("not_registered_here") == ":"
