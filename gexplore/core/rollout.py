"""The one rollout: any brax ``Env`` x a linear policy x an exploration scheme -> Rollouts.

An episode runs ``horizon`` steps of ``env`` under a = phi(s_t)^T Theta_t + n_t
(:class:`gexplore.core.policies.LinearPolicy`; theta_t = vec(Theta_t)). The scheme's whole
path (theta_t, n_t), t = 0..H-1, is drawn before the time loop by the one sampler
:func:`gexplore.processes.base.sample_scheme` (the beta chain of Eq. 5 by default, started
from its stationary distribution; action-noise schemes keep theta_t = mu and give n_t).
The env keeps stepping after it reports ``done``; ``mask`` is 1 up to and including the
step that ended the episode and 0 after it (a fixed horizon plus a mask, no Python
loop over time). The learners use it as they need: the PG ignores it on envs that
never end (the point mass), REPS pads with it.

Shapes below: H = horizon, ds = observation size, F = policy features, A = actions,
P = F A parameters; a batch adds leading axes ``...``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from gexplore.processes.base import ExplorationScheme, PathDriver, sample_scheme
from gexplore.processes.chain import beta_chain
from gexplore.core.policies import LinearPolicy


class Rollouts(NamedTuple):
    """Rollouts padded to H steps (leaves (..., H, ...)).

    obs: (..., H, ds) s_t, the state a_t is taken in. next_obs: (..., H, ds) the state
    ``env.step`` returned. features: (..., H, F) phi(s_t), or None when not kept.
    actions: (..., H, A) the policy's a_t = phi(s_t)^T Theta_t + n_t, before any clip
    of the env (the likelihoods model these). applied: (..., H, A) what the env applied
    (``state.info[applied_key]`` when the env reports it, e.g. the pendulum's clipped
    torque, else ``actions``). rewards: (..., H) r(s_t, a_t). mask: (..., H) 1 up to and
    including the step whose ``done`` ended the episode, 0 after it. thetas: (..., H, P)
    theta_t = vec(Theta_t), or None when not kept. acting: (..., H) on an env that
    absorbs its end (``info["absorbed"]``, :class:`gexplore.registry.Absorbing`) 1 where
    the state a_t is taken in was not yet absorbed (a_t could change what follows), 0
    after the end; None on other envs.
    """

    obs: jax.Array
    next_obs: jax.Array
    features: jax.Array | None
    actions: jax.Array
    applied: jax.Array
    rewards: jax.Array
    mask: jax.Array
    thetas: jax.Array | None
    acting: jax.Array | None = None


class Observer(NamedTuple):
    """A computation that follows an episode inside the rollout's time loop.

    ``init``: its carry before step 0 (any pytree); ``step(carry, row) -> (carry,
    out)`` with ``row`` the :class:`Rollouts` record of one step (leaves without the H
    axis; ``features`` and ``thetas`` always filled). The outputs are stacked over H.
    Fusing such a pass (e.g. the policy gradient's Kalman filter over the actions)
    into the rollout saves a second sequential loop over the same steps.
    """

    init: object
    step: Callable


def _check_noise_shape(scheme, key, params, mean, scale_tril, action_size: int) -> None:
    state = jax.eval_shape(scheme.init, key, params, mean, scale_tril)
    noise = getattr(state, "noise", None)
    if noise is not None and action_size > 1 and tuple(noise.shape) != (action_size,):
        raise ValueError(
            f"the exploration scheme's action noise has shape {tuple(noise.shape)} for {action_size} actions; "
            f"pass noise_std broadcast to ({action_size},) so that every action gets its own noise")


def rollout(
    env, key: jax.Array, policy: LinearPolicy, params, mean: jax.Array, scale_tril: jax.Array, horizon: int,
    scheme: ExplorationScheme = beta_chain, *, reset: Callable | None = None, applied_key: str = "action",
    keep_features: bool = True, keep_thetas: bool = True, return_final_state: bool = False,
    path: PathDriver | tuple[jax.Array, jax.Array] | None = None, observer: Observer | None = None,
) -> Rollouts:
    """One episode of ``horizon`` steps; pure, so ``jax.vmap`` over keys gives a batch.

    Args:
      env: a brax ``Env`` (``reset(key)``, ``step(state, action (A,))``, state ``obs``,
        ``reward``, ``done``, ``info``).
      key: PRNG key of the episode: ``reset_key, path_key = split(key)``.
      policy: the linear policy (features and sizes; A = ``policy.action_size``).
      params: the scheme's parameters: beta () for the chain, else its NamedTuple
        (with ``noise_std`` of shape (A,) for action noise and A > 1).
      mean: (P,) mu = vec(M), the mean of theta.
      scale_tril: (P, P) lower Cholesky factor of the parameter covariance, or (P,)
        the square roots of a diagonal one (REPS's D).
      horizon: H, static.
      scheme: the exploration process (:mod:`gexplore.processes`).
      reset: optional ``reset(key) -> State`` in place of ``env.reset`` (e.g. the
        hand's start from a chosen grip).
      applied_key: the ``state.info`` entry that holds the applied action, if any.
      keep_features, keep_thetas: static; False leaves that field None (a replay that
        recomputes features need not hold them).
      return_final_state: static; True also returns the env's state after the last
        step (e.g. flags the env latches in its ``info``).
      path: optional exploration path from the caller: (thetas (H, P), noise (H,) or
        (H, A)), or a :class:`PathDriver` run inside the time
        loop (e.g. :func:`gexplore.processes.chain.chain_driver`); then ``scheme`` and
        ``params`` are not used and the key serves the reset only (the reset draws are
        those of the same key without ``path``).
      observer: optional :class:`Observer` run inside the same time loop on each
        step's record (e.g. a filter over the actions).

    Returns:
      :class:`Rollouts` of one episode (leaves (H, ...)); with ``observer``,
      ``(rollouts, observer's final carry, its outputs stacked over H)``; with
      ``return_final_state``, the env's final state appended to the tuple.
    """
    reset_key, path_key = jax.random.split(key)
    state = (env.reset if reset is None else reset)(reset_key)
    dtype = state.obs.dtype
    mean = jnp.asarray(mean, dtype)
    scale_tril = jnp.asarray(scale_tril, dtype)
    A = policy.action_size
    if path is None:
        _check_noise_shape(scheme, path_key, params, mean, scale_tril, A)
        path = sample_scheme(path_key, scheme, params, mean, None, horizon, scale_tril=scale_tril)
    if not isinstance(path, PathDriver):
        thetas, noise = path
        noise = noise.reshape((horizon, -1)) if noise.ndim > 1 else noise[:, None]   # (H, 1) or (H, A)
        path = PathDriver(None, lambda c, x: (c, x[0], x[1]), (thetas.astype(dtype), noise.astype(dtype)))
    observe = (lambda c, row: (c, None)) if observer is None else observer.step

    def body(carry, x):
        (state, alive), drive, seen = carry
        drive, theta, n = path.step(drive, x)
        n = jnp.reshape(n, (-1,)) if jnp.ndim(n) else n
        phi = policy.features(state.obs)
        action = policy.act(theta, phi) + n
        nxt = env.step(state, action)
        info = nxt.info if isinstance(nxt.info, dict) else {}
        applied = jnp.reshape(info[applied_key], action.shape).astype(dtype) if applied_key in info else action
        info_before = state.info if isinstance(state.info, dict) else {}
        acting = 1.0 - jnp.asarray(info_before["absorbed"], dtype) if "absorbed" in info_before else None
        out = Rollouts(state.obs, nxt.obs, phi if keep_features else None, action, applied,
                       jnp.asarray(nxt.reward, dtype), alive, theta if keep_thetas else None, acting)
        done = jnp.asarray(getattr(nxt, "done", 0.0), dtype)      # a state without done never ends
        seen, extra = observe(seen, out._replace(features=phi, thetas=theta))
        return ((nxt, alive * (1.0 - done)), drive, seen), (out, extra)

    alive = 1.0 - jnp.asarray(getattr(state, "done", 0.0), dtype)     # 1 unless the start is already done
    init = ((state, alive), path.init, None if observer is None else observer.init)
    ((final, _), _, seen), (out, extra) = jax.lax.scan(body, init, path.xs)
    result = (out,) if observer is None else (out, seen, extra)
    result = result + ((final,) if return_final_state else ())
    return result[0] if len(result) == 1 else result


def sample_rollouts(env, key: jax.Array, num: int, policy: LinearPolicy, params, mean, scale_tril, horizon: int,
                    scheme: ExplorationScheme = beta_chain, **kwargs) -> Rollouts:
    """``num`` independent rollouts (leaves (num, H, ...)) from ``split(key, num)``;
    arguments as :func:`rollout`."""
    keys = jax.random.split(key, num)
    return jax.vmap(lambda k: rollout(env, k, policy, params, mean, scale_tril, horizon, scheme, **kwargs))(keys)


def replay_push(replay, new, axis: int = 0):
    """Drops the oldest rollouts of ``replay`` along ``axis`` and appends ``new``.

    Any pytree of rollouts (:class:`Rollouts`, the hand's grouped rollouts with
    ``axis=1``); (..., R, ...) + (..., m, ...) -> (..., R, ...), oldest first.
    """
    m = jax.tree.leaves(new)[0].shape[axis]
    return jax.tree.map(
        lambda old, nw: jnp.concatenate([jax.lax.slice_in_dim(old, m, old.shape[axis], axis=axis), nw], axis=axis),
        replay, new,
    )


def zero_masked(x, mask):
    """x with entries of masked samples replaced by 0 (mask (..., H), x (..., H) or (..., H, k))."""
    valid = mask > 0
    valid = valid.reshape(valid.shape + (1,) * (x.ndim - valid.ndim))
    return jnp.where(valid, x, jnp.zeros_like(x))


# fold_in(sample_key, 1) is the PG look-ahead's second batch (gexplore.pg.learned_beta)
EVAL_FOLD = 2


def evaluation_key(sample_key: jax.Array) -> jax.Array:
    """The key of an iteration's evaluation episodes: ``fold_in(sample_key,
    EVAL_FOLD)``, apart from every key the exploring episodes draw from ``sample_key``."""
    return jax.random.fold_in(sample_key, EVAL_FOLD)


def evaluation_metrics(rewards: jax.Array, mask: jax.Array) -> dict:
    """The metrics of evaluation episodes, rewards and mask (N, H): ``eval_reward`` ()
    the mean reward per step (steps after an episode's end counting 0) and
    ``eval_return`` () the mean episode return."""
    rewards = zero_masked(rewards, mask)
    return {"eval_reward": jnp.mean(rewards), "eval_return": jnp.mean(jnp.sum(rewards, axis=-1))}


def average_reward(rewards: jax.Array, mask: jax.Array) -> jax.Array:
    """Average reward per valid step; rewards, mask (..., H) -> ()."""
    return jnp.sum(zero_masked(rewards, mask)) / jnp.maximum(jnp.sum(mask), 1.0)


def rms_action_diff(applied: jax.Array, mask: jax.Array) -> jax.Array:
    """Root-mean-square of a_{t+1} - a_t within rollouts (Fig. 4b); ().

    applied: (..., H) or (..., H, A) the actions; mask: (..., H). With A outputs the
    mean runs over outputs too.
    """
    applied = zero_masked(applied, mask)
    if applied.ndim == mask.ndim:
        applied = applied[..., None]
    A = applied.shape[-1]
    diff = applied[..., 1:, :] - applied[..., :-1, :]             # (..., H-1, A)
    sq = diff[..., 0] ** 2 if A == 1 else jnp.sum(diff**2, axis=-1)   # (..., H-1)
    both = mask[..., 1:] * mask[..., :-1]
    count = jnp.maximum(jnp.sum(both) * A, 1.0)
    return jnp.sqrt(jnp.sum(both * sq) / count)
