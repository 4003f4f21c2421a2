"""REPS on an env gexplore knows nothing about: its settings and its features.

The pendulum settings of :class:`~gexplore.reps.config.REPSConfig` (value features of
[cos x, sin x, xdot], a 2-entry D) fit one observation. :class:`AnyEnvREPSConfig` is
the ``[reps]`` section of the tasks ``custom``, ``brax:<name>``, ``playground:<name>``
and ``point_mass``: the policy is linear in the observation s (ds,) itself, a = s^T theta
(Sec. 2.1), with ds = ``env.observation_size`` entries of theta, and the value function
uses random Fourier features (Eq. 19) of s. :func:`env_features` gives both, with their
sizes, from the config and the env.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

from gexplore.core import features as feats
from gexplore.fields import field
from gexplore.reps.config import REPSConfig, check_pendulum_sizes, fail_field, policy_feature_fn


@dataclasses.dataclass(frozen=True)
class AnyEnvREPSConfig(REPSConfig):
    """:class:`REPSConfig` with defaults for any observation (the other fields as there;
    its checks too, the sizes aside: :meth:`check_sizes`).

    bandwidths: RFF bandwidths of the value features on the raw observation: one
      number for every entry of s, or one per entry (ds numbers) (1.0).
    d_init: initial diagonal of D: one number for every entry of theta, or ds
      numbers (1.0: an initial action spread of |s| per step).
    policy: ``"linear"`` only (a = s^T theta).
    """

    bandwidths: tuple[float, ...] = field((1.0,), low=0.0, low_open=True, length=(1, None),
                                          doc="RFF bandwidths on the raw observation: one for all entries, or one each")
    policy: str = field("linear", choices=("linear",), doc="a = s^T theta")
    d_init: tuple[float, ...] = field((1.0,), low=0.0, low_open=True, length=(1, None),
                                      doc="initial diagonal of D: one number for all entries of theta, or one each")

    @property
    def policy_dim(self) -> int:
        raise AttributeError("AnyEnvREPSConfig.policy_dim is the env's observation_size (env_features)")

    def validate(self, prefix: str = "reps") -> None:
        """:meth:`REPSConfig.validate`, then :meth:`check_sizes`."""
        super().validate(prefix)
        self.check_sizes(prefix)

    def check_sizes(self, prefix: str = "reps") -> None:
        """A spherical D has one ``d_init`` entry; the lengths of ``bandwidths`` and
        ``d_init`` are checked against the env in :func:`env_features`."""
        if self.d_form == "spherical" and len(self.d_init) != 1:
            fail_field(prefix, "d_init", "1 finite number > 0 with d_form = 'spherical'", self.d_init)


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
        check_pendulum_sizes(cfg)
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
