"""What every learner builds on: the Experiment contract (:mod:`~gexplore.core.experiment`),
the one rollout of a linear policy under an exploration process (:mod:`~gexplore.core.rollout`),
policies a = phi(s)^T Theta (:mod:`~gexplore.core.policies`) and their features
(:mod:`~gexplore.core.features`). Import the modules themselves."""

__all__ = ["experiment", "features", "policies", "rollout"]
