r"""The volume of a closed B-Rep between spanwise stations (planes normal to an axis).

For stations $c_0 < c_1 < \dots < c_J$ along a unit axis a, the volume of the
solid between the planes $a \cdot x = c_k$ and $a \cdot x = c_{k+1}$ follows
from the divergence theorem with the field
$F(x) = \bigl(\mathrm{clip}(a \cdot x, c_k, c_{k+1}) - c_k\bigr)\,a$, whose
divergence is 1 inside the slab and 0 outside:

$$V_k = \sum_f \pm \iint_{D_f} \bigl(\mathrm{clip}(a \cdot S, c_k, c_{k+1}) - c_k\bigr)\,
a \cdot (S_u \times S_v)\,du\,dv .$$

No section curve is needed: the divergence theorem is applied to the whole
solid, with a field whose divergence vanishes outside the slab, so only the
model's own faces are integrated.  Each face
integral runs over its trimmed parametric domain $D_f$ by Green's theorem,
as `jaxmorph.design.volume` does: Gauss-Legendre along every p-curve (outer)
and along the surface's knot spans (inner).

The integrand is continuous but has a kink where $a \cdot S = c_k$, so each
inner line and each p-curve interval is split where it crosses a station
(host-side root finding on the current model, used with ``stop_gradient``).
The integrand is continuous across those points, so moving them does not
change the integral to first order: the derivatives are exact without
differentiating the roots.  On each piece the inner integrand is a
polynomial (non-rational faces), so the quadrature is exact there.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from ..brep import BRep
from ..nurbs import basis_derivatives
from ._constraints import (
    _basis_ders_np,
    _coedge_breaks,
    _curve_d1,
    _default_breaks,
    _dot,
    _HostCurve,
    _HostSurface,
    _inner_layout,
    _outer_points,
    _segment_nodes,
)
from ._constraints import volume as _closed_volume
from ._constraints_rows import _curve_rows, _from_rows, _rows_np, _rows_shapes

__all__ = ["volume"]

_SAMPLES = 8  # samples per inner span / p-curve interval for the station-crossing search
_ITERATIONS = 12  # root accuracy needed: ~1e-8 of a span (the error is quadratic in it)
_INNER_CROSSINGS = 1  # crossings of each station searched along one inner quadrature line
_OUTER_CROSSINGS = 2  # ... and along one p-curve


def _axis(axis) -> np.ndarray:
    if isinstance(axis, str):
        if axis not in ("x", "y", "z"):
            raise ValueError(f"axis must be 'x', 'y', 'z' or a 3-vector, got {axis!r}")
        return np.eye(3)[("x", "y", "z").index(axis)]
    a = np.asarray(axis, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.linalg.norm(a) > 0:
        raise ValueError(f"axis must be 'x', 'y', 'z' or a non-zero 3-vector, got {axis!r}")
    return a / np.linalg.norm(a)


def _check_closed(brep: BRep) -> None:
    open_shells = [i for i, sh in enumerate(brep.shells) if not sh.closed]
    if brep.free_faces or not brep.shells or open_shells:
        raise ValueError("brep is not closed (open shells or free faces); a volume needs a solid")


def _stations(stations) -> np.ndarray:
    c = np.asarray(stations, dtype=np.float64)
    if c.ndim != 1 or c.size < 2 or not np.all(np.isfinite(c)) or not np.all(np.diff(c) > 0):
        raise ValueError(f"stations must be at least two increasing finite numbers, got {stations!r}")
    return c


def _roots_1d(fn, breaks: np.ndarray, stations: np.ndarray, per_station: int) -> np.ndarray:
    """Station crossings along N lines: ``breaks`` (N, B) the static pieces of each line,
    ``fn(t)`` the station coordinate at parameters t (N, S).  Returns ``(N, J * per_station)``:
    the first ``per_station`` crossings of each station, the line's end where there are fewer."""
    f = np.linspace(0.0, 1.0, _SAMPLES + 1)[:-1]
    lo, hi = breaks[:, :-1], breaks[:, 1:]
    t = np.concatenate([(lo[..., None] + (hi - lo)[..., None] * f).reshape(breaks.shape[0], -1),
                        breaks[:, -1:]], axis=1)  # (N, S)
    h = fn(t)[:, None, :] - stations[None, :, None]  # (N, J, S)
    s = np.sign(h)
    change = (s[..., :-1] * s[..., 1:] < 0) | ((s[..., :-1] == 0) & (s[..., 1:] != 0))
    n, j = h.shape[:2]
    tol = 1e-13 * max(1.0, float(np.abs(stations).max()), float(np.ptp(h)))
    end = np.broadcast_to(breaks[:, -1:, None], (n, j, 1))
    out = []
    for _ in range(per_station):
        found = change.any(axis=-1)
        if not found.any():
            out.append(np.broadcast_to(end[..., 0], (n, j)))
            continue
        i = np.argmax(change, axis=-1)
        change[np.arange(n)[:, None], np.arange(j)[None, :], i] = False
        tt = np.broadcast_to(t[:, None, :], h.shape)
        a = np.take_along_axis(tt, i[..., None], -1)[..., 0]
        b = np.take_along_axis(tt, (i + 1)[..., None], -1)[..., 0]
        fa = np.take_along_axis(h, i[..., None], -1)[..., 0]
        fb = np.take_along_axis(h, (i + 1)[..., None], -1)[..., 0]
        for _ in range(_ITERATIONS):  # Illinois (regula falsi): superlinear, keeps the bracket
            den = np.where(fb != fa, fb - fa, 1.0)
            m = np.clip(b - fb * (b - a) / den, np.minimum(a, b), np.maximum(a, b))
            fm = fn(m) - stations[None, :]
            same = np.sign(fm) == np.sign(fb)
            a, fa = np.where(same, a, b), np.where(same, 0.5 * fa, fb)
            b, fb = m, fm
            if np.all(np.abs(fm)[found] <= tol):
                break
        out.append(np.where(found, b, end[..., 0]))
    return np.concatenate(out, axis=1)


