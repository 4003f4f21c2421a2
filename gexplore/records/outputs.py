"""What a sweep writes and prints: the summary, provenance, output files, the CLI table.

:func:`make_summary` builds ``summary.json``'s content from a run's results;
:func:`write_outputs` writes ``results.nc``, ``summary.json``, ``summary.csv``, the
config, ``provenance.json`` and the config's figures to a folder (the list is in
:mod:`gexplore.sweep`); :func:`print_table` and :func:`print_health_warnings` are the
command line's report.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import numpy as np
import xarray as xr

from gexplore import registry
from gexplore.engine import xla_cpu, xla_gpu
from gexplore.config import Config
from gexplore.core.experiment import Experiment
from gexplore.records.plots import draw
from gexplore.records.results import (SUMMARY_CSV, add_final_learned_beta, diverged_cells, format_se,
                                      health_summary, health_warnings, plain_value, provenance_of, save_results, summarize_conditions,
                                      write_summary_csv)

if TYPE_CHECKING:
    from gexplore.sweep import Grid

PACKAGES = ("gexplore", "jax", "jaxlib", "optax", "chex", "jaxopt", "brax", "flax", "mujoco", "mujoco-mjx", "numpy",
            "xarray", "h5netcdf", "h5py")


def env_steps_budget(cfg: Config, experiment: Experiment) -> tuple[int, int]:
    """(env steps one trial takes before its first recorded iteration, env steps of
    each recorded iteration): ``experiment.init_env_steps`` plus its warm-up
    iterations, and the learner's ``env_steps_per_iteration``
    (:class:`gexplore.registry.Learner`; None: episodes x horizon)."""
    per_iteration = registry.learner(cfg.learner).resolved("env_steps_per_iteration")
    steps = int(per_iteration(cfg) if per_iteration else cfg.episodes * cfg.horizon)
    return int(experiment.init_env_steps + experiment.warmup * steps), steps


def env_steps(cfg: Config, grid: Grid, experiment: Experiment) -> int:
    """Env steps of the whole grid: cells x (:func:`env_steps_budget`'s steps before
    the first recorded iteration + ``num_iterations`` x its steps per iteration)."""
    at_start, per_iteration = env_steps_budget(cfg, experiment)
    return int(grid.size * (at_start + experiment.num_iterations * per_iteration))


def nonfinite_report(results: xr.Dataset) -> list[dict]:
    """Where any metric holds NaN/inf: one entry per metric and grid cell."""
    report = []
    for name, arr in results.data_vars.items():
        if "trial" not in arr.dims or not np.issubdtype(arr.values.dtype, np.floating):
            continue
        bad = ~np.isfinite(arr.values)
        if not bad.any():
            continue
        lead = [d for d in arr.dims if d != "iteration" and not d.startswith(name + "_dim")]
        reduce_axes = tuple(i for i, d in enumerate(arr.dims) if d not in lead)
        cells = np.argwhere(bad.any(axis=reduce_axes) if reduce_axes else bad)
        for idx in cells:
            cell = {d: plain_value(arr[d].values[i]) if d in arr.coords else int(i) for d, i in zip(lead, idx)}
            report.append({"metric": name, **cell})
    return report


def make_summary(cfg, results, grid, experiment, wall_s, compile_s, run_s, analysis_s,
                 computed_cells: int | None = None) -> dict:
    """The run's summary.json. ``computed_cells``: the cells this call ran (None: all);
    a resumed run loads the others from its chunks, so its ``run_s`` and
    ``env_steps_per_s`` are those of ``env_steps_computed`` alone."""
    steps = env_steps(cfg, grid, experiment)
    computed_cells = grid.size if computed_cells is None else computed_cells
    steps_computed = steps // grid.size * computed_cells
    at_start, per_iteration = env_steps_budget(cfg, experiment)
    summary = {
        "experiment": cfg.experiment,
        "wall_s": wall_s,
        "compile_s": compile_s,
        "run_s": run_s,
        "analysis_s": analysis_s,
        "env_steps": steps,
        "env_steps_at_start": at_start,            # per trial
        "env_steps_per_iteration": per_iteration,  # per trial
        "env_steps_computed": steps_computed,      # by this call, in run_s
        "env_steps_per_s": steps_computed / run_s if run_s > 0 and steps_computed else None,
        "cells": grid.size,
        "grid_shape": dict(zip(list(grid.axes) + ["trial"], grid.shape)),
        "device": provenance_of(results)["device"],
        "conditions": summarize_conditions(results["reward"], experiment.condition_fields,
                                           diverged_cells(results, cfg.divergence_factor)),
        "nonfinite": nonfinite_report(results),
        "health": health_summary(results, experiment.axes[0] if experiment.axes else None, cfg.divergence_factor),
    }
    if "learned_beta" in results.data_vars:
        add_final_learned_beta(summary["conditions"], results["learned_beta"])
    spec = registry.learner(cfg.learner)
    curves = spec.resolved("summary_curves")
    if curves:
        summary["per_iteration"] = per_iteration_curves(results, curves)
    extra = spec.resolved("summary_fields")
    if extra is not None:
        summary.update(extra(cfg, results))
    return summary


def per_iteration_curves(results: xr.Dataset, names) -> dict:
    """For each metric of ``names`` that the run has: its mean over trials per value of
    the first grid axis and iteration, ``{metric: {label: [..]}}`` (labels ``f"{b:g}"``
    for numbers), so that e.g. the KL of every REPS update can be read from summary.json."""
    curves = {}
    for name in names:
        if name not in results.data_vars:
            continue
        arr = results[name]
        lead = arr.dims[0]
        mean = arr.mean([d for d in arr.dims if d not in (lead, "iteration")])
        curves[name] = {(f"{b:g}" if isinstance(b, (float, np.floating)) else str(b)): [float(x) for x in row]
                        for b, row in zip(arr[lead].values.tolist(), mean.transpose(lead, "iteration").values)}
    return curves


def git_commit() -> dict:
    """{"commit": HEAD of the git checkout gexplore runs from, "dirty": uncommitted changes?}; None where unknown."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit or None, "dirty": bool(dirty) if commit else None}


