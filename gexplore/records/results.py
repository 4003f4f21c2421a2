"""Results of a sweep as an :class:`xarray.Dataset`, saved as netCDF, and its summary.

A results Dataset has one data variable per metric (``reward`` with dims (beta, alpha,
trial, iteration), ...) and a coordinate per grid axis; its attrs ``config`` and
``provenance`` hold the resolved config and the provenance as JSON strings
(:func:`config_of`, :func:`provenance_of`). On disk it is ``results.nc`` (netCDF4 through
h5netcdf), read by :func:`load_results`: nothing is unpickled. ``summary.csv`` holds the
per-condition statistics of ``summary.json``, one row per condition. Folders written
before the Dataset (``results.npz``) still load; :func:`convert_legacy_results` (or
``python -m gexplore.records.results FOLDER``) writes their ``results.nc``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
from pathlib import Path
from typing import Mapping

import numpy as np
import xarray as xr

RESULTS_FILE = "results.nc"
SUMMARY_CSV = "summary.csv"
LEGACY_RESULTS_FILE = "results.npz"
_LEGACY_META_KEY = "__meta__"
# a dim of a legacy array whose coordinates differ from the dim of that name elsewhere
# (x_examples holds the example betas, a subset of the grid's betas) gets its own name
LEGACY_DIM_RENAMES = {("x_examples", "beta"): "example_beta"}


# ---------------------------------------------------------------------- Dataset


def make_results(data_vars: Mapping[str, tuple], coords: Mapping[str, np.ndarray], config: dict,
                 provenance: dict) -> xr.Dataset:
    """The results Dataset: ``data_vars`` name -> (dims, values), ``coords`` dim -> values,
    ``config`` and ``provenance`` stored as JSON strings in the attrs."""
    ds = xr.Dataset({name: (tuple(dims), np.asarray(v)) for name, (dims, v) in data_vars.items()}, coords=coords)
    ds.attrs = {"config": json.dumps(config), "provenance": json.dumps(provenance)}
    return ds


def add_variables(results: xr.Dataset, arrays: Mapping[str, xr.DataArray]) -> xr.Dataset:
    """``results`` with ``arrays`` added; a dim they share with it must have the same
    coordinates (ValueError otherwise: give such an axis its own dim name)."""
    if not arrays:
        return results
    named = [a.rename(name) for name, a in arrays.items()]
    try:
        merged = xr.merge([results, *named], join="exact", combine_attrs="override", compat="no_conflicts")
    except ValueError as err:
        raise ValueError(f"cannot add {sorted(arrays)} to the results: {err}") from None
    merged.attrs = dict(results.attrs)
    return merged


def config_of(results: xr.Dataset) -> dict:
    """The resolved config a results Dataset was run with ({} if it records none)."""
    return json.loads(results.attrs.get("config", "{}"))


def provenance_of(results: xr.Dataset) -> dict:
    """The provenance (packages, device, git, seeds, ...) of a results Dataset."""
    return json.loads(results.attrs.get("provenance", "{}"))


def save_results(results: xr.Dataset, directory: str | Path) -> Path:
    """Writes ``directory/results.nc`` (netCDF4 via h5netcdf; atomically replaced)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / RESULTS_FILE
    tmp = directory / (RESULTS_FILE + ".tmp")
    results.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)
    return path


def load_results(path: str | Path) -> xr.Dataset:
    """The results Dataset of a run folder (or of its ``results.nc``), loaded into memory.

    A folder written before ``results.nc`` existed (``results.npz``, or that file given)
    is read too (:func:`read_legacy_results`), without unpickling anything.
    """
    path = Path(path)
    if path.is_dir():
        if (path / RESULTS_FILE).exists():
            path = path / RESULTS_FILE
        elif (path / LEGACY_RESULTS_FILE).exists():
            path = path / LEGACY_RESULTS_FILE
        else:
            raise FileNotFoundError(f"{path} holds no {RESULTS_FILE} (nor a {LEGACY_RESULTS_FILE} of an older run)")
    if path.suffix == ".npz":
        return read_legacy_results(path)
    return xr.load_dataset(path, engine="h5netcdf")