def _face_slabs(face, breaks, axis: np.ndarray, stations: np.ndarray) -> Array:
    r"""$\iint_D (\mathrm{clip}(a \cdot S, c_k, c_{k+1}) - c_k)\, a \cdot (S_u \times S_v)$ per slab k.

    One host callback finds every station crossing and quadrature node of the face and
    returns the basis rows there; JAX then gathers and sums control points (see
    `_constraints_rows`).  The inner nodes move with the p-curves (their end points): the
    surface there is shifted to first order from the host's nodes.
    """
    s = face.surface
    inner_u, ia, ib, deg_in, deg_out, xi, wi, c_in, c_out = _inner_layout(s)
    line = np.append(ia, ib[-1])  # the static pieces of every inner line
    coedges, static = [], []
    for loop, lbreaks in zip(face.loops, breaks):
        for co, cbreaks in zip(loop.coedges, lbreaks):
            pc = co.pcurve
            brk = _coedge_breaks(pc, cbreaks)
            n = _outer_points(deg_in, deg_out, pc.degree, s.is_rational or pc.is_rational)
            coedges.append(co)
            static.append((brk, n, (brk.size - 1 + stations.size * _OUTER_CROSSINGS) * n))
    if not coedges:
        return jnp.zeros(stations.size - 1)
    m = sum(size for _, _, size in static)
    pieces = line.size - 1 + stations.size * _INNER_CROSSINGS
    n_in = xi.size

    def host(args):
        (cp, cw), curves = args
        surface = _HostSurface(s, cp, cw)

        def coordinate(u, v):
            return (surface.points(np.ravel(u), np.ravel(v)) @ axis).reshape(np.shape(u))

        out, uv_all = [], []
        for co, (brk, n, _), (pp, pw) in zip(coedges, static, curves):
            curve = _HostCurve(co.pcurve, pp, pw)

            def fn(t, curve=curve):
                uv = curve.ders(np.ravel(t), 0)[:, 0]
                return coordinate(uv[:, 0], uv[:, 1]).reshape(np.shape(t))
            roots = _roots_1d(fn, brk[None], stations, _OUTER_CROSSINGS)[0]
            t, wt = _segment_nodes(np.sort(np.concatenate([brk, roots])), n)
            span, ders = _basis_ders_np(t, co.pcurve.knots, co.pcurve.degree, 1)
            idx = (span[:, None] - co.pcurve.degree + np.arange(co.pcurve.degree + 1)).astype(np.int32)
            out += [idx, ders[:, 0], ders[:, 1], wt]
            uv_all.append(curve.ders(t, 0)[:, 0])
        uv = np.concatenate(uv_all)
        a_in, a_out = uv[:, c_in], uv[:, c_out]

        def fn(t):
            o = np.broadcast_to(a_out[:, None], t.shape)
            return coordinate(t, o) if inner_u else coordinate(o, t)
        roots = _roots_1d(fn, np.broadcast_to(line, (m, line.size)), stations, _INNER_CROSSINGS)
        x_in = _inner_nodes(np, line, roots, a_in, xi)[0]
        x_out = np.broadcast_to(a_out[:, None, None], x_in.shape)
        uu, vv = (x_in, x_out) if inner_u else (x_out, x_in)
        rows = _rows_np(s, uu.ravel(), vv.ravel(), 2)
        return tuple(out) + (roots, x_in, x_out) + rows

    shapes = []
    for co, (_, _, size) in zip(coedges, static):
        p1 = co.pcurve.degree + 1
        shapes += [jax.ShapeDtypeStruct((size, p1), jnp.int32), jax.ShapeDtypeStruct((size, p1), jnp.float64),
                   jax.ShapeDtypeStruct((size, p1), jnp.float64), jax.ShapeDtypeStruct((size,), jnp.float64)]
    grid = jax.ShapeDtypeStruct((m, pieces, n_in), jnp.float64)
    shapes += [jax.ShapeDtypeStruct((m, stations.size * _INNER_CROSSINGS), jnp.float64), grid, grid]
    shapes += list(_rows_shapes(s, m * pieces * n_in, 2))
    args = lax.stop_gradient(((s.control_points, s.weights),
                              tuple((co.pcurve.control_points, co.pcurve.weights) for co in coedges)))
    res = lax.stop_gradient(jax.pure_callback(host, tuple(shapes), args, vmap_method="sequential"))
    outer_in, outer_out, w_out = [], [], []
    for k, co in enumerate(coedges):
        idx, n0, n1, wt = res[4 * k:4 * k + 4]
        uv, duv = _curve_rows(co.pcurve, idx, n0, n1)
        sign = -1.0 if co.reversed else 1.0
        outer_in.append(uv[:, c_in])
        outer_out.append(uv[:, c_out])
        w_out.append(sign * wt * duv[:, c_out])
    roots, x_host, x_out_host = res[4 * len(coedges):4 * len(coedges) + 3]
    a_in = jnp.concatenate(outer_in)
    a_out = jnp.concatenate(outer_out)
    wgt = jnp.concatenate(w_out)
    x_in, half = _inner_nodes(jnp, line, roots, a_in, xi)
    d = _from_rows(s, res[4 * len(coedges) + 3:], 2).reshape(m, pieces, n_in, 3, 3, 3)
    # the surface at the traced nodes, to first order from the host's (the offsets are zero)
    d_in, d_out = x_in - x_host, a_out[:, None, None] - x_out_host
    du, dv = (d_in, d_out) if inner_u else (d_out, d_in)
    du, dv = du[..., None], dv[..., None]
    pos = d[..., 0, 0, :] + d[..., 1, 0, :] * du + d[..., 0, 1, :] * dv
    d_u = d[..., 1, 0, :] + d[..., 2, 0, :] * du + d[..., 1, 1, :] * dv
    d_v = d[..., 0, 1, :] + d[..., 1, 1, :] * du + d[..., 0, 2, :] * dv
    a_vec = jnp.asarray(axis)
    st = jnp.asarray(stations)
    h = pos @ a_vec
    flux_density = jnp.cross(d_u, d_v) @ a_vec
    weights = half[..., None] * jnp.asarray(wi)  # (M, K + J, n)
    field = jnp.clip(h[..., None], st[:-1], st[1:]) - st[:-1]  # (..., J - 1 slabs)
    inner = jnp.einsum("mqnj,mqn->mj", field, flux_density * weights)
    flux = jnp.einsum("mj,m->j", inner, wgt)
    return flux if inner_u else -flux


