"""Exploration under the initial policy (Fig. 2) and the summary extras of the PG learner.

:func:`analysis` and :func:`summary_fields` are the pg learner's in :mod:`gexplore.registry`;
they live here, apart from the learner, because they run once per sweep outside the
compiled grid. ``cfg`` is a :class:`gexplore.config.Config` with ``learner == "pg"``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from gexplore.pg import learner as pg_learner
from gexplore.pg.fused import SwitchSampling, sample_episodes
from gexplore.records.results import best_alpha_curves, diverged_cells


def initial_policy_positions(cfg, env, key: jax.Array, beta: jax.Array, num_episodes: int) -> jax.Array:
    """Positions x_t (num_episodes, T) under the initial policy (mu = mean_init), Fig. 2:
    the first entry of the observation (the point mass's x; on another task whatever
    its first entry is)."""
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    policy = pg_learner.linear_policy(env)
    d = policy.num_params
    mean = jnp.full((d,), cfg.pg.mean_init, dtype)
    cov, scale_tril, _ = pg_learner.parameter_covariance(cfg.pg, d, dtype)
    eps = sample_episodes(env, key, policy, jnp.asarray(beta, dtype), mean, scale_tril, cfg.horizon,
                                num_episodes)
    return eps.obs[..., 0]


def analysis(cfg, key: jax.Array, env) -> dict:
    """Exploration under the initial policy (Fig. 2), as labelled arrays.

    With ``cfg.pg.conditions``: ``x_std_initial`` (condition, trial, step) only, the
    spread of x_t under each condition's scheme (no example paths).

    ``x_std_initial`` (beta, trial, step): standard deviation over
    ``cfg.analysis.episodes`` episodes of the position x_t, per beta and trial;
    ``x_examples`` (example_beta, path, step): ``cfg.analysis.example_paths`` trajectories
    of x for each of ``cfg.analysis.examples(cfg.beta)``. Trial k uses fold_in(key, k). Computed
    only when the config asks for ``fig2a`` or ``fig2b`` (one extra small program).
    """

    if cfg.pg.conditions:
        return _condition_analysis(cfg, key, env)
    if not {"fig2a", "fig2b"} & set(cfg.figures):
        return {}
    dtype = np.float64 if cfg.x64 else np.float32
    trial_keys = jax.vmap(lambda t: jax.random.fold_in(key, t))(jnp.arange(cfg.trials))
    example_key = jax.random.fold_in(key, cfg.trials)

    @jax.jit
    def program(betas, example_betas):
        per = lambda b, k: jnp.std(initial_policy_positions(cfg, env, k, b, cfg.analysis.episodes), axis=0)
        spread = jax.vmap(lambda b: jax.vmap(lambda k: per(b, k))(trial_keys))(betas)
        examples = jax.vmap(lambda b: initial_policy_positions(cfg, env, example_key, b, cfg.analysis.example_paths))(
            example_betas)
        return spread, examples

    spread, examples = program(jnp.asarray(cfg.beta, dtype), jnp.asarray(cfg.analysis.examples(cfg.beta), dtype))
    steps = np.arange(cfg.horizon)
    return {
        "x_std_initial": xr.DataArray(np.array(spread), dims=("beta", "trial", "step"),
                                      coords={"beta": np.asarray(cfg.beta), "trial": np.arange(cfg.trials), "step": steps}),
        "x_examples": xr.DataArray(np.array(examples), dims=("example_beta", "path", "step"),
                                   coords={"example_beta": np.asarray(cfg.analysis.examples(cfg.beta)),
                                           "path": np.arange(cfg.analysis.example_paths), "step": steps}),
    }


def _condition_analysis(cfg, key: jax.Array, env) -> dict:


    dtype = jnp.float64 if cfg.x64 else jnp.float32
    policy = pg_learner.linear_policy(env)
    d = policy.num_params
    mean = jnp.full((d,), cfg.pg.mean_init, dtype)
    cov, scale_tril, _ = pg_learner.parameter_covariance(cfg.pg, d, dtype)
    conds = pg_learner.condition_set(cfg, cov, dtype, getattr(env, "dt", None), policy.action_size)
    trial_keys = jax.vmap(lambda t: jax.random.fold_in(key, t))(jnp.arange(cfg.trials))

    def per(c, k):
        params = conds.params(c)
        # every condition draws its path from its process's sampler (no driven paths here)
        eps = sample_episodes(env, k, policy, params, mean, scale_tril, cfg.horizon, cfg.analysis.episodes,
                              SwitchSampling(conds.scheme))
        return jnp.std(eps.obs[..., 0], axis=0)

    spread = jax.jit(jax.vmap(lambda c: jax.vmap(lambda k: per(c, k))(trial_keys)))(
        jnp.arange(len(conds.labels), dtype=jnp.int32))
    return {"x_std_initial": xr.DataArray(
        np.asarray(spread), dims=("condition", "trial", "step"),
        coords={"condition": np.asarray(conds.labels), "trial": np.arange(cfg.trials), "step": np.arange(cfg.horizon)})}


def summary_fields(cfg, results) -> dict:
    """Extra summary entries for a condition grid (none for the plain beta grid).

    ``smoothness``: per condition at its best alpha (highest final mean reward), the
    mean over trials of ``rms_action_diff`` (RMS of a_{t+1} - a_t) at the first and the
    last iteration, and ``x_std_initial_last`` (spread of x at the last step under the
    initial policy, mean over trials).
    """


    if not cfg.pg.conditions:
        return {}
    rms = results["rms_action_diff"]
    best = best_alpha_curves(results["reward"], "condition", diverged_cells(results, cfg.divergence_factor))
    out = []
    for label, (alpha, _, _) in best.items():
        curve = rms.sel(condition=label, alpha=alpha).mean("trial").values
        entry = {"condition": label, "alpha": alpha, "rms_action_diff_first": float(curve[0]),
                 "rms_action_diff_last": float(curve[-1])}
        if "x_std_initial" in results:
            entry["x_std_initial_last"] = float(
                np.mean(results["x_std_initial"].sel(condition=label).values[:, -1]))
        out.append(entry)
    return {"smoothness": out}