def read_legacy_results(path: str | Path) -> xr.Dataset:
    """The Dataset of a ``results.npz`` written before ``results.nc``: its arrays, their dims
    and coords (``LEGACY_DIM_RENAMES`` applied), config and provenance (no pickle)."""
    path = Path(path)
    with np.load(path, allow_pickle=False) as data:
        if _LEGACY_META_KEY not in data.files:
            raise ValueError(f"{path} is not a gexplore results file (no {_LEGACY_META_KEY} entry)")
        meta = json.loads(str(data[_LEGACY_META_KEY]))
        arrays = {}
        for name, info in meta["arrays"].items():
            dims = tuple(LEGACY_DIM_RENAMES.get((name, d), d) for d in info["dims"])
            coords = {LEGACY_DIM_RENAMES.get((name, d), d): np.asarray(v) for d, v in info["coords"].items()}
            arrays[name] = xr.DataArray(np.asarray(data[name]), dims=dims, coords=coords)
    results = make_results({}, {}, meta["config"], meta["provenance"])
    return add_variables(results, arrays)


def convert_legacy_results(folder: str | Path) -> Path:
    """Writes ``folder/results.nc`` from the ``results.npz`` of an older run (which stays)."""
    folder = Path(folder)
    return save_results(read_legacy_results(folder / LEGACY_RESULTS_FILE), folder)


# --------------------------------------------------------------------- statistics


def standard_error(values: np.ndarray, axis: int) -> np.ndarray:
    """std (ddof 1) / sqrt(n) over ``axis``; NaN propagates. Undefined for n = 1: NaN
    then (one trial says nothing of the spread), never 0."""
    values = np.asarray(values)
    n = values.shape[axis]
    if n < 2:
        return np.full(np.delete(values.shape, axis), np.nan)
    return np.std(values, axis=axis, ddof=1) / math.sqrt(n)


def se(arr: xr.DataArray, dim: str = "trial") -> xr.DataArray:
    """Standard error over ``dim`` (:func:`standard_error`), NaN kept; NaN for one entry."""
    if arr.sizes[dim] < 2:
        return xr.full_like(arr.isel({dim: 0}, drop=True), np.nan, dtype=float)
    return arr.std(dim, ddof=1, skipna=False) / math.sqrt(arr.sizes[dim])


def se_value(values: np.ndarray) -> float | None:
    """The standard error of the 1-d ``values`` as a summary records it: None (JSON
    ``null``, an empty cell of ``summary.csv``) where it is undefined, with fewer than
    two values; NaN where a value is not finite."""
    values = np.asarray(values).ravel()
    return None if values.size < 2 else float(standard_error(values, 0))


def format_se(value: float | None, spec: str = ".4f") -> str:
    """A standard error as the command lines print it: ``n/a`` where it is undefined
    (None: one trial)."""
    return "n/a" if value is None else format(value, spec)


def final_mean(reward: xr.DataArray) -> xr.DataArray:
    """Mean over trials of the last iteration, NaN kept: ``reward`` (..., trial, iteration) -> (...)."""
    return reward.isel(iteration=-1, drop=True).mean("trial", skipna=False)


# the grid axes that are step sizes: the best cell is chosen jointly over those present
STEP_SIZE_DIMS = ("alpha", "beta_alpha")


def best_step_size(reward: xr.DataArray, dims: tuple[str, ...] = STEP_SIZE_DIMS,
                   excluded: xr.DataArray | None = None) -> dict[str, xr.DataArray]:
    """The step sizes of highest final mean reward, chosen jointly over the axes ``dims``
    that ``reward`` has, per cell of its other grid axes. The one best-step-size rule of
    gexplore: summaries, reports, figures and benchmarks all use it.

    ``reward``: (..., trial, iteration). Returns {dim: coordinate} for each of ``dims``
    in ``reward`` (e.g. ``alpha`` and ``beta_alpha``), each an array over the remaining
    grid axes (e.g. (beta,); 0-d where none remain), so that
    ``reward.sel(best_step_size(reward))`` is (beta, trial, iteration). {} when
    ``reward`` has none of ``dims``.

    NaN rule: the final mean keeps NaN (a cell with a non-finite final reward in any
    trial has a non-finite mean) and a non-finite mean (NaN, inf or -inf) never wins;
    where every cell's mean is non-finite, the first cell is returned. Ties go to the
    first cell too (cells ordered as ``dims``, the first varying slowest).

    Divergence rule: a cell where ``excluded`` (boolean over grid axes of ``reward``,
    e.g. :func:`diverged_cells`) is true never wins either, as if its mean were NaN.
    """
    mean = final_mean(reward)
    dims = [d for d in dims if d in mean.dims]
    if not dims:
        return {}
    if excluded is not None:
        mean = mean.where(~excluded.astype(bool))
    stacked = mean.stack(_cell=dims)
    position = stacked.where(np.isfinite(stacked), -np.inf).argmax("_cell")
    rest = position.drop_vars([c for c in position.coords if c not in position.dims])
    return {d: rest.copy(data=stacked[d].values[position.values]) for d in dims}


