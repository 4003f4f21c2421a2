"""How a per-cell function runs under ``jax.vmap``: in groups of cells.

A vmapped ``while_loop`` runs until its slowest cell is done, and every cell pays for
every step. For the REPS update (the dual's Newton steps, the D fit's BFGS steps) over
a wide grid on a CPU that makes the cost per cell grow with the width: on the 70
first-update cells of Fig. 3a the slowest dual needs 14 Newton steps, the median 6
(``docs/PERFORMANCE.md``, item 13). And on a CPU a wide vmap leaves the cache: the MJX
hand's rollouts are fastest per physics step at 30-60 rollouts in one vmap (item 14).
:func:`grouped` gives a function a batching rule that cuts the batch into equal groups
and maps over them (``jax.lax.map``), each group one vmap, so that each group waits
only for its own slowest cell. Nested vmaps (seeds x betas) are merged into one batch
first. A group of 0 picks the size by the backend at trace time (:func:`group_size`).

The function is called and jitted as before; its results do not depend on the group
size beyond float rounding. The rule supports no differentiation (``custom_vmap``).
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

# Cells per group on a CPU (automatic): wide enough to amortise the per-operation cost
# of XLA's CPU backend, narrow enough that the batch stays in the cache and few cells
# wait for a slow one. Measured on 2 cores (docs/PERFORMANCE.md, item 13): groups of
# 7 of the 70-cell Fig. 3a dual cost 17.1 ms per cell, groups of 2 18.0, one vmap 31.8.
CPU_GROUP = 7


def group_size(group: int, cells: int, cpu_group: int = CPU_GROUP) -> int:
    """Cells per group for a batch of ``cells``: ``group`` if > 0, else automatic
    (``cpu_group`` on the CPU backend, the whole batch on an accelerator, whose width is
    what it is fast at)."""
    if group < 0:
        raise ValueError(f"group must be >= 0 (0: automatic), got {group}")
    if group == 0:
        group = cpu_group if jax.default_backend() == "cpu" else cells
    return max(1, min(group, cells))


def map_groups(fn: Callable, args: tuple, group: int, cpu_group: int = CPU_GROUP):
    """``jax.vmap(fn)(*args)`` over the leading axis (cells) of every leaf of ``args``,
    in groups of at most ``group`` cells (0: :func:`group_size`'s automatic size).

    The cells are cut into the fewest groups of at most that size, made equal by
    repeating the last cell (its results are dropped), and ``jax.lax.map`` runs one
    vmap per group. Returns fn's outputs with a leading axis of the cells.
    """
    cells = jax.tree_util.tree_leaves(args)[0].shape[0]
    most = group_size(group, cells, cpu_group)
    groups = -(-cells // most)
    size = -(-cells // groups)
    if groups == 1:
        return jax.vmap(fn)(*args)
    padded = groups * size

    def cut(x):
        if padded > cells:
            x = jnp.concatenate([x, jnp.broadcast_to(x[-1:], (padded - cells,) + x.shape[1:])])
        return x.reshape((groups, size) + x.shape[1:])

    out = jax.lax.map(lambda a: jax.vmap(fn)(*a), jax.tree_util.tree_map(cut, args))
    return jax.tree_util.tree_map(lambda y: y.reshape((padded,) + y.shape[2:])[:cells], out)


def grouped(fn: Callable, group: int = 0, cpu_group: int = CPU_GROUP) -> Callable:
    """``fn`` (positional array arguments of one cell, pytrees allowed) with a batching
    rule that runs a vmap over cells in groups (:func:`map_groups`).

    Unvmapped, the result is ``fn(*args)``. Under any number of nested vmaps the
    batched axes are merged into one axis of cells (unbatched arguments broadcast) and
    mapped in groups of ``group`` (0: automatic, :func:`group_size`, ``cpu_group``
    cells on a CPU).
    """

    @custom_vmap
    def over_cells(*args):                     # every leaf with a leading axis of cells
        return map_groups(fn, args, group, cpu_group)

    @over_cells.def_vmap
    def rule(axis_size, in_batched, *args):
        # args: (B, N, ...) where batched, (N, ...) where not; merge B and N
        def merge(x, batched):
            x = x if batched else jnp.broadcast_to(x[None], (axis_size,) + x.shape)
            return x.reshape((axis_size * x.shape[1],) + x.shape[2:])

        flat = tuple(jax.tree_util.tree_map(merge, a, b) for a, b in zip(args, in_batched))
        out = over_cells(*flat)
        out = jax.tree_util.tree_map(lambda y: y.reshape((axis_size, y.shape[0] // axis_size) + y.shape[1:]), out)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    @functools.wraps(fn)
    def call(*args):
        out = over_cells(*jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], args))
        return jax.tree_util.tree_map(lambda y: y[0], out)

    return call
