"""Print the numbers a reproduction record quotes, from a finished run folder.

    python -m gexplore.report runs/fig1a_linear_pg-...

For the leading grid axis (beta, or condition), at the best step size (highest final
mean reward): final reward, mean over iterations (learning speed: the area under the
curve divided by its length) and, per metric given with ``--metric``, its first and last
iteration; each as mean ± standard error over trials. With Fig. 2 data in the folder,
also the growth of the standard deviation of x under the initial policy (last step
minus first step). ``--compare OTHER_RUN`` adds, per beta, the differences to a second
run of the same grid with their z-scores (e.g. the two physics backends).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from gexplore.results import LabelledArray, load_results, standard_error


def _at(arr: LabelledArray, dim: str, i: int) -> LabelledArray:
    return LabelledArray(np.take(arr.values, i, axis=arr.axis(dim)), tuple(d for d in arr.dims if d != dim),
                         {k: v for k, v in arr.coords.items() if k != dim})


def best_rows(results, metrics=()) -> list[dict]:
    reward = results["reward"]
    lead = reward.dims[0]
    rows = []
    for i, label in enumerate(reward.coords[lead]):
        per = _at(reward, lead, i)
        extra = [_at(results[m], lead, i) for m in metrics]
        if "alpha" in per.dims:
            j = int(np.nanargmax(per.values[..., -1].mean(axis=-1)))
            alpha = float(per.coords["alpha"][j])
            per = _at(per, "alpha", j)
            extra = [_at(e, "alpha", j) for e in extra]
        else:
            alpha = None
        v = per.values  # (trial, iteration)
        auc = v.mean(axis=-1)
        row = {lead: label.item() if hasattr(label, "item") else label, "alpha": alpha,
               "final": float(v[:, -1].mean()), "final_se": float(standard_error(v[:, -1], 0)),
               "mean_over_iterations": float(auc.mean()), "mean_over_iterations_se": float(standard_error(auc, 0))}
        for name, e in zip(metrics, extra):
            for tag, col in (("first", 0), ("last", -1)):
                row[f"{name}_{tag}"] = float(e.values[:, col].mean())
                row[f"{name}_{tag}_se"] = float(standard_error(e.values[:, col], 0))
        rows.append(row)
    return rows


def spread_rows(results) -> list[dict]:
    if "x_std_initial" not in results:
        return []
    s = results["x_std_initial"]
    lead = s.dims[0]
    rows = []
    for i, label in enumerate(s.coords[lead]):
        v = np.take(s.values, i, axis=0)  # (trial, step)
        growth = v[:, -1] - v[:, 0]
        rows.append({lead: label.item() if hasattr(label, "item") else label,
                     "x_std_first": float(v[:, 0].mean()), "x_std_last": float(v[:, -1].mean()),
                     "x_std_last_se": float(standard_error(v[:, -1], 0)),
                     "growth": float(growth.mean()), "growth_se": float(standard_error(growth, 0))})
    return rows


def compare_rows(rows: list[dict], other: list[dict]) -> list[dict]:
    """Per leading coordinate, this run's final and mean-over-iterations minus the other's,
    with the z-score of each difference (difference / sqrt(se_a^2 + se_b^2))."""
    out = []
    for a, b in zip(rows, other):
        lead = next(iter(a))
        if a[lead] != b[lead]:
            raise ValueError(f"the runs' {lead} grids differ: {a[lead]} vs {b[lead]}")
        row = {lead: a[lead]}
        for key in ("final", "mean_over_iterations"):
            diff = a[key] - b[key]
            se = float(np.hypot(a[key + "_se"], b[key + "_se"]))
            row[key + "_diff"] = diff
            row[key + "_z"] = diff / se if se > 0 else float("nan")
        out.append(row)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m gexplore.report", description=__doc__.splitlines()[0])
    p.add_argument("run", help="a run folder (or its results.npz)")
    p.add_argument("--metric", action="append", default=[], help="also report this metric's first/last iteration")
    p.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    p.add_argument("--compare", metavar="RUN", help="also print the differences to another run of the same grid")
    args = p.parse_args(argv)
    results = load_results(args.run)
    rows, spread = best_rows(results, args.metric), spread_rows(results)
    diffs = compare_rows(rows, best_rows(load_results(args.compare))) if args.compare else []
    if args.json:
        for row in rows + spread + diffs:
            print(json.dumps(row))
        return 0
    for row in rows:
        lead = next(iter(row))
        alpha = f" alpha={row['alpha']:g}" if row["alpha"] is not None else ""
        line = (f"{lead}={row[lead]}{alpha}: final {row['final']:+.3f} ± {row['final_se']:.3f}, "
                f"mean over iterations {row['mean_over_iterations']:+.3f} ± {row['mean_over_iterations_se']:.3f}")
        for name in args.metric:
            line += (f", {name} first {row[name + '_first']:.3f} ± {row[name + '_first_se']:.3f}"
                     f" last {row[name + '_last']:.3f} ± {row[name + '_last_se']:.3f}")
        print(line)
    for row in spread:
        lead = next(iter(row))
        print(f"{lead}={row[lead]}: std of x under the initial policy {row['x_std_first']:.2f} -> "
              f"{row['x_std_last']:.2f} ± {row['x_std_last_se']:.2f} (growth {row['growth']:.2f} ± {row['growth_se']:.2f})")
    for row in diffs:
        lead = next(iter(row))
        print(f"{lead}={row[lead]}: minus {args.compare}: final {row['final_diff']:+.3f} (z {row['final_z']:+.2f}), "
              f"mean over iterations {row['mean_over_iterations_diff']:+.3f} (z {row['mean_over_iterations_z']:+.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
