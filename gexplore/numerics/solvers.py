"""The numerical optimisers behind REPS: bounded minimisers, jit- and vmap-able.

:func:`minimize` (jaxopt's L-BFGS; no learner uses it now: it is the earlier solver of
the hand's block dual and lambda fit that tests and benchmarks compare against) is the
only place where jaxopt (archived upstream) is used, so that a move to ``optax.lbfgs``
touches this file alone. :func:`minimize_few` (projected BFGS without nested loops,
forward-mode gradients; the D fit of the weighted ML step) is for few parameters
under a wide vmap.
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
    it is <= ``tol``; ``evaluations`` () of the objective and its gradient, where the
    solver counts them."""

    params: object
    value: jax.Array
    iterations: jax.Array
    grad_norm: jax.Array
    converged: jax.Array
    evaluations: jax.Array | None = None


def minimize(fun: Callable, init, lower, upper, maxiter: int, tol: float) -> SolverResult:
    """Minimises ``fun(params)`` within box bounds by L-BFGS; jit- and vmap-able.

    ``init``, ``lower``, ``upper`` are pytrees of the same structure (bounds may be
    infinite). The objective sees the parameters clipped to the box, so the gradient
    vanishes beyond a bound and the result is returned clipped: a parameter that the
    objective drives outwards ends at its bound. (A sigmoid reparametrisation of the
    box was tried and rejected: it flattens the objective near wide bounds and the line
    search overshoots the minimum.) The single place where the optimiser library is
    used: jaxopt's L-BFGS with the zoom line search, whose loops contain no LAPACK
    calls (see :mod:`gexplore.numerics.linalg` for why that matters on a CPU).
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


def value_and_grad_forward(fun: Callable, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(fun(x), grad fun(x)) by forward mode: n tangents pushed through ``fun`` at once.

    For few parameters (``x`` of shape (n,)) this costs a small multiple of one
    evaluation and keeps no intermediate values for a reverse pass (a long scan, as the
    Kalman filter of the D likelihood, otherwise stores every step's state).
    """
    basis = jnp.eye(x.shape[0], dtype=x.dtype)
    value, grad = jax.vmap(lambda t: jax.jvp(fun, (x,), (t,)), out_axes=(None, 0))(basis)
    return value, grad


FORWARD_MAX_PARAMS = 8


class _BFGSState(NamedTuple):
    x: jax.Array          # (n,) accepted point, inside the box
    value: jax.Array      # ()
    grad: jax.Array       # (n,)
    inv_hess: jax.Array   # (n, n) BFGS approximation of the inverse Hessian
    direction: jax.Array  # (n,) search direction from x
    step: jax.Array       # () trial step length along it
    rejections: jax.Array  # () rejected trials so far
    iterations: jax.Array  # () accepted steps
    evaluations: jax.Array  # ()
    done: jax.Array       # () bool


