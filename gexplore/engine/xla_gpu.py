"""The compiler options of the sweep's grid programs on a GPU.

XLA's GPU compiler times several kernels for each matrix product and fusion of a
program and keeps the fastest (autotuning). For the REPS programs, with hundreds of
small products, that is most of the compile: on one H200 Fig. 3a compiles in 22.1 s at
``xla_gpu_autotune_level = 0`` against 45.8 s at XLA's default, and runs in 2.33 s
against 1.84 s; Fig. 6 compiles in 187 s against 237 s, at the same run time
(docs/PERFORMANCE.md, "Compile time of the REPS programs on a GPU"). So on a GPU the
sweep compiles at autotune level :data:`AUTOTUNE_LEVEL` (XLA's default kernels: results
move by float rounding only), unless ``GEXPLORE_XLA_GPU_AUTOTUNE`` names another level
(0-4; XLA's default is 4), which pays off for long runs. The run's provenance records
the options (``xla_gpu_options``). Importing this module changes nothing; the option
holds for the sweep's own compile call.
"""

from __future__ import annotations

import os

import jax

ENV_VAR = "GEXPLORE_XLA_GPU_AUTOTUNE"
AUTOTUNE_LEVEL = 0
LEVELS = range(0, 5)
GPU_PLATFORMS = ("gpu", "cuda", "rocm")


def compiler_options(platform: str | None = None, environ=os.environ) -> dict:
    """XLA compiler options (for ``Lowered.compile``) of a grid program on ``platform``
    (default: the first device's): ``{"xla_gpu_autotune_level": level}`` on a GPU, none
    elsewhere; ``environ[ENV_VAR]`` sets the level, a ValueError naming it if not 0-4."""
    platform = jax.devices()[0].platform if platform is None else platform
    if platform not in GPU_PLATFORMS:
        return {}
    raw = environ.get(ENV_VAR)
    if raw is None:
        return {"xla_gpu_autotune_level": AUTOTUNE_LEVEL}
    try:
        level = int(raw)
    except ValueError:
        level = -1
    if level not in LEVELS:
        raise ValueError(f"{ENV_VAR} must be an XLA autotune level in 0..4, got {raw!r}")
    return {"xla_gpu_autotune_level": level}
