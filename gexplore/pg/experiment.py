"""The PG learner's experiment for a full config: the fixed-beta learner of
:mod:`gexplore.pg.learner` (one beta per cell, or the Fig. 1b conditions), or with
``pg.learn_beta`` the learned-coherence one of :mod:`gexplore.pg.learned_beta`."""

from __future__ import annotations

import jax.numpy as jnp

from gexplore.core.experiment import Experiment
from gexplore.pg import learned_beta, learner

__all__ = ["make_experiment"]


def make_experiment(cfg, env) -> Experiment:
    """The experiment of one trial of ``cfg`` (learner ``"pg"``) on the brax ``Env`` ``env``.

    :func:`gexplore.pg.learner.fixed_beta_experiment` (axes beta, alpha; or condition,
    alpha), or with ``cfg.pg.learn_beta`` :func:`gexplore.pg.learned_beta.make_experiment`
    (axes beta, alpha, beta_alpha). :func:`gexplore.registry.make_experiment` builds
    ``env`` from the config's task.
    """
    if cfg.pg.learn_beta and not cfg.pg.conditions:
        dtype = jnp.float64 if cfg.x64 else jnp.float32
        policy = learner.linear_policy(env)
        cov, _, _ = learner.parameter_covariance(cfg.pg, policy.num_params, dtype)
        return learned_beta.make_experiment(cfg, env, cov, dtype, policy)
    return learner.fixed_beta_experiment(cfg, env)
