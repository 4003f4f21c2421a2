"""The contract between a learner and the sweep.

A learner (``gexplore.pg``, ``gexplore.reps``) turns a validated config into an
:class:`Experiment`: a pure ``init`` that builds one trial's carry from a PRNG key and
its traced hyper-parameters, and a pure ``iteration`` that advances the carry by one
learning iteration (sample rollouts, update). The sweep vmaps both over the flattened
grid and scans ``iteration`` over the iteration count, so that a whole grid is one XLA
program. Everything that changes a shape is static and closed over; everything that is
a grid axis (beta, alpha, ...) arrives in ``hyper`` as a traced scalar.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp

from gexplore.errors import ConfigError
from gexplore.numerics.linalg import full_precision

Hyper = dict[str, jax.Array]
Metrics = dict[str, jax.Array]


class Experiment(NamedTuple):
    """One trial of a learner, split into pure pieces the sweep can vmap and scan.

    Attributes:
      axes: names of the traced grid axes, e.g. ``("beta", "alpha")``; ``hyper`` holds
        one scalar per name.
      init: ``init(key, hyper) -> carry`` for one trial.
      iteration: ``iteration(carry, hyper) -> (carry, metrics)``; ``metrics`` is a dict
        of fixed-shape arrays and always holds ``"reward"``, the average reward per
        step of that iteration's rollouts.
      num_iterations: how many times the sweep applies ``iteration``.
      coords: optional axis -> coordinate labels for axes whose values are not a
        config field of the same name (e.g. ``"condition"`` -> ``("chain b=0.5",
        "white noise", ...)``). For such an axis ``hyper`` holds the label's index
        (as a float scalar); numeric axes take their values from ``cfg.<axis>``.
      condition_fields: optional ``condition_fields(index: dict axis -> int) -> dict``
        of extra per-condition entries for ``summary.json`` (e.g. ``{"scheme": ...}``).
      hyper_fields: optional traced fields of the learner's section that ``init`` and
        ``iteration`` read from ``hyper`` (e.g. REPS's ``epsilon``) -> their values. The
        sweep makes a grid axis (after ``axes``) of each that lists several values and
        gives a one-value one to every cell; ``hyper`` holds one scalar per name either
        way, so grids that differ only in these values share one compiled program.
      warmup: iterations run before the first of ``num_iterations`` whose metrics are
        dropped (e.g. filling a replay with the iteration's own sampling, so that the
        program holds one copy of the sampling, not a second one in ``init``). With
        ``warmup`` > 0, ``hyper`` also holds :data:`ITERATION`: the () int32 index of the
        iteration, counting from 0 at the first warm-up one, the same in every cell (a
        ``lax.cond`` on it stays a branch under the sweep's vmap).
      init_env_steps: env steps one trial's ``init`` simulates (e.g. REPS's initial
        replay drawn there); a run's env steps count them beside those of every
        iteration, warm-up ones included.
    """

    axes: tuple[str, ...]
    init: Callable[[jax.Array, Hyper], Any]
    iteration: Callable[[Any, Hyper], tuple[Any, Metrics]]
    num_iterations: int
    coords: Mapping[str, tuple] = {}
    condition_fields: Callable[[dict], dict] | None = None
    hyper_fields: Mapping[str, tuple[float, ...]] = {}
    warmup: int = 0
    init_env_steps: int = 0


ITERATION = "iteration"


def total_iterations(experiment: Experiment) -> int:
    """Iterations the program runs: ``warmup + num_iterations``."""
    return experiment.warmup + experiment.num_iterations


def with_index(experiment: Experiment, hyper: Hyper, index) -> Hyper:
    """``hyper`` of iteration ``index`` (a () int32 counting warm-up ones): with
    :data:`ITERATION` added where the experiment has a warm-up, else ``hyper`` itself."""
    return {**hyper, ITERATION: index} if experiment.warmup else hyper


def recorded(experiment: Experiment, metrics: Metrics, axis: int = 0) -> Metrics:
    """The metrics of the ``num_iterations`` recorded iterations: the warm-up ones
    (the first ``warmup`` along ``axis``) dropped."""
    if not experiment.warmup:
        return metrics
    return jax.tree.map(lambda m: jax.lax.slice_in_dim(m, experiment.warmup, m.shape[axis], axis=axis), metrics)


def scan_iterations(step, carry, stop: int):
    """``jax.lax.scan`` of ``step(carry, i) -> (carry, out)`` over the iteration indices
    ``i = 0 .. stop - 1`` (() int32, warm-up ones counted): the loop of every program
    that runs an experiment's iterations. Returns ``(carry, out)``, ``out`` with a
    leading ``(stop,)`` axis."""
    return jax.lax.scan(step, carry, jnp.arange(stop, dtype=jnp.int32))


def hyper_value(hyper: Hyper, name: str, values: tuple[float, ...], dtype):
    """The hyper-parameter ``name`` of one cell: ``hyper[name]`` as a () array of
    ``dtype``, or where ``hyper`` holds none (a one-value field, not a grid axis; or
    ``run_trial(exp, key, {"beta": b})``) the one value of its field, ``values``, as the
    Python number it is, a constant of the program. A :class:`ConfigError` if that
    field lists several values."""
    if name in hyper:
        return jnp.asarray(hyper[name], dtype)
    if len(values) != 1:
        raise ConfigError(f"{name}: the config lists {len(values)} values {list(values)} (a grid axis); "
                          f"pass the cell's value as hyper[{name!r}]")
    return values[0]


def warm_carry(experiment: Experiment, key: jax.Array, hyper: Hyper):
    """The carry of one trial after ``init`` and the warm-up iterations: the state its
    first recorded iteration starts from (``init``'s own where there is no warm-up)."""
    carry = experiment.init(key, hyper)
    if not experiment.warmup:
        return carry

    def body(carry, i):
        return experiment.iteration(carry, with_index(experiment, hyper, i))[0], None

    return scan_iterations(body, carry, experiment.warmup)[0]


def run_trial(experiment: Experiment, key: jax.Array, hyper: Hyper) -> Metrics:
    """Runs one trial to the end; metrics gain a leading ``(num_iterations,)`` axis.

    Pure and jit/vmap-able: ``jax.jit(jax.vmap(partial(run_trial, exp)))(keys, hypers)``
    runs a grid of trials under the caller's own transformations.
    """
    carry = experiment.init(key, hyper)

    def body(carry, i):
        return experiment.iteration(carry, with_index(experiment, hyper, i))

    _, metrics = scan_iterations(body, carry, total_iterations(experiment))
    return recorded(experiment, metrics)


def at_full_precision(experiment: Experiment) -> Experiment:
    """The experiment with ``init`` and ``iteration`` under
    :func:`gexplore.numerics.linalg.full_precision` (full float32 matrix products on a GPU)."""
    return experiment._replace(init=full_precision(experiment.init), iteration=full_precision(experiment.iteration))
