"""The PG's step scaled by the spread of the episode returns (pg.gradient_scale, as ARS)."""

import jax.numpy as jnp
import numpy as np
import pytest

from gexplore import sweep
from gexplore.config import ConfigError, make_config
from gexplore.pg.config import PGConfig
from gexplore.pg.learner import scaled_gradient

GRAD = jnp.array([2.0, -4.0, 1.0])
# three episodes of four steps: returns 4, 2 and 0, std sqrt(8/3)
REWARDS = jnp.array([[1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])


def test_without_scaling_the_gradient_is_applied_as_it_is():
    grad, floored = scaled_gradient(GRAD, REWARDS, PGConfig())
    np.testing.assert_array_equal(grad, GRAD)
    assert floored is None


def test_return_std_divides_the_gradient_by_the_spread_of_the_episode_returns():
    grad, floored = scaled_gradient(GRAD, REWARDS, PGConfig(gradient_scale="return_std"))
    np.testing.assert_allclose(grad, GRAD / np.std([4.0, 2.0, 0.0]), rtol=1e-6)
    assert float(floored) == 0.0


def test_returns_closer_than_the_floor_divide_by_the_floor_and_count():
    same = jnp.ones((3, 4))
    grad, floored = scaled_gradient(GRAD, same, PGConfig(gradient_scale="return_std", return_std_floor=0.5))
    np.testing.assert_allclose(grad, GRAD / 0.5, rtol=1e-6)
    assert float(floored) == 1.0


def test_an_unknown_scale_is_refused_naming_the_field():
    with pytest.raises(ConfigError, match=r"pg\.gradient_scale"):
        make_config(pg={"gradient_scale": "adam"})


def test_the_floor_without_return_std_is_an_inert_field():
    with pytest.raises(ConfigError, match=r"pg\.return_std_floor is read only with pg\.gradient_scale"):
        make_config(pg={"return_std_floor": 0.1})


@pytest.mark.parametrize("learn_beta", [False, True])
def test_a_scaled_run_counts_the_floor_as_a_health_metric(learn_beta):
    """With a fixed beta and with a learned one (whose mu step is scaled the same way)."""
    cfg = make_config(trials=1, iterations=2, episodes=3, horizon=5, beta=[0.0, 1.0], alpha=[0.01], figures=[],
                      pg={"gradient_scale": "return_std", "learn_beta": learn_beta})
    results, summary = sweep.run(cfg, progress=False)
    assert "health_return_std_floor" in results
    assert "health_return_std_floor" in summary["health"]["metrics"]
