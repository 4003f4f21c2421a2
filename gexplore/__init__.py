"""gexplore: generalized exploration in policy search (van Hoof, Tanneberg, Peters 2017).

On import, gexplore adds ``--xla_cpu_enable_concurrency_optimized_scheduler=false`` to
``XLA_FLAGS`` (unless the variable already names that flag, or
``GEXPLORE_XLA_CPU_SCHEDULER_FIX=0``): with jaxlib 0.10 on a 2-core CPU, wide vmapped
programs (a 1024-rollout MJX batch, batched LAPACK calls in several branches) were seen
to deadlock under XLA's concurrency-optimised CPU scheduler, and this flag avoids it.
It takes effect only if JAX has not started its backend yet, so import gexplore before
running JAX computations.

It also sets JAX's default matmul precision to ``"highest"`` (unless
``GEXPLORE_MATMUL_PRECISION`` names another: ``default``, ``high``): on an H100 the
default lets float32 matrix products run in TF32 (10-bit mantissa), which the REPS
solvers (whitening, Newton systems and the GLS normal equations of ill-conditioned
features) do not tolerate. On a CPU the setting changes nothing.
"""

import os as _os

_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _os.environ.get("GEXPLORE_XLA_CPU_SCHEDULER_FIX", "1") != "0":
    _flags = _os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" not in _flags:
        _os.environ["XLA_FLAGS"] = (_flags + " " + _FLAG).strip()

_PRECISION = _os.environ.get("GEXPLORE_MATMUL_PRECISION", "highest")
if _PRECISION not in ("default", "high", "highest"):
    raise ValueError(f"GEXPLORE_MATMUL_PRECISION must be one of default, high, highest; got {_PRECISION!r}")
if _PRECISION != "default":
    import jax as _jax

    _jax.config.update("jax_default_matmul_precision", _PRECISION)

__version__ = "0.1.0"
