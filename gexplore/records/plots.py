"""The paper's figures, drawn from a results :class:`xarray.Dataset` with matplotlib's
object-oriented API (``matplotlib.figure.Figure``; no pyplot, so no backend is chosen or
switched for the process).

Each figure function takes ``(results, path)`` and writes one PNG; ``FIGURES`` maps
the names used in configs (``figures = [...]``) to them.
"""

from __future__ import annotations

import itertools

from pathlib import Path
from typing import Callable

import matplotlib
import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from gexplore.envs.hand import grips as grips_lib
from gexplore.records.results import (STEP_SIZE_DIMS, at_best_step_size, best_alpha_curves, best_cell, config_of,
                                      diverged_cells, se)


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
    results: xr.Dataset, path: Path, *, metric: str = "reward", ylabel: str = "average reward",
    title: str = "", error_scale: float = 1.0, xlabel: str = "iteration", dim: str = "beta",
) -> None:
    """Mean over trials of ``metric`` per iteration, best alpha per ``dim`` (never a
    cell that diverged), ± error_scale SE.

    A grid axis other than ``dim`` and the step sizes (e.g. ``epsilon``, a traced field
    given several values) draws one line per value, in its own line style."""
    arr = results[metric]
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
            ax.errorbar(x, mean, yerr=error_scale * err, color=colors[beta], ls=styles[j % len(styles)], label=label,
                        capsize=2, lw=1.5)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    n = arr.sizes["trial"]
    scale = "" if error_scale == 1 else f"{error_scale:g} x "
    ax.set_title(title or f"{config_of(results).get('experiment', '')}: error bars {scale}SE over {n} trials")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def fig1a(results: xr.Dataset, path: Path) -> None:
    """Fig. 1a: average reward per iteration, best step size per beta, ± SE."""
    learning_curves(results, path, title="Fig. 1a: generalized PG on the point mass (± SE)")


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
    axes[0][0].set_ylabel("position x")
    fig.suptitle("Fig. 2a: trajectories under the initial policy")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def fig2b(results: xr.Dataset, path: Path) -> None:
    """Fig. 2b: standard deviation of x over time under the initial policy, ± SE over trials."""
    std = results["x_std_initial"]  # (beta, trial, step)
    colors = _beta_colors(std["beta"].values)
    fig, ax = _subplots(figsize=(6, 4))
    for beta in std["beta"].values:
        per = std.sel(beta=beta)
        mean, err = per.mean("trial", skipna=False).values, se(per, "trial").values
        ax.errorbar(np.arange(len(mean)), mean, yerr=err, color=colors[float(beta)], label=f"beta={float(beta):g}",
                    capsize=1.5, lw=1.2, errorevery=5)
    ax.set_xlabel("time step")
    ax.set_ylabel("std of position x")
    ax.set_title("Fig. 2b: spread of x under the initial policy (± SE)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def fig1b(results: xr.Dataset, path: Path) -> None:
    """Fig. 1b: the proposed method against the exploration baselines, ± SE.

    Left: the paper's comparison, one curve per scheme (the chain, white and coherent
    action noise, and piecewise constant at its best n), each at its best step size
    (highest final mean reward). Right: every condition, the extra colored and OU
    noise rows included. Reads the ``scheme`` of each condition from the run's config.
    """
    reward = results["reward"]
    curves = best_alpha_curves(reward, "condition", diverged_cells(results))
    labels = list(curves)
    conditions = config_of(results).get("pg", {}).get("conditions", [])
    scheme_of = {lab: (conditions[i]["scheme"] if i < len(conditions) else "") for i, lab in enumerate(labels)}
    finals = {lab: curves[lab][1][-1] for lab in labels}
    piecewise = [lab for lab in labels if scheme_of[lab] == "piecewise"]
    best_piecewise = max(piecewise, key=lambda lab: finals[lab]) if piecewise else None
    paper = [lab for lab in labels if scheme_of[lab] in ("chain", "white", "coherent") or lab == best_piecewise]
    palette = matplotlib.colormaps.get_cmap("tab10")  # qualitative: conditions are categories, not a scale
    colors = {lab: palette(i % 10) for i, lab in enumerate(labels)}
    n = reward.sizes["trial"]
    fig, axes = _subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, chosen, title in ((axes[0], paper, "paper's baselines (best n, best alpha)"),
                              (axes[1], labels, "all conditions (best alpha)")):
        for lab in chosen:
            alpha, mean, err = curves[lab]
            x = np.arange(1, len(mean) + 1)
            style = "-" if scheme_of[lab] in ("chain", "piecewise") else "--"
            ax.errorbar(x, mean, yerr=err, color=colors[lab], ls=style, capsize=2, lw=1.5,
                        label=f"{lab} (alpha={alpha:g})")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("iteration")
        ax.legend(fontsize=6.5)
    axes[0].set_ylabel("average reward")
    fig.suptitle(f"Fig. 1b: exploration baselines on the point mass (± SE over {n} trials)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def fig3a(results: xr.Dataset, path: Path) -> None:
    """Fig. 3a: REPS on pendulum balancing, average reward per iteration, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, title="Fig. 3a: REPS, pendulum balancing (± 2 SE)")


def fig3b(results: xr.Dataset, path: Path) -> None:
    """Fig. 3b: balancing with a half-step control delay, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, title="Fig. 3b: REPS, balancing with delay (± 2 SE)")


def fig4a(results: xr.Dataset, path: Path) -> None:
    """Fig. 4a: REPS on the underpowered swing-up, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, title="Fig. 4a: REPS, pendulum swing-up (± 2 SE)")


def fig4b(results: xr.Dataset, path: Path) -> None:
    """Fig. 4b: RMS of a_{t+1} - a_t of each iteration's rollouts on the swing-up, ± 2 SE."""
    learning_curves(results, path, metric="rms_action_diff", ylabel="RMS of a(t+1) - a(t)", error_scale=2.0,
                    title="Fig. 4b: action differences, swing-up (± 2 SE)")


def landscape(results: xr.Dataset, path: Path) -> None:
    """Final and mean-over-iterations reward against beta (best alpha per beta, ± SE)."""
    reward = results["reward"]
    best = at_best_step_size(reward, reward, excluded=diverged_cells(results)).sortby("beta")  # (beta, trial, iteration)
    betas = best["beta"].values
    final, auc = best.isel(iteration=-1, drop=True), best.mean("iteration", skipna=False)
    final, final_se = final.mean("trial", skipna=False).values, se(final, "trial").values
    auc, auc_se = auc.mean("trial", skipna=False).values, se(auc, "trial").values
    fig, ax = _subplots(figsize=(6.5, 4))
    ax.errorbar(betas, final, yerr=final_se, marker="o", ms=3, capsize=2, label="final iteration")
    ax.errorbar(betas, auc, yerr=auc_se, marker="s", ms=3, capsize=2, label="mean over iterations")
    ax.set_xlabel("coherence beta")
    ax.set_ylabel("average reward (best step size per beta)")
    n = reward.sizes["trial"]
    ax.set_title(f"Reward landscape over beta (± SE over {n} trials)")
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
    learning_curves(results, path, error_scale=2.0, title="Fig. 6: REPS, tactile hand grip switching (± 2 SE)")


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
