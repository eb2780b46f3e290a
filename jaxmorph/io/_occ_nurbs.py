"""Conversion between OpenCASCADE B-spline geometry (``OCP``) and jaxmorph NURBS.

Conventions
-----------
* jaxmorph stores the *full* flat knot vector (repeated entries for
  multiplicity) as a tuple of Python floats; OCC stores distinct knots plus
  multiplicities in 1-based ``TColStd`` arrays.  Both directions convert
  between the two forms exactly (no arithmetic on knot values), so a clamped
  spline survives ``*_from_occ(*_to_occ(x))`` bit for bit.
* Control points are Euclidean in both libraries; weights are separate.
  A jaxmorph ``weights=None`` is a non-rational B-spline.
* OCC decides rationality itself: constant weights make a non-rational OCC
  B-spline (its ``Weights()`` is then ``None``), so a curve with all weights
  equal comes back from ``*_from_occ`` with ``weights=None`` -- the same
  geometry.
* ``*_from_occ`` always returns *clamped, non-periodic* data (first and last
  knot of multiplicity ``degree + 1``) with the original parameterization
  (same parameter -> same point).  Periodic and unclamped OCC splines are
  converted on a copy with ``SetNotPeriodic()`` + ``Segment(first, last)``;
  the input geometry is never modified.  ``Segment`` can fail silently
  (a range shorter than its tolerance gave a spline with too few poles and
  a different domain), so its result is checked before use.

Only :mod:`jaxmorph.io` imports OCP.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from OCP.Geom import Geom_BSplineCurve, Geom_BSplineSurface
from OCP.Geom2d import Geom2d_BSplineCurve
from OCP.gp import gp_Pnt, gp_Pnt2d
from OCP.TColgp import TColgp_Array1OfPnt, TColgp_Array1OfPnt2d, TColgp_Array2OfPnt
from OCP.TColStd import (
    TColStd_Array1OfInteger,
    TColStd_Array1OfReal,
    TColStd_Array2OfReal,
)

__all__ = ["curve_from_occ", "curve_to_occ", "surface_from_occ", "surface_to_occ"]

# Parametric tolerance handed to OCC's Segment (its own default,
# Precision::PConfusion()).  Segment snaps an end that lies within this
# distance of an existing knot onto that knot.
_SEGMENT_TOL = 1e-9


def _type_name(obj) -> str:
    cls = type(obj)
    return f"{cls.__module__}.{cls.__qualname__}"


# ---------------------------------------------------------------------------
# knot vectors
# ---------------------------------------------------------------------------


def _check_knots(knots, n: int, degree: int, what: str) -> tuple[float, ...]:
    """Validate a flat knot vector for ``n`` control points of ``degree``."""
    try:
        flat = tuple(float(k) for k in knots)
    except TypeError as exc:
        raise TypeError(
            f"{what}: knots must be a sequence of floats, got {_type_name(knots)}"
        ) from exc
    if len(flat) != n + degree + 1:
        raise ValueError(
            f"{what}: {len(flat)} knots for {n} control points of degree {degree}; "
            f"expected n + degree + 1 = {n + degree + 1}"
        )
    if not all(math.isfinite(k) for k in flat):
        raise ValueError(f"{what}: knots must be finite, got {flat}")
    if any(b < a for a, b in itertools.pairwise(flat)):
        raise ValueError(f"{what}: knots must be non-decreasing, got {flat}")
    if not flat[degree] < flat[n]:
        raise ValueError(f"{what}: empty parameter domain [{flat[degree]}, {flat[n]}]")
    return flat


def _check_degree(degree, n: int, what: str) -> int:
    if isinstance(degree, bool) or int(degree) != degree:
        raise TypeError(f"{what}: degree must be an int, got {degree!r}")
    degree = int(degree)
    if degree < 1:
        raise ValueError(f"{what}: degree must be >= 1, got {degree}")
    if n < degree + 1:
        raise ValueError(f"{what}: {n} control points are too few for degree {degree}")
    return degree


def _flat_to_occ(
    flat: tuple[float, ...],
) -> tuple[TColStd_Array1OfReal, TColStd_Array1OfInteger]:
    """Flat knot tuple -> OCC (distinct knots, multiplicities), 1-based."""
    distinct: list[float] = []
    mults: list[int] = []
    for k in flat:
        if distinct and k == distinct[-1]:
            mults[-1] += 1
        else:
            distinct.append(k)
            mults.append(1)
    knots_arr = TColStd_Array1OfReal(1, len(distinct))
    mults_arr = TColStd_Array1OfInteger(1, len(mults))
    for i, (k, m) in enumerate(zip(distinct, mults), start=1):
        knots_arr.SetValue(i, k)
        mults_arr.SetValue(i, m)
    return knots_arr, mults_arr


def _real_array1(values) -> TColStd_Array1OfReal:
    arr = TColStd_Array1OfReal(1, len(values))
    for i, w in enumerate(values, start=1):
        arr.SetValue(i, float(w))
    return arr


def _check_weights(weights, shape: tuple[int, ...], what: str) -> np.ndarray | None:
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != shape:
        raise ValueError(f"{what}: weights have shape {w.shape}, expected {shape}")
    if not np.all(np.isfinite(w)) or not np.all(w > 0.0):
        raise ValueError(f"{what}: weights must be finite and > 0")
    return w


# ---------------------------------------------------------------------------
# jaxmorph -> OCC
# ---------------------------------------------------------------------------


def curve_to_occ(curve) -> Geom_BSplineCurve | Geom2d_BSplineCurve:
    """Build an OCC B-spline curve from a :class:`jaxmorph.nurbs.NurbsCurve`.

    Returns a ``Geom2d_BSplineCurve`` for 2-D control points and a
    ``Geom_BSplineCurve`` for 3-D ones, rational when ``curve.weights`` is not
    ``None`` (OCC itself makes constant weights non-rational).  Non-periodic
    unclamped knot vectors are accepted (OCC supports them; the domain is
    ``knots[degree] .. knots[n]`` in both libraries).

    Raises ``TypeError``/``ValueError`` for malformed data and ``ValueError``
    carrying OCC's message when OCC refuses the data (e.g. an interior knot
    of multiplicity > degree, or degree > 25).
    """
    what = "curve_to_occ"
    for attr in ("control_points", "knots", "degree"):
        if not hasattr(curve, attr):
            raise TypeError(
                f"{what}: expected a NurbsCurve, got {_type_name(curve)} (no attribute {attr!r})"
            )
    cp = np.asarray(curve.control_points, dtype=np.float64)
    if cp.ndim != 2 or cp.shape[1] not in (2, 3):
        raise ValueError(
            f"{what}: control_points must have shape (n, 2) or (n, 3), got {cp.shape}"
        )
    if not np.all(np.isfinite(cp)):
        raise ValueError(f"{what}: control_points must be finite")
    n, dim = cp.shape
    degree = _check_degree(curve.degree, n, what)
    flat = _check_knots(curve.knots, n, degree, what)
    w = _check_weights(getattr(curve, "weights", None), (n,), what)

    knots_arr, mults_arr = _flat_to_occ(flat)
    if dim == 3:
        poles = TColgp_Array1OfPnt(1, n)
        for i, (x, y, z) in enumerate(cp.tolist(), start=1):
            poles.SetValue(i, gp_Pnt(x, y, z))
        cls = Geom_BSplineCurve
    else:
        poles = TColgp_Array1OfPnt2d(1, n)
        for i, (x, y) in enumerate(cp.tolist(), start=1):
            poles.SetValue(i, gp_Pnt2d(x, y))
        cls = Geom2d_BSplineCurve
    try:
        if w is None:
            return cls(poles, knots_arr, mults_arr, degree, False)
        return cls(poles, _real_array1(w.tolist()), knots_arr, mults_arr, degree, False)
    except Exception as exc:  # OCP's Standard_* exceptions derive from Exception only
        raise ValueError(
            f"{what}: OpenCASCADE refused the B-spline curve (degree {degree}, {n} poles, "
            f"knots {flat}): {type(exc).__name__}: {exc}"
        ) from exc


def surface_to_occ(surface) -> Geom_BSplineSurface:
    """Build an OCC ``Geom_BSplineSurface`` from a :class:`jaxmorph.nurbs.NurbsSurface`.

    ``control_points[i, j]`` becomes OCC pole ``(i + 1, j + 1)`` (row = u,
    column = v).  Rational when ``surface.weights`` is not ``None``.
    """
    what = "surface_to_occ"
    for attr in ("control_points", "knots_u", "knots_v", "degree_u", "degree_v"):
        if not hasattr(surface, attr):
            raise TypeError(
                f"{what}: expected a NurbsSurface, got {_type_name(surface)} (no attribute {attr!r})"
            )
    cp = np.asarray(surface.control_points, dtype=np.float64)
    if cp.ndim != 3 or cp.shape[2] != 3:
        raise ValueError(
            f"{what}: control_points must have shape (nu, nv, 3), got {cp.shape}"
        )
    if not np.all(np.isfinite(cp)):
        raise ValueError(f"{what}: control_points must be finite")
    nu, nv, _ = cp.shape
    degree_u = _check_degree(surface.degree_u, nu, what + " (u)")
    degree_v = _check_degree(surface.degree_v, nv, what + " (v)")
    flat_u = _check_knots(surface.knots_u, nu, degree_u, what + " (u)")
    flat_v = _check_knots(surface.knots_v, nv, degree_v, what + " (v)")
    w = _check_weights(getattr(surface, "weights", None), (nu, nv), what)

    poles = TColgp_Array2OfPnt(1, nu, 1, nv)
    for i, row in enumerate(cp.tolist(), start=1):
        for j, (x, y, z) in enumerate(row, start=1):
            poles.SetValue(i, j, gp_Pnt(x, y, z))
    ku, mu = _flat_to_occ(flat_u)
    kv, mv = _flat_to_occ(flat_v)
    try:
        if w is None:
            return Geom_BSplineSurface(
                poles, ku, kv, mu, mv, degree_u, degree_v, False, False
            )
        weights = TColStd_Array2OfReal(1, nu, 1, nv)
        for i, row in enumerate(w.tolist(), start=1):
            for j, wij in enumerate(row, start=1):
                weights.SetValue(i, j, wij)
        return Geom_BSplineSurface(
            poles, weights, ku, kv, mu, mv, degree_u, degree_v, False, False
        )
    except Exception as exc:  # OCP's Standard_* exceptions derive from Exception only
        raise ValueError(
            f"{what}: OpenCASCADE refused the B-spline surface (degrees ({degree_u}, {degree_v}), "
            f"{nu}x{nv} poles, knots_u {flat_u}, knots_v {flat_v}): {type(exc).__name__}: {exc}"
        ) from exc


# ---------------------------------------------------------------------------
# OCC -> jaxmorph
# ---------------------------------------------------------------------------


def _resolve_range(lo, hi, first, last, periodic: bool, period: float, what: str):
    """Validate a requested parameter range against an OCC domain [lo, hi].

    Returns ``(a, b, inside)`` where ``inside`` tells whether [a, b] lies in
    the base domain (for a periodic spline a range may also wrap around,
    covering at most one period).
    """
    a = lo if first is None else float(first)
    b = hi if last is None else float(last)
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{what}: parameter range must be finite, got [{a}, {b}]")
    if not b - a > 2.0 * _SEGMENT_TOL:
        # OCC's Segment silently returns a corrupt spline for such ranges.
        raise ValueError(
            f"{what}: parameter range [{a}, {b}] is empty or shorter than {2.0 * _SEGMENT_TOL}"
        )
    inside = a >= lo - _SEGMENT_TOL and b <= hi + _SEGMENT_TOL
    if inside:
        a, b = max(a, lo), min(b, hi)
    elif not periodic:
        raise ValueError(
            f"{what}: parameter range [{a}, {b}] is outside the spline's domain [{lo}, {hi}]"
        )
    elif b - a > period + _SEGMENT_TOL:
        raise ValueError(
            f"{what}: parameter range [{a}, {b}] is longer than the period {period}"
        )
    return a, b, inside


def _clamped(mult_first: int, mult_last: int, degree: int) -> bool:
    return mult_first == degree + 1 and mult_last == degree + 1


def _segmented_knots(flat, n, degree, a, b, period, what) -> tuple[float, ...]:
    """Verify what OCC's Segment produced and return the flat knots on [a, b].

    Segment can fail silently, so the result is checked.  For a range that
    wraps around the period, OCC may hand back the same piece shifted by a
    multiple of the period (seen for surfaces); the knots are then shifted
    back so that the parameterization is the requested one.
    """
    flat = tuple(float(k) for k in flat)
    ok = (
        len(flat) == n + degree + 1
        and flat[0] == flat[degree]
        and flat[n] == flat[n + degree]
        and flat[degree] < flat[n]
    )
    if ok and math.isfinite(period):
        shift = round((flat[0] - a) / period) * period
        if shift != 0.0:
            flat = tuple(k - shift for k in flat)
    if not (
        ok and abs(flat[0] - a) <= _SEGMENT_TOL and abs(flat[-1] - b) <= _SEGMENT_TOL
    ):
        raise RuntimeError(
            f"{what}: OpenCASCADE's Segment({a}, {b}) produced an inconsistent B-spline "
            f"(degree {degree}, {n} poles, knots {flat})"
        )
    return flat


def _curve_flat_knots(geom) -> tuple[float, ...]:
    return tuple(float(k) for k in geom.KnotSequence())


def curve_from_occ(geom_curve, first=None, last=None):
    """Convert an OCC ``Geom_BSplineCurve`` / ``Geom2d_BSplineCurve`` to a ``NurbsCurve``.

    ``first``/``last`` default to the curve's ``FirstParameter()`` /
    ``LastParameter()``.  The result is clamped and non-periodic, has the
    same parameterization as the input on ``[first, last]`` and equals it
    pointwise (to rounding).  Periodic and unclamped inputs, and explicit
    sub-ranges, are handled on a copy with ``SetNotPeriodic()`` +
    ``Segment(first, last)``; for a periodic curve the range may also wrap
    around the period (at most one period long).  A clamped input with its
    full range is read as is, so ``curve_from_occ(curve_to_occ(c))``
    reproduces ``c`` exactly.

    OCC's ``Segment`` snaps an end within 1e-9 of a knot onto the knot, so
    the returned domain may differ from ``[first, last]`` by up to 1e-9.
    """
    from ..nurbs import NurbsCurve

    what = "curve_from_occ"
    if isinstance(geom_curve, Geom_BSplineCurve):
        is_2d = False
    elif isinstance(geom_curve, Geom2d_BSplineCurve):
        is_2d = True
    else:
        raise TypeError(
            f"{what}: expected an OCP Geom_BSplineCurve or Geom2d_BSplineCurve, got "
            f"{_type_name(geom_curve)}; convert other curves first, e.g. with "
            "GeomConvert.CurveToBSplineCurve_s / Geom2dConvert.CurveToBSplineCurve_s"
        )

    degree = int(geom_curve.Degree())
    lo, hi = geom_curve.FirstParameter(), geom_curve.LastParameter()
    periodic = bool(geom_curve.IsPeriodic())
    period = geom_curve.Period() if periodic else math.inf
    a, b, inside = _resolve_range(lo, hi, first, last, periodic, period, what)

    geom = geom_curve
    full = a == lo and b == hi
    clamped = not periodic and _clamped(
        geom_curve.Multiplicity(1),
        geom_curve.Multiplicity(geom_curve.NbKnots()),
        degree,
    )
    if not (clamped and full):
        geom = geom_curve.Copy()  # pybind11 hands back the most derived type
        try:
            if inside:
                geom.SetNotPeriodic()
                geom.Segment(a, b, _SEGMENT_TOL)
            else:  # wrapping range on a periodic curve
                geom.Segment(a, b, _SEGMENT_TOL)
                geom.SetNotPeriodic()
        except Exception as exc:
            raise ValueError(
                f"{what}: OpenCASCADE could not segment the curve to [{a}, {b}]: {type(exc).__name__}: {exc}"
            ) from exc
        knots = _segmented_knots(
            geom.KnotSequence(), geom.NbPoles(), degree, a, b, period, what
        )
    else:
        knots = _curve_flat_knots(geom)

    if is_2d:
        cp = np.array([p.Coord() for p in geom.Poles()], dtype=np.float64).reshape(
            -1, 2
        )
    else:
        cp = np.array([p.Coord() for p in geom.Poles()], dtype=np.float64).reshape(
            -1, 3
        )
    weights = None
    if geom.IsRational():
        weights = np.array(list(geom.Weights()), dtype=np.float64)
    return NurbsCurve(
        control_points=cp,
        knots=knots,
        degree=degree,
        weights=weights,
    )


def surface_from_occ(geom_surface, u_range=None, v_range=None):
    """Convert an OCC ``Geom_BSplineSurface`` to a ``NurbsSurface``.

    ``u_range``/``v_range`` are ``(first, last)`` pairs defaulting to the
    surface's ``Bounds()``.  The result is clamped and non-periodic in both
    directions, with the original parameterization.  Periodic / unclamped
    directions and sub-ranges are handled on a copy with
    ``SetUNotPeriodic()``/``SetVNotPeriodic()`` + ``Segment(u1, u2, v1, v2)``.
    A clamped surface with its full bounds is read as is (exact round trip).

    OCC's ``IsURational()``/``IsVRational()`` flags are confusing (weights
    varying along the u index set ``IsVRational``); the surface is treated as
    rational when either is set.
    """
    from ..nurbs import NurbsSurface

    what = "surface_from_occ"
    if not isinstance(geom_surface, Geom_BSplineSurface):
        raise TypeError(
            f"{what}: expected an OCP Geom_BSplineSurface, got {_type_name(geom_surface)}; "
            "convert other surfaces first, e.g. with GeomConvert.SurfaceToBSplineSurface_s"
        )
    s = geom_surface
    du, dv = int(s.UDegree()), int(s.VDegree())
    ulo, uhi, vlo, vhi = s.Bounds()
    uper, vper = bool(s.IsUPeriodic()), bool(s.IsVPeriodic())
    u_first, u_last = (None, None) if u_range is None else u_range
    v_first, v_last = (None, None) if v_range is None else v_range
    u_period = s.UPeriod() if uper else math.inf
    v_period = s.VPeriod() if vper else math.inf
    u1, u2, u_inside = _resolve_range(
        ulo, uhi, u_first, u_last, uper, u_period, what + " (u)"
    )
    v1, v2, v_inside = _resolve_range(
        vlo, vhi, v_first, v_last, vper, v_period, what + " (v)"
    )

    u_ok = not uper and _clamped(s.UMultiplicity(1), s.UMultiplicity(s.NbUKnots()), du)
    v_ok = not vper and _clamped(s.VMultiplicity(1), s.VMultiplicity(s.NbVKnots()), dv)
    full = (u1, u2, v1, v2) == (ulo, uhi, vlo, vhi)
    if not (u_ok and v_ok and full):
        s = geom_surface.Copy()
        try:
            if u_inside:
                s.SetUNotPeriodic()
            if v_inside:
                s.SetVNotPeriodic()
            s.Segment(u1, u2, v1, v2, _SEGMENT_TOL, _SEGMENT_TOL)
            s.SetUNotPeriodic()
            s.SetVNotPeriodic()
        except Exception as exc:
            raise ValueError(
                f"{what}: OpenCASCADE could not segment the surface to u [{u1}, {u2}], "
                f"v [{v1}, {v2}]: {type(exc).__name__}: {exc}"
            ) from exc
        knots_u = _segmented_knots(
            s.UKnotSequence(), s.NbUPoles(), du, u1, u2, u_period, what + " (u)"
        )
        knots_v = _segmented_knots(
            s.VKnotSequence(), s.NbVPoles(), dv, v1, v2, v_period, what + " (v)"
        )
    else:
        knots_u = tuple(float(k) for k in s.UKnotSequence())
        knots_v = tuple(float(k) for k in s.VKnotSequence())

    nu, nv = s.NbUPoles(), s.NbVPoles()
    pole = s.Pole
    cp = np.array(
        [[pole(i, j).Coord() for j in range(1, nv + 1)] for i in range(1, nu + 1)],
        dtype=np.float64,
    ).reshape(nu, nv, 3)
    weights = None
    if s.IsURational() or s.IsVRational():
        weight = s.Weight
        weights = np.array(
            [[weight(i, j) for j in range(1, nv + 1)] for i in range(1, nu + 1)],
            dtype=np.float64,
        ).reshape(nu, nv)
    return NurbsSurface(
        control_points=cp,
        knots_u=knots_u,
        knots_v=knots_v,
        degree_u=du,
        degree_v=dv,
        weights=weights,
    )
