"""Policies linear in features: a = phi(s)^T Theta, any number of actions (Sec. 2).

Theta has shape (F, A): F features phi(s) (the identity, random Fourier features or an
RBF grid of :mod:`gexplore.core.features`), A action outputs. The learners and the
exploration schemes work with the flat parameter vector theta = vec(Theta) of P = F A
entries, stacked column by column (output by output)::

    theta[k F + i] = Theta[i, k],    a_k = phi(s)^T Theta[:, k] = phi(s)^T theta[k F:(k+1) F]

so ``theta.reshape(A, F)[k]`` is the column of output k (:func:`unvec`). With A = 1,
theta is the column itself (the paper's a = f(s)^T theta).

Action limits: the policy does not clip. The envs of gexplore clip inside ``step``
and report what they applied (the pendulum's ``info["action"]``, the hand's
``info["pd_target"]``), and MuJoCo clips controls to ``ctrlrange`` itself for
``ctrllimited`` actuators (brax's MJX envs), so a second clip here would change
nothing but the likelihood's model; the learners model the unclipped a (Eq. 15) and
:class:`gexplore.core.rollout.Rollouts` keeps both.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax

from gexplore.core import features as feats



class LinearPolicy(NamedTuple):
    """a = phi(s)^T Theta. ``features``: phi, (ds,) -> (F,) (broadcasts over leading
    axes); ``num_features`` F; ``action_size`` A. Static structure: build it once,
    close over it (it holds no traced values besides constant feature parameters)."""

    features: Callable[[jax.Array], jax.Array]
    num_features: int
    action_size: int

    @property
    def num_params(self) -> int:
        """P = F A, the length of vec(Theta)."""
        return self.num_features * self.action_size

    def act(self, theta: jax.Array, phi: jax.Array) -> jax.Array:
        """a = Theta^T phi (A,) from theta = vec(Theta) (P,) and features phi (F,)."""
        return unvec(theta, self.action_size) @ phi


def unvec(theta: jax.Array, action_size: int) -> jax.Array:
    """(..., P) vec(Theta) -> (..., A, F): row k is Theta[:, k], output k's column."""
    return theta.reshape(theta.shape[:-1] + (action_size, -1))


def vec(columns: jax.Array) -> jax.Array:
    """(..., A, F) per-output columns -> (..., P) vec(Theta); the inverse of :func:`unvec`."""
    return columns.reshape(columns.shape[:-2] + (-1,))


def identity(observation_size: int, action_size: int = 1) -> LinearPolicy:
    """phi(s) = s: a = s^T Theta (the point mass and the balancing task)."""
    return LinearPolicy(lambda s: s, int(observation_size), int(action_size))


def rff(params: feats.RFFParams, action_size: int = 1,
        embed: Callable[[jax.Array], jax.Array] | None = None) -> LinearPolicy:
    """phi(s) = rff(embed(s)) (Eq. 19) with the drawn ``params``; ``embed`` defaults to
    the identity (e.g. :func:`gexplore.core.features.angle_embedding` for a pendulum)."""
    embed = (lambda s: s) if embed is None else embed
    return LinearPolicy(lambda s: feats.rff(params, embed(s)), int(params.omega.shape[1]), int(action_size))


def rbf(grid: feats.RBFGrid, action_size: int = 1) -> LinearPolicy:
    """phi(s) = the RBF grid's features (Sec. 3.5: the swing-up's 9 x 7 grid)."""
    return LinearPolicy(lambda s: feats.rbf(grid, s), int(grid.centers.shape[0]), int(action_size))


def env_sizes(env) -> tuple[int, int]:
    """(observation size, action size) of a brax ``Env``, with a clear error if it lacks them."""
    try:
        return int(env.observation_size), int(env.action_size)
    except AttributeError as err:
        raise TypeError(f"the env {type(env).__name__} must have observation_size and action_size "
                        f"(the brax Env interface)") from err
