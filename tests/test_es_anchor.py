"""benchmarks/es_anchor.py: brax's ES with the hidden layers and activation of a gexplore
ES config."""

import importlib

import jax
import jax.numpy as jnp


def test_the_anchor_builds_brax_es_networks_of_the_given_hidden_sizes_and_activation():
    anchor = importlib.import_module("benchmarks.es_anchor")
    nets = anchor.network_factory([8, 4], "tanh")(3, 2)
    params = nets.policy_network.init(jax.random.PRNGKey(0))
    kernels = [layer["kernel"].shape for layer in params["params"].values()]
    assert kernels == [(3, 8), (8, 4), (4, 4)]      # the output: mean and scale of 2 actions
    obs = jnp.asarray([0.3, -1.0, 2.0])
    layers = list(params["params"].values())
    h = obs
    for layer in layers[:-1]:
        h = jnp.tanh(h @ layer["kernel"] + layer["bias"])
    out = h @ layers[-1]["kernel"] + layers[-1]["bias"]
    assert jnp.allclose(nets.policy_network.apply(None, params, obs), out, atol=1e-5)