def best_cell(reward: xr.DataArray, dims: tuple[str, ...] = STEP_SIZE_DIMS,
              excluded: xr.DataArray | None = None) -> dict:
    """:func:`best_step_size` of a ``reward`` with no other grid axes, as plain values
    ({"alpha": 0.01, "beta_alpha": 0.1}; {} without step-size axes)."""
    best = best_step_size(reward, dims, excluded)
    if any(v.ndim for v in best.values()):
        raise ValueError(f"best_cell: reward has grid axes besides {list(best)}: {list(best[next(iter(best))].dims)}")
    return {d: plain_value(v.values) for d, v in best.items()}


def at_best_step_size(arr: xr.DataArray, reward: xr.DataArray, dims: tuple[str, ...] = STEP_SIZE_DIMS,
                      excluded: xr.DataArray | None = None) -> xr.DataArray:
    """``arr`` at :func:`best_step_size` of ``reward`` (those dims dropped, their chosen
    values kept as coordinates); ``arr`` itself when it has none of them."""
    best = {d: v for d, v in best_step_size(reward, dims, excluded).items() if d in arr.dims}
    return arr.sel(best) if best else arr


def plain_value(value):
    """A coordinate as a plain Python value (numbers as float, labels as str)."""
    value = value.item() if hasattr(value, "item") else value
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else value


def add_final_learned_beta(conditions: list[dict], learned_beta: xr.DataArray) -> None:
    """Adds to each condition of :func:`summarize_conditions` its ``learned_beta_final``
    and ``learned_beta_final_se``: the mean and standard error over trials of the beta the
    last iteration's episodes were drawn with (``learned_beta`` with dims (*axes, trial,
    iteration) or (*axes, trial, iteration, parameter); a list per parameter for the
    latter; the SE is None with one trial)."""
    last = learned_beta.isel(iteration=-1, drop=True)
    for cond in conditions:
        cell = last.sel({d: cond[d] for d in last.dims if d in cond})
        mean, err = cell.mean("trial").values, se(cell, "trial").values
        cond["learned_beta_final"] = mean.tolist()
        cond["learned_beta_final_se"] = None if cell.sizes["trial"] < 2 else err.tolist()


def summarize_conditions(reward: xr.DataArray, condition_fields=None, diverged: xr.DataArray | None = None) -> list[dict]:
    """Per-condition statistics of ``reward`` with dims (*axes, trial, iteration).

    For each cell of the axes: ``final_mean`` / ``final_se`` (mean and standard error
    over trials of the last iteration; ``final_se`` is None with one trial, where it is
    undefined), ``mean_over_iterations`` (mean over trials and
    iterations), and ``best_alpha_for_beta`` (this cell's step sizes are
    :func:`best_step_size` among the cells sharing its other coordinates; always true
    without a step-size axis; never a cell of ``diverged``, :func:`diverged_cells`).
    With ``diverged``, each condition also says whether it ``diverged`` (in any trial).
    ``condition_fields(index)`` may add entries per condition (index: dim -> int).
    """
    axes = [d for d in reward.dims if d not in ("trial", "iteration")]
    final = reward.isel(iteration=-1, drop=True)
    final_mean_ = final.mean("trial", skipna=False)
    final_m = final_mean_.transpose(*axes).values
    final_se = se(final, "trial").transpose(*axes).values
    one_trial = reward.sizes["trial"] < 2  # the SE is undefined: None, never 0
    overall = reward.mean(("trial", "iteration"), skipna=False).transpose(*axes).values
    best = xr.DataArray(True)
    for dim, value in best_step_size(reward, excluded=diverged).items():
        best = best & (reward[dim] == value)
    best = best.broadcast_like(final_mean_).transpose(*axes).values
    flags = None if diverged is None else diverged.broadcast_like(final_mean_).transpose(*axes).values
    labels = {dim: reward[dim].values for dim in axes}
    conditions = []
    for idx in np.ndindex(*final_m.shape):
        cond = {dim: plain_value(labels[dim][i]) for dim, i in zip(axes, idx)}
        if condition_fields is not None:
            cond.update(condition_fields(dict(zip(axes, map(int, idx)))))
        cond.update(
            final_mean=float(final_m[idx]),
            final_se=None if one_trial else float(final_se[idx]),
            mean_over_iterations=float(overall[idx]),
            best_alpha_for_beta=bool(best[idx]),
        )
        if flags is not None:
            cond["diverged"] = bool(flags[idx])
        conditions.append(cond)
    return conditions


