"""Why does D collapse to its lower bound in a NumPy REPS loop but not in gexplore?

An issue reports that an independent NumPy/SciPy REPS (5 Euler sub-steps, horizon cap
100, a dual without ridge, up to 5 mu/D alternation rounds) drives D to the lower
bound of log D (-15) for every beta > 0 within 9-24 iterations, while gexplore at
beta = 0.1 keeps log D around 2-5 after 30 iterations. This script is a
one-factor-at-a-time study on Fig. 3a balancing (configs/fig3a_balance.toml with
``env.substeps=5``, ``reps.horizon=100``) at one beta (0.1):

* ``gx_*`` variants run gexplore's own trial (``make_experiment`` + ``run_trial``, one
  jitted program per variant) with one REPSConfig field flipped towards the NumPy
  choice, then all of them together.
* ``np_*`` variants run a host loop with gexplore's rollouts, replay and value features
  (the same ``init`` and ``sample_rollouts``, float64) and the update of
  ``benchmarks/numpy_reps.py`` (trust-exact dual, L-BFGS-B D fit with gtol 1e-10 and
  500 iterations, float64) with the settings named in the variant. The replay is cropped
  to its longest valid rollout before the NumPy update (padded steps are identity rows
  of C and masked samples of the dual, so the crop changes nothing but the cost).

Note: benchmarks/numpy_reps.py (this tree) is a one-update reference with no learning
loop, a trust-exact (not L-BFGS-B) dual and gexplore's defaults (ridge 1e-3, 1 round);
the loop and the issue's settings (ridge 0, 5 rounds) are supplied here. Two candidates
are not settings of the reference file and are flipped in both implementations:
``plain_next`` (next features phi(s') instead of the reset-aware
(1-p) phi(s') + p E[phi(s0)]; gexplore: the env handed to make_experiment reports
termination_prob 0, the rollouts still terminate with p = 0.1) and the D-fit
tolerance (gexplore d_tol 1e-4 / 50 iterations against the reference's gtol 1e-10 /
500 iterations).

Result (beta = 0.1, seeds 0 and 1, 2-core CPU): no flip with the reset-aware next
features reaches the bound (ridge 0 sends the velocity entry of log D to the *upper*
bound, 15, in both implementations). With the plain next features, D -> 0 becomes the
likelihood's optimum: gexplore stops at log D ~ -5 to -10 (the gradient in log D falls
below d_tol = 1e-4 once D f^2 << sigma^2), and a tight D fit (either implementation,
float32 or float64, with or without ridge / 5 rounds) runs both entries to -15 at
iterations 13-24, as the issue reports. The decisive choice is the next features; the
D-fit tolerance decides only whether the collapse stops short of the bound.

Per variant one JSON line: its name, settings, per trial log D (both entries, natural
log) after iterations 10, 20 and 30, the first iteration where any / every entry of
log D is at the lower bound (within 1e-3; null if never), the last iteration's reward
and the health metric ``health_d_at_bound`` summed over iterations (gexplore variants).

    nice -n 10 python -m benchmarks.investigations.d_collapse                  # CORE variants, 1 trial (~10 min)
    nice -n 10 python -m benchmarks.investigations.d_collapse --trials 2 --variants all   # everything (~40 min)
    nice -n 10 python -m benchmarks.investigations.d_collapse --variants gx_baseline,gx_plain_next_d_tol --trials 2
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

CONFIG = ROOT / "configs" / "fig3a_balance.toml"
BASE_OVERRIDES = ["env.substeps=5", "reps.horizon=100"]
REPORT_AT = (10, 20, 30)

# the gexplore REPSConfig fields moved towards the NumPy reference's choices
NUMPY_DUAL = {"dual_maxiter": 200}                 # many more Newton steps (NumPy: trust-exact to gtol 1e-10)
NUMPY_DFIT = {"d_maxiter": 500, "d_tol": 1e-10}    # NumPy: L-BFGS-B maxiter 500, gtol 1e-10
COMBINED = {"dual_ridge": 0.0, "ml_rounds": 5, **NUMPY_DUAL, **NUMPY_DFIT}

# name -> (backend, x64, REPSConfig overrides (gx) or numpy_reps.Settings fields (np), extra)
VARIANTS = {
    "gx_baseline": ("gx", False, {}, {}),
    "gx_ridge0": ("gx", False, {"dual_ridge": 0.0}, {}),
    "gx_rounds5": ("gx", False, {"ml_rounds": 5}, {}),
    "gx_d_tol": ("gx", False, {"d_tol": 1e-10}, {}),
    "gx_d_tol_maxiter": ("gx", False, dict(NUMPY_DFIT), {}),
    "gx_dual200": ("gx", False, dict(NUMPY_DUAL), {}),
    "gx_plain_next": ("gx", False, {}, {"plain_next": True}),
    "gx_no_standardise": ("gx", False, {"standardise_rewards": False}, {}),
    "gx_x64": ("gx", True, {}, {}),
    "gx_all_but_d_tol": ("gx", True, {"dual_ridge": 0.0, "ml_rounds": 5, **NUMPY_DUAL}, {}),
    "gx_combined": ("gx", True, dict(COMBINED), {}),
    "gx_plain_next_d_tol": ("gx", False, dict(NUMPY_DFIT), {"plain_next": True}),
    "gx_x64_d_tol": ("gx", True, dict(NUMPY_DFIT), {}),
    "gx_plain_next_x64": ("gx", True, {}, {"plain_next": True}),
    "gx_plain_next_x64_d_tol": ("gx", True, dict(NUMPY_DFIT), {"plain_next": True}),
    "gx_combined_plain_next": ("gx", True, dict(COMBINED), {"plain_next": True}),
    # the NumPy reference: the settings, gexplore's settings, and the issue's
    # settings with gexplore's D-fit tolerance (the reverse flip)
    "np_issue": ("np", True, {"dual_ridge": 0.0, "rounds": 5}, {}),
    "np_gx_settings": ("np", True, {}, {}),
    "np_issue_gx_d_tol": ("np", True, {"dual_ridge": 0.0, "rounds": 5, "d_gtol": 1e-4, "d_maxiter": 50}, {}),
    "np_plain_next": ("np", True, {}, {"plain_next": True}),
    "np_plain_next_gx_d_tol": ("np", True, {"d_gtol": 1e-4, "d_maxiter": 50}, {"plain_next": True}),
    "np_issue_plain_next": ("np", True, {"dual_ridge": 0.0, "rounds": 5}, {"plain_next": True}),
}


# the default set: every one-factor flip, the combination, the decisive pair, and the
# NumPy reference at the settings with and without the reset-aware features
CORE = (
    "gx_baseline", "gx_ridge0", "gx_rounds5", "gx_d_tol_maxiter", "gx_dual200", "gx_no_standardise", "gx_x64",
    "gx_x64_d_tol", "gx_combined", "gx_plain_next", "gx_plain_next_d_tol", "np_gx_settings", "np_issue",
    "np_plain_next", "np_issue_plain_next",
)


class PlainNextEnv:
    """The env with ``termination_prob`` hidden (0): make_experiment then uses the plain
    next features phi(s') instead of the reset-aware (1-p) phi(s') + p E[phi(s0)]."""

    termination_prob = 0.0

    def __init__(self, env):
        self._env = env

    def reset(self, key):
        return self._env.reset(key)

    def step(self, state, action):
        return self._env.step(state, action)


def load(trials_iterations: int):
    from gexplore.config import load_config

    cfg = load_config(CONFIG, BASE_OVERRIDES + ["trials=1", "beta=[0.1]"])
    return dataclasses.replace(cfg, iterations=trials_iterations)


def trial_record(seed, log_d, rewards, at_bound_health, lo):
    log_d = np.asarray(log_d, float)
    n = log_d.shape[0]
    at = log_d <= lo + 1e-3
    first_any = next((i + 1 for i in range(n) if at[i].any()), None)
    first_all = next((i + 1 for i in range(n) if at[i].all()), None)
    rec = {"seed": seed}
    for it in REPORT_AT:
        if it <= n:
            rec[f"log_d_{it}"] = [round(float(x), 2) for x in log_d[it - 1]]
    rec.update(
        log_d_min=[round(float(x), 2) for x in log_d.min(axis=0)],
        first_any_at_bound=first_any,
        first_all_at_bound=first_all,
        final_reward=round(float(rewards[-1]), 4),
        mean_reward_last5=round(float(np.mean(rewards[-5:])), 4),
    )
    if at_bound_health is not None:
        rec["health_d_at_bound_sum"] = round(float(np.sum(at_bound_health)), 2)
        rec["health_first_at_bound"] = next((i + 1 for i, h in enumerate(at_bound_health) if h > 0), None)
    return rec


def run_gx(cfg, overrides, extra, seeds, beta):
    from gexplore.config import make_env
    from gexplore.core.experiment import run_trial
    from gexplore.reps import make_experiment

    rcfg = dataclasses.replace(cfg.reps, **overrides)
    env = make_env(cfg)
    if extra.get("plain_next"):
        env = PlainNextEnv(env)
    exp = make_experiment(rcfg, env, cfg.iterations)
    dtype = jnp.result_type(float)
    fn = jax.jit(lambda k: run_trial(exp, k, {"beta": jnp.asarray(beta, dtype)}))
    out = []
    for seed in seeds:
        m = jax.block_until_ready(fn(jax.random.PRNGKey(seed)))
        out.append(trial_record(
            seed, np.log(np.asarray(m["policy_var"], float)), np.asarray(m["reward"], float),
            np.asarray(m["health_d_at_bound"], float), rcfg.log_d_bounds[0],
        ))
    return out


def run_np(cfg, fields, extra, seeds, beta):
    """Host loop: gexplore's init / rollouts / features, numpy_reps.update in float64."""
    from benchmarks import numpy_reps
    from gexplore.core import features as feats
    from gexplore.config import make_env
    from gexplore.reps import make_experiment, make_policy, reset_aware_next_features
    from gexplore.core.rollout import average_reward, replay_push, sample_rollouts

    rcfg = cfg.reps
    env = make_env(cfg)
    exp = make_experiment(rcfg, env, cfg.iterations)
    p = 0.0 if extra.get("plain_next") else float(env.termination_prob)
    dtype = jnp.result_type(float)
    policy = make_policy(rcfg, env.observation_size, env.action_size, dtype)
    f_policy = policy.features
    base = dict(
        eta_bounds=tuple(rcfg.eta_bounds), dual_ridge=rcfg.dual_ridge, whiten_floor=rcfg.whiten_floor,
        d_form=rcfg.d_form, sigma=rcfg.sigma, sigma_scale=rcfg.sigma_scale, likelihood=rcfg.likelihood,
        rounds=rcfg.ml_rounds, log_d_bounds=tuple(rcfg.log_d_bounds), mean_ridge=rcfg.mean_ridge,
        noise_floor_rel=rcfg.noise_floor * float(np.finfo(np.float64).eps),
    )
    settings = numpy_reps.Settings(**{**base, **fields})
    b = jnp.asarray(beta, dtype)
    init = jax.jit(lambda k: exp.init(k, {"beta": b}))

    @jax.jit
    def inputs(state):
        rp = state.replay
        phi = feats.pendulum_rff(state.rff, rp.obs)
        nxt = reset_aware_next_features(feats.pendulum_rff(state.rff, rp.next_obs), state.phi0, p)
        return phi, nxt, rp.rewards, f_policy(rp.obs), rp.actions[..., 0], rp.mask

    @jax.jit
    def advance(state, mean, d):
        key, k_new = jax.random.split(state.key)
        new = sample_rollouts(env, k_new, rcfg.new_rollouts, policy, b, mean, jnp.sqrt(d), rcfg.horizon,
                              keep_features=False, keep_thetas=False)
        return state._replace(key=key, mean=mean, d=d, replay=replay_push(state.replay, new)), \
            average_reward(new.rewards, new.mask)

    out = []
    for seed in seeds:
        state = init(jax.random.PRNGKey(seed))
        log_d, rewards = [], []
        for _ in range(cfg.iterations):
            phi, nxt, r, f, a, mask = (np.asarray(x, np.float64) for x in inputs(state))
            h = int(np.max(np.sum(mask, axis=1)))          # crop to the longest valid rollout
            upd = numpy_reps.update(phi[:, :h], nxt[:, :h], r[:, :h], f[:, :h], a[:, :h], mask[:, :h], beta,
                                    np.asarray(state.mean, np.float64), np.asarray(state.d, np.float64),
                                    rcfg.epsilon, settings)
            mean, d = upd["mean"], upd["d"]
            if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(d))):
                mean, d = np.asarray(state.mean), np.asarray(state.d)
            state, rew = advance(state, jnp.asarray(mean, dtype), jnp.asarray(d, dtype))
            log_d.append(np.log(d))
            rewards.append(float(rew))
        out.append(trial_record(seed, np.array(log_d), np.array(rewards), None, rcfg.log_d_bounds[0]))
    return out


