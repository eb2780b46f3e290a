"""jaxmorph.io <-> OpenCASCADE B-spline bridge, checked against OCC itself."""

from __future__ import annotations

import math
from types import SimpleNamespace

import jax
import numpy as np
import pytest
from occ_reference import (
    occ_curve_d0,
    occ_curve_d1,
    occ_curve_d2,
    occ_insert_knot_curve,
    occ_insert_knot_surface,
    occ_surface_d0,
    occ_surface_d1,
    occ_surface_d2,
)
from OCP.BRep import BRep_Tool
from OCP.BRepBuilderAPI import BRepBuilderAPI_NurbsConvert
from OCP.BRepPrimAPI import BRepPrimAPI_MakeCylinder
from OCP.Geom import (
    Geom_BSplineCurve,
    Geom_BSplineSurface,
    Geom_Circle,
    Geom_CylindricalSurface,
    Geom_Plane,
    Geom_RectangularTrimmedSurface,
)
from OCP.Geom2d import Geom2d_BSplineCurve
from OCP.GeomAPI import GeomAPI_Interpolate
from OCP.GeomConvert import GeomConvert
from OCP.gp import gp_Ax2, gp_Ax3, gp_Pnt, gp_Pnt2d
from OCP.TColgp import (
    TColgp_Array1OfPnt,
    TColgp_Array1OfPnt2d,
    TColgp_Array2OfPnt,
    TColgp_HArray1OfPnt,
)
from OCP.TColStd import (
    TColStd_Array1OfInteger,
    TColStd_Array1OfReal,
    TColStd_Array2OfReal,
)
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE
from OCP.TopExp import TopExp_Explorer
from OCP.TopoDS import TopoDS

from jaxmorph.io import curve_from_occ, curve_to_occ, surface_from_occ, surface_to_occ
from jaxmorph.nurbs import NurbsCurve, NurbsSurface

jax.config.update("jax_enable_x64", True)

REL_TOL = 1e-12
N_CURVE = 2000  # parameters per curve comparison
N_GRID = 40  # 40 x 40 = 1600 parameter pairs per surface comparison


# ---------------------------------------------------------------------------
# random data
# ---------------------------------------------------------------------------


def _clamped_knots(
    rng, n: int, degree: int, lo: float = -1.3, hi: float = 2.7
) -> tuple[float, ...]:
    n_inner = n - degree - 1
    inner = np.sort(rng.uniform(lo, hi, size=n_inner))
    # repeat some interior knots (multiplicity <= degree)
    for i in range(1, n_inner):
        if (
            degree > 1
            and rng.uniform() < 0.3
            and (inner[: i + 1] == inner[i - 1]).sum() < degree
        ):
            inner[i] = inner[i - 1]
    inner = np.sort(inner)
    return (lo,) * (degree + 1) + tuple(float(k) for k in inner) + (hi,) * (degree + 1)


def _random_curve(rng, degree: int, dim: int, rational: bool = True) -> NurbsCurve:
    n = degree + 1 + int(rng.integers(0, 7))
    weights = rng.uniform(0.3, 3.0, size=n) if rational else None
    return NurbsCurve(
        rng.normal(size=(n, dim)), _clamped_knots(rng, n, degree), degree, weights
    )


def _random_surface(rng, du: int, dv: int, rational: bool = True) -> NurbsSurface:
    nu = du + 1 + int(rng.integers(0, 4))
    nv = dv + 1 + int(rng.integers(0, 4))
    weights = rng.uniform(0.3, 3.0, size=(nu, nv)) if rational else None
    return NurbsSurface(
        rng.normal(size=(nu, nv, 3)),
        _clamped_knots(rng, nu, du),
        _clamped_knots(rng, nv, dv, 0.5, 1.25),
        du,
        dv,
        weights,
    )


