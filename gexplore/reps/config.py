"""The ``[reps]`` settings of every REPS experiment, :class:`REPSConfig`, the policy they
describe on the pendulums (:func:`make_policy`, :func:`initial_d`) and the opening both
REPS experiments share (:func:`experiment_inputs`).

One config for every task: its safeguards (``dual_ridge``, ``whiten_floor``,
``mean_ridge``, ``noise_floor``, the bounds) and solver settings mean the same on the
pendulums, on any env and on the tactile hand. What differs between tasks is a backend
of the learner (the value features, the structure of the dual), the defaults a task
registers for this table (``gexplore.registry.register_task``'s ``learner_defaults``:
the hand's in :data:`gexplore.reps.hand.HAND_DEFAULTS`) and the sizes a task checks
(its ``learner_checks``). A field that only some tasks read says so in its
``read_when`` (:data:`READ_ON_HAND`, :data:`READ_OFF_HAND`). Any env other than the
pendulums and the hand: :mod:`gexplore.reps.any_env` (``value_features =
"observation"``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from gexplore.core import features as feats
from gexplore.core import policies
from gexplore.errors import ConfigError
from gexplore.fields import ReadWhen, check_fields, check_read, field, read_when_true, read_when_unset
from gexplore.processes.table import beta_processes, get_process
from gexplore.reps.mlfit import D_FORMS, LIKELIHOODS, METHODS, MLSettings

POLICIES = ("linear", "rbf")
# the value-feature backends of the pendulums' learner (gexplore.reps.any_env.env_features)
VALUE_FEATURES = ("pendulum", "observation")

# the task whose REPS experiment is gexplore.reps.hand's (goal-blocked features and dual,
# rollouts grouped by target grip)
HAND_TASK = "tactile_hand"


class TaskContext(NamedTuple):
    """What the task-dependent ``read_when`` rules of :class:`REPSConfig` read of a full
    config: its ``task``. Lets a learner check a bare section for the task it runs on."""

    task: str


def _on_hand(config) -> bool:
    return getattr(config, "task", None) == HAND_TASK


# fields read only by the tactile hand's experiment, and fields it never reads
READ_ON_HAND = ReadWhen(lambda s, c: _on_hand(c), f'task = "{HAND_TASK}"', needs_config=True)
READ_OFF_HAND = ReadWhen(lambda s, c: not _on_hand(c), f'a task other than "{HAND_TASK}"', needs_config=True)


# ================================================================== config and update


def fail_field(prefix: str, name: str, allowed: str, value):
    """Raises ``ConfigError("<prefix>.<name> must be <allowed>, got <value>")``: a rule
    between fields that the field metadata cannot state."""
    raise ConfigError(f"{prefix}.{name} must be {allowed}, got {_plain(value)!r}")


def _plain(value):
    return list(value) if isinstance(value, tuple) else value


def check_bounds(cfg, prefix: str) -> None:
    """The rules of ``eta_bounds`` (0 < low < 1 < high) and ``log_d_bounds`` (low < high),
    shared by every REPS section."""
    lo, hi = cfg.eta_bounds
    if not (lo < 1 < hi):
        fail_field(prefix, "eta_bounds", "(low, high) with 0 < low < 1 < high < inf", cfg.eta_bounds)
    lo, hi = cfg.log_d_bounds
    if not lo < hi:
        fail_field(prefix, "log_d_bounds", "(low, high) finite with low < high", cfg.log_d_bounds)


@dataclasses.dataclass(frozen=True)
class REPSConfig:
    """Settings of generalized REPS (Sec. 2.2, 3.3, 3.5, 3.7), the ``[reps]`` table of every
    task. Defaults: balancing (Sec. 3.3); the tactile hand's (Sec. 3.7) are
    :data:`gexplore.reps.hand.HAND_DEFAULTS` and any other env's
    :data:`gexplore.reps.any_env.ANY_ENV_DEFAULTS`, registered with their tasks.

    epsilon: KL bound (> 0; the paper: 0.5).
    initial_rollouts: rollouts before the first update = replay size R (60; 75 swing-up).
    new_rollouts: rollouts per iteration replacing the oldest (20; 25), <= R.
    horizon: cap H on the rollout length (50; 200), see module docstring.
    num_features: random Fourier features of the value function (100; on the hand K per
      goal block, 500).
    bandwidths: their bandwidths, one per input: [cos x, sin x, xdot] on the pendulums
      ((0.35, 0.35, 6.5)), the (index, middle) joint angle in rad on the hand
      ((0.25, 0.25)); with ``value_features = "observation"`` one for every entry of the
      observation, or one each ((1.0,) on any other env).
    value_features: the value-feature backend of the learner: ``"pendulum"`` (RFF of
      [cos x, sin x, xdot], the pendulum tasks) or ``"observation"`` (RFF of the raw
      observation, with f(s) = s; the default on every other task but the hand,
      :mod:`gexplore.reps.any_env`); not read on the hand, whose features are
      rff(s) (x) onehot(g) in goal blocks.
    policy: ``"linear"`` (a = s^T theta) or ``"rbf"`` (the 9 x 7 grid of Sec. 3.5); not
      read on the hand, whose policy is linear in rff(s) (x) onehot(g).
    d_form: ``"diag"`` or ``"spherical"`` (D = lambda I per output; the hand's only form).
    d_init: initial diagonal of D: one entry per policy feature (shared by the actions),
      one per parameter of vec(Theta), or one entry for all (checked against the env's
      sizes by :func:`initial_d`)
      (diag(120^2, 9^2) balancing; lambda = 400 swing-up, our choice: the paper does not
      print it; it gives torques of about +-30 N m, the limit, under the initial policy).
    sigma: action-noise std of Eq. 15 (1), used when sigma_scale is None.
    sigma_scale: if set, sigma = sigma_scale x mean(D) (0.05 on the swing-up).
    likelihood: ``"paper"`` (unweighted log det) or ``"weighted"`` (ordinary weighted ML).
    ml_rounds: mu/D alternation rounds (>= 1).
    scheme: the process of theta, a parameter process of the table whose one field is
      beta: ``"chain"`` (Eq. 5, the paper's), ``"smooth_chain"`` (the second-order chain
      matched in correlation time, :mod:`gexplore.processes.smooth_chain`) or one
      registered: the rollouts draw their parameter paths from it, and the ML fit (GLS
      mean, D objective, pivot counts) uses its temporal correlation E.
    method: how the ML fit evaluates the likelihood (the same numbers): ``"auto"``
      (Kalman filter over the chain for <= 8 policy features; else each rollout's
      eigenbasis where D = lambda I and the paper's likelihood, as on the swing-up;
      else the dense Cholesky factor), ``"kalman"`` (the chain only), ``"dense"`` or
      ``"spectral"`` (:mod:`gexplore.reps.spectral`; spherical D, paper likelihood,
      no ``fit_beta``). With ``fit_beta`` the joint fit is Kalman or dense.
    reset_samples: draws of the initial state for E_{s0}[phi(s0)] (the hand takes it from
      the replay's start states).
    fit_beta: fit beta jointly with D in each ML step (:mod:`gexplore.reps.beta_fit`);
      the next rollouts' chain draws with the fitted beta, recorded as ``learned_beta``,
      and the grid's ``beta`` is the initial value (False).
    beta_min: lower bound of the fitted beta, in [0, 1): beta = beta_min +
      (1 - beta_min) sigmoid(u), u fitted (0.01).
    beta_margin: in (0, 0.5); u is kept where p = (beta - beta_min) / (1 - beta_min)
      lies in [beta_margin, 1 - beta_margin] (1e-3: beta in [0.011, 0.999]): an
      initial beta outside is moved in (``beta_init_moved``), a fit that ends at an
      edge is counted in ``health_beta_at_bound``.
    reset_at_horizon: the hand only: treat the end of a rollout (the horizon) as a reset
      (True): the expected next features of the last step are those of the start
      distribution, E[phi(s0, g0)] over the replay's start states and goals, as the
      pendulums always treat their horizon cut (notes §4). False: the last step's
      successor s_H enters like every other (the hand's behaviour before this option).
    Scheme, method, reset_samples, solver_group and fit_beta are not read on the hand
    (its chain is Eq. 5's, its fit :mod:`gexplore.reps.hand_fit`'s).

    Safeguards (each changes results; ``docs/REPRODUCTION.md`` lists them beside the
    paper's Eq. 12-18, and the per-update health metrics count when they act):

    dual_ridge: ridge |v'|^2 / 2 on the dual's v in standardised, whitened units (1e-3):
      without it, replays whose feature differences nearly separate make the dual
      unbounded and drive v to infinity.
    standardise_rewards: solve the dual in units of the rewards' std (True), so that
      eta_bounds and dual_ridge mean the same at every reward scale.
    whiten_floor: the whitening covariance of the feature differences gets
      ``whiten_floor`` x its largest diagonal entry added (1e-6; per goal block on the
      hand, 1e-4 there), so that features that never change still factorise.
    eta_bounds: bounds of eta in units of the rewards' std ((1e-4, 1e4)): wide enough
      that only an unattainable KL bound (eps > log n) or a vanishing drift reaches them.
    dual_maxiter: the most Newton steps of the dual (30; 5-25 are typical);
      ``health_dual_unconverged`` says when they were not enough.
    dual_tol: the Newton steps stop once the gradient norm of the standardised dual
      is ten times below this (1e-3; quadratic convergence makes that one step more).
    dual_weight_tol: the dual counts as converged when the estimated relative L1
      error of its weights (``dual_weight_error``: their distance from the weights one
      more Newton step gives) is at most this (3e-3); above it
      ``health_dual_unconverged`` fires. Between 0.1 % and 1 %: on real replays the
      estimate tells weights off by more than 1 % from those within 0.1 %
      (docs/HAND_REPS.md, "Dual health").
    dual_eta_steps: safeguarded Newton steps that re-solve eta (KL = epsilon) for each
      line-search candidate of the dual, from the current eta (5; 3 reach float32
      resolution on the Fig. 3a replays); the returned eta is re-solved by bisection.
      ``dual_eta_unsettled`` counts accepted steps whose eta was still moving.
    mean_ridge: relative ridge of the GLS mean towards the current mean, rho / (tr(M) /
      d) (1e-6): negligible for a well-posed fit, it fixes directions the weighted data
      do not determine. The hand's 1e-4 (and its whiten_floor): the 500 RFF of two joint
      angles that stay near a few grip poses are nearly collinear, and a float32
      Cholesky of a 500 x 500 block needs a relative jitter well above n x float eps.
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
      so above ``d_tol`` is counted in ``health_ml_unconverged`` too (on the hand the
      one-parameter lambda fit of :func:`gexplore.reps.hand_fit.fit_lambda`, 20 steps).

    Speed only (results equal up to float rounding):

    solver_group: cells whose solver loops run together under a vmap (0: all); not
      read on the hand.
    rollout_group: the hand only: cells whose rollouts run as one vmap when the
      experiment is vmapped over cells (:func:`gexplore.numerics.batching.grouped`); 0
      (default): automatic, on a CPU as many cells as give at most
      :data:`gexplore.reps.hand.CPU_ROLLOUTS_PER_GROUP` rollouts (at least one), on an
      accelerator all of them.
    """

    epsilon: float | tuple[float, ...] = field(
        0.5, low=0.0, low_open=True, length=(1, None), traced="axis",
        doc="KL bound of each update (the paper: 0.5); a list is a grid axis")
    initial_rollouts: int = field(60, low=1, doc="rollouts before the first update = replay size R")
    new_rollouts: int = field(20, low=1, doc="rollouts per iteration replacing the oldest, <= initial_rollouts")
    horizon: int = field(50, low=2, unit="steps", doc="cap H on the rollout length")
    num_features: int = field(100, low=1, doc="random Fourier features of the value function (per goal block on "
                                              "the hand)")
    bandwidths: tuple[float, ...] = field(feats.PENDULUM_RFF_BANDWIDTHS, low=0.0, low_open=True, length=(1, None),
                                          doc="RFF bandwidths, one per input: [cos x, sin x, xdot] on the pendulums, "
                                              "the (index, middle) angle in rad on the hand")
    value_features: str = field("pendulum", choices=VALUE_FEATURES, read_when=READ_OFF_HAND,
                                doc="value-feature backend: RFF of [cos x, sin x, xdot], or of the raw "
                                    "observation (any other env)")
    policy: str = field("linear", choices=POLICIES, read_when=READ_OFF_HAND,
                        doc="a = s^T theta, or the 9 x 7 RBF grid of Sec. 3.5")
    d_form: str = field("diag", choices=D_FORMS, doc="D diagonal, or spherical D = lambda I")
    d_init: tuple[float, ...] = field((120.0**2, 9.0**2), low=0.0, low_open=True, length=(1, None),
                                      doc="initial diagonal of D: one entry, one per policy feature or per parameter")
    sigma: float = field(1.0, low=0.0, low_open=True, read_when=read_when_unset("sigma_scale"),
                         doc="action-noise std of Eq. 15")
    sigma_scale: float | None = field(None, low=0.0, low_open=True, doc="if set, sigma = sigma_scale x mean(D)")
    likelihood: str = field("paper", choices=LIKELIHOODS,
                            doc="D objective: unweighted log det (the paper's) or ordinary weighted ML")
    ml_rounds: int = field(1, low=1, doc="mu / D alternation rounds of the ML fit")
    ml_samples: str = field("all", choices=("all", "before_end"), read_when=READ_OFF_HAND,
                            doc="samples the ML fit reads: all the dual weighted, or on an env that absorbs its "
                                "end (brax, Playground) only those up to the end, whose actions could matter")
    scheme: str = field("chain", read_when=READ_OFF_HAND, doc="process of theta: a parameter process whose one field is beta ('chain' of "
                                     "Eq. 5, 'smooth_chain', or one registered)")
    method: str = field("auto", choices=METHODS, read_when=READ_OFF_HAND, doc="how the ML fit evaluates the likelihood (the same numbers)")
    reset_samples: int = field(1000, low=1, read_when=READ_OFF_HAND, doc="draws of the initial state for E[phi(s0)]")
    dual_maxiter: int = field(30, low=1, doc="the most Newton steps of the dual")
    d_maxiter: int = field(50, low=1, doc="BFGS iteration cap of each D fit")
    eta_bounds: tuple[float, float] = field((1e-4, 1e4), low=0.0, low_open=True, length=2,
                                            doc="bounds (low < 1 < high) of eta in units of the rewards' std")
    dual_ridge: float | tuple[float, ...] = field(
        1e-3, low=0.0, length=(1, None), traced="axis",
        doc="ridge |v'|^2 / 2 on the dual's v in standardised, whitened units; a list is a grid axis")
    standardise_rewards: bool = field(True, doc="solve the dual in units of the rewards' std")
    whiten_floor: float = field(1e-6, low=0.0, doc="floor of the dual's whitening, relative to its largest entry "
                                                   "(per goal block on the hand)")
    dual_tol: float = field(1e-3, low=0.0, low_open=True, doc="the dual's Newton steps stop ten times below this "
                                                              "gradient norm")
    dual_weight_tol: float = field(3e-3, low=0.0, low_open=True,
                                   doc="estimated relative L1 error of the dual's weights above which it is "
                                       "unconverged")
    dual_eta_steps: int = field(5, low=1, doc="Newton steps re-solving eta for each line-search candidate")
    mean_ridge: float = field(1e-6, low=0.0, doc="relative ridge of the GLS mean towards the current mean")
    noise_floor: float = field(100.0, low=0.0, doc="floor of C's noise variance in float eps x mean f^T D f")
    log_d_bounds: tuple[float, float] = field((-15.0, 15.0), length=2, doc="bounds (low < high) of log D")
    d_tol: float = field(1e-4, low=0.0, low_open=True, doc="gradient tolerance of each D fit")
    d_max_rejections: int = field(10, low=1, doc="a D fit stops after this many rejected trial steps")
    d_min_step: float = field(1e-6, low=0.0, low_open=True,
                              doc="a D fit stops after an accepted step that moves log D by less")
    solver_group: int = field(0, low=0, read_when=READ_OFF_HAND,
                              doc="cells whose solver loops run together under a vmap (0: all); speed only")
    fit_beta: bool = field(False, read_when=READ_OFF_HAND, doc="fit beta jointly with D in each ML step; beta is then the initial value")
    beta_min: float = field(0.01, low=0.0, high=1.0, high_open=True, read_when=read_when_true("fit_beta"),
                            doc="lower bound of the fitted beta = beta_min + (1 - beta_min) sigmoid(u)")
    beta_margin: float = field(1e-3, low=0.0, high=0.5, low_open=True, high_open=True,
                               read_when=read_when_true("fit_beta"),
                               doc="u is kept where (beta - beta_min) / (1 - beta_min) lies in [m, 1 - m]")
    reset_at_horizon: bool = field(True, read_when=READ_ON_HAND,
                                   doc="treat the end of a rollout as a reset (the pendulums always do)")
    rollout_group: int = field(0, low=0, read_when=READ_ON_HAND,
                               doc="cells whose rollouts run as one vmap (0: automatic); speed only")

    @property
    def policy_dim(self) -> int:
        """Policy features F per action on the pendulum tasks (2 for the linear policy of
        [x, xdot], 63 for the RBF grid); on another env :func:`make_policy` decides."""
        return 2 if self.policy == "linear" else math.prod(feats.SWING_UP_GRID)

    def validate(self, prefix: str = "reps") -> None:
        """Raises ``ConfigError`` naming the first field outside its allowed range
        (:func:`gexplore.fields.check_fields`), then the rules between fields that hold on
        every task. The sizes a task's features and policy fix (the lengths of
        ``bandwidths`` and ``d_init``) are its own check (:func:`check_pendulum_sizes`,
        :func:`gexplore.reps.hand.check_hand_section`)."""
        check_fields(self, prefix)
        fail = functools.partial(fail_field, prefix)
        if self.new_rollouts > self.initial_rollouts:
            fail("new_rollouts", f"<= initial_rollouts ({self.initial_rollouts})", self.new_rollouts)
        if self.scheme not in beta_processes():
            fail("scheme", f"one of {beta_processes()} (parameter processes of one field, beta)", self.scheme)
        if self.method == "kalman" and get_process(self.scheme).whiten is None:
            fail("method", f"'auto', 'dense' or 'spectral' with scheme = {self.scheme!r} (it has no Kalman "
                 "whitening)", self.method)
        if self.method == "spectral" and (self.d_form, self.likelihood, self.fit_beta) != ("spherical", "paper", False):
            fail("method", "'auto', 'kalman' or 'dense' unless d_form = 'spherical', likelihood = 'paper' and "
                 "fit_beta = false (the eigenbasis form needs D = lambda I and the unweighted log det)", self.method)
        check_bounds(self, prefix)
        lo, hi = self.log_d_bounds
        for d in self.d_init:
            if not lo <= math.log(d) <= hi:
                fail("d_init", f"within exp(log_d_bounds) = [{math.exp(lo):.3g}, {math.exp(hi):.3g}]",
                     self.d_init)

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


def check_pendulum_sizes(cfg: REPSConfig, prefix: str = "reps") -> None:
    """The pendulum tasks' sizes: ``bandwidths`` has 3 entries ([cos x, sin x, xdot]);
    ``d_init`` one entry, or one per policy feature (2 linear, 63 RBF); a spherical D
    one entry. Raises ``ConfigError`` naming the field."""
    if len(cfg.bandwidths) != len(feats.PENDULUM_RFF_BANDWIDTHS):
        fail_field(prefix, "bandwidths", "a list of 3 finite numbers > 0 on the pendulum tasks (for "
                   "[cos x, sin x, xdot])", cfg.bandwidths)
    allowed_len = (1,) if cfg.d_form == "spherical" else (1, cfg.policy_dim)
    if len(cfg.d_init) not in allowed_len:
        fail_field(prefix, "d_init", f"{' or '.join(map(str, allowed_len))} finite numbers > 0", cfg.d_init)


class ExperimentInputs(NamedTuple):
    """What a REPS ``make_experiment`` builds on: the checked section ``cfg``, the
    ``env``, ``num_iterations`` (an int >= 1) and the full config's ``task`` (None for
    a bare section)."""

    cfg: REPSConfig
    env: Any
    num_iterations: int
    task: str | None


def experiment_inputs(cfg, env, num_iterations, *, task: str | None, default_env: Callable | None = None) -> ExperimentInputs:
    """The opening every REPS ``make_experiment`` shares.

    Args:
      cfg: a :class:`REPSConfig`, or a full config with a ``reps`` section (then
        ``num_iterations`` defaults to its top-level ``iterations``).
      env: the env; None: ``default_env(full config or None)`` where given, else an error.
      num_iterations: learning iterations, >= 1; required with a bare section.
      task: the task the experiment runs, for the section's task-dependent ``read_when``
        rules (:data:`READ_ON_HAND`): a bare section is checked as if on this task.

    Raises ``TypeError`` for anything but a REPSConfig section, ``ValueError`` for a
    missing env or iteration count, ``ConfigError`` for a field out of range or set
    where this task never reads it.
    """
    full = None
    if hasattr(cfg, "reps") and not isinstance(cfg, REPSConfig):
        full, cfg = cfg, cfg.reps
        task = full.task
        if num_iterations is None:
            num_iterations = full.iterations
    if not isinstance(cfg, REPSConfig):
        raise TypeError(f"make_experiment takes a REPSConfig, got {type(cfg).__name__}")
    cfg.validate()
    check_read(cfg, "reps", TaskContext(task))
    if env is None:
        if default_env is None:
            raise ValueError("make_experiment: env is required (gexplore.registry.make_experiment(cfg) builds the "
                             "config's task)")
        env = default_env(full)
    if num_iterations is None:
        raise ValueError("make_experiment: num_iterations is required with a bare REPSConfig")
    if isinstance(num_iterations, bool) or int(num_iterations) != num_iterations or int(num_iterations) < 1:
        raise ValueError(f"num_iterations must be an integer >= 1, got {num_iterations}")
    return ExperimentInputs(cfg, env, int(num_iterations), None if full is None else full.task)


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
