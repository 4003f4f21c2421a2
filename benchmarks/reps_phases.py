"""Where one REPS iteration spends its time: per phase, at several vmap widths.

For a pendulum config (Fig. 3a, 3b, 4) the phases of one ``iteration`` of
:func:`gexplore.reps.make_experiment` are timed one by one, each as its own
``jax.jit(jax.vmap(...))`` over C cells, on the state after the experiment's own
``init`` (the initial replay of R rollouts):

* ``features``: value features phi(s), reset-aware phi(s') and policy features f(s)
* ``dual``: :func:`gexplore.reps.solve_dual` on the flattened replay
* ``gls_mean``: one GLS mean (Eq. 18)
* ``ml_grad``: one value and gradient of the D likelihood over log D (the Kalman form)
* ``d_fit``: one fit of D (:func:`gexplore.reps.fit_covariance`: projected BFGS,
  :func:`gexplore.numerics.solvers.minimize_few`)
* ``d_fit_lbfgs``: the same fit by jaxopt's L-BFGS with its zoom line search
  (:func:`gexplore.numerics.solvers.minimize`), the D fit of earlier versions, for comparison
* ``weighted_ml``: the whole ML step (GLS, ``ml_rounds`` x {D fit, GLS}, objective)
* ``rollouts``: ``new_rollouts`` rollouts of the policy
* ``replay``: pushing them into the replay
* ``iteration``: the experiment's whole iteration (the sum, fused by XLA)

Each is compiled once (``compile_s``) and then timed as the best of ``--repeats``
calls (``block_until_ready``); ``per_cell_ms`` = time / C. Prints one JSON line per
width and a table.

    python -m benchmarks.reps_phases [--config configs/fig3a_balance.toml] [--widths 1,7,14,35,70]
                                     [--repeats 3] [--phases dual,d_fit] [--set key=value ...]
"""

from __future__ import annotations

import argparse
import json
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from gexplore.core import features as feats
from gexplore.config import load_config, make_env
from gexplore.reps import (
    fit_covariance, gls_mean, make_experiment, make_policy, ml_objective, noise_std,
    reset_aware_next_features, solve_dual, weighted_ml,
)
from gexplore.core.experiment import warm_carry, with_index
from gexplore.core.rollout import replay_push, sample_rollouts
from gexplore.numerics.solvers import minimize

PHASES = ("features", "dual", "gls_mean", "ml_grad", "d_fit", "d_fit_lbfgs", "weighted_ml", "rollouts", "replay", "iteration")


def first_recorded(experiment, hyper):
    """``hyper`` of the first recorded iteration (after the experiment's warm-up)."""
    return with_index(experiment, hyper, jnp.int32(experiment.warmup))


def cell_inputs(cfg, width: int):
    """(keys (C, 2), hyper {"beta": (C,)}) cycling through the config's betas."""
    betas = np.asarray(cfg.beta, np.float32)
    beta = jnp.asarray(betas[np.arange(width) % len(betas)])
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), width)
    return keys, {"beta": beta}


def phase_functions(cfg, env, experiment):
    """{phase: f(state, hyper)} for one cell; vmapped by the caller."""
    r = cfg.reps
    p = float(getattr(env, "termination_prob", 0.0))
    policy = make_policy(r, env.observation_size, env.action_size)
    f_policy = policy.features
    settings = r.ml_settings()

    def inputs(state):
        rp = state.replay
        phi = feats.pendulum_rff(state.rff, rp.obs)
        nxt = reset_aware_next_features(feats.pendulum_rff(state.rff, rp.next_obs), state.phi0, p)
        return phi, nxt, f_policy(rp.obs)

    def dual(state, hyper):
        phi, nxt, _ = inputs(state)
        k = phi.shape[-1]
        rp = state.replay
        return solve_dual(rp.rewards.reshape(-1), phi.reshape(-1, k), nxt.reshape(-1, k), r.epsilon,
                          rp.mask.reshape(-1), eta_bounds=r.eta_bounds, dual_ridge=r.dual_ridge,
                          whiten_floor=r.whiten_floor, maxiter=r.dual_maxiter,
                          standardise=r.standardise_rewards, tol=r.dual_tol,
                          eta_steps=r.dual_eta_steps)

    def weights(state):
        rp = state.replay
        return rp.mask / jnp.maximum(jnp.mean(rp.mask), 1e-9)

    def gls(state, hyper):
        rp = state.replay
        return gls_mean(f_policy(rp.obs), rp.actions[..., 0], weights(state), rp.mask, state.d,
                        jnp.asarray(r.sigma, state.d.dtype), hyper["beta"], state.mean, r.mean_ridge,
                        settings.method, settings.noise_floor)

    def ml_grad(state, hyper):
        rp = state.replay

        def objective(log_d):
            return ml_objective(jnp.exp(log_d), jnp.asarray(r.sigma, state.d.dtype), f_policy(rp.obs), rp.actions[..., 0],
                                weights(state), rp.mask, state.mean, hyper["beta"], r.likelihood, settings.method,
                                settings.noise_floor)

        return jax.value_and_grad(objective)(jnp.log(state.d))

    def d_fit(state, hyper):
        rp = state.replay
        return fit_covariance(f_policy(rp.obs), rp.actions[..., 0], weights(state), rp.mask, state.mean, hyper["beta"],
                              state.d, settings)

    def d_fit_lbfgs(state, hyper):
        rp = state.replay
        f = f_policy(rp.obs)

        dim = state.d.shape[-1]
        init = jnp.log(state.d) if settings.d_form == "diag" else jnp.log(jnp.mean(state.d))[None]

        def objective(log_d):
            d = jnp.broadcast_to(jnp.exp(log_d), (dim,))
            return ml_objective(d, noise_std(d, settings), f, rp.actions[..., 0], weights(state), rp.mask, state.mean,
                                hyper["beta"], settings.likelihood, settings.method, settings.noise_floor)

        lo, hi = (jnp.full(init.shape, b, init.dtype) for b in settings.log_d_bounds)
        out = minimize(objective, init, lo, hi, settings.maxiter, settings.tol)
        return jnp.exp(out.params), out.converged

    def ml(state, hyper):
        rp = state.replay
        return weighted_ml(f_policy(rp.obs), rp.actions[..., 0], weights(state), rp.mask, hyper["beta"], state.mean,
                           state.d, settings)

    def rollouts(state, hyper):
        return sample_rollouts(env, state.key, r.new_rollouts, policy, hyper["beta"], state.mean, jnp.sqrt(state.d),
                               r.horizon, keep_features=False, keep_thetas=False)

    def replay(state, hyper):
        new = jax.tree.map(lambda x: x[: r.new_rollouts], state.replay)
        return replay_push(state.replay, new)

    return {
        "features": lambda state, hyper: inputs(state),
        "dual": dual,
        "gls_mean": gls,
        "ml_grad": ml_grad,
        "d_fit": d_fit,
        "d_fit_lbfgs": d_fit_lbfgs,
        "weighted_ml": ml,
        "rollouts": rollouts,
        "replay": replay,
        "iteration": lambda state, hyper: experiment.iteration(state, first_recorded(experiment, hyper)),
    }