def _occ_reals(values) -> TColStd_Array1OfReal:
    arr = TColStd_Array1OfReal(1, len(values))
    for i, x in enumerate(values, start=1):
        arr.SetValue(i, float(x))
    return arr


def _occ_ints(values) -> TColStd_Array1OfInteger:
    arr = TColStd_Array1OfInteger(1, len(values))
    for i, x in enumerate(values, start=1):
        arr.SetValue(i, int(x))
    return arr


def _periodic_knots(rng, degree: int, n_spans: int, first_mult: int):
    knots = np.concatenate(
        [[0.25], np.sort(rng.uniform(0.25, 3.5, size=n_spans - 1)), [3.5]]
    )
    mults = (
        [first_mult]
        + [int(m) for m in rng.integers(1, degree + 1, size=n_spans - 1)]
        + [first_mult]
    )
    return knots, mults, sum(mults[:-1])


def _periodic_occ_curve(
    rng, degree: int, dim: int, rational: bool, first_mult: int = 1
):
    knots, mults, n = _periodic_knots(rng, degree, 4 + degree, first_mult)
    pts = rng.normal(size=(n, dim))
    if dim == 3:
        poles = TColgp_Array1OfPnt(1, n)
        for i, p in enumerate(pts.tolist(), start=1):
            poles.SetValue(i, gp_Pnt(*p))
        cls = Geom_BSplineCurve
    else:
        poles = TColgp_Array1OfPnt2d(1, n)
        for i, p in enumerate(pts.tolist(), start=1):
            poles.SetValue(i, gp_Pnt2d(*p))
        cls = Geom2d_BSplineCurve
    if rational:
        w = _occ_reals(rng.uniform(0.3, 3.0, size=n))
        return cls(poles, w, _occ_reals(knots), _occ_ints(mults), degree, True)
    return cls(poles, _occ_reals(knots), _occ_ints(mults), degree, True)


def _interpolated_periodic_curve(rng):
    t = np.linspace(0.0, 2.0 * math.pi, 9)[:-1]
    pts = TColgp_HArray1OfPnt(1, len(t))
    for i, a in enumerate(t, start=1):
        pts.SetValue(
            i,
            gp_Pnt(
                2.0 * math.cos(a),
                math.sin(a) + 0.1 * rng.normal(),
                0.3 * math.sin(2 * a),
            ),
        )
    interp = GeomAPI_Interpolate(pts, True, 1e-9)
    interp.Perform()
    assert interp.IsDone()
    return interp.Curve()


