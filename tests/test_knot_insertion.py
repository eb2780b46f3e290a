"""Knot insertion against OCC's InsertKnot / InsertUKnot / InsertVKnot."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from nurbs_cases import bbox_diagonal, random_curve, random_surface
from occ_reference import occ_curve_d0, occ_insert_knot_curve, occ_insert_knot_surface, occ_surface_d0

from jaxmorph.io import curve_to_occ, surface_to_occ


def _new_knot(rng, lo, hi, existing):
    """A fresh knot value strictly inside (lo, hi), away from existing knots."""
    while True:
        k = float(rng.uniform(lo, hi))
        if min(abs(k - e) for e in existing) > 1e-3 * (hi - lo):
            return k


@pytest.mark.parametrize("degree,dim,rational", [(1, 3, False), (2, 2, True), (3, 3, True),
                                                 (4, 2, False), (5, 3, True), (7, 3, True)])
def test_curve_insert_knot_equals_occ(degree, dim, rational):
    rng = np.random.default_rng(degree * 7 + dim)
    curve = random_curve(rng, degree, dim=dim, rational=rational)
    lo, hi = curve.domain
    u_new = _new_knot(rng, lo, hi, curve.knots)
    times = max(1, degree - 1)
    refined = curve.insert_knot(u_new, times)
    poles, weights, knots = occ_insert_knot_curve(curve_to_occ(curve), u_new, times)
    diag = bbox_diagonal(curve.control_points)
    assert refined.knots == knots
    np.testing.assert_allclose(refined.control_points, poles, rtol=0, atol=1e-13 * diag)
    if rational:
        np.testing.assert_allclose(refined.weights, weights, rtol=1e-13)
    else:
        assert refined.weights is None
    # the same geometry: the refined curve (jaxmorph) against the input (OCC; compiling
    # jaxmorph's evaluation of the input too cost as much as the rest of the test)
    t = np.linspace(lo, hi, 2001)
    assert np.max(np.abs(refined.evaluate(t) - occ_curve_d0(curve_to_occ(curve), t))) <= 1e-13 * diag


def test_curve_insert_existing_knot_raises_multiplicity():
    rng = np.random.default_rng(3)
    curve = random_curve(rng, 4, rational=True, n=9)
    lo, hi = curve.domain
    interior = [k for k in curve.knots if lo < k < hi]
    k = interior[0]
    mult = curve.knots.count(k)
    refined = curve.insert_knot(k, 4 - mult)
    assert refined.knots.count(k) == 4
    poles, weights, knots = occ_insert_knot_curve(curve_to_occ(curve), k, 4 - mult)
    diag = bbox_diagonal(curve.control_points)
    np.testing.assert_allclose(refined.control_points, poles, atol=1e-13 * diag, rtol=0)
    np.testing.assert_allclose(refined.weights, weights, rtol=1e-13)
    with pytest.raises(ValueError, match="multiplicity 5, more than the degree 4"):
        refined.insert_knot(k)


@pytest.mark.parametrize("direction", ["u", "v"])
@pytest.mark.parametrize("rational", [True, False])
def test_surface_insert_knot_equals_occ(direction, rational):
    rng = np.random.default_rng(5 + rational + (direction == "v") * 2)
    surf = random_surface(rng, 3, 2, rational)
    (u0, u1), (v0, v1) = surf.domain
    if direction == "u":
        k = _new_knot(rng, u0, u1, surf.knots_u)
        refined = surf.insert_knot(u=k, times=2)
        ref = occ_insert_knot_surface(surface_to_occ(surf), u=k, times=2)
    else:
        k = _new_knot(rng, v0, v1, surf.knots_v)
        refined = surf.insert_knot(v=k, times=2)
        ref = occ_insert_knot_surface(surface_to_occ(surf), v=k, times=2)
    poles, weights, knots_u, knots_v = ref
    diag = bbox_diagonal(surf.control_points)
    assert refined.knots_u == knots_u and refined.knots_v == knots_v
    np.testing.assert_allclose(refined.control_points, poles, atol=1e-13 * diag, rtol=0)
    if rational:
        np.testing.assert_allclose(refined.weights, weights, rtol=1e-13)
    uu, vv = np.meshgrid(np.linspace(u0, u1, 41), np.linspace(v0, v1, 37), indexing="ij")
    on_input = occ_surface_d0(surface_to_occ(surf), uu, vv).reshape(uu.shape + (3,))  # OCC, as above
    assert np.max(np.abs(refined.evaluate(uu, vv) - on_input)) <= 1e-13 * diag


def test_insert_knot_is_differentiable_in_control_points():
    rng = np.random.default_rng(8)
    curve = random_curve(rng, 3, rational=True)
    lo, hi = curve.domain
    k = _new_knot(rng, lo, hi, curve.knots)
    t = np.linspace(lo, hi, 13)

    def through_insertion(points):
        c = type(curve)(points, curve.knots, curve.degree, curve.weights)
        return c.insert_knot(k).evaluate(t)

    def direct(points):
        return type(curve)(points, curve.knots, curve.degree, curve.weights).evaluate(t)

    j1 = jax.jacfwd(through_insertion)(curve.control_points)
    j2 = jax.jacfwd(direct)(curve.control_points)
    np.testing.assert_allclose(j1, j2, atol=1e-13)


def test_insert_knot_bad_arguments():
    rng = np.random.default_rng(9)
    curve = random_curve(rng, 3)
    surf = random_surface(rng, 2, 2)
    lo, hi = curve.domain
    with pytest.raises(ValueError, match="strictly inside the domain"):
        curve.insert_knot(hi)
    with pytest.raises(ValueError, match="strictly inside the domain"):
        curve.insert_knot(lo - 1.0)
    with pytest.raises(ValueError, match="times must be a positive int"):
        curve.insert_knot(0.5 * (lo + hi), 0)
    with pytest.raises(ValueError, match="exactly one of u= and v="):
        surf.insert_knot(u=1.0, v=1.0)
    with pytest.raises(ValueError, match="exactly one of u= and v="):
        surf.insert_knot()