def write_summary_csv(conditions: list[dict], path: str | Path) -> Path:
    """``summary.csv``: one row per condition of :func:`summarize_conditions` (columns:
    the grid axes, any condition fields, then the statistics), for ``pandas.read_csv``."""
    path = Path(path)
    columns = list(dict.fromkeys(key for cond in conditions for key in cond))
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(conditions)
    os.replace(tmp, path)
    return path


def best_alpha_curves(reward: xr.DataArray, dim: str = "beta", excluded: xr.DataArray | None = None) -> dict:
    """coordinate of ``dim`` -> (best alpha or None, mean curve (iteration,), SE curve (iteration,)).

    ``dim`` is the leading grid axis (``"beta"``, or ``"condition"`` for a list of
    exploration schemes); the best step sizes are :func:`best_cell` of each, never a
    cell of ``excluded`` (:func:`diverged_cells`).
    """
    out = {}
    for label in reward[dim].values:
        per = reward.sel({dim: label})
        skip = excluded.sel({dim: label}) if excluded is not None and dim in excluded.dims else excluded
        best = best_cell(per, excluded=skip)
        alpha = best.get("alpha")
        if best:
            per = per.sel(best)
        out[plain_value(label)] = (alpha, per.mean("trial", skipna=False).values, se(per, "trial").values)
    return out


# --------------------------------------------------------------------- divergence

# the metrics whose magnitude bounds a learner that has not diverged, where a run records them
DIVERGENCE_METRICS = ("reward", "grad_norm")
# the default of the config's ``divergence_factor`` (read for results whose config lacks it)
DIVERGENCE_FACTOR = 1e3


def divergence_factor_of(results: xr.Dataset) -> float:
    """The ``divergence_factor`` of the config a results Dataset was run with."""
    return float(config_of(results).get("divergence_factor", DIVERGENCE_FACTOR))


def divergence(results: xr.Dataset, factor: float | None = None) -> xr.DataArray | None:
    """Per update (grid axes..., trial, iteration): did the learner diverge while finite?

    The rule: an update has diverged when, for any of :data:`DIVERGENCE_METRICS` the run
    records (``reward``, the average reward per step, for every learner; ``grad_norm``,
    the PG's gradient norm), its value is finite and its magnitude exceeds ``factor``
    times that metric's scale, the largest finite magnitude of its first iteration over
    every grid cell and trial of the run (the initial policies: one scale per run, so a
    trial that starts near 0 does not make the band tiny). A scale of 0 gives no band.
    Non-finite values are not counted here (``nonfinite_reward``, the ``health_*``
    metrics count them). ``factor`` default: :func:`divergence_factor_of`; ``inf``
    switches the rule off. None if the results record none of the metrics.
    """
    factor = divergence_factor_of(results) if factor is None else float(factor)
    found = None
    for name in DIVERGENCE_METRICS:
        if name not in results.data_vars or not {"trial", "iteration"} <= set(results[name].dims):
            continue
        arr = abs(results[name])
        extra = [d for d in arr.dims if d.startswith(name + "_dim")]
        if extra:
            arr = arr.max(extra)
        first = arr.isel(iteration=0).values
        first = first[np.isfinite(first)]
        scale = float(first.max()) if first.size else 0.0
        out = (np.isfinite(arr) & (arr > factor * scale)) if scale > 0 else xr.zeros_like(arr, dtype=bool)
        found = out if found is None else (found | out)
    return found


def diverged_cells(results: xr.Dataset, factor: float | None = None) -> xr.DataArray | None:
    """Per grid cell: did any trial diverge in any update (:func:`divergence`)? None if
    the results record none of :data:`DIVERGENCE_METRICS`."""
    events = divergence(results, factor)
    return None if events is None else events.any(("trial", "iteration"))


# ------------------------------------------------------------------------- health

HEALTH_PREFIX = "health_"
# continuous solver diagnostics summarised by their max and mean where a learner emits them
HEALTH_DIAGNOSTICS = ("dual_residual", "dual_grad_norm", "dual_weight_error")