def _periodic_occ_surface(rng, du: int, dv: int, u_periodic: bool, v_periodic: bool):
    ku, mu, nu = _periodic_knots(rng, du, 3 + du, 1)
    kv, mv, nv = _periodic_knots(rng, dv, 3 + dv, 2 if dv >= 2 else 1)
    if not u_periodic:
        ku, mu = np.array([0.0, 0.4, 1.0]), [du + 1, 1, du + 1]
        nu = du + 2
    if not v_periodic:
        kv, mv = np.array([-1.0, 1.0]), [dv + 1, dv + 1]
        nv = dv + 1
    pts = rng.normal(size=(nu, nv, 3))
    poles = TColgp_Array2OfPnt(1, nu, 1, nv)
    weights = TColStd_Array2OfReal(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            poles.SetValue(i + 1, j + 1, gp_Pnt(*pts[i, j].tolist()))
            weights.SetValue(i + 1, j + 1, float(rng.uniform(0.3, 3.0)))
    return Geom_BSplineSurface(
        poles,
        weights,
        _occ_reals(ku),
        _occ_reals(kv),
        _occ_ints(mu),
        _occ_ints(mv),
        du,
        dv,
        u_periodic,
        v_periodic,
    )


# ---------------------------------------------------------------------------
# snapshots and comparisons
# ---------------------------------------------------------------------------


def _curve_snapshot(geom):
    dim = 2 if isinstance(geom, Geom2d_BSplineCurve) else 3
    poles = np.array([p.Coord() for p in geom.Poles()]).reshape(-1, dim)
    weights = np.array(list(geom.Weights())) if geom.IsRational() else None
    return geom.IsPeriodic(), poles, weights, tuple(geom.KnotSequence())


def _surface_snapshot(geom):
    nu, nv = geom.NbUPoles(), geom.NbVPoles()
    poles = np.array(
        [[geom.Pole(i, j).Coord() for j in range(1, nv + 1)] for i in range(1, nu + 1)]
    )
    weights = np.array(
        [[geom.Weight(i, j) for j in range(1, nv + 1)] for i in range(1, nu + 1)]
    )
    return (
        geom.IsUPeriodic(),
        geom.IsVPeriodic(),
        poles,
        weights,
        tuple(geom.UKnotSequence()),
        tuple(geom.VKnotSequence()),
    )


def _same_snapshot(a, b) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None or not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def _is_clamped(knots, degree: int) -> bool:
    return (
        len(set(knots[: degree + 1])) == 1
        and len(set(knots[-degree - 1 :])) == 1
        and (knots[degree + 1] != knots[0] and knots[-degree - 2] != knots[-1])
    )


def _diag(points: np.ndarray) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def _assert_curve_matches(original, converted: NurbsCurve, a: float, b: float):
    """converted (jaxmorph data, rebuilt in OCC) equals original on [a, b]."""
    assert _is_clamped(converted.knots, converted.degree), converted.knots
    rebuilt = curve_to_occ(converted)
    assert not rebuilt.IsPeriodic()
    assert rebuilt.FirstParameter() == pytest.approx(a, abs=1e-9)
    assert rebuilt.LastParameter() == pytest.approx(b, abs=1e-9)
    t = np.linspace(a, b, N_CURVE)
    ref = occ_curve_d0(original, t)
    got = occ_curve_d0(
        rebuilt, np.clip(t, rebuilt.FirstParameter(), rebuilt.LastParameter())
    )
    err = np.max(np.linalg.norm(got - ref, axis=1))
    assert err <= REL_TOL * _diag(ref), (err, _diag(ref))


def _assert_surface_matches(original, converted: NurbsSurface, u_range, v_range):
    assert _is_clamped(converted.knots_u, converted.degree_u), converted.knots_u
    assert _is_clamped(converted.knots_v, converted.degree_v), converted.knots_v
    rebuilt = surface_to_occ(converted)
    assert not rebuilt.IsUPeriodic() and not rebuilt.IsVPeriodic()
    u1, u2, v1, v2 = rebuilt.Bounds()
    assert (u1, u2) == pytest.approx(u_range, abs=1e-9)
    assert (v1, v2) == pytest.approx(v_range, abs=1e-9)
    uu, vv = np.meshgrid(
        np.linspace(*u_range, N_GRID), np.linspace(*v_range, N_GRID), indexing="ij"
    )
    ref = occ_surface_d0(original, uu, vv)
    got = occ_surface_d0(rebuilt, np.clip(uu, u1, u2), np.clip(vv, v1, v2))
    err = np.max(np.linalg.norm(got - ref, axis=1))
    assert err <= REL_TOL * _diag(ref), (err, _diag(ref))


# ---------------------------------------------------------------------------
# exact round trips of clamped data
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("rational", [True, False])
def test_curve_round_trip_is_exact(dim, degree, rational):
    rng = np.random.default_rng(100 * dim + 10 * degree + rational)
    for _ in range(3):
        curve = _random_curve(rng, degree, dim, rational)
        occ = curve_to_occ(curve)
        assert isinstance(occ, Geom_BSplineCurve if dim == 3 else Geom2d_BSplineCurve)
        assert occ.IsRational() == rational and not occ.IsPeriodic()
        back = curve_from_occ(occ)
        assert back.degree == degree
        assert back.knots == curve.knots
        np.testing.assert_array_equal(
            np.asarray(back.control_points), np.asarray(curve.control_points)
        )
        if rational:
            np.testing.assert_array_equal(
                np.asarray(back.weights), np.asarray(curve.weights)
            )
        else:
            assert back.weights is None


@pytest.mark.parametrize("degrees", [(1, 1), (2, 1), (3, 2), (2, 4)])
@pytest.mark.parametrize("rational", [True, False])
def test_surface_round_trip_is_exact(degrees, rational):
    rng = np.random.default_rng(degrees[0] * 10 + degrees[1] + 100 * rational)
    for _ in range(2):
        surf = _random_surface(rng, *degrees, rational)
        occ = surface_to_occ(surf)
        assert isinstance(occ, Geom_BSplineSurface)
        assert (occ.IsURational() or occ.IsVRational()) == rational
        assert (occ.NbUPoles(), occ.NbVPoles()) == surf.control_points.shape[:2]
        # pole (i, j) of OCC is control_points[i - 1, j - 1]: u along rows
        np.testing.assert_array_equal(
            occ.Pole(2, 1).Coord(), np.asarray(surf.control_points)[1, 0]
        )
        back = surface_from_occ(occ)
        assert (back.degree_u, back.degree_v) == degrees
        assert back.knots_u == surf.knots_u and back.knots_v == surf.knots_v
        np.testing.assert_array_equal(
            np.asarray(back.control_points), np.asarray(surf.control_points)
        )
        if rational:
            np.testing.assert_array_equal(
                np.asarray(back.weights), np.asarray(surf.weights)
            )
        else:
            assert back.weights is None


# ---------------------------------------------------------------------------
# unclamped, periodic and trimmed inputs become equal clamped splines
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [2, 3])
def test_unclamped_curve_is_accepted_and_clamped(dim):
    rng = np.random.default_rng(7 + dim)
    degree, n = 3, 8
    knots = tuple(float(k) for k in np.arange(n + degree + 1) * 0.5 - 1.0)
    curve = NurbsCurve(
        rng.normal(size=(n, dim)), knots, degree, rng.uniform(0.5, 2.0, size=n)
    )
    occ = curve_to_occ(curve)  # OCC accepts unclamped non-periodic knots
    assert occ.FirstParameter() == knots[degree] and occ.LastParameter() == knots[n]
    assert tuple(occ.KnotSequence()) == knots
    before = _curve_snapshot(occ)
    back = curve_from_occ(occ)
    assert _same_snapshot(before, _curve_snapshot(occ))
    _assert_curve_matches(occ, back, knots[degree], knots[n])