def _inner_nodes(xp, line: np.ndarray, roots, a_in, xi: np.ndarray):
    """Gauss nodes ``(M, K + J, n)`` and half-lengths ``(M, K + J)`` of the inner integrals from
    ``line[0]`` to ``a_in``, split at the knots and the station crossings (NumPy or JAX: ``xp``)."""
    m = a_in.shape[0]
    c = xp.clip(a_in, line[0], line[-1])[:, None]
    pts = xp.concatenate([xp.broadcast_to(xp.asarray(line), (m, line.size)), roots], axis=1)
    pts = xp.sort(xp.clip(pts, line[0], c), axis=1)
    half = 0.5 * (pts[:, 1:] - pts[:, :-1])
    return pts[:, :-1, None] + half[..., None] * (xp.asarray(xi) + 1.0), half


def _line_derivatives(surface, outer: Array, inner: Array, inner_u: bool) -> tuple[Array, Array, Array]:
    """``S, S_u, S_v`` at the points (inner[m, ...], outer[m]) (inner along u when ``inner_u``).

    Tensor-product contractions with dense basis rows: first the outer
    direction once per line (``Q[m] = sum_j N_j(outer_m) P[:, j]``), then the
    inner basis at each node.  Every step is a dense product, so the reverse
    pass is one too (a gather of control points per node would transpose to
    a scatter-add, many times slower on the CPU).
    """
    s = surface
    cp = s.control_points
    if s.weights is not None:
        cp = jnp.concatenate([cp * s.weights[..., None], s.weights[..., None]], axis=-1)
    if not inner_u:
        cp = jnp.swapaxes(cp, 0, 1)  # (n_inner, n_outer, c)
    k_in, p_in = (s.knots_u, s.degree_u) if inner_u else (s.knots_v, s.degree_v)
    k_out, p_out = (s.knots_v, s.degree_v) if inner_u else (s.knots_u, s.degree_u)
    r_out = basis_derivatives(outer, k_out, p_out, 1)  # (M, 2, n_out)
    q = jnp.einsum("mdj,ijc->mdic", r_out, cp)  # (M, 2, n_in, c)
    r_in = basis_derivatives(inner, k_in, p_in, 1)  # (M, ..., 2, n_in)
    extra = inner.ndim - 1
    q = q.reshape(q.shape[:1] + (1,) * extra + q.shape[1:])
    h = jnp.einsum("m...ei,m...dic->m...edc", r_in, q)  # [..., d_inner, d_outer, c]
    h0, h_in, h_out = h[..., 0, 0, :], h[..., 1, 0, :], h[..., 0, 1, :]
    if s.weights is not None:
        w0, w_in, w_out = h0[..., 3:], h_in[..., 3:], h_out[..., 3:]
        pt = h0[..., :3] / w0
        h0, h_in, h_out = pt, (h_in[..., :3] - w_in * pt) / w0, (h_out[..., :3] - w_out * pt) / w0
    return (h0, h_in, h_out) if inner_u else (h0, h_out, h_in)