def _per_update(arr: xr.DataArray, axis: str | None) -> tuple[list, list[np.ndarray]]:
    """(condition coordinates, per condition the flat values of its updates).

    An update is one (other grid axes..., trial, iteration) cell; axes after the
    iteration (a metric with more than one value per update) are reduced by their
    max, in which NaN wins, so that each update has one value.
    """
    values = np.asarray(arr.values, float)
    extra = tuple(range(arr.dims.index("iteration") + 1, values.ndim))
    if extra:
        values = np.max(values, axis=extra)
    if axis is None or axis not in arr.dims:
        return [None], [values.ravel()]
    a = arr.dims.index(axis)
    coords = arr[axis].values
    return [plain_value(c) for c in coords], [np.take(values, i, axis=a).ravel() for i in range(values.shape[a])]


def _cells_where(mask: xr.DataArray) -> list[dict]:
    """The coordinates of the true entries of a boolean array over grid axes."""
    if mask.ndim == 0:
        return [{}] if bool(mask) else []
    return [{d: plain_value(mask[d].values[i]) for d, i in zip(mask.dims, idx)} for idx in np.argwhere(mask.values)]


def health_summary(results: xr.Dataset, axis: str | None, divergence_factor: float | None = None) -> dict:
    """The ``health`` block of ``summary.json``: solver health per condition.

    ``axis`` is the condition axis (the leading grid axis, e.g. ``"beta"`` or
    ``"condition"``); each entry pools every other grid axis (e.g. all step sizes
    alpha of a beta), the trials and the iterations. ``None`` (or an axis the
    metrics lack) gives one entry for the whole grid. Returns::

        {"axis": axis,
         "metrics": [names of the health_* metrics found],
         "conditions": [{<axis>: value, "updates": int,
                         "metrics": {name: {"updates", "events", "fraction", "mean", "nonfinite"}},
                         "diagnostics": {name: {"max", "mean", "nonfinite"}},
                         "nonfinite_reward": int,
                         "diverged": {"updates", "events", "fraction", "trials", "cells"}}, ...],
         "divergence": {"factor", "metrics", "rule"}}

    For every metric named ``health_*`` (an event measure in [0, 1] per update):
    ``updates`` = number of updates, ``events`` = updates whose value is > 0 or not
    finite (NaN counts as an event, it is never dropped), ``fraction`` = events /
    updates, ``mean`` = mean of the finite values (None if there are none),
    ``nonfinite`` = updates whose value is NaN or inf. For each of
    ``HEALTH_DIAGNOSTICS`` present: ``max`` and ``mean`` of the finite values and the
    ``nonfinite`` count. ``updates`` of a condition: its number of updates (those of
    ``reward``); ``nonfinite_reward``: how many of them have a NaN or inf ``reward``
    (present when the results hold ``reward``). ``diverged`` (present when the results
    hold a metric of :data:`DIVERGENCE_METRICS`): the updates that diverged while
    finite (:func:`divergence` with ``divergence_factor``, default the results'
    config's), the (cell, trial) pairs with any (``trials``) and the grid cells with
    any (``cells``: their coordinates on the other grid axes, e.g. ``[{"alpha": 0.01}]``);
    ``divergence`` names the factor, the metrics and the rule.
    """
    variables = results.data_vars
    names = sorted(str(n) for n, a in variables.items() if str(n).startswith(HEALTH_PREFIX) and "iteration" in a.dims)
    diagnostics = [n for n in HEALTH_DIAGNOSTICS if n in variables and "iteration" in results[n].dims]
    reference = next((results[n] for n in ["reward", *names, *diagnostics] if n in variables), None)
    if reference is None or axis not in reference.dims:
        axis = None
    coords, per = _per_update(reference, axis) if reference is not None else ([], [])
    conditions = [{**({axis: c} if axis is not None else {}), "updates": int(v.size), "metrics": {},
                   "diagnostics": {}} for c, v in zip(coords, per)]

    def finite_stat(fn, v):
        v = v[np.isfinite(v)]
        return float(fn(v)) if v.size else None

    for name in names:
        for cond, v in zip(conditions, _per_update(results[name], axis)[1]):
            bad = ~np.isfinite(v)
            events = int(np.count_nonzero(bad | (np.where(bad, 0.0, v) > 0)))
            cond["metrics"][name] = {"updates": int(v.size), "events": events,
                                     "fraction": events / v.size if v.size else 0.0,
                                     "mean": finite_stat(np.mean, v), "nonfinite": int(np.count_nonzero(bad))}
    for name in diagnostics:
        for cond, v in zip(conditions, _per_update(results[name], axis)[1]):
            cond["diagnostics"][name] = {"max": finite_stat(np.max, v), "mean": finite_stat(np.mean, v),
                                         "nonfinite": int(np.count_nonzero(~np.isfinite(v)))}
    if "reward" in variables:
        for cond, v in zip(conditions, _per_update(results["reward"], axis)[1]):
            cond["nonfinite_reward"] = int(np.count_nonzero(~np.isfinite(v)))
    health = {"axis": axis, "metrics": names, "conditions": conditions}
    factor = divergence_factor_of(results) if divergence_factor is None else float(divergence_factor)
    events = divergence(results, factor)
    if events is None:
        return health
    per_trial = events.any("iteration")
    cells = per_trial.any("trial")
    split = [None] if axis is None or axis not in events.dims else list(range(events.sizes[axis]))
    for cond, v, i in zip(conditions, _per_update(events.astype(float), axis)[1], split):
        pick = (lambda a: a) if i is None else (lambda a: a.isel({axis: i}, drop=True))
        n = int(np.count_nonzero(v))
        cond["diverged"] = {"updates": int(v.size), "events": n, "fraction": n / v.size if v.size else 0.0,
                            "trials": int(pick(per_trial).sum()), "cells": _cells_where(pick(cells))}
    metrics = [m for m in DIVERGENCE_METRICS if m in variables]
    health["divergence"] = {"factor": factor, "metrics": metrics,
                            "rule": f"an update diverged when |{'| or |'.join(metrics)}| is finite and beyond "
                                    f"{factor:g} x the largest |value| of the first iteration over the run's "
                                    "cells and trials"}
    return health


