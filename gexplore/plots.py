"""The paper's figures, drawn from a :class:`~gexplore.results.Results` (matplotlib, Agg).

Each figure function takes ``(results, path)`` and writes one PNG; ``FIGURES`` maps
the names used in configs (``figures = [...]``) to them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gexplore.results import Results, best_alpha_curves  # noqa: E402


def _beta_colors(betas):
    cmap = plt.get_cmap("viridis")
    n = max(len(betas) - 1, 1)
    key = lambda b: float(b) if not isinstance(b, str) else b
    return {key(b): cmap(i / n) for i, b in enumerate(betas)}


def learning_curves(
    results: Results, path: Path, *, metric: str = "reward", ylabel: str = "average reward",
    title: str = "", error_scale: float = 1.0, xlabel: str = "iteration", dim: str = "beta",
) -> None:
    """Mean over trials of ``metric`` per iteration, best alpha per ``dim``, ± error_scale SE."""
    arr = results[metric]
    curves = best_alpha_curves(arr, dim)
    colors = _beta_colors(list(curves))
    fig, ax = plt.subplots(figsize=(6, 4))
    for beta, (alpha, mean, se) in curves.items():
        x = np.arange(1, len(mean) + 1)
        name = f"beta={beta:g}" if isinstance(beta, float) else str(beta)
        label = name + (f" (alpha={alpha:g})" if alpha is not None else "")
        ax.errorbar(x, mean, yerr=error_scale * se, color=colors[beta], label=label, capsize=2, lw=1.5)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    n = arr.values.shape[arr.axis("trial")]
    scale = "" if error_scale == 1 else f"{error_scale:g} x "
    ax.set_title(title or f"{results.config.get('experiment', '')}: error bars {scale}SE over {n} trials")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig1a(results: Results, path: Path) -> None:
    """Fig. 1a: average reward per iteration, best step size per beta, ± SE."""
    learning_curves(results, path, title="Fig. 1a: generalized PG on the point mass (± SE)")


def fig2a(results: Results, path: Path) -> None:
    """Fig. 2a: example trajectories of x under the initial policy, one panel per beta."""
    ex = results["x_examples"]  # (beta, path, step)
    betas = ex.coords["beta"]
    fig, axes = plt.subplots(1, len(betas), figsize=(3.2 * len(betas), 3), sharey=True, squeeze=False)
    for ax, beta in zip(axes[0], betas):
        paths = ex.sel(beta=float(beta)).values
        for p in paths:
            ax.plot(np.arange(len(p)), p, lw=1)
        ax.set_title(f"beta={float(beta):g}")
        ax.set_xlabel("time step")
    axes[0][0].set_ylabel("position x")
    fig.suptitle("Fig. 2a: trajectories under the initial policy")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig2b(results: Results, path: Path) -> None:
    """Fig. 2b: standard deviation of x over time under the initial policy, ± SE over trials."""
    std = results["x_std_initial"]  # (beta, trial, step)
    colors = _beta_colors(std.coords["beta"])
    fig, ax = plt.subplots(figsize=(6, 4))
    for beta in std.coords["beta"]:
        per = std.sel(beta=float(beta))
        mean, se = per.mean("trial").values, per.se("trial").values
        ax.errorbar(np.arange(len(mean)), mean, yerr=se, color=colors[float(beta)], label=f"beta={float(beta):g}",
                    capsize=1.5, lw=1.2, errorevery=5)
    ax.set_xlabel("time step")
    ax.set_ylabel("std of position x")
    ax.set_title("Fig. 2b: spread of x under the initial policy (± SE)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig1b(results: Results, path: Path) -> None:
    """Fig. 1b: the proposed method against the exploration baselines, ± SE.

    Left: the paper's comparison, one curve per scheme (the chain, white and coherent
    action noise, and piecewise constant at its best n), each at its best step size
    (highest final mean reward). Right: every condition, the extra colored and OU
    noise rows included. Reads the ``scheme`` of each condition from the run's config.
    """
    reward = results["reward"]
    curves = best_alpha_curves(reward, "condition")
    labels = list(curves)
    conditions = results.config.get("pg", {}).get("conditions", [])
    scheme_of = {lab: (conditions[i]["scheme"] if i < len(conditions) else "") for i, lab in enumerate(labels)}
    finals = {lab: curves[lab][1][-1] for lab in labels}
    piecewise = [lab for lab in labels if scheme_of[lab] == "piecewise"]
    best_piecewise = max(piecewise, key=lambda lab: finals[lab]) if piecewise else None
    paper = [lab for lab in labels if scheme_of[lab] in ("chain", "white", "coherent") or lab == best_piecewise]
    palette = plt.get_cmap("tab10")  # qualitative: conditions are categories, not a scale
    colors = {lab: palette(i % 10) for i, lab in enumerate(labels)}
    n = reward.values.shape[reward.axis("trial")]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, chosen, title in ((axes[0], paper, "paper's baselines (best n, best alpha)"),
                              (axes[1], labels, "all conditions (best alpha)")):
        for lab in chosen:
            alpha, mean, se = curves[lab]
            x = np.arange(1, len(mean) + 1)
            style = "-" if scheme_of[lab] in ("chain", "piecewise") else "--"
            ax.errorbar(x, mean, yerr=se, color=colors[lab], ls=style, capsize=2, lw=1.5,
                        label=f"{lab} (alpha={alpha:g})")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("iteration")
        ax.legend(fontsize=6.5)
    axes[0].set_ylabel("average reward")
    fig.suptitle(f"Fig. 1b: exploration baselines on the point mass (± SE over {n} trials)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig3a(results: Results, path: Path) -> None:
    """Fig. 3a: REPS on pendulum balancing, average reward per iteration, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, title="Fig. 3a: REPS, pendulum balancing (± 2 SE)")


