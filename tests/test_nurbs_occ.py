"""NURBS values and derivatives against OpenCASCADE (Geom_BSplineSurface/Curve).

Tolerances (issue #2): values <= 1e-12 of the bounding-box diagonal; first
derivatives <= 1e-10 and second derivatives <= 1e-8 of the largest
derivative magnitude over the sampled points.  Parameters are random plus
every knot inside the domain (where OCC and jaxmorph both take the span on
the right, except at the domain end).
"""

from __future__ import annotations

import numpy as np
import pytest
from nurbs_cases import (
    bbox_diagonal,
    random_curve,
    random_surface,
    sample_curve_params,
    sample_surface_params,
)
from occ_reference import (
    occ_curve_d0,
    occ_curve_d2,
    occ_surface_d0,
    occ_surface_d2,
)

from jaxmorph.io import curve_to_occ, surface_to_occ
from jaxmorph.nurbs import _eval

N_POINTS = 10_000

# Degrees 1-5 in each direction: every degree appears in u and in v, rational and not, and
# degree 1 (second derivatives zero, or from the weights only) in each direction.  Each case
# compiles three kernels per surface kernel (~10 s for degree 5 x 5), so equal degrees appear
# only twice (1 x 1 rational, 2 x 2 polynomial): p != q also catches an exchange of u and v.
SURFACE_CASES = [
    (1, 1, True), (1, 4, False), (2, 3, True), (3, 5, False),
    (4, 2, True), (5, 1, True), (2, 2, False),
]
# Degrees 1-9, one case each (each case compiles its own kernels), 3-D and 2-D alternating;
# each dimension has rational and polynomial cases at low and high degree, and degree 1 is
# tested both polynomial (C'' = 0) and rational (C'' from the weights only).
CURVE_CASES = [(1, 3, False), (1, 2, True), (2, 2, True), (3, 3, True), (4, 2, False),
               (5, 3, False), (6, 2, True), (7, 3, True), (8, 2, False), (9, 3, True)]


@pytest.fixture(params=[False, True], ids=["cox-de-boor", "power-form"])
def surface_kernel(request, monkeypatch):
    """Force one of the two surface kernels (the choice is made at trace time)."""
    monkeypatch.setattr(_eval, "POWER_FORM", request.param)
    _eval.surface_derivatives.clear_cache()
    yield request.param
    _eval.surface_derivatives.clear_cache()


def _rel_max(a, b, scale):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / scale)


@pytest.mark.parametrize("degree_u,degree_v,rational", SURFACE_CASES)
def test_surface_matches_occ(degree_u, degree_v, rational, surface_kernel):
    rng = np.random.default_rng(100 * degree_u + 10 * degree_v + rational)
    surf = random_surface(rng, degree_u, degree_v, rational)
    geom = surface_to_occ(surf)
    u, v = sample_surface_params(rng, surf, N_POINTS)

    ref = occ_surface_d2(geom, u, v)  # [S, Su, Sv, Suu, Svv, Suv]
    ref0 = occ_surface_d0(geom, u, v)
    diag = bbox_diagonal(surf.control_points)

    values = np.asarray(surf.evaluate(u, v))
    assert values.shape == (N_POINTS, 3)
    assert _rel_max(values, ref0, diag) <= 1e-12

    d1 = np.asarray(surf.derivatives(u, v, 1))
    assert d1.shape == (N_POINTS, 2, 2, 3)
    assert _rel_max(d1[:, 0, 0], ref0, diag) <= 1e-12
    first_ref = np.stack([ref[:, 1], ref[:, 2]], 1)
    first = np.stack([d1[:, 1, 0], d1[:, 0, 1]], 1)
    assert _rel_max(first, first_ref, np.abs(first_ref).max()) <= 1e-10

    d2 = np.asarray(surf.derivatives(u, v, 2))
    assert d2.shape == (N_POINTS, 3, 3, 3)
    second_ref = np.stack([ref[:, 3], ref[:, 4], ref[:, 5]], 1)
    second = np.stack([d2[:, 2, 0], d2[:, 0, 2], d2[:, 1, 1]], 1)
    assert _rel_max(second, second_ref, np.abs(second_ref).max()) <= 1e-8
    # the order-2 call gives the same first derivatives as the order-1 call
    assert _rel_max(d2[:, :2, :2], d1, np.abs(first_ref).max()) <= 1e-12


