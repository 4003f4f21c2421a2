"""Tactile hand environment (paper Sec. 3.7): the MJCF model and env (:mod:`~gexplore.envs.hand.env`),
tactile arrays (:mod:`~gexplore.envs.hand.tactile`) and grips (:mod:`~gexplore.envs.hand.grips`).
Import the modules themselves: ``grips`` alone needs no MuJoCo."""

__all__ = ["env", "grips", "tactile"]
