"""Reference values computed by OpenCASCADE itself, for the tests.

Plain helper module (not a test file).  Every function takes an OCP geometry
and numpy parameter arrays and returns numpy float64 arrays.  OCC has no batch
evaluation, so these loop in Python (about 1e6 points/s for D0); the gp
output objects are allocated once per call and reused.

How OCP returns the results of ``D0``/``D1``/``D2``: it does not.  The
bindings return ``None`` and fill the ``gp_Pnt``/``gp_Vec`` (2-D:
``gp_Pnt2d``/``gp_Vec2d``) objects passed in, in place; ``.Coord()`` then
gives a plain tuple.

Derivatives at an interior knot of reduced continuity are OCC's one-sided
values (the span to the right of the knot; at the last knot the span to its
left).  ``D2`` does not raise for splines of lower continuity (a degree-1
spline gives zero second derivatives).
"""

from __future__ import annotations

import numpy as np
from OCP.Geom2d import Geom2d_BSplineCurve, Geom2d_Curve
from OCP.gp import gp_Pnt, gp_Pnt2d, gp_Vec, gp_Vec2d

__all__ = [
    "occ_edge_deviations",
    "occ_read_step",
    "occ_curve_d0",
    "occ_curve_d1",
    "occ_curve_d2",
    "occ_insert_knot_curve",
    "occ_insert_knot_surface",
    "occ_surface_d0",
    "occ_surface_d1",
    "occ_surface_d2",
]


def _params(u) -> list[float]:
    return np.asarray(u, dtype=np.float64).ravel().tolist()


def _params2(u, v) -> tuple[list[float], list[float]]:
    uu, vv = np.broadcast_arrays(
        np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    )
    return uu.ravel().tolist(), vv.ravel().tolist()


def _curve_gp(geom):
    """(point class, vector class, dimension) for a Geom or Geom2d curve."""
    if isinstance(geom, Geom2d_Curve):
        return gp_Pnt2d, gp_Vec2d, 2
    return gp_Pnt, gp_Vec, 3


# ---------------------------------------------------------------------------
# curves: u of any shape is flattened to N parameters
# ---------------------------------------------------------------------------


def occ_curve_d0(geom, u) -> np.ndarray:
    """Points ``(N, d)`` of a ``Geom_Curve`` (d = 3) or ``Geom2d_Curve`` (d = 2)."""
    pnt_cls, _, dim = _curve_gp(geom)
    p = pnt_cls()
    d0, coord = geom.D0, p.Coord
    out = []
    append = out.append
    for t in _params(u):
        d0(t, p)
        append(coord())
    return np.array(out, dtype=np.float64).reshape(-1, dim)


def occ_curve_d1(geom, u) -> np.ndarray:
    """``(N, 2, d)``: ``[C(u), C'(u)]``."""
    pnt_cls, vec_cls, dim = _curve_gp(geom)
    p, v1 = pnt_cls(), vec_cls()
    d1, cp, c1 = geom.D1, p.Coord, v1.Coord
    out = []
    append = out.append
    for t in _params(u):
        d1(t, p, v1)
        append((cp(), c1()))
    return np.array(out, dtype=np.float64).reshape(-1, 2, dim)


def occ_curve_d2(geom, u) -> np.ndarray:
    """``(N, 3, d)``: ``[C(u), C'(u), C''(u)]``."""
    pnt_cls, vec_cls, dim = _curve_gp(geom)
    p, v1, v2 = pnt_cls(), vec_cls(), vec_cls()
    d2, cp, c1, c2 = geom.D2, p.Coord, v1.Coord, v2.Coord
    out = []
    append = out.append
    for t in _params(u):
        d2(t, p, v1, v2)
        append((cp(), c1(), c2()))
    return np.array(out, dtype=np.float64).reshape(-1, 3, dim)


# ---------------------------------------------------------------------------
# surfaces: u and v are broadcast together, then flattened to N pairs
# ---------------------------------------------------------------------------


def occ_surface_d0(geom, u, v) -> np.ndarray:
    """Points ``(N, 3)`` of a ``Geom_Surface``."""
    p = gp_Pnt()
    d0, coord = geom.D0, p.Coord
    out = []
    append = out.append
    for s, t in zip(*_params2(u, v)):
        d0(s, t, p)
        append(coord())
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def occ_surface_d1(geom, u, v) -> np.ndarray:
    """``(N, 3, 3)``: ``[S, S_u, S_v]`` (OCC's ``D1(U, V, P, D1U, D1V)``)."""
    p, su, sv = gp_Pnt(), gp_Vec(), gp_Vec()
    d1, cp, cu, cv = geom.D1, p.Coord, su.Coord, sv.Coord
    out = []
    append = out.append
    for s, t in zip(*_params2(u, v)):
        d1(s, t, p, su, sv)
        append((cp(), cu(), cv()))
    return np.array(out, dtype=np.float64).reshape(-1, 3, 3)


def occ_surface_d2(geom, u, v) -> np.ndarray:
    """``(N, 6, 3)``: ``[S, S_u, S_v, S_uu, S_vv, S_uv]``.

    This is the argument order of OCC's
    ``D2(U, V, P, D1U, D1V, D2U, D2V, D2UV)`` as bound in OCP: note that the
    mixed derivative comes *last*, after ``S_vv``.
    """
    p = gp_Pnt()
    vecs = [gp_Vec() for _ in range(5)]
    d2 = geom.D2
    coords = [p.Coord] + [vec.Coord for vec in vecs]
    su, sv, suu, svv, suv = vecs
    out = []
    append = out.append
    for s, t in zip(*_params2(u, v)):
        d2(s, t, p, su, sv, suu, svv, suv)
        append([c() for c in coords])
    return np.array(out, dtype=np.float64).reshape(-1, 6, 3)


