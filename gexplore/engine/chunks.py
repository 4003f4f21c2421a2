"""How a grid is cut into chunks: the chunk size (given, from a memory limit, or
automatic from the program's memory and the device) and the chunk files of a resumable
run (``chunks/chunk-00000.npz``, written atomically).

Used by :func:`gexplore.sweep.run`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, NamedTuple

import jax
import numpy as np

from gexplore.errors import ConfigError


def parse_bytes(text: str) -> int:
    """``"512MiB"``, ``"4GiB"``, ``"2e9"`` -> bytes."""
    units = {"kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40, "kb": 10**3, "mb": 10**6, "gb": 10**9,
             "tb": 10**12, "b": 1}
    t = text.strip().lower().replace(" ", "")
    for unit, factor in units.items():
        if t.endswith(unit):
            number = t[: -len(unit)]
            break
    else:
        number, factor = t, 1
    try:
        value = float(number) * factor
    except ValueError:
        raise ConfigError(f"memory limit must look like 512MiB or 4GiB, got {text!r}") from None
    if not value > 0:
        raise ConfigError(f"memory limit must be > 0, got {text!r}")
    return int(value)


def program_bytes(exe) -> int | None:
    """Device memory one call of a compiled program needs (arguments, outputs, temporaries)."""
    try:
        m = exe.memory_analysis()
    except Exception:  # backends without memory analysis
        return None
    if m is None:
        return None
    return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)


class ChunkPlan(NamedTuple):
    """Cells per chunk (``size``), how they were chosen (``how``, one line for the
    summary and the progress log) and the seconds spent compiling probes for it
    (``compile_s``; the probe is often the program that runs, then compiled once)."""

    size: int
    how: str
    compile_s: float = 0.0


# Share of the device's memory (an accelerator's allocator limit, the host's RAM on a
# CPU) that the automatic chunk size lets one program take; the rest stays for the
# runtime, the host copy of the results and the user's other work.
AUTO_MEMORY_SHARE = 0.5
# The automatic chunk size measures the program's memory at the whole grid's width if
# the grid has at most this many cells (the compiled program is then the one that runs),
# else at this width, and scales it linearly in the cells.
AUTO_PROBE_CELLS = 4096


def device_memory_bytes() -> tuple[int | None, str]:
    """(bytes, where from): the first device's allocator limit, or the host's physical
    memory for a CPU device; (None, reason) where neither is known."""
    dev = jax.devices()[0]
    try:
        stats = dev.memory_stats()
    except Exception:  # backends without memory statistics
        stats = None
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"]), f"{dev.device_kind} memory"
    if dev.platform == "cpu":
        try:
            return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")), "host memory"
        except (ValueError, OSError, AttributeError):
            pass
    return None, f"no memory size known for {dev.device_kind}"


def balanced_chunk_size(num_cells: int, most: int, ndev: int = 1) -> int:
    """The smallest chunk size <= ``most`` (>= 1) that needs no more chunks than chunks of
    ``most`` would, rounded up to a multiple of ``ndev``: equal chunks, least padding.

    (70, 64) -> 35 (two chunks of 35, not 64 + 6 padded to 64); (70, 100) -> 70.
    """
    most = max(1, min(int(most), num_cells))
    chunks = -(-num_cells // most)
    size = -(-num_cells // chunks)
    return -(-size // ndev) * ndev


def cap_chunk_size(num_cells: int, cap: int, ndev: int = 1) -> int:
    """The chunk size for a cap of about ``cap`` cells (a multiple of ``ndev``): of the
    sizes from 2/3 of the cap to the cap, the one that pads the grid least, the larger
    on a tie. (25, 7) -> 5 (five chunks, none padded, where chunks of 7 pad 3 cells);
    (70, 7) -> 7; (72, 7) -> 6."""
    cap = max(ndev, -(-min(int(cap), num_cells) // ndev) * ndev)
    low = max(ndev, -(-(2 * cap) // (3 * ndev)) * ndev)
    sizes = range(low, cap + 1, ndev)
    return min(sizes, key=lambda size: (-(-num_cells // size) * size, -size))


def auto_chunk_size(num_cells: int, bytes_per_cell: float | None, budget_bytes: float | None,
                    ndev: int = 1, cpu_cells: int | None = None) -> ChunkPlan:
    """The rule of the automatic chunk size, from numbers alone.

    The whole grid is one program (one compilation, the widest vmap) unless its memory,
    ``bytes_per_cell`` x cells, exceeds ``budget_bytes`` (the devices' memory times
    :data:`AUTO_MEMORY_SHARE`); then the fewest equal chunks that fit
    (:func:`balanced_chunk_size`, of a multiple of ``ndev`` cells, at least one per
    device). Unknown memory (either None) keeps the whole grid. ``cpu_cells`` (a CPU
    device and a learner that registers ``cpu_chunk_cells``) caps the chunk at about that many
    cells per device (:func:`cap_chunk_size`).
    """
    if cpu_cells is not None and cpu_cells * ndev < num_cells:
        capped = auto_chunk_size(num_cells, bytes_per_cell, budget_bytes, ndev)
        size = min(capped.size, cap_chunk_size(num_cells, cpu_cells * ndev, ndev))
        memory = capped.how.removeprefix("automatic: ")
        return ChunkPlan(size, f"automatic: about {cpu_cells} cells per chunk and device on a CPU "
                               f"(the learner's cpu_chunk_cells); memory: {memory}")
    whole = balanced_chunk_size(num_cells, num_cells, ndev)
    if bytes_per_cell is None or budget_bytes is None:
        return ChunkPlan(whole, "automatic: the whole grid (program memory unknown)")
    fits = int(budget_bytes // max(bytes_per_cell, 1.0))
    need = bytes_per_cell * num_cells
    if fits >= num_cells:
        return ChunkPlan(whole, f"automatic: the whole grid ({need / 2**20:.0f} MiB of a "
                                f"{budget_bytes / 2**20:.0f} MiB budget)")
    # a multiple of the device count that fits (at least one cell per device)
    most = max(ndev, fits // ndev * ndev)
    size = balanced_chunk_size(num_cells, most, ndev)
    return ChunkPlan(size, f"automatic: {bytes_per_cell / 2**20:.1f} MiB per cell, "
                           f"{budget_bytes / 2**20:.0f} MiB budget")


def _bytes_per_cell(probe, num_cells: int) -> tuple[float | None, float]:
    """(program bytes per cell at the probe width or None, compile seconds)."""
    ndev = jax.device_count()
    width = -(-min(num_cells, AUTO_PROBE_CELLS) // ndev) * ndev
    exe, seconds = probe(width)
    used = program_bytes(exe)
    return (None if used is None else used / width), seconds


def chunk_plan(cpu_cells: int | None, num_cells: int, chunk_size: int | None, memory_limit: int | None,
               probe: Callable[[int], tuple[Any, float]]) -> ChunkPlan:
    """Cells per chunk, and how chosen: ``chunk_size`` if given, else as many as
    ``memory_limit`` bytes allow, else automatically (:func:`auto_chunk_size` with the
    budget :data:`AUTO_MEMORY_SHARE` x :func:`device_memory_bytes` x devices, and on a
    CPU the cap ``cpu_cells``, the learner's ``cpu_chunk_cells``, if not None). ``probe(cells)`` compiles
    the grid program for that many cells and returns (the compiled program, seconds).

    The memory estimate compiles the program for a probe width (the whole grid up to
    :data:`AUTO_PROBE_CELLS` cells, so that in the common case the probe is the program
    that runs) and scales its memory analysis linearly in the cell count. The result is
    rounded up to a multiple of the device count (sharding) and never exceeds the grid
    (rounded so).
    """
    ndev = jax.device_count()
    if chunk_size is not None:
        size = int(chunk_size)
        if size < 1:
            raise ConfigError(f"chunk size must be >= 1, got {chunk_size}")
        size = min(size, num_cells)
        return ChunkPlan(-(-size // ndev) * ndev, "given (--chunk-size, or the manifest of a resumed run)")
    if memory_limit is not None:
        per_cell, seconds = _bytes_per_cell(probe, num_cells)
        if per_cell is None:
            return ChunkPlan(balanced_chunk_size(num_cells, num_cells, ndev),
                             "the whole grid (--memory-limit given, but the backend reports no program memory)",
                             seconds)
        fits = int(memory_limit // max(per_cell, 1))
        if fits < 1:
            raise ConfigError(f"memory limit {memory_limit} B is below one grid cell (~{int(per_cell)} B)")
        size = min(num_cells, fits)
        return ChunkPlan(-(-size // ndev) * ndev, f"--memory-limit {memory_limit} B at {per_cell / 2**20:.1f} MiB "
                                                 f"per cell", seconds)
    memory, source = device_memory_bytes()
    cpu_cells = cpu_cells if jax.devices()[0].platform == "cpu" else None
    if cpu_cells is not None and cpu_cells * ndev < num_cells:
        # probe at the chunk the CPU rule allows, the program that will most likely run
        probe_cells = cap_chunk_size(num_cells, cpu_cells * ndev, ndev)
    else:
        probe_cells = num_cells
    per_cell, seconds = _bytes_per_cell(probe, probe_cells)
    budget = None if memory is None else AUTO_MEMORY_SHARE * memory * ndev
    plan = auto_chunk_size(num_cells, per_cell, budget, ndev, cpu_cells)
    return plan._replace(how=f"{plan.how}; {source}", compile_s=seconds)


def chunk_path(folder: Path, index: int) -> Path:
    return folder / "chunks" / f"chunk-{index:05d}.npz"


def save_chunk(path: Path, metrics: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **metrics)
    os.replace(tmp, path)  # a kill leaves a complete chunk or none


def load_chunk(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        return {k: np.array(data[k]) for k in data.files}
