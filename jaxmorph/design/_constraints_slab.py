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
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.custom_derivatives import SymbolicZero
from jaxtyping import Array, ArrayLike, Float

from ..brep import BRep
from ..nurbs import basis_derivatives
from ._constraints import (
    _basis_ders_np,
    _coedge_breaks,
    _curve_d1,
    _default_breaks,
    _HostCurve,
    _HostSurface,
    _inner_layout,
    _outer_points,
    _segment_nodes,
    _spans,
)
from ._constraints import volume as _closed_volume
from ._constraints_rows import _curve_rows, _from_rows, _rows_np, _rows_shapes

__all__ = ["volume"]

_SAMPLES = 8  # samples per inner span / p-curve interval for the station-crossing search
_ITERATIONS = 12  # root accuracy needed: ~1e-8 of a span (the error is quadratic in it)
_INNER_CROSSINGS = 1  # crossings of each station searched along one inner quadrature line
_OUTER_CROSSINGS = 2  # ... and along one p-curve
_CHUNK_NODES = 32768  # quadrature nodes per block of lines (closed volume)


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


@functools.lru_cache(maxsize=256)
def _span_power_form(knots: tuple[float, ...], degree: int) -> np.ndarray:
    """``(K, p + 1, n)``: on each non-empty span k (``_spans`` order) every basis function as a
    polynomial in the local coordinate y = (u - a_k) / h_k in [0, 1] (a_k the span's start, h_k
    its length): ``N_i(u) = sum_r C[k, r, i] y^r`` (Taylor at the start: exact polynomials)."""
    ia, ib = _spans(knots, degree)
    span, ders = _basis_ders_np(ia, knots, degree, degree)  # (K, p + 1 orders, p + 1) at the starts
    r = np.arange(degree + 1)
    scale = (ib - ia)[:, None] ** r / np.array([math.factorial(int(a)) for a in r])
    out = np.zeros((ia.size, degree + 1, len(knots) - degree - 1))
    for j in range(degree + 1):
        out[np.arange(ia.size), :, span - degree + j] = ders[:, :, j] * scale
    return out


def _line_derivatives(surface, outer: Array, lam: Array, xi: np.ndarray, inner_u: bool):
    """``S, S_u, S_v``, each ``(3, M, K, n)`` (coordinate first), at the inner lines' Gauss nodes.

    Line m runs at the outer parameter ``outer[m]``; on inner span k its nodes are
    ``a_k + lam[m, k] (xi + 1) h_k / 2`` (``lam`` in [0, 1]: the covered part of the span).
    The outer direction is contracted once per line (``Q[m] = sum_j N_j(outer_m) P[:, j]``),
    then each span's basis in power form (`_span_power_form`) gives the line's polynomial
    coefficients per span; scaled by powers of ``lam``, they meet the static powers of the
    nodes' (xi + 1) / 2 in one more product.  Every contraction is a plain matrix product with
    a static or a per-line factor, coordinates leading (contiguous blocks), so the reverse
    pass is made of the same (a gather of control points per node would transpose to a
    scatter-add, many times slower on the CPU; slices of a trailing coordinate axis to pads).
    """
    s = surface
    cp = jnp.moveaxis(s.control_points, -1, 0)  # (c, n_u, n_v)
    if s.weights is not None:
        cp = jnp.concatenate([cp * s.weights, s.weights[None]], axis=0)
    if not inner_u:
        cp = jnp.swapaxes(cp, 1, 2)  # (c, n_inner, n_outer)
    k_in, p_in = (s.knots_u, s.degree_u) if inner_u else (s.knots_v, s.degree_v)
    k_out, p_out = (s.knots_v, s.degree_v) if inner_u else (s.knots_u, s.degree_u)
    ia, ib = _spans(k_in, p_in)
    r_out = basis_derivatives(outer, k_out, p_out, 1)  # (M, 2, n_out)
    form = jnp.asarray(_span_power_form(k_in, p_in))  # (K, p+1, n_in)
    # the line's power-form coefficients per span: along the outer value and its derivative
    c0 = jnp.einsum("kri,cmi->cmkr", form, jnp.einsum("mj,cij->cmi", r_out[:, 0], cp))
    c1 = jnp.einsum("kri,cmi->cmkr", form, jnp.einsum("mj,cij->cmi", r_out[:, 1], cp))
    powers = [jnp.ones_like(lam)]
    for _ in range(p_in):
        powers.append(powers[-1] * lam)
    r = np.arange(p_in + 1)
    lam_r = jnp.stack(powers, axis=-1)  # (M, K, p+1): lam^r
    # d/du on span k: (1 / h_k) sum_r r C_r y^(r - 1), y = lam t
    lam_s = jnp.stack([jnp.zeros_like(lam)] + [a * p for a, p in zip(r[1:], powers)], axis=-1)
    lam_s = lam_s * jnp.asarray(1.0 / (ib - ia))[:, None]
    t = 0.5 * (np.asarray(xi) + 1.0)  # node positions in the covered part, in [0, 1]
    t_r = jnp.asarray(t[:, None] ** r)
    t_s = jnp.asarray(np.concatenate([np.zeros((t.size, 1)), t[:, None] ** r[:-1]], axis=1))
    h0 = jnp.einsum("cmkr,nr->cmkn", c0 * lam_r, t_r)
    h_out = jnp.einsum("cmkr,nr->cmkn", c1 * lam_r, t_r)
    h_in = jnp.einsum("cmkr,nr->cmkn", c0 * lam_s, t_s)
    if s.weights is not None:
        w0, w_in, w_out = h0[3:], h_in[3:], h_out[3:]
        pt = h0[:3] / w0
        h0, h_in, h_out = pt, (h_in[:3] - w_in * pt) / w0, (h_out[:3] - w_out * pt) / w0
    return (h0, h_in, h_out) if inner_u else (h0, h_out, h_in)