@pytest.mark.parametrize("degree,dim,rational", CURVE_CASES)
def test_curve_matches_occ(degree, dim, rational):
    rng = np.random.default_rng(1000 + 10 * degree + dim)
    curve = random_curve(rng, degree, dim=dim, rational=rational)
    geom = curve_to_occ(curve)
    u = sample_curve_params(rng, curve, N_POINTS)
    ref = occ_curve_d2(geom, u)
    ref0 = occ_curve_d0(geom, u)
    diag = bbox_diagonal(curve.control_points)

    values = np.asarray(curve.evaluate(u))
    assert values.shape == (N_POINTS, dim)
    assert _rel_max(values, ref0, diag) <= 1e-12

    d = np.asarray(curve.derivatives(u, 2))
    assert d.shape == (N_POINTS, 3, dim)
    assert _rel_max(d[:, 0], ref0, diag) <= 1e-12
    assert _rel_max(d[:, 1], ref[:, 1], np.abs(ref[:, 1]).max()) <= 1e-10
    # a non-rational degree-1 curve has C'' = 0: then measure against |C'|
    scale2 = np.abs(ref[:, 2]).max() or np.abs(ref[:, 1]).max()
    assert _rel_max(d[:, 2], ref[:, 2], scale2) <= 1e-8


@pytest.mark.parametrize("dim", [2, 3])
def test_unclamped_curve_and_its_clamped_form_match_occ(dim):
    rng = np.random.default_rng(7 + dim)
    curve = random_curve(rng, 3, dim=dim, rational=True, clamped=False)
    assert curve.knots[0] < curve.knots[3]  # really unclamped
    geom = curve_to_occ(curve)  # OCC accepts unclamped non-periodic data
    u = sample_curve_params(rng, curve, 2000)
    ref = occ_curve_d0(geom, u)
    diag = bbox_diagonal(curve.control_points)
    assert _rel_max(curve.evaluate(u), ref, diag) <= 1e-12
    clamped = curve.clamped()
    p = clamped.degree
    assert clamped.knots[: p + 1] == (curve.domain[0],) * (p + 1)
    assert clamped.knots[-p - 1 :] == (curve.domain[1],) * (p + 1)
    assert clamped.domain == curve.domain
    assert _rel_max(clamped.evaluate(u), ref, diag) <= 1e-12
    # the clamped curve interpolates its end poles
    np.testing.assert_allclose(clamped.evaluate(curve.domain[0]), clamped.control_points[0],
                               atol=1e-13 * diag)


def test_unclamped_surface_clamped_form_matches_occ():
    from nurbs_cases import random_knots

    from jaxmorph import NurbsSurface

    rng = np.random.default_rng(11)
    nu, nv = 7, 6
    surf = NurbsSurface(rng.normal(size=(nu, nv, 3)), random_knots(rng, nu, 3, clamped=False),
                        random_knots(rng, nv, 2, clamped=False), 3, 2,
                        rng.uniform(0.5, 2.0, size=(nu, nv)))
    geom = surface_to_occ(surf)
    u, v = sample_surface_params(rng, surf, 2000)
    ref = occ_surface_d0(geom, u, v)
    diag = bbox_diagonal(surf.control_points)
    assert _rel_max(surf.evaluate(u, v), ref, diag) <= 1e-12
    clamped = surf.clamped()
    assert clamped.domain == surf.domain
    assert _rel_max(clamped.evaluate(u, v), ref, diag) <= 1e-12
