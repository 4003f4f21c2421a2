"""The paper's figures, drawn from a results :class:`xarray.Dataset` with matplotlib's
object-oriented API (``matplotlib.figure.Figure``; no pyplot, so no backend is chosen or
switched for the process).

Each figure function takes ``(results, path)`` and writes one PNG; ``FIGURES`` maps
the names used in configs (``figures = [...]``) to them.

Titles and axis labels say what the run was: its learner, task (an env object's class
for task ``"custom"``), exploration process and the metric drawn (:func:`run_label`).
A title names the paper's figure ("Fig. 3a: ...") only when the run is that figure's
shipped config (:func:`paper_figure`): the run's ``experiment`` is the name of the
shipped config the figure belongs to (:data:`PAPER_CONFIGS`) and it keeps that file's
task, learner, exploration process and ``[env]`` settings (the physics ``backend``
aside); grid, trials and iterations may differ (a smaller run of the same figure).
"""

from __future__ import annotations

import importlib.resources
import itertools
import tomllib
from pathlib import Path
from typing import Callable

import matplotlib
import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from gexplore.envs.hand import grips as grips_lib
from gexplore.processes.table import PROCESSES
from gexplore.records.results import (STEP_SIZE_DIMS, at_best_step_size, best_alpha_curves, best_cell, config_of,
                                      diverged_cells, se)


# the shipped config (configs/NAME.toml) of each of the paper's figures
PAPER_CONFIGS = {
    "fig1a": "fig1a_linear_pg", "fig2a": "fig1a_linear_pg", "fig2b": "fig1a_linear_pg",
    "fig1b": "fig1b_baselines", "fig3a": "fig3a_balance", "fig3b": "fig3b_balance_delay",
    "fig4a": "fig4_swingup", "fig4b": "fig4_swingup", "fig5": "fig6_hand", "fig6": "fig6_hand",
}

# how the paper's figures name them: the figure of each name of FIGURES
PAPER_FIGURES = {name: f"Fig. {name[3:]}" for name in PAPER_CONFIGS}

# the learners' names in titles (another learner is named as registered)
LEARNER_NAMES = {"pg": "generalized PG", "reps": "REPS"}

# the metrics' names on axes (another metric is named as recorded)
METRIC_NAMES = {"reward": "average reward per step", "rms_action_diff": "RMS of a(t+1) - a(t)",
                "return": "return", "episode_length": "episode length (steps)"}

# Fig. 1b's left panel: the schemes the paper compared with its chain (van Hoof et al.
# 2017, Fig. 1b: white and coherent action noise, piecewise-constant parameters at the
# best n); the right panel draws every condition of the run
PAPER_FIG1B_SCHEMES = ("chain", "white", "coherent")
PAPER_FIG1B_BEST_OF = "piecewise"  # the scheme drawn at its best condition only (best n)


def _shipped(name: str) -> dict | None:
    """The TOML of the shipped config ``name`` as a dict, None where there is none."""
    try:
        return tomllib.loads(importlib.resources.files("gexplore.configs").joinpath(f"{name}.toml").read_text())
    except (FileNotFoundError, ModuleNotFoundError, tomllib.TOMLDecodeError):
        return None


def _scheme(cfg: dict) -> str:
    """The exploration process a run's config names for its learner ("chain" unless set)."""
    section = cfg.get(cfg.get("learner", ""), {})
    return section.get("scheme", "chain") if isinstance(section, dict) else "chain"


def paper_figure(results: xr.Dataset, figure: str) -> str | None:
    """"Fig. 1a" etc. where the run is the shipped config of the paper's ``figure`` (a
    name of :data:`PAPER_CONFIGS`): same ``experiment`` name, task, learner, process and
    ``[env]`` settings (but ``backend``) as that file; None otherwise."""
    name = PAPER_CONFIGS.get(figure)
    shipped = _shipped(name) if name else None
    cfg = config_of(results)
    if shipped is None or cfg.get("experiment") != name:
        return None
    same = all(cfg.get(k) == shipped.get(k, cfg.get(k)) for k in ("task", "learner"))
    same = same and _scheme(cfg) == _scheme(shipped)
    env = cfg.get("env", {}) if isinstance(cfg.get("env"), dict) else {}
    same = same and all(env.get(k) == v for k, v in shipped.get("env", {}).items() if k != "backend")
    return PAPER_FIGURES[figure] if same else None


