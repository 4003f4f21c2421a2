"""gexplore: generalized exploration in policy search (van Hoof, Tanneberg, Peters 2017).

On import, gexplore adds ``--xla_cpu_enable_concurrency_optimized_scheduler=false`` to
``XLA_FLAGS`` (unless the variable already names that flag, or
``GEXPLORE_XLA_CPU_SCHEDULER_FIX=0``): with jaxlib 0.10 on a 2-core CPU, wide vmapped
programs (a 1024-rollout MJX batch, batched LAPACK calls in several branches) were seen
to deadlock under XLA's concurrency-optimised CPU scheduler, and this flag avoids it.
It takes effect only if JAX has not started its backend yet, so import gexplore before
running JAX computations.
"""

import os as _os

_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _os.environ.get("GEXPLORE_XLA_CPU_SCHEDULER_FIX", "1") != "0":
    _flags = _os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" not in _flags:
        _os.environ["XLA_FLAGS"] = (_flags + " " + _FLAG).strip()

__version__ = "0.1.0"
