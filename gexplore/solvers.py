"""The numerical optimiser behind REPS: one bounded minimiser, jit- and vmap-able.

Every numerical minimisation of gexplore (the D fit of the weighted ML step, the
hand's block dual) goes through :func:`minimize`, so that a move from jaxopt (archived
upstream) to ``optax.lbfgs`` touches this file alone.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import jaxopt


class SolverResult(NamedTuple):
    """``params`` (pytree like the init), ``value`` () at them, ``iterations`` () used,
    ``grad_norm`` () the solver's final gradient norm (of the objective on the box: 0 in
    a coordinate held at a bound by an outward gradient) and ``converged`` () True when
    it is <= ``tol``."""

    params: object
    value: jax.Array
    iterations: jax.Array
    grad_norm: jax.Array
    converged: jax.Array


def minimize(fun: Callable, init, lower, upper, maxiter: int, tol: float) -> SolverResult:
    """Minimises ``fun(params)`` within box bounds by L-BFGS; jit- and vmap-able.

    ``init``, ``lower``, ``upper`` are pytrees of the same structure (bounds may be
    infinite). The objective sees the parameters clipped to the box, so the gradient
    vanishes beyond a bound and the result is returned clipped: a parameter that the
    objective drives outwards ends at its bound. (A sigmoid reparametrisation of the
    box was tried and rejected: it flattens the objective near wide bounds and the line
    search overshoots the minimum.) The single place where the optimiser library is
    used: jaxopt's L-BFGS with the zoom line search, whose loops contain no LAPACK
    calls (see :mod:`gexplore.linalg` for why that matters on a CPU).
    """
    box = lambda y: jax.tree.map(jnp.clip, y, lower, upper)
    solver = jaxopt.LBFGS(
        fun=lambda y: fun(box(y)), maxiter=maxiter, tol=tol, maxls=30, stop_if_linesearch_fails=True,
        implicit_diff=False, unroll=False,
    )
    out = solver.run(box(init))
    error = out.state.error
    return SolverResult(
        params=box(out.params), value=out.state.value, iterations=out.state.iter_num, grad_norm=error,
        converged=error <= tol,
    )