def _task_name(cfg: dict) -> str:
    task = cfg.get("task", "")
    if task == "custom":
        env_class = (cfg.get("env") or {}).get("env_class", "")
        return f"custom env {env_class.rsplit('.', 1)[-1]}" if env_class else "custom env"
    return task.replace("_", " ") if ":" not in task else task


def run_label(results: xr.Dataset, *, scheme: bool = True) -> str:
    """What the run was, for a title: "generalized PG (chain) on point mass"; the
    process is left out with ``scheme=False`` (a run of several processes)."""
    cfg = config_of(results)
    learner = LEARNER_NAMES.get(cfg.get("learner", ""), cfg.get("learner", ""))
    process = f" ({_scheme(cfg)})" if scheme else ""
    return f"{learner}{process} on {_task_name(cfg)}"


def metric_label(metric: str) -> str:
    return METRIC_NAMES.get(metric, metric.replace("_", " "))


def figure_title(results: xr.Dataset, figure: str, what: str = "", *, scheme: bool = True) -> str:
    """``"Fig. 3a: REPS (chain) on pendulum balance"`` for a run of the figure's shipped
    config, else the run's label alone; ``what`` is added on a second line."""
    paper = paper_figure(results, figure)
    label = run_label(results, scheme=scheme) + (f"\n{what}" if what else "")
    return f"{paper}: {label}" if paper else label


# the task whose observation's first entry is a position x: the Fig. 2 analysis
# (gexplore.pg.analysis) records obs[..., 0] of any task, the position only on this one
POSITION_TASK = "point_mass"


def observed_entry(results: xr.Dataset) -> str:
    """What the Fig. 2 arrays (``x_examples``, ``x_std_initial``: obs[..., 0] under the
    initial policy) hold on the run's task: "position x" on the point mass, else
    "obs[0]" (the observation's first entry, whatever it means there)."""
    return "position x" if config_of(results).get("task") == POSITION_TASK else "obs[0]"


def _error_note(n: int, error_scale: float = 1.0) -> str:
    """The error bars a title quotes: none for one trial, whose SE is undefined."""
    if n < 2:
        return "one trial: no error bars"
    scale = "" if error_scale == 1 else f"{error_scale:g} x "
    return f"± {scale}SE over {n} trials"


def _errors(err, n: int, error_scale: float = 1.0):
    """The ``yerr`` of a curve: None for one trial (no error bars)."""
    return None if n < 2 else error_scale * np.asarray(err)


def _subplots(*args, **kwargs):
    """(figure, axes) as ``pyplot.subplots`` gives them, on a figure of no backend."""
    fig = Figure(figsize=kwargs.pop("figsize", None))
    return fig, fig.subplots(*args, **kwargs)


def _beta_colors(betas):
    cmap = matplotlib.colormaps.get_cmap("viridis")
    n = max(len(betas) - 1, 1)
    key = lambda b: float(b) if not isinstance(b, str) else b
    return {key(b): cmap(i / n) for i, b in enumerate(betas)}


