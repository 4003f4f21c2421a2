"""How the sweep's grid programs are lowered and compiled for XLA's CPU backend.

Two costs of jax 0.10 on a CPU, both measured on the Fig. 1a grid and reproduced by
``python -m benchmarks.xla_cpu_costs`` (docs/PERFORMANCE.md, item 15):

* ``"threefry"``: jax lowers its Threefry generator for the CPU as a loop of five
  trips that copies its counters on every trip; for GPUs it writes the same 20
  rounds out in line. :func:`straight_threefry` makes the CPU lowering the in-line
  one while a program is lowered. The bits are the same, so no result changes.
* ``"no_ynn"``: XLA's CPU backend hands dots and reductions to YNNPACK, one library
  call each; in a time loop over small per-episode states those calls cost more
  than the arithmetic. The compiler option :data:`NO_YNN` keeps them in XLA's own
  loops. Sums may be taken in another order, so results can move by float rounding.
  It helps the policy gradient's programs and slows REPS's, whose dense products
  YNNPACK runs faster (docs/PERFORMANCE.md, item 15).

:func:`tuning` names those that apply: on the CPU the learner's ``cpu_tuning``
(:class:`gexplore.registry.Learner`; the policy gradient both, REPS ``threefry``)
unless ``GEXPLORE_XLA_CPU_TUNING`` lists others (comma-separated; ``none`` for
neither); none on other devices. :func:`gexplore.sweep.compiled_program` applies them to its
own lowering and compile call, and the run's provenance records them
(``xla_cpu_tuning``). Importing this module changes nothing, and no setting lasts
outside those calls.
"""

from __future__ import annotations

import contextlib
import os
import threading

import jax

TUNINGS = ("threefry", "no_ynn")
ENV_VAR = "GEXPLORE_XLA_CPU_TUNING"
NO_YNN = {"xla_cpu_experimental_ynn_fusion_type": ""}

_LOCK = threading.Lock()


def check(names, field: str) -> tuple[str, ...]:
    """``names`` as a tuple, or a ValueError naming ``field`` if one is not in :data:`TUNINGS`."""
    names = tuple(names)
    if any(n not in TUNINGS for n in names):
        raise ValueError(f"{field} must list names of {TUNINGS} (or 'none'), got {names!r}")
    return names


def tuning(default=TUNINGS, platform: str | None = None, environ=os.environ) -> tuple[str, ...]:
    """The tunings that apply on ``platform`` (default: the first device's): none off
    the CPU; on the CPU ``default`` (a learner's ``cpu_tuning``) unless
    ``environ[ENV_VAR]`` lists others."""
    platform = jax.devices()[0].platform if platform is None else platform
    if platform != "cpu":
        return ()
    raw = environ.get(ENV_VAR)
    if raw is None:
        return check(default, "cpu_tuning")
    return check((n.strip() for n in raw.split(",") if n.strip() and n.strip() != "none"), ENV_VAR)


def for_learner(learner) -> tuple[str, ...]:
    """:func:`tuning` with the ``cpu_tuning`` of ``learner`` (a registered learner,
    :class:`gexplore.registry.Learner`)."""
    return tuning(learner.cpu_tuning)


def compiler_options(names: tuple[str, ...]) -> dict:
    """XLA compiler options of the tunings ``names`` (for ``Lowered.compile``)."""
    return dict(NO_YNN) if "no_ynn" in names else {}


def lowering(names: tuple[str, ...]):
    """The context to lower a program in for the tunings ``names``."""
    return straight_threefry() if "threefry" in names else contextlib.nullcontext()


def compiled(jitted, *args, names: tuple[str, ...], options: dict | None = None):
    """``jitted.lower(*args)`` inside :func:`lowering` and compiled with
    :func:`compiler_options` for the tunings ``names``, plus ``options`` (other compiler
    options, e.g. :func:`gexplore.engine.xla_gpu.compiler_options`). jax reuses the
    lowering of a function it has lowered before, so ``jitted`` should be new to it."""
    with lowering(names):
        lowered = jitted.lower(*args)
    return lowered.compile(compiler_options={**compiler_options(names), **(options or {})} or None)


@contextlib.contextmanager
def straight_threefry():
    """While active, jax lowers ``threefry2x32`` for the CPU with its in-line rounds (its
    GPU lowering) instead of its rolled loop; the previous rule is restored on exit.

    The rule lives in jax's private lowering table; where a jax release moves it, this
    context does nothing (only the speed differs)."""
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32 as threefry
        table = mlir._platform_specific_lowerings["cpu"]
        straight = threefry._threefry2x32_lowering_rule
        prim = threefry.threefry2x32_p
        register = mlir.register_lowering
    except (ImportError, AttributeError, KeyError):
        yield
        return
    with _LOCK:
        had, before = prim in table, table.get(prim)
        register(prim, straight, platform="cpu")
        try:
            yield
        finally:
            if had:
                table[prim] = before
            else:
                del table[prim]
