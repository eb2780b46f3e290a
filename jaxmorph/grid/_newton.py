r"""Batched point inversion on one NURBS surface: Newton / Gauss-Newton with an active set.

For targets $x_k$ and starts $(u_k, v_k)$ this minimises
$f = \tfrac12 |S(u, v) - x|^2$ over the parametric rectangle
$[u_0, u_1] \times [v_0, v_1]$, all targets at once (plain array code on
``(M,)`` arrays: the NURBS kernels are already vectorised, which is what
``vmap`` of a per-point solver would produce, without its lock-step
``while`` semantics per lane).

Each iteration takes the Gauss-Newton step (normal matrix $J^T J$, with a
negligible Levenberg term that only matters where $J$ is singular, at poles);
for nodes on the surface (zero residual) it converges quadratically, like
Newton, and it needs first derivatives only (less than half the compile
time).  Far from a strongly curved face Gauss-Newton converges slowly; the
few such points that matter are finished by Newton's method (exact Hessian
where positive definite: ``newton=True``).  A step that does not decrease
the distance is halved (backtracking).  A point is done when the next step
would move its foot by less than 1e-14 of its coordinates' size, or when
the residual is normal to the surface within ``angle``; a last step below
1e-8 of the size (after which the error is of order 1e-16) is taken without
evaluating the surface again, the residual coming from the linear model.

The surface is passed as arrays (`Geometry`: poles relative to one of them,
knots padded with +inf to a power of two), evaluated by a binary search for
the knot span and the Cox--de Boor recursion on arrays, so the compiled
kernel depends on the degrees and padded sizes only (`face_geometries`
raises degrees up to 3 to 3 and pads a model's faces alike: one compile for
most models), and a point costs the same on a 4 x 4 net as on a 83 x 510 one.

Bounds are handled by an *active set*: a parameter that sits on a bound
with the gradient pushing it outwards is frozen and the step is solved for
the other one alone, so a foot on the domain boundary is the exact
constrained minimiser (plain clipping of a coupled 2-D step would leave it
off the true foot).  Steps are capped at a quarter of the domain.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..nurbs import NurbsSurface, local_basis_numpy

__all__ = ["Geometry", "face_geometries", "geometry", "invert_points"]

_CHUNK = 1 << 14
_BLOCK = 4  # iterations between refills


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _step(su, sv, r, u, v, domain, second=None):
    """Step with the active set: (du, dv), its 3-D length, and -g . step.

    Gauss-Newton (normal matrix $J^T J$); with ``second = (suu, suv, svv)``
    Newton (the exact Hessian, where it is positive definite).
    """
    (u0, u1), (v0, v1) = domain
    gu, gv = _dot(su, r), _dot(sv, r)
    juu, juv, jvv = _dot(su, su), _dot(su, sv), _dot(sv, sv)
    # Levenberg term, negligible unless J^T J is singular (poles, degenerate edges)
    lam = 1e-12 * (juu + jvv) + 1e-300
    huu, huv, hvv = juu + lam, juv, jvv + lam
    # one free parameter: its own second derivative (Newton) when positive
    huu1, hvv1 = huu, hvv
    if second is not None:
        suu, suv, svv = second
        nuu, nuv, nvv = juu + _dot(r, suu), juv + _dot(r, suv), jvv + _dot(r, svv)
        pd = (nuu > 0) & (nvv > 0) & (nuu * nvv - nuv * nuv > 0)
        huu1, hvv1 = jnp.where(nuu > 0, nuu, huu), jnp.where(nvv > 0, nvv, hvv)
        huu, huv, hvv = jnp.where(pd, nuu, huu), jnp.where(pd, nuv, huv), jnp.where(pd, nvv, hvv)
    fix_u = ((u <= u0) & (gu > 0)) | ((u >= u1) & (gu < 0))
    fix_v = ((v <= v0) & (gv > 0)) | ((v >= v1) & (gv < 0))
    det = huu * hvv - huv * huv
    safe_det = jnp.where(det > 0, det, 1.0)
    du2 = jnp.where(det > 0, -(hvv * gu - huv * gv) / safe_det, 0.0)
    dv2 = jnp.where(det > 0, -(huu * gv - huv * gu) / safe_det, 0.0)
    du1 = -gu / huu1
    dv1 = -gv / hvv1
    du = jnp.where(fix_u, 0.0, jnp.where(fix_v, du1, du2))
    dv = jnp.where(fix_v, 0.0, jnp.where(fix_u, dv1, dv2))
    du = jnp.clip(du, -0.25 * (u1 - u0), 0.25 * (u1 - u0))
    dv = jnp.clip(dv, -0.25 * (v1 - v0), 0.25 * (v1 - v0))
    move = su * du[:, None] + sv * dv[:, None]
    # -g . step: for Gauss-Newton the squared tangential part of the residual
    tangential = jnp.abs(gu * du + gv * dv)
    return du, dv, jnp.sqrt(_dot(move, move)), tangential


def _next_power_of_two(n: int, floor: int = 16) -> int:
    return max(floor, 1 << max(0, int(n) - 1).bit_length())


class Geometry(NamedTuple):
    """A surface as arrays padded to power-of-two sizes: the compiled kernel depends only on
    the degrees, rationality and those sizes (its *shape class*), not on the knots.

    ``columns``: ``(nc, K)`` flattened control net relative to ``origin`` (homogeneous when
    rational: ``w (P - origin)`` and ``w``), ``knots_u`` / ``knots_v``: padded with ``+inf``,
    ``counts``: control points along u and v, ``domain``: ``[u0, u1, v0, v1]``.
    """

    columns: np.ndarray
    knots_u: np.ndarray
    knots_v: np.ndarray
    counts: np.ndarray
    origin: np.ndarray
    domain: np.ndarray
    degree_u: int
    degree_v: int

    @property
    def shape_class(self) -> tuple:
        return (self.degree_u, self.degree_v, self.columns.shape, self.knots_u.size, self.knots_v.size)


#: Degrees up to this are raised to it for the inversion kernel (exact degree elevation: the
#: same surface and parameterization), so that planes, ruled strips and bicubic patches share
#: one compiled kernel.
CLASS_DEGREE = 3


def geometry(surface: NurbsSurface, columns: int = 0, knots: int = 0) -> Geometry:
    """The padded arrays of a surface (numpy; see `Geometry`), at least ``columns`` / ``knots`` long."""
    pts = np.asarray(surface.control_points, dtype=np.float64)
    nu, nv = pts.shape[:2]
    origin = pts[0, 0].copy()
    rel = (pts - origin).reshape(-1, 3)
    if surface.weights is None:
        cols = rel.T
    else:
        w = np.asarray(surface.weights, dtype=np.float64).reshape(-1)
        cols = np.concatenate([(rel * w[:, None]).T, w[None]], axis=0)
    size = max(columns, _next_power_of_two(nu * nv))
    out = np.zeros((cols.shape[0], size))
    out[:, :nu * nv] = cols
    if surface.weights is not None:
        out[-1, nu * nv:] = 1.0

    def pad(k):
        k = np.asarray(k, dtype=np.float64)
        padded = np.full(max(knots, _next_power_of_two(k.size)), np.inf)
        padded[:k.size] = k
        return padded

    (u0, u1), (v0, v1) = surface.domain
    return Geometry(out, pad(surface.knots_u), pad(surface.knots_v), np.array([nu, nv], np.int32),
                    origin, np.array([u0, u1, v0, v1], dtype=np.float64), surface.degree_u, surface.degree_v)


def _elevation_matrix(knots, degree: int, times: int):
    """``(new_knots, M)``: degree elevation by ``times`` of one direction, new poles ``= M @ old``.

    Every distinct knot's multiplicity grows by ``times`` (the elevated
    space holds the old one exactly); ``M`` comes from collocation at the
    new knot vector's Greville abscissae (Schoenberg-Whitney: nonsingular).
    """
    k = np.asarray(knots, dtype=np.float64)
    values, mult = np.unique(k, return_counts=True)
    new = np.repeat(values, mult + times)
    q = degree + times
    n_old, n_new = k.size - degree - 1, new.size - q - 1
    greville = np.array([new[i + 1:i + q + 1].mean() for i in range(n_new)])

    def matrix(kn, p, n, t):
        span, vals = local_basis_numpy(t, kn, p)
        out = np.zeros((t.size, n))
        rows = np.repeat(np.arange(t.size), p + 1)
        out[rows, ((span - p)[:, None] + np.arange(p + 1)).ravel()] = vals.ravel()
        return out

    m = np.linalg.solve(matrix(new, q, n_new, greville), matrix(k, degree, n_old, greville))
    return tuple(new.tolist()), m


def _elevated(surface: NurbsSurface, times_u: int, times_v: int) -> NurbsSurface:
    """The same surface with its degrees raised (numpy set-up; exact up to rounding)."""
    if not (times_u or times_v):
        return surface
    pts = np.asarray(surface.control_points, dtype=np.float64)
    w = None if surface.weights is None else np.asarray(surface.weights, dtype=np.float64)
    h = pts if w is None else np.concatenate([pts * w[..., None], w[..., None]], axis=-1)
    knots_u, knots_v = surface.knots_u, surface.knots_v
    if times_u:
        knots_u, mu = _elevation_matrix(knots_u, surface.degree_u, times_u)
        h = np.einsum("ai,ij...->aj...", mu, h)
    if times_v:
        knots_v, mv = _elevation_matrix(knots_v, surface.degree_v, times_v)
        h = np.einsum("bj,ij...->ib...", mv, h)
    if w is None:
        return NurbsSurface(h, knots_u, knots_v, surface.degree_u + times_u, surface.degree_v + times_v)
    return NurbsSurface(h[..., :3] / h[..., 3:], knots_u, knots_v, surface.degree_u + times_u,
                        surface.degree_v + times_v, h[..., 3])


def face_geometries(surfaces) -> list[Geometry]:
    """`Geometry` of every surface, in as few shape classes as possible.

    Degrees up to `CLASS_DEGREE` are raised to it (exactly), and surfaces of
    one class (degrees, rationality) are padded to common sizes, so a model
    of planes, ruled and bicubic faces compiles the inversion kernel once,
    whatever its control-net sizes.
    """
    raised = [_elevated(s, max(0, CLASS_DEGREE - s.degree_u), max(0, CLASS_DEGREE - s.degree_v))
              for s in surfaces]
    sizes: dict[tuple, tuple[int, int]] = {}
    keys = []
    for s in raised:
        key = (s.degree_u, s.degree_v, s.weights is None)
        n = s.control_points.shape[0] * s.control_points.shape[1]
        k = max(len(s.knots_u), len(s.knots_v))
        c, kk = sizes.get(key, (0, 0))
        sizes[key] = (max(c, _next_power_of_two(n)), max(kk, _next_power_of_two(k)))
        keys.append(key)
    return [geometry(s, *sizes[key]) for s, key in zip(raised, keys)]


def _lift(prev, u, win, p: int, j: int, derivative: bool):
    r"""Degree-j basis functions (or their derivative) from the degree j - 1 ones, vectorised.

    ``prev`` ``(M, j)`` holds $N_{s-j+1+r, j-1}$ (or a derivative of them), ``win`` the knots
    ``k[s - p .. s + p + 1]``.  Returns ``(M, j + 1)``: $N_{s-j+r, j}$, r = 0..j, by
    $N_{i,j} = \frac{u - k_i}{k_{i+j} - k_i} N_{i,j-1}
    + \frac{k_{i+j+1} - u}{k_{i+j+1} - k_{i+1}} N_{i+1,j-1}$ (values) or
    $N'_{i,j} = j (\frac{N_{i,j-1}}{k_{i+j} - k_i} - \frac{N_{i+1,j-1}}{k_{i+j+1} - k_{i+1}})$.
    """
    zero = jnp.zeros_like(prev[:, :1])
    padded = jnp.concatenate([zero, prev, zero], axis=1)  # (M, j + 2)
    r = np.arange(j + 1)
    ka, kb = win[:, r - j + p], win[:, r + p]
    kc, kd = win[:, r + 1 + p], win[:, r - j + 1 + p]
    den1, den2 = kb - ka, kc - kd
    safe1, safe2 = jnp.where(den1 > 0, den1, 1.0), jnp.where(den2 > 0, den2, 1.0)
    if derivative:
        c1, c2 = j / safe1, -j / safe2
    else:
        c1, c2 = (u[:, None] - ka) / safe1, (kc - u[:, None]) / safe2
    c1, c2 = jnp.where(den1 > 0, c1, 0.0), jnp.where(den2 > 0, c2, 0.0)
    return c1 * padded[:, :j + 1] + c2 * padded[:, 1:]


def _basis(u, knots, count, p: int, order: int):
    """Span and ``[N, N', ...]`` (each ``(M, p + 1)``, up to ``order``): the non-zero basis functions.

    Cox--de Boor on arrays (The NURBS Book eq. 2.5 and 2.9) with the knots gathered from an
    array: the compiled code depends on the degree only, not on the knot vector, and is a
    few vectorised operations per degree (compact HLO: fast to compile).
    """
    span = jnp.searchsorted(knots, u, side="right", method="scan").astype(jnp.int32) - 1
    span = jnp.clip(span, p, count - 1)
    win = knots[span[:, None] + np.arange(-p, p + 2)]  # k[s - p .. s + p + 1]
    levels = [jnp.ones_like(u)[:, None]]
    for j in range(1, p + 1):
        levels.append(_lift(levels[-1], u, win, p, j, False))
    out = [levels[p]]
    for m in range(1, order + 1):
        if m > p:
            out.append(jnp.zeros_like(levels[p]))
            continue
        d = levels[p - m]
        for j in range(p - m + 1, p + 1):
            d = _lift(d, u, win, p, j, True)
        out.append(d)
    return span, out


def _derivatives(geom, u, v, p: int, q: int, order: int):
    """``{(k, l): (M, 3)}`` partial derivatives (k + l <= order) at (u, v) (rational included)."""
    columns, knots_u, knots_v, counts, origin = geom
    nc = columns.shape[0]
    su, du = _basis(u, knots_u, counts[0], p, order)
    sv, dv = _basis(v, knots_v, counts[1], q, order)
    nv = counts[1]
    base = (su - p) * nv + (sv - q)
    kls = [(k, l) for k in range(order + 1) for l in range(order + 1 - k)]  # noqa: E741
    # one gather of the (p + 1)(q + 1) local poles per coordinate, then products and sums over
    # the small trailing axes (an einsum over the gathered blocks became a batched matrix
    # product of 1 x 4 x 4 blocks per point, several times slower on the CPU)
    idx = (base[:, None] + (np.arange(p + 1)[:, None] * nv + np.arange(q + 1)[None, :]).reshape(1, -1))
    h = {kl: [] for kl in kls}
    for c in range(nc):
        local = columns[c].at[idx].get(mode="promise_in_bounds").reshape(-1, p + 1, q + 1)
        rows = [jnp.sum(local * dv[l][:, None, :], axis=-1) for l in range(order + 1)]  # noqa: E741
        for (k, l) in kls:
            h[k, l].append(jnp.sum(rows[l] * du[k], axis=-1))
    h = {kl: jnp.stack(h[kl], axis=-1) for kl in kls}
    if nc == 3:
        out = dict(h)
    else:
        a = {kl: h[kl][:, :3] for kl in kls}
        w = {kl: h[kl][:, 3:] for kl in kls}
        out = {(0, 0): a[0, 0] / w[0, 0]}
        s = out[0, 0]
        out[1, 0] = (a[1, 0] - w[1, 0] * s) / w[0, 0]
        out[0, 1] = (a[0, 1] - w[0, 1] * s) / w[0, 0]
        if order >= 2:
            su_, sv_ = out[1, 0], out[0, 1]
            out[2, 0] = (a[2, 0] - 2 * w[1, 0] * su_ - w[2, 0] * s) / w[0, 0]
            out[0, 2] = (a[0, 2] - 2 * w[0, 1] * sv_ - w[0, 2] * s) / w[0, 0]
            out[1, 1] = (a[1, 1] - w[1, 0] * sv_ - w[0, 1] * su_ - w[1, 1] * s) / w[0, 0]
    out[0, 0] = out[0, 0] + origin
    return out


@functools.partial(jax.jit, static_argnames=("newton", "degree_u", "degree_v"))
def _iterate(geom, domain, x, state, iterations: int, angle, newton: bool, degree_u: int, degree_v: int):
    """Up to ``iterations`` iterations on a batch of lanes; ``state`` in, ``state`` out.

    Compiled once per shape class (degrees, rationality, padded sizes).
    """
    u0, u1, v0, v1 = domain[0], domain[1], domain[2], domain[3]
    domain = ((u0, u1), (v0, v1))
    size = 1.0 + jnp.sqrt(_dot(x, x))
    eps = 1e-14 * size
    noise = 4e-16 * size  # rounding of |S - x|^2 is about noise * |S - x|
    order = 2 if newton else 1

    def body(state):
        it, u, v, d2, du, dv, alpha, done, exact = state
        # trial point: the accepted point plus a fraction of its step
        ut = jnp.clip(u + alpha * du, u0, u1)
        vt = jnp.clip(v + alpha * dv, v0, v1)
        d = _derivatives(geom, ut, vt, degree_u, degree_v, order)
        s, su, sv = d[0, 0], d[1, 0], d[0, 1]
        second = (d[2, 0], d[1, 1], d[0, 2]) if newton else None
        r = s - x
        d2t = _dot(r, r)
        accept = (d2t <= d2 + noise * jnp.sqrt(jnp.where(jnp.isfinite(d2), d2, 0.0))) & ~done
        ndu, ndv, move, tangential = _step(su, sv, r, ut, vt, domain, second)
        stalled = accept & jnp.isfinite(d2) & (d2 - d2t <= 1e-15 * d2)
        u = jnp.where(accept, ut, u)
        v = jnp.where(accept, vt, v)
        du = jnp.where(accept, ndu, du)
        dv = jnp.where(accept, ndv, dv)
        alpha = jnp.where(accept, 1.0, jnp.where(done, alpha, 0.5 * alpha))
        close = accept & ((move <= eps) | (tangential <= angle * angle * d2t))
        # a last step this small (quadratic convergence: its own error is ~1e-16 of the size) is
        # taken without evaluating the surface again; the residual from the linear model
        last = accept & ~close & (move <= 1e-8 * size)
        if newton:
            last = jnp.zeros_like(last)
        ul = jnp.clip(ut + ndu, u0, u1)
        vl = jnp.clip(vt + ndv, v0, v1)
        rl = r + su * (ul - ut)[:, None] + sv * (vl - vt)[:, None]
        u = jnp.where(last, ul, u)
        v = jnp.where(last, vl, v)
        close = close | last
        exact = exact | close
        done = done | close | stalled | (alpha < 1e-3)
        d2 = jnp.where(last, _dot(rl, rl), jnp.where(accept, d2t, d2))
        return it + 1, u, v, d2, du, dv, alpha, done, exact

    def cond(state):
        return (state[0] < iterations) & ~jnp.all(state[-2])

    out = lax.while_loop(cond, body, (0,) + tuple(state))
    return out[1:]


def invert_points(surface: NurbsSurface | Geometry, x: np.ndarray, u: np.ndarray, v: np.ndarray,
                  max_iterations: int = 30, angle: float = 1e-8, newton: bool = False, progress=None):
    """Feet ``(u, v)`` and distances of points ``x`` ``(M, 3)`` on a surface, from starts ``(u, v)``.

    A point is converged when the next step would move its foot by less than
    1e-14 of its coordinates, or when the residual is normal to the surface
    within ``angle`` (radians; the foot of a point at distance d is then
    within about ``angle * d`` of the exact one).

    The points stream through a fixed batch of 2**14 lanes: a few
    iterations at a time, after which converged lanes are retired and
    refilled, so a few slow points do not hold the whole batch.
    ``surface`` is a `NurbsSurface` or its `Geometry` (padded arrays): the
    kernel is compiled once per shape class (degrees, rationality, padded
    sizes), not per surface, and its cost per point does not depend
    on the number of control points (a binary search finds the knot span,
    then the p + 1 by q + 1 local poles are gathered).  ``newton=True`` uses second derivatives (exact Hessian
    where positive definite): quadratic convergence also far from the
    surface, at about twice the compile time.  Returns numpy arrays
    ``(u, v, distance, converged)``, converged meaning one of the two
    criteria above was met (not a stall or the iteration limit).
    """
    geom = surface if isinstance(surface, Geometry) else geometry(surface)
    x = np.asarray(x, dtype=np.float64)
    m = x.shape[0]
    out_u, out_v, out_d = np.empty(m), np.empty(m), np.empty(m)
    out_ok = np.zeros(m, bool)
    if m == 0:
        return out_u, out_v, out_d, out_ok
    c = _CHUNK  # lanes: fixed, part of the shape class
    arrays = tuple(jnp.asarray(a) for a in (geom.columns, geom.knots_u, geom.knots_v, geom.counts,
                                            geom.origin))
    domain = jnp.asarray(geom.domain)
    lane = np.full(c, -1)  # which point each lane holds (-1: none)
    used = np.zeros(c, int)  # iterations spent on it
    xs = np.repeat(x[:1], c, axis=0)
    st = [np.full(c, u[0]), np.full(c, v[0]), np.full(c, np.inf), np.zeros(c), np.zeros(c),
          np.ones(c), np.ones(c, bool), np.zeros(c, bool)]
    angle = jnp.asarray(angle, dtype=jnp.float64)
    # a few iterations between refills; all of them at once when every point has a lane
    block = jnp.asarray(max_iterations if m <= c else _BLOCK, dtype=jnp.int32)
    nxt = 0
    while True:
        free = np.flatnonzero(lane < 0)
        k = min(free.size, m - nxt)
        if k:
            f = free[:k]
            lane[f] = np.arange(nxt, nxt + k)
            used[f] = 0
            xs[f] = x[nxt:nxt + k]
            st[0][f], st[1][f] = u[nxt:nxt + k], v[nxt:nxt + k]
            st[2][f], st[3][f], st[4][f], st[5][f], st[6][f], st[7][f] = np.inf, 0.0, 0.0, 1.0, False, False
            nxt += k
        if not np.any(lane >= 0):
            break
        st[6][lane < 0] = True
        res = _iterate(arrays, domain, jnp.asarray(xs), tuple(jnp.asarray(a) for a in st), block, angle,
                       bool(newton), geom.degree_u, geom.degree_v)
        st = [np.array(a) for a in jax.device_get(res)]
        used[lane >= 0] += int(block)
        retire = (lane >= 0) & (st[6] | (used >= max_iterations))
        r = np.flatnonzero(retire)
        out_u[lane[r]], out_v[lane[r]] = st[0][r], st[1][r]
        out_d[lane[r]], out_ok[lane[r]] = np.sqrt(st[2][r]), st[7][r]
        lane[r] = -1
        if progress is not None and r.size:
            progress(int(r.size))
    return out_u, out_v, out_d, out_ok