def learning_curves(
    results: xr.Dataset, path: Path, *, metric: str = "reward", ylabel: str = "",
    title: str = "", error_scale: float = 1.0, xlabel: str = "iteration", dim: str = "beta",
    figure: str = "",
) -> None:
    """Mean over trials of ``metric`` per iteration, best alpha per ``dim`` (never a
    cell that diverged), ± error_scale SE. The title is ``title`` if given, else
    :func:`figure_title` of the paper's ``figure`` (the run's label where it is not that
    figure's config) with the error bars drawn; ``ylabel`` defaults to the metric's name.

    A grid axis other than ``dim`` and the step sizes (e.g. ``epsilon``, a traced field
    given several values) draws one line per value, in its own line style."""
    arr = results[metric]
    n = arr.sizes["trial"]
    extra = [d for d in arr.dims if d in results.coords and d not in (dim, "trial", "iteration", *STEP_SIZE_DIMS)]
    points = list(itertools.product(*(arr[d].values.tolist() for d in extra)))
    styles = ("-", "--", ":", "-.")
    diverged = diverged_cells(results)
    fig, ax = _subplots(figsize=(6, 4))
    for j, point in enumerate(points):
        at = dict(zip(extra, point))
        excluded = diverged if diverged is None or not at else diverged.sel(at)
        curves = best_alpha_curves(arr.sel(at) if at else arr, dim, excluded)
        colors = _beta_colors(list(curves))
        suffix = "".join(f" {k}={v:g}" for k, v in at.items())
        for beta, (alpha, mean, err) in curves.items():
            x = np.arange(1, len(mean) + 1)
            name = f"beta={beta:g}" if isinstance(beta, float) else str(beta)
            label = name + suffix + (f" (alpha={alpha:g})" if alpha is not None else "")
            ax.errorbar(x, mean, yerr=_errors(err, n, error_scale), color=colors[beta], ls=styles[j % len(styles)],
                        label=label, capsize=2, lw=1.5)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel or metric_label(metric))
    ax.set_title(title or figure_title(results, figure, f"{metric_label(metric)} ({_error_note(n, error_scale)})"),
                 fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def fig1a(results: xr.Dataset, path: Path) -> None:
    """Fig. 1a: average reward per iteration, best step size per beta, ± SE."""
    learning_curves(results, path, figure="fig1a")


def fig2a(results: xr.Dataset, path: Path) -> None:
    """Fig. 2a: example trajectories of x under the initial policy, one panel per beta."""
    ex = results["x_examples"]  # (example_beta, path, step)
    betas = ex["example_beta"].values
    fig, axes = _subplots(1, len(betas), figsize=(3.2 * len(betas), 3), sharey=True, squeeze=False)
    for ax, beta in zip(axes[0], betas):
        paths = ex.sel(example_beta=beta).transpose("path", "step").values
        for p in paths:
            ax.plot(np.arange(len(p)), p, lw=1)
        ax.set_title(f"beta={float(beta):g}")
        ax.set_xlabel("time step")
    entry = observed_entry(results)
    axes[0][0].set_ylabel(entry)
    fig.suptitle(figure_title(results, "fig2a", f"{entry} under the initial policy"), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def fig2b(results: xr.Dataset, path: Path) -> None:
    """Fig. 2b: standard deviation of x over time under the initial policy, ± SE over trials."""
    std = results["x_std_initial"]  # (beta, trial, step)
    n, entry = std.sizes["trial"], observed_entry(results)
    colors = _beta_colors(std["beta"].values)
    fig, ax = _subplots(figsize=(6, 4))
    for beta in std["beta"].values:
        per = std.sel(beta=beta)
        mean, err = per.mean("trial", skipna=False).values, se(per, "trial").values
        ax.errorbar(np.arange(len(mean)), mean, yerr=_errors(err, n), color=colors[float(beta)],
                    label=f"beta={float(beta):g}", capsize=1.5, lw=1.2, errorevery=5)
    ax.set_xlabel("time step")
    ax.set_ylabel(f"std of {entry}")
    ax.set_title(figure_title(results, "fig2b", f"spread of {entry} under the initial policy ({_error_note(n)})"),
                 fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def line_style(scheme: str) -> str:
    """Solid for a parameter-space process, dashed for an action-space one, dotted for
    a name this process has not registered."""
    process = PROCESSES.get(scheme)
    return ":" if process is None else {"parameter": "-", "action": "--"}.get(process.space, ":")


def fig1b(results: xr.Dataset, path: Path) -> None:
    """Fig. 1b: the proposed method against the exploration baselines, ± SE.

    Left: the paper's comparison, one curve per scheme of :data:`PAPER_FIG1B_SCHEMES`
    (the chain, white and coherent action noise) and the best condition of
    :data:`PAPER_FIG1B_BEST_OF` (piecewise constant at its best n), each at its best step
    size (highest final mean reward). Right: every condition, the extra colored and OU
    noise rows included. Reads the ``scheme`` of each condition from the run's config;
    parameter-space processes are drawn solid, action-space ones dashed (the process's
    ``space`` in :data:`gexplore.processes.table.PROCESSES`; a scheme not registered in
    this process, dotted).
    """
    reward = results["reward"]
    curves = best_alpha_curves(reward, "condition", diverged_cells(results))
    labels = list(curves)
    conditions = config_of(results).get("pg", {}).get("conditions", [])
    scheme_of = {lab: (conditions[i]["scheme"] if i < len(conditions) else "") for i, lab in enumerate(labels)}
    finals = {lab: curves[lab][1][-1] for lab in labels}
    best_of = [lab for lab in labels if scheme_of[lab] == PAPER_FIG1B_BEST_OF]
    best = max(best_of, key=lambda lab: finals[lab]) if best_of else None
    paper = [lab for lab in labels if scheme_of[lab] in PAPER_FIG1B_SCHEMES or lab == best]
    palette = matplotlib.colormaps.get_cmap("tab10")  # qualitative: conditions are categories, not a scale
    colors = {lab: palette(i % 10) for i, lab in enumerate(labels)}
    n = reward.sizes["trial"]
    fig, axes = _subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, chosen, title in ((axes[0], paper, "paper's baselines (best n, best alpha)"),
                              (axes[1], labels, "all conditions (best alpha)")):
        for lab in chosen:
            alpha, mean, err = curves[lab]
            x = np.arange(1, len(mean) + 1)
            ax.errorbar(x, mean, yerr=_errors(err, n), color=colors[lab], ls=line_style(scheme_of[lab]), capsize=2, lw=1.5,
                        label=f"{lab} (alpha={alpha:g})")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("iteration")
        ax.legend(fontsize=6.5)
    axes[0].set_ylabel(metric_label("reward"))
    fig.suptitle(figure_title(results, "fig1b", f"exploration processes ({_error_note(n)})", scheme=False),
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def fig3a(results: xr.Dataset, path: Path) -> None:
    """Fig. 3a: REPS on pendulum balancing, average reward per iteration, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, figure="fig3a")


def fig3b(results: xr.Dataset, path: Path) -> None:
    """Fig. 3b: balancing with a half-step control delay, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, figure="fig3b")


def fig4a(results: xr.Dataset, path: Path) -> None:
    """Fig. 4a: REPS on the underpowered swing-up, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, figure="fig4a")


def fig4b(results: xr.Dataset, path: Path) -> None:
    """Fig. 4b: RMS of a_{t+1} - a_t of each iteration's rollouts on the swing-up, ± 2 SE."""
    learning_curves(results, path, metric="rms_action_diff", error_scale=2.0, figure="fig4b")


def landscape(results: xr.Dataset, path: Path) -> None:
    """Final and mean-over-iterations reward against beta (best alpha per beta, ± SE)."""
    reward = results["reward"]
    best = at_best_step_size(reward, reward, excluded=diverged_cells(results)).sortby("beta")  # (beta, trial, iteration)
    betas = best["beta"].values
    final, auc = best.isel(iteration=-1, drop=True), best.mean("iteration", skipna=False)
    final, final_se = final.mean("trial", skipna=False).values, se(final, "trial").values
    auc, auc_se = auc.mean("trial", skipna=False).values, se(auc, "trial").values
    fig, ax = _subplots(figsize=(6.5, 4))
    n = reward.sizes["trial"]
    ax.errorbar(betas, final, yerr=_errors(final_se, n), marker="o", ms=3, capsize=2, label="final iteration")
    ax.errorbar(betas, auc, yerr=_errors(auc_se, n), marker="s", ms=3, capsize=2, label="mean over iterations")
    ax.set_xlabel("coherence beta")
    ax.set_ylabel(f"{metric_label('reward')} (best step size per beta)")
    ax.set_title(f"{run_label(results)}\nreward over beta ({_error_note(n)})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def learned_beta(results: xr.Dataset, path: Path) -> None:
    """``learned_beta`` over iterations (mean ± SE over trials), one panel per beta step
    size, one colour per initial beta, each at the alpha with the highest final mean
    reward for that (initial beta, beta step size); per-parameter coherences are drawn
    as one line style per parameter."""
    lb, reward = results["learned_beta"], results["reward"]
    diverged = diverged_cells(results)
    betas = lb.coords["beta"]
    # REPS's fitted beta (reps.fit_beta) has no beta step size and no alpha: one panel
    rates = lb.coords["beta_alpha"].values if "beta_alpha" in lb.dims else [None]
    colors = _beta_colors(list(betas))
    styles = ("-", "--", ":", "-.")
    fig, axes = _subplots(1, len(rates), figsize=(4 * len(rates), 3.6), sharey=True, squeeze=False)
    for ax, rate in zip(axes[0], rates):
        at_rate = {} if rate is None else {"beta_alpha": float(rate)}
        for beta in betas:
            cell = reward.sel(beta=float(beta), **at_rate)
            skip = None if diverged is None else diverged.sel(beta=float(beta), **at_rate)
            best = best_cell(cell, ("alpha",), skip) if "alpha" in cell.dims else {}
            v = lb.sel(beta=float(beta), **at_rate, **best).values  # (trial, iteration, [d])
            v = v if v.ndim == 3 else v[..., None]
            x = np.arange(1, v.shape[1] + 1)
            for i in range(v.shape[2]):
                mean = v[..., i].mean(axis=0)
                se = v[..., i].std(axis=0, ddof=1) / np.sqrt(v.shape[0]) if v.shape[0] > 1 else 0 * mean
                label = f"beta0={float(beta):g}" + (f" theta[{i}]" if v.shape[2] > 1 else "")
                ax.plot(x, mean, styles[i % len(styles)], color=colors[float(beta)], label=label, lw=1.5)
                ax.fill_between(x, mean - se, mean + se, color=colors[float(beta)], alpha=0.2, lw=0)
        ax.set_title("beta fitted by the ML step" if rate is None else f"beta step size {float(rate):g}")
        ax.set_xlabel("iteration")
    axes[0][0].set_ylabel("learned beta (mean ± SE over trials)")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


FIGURES: dict[str, Callable[[xr.Dataset, Path], None]] = {
    "landscape": landscape,
    "learned_beta": learned_beta,
    "fig3a": fig3a,
    "fig3b": fig3b,
    "fig4a": fig4a,
    "fig4b": fig4b,
    "fig1a": fig1a,
    "fig1b": fig1b,
    "fig2a": fig2a,
    "fig2b": fig2b,
}


def draw(results: xr.Dataset, names, directory: Path) -> list[Path]:
    """Draws the named figures into ``directory``; returns the written paths."""
    paths = []
    for name in names:
        path = Path(directory) / f"{name}.png"
        FIGURES[name](results, path)
        paths.append(path)
    return paths


# ------------------------------------------------------------------ tactile hand (Sec. 3.7)


def fig6(results: xr.Dataset, path: Path) -> None:
    """Fig. 6: REPS on the tactile hand, average reward per iteration per beta, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, figure="fig6")


_HAND_VIEW = {"lookat": (0.0, 0.0, 0.16), "distance": 0.32, "azimuth": 90.0, "elevation": -10.0}


def _hand_grip_data():
    """(mj model, [(grip name, MjData forwarded at the recorded settled qpos)])."""
    import mujoco


    model = mujoco.MjModel.from_xml_path(grips_lib.XML_PATH)
    gs = grips_lib.load_grips()
    out = []
    for name, qpos in zip(gs.names, gs.qpos):
        data = mujoco.MjData(model)
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        out.append((name, data))
    return model, out


def _fig5_panels(images, names, path: Path, title: str) -> None:
    fig, axes = _subplots(1, len(images), figsize=(3.2 * len(images), 3.4))
    for ax, img, name in zip(np.atleast_1d(axes), images, names):
        img(ax) if callable(img) else ax.imshow(img)
        ax.set_title(name.replace("_", " "), fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def fig5_rendered(path: Path, width: int = 360, height: int = 360) -> None:
    """Fig. 5 by ``mujoco.Renderer`` (needs a GL backend: MUJOCO_GL=egl or osmesa set
    before mujoco is imported; :func:`fig5` runs this in a subprocess)."""
    import mujoco

    model, grips = _hand_grip_data()
    camera = mujoco.MjvCamera()
    camera.lookat[:] = _HAND_VIEW["lookat"]
    camera.distance = _HAND_VIEW["distance"]
    camera.azimuth = _HAND_VIEW["azimuth"]
    camera.elevation = _HAND_VIEW["elevation"]
    renderer = mujoco.Renderer(model, height, width)
    images = []
    for _, data in grips:
        renderer.update_scene(data, camera)
        images.append(renderer.render().copy())
    renderer.close()
    _fig5_panels(images, [n for n, _ in grips], path, "Fig. 5: the three grips (MuJoCo render)")


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (monotone chain) of (n, 2) points, counter-clockwise."""
    pts = sorted(map(tuple, np.round(points, 12)))
    if len(pts) <= 2:
        return np.asarray(pts)
    cross = lambda o, a, b: (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.asarray(lower[:-1] + upper[:-1])


def _draw_hand(ax, model, data) -> None:
    """Side view (x right, z up, seen from -y) of the geoms: spheres, capsules, boxes."""
    import mujoco

    order = np.argsort(-data.geom_xpos[:, 1])  # far (large y) first
    for g in order:
        kind, size = model.geom_type[g], model.geom_size[g]
        pos, rot = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)
        rgba = tuple(model.geom_rgba[g])
        if rgba[3] == 0:
            continue
        xz = lambda p: np.array([p[0], p[2]])
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            ax.add_patch(Circle(xz(pos), size[0], fc=rgba, ec="k", lw=0.4))
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            r, half = size[0], size[1]
            ends = [pos - half * rot[:, 2], pos + half * rot[:, 2]]
            circles = [xz(e) + r * np.array([np.cos(t), np.sin(t)])
                       for e in ends for t in np.linspace(0, 2 * np.pi, 24, endpoint=False)]
            ax.add_patch(Polygon(_hull(np.asarray(circles)), fc=rgba, ec="k", lw=0.4))
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            corners = [pos + rot @ (size * (2 * np.array(s) - 1)) for s in np.ndindex(2, 2, 2)]
            ax.add_patch(Polygon(_hull(np.asarray([xz(c) for c in corners])), fc=rgba, ec="k", lw=0.4))
    ax.set_aspect("equal")
    ax.set_xlim(-0.12, 0.12)
    ax.set_ylim(0.08, 0.23)


def fig5_drawing(path: Path) -> None:
    """Fig. 5 without GL: the geoms drawn from their poses with matplotlib (side view)."""
    model, grips = _hand_grip_data()
    panels = [lambda ax, d=data: _draw_hand(ax, model, d) for _, data in grips]
    _fig5_panels(panels, [n for n, _ in grips], path, "Fig. 5: the three grips (side view, drawn)")


def fig5(results: xr.Dataset, path: Path) -> None:
    """Fig. 5: the hand holding the block in each of the three grips (grips.json qpos).

    Renders with ``mujoco.Renderer`` in a subprocess (MUJOCO_GL=egl, then osmesa; a
    subprocess because the GL backend is fixed when mujoco is imported, and so that a
    broken GL stack cannot take the sweep down); without a working backend it draws
    the geoms with matplotlib instead. ``results`` is not used.
    """
    import os
    import subprocess
    import sys

    del results
    root = Path(__file__).resolve().parent.parent
    code = "import sys; from gexplore.records.plots import fig5_rendered; fig5_rendered(sys.argv[1])"
    for backend in ("egl", "osmesa"):
        env = dict(os.environ, MUJOCO_GL=backend, PYTHONPATH=os.pathsep.join(
            [str(root)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
        if backend == "osmesa":
            env["PYOPENGL_PLATFORM"] = "osmesa"
        try:
            proc = subprocess.run([sys.executable, "-c", code, str(path)], env=env, capture_output=True,
                                  timeout=120)
        except (OSError, subprocess.TimeoutExpired):
            continue
        if proc.returncode == 0 and Path(path).exists():
            return
    fig5_drawing(path)


FIGURES["fig6"] = fig6
FIGURES["fig5"] = fig5