def provenance(cfg: Config) -> dict:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    devices = jax.devices()
    return {
        "packages": versions,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device": {"platform": devices[0].platform, "kind": devices[0].device_kind, "count": len(devices)},
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "xla_cpu_tuning": list(xla_cpu.for_learner(registry.learner(cfg.learner))),
        "xla_gpu_options": xla_gpu.compiler_options(),
        "x64": bool(jax.config.jax_enable_x64),
        "git": git_commit(),
        "seeds": {"seed": cfg.seed, "trial_key": "fold_in(split(PRNGKey(seed))[0], trial)",
                  "analysis_key": "split(PRNGKey(seed))[1]"},
        "time": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "argv": list(sys.argv),
    }


def write_json(path: Path, obj) -> None:
    """Writes ``obj`` as JSON to ``path`` atomically (a temporary file, then a rename)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, allow_nan=True) + "\n")
    os.replace(tmp, path)


def write_outputs(cfg: Config, results: xr.Dataset, summary: dict, out: Path) -> list[Path]:
    """Writes results, summary (JSON and CSV), config, provenance and figures into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [save_results(results, out)]
    write_json(out / "summary.json", summary)
    paths.append(write_summary_csv(summary["conditions"], out / SUMMARY_CSV))
    (out / "config.toml").write_text(cfg.to_toml())
    write_json(out / "config.json", cfg.to_dict())
    write_json(out / "provenance.json", provenance_of(results))
    paths += [out / "summary.json", out / "config.toml", out / "config.json", out / "provenance.json"]
    paths += draw(results, cfg.figures, out)
    return paths


def default_out(cfg: Config) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{cfg.experiment}-{stamp}"
    out, n = base, 1
    while out.exists():
        n += 1
        out = Path(f"{base}-{n}")
    return out


def print_table(summary: dict, file=sys.stdout) -> None:
    best = [c for c in summary["conditions"] if c["best_alpha_for_beta"]]
    computed = summary.get("env_steps_computed", summary["env_steps"])
    resumed = "" if computed == summary["env_steps"] else f" ({computed:,} of them run now, the rest loaded from chunks)"
    print(f"{summary['experiment']}: {summary['env_steps']:,} env steps{resumed}, compile {summary['compile_s']:.2f} s, "
          f"run {summary['run_s']:.2f} s, wall {summary['wall_s']:.2f} s", file=file)
    for c in best:
        axes = [k for k in summary["grid_shape"] if k != "trial"]
        tag = " ".join(f"{k}={c[k]:g}" if isinstance(c[k], float) else str(c[k]) for k in axes if k in c)
        learned = ""
        if "learned_beta_final" in c:
            values = np.atleast_1d(c["learned_beta_final"])
            errors = np.atleast_1d(c["learned_beta_final_se"]) if c["learned_beta_final_se"] is not None else [None] * len(values)
            learned = "   final learned beta " + ", ".join(f"{v:.3f} ± {format_se(e, '.3f')}" for v, e in zip(values, errors))
        print(f"  {tag:<28} final {c['final_mean']:+.4f} ± {format_se(c['final_se'])}   "
              f"mean over iterations {c['mean_over_iterations']:+.4f}{learned}", file=file)
    if summary["nonfinite"]:
        print(f"  WARNING: non-finite values in {len(summary['nonfinite'])} metric/cell pairs; "
              f"see 'nonfinite' in summary.json", file=file)


def print_health_warnings(summary: dict, file=None) -> list[str]:
    """Prints :func:`gexplore.records.results.health_warnings` of the summary's ``health``
    block, one line per condition with an event, to ``file`` (default stderr);
    prints nothing when every update was clean. Returns the lines."""
    lines = health_warnings(summary.get("health", {}))
    for line in lines:
        print(line, file=sys.stderr if file is None else file, flush=True)
    return lines
