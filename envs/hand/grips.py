"""The three goal grips of the in-hand task (paper Sec. 3.7) and their data file.

Grips, in this order everywhere:
  0 "three_finger":  thumb opposed to index and middle finger,
  1 "index_lifted":  thumb and middle finger hold the block, index finger lifted,
  2 "middle_lifted": thumb and index finger hold the block, middle finger lifted.

Each grip is a demonstration recorded by `python -m gexplore.envs.hand.make_grips` in this same
simulator: the scripted controller drives the PD targets to the grip, lets the hand
settle, and records the settled state. The file `grips.json` (plain JSON, no pickle)
holds, per grip g:

  pd_targets[g]  (3,)      PD targets of (thumb, index, middle) proximal joints (rad)
  qpos[g]        (13,)     settled generalised positions (6 hinges, block free joint)
  qvel[g]        (12,)     settled generalised velocities
  ctrl[g]        (3,)      the PD torques (N m) acting in that state (so that a reset
                           reproduces its contact forces exactly)
  joints[g]      (6,)      j_d: the six hinge angles (thumb, index, middle; proximal,
                           distal), the joint-space target of the reward
  tactile[g]     (3, 18)   z_d: the tactile arrays, the sensor-space target
  contact[g]     (3,)      which tips touch the block (thumb, index, middle)

plus the settings it was recorded with (PD gains, tactile constants) and the SHA-256
of hand.xml, so that the env can refuse targets recorded for another model.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

GRIP_NAMES = ("three_finger", "index_lifted", "middle_lifted")
N_GRIPS = len(GRIP_NAMES)
GRIPS_PATH = os.path.join(os.path.dirname(__file__), "grips.json")
XML_PATH = os.path.join(os.path.dirname(__file__), "hand.xml")
FORMAT_VERSION = 1


def xml_sha256(path: str = XML_PATH) -> str:
    """SHA-256 hex digest of the model file the grips belong to."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


@dataclasses.dataclass(frozen=True)
class GripSet:
    """Recorded demonstrations of the goal grips (shapes in the module docstring,
    with a leading grip axis of size 3)."""

    names: tuple[str, ...]
    pd_targets: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    joints: np.ndarray
    tactile: np.ndarray
    contact: np.ndarray
    settings: dict[str, Any]
    model_sha256: str

    def __post_init__(self):
        shapes = {
            "pd_targets": (N_GRIPS, 3),
            "qpos": (N_GRIPS, 13),
            "qvel": (N_GRIPS, 12),
            "ctrl": (N_GRIPS, 3),
            "joints": (N_GRIPS, 6),
            "tactile": (N_GRIPS, 3, 18),
            "contact": (N_GRIPS, 3),
        }
        for name, shape in shapes.items():
            value = getattr(self, name)
            if np.shape(value) != shape:
                raise ValueError(f"grips field {name} must have shape {shape}; got {np.shape(value)}")
            if name != "contact" and not np.all(np.isfinite(value)):
                raise ValueError(f"grips field {name} has non-finite values")
        if tuple(self.names) != GRIP_NAMES:
            raise ValueError(f"grips field names must be {GRIP_NAMES}; got {tuple(self.names)}")

    def to_json(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "names": list(self.names),
            "model_sha256": self.model_sha256,
            "settings": self.settings,
            "pd_targets": np.asarray(self.pd_targets, float).tolist(),
            "qpos": np.asarray(self.qpos, float).tolist(),
            "qvel": np.asarray(self.qvel, float).tolist(),
            "ctrl": np.asarray(self.ctrl, float).tolist(),
            "joints": np.asarray(self.joints, float).tolist(),
            "tactile": np.asarray(self.tactile, float).tolist(),
            "contact": np.asarray(self.contact, bool).tolist(),
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> "GripSet":
        if obj.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"grips file format_version must be {FORMAT_VERSION}; got {obj.get('format_version')!r}"
            )
        return cls(
            names=tuple(obj["names"]),
            pd_targets=np.asarray(obj["pd_targets"], np.float64),
            qpos=np.asarray(obj["qpos"], np.float64),
            qvel=np.asarray(obj["qvel"], np.float64),
            ctrl=np.asarray(obj["ctrl"], np.float64),
            joints=np.asarray(obj["joints"], np.float64),
            tactile=np.asarray(obj["tactile"], np.float64),
            contact=np.asarray(obj["contact"], bool),
            settings=dict(obj["settings"]),
            model_sha256=str(obj["model_sha256"]),
        )


def load_grips(path: str = GRIPS_PATH) -> GripSet:
    """Loads the grips file (JSON; never pickle)."""
    with open(path, "r", encoding="utf-8") as f:
        return GripSet.from_json(json.load(f))


def save_grips(grips: GripSet, path: str = GRIPS_PATH) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(grips.to_json(), f, indent=1)
        f.write("\n")


def balanced_grip_pairs(key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """(start, target) grip indices for a batch of n rollouts, each target equally often.

    Paper Sec. 3.7: "a start grip and target grip are selected such that each target
    grip is used equally often". Rollout i gets target i mod 3 and start
    (target + 1 + (i // 3) mod 2) mod 3, so start != target and, for n a multiple of 6,
    every ordered pair (start, target) occurs n / 6 times; for n a multiple of 3 every
    target occurs exactly n / 3 times. The assignment is then shuffled with `key`.

    Args:
      key: PRNG key.
      n: batch size (static, >= 1).

    Returns:
      start, target: (n,) int32 arrays.
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1; got {n!r}")
    i = np.arange(n)
    target = i % N_GRIPS
    start = (target + 1 + (i // N_GRIPS) % 2) % N_GRIPS
    perm = jax.random.permutation(key, n)
    return jnp.asarray(start, jnp.int32)[perm], jnp.asarray(target, jnp.int32)[perm]
