r"""Wing-section constraints at spanwise stations: `le_te` and `le_radius`.

A station is the plane $a \cdot x = c$ (a: the unit spanwise axis).  Its
section of the wing has

* a leading-edge point: the section's point of smallest chordwise
  coordinate $e_c \cdot x$.  There the section's tangent is the thickness
  direction $e_t = e_c \times a$ (made orthogonal to a), so the surface
  normal $N = S_u \times S_v$ is orthogonal to it; the point solves, on one
  face,
  $$g(u, v) = \bigl(a \cdot S - c,\; e_t \cdot N / |N_0|\bigr) = 0;$$
* a trailing-edge point: where given B-Rep edges (the sharp trailing edge, or
  the two edges of a blunt one, then their midpoint) cross the plane: on the
  edge's p-curve $C(t)$ of one of its faces, $a \cdot S(C(t)) = c$.

Both are found once on the reference (a sample of the faces, then Newton),
again on a morphed model by Newton from the reference parameters (NumPy on
the host), and differentiated by one final Newton step from a
``stop_gradient`` start (implicit function theorem), as `thickness_3d` does.

The leading-edge radius is $1/\kappa$ of the section curve at its
leading-edge point.  Along the section the parameter direction is
$(\dot u, \dot v) = (a \cdot S_v, -a \cdot S_u)$ (it keeps $a \cdot S$
fixed), the normal curvature $\kappa_n = \mathrm{II}(\dot u, \dot v) /
\mathrm{I}(\dot u, \dot v)$, and by Meusnier's theorem the section's own
curvature is $\kappa = |\kappa_n| / |\hat N \cdot n_c|$ with
$n_c = a \times \hat T$ the section's in-plane normal.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from ..brep import BRep
from ._constraints import _basis_ders_np, _HostCurve, _HostSurface, _spans
from ._constraints_rows import _curve_rows, _from_rows, _rows_np, _rows_shapes
from ._constraints_slab import _axis, _roots_1d

__all__ = ["LeRadius", "LeTe", "LeadingEdge", "le_radius", "le_te"]


def _grid(knots, degree: int, per_span: int) -> np.ndarray:
    a, b = _spans(knots, degree)
    return np.append((a[:, None] + (b - a)[:, None] * np.linspace(0, 1, per_span + 1)[:-1]).ravel(), b[-1])


def _le_residual_np(host: _HostSurface, uv: np.ndarray, a, e_t, c: np.ndarray, scale: np.ndarray):
    d = host.ders(uv[:, 0], uv[:, 1], 2)
    su, sv, suu, suv, svv = d[:, 1, 0], d[:, 0, 1], d[:, 2, 0], d[:, 1, 1], d[:, 0, 2]
    g = np.stack([d[:, 0, 0] @ a - c, np.cross(su, sv) @ e_t / scale], axis=1)
    jac = np.stack([np.stack([su @ a, sv @ a], axis=1),
                    np.stack([(np.cross(suu, sv) + np.cross(su, suv)) @ e_t / scale,
                              (np.cross(suv, sv) + np.cross(su, svv)) @ e_t / scale], axis=1)], axis=1)
    return g, jac


def _le_newton_np(host: _HostSurface, uv, a, e_t, c, scale, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    (u0, u1), (v0, v1) = host.domain
    uv = np.array(uv, dtype=np.float64)
    for _ in range(iterations):
        g, jac = _le_residual_np(host, uv, a, e_t, c, scale)
        det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
        det = np.where(np.abs(det) > 1e-300, det, 1e-300)
        step = np.stack([jac[:, 1, 1] * g[:, 0] - jac[:, 0, 1] * g[:, 1],
                         jac[:, 0, 0] * g[:, 1] - jac[:, 1, 0] * g[:, 0]], axis=1) / det[:, None]
        uv = uv - step
        uv[:, 0] = np.clip(uv[:, 0], u0, u1)
        uv[:, 1] = np.clip(uv[:, 1], v0, v1)
        if np.abs(step).max(initial=0.0) < 1e-15 * max(u1 - u0, v1 - v0):
            break
    g, _ = _le_residual_np(host, uv, a, e_t, c, scale)
    return uv, np.abs(g).max(axis=1)


def _unit(name: str, value) -> np.ndarray:
    try:
        return _axis(value)
    except ValueError:
        raise ValueError(f"{name} must be 'x', 'y', 'z' or a non-zero 3-vector, got {value!r}") from None


class LeadingEdge:
    """Leading- and trailing-edge points of wing sections at spanwise stations (see `le_te`, `le_radius`).

    Attributes:
        stations: ``(n,)`` the stations along ``axis``.
        axis, chord, thickness_direction: the unit spanwise, chordwise and thickness directions.
        leading: per station ``(face, u, v)`` of the leading-edge point on the reference.
        trailing: per station and trailing edge ``(face, loop, coedge, t)`` on the reference.
    """

    def __init__(self, reference: BRep, stations: ArrayLike, *, axis="y", chord="x",
                 faces: Sequence[int] | None = None, trailing_edges: Sequence[int] = (),
                 samples: int = 8, iterations: int = 30):
        if not isinstance(reference, BRep):
            raise ValueError(f"reference must be a BRep, got {type(reference).__name__}")
        c = np.atleast_1d(np.asarray(stations, dtype=np.float64))
        if c.ndim != 1 or c.size == 0 or not np.all(np.isfinite(c)):
            raise ValueError(f"stations must be a non-empty sequence of finite numbers, got {stations!r}")
        a = _unit("axis", axis)
        e_c = _unit("chord", chord)
        e_c = e_c - (e_c @ a) * a
        if np.linalg.norm(e_c) < 1e-6:
            raise ValueError(f"chord {chord!r} is parallel to axis {axis!r}")
        e_c /= np.linalg.norm(e_c)
        self.stations, self.axis, self.chord = c, a, e_c
        self.thickness_direction = np.cross(e_c, a)
        n_faces = len(reference.faces)
        faces = tuple(range(n_faces)) if faces is None else tuple(int(f) for f in faces)
        for f in faces:
            if not 0 <= f < n_faces:
                raise ValueError(f"faces: face {f} out of range (the model has {n_faces})")
        self.iterations = int(iterations)
        self._scale = {}
        # leading edge: the smallest chord coordinate among the sampled section points, then Newton
        best = [(np.inf, -1, 0.0, 0.0)] * c.size
        for f in faces:
            s = reference.faces[f].surface
            host = _HostSurface(s, s.control_points, s.weights)
            us, vs = _grid(s.knots_u, s.degree_u, samples), _grid(s.knots_v, s.degree_v, samples)
            uu, vv = np.meshgrid(us, vs, indexing="ij")
            x = host.points(uu.ravel(), vv.ravel()).reshape(us.size, vs.size, 3)
            h = x @ a
            chord_x = x @ e_c
            for k, ck in enumerate(c):
                for axis_ in (0, 1):  # sign changes along u, then along v
                    g = np.moveaxis(h - ck, axis_, 0)
                    cx = np.moveaxis(chord_x, axis_, 0)
                    cu, cv = np.moveaxis(uu, axis_, 0), np.moveaxis(vv, axis_, 0)
                    i, j = np.nonzero(g[:-1] * g[1:] < 0)
                    if i.size == 0:
                        continue
                    w = g[i, j] / (g[i, j] - g[i + 1, j])
                    xc = cx[i, j] + w * (cx[i + 1, j] - cx[i, j])
                    m = int(np.argmin(xc))
                    if xc[m] < best[k][0]:
                        uv = (cu[i[m], j[m]] + w[m] * (cu[i[m] + 1, j[m]] - cu[i[m], j[m]]),
                              cv[i[m], j[m]] + w[m] * (cv[i[m] + 1, j[m]] - cv[i[m], j[m]]))
                        best[k] = (float(xc[m]), f, float(uv[0]), float(uv[1]))
        leading = []
        for k, (_, f, u, v) in enumerate(best):
            if f < 0:
                raise ValueError(f"stations: station {c[k]} does not cut the faces {list(faces)}")
            s = reference.faces[f].surface
            host = _HostSurface(s, s.control_points, s.weights)
            scale = self._face_scale(f, host)
            uv, res = _le_newton_np(host, [[u, v]], a, self.thickness_direction, c[k:k + 1], scale, 50)
            size = float(np.linalg.norm(np.ptp(np.asarray(s.control_points).reshape(-1, 3), axis=0)))
            if res[0] > 1e-9 * max(size, 1.0):
                raise ValueError(f"stations: no leading-edge point found at station {c[k]} "
                                 f"(residual {res[0]:.1e})")
            leading.append((f, float(uv[0, 0]), float(uv[0, 1])))
        self.leading = leading
        self._groups = {}
        for k, (f, _, _) in enumerate(leading):
            self._groups.setdefault(f, []).append(k)
        self._groups = {f: np.array(rows) for f, rows in self._groups.items()}
        # trailing edges: the crossings of each edge's first p-curve with the station planes
        trailing_edges = tuple(int(e) for e in trailing_edges)
        if len(trailing_edges) > 2:
            raise ValueError(f"trailing_edges: one edge (sharp) or two (blunt), got {trailing_edges}")
        self.trailing_edges = trailing_edges
        trailing = []
        for e in trailing_edges:
            if not 0 <= e < len(reference.edges):
                raise ValueError(f"trailing_edges: edge {e} out of range "
                                 f"(the model has {len(reference.edges)})")
            if not reference.edges[e].coedges:
                raise ValueError(f"trailing_edges: edge {e} has no coedge")
            ref = reference.edges[e].coedges[0]
            t = self._edge_crossings(reference, ref)
            if not np.all(np.isfinite(t)):
                k = int(np.flatnonzero(~np.isfinite(t))[0])
                raise ValueError(f"trailing_edges: edge {e} does not cross station {c[k]}")
            trailing.append((ref, t))
        self.trailing = trailing
        self.reference_points = np.asarray(jax.jit(self.points)(reference))

    def _face_scale(self, f: int, host: _HostSurface) -> np.ndarray:
        if f not in self._scale:
            (u0, u1), (v0, v1) = host.domain
            d = host.ders(np.array([0.5 * (u0 + u1)]), np.array([0.5 * (v0 + v1)]), 1)
            self._scale[f] = np.array([max(float(np.linalg.norm(np.cross(d[0, 1, 0], d[0, 0, 1]))), 1e-300)])
        return self._scale[f]

    def _edge_crossings(self, brep: BRep, ref, arrays=None) -> np.ndarray:
        face = brep.faces[ref.face]
        co = face.loops[ref.loop].coedges[ref.index]
        s, pc = face.surface, co.pcurve
        if arrays is None:
            arrays = (s.control_points, s.weights, pc.control_points, pc.weights)
        host, curve = _HostSurface(s, arrays[0], arrays[1]), _HostCurve(pc, arrays[2], arrays[3])
        a = self.axis

        def fn(t):
            uv = curve.ders(np.ravel(t), 0)[:, 0]
            return (host.points(uv[:, 0], uv[:, 1]) @ a).reshape(np.shape(t))
        ka, kb = _spans(pc.knots, pc.degree)
        brk = np.append(ka, kb[-1])
        t = _roots_1d(fn, brk[None], self.stations, 1)[0]
        found = np.abs(fn(t[None])[0] - self.stations) <= 1e-9 * max(1.0, float(np.abs(self.stations).max()))
        return np.where(found, t, np.nan)

    def leading_parameters(self, brep: BRep) -> np.ndarray:
        """``(n, 2)`` the (u, v) of each leading-edge point on a concrete model (NumPy, no derivative)."""
        out = np.zeros((self.stations.size, 2))
        for f, rows in self._groups.items():
            s = brep.faces[f].surface
            uv0 = np.array([self.leading[k][1:] for k in rows])
            host = _HostSurface(s, s.control_points, s.weights)
            out[rows] = _le_newton_np(host, uv0, self.axis, self.thickness_direction, self.stations[rows],
                                      self._scale[f], self.iterations)[0]
        return out

    def _leading_points(self, brep: BRep, order: int = 1):
        """``(n, 3)`` leading-edge points and the surface derivatives there (up to ``order``)."""
        a, e_t = jnp.asarray(self.axis), jnp.asarray(self.thickness_direction)
        n = self.stations.size
        pts = jnp.zeros((n, 3))
        ders = jnp.zeros((n, order + 1, order + 1, 3))
        for f, rows in self._groups.items():
            s = brep.faces[f].surface
            scale = self._scale[f]
            uv0 = np.array([self.leading[k][1:] for k in rows])
            c = self.stations[rows]

            def callback(arrays, s=s, uv0=uv0, c=c, scale=scale):
                host = _HostSurface(s, arrays[0], arrays[1])
                e_t = self.thickness_direction
                uv = _le_newton_np(host, uv0, self.axis, e_t, c, scale, self.iterations)[0]
                _, jac = _le_residual_np(host, uv, self.axis, e_t, c, scale)
                return (np.linalg.inv(jac),) + _rows_np(s, uv[:, 0], uv[:, 1], order + 1)

            shapes = ((jax.ShapeDtypeStruct((len(rows), 2, 2), jnp.float64),)
                      + _rows_shapes(s, len(rows), order + 1))
            out = jax.pure_callback(callback, shapes, lax.stop_gradient((s.control_points, s.weights)),
                                    vmap_method="sequential")
            inv = lax.stop_gradient(out[0])
            d = _from_rows(s, out[1:], order + 1)
            su, sv = d[:, 1, 0], d[:, 0, 1]
            g = jnp.stack([d[:, 0, 0] @ a - jnp.asarray(c), jnp.cross(su, sv) @ e_t / scale[0]], axis=1)
            step = -jnp.einsum("nij,nj->ni", inv, g)  # one Newton step (zero at convergence): IFT derivative
            # the derivatives at the stepped parameters, to first order: exact derivatives, O(step^2) values
            d = (d[:, :-1, :-1] + d[:, 1:, :-1] * step[:, 0, None, None, None]
                 + d[:, :-1, 1:] * step[:, 1, None, None, None])
            idx = jnp.asarray(rows)
            pts = pts.at[idx].set(d[:, 0, 0])
            ders = ders.at[idx].set(d)
        return pts, ders

    def _trailing_points(self, brep: BRep) -> Array:
        a = jnp.asarray(self.axis)
        c = jnp.asarray(self.stations)
        n = self.stations.size
        out = []
        for ref, _ in self.trailing:
            face = brep.faces[ref.face]
            co = face.loops[ref.loop].coedges[ref.index]
            s, pc = face.surface, co.pcurve

            def callback(arrays, ref=ref, s=s, pc=pc):
                t = self._edge_crossings(brep, ref, arrays)
                t = np.where(np.isfinite(t), t, pc.domain[0])
                span, ders = _basis_ders_np(t, pc.knots, pc.degree, 1)
                idx = (span[:, None] - pc.degree + np.arange(pc.degree + 1)).astype(np.int32)
                uv = _HostCurve(pc, arrays[2], arrays[3]).ders(t, 0)[:, 0]
                return (idx, ders[:, 0], ders[:, 1]) + _rows_np(s, uv[:, 0], uv[:, 1], 1)

            p1 = pc.degree + 1
            shapes = (jax.ShapeDtypeStruct((n, p1), jnp.int32), jax.ShapeDtypeStruct((n, p1), jnp.float64),
                      jax.ShapeDtypeStruct((n, p1), jnp.float64)) + _rows_shapes(s, n, 1)
            args = lax.stop_gradient((s.control_points, s.weights, pc.control_points, pc.weights))
            res = jax.pure_callback(callback, shapes, args, vmap_method="sequential")
            uv, duv = _curve_rows(pc, *res[:3])
            d = _from_rows(s, res[3:], 1)
            du = uv - lax.stop_gradient(uv)  # zero: the p-curve's own change, to first order
            su, sv = d[:, 1, 0], d[:, 0, 1]
            x = d[:, 0, 0] + su * du[:, :1] + sv * du[:, 1:]
            dx = su * duv[:, :1] + sv * duv[:, 1:]
            step = -(x @ a - c) / lax.stop_gradient(dx @ a)  # one Newton step in t: the IFT derivative
            out.append(x + dx * step[:, None])
        return sum(out) / len(out)

    def points(self, brep: BRep) -> Float[Array, "n 2 3"]:
        """``(n, 2, 3)``: per station the leading-edge point and the trailing-edge point (the
        leading-edge point twice when no trailing edges were given)."""
        if not isinstance(brep, BRep):
            raise ValueError(f"brep must be a BRep, got {type(brep).__name__}")
        le = self._leading_points(brep)[0]
        te = self._trailing_points(brep) if self.trailing else le
        return jnp.stack([le, te], axis=1)

    def radius(self, brep: BRep) -> Float[Array, " n"]:
        """``(n,)`` the leading-edge radius of each station's section."""
        if not isinstance(brep, BRep):
            raise ValueError(f"brep must be a BRep, got {type(brep).__name__}")
        a = jnp.asarray(self.axis)
        d = self._leading_points(brep, order=2)[1]
        su, sv, suu, suv, svv = d[:, 1, 0], d[:, 0, 1], d[:, 2, 0], d[:, 1, 1], d[:, 0, 2]
        du, dv = (sv @ a)[:, None], -(su @ a)[:, None]
        tangent = su * du + sv * dv
        n = jnp.cross(su, sv)
        n_hat = n / jnp.linalg.norm(n, axis=-1, keepdims=True)
        speed2 = jnp.sum(tangent * tangent, axis=-1)
        kappa_n = jnp.sum((suu * du * du + 2.0 * suv * du * dv + svv * dv * dv) * n_hat, axis=-1) / speed2
        in_plane = jnp.cross(a, tangent / jnp.sqrt(speed2)[:, None])
        return jnp.abs(jnp.sum(n_hat * in_plane, axis=-1)) / jnp.abs(kappa_n)