def fig3b(results: Results, path: Path) -> None:
    """Fig. 3b: balancing with a half-step control delay, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, title="Fig. 3b: REPS, balancing with delay (± 2 SE)")


def fig4a(results: Results, path: Path) -> None:
    """Fig. 4a: REPS on the underpowered swing-up, ± 2 SE."""
    learning_curves(results, path, error_scale=2.0, title="Fig. 4a: REPS, pendulum swing-up (± 2 SE)")


def fig4b(results: Results, path: Path) -> None:
    """Fig. 4b: RMS of a_{t+1} - a_t of each iteration's rollouts on the swing-up, ± 2 SE."""
    learning_curves(results, path, metric="rms_action_diff", ylabel="RMS of a(t+1) - a(t)", error_scale=2.0,
                    title="Fig. 4b: action differences, swing-up (± 2 SE)")


def landscape(results: Results, path: Path) -> None:
    """Final and mean-over-iterations reward against beta (best alpha per beta, ± SE)."""
    curves = best_alpha_curves(results["reward"])
    reward = results["reward"]
    betas = np.asarray(sorted(curves))
    final, final_se, auc, auc_se = [], [], [], []
    for beta in betas:
        alpha, _, _ = curves[float(beta)]
        per = reward.sel(beta=float(beta))
        if alpha is not None:
            per = per.sel(alpha=alpha)
        v = per.values  # (trial, iteration)
        n = v.shape[0]
        final.append(v[:, -1].mean())
        final_se.append(v[:, -1].std(ddof=1) / np.sqrt(n) if n > 1 else 0.0)
        auc.append(v.mean(axis=1).mean())
        auc_se.append(v.mean(axis=1).std(ddof=1) / np.sqrt(n) if n > 1 else 0.0)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.errorbar(betas, final, yerr=final_se, marker="o", ms=3, capsize=2, label="final iteration")
    ax.errorbar(betas, auc, yerr=auc_se, marker="s", ms=3, capsize=2, label="mean over iterations")
    ax.set_xlabel("coherence beta")
    ax.set_ylabel("average reward (best step size per beta)")
    n = reward.values.shape[reward.axis("trial")]
    ax.set_title(f"Reward landscape over beta (± SE over {n} trials)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


FIGURES: dict[str, Callable[[Results, Path], None]] = {
    "landscape": landscape,
    "fig3a": fig3a,
    "fig3b": fig3b,
    "fig4a": fig4a,
    "fig4b": fig4b,
    "fig1a": fig1a,
    "fig1b": fig1b,
    "fig2a": fig2a,
    "fig2b": fig2b,
}


def draw(results: Results, names, directory: Path) -> list[Path]:
    """Draws the named figures into ``directory``; returns the written paths."""
    paths = []
    for name in names:
        path = Path(directory) / f"{name}.png"
        FIGURES[name](results, path)
        paths.append(path)
    return paths
