"""REPS with generalized exploration on the tactile hand (paper Sec. 3.7, Fig. 6).

The task: switch between three grips of a held block (envs.hand), 30 policy steps per
rollout. Features f(s, g) = rff(s) (x) onehot(g): 500 random Fourier features of the
two controlled joint angles in the block of the target grip (1500 features), for the
value function and for the policy a = f(s, g)^T theta (one column per PD target, each
on the beta chain around N(mu_k, lambda_k I), sigma_k = 0.05 lambda_k).

Every sample lies in its target's block, so the GLS mean is three 500-dimensional
problems per output (:func:`gexplore.reps.hand_fit.block_gls_mean`) and the dual's v is
(3, 500), solved by the pendulums' Newton steps on its goal blocks
(:func:`gexplore.reps.hand_dual.solve_block_dual`); rollouts
are kept grouped by target, arrays (G = 3, M_g, H, ...). The end of a rollout is read as a reset by default
(``reset_at_horizon``). Unstable rollouts get mask 0 and zeros in every number.

Metrics per iteration: ``reward``, ``kl``, ``eta``, ``kept_fraction``,
``unstable_rollouts``, ``rms_action_diff``, ``ml_ok``, ``policy_var`` (2,) lambda,
``ml_objective`` (2,), ``initial_reward`` and the solver health of
:func:`gexplore.reps.learner.health_metrics`. The design in full (block structure,
dual, fit, the reset, the choices of defaults): ``docs/HAND_REPS.md``.

This module holds the config, the features, the grouped rollouts, the update and the
experiment; the block dual is in :mod:`gexplore.reps.hand_dual`, the ML fit in
:mod:`gexplore.reps.hand_fit`, the blocked Cholesky and solves in :mod:`gexplore.numerics.linalg`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.core import features as feats
from gexplore.core import policies
from gexplore.core.experiment import Experiment, at_full_precision, hyper_value
from gexplore.numerics.batching import grouped
from gexplore.numerics.linalg import full_precision
from gexplore.fields import check_fields, field, field_values, hyper_fields, one_value
from gexplore.reps.dual import DualSolution
from gexplore.reps.hand_dual import solve_block_dual
from gexplore.reps.hand_fit import HandFit, hand_ml, fit_health
from gexplore.envs.hand.env import ConfiguredTactileHand
from gexplore.envs.hand.grips import balanced_grip_pairs
from gexplore.reps.config import check_bounds, fail_field
from gexplore.reps.learner import health_metrics
from gexplore.core.rollout import average_reward, replay_push, rms_action_diff, rollout, zero_masked
from gexplore.reps.mlfit import LIKELIHOODS

NUM_GOALS = 3        # grips (envs.hand.grips.GRIP_NAMES)
NUM_OUTPUTS = 2      # PD targets of index and middle
# On a CPU the MJX rollouts run fastest per physics step at 30-60 rollouts in one vmap
# (python -m benchmarks.hand_speed --batches 30 60 90 150: 29.0 / 31.2 / 25.9 / 20.5 k
# steps/s on 2 cores; docs/PERFORMANCE.md, item 14), so a vmap over cells samples the
# rollouts of this many at most together (one iteration's 30 of two cells).
CPU_ROLLOUTS_PER_GROUP = 60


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
    dual_maxiter: the most Newton steps of the dual (30); d_maxiter: accepted steps of the
      lambda fit (20; projected BFGS in log lambda, :func:`gexplore.reps.hand_fit.fit_lambda`).
    d_max_rejections: the lambda fit stops after this many rejected trial steps in all
      (10); d_min_step: ... or after an accepted step shorter than this in log lambda
      (1e-6). Both act where rounding makes the objective's values disagree with its
      derivative; a fit stopped by them above ``d_tol`` is counted unconverged
      (``health_ml_unconverged``).
    eta_bounds: eta in units of the rewards' std; dual_ridge: ridge on v' (1e-3);
    whiten_floor: relative floor of the dual's whitening (1e-4);
    mean_ridge: rho / (tr(M) / d) of the GLS mean (1e-4); log_d_bounds: bounds of log lambda.
      Both are 100x the pendulum's 1e-6: the 500 RFF of two joint angles that stay near
      a few grip poses are nearly collinear, and a float32 Cholesky of a 500 x 500 block
      needs a relative jitter well above n x float eps (3e-5); with 1e-6 the GLS pivots
      underflowed and every fit fell back (ml_ok = 0) in a first grid run.
    standardise_rewards: solve the dual in units of the rewards' std (True).
    noise_floor: relative floor of C's noise variance in float eps (100, as the pendulums).
    dual_tol: the dual's Newton steps stop once its gradient norm is ten times below
      this (1e-3, as the pendulums'; 1e-4 takes one step more for weights no closer
      to the float64 solution, docs/HAND_REPS.md); dual_eta_steps, dual_weight_tol: as
      ``REPSConfig``'s (5, 3e-3);
      d_tol: gradient tolerance of the lambda fit (1e-4, |d objective / d log lambda|).
      A fit that stops above its tolerance is counted (``health_*_unconverged``).
    reset_at_horizon: treat the end of a rollout (the horizon) as a reset (True): the
      expected next features of the last step are those of the start distribution,
      E[phi(s0, g0)] over the replay's start states and goals, as the pendulums treat
      their horizon cut (notes §4). False: the last step's successor s_H enters like
      every other, phi' = phi(s_H, g) (the behaviour before this option).

    Speed only (results equal up to float rounding):

    rollout_group: cells whose rollouts run as one vmap when the experiment is vmapped
      over cells (:func:`gexplore.numerics.batching.grouped`); 0 (default): automatic, on a CPU
      as many cells as give at most :data:`CPU_ROLLOUTS_PER_GROUP` rollouts (at least
      one), on an accelerator all of them.
    """

    epsilon: float | tuple[float, ...] = field(
        0.5, low=0.0, low_open=True, length=(1, None), traced="axis",
        doc="KL bound of each update; a list is a grid axis")
    initial_rollouts: int = field(90, low=3, doc="rollouts before the first update = replay size R, a multiple of 3")
    new_rollouts: int = field(30, low=3, doc="rollouts per iteration replacing the oldest, a multiple of 3")
    horizon: int = field(30, low=2, high=1000, unit="steps", doc="policy steps per rollout (no termination inside)")
    num_features: int = field(500, low=1, doc="K random Fourier features of the two joint angles (x 3 goals)")
    bandwidths: tuple[float, float] = field((0.25, 0.25), low=0.0, low_open=True, length=2, unit="rad",
                                            doc="RFF bandwidths of the (index, middle) angle")
    d_init: float = field(0.25, low=0.0, low_open=True, doc="lambda_0 of D = lambda I per output")
    sigma_scale: float = field(0.05, low=0.0, low_open=True, doc="sigma = sigma_scale x lambda")
    likelihood: str = field("paper", choices=LIKELIHOODS,
                            doc="lambda objective: unweighted log det (the paper's) or ordinary weighted ML")
    ml_rounds: int = field(1, low=1, doc="mu / lambda alternation rounds")
    dual_maxiter: int = field(30, low=1, doc="the most Newton steps of the block dual")
    d_maxiter: int = field(20, low=1, doc="accepted steps of the lambda fit")
    d_max_rejections: int = field(10, low=1, doc="the lambda fit stops after this many rejected trial steps")
    d_min_step: float = field(1e-6, low=0.0, low_open=True,
                              doc="the lambda fit stops after an accepted step shorter than this in log lambda")
    eta_bounds: tuple[float, float] = field((1e-4, 1e4), low=0.0, low_open=True, length=2,
                                            doc="bounds (low < 1 < high) of eta in units of the rewards' std")
    dual_ridge: float | tuple[float, ...] = field(
        1e-3, low=0.0, length=(1, None), traced="axis", doc="ridge on the dual's v'; a list is a grid axis")
    whiten_floor: float = field(1e-4, low=0.0, doc="relative floor of the dual's whitening")
    mean_ridge: float = field(1e-4, low=0.0, doc="rho / (tr(M) / d) of the GLS mean")
    log_d_bounds: tuple[float, float] = field((-15.0, 15.0), length=2, doc="bounds (low < high) of log lambda")
    standardise_rewards: bool = field(True, doc="solve the dual in units of the rewards' std")
    noise_floor: float = field(100.0, low=0.0, doc="relative floor of C's noise variance in float eps")
    dual_tol: float = field(1e-3, low=0.0, low_open=True, doc="the dual's Newton steps stop ten times below this "
                                                              "gradient norm")
    dual_eta_steps: int = field(5, low=1, doc="Newton steps re-solving eta for each line-search candidate")
    dual_weight_tol: float = field(3e-3, low=0.0, low_open=True,
                                   doc="estimated relative L1 error of the dual's weights above which it is "
                                       "unconverged")
    d_tol: float = field(1e-4, low=0.0, low_open=True, doc="gradient tolerance of the lambda fit")
    reset_at_horizon: bool = field(True, doc="treat the end of a rollout as a reset")
    rollout_group: int = field(0, low=0, doc="cells whose rollouts run as one vmap (0: automatic); speed only")

    @property
    def policy_dim(self) -> int:
        """Parameters per action output: 3 K (1500)."""
        return NUM_GOALS * self.num_features

    def validate(self, prefix: str = "reps") -> None:
        """Raises ``ConfigError`` naming ``<prefix>.<field>`` and what is allowed
        (:func:`gexplore.fields.check_fields`), then the rules between fields."""
        check_fields(self, prefix)
        for name in ("initial_rollouts", "new_rollouts"):
            if getattr(self, name) % NUM_GOALS:
                fail_field(prefix, name, f"a multiple of {NUM_GOALS} (each target grip equally often)",
                           getattr(self, name))
        if self.new_rollouts > self.initial_rollouts:
            fail_field(prefix, "new_rollouts", f"<= initial_rollouts ({self.initial_rollouts})", self.new_rollouts)
        check_bounds(self, prefix)
        lo, hi = self.log_d_bounds
        if not lo <= math.log(self.d_init) <= hi:
            fail_field(prefix, "d_init", f"within exp(log_d_bounds) = [{math.exp(lo):.3g}, {math.exp(hi):.3g}]",
                       self.d_init)


