"""The sweep's XLA compiler options on a GPU."""

import jax
import jax.numpy as jnp
import pytest

from gexplore.engine import xla_gpu


def test_no_option_applies_on_the_cpu():
    assert xla_gpu.compiler_options("cpu", {}) == {}


def test_a_gpu_program_compiles_without_autotuning_by_default():
    assert xla_gpu.compiler_options("gpu", {}) == {"xla_gpu_autotune_level": 0}


def test_the_environment_variable_sets_the_autotune_level():
    assert xla_gpu.compiler_options("cuda", {xla_gpu.ENV_VAR: "4"}) == {"xla_gpu_autotune_level": 4}


@pytest.mark.parametrize("value", ["5", "fast", ""])
def test_a_level_outside_0_to_4_is_an_error_naming_the_variable(value):
    with pytest.raises(ValueError, match=xla_gpu.ENV_VAR):
        xla_gpu.compiler_options("gpu", {xla_gpu.ENV_VAR: value})


def test_xla_knows_the_option_by_its_name():
    lowered = jax.jit(lambda x: x @ x).lower(jnp.ones((3, 3)))
    compiled = lowered.compile(compiler_options=xla_gpu.compiler_options("gpu", {}))
    assert float(compiled(jnp.ones((3, 3)))[0, 0]) == 3.0
