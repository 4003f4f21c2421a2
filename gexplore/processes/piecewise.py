"""Piecewise-constant parameters (redrawn every n steps; gSDE's ``sde_sample_freq``)
and the switch that puts several processes behind one traced index, so that a grid
over processes is one program.

Piecewise: theta redrawn from N(mu, Sigma) at t = 0, n, 2n, ...; held in between; its
temporal correlation is 1[j, k in the same block] (:func:`piecewise_correlation`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gexplore.processes.base import ExplorationScheme, check_range, noise_or_zero, times_factor
from gexplore.processes.chain import chain_init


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