def time_phase(fn, state, hyper, repeats: int) -> tuple[float, float]:
    """(compile seconds, best run seconds) of jit(vmap(fn)) on a batched state."""
    jitted = jax.jit(jax.vmap(fn))
    start = time.perf_counter()
    compiled = jitted.lower(state, hyper).compile()
    compile_s = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(state, hyper))
        best = min(best, time.perf_counter() - start)
    return compile_s, best


def profile_phases(cfg, widths, phases, repeats: int, benchmark: str, build, phase_fns) -> list[dict]:
    """One JSON row per width of the per-phase times: ``build(cfg, env=env)`` gives the
    experiment, ``phase_fns(cfg, env, experiment)`` its {phase: f(state, hyper)}."""
    env = make_env(cfg)
    experiment = build(cfg, env=env)
    fns = phase_fns(cfg, env, experiment)
    rows = []
    for width in widths:
        keys, hyper = cell_inputs(cfg, width)
        state = jax.block_until_ready(jax.jit(jax.vmap(partial(warm_carry, experiment)))(keys, hyper))
        row = {"benchmark": benchmark, "experiment": cfg.experiment, "width": width,
               "device": jax.devices()[0].device_kind, "phases": {}}
        for name in phases:
            compile_s, run_s = time_phase(fns[name], state, hyper, repeats)
            row["phases"][name] = {"compile_s": round(compile_s, 3), "run_s": round(run_s, 5),
                                   "per_cell_ms": round(1e3 * run_s / width, 3)}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def profile(cfg, widths, phases, repeats: int) -> list[dict]:
    return profile_phases(cfg, widths, phases, repeats, "reps_phases", make_experiment, phase_functions)


def print_table(rows, phases) -> None:
    print(f"{'width':>6} " + " ".join(f"{p:>12}" for p in phases) + "   (ms per cell)")
    for row in rows:
        print(f"{row['width']:>6} " + " ".join(f"{row['phases'][p]['per_cell_ms']:>12.3f}" for p in phases))


def cli(argv, description: str, config: str, widths: str, repeats: int, phases: tuple[str, ...], profile_fn) -> int:
    """The command line shared by the phase benchmarks: parses the arguments, runs
    ``profile_fn(cfg, widths, phases, repeats)`` and prints its table."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--config", default=config)
    ap.add_argument("--widths", default=widths)
    ap.add_argument("--repeats", type=int, default=repeats)
    ap.add_argument("--phases", default=",".join(phases))
    ap.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    cfg = load_config(args.config, args.overrides)
    chosen = [p for p in args.phases.split(",") if p]
    unknown = sorted(set(chosen) - set(phases))
    if unknown:
        ap.error(f"--phases: unknown {unknown}; allowed: {', '.join(phases)}")
    sizes = [int(w) for w in args.widths.split(",")]
    if any(w < 1 for w in sizes):
        ap.error(f"--widths must be integers >= 1, got {args.widths}")
    print_table(profile_fn(cfg, sizes, chosen, args.repeats), chosen)
    return 0


def main(argv=None) -> int:
    return cli(argv, __doc__.splitlines()[0], "configs/fig3a_balance.toml", "1,7,14,35,70", 3, PHASES, profile)


if __name__ == "__main__":
    raise SystemExit(main())
