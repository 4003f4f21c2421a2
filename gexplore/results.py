"""Labelled result arrays, saved without pickle, and the summary of a sweep.

A :class:`Results` maps names to :class:`LabelledArray` (values + dimension names +
coordinates). On disk it is ``results.npz`` (plain numeric arrays plus one JSON
string of dims and coords), read back with ``allow_pickle=False``: loading a results
file never executes code.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Mapping

import numpy as np

RESULTS_FILE = "results.npz"
_META_KEY = "__meta__"


@dataclasses.dataclass(frozen=True)
class LabelledArray:
    """``values`` with one name per axis in ``dims`` and optional ``coords`` per dim."""

    values: np.ndarray
    dims: tuple[str, ...]
    coords: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if self.values.ndim != len(self.dims):
            raise ValueError(f"values have {self.values.ndim} axes but dims are {self.dims}")
        for dim, coord in self.coords.items():
            axis = self.dims.index(dim)
            if len(coord) != self.values.shape[axis]:
                raise ValueError(f"coords[{dim!r}] has {len(coord)} entries, axis has {self.values.shape[axis]}")

    def axis(self, dim: str) -> int:
        return self.dims.index(dim)

    def sel(self, **where) -> "LabelledArray":
        """Picks one coordinate value per named dim (``sel(beta=0.5, alpha=0.01)``)."""
        values, dims, coords = self.values, list(self.dims), dict(self.coords)
        for dim, value in where.items():
            if dim not in dims:
                raise KeyError(f"no dim {dim!r}; dims are {tuple(dims)}")
            coord = np.asarray(coords.get(dim, np.arange(values.shape[dims.index(dim)])))
            if coord.dtype.kind in "US":
                hits = np.flatnonzero(coord == value)
            else:
                hits = np.flatnonzero(np.isclose(coord, value, rtol=1e-9, atol=1e-12))
            if hits.size == 0:
                raise KeyError(f"{dim}={value} not in {coord.tolist()}")
            values = np.take(values, hits[0], axis=dims.index(dim))
            dims.remove(dim)
            coords.pop(dim, None)
        return LabelledArray(np.asarray(values), tuple(dims), coords)

    def reduce(self, fn, dim: str) -> "LabelledArray":
        axis = self.axis(dim)
        dims = tuple(d for d in self.dims if d != dim)
        coords = {k: v for k, v in self.coords.items() if k != dim}
        return LabelledArray(np.asarray(fn(self.values, axis=axis)), dims, coords)

    def mean(self, dim: str) -> "LabelledArray":
        return self.reduce(np.mean, dim)

    def se(self, dim: str) -> "LabelledArray":
        """Standard error over ``dim``: std (ddof 1) / sqrt(n); 0 for n = 1."""
        return self.reduce(standard_error, dim)


def standard_error(values: np.ndarray, axis: int) -> np.ndarray:
    n = values.shape[axis]
    if n < 2:
        return np.zeros(np.delete(values.shape, axis))
    return np.std(values, axis=axis, ddof=1) / math.sqrt(n)


@dataclasses.dataclass
class Results:
    """The arrays of one sweep plus its resolved config and provenance."""

    arrays: dict[str, LabelledArray]
    config: dict
    provenance: dict

    def __getitem__(self, name: str) -> LabelledArray:
        return self.arrays[name]

    def __contains__(self, name: str) -> bool:
        return name in self.arrays

    def save(self, directory: str | Path) -> Path:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        payload = {}
        meta = {"arrays": {}, "config": self.config, "provenance": self.provenance}
        for name, arr in self.arrays.items():
            payload[name] = np.asarray(arr.values)
            meta["arrays"][name] = {
                "dims": list(arr.dims),
                "coords": {k: np.asarray(v).tolist() for k, v in arr.coords.items()},
            }
        payload[_META_KEY] = np.array(json.dumps(meta))
        path = directory / RESULTS_FILE
        tmp = directory / (RESULTS_FILE + ".tmp.npz")
        np.savez(tmp, **payload)
        os.replace(tmp, path)
        return path


def load_results(path: str | Path) -> Results:
    """Reads ``results.npz`` (or a run folder holding it) without unpickling anything."""
    path = Path(path)
    if path.is_dir():
        path = path / RESULTS_FILE
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data[_META_KEY]))
        arrays = {}
        for name, info in meta["arrays"].items():
            coords = {k: np.asarray(v) for k, v in info["coords"].items()}
            arrays[name] = LabelledArray(np.asarray(data[name]), tuple(info["dims"]), coords)
    return Results(arrays=arrays, config=meta["config"], provenance=meta["provenance"])


def _coord(value):
    value = value.item() if hasattr(value, "item") else value
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else value


def summarize_conditions(reward: LabelledArray, condition_fields=None) -> list[dict]:
    """Per-condition statistics of ``reward`` with dims (*axes, trial, iteration).

    For each cell of the axes: ``final_mean`` / ``final_se`` (mean and standard error
    over trials of the last iteration), ``mean_over_iterations`` (mean over trials and
    iterations), and ``best_alpha_for_beta`` (this alpha has the highest final mean
    among the cells sharing its other coordinates; always true without an alpha axis).
    ``condition_fields(index)`` may add entries per condition (index: dim -> int).
    """
    axes = [d for d in reward.dims if d not in ("trial", "iteration")]
    final = reward.values[..., -1]  # (*axes, trial)
    final_mean = np.mean(final, axis=-1)
    final_se = standard_error(final, axis=-1)
    overall = np.mean(reward.values, axis=(-2, -1))
    best = np.ones(final_mean.shape, bool)
    if "alpha" in axes:
        a = axes.index("alpha")
        filled = np.where(np.isfinite(final_mean), final_mean, -np.inf)
        best = np.arange(final_mean.shape[a]).reshape(
            [-1 if i == a else 1 for i in range(len(axes))]) == np.expand_dims(np.argmax(filled, axis=a), a)
    conditions = []
    for idx in np.ndindex(*final_mean.shape):
        cond = {dim: _coord(reward.coords[dim][i]) for dim, i in zip(axes, idx)}
        if condition_fields is not None:
            cond.update(condition_fields(dict(zip(axes, map(int, idx)))))
        cond.update(
            final_mean=float(final_mean[idx]),
            final_se=float(final_se[idx]),
            mean_over_iterations=float(overall[idx]),
            best_alpha_for_beta=bool(best[idx]),
        )
        conditions.append(cond)
    return conditions


def best_alpha_curves(reward: LabelledArray, dim: str = "beta") -> dict:
    """coordinate of ``dim`` -> (best alpha, mean curve (iteration,), SE curve (iteration,)).

    ``dim`` is the leading grid axis (``"beta"``, or ``"condition"`` for a list of
    exploration schemes); the best alpha is the one with the highest final mean.
    """
    out = {}
    for i, beta in enumerate(reward.coords[dim]):
        per_beta = LabelledArray(np.take(reward.values, i, axis=reward.axis(dim)),
                                 tuple(d for d in reward.dims if d != dim),
                                 {k: v for k, v in reward.coords.items() if k != dim})
        others = [d for d in per_beta.dims if d not in ("trial", "iteration")]
        if others:  # the best cell over alpha and any further axis (e.g. beta_alpha)
            final = per_beta.values[..., -1].mean(axis=-1)
            j = np.unravel_index(int(np.argmax(np.where(np.isfinite(final), final, -np.inf))), final.shape)
            where = {dim: float(per_beta.coords[dim][i]) for dim, i in zip(others, j)}
            alpha = where.get("alpha")
            curve = per_beta.sel(**where)
        else:
            alpha, curve = None, per_beta
        out[_coord(beta)] = (alpha, curve.mean("trial").values, curve.se("trial").values)
    return out


# ------------------------------------------------------------------------- health

HEALTH_PREFIX = "health_"
# continuous solver diagnostics summarised by their max and mean where a learner emits them
HEALTH_DIAGNOSTICS = ("dual_residual", "dual_grad_norm")


def _per_update(arr: LabelledArray, axis: str | None) -> tuple[list, list[np.ndarray]]:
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
    coords = arr.coords.get(axis, np.arange(values.shape[a]))
    return [_coord(c) for c in coords], [np.take(values, i, axis=a).ravel() for i in range(values.shape[a])]


def health_summary(results: Results, axis: str | None) -> dict:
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
                         "nonfinite_reward": int}, ...]}

    For every metric named ``health_*`` (an event measure in [0, 1] per update):
    ``updates`` = number of updates, ``events`` = updates whose value is > 0 or not
    finite (NaN counts as an event, it is never dropped), ``fraction`` = events /
    updates, ``mean`` = mean of the finite values (None if there are none),
    ``nonfinite`` = updates whose value is NaN or inf. For each of
    ``HEALTH_DIAGNOSTICS`` present: ``max`` and ``mean`` of the finite values and the
    ``nonfinite`` count. ``updates`` of a condition: its number of updates (those of
    ``reward``); ``nonfinite_reward``: how many of them have a NaN or inf ``reward``
    (present when the results hold ``reward``).
    """
    names = sorted(n for n, a in results.arrays.items() if n.startswith(HEALTH_PREFIX) and "iteration" in a.dims)
    diagnostics = [n for n in HEALTH_DIAGNOSTICS if n in results.arrays and "iteration" in results[n].dims]
    reference = next((results[n] for n in ["reward", *names, *diagnostics] if n in results.arrays), None)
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
    if "reward" in results.arrays:
        for cond, v in zip(conditions, _per_update(results["reward"], axis)[1]):
            cond["nonfinite_reward"] = int(np.count_nonzero(~np.isfinite(v)))
    return {"axis": axis, "metrics": names, "conditions": conditions}


def _percent(events: int, total: int) -> str:
    pct = 100.0 * events / total if total else 0.0
    return f"{pct:.0f}%" if pct >= 1 or pct == 0 else f"{pct:.2g}%"


def _condition_tag(axis, value) -> str:
    if axis is None:
        return "all conditions"
    return f"{axis}={value:g}" if isinstance(value, float) else f"{axis}={value}"


def health_warnings(health: dict) -> list[str]:
    """One line per condition of a :func:`health_summary` that has any event (a
    ``health_*`` metric > 0 or not finite in some update, or a non-finite reward), e.g.
    ``warning: beta=0: health_d_at_bound in 45 of 300 updates (15%)``; [] when clean."""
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
        if parts:
            lines.append(f"warning: {_condition_tag(axis, cond.get(axis))}: " + ", ".join(parts))
    return lines
