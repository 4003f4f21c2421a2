"""Relative entropy policy search with generalized exploration (Sec. 2.2, Eq. 8-18).

One module per concept:

* :mod:`gexplore.reps.dual`: the dual (Eq. 8-12) and the reweighting it gives,
  :func:`solve_dual`; :mod:`gexplore.reps.eta` its temperature (KL = epsilon).
* :mod:`gexplore.reps.mlfit`: the generalized weighted ML fit (Eq. 13-18),
  :func:`weighted_ml`.
* :mod:`gexplore.reps.beta_fit`: the same fit with beta fitted jointly with D
  (``reps.fit_beta``), :func:`weighted_ml_beta`.
* :mod:`gexplore.reps.config`: :class:`REPSConfig`, the one ``[reps]`` table of every
  task (a task registers its defaults and checks), the pendulums' policy, and the
  opening the REPS experiments share (:func:`experiment_inputs`).
* :mod:`gexplore.reps.learner`: the replay of rollouts
  (:mod:`gexplore.core.rollout`), one update (:func:`reps_update`) and :func:`make_experiment`.
* :mod:`gexplore.reps.any_env`: the defaults, checks and value-feature backends of REPS
  on any env but the hand (:func:`env_features`).
* :mod:`gexplore.reps.hand`: the tactile hand's experiment (its defaults of the one
  config, its goal-block features), with its block-structured dual
  (:mod:`gexplore.reps.hand_dual`) and fit (:mod:`gexplore.reps.hand_fit`).

This package offers the public names of all but the hand's modules.
"""

from gexplore.reps.dual import (
    DualHealth,
    DualSolution,
    dual_health,
    dual_objective,
    finish_dual,
    reset_aware_next_features,
    solve_dual,
    standardise_rewards,
    whiten_rows,
)
from gexplore.reps.eta import log_eta_for_kl, log_eta_newton, masked_log_mean_exp, reweighting_kl
from gexplore.reps.config import (
    POLICIES,
    REPSConfig,
    VALUE_FEATURES,
    balancing_config,
    check_pendulum_sizes,
    experiment_inputs,
    fail_field,
    initial_d,
    make_policy,
    policy_feature_fn,
    swing_up_config,
)
from gexplore.reps.learner import (
    REPSState,
    SUMMARY_CURVES,
    UpdateResult,
    env_steps_per_iteration,
    health_metrics,
    make_experiment,
    policy_rollouts,
    reps_update,
    weighted_ml_outputs,
)
from gexplore.reps.beta_fit import (
    CoherenceFit,
    logit_bounds,
    weighted_ml_beta,
)
from gexplore.reps.any_env import (
    ANY_ENV_DEFAULTS,
    any_env_config,
    check_any_env_section,
    check_features_section,
    env_features,
)
from gexplore.reps.mlfit import (
    D_FORMS,
    KALMAN_MAX_DIM,
    LIKELIHOODS,
    METHODS,
    MLFit,
    MLSettings,
    action_covariance,
    action_noise,
    covariance_clamped_pivots,
    dense_whiten,
    fit_covariance,
    fraction_at_bounds,
    gaussian_terms,
    gls_mean,
    gls_mean_clamped,
    kalman_whiten,
    ml_objective,
    noise_floor_fraction,
    noise_std,
    temporal_correlation,
    weighted_ml,
)

__all__ = [
    "DualHealth",
    "DualSolution",
    "dual_health",
    "dual_objective",
    "finish_dual",
    "log_eta_for_kl",
    "log_eta_newton",
    "masked_log_mean_exp",
    "reset_aware_next_features",
    "reweighting_kl",
    "solve_dual",
    "standardise_rewards",
    "whiten_rows",
    "POLICIES",
    "REPSConfig",
    "VALUE_FEATURES",
    "balancing_config",
    "check_pendulum_sizes",
    "experiment_inputs",
    "fail_field",
    "initial_d",
    "make_policy",
    "policy_feature_fn",
    "swing_up_config",
    "REPSState",
    "SUMMARY_CURVES",
    "UpdateResult",
    "env_steps_per_iteration",
    "health_metrics",
    "make_experiment",
    "policy_rollouts",
    "reps_update",
    "weighted_ml_outputs",
    "CoherenceFit",
    "logit_bounds",
    "weighted_ml_beta",
    "ANY_ENV_DEFAULTS",
    "any_env_config",
    "check_any_env_section",
    "check_features_section",
    "env_features",
    "D_FORMS",
    "KALMAN_MAX_DIM",
    "LIKELIHOODS",
    "METHODS",
    "MLFit",
    "MLSettings",
    "action_covariance",
    "action_noise",
    "covariance_clamped_pivots",
    "dense_whiten",
    "fit_covariance",
    "fraction_at_bounds",
    "gaussian_terms",
    "gls_mean",
    "gls_mean_clamped",
    "kalman_whiten",
    "ml_objective",
    "noise_floor_fraction",
    "noise_std",
    "temporal_correlation",
    "weighted_ml",
]
