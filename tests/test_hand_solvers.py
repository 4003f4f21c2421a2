"""The tactile hand's solvers (gexplore.reps.hand_fit, gexplore.reps.hand_dual): the
eigenbasis form of the lambda likelihood against the Cholesky form; the block dual's
Newton step against the dense one, its weights against a float64 SciPy reference on a
real Fig. 6 replay (tests/data/hand_replay.npz, benchmarks/hand_replays.py) and its
health there; the lambda fit against jaxopt's L-BFGS on real replay data."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import hand_dual_reference, hand_replays
from gexplore.config import load_config
from gexplore.processes.chain import correlation_matrix
from gexplore.reps import dual, hand, hand_dual, hand_fit, spectral
from gexplore.numerics.solvers import minimize

ROOT = Path(__file__).resolve().parent.parent
FIXTURE = ROOT / "tests" / "data" / "hand_replay.npz"


def _rollouts(seed=0, M=6, H=8, K=20):
    k = jax.random.split(jax.random.PRNGKey(seed), 3)
    f = jax.random.normal(k[0], (M, H, K)) / jnp.sqrt(K)
    resid = jax.random.normal(k[1], (M, H))
    w = jnp.exp(jax.random.normal(k[2], (M, H)))
    mask = jnp.ones((M, H)).at[1].set(0.0).at[2, 5:].set(0.0)      # a masked rollout, a cut one
    return jnp.einsum("mhk,mjk->mhj", f, f), resid, w, mask


_spectral_objective = jax.jit(hand_fit.spectral_objective)                    # one program for every lam
_spherical_objective = jax.jit(hand_fit.spherical_objective, static_argnums=7)  # and beta


@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0])
def test_spectral_objective_equals_the_cholesky_objective(beta):
    gram, resid, w, mask = _rollouts()
    spectra = jax.jit(spectral.rollout_spectra)(gram, mask, correlation_matrix(beta, gram.shape[-1]))
    for lam in (1e-3, 0.25, 4.0):
        ours = _spectral_objective(lam, 0.05 * lam, spectra, resid, w, mask)
        ref = _spherical_objective(lam, 0.05 * lam, gram, resid, w, mask, beta, "paper")
        np.testing.assert_allclose(ours, ref, rtol=1e-4)


def _replay_inputs(betas):
    """The first update's inputs of real Fig. 6 cells (90 MJX rollouts each) at ``betas``."""
    cfg = load_config(ROOT / "configs" / "fig6_hand.toml")
    exp = hand.make_experiment(cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), len(betas))
    state = jax.jit(jax.vmap(exp.init))(keys, {"beta": jnp.asarray(betas)})
    inputs = jax.jit(jax.vmap(lambda rp, rff: hand.update_inputs(rp, rff, cfg.reps)))(state.replay, state.rff)
    return cfg.reps, state, inputs


@pytest.mark.slow  # 90 real MJX rollouts per beta
def test_hand_solvers_reach_the_objectives_of_lbfgs_on_fig6_replays():
    betas = (0.0, 0.5, 1.0)
    r, state, inputs = _replay_inputs(betas)

    def one(inp, beta, mean, lam):
        dual = hand.hand_dual(inp, r)
        w = dual.weights.reshape(inp.mask.shape)
        a, mu, l0 = inp.actions[0], mean[0], lam[0]
        objective = hand_fit.lambda_objective(inp.phi, inp.gram, a, w, inp.mask, beta, mu, r)
        lam_new, _, _ = hand_fit.fit_lambda(objective, l0, r)
        # the previous fit: jaxopt L-BFGS (zoom line search) on the Cholesky form
        G, M = inp.mask.shape[:2]
        flat = lambda x: x.reshape((G * M,) + x.shape[2:])
        resid = a - jnp.einsum("gmhk,gk->gmh", inp.phi, mu)
        chol = lambda ll: hand_fit.spherical_objective(ll, r.sigma_scale * ll, flat(inp.gram), flat(resid), flat(w),
                                                       flat(inp.mask), beta, r.likelihood, r.noise_floor)
        lo, hi = (jnp.full((1,), b) for b in r.log_d_bounds)
        old = minimize(lambda y: chol(jnp.exp(y[0])), jnp.log(l0)[None], lo, hi, r.d_maxiter, r.d_tol)
        return chol(lam_new), chol(jnp.exp(old.params[0])), dual.kl

    new_obj, old_obj, kl = jax.jit(jax.vmap(one))(inputs, jnp.asarray(betas), state.mean, state.lam)
    # 1e-5 relative: about the float32 rounding of the objective, a mean over 2700 steps
    assert np.all(np.asarray(new_obj) <= np.asarray(old_obj) + 1e-5 * np.abs(np.asarray(old_obj))), (new_obj, old_obj)
    np.testing.assert_allclose(kl, r.epsilon, rtol=1e-3)


@pytest.mark.parametrize("field, value", [("d_max_rejections", 0), ("d_min_step", 0.0)])
def test_lambda_fit_stopping_rules_are_validated_by_name(field, value):
    with pytest.raises(ValueError, match=rf"reps\.{field}"):
        hand.hand_config(**{field: value}).validate()