def _percent(events: int, total: int) -> str:
    pct = 100.0 * events / total if total else 0.0
    return f"{pct:.0f}%" if pct >= 1 or pct == 0 else f"{pct:.2g}%"


def _condition_tag(axis, value) -> str:
    if axis is None:
        return "all conditions"
    return f"{axis}={value:g}" if isinstance(value, float) else f"{axis}={value}"


def health_warnings(health: dict) -> list[str]:
    """One line per condition of a :func:`health_summary` that has any event (a
    ``health_*`` metric > 0 or not finite in some update, a non-finite reward, or an
    update that diverged), e.g. ``warning: beta=0: health_d_at_bound in 45 of 300
    updates (15%)`` or ``warning: beta=0: diverged (|reward| or |grad_norm| beyond 1000 x
    the first iteration's) in 4 of 18 updates (22%), 2 trial(s), at alpha=0.01``; []
    when clean."""
    lines = []
    axis = health.get("axis")
    for cond in health.get("conditions", []):
        parts = []
        for name, m in cond.get("metrics", {}).items():
            if m["events"]:
                nan = f", {m['nonfinite']} not finite" if m["nonfinite"] else ""
                parts.append(f"{name} in {m['events']} of {m['updates']} updates "
                             f"({_percent(m['events'], m['updates'])}{nan})")
        bad_reward = cond.get("nonfinite_reward", 0)
        if bad_reward:
            total = cond.get("updates", 0)
            parts.append(f"reward not finite in {bad_reward} of {total} updates ({_percent(bad_reward, total)})")
        diverged = cond.get("diverged", {})
        if diverged.get("events"):
            where = "; ".join(", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in c.items())
                              for c in diverged["cells"])
            rule = health.get("divergence", {})
            band = f" (|{'| or |'.join(rule['metrics'])}| beyond {rule['factor']:g} x the first iteration's)" \
                if rule else ""
            parts.append(f"diverged{band} in {diverged['events']} of {diverged['updates']} updates "
                         f"({_percent(diverged['events'], diverged['updates'])}), {diverged['trials']} trial(s)"
                         + (f", at {where}" if where else ""))
        if parts:
            lines.append(f"warning: {_condition_tag(axis, cond.get(axis))}: " + ", ".join(parts))
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m gexplore.records.results",
                                description="Write results.nc into run folders that hold only an older results.npz.")
    p.add_argument("folders", nargs="+", type=Path)
    args = p.parse_args(argv)
    for folder in args.folders:
        print(f"wrote {convert_legacy_results(folder)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
