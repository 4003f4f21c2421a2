"""Why the REPS dual once stalled: joint Newton steps in (eta, v) against Newton on v.

Runs ``--iterations`` updates of one Fig. 3a trial (``configs/fig3a_balance.toml``,
coherence ``--beta``, trial key ``PRNGKey(--seed)``), then, on that replay's
standardised and whitened dual, runs from v = 0 for ``--steps`` steps

* ``joint``: the earlier solver, damped Newton steps in (eta, v) jointly with the 16
  step lengths 1 .. 2^-15, eta clipped to its bounds (kept here, not in the library);
* ``eliminated``: the current one, ``gexplore.reps.dual._newton_dual`` (Newton on v
  with eta(v) re-solved for KL = eps).

Prints one JSON line with the dual value and the projected gradient norm each reaches.

    python -m benchmarks.investigations.dual_stall [--beta 0.5] [--iterations 12] [--seed 3] [--steps 40]
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp

from gexplore.core import features as feats
from gexplore.config import load_config, make_env
from gexplore.numerics.linalg import solve_spd_clamped
from gexplore.reps import dual as D
from gexplore.reps import make_experiment, reset_aware_next_features


def late_dual(beta: float, iterations: int, seed: int):
    """(z, x, mask, cfg.reps) of the dual after ``iterations`` updates of one trial."""
    cfg = load_config("configs/fig3a_balance.toml")
    env = make_env(cfg)
    experiment = make_experiment(cfg, env=env)
    hyper = {"beta": jnp.asarray(beta, jnp.float32)}
    state = jax.jit(experiment.init)(jax.random.PRNGKey(seed), hyper)
    step = jax.jit(experiment.iteration)
    for _ in range(iterations):
        state, _ = step(state, hyper)
    rp, r = state.replay, cfg.reps
    phi = feats.pendulum_rff(state.rff, rp.obs)
    nxt = reset_aware_next_features(feats.pendulum_rff(state.rff, rp.next_obs), state.phi0, env.termination_prob)
    k = phi.shape[-1]
    mask = rp.mask.reshape(-1)
    dphi = jnp.where(mask[:, None] > 0, (nxt - phi).reshape(-1, k), 0.0)
    z, _ = D.standardise_rewards(rp.rewards.reshape(-1), mask)
    _, x = D.whiten_rows(dphi, mask, r.whiten_floor)
    return z, x, mask, r


def joint_newton(z, x, mask, eps, lo, hi, ridge, steps: int):
    """(eta, v) after ``steps`` damped Newton steps in (eta, v) from v = 0 (the earlier solver)."""
    k = x.shape[1]
    lengths = 0.5 ** jnp.arange(16.0)
    eta = jnp.exp(D.log_eta_for_kl(z, mask, eps, jnp.log(lo), jnp.log(hi)))
    v = jnp.zeros((k,))
    values = jax.vmap(D._dual_value, in_axes=(None, None, None, 0, 0, None, None))

    def body(_, carry):
        eta, v = carry
        value, grad, hess = D._dual_terms(z, x, mask, eta, v, eps, ridge)
        jitter = 1e-7 * jnp.max(jnp.diagonal(hess))
        step, _ = solve_spd_clamped(hess + jitter * jnp.eye(k + 1), grad)
        etas = jnp.clip(eta - lengths * step[0], lo, hi)
        vs = v[None] - lengths[:, None] * step[None, 1:]
        tried = values(z, x, mask, etas, vs, eps, ridge)
        ok = jnp.isfinite(tried) & (tried <= value)
        first = jnp.argmax(ok)
        return jnp.where(ok[first], etas[first], eta), jnp.where(ok[first], vs[first], v)

    return jax.lax.fori_loop(0, steps, body, (eta, v))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beta", type=float, default=0.5)
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--steps", type=int, default=40)
    args = ap.parse_args(argv)
    z, x, mask, r = late_dual(args.beta, args.iterations, args.seed)
    eps, (lo, hi), ridge = jnp.float32(r.epsilon), (jnp.float32(b) for b in r.eta_bounds), r.dual_ridge
    out = {"benchmark": "dual_stall", "beta": args.beta, "iterations": args.iterations, "steps": args.steps}
    eta, v = jax.jit(joint_newton, static_argnums=(7,))(z, x, mask, eps, lo, hi, ridge, args.steps)
    v2, eta2, used, *_ = jax.jit(D._newton_dual, static_argnums=(7, 8))(z, x, mask, eps, lo, hi, ridge, args.steps,
                                                                        r.dual_tol)
    for name, (e, vv) in (("joint", (eta, v)), ("eliminated", (eta2, v2))):
        value = D._dual_value(z, x, mask, e, vv, eps, ridge)
        out[name] = {"dual_value": float(value), "eta": float(e),
                     "grad_norm": float(D._projected_grad_norm(z, x, mask, e, vv, eps, ridge, lo, hi))}
    out["eliminated"]["steps_above_tol"] = int(used)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
