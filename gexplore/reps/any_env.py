"""REPS on an env gexplore knows nothing about: its settings and its features.

The pendulum settings of :class:`~gexplore.reps.learner.REPSConfig` (value features of
[cos x, sin x, xdot], a 2-entry D) fit one observation. :class:`AnyEnvREPSConfig` is
the ``[reps]`` section of the tasks ``custom``, ``brax:<name>``, ``playground:<name>``
and ``point_mass``: the policy is linear in the observation s (ds,) itself, a = s^T theta
(Sec. 2.1), with ds = ``env.observation_size`` entries of theta, and the value function
uses random Fourier features (Eq. 19) of s. :func:`env_features` gives both, with their
sizes, from the config and the env.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

from gexplore.core import features as feats
from gexplore.reps.config import REPSConfig, policy_feature_fn


@dataclasses.dataclass(frozen=True)
class AnyEnvREPSConfig(REPSConfig):
    """:class:`REPSConfig` with defaults for any observation (the other fields as there).

    bandwidths: RFF bandwidths of the value features on the raw observation: one
      number for every entry of s, or one per entry (ds numbers) (1.0).
    d_init: initial diagonal of D: one number for every entry of theta, or ds
      numbers (1.0: an initial action spread of |s| per step).
    policy: ``"linear"`` only (a = s^T theta).
    """

    bandwidths: tuple[float, ...] = (1.0,)
    d_init: tuple[float, ...] = (1.0,)

    @property
    def policy_dim(self) -> int:
        raise AttributeError("AnyEnvREPSConfig.policy_dim is the env's observation_size (env_features)")

    def validate(self, prefix: str = "reps") -> None:
        """Raises ``ValueError`` naming the first field outside its allowed range; the
        lengths of ``bandwidths`` and ``d_init`` are checked against the env in
        :func:`env_features`."""
        if self.policy != "linear":
            raise ValueError(f"{prefix}.policy must be 'linear' (a = s^T theta) on this task, got {self.policy!r}")
        if not isinstance(self.bandwidths, tuple) or len(self.bandwidths) < 1 or any(
                not (b > 0 and math.isfinite(b)) for b in self.bandwidths):
            raise ValueError(f"{prefix}.bandwidths must be one or more finite numbers > 0, got {self.bandwidths!r}")
        if not isinstance(self.d_init, tuple) or len(self.d_init) < 1:
            raise ValueError(f"{prefix}.d_init must be one or more finite numbers > 0, got {self.d_init!r}")
        if self.d_form == "spherical" and len(self.d_init) != 1:
            raise ValueError(f"{prefix}.d_init must be 1 finite number > 0 with d_form = 'spherical', got {self.d_init!r}")
        # every other field as REPSConfig checks it (its pendulum-sized fields stood in)
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(REPSConfig)}
        REPSConfig(**{**values, "bandwidths": (1.0, 1.0, 1.0), "d_init": (self.d_init[0],)}).validate(prefix)
        lo, hi = self.log_d_bounds
        for d in self.d_init:
            if not (d > 0 and math.isfinite(d)) or not lo <= math.log(d) <= hi:
                raise ValueError(f"{prefix}.d_init must be finite numbers > 0 within exp(log_d_bounds) = "
                                 f"[{math.exp(lo):.3g}, {math.exp(hi):.3g}], got {self.d_init!r}")


class EnvFeatures(NamedTuple):
    """policy: f(s), (ds,) -> (d,); dim: d; bandwidths: (m,) of the value RFF;
    value: phi(params, s), (..., ds) -> (..., k)."""

    policy: Callable
    dim: int
    bandwidths: tuple[float, ...]
    value: Callable


def env_features(cfg: REPSConfig, env, dtype=None) -> EnvFeatures:
    """The policy and value features of ``cfg`` on ``env``.

    For an :class:`AnyEnvREPSConfig`: f(s) = s, d = ds = ``env.observation_size``, and the
    value features are RFF of s with ``bandwidths`` broadcast to ds entries. For a
    pendulum :class:`REPSConfig`: its own policy features and the RFF of
    [cos x, sin x, xdot] (Sec. 3.3).
    """
    if not isinstance(cfg, AnyEnvREPSConfig):
        return EnvFeatures(policy_feature_fn(cfg, dtype), cfg.policy_dim, tuple(cfg.bandwidths), feats.pendulum_rff)
    ds = env.observation_size
    if not isinstance(ds, int):
        raise ValueError(f"env.observation_size must be an int (a flat observation), got {ds!r}")
    for name in ("bandwidths", "d_init"):
        value = getattr(cfg, name)
        if len(value) not in (1, ds):
            raise ValueError(f"reps.{name} must have 1 or {ds} (env.observation_size) entries, got {value!r}")
    bandwidths = tuple(cfg.bandwidths) * ds if len(cfg.bandwidths) == 1 else tuple(cfg.bandwidths)
    return EnvFeatures(lambda s: s, ds, bandwidths, feats.rff)
