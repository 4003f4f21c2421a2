"""The generalized policy gradient (Sec. 2.1): the learner (:mod:`~gexplore.pg.learner`),
the scores of every exploration process and the estimator (:mod:`~gexplore.pg.scores`),
the chain's gradient fused into the rollout (:mod:`~gexplore.pg.fused`), learned
coherence (:mod:`~gexplore.pg.learned_beta`), the Fig. 2 analysis
(:mod:`~gexplore.pg.analysis`) and the experiment of a config (:mod:`~gexplore.pg.experiment`).
This package offers their public names; derivations are in ``docs/PG.md``.
"""

from gexplore.pg.experiment import (
    make_experiment,
)
from gexplore.pg.conditions import (
    Condition,
)
from gexplore.pg.config import (
    ESTIMATORS,
    PGConfig,
)
from gexplore.pg.learner import (
    ConditionSet,
    PGState,
    condition_set,
    env_steps_per_iteration,
    fixed_beta_experiment,
    init_state,
    linear_policy,
    optimizer,
    parameter_covariance,
    scheme_params,
    scheme_sampler,
    update,
)
from gexplore.pg.scores import (
    gradient,
    gradient_and_floor,
    gradient_from_scores,
    returns_to_go,
    scheme_gradient,
    scheme_scores,
    scheme_scores_and_floor,
    uses_parameter_scores,
)
from gexplore.pg.fused import (
    EPISODE_AXIS,
    SwitchSampling,
    chain_iteration_gradient,
    sample_episodes,
)
from gexplore.pg.analysis import (
    analysis,
    initial_policy_positions,
    summary_fields,
)

__all__ = [
    "make_experiment",
    "ESTIMATORS",
    "Condition",
    "ConditionSet",
    "PGConfig",
    "PGState",
    "condition_set",
    "env_steps_per_iteration",
    "fixed_beta_experiment",
    "init_state",
    "linear_policy",
    "optimizer",
    "parameter_covariance",
    "scheme_params",
    "scheme_sampler",
    "update",
    "gradient",
    "gradient_and_floor",
    "gradient_from_scores",
    "returns_to_go",
    "scheme_gradient",
    "scheme_scores",
    "scheme_scores_and_floor",
    "uses_parameter_scores",
    "EPISODE_AXIS",
    "SwitchSampling",
    "chain_iteration_gradient",
    "sample_episodes",
    "analysis",
    "initial_policy_positions",
    "summary_fields",
]
