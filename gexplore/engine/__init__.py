"""What runs a grid and knows no learner or task by name: chunks and their files
(:mod:`~gexplore.engine.chunks`) and how a grid program is lowered and compiled on a
CPU (:mod:`~gexplore.engine.xla_cpu`) and on a GPU (:mod:`~gexplore.engine.xla_gpu`). :mod:`gexplore.sweep` drives them. Import the
modules themselves."""

__all__ = ["chunks", "xla_cpu", "xla_gpu"]
