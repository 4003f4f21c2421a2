"""Small dense linear algebra for the REPS solvers: Cholesky, triangular and SPD solves;
and the term-by-term products of the filters' small states (arrays or entries).

Matrices here are small (2..200 rows; the tactile hand's 500 x 500 blocks are factorised
by the blocked forms at the end, built on these) and batched by vmap over a grid.
All functions take one matrix; vmap them for batches.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import jax.scipy.linalg  # noqa: F401 (jax.scipy.linalg.solve_triangular)

# On a GPU, JAX's default precision lets float32 matrix products run in TF32 (a 10-bit
# mantissa on an H100), which the REPS solvers (whitening, Newton systems, the GLS normal
# equations of ill-conditioned features) do not tolerate. The setting is scoped: it
# holds while a learner's functions are traced, not for the process.
MATMUL_PRECISION = "highest"


# Up to this many entries a vector-matrix product is written out as a sum of
# elementwise products: under vmap over episodes and cells XLA then fuses a whole
# filter or chain step into a few loops, where batched dots of 2 x 2 blocks run one
# tiny matrix product per episode (docs/PERFORMANCE.md, "Fig. 1a: where the time goes").
SMALL_STATE = 4

# The small products below also take *entries*: a vector as the tuple of its n
# scalars, a matrix as the tuple of its rows (:func:`entries`). A loop that carries a
# small state as entries holds, under vmap, one contiguous array per entry, and XLA
# computes each entry in a vectorised loop of its own; an (..., n, n) array instead
# has a minor axis of n, where XLA's CPU loops run element by element and gather the
# entries they need (docs/PERFORMANCE.md, item 15).


def entries(x: jax.Array):
    """An array (n,), (n, k), ... as nested tuples of its entries (rows first)."""
    return tuple(entries(x[i]) for i in range(x.shape[0])) if jnp.ndim(x) else x


def from_entries(t) -> jax.Array:
    """Nested tuples of entries -> the array (the inverse of :func:`entries`)."""
    return jnp.stack([from_entries(u) for u in t]) if isinstance(t, tuple) else t


def _length(x) -> int:
    return len(x) if isinstance(x, tuple) else x.shape[0]


def scaled(c, x):
    """c x for a scalar c and an array or entries x."""
    return jax.tree.map(lambda v: c * v, x)


def plus(x, y):
    """x + y for two arrays or two entries of the same structure."""
    return jax.tree.map(lambda u, v: u + v, x, y)


def minus(x, y):
    """x - y for two arrays or two entries of the same structure."""
    return jax.tree.map(lambda u, v: u - v, x, y)


def outer(x, y):
    """x y^T for vectors x (n,), y (k,) (arrays or entries)."""
    if isinstance(x, tuple):
        return tuple(scaled(xi, y) for xi in x)
    return x[:, None] * y[None, :]


def transposed(A):
    """A^T of an (n, k) array or of entries."""
    return tuple(zip(*A)) if isinstance(A, tuple) else A.T


def small_vecmat(x, A):
    """x^T A for x (k,), A (k,) or (k, n); summed term by term for k <= SMALL_STATE.
    Arrays or entries (then k <= SMALL_STATE)."""
    k = _length(x)
    if k > SMALL_STATE:
        return x @ A
    terms = [scaled(x[j], A[j]) for j in range(1, k)] + [scaled(x[0], A[0])]
    return functools.reduce(plus, terms)


def small_matvec(A, x):
    """A x for A (n, k), x (k,); summed term by term for k <= SMALL_STATE. Arrays or
    entries (then k <= SMALL_STATE)."""
    if isinstance(A, tuple):
        return tuple(small_vecmat(x, row) for row in A)
    k = x.shape[0]
    if k > SMALL_STATE:
        return A @ x
    return sum(A[:, j] * x[j] for j in range(1, k)) + A[:, 0] * x[0]


def joseph_update(P, h, gain, noise=None):
    """A Kalman filter's posterior covariance in Joseph form, (I - g h^T) P (I - h g^T)
    (+ noise g g^T where ``noise`` is given), for P (n, n), h, gain (n,), noise ();
    arrays or entries.

    The products by A = I - g h^T written out, A P = P - g (h^T P) and (A P) A^T =
    A P - (A P h) g^T, so that small states fuse (:func:`small_vecmat`). Unlike
    P - g (P h)^T it does not cancel in float32 where h^T P h is far above the
    observation noise."""
    a_p = minus(P, outer(gain, small_vecmat(h, P)))
    out = minus(a_p, outer(small_matvec(a_p, h), gain))
    return out if noise is None else plus(out, outer(scaled(noise, gain), gain))


def full_precision(fn: Callable) -> Callable:
    """``fn`` traced and run under ``jax.default_matmul_precision(MATMUL_PRECISION)``;
    on a CPU it changes nothing."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision(MATMUL_PRECISION):
            return fn(*args, **kwargs)

    return wrapped