def _face_flux(face, breaks, origin: Array) -> Array:
    r"""$\iint_D (S - o) \cdot (S_u \times S_v)\,du\,dv$ over the trimmed domain (as the closed
    volume of `jaxmorph.design._constraints`, same nodes; surface values by `_line_derivatives`)."""
    s = face.surface
    inner_u, ia, ib, deg_in, deg_out, xi, wi, c_in, c_out = _inner_layout(s)
    outer_in, outer_out, w_out = [], [], []
    for loop, lbreaks in zip(face.loops, breaks):
        for co, cbreaks in zip(loop.coedges, lbreaks):
            pc = co.pcurve
            brk = _coedge_breaks(pc, cbreaks)
            n = _outer_points(deg_in, deg_out, pc.degree, s.is_rational or pc.is_rational)
            t, w = _segment_nodes(brk, n)
            uv, duv = _curve_d1(pc, t)
            sign = -1.0 if co.reversed else 1.0
            outer_in.append(uv[:, c_in])
            outer_out.append(uv[:, c_out])
            w_out.append(sign * jnp.asarray(w) * duv[:, c_out])
    if not outer_in:
        return jnp.zeros(())
    a_in, a_out, wgt = jnp.concatenate(outer_in), jnp.concatenate(outer_out), jnp.concatenate(w_out)
    ia_, ib_ = jnp.asarray(ia), jnp.asarray(ib)
    c = jnp.clip(a_in[:, None], ia_, ib_)  # (M, K)
    half = 0.5 * (c - ia_)
    x_in = ia_[:, None] + half[..., None] * (jnp.asarray(xi) + 1.0)  # (M, K, n)
    pos, d_u, d_v = _line_derivatives(s, a_out, x_in, inner_u)
    f = _dot(pos - origin, jnp.cross(d_u, d_v))
    inner = jnp.sum(f * jnp.asarray(wi) * half[..., None], axis=(1, 2))
    flux = jnp.sum(inner * wgt)
    return flux if inner_u else -flux


