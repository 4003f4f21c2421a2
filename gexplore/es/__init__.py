"""Parameter-space evolution strategies over all the weights of an MLP policy, with the
beta chain of Eq. 5 exploring within each episode (``learner = "es"``).

The settings (:mod:`~gexplore.es.config`), the network and its flat weights
(:mod:`~gexplore.es.network`), the running observation statistics
(:mod:`gexplore.core.obs_stats`), fitness shaping (:mod:`~gexplore.es.shaping`), the noise
paths and the parameter-path gradient (:mod:`~gexplore.es.gradient`) and the experiment
(:mod:`~gexplore.es.learner`). beta = 0 is plain ES / ARS-style episode noise; beta = 1
draws fresh weights every step. This package offers their public names.
"""

from gexplore.es.config import ESConfig
from gexplore.es.gradient import (
    chain_path_driver,
    credit_weights,
    episode_keys,
    path_gradient,
    path_key,
    returns_to_go,
)
from gexplore.es.learner import (ESState, env_steps_per_iteration, es_gradient, es_network, make_experiment,
                                 optimizer, sample_episodes)
from gexplore.es.network import MLP, Network, NetworkPolicy, network
from gexplore.core.obs_stats import ObsStats, init_stats, normaliser, update_stats
from gexplore.es.shaping import centered_ranks, shaped

__all__ = [
    "ESConfig",
    "chain_path_driver",
    "credit_weights",
    "episode_keys",
    "path_gradient",
    "path_key",
    "returns_to_go",
    "ESState",
    "env_steps_per_iteration",
    "es_gradient",
    "es_network",
    "make_experiment",
    "optimizer",
    "sample_episodes",
    "MLP",
    "Network",
    "NetworkPolicy",
    "network",
    "ObsStats",
    "init_stats",
    "normaliser",
    "update_stats",
    "centered_ranks",
    "shaped",
]
