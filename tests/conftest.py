"""Shared fixtures. Tests run on the CPU in float32 unless a test says otherwise."""

import contextlib
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# XLA compiles the tests' programs with little optimisation (jax's
# jax_disable_most_optimizations): the default run is mostly compilation of small grids,
# and this cuts its CPU time by about a quarter (measured on tests/test_reps_health.py and
# tests/test_rollout.py: 211 s -> 153 s of CPU time on 2 cores). The programs compute the
# same functions; float rounding may differ, and every numeric test has a tolerance or
# compares two programs compiled alike. JAX_DISABLE_MOST_OPTIMIZATIONS=0 runs the tests
# at XLA's full optimisation, as the command line and the benchmarks always run.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
# One XLA compilation cache for the run (jax's persistent cache in a temporary folder,
# removed at the end; the workers of pytest-xdist inherit it from the main process): many
# tests build the same small programs again (a new closure or config object is a miss of
# jax.jit's in-memory cache but has the same HLO), and the cache compiles each once. It
# changes no number: a hit loads the executable XLA compiled for the same program and
# options. JAX_COMPILATION_CACHE_DIR, if set, is used instead and kept.
_OWN_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ and "PYTEST_XDIST_WORKER" not in os.environ:
    _OWN_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="gexplore-tests-xla-")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# the command line's MJX workaround (gexplore.sweep.cli_xla_flags), for this process:
# the tests step MJX batches in-process, before any JAX backend starts
from gexplore.sweep import add_cpu_scheduler_flag  # noqa: E402

add_cpu_scheduler_flag()

import jax  # noqa: E402


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    """The tests of a module that share a module-scoped fixture run in one worker (the
    ``xdist_group`` of pytest-xdist's ``--dist loadgroup``), so the programs the fixture
    compiles are compiled once rather than in every worker; these groups are queued
    first, largest first, so that no worker starts a long group while the others idle."""
    groups: dict[str, list] = {}
    rest = []
    for item in items:
        shared = any(defs[-1].scope == "module" for defs in item._fixtureinfo.name2fixturedefs.values())
        if shared:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
            groups.setdefault(item.module.__name__, []).append(item)
        else:
            rest.append(item)
    ordered = sorted(groups.values(), key=len, reverse=True)
    items[:] = [item for group in ordered for item in group] + rest


@contextlib.contextmanager
def _full_optimisation():
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", before)


@pytest.fixture(scope="session")
def full_optimisation():
    """A context manager: the programs compiled inside it get XLA's full optimisation,
    for a fixture whose program runs long enough that it pays for its compile time."""
    return _full_optimisation