# ================================================================== features and chain


def hand_features(rff_params: feats.RFFParams, obs: jax.Array, goal: jax.Array) -> jax.Array:
    """The full features f(s, g) = rff(s) (x) onehot(g); obs (..., 2), goal (...) -> (..., 3 K).

    The learner works with the active block rff(s) (..., K) and the grouping by goal;
    this is the 1500-dimensional vector that block stands for.
    """
    return feats.one_hot_product(feats.rff(rff_params, obs), goal, NUM_GOALS)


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
    """One rollout from ``start`` towards ``target``: :func:`gexplore.core.rollout.rollout`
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


# ================================================================== update


class HandUpdate(NamedTuple):
    """dual: :class:`DualSolution` (v (G, K), weights (G, M, H)); fit: :class:`HandFit` with a leading
    output axis (mean (2, G, K), lam (2,), ...)."""

    dual: DualSolution
    fit: HandFit


class UpdateInputs(NamedTuple):
    """The arrays of one update, from the grouped replay (G, M, H, ...).

    mask: (G, M, H) 1 on valid samples. phi: (G, M, H, K) rff(s) (0 at masked samples).
    gram: (G, M, H, H) phi phi^T per rollout. actions: (2, G, M, H) per output.
    rewards: (G, M H). dphi: (G, M H, K) the feature differences in the own block.
    reset: (G, M H) or None; start_features: (G, K) or None (``solve_block_dual``).
    """

    mask: jax.Array
    phi: jax.Array
    gram: jax.Array
    actions: jax.Array
    rewards: jax.Array
    dphi: jax.Array
    reset: jax.Array | None
    start_features: jax.Array | None


@full_precision
def update_inputs(replay: HandRollouts, rff_params, cfg: HandREPSConfig) -> UpdateInputs:
    """Features, feature differences and Gram matrices of the replay (:class:`UpdateInputs`).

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
    gram = jnp.einsum("gmhk,gmjk->gmhj", phi, phi)
    actions = jnp.moveaxis(zero_masked(replay.actions, mask), -1, 0)            # (2, G, M, H)
    return UpdateInputs(mask=mask, phi=phi, gram=gram, actions=actions,
                        rewards=zero_masked(replay.rewards, mask).reshape(G, M * H),
                        dphi=dphi.reshape(G, M * H, K), reset=reset_flat, start_features=start_features)


