"""Importing gexplore changes nothing global; its programs carry their own precision."""

import subprocess
import sys

import jax
import jax.numpy as jnp

from gexplore import reps
from gexplore.config import load_config
from gexplore.sweep import CPU_SCHEDULER_FLAG, cli_xla_flags


def test_importing_gexplore_leaves_jax_config_and_xla_flags_unchanged():
    code = ("import os, jax; before = (jax.config.jax_default_matmul_precision, os.environ.get('XLA_FLAGS')); "
            "import gexplore, gexplore.sweep, gexplore.reps, gexplore.pg, gexplore.registry; gexplore.register_task; "
            "after = (jax.config.jax_default_matmul_precision, os.environ.get('XLA_FLAGS')); "
            "print(before == after)")
    env = {"PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.stdout.strip().splitlines()[-1] == "True", out.stderr


def test_solver_products_are_lowered_at_highest_precision():
    x = jnp.ones((40, 3))
    text = jax.jit(lambda r: reps.solve_dual(r, x, 0.5 * x, 0.5).weights).lower(jnp.ones(40)).as_text()
    assert "HIGHEST" in text


def test_cli_adds_the_cpu_scheduler_flag_for_mjx_configs_only():
    mjx = load_config("configs/fig6_hand.toml")
    analytic = load_config("configs/fig3a_balance.toml")
    env = {}
    assert cli_xla_flags(analytic, env) is False and "XLA_FLAGS" not in env
    assert cli_xla_flags(mjx, env) is True and env["XLA_FLAGS"] == CPU_SCHEDULER_FLAG
    assert cli_xla_flags(mjx, {"XLA_FLAGS": "", "GEXPLORE_XLA_CPU_SCHEDULER_FIX": "0"}) is False


def test_loading_a_config_and_drawing_figures_leave_the_matplotlib_backend_alone(tmp_path):
    code = ("import matplotlib; before = matplotlib.get_backend(); "
            "from gexplore.config import make_config; from gexplore.records import plots; make_config(); "
            "print(before == matplotlib.get_backend(), 'matplotlib.pyplot' in __import__('sys').modules)")
    env = {"PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu", "MPLBACKEND": "svg"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.stdout.strip().splitlines()[-1] == "True False", out.stderr


def test_a_float64_run_restores_the_x64_switch():
    from gexplore.config import make_config
    from gexplore.sweep import run

    assert not jax.config.jax_enable_x64
    results, _ = run(make_config(trials=1, iterations=2, episodes=2, horizon=5, beta=[0.5], alpha=[0.1],
                                 figures=[], x64=True), progress=False)
    assert results["reward"].dtype == "float64"
    assert not jax.config.jax_enable_x64


def test_the_compiled_program_cache_keeps_at_most_its_size(monkeypatch):
    from gexplore import sweep
    from gexplore.config import make_config

    monkeypatch.setattr(sweep, "COMPILED_CACHE_SIZE", 2)
    monkeypatch.setattr(sweep, "_COMPILED", type(sweep._COMPILED)())
    for horizon in (3, 4, 5):
        sweep.compiled_program(make_config(trials=1, iterations=1, episodes=2, horizon=horizon, beta=[0.5],
                                           alpha=[0.1], figures=[]), 1, progress=False)
    assert [key[0].horizon for key in sweep._COMPILED] == [4, 5]


def _python(code: str) -> subprocess.CompletedProcess:
    env = {"PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)


def test_building_a_task_env_prints_none_of_mjx_s_warp_messages_and_restores_stdout():
    out = _python("import sys; before = sys.stdout; from gexplore.config import make_config; "
                  "from gexplore import registry; registry.make_env(make_config()); "
                  "print('mujoco.mjx.warp' in sys.modules, sys.stdout is before)")
    assert out.stdout == "True True\n", out.stdout + out.stderr


def test_the_warp_filter_passes_on_everything_else_the_import_prints():
    out = _python("from gexplore.registry import quiet_warp\n"
                  "with quiet_warp():\n    print('before the import')\n    import mujoco.mjx\n"
                  "print('after the import')")
    assert out.stdout == "before the import\nafter the import\n", out.stdout + out.stderr
