"""Relative entropy policy search with generalized exploration (Sec. 2.2, Eq. 8-18).

One module per concept:

* :mod:`gexplore.reps.dual`: the dual (Eq. 8-12) and the reweighting it gives,
  :func:`solve_dual`.
* :mod:`gexplore.reps.mlfit`: the generalized weighted ML fit (Eq. 13-18),
  :func:`weighted_ml`.
* :mod:`gexplore.reps.beta_fit`: the same fit with beta fitted jointly with D
  (``reps.fit_beta``), :func:`weighted_ml_beta`.
* :mod:`gexplore.reps.learner`: :class:`REPSConfig`, the replay of rollouts
  (:mod:`gexplore.rollout`), one update (:func:`reps_update`) and :func:`make_experiment`.
* :mod:`gexplore.reps.any_env`: the settings and features of REPS on any other env.
* :mod:`gexplore.reps.hand`: the tactile hand's learner, with its block-structured dual
  (:mod:`gexplore.reps.hand_dual`) and fit (:mod:`gexplore.reps.hand_fit`).

The public names of the first four are re-exported here.
"""

from gexplore.reps.dual import (  # noqa: F401 (re-exported)
    DualHealth, DualSolution, dual_health, dual_objective, finish_dual, log_eta_for_kl, log_eta_newton,
    masked_log_mean_exp, reset_aware_next_features, reweighting_kl, solve_dual, standardise_rewards, whiten_rows,
)
from gexplore.reps.learner import (  # noqa: F401 (re-exported)
    POLICIES, REPSConfig, REPSState, Rollouts, SUMMARY_CURVES, UpdateResult, average_reward,
    balancing_config, env_steps_per_iteration, field_checks, health_metrics, initial_d, make_experiment, make_policy,
    policy_feature_fn, policy_rollouts, replay_push, reps_update, rms_action_diff, swing_up_config,
    weighted_ml_outputs, zero_masked,
)
from gexplore.reps.beta_fit import CoherenceFit, logit_bounds, weighted_ml_beta  # noqa: F401 (re-exported)
from gexplore.reps.any_env import AnyEnvREPSConfig, env_features  # noqa: F401 (re-exported)
from gexplore.reps.mlfit import (  # noqa: F401 (re-exported)
    D_FORMS, KALMAN_MAX_DIM, LIKELIHOODS, METHODS, MLFit, MLSettings, action_covariance, action_noise,
    covariance_clamped_pivots, dense_whiten, fit_covariance, fraction_at_bounds, gaussian_terms, gls_mean,
    gls_mean_clamped, kalman_whiten, ml_objective, noise_floor_fraction, noise_std, temporal_correlation,
    weighted_ml,
)