# The Cholesky factorisations and triangular solves run per platform, chosen while a
# program is traced by the platform of jax's default backend (:func:`per_platform`, so
# that a program holds only its own branch; ``jax.lax.platform_dependent`` traces,
# lowers and compiles both: ``python -m benchmarks.investigations.platform_branch_cost``):
#
# * on the CPU, the jnp scans below (``_cholesky_scan``, ``_solve_lower_scan``): under
#   vmap over a grid of cells they beat XLA's LAPACK calls there (``python -m
#   benchmarks.linalg_speed``, 2-core CPU: one product with inverse_lower beats
#   solve_triangular for the dual's 3000 right-hand sides, 0.41 against 1.37 ms), and XLA's
#   CPU triangular solve compiles into a blocked loop of its own, tripling the dual's compile;
# * elsewhere (a GPU), XLA's own: cuSOLVER's potrf and cuBLAS's trsm. The scans compile
#   there into nested while loops of small kernels that took most of a REPS program's
#   compile (docs/PERFORMANCE.md, "Compile time of the REPS programs on a GPU").
#
# Both give the same factor to float rounding (tests/test_reps.py runs the XLA branch
# on the CPU against the scans). A factorisation that fails is counted by both:
# the scan clamps each pivot <= the smallest normal number and counts the clamped
# pivots; XLA's Cholesky gives NaN, the factor is replaced by the floored diagonal and
# the failure counts 1.
#
# XLA's QR (:func:`qr_lower`) was 2.5-4x faster than the blocked Householder scan in
# one measurement on the shared 2-core CPU and 3-9x slower in another
# (docs/PERFORMANCE.md, item 9). The dual's whitening uses two passes of Cholesky QR
# (:func:`cholesky_qr_lower`: matrix products instead of k dependent panel steps, 3.8x
# faster than the blocked QR and more accurate on the dual's matrices, item 13).


def per_platform(cpu: Callable, default: Callable) -> Callable:
    """``cpu`` where jax's default backend is the CPU, else ``default``. Both compute the
    same function; the choice is one of speed, made in Python while a program is traced
    (a program lowered for a device other than the default one still computes the right
    numbers, with the other platform's branch)."""
    return cpu if jax.default_backend() == "cpu" else default


