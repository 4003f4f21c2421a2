"""The ``[reps]`` settings of the pendulum experiments (Fig. 3-4), :class:`REPSConfig`,
and the policy they describe (:func:`make_policy`, :func:`initial_d`).

:class:`~gexplore.reps.any_env.AnyEnvREPSConfig` (any other env) and
:class:`~gexplore.reps.hand.HandREPSConfig` (the tactile hand) build on its checks.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp

from gexplore.core import features as feats
from gexplore.core import policies
from gexplore.processes.table import beta_processes, get_process
from gexplore.reps.mlfit import D_FORMS, LIKELIHOODS, METHODS, MLSettings

POLICIES = ("linear", "rbf")


# ================================================================== config and update


def field_checks(cfg, prefix: str):
    """``(fail, integer)`` for a config's ``validate``: ``fail(name, allowed, value)``
    raises ``ValueError("<prefix>.<name> must be <allowed>, got <value>")``;
    ``integer(name, low)`` fails unless ``cfg.<name>`` is an integer >= low."""

    def fail(name, allowed, value):
        raise ValueError(f"{prefix}.{name} must be {allowed}, got {value!r}")

    def integer(name, low):
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            fail(name, f"an integer >= {low}", value)

    return fail, integer


@dataclasses.dataclass(frozen=True)
class REPSConfig:
    """Settings of generalized REPS (Sec. 2.2, 3.3, 3.5). Defaults: balancing (Sec. 3.3).

    epsilon: KL bound (> 0; the paper: 0.5).
    initial_rollouts: rollouts before the first update = replay size R (60; 75 swing-up).
    new_rollouts: rollouts per iteration replacing the oldest (20; 25), <= R.
    horizon: cap H on the rollout length (50; 200), see module docstring.
    num_features: random Fourier features of the value function (100).
    bandwidths: their bandwidths for [cos x, sin x, xdot] ((0.35, 0.35, 6.5)).
    policy: ``"linear"`` (a = s^T theta) or ``"rbf"`` (the 9 x 7 grid of Sec. 3.5).
    d_form: ``"diag"`` or ``"spherical"`` (D = lambda I).
    d_init: initial diagonal of D: one entry per policy feature (shared by the actions),
      one per parameter of vec(Theta), or one entry for all (checked against the env's
      sizes by :func:`initial_d`)
      (diag(120^2, 9^2) balancing; lambda = 400 swing-up, our choice: the paper does not
      print it; it gives torques of about +-30 N m, the limit, under the initial policy).
    sigma: action-noise std of Eq. 15 (1), used when sigma_scale is None.
    sigma_scale: if set, sigma = sigma_scale x mean(D) (0.05 on the swing-up).
    likelihood: ``"paper"`` (unweighted log det) or ``"weighted"`` (ordinary weighted ML).
    ml_rounds: mu/D alternation rounds (>= 1).
    scheme: the process of theta: ``"chain"`` (Eq. 5, the paper's) or
      ``"smooth_chain"`` (the second-order chain matched in correlation time,
      :mod:`gexplore.processes.smooth_chain`): the rollouts draw their parameter paths from it,
      and the ML fit (GLS mean, D objective, pivot counts) uses its E_jk = rho(|j-k|).
    method: how the ML fit evaluates the likelihood (the same numbers): ``"auto"``
      (Kalman filter over the chain for <= 8 policy features; else each rollout's
      eigenbasis where D = lambda I and the paper's likelihood, as on the swing-up;
      else the dense Cholesky factor), ``"kalman"`` (the chain only), ``"dense"`` or
      ``"spectral"`` (:mod:`gexplore.reps.spectral`; spherical D, paper likelihood,
      no ``fit_beta``). With ``fit_beta`` the joint fit is Kalman or dense.
    reset_samples: draws of the initial state for E_{s0}[phi(s0)].
    fit_beta: fit beta jointly with D in each ML step (:mod:`gexplore.reps.beta_fit`);
      the next rollouts' chain draws with the fitted beta, recorded as ``learned_beta``,
      and the grid's ``beta`` is the initial value (False).
    beta_min: lower bound of the fitted beta, in [0, 1): beta = beta_min +
      (1 - beta_min) sigmoid(u), u fitted (0.01).
    beta_margin: in (0, 0.5); u is kept where p = (beta - beta_min) / (1 - beta_min)
      lies in [beta_margin, 1 - beta_margin] (1e-3: beta in [0.011, 0.999]): an
      initial beta outside is moved in (``beta_init_moved``), a fit that ends at an
      edge is counted in ``health_beta_at_bound``.
    Safeguards (each changes results; ``docs/REPRODUCTION.md`` lists them beside the
    paper's Eq. 12-18, and the per-update health metrics count when they act):

    dual_ridge: ridge |v'|^2 / 2 on the dual's v in standardised, whitened units (1e-3):
      without it, replays whose feature differences nearly separate make the dual
      unbounded and drive v to infinity.
    standardise_rewards: solve the dual in units of the rewards' std (True), so that
      eta_bounds and dual_ridge mean the same at every reward scale.
    whiten_floor: the whitening covariance of the feature differences gets
      ``whiten_floor`` x its largest diagonal entry added (1e-6), so that features that
      never change still factorise.
    eta_bounds: bounds of eta in units of the rewards' std ((1e-4, 1e4)): wide enough
      that only an unattainable KL bound (eps > log n) or a vanishing drift reaches them.
    dual_maxiter: the most Newton steps of the dual (30; 5-25 are typical);
      ``health_dual_unconverged`` says when they were not enough.
    dual_tol: gradient norm of the standardised dual below which it counts as
      converged (1e-3); the Newton steps stop once it is ten times below (quadratic
      convergence makes that one step more).
    dual_eta_steps: safeguarded Newton steps that re-solve eta (KL = epsilon) for each
      line-search candidate of the dual, from the current eta (5; 3 reach float32
      resolution on the Fig. 3a replays); the returned eta is re-solved by bisection.
      ``dual_eta_unsettled`` counts accepted steps whose eta was still moving.
    mean_ridge: relative ridge of the GLS mean towards the current mean (1e-6):
      negligible for a well-posed fit, it fixes directions the weighted data do not
      determine.
    noise_floor: the action-noise variance of C is at least noise_floor x float eps x
      the mean of f^T D f (100): keeps C factorisable for every D, inactive at the
      paper's settings; where it acts (D of order 1 / (noise_floor x eps) and above) it
      changes the likelihood, and ``health_noise_floor`` counts it.
    log_d_bounds: bounds of log D (natural log, (-15, 15)): a D fit that runs to one is
      counted in ``health_d_at_bound``.
    d_maxiter, d_tol: BFGS iteration cap (50) and gradient tolerance (1e-4) of each D
      fit; ``health_ml_unconverged`` counts fits that stopped above the tolerance.
    d_max_rejections, d_min_step: the D fit also stops after this many rejected trial
      steps in all (10), or after an accepted step that moves no coordinate of log D
      by more than this (1e-6) (:func:`gexplore.numerics.solvers.minimize_few`); a fit stopped
      so above ``d_tol`` is counted in ``health_ml_unconverged`` too.
    """

    epsilon: float = 0.5
    initial_rollouts: int = 60
    new_rollouts: int = 20
    horizon: int = 50
    num_features: int = 100
    bandwidths: tuple[float, ...] = feats.PENDULUM_RFF_BANDWIDTHS
    policy: str = "linear"
    d_form: str = "diag"
    d_init: tuple[float, ...] = (120.0**2, 9.0**2)
    sigma: float = 1.0
    sigma_scale: float | None = None
    likelihood: str = "paper"
    ml_rounds: int = 1
    scheme: str = "chain"
    method: str = "auto"
    reset_samples: int = 1000
    dual_maxiter: int = 30
    d_maxiter: int = 50
    eta_bounds: tuple[float, float] = (1e-4, 1e4)
    dual_ridge: float = 1e-3
    standardise_rewards: bool = True
    whiten_floor: float = 1e-6
    dual_tol: float = 1e-3
    dual_eta_steps: int = 5
    mean_ridge: float = 1e-6
    noise_floor: float = 100.0
    log_d_bounds: tuple[float, float] = (-15.0, 15.0)
    d_tol: float = 1e-4
    d_max_rejections: int = 10
    d_min_step: float = 1e-6
    solver_group: int = 0
    fit_beta: bool = False
    beta_min: float = 0.01
    beta_margin: float = 1e-3

    @property
    def policy_dim(self) -> int:
        """Policy features F per action on the pendulum tasks (2 for the linear policy of
        [x, xdot], 63 for the RBF grid); on another env :func:`make_policy` decides."""
        return 2 if self.policy == "linear" else math.prod(feats.SWING_UP_GRID)

    def validate(self, prefix: str = "reps") -> None:
        """Raises ``ValueError`` naming the first field outside its allowed range."""

        fail, integer = field_checks(self, prefix)
        if not (self.epsilon > 0 and math.isfinite(self.epsilon)):
            fail("epsilon", "a finite number > 0", self.epsilon)
        for name, low in (("initial_rollouts", 1), ("new_rollouts", 1), ("horizon", 2), ("num_features", 1),
                          ("ml_rounds", 1), ("reset_samples", 1), ("dual_maxiter", 1),
                          ("dual_eta_steps", 1), ("d_maxiter", 1), ("d_max_rejections", 1),
                          ("solver_group", 0)):
            integer(name, low)
        if self.new_rollouts > self.initial_rollouts:
            fail("new_rollouts", f"<= initial_rollouts ({self.initial_rollouts})", self.new_rollouts)
        if len(self.bandwidths) != 3 or any(not (b > 0) for b in self.bandwidths):
            fail("bandwidths", "three numbers > 0 (for cos x, sin x, xdot)", self.bandwidths)
        if self.policy not in POLICIES:
            fail("policy", f"one of {POLICIES}", self.policy)
        if self.d_form not in D_FORMS:
            fail("d_form", f"one of {D_FORMS}", self.d_form)
        if self.likelihood not in LIKELIHOODS:
            fail("likelihood", f"one of {LIKELIHOODS}", self.likelihood)
        if self.scheme not in beta_processes():
            fail("scheme", f"one of {beta_processes()} (parameter processes of one field, beta)", self.scheme)
        if self.method not in METHODS:
            fail("method", f"one of {METHODS}", self.method)
        if self.method == "kalman" and get_process(self.scheme).whiten is None:
            fail("method", f"'auto', 'dense' or 'spectral' with scheme = {self.scheme!r} (it has no Kalman "
                 "whitening)", self.method)
        if self.method == "spectral" and (self.d_form, self.likelihood, self.fit_beta) != ("spherical", "paper", False):
            fail("method", "'auto', 'kalman' or 'dense' unless d_form = 'spherical', likelihood = 'paper' and "
                 "fit_beta = false (the eigenbasis form needs D = lambda I and the unweighted log det)", self.method)
        allowed_len = (1,) if self.d_form == "spherical" else (1, self.policy_dim)
        if len(self.d_init) not in allowed_len or any(not (d > 0 and math.isfinite(d)) for d in self.d_init):
            fail("d_init", f"{' or '.join(map(str, allowed_len))} finite numbers > 0", self.d_init)
        if not (self.sigma > 0 and math.isfinite(self.sigma)):
            fail("sigma", "a finite number > 0", self.sigma)
        if self.sigma_scale is not None and not (self.sigma_scale > 0 and math.isfinite(self.sigma_scale)):
            fail("sigma_scale", "None or a finite number > 0", self.sigma_scale)
        for name in ("dual_ridge", "whiten_floor", "mean_ridge", "noise_floor"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (value >= 0 and math.isfinite(value)):
                fail(name, "a finite number >= 0", value)
        for name in ("dual_tol", "d_tol", "d_min_step"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (value > 0 and math.isfinite(value)):
                fail(name, "a finite number > 0", value)
        for name in ("standardise_rewards", "fit_beta"):
            if not isinstance(getattr(self, name), bool):
                fail(name, "true or false", getattr(self, name))
        if isinstance(self.beta_min, bool) or not 0.0 <= self.beta_min < 1.0:
            fail("beta_min", "a number in [0, 1)", self.beta_min)
        if isinstance(self.beta_margin, bool) or not 0.0 < self.beta_margin < 0.5:
            fail("beta_margin", "a number in (0, 0.5)", self.beta_margin)
        lo, hi = self.eta_bounds
        if not (0 < lo < 1 < hi < math.inf):
            fail("eta_bounds", "(low, high) with 0 < low < 1 < high < inf", self.eta_bounds)
        lo, hi = self.log_d_bounds
        if not (-math.inf < lo < hi < math.inf):
            fail("log_d_bounds", "(low, high) finite with low < high", self.log_d_bounds)
        for d in self.d_init:
            if not lo <= math.log(d) <= hi:
                fail("d_init", f"within exp(log_d_bounds) = [{math.exp(lo):.3g}, {math.exp(hi):.3g}]", self.d_init)

    def ml_settings(self) -> MLSettings:
        return MLSettings(
            d_form=self.d_form,
            sigma=self.sigma,
            sigma_scale=self.sigma_scale,
            likelihood=self.likelihood,
            rounds=self.ml_rounds,
            log_d_bounds=self.log_d_bounds,
            maxiter=self.d_maxiter,
            tol=self.d_tol,
            max_rejections=self.d_max_rejections,
            min_step=self.d_min_step,
            mean_ridge=self.mean_ridge,
            noise_floor=self.noise_floor,
            method=self.method,
        )


def balancing_config(**overrides) -> REPSConfig:
    """The balancing task's settings (Sec. 3.3); the defaults of :class:`REPSConfig`."""
    return dataclasses.replace(REPSConfig(), **overrides)


def swing_up_config(**overrides) -> REPSConfig:
    """The swing-up's settings (Sec. 3.5): 75 = 50 + 25 rollouts, RBF policy, D = lambda I."""
    base = REPSConfig(
        initial_rollouts=75,
        new_rollouts=25,
        horizon=200,
        policy="rbf",
        d_form="spherical",
        d_init=(400.0,),
        sigma_scale=0.05,
    )
    return dataclasses.replace(base, **overrides)


def policy_feature_fn(cfg: REPSConfig, dtype=None) -> Callable:
    """f(s) of the policy: identity (linear policy) or the swing-up RBF grid; (2,) -> (d,)."""
    return make_policy(cfg, 2, 1, dtype).features


def make_policy(cfg: REPSConfig, observation_size: int, action_size: int = 1, dtype=None) -> policies.LinearPolicy:
    """The policy a = f(s)^T Theta of ``cfg.policy`` for an env's sizes: ``"linear"``,
    f(s) = s; ``"rbf"``, the swing-up's RBF grid over (angle, velocity), which needs a
    2-entry observation."""
    if cfg.policy == "linear":
        return policies.identity(observation_size, action_size)
    grid = feats.rbf_grid(dtype=dtype)
    if observation_size != grid.centers.shape[1]:
        raise ValueError(f"reps.policy = 'rbf' is the swing-up's grid over {grid.centers.shape[1]} state entries; "
                         f"the env's observations have {observation_size} (use policy = 'linear')")
    return policies.rbf(grid, action_size)


def initial_d(cfg: REPSConfig, policy: policies.LinearPolicy, dtype) -> jax.Array:
    """D_0 (P,) over vec(Theta) from ``cfg.d_init``: one entry for all, one per feature
    (the same for every action), or one per parameter (P = F A, vec(Theta) order)."""
    F, P = policy.num_features, policy.num_params
    n = len(cfg.d_init)
    if n not in (1, F, P):
        sizes = " or ".join(str(k) for k in dict.fromkeys((1, F, P)))
        raise ValueError(f"reps.d_init must have {sizes} entries for this env's policy "
                         f"({F} features x {policy.action_size} actions), got {cfg.d_init!r}")
    d = jnp.asarray(cfg.d_init, dtype)
    return jnp.broadcast_to(d, (P,)) if n in (1, P) else jnp.tile(d, policy.action_size)
