"""Print the numbers a reproduction record quotes, from a finished run folder.

    python -m gexplore.report runs/fig1a_linear_pg-...

For the leading grid axis (beta, or condition), at the best step size (highest final
mean reward): final reward, mean over iterations (learning speed: the area under the
curve divided by its length) and, per metric given with ``--metric``, its first and last
iteration; each as mean ± standard error over trials. With Fig. 2 data in the folder,
also the growth of the standard deviation of x under the initial policy (last step
minus first step). ``--compare OTHER_RUN`` adds, per beta, the differences to a second
run of the same grid (e.g. the two physics backends), each at its run's best step size,
with standard errors and z-scores. Two runs with the same seed and number of trials draw
the same random numbers in trial k (keys, features, initial states), so the difference
is taken trial by trial (``pairing: "paired"``: mean and standard error over trials of
run minus other run); otherwise the two runs' standard errors are combined
(``pairing: "unpaired"``, with ``pairing_reason``). ``--pairs`` adds, within the run,
every coordinate minus the one with the highest mean over iterations (or the one given
with ``--reference``), trial by trial (trial k of every cell of a run draws the same keys). ``--draw FIGURE`` (any of
:data:`gexplore.records.plots.FIGURES`, repeatable) draws that figure of the finished run into
its folder, e.g. ``learned_beta`` for a run whose config did not list it. A grid with
further axes besides the leading one and the step sizes (``reps.dual_ridge`` or
``reps.epsilon`` given several values) is reported one value at a time:
``--select dual_ridge=1e-3`` (repeatable; the same selection applies to ``--compare``'s run).
``--trials`` prints every trial's final reward beside its best over iterations, sorted by
the final: trials that learned and then lost it. ``--curve K`` prints the learning curve:
the reward (and each ``--metric``) at iterations 0, K, 2K, ... and the last, mean ± SE
over trials.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gexplore.records import plots
from gexplore.records.results import STEP_SIZE_DIMS, best_cell, config_of, diverged_cells, format_se, load_results, provenance_of, se_value


def further_axes(results) -> list[str]:
    """The reward's grid axes besides the leading one, the step sizes, trial and iteration."""
    reward = results["reward"]
    return [d for d in reward.dims[1:] if d not in STEP_SIZE_DIMS + ("trial", "iteration")]


def matching(values, text: str) -> list[int]:
    """Indices of the coordinates ``values`` that ``text`` names: numbers equal to float32
    rounding (rtol 1e-6), labels equal as text."""
    try:
        number = float(text)
    except ValueError:
        number = None
    out = []
    for i, v in enumerate(np.asarray(values).tolist()):
        numeric = isinstance(v, (int, float)) and not isinstance(v, bool)
        if (numeric and number is not None and np.isclose(v, number, rtol=1e-6, atol=0.0)) or str(v) == text:
            out.append(i)
    return out


def select(results, choices: list[str]):
    """``results`` at one value of each further grid axis, from ``["dual_ridge=1e-3", ...]``
    (numbers matched to float32 rounding). Raises ValueError naming the axis and its values
    for an unknown axis, a value not on it, or a further axis left unselected."""
    for choice in choices:
        dim, sep, text = choice.partition("=")
        axes = further_axes(results)
        if not sep or dim not in axes:
            raise ValueError(f"--select {choice!r}: give AXIS=VALUE with AXIS one of {axes}")
        hits = matching(results[dim].values, text)
        if len(hits) != 1:
            raise ValueError(f"--select {choice!r}: {dim} has the values {results[dim].values.tolist()}")
        results = results.isel({dim: hits[0]})
    left = further_axes(results)
    if left:
        raise ValueError(f"the grid has further axes {left}; report one value at a time with "
                         + " ".join(f"--select {d}=V ({d} in {results[d].values.tolist()})" for d in left))
    return results


def best_cells(results, metrics=()) -> list[tuple]:
    """Per coordinate of the leading grid axis: (coordinate, best alpha or None, reward
    (trial, iteration), [metric (trial, iteration) per ``metrics``]) at the step size
    with the highest final mean reward, jointly with any further grid axis such as
    ``beta_alpha`` (:func:`gexplore.records.results.best_cell`), never at a cell that
    diverged (:func:`gexplore.records.results.diverged_cells`, the run's own factor)."""
    reward = results["reward"]
    lead = reward.dims[0]
    diverged = diverged_cells(results)
    cells = []
    for i, label in enumerate(reward[lead].values):
        per = reward.isel({lead: i})
        extra = [results[m].isel({lead: i}) for m in metrics]
        skip = diverged.isel({lead: i}) if diverged is not None and lead in diverged.dims else diverged
        best = best_cell(per, excluded=skip)
        alpha = best.get("alpha")
        if best:
            per = per.sel(best)
            extra = [e.sel({d: v for d, v in best.items() if d in e.dims}) for e in extra]
        cells.append((label.item() if hasattr(label, "item") else label, alpha,
                      per.transpose("trial", "iteration").values,
                      [e.transpose("trial", "iteration", ...).values for e in extra]))
    return cells


