"""Degree elevation against OCC's Geom_BSplineCurve / Geom_BSplineSurface.IncreaseDegree."""

from __future__ import annotations

import numpy as np
import pytest
from nurbs_cases import bbox_diagonal, random_curve, random_surface
from occ_reference import occ_curve_d0, occ_surface_d0

from jaxmorph.io import curve_from_occ, curve_to_occ, surface_from_occ, surface_to_occ
from jaxmorph.nurbs import (
    KnotVector,
    elevate_curve,
    elevate_surface,
    refine_curve,
    refine_surface,
    refinement_matrix,
)


@pytest.mark.parametrize("degree,times,rational", [(1, 2, False), (2, 1, True), (3, 1, True),
                                                   (3, 2, False), (5, 1, True)])
def test_curve_elevation_equals_occ(degree, times, rational):
    rng = np.random.default_rng(10 * degree + times)
    curve = random_curve(rng, degree, rational=rational)
    mine = elevate_curve(curve, times)
    occ = curve_to_occ(curve)
    occ.IncreaseDegree(degree + times)
    ref = curve_from_occ(occ)
    diag = bbox_diagonal(curve.control_points)
    assert mine.degree == ref.degree == degree + times
    assert mine.knots == pytest.approx(ref.knots, abs=1e-15)
    np.testing.assert_allclose(mine.control_points, ref.control_points, rtol=0, atol=1e-12 * diag)
    if rational:
        np.testing.assert_allclose(mine.weights, ref.weights, rtol=1e-12)
    # the same geometry: the elevated curve (jaxmorph) against the input evaluated by OCC
    # (an independent reference, and one jaxmorph kernel fewer to compile)
    t = np.linspace(*curve.domain, 1001)
    assert np.abs(mine.evaluate(t) - occ_curve_d0(curve_to_occ(curve), t)).max() <= 1e-13 * diag


@pytest.mark.parametrize("degrees,times,rational", [((1, 1), (2, 2), False), ((2, 1), (1, 2), True),
                                                    ((3, 2), (0, 1), False)])
def test_surface_elevation_equals_occ(degrees, times, rational):
    rng = np.random.default_rng(sum(degrees) + 7 * sum(times))
    surface = random_surface(rng, *degrees, rational=rational)
    mine = elevate_surface(surface, *times)
    occ = surface_to_occ(surface)
    occ.IncreaseDegree(degrees[0] + times[0], degrees[1] + times[1])
    ref = surface_from_occ(occ)
    diag = bbox_diagonal(surface.control_points)
    assert (mine.degree_u, mine.degree_v) == (ref.degree_u, ref.degree_v)
    assert mine.knots_u == pytest.approx(ref.knots_u, abs=1e-15)
    assert mine.knots_v == pytest.approx(ref.knots_v, abs=1e-15)
    np.testing.assert_allclose(mine.control_points, ref.control_points, rtol=0, atol=1e-12 * diag)
    if rational:
        np.testing.assert_allclose(mine.weights, ref.weights, rtol=1e-12)
    (u0, u1), (v0, v1) = surface.domain
    u, v = np.meshgrid(np.linspace(u0, u1, 41), np.linspace(v0, v1, 37), indexing="ij")
    on_input = occ_surface_d0(surface_to_occ(surface), u, v).reshape(u.shape + (3,))  # OCC, as above
    assert np.abs(mine.evaluate(u, v) - on_input).max() <= 1e-13 * diag


def test_refinement_with_new_knots_and_degree_keeps_the_surface():
    rng = np.random.default_rng(5)
    surface = random_surface(rng, 1, 2, rational=True)
    (u0, u1), (v0, v1) = surface.domain
    kv_u = surface.knot_vector_u
    values, mults = kv_u.distinct()
    knots = [k for k, m in zip(values, mults) for _ in range(m + 2)]
    knots = sorted(knots + [u0 + 0.3 * (u1 - u0), u0 + 0.71 * (u1 - u0)])
    new_u = KnotVector(tuple(knots), 3, len(knots) - 4)
    refined = refine_surface(surface, new_u, surface.knot_vector_v)
    u, v = np.meshgrid(np.linspace(u0, u1, 53), np.linspace(v0, v1, 29), indexing="ij")
    diag = bbox_diagonal(surface.control_points)
    on_input = occ_surface_d0(surface_to_occ(surface), u, v).reshape(u.shape + (3,))  # OCC, as above
    assert np.abs(refined.evaluate(u, v) - on_input).max() <= 1e-13 * diag
    with pytest.raises(ValueError, match="lower than"):
        refinement_matrix(new_u, kv_u)  # coarser: impossible
    fewer = KnotVector(tuple(knots[:5] + knots[6:]), 3, len(knots) - 5)  # a knot dropped
    with pytest.raises(ValueError, match="does not contain"):
        refinement_matrix(new_u, fewer)


def test_refinement_with_new_knots_and_degree_keeps_the_curve():
    rng = np.random.default_rng(6)
    curve = random_curve(rng, 2, rational=True)
    t0, t1 = curve.domain
    values, mults = curve.knot_vector.distinct()
    knots = sorted([k for k, m in zip(values, mults) for _ in range(m + 1)]
                   + [t0 + 0.37 * (t1 - t0), t0 + 0.8 * (t1 - t0)])
    refined = refine_curve(curve, KnotVector(tuple(knots), 3, len(knots) - 4))
    assert refined.degree == 3 and refined.control_points.shape[0] == len(knots) - 4
    t = np.linspace(t0, t1, 1001)
    diag = bbox_diagonal(curve.control_points)
    assert np.abs(refined.evaluate(t) - occ_curve_d0(curve_to_occ(curve), t)).max() <= 1e-13 * diag
