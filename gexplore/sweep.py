"""Run a whole experiment grid as one jitted, vmapped XLA program.

``python -m gexplore.sweep`` (no arguments) runs the shipped ``fig1a_linear_pg.toml``:
beta x alpha x 20 trials of the generalized policy gradient on the point mass, then
writes to the output folder:

* ``results.nc``: an :class:`xarray.Dataset` in netCDF (dims beta, alpha, trial,
  iteration for learning metrics; see :mod:`gexplore.records.results`), loaded with
  :func:`gexplore.records.results.load_results`;
* ``summary.csv``: one row per condition (grid cell) with its final mean, standard
  error, mean over iterations and whether its alpha is the best for its beta;
* ``summary.json``: timings, env steps, per-condition statistics and the ``health``
  block (:func:`gexplore.records.results.health_summary`: per value of the leading grid axis,
  pooled over the other axes, trials and iterations, how many updates had an event in
  each ``health_*`` metric, plus non-finite rewards and updates that diverged while
  finite, :func:`gexplore.records.results.divergence`); after a run the CLI prints
  one ``warning: ...`` line per condition with any event to stderr, nothing when clean;
* ``config.toml`` / ``config.json``: the resolved config; ``provenance.json``;
* ``manifest.json`` and ``chunks/``: the run's identity (hashes of the config and the
  code version) and its chunks, the state ``--resume`` continues from
  (:mod:`gexplore.records.folder`: a folder holds one run, never a mix);
* the figures the config names (``fig1a.png``, ``fig2a.png``, ``fig2b.png``).

The grid (axes x trials) is flattened to one vmapped axis; iterations are a
``lax.scan`` around the vmapped iteration, so progress is reported once per iteration
from the host. Compiled programs are cached by the config's static part and the
grid size: grids that differ only in beta, alpha or seed compile once.

From Python::

    from gexplore.config import make_config
    from gexplore.sweep import run
    results, summary = run(make_config(trials=3, beta=[0.0, 0.5, 1.0], alpha=[0.01]))
    results["reward"].sel(beta=0.5, alpha=0.01).mean("trial").values   # (iteration,)
    run(make_config(learner="reps", trials=2, beta=[0.0, 0.5]), env=my_env)   # any brax Env (task "custom")
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import dataclasses
import json
import os
import signal
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from gexplore import registry
from gexplore.engine import chunks, xla_cpu, xla_gpu
from gexplore.engine.chunks import ChunkPlan, chunk_path, load_chunk, parse_bytes, save_chunk
from gexplore.catalog import FIELDS_DOC, field_listing, shipped_config_names
from gexplore.config import Config, ConfigError, load_config
from gexplore.core.experiment import Experiment, recorded, scan_iterations, total_iterations, with_index
from gexplore.fields import hyper_fields
from gexplore.records.folder import (MANIFEST, RunFolderError, chunk_tag, check_chunk, check_same_run, claim, clear,
                                     refuse_used, run_identity, tagged)
from gexplore.records.outputs import (default_out, make_summary, print_health_warnings, print_table, provenance,
                                      write_outputs)
from gexplore.records.results import add_variables, make_results



# --------------------------------------------------------------------- keys, grid


def run_keys(seed: int) -> tuple[jax.Array, jax.Array]:
    """(experiment stream, analysis stream) of a run seed."""
    return tuple(jax.random.split(jax.random.PRNGKey(seed)))


@dataclasses.dataclass(frozen=True)
class Grid:
    """The flattened grid: ``axes`` name -> values, then trials, in C order;
    ``constants``: traced hyper-parameters with one value, the same in every cell."""

    axes: dict[str, tuple[float, ...]]
    trials: int
    constants: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values()) + (self.trials,)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def flat(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """(hyper name -> (C,) values, trial index (C,)) with C = ``size``.

        A label axis (non-numeric coordinates) contributes the label's index; a constant
        its value in every cell.
        """
        mesh = np.meshgrid(*[_numeric(v) for v in self.axes.values()], np.arange(self.trials), indexing="ij")
        hyper = {name: m.ravel() for name, m in zip(self.axes, mesh[:-1])}
        hyper.update({name: np.full(self.size, value, float) for name, value in self.constants.items()})
        return hyper, mesh[-1].ravel().astype(np.int32)


def _numeric(values) -> np.ndarray:
    if all(isinstance(v, (int, float, np.number)) and not isinstance(v, bool) for v in values):
        return np.asarray(values, float)
    return np.arange(len(values), dtype=float)


def make_grid(cfg: Config, experiment: Experiment) -> Grid:
    """The grid of ``experiment``'s axes, then an axis for each of its ``hyper_fields``
    that lists several values (a one-value one is a constant of every cell)."""
    axes, constants = {}, {}
    for name in experiment.axes:
        axes[name] = tuple(experiment.coords[name]) if name in experiment.coords else tuple(getattr(cfg, name))
    for name, values in experiment.hyper_fields.items():
        if len(values) > 1:
            axes[name] = tuple(values)
        else:
            constants[name] = values[0]
    return Grid(axes=axes, trials=cfg.trials, constants=constants)


# ----------------------------------------------------------------- the program


class _Progress:
    """Host-side sink of the per-iteration callback (one report per iteration)."""

    sink = None


def _report(i) -> None:
    if _Progress.sink is not None:
        _Progress.sink(int(i))


def grid_program(experiment: Experiment, progress: bool = True):
    """``program(keys (C, 2), hyper {axis: (C,)}) -> metrics {name: (iterations, C, ...)}``.

    vmap over the C cells, ``lax.scan`` over iterations; pure apart from the progress
    callback, which is fired once per iteration from outside the vmap.
    """

    def program(keys, hyper):
        carry = jax.vmap(experiment.init)(keys, hyper)

        def body(carry, i):
            # the index is closed over, not mapped: the same in every cell
            carry, metrics = jax.vmap(lambda c, h: experiment.iteration(c, with_index(experiment, h, i)))(carry, hyper)
            if progress:
                jax.debug.callback(_report, i - experiment.warmup)
            return carry, metrics

        _, metrics = scan_iterations(body, carry, total_iterations(experiment))
        return recorded(experiment, metrics)

    return program


def static_part(cfg: Config) -> Config:
    """The config with its traced fields blanked: the key of the compilation cache.

    A learner whose static structure depends on other fields (e.g. a list of
    conditions) keeps them: only ``beta``, ``alpha``, the fields of its section that
    its learner reads from ``hyper`` (:func:`gexplore.fields.hyper_fields`:
    ``pg.beta_alpha``, ``reps.epsilon`` and ``reps.dual_ridge`` where they list several
    values), ``seed``, presentation fields and ``divergence_factor`` (read after the
    run) are blanked.
    """
    section = getattr(cfg, cfg.learner)
    names = tuple(hyper_fields(section))
    traced = {}
    if names:
        blank = dataclasses.replace(section, **{f: () for f in names})
        if cfg.learner in {f.name for f in dataclasses.fields(cfg)}:
            traced = {cfg.learner: blank}
        else:  # the section of a learner registered by third-party code
            traced = {"sections": tuple((k, blank if k == cfg.learner else v) for k, v in cfg.sections)}
    return dataclasses.replace(cfg, experiment="", beta=(), alpha=(), seed=0, figures=(),
                               analysis=type(cfg.analysis)(), divergence_factor=Config.divergence_factor, **traced)


# compiled grid programs by static part and size, the most recently used last; at most
# COMPILED_CACHE_SIZE are kept (the oldest is dropped first)
_COMPILED: collections.OrderedDict = collections.OrderedDict()
COMPILED_CACHE_SIZE = 8
COMPILE_COUNT = {"grid": 0}


def grid_mesh():
    """A 1-d ``Mesh`` named ``"grid"`` over every visible device (all hosts' devices
    once ``jax.distributed`` is initialised), or None with a single device."""
    devices = jax.devices()
    if len(devices) == 1:
        return None
    return jax.sharding.Mesh(np.asarray(devices), ("grid",))


def compiled_program(cfg: Config, num_cells: int, progress: bool = True):
    """(executable, experiment, compile seconds) for this config's static part and size.

    With several devices the cell axis of inputs and outputs is sharded over the
    ``"grid"`` mesh axis (``NamedSharding``; jit partitions the program), so
    ``num_cells`` must be a multiple of the device count.
    """
    mesh = grid_mesh()
    tuning = xla_cpu.for_learner(registry.learner(cfg.learner))
    options = xla_gpu.compiler_options()
    key = (static_part(cfg), num_cells, progress, None if mesh is None else mesh.devices.size, tuning,
           tuple(sorted(options.items())))
    if key in _COMPILED:
        _COMPILED.move_to_end(key)
        exe, experiment = _COMPILED[key]
        return exe, experiment, 0.0
    experiment = registry.make_experiment(cfg)
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    keys = jax.ShapeDtypeStruct((num_cells, 2), jnp.uint32)
    hyper = {name: jax.ShapeDtypeStruct((num_cells,), dtype) for name in (*experiment.axes, *experiment.hyper_fields)}
    program = grid_program(experiment, progress)
    if mesh is None:
        jitted = jax.jit(program)
    else:
        P = jax.sharding.PartitionSpec
        cells = jax.sharding.NamedSharding(mesh, P("grid"))
        per_iteration = jax.sharding.NamedSharding(mesh, P(None, "grid"))
        jitted = jax.jit(program, in_shardings=(cells, cells), out_shardings=per_iteration)
    start = time.perf_counter()
    exe = xla_cpu.compiled(jitted, keys, hyper, names=tuning, options=options)
    seconds = time.perf_counter() - start
    COMPILE_COUNT["grid"] += 1
    _COMPILED[key] = (exe, experiment)
    while len(_COMPILED) > COMPILED_CACHE_SIZE:
        _COMPILED.popitem(last=False)
    return exe, experiment, seconds


# ------------------------------------------------------------------------- run


def in_worker_thread(compute):
    """``compute()`` run in a worker thread while the calling thread waits for it.

    On the CPU an XLA program runs on the thread that calls it, and Python runs signal
    handlers only on the main thread between bytecodes, so a chunk computed on the main
    thread would hold every SIGINT/SIGTERM until it ends. Waiting on a worker keeps the
    main thread able to take them: the sweep's stop flag is set at once, and a second
    signal ends the process at once (:class:`_StopFlag`)."""
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        return pool.submit(compute).result()


class Interrupted(RuntimeError):
    """A sweep stopped between chunks at the caller's request; its folder resumes."""