@pytest.mark.parametrize(
    ("degree", "dim", "rational", "first_mult"),
    [
        (1, 3, False, 1),
        (2, 3, True, 1),
        (3, 3, True, 2),
        (3, 2, True, 1),
        (4, 2, False, 3),
        (5, 3, True, 1),
    ],
)
def test_periodic_curve_becomes_clamped(degree, dim, rational, first_mult):
    rng = np.random.default_rng(degree * 31 + dim)
    occ = _periodic_occ_curve(rng, degree, dim, rational, first_mult)
    assert occ.IsPeriodic()
    before = _curve_snapshot(occ)
    a, b = occ.FirstParameter(), occ.LastParameter()
    back = curve_from_occ(occ)
    assert _same_snapshot(before, _curve_snapshot(occ)), "input was modified"
    assert back.degree == degree and (back.weights is not None) == rational
    _assert_curve_matches(occ, back, a, b)

    # a range that wraps around the period, and a sub-range
    period = occ.Period()
    for first, last in [
        (a + 0.37 * period, a + 1.37 * period),
        (a - 0.2 * period, a + 0.5 * period),
        (a + 0.1 * period, a + 0.6 * period),
    ]:
        back = curve_from_occ(occ, first, last)
        _assert_curve_matches(occ, back, first, last)
    assert _same_snapshot(before, _curve_snapshot(occ)), "input was modified"


