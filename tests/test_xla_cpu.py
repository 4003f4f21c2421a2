"""The sweep's XLA CPU tunings: what each changes in a compiled program, and what it leaves."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import registry
from gexplore import sweep
from gexplore.engine import xla_cpu
from gexplore.config import ConfigError, make_config
from gexplore.records.results import provenance_of


def _normals(key):
    return jax.random.normal(key, (3, 50, 2))


def test_straight_threefry_draws_the_same_numbers_as_the_default_lowering():
    keys = jax.vmap(jax.random.key)(jnp.arange(4))
    default = jax.jit(jax.vmap(_normals)).lower(keys).compile()
    with xla_cpu.straight_threefry():
        lowered = jax.jit(jax.vmap(lambda k: _normals(k) * 1.0)).lower(keys)
    np.testing.assert_array_equal(np.asarray(default(keys)), np.asarray(lowered.compile()(keys)))


def test_straight_threefry_lowers_the_generator_without_a_loop_inside_the_context_only():
    key = jax.random.key(0)
    with xla_cpu.straight_threefry():
        inside = jax.jit(lambda k: _normals(k) + 1.0).lower(key).compile().as_text()
    after = jax.jit(lambda k: _normals(k) + 2.0).lower(key).compile().as_text()
    assert "while" not in inside
    assert "while" in after      # jax's own CPU rule is back


def test_no_ynn_keeps_small_reductions_in_xla_loops():
    x = jnp.ones((600, 7, 2))
    lowered = jax.jit(lambda x: jnp.sum(x * x, axis=-1)).lower(x)
    text = lowered.compile(compiler_options=xla_cpu.compiler_options(("no_ynn",))).as_text()
    assert "__ynn_fusion" not in text


@pytest.mark.parametrize("value, names", [(None, None), ("none", ()), ("threefry", ("threefry",)),
                                          ("no_ynn, threefry", ("no_ynn", "threefry"))])
def test_tunings_on_the_cpu_follow_the_environment_variable(value, names):
    environ = {} if value is None else {xla_cpu.ENV_VAR: value}
    assert xla_cpu.tuning(("threefry",), "cpu", environ) == (("threefry",) if value is None else names)


def test_no_tuning_applies_on_a_gpu():
    assert xla_cpu.tuning(xla_cpu.TUNINGS, "gpu", {}) == ()


def test_an_unknown_tuning_is_an_error_naming_the_variable():
    with pytest.raises(ValueError, match=xla_cpu.ENV_VAR):
        xla_cpu.tuning(xla_cpu.TUNINGS, "cpu", {xla_cpu.ENV_VAR: "threefry,fast"})


def test_a_learner_registered_with_an_unknown_tuning_is_refused():
    with pytest.raises(ConfigError, match="cpu_tuning"):
        registry.register_learner("tuned", "gexplore.pg.learner:make_experiment", "gexplore.pg.config:PGConfig", cpu_tuning=("fast",))


def test_the_policy_gradient_compiles_with_both_tunings_and_reps_with_threefry_only():
    assert registry.learner("pg").cpu_tuning == ("threefry", "no_ynn")
    assert registry.learner("reps").cpu_tuning == ("threefry",)


def test_a_grid_gives_the_same_numbers_with_and_without_the_tunings_to_rounding(monkeypatch):
    cfg = make_config(trials=2, iterations=3, episodes=3, horizon=10, figures=[], beta=[0.0, 0.5, 1.0], alpha=[0.05])
    tuned, _ = sweep.run(cfg, progress=False)
    monkeypatch.setenv(xla_cpu.ENV_VAR, "none")
    plain, _ = sweep.run(cfg, progress=False)
    assert provenance_of(tuned)["xla_cpu_tuning"] == ["threefry", "no_ynn"]
    assert provenance_of(plain)["xla_cpu_tuning"] == []
    np.testing.assert_allclose(tuned["reward"].values, plain["reward"].values, rtol=1e-5, atol=1e-6)
