"""REPS on an env gexplore knows nothing about: its defaults, its checks and its features.

The pendulum settings of :class:`~gexplore.reps.config.REPSConfig` (value features of
[cos x, sin x, xdot], a 2-entry D) fit one observation. On the tasks ``custom``,
``brax:<name>``, ``playground:<name>`` and ``point_mass`` the same table takes the
defaults :data:`ANY_ENV_DEFAULTS` (registered with those tasks) and the value-feature
backend ``value_features = "observation"``: the policy is linear in the observation s
(ds,) itself, a = s^T theta (Sec. 2.1), with ds = ``env.observation_size`` entries of
theta, and the value function uses random Fourier features (Eq. 19) of s.
:func:`env_features` gives the features of either backend, with their sizes, from the
config and the env.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

from gexplore.core import features as feats
from gexplore.reps.config import REPSConfig, check_pendulum_sizes, fail_field, policy_feature_fn

# the defaults of the one [reps] table on any env (registered with its tasks, gexplore.registry)
ANY_ENV_DEFAULTS = {
    "value_features": "observation",  # RFF of the raw observation s
    "bandwidths": (1.0,),             # one bandwidth for every entry of s (or one per entry)
    "d_init": (1.0,),                 # one D entry for every entry of theta: an initial spread of |s| per step
}


def any_env_config(**overrides) -> REPSConfig:
    """The ``[reps]`` settings of REPS on any env: :class:`REPSConfig` with
    :data:`ANY_ENV_DEFAULTS` and ``overrides``."""
    return dataclasses.replace(REPSConfig(), **{**ANY_ENV_DEFAULTS, **overrides})


def check_any_env_section(cfg: REPSConfig, prefix: str = "reps") -> None:
    """What REPS on any env needs of the ``[reps]`` table: the linear policy (the RBF grid
    is the swing-up's) and one ``d_init`` entry with a spherical D. The lengths of
    ``bandwidths`` and ``d_init`` against the env's observation are checked in
    :func:`env_features`. Raises ``ConfigError`` naming the field."""
    if cfg.policy != "linear":
        fail_field(prefix, "policy", '"linear" with value_features = "observation" (a = s^T theta)', cfg.policy)
    if cfg.d_form == "spherical" and len(cfg.d_init) != 1:
        fail_field(prefix, "d_init", "1 finite number > 0 with d_form = 'spherical'", cfg.d_init)


def check_features_section(cfg: REPSConfig, prefix: str = "reps") -> None:
    """The task check of the ``[reps]`` table on every task but the hand (registered with
    them): the sizes its ``value_features`` backend needs,
    :func:`~gexplore.reps.config.check_pendulum_sizes` or :func:`check_any_env_section`."""
    if cfg.value_features == "pendulum":
        check_pendulum_sizes(cfg, prefix)
    else:
        check_any_env_section(cfg, prefix)


class EnvFeatures(NamedTuple):
    """policy: f(s), (ds,) -> (d,); dim: d; bandwidths: (m,) of the value RFF;
    value: phi(params, s), (..., ds) -> (..., k)."""

    policy: Callable
    dim: int
    bandwidths: tuple[float, ...]
    value: Callable


def env_features(cfg: REPSConfig, env, dtype=None) -> EnvFeatures:
    """The policy and value features of ``cfg`` on ``env``, by ``cfg.value_features``.

    ``"observation"``: f(s) = s, d = ds = ``env.observation_size``, and the value
    features are RFF of s with ``bandwidths`` broadcast to ds entries
    (:func:`check_any_env_section`, then the lengths against ds). ``"pendulum"``: the
    pendulum policy's own features and the RFF of [cos x, sin x, xdot] (Sec. 3.3;
    :func:`~gexplore.reps.config.check_pendulum_sizes`).
    """
    if cfg.value_features == "pendulum":
        check_pendulum_sizes(cfg)
        return EnvFeatures(policy_feature_fn(cfg, dtype), cfg.policy_dim, tuple(cfg.bandwidths), feats.pendulum_rff)
    check_any_env_section(cfg)
    ds = env.observation_size
    if not isinstance(ds, int):
        raise ValueError(f"env.observation_size must be an int (a flat observation), got {ds!r}")
    for name in ("bandwidths", "d_init"):
        value = getattr(cfg, name)
        if len(value) not in (1, ds):
            raise ValueError(f"reps.{name} must have 1 or {ds} (env.observation_size) entries, got {value!r}")
    bandwidths = tuple(cfg.bandwidths) * ds if len(cfg.bandwidths) == 1 else tuple(cfg.bandwidths)
    return EnvFeatures(lambda s: s, ds, bandwidths, feats.rff)
