"""Grouped vmaps (gexplore.numerics.batching): a function with per-cell solver loops gives the
same results under vmap as a plain vmap, in groups, for any batch shape."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore.numerics import batching
from gexplore.reps import REPSConfig


def halvings(x, floor):
    """Steps of a while loop that halves x until it is below floor: a per-cell loop
    length that differs from cell to cell. Returns (steps, the final x)."""

    def cond(c):
        return c[1] >= floor

    def body(c):
        return c[0] + 1, c[1] / 2.0

    return jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), x))


CELLS = jnp.asarray([1.0, 300.0, 7.0, 2.0**20, 0.5, 64.0, 3.0, 1e3, 9.0, 1.0, 2.0, 5e4, 12.0])


@pytest.mark.parametrize("group", [1, 4, 7, 13, 50])
def test_grouped_vmap_equals_a_plain_vmap_for_every_group_size(group):
    plain = jax.jit(jax.vmap(halvings, in_axes=(0, None)))(CELLS, 1.0)
    grouped = jax.jit(jax.vmap(batching.grouped(halvings, group), in_axes=(0, None)))(CELLS, 1.0)
    np.testing.assert_array_equal(np.asarray(grouped[0]), np.asarray(plain[0]))
    np.testing.assert_array_equal(np.asarray(grouped[1]), np.asarray(plain[1]))


def test_nested_vmaps_are_merged_into_one_batch_of_cells():
    cells = CELLS[:12].reshape(3, 4)
    floors = jnp.asarray([1.0, 2.0, 8.0])
    fn = batching.grouped(halvings, 5)
    got = jax.jit(jax.vmap(jax.vmap(fn, in_axes=(0, None)), in_axes=(0, 0)))(cells, floors)
    want = jax.vmap(jax.vmap(halvings, in_axes=(0, None)), in_axes=(0, 0))(cells, floors)
    np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(want[0]))


def test_an_unvmapped_call_is_the_function_itself():
    steps, x = jax.jit(batching.grouped(halvings, 7))(jnp.float32(300.0), 1.0)
    assert int(steps) == 9 and float(x) == 300.0 / 2**9


def test_pytree_arguments_and_results_keep_their_structure():
    fn = batching.grouped(lambda p: {"sum": p["a"] + p["b"], "a": p["a"]}, 2)
    out = jax.vmap(fn)({"a": jnp.arange(5.0), "b": jnp.ones(5)})
    np.testing.assert_array_equal(np.asarray(out["sum"]), np.arange(5.0) + 1.0)
    assert out["a"].shape == (5,)


def test_the_automatic_group_on_a_cpu_is_cpu_group_cells():
    assert jax.default_backend() == "cpu"
    assert batching.group_size(0, 70) == batching.CPU_GROUP
    assert batching.group_size(0, 3) == 3
    assert batching.group_size(10, 70) == 10


def test_a_negative_group_is_refused():
    with pytest.raises(ValueError, match="group must be >= 0"):
        batching.group_size(-1, 10)


def test_config_refuses_a_negative_solver_group():
    with pytest.raises(ValueError, match="solver_group"):
        REPSConfig(solver_group=-1).validate()


def test_hand_config_refuses_a_negative_rollout_group():
    from gexplore.reps.hand import hand_config

    with pytest.raises(ValueError, match="rollout_group"):
        hand_config(rollout_group=-1).validate()


def test_an_automatic_group_on_a_cpu_takes_the_given_cpu_size():
    assert batching.group_size(0, 5, cpu_group=2) == 2
    assert batching.group_size(0, 5, cpu_group=9) == 5