# ---------------------------------------------------------------------------
# knot insertion (on copies; the input is never modified)
# ---------------------------------------------------------------------------


def _curve_data(geom):
    dim = 2 if isinstance(geom, Geom2d_Curve) else 3
    poles = np.array([p.Coord() for p in geom.Poles()], dtype=np.float64).reshape(
        -1, dim
    )
    if geom.IsRational():
        weights = np.array(list(geom.Weights()), dtype=np.float64)
    else:
        weights = np.ones(poles.shape[0])
    knots = tuple(float(k) for k in geom.KnotSequence())
    return poles, weights, knots


def occ_insert_knot_curve(geom, u: float, times: int = 1):
    """Insert knot ``u`` ``times`` times with OCC's ``InsertKnot`` on a copy.

    Returns ``(poles (n, d), weights (n,), flat knots tuple)``; weights are
    ones for a non-rational curve.  ``times`` is *added* to the current
    multiplicity of ``u``; OCC silently caps the result at the degree.
    Meant for non-periodic curves (for a periodic one the returned poles and
    knots are OCC's periodic tables).
    """
    c = geom.Copy()
    if isinstance(c, Geom2d_BSplineCurve):
        c.InsertKnot(float(u), int(times), 0.0)
    else:
        c.InsertKnot(float(u), int(times), 0.0, True)
    return _curve_data(c)


def occ_insert_knot_surface(
    geom, u: float | None = None, v: float | None = None, times: int = 1
):
    """Insert knot ``u`` and/or ``v`` ``times`` times with ``InsertUKnot``/``InsertVKnot`` on a copy.

    Returns ``(poles (nu, nv, 3), weights (nu, nv), flat knots_u, flat
    knots_v)``; weights are ones for a non-rational surface.  As for curves,
    ``times`` is added to the current multiplicity (OCC caps it at the
    degree).
    """
    if u is None and v is None:
        raise ValueError("occ_insert_knot_surface: give u, v or both")
    s = geom.Copy()
    if u is not None:
        s.InsertUKnot(float(u), int(times), 0.0, True)
    if v is not None:
        s.InsertVKnot(float(v), int(times), 0.0, True)
    nu, nv = s.NbUPoles(), s.NbVPoles()
    pole, weight = s.Pole, s.Weight
    rows = range(1, nu + 1)
    cols = range(1, nv + 1)
    poles = np.array(
        [[pole(i, j).Coord() for j in cols] for i in rows], dtype=np.float64
    )
    if s.IsURational() or s.IsVRational():
        weights = np.array(
            [[weight(i, j) for j in cols] for i in rows], dtype=np.float64
        )
    else:  # OCC may keep stale constant weights on a non-rational surface
        weights = np.ones((nu, nv))
    knots_u = tuple(float(k) for k in s.UKnotSequence())
    knots_v = tuple(float(k) for k in s.VKnotSequence())
    return poles.reshape(nu, nv, 3), weights.reshape(nu, nv), knots_u, knots_v


def occ_read_step(path):
    """The shape of the STEP file ``path`` as OCC reads it (no jaxmorph; OCC's default unit)."""
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.STEPControl import STEPControl_Reader

    reader = STEPControl_Reader()
    if reader.ReadFile(str(path)) != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise OSError(f"{path}: OCC cannot read it")
    reader.TransferRoots()
    return reader.OneShape()


def occ_edge_deviations(path, n: int = 230) -> list[tuple[float, float]]:
    """Per (edge, face) use in the STEP file ``path``, as OCC reads it: ``(deviation, tolerance)``.

    ``deviation`` is the largest distance between the edge's 3-D curve and its p-curve on the
    face at ``n`` equally spaced parameters (the measure of ``BRepCheck`` and
    ``ShapeAnalysis_Edge.CheckSameParameter``, which uses 23 points and does not return the
    value through the Python bindings); ``tolerance`` is the edge's tolerance after import.  In
    the file's units (mm for jaxmorph's STEP files).
    """
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Curve2d, BRepAdaptor_Surface
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    shape = occ_read_step(path)
    out = []
    faces = TopExp_Explorer(shape, TopAbs_FACE)
    p2, p3, q3 = gp_Pnt2d(), gp_Pnt(), gp_Pnt()
    while faces.More():
        face = TopoDS.Face_s(faces.Current())
        surface = BRepAdaptor_Surface(face)
        edges = TopExp_Explorer(face, TopAbs_EDGE)
        while edges.More():
            edge = TopoDS.Edge_s(edges.Current())
            if not BRep_Tool.Degenerated_s(edge):
                c3, c2 = BRepAdaptor_Curve(edge), BRepAdaptor_Curve2d(edge, face)
                worst = 0.0
                for t in np.linspace(c3.FirstParameter(), c3.LastParameter(), n):
                    c3.D0(float(t), p3)
                    c2.D0(float(t), p2)
                    surface.D0(p2.X(), p2.Y(), q3)
                    worst = max(worst, p3.Distance(q3))
                out.append((worst, BRep_Tool.Tolerance_s(edge)))
            edges.Next()
        faces.Next()
    return out