def chunk_plan(cfg: Config, num_cells: int, chunk_size: int | None, memory_limit: int | None,
               progress: bool = True) -> ChunkPlan:
    """:func:`gexplore.engine.chunks.chunk_plan` for ``cfg``'s grid program."""
    return chunks.chunk_plan(registry.learner(cfg.learner).cpu_cells(cfg), num_cells, chunk_size, memory_limit,
                             lambda cells: compiled_program(cfg, cells, progress)[::2])


def plan_chunk_size(cfg: Config, num_cells: int, chunk_size: int | None, memory_limit: int | None,
                    progress: bool = True) -> int:
    """The size of :func:`chunk_plan`."""
    return chunk_plan(cfg, num_cells, chunk_size, memory_limit, progress).size


def _shard_cells(mesh, tree):
    """Host arrays with a leading cell axis -> global arrays sharded over ``"grid"``.

    Built shard by shard from the host copy, so the same code serves one process or
    several (each process supplies the shards of its own devices).
    """
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("grid"))
    return jax.tree.map(lambda a: jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx]), tree)


def _host(value) -> np.ndarray:
    """A (possibly multi-process) global array as one host array."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return np.array(multihost_utils.process_allgather(value, tiled=True))
    return np.array(value)


def maybe_initialize_distributed() -> bool:
    """Joins a multi-host run if ``GEXPLORE_COORDINATOR`` is set.

    Environment: ``GEXPLORE_COORDINATOR`` (host:port of process 0),
    ``GEXPLORE_NUM_PROCESSES`` and ``GEXPLORE_PROCESS_ID``; passed to
    ``jax.distributed.initialize``. Every process runs the same command; the grid is
    sharded over the devices of all of them and process 0 writes the outputs.
    """
    address = os.environ.get("GEXPLORE_COORDINATOR")
    if not address:
        return False
    try:
        num = int(os.environ["GEXPLORE_NUM_PROCESSES"])
        pid = int(os.environ["GEXPLORE_PROCESS_ID"])
    except (KeyError, ValueError):
        raise ConfigError("GEXPLORE_COORDINATOR needs GEXPLORE_NUM_PROCESSES and GEXPLORE_PROCESS_ID "
                          "(integers, 0 <= id < processes)") from None
    if not 0 <= pid < num:
        raise ConfigError(f"GEXPLORE_PROCESS_ID must lie in [0, {num}), got {pid}")
    jax.distributed.initialize(coordinator_address=address, num_processes=num, process_id=pid)
    return True


def run(cfg: Config, progress: bool = True, log=None, *, chunk_size: int | None = None,
        memory_limit: int | None = None, folder: Path | None = None, overwrite: bool = False, should_stop=None,
        on_plan=None, env=None) -> tuple[xr.Dataset, dict]:
    """Runs the grid of ``cfg``; returns (results Dataset, summary dict).

    ``env``: a brax ``Env`` object to run the grid on instead of the env of
    ``cfg.task``; the run's config then names the task ``"custom"`` and records the
    env's class in ``env.env_class`` (:func:`gexplore.registry.bind_env`). Policy sizes
    come from ``env.observation_size``.

    The flattened grid runs in chunks of cells (all at once by default; ``chunk_size``
    cells, or as many as ``memory_limit`` bytes allow), each chunk one call of the same
    compiled program, its cell axis sharded over all devices. With ``folder``, each
    chunk is written to ``folder/chunks`` as soon as it finishes and chunks already
    there are loaded instead of recomputed (resume), in the folder's chunk size: the
    folder must hold this config's run (its ``manifest.json``, written before the first
    chunk runs, and every chunk file carry the hash of the config and of the code
    version, :mod:`gexplore.records.folder`) or no run at all, else
    :class:`~gexplore.records.folder.RunFolderError` names the fields that differ.
    ``overwrite``: the folder's run files are removed first (just before the first
    chunk runs, once the experiment is built), whatever run they hold. ``should_stop()`` is asked
    between chunks; if true, :class:`Interrupted` is raised. ``log`` (default: stderr)
    receives progress lines; ``on_plan(chunk_size)`` is told the chunk size before the
    first chunk runs.
    """
    if env is not None:
        cfg = registry.bind_env(cfg, env)
    cfg.validate()
    previous = jax.config.jax_enable_x64
    if cfg.x64:
        jax.config.update("jax_enable_x64", True)
    try:
        return _run(cfg, progress, log, chunk_size=chunk_size, memory_limit=memory_limit, folder=folder,
                    overwrite=overwrite, should_stop=should_stop, on_plan=on_plan)
    finally:
        jax.config.update("jax_enable_x64", previous)


def _run(cfg: Config, progress, log, *, chunk_size, memory_limit, folder, overwrite, should_stop, on_plan):
    """:func:`run` of a validated, bound config, with float64 switched on where it asks."""
    log = log if log is not None else (lambda msg: print(msg, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    folder = Path(folder) if folder is not None else None
    identity = run_identity(cfg.to_dict()) if folder is not None else None
    manifest = check_same_run(folder, identity) if folder is not None and not overwrite else None
    if manifest is not None and chunk_size is None and memory_limit is None:
        chunk_size = manifest["chunk_size"]  # the folder's chunks
    experiment = registry.make_experiment(cfg)
    grid = make_grid(cfg, experiment)
    dtype = np.float64 if cfg.x64 else np.float32
    hyper_np, trial_idx = grid.flat()
    keys_all = np.asarray(jax.vmap(lambda t: jax.random.fold_in(run_keys(cfg.seed)[0], t))(jnp.asarray(trial_idx)))
    hyper_all = {k: v.astype(dtype) for k, v in hyper_np.items()}

    plan = chunk_plan(cfg, grid.size, chunk_size, memory_limit, progress)
    size = plan.size
    num_chunks = -(-grid.size // size)
    if manifest is not None and manifest["chunk_size"] != size:
        raise RunFolderError(f"{folder} holds chunks of {manifest['chunk_size']} cells, this run's are {size}: "
                             f"pass chunk_size={manifest['chunk_size']} (or use another folder)")
    if on_plan is not None:
        on_plan(size)
    if progress:
        log(f"[gexplore] {cfg.experiment}: {grid.size} cells ({' x '.join(map(str, grid.shape))}), "
            f"{experiment.num_iterations} iterations, {num_chunks} chunk(s) of {size} ({plan.how}) on "
            f"{jax.device_count()} device(s); compiling ...")
    exe, experiment, compile_s = compiled_program(cfg, size, progress)
    compile_s += plan.compile_s  # the probe compiled for the plan (often this very program)
    if folder is not None:  # the config has validated and the experiment is built: the folder is this run's
        if overwrite:
            clear(folder)
        claim(folder, identity, cfg.to_toml(), size, jax.device_count(), cfg.experiment)
    mesh = grid_mesh()
    run_start = time.perf_counter()
    chunk_label = ""

    def sink(i):
        what = f"iteration {i + 1}/{experiment.num_iterations}" if i >= 0 else \
            f"warm-up {i + experiment.warmup + 1}/{experiment.warmup}"
        log(f"[gexplore] {chunk_label}{what}  ({time.perf_counter() - run_start:.2f} s)")

    parts, computed, computed_cells = [], 0, 0
    _Progress.sink = sink if progress else None
    try:
        for c in range(num_chunks):
            lo, hi = c * size, min((c + 1) * size, grid.size)
            path = chunk_path(folder, c) if folder is not None else None
            tag = chunk_tag(identity, c, (lo, hi)) if folder is not None else None
            if path is not None and path.exists():
                parts.append(check_chunk(path, load_chunk(path), tag))
                continue
            if should_stop is not None and should_stop():
                raise Interrupted(f"stopped before chunk {c + 1}/{num_chunks}")
            chunk_label = f"chunk {c + 1}/{num_chunks} " if num_chunks > 1 else ""
            pad = np.r_[np.arange(lo, hi), np.full(size - (hi - lo), lo)]
            keys, hyper = keys_all[pad], {k: v[pad] for k, v in hyper_all.items()}
            if mesh is not None:
                keys, hyper = _shard_cells(mesh, (keys, hyper))
            out = in_worker_thread(lambda: jax.block_until_ready(exe(keys, hyper)))
            metrics = {k: _host(v)[:, : hi - lo] for k, v in out.items()}  # drop the padding
            if path is not None:
                save_chunk(path, tagged(metrics, tag))
            parts.append(metrics)
            computed += 1
            computed_cells += hi - lo
    finally:
        _Progress.sink = None
    run_s = time.perf_counter() - run_start
    metrics = {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}

    coords = {name: np.asarray(v) for name, v in grid.axes.items()}
    coords["trial"] = np.arange(cfg.trials)
    coords["iteration"] = np.arange(1, experiment.num_iterations + 1)
    dims = tuple(grid.axes) + ("trial", "iteration")
    data_vars = {}
    for name, value in metrics.items():  # (iterations, C, ...)
        extra = value.shape[2:]
        value = np.moveaxis(value, 0, 1).reshape(grid.shape + (experiment.num_iterations,) + extra)
        extra_dims = tuple(f"{name}_dim{i}" for i in range(len(extra)))
        data_vars[name] = (dims + extra_dims, value)
    results = make_results(data_vars, coords, cfg.to_dict(), provenance(cfg))

    analysis = registry.learner(cfg.learner).resolved("analysis")
    analysis_s = 0.0
    if analysis is not None:
        a0 = time.perf_counter()
        results = add_variables(results, analysis(cfg, run_keys(cfg.seed)[1], registry.make_env(cfg)))
        analysis_s = time.perf_counter() - a0

    wall_s = time.perf_counter() - t0
    summary = make_summary(cfg, results, grid, experiment, wall_s, compile_s, run_s, analysis_s, computed_cells)
    summary.update(chunks=num_chunks, chunk_size=size, chunk_size_rule=plan.how, chunks_computed=computed,
                   devices=jax.device_count())
    return results, summary








# ------------------------------------------------------------------ provenance






# --------------------------------------------------------------------- outputs












def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m gexplore.sweep",
        description="Run an experiment grid of gexplore as one jitted, vmapped program.",
        epilog=f"shipped configs (--config NAME): {', '.join(shipped_config_names())}. "
               f"Config fields, their defaults and ranges: {FIELDS_DOC} in the repository, "
               f"or python -m gexplore.sweep --list-fields.")
    p.add_argument("--list-fields", action="store_true",
                   help="print every config section's fields with type and default, and exit")
    p.add_argument("--config", type=Path, default=None,
                   help="TOML config file, or the name of a shipped config such as fig3a_balance "
                        "(default: fig1a_linear_pg)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: a fresh folder under runs/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set trials=5 --set beta=[0,0.5,1] --set pg.estimator=parameter")
    p.add_argument("--chunk-size", type=int, default=None, metavar="CELLS",
                   help="run the grid in chunks of this many cells (one compiled program for all chunks)")
    p.add_argument("--memory-limit", default=None, metavar="BYTES",
                   help="largest chunk whose program fits this much device memory, e.g. 2GiB")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="continue an interrupted sweep in DIR from the chunks already there (refused if DIR's "
                        "config or code version differs from its chunks')")
    p.add_argument("--overwrite", action="store_true",
                   help="remove the run files already in --out before writing (without it, a folder holding "
                        "a run's files is refused)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p.parse_args(argv)


class _StopFlag:
    """Set by SIGINT/SIGTERM; the sweep stops after the running chunk. A second signal
    ends the process at once (chunks already on disk stay complete)."""

    def __init__(self):
        self.signal = None

    def __call__(self, signum, frame):
        if self.signal is not None:  # a second signal: stop now, without waiting for the chunk
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.signal = signum
        print(f"[gexplore] signal {signum}: stopping after the running chunk (send it again to stop at once)",
              file=sys.stderr, flush=True)

    def __bool__(self):
        return self.signal is not None


def _prepare(args) -> tuple[Config, Path, int | None, int | None]:
    if args.resume is not None:
        if args.config is not None or args.overrides or args.out is not None or args.overwrite:
            raise ConfigError("--resume DIR takes its config from DIR; do not combine it with --config, --set, --out "
                              "or --overwrite")
        folder = args.resume
        manifest_path = folder / MANIFEST
        if not manifest_path.exists():
            raise ConfigError(f"--resume: {folder} holds no {MANIFEST}; it is not a sweep folder")
        manifest = json.loads(manifest_path.read_text())
        cfg = load_config(folder / "config.toml")
        return cfg, folder, manifest["chunk_size"], None
    cfg = load_config(args.config, args.overrides)
    memory = parse_bytes(args.memory_limit) if args.memory_limit is not None else None
    if args.chunk_size is not None and args.chunk_size < 1:
        raise ConfigError(f"--chunk-size must be >= 1, got {args.chunk_size}")
    out = args.out if args.out is not None else default_out(cfg)
    return cfg, out, args.chunk_size, memory


CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


def add_cpu_scheduler_flag(environ=os.environ) -> bool:
    """Adds :data:`CPU_SCHEDULER_FLAG` to ``environ["XLA_FLAGS"]`` unless it already names
    the option or ``GEXPLORE_XLA_CPU_SCHEDULER_FIX=0``; acts only before JAX starts its
    backend, and on the CPU only. Returns whether it was added."""
    flags = environ.get("XLA_FLAGS", "")
    opted_out = environ.get("GEXPLORE_XLA_CPU_SCHEDULER_FIX", "1") == "0"
    if opted_out or "xla_cpu_enable_concurrency_optimized_scheduler" in flags:
        return False
    environ["XLA_FLAGS"] = (flags + " " + CPU_SCHEDULER_FLAG).strip()
    return True


def cli_xla_flags(cfg: Config, environ=os.environ) -> bool:
    """:func:`add_cpu_scheduler_flag` for an MJX config, in the command line's process.

    The vmapped MJX hand rollout at width 1024 hangs in XLA's CPU runtime under its
    concurrency-optimised scheduler with jaxlib 0.10 on two cores (widths up to 256 do
    not; ``gexplore/envs/hand/env.py``); the flag turns that scheduler off. Only the
    command line sets it, and only for MJX configs. Returns whether it was added.
    """
    return registry.uses_mjx(cfg) and add_cpu_scheduler_flag(environ)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.list_fields:
        print(field_listing())
        return 0
    try:
        cfg, out, chunk_size, memory = _prepare(args)
        cli_xla_flags(cfg)
        maybe_initialize_distributed()
        writer = jax.process_index() == 0
        if writer and args.resume is None and not args.overwrite:
            refuse_used(out)  # a fresh run needs a folder without a run (process 0 writes it)
    except RunFolderError as err:
        print(f"run folder error: {err}", file=sys.stderr)
        return 2
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        return 2
    stop = _StopFlag()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    try:
        results, summary = run(cfg, progress=not args.quiet, chunk_size=chunk_size, memory_limit=memory,
                               folder=out if writer else None, overwrite=args.overwrite, should_stop=lambda: bool(stop),
                               log=None)
    except Interrupted as err:
        print(f"[gexplore] {err}; resume with: python -m gexplore.sweep --resume {out}", file=sys.stderr)
        return 130
    except RunFolderError as err:
        print(f"run folder error: {err}", file=sys.stderr)
        return 2
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        return 2
    if writer:
        write_outputs(cfg, results, summary, out)
        print_table(summary)
        print_health_warnings(summary)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
