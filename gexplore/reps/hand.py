"""REPS with generalized exploration on the tactile hand (paper Sec. 3.7, Fig. 6).

The task: switch between three grips of a held block (envs.hand), 30 policy steps per
rollout. Features f(s, g) = rff(s) (x) onehot(g): 500 random Fourier features of the
two controlled joint angles in the block of the target grip (1500 features), for the
value function and for the policy a = f(s, g)^T theta (one column per PD target, each
on the beta chain around N(mu_k, lambda_k I), sigma_k = 0.05 lambda_k).

Every sample lies in its target's block, so the GLS mean is three 500-dimensional
problems per output (:func:`block_gls_mean`) and the dual's v is (3, 500), solved by
L-BFGS (:func:`solve_block_dual`); rollouts are kept grouped by target, arrays
(G = 3, M_g, H, ...). The end of a rollout is read as a reset by default
(``reset_at_horizon``). Unstable rollouts get mask 0 and zeros in every number.

Metrics per iteration: ``reward``, ``kl``, ``eta``, ``kept_fraction``,
``unstable_rollouts``, ``rms_action_diff``, ``ml_ok``, ``policy_var`` (2,) lambda,
``ml_objective`` (2,), ``initial_reward`` and the solver health of
:func:`gexplore.reps.learner.health_metrics`. The design in full (block structure,
dual, fit, the reset, the choices of defaults): ``docs/HAND_REPS.md``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore import features as feats
from gexplore import policies
from gexplore.experiment import Experiment, at_full_precision
from gexplore.exploration import correlation_matrix
from gexplore.linalg import cholesky_clamped, full_precision, solve_lower
from gexplore.solvers import minimize
from gexplore.reps.dual import (
    DualHealth, DualSolution, finish_dual, log_eta_for_kl, masked_log_mean_exp, standardise_rewards, whiten_rows,
)
from gexplore.reps.learner import field_checks, health_metrics
from gexplore.rollout import average_reward, replay_push, rms_action_diff, rollout, zero_masked
from gexplore.reps.mlfit import LIKELIHOODS, NOISE_FLOOR, MLFit, dense_whiten, fraction_at_bounds, gaussian_terms, noise_floor_rel

NUM_GOALS = 3        # grips (envs.hand.grips.GRIP_NAMES)
NUM_OUTPUTS = 2      # PD targets of index and middle


# ================================================================== config


@dataclasses.dataclass(frozen=True)
class HandREPSConfig:
    """The ``[reps]`` table of the tactile-hand task (Sec. 3.7; docs/HAND_REPS.md).

    epsilon: KL bound (0.5).
    initial_rollouts: rollouts before the first update = replay size R (90); a
      multiple of 3 (equal counts per target).
    new_rollouts: fresh rollouts per iteration replacing the oldest (30); a multiple of
      3, <= initial_rollouts.
    horizon: policy steps per rollout (30 = 1.5 s; no termination inside).
    num_features: K random Fourier features of the two joint angles (500; x 3 goals).
    bandwidths: RFF bandwidths of (index, middle) angle in rad (0.25, 0.25); our
      choice (not printed in the paper): about a fifth of the joints' 1.3 rad range, so
      the policy can act differently at the grips' settled angles (0.6 and -0.1 rad
      targets).
    d_init: lambda_0 of D = lambda I per output (0.25; docs/HAND_REPS.md).
    sigma_scale: sigma = sigma_scale x lambda (0.05, as for the swing-up).
    likelihood: ``"paper"`` (unweighted log det) or ``"weighted"`` (``reps`` docstring).
    ml_rounds: mu / lambda alternation rounds (1).
    dual_maxiter: L-BFGS iterations of the dual (100); d_maxiter: of the lambda fit (20).
    eta_bounds: eta in units of the rewards' std; dual_ridge: ridge on v' (1e-3);
    whiten_floor: relative floor of the dual's whitening (1e-4);
    mean_ridge: rho / (tr(M) / d) of the GLS mean (1e-4); log_d_bounds: bounds of log lambda.
      Both are 100x the pendulum's 1e-6: the 500 RFF of two joint angles that stay near
      a few grip poses are nearly collinear, and a float32 Cholesky of a 500 x 500 block
      needs a relative jitter well above n x float eps (3e-5); with 1e-6 the GLS pivots
      underflowed and every fit fell back (ml_ok = 0) in a first grid run.
    standardise_rewards: solve the dual in units of the rewards' std (True).
    noise_floor: relative floor of C's noise variance in float eps (100, as the pendulums).
    dual_tol: L-BFGS gradient tolerance of the dual (1e-5); d_tol: of the lambda fit (1e-4).
      A fit that stops above its tolerance is counted (``health_*_unconverged``).
    reset_at_horizon: treat the end of a rollout (the horizon) as a reset (True): the
      expected next features of the last step are those of the start distribution,
      E[phi(s0, g0)] over the replay's start states and goals, as the pendulums treat
      their horizon cut (notes §4). False: the last step's successor s_H enters like
      every other, phi' = phi(s_H, g) (the behaviour before this option).
    """

    epsilon: float = 0.5
    initial_rollouts: int = 90
    new_rollouts: int = 30
    horizon: int = 30
    num_features: int = 500
    bandwidths: tuple[float, float] = (0.25, 0.25)
    d_init: float = 0.25
    sigma_scale: float = 0.05
    likelihood: str = "paper"
    ml_rounds: int = 1
    dual_maxiter: int = 100
    d_maxiter: int = 20
    eta_bounds: tuple[float, float] = (1e-4, 1e4)
    dual_ridge: float = 1e-3
    whiten_floor: float = 1e-4
    mean_ridge: float = 1e-4
    log_d_bounds: tuple[float, float] = (-15.0, 15.0)
    standardise_rewards: bool = True
    noise_floor: float = 100.0
    dual_tol: float = 1e-5
    d_tol: float = 1e-4
    reset_at_horizon: bool = True

    @property
    def policy_dim(self) -> int:
        """Parameters per action output: 3 K (1500)."""
        return NUM_GOALS * self.num_features

    def validate(self, prefix: str = "reps") -> None:
        """Raises ``ValueError`` naming ``<prefix>.<field>`` and what is allowed."""

        fail, integer = field_checks(self, prefix)

        def positive(name):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                fail(name, "a finite number > 0", value)

        positive("epsilon")
        for name, low in (("initial_rollouts", 3), ("new_rollouts", 3), ("horizon", 2), ("num_features", 1),
                          ("ml_rounds", 1), ("dual_maxiter", 1), ("d_maxiter", 1)):
            integer(name, low)
        for name in ("initial_rollouts", "new_rollouts"):
            if getattr(self, name) % NUM_GOALS:
                fail(name, f"a multiple of {NUM_GOALS} (each target grip equally often)", getattr(self, name))
        if self.new_rollouts > self.initial_rollouts:
            fail("new_rollouts", f"<= initial_rollouts ({self.initial_rollouts})", self.new_rollouts)
        if self.horizon > 1000:
            fail("horizon", "an integer in [2, 1000]", self.horizon)
        if len(self.bandwidths) != 2 or any(not (b > 0 and math.isfinite(b)) for b in self.bandwidths):
            fail("bandwidths", "two finite numbers > 0 (index and middle angle, rad)", self.bandwidths)
        positive("d_init")
        positive("sigma_scale")
        if self.likelihood not in LIKELIHOODS:
            fail("likelihood", f"one of {LIKELIHOODS}", self.likelihood)
        lo, hi = self.eta_bounds
        if not (0 < lo < 1 < hi < math.inf):
            fail("eta_bounds", "(low, high) with 0 < low < 1 < high < inf", self.eta_bounds)
        for name in ("dual_ridge", "whiten_floor", "mean_ridge", "noise_floor"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (value >= 0 and math.isfinite(value)):
                fail(name, "a finite number >= 0", value)
        positive("dual_tol")
        positive("d_tol")
        for name in ("standardise_rewards", "reset_at_horizon"):
            if not isinstance(getattr(self, name), bool):
                fail(name, "true or false", getattr(self, name))
        lo, hi = self.log_d_bounds
        if not (-math.inf < lo < hi < math.inf):
            fail("log_d_bounds", "(low, high) finite with low < high", self.log_d_bounds)
        if not lo <= math.log(self.d_init) <= hi:
            fail("d_init", f"within exp(log_d_bounds) = [{math.exp(lo):.3g}, {math.exp(hi):.3g}]", self.d_init)


# ================================================================== features and chain


def hand_features(rff_params: feats.RFFParams, obs: jax.Array, goal: jax.Array) -> jax.Array:
    """The full features f(s, g) = rff(s) (x) onehot(g); obs (..., 2), goal (...) -> (..., 3 K).

    The learner works with the active block rff(s) (..., K) and the grouping by goal;
    this is the 1500-dimensional vector that block stands for.
    """
    return feats.one_hot_product(feats.rff(rff_params, obs), goal, NUM_GOALS)


# ================================================================== blocked linear algebra
#
# cholesky / solve_lower are column scans that read the whole matrix (and all
# right-hand sides) at every step: for the 500 x 500 blocks here, batched over a grid,
# that is memory-bound (a solve with 900 right-hand sides moved ~70 GB per update).
# The blocked forms below do the same arithmetic with matrix products between small
# scans: Python loops over static blocks of ``BLOCK`` rows, the diagonal blocks
# factorised / solved by the reps scans. Still no LAPACK call (see reps).

BLOCK = 64


def blocked_cholesky_clamped(a: jax.Array, block: int = BLOCK) -> tuple[jax.Array, jax.Array]:
    """(L, clamped pivots ()) of SPD ``a`` (n, n), right-looking by blocks; L equals
    :func:`gexplore.linalg.cholesky`."""
    n = a.shape[-1]
    chol = jnp.zeros_like(a)
    clamped = jnp.zeros((), jnp.int32)
    rest = a
    for j0 in range(0, n, block):
        j1 = min(j0 + block, n)
        ljj, more = cholesky_clamped(rest[j0:j1, j0:j1])
        clamped = clamped + more
        chol = chol.at[j0:j1, j0:j1].set(ljj)
        if j1 < n:
            panel = solve_lower(ljj, rest[j1:, j0:j1].T).T          # A_ij L_jj^{-T}
            chol = chol.at[j1:, j0:j1].set(panel)
            rest = rest.at[j1:, j1:].add(-panel @ panel.T)
    return chol, clamped


def blocked_cholesky(a: jax.Array, block: int = BLOCK) -> jax.Array:
    """Lower Cholesky factor of SPD ``a`` (n, n) by blocks: :func:`blocked_cholesky_clamped` without the count."""
    return blocked_cholesky_clamped(a, block)[0]


def blocked_solve_lower(chol: jax.Array, b: jax.Array, block: int = BLOCK) -> jax.Array:
    """L^{-1} b for lower-triangular ``chol`` (n, n), ``b`` (n, m), by blocks; equals solve_lower."""
    n = chol.shape[0]
    x = jnp.zeros_like(b)
    for i0 in range(0, n, block):
        i1 = min(i0 + block, n)
        rhs = b[i0:i1] - chol[i0:i1, :i0] @ x[:i0]
        x = x.at[i0:i1].set(solve_lower(chol[i0:i1, i0:i1], rhs))
    return x


def blocked_solve_spd(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(a^{-1} b, clamped pivots ()) for SPD ``a`` (n, n) and a vector ``b`` (n,)."""
    chol, clamped = blocked_cholesky_clamped(a)
    return solve_lower(chol, solve_lower(chol, b), transpose=True), clamped


