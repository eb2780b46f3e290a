r"""Points of a surface-surface intersection, each on a line of the first surface's parameter space.

For every point ``i`` the unknowns are ``y = (u, v, s, t)`` and the four
equations

$$F_i(y) = \begin{pmatrix} S_a(u, v) - S_b(s, t) \\ m_i \cdot (u, v) - c_i \end{pmatrix} = 0 ,$$

three for coincidence and one *marching* condition: the point lies on the
straight line $m_i \cdot (u, v) = c_i$ of surface a's parameter space (an
iso-parametric line while marching along an edge, the straight p-curve of
the neighbouring edge at an edge's end).  Newton's method runs a fixed
number of steps on all points at once (a batched 4 x 4 solve with the exact
Jacobian, `solve_small`), from a starting point close to the solution (the reference
model's intersection).

Derivatives come from the implicit function theorem, not from the Newton
iterations: at the solution $y^*$,

$$\dot y = -\left(\partial F / \partial y\right)^{-1}
           \left(\partial F / \partial \theta\right) \dot\theta ,$$

with $\theta$ the surfaces' control points and weights and the lines
$(m_i, c_i)$ (a `jax.custom_jvp`; reverse mode transposes the same linear
map).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float

from ..nurbs import NurbsSurface, surface_derivatives_numpy

__all__ = ["intersection_residual", "newton", "newton_host", "solve_on_lines", "solve_small"]


def _first_derivatives(surface_a, surface_b, y):
    return (surface_a.derivatives(y[:, 0], y[:, 1], 1), surface_b.derivatives(y[:, 2], y[:, 3], 1))


def _materialised(fn, pred_source, *args):
    """``fn(*args)`` behind a fusion barrier (a ``lax.cond`` with equal branches).

    XLA:CPU fuses every consumer of the surface derivatives with the whole
    basis evaluation and recomputes it per consumer (the slices below and
    the 4 x 4 solve): compiling the residual took 8.0 s that way, against
    1.8 s with the derivatives materialised once (one measurement, on the
    same machine).
    """
    pred = jnp.all(pred_source == pred_source)
    return lax.cond(pred, fn, fn, *args)


def intersection_residual(y: Array, surface_a: NurbsSurface, surface_b: NurbsSurface, m: Array,
                          c: Array) -> tuple[Array, Array, Array]:
    """``F(y)`` ``(N, 4)``, its Jacobian ``dF/dy`` ``(N, 4, 4)`` and the midpoints ``(S_a + S_b) / 2``."""
    da, db = _materialised(_first_derivatives, y[:, 0], surface_a, surface_b, y)
    line = m[:, 0] * y[:, 0] + m[:, 1] * y[:, 1] - c
    r = jnp.concatenate([da[:, 0, 0] - db[:, 0, 0], line[:, None]], axis=1)
    top = jnp.stack([da[:, 1, 0], da[:, 0, 1], -db[:, 1, 0], -db[:, 0, 1]], axis=-1)  # (N, 3, 4)
    zero = jnp.zeros_like(m[:, 0])
    bottom = jnp.stack([m[:, 0], m[:, 1], zero, zero], axis=-1)[:, None, :]
    return r, jnp.concatenate([top, bottom], axis=1), 0.5 * (da[:, 0, 0] + db[:, 0, 0])


def solve_small(a: Array, b: Array) -> Array:
    """``a^{-1} b`` for a batch of small systems ``a`` ``(N, n, n)``, ``b`` ``(N, n)``.

    Gaussian elimination with partial pivoting in plain array operations, no
    LAPACK call: jaxlib's CPU LAPACK kernels split a batched solve over
    XLA's intra-op thread pool and wait for the pieces, and two such kernels
    running at once can wait forever (seen as a hang in
    ``block_until_ready``; see `jaxmorph.repair._g0_kernels`).  The elimination and
    the back substitution are loops (``lax.fori_loop``) whose row swaps are
    one-hot products, which compiles faster than unrolled steps with gathers:
    the stator's re-trimming program took 15.5 s to compile this way, 19.4 s
    unrolled, and 13.1 s with the batched LAPACK solve (one run each, same
    machine).  The pivots depend on ``a`` only, so the map
    is linear in ``b`` and ``jax.vjp`` transposes it.  A singular system
    gives non-finite entries, as ``jnp.linalg.solve`` does.
    """
    n = a.shape[-1]
    rows = jnp.arange(n)
    eye = jnp.eye(n, dtype=a.dtype)

    def eliminate(k, ab):
        a, b = ab
        column = jnp.abs(a[:, :, k])
        p = jnp.argmax(jnp.where(rows[None, :] >= k, column, -1.0), axis=1)  # (N,)
        d = eye[k][None, :] - jax.nn.one_hot(p, n, dtype=a.dtype)  # e_k - e_p, (N, n)
        swap = eye[None] - d[:, :, None] * d[:, None, :]  # swaps rows k and p (I when p == k)
        a = swap @ a
        b = jnp.einsum("nij,nj->ni", swap, b)
        pivot_row = a[:, k, :]  # (N, n)
        f = jnp.where(rows[None, :] > k, a[:, :, k] / pivot_row[:, k, None], 0.0)
        return a - f[:, :, None] * pivot_row[:, None, :], b - f * b[:, k, None]

    a, b = lax.fori_loop(0, n, eliminate, (a, b))

    def substitute(i, x):
        k = n - 1 - i
        rest = jnp.sum(jnp.where(rows[None, :] > k, a[:, k, :] * x, 0.0), axis=1)
        return x.at[:, k].set((b[:, k] - rest) / a[:, k, k])

    return lax.fori_loop(0, n, substitute, jnp.zeros_like(b))


def newton(surface_a: NurbsSurface, surface_b: NurbsSurface, m: Array, c: Array, y0: Array,
           steps: int) -> Array:
    """``steps`` Newton steps on all points from ``y0`` (no derivative rule: see `solve_on_lines`).

    A point whose Jacobian is singular (e.g. a parameter clamped outside its
    surface's domain) stays where it is; the caller's residual and domain
    checks report it.  Converged points keep taking steps of round-off size.
    """

    def body(_, y):
        r, jac, _ = intersection_residual(y, surface_a, surface_b, m, c)
        step = solve_small(jac, r)
        ok = jnp.all(jnp.isfinite(step), axis=-1, keepdims=True)  # singular: stay (reported later)
        return y - jnp.where(ok, step, 0.0)

    return lax.fori_loop(0, steps, body, y0)


def newton_host(surface_a: NurbsSurface, surface_b: NurbsSurface, m, c, y0, steps: int):
    """`newton` and `intersection_residual` on the host (NumPy), for set-up on the reference model.

    The reference intersection is solved once per edge at a thousand or so
    points; compiling the JAX Newton kernel for each surface pair cost about
    5 s, the NumPy sums take milliseconds.  Same equations, same fixed number
    of steps, same rule for a singular Jacobian (the point stays).

    Returns ``(y, r, x, jac)``: parameters ``(N, 4)``, residual ``(N, 4)``,
    midpoints ``(N, 3)`` and ``dF/dy`` ``(N, 4, 4)`` at the last iterate.
    """
    m = np.asarray(m, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64).reshape(-1)
    y = np.array(y0, dtype=np.float64)

    def residual(y):
        da = surface_derivatives_numpy(surface_a, y[:, 0], y[:, 1], 1)
        db = surface_derivatives_numpy(surface_b, y[:, 2], y[:, 3], 1)
        line = m[:, 0] * y[:, 0] + m[:, 1] * y[:, 1] - c
        r = np.concatenate([da[:, 0, 0] - db[:, 0, 0], line[:, None]], axis=1)
        jac = np.zeros((y.shape[0], 4, 4))
        jac[:, :3] = np.stack([da[:, 1, 0], da[:, 0, 1], -db[:, 1, 0], -db[:, 0, 1]], axis=-1)
        jac[:, 3, :2] = m
        return r, jac, 0.5 * (da[:, 0, 0] + db[:, 0, 0])

    for _ in range(steps):
        r, jac, _ = residual(y)
        with np.errstate(all="ignore"):
            cond = np.linalg.cond(jac)
        ok = np.isfinite(cond) & (cond < 1e15) & np.all(np.isfinite(r), axis=1)
        if ok.any():
            y[ok] -= np.linalg.solve(jac[ok], r[ok][..., None])[..., 0]
    r, jac, x = residual(y)
    return y, r, x, jac


@functools.partial(jax.custom_jvp, nondiff_argnums=(5,))
def solve_on_lines(surface_a: NurbsSurface, surface_b: NurbsSurface, m: Float[Array, "n 2"],
                   c: Float[Array, " n"], y0: Float[Array, "n 4"], steps: int
                   ) -> tuple[Float[Array, "n 4"], Float[Array, "n 3"], Float[Array, "n 4"]]:
    """Solutions ``y = (u, v, s, t)`` of ``F(y) = 0`` (see the module docstring), from ``y0``.

    Returns ``(y, points, residual)``: the parameters, the intersection
    points ``(S_a(u, v) + S_b(s, t)) / 2`` and ``F(y)``.  Runs ``steps``
    Newton steps (static); the result is not guaranteed to have converged:
    check the residual.  ``y`` and the points are differentiable in the
    surfaces, ``m`` and ``c`` by the implicit function theorem (``y0`` has
    no derivative; the residual's derivative is taken as zero).
    """
    y = newton(surface_a, surface_b, m, c, y0, steps)
    r, _, x = intersection_residual(y, surface_a, surface_b, m, c)
    return y, x, r


@solve_on_lines.defjvp
def _solve_on_lines_jvp(steps, primals, tangents):
    surface_a, surface_b, m, c, y0 = primals
    d_a, d_b, dm, dc, _ = tangents
    y = newton(surface_a, surface_b, m, c, y0, steps)
    r, jac, x = intersection_residual(y, surface_a, surface_b, m, c)

    def at_solution(sa, sb):  # the surfaces at the fixed solution parameters
        return sa.evaluate(y[:, 0], y[:, 1]), sb.evaluate(y[:, 2], y[:, 3])

    _, (dxa, dxb) = jax.jvp(at_solution, (surface_a, surface_b), (d_a, d_b))
    dline = dm[:, 0] * y[:, 0] + dm[:, 1] * y[:, 1] - dc
    dr = jnp.concatenate([dxa - dxb, dline[:, None]], axis=1)
    dy = -solve_small(jac, dr)
    # d(S_a(u, v)) = dS_a + S_u du + S_v dv (and S_b alike; jac holds S_u, S_v, -S_s, -S_t)
    dpa = dxa + jac[:, :3, 0] * dy[:, :1] + jac[:, :3, 1] * dy[:, 1:2]
    dpb = dxb - jac[:, :3, 2] * dy[:, 2:3] - jac[:, :3, 3] * dy[:, 3:4]
    return (y, x, r), (dy, 0.5 * (dpa + dpb), jnp.zeros_like(r))
