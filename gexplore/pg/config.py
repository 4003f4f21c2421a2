"""The settings of the policy-gradient learner (``[pg]``, Sec. 2.1 and 3.1)."""

from __future__ import annotations

import dataclasses

from gexplore.errors import ConfigError
from gexplore.fields import ReadWhen, check_fields, field, read_when_equal, read_when_true
from gexplore.processes.table import beta_processes, process_names
from gexplore.pg.conditions import Condition

ESTIMATORS = ("action", "parameter")
BETA_OBJECTIVES = ("return", "lookahead", "hypergradient")
_LEARNS = read_when_true("learn_beta")
# pg.beta_init_margin moved an initial beta inside the logit's range; beta is now stepped itself
_INERT = ReadWhen(lambda pg, cfg: False, "no option (inert: the learned beta is stepped on [beta_min, 1] itself)")
GRADIENT_SCALES = ("none", "return_std")
# read by the action-noise conditions that set no noise_std of their own
_READS_NOISE_STD = ReadWhen(
    lambda pg, cfg: any(c.scheme in process_names() and "noise_std" in c.values(None) and c.noise_std is None
                        for c in pg.conditions),
    "an action-noise condition without its own noise_std in {prefix}.conditions")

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
    beta_min: lower bound of the learned beta, in (0, 1): beta stays in [beta_min, 1].
    beta_alpha: step sizes > 0 of beta's Adam step, projected on [beta_min, 1] (a grid
      axis with ``learn_beta``; :mod:`gexplore.pg.learned_beta`). Default 0.05: Adam
      moves beta by at most about beta_alpha per iteration, and at 0.01 beta moved less
      than 0.05 in Fig. 1a's 15 iterations from 1 (docs/BEYOND.md section 7).
    beta_init_margin: inert; configs that give its default still load, another value is an
      error: beta is stepped itself and projected on [beta_min, 1], so no initial value
      needs moving inside; an initial beta below beta_min starts at beta_min (metric
      ``beta_init_moved``; docs/HISTORY.md).
    beta_objective: what beta ascends (:mod:`gexplore.pg.learned_beta`): ``"return"``
      dJ/dbeta at fixed mu (the likelihood-ratio estimate, any env); ``"lookahead"``
      dL/dbeta, L = J(mu + alpha g_beta, beta) the return after one update, by autodiff
      through the chain's path, the rollout, the scores and the update (one extra batch
      of episodes; :mod:`gexplore.pg.lookahead`); ``"hypergradient"`` the same quantity
      for the previous update from this iteration's episodes, no extra rollouts
      (:mod:`gexplore.pg.hypergradient`). The last two need a differentiable env step:
      a task that steps MuJoCo MJX, or an env with ``differentiable = False``, is a
      ConfigError. Default ``"return"``: the only one that runs on every env.
    beta_per_parameter: one learned beta per parameter dimension (needs ``learn_beta``).
    scheme: the process of the plain beta grid (no ``conditions``): ``"chain"`` (Eq. 5)
      or ``"smooth_chain"`` (:mod:`gexplore.processes.smooth_chain`, matched in correlation time).
    gradient_scale: ``"none"`` (the paper's step alpha grad J) or ``"return_std"``: the
      step is alpha grad J / sigma_R, sigma_R the standard deviation of the iteration's
      episode returns (as Augmented Random Search scales its step, Mania et al. 2018), so
      alpha does not depend on the scale of the reward (:func:`gexplore.pg.learner.scaled_gradient`);
      with ``learn_beta`` the mu step is scaled so too, and the look-ahead and the
      hypergradient differentiate the scaled step.
    return_std_floor: with ``"return_std"``, sigma_R below this is taken as this (the
      metric ``health_return_std_floor`` counts the updates where it acts).
    eval_episodes: episodes per iteration of the mean policy theta_t = mu for every t,
      without exploration or action noise, at the mu of the iteration's exploring
      episodes (before its update); metrics ``eval_reward`` (mean reward per step,
      masked) and ``eval_return`` (mean episode return). They count in the run's env
      steps and never enter the gradient; 0 (default): none. Also with ``learn_beta``.
    obs_norm: the policy's features are phi((s - m) / max(sd, obs_std_floor)), m and sd
      the running mean and standard deviation of every observation of the earlier
      iterations' exploring episodes (mask-weighted; Augmented Random Search V2, Mania
      et al. 2018), m = 0 and sd = 1 at the first iteration; mu is then in the
      normalised coordinates (:mod:`gexplore.pg.evaluation`). Not with ``learn_beta``.
    obs_std_floor: with ``obs_norm``, a running standard deviation below this is taken
      as this (counted: ``health_obs_std_floor``, the fraction of observation entries
      floored).
    """

    estimator: str = field("action", choices=ESTIMATORS,
                           doc="score function: prefix action likelihood (the paper's) or the parameter path")
    beta_switch: float = field(1e-6, low=0.0, high=1.0, high_open=True, read_when=read_when_equal("estimator", "action"),
                               doc="below this beta the action estimator uses the parameter-path scores")
    param_std: float = field(1.0, low=0.0, low_open=True, doc="Sigma_theta = param_std^2 I (the paper: 1)")
    mean_init: float = field(0.0, doc="initial value of every entry of mu (the paper: 0)")
    action_noise_std: float = field(9.03, low=0.0, low_open=True, read_when=_READS_NOISE_STD,
                                    doc="std of the action-noise conditions that set no noise_std")
    conditions: tuple[Condition, ...] = field((), doc="exploration schemes to compare ([[pg.conditions]] tables); "
                                                      "given, the grid is condition x alpha")
    learn_beta: bool = field(False, doc="learn beta with mu (gexplore.pg.learned_beta); beta is then the initial value")
    beta_min: float = field(0.01, low=0.0, high=1.0, low_open=True, high_open=True, read_when=_LEARNS,
                            doc="lower bound of the learned beta, which stays in [beta_min, 1]")
    beta_alpha: tuple[float, ...] = field((0.05,), low=0.0, low_open=True, length=(1, None), traced=True,
                                          read_when=_LEARNS,
                                          doc="step sizes of beta's Adam step, projected on [beta_min, 1] (a grid axis)")
    beta_init_margin: float = field(0.01, low=0.0, high=0.5, low_open=True, high_open=True, read_when=_INERT,
                                    doc="inert: beta is stepped itself and projected on [beta_min, 1] (configs that "
                                        "give the default still load)")
    beta_objective: str = field("return", choices=BETA_OBJECTIVES, read_when=_LEARNS,
                                doc="what beta ascends: the return at fixed mu, the return after one update "
                                    "(lookahead, autodiff) or its hypergradient (no extra rollouts)")
    beta_per_parameter: bool = field(False, read_when=_LEARNS, doc="one learned beta per parameter dimension")
    scheme: str = field("chain", doc="process of the plain beta grid: a parameter process whose one field is beta "
                                     "('chain' of Eq. 5, 'smooth_chain', or one registered)")
    gradient_scale: str = field("none", choices=GRADIENT_SCALES,
                                doc="step alpha grad J ('none', the paper's) or alpha grad J / sigma_R "
                                    "('return_std': sigma_R the std of the iteration's episode returns, as ARS)")
    return_std_floor: float = field(1e-6, low=0.0, low_open=True, read_when=read_when_equal("gradient_scale", "return_std"),
                                    doc="sigma_R below this is taken as this (counted: health_return_std_floor)")
    eval_episodes: int = field(0, low=0, doc="episodes per iteration of the noise-free mean policy theta_t = mu, "
                                             "before the update (metrics eval_reward, eval_return); 0: none")
    obs_norm: bool = field(False, doc="features of (s - m) / max(sd, obs_std_floor), m and sd the running mean and "
                                      "std of the earlier iterations' observations (as ARS V2)")
    obs_std_floor: float = field(1e-3, low=0.0, low_open=True, read_when=read_when_true("obs_norm"),
                                 doc="running std below this is taken as this (counted: health_obs_std_floor)")

    def validate(self, prefix: str = "pg") -> None:
        check_fields(self, prefix)
        if self.learn_beta and self.conditions:
            raise ValueError(f"{prefix}.learn_beta learns the chain's beta; leave {prefix}.conditions empty")
        if self.learn_beta and self.obs_norm:
            raise ConfigError(f"{prefix}.obs_norm = true is not supported with {prefix}.learn_beta = true (the "
                              f"look-ahead and the hypergradient differentiate a policy built once); "
                              f"leave {prefix}.obs_norm false")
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