def best_rows(results, metrics=()) -> list[dict]:
    lead = results["reward"].dims[0]
    rows = []
    for label, alpha, v, extra in best_cells(results, metrics):  # v: (trial, iteration)
        auc = v.mean(axis=-1)
        row = {lead: label, "alpha": alpha,
               "final": float(v[:, -1].mean()), "final_se": se_value(v[:, -1]),
               "mean_over_iterations": float(auc.mean()), "mean_over_iterations_se": se_value(auc)}
        for name, e in zip(metrics, extra):
            for tag, col in (("first", 0), ("last", -1)):
                row[f"{name}_{tag}"] = float(e[:, col].mean())
                row[f"{name}_{tag}_se"] = se_value(e[:, col])
        rows.append(row)
    return rows


def trial_rows(results) -> list[dict]:
    """Per coordinate of the leading grid axis, at its best step size (:func:`best_cells`):
    every trial's final reward and its best reward over iterations with the iteration
    (counted from 1) where it was reached, trials sorted by final reward. A trial whose
    final lies far below its best learned and then lost it, which a mean over trials
    does not show."""
    lead = results["reward"].dims[0]
    rows = []
    for label, alpha, v, _ in best_cells(results):  # v: (trial, iteration)
        order = np.argsort(v[:, -1], kind="stable")
        rows.append({lead: label, "alpha": alpha, "trial": [int(t) for t in order],
                     "trial_final": [float(v[t, -1]) for t in order],
                     "trial_best": [float(v[t].max()) for t in order],
                     "trial_best_iteration": [int(v[t].argmax()) + 1 for t in order]})
    return rows


def curve_rows(results, every: int, metrics=()) -> list[dict]:
    """Per coordinate of the leading grid axis, at its best step size (:func:`best_cells`):
    the learning curve, mean and standard error over trials of the reward and of each of
    ``metrics`` at iterations 0, ``every``, 2 ``every``, ... and the last (counted from 0,
    the iteration before any update). Raises ValueError for ``every`` below 1."""
    if every < 1:
        raise ValueError(f"--curve: EVERY is a number of iterations >= 1, got {every}")
    lead = results["reward"].dims[0]
    rows = []
    for label, alpha, v, extra in best_cells(results, metrics):  # v: (trial, iteration)
        n = v.shape[-1]
        its = sorted(set(range(0, n, every)) | {n - 1})
        row = {lead: label, "alpha": alpha, "curve_iterations": its}
        for name, e in (("reward", v), *zip(metrics, extra)):
            row[f"{name}_curve"] = [float(e[:, i].mean()) for i in its]
            row[f"{name}_curve_se"] = [se_value(e[:, i]) for i in its]
        rows.append(row)
    return rows


def spread_rows(results) -> list[dict]:
    if "x_std_initial" not in results:
        return []
    s = results["x_std_initial"]
    lead = s.dims[0]
    rows = []
    for i, label in enumerate(s[lead].values):
        v = s.isel({lead: i}).transpose("trial", "step").values  # (trial, step)
        growth = v[:, -1] - v[:, 0]
        rows.append({lead: label.item() if hasattr(label, "item") else label,
                     "x_std_first": float(v[:, 0].mean()), "x_std_last": float(v[:, -1].mean()),
                     "x_std_last_se": se_value(v[:, -1]),
                     "growth": float(growth.mean()), "growth_se": se_value(growth)})
    return rows


def _z(diff: float, se: float | None) -> float | None:
    """diff / se; None where the SE is undefined (one trial); 0 for a zero difference
    of zero SE (identical runs), +-inf for a non-zero one."""
    if se is None or not np.isfinite(se) or not np.isfinite(diff):
        return None if se is None else float("nan")
    if se > 0:
        return diff / se
    return 0.0 if diff == 0 else float(np.copysign(np.inf, diff))


def _format_z(z: float | None) -> str:
    return "n/a" if z is None else f"{z:+.2f}"