# ================================================================== rollouts


class HandRollouts(NamedTuple):
    """Rollouts grouped by target grip, leaves (..., H, ...) with ``...`` = (G, M_g) in a replay.

    obs, next_obs: (..., H, 2) s_t and s_{t+1} (joint angles).
    actions: (..., H, 2) the policy's a_t = f(s_t)^T theta_t before clipping (Eq. 15 models these).
    applied: (..., H, 2) the clipped PD targets the env applied.
    rewards: (..., H). mask: (..., H) 1 on the samples of stable rollouts, 0 on unstable ones.
    start, target: (...) int32 grips. dropped, unstable: (...) float 0/1 at the rollout's end.
    Unstable rollouts hold zeros in obs, next_obs, actions, applied and rewards.
    """

    obs: jax.Array
    next_obs: jax.Array
    actions: jax.Array
    applied: jax.Array
    rewards: jax.Array
    mask: jax.Array
    start: jax.Array
    target: jax.Array
    dropped: jax.Array
    unstable: jax.Array


def hand_rollout(env, key, start, target, beta, mean, lam, horizon: int, rff_params) -> HandRollouts:
    """One rollout from ``start`` towards ``target``: :func:`gexplore.rollout.rollout`
    of the policy a = rff(s)^T Theta_target (Theta_target (K, 2), the target's block)
    with the beta chain over vec(Theta_target) around N(vec(mu_target), diag(lambda_k))
    (lambda_k for the K entries of output k), plus the grips and the end-of-rollout flags.

    Args:
      env: a TactileHand (``reset_with``, ``step``, info ``pd_target``, ``dropped``, ``unstable``).
      key: PRNG key. start, target: () int grips. beta: ().
      mean: (2, 3, K) mu per output and goal block. lam: (2,) lambda per output.
      horizon: H, static. rff_params: the K random Fourier features.

    Returns:
      :class:`HandRollouts` with leaves (H, ...) (start, target, dropped, unstable: ()).
    """
    K = mean.shape[-1]
    policy = policies.rff(rff_params, NUM_OUTPUTS)
    mu = policies.vec(mean[:, target])                                     # (2 K,)
    scale = jnp.repeat(jnp.sqrt(lam), K)                                   # (2 K,) sqrt of diag(D)
    ro, final = rollout(env, key, policy, beta, mu, scale, horizon, reset=lambda k: env.reset_with(k, start, target),
                        applied_key="pd_target", keep_features=False, keep_thetas=False, return_final_state=True)
    obs, next_obs, actions, applied, rewards = ro.obs, ro.next_obs, ro.actions, ro.applied, ro.rewards
    dtype = rewards.dtype
    unstable = final.info["unstable"]
    dropped = final.info["dropped"]
    zero = lambda x: jnp.where(unstable, jnp.zeros_like(x), x)
    return HandRollouts(
        obs=zero(obs), next_obs=zero(next_obs), actions=zero(actions), applied=zero(applied),
        rewards=zero(rewards), mask=jnp.broadcast_to(1.0 - unstable.astype(dtype), rewards.shape),
        start=jnp.asarray(start, jnp.int32), target=jnp.asarray(target, jnp.int32),
        dropped=dropped.astype(dtype), unstable=unstable.astype(dtype),
    )


