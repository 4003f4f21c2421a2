"""Tactile hand environment (paper Sec. 3.7): MJCF model, tactile arrays, grips, env."""

from gexplore.envs.hand.env import HORIZON, ConfiguredTactileHand, HandConfig, HandPhysics, TactileHand
from gexplore.envs.hand.grips import GRIP_NAMES, balanced_grip_pairs, load_grips
from gexplore.envs.hand.tactile import TactileSettings

__all__ = [
    "HORIZON",
    "ConfiguredTactileHand",
    "HandConfig",
    "GRIP_NAMES",
    "HandPhysics",
    "TactileHand",
    "TactileSettings",
    "balanced_grip_pairs",
    "load_grips",
]