def test_interpolated_periodic_curve_becomes_clamped():
    occ = _interpolated_periodic_curve(np.random.default_rng(3))
    assert isinstance(occ, Geom_BSplineCurve) and occ.IsPeriodic()
    before = _curve_snapshot(occ)
    back = curve_from_occ(occ)
    assert _same_snapshot(before, _curve_snapshot(occ))
    _assert_curve_matches(occ, back, occ.FirstParameter(), occ.LastParameter())


def test_clamped_curve_sub_range():
    rng = np.random.default_rng(11)
    curve = _random_curve(rng, 3, 3)
    occ = curve_to_occ(curve)
    before = _curve_snapshot(occ)
    back = curve_from_occ(occ, -0.9, 1.8)
    assert _same_snapshot(before, _curve_snapshot(occ))
    _assert_curve_matches(occ, back, -0.9, 1.8)


@pytest.mark.parametrize(
    ("du", "dv", "u_periodic", "v_periodic"),
    [(3, 1, True, False), (2, 3, False, True), (3, 2, True, True)],
)
def test_periodic_surface_becomes_clamped(du, dv, u_periodic, v_periodic):
    rng = np.random.default_rng(du * 10 + dv)
    occ = _periodic_occ_surface(rng, du, dv, u_periodic, v_periodic)
    assert occ.IsUPeriodic() == u_periodic and occ.IsVPeriodic() == v_periodic
    before = _surface_snapshot(occ)
    u1, u2, v1, v2 = occ.Bounds()
    back = surface_from_occ(occ)
    assert _same_snapshot(before, _surface_snapshot(occ)), "input was modified"
    _assert_surface_matches(occ, back, (u1, u2), (v1, v2))

    # wrapping ranges in the periodic directions, sub-ranges in the others
    du_, dv_ = u2 - u1, v2 - v1
    ur = (
        (u1 + 0.3 * du_, u2 + 0.3 * du_)
        if u_periodic
        else (u1 + 0.1 * du_, u2 - 0.2 * du_)
    )
    vr = (v1 - 0.4 * dv_, v2 - 0.4 * dv_) if v_periodic else (v1 + 0.25 * dv_, v2)
    back = surface_from_occ(occ, ur, vr)
    assert _same_snapshot(before, _surface_snapshot(occ)), "input was modified"
    _assert_surface_matches(occ, back, ur, vr)


def test_converted_cylinder_becomes_clamped():
    cyl = Geom_CylindricalSurface(
        gp_Ax3(gp_Pnt(0.5, -1.0, 2.0), gp_Ax2().Direction()), 1.5
    )
    occ = GeomConvert.SurfaceToBSplineSurface_s(
        Geom_RectangularTrimmedSurface(cyl, 0.0, 2 * math.pi, -1.0, 3.0)
    )
    assert (
        isinstance(occ, Geom_BSplineSurface)
        and occ.IsUPeriodic()
        and not occ.IsVPeriodic()
    )
    before = _surface_snapshot(occ)
    back = surface_from_occ(occ)
    assert _same_snapshot(before, _surface_snapshot(occ))
    assert back.weights is not None
    _assert_surface_matches(occ, back, (0.0, 2 * math.pi), (-1.0, 3.0))
    # still on the cylinder
    uu, vv = np.meshgrid(
        np.linspace(0, 2 * math.pi, 50), np.linspace(-1, 3, 5), indexing="ij"
    )
    pts = occ_surface_d0(surface_to_occ(back), uu, vv)
    np.testing.assert_allclose(
        np.hypot(pts[:, 0] - 0.5, pts[:, 1] + 1.0), 1.5, atol=1e-13
    )