def _cholesky_scan(a: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(L, clamped): the lower Cholesky factor of a symmetric positive definite ``a``
    (n, n) and the number () of pivots that were clamped.

    Column by column (n scan steps of O(n^2)). A pivot that rounding (or a matrix that
    is not positive definite) makes <= the smallest normal number is clamped to that
    number instead of giving NaN; ``clamped`` counts them, so that a caller can report
    the factorisation as unreliable (the solves that use L then reach ~1e19).
    """
    n = a.shape[-1]
    tiny = jnp.finfo(a.dtype).tiny
    idx = jnp.arange(n)

    def column(carry, j):
        chol, clamped = carry
        v = a[:, j] - chol @ chol[j, :]          # columns >= j of chol are still zero
        clamped = clamped + (~(v[j] > tiny)).astype(jnp.int32)
        pivot = jnp.sqrt(jnp.maximum(v[j], tiny))
        col = jnp.where(idx > j, v / pivot, 0.0).at[j].set(pivot)
        return (chol.at[:, j].set(col), clamped), None

    (chol, clamped), _ = jax.lax.scan(column, (jnp.zeros_like(a), jnp.zeros((), jnp.int32)), idx)
    return chol, clamped


def _cholesky_xla(a: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(L, failed): XLA's lower Cholesky factor of ``a`` (n, n), and 1 () where a pivot
    was not positive (XLA's factor is then NaN; it is replaced by diag(sqrt(max(a_ii,
    tiny))), so that the solves that use it stay finite), else 0."""
    tiny = jnp.finfo(a.dtype).tiny
    chol = jax.lax.linalg.cholesky(a, symmetrize_input=False)
    failed = ~jnp.all(jnp.isfinite(jnp.diagonal(chol)))
    floor = jnp.diag(jnp.sqrt(jnp.maximum(jnp.diagonal(a), tiny)))
    return jnp.where(failed, floor, jnp.tril(chol)), failed.astype(jnp.int32)


def _solve_lower_xla(chol: jax.Array, b: jax.Array, transpose: bool = False) -> jax.Array:
    """:func:`_solve_lower_scan` by XLA's triangular solve."""
    vector = b.ndim == 1
    rhs = b[:, None] if vector else b
    x = jax.lax.linalg.triangular_solve(chol, rhs, left_side=True, lower=True, transpose_a=transpose)
    return x[:, 0] if vector else x


def cholesky_clamped(a: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(L, clamped): the lower Cholesky factor of a symmetric positive definite ``a``
    (n, n), L L^T = a, and the count () of its failures: clamped pivots on the CPU
    (:func:`_cholesky_scan`), 1 for a failed factorisation elsewhere
    (:func:`_cholesky_xla`); 0 for a matrix that factorises. A caller reports a count
    above 0 as an unreliable factorisation (health ``clamped_pivots``)."""
    return per_platform(_cholesky_scan, _cholesky_xla)(a)


def cholesky(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive definite ``a`` (n, n); L L^T = a.

    :func:`cholesky_clamped` without the count.
    """
    return cholesky_clamped(a)[0]


HOUSEHOLDER_BLOCK = 8


def householder_lower(m: jax.Array, block: int = HOUSEHOLDER_BLOCK) -> jax.Array:
    """L = R^T with a positive diagonal, from the Householder QR of ``m`` (N, k), N >= k.

    L L^T = m^T m, without forming m^T m: the factor is as accurate as m's singular
    values (float eps x |m|), where a Cholesky of m^T m is only as accurate as their
    squares. Blocked (compact WY form, Q_b = I - V T V^T per panel of ``block``
    columns): each panel's reflectors are built on the panel alone and applied to the
    trailing columns as two matrix products, so that the O(N k^2) work runs as GEMMs
    instead of k rank-one updates of the whole matrix (memory-bound once a vmapped
    batch of them leaves the cache). ``block`` = 1 is the unblocked algorithm. Returns
    (k, k).
    """
    n_rows, k = m.shape
    block = max(1, min(int(block), k))
    blocks = -(-k // block)
    width = blocks * block
    a = jnp.pad(m, ((0, 0), (0, width - k)))          # zero columns give identity reflectors
    rows = jnp.arange(n_rows)
    cols = jnp.arange(width)

    def reflector(col, j):
        """(v, tau): H = I - tau v v^T maps col (zero above row j) onto -sign(col_j) |col| e_j."""
        col = jnp.where(rows >= j, col, 0.0)
        norm = jnp.sqrt(jnp.sum(col * col))
        alpha = -jnp.where(col[j] >= 0, 1.0, -1.0) * norm
        v = col.at[j].add(-alpha)
        vv = jnp.sum(v * v)
        return v, jnp.where(vv > 0, 2.0 / vv, 0.0)

    def panel_step(carry, i):
        panel, vs, taus, j0 = carry
        v, tau = reflector(panel[:, i], j0 + i)
        panel = panel - tau * jnp.outer(v, v @ panel)
        return (panel, vs.at[:, i].set(v), taus.at[i].set(tau), j0), None

    def block_step(a, b):
        j0 = b * block
        panel = jax.lax.dynamic_slice_in_dim(a, j0, block, axis=1)
        init = (panel, jnp.zeros((n_rows, block), a.dtype), jnp.zeros((block,), a.dtype), j0)
        (panel, vs, taus, _), _ = jax.lax.scan(panel_step, init, jnp.arange(block))
        # T upper triangular with H_1 ... H_b = I - V T V^T: T_ii = tau_i,
        # T[:i, i] = -tau_i T[:i, :i] V[:, :i]^T v_i (built column by column)
        gram = vs.T @ vs

        def t_column(t, i):
            above = jnp.arange(block) < i
            col = -taus[i] * (t @ jnp.where(above, gram[:, i], 0.0))
            return t.at[:, i].set(jnp.where(above, col, 0.0).at[i].set(taus[i])), None

        t, _ = jax.lax.scan(t_column, jnp.zeros((block, block), a.dtype), jnp.arange(block))
        trailing = cols >= j0 + block
        update = vs @ (t.T @ (vs.T @ a))                 # Q_b^T a = a - V T^T V^T a
        a = jnp.where(trailing[None, :], a - update, a)
        return jax.lax.dynamic_update_slice_in_dim(a, panel, j0, axis=1), None

    a, _ = jax.lax.scan(block_step, a, jnp.arange(blocks))
    r = jnp.triu(a[:k, :k])
    sign = jnp.where(jnp.diagonal(r) < 0, -1.0, 1.0)
    return (r * sign[:, None]).T


def qr_lower(m: jax.Array) -> jax.Array:
    """L = R^T with a positive diagonal, from XLA's Householder QR of ``m`` (N, k), N >= k.

    The factor of :func:`householder_lower` (L L^T = m^T m without forming m^T m)
    through ``jnp.linalg.qr(mode="r")``: LAPACK's blocked geqrf on the CPU, cuSOLVER on
    a GPU; at least as accurate as the scan (2.5e-6 relative to NumPy's float64 QR on the dual's
    3100 x 100 matrices). Its speed on the shared 2-core CPU was erratic (docs/PERFORMANCE.md,
    item 9), so the dual does not use it by default.
    Returns (k, k).
    """
    r = jnp.linalg.qr(m, mode="r")[: m.shape[1]]
    sign = jnp.where(jnp.diagonal(r) < 0, -1.0, 1.0)
    return (r * sign[:, None]).T


CHOLESKY_QR_SHIFT = 1e-4


def cholesky_qr_lower(m: jax.Array, passes: int = 2, shift: float = CHOLESKY_QR_SHIFT):
    """(L, L^{-1}, clamped): L L^T = m^T m for ``m`` (N, k), N >= k, by shifted Cholesky QR.

    The first pass factorises G = m^T m + ``shift`` x max diag(G) I (the shift keeps it
    positive definite through float rounding); each further pass factorises the Gram
    matrix of y = m L^{-T}, whose condition number the previous pass has brought to
    about 1 / shift, and multiplies its factor into L. Every pass is two matrix products
    of O(N k^2) and a (k, k) Cholesky, where the Householder QR
    (:func:`householder_lower`) runs k dependent steps over the N rows. With two passes
    the factor's error is of the order float eps x cond(m) x |m|^2, as the QR's, while
    cond(m) < 1 / sqrt(shift x eps) (about 4e5 in float32; the dual's whitening matrices
    reach 1e4, bounded by the floor; ``tests/test_reps.py`` checks it against float64).
    Returns L (k, k), L^{-1} (k, k) and the number () of clamped pivots
    (:func:`cholesky_clamped`) over all passes.
    """
    k = m.shape[-1]
    eye = jnp.eye(k, dtype=m.dtype)
    g = m.T @ m
    top = jnp.maximum(jnp.max(jnp.diagonal(g)), jnp.finfo(m.dtype).tiny)
    chol, clamped = cholesky_clamped(g + shift * top * eye)
    inv = inverse_lower(chol)
    for _ in range(passes - 1):
        y = m @ inv.T
        step, more = cholesky_clamped(y.T @ y)
        chol, inv, clamped = chol @ step, inverse_lower(step) @ inv, clamped + more
    return chol, inv, clamped


def inverse_lower(chol: jax.Array) -> jax.Array:
    """L^{-1} (n, n) of a lower-triangular ``chol`` (n, n), by :func:`solve_lower`.

    For many right-hand sides b (n, m), ``inverse_lower(L) @ b`` is one matrix product
    after n scan steps of O(n^2) on the CPU, where ``solve_lower(L, b)`` takes n steps of
    O(n m).
    """
    return solve_lower(chol, jnp.eye(chol.shape[0], dtype=chol.dtype))


def solve_lower(chol: jax.Array, b: jax.Array, transpose: bool = False) -> jax.Array:
    """L^{-1} b, or L^{-T} b with ``transpose``, for lower-triangular ``chol`` (n, n);
    ``b`` (n,) or (n, m). The scan on the CPU, XLA's triangular solve elsewhere."""
    return per_platform(_solve_lower_scan, _solve_lower_xla)(chol, b, transpose=transpose)


def _solve_lower_scan(chol: jax.Array, b: jax.Array, transpose: bool = False) -> jax.Array:
    """L^{-1} b, or L^{-T} b with ``transpose``, for lower-triangular ``chol`` (n, n).

    ``b`` is (n,) or (n, m); n scan steps of O(n m).
    """
    vector = b.ndim == 1
    rhs = b[:, None] if vector else b
    n = chol.shape[0]
    order = jnp.arange(n)[::-1] if transpose else jnp.arange(n)

    def row(x, j):
        coeff = chol[:, j] if transpose else chol[j, :]   # entries on solved rows only
        value = (rhs[j] - coeff @ x) / chol[j, j]
        return x.at[j].set(value), None

    x, _ = jax.lax.scan(row, jnp.zeros_like(rhs), order)
    return x[:, 0] if vector else x


def solve_spd_clamped(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(a^{-1} b, clamped pivots ()) for symmetric positive semi-definite ``a`` (n, n);
    ``b`` (n,) or (n, m).

    Equilibrated: with s = diag(a)^{-1/2} the factorised matrix is s a s (unit diagonal)
    plus 10 float eps on its diagonal (1.2e-6 in float32), so that ill-conditioned
    normal matrices (RBF features that the data barely touch) factorise without
    pivots lost to rounding. A zero diagonal entry (a feature the data never touch)
    gives 0 in the solution.
    """
    scaled, scale = equilibrated(a)
    chol, clamped = cholesky_clamped(scaled)
    rhs = b * (scale if b.ndim == 1 else scale[:, None])
    y = solve_lower(chol, solve_lower(chol, rhs), transpose=True)
    return y * (scale if b.ndim == 1 else scale[:, None]), clamped


def equilibrated(a: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(s a s + 10 eps on the diagonal, s (n,)) with s = diag(a)^{-1/2} for a symmetric
    positive semi-definite ``a`` (n, n), the matrix :func:`solve_spd_clamped` factorises;
    s = 0 (and a unit diagonal entry) where diag(a) is not above the float floor."""
    dtype = a.dtype
    diag = jnp.diagonal(a)
    floor = jnp.finfo(dtype).tiny + jnp.finfo(dtype).eps * jnp.max(jnp.abs(diag))
    scale = jnp.where(diag > floor, jax.lax.rsqrt(jnp.maximum(diag, floor)), 0.0)
    scaled = a * scale[:, None] * scale[None, :]
    jitter = 10.0 * jnp.finfo(dtype).eps
    return scaled + jnp.where(scale > 0, jitter, 1.0) * jnp.eye(a.shape[-1], dtype=dtype), scale


def solve_spd(a: jax.Array, b: jax.Array) -> jax.Array:
    """a^{-1} b for symmetric positive semi-definite ``a``: :func:`solve_spd_clamped`
    without the count."""
    return solve_spd_clamped(a, b)[0]


# Blocked forms, for the tactile hand's 500 x 500 blocks (gexplore.reps.hand_dual,
# gexplore.reps.hand_fit).
#
# cholesky / solve_lower are column scans that read the whole matrix (and all
# right-hand sides) at every step: for the 500 x 500 blocks here, batched over a grid,
# that is memory-bound (a solve with 900 right-hand sides moved ~70 GB per update).
# On the CPU the blocked forms below do the same arithmetic with matrix products
# between small scans: Python loops over static blocks of ``BLOCK`` rows, the diagonal
# blocks factorised / solved by the scans above. Elsewhere they are XLA's own calls,
# blocked by the library.

BLOCK = 64


def _blocked_cholesky_scan(a: jax.Array, block: int = BLOCK) -> tuple[jax.Array, jax.Array]:
    """(L, clamped pivots ()) of SPD ``a`` (n, n), right-looking by blocks; L equals
    :func:`_cholesky_scan`."""
    n = a.shape[-1]
    chol = jnp.zeros_like(a)
    clamped = jnp.zeros((), jnp.int32)
    rest = a
    for j0 in range(0, n, block):
        j1 = min(j0 + block, n)
        ljj, more = _cholesky_scan(rest[j0:j1, j0:j1])
        clamped = clamped + more
        chol = chol.at[j0:j1, j0:j1].set(ljj)
        if j1 < n:
            panel = _solve_lower_scan(ljj, rest[j1:, j0:j1].T).T          # A_ij L_jj^{-T}
            chol = chol.at[j1:, j0:j1].set(panel)
            rest = rest.at[j1:, j1:].add(-panel @ panel.T)
    return chol, clamped


def blocked_cholesky_clamped(a: jax.Array, block: int = BLOCK) -> tuple[jax.Array, jax.Array]:
    """(L, clamped ()) of SPD ``a`` (n, n): by blocks of ``block`` rows on the CPU, XLA's
    Cholesky (:func:`_cholesky_xla`, blocked by cuSOLVER) elsewhere; L equals :func:`cholesky`."""
    return per_platform(functools.partial(_blocked_cholesky_scan, block=block), _cholesky_xla)(a)


def blocked_cholesky(a: jax.Array, block: int = BLOCK) -> jax.Array:
    """Lower Cholesky factor of SPD ``a`` (n, n) by blocks: :func:`blocked_cholesky_clamped` without the count."""
    return blocked_cholesky_clamped(a, block)[0]


def _blocked_solve_scan(chol: jax.Array, b: jax.Array, block: int = BLOCK) -> jax.Array:
    """L^{-1} b for lower-triangular ``chol`` (n, n), ``b`` (n, m), by blocks; equals :func:`_solve_lower_scan`."""
    n = chol.shape[0]
    x = jnp.zeros_like(b)
    for i0 in range(0, n, block):
        i1 = min(i0 + block, n)
        rhs = b[i0:i1] - chol[i0:i1, :i0] @ x[:i0]
        x = x.at[i0:i1].set(_solve_lower_scan(chol[i0:i1, i0:i1], rhs))
    return x


def blocked_solve_lower(chol: jax.Array, b: jax.Array, block: int = BLOCK) -> jax.Array:
    """L^{-1} b for lower-triangular ``chol`` (n, n), ``b`` (n, m): by blocks on the CPU,
    XLA's triangular solve elsewhere; equals :func:`solve_lower`."""
    return per_platform(functools.partial(_blocked_solve_scan, block=block), _solve_lower_xla)(chol, b)


def blocked_solve_spd(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(a^{-1} b, clamped pivots ()) for SPD ``a`` (n, n) and a vector ``b`` (n,)."""
    chol, clamped = blocked_cholesky_clamped(a)
    return solve_lower(chol, solve_lower(chol, b), transpose=True), clamped


# ------------------------------------------------------------ blocks over outputs


def output_blocks(matrix: jax.Array, action_size: int) -> jax.Array:
    """The A diagonal (F, F) blocks of a (P, P) matrix over vec(Theta): (A, F, F).

    With a parameter covariance that is block diagonal over outputs (the PG's
    param_std^2 I, REPS's diagonal D), block k is the covariance of Theta[:, k] and the
    outputs are independent.
    """
    P = matrix.shape[-1]
    F = P // action_size
    m = matrix.reshape(action_size, F, action_size, F)
    k = jnp.arange(action_size)
    return m[k, :, k, :]


def join_outputs(scores: jax.Array) -> jax.Array:
    """(A, T, F) per-output scores -> (T, A F) in vec(Theta) order."""
    return jnp.moveaxis(scores, 0, -2).reshape(scores.shape[1], -1)