def test_the_block_newton_step_equals_the_dense_one_on_the_full_features():
    # the goal blocks plus the reset rows' shared start features, as one dense (n, G K) x
    G, N, K = 3, 40, 6
    k = jax.random.split(jax.random.PRNGKey(6), 4)
    xw = jax.random.normal(k[0], (G, N, K))
    rs = (jnp.arange(N) % 8 == 7).astype(jnp.float32)[None].repeat(G, 0)
    cw = jax.random.normal(k[1], (G, K)) / G
    m = jnp.ones(G * N)
    z = dual.standardise_rewards(3.0 * jax.random.normal(k[2], (G * N,)) + xw[..., 0].reshape(-1), m)[0]
    full = jnp.zeros((G, N, G, K))
    for g in range(G):
        full = full.at[g, :, g].set(xw[g])
    full = full.reshape(G * N, G * K) + rs.reshape(-1, 1) * cw.reshape(1, -1)
    args = (jnp.float32(0.5), 1e-3, jnp.float32(1e-4), jnp.float32(1e4))
    dense, block = dual.dense_rows(z, full, m, *args), hand_dual.block_rows(z, xw, rs, cw, m, *args)
    v, eta = 0.1 * jax.random.normal(k[3], (G * K,)), jnp.float32(0.7)
    for ours, ref in zip(jax.jit(block.newton)(eta, v)[:3], jax.jit(dense.newton)(eta, v)[:3]):
        np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(ref))))


@pytest.fixture(scope="module")
def real_replay():
    """The update inputs of one real Fig. 6 replay, its dual, and the config."""
    _, _, replays, rffs, cfg = hand_replays.load(FIXTURE)
    inp = jax.jit(lambda rp, rff: hand.update_inputs(rp, rff, cfg))(replays[0], rffs[0])
    return cfg, inp, jax.jit(lambda i: hand.hand_dual(i, cfg))(inp)


@pytest.mark.slow  # the SciPy reference takes 20-40 s on 2 busy cores
def test_the_block_dual_reaches_a_float64_scipy_reference_on_a_real_replay(real_replay):
    cfg, inp, ours = real_replay
    G = inp.mask.shape[0]
    host = jax.tree.map(lambda a: np.asarray(a, float), inp)
    ref = hand_dual_reference.solve(host.rewards, host.dphi, cfg.epsilon, host.mask.reshape(G, -1),
                                    dual_ridge=cfg.dual_ridge, whiten_floor=cfg.whiten_floor,
                                    eta_bounds=cfg.eta_bounds, reset=host.reset, start_features=host.start_features)
    assert ref["grad_norm"] < 1e-7
    assert hand_dual_reference.relative_l1(ours.weights, ref["weights"]) <= 1e-4


def _perturbed(cfg, inp, size):
    """The fixture's dual at its Newton solution with v' (whitened units) moved by
    ``size`` x its norm along a fixed random direction, eta kept."""
    G = inp.mask.shape[0]
    prob = hand_dual.block_problem(inp.rewards, inp.dphi, cfg.epsilon, inp.mask.reshape(G, -1),
                                   eta_bounds=cfg.eta_bounds, dual_ridge=cfg.dual_ridge,
                                   whiten_floor=cfg.whiten_floor, reset=inp.reset,
                                   start_features=inp.start_features)
    out = dual.newton_dual(prob.z, prob.rows, prob.mask, prob.eps, prob.lo, prob.hi, cfg.dual_ridge,
                           cfg.dual_maxiter, cfg.dual_tol)
    direction = jax.random.normal(jax.random.PRNGKey(0), out.v.shape)
    v = out.v + size * jnp.linalg.norm(out.v) * direction / jnp.linalg.norm(direction)
    zero = jnp.zeros((), jnp.int32)
    moved = dual.NewtonResult(v, out.eta, zero, zero, jnp.zeros((), bool), zero)
    return hand_dual.finish_block_dual(prob, moved, cfg.eta_bounds, cfg.dual_weight_tol, cfg.dual_tol)


@pytest.mark.slow  # compiles the block dual twice: ~90 s on 2 busy cores
def test_dual_health_fires_on_weights_off_by_more_than_a_percent_and_not_on_the_solution(real_replay):
    cfg, inp, ours = real_replay
    assert float(ours.health.converged) == 1.0 and float(ours.health.weight_error) < 1e-3
    at = jax.jit(lambda size: _perturbed(cfg, inp, size))
    errors = []
    for size in (0.01, 0.1, 1.0):
        moved = at(size)
        error = float(jnp.sum(jnp.abs(moved.weights - ours.weights)) / jnp.sum(ours.weights))
        errors.append(error)
        if error > 1e-2:
            assert float(moved.health.converged) == 0.0, (size, error)
        if error < 1e-3:
            assert float(moved.health.converged) == 1.0, (size, error)
        assert float(moved.health.weight_error) == pytest.approx(error, rel=0.5)
    assert errors[0] < 1e-3 and errors[-1] > 1e-2, errors