def test_brep_geometry_of_a_nurbs_converted_cylinder():
    """Geometry as OCP hands it out from a B-Rep: periodic faces, edges, p-curves."""
    shape = BRepBuilderAPI_NurbsConvert(
        BRepPrimAPI_MakeCylinder(1.5, 2.0).Shape(), True
    ).Shape()
    n_periodic = 0
    faces = TopExp_Explorer(shape, TopAbs_FACE)
    while faces.More():
        face = TopoDS.Face_s(faces.Current())
        surf = BRep_Tool.Surface_s(face)
        u1, u2, v1, v2 = surf.Bounds()
        n_periodic += surf.IsUPeriodic() + surf.IsVPeriodic()
        _assert_surface_matches(surf, surface_from_occ(surf), (u1, u2), (v1, v2))
        edges = TopExp_Explorer(face, TopAbs_EDGE)
        while edges.More():
            edge = TopoDS.Edge_s(edges.Current())
            edges.Next()
            if BRep_Tool.Degenerated_s(edge):
                continue
            curve = BRep_Tool.Curve_s(edge, 0.0, 0.0)  # the range outputs are dropped
            a, b = BRep_Tool.Range_s(edge)
            _assert_curve_matches(curve, curve_from_occ(curve, a, b), a, b)
            pcurve = BRep_Tool.CurveOnSurface_s(edge, face, 0.0, 0.0)
            a, b = BRep_Tool.Range_s(edge, face)
            n_periodic += pcurve.IsPeriodic()
            back = curve_from_occ(pcurve, a, b)
            assert np.asarray(back.control_points).shape[1] == 2
            _assert_curve_matches(pcurve, back, a, b)
        faces.Next()
    assert n_periodic >= 3  # lateral face in u, the two cap p-curves


# ---------------------------------------------------------------------------
# bad inputs
# ---------------------------------------------------------------------------


def test_bad_inputs_name_what_was_received():
    plane = Geom_Plane(gp_Ax3())
    with pytest.raises(TypeError, match="Geom_Plane"):
        surface_from_occ(plane)
    with pytest.raises(TypeError, match="Geom_Circle"):
        curve_from_occ(Geom_Circle(gp_Ax2(), 1.0))
    with pytest.raises(TypeError, match="Geom_Plane"):
        curve_from_occ(plane)
    with pytest.raises(TypeError, match="str"):
        curve_to_occ("not a curve")
    with pytest.raises(TypeError, match="NurbsCurve"):
        surface_to_occ(_random_curve(np.random.default_rng(0), 2, 3))

    pts = np.random.default_rng(1).normal(size=(5, 3))
    with pytest.raises(ValueError, match="knots"):
        curve_to_occ(
            SimpleNamespace(
                control_points=pts,
                knots=(0.0,) * 3 + (1.0,) * 3,
                degree=2,
                weights=None,
            )
        )
    with pytest.raises(ValueError, match="shape"):
        curve_to_occ(
            SimpleNamespace(
                control_points=pts[:, :1],
                knots=(0, 0, 0, 1, 1, 1),
                degree=2,
                weights=None,
            )
        )
    # interior multiplicity > degree: OCC refuses, we say so
    with pytest.raises(ValueError, match="OpenCASCADE refused"):
        curve_to_occ(
            SimpleNamespace(
                control_points=pts, knots=(0, 0, 1, 1, 1, 2, 2), degree=1, weights=None
            )
        )

    occ = curve_to_occ(_random_curve(np.random.default_rng(2), 2, 3))
    with pytest.raises(ValueError, match="empty"):
        curve_from_occ(occ, 0.5, 0.5)
    with pytest.raises(ValueError, match="outside"):
        curve_from_occ(occ, -5.0, 1.0)
    periodic = _periodic_occ_curve(np.random.default_rng(3), 3, 3, True)
    with pytest.raises(ValueError, match="period"):
        curve_from_occ(periodic, 0.0, 2.0 * periodic.Period())


# ---------------------------------------------------------------------------
# the reference helpers themselves
# ---------------------------------------------------------------------------