def _triple(a, b, c):
    """``a . (b x c)`` of coordinate-first arrays, written out (no stacking)."""
    return (a[0] * (b[1] * c[2] - b[2] * c[1]) + a[1] * (b[2] * c[0] - b[0] * c[2])
            + a[2] * (b[0] * c[1] - b[1] * c[0]))


def _face_lines(surface, loops, breaks):
    """The outer quadrature of a face's flux integral: per line m (a Gauss point of a p-curve)
    its inner end ``a_in``, outer parameter ``a_out`` and weight (Gauss weight times
    d(outer)/dt, signed by the coedge's direction); None for a face without p-curves."""
    inner_u, ia, ib, deg_in, deg_out, xi, wi, c_in, c_out = _inner_layout(surface)
    outer_in, outer_out, w_out = [], [], []
    for loop, lbreaks in zip(loops, breaks):
        for co, cbreaks in zip(loop.coedges, lbreaks):
            pc = co.pcurve
            brk = _coedge_breaks(pc, cbreaks)
            n = _outer_points(deg_in, deg_out, pc.degree, surface.is_rational or pc.is_rational)
            t, w = _segment_nodes(brk, n)
            uv, duv = _curve_d1(pc, t)
            sign = -1.0 if co.reversed else 1.0
            outer_in.append(uv[:, c_in])
            outer_out.append(uv[:, c_out])
            w_out.append(sign * jnp.asarray(w) * duv[:, c_out])
    if not outer_in:
        return None
    return jnp.concatenate(outer_in), jnp.concatenate(outer_out), jnp.concatenate(w_out)


def _lines_flux(surface, lines, origin: Array) -> Array:
    r"""$\sum_m w_m \int_{u_0}^{a_m} (S - o) \cdot (S_u \times S_v)\,du$ over the given lines
    (`_face_lines`; inner along v: minus the same with u and v swapped, Green's theorem)."""
    inner_u, ia, ib, deg_in, deg_out, xi, wi, c_in, c_out = _inner_layout(surface)
    a_in, a_out, wgt = lines
    ia_, ib_ = jnp.asarray(ia), jnp.asarray(ib)
    c = jnp.clip(a_in[:, None], ia_, ib_)  # (M, K)
    half = 0.5 * (c - ia_)
    pos, d_u, d_v = _line_derivatives(surface, a_out, 2.0 * half / (ib_ - ia_), xi, inner_u)
    f = _triple(pos - origin[:, None, None, None], d_u, d_v)  # (M, K, n)
    inner = jnp.sum(f * jnp.asarray(wi) * half[..., None], axis=(1, 2))
    flux = jnp.sum(inner * wgt)
    return flux if inner_u else -flux