def _closed_volume_fast(brep: BRep, breaks, origin) -> Array:
    """The closed volume: values by the gather evaluator (`jaxmorph.design._constraints`, fast
    forward), derivatives by the dense tensor-product one (`_line_derivatives`, fast reverse)."""
    return _closed_dual(breaks, brep, origin)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _closed_dual(breaks, brep: BRep, origin: Array) -> Array:
    return _closed_volume(brep, breaks=breaks, origin=origin, check_closed=False)


@_closed_dual.defjvp
def _closed_dual_jvp(breaks, primals, tangents):
    # value and tangent from the dense evaluator (the same volume up to rounding): linearizing
    # then runs one forward pass, not two
    return jax.jvp(lambda b, o: _closed_volume_dense(b, breaks, o), primals, tangents)


def _closed_volume_dense(brep: BRep, breaks, origin) -> Array:
    total = jnp.zeros(())
    for face, fbreaks in zip(brep.faces, breaks):
        flux = _face_flux(face, fbreaks, origin)
        total = total + (-flux if face.reversed else flux)
    return total / 3.0


def volume(
    brep: BRep,
    *,
    stations: ArrayLike | None = None,
    axis="y",
    breaks=None,
    origin: ArrayLike | None = None,
    subdivide: int = 1,
    check_closed: bool = True,
) -> Float[Array, "..."]:
    r"""Volume enclosed by a closed B-Rep, or its volumes between spanwise stations.

    Without ``stations``: the enclosed volume,
    $V = \frac13 \sum_f \pm \iint_{D_f} (S - o) \cdot (S_u \times S_v)\,du\,dv$
    (the closed-volume quadrature of `jaxmorph.design._constraints`, exact for
    polynomial faces given ``breaks``; ``origin`` and ``subdivide`` apply to
    it only).  With ``stations`` $c_0 < \dots < c_J$: the J volumes of the
    solid between consecutive planes $a \cdot x = c_k$,

    $$V_k = \sum_f \pm \iint_{D_f} \bigl(\mathrm{clip}(a \cdot S, c_k, c_{k+1}) - c_k\bigr)\,
    a \cdot (S_u \times S_v)\,du\,dv,$$

    the flux of a field whose divergence is the indicator of the slab (see
    the module notes).

    Args:
        brep: a closed B-Rep (the morphed model).
        stations: increasing positions along ``axis`` (model units).
        axis: ``"x"``, ``"y"``, ``"z"`` or a direction (normalised): the
            spanwise direction.
        breaks: `volume_breakpoints` of the reference (needed for exact
            quadrature when the p-curves are traced, e.g. after re-trimming).
        origin, subdivide: for the closed volume (no ``stations``).
        check_closed: raise when the model has open shells or free faces.

    Returns:
        A scalar without ``stations``; else the ``(J,)`` slab volumes.
        Their sum is the volume between the first and the last station.

    Notes:
        Every inner quadrature line and every p-curve interval is split at
        the first crossing of each station found on it (NumPy on the host,
        ``jax.pure_callback``); a line crossing one station twice within one
        knot span is integrated across the second kink without a split
        (less accurate, still differentiable).  The result is exact up to
        rounding for polynomial faces otherwise.
    """
    if stations is None:
        if subdivide != 1 or not isinstance(brep, BRep) or breaks is None or len(breaks) != len(brep.faces):
            return _closed_volume(brep, breaks=breaks, origin=origin, subdivide=subdivide,
                                  check_closed=check_closed)
        o = jnp.zeros(3) if origin is None else jnp.asarray(origin, dtype=jnp.float64)
        if o.shape != (3,):
            raise ValueError(f"origin must have shape (3,), got {o.shape}")
        if check_closed:
            _check_closed(brep)
        return _closed_volume_fast(brep, breaks, o)
    if not isinstance(brep, BRep):
        raise ValueError(f"brep must be a BRep, got {type(brep).__name__}")
    c = _stations(stations)
    a = _axis(axis)
    if origin is not None or subdivide != 1:
        raise ValueError("origin and subdivide apply to the closed volume only (no stations)")
    if check_closed:
        _check_closed(brep)
    if breaks is None:
        breaks = _default_breaks(brep)
    if len(breaks) != len(brep.faces):
        raise ValueError("breaks do not match the faces of brep")
    total = jnp.zeros(c.size - 1)
    for face, fbreaks in zip(brep.faces, breaks):
        flux = _face_slabs(face, fbreaks, a, c)
        total = total + (-flux if face.reversed else flux)
    return total