def test_reference_derivatives_are_consistent():
    rng = np.random.default_rng(5)
    h = 1e-5
    curve = curve_to_occ(_random_curve(rng, 4, 3))
    u = np.linspace(-1.2, 2.6, 7)
    d2 = occ_curve_d2(curve, u)
    assert d2.shape == (7, 3, 3)
    # D0, D1 and D2 take different code paths in OCC: equal to rounding only
    np.testing.assert_allclose(occ_curve_d1(curve, u), d2[:, :2], rtol=0, atol=1e-13)
    np.testing.assert_allclose(occ_curve_d0(curve, u), d2[:, 0], rtol=0, atol=1e-13)
    assert occ_curve_d0(curve_to_occ(_random_curve(rng, 2, 2)), u).shape == (7, 2)

    surf = surface_to_occ(_random_surface(rng, 3, 3))
    u = rng.uniform(-1.0, 2.5, size=6)
    v = rng.uniform(0.6, 1.15, size=6)
    d = occ_surface_d2(surf, u, v)
    assert d.shape == (6, 6, 3)
    np.testing.assert_allclose(occ_surface_d1(surf, u, v), d[:, :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(occ_surface_d0(surf, u, v), d[:, 0], rtol=0, atol=1e-13)
    su_p, su_m = (
        occ_surface_d1(surf, u + h, v)[:, 1],
        occ_surface_d1(surf, u - h, v)[:, 1],
    )
    sv_p, sv_m = (
        occ_surface_d1(surf, u, v + h)[:, 2],
        occ_surface_d1(surf, u, v - h)[:, 2],
    )
    scale = np.abs(d[:, 3:]).max()
    # [P, Su, Sv, Suu, Svv, Suv]
    np.testing.assert_allclose(d[:, 3], (su_p - su_m) / (2 * h), atol=1e-5 * scale)
    np.testing.assert_allclose(d[:, 4], (sv_p - sv_m) / (2 * h), atol=1e-5 * scale)
    sv_up, sv_um = (
        occ_surface_d1(surf, u + h, v)[:, 2],
        occ_surface_d1(surf, u - h, v)[:, 2],
    )
    np.testing.assert_allclose(d[:, 5], (sv_up - sv_um) / (2 * h), atol=1e-5 * scale)


def test_reference_knot_insertion_keeps_geometry_and_input():
    rng = np.random.default_rng(6)
    for dim in (2, 3):
        curve = curve_to_occ(_random_curve(rng, 3, dim))
        before = _curve_snapshot(curve)
        poles, weights, knots = occ_insert_knot_curve(curve, 0.123, 2)
        assert _same_snapshot(before, _curve_snapshot(curve))
        assert len(knots) == len(before[3]) + 2 and knots.count(0.123) == 2
        refined = curve_to_occ(NurbsCurve(poles, knots, 3, weights))
        t = np.linspace(-1.3, 2.7, 200)
        np.testing.assert_allclose(
            occ_curve_d0(refined, t), occ_curve_d0(curve, t), atol=1e-13
        )

    surf = surface_to_occ(_random_surface(rng, 2, 3))
    before = _surface_snapshot(surf)
    poles, weights, ku, kv = occ_insert_knot_surface(surf, u=0.2, v=0.9, times=1)
    assert _same_snapshot(before, _surface_snapshot(surf))
    assert (
        poles.shape == (surf.NbUPoles() + 1, surf.NbVPoles() + 1, 3)
        and weights.shape == poles.shape[:2]
    )
    assert 0.2 in ku and 0.9 in kv
    refined = surface_to_occ(NurbsSurface(poles, ku, kv, 2, 3, weights))
    uu, vv = np.meshgrid(
        np.linspace(-1.3, 2.7, 15), np.linspace(0.5, 1.25, 15), indexing="ij"
    )
    np.testing.assert_allclose(
        occ_surface_d0(refined, uu, vv), occ_surface_d0(surf, uu, vv), atol=1e-13
    )