def grouped_grip_pairs(key: jax.Array, num: int) -> tuple[jax.Array, jax.Array]:
    """``balanced_grip_pairs(key, num)`` sorted by target and grouped: (3, num / 3) each.

    Row g holds the num / 3 rollouts with target g (their starts alternate between the
    two other grips).
    """
    from gexplore.envs.hand.grips import balanced_grip_pairs

    start, target = balanced_grip_pairs(key, num)
    order = jnp.argsort(target, stable=True)
    return start[order].reshape(NUM_GOALS, -1), target[order].reshape(NUM_GOALS, -1)


def sample_hand_rollouts(env, key, num: int, beta, mean, lam, horizon: int, rff_params) -> HandRollouts:
    """``num`` rollouts (a multiple of 3), grouped by target: leaves (3, num / 3, H, ...)."""
    k_pairs, k_roll = jax.random.split(key)
    start, target = grouped_grip_pairs(k_pairs, num)
    keys = jax.random.split(k_roll, num).reshape(NUM_GOALS, num // NUM_GOALS, -1)
    one = lambda k, s, g: hand_rollout(env, k, s, g, beta, mean, lam, horizon, rff_params)
    return jax.vmap(jax.vmap(one))(keys, start, target)


# ================================================================== dual


@full_precision
def solve_block_dual(
    rewards: jax.Array, dphi: jax.Array, epsilon, mask: jax.Array, *,
    eta_bounds=(1e-4, 1e4), dual_ridge: float = 1e-3, whiten_floor: float = 1e-6, maxiter: int = 100,
    reset: jax.Array | None = None, start_features: jax.Array | None = None, standardise: bool = True,
    tol: float = 1e-5,
) -> DualSolution:
    """The REPS dual (Eq. 8-12) for features in goal blocks (docs/HAND_REPS.md).

    Args:
      rewards: (G, N) r of the N samples whose target is goal g.
      dphi: (G, N, K) the feature difference in the sample's own block g (the full
        3 K-dimensional difference is this row in block g, zeros elsewhere, plus the
        reset term below).
      epsilon: () KL bound. mask: (G, N) valid samples; masked entries may hold anything.
      eta_bounds: eta in units of the rewards' std. dual_ridge, whiten_floor: see
        docs/HAND_REPS.md. maxiter: L-BFGS iterations; tol: its gradient tolerance.
      reset: (G, N) 1 at samples whose successor is a reset (the last step of a
        rollout); None: none is. start_features: (G, K) with reset, the blocks of
        E[phi(s0, g0)] over the start distribution (block h: P(g0 = h) E[rff(s0) | h]);
        a reset sample's full difference gets this vector added in every block.
      standardise: solve in units of the rewards' std (True) or in their own.

    Returns:
      :class:`DualSolution` with eta (), v (G, K) per goal block, weights (G, N)
      (mean one over valid samples, 0 at masked ones), kl () and its
      :class:`~gexplore.reps.dual.DualHealth`, whose residual and gradient are those of
      the full (1 + G K)-dimensional dual. Jittable and vmappable; a non-finite result
      gives uniform weights on the valid samples.
    """
    G, N, K = dphi.shape
    dtype = jnp.result_type(rewards.dtype, dphi.dtype, jnp.float32)
    m = (mask > 0).astype(dtype)
    x = jnp.where(m[..., None] > 0, dphi.astype(dtype), 0.0)
    z, scale = standardise_rewards(rewards.astype(dtype), m)
    if not standardise:
        z, scale = jnp.where(m > 0, rewards.astype(dtype), 0.0), jnp.ones((), dtype)

    whiten = lambda xg, mg: whiten_rows(xg, mg, whiten_floor, blocked_cholesky_clamped, blocked_solve_lower, True)
    chol, xw, clamped = jax.vmap(whiten)(x, m)                            # (G, K, K), (G, N, K), (G,)
    if reset is None:
        rs, cw = jnp.zeros((G, N), dtype), jnp.zeros((G, K), dtype)
    else:
        rs = jnp.where(m > 0, reset.astype(dtype), 0.0)
        cw = jax.vmap(solve_lower)(chol, start_features.astype(dtype))    # (G, K) whitened start blocks
    eps = jnp.asarray(epsilon, dtype)
    log_lo, log_hi = (jnp.log(jnp.asarray(b, dtype)) for b in eta_bounds)
    zf, mf = z.reshape(-1), m.reshape(-1)

    def deltas(vw):
        return (z + jnp.einsum("gnk,gk->gn", xw, vw) + rs * jnp.sum(cw * vw)).reshape(-1)

    def dual(params):
        log_eta, vw = params
        eta = jnp.exp(log_eta)
        delta = deltas(vw)
        return eta * eps + eta * masked_log_mean_exp(delta / eta, mf) + 0.5 * dual_ridge * jnp.sum(vw**2)

    inf = jnp.full((G, K), jnp.inf, dtype)
    start = (log_eta_for_kl(zf, mf, eps, log_lo, log_hi), jnp.zeros((G, K), dtype))
    out = minimize(dual, start, (log_lo, -inf), (log_hi, inf), maxiter, tol)
    _, vw = out.params
    delta = deltas(vw)
    log_eta = log_eta_for_kl(delta, mf, eps, log_lo, log_hi)
    v = scale * jax.vmap(lambda c, w: solve_lower(c, w, transpose=True))(chol, vw)
    sol = finish_dual(delta, mf, log_eta, scale, v, eta_bounds[1])
    weights = sol.weights.reshape(G, N)
    # health at full size: the full gradient (eta entry projected onto its bounds) and
    # the constraint residual over all G K whitened feature differences
    g_eta, g_v = jax.grad(dual)((log_eta, vw))
    lo_b, hi_b = math.log(eta_bounds[0]), math.log(eta_bounds[1])
    at_bound = (log_eta <= lo_b + 1e-3) | (log_eta >= hi_b - 1e-3)
    held = ((log_eta <= lo_b + 1e-3) & (g_eta > 0)) | ((log_eta >= hi_b - 1e-3) & (g_eta < 0))
    grad_norm = jnp.sqrt(jnp.where(held, 0.0, g_eta) ** 2 + jnp.sum(g_v**2))
    count = jnp.maximum(jnp.sum(m), 1.0)

    def drift(w):
        return (jnp.einsum("gn,gnk->gk", w * m, xw) + jnp.sum(w * m * rs) * cw) / count

    residual = jnp.linalg.norm(drift(weights)) / (jnp.linalg.norm(drift(jnp.ones_like(m))) + jnp.finfo(dtype).tiny)
    health = DualHealth(
        residual=residual, grad_norm=grad_norm, iterations=out.iterations.astype(dtype),
        converged=out.converged.astype(dtype), eta_at_bound=at_bound.astype(dtype),
        fallback=sol.health.fallback, clamped_pivots=jnp.sum(clamped).astype(dtype),
    )
    return sol._replace(weights=weights, health=health)


# ================================================================== weighted ML


@full_precision
def block_gls_mean(features, actions, weights, mask, lam, sigma, beta, prior_mean, ridge: float = 1e-6,
                   noise_floor: float = NOISE_FLOOR):
    """mu* of Eq. 18 (with the inverse) for D = lambda I and goal-block features.

    Args:
      features: (G, M, H, K) active-block features rff(s) of the M rollouts of each goal.
      actions: (G, M, H) one output's actions. weights, mask: (G, M, H).
      lam: () lambda. sigma: () noise std. beta: (). prior_mean: (G, K) the current mu.
      ridge: rho / (tr(normal) / (G K)), rho from the trace of the full 3 K x 3 K normal
        matrix, so the result equals ``gls_mean`` on the full features.

    Returns:
      ((G, K), ()): per block mu_g = (N_g + rho I)^{-1} (b_g + rho mu_old_g), and the
      number of Cholesky pivots clamped in the block solves;
      N_g = sum_{i in g} F_i^T W^{1/2} C_i^{-1} W^{1/2} F_i (the full normal matrix is
      block diagonal: rollout i touches block g only).
    """
    G, M, H, K = features.shape
    dtype = features.dtype
    corr = correlation_matrix(beta, H).astype(dtype)
    sw = jnp.sqrt(jnp.where(mask > 0, jnp.maximum(weights, 0.0), 0.0))
    y = jnp.concatenate([sw[..., None] * features, (sw * actions)[..., None]], axis=-1)
    d_diag = jnp.full((K,), lam, dtype)
    whiten = lambda f, yy, mm: dense_whiten(f, yy, mm, d_diag, sigma, corr, noise_floor)[0]
    zz = jax.vmap(jax.vmap(whiten))(features, y, mask)                     # (G, M, H, K+1)
    wf, wa = zz[..., :-1], zz[..., -1]
    normal = jnp.einsum("gmhd,gmhe->gde", wf, wf)
    rhs = jnp.einsum("gmhd,gmh->gd", wf, wa)
    rho = ridge * jnp.sum(jnp.trace(normal, axis1=1, axis2=2)) / (G * K) + jnp.finfo(dtype).tiny
    eye = jnp.eye(K, dtype=dtype)
    mu, clamped = jax.vmap(lambda n, b, p: blocked_solve_spd(n + rho * eye, b + rho * p))(normal, rhs, prior_mean)
    return mu, jnp.sum(clamped)


def spherical_objective(lam, sigma, gram, residuals, weights, mask, beta, likelihood: str = "paper",
                        noise_floor: float = NOISE_FLOOR):
    """``ml_objective`` for D = lambda I from the rollouts' Gram matrices.

    Args:
      lam: () lambda. sigma: () noise std (C adds the same floor as ``action_noise``).
      gram: (M, H, H) F_i F_i^T of each rollout (active block). residuals: (M, H)
        a - F_i mu. weights, mask: (M, H). beta: (). likelihood: "paper" | "weighted".
        noise_floor: as in :func:`gexplore.reps.mlfit.action_noise`.

    Returns:
      () 1/(2 N) sum_i [log det C_i + u_i^T C_i^{-1} u_i], u = W^{1/2} residuals,
      C_i = lambda gram_i o E + sigma_eff^2 I (identity rows on masked steps).
    """
    M, H, _ = gram.shape
    dtype = gram.dtype
    valid = mask > 0
    corr = correlation_matrix(beta, H).astype(dtype)
    eye = jnp.eye(H, dtype=dtype)

    def cov(g, v):
        diag = lam * jnp.diagonal(g)
        tau = noise_floor_rel(dtype, noise_floor)
        floor = tau * jnp.sum(jnp.where(v, diag, 0.0)) / jnp.maximum(jnp.sum(v), 1)
        noise = jnp.maximum(sigma**2, floor)
        both = v[:, None] & v[None, :]
        return jnp.where(both, lam * g * corr + noise * eye, eye)

    c_mat = jax.vmap(cov)(gram, valid)
    u = jnp.sqrt(jnp.where(valid, jnp.maximum(weights, 0.0), 0.0)) * jnp.where(valid, residuals, 0.0)
    vf = valid.astype(dtype)
    c = vf if likelihood == "paper" else vf * weights
    logdet, quad = jax.vmap(gaussian_terms)(c_mat, u, c)
    return 0.5 * (jnp.sum(logdet) + jnp.sum(quad)) / jnp.maximum(jnp.sum(vf), 1.0)


class HandFit(NamedTuple):
    """One output's fit: mean (G, K), lam (), objective (), ok () 1 if finite; its health:
    converged () 1 when every lambda fit met ``d_tol``, iterations () their total,
    lam_at_bound () 1 when log lambda sits at a ``log_d_bounds`` edge, clamped_pivots ()
    in the GLS block solves."""

    mean: jax.Array
    lam: jax.Array
    objective: jax.Array
    ok: jax.Array
    converged: jax.Array
    iterations: jax.Array
    lam_at_bound: jax.Array
    clamped_pivots: jax.Array


@full_precision
def hand_ml(features, gram, actions, weights, mask, beta, mean, lam, cfg: HandREPSConfig) -> HandFit:
    """Generalized weighted ML (Eq. 13-18) of one output: GLS mean, lambda by L-BFGS, alternated.

    Args:
      features: (G, M, H, K); gram: (G, M, H, H); actions: (G, M, H) of this output;
      weights, mask: (G, M, H); beta: (); mean: (G, K); lam: () the current policy.

    Returns:
      :class:`HandFit`; the previous (mean, lam) if the fit is not finite or no sample is valid.
    """
    G, M, H, K = features.shape
    dtype = features.dtype
    s = cfg.sigma_scale
    gls = lambda l, mu: block_gls_mean(features, actions, weights, mask, l, s * l, beta, mu, cfg.mean_ridge,
                                       cfg.noise_floor)
    flat = lambda x: x.reshape((G * M,) + x.shape[2:])
    resid = lambda mu: actions - jnp.einsum("gmhk,gk->gmh", features, mu)

    def objective(l, mu):
        return spherical_objective(l, s * l, flat(gram), flat(resid(mu)), flat(weights), flat(mask), beta,
                                   cfg.likelihood, cfg.noise_floor)

    lo, hi = (jnp.full((1,), b, dtype) for b in cfg.log_d_bounds)
    mu, clamped = gls(lam, mean)
    l = lam
    converged, iterations = jnp.ones((), bool), jnp.zeros((), dtype)
    for _ in range(cfg.ml_rounds):
        fit = minimize(lambda y, mu=mu: objective(jnp.exp(y[0]), mu), jnp.log(l)[None], lo, hi,
                       cfg.d_maxiter, cfg.d_tol)
        converged, iterations = converged & fit.converged, iterations + fit.iterations
        l = jnp.exp(fit.params[0])
        mu, more = gls(l, mu)
        clamped = clamped + more
    obj = objective(l, mu)
    ok = (jnp.all(jnp.isfinite(mu)) & jnp.isfinite(l) & jnp.isfinite(obj) & (jnp.sum(mask) > 0))
    return HandFit(mean=jnp.where(ok, mu, mean), lam=jnp.where(ok, l, lam), objective=obj,
                   ok=ok.astype(dtype), converged=converged.astype(dtype), iterations=iterations.astype(dtype),
                   lam_at_bound=fraction_at_bounds(jnp.log(l)[None], cfg.log_d_bounds),
                   clamped_pivots=clamped.astype(dtype))


def fit_health(fit: HandFit) -> MLFit:
    """Both outputs' fit health (leading axis 2) as one :class:`~gexplore.reps.mlfit.MLFit`
    for :func:`~gexplore.reps.learner.health_metrics`: ok and converged only if both
    are, iterations and clamped pivots summed, the fraction of lambdas at a bound."""
    return MLFit(
        mean=fit.mean, d=fit.lam, sigma=None, objective=fit.objective, ok=jnp.min(fit.ok),
        converged=jnp.min(fit.converged), iterations=jnp.sum(fit.iterations), d_at_bound=jnp.mean(fit.lam_at_bound),
        clamped_pivots=jnp.sum(fit.clamped_pivots),
    )


class HandUpdate(NamedTuple):
    """dual: :class:`DualSolution` (v (G, K), weights (G, M, H)); fit: :class:`HandFit` with a leading
    output axis (mean (2, G, K), lam (2,), ...)."""

    dual: DualSolution
    fit: HandFit


@full_precision
def hand_update(replay: HandRollouts, rff_params, beta, mean, lam, cfg: HandREPSConfig) -> HandUpdate:
    """One REPS update on the grouped replay: dual, then the ML fit of both outputs.

    Args:
      replay: (G, M, H, ...) rollouts. rff_params: the K features. beta: ().
      mean: (2, G, K) mu per output. lam: (2,) lambda per output.

    Masked samples (unstable rollouts) are zeroed before use: NaN there cannot leak.
    """
    G, M, H = replay.rewards.shape
    mask = (replay.mask > 0).astype(replay.rewards.dtype)
    obs, next_obs = zero_masked(replay.obs, mask), zero_masked(replay.next_obs, mask)
    phi = zero_masked(feats.rff(rff_params, obs), mask)                         # (G, M, H, K)
    K = phi.shape[-1]
    if cfg.reset_at_horizon:
        # the last step's successor is a reset: its own block loses phi(s), and the
        # start distribution's features (block h: E[rff(s0) | goal h] / G) come in
        reset = jnp.zeros((G, M, H), mask.dtype).at[..., -1].set(1.0) * mask
        first = mask[..., 0]                                                     # (G, M) valid rollouts
        start = jnp.einsum("gm,gmk->gk", first, phi[:, :, 0]) / jnp.maximum(jnp.sum(first, axis=1), 1.0)[:, None]
        start_features = start / G
        nxt = zero_masked(feats.rff(rff_params, next_obs), mask) * (1.0 - reset)[..., None]
        reset_flat = reset.reshape(G, M * H)
    else:
        nxt = zero_masked(feats.rff(rff_params, next_obs), mask)                # phi' = phi(s')
        reset_flat, start_features = None, None
    dphi = nxt - phi
    dual = solve_block_dual(
        zero_masked(replay.rewards, mask).reshape(G, M * H), dphi.reshape(G, M * H, K), cfg.epsilon,
        mask.reshape(G, M * H), eta_bounds=cfg.eta_bounds, dual_ridge=cfg.dual_ridge,
        whiten_floor=cfg.whiten_floor, maxiter=cfg.dual_maxiter, reset=reset_flat, start_features=start_features,
        standardise=cfg.standardise_rewards, tol=cfg.dual_tol,
    )
    weights = dual.weights.reshape(G, M, H)
    gram = jnp.einsum("gmhk,gmjk->gmhj", phi, phi)
    actions = jnp.moveaxis(zero_masked(replay.actions, mask), -1, 0)            # (2, G, M, H)
    fit = jax.vmap(lambda a, mu, l: hand_ml(phi, gram, a, weights, mask, beta, mu, l, cfg))(actions, mean, lam)
    return HandUpdate(dual=dual._replace(weights=weights), fit=fit)


# ================================================================== experiment


class HandState(NamedTuple):
    """Carry of one trial: key; mean (2, 3, K); lam (2,); rff params; replay (3, R/3, H, ...);
    initial_reward ()."""

    key: jax.Array
    mean: jax.Array
    lam: jax.Array
    rff: feats.RFFParams
    replay: HandRollouts
    initial_reward: jax.Array


def make_experiment(cfg, env=None, num_iterations: int | None = None) -> Experiment:
    """REPS with the beta chain on the tactile hand as an :class:`Experiment` (axes ("beta",)).

    Args:
      cfg: a :class:`HandREPSConfig`, or a full config (task "tactile_hand", its ``reps``
        section a HandREPSConfig; then ``env`` defaults to ``registry.make_env(cfg)`` and
        ``num_iterations`` to its top-level ``iterations``).
      env: a TactileHand (or anything with its ``reset_with`` / ``step`` / info flags).
      num_iterations: learning iterations (required with a bare HandREPSConfig).

    Returns:
      ``Experiment``: ``init(key, hyper)`` draws the features and the initial R rollouts
      (mu = 0, lambda = d_init); ``iteration(carry, hyper)`` updates on the replay, then
      samples ``new_rollouts`` with the new policy and pushes them (metrics: module
      docstring).
    """
    if not isinstance(cfg, HandREPSConfig):
        full = cfg
        cfg = getattr(full, "reps", None)
        if not isinstance(cfg, HandREPSConfig):
            raise TypeError(f"hand.make_experiment takes a HandREPSConfig, got {type(cfg).__name__}")
        if env is None:
            from gexplore.registry import make_env

            env = make_env(full)
        if num_iterations is None:
            num_iterations = full.iterations
    cfg.validate()
    if env is None:
        from gexplore.envs.hand import ConfiguredTactileHand

        env = ConfiguredTactileHand()
    if num_iterations is None or int(num_iterations) < 1:
        raise ValueError(f"num_iterations must be an integer >= 1, got {num_iterations}")
    num_iterations = int(num_iterations)
    dtype = jnp.result_type(float)
    K = cfg.num_features

    def sample(key, beta, mean, lam, num, rff_params):
        return sample_hand_rollouts(env, key, num, beta, mean, lam, cfg.horizon, rff_params)

    def init(key, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        k_rff, k_roll, key = jax.random.split(key, 3)
        rff_params = feats.init_rff(k_rff, K, cfg.bandwidths, dtype)
        mean = jnp.zeros((NUM_OUTPUTS, NUM_GOALS, K), dtype)
        lam = jnp.full((NUM_OUTPUTS,), cfg.d_init, dtype)
        replay = sample(k_roll, beta, mean, lam, cfg.initial_rollouts, rff_params)
        return HandState(key, mean, lam, rff_params, replay, average_reward(replay.rewards, replay.mask))

    def iteration(state: HandState, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        upd = hand_update(state.replay, state.rff, beta, state.mean, state.lam, cfg)
        key, k_new = jax.random.split(state.key)
        new = sample(k_new, beta, upd.fit.mean, upd.fit.lam, cfg.new_rollouts, state.rff)
        kept = (1.0 - new.unstable) * (1.0 - new.dropped)
        metrics = {
            "reward": average_reward(new.rewards, new.mask),
            "kl": upd.dual.kl,
            "eta": upd.dual.eta,
            "kept_fraction": jnp.mean(kept),
            "unstable_rollouts": jnp.sum(new.unstable),
            "rms_action_diff": rms_action_diff(new.applied, new.mask),
            "ml_ok": jnp.min(upd.fit.ok),
            "ml_objective": upd.fit.objective,
            "policy_var": upd.fit.lam,
            "initial_reward": state.initial_reward,
            **health_metrics(upd.dual, fit_health(upd.fit)),
        }
        carry = state._replace(key=key, mean=upd.fit.mean, lam=upd.fit.lam,
                               replay=replay_push(state.replay, new, axis=1))
        return carry, metrics

    return at_full_precision(Experiment(axes=("beta",), init=init, iteration=iteration, num_iterations=num_iterations))
