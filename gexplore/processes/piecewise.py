"""Piecewise-constant parameters (redrawn every n steps; gSDE's ``sde_sample_freq``)
and the switch that puts several processes behind one traced index, so that a grid
over processes is one program.

Piecewise: theta redrawn from N(mu, Sigma) at t = 0, n, 2n, ...; held in between; its
temporal correlation is 1[j, k in the same block] (:func:`piecewise_correlation`).
The PG's scores are the blocks' parameter draws (:func:`prefix_scores_piecewise`), or
G(PO)MDP's at n = 1 with the action estimator. :data:`PIECEWISE` is the process.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.processes.base import ExplorationScheme, ParamField, Process, check_range, noise_or_zero, times_factor
from gexplore.processes.chain import chain_init
from gexplore.processes.likelihood import gpomdp_scores, times_precision


class PiecewiseState(NamedTuple):
    """State of the piecewise-constant scheme: ``theta`` (d,) the parameters in force,
    ``t`` () int32 the index of the current step within the episode."""

    theta: jax.Array
    t: jax.Array



class PiecewiseParams(NamedTuple):
    """``n`` (): integer >= 1, the number of steps each parameter draw is held."""

    n: jax.Array



# ------------------------------------------------------- piecewise constant


def _check_block(params: PiecewiseParams) -> None:
    check_range(params.n, "n (piecewise block length, steps)", 1.0, integer=True)


def piecewise_init(key: jax.Array, params: PiecewiseParams, mean: jax.Array,
                   scale_tril: jax.Array) -> PiecewiseState:
    """theta_0 ~ N(mu, Sigma) (the same draw as :func:`chain_init` for the same key)."""
    _check_block(params)
    return PiecewiseState(theta=chain_init(key, None, mean, scale_tril).theta, t=jnp.zeros((), jnp.int32))


def piecewise_step(key: jax.Array, state: PiecewiseState, params: PiecewiseParams, mean: jax.Array,
                   scale_tril: jax.Array) -> PiecewiseState:
    """theta_{t+1} ~ N(mu, Sigma) afresh if t+1 is a multiple of n, else theta_t.

    Blocks start at t = 0, n, 2n, ... of the episode (the last one may be shorter).
    The fresh draw uses the same noise as :func:`chain_step` at beta = 1.
    """
    t = state.t + 1
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    fresh = mean + times_factor(scale_tril, eps)
    redraw = jnp.mod(t, jnp.asarray(params.n).astype(jnp.int32)) == 0
    return PiecewiseState(theta=jnp.where(redraw, fresh, state.theta), t=t)


piecewise_constant = ExplorationScheme(init=piecewise_init, step=piecewise_step)


def piecewise_correlation(n: jax.Array, num_steps: int) -> jax.Array:
    """(T, T) temporal correlation of theta under piecewise-constant exploration:
    E_jk = 1 if floor(j/n) == floor(k/n) (same block) else 0."""
    _check_block(PiecewiseParams(n))
    block = jnp.arange(num_steps) // jnp.asarray(n).astype(jnp.int32)
    return (block[:, None] == block[None, :]).astype(jnp.result_type(float))


# ------------------------------------------------------------ several schemes


class SwitchParams(NamedTuple):
    """``index`` () int32: the active scheme; ``params``: one parameter pytree per
    scheme of the switch (all must be valid; only ``params[index]`` shapes the draw)."""

    index: jax.Array
    params: tuple


class SwitchState(NamedTuple):
    """``theta`` (d,) and ``noise`` (() or (A,), zeros for a parameter scheme) of the
    active scheme; ``states``: every scheme's
    own state (the inactive ones are carried unchanged)."""

    theta: jax.Array
    noise: jax.Array
    states: tuple


def switch_scheme(schemes: tuple[ExplorationScheme, ...]) -> ExplorationScheme:
    """One scheme that behaves as ``schemes[params.index]``, with a traced index.

    All schemes are initialised from the same key (common random numbers); each step
    advances only the active one (``lax.switch``, which under ``vmap`` evaluates every
    branch and selects). A grid over conditions of different schemes is therefore one
    compiled program. The active scheme's draws equal those of the scheme used alone.
    """
    schemes = tuple(schemes)

    def view(index, states, dtype):
        theta = jnp.stack([s.theta for s in states])[index]
        noises = [noise_or_zero(s, dtype) for s in states]
        shape = jnp.broadcast_shapes(*(n.shape for n in noises))
        noise = jnp.stack([jnp.broadcast_to(n, shape) for n in noises])[index]
        return theta, noise

    def init(key, params: SwitchParams, mean, scale_tril) -> SwitchState:
        states = tuple(s.init(key, p, mean, scale_tril) for s, p in zip(schemes, params.params))
        return SwitchState(*view(params.index, states, mean.dtype), states)

    def step(key, state: SwitchState, params: SwitchParams, mean, scale_tril) -> SwitchState:
        def branch(i):
            def advance(states):
                new = list(states)
                new[i] = schemes[i].step(key, states[i], params.params[i], mean, scale_tril)
                return tuple(new)
            return advance

        index = jnp.asarray(params.index, jnp.int32)
        states = jax.lax.switch(index, [branch(i) for i in range(len(schemes))], state.states)
        return SwitchState(*view(index, states, mean.dtype), states)

    return ExplorationScheme(init=init, step=step)




# ---------------------------------------------------------------- likelihood


def prefix_scores_piecewise(thetas: jax.Array, mean: jax.Array, cov: jax.Array, n: jax.Array,
                            precision: jax.Array | None = None) -> jax.Array:
    """Block parameter-path (PEPG per block) increments (T, d), piecewise constant.

    ``thetas`` (T, d) the parameters in force, ``n`` the block length. The blocks'
    draws theta_b ~ N(mu, Sigma_theta) are independent, so
    grad_mu log p(theta_0..theta_t) = sum over blocks started by t of
    Sigma_theta^{-1}(theta_b - mu): g_j = Sigma_theta^{-1}(theta_j - mu) at j = 0, n,
    2n, ... and 0 elsewhere. n >= T gives PEPG. ``precision`` (d, d), if given, is
    Sigma^{-1}.
    """
    T = thetas.shape[0]
    start = jnp.mod(jnp.arange(T), jnp.asarray(n).astype(jnp.int32)) == 0
    raw = jnp.where(start[:, None], thetas - mean, 0.0)
    return times_precision(raw, cov, precision)


def _scores(episodes, mean, cov, params, estimator, beta_switch, precision=None, constants=None):
    del beta_switch, constants
    per_episode = lambda fn: jax.vmap(fn)(episodes)
    block = per_episode(lambda ep: prefix_scores_piecewise(ep.thetas, mean, cov, params.n, precision))
    zero = jnp.zeros((), block.dtype)
    if estimator == "parameter":
        return block, zero
    single = per_episode(lambda ep: gpomdp_scores(ep.features, ep.actions, mean, cov))
    return jnp.where(jnp.asarray(params.n).astype(jnp.int32) == 1, single, block), zero


def _path_log_density(thetas, mean, cov, params):
    """log-density increments (T,): log N(theta_t; mu, Sigma) where a block starts, 0 else."""
    T, d = thetas.shape
    start = jnp.mod(jnp.arange(T), jnp.asarray(params.n).astype(jnp.int32)) == 0
    chol = jnp.linalg.cholesky(cov)
    z = jax.scipy.linalg.solve_triangular(chol, (thetas - mean).T, lower=True)
    logn = -0.5 * (jnp.sum(z * z, axis=0) + d * jnp.log(2.0 * jnp.pi)) - jnp.sum(jnp.log(jnp.diagonal(chol)))
    return jnp.where(start, logn, 0.0)


PIECEWISE = Process(
    name="piecewise", space="parameter",
    fields=(ParamField("n", "block length in steps (n >= horizon: one block)", 1.0, integer=True, symbol="n"),),
    params=lambda values, dtype, dt=None, action_size=1: PiecewiseParams(jnp.asarray(values["n"], jnp.int32)),
    sampler=lambda horizon: piecewise_constant,
    correlation=lambda params, T: piecewise_correlation(params.n, T),
    scores=_scores,
    uses_parameter_scores=lambda params, estimator="action", beta_switch=1e-6: jnp.asarray(
        (estimator == "parameter") | (jnp.asarray(params.n) >= 2)),
    path_log_density=_path_log_density,
)
