"""The tactile hand's solvers (gexplore.reps.hand_fit, gexplore.reps.hand_dual): the
eigenbasis form of the lambda likelihood against the Cholesky form, and the solvers
against jaxopt's L-BFGS with a zoom line search on real Fig. 6 replay data."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gexplore.config import load_config
from gexplore.processes.chain import correlation_matrix
from gexplore.reps import hand, hand_fit, spectral
from gexplore.numerics.solvers import minimize

ROOT = Path(__file__).resolve().parent.parent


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
        hand.HandREPSConfig(**{field: value}).validate()