def _combined_se(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else float(np.hypot(a, b))


def check_same_grid(results, other) -> None:
    """Raises ValueError unless both runs have the same leading grid axis and coordinates."""
    a, b = results["reward"], other["reward"]
    if a.dims[0] != b.dims[0]:
        raise ValueError(f"the runs' grids differ: leading axis {a.dims[0]} vs {b.dims[0]}")
    lead = a.dims[0]
    ca, cb = a[lead].values.tolist(), b[lead].values.tolist()
    if ca != cb:
        raise ValueError(f"the runs' {lead} grids differ: {ca} vs {cb}")


def _seed(results):
    seed = config_of(results).get("seed")
    return provenance_of(results).get("seeds", {}).get("seed") if seed is None else seed


def unpaired_reason(results, other) -> str | None:
    """Why trial k of one run cannot be paired with trial k of the other, or None.

    Trial k's key is fold_in(split(PRNGKey(seed))[0], k) (the provenance's ``seeds.trial_key``):
    runs with the same seed (the resolved config's, else the provenance's), the same
    trial key scheme and the same trials share keys, features and initial states per
    trial.
    """
    sa, sb = _seed(results), _seed(other)
    if sa is None or sb is None:
        return "a run does not record its seed"
    if sa != sb:
        return f"seeds differ: {sa} vs {sb}"
    ka = provenance_of(results).get("seeds", {}).get("trial_key")
    kb = provenance_of(other).get("seeds", {}).get("trial_key")
    if ka != kb:
        return f"trial keys are drawn differently: {ka} vs {kb}"
    na, nb = (r["reward"].sizes["trial"] for r in (results, other))
    if na != nb:
        return f"trial counts differ: {na} vs {nb}"
    return None


def compare_rows(rows: list[dict], other: list[dict], reason: str = "per-trial values not given") -> list[dict]:
    """Unpaired: per leading coordinate, this run's final and mean-over-iterations minus the
    other's, with the standard error sqrt(se_a^2 + se_b^2) of each difference and its z-score."""
    if len(rows) != len(other):
        raise ValueError(f"the runs' grids differ: {len(rows)} vs {len(other)} rows")
    out = []
    for a, b in zip(rows, other):
        lead = next(iter(a))
        if a[lead] != b[lead]:
            raise ValueError(f"the runs' {lead} grids differ: {a[lead]} vs {b[lead]}")
        row = {lead: a[lead], "alpha": a.get("alpha"), "other_alpha": b.get("alpha"),
               "pairing": "unpaired", "pairing_reason": reason}
        for key in ("final", "mean_over_iterations"):
            diff = a[key] - b[key]
            se = _combined_se(a[key + "_se"], b[key + "_se"])
            row[key + "_diff"] = diff
            row[key + "_diff_se"] = se
            row[key + "_z"] = _z(diff, se)
        out.append(row)
    return out


def _against(items, labels, lead, against):
    """The one item of ``items`` whose leading coordinate (``labels``, in order) matches
    ``against``; ValueError naming the coordinates where none or several do."""
    hits = matching(labels, against)
    if len(hits) != 1:
        raise ValueError(f"--against {against!r}: the other run's {lead} has the values {labels}")
    return items[hits[0]]


def paired_rows(results, other, against: str | None = None) -> list[dict]:
    """Paired: per leading coordinate, at each run's best step size, the mean and standard
    error over trials of (this run's trial k) minus (the other's trial k), for the final
    reward and the mean over iterations, with the z-score of each. With ``against`` (a
    coordinate of the other run, e.g. "1.0") every coordinate of this run is paired
    against that one cell of the other (a baseline of one cell, such as white noise)."""
    lead = results["reward"].dims[0]
    cells = best_cells(results)
    if against is None:
        check_same_grid(results, other)
        others = best_cells(other)
    else:
        baseline = best_cells(other)
        others = [_against(baseline, [c[0] for c in baseline], lead, against)] * len(cells)
    out = []
    for (label, alpha, va, _), (other_label, other_alpha, vb, _) in zip(cells, others):
        if va.shape[0] != vb.shape[0]:
            raise ValueError(f"paired comparison needs the same trials, got {va.shape[0]} vs {vb.shape[0]}")
        row = {lead: label, "alpha": alpha, "other_alpha": other_alpha, "pairing": "paired",
               "pairing_reason": None, "trials": int(va.shape[0])}
        if against is not None:
            row["other_" + lead] = other_label
        for key, da in (("final", va[:, -1] - vb[:, -1]), ("mean_over_iterations", va.mean(-1) - vb.mean(-1))):
            diff, se = float(da.mean()), se_value(da)
            row[key + "_diff"] = diff
            row[key + "_diff_se"] = se
            row[key + "_z"] = _z(diff, se)
        out.append(row)
    return out


def within_run_pairs(results, reference=None) -> list[dict]:
    """Per leading coordinate, at each one's best step size, the mean and standard error
    over trials of (its trial k) minus (trial k of the ``reference`` coordinate: the one
    given, e.g. "0.75", else the one with the highest mean over iterations), for the final
    reward and the mean over iterations, with z-scores; the reference's own row is all
    zeros. Raises ValueError for a reference not on the leading axis."""
    cells = best_cells(results)
    lead = results["reward"].dims[0]
    if reference is None:
        ref_label, _, ref, _ = max(cells, key=lambda c: float(c[2].mean()))
    else:
        hits = matching([c[0] for c in cells], reference)
        if len(hits) != 1:
            raise ValueError(f"--reference {reference!r}: {lead} has the values {[c[0] for c in cells]}")
        ref_label, _, ref, _ = cells[hits[0]]
    out = []
    for label, alpha, v, _ in cells:
        row = {lead: label, "alpha": alpha, "reference": ref_label, "pairing": "paired", "trials": int(v.shape[0])}
        for key, d in (("final", v[:, -1] - ref[:, -1]), ("mean_over_iterations", v.mean(-1) - ref.mean(-1))):
            diff, se = float(d.mean()), se_value(d)
            row[key + "_diff"], row[key + "_diff_se"], row[key + "_z"] = diff, se, _z(diff, se)
        out.append(row)
    return out


def compare_runs(results, other, against: str | None = None) -> list[dict]:
    """Differences of ``results`` minus ``other`` per leading coordinate: paired trial by
    trial where the runs share seed and trials (``unpaired_reason``), else unpaired.
    Without ``against`` the runs need the same grid (ValueError otherwise); with it,
    every coordinate is compared with the other run's coordinate ``against``."""
    if against is None:
        check_same_grid(results, other)
    reason = unpaired_reason(results, other)
    if reason is None:
        return paired_rows(results, other, against)
    rows, other_rows = best_rows(results), best_rows(other)
    if against is None:
        return compare_rows(rows, other_rows, reason)
    lead = results["reward"].dims[0]
    baseline = _against(other_rows, [r[lead] for r in other_rows], lead, against)
    out = compare_rows(rows, [{**baseline, lead: row[lead]} for row in rows], reason)
    return [{**row, "other_" + lead: baseline[lead]} for row in out]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m gexplore.report", description=__doc__.splitlines()[0])
    p.add_argument("run", help="a run folder (or its results.nc)")
    p.add_argument("--metric", action="append", default=[], help="also report this metric's first/last iteration")
    p.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    p.add_argument("--compare", metavar="RUN", help="also print the differences to another run of the same grid "
                   "(paired trial by trial when both runs share seed and trials)")
    p.add_argument("--against", metavar="VALUE", help="with --compare: pair every coordinate of this run against "
                   "the other run's coordinate VALUE (e.g. 1.0, a one-cell baseline such as white noise) instead of "
                   "coordinate by coordinate")
    p.add_argument("--pairs", action="store_true", help="also print, trial by trial, every beta (or condition) "
                   "minus the one with the highest mean over iterations")
    p.add_argument("--reference", metavar="VALUE", help="with --pairs: the coordinate every other is paired "
                   "against (default: the one with the highest mean over iterations)")
    p.add_argument("--select", action="append", default=[], metavar="AXIS=VALUE",
                   help="one value of a further grid axis (e.g. dual_ridge=1e-3), for this run and --compare's")
    p.add_argument("--trials", action="store_true", help="also print every trial's final and best reward "
                   "(with the iteration of the best) at each coordinate's best step size, sorted by final")
    p.add_argument("--curve", type=int, metavar="EVERY", help="also print the learning curve: the reward "
                   "and each --metric at every EVERY-th iteration and the last, mean ± SE over trials")
    p.add_argument("--draw", action="append", default=[], metavar="FIGURE",
                   help="also draw this figure (a name of gexplore.records.plots.FIGURES) into the run folder")
    args = p.parse_args(argv)
    results = load_results(args.run)
    if args.draw:
        unknown = sorted(set(args.draw) - set(plots.FIGURES))
        if unknown:
            p.error(f"--draw: unknown figure(s) {unknown}; one of {sorted(plots.FIGURES)}")
        folder = Path(args.run) if Path(args.run).is_dir() else Path(args.run).parent
        for path in plots.draw(results, args.draw, folder):
            print(f"wrote {path}")
    try:
        results = select(results, args.select)
    except ValueError as err:
        p.error(str(err))
    if args.against is not None and not args.compare:
        p.error("--against needs --compare")
    rows, spread = best_rows(results, args.metric), spread_rows(results)
    try:
        diffs = (compare_runs(results, select(load_results(args.compare), args.select), args.against)
                 if args.compare else [])
    except ValueError as err:
        p.error(f"--compare {args.compare}: {err}")
    if args.reference is not None and not args.pairs:
        p.error("--reference needs --pairs")
    try:
        pairs = within_run_pairs(results, args.reference) if args.pairs else []
    except ValueError as err:
        p.error(str(err))
    trials = trial_rows(results) if args.trials else []
    try:
        curves = curve_rows(results, args.curve, args.metric) if args.curve is not None else []
    except ValueError as err:
        p.error(str(err))
    if args.json:
        for row in rows + spread + diffs + pairs + trials + curves:
            print(json.dumps(row))
        return 0
    for row in rows:
        lead = next(iter(row))
        alpha = f" alpha={row['alpha']:g}" if row["alpha"] is not None else ""
        line = (f"{lead}={row[lead]}{alpha}: final {row['final']:+.3f} ± {format_se(row['final_se'], '.3f')}, "
                f"mean over iterations {row['mean_over_iterations']:+.3f} ± {format_se(row['mean_over_iterations_se'], '.3f')}")
        for name in args.metric:
            line += (f", {name} first {row[name + '_first']:.3f} ± {format_se(row[name + '_first_se'], '.3f')}"
                     f" last {row[name + '_last']:.3f} ± {format_se(row[name + '_last_se'], '.3f')}")
        print(line)
    for row in spread:
        lead = next(iter(row))
        print(f"{lead}={row[lead]}: std of {plots.observed_entry(results)} under the initial policy {row['x_std_first']:.2f} -> "
              f"{row['x_std_last']:.2f} ± {format_se(row['x_std_last_se'], '.2f')} (growth {row['growth']:.2f} ± {format_se(row['growth_se'], '.2f')})")
    for row in diffs:
        lead = next(iter(row))
        kind = (f"paired over {row['trials']} trials" if row["pairing"] == "paired"
                else f"unpaired: {row['pairing_reason']}")
        alphas = (f" alpha={row['alpha']:g} vs {row['other_alpha']:g}"
                  if row["alpha"] is not None and row["other_alpha"] is not None else "")
        target = f" at {lead}={row['other_' + lead]}" if "other_" + lead in row else ""
        print(f"{lead}={row[lead]}{alphas}: minus {args.compare}{target} ({kind}): "
              f"final {row['final_diff']:+.3f} ± {format_se(row['final_diff_se'], '.3f')} (z {_format_z(row['final_z'])}), "
              f"mean over iterations {row['mean_over_iterations_diff']:+.3f} ± {format_se(row['mean_over_iterations_diff_se'], '.3f')} "
              f"(z {_format_z(row['mean_over_iterations_z'])})")
    for row in pairs:
        lead = next(iter(row))
        print(f"{lead}={row[lead]}: minus {lead}={row['reference']} (paired over {row['trials']} trials): "
              f"final {row['final_diff']:+.3f} ± {format_se(row['final_diff_se'], '.3f')} (z {_format_z(row['final_z'])}), "
              f"mean over iterations {row['mean_over_iterations_diff']:+.3f} ± {format_se(row['mean_over_iterations_diff_se'], '.3f')} "
              f"(z {_format_z(row['mean_over_iterations_z'])})")
    for row in trials:
        lead = next(iter(row))
        cells = ", ".join(f"{f:+.3f} (best {b:+.3f} at {i})" for f, b, i in
                          zip(row["trial_final"], row["trial_best"], row["trial_best_iteration"]))
        print(f"{lead}={row[lead]}: trials by final reward: {cells}")
    for row in curves:
        lead = next(iter(row))
        alpha = f" alpha={row['alpha']:g}" if row["alpha"] is not None else ""
        its = " / ".join(str(i) for i in row["curve_iterations"])
        for name in ("reward", *args.metric):
            values = " / ".join(f"{m:.3f} ± {format_se(e, '.3f')}"
                                for m, e in zip(row[f"{name}_curve"], row[f"{name}_curve_se"]))
            print(f"{lead}={row[lead]}{alpha}: {name} at iteration {its}: {values}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