def minimize_few(fun: Callable, init: jax.Array, lower: jax.Array, upper: jax.Array, maxiter: int, tol: float,
                 max_rejections: int = 10, min_step: float = 1e-6, forward_mode: bool | None = None) -> SolverResult:
    """Minimises ``fun(x)`` over a box by projected BFGS; for few parameters, under vmap.

    ``init``, ``lower``, ``upper``: (n,) arrays (bounds may be infinite). Every loop
    iteration costs the same: one value and gradient at one trial point (by forward
    mode, :func:`value_and_grad_forward`, if ``forward_mode``, by default for
    n <= ``FORWARD_MAX_PARAMS``; else by reverse mode, which ``fun`` with a
    ``jax.custom_vjp`` inside needs). The backtracking line search is not a loop inside the loop but the same
    loop: a rejected trial shrinks the step for the next iteration. So a vmapped batch
    of problems runs as many evaluations as its most expensive problem needs, not (as
    with nested line-search loops) the sum over iterations of the longest line search
    of any problem.

    The step: d = -H g_free (H the BFGS inverse Hessian, started from the identity and
    scaled by s^T y / y^T y at the first accepted step; g_free the gradient without the
    coordinates held at a bound by an outward gradient), the trial clip(x + t d),
    accepted when it decreases the objective by the Armijo fraction 1e-4 of t g^T d, or
    (where the decrease is below the objective's rounding, 10 float eps |f|) when it
    does not increase it beyond that rounding and its slope along d is at most
    -(2 x 1e-4 - 1) g^T d (the approximate Wolfe condition of Hager and Zhang, 2005);
    otherwise t shrinks by the minimiser of the quadratic through the trial, kept within
    [0.1 t, 0.5 t]. The first direction is the unit-length steepest descent direction.

    Stops (each problem on its own) when ||g_free||_2 <= ``tol`` (converged), after
    ``maxiter`` accepted steps, after ``max_rejections`` rejected trials in all, or when
    an accepted step moves no coordinate by more than ``min_step``. The last two happen
    where rounding makes the objective's values disagree with its gradient (as the D
    likelihood at beta = 0 in float32, docs/PERFORMANCE.md), so that no step along the
    gradient's direction decreases it as predicted; they are reported as unconverged
    unless the gradient also meets ``tol``. A well-posed problem rejects few trials
    (BFGS steps are accepted at t = 1 near the minimum), so the total budget bounds the
    cost of the ill-posed ones without cutting the others short. ``iterations``
    counts accepted steps, ``evaluations`` all.
    """
    n = init.shape[0]
    dtype = init.dtype
    if forward_mode is None:
        forward_mode = n <= FORWARD_MAX_PARAMS
    if forward_mode:
        vag = lambda x: value_and_grad_forward(fun, x)
    else:
        vag = jax.value_and_grad(fun)
    lower = jnp.broadcast_to(jnp.asarray(lower, dtype), (n,))
    upper = jnp.broadcast_to(jnp.asarray(upper, dtype), (n,))
    eye = jnp.eye(n, dtype=dtype)

    def free_gradient(x, g):
        held = ((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0))
        return jnp.where(held, 0.0, g)

    def direction(inv_hess, x, g):
        gf = free_gradient(x, g)
        d = -inv_hess @ gf
        d = jnp.where(gf == 0.0, 0.0, d)
        descent = jnp.vdot(gf, d) < 0
        return jnp.where(descent, d, -gf)

    x0 = jnp.clip(init, lower, upper)
    f0, g0 = vag(x0)
    gf0 = free_gradient(x0, g0)
    gnorm0 = jnp.linalg.norm(gf0)
    state = _BFGSState(
        x=x0, value=f0, grad=g0, inv_hess=eye, direction=-gf0 / jnp.maximum(gnorm0, jnp.finfo(dtype).tiny),
        step=jnp.ones((), dtype), rejections=jnp.zeros((), jnp.int32), iterations=jnp.zeros((), jnp.int32),
        evaluations=jnp.ones((), jnp.int32), done=(gnorm0 <= tol) | ~jnp.isfinite(f0),
    )

    def body(s: _BFGSState) -> _BFGSState:
        trial = jnp.clip(s.x + s.step * s.direction, lower, upper)
        f, g = vag(trial)
        slope = jnp.vdot(free_gradient(s.x, s.grad), s.direction)          # < 0
        armijo = f <= s.value + 1e-4 * s.step * slope
        # near the minimum the decrease falls below the objective's rounding: there the
        # approximate Wolfe test of Hager and Zhang (2005) decides by the slope at the trial
        rounding = 10.0 * jnp.finfo(dtype).eps * jnp.abs(s.value)
        approximate = (f <= s.value + rounding) & (jnp.vdot(g, s.direction) <= (2e-4 - 1.0) * slope)
        accept = jnp.isfinite(f) & (armijo | approximate)
        # accepted: BFGS update of the inverse Hessian
        sk, yk = trial - s.x, g - s.grad
        sy = jnp.vdot(sk, yk)
        curved = sy > jnp.finfo(dtype).eps * jnp.linalg.norm(sk) * jnp.linalg.norm(yk)
        h = jnp.where(s.iterations == 0, eye * sy / jnp.maximum(jnp.vdot(yk, yk), jnp.finfo(dtype).tiny),
                      s.inv_hess)
        rho = 1.0 / jnp.where(curved, sy, 1.0)
        left = eye - rho * jnp.outer(sk, yk)
        h_new = jnp.where(curved, left @ h @ left.T + rho * jnp.outer(sk, sk), s.inv_hess)
        d_new = direction(h_new, trial, g)
        converged = jnp.linalg.norm(free_gradient(trial, g)) <= tol
        stalled = jnp.max(jnp.abs(sk)) <= min_step
        iterations = s.iterations + 1
        # rejected: shrink the step (minimiser of the quadratic through f(x), slope, f(trial))
        t = s.step
        curv = f - s.value - slope * t
        t_quad = -slope * t * t / (2.0 * jnp.where(curv > 0, curv, 1.0))
        t_back = jnp.where(jnp.isfinite(f) & (curv > 0), jnp.clip(t_quad, 0.1 * t, 0.5 * t), 0.1 * t)
        rejections = s.rejections + 1
        pick = lambda a, b: jnp.where(accept, a, b)
        return _BFGSState(
            x=pick(trial, s.x), value=pick(f, s.value), grad=pick(g, s.grad), inv_hess=pick(h_new, s.inv_hess),
            direction=pick(d_new, s.direction), step=pick(jnp.ones((), dtype), t_back),
            rejections=pick(s.rejections, rejections), iterations=pick(iterations, s.iterations),
            evaluations=s.evaluations + 1,
            done=pick(converged | stalled | (iterations >= maxiter), rejections >= max_rejections),
        )

    out = jax.lax.while_loop(lambda s: ~s.done, body, state)
    grad_norm = jnp.linalg.norm(free_gradient(out.x, out.grad))
    return SolverResult(params=out.x, value=out.value, iterations=out.iterations, grad_norm=grad_norm,
                        converged=grad_norm <= tol, evaluations=out.evaluations)
