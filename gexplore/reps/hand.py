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

The settings are the one :class:`~gexplore.reps.config.REPSConfig` with the hand's
defaults (:data:`HAND_DEFAULTS`, :func:`hand_config`) and checks
(:func:`check_hand_section`). This module holds those, the features, the grouped
rollouts, the update and the experiment; the block dual is in :mod:`gexplore.reps.hand_dual`, the ML fit in
:mod:`gexplore.reps.hand_fit`, the blocked Cholesky and solves in :mod:`gexplore.numerics.linalg`.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.core import features as feats
from gexplore.core import policies
from gexplore.core.experiment import ITERATION, Experiment, at_full_precision, hyper_value
from gexplore.numerics.batching import grouped
from gexplore.numerics.linalg import full_precision
from gexplore.fields import check_read, field_values, hyper_fields, one_value
from gexplore.reps.dual import DualSolution
from gexplore.reps.hand_dual import solve_block_dual
from gexplore.reps.hand_fit import HandFit, hand_ml, fit_health
from gexplore.envs.hand.env import ConfiguredTactileHand
from gexplore.envs.hand.grips import balanced_grip_pairs
from gexplore.reps.config import HAND_TASK, REPSConfig, TaskContext, experiment_inputs, fail_field
from gexplore.reps.learner import health_metrics
from gexplore.core.rollout import average_reward, replay_push, rms_action_diff, rollout, zero_masked

NUM_GOALS = 3        # grips (envs.hand.grips.GRIP_NAMES)
NUM_OUTPUTS = 2      # PD targets of index and middle
# On a CPU the MJX rollouts run fastest per physics step at 30-60 rollouts in one vmap
# (python -m benchmarks.hand_speed --batches 30 60 90 150: 29.0 / 31.2 / 25.9 / 20.5 k
# steps/s on 2 cores; docs/PERFORMANCE.md, item 14), so a vmap over cells samples the
# rollouts of this many at most together (one iteration's 30 of two cells).
CPU_ROLLOUTS_PER_GROUP = 60


# ================================================================== config


# The hand's defaults of the one [reps] table (REPSConfig), registered with its task
# (gexplore.registry: learner_defaults); each is discussed in docs/HAND_REPS.md.
HAND_DEFAULTS = {
    "initial_rollouts": 90,          # replay size R, a multiple of 3 (equal counts per target)
    "new_rollouts": 30,              # fresh rollouts per iteration, a multiple of 3
    "horizon": 30,                   # policy steps per rollout (1.5 s; no termination inside)
    "num_features": 500,             # K RFF of the two joint angles, per goal block (x 3 goals)
    # our choice (not printed in the paper): about a fifth of the joints' 1.3 rad range, so
    # the policy can act differently at the grips' settled angles (0.6 and -0.1 rad targets)
    "bandwidths": (0.25, 0.25),
    "d_form": "spherical",           # D = lambda I per output, the hand's only form
    "d_init": (0.25,),               # lambda_0 (initial actions ~ N(0, 0.5^2) rad)
    "sigma_scale": 0.05,             # sigma = 0.05 lambda, as for the swing-up
    "d_maxiter": 20,                 # accepted steps of the one-parameter lambda fit
    # 100x the pendulums' 1e-6: the 500 RFF of two joint angles that stay near a few grip
    # poses are nearly collinear, and a float32 Cholesky of a 500 x 500 block needs a
    # relative jitter well above n x float eps (3e-5); with 1e-6 the GLS pivots
    # underflowed and every fit fell back (ml_ok = 0) in a first grid run
    "whiten_floor": 1e-4,
    "mean_ridge": 1e-4,
}


def hand_config(**overrides) -> REPSConfig:
    """The tactile hand's ``[reps]`` settings: :class:`REPSConfig` with
    :data:`HAND_DEFAULTS` and ``overrides``."""
    return dataclasses.replace(REPSConfig(), **{**HAND_DEFAULTS, **overrides})


