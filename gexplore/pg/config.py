"""The settings of the policy-gradient learner (``[pg]``, Sec. 2.1 and 3.1)."""

from __future__ import annotations

import dataclasses

from gexplore.processes.table import beta_processes
from gexplore.pg.conditions import Condition

ESTIMATORS = ("action", "parameter")

@dataclasses.dataclass(frozen=True)
class PGConfig:
    """Settings of the policy-gradient learner (Sec. 2.1, 3.1).

    estimator: ``"action"`` (prefix action likelihood, the paper's) or ``"parameter"``
      (parameter-path likelihood).
    beta_switch: below this beta the action estimator uses the parameter-path scores
      (see module docstring); in [0, 1). Default 1e-6. A ``smooth_chain`` condition
      switches where its innovation variance is below the chain's at this beta
      (:func:`gexplore.processes.smooth_chain.uses_parameter_scores`; beta < 0.004 at 1e-6).
    param_std: Sigma_theta = param_std^2 I (the paper: 1).
    mean_init: initial value of every entry of mu (the paper: 0).
    action_noise_std: standard deviation of the action-noise baselines when a condition
      does not set ``noise_std`` (see the module docstring for the default 9.03).
    conditions: exploration schemes to compare (:class:`Condition`). Empty (default):
      the grid is beta x alpha over the chain. Given: the grid is condition x alpha,
      ``beta`` is not an axis, and each condition names its scheme and parameters.
    learn_beta: learn beta with mu (:mod:`gexplore.pg.learned_beta`); the grid is then
      beta x alpha x beta_alpha and its ``beta`` is the initial value.
    beta_min: lower bound of the learned beta, in (0, 1): beta = beta_min +
      (1 - beta_min) sigmoid(u) with u learned.
    beta_alpha: step sizes > 0 of u (a grid axis with ``learn_beta``).
    beta_init_margin: in (0, 0.5); an initial (beta - beta_min) / (1 - beta_min) outside
      [m, 1 - m] (no finite u, e.g. beta = 1) is moved to it; metric ``beta_init_moved``.
    beta_per_parameter: one learned beta per parameter dimension (needs ``learn_beta``).
    scheme: the process of the plain beta grid (no ``conditions``): ``"chain"`` (Eq. 5)
      or ``"smooth_chain"`` (:mod:`gexplore.processes.smooth_chain`, matched in correlation time).
    """

    estimator: str = "action"
    beta_switch: float = 1e-6
    param_std: float = 1.0
    mean_init: float = 0.0
    action_noise_std: float = 9.03
    conditions: tuple[Condition, ...] = ()
    learn_beta: bool = False
    beta_min: float = 0.01
    beta_alpha: tuple[float, ...] = (0.01,)
    beta_init_margin: float = 0.01
    beta_per_parameter: bool = False
    scheme: str = "chain"

    def validate(self, prefix: str = "pg") -> None:
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"{prefix}.estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if not 0.0 <= self.beta_switch < 1.0:
            raise ValueError(f"{prefix}.beta_switch must lie in [0, 1), got {self.beta_switch}")
        if not self.param_std > 0.0:
            raise ValueError(f"{prefix}.param_std must be > 0, got {self.param_std}")
        if not 0.0 < self.action_noise_std < float("inf"):
            raise ValueError(f"{prefix}.action_noise_std must be finite and > 0, got {self.action_noise_std}")
        _check_learned_beta(self, prefix)
        if self.scheme not in beta_processes() or self.scheme != PGConfig.scheme and (self.conditions or self.learn_beta):
            raise ValueError(f"{prefix}.scheme must be one of {beta_processes()}, and 'chain' with conditions "
                             f"or learn_beta (each condition names its scheme), got {self.scheme!r}")
        seen = {}
        for i, cond in enumerate(self.conditions):
            if not isinstance(cond, Condition):
                raise ValueError(f"{prefix}.conditions[{i}] must be a table with a scheme, got {cond!r}")
            cond.validate(f"{prefix}.conditions[{i}]")
            label = cond.name()
            if label in seen:
                raise ValueError(f"{prefix}.conditions[{i}].label {label!r} repeats conditions[{seen[label]}]; "
                                 f"labels must be unique (set label = ...)")
            seen[label] = i


def _check_learned_beta(c: PGConfig, prefix: str) -> None:
    if not 0.0 < c.beta_min < 1.0:
        raise ValueError(f"{prefix}.beta_min must lie in (0, 1), got {c.beta_min}")
    if not 0.0 < c.beta_init_margin < 0.5:
        raise ValueError(f"{prefix}.beta_init_margin must lie in (0, 0.5), got {c.beta_init_margin}")
    if not c.beta_alpha or not all(0.0 < a < float("inf") for a in c.beta_alpha):
        raise ValueError(f"{prefix}.beta_alpha must list step sizes, each finite and > 0, got {list(c.beta_alpha)}")
    if c.beta_per_parameter and not c.learn_beta:
        raise ValueError(f"{prefix}.beta_per_parameter needs {prefix}.learn_beta = true")
    if c.learn_beta and c.conditions:
        raise ValueError(f"{prefix}.learn_beta learns the chain's beta; leave {prefix}.conditions empty")
