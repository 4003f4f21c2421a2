"""Shared fixtures. Tests run on the CPU in float32 unless a test says otherwise."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# the command line's MJX workaround (gexplore.sweep.cli_xla_flags), for this process:
# the tests step MJX batches in-process, before any JAX backend starts
from gexplore.sweep import add_cpu_scheduler_flag  # noqa: E402

add_cpu_scheduler_flag()