def check_hand_section(cfg: REPSConfig, prefix: str = "reps") -> None:
    """What the hand's experiment needs of the ``[reps]`` table beyond
    :meth:`REPSConfig.validate`: D = lambda I per output (``d_form = "spherical"``, one
    ``d_init``, ``sigma_scale`` set), 2 ``bandwidths`` (index, middle), rollout counts
    that are multiples of 3 (each target grip equally often), and no field set that the
    hand does not read (:data:`gexplore.reps.config.READ_OFF_HAND`). Raises
    ``ConfigError`` naming the field."""
    if cfg.d_form != "spherical":
        fail_field(prefix, "d_form", f'"spherical" on task "{HAND_TASK}" (D = lambda I per output)', cfg.d_form)
    if cfg.sigma_scale is None:
        fail_field(prefix, "sigma_scale", f'set on task "{HAND_TASK}" (sigma = sigma_scale x lambda)', None)
    if len(cfg.d_init) != 1:
        fail_field(prefix, "d_init", f'1 finite number > 0 on task "{HAND_TASK}" (lambda_0 of both outputs)',
                   cfg.d_init)
    if len(cfg.bandwidths) != 2:
        fail_field(prefix, "bandwidths", f'a list of 2 finite numbers > 0 on task "{HAND_TASK}" (for the index '
                   "and middle angle)", cfg.bandwidths)
    for name in ("initial_rollouts", "new_rollouts"):
        if getattr(cfg, name) % NUM_GOALS:
            fail_field(prefix, name, f"a multiple of {NUM_GOALS} (each target grip equally often)", getattr(cfg, name))
    check_read(cfg, prefix, TaskContext(HAND_TASK))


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
    keys = jax.random.split(k_roll, num)
    one = lambda k, s, g: hand_rollout(env, k, s, g, beta, mean, lam, horizon, rff_params)
    # one vmap over all num rollouts: each vmap level batches the MJX step's jaxpr again while tracing
    flat = jax.vmap(one)(keys, start.reshape(-1), target.reshape(-1))
    return jax.tree.map(lambda x: x.reshape((NUM_GOALS, num // NUM_GOALS) + x.shape[1:]), flat)


def empty_replay(num: int, horizon: int, dtype) -> HandRollouts:
    """A replay of ``num`` rollouts (a multiple of 3) that holds none: zeros, mask 0;
    leaves (3, num / 3, H, ...)."""
    lead = (NUM_GOALS, num // NUM_GOALS)
    z = lambda *shape: jnp.zeros(lead + shape, dtype)
    return HandRollouts(obs=z(horizon, 2), next_obs=z(horizon, 2), actions=z(horizon, NUM_OUTPUTS),
                        applied=z(horizon, NUM_OUTPUTS), rewards=z(horizon), mask=z(horizon),
                        start=jnp.zeros(lead, jnp.int32), target=jnp.zeros(lead, jnp.int32), dropped=z(), unstable=z())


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
def update_inputs(replay: HandRollouts, rff_params, cfg: REPSConfig) -> UpdateInputs:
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
def hand_dual(inputs: UpdateInputs, cfg: REPSConfig, epsilon=None, dual_ridge=None) -> DualSolution:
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
def hand_update(replay: HandRollouts, rff_params, beta, mean, lam, cfg: REPSConfig, epsilon=None,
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
      cfg: a :class:`REPSConfig` with the hand's settings (:func:`hand_config`), or a full
        config (task "tactile_hand"; then ``env`` defaults to the hand of its ``[env]``
        table and ``num_iterations`` to its top-level ``iterations``); checked by
        :func:`check_hand_section`.
      env: a TactileHand (or anything with its ``reset_with`` / ``step`` / info flags);
        None: ``ConfiguredTactileHand`` of the config's ``[env]`` (defaults for a bare section).
      num_iterations: learning iterations (required with a bare section).

    Returns:
      ``Experiment``: ``init(key, hyper)`` draws the features, mu = 0, lambda = d_init
      and an empty replay of R = ``initial_rollouts``; ``iteration(carry, hyper)``
      updates on the replay, then samples ``new_rollouts`` with the new policy and
      pushes them (metrics: module docstring). The first ``warmup`` = ceil(R /
      new_rollouts) iterations only sample (the initial policy's R rollouts, the
      newest R kept) and are not recorded, so the program holds one copy of the MJX
      rollouts.
    """
    default_env = lambda full: ConfiguredTactileHand(None if full is None else full.env)
    cfg, env, num_iterations, _ = experiment_inputs(cfg, env, num_iterations, task=HAND_TASK,
                                                    default_env=default_env)
    check_hand_section(cfg)
    dtype = jnp.result_type(float)
    K = cfg.num_features

    def sample(key, beta, mean, lam, num, rff_params):
        one = lambda k, b, m, l, r: sample_hand_rollouts(env, k, num, b, m, l, cfg.horizon, r)
        cpu_group = max(1, CPU_ROLLOUTS_PER_GROUP // num)
        return grouped(one, cfg.rollout_group, cpu_group)(key, beta, mean, lam, rff_params)

    R, new_num = cfg.initial_rollouts, cfg.new_rollouts
    warmup = -(-R // new_num)          # iterations of the initial policy that fill the replay

    def init(key, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        k_rff, key = jax.random.split(key)
        rff_params = feats.init_rff(k_rff, K, cfg.bandwidths, dtype)
        mean = jnp.zeros((NUM_OUTPUTS, NUM_GOALS, K), dtype)
        lam = jnp.full((NUM_OUTPUTS,), cfg.d_init[0], dtype)
        replay = empty_replay(R, cfg.horizon, dtype)               # the warm-up iterations fill it
        return HandState(key, mean, lam, rff_params, replay, jnp.zeros((), dtype))

    def update(state, beta, epsilon, ridge):
        return hand_update(state.replay, state.rff, beta, state.mean, state.lam, cfg, epsilon, ridge)

    def no_update(state, *args):
        """A warm-up iteration's: the policy kept, zeros in the rest (metrics dropped)."""
        zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(update, state, *args))
        return zeros._replace(fit=zeros.fit._replace(mean=state.mean, lam=state.lam))

    def iteration(state: HandState, hyper):
        beta = jnp.asarray(hyper["beta"], dtype)
        epsilon = hyper_value(hyper, "epsilon", field_values(cfg, "epsilon"), dtype)
        ridge = hyper_value(hyper, "dual_ridge", field_values(cfg, "dual_ridge"), dtype)
        filled = hyper[ITERATION] >= warmup          # the replay holds R rollouts of the initial policy or later
        upd = jax.lax.cond(filled, update, no_update, state, beta, epsilon, ridge)
        initial_reward = jnp.where(hyper[ITERATION] == warmup, average_reward(state.replay.rewards, state.replay.mask),
                                   state.initial_reward)
        key, k_new = jax.random.split(state.key)
        new = sample(k_new, beta, upd.fit.mean, upd.fit.lam, new_num, state.rff)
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
            "initial_reward": initial_reward,
            **health_metrics(upd.dual, fit_health(upd.fit)),
        }
        carry = state._replace(key=key, mean=upd.fit.mean, lam=upd.fit.lam, initial_reward=initial_reward,
                               replay=replay_push(state.replay, new, axis=1))
        return carry, metrics

    return at_full_precision(Experiment(axes=("beta",), init=init, iteration=iteration, num_iterations=num_iterations,
                                        hyper_fields=hyper_fields(cfg), warmup=warmup))
