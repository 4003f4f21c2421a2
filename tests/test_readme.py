"""README.md stays true: every Python block runs as a new user would paste it, and the
experiment table lists every shipped config."""

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
PYTHON_BLOCKS = [textwrap.dedent(b) for b in re.findall(r"^ *```python\n(.*?)^ *```", README, re.M | re.S)]

# each block in a fresh namespace of one interpreter (one import of jax for all), from an
# empty directory; the first failing block is named with its traceback
TEST_RUN_XLA = ("JAX_DISABLE_MOST_OPTIMIZATIONS", "JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")

RUNNER = """
import sys, traceback
blocks = {blocks!r}
for i, code in enumerate(blocks):
    try:
        exec(compile(code, f"README.md python block {{i + 1}}", "exec"), {{"__name__": "__main__"}})
    except BaseException:
        traceback.print_exc()
        print(f"README python block {{i + 1}} of {{len(blocks)}} failed", file=sys.stderr)
        sys.exit(1)
print(f"{{len(blocks)}} blocks ran")
"""


def test_every_python_block_of_the_readme_runs_as_written(tmp_path):
    assert len(PYTHON_BLOCKS) >= 4
    env = {"PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT), "HOME": str(tmp_path),
           "MPLBACKEND": "agg"}
    # the test run's XLA settings (tests/conftest.py): its optimisation level and its compilation cache
    env.update({k: os.environ[k] for k in TEST_RUN_XLA if k in os.environ})
    proc = subprocess.run([sys.executable, "-c", RUNNER.format(blocks=PYTHON_BLOCKS)], cwd=tmp_path,
                          capture_output=True, text=True, env=env, timeout=540)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert proc.stdout.strip().endswith(f"{len(PYTHON_BLOCKS)} blocks ran")


def test_the_experiment_table_lists_every_shipped_config():
    table = README.split("## Experiments", 1)[1].split("\n\n", 2)[1]
    listed = set(re.findall(r"(\w+)\.toml", table))
    shipped = {p.stem for p in (ROOT / "configs").glob("*.toml")}
    assert shipped - listed == set()