class LeTe:
    """The `le_te` constraint: call it on a morphed model."""

    def __init__(self, edges: LeadingEdge, free):
        self.edges = edges
        a = edges.axis
        basis = [edges.chord, edges.thickness_direction]
        if free is not None:
            f = _unit("free", free)
            f = f - (f @ a) * a
            if np.linalg.norm(f) < 1e-6:
                raise ValueError(f"free {free!r} is parallel to the spanwise axis")
            f /= np.linalg.norm(f)
            basis = [np.cross(a, f)]
        self.free = None if free is None else f
        self.basis = np.stack(basis, axis=1)  # (3, m): the constrained directions
        self.reference_points = edges.reference_points

    def __call__(self, brep: BRep) -> Float[Array, "n 2 m"]:
        """Displacements of the leading- and trailing-edge points along the constrained directions."""
        x = self.edges.points(brep)
        return (x - jnp.asarray(self.reference_points)) @ jnp.asarray(self.basis)


class LeRadius:
    """The `le_radius` constraint: call it on a morphed model."""

    def __init__(self, edges: LeadingEdge, reference: BRep, relative: bool):
        self.edges = edges
        self.relative = bool(relative)
        self.reference_radius = np.asarray(jax.jit(edges.radius)(reference))

    def __call__(self, brep: BRep) -> Float[Array, " n"]:
        r = self.edges.radius(brep)
        return r / jnp.asarray(self.reference_radius) if self.relative else r


