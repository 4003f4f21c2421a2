"""Policies linear in features: a = phi(s)^T Theta, any number of actions (Sec. 2).

Theta has shape (F, A): F features phi(s) (the identity, random Fourier features or an
RBF grid of :mod:`gexplore.features`), A action outputs. The learners and the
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
:class:`gexplore.rollout.Rollouts` keeps both.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from gexplore import features as feats

FEATURES = ("identity", "rff", "rbf")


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
    the identity (e.g. :func:`gexplore.features.angle_embedding` for a pendulum)."""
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


def output_blocks(matrix: jax.Array, action_size: int) -> jax.Array:
    """The A diagonal (F, F) blocks of a (P, P) matrix over vec(Theta): (A, F, F).

    With a parameter covariance that is block diagonal over outputs (the PG's
    param_std^2 I, REPS's diagonal D), block k is the covariance of Theta[:, k] and the
    outputs are independent (:func:`check_outputs_independent`).
    """
    P = matrix.shape[-1]
    F = P // action_size
    m = matrix.reshape(action_size, F, action_size, F)
    k = jnp.arange(action_size)
    return m[k, :, k, :]


def check_outputs_independent(matrix, action_size: int, name: str = "the parameter covariance") -> None:
    """Raises ``ValueError`` if a concrete (P, P) ``matrix`` couples different outputs'
    columns of Theta (non-zero entries off its (F, F) diagonal blocks); traced values
    pass. The per-output likelihoods are exact only without such coupling."""
    import numpy as np

    try:
        m = np.asarray(matrix, dtype=float)
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return
    P = m.shape[-1]
    if P % action_size:
        raise ValueError(f"{name} has {P} rows, not a multiple of the {action_size} actions")
    F = P // action_size
    blocks = np.kron(np.eye(action_size), np.ones((F, F)))
    if np.any(m * (1.0 - blocks) != 0.0):
        raise ValueError(f"{name} couples the columns of different action outputs; the per-output "
                         f"likelihoods need it block diagonal over outputs (vec(Theta) order, gexplore.policies)")
