"""Learned coherence against the fixed-beta landscape on one task (docs/BEYOND.md).

    python -m benchmarks.learned_beta_table runs/learned_scalar runs/landscape_full [MORE_FIXED ...] [--alpha A]

The first folder is a sweep with ``pg.learn_beta = true`` (axes beta, alpha, beta_alpha)
or ``reps.fit_beta = true`` (axis beta only: no step sizes), the others fixed-beta sweeps of the same task, seed and trials (the landscape, and
optionally the fixed betas equal to the initial values; their cells are pooled). Per
(initial beta, beta step size), at the alpha with the highest final mean reward: the
final reward and the mean over iterations (learning speed), each mean ± SE over
trials; the learned beta at the first and the last iteration (per parameter where
learned per parameter); and the difference in mean over iterations to the landscape's
best fixed beta (at its best alpha) and to the fixed beta equal to the initial value,
paired trial by trial (the same seed draws the same random numbers in trial k); only
where both runs have the same trials and iterations. With ``--alpha A`` every run is
read at the step size A instead of its best (learning speed compared at one alpha). First it prints each run's
objective (``pg.beta_objective``) and compute: run seconds (compile excluded, from
``summary.json``) per grid cell and iteration, the learned run's against the first
fixed run's.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from gexplore.records.results import best_cell, config_of, load_results


def _se(v: np.ndarray) -> float:
    return float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


FIXED_ALPHA: list[float] = []   # --alpha A: read every run at A


def _best_alpha(reward) -> dict:
    """{"alpha": the alpha of the highest final mean reward (or the ``--alpha`` given)}
    for an array with dims (alpha, trial, iteration); {} where it has no alpha (REPS)."""
    if "alpha" not in reward.dims:
        return {}
    return {"alpha": FIXED_ALPHA[0]} if FIXED_ALPHA else best_cell(reward, ("alpha",))


def _label(at: dict) -> str:
    return f"{at['alpha']:g}" if at else "-"


def landscape_cells(fixed) -> dict:
    """beta -> (alpha label, reward (trial, iteration)) at the best alpha per beta."""
    out = {}
    for beta in fixed["reward"].coords["beta"]:
        per = fixed["reward"].sel(beta=float(beta))
        at = _best_alpha(per)
        out[float(beta)] = (_label(at), per.sel(**at).values)
    return out


def cost_per_cell_iteration(folder: str) -> float | None:
    """Run seconds (compile excluded) per grid cell and iteration of a run folder, from
    its ``summary.json``; None where it has none."""
    path = Path(folder) / "summary.json"
    if not path.exists():
        return None
    summary = json.loads(path.read_text())
    iterations = config_of(load_results(folder)).get("iterations", 1)
    return summary["run_s"] / (summary["cells"] * iterations)


def main(learned_dir: str, *fixed_dirs: str) -> None:
    learned, cells = load_results(learned_dir), {}
    section = config_of(learned).get("pg", {})
    objective = section.get("beta_objective", "return") if section.get("learn_beta") else "-"
    ours, theirs = cost_per_cell_iteration(learned_dir), cost_per_cell_iteration(fixed_dirs[0])
    ratio = f"{ours / theirs:.1f}x" if ours and theirs else "-"
    print(f"objective {objective}; run seconds per cell and iteration: learned "
          f"{ours if ours is None else f'{ours:.2e}'}, fixed {theirs if theirs is None else f'{theirs:.2e}'} "
          f"({ratio})")
    for folder in fixed_dirs:
        cells.update(landscape_cells(load_results(folder)))
    best_beta = max(cells, key=lambda b: cells[b][1].mean())
    best_alpha, best = cells[best_beta]
    print(f"landscape best fixed beta (mean over iterations): beta={best_beta:g} alpha={best_alpha} "
          f"final {best[:, -1].mean():+.4f} ± {_se(best[:, -1]):.4f}  "
          f"mean {best.mean(1).mean():+.4f} ± {_se(best.mean(1)):.4f}")
    reward, lb = learned["reward"], learned["learned_beta"]
    print("beta0  beta_alpha alpha   final            mean over its     learned beta first -> last"
          "             mean - best fixed    mean - fixed beta0")
    rates = reward.coords["beta_alpha"].values if "beta_alpha" in reward.dims else [None]
    for beta0 in reward.coords["beta"]:
        for rate in rates:
            at_rate = {} if rate is None else {"beta_alpha": float(rate)}
            per = reward.sel(beta=float(beta0), **at_rate)
            at = _best_alpha(per)
            v = per.sel(**at).values
            b = lb.sel(beta=float(beta0), **at_rate, **at).values
            b = b if b.ndim == 3 else b[..., None]  # (trial, iteration, k)
            track = ", ".join(f"{b[:, 0, i].mean():.3f} -> {b[:, -1, i].mean():.3f}±{_se(b[:, -1, i]):.3f}"
                              for i in range(b.shape[2]))
            if v.shape != best.shape:  # another number of trials or iterations: nothing to pair
                text = same = "(other shape)"
            else:
                d_best = v.mean(1) - best.mean(1)
                text = f"{d_best.mean():+.4f} ± {_se(d_best):.4f}"
            if v.shape != best.shape:
                pass
            elif float(beta0) in cells:
                d_same = v.mean(1) - cells[float(beta0)][1].mean(1)
                same = f"{d_same.mean():+.4f} ± {_se(d_same):.4f}"
            else:
                same = "(not in landscape)"
            rate_label = "-" if rate is None else f"{float(rate):g}"
            print(f"{float(beta0):<6g} {rate_label:<10} {_label(at):<7} {v[:, -1].mean():+.4f} ± {_se(v[:, -1]):.4f}"
                  f"  {v.mean(1).mean():+.4f} ± {_se(v.mean(1)):.4f}  {track:<40} {text}   {same}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if "--alpha" in args:
        i = args.index("--alpha")
        FIXED_ALPHA.append(float(args[i + 1]))
        del args[i:i + 2]
    main(*args)
