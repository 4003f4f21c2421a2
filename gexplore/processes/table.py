"""The one table that maps process names to processes.

Configs name a process (``pg.scheme``, ``[[pg.conditions]]``'s ``scheme``,
``reps.scheme``); the learners look it up here and ask the
:class:`~gexplore.processes.base.Process` for everything else. A process defined
outside gexplore joins with :func:`register_process`; from then on configs may name it.

=============  =========  =======================  =====================================
name           space      fields                   module
=============  =========  =======================  =====================================
chain          parameter  beta                     :mod:`~gexplore.processes.chain` (Eq. 5)
smooth_chain   parameter  beta                     :mod:`~gexplore.processes.smooth_chain`
piecewise      parameter  n                        :mod:`~gexplore.processes.piecewise`
white          action     noise_std                :mod:`~gexplore.processes.action_noise`
coherent       action     noise_std, beta          :mod:`~gexplore.processes.action_noise`
ou             action     noise_std, reversion_rate  :mod:`~gexplore.processes.action_noise`
colored        action     noise_std, color_exponent  :mod:`~gexplore.processes.action_noise`
=============  =========  =======================  =====================================
"""

from __future__ import annotations

from gexplore.processes.action_noise import COHERENT, COLORED, OU, WHITE
from gexplore.processes.base import Process
from gexplore.processes.chain import CHAIN
from gexplore.processes.piecewise import PIECEWISE
from gexplore.processes.smooth_chain import SMOOTH_CHAIN

__all__ = ["PROCESSES", "beta_processes", "get_process", "process_names", "register_process"]

PROCESSES: dict[str, Process] = {p.name: p for p in (CHAIN, WHITE, COHERENT, PIECEWISE, COLORED, OU, SMOOTH_CHAIN)}


def register_process(process: Process, *, replace: bool = False) -> Process:
    """Adds ``process`` to the table under ``process.name`` (a name taken is an error
    unless ``replace``); returns it."""
    if not isinstance(process, Process):
        raise TypeError(f"register_process takes a gexplore.processes.base.Process, got {type(process).__name__}")
    if process.space not in ("parameter", "action"):
        raise ValueError(f"process {process.name!r}: space must be 'parameter' or 'action', got {process.space!r}")
    if process.name in PROCESSES and not replace:
        raise ValueError(f"process {process.name!r} is registered already (pass replace=True to replace it)")
    PROCESSES[process.name] = process
    return process


def get_process(name) -> Process:
    """The process of ``name`` (a :class:`Process` is returned as it is); an unknown
    name is a ``ValueError`` that lists the registered ones."""
    if isinstance(name, Process):
        return name
    if name not in PROCESSES:
        raise ValueError(f"scheme must be one of {process_names()}, got {name!r}")
    return PROCESSES[name]


def process_names() -> tuple[str, ...]:
    """The registered names, in order of registration."""
    return tuple(PROCESSES)


def beta_processes() -> tuple[str, ...]:
    """The processes a beta grid can run (``pg.scheme``, ``reps.scheme``): parameter
    processes whose only field is ``beta``."""
    return tuple(n for n, p in PROCESSES.items() if p.space == "parameter" and p.field_names() == ("beta",))