def _chunks(surface, lines):
    """The lines in blocks of about `_CHUNK_NODES` quadrature nodes, ``(blocks, size)`` each; the
    last block is padded with copies of the last line at zero weight (contributes exact zeros)."""
    inner_u, ia, ib, deg_in, deg_out, xi, wi, c_in, c_out = _inner_layout(surface)
    m = lines[0].shape[0]
    size = max(1, min(m, _CHUNK_NODES // (ia.size * xi.size)))
    blocks = -(-m // size)
    pad = blocks * size - m
    a_in, a_out, wgt = lines
    padded = (jnp.pad(a_in, (0, pad), mode="edge"), jnp.pad(a_out, (0, pad), mode="edge"),
              jnp.pad(wgt, (0, pad)))
    return tuple(x.reshape(blocks, size) for x in padded), m


def _face_flux(face, breaks, origin: Array) -> Array:
    r"""$\pm\iint_D (S - o) \cdot (S_u \times S_v)\,du\,dv$ over the trimmed domain (the closed
    volume's nodes of `jaxmorph.design._constraints`, surface values by `_line_derivatives`),
    minus for a reversed face.  A scan over blocks of lines: XLA:CPU allocates one temporary
    buffer per call, and past glibc's 32 MB mmap threshold every call page-faulted it afresh
    (the two refined caps of the demo wing in one program: 49 MB, 3-5x slower)."""
    lines = _face_lines(face.surface, face.loops, breaks)
    if lines is None:
        return jnp.zeros(())
    chunks, _ = _chunks(face.surface, lines)
    total, _ = lax.scan(lambda acc, ch: (acc + _lines_flux(face.surface, ch, origin), None), jnp.zeros(()),
                        chunks)
    return -total if face.reversed else total


def _closed_volume_fast(brep: BRep, breaks, origin) -> Array:
    """The closed volume by the tensor-product evaluator (`_face_flux`), derivatives by
    `_closed_dual`'s rule."""
    return _closed_dual(breaks, brep, origin)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _closed_dual(breaks, brep: BRep, origin: Array) -> Array:
    total = jnp.zeros(())
    for face, fbreaks in zip(brep.faces, breaks):
        total = total + _face_flux(face, fbreaks, origin)
    return total / 3.0


def _live(tree, tangent):
    """``(leaves, treedef, tangents, live)``: a pytree's leaves, their tangents and the indices of
    the perturbed ones (not symbolic zeros)."""
    flat, treedef = jax.tree_util.tree_flatten(tree)
    flat_t = jax.tree_util.tree_leaves(tangent, is_leaf=lambda t: isinstance(t, SymbolicZero))
    return flat, treedef, flat_t, [i for i, t in enumerate(flat_t) if not isinstance(t, SymbolicZero)]


def _rebuild(flat, treedef, live, xs):
    leaves = list(flat)
    for i, x in zip(live, xs):
        leaves[i] = x
    return jax.tree_util.tree_unflatten(treedef, leaves)


def _face_gradient(face, t_face, fbreaks, origin, t_origin):
    """A face's flux and its tangent for ``t_face`` and ``t_origin`` (None: not perturbed), from
    the flux's gradient with respect to the perturbed leaves, one block of lines at a time."""
    origin_live = t_origin is not None
    s_flat, s_def, s_t, s_live = _live(face.surface, t_face.surface)
    l_flat, l_def, l_t, l_live = _live(face.loops, t_face.loops)
    surface = face.surface
    if l_live:  # the p-curves move (re-trimming): the lines' parameters carry derivatives too
        lines, pull_lines = jax.vjp(
            lambda xs: _face_lines(surface, _rebuild(l_flat, l_def, l_live, xs), fbreaks),
            [l_flat[i] for i in l_live])
    else:
        lines = _face_lines(surface, face.loops, fbreaks)
    if lines is None:
        return jnp.zeros(()), None
    chunks, m = _chunks(surface, lines)
    sign = -1.0 if face.reversed else 1.0
    xs = [s_flat[i] for i in s_live]

    def flux(wrt, ch):
        sx, o, ch_live = wrt
        surf = _rebuild(s_flat, s_def, s_live, sx)
        return sign * _lines_flux(surf, ch if ch_live is None else ch_live, origin if o is None else o)

    def block(acc, ch):
        wrt = (xs, origin if origin_live else None, ch if l_live else None)
        value, g = jax.value_and_grad(flux)(wrt, ch)
        return (acc[0] + value, jax.tree_util.tree_map(jnp.add, acc[1], g[:2])), g[2]

    zero = (xs, origin if origin_live else None)
    init = (jnp.zeros(()), jax.tree_util.tree_map(jnp.zeros_like, zero))
    (value, (g_s, g_o)), g_lines = lax.scan(block, init, chunks)
    tangent = sum((jnp.vdot(g, s_t[i]) for g, i in zip(g_s, s_live)), jnp.zeros(()))
    if origin_live:
        tangent = tangent + jnp.vdot(g_o, t_origin)
    if l_live:
        g_l = pull_lines(tuple(g.reshape(-1)[:m] for g in g_lines))[0]
        tangent = tangent + sum(jnp.vdot(g, l_t[i]) for g, i in zip(g_l, l_live))
    return value, tangent


def _closed_dual_jvp(breaks, primals, tangents):
    r"""The volume and its tangent $\sum_f \langle \nabla V_f, \dot x_f \rangle$.

    Each face's gradient $\nabla V_f$ with respect to its perturbed leaves (the control
    points; the p-curves too after re-trimming; symbolic zeros tell which) is
    ``jax.value_and_grad`` of the same face flux, run with the primal: the tangent is then
    one inner product per face.  Linearized (reverse mode), the forward pass keeps only those
    gradients, the size of the control points, and the backward pass is a scaling; pushed
    forward over many tangents (``jacfwd``) the gradients are computed once.  The derivative
    is plain autodiff's of the computed quadrature, exact (no shape-derivative identity).
    """
    brep, origin = primals
    t_brep, t_origin = tangents
    t_origin = None if isinstance(t_origin, SymbolicZero) else t_origin
    total, tangent = jnp.zeros(()), jnp.zeros(())
    for face, t_face, fbreaks in zip(brep.faces, t_brep.faces, breaks):
        value, dv = _face_gradient(face, t_face, fbreaks, origin, t_origin)
        total = total + value
        if dv is not None:
            tangent = tangent + dv
    return total / 3.0, tangent / 3.0


_closed_dual.defjvp(_closed_dual_jvp, symbolic_zeros=True)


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
