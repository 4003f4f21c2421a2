"""gexplore: generalized exploration in policy search (van Hoof, Tanneberg, Peters 2017).

Importing gexplore changes nothing global. Its programs run their matrix products at
full float32 precision (``jax.default_matmul_precision("highest")``, scoped to each
learner's ``init`` and ``iteration`` and to the REPS solvers: see
:mod:`gexplore.experiment`), and the command line ``python -m gexplore.sweep`` sets
one XLA CPU flag for its own process (:mod:`gexplore.sweep`).
"""

__version__ = "0.1.0"

_LAZY = {"register_task", "register_learner"}


def __getattr__(name):
    # gexplore.register_task / register_learner, imported from gexplore.registry on first use
    if name in _LAZY:
        from gexplore import registry

        return getattr(registry, name)
    raise AttributeError(f"module 'gexplore' has no attribute {name!r}")