def le_te(reference: BRep, stations: ArrayLike, *, trailing_edges: Sequence[int], axis="y", chord="x",
          faces: Sequence[int] | None = None, free=None, samples: int = 8, iterations: int = 30) -> LeTe:
    r"""Leading- and trailing-edge points kept at their spanwise stations on a line.

    At each station (the plane $a \cdot x = c_k$) the section's leading-edge
    point (smallest chordwise coordinate, on ``faces``) and trailing-edge
    point (where ``trailing_edges`` cross the plane; two edges of a blunt
    trailing edge give their midpoint) are followed on the morphed model.
    Both stay in their station's plane by construction.  The constraint is
    their displacement from the reference within that plane: along the
    chord and thickness directions, or, with ``free``, only normal to the
    line through the reference point along ``free`` (the point may slide on
    that line: ``free="x"`` lets the planform stretch but keeps the edges'
    heights, so shape variables cannot twist the section).  Constrain it to
    zero.

    Args:
        reference: the reference model.
        stations: positions along ``axis``.
        trailing_edges: the B-Rep edge number(s) of the trailing edge.
        axis, chord: spanwise and chordwise directions (``"x"``, ``"y"``,
            ``"z"`` or vectors; chord is made orthogonal to axis).
        faces: the faces holding the leading edge (default: all).
        free: a direction in the station plane along which the points may move.
        samples, iterations: search on the reference, Newton iterations on a
            morphed model.

    Returns:
        A `LeTe`: ``constraint(morphed)`` has shape ``(n_stations, 2, m)``
        (leading, trailing; m = 2 components, or 1 with ``free``).
    """
    edges = LeadingEdge(reference, stations, axis=axis, chord=chord, faces=faces,
                        trailing_edges=trailing_edges, samples=samples, iterations=iterations)
    return LeTe(edges, free)


def le_radius(reference: BRep, stations: ArrayLike, *, axis="y", chord="x",
              faces: Sequence[int] | None = None, relative: bool = False, samples: int = 8,
              iterations: int = 30) -> LeRadius:
    r"""The leading-edge radius of the wing sections at spanwise stations.

    The radius of curvature of the section curve (the plane
    $a \cdot x = c_k$ cutting the faces) at its leading-edge point (see
    `le_te`), from the surface's first and second derivatives there
    (normal curvature and Meusnier's theorem; no section curve is built).

    Args:
        reference: the reference model.
        stations: positions along ``axis``.
        axis, chord: spanwise and chordwise directions.
        faces: the faces holding the leading edge (default: all).
        relative: return each radius over its reference value.
        samples, iterations: search on the reference, Newton iterations on a
            morphed model.

    Returns:
        A `LeRadius`: ``constraint(morphed)`` is the ``(n_stations,)`` radii.
    """
    edges = LeadingEdge(reference, stations, axis=axis, chord=chord, faces=faces,
                        samples=samples, iterations=iterations)
    return LeRadius(edges, reference, relative)