def summarise(trials):
    keys = [f"log_d_{it}" for it in REPORT_AT if f"log_d_{it}" in trials[0]]
    return {
        **{f"mean_{k}": [round(float(x), 2) for x in np.mean([t[k] for t in trials], axis=0)] for k in keys},
        "trials_any_at_bound": sum(t["first_any_at_bound"] is not None for t in trials),
        "trials_all_at_bound": sum(t["first_all_at_bound"] is not None for t in trials),
        "mean_final_reward": round(float(np.mean([t["final_reward"] for t in trials])), 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", default="core",
                        help="comma-separated names, 'core' (default) or 'all'; known: " + ", ".join(VARIANTS))
    parser.add_argument("--trials", type=int, default=1)
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--beta", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0, help="trial k uses PRNGKey(seed + k)")
    args = parser.parse_args()
    groups = {"core": list(CORE), "all": list(VARIANTS)}
    names = [n for v in args.variants.split(",") if v for n in groups.get(v, [v])]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variants {unknown}; known: {list(VARIANTS)}")
    # float32 variants first: jax_enable_x64 is switched on once, before the first x64 one
    names.sort(key=lambda v: VARIANTS[v][1])
    seeds = [args.seed + k for k in range(args.trials)]
    start = time.perf_counter()
    for name in names:
        backend, x64, fields, extra = VARIANTS[name]
        if x64 and not jax.config.jax_enable_x64:
            jax.config.update("jax_enable_x64", True)
        cfg = load(args.iterations)
        t0 = time.perf_counter()
        if backend == "gx":
            trials = run_gx(cfg, fields, extra, seeds, args.beta)
        else:
            trials = run_np(cfg, fields, extra, seeds, args.beta)
        print(json.dumps({
            "variant": name, "backend": "gexplore" if backend == "gx" else "numpy_reps",
            "x64": x64, "settings": {**fields, **extra}, "beta": args.beta, "base": BASE_OVERRIDES,
            "iterations": args.iterations, **summarise(trials), "trials": trials,
            "seconds": round(time.perf_counter() - t0, 1),
        }), flush=True)
    print(json.dumps({"total_seconds": round(time.perf_counter() - start, 1)}), flush=True)


if __name__ == "__main__":
    main()
