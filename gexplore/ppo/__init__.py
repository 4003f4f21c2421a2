"""PPO with the beta chain as its exploration (``learner = "ppo"``): settings
(:mod:`~gexplore.ppo.config`), networks and observation normalisation
(:mod:`~gexplore.ppo.networks`), exploration schemes (:mod:`~gexplore.ppo.exploration`),
the exact and marginal action densities (:mod:`~gexplore.ppo.likelihood`), GAE and the
clipped loss (:mod:`~gexplore.ppo.loss`) and the experiment (:mod:`~gexplore.ppo.learner`).
"""

from gexplore.ppo.config import (
    EXPLORATIONS,
    LIKELIHOODS,
    PPOConfig,
)
from gexplore.ppo.learner import (
    SUMMARY_CURVES,
    PPOState,
    env_steps_per_iteration,
    make_experiment,
)
from gexplore.ppo.likelihood import (
    episode_log_prob,
)

__all__ = [
    "EXPLORATIONS",
    "LIKELIHOODS",
    "PPOConfig",
    "SUMMARY_CURVES",
    "PPOState",
    "env_steps_per_iteration",
    "make_experiment",
    "episode_log_prob",
]
