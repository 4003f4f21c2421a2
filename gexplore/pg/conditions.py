"""One exploration condition of a baseline comparison (``[[pg.conditions]]``, Fig. 1b).

A :class:`Condition` names a process of the table and sets its parameters; the policy
gradient compares conditions in one grid (:func:`gexplore.pg.learner.condition_set`).
"""

from __future__ import annotations

import dataclasses

from gexplore import processes as ex
from gexplore.pg.scores import SCHEMES, SCHEME_FIELDS

# every parameter field of a condition -> its symbol in default labels
_LABEL_SYMBOLS = {"beta": "beta", "n": "n", "noise_std": "sigma", "color_exponent": "c",
                  "reversion_rate": "kappa"}
_PARAMETER_FIELDS = tuple(_LABEL_SYMBOLS)


@dataclasses.dataclass(frozen=True)
class Condition:
    """One exploration scheme of a baseline comparison (``[[pg.conditions]]``).

    scheme: one of ``SCHEMES``: ``"chain"`` (Eq. 5, the proposed method), ``"white"``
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

    A field the scheme does not take is an error, as is a missing required one.
    """

    scheme: str
    beta: float | None = None
    n: int | None = None
    noise_std: float | None = None
    color_exponent: float | None = None
    reversion_rate: float | None = None
    label: str | None = None

    def validate(self, prefix: str = "condition") -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"{prefix}.scheme must be one of {SCHEMES}, got {self.scheme!r}")
        allowed = SCHEME_FIELDS[self.scheme]
        for name in _PARAMETER_FIELDS:
            value = getattr(self, name)
            if value is not None and name not in allowed:
                raise ValueError(f"{prefix}.{name} does not apply to scheme {self.scheme!r} "
                                 f"(its fields: {', '.join(allowed)})")
            if value is None and name in allowed and name != "noise_std":
                raise ValueError(f"{prefix}.{name} is required for scheme {self.scheme!r}")
        checks = {
            "beta": lambda v: ((0.0 <= v <= 1.0, "[0, 1]") if self.scheme in ("chain", "smooth_chain")
                               else (0.0 < v <= 1.0, "(0, 1]")),
            "n": lambda v: (v >= 1, "an integer >= 1"),
            "noise_std": lambda v: (0.0 < v < float("inf"), "finite and > 0"),
            "color_exponent": lambda v: (0.0 <= v <= ex.MAX_COLOR_EXPONENT, f"[0, {ex.MAX_COLOR_EXPONENT:g}]"),
            "reversion_rate": lambda v: (0.0 < v < float("inf"), "finite and > 0 (1/s)"),
        }
        for name in allowed:
            value = getattr(self, name)
            if value is None:
                continue
            ok, allowed_range = checks[name](value)
            if not ok:
                raise ValueError(f"{prefix}.{name} must be {allowed_range} for scheme {self.scheme!r}, got {value}")
        if self.label is not None and not self.label.strip():
            raise ValueError(f"{prefix}.label must be a non-empty string")

    def values(self, action_noise_std: float) -> dict:
        """The scheme's fields with defaults filled in (noise_std), in summary order."""
        out = {}
        for name in SCHEME_FIELDS[self.scheme]:
            value = getattr(self, name)
            out[name] = action_noise_std if (name == "noise_std" and value is None) else value
        return out

    def name(self) -> str:
        """The label: ``label`` if given, else the scheme and its explicit fields."""
        if self.label is not None:
            return self.label
        parts = [f"{_LABEL_SYMBOLS[k]}={getattr(self, k):g}" for k in SCHEME_FIELDS[self.scheme]
                 if getattr(self, k) is not None]
        return " ".join([self.scheme] + parts)
