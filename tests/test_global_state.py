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
