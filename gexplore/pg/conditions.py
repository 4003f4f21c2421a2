"""One exploration condition of a baseline comparison (``[[pg.conditions]]``, Fig. 1b).

A :class:`Condition` names a process of the table and sets its parameters; the policy
gradient compares conditions in one grid (:func:`gexplore.pg.learner.condition_set`).
"""

from __future__ import annotations

import dataclasses

from gexplore.processes.table import get_process, process_names

# the parameter fields a condition can set (each process takes some of them)
PARAMETER_FIELDS = ("beta", "n", "noise_std", "color_exponent", "reversion_rate")


@dataclasses.dataclass(frozen=True)
class Condition:
    """One exploration scheme of a baseline comparison (``[[pg.conditions]]``).

    scheme: a process of :mod:`gexplore.processes.table`: ``"chain"`` (Eq. 5, the proposed method), ``"white"``
      / ``"coherent"`` (additive Gaussian action noise, independent / AR(1) with
      coherence beta), ``"piecewise"`` (theta redrawn every n steps), ``"colored"``
      (1/f^c action noise), ``"ou"`` (Ornstein-Uhlenbeck action noise),
      ``"smooth_chain"`` (second-order chain, :mod:`gexplore.processes.smooth_chain`).
    beta: coherence; chain: [0, 1]; coherent: (0, 1]; smooth_chain: [0, 1], the chain's
      coherence whose correlation time it matches.
    n: piecewise block length, an integer >= 1 (n >= horizon: one block).
    noise_std: action-noise standard deviation > 0 (default ``pg.action_noise_std``);
      for OU the stationary one.
    color_exponent: colored noise's c in [0, 2] (power spectral density ~ 1/f^c).
    reversion_rate: OU kappa > 0 in 1/s; the per-step correlation is exp(-kappa dt)
      with dt = ``env.dt``.
    label: the condition's coordinate in results and figures (default from the fields,
      e.g. ``"piecewise n=5"``); labels must be unique.

    A field the scheme does not take is an error, as is a missing required one; the
    ranges are the process's (:class:`gexplore.processes.base.ParamField`).
    """

    scheme: str
    beta: float | None = None
    n: int | None = None
    noise_std: float | None = None
    color_exponent: float | None = None
    reversion_rate: float | None = None
    label: str | None = None

    def validate(self, prefix: str = "condition") -> None:
        if self.scheme not in process_names():
            raise ValueError(f"{prefix}.scheme must be one of {process_names()}, got {self.scheme!r}")
        process = get_process(self.scheme)
        allowed = process.field_names()
        for name in PARAMETER_FIELDS:
            if getattr(self, name) is not None and name not in allowed:
                raise ValueError(f"{prefix}.{name} does not apply to scheme {self.scheme!r} "
                                 f"(its fields: {', '.join(allowed)})")
        for field in process.fields:
            if field.name not in PARAMETER_FIELDS:
                raise ValueError(f"{prefix}.scheme {self.scheme!r} takes a field {field.name!r} that a condition "
                                 f"cannot set (conditions set {', '.join(PARAMETER_FIELDS)})")
            value = getattr(self, field.name)
            if value is None and field.fallback is None:
                raise ValueError(f"{prefix}.{field.name} is required for scheme {self.scheme!r}")
            if value is not None:
                field.check(value, prefix, f" for scheme {self.scheme!r}")
        if self.label is not None and not self.label.strip():
            raise ValueError(f"{prefix}.label must be a non-empty string")

    def values(self, action_noise_std: float) -> dict:
        """The process's fields with fallbacks filled in (noise_std from
        ``pg.action_noise_std``), in summary order."""
        fallbacks = {"action_noise_std": action_noise_std}
        out = {}
        for field in get_process(self.scheme).fields:
            value = getattr(self, field.name)
            out[field.name] = fallbacks[field.fallback] if value is None else value
        return out

    def name(self) -> str:
        """The label: ``label`` if given, else the scheme and its explicit fields."""
        if self.label is not None:
            return self.label
        parts = [f"{f.symbol or f.name}={getattr(self, f.name):g}" for f in get_process(self.scheme).fields
                 if getattr(self, f.name) is not None]
        return " ".join([self.scheme] + parts)