@full_precision
def hand_dual(inputs: UpdateInputs, cfg: HandREPSConfig, epsilon=None, dual_ridge=None) -> DualSolution:
    """The block dual on the update's inputs: :func:`solve_block_dual`, weights (G, M H).
    ``epsilon``, ``dual_ridge``: () the cell's traced values; None: the config's (one value)."""
    G = inputs.mask.shape[0]
    epsilon = one_value(cfg, "epsilon") if epsilon is None else epsilon
    dual_ridge = one_value(cfg, "dual_ridge") if dual_ridge is None else dual_ridge
    return solve_block_dual(
        inputs.rewards, inputs.dphi, epsilon, inputs.mask.reshape(G, -1), eta_bounds=cfg.eta_bounds,
        dual_ridge=dual_ridge, whiten_floor=cfg.whiten_floor, maxiter=cfg.dual_maxiter, reset=inputs.reset,
        start_features=inputs.start_features, standardise=cfg.standardise_rewards, tol=cfg.dual_tol,
        eta_steps=cfg.dual_eta_steps, weight_tol=cfg.dual_weight_tol,
    )


@full_precision
def hand_update(replay: HandRollouts, rff_params, beta, mean, lam, cfg: HandREPSConfig, epsilon=None,
                dual_ridge=None) -> HandUpdate:
    """One REPS update on the grouped replay: dual, then the ML fit of both outputs.

    Args:
      replay: (G, M, H, ...) rollouts. rff_params: the K features. beta: ().
      mean: (2, G, K) mu per output. lam: (2,) lambda per output.
      epsilon, dual_ridge: () the traced KL bound and ridge; None: the config's (one value).

    Masked samples (unstable rollouts) are zeroed before use: NaN there cannot leak.
    """
    inp = update_inputs(replay, rff_params, cfg)
    dual = hand_dual(inp, cfg, epsilon, dual_ridge)
    weights = dual.weights.reshape(inp.mask.shape)
    fit = jax.vmap(lambda a, mu, l: hand_ml(inp.phi, inp.gram, a, weights, inp.mask, beta, mu, l, cfg))(
        inp.actions, mean, lam)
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
    """REPS with the beta chain on the tactile hand as an :class:`Experiment` (axes ("beta",),
    and ``epsilon`` and ``dual_ridge`` where they list several values: ``hyper_fields``).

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
            env = ConfiguredTactileHand(full.env)
        if num_iterations is None:
            num_iterations = full.iterations
    cfg.validate()
    if env is None:
        env = ConfiguredTactileHand()
    if num_iterations is None or int(num_iterations) < 1:
        raise ValueError(f"num_iterations must be an integer >= 1, got {num_iterations}")
    num_iterations = int(num_iterations)
    dtype = jnp.result_type(float)
    K = cfg.num_features

    def sample(key, beta, mean, lam, num, rff_params):
        one = lambda k, b, m, l, r: sample_hand_rollouts(env, k, num, b, m, l, cfg.horizon, r)
        cpu_group = max(1, CPU_ROLLOUTS_PER_GROUP // num)
        return grouped(one, cfg.rollout_group, cpu_group)(key, beta, mean, lam, rff_params)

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
        epsilon = hyper_value(hyper, "epsilon", field_values(cfg, "epsilon"), dtype)
        ridge = hyper_value(hyper, "dual_ridge", field_values(cfg, "dual_ridge"), dtype)
        upd = hand_update(state.replay, state.rff, beta, state.mean, state.lam, cfg, epsilon, ridge)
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

    return at_full_precision(Experiment(axes=("beta",), init=init, iteration=iteration, num_iterations=num_iterations,
                                        hyper_fields=hyper_fields(cfg)))
