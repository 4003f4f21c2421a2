"""Tables of the REPS safeguard study from its run folders (one row per run and beta).

    python -m benchmarks.sensitivity_table runs/sensitivity [--only fig3a]

For each run folder under the given one: per beta the final reward and the mean over
iterations (mean ± SE over trials), the fraction of updates with D at a bound, with an
unconverged dual, with a dual fallback and with an unconverged D fit, the mean of the
dual's constraint residual, and the first iteration at which D reaches a bound
(median over the trials that get there, with their count). Markdown on stdout.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gexplore.report import best_rows
from gexplore.records.results import format_se, load_results

EVENTS = ("health_d_at_bound", "health_dual_unconverged", "health_dual_fallback", "health_ml_unconverged")


def _per_beta(results, name, i):
    arr = results[name]
    return np.take(arr.values, i, axis=arr.dims.index("beta"))          # (trial, iteration)


def run_rows(folder: Path) -> list[str]:
    results = load_results(folder)
    rows = []
    for i, row in enumerate(best_rows(results)):
        cells = [folder.name, f"{row['beta']:g}", f"{row['final']:+.3f} ± {format_se(row['final_se'], '.3f')}",
                 f"{row['mean_over_iterations']:+.3f} ± {format_se(row['mean_over_iterations_se'], '.3f')}"]
        for name in EVENTS:
            cells.append(f"{np.mean(_per_beta(results, name, i) > 0):.2f}" if name in results.data_vars else "-")
        cells.append(f"{np.nanmean(_per_beta(results, 'dual_residual', i)):.3f}"
                     if "dual_residual" in results.data_vars else "-")
        if "health_d_at_bound" in results.data_vars:
            hit = _per_beta(results, "health_d_at_bound", i) > 0
            first = [int(np.argmax(h)) + 1 for h in hit if h.any()]
            cells.append(f"{np.median(first):.0f} ({len(first)}/{hit.shape[0]})" if first else f"- (0/{hit.shape[0]})")
        else:
            cells.append("-")
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.sensitivity_table", description=__doc__.splitlines()[0])
    p.add_argument("folder")
    p.add_argument("--only", default="", help="only run folders whose name starts with this")
    args = p.parse_args(argv)
    print("| run | beta | final | mean over iterations | D at bound | dual unconverged | dual fallback "
          "| D fit unconverged | residual | D reaches bound at |")
    print("| --- " * 10 + "|")
    for folder in sorted(Path(args.folder).iterdir()):
        if folder.is_dir() and folder.name.startswith(args.only) and (folder / "summary.json").exists():
            print("\n".join(run_rows(folder)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
