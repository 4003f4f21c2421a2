"""gexplore: generalized exploration in policy search (van Hoof, Tanneberg, Peters 2017).

Importing gexplore changes nothing global. Its programs run their matrix products at
full float32 precision (``jax.default_matmul_precision("highest")``, scoped to each
learner's ``init`` and ``iteration`` and to the REPS solvers: see
:mod:`gexplore.core.experiment`), and the command line ``python -m gexplore.sweep`` sets
one XLA CPU flag for its own process (:mod:`gexplore.sweep`).

The packages, from the ground up: :mod:`gexplore.numerics`, :mod:`gexplore.processes`
(the exploration processes), :mod:`gexplore.core` (experiment contract, rollout,
policies, features), the learners :mod:`gexplore.pg`, :mod:`gexplore.reps`,
:mod:`gexplore.es` and :mod:`gexplore.ppo`, then
:mod:`gexplore.engine` and :mod:`gexplore.records`; at the top :mod:`gexplore.registry`,
:mod:`gexplore.config`, :mod:`gexplore.catalog` and the command lines :mod:`gexplore.sweep` and
:mod:`gexplore.report`.
"""

from gexplore.processes.table import register_process
from gexplore.registry import register_learner, register_task

__version__ = "0.1.0"
__all__ = ["register_learner", "register_process", "register_task", "__version__"]
