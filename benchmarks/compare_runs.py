"""The largest difference between two run folders of the same config, e.g. before and
after a change that must not change results.

    python -m benchmarks.compare_runs RUN_A RUN_B

Prints the largest absolute difference over every number of the two ``summary.json``
files (timings, throughput and device entries left out: they differ from run to run),
any non-numeric entry that differs, and the largest absolute difference over every
metric array of the two ``results.nc`` (NaN in both counts as equal). Exit status 0
when both are 0 and nothing else differs, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from gexplore.records.results import load_results

# summary.json entries that measure the run rather than its results
RUN_ENTRIES = ("wall_s", "compile_s", "run_s", "analysis_s", "env_steps_per_s", "device", "devices")


def leaves(x, path: str = ""):
    """(dotted path, value) of every scalar in a JSON value."""
    if isinstance(x, dict):
        for k, v in x.items():
            yield from leaves(v, f"{path}.{k}" if path else k)
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from leaves(v, f"{path}[{i}]")
    else:
        yield path, x


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def compare_summaries(a: dict, b: dict) -> tuple[int, float, str | None, list]:
    """(numbers compared, largest abs difference, where, [(path, a, b)] of other differences)."""
    la, lb = dict(leaves(a)), dict(leaves(b))
    count, worst, where, other = 0, 0.0, None, []
    for key in sorted(set(la) | set(lb)):
        if key.split(".")[0].split("[")[0] in RUN_ENTRIES:
            continue
        va, vb = la.get(key, "(missing)"), lb.get(key, "(missing)")
        if _number(va) and _number(vb):
            count += 1
            if math.isnan(va) and math.isnan(vb):
                continue
            d = abs(va - vb)
            if d > worst or (math.isnan(d) and not math.isnan(worst)):
                worst, where = d, key
        elif va != vb:
            other.append((key, va, vb))
    return count, worst, where, other


def compare_results(a, b) -> tuple[int, float, list[str]]:
    """(arrays compared, largest abs difference, names in only one of them)."""
    names = sorted(set(a.data_vars) | set(b.data_vars))
    only = [n for n in names if n not in a.data_vars or n not in b.data_vars]
    worst = 0.0
    for name in names:
        if name in only:
            continue
        x, y = np.asarray(a[name].values, float), np.asarray(b[name].values, float)
        if x.shape != y.shape:
            only.append(f"{name} (shapes {x.shape} and {y.shape})")
            continue
        d = np.where(np.isnan(x) & np.isnan(y), 0.0, np.abs(x - y))
        if d.size:
            worst = max(worst, float(np.max(d)))
    return len(names) - len(only), worst, only


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_a", type=Path)
    p.add_argument("run_b", type=Path)
    args = p.parse_args(argv)
    sa, sb = (json.loads((r / "summary.json").read_text()) for r in (args.run_a, args.run_b))
    count, worst, where, other = compare_summaries(sa, sb)
    print(f"summary.json: {count} numbers, largest abs difference {worst:.3g}" + (f" at {where}" if where else ""))
    for key, va, vb in other:
        print(f"  differs: {key}: {str(va)[:80]} | {str(vb)[:80]}")
    arrays, big, only = compare_results(load_results(args.run_a), load_results(args.run_b))
    print(f"results.nc: {arrays} arrays, largest abs difference {big:.3g}")
    for name in only:
        print(f"  in one run only: {name}")
    return 0 if worst == 0 and big == 0 and not other and not only else 1


if __name__ == "__main__":
    sys.exit(main())
