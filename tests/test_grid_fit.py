"""`jaxmorph.nurbs.fit_curve`: least-squares B-spline fits (used for the RAE 2822 airfoil).

References: a known B-spline sampled at known parameters (the fit must give
it back), OpenCASCADE for the point-to-curve distances, scipy's
``make_lsq_spline`` for the unconstrained least-squares solution.
"""

from __future__ import annotations

import numpy as np
import pytest
from OCP.Geom2dAPI import Geom2dAPI_ProjectPointOnCurve
from OCP.gp import gp_Pnt2d
from scipy.interpolate import make_lsq_spline

from jaxmorph.io import curve_to_occ
from jaxmorph.nurbs import NurbsCurve, fit_curve

KNOTS = np.array([0, 0, 0, 0, 0.2, 0.5, 0.7, 1, 1, 1, 1.0])


@pytest.fixture(scope="module")
def known():
    rng = np.random.default_rng(1)
    curve = NurbsCurve(rng.normal(size=(7, 2)), KNOTS, 3)
    t = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0, 1, 60)]))
    return curve, t, np.asarray(curve.evaluate(t))


def test_recovers_a_curve_from_its_samples(known):
    curve, t, q = known
    fit = fit_curve(q, 7, 3, parameters=t, knots=KNOTS, iterations=0)
    np.testing.assert_allclose(np.asarray(fit.curve.control_points), np.asarray(curve.control_points),
                               atol=1e-12)
    assert fit.max_error < 1e-13
    # parameter correction keeps an exact fit exact
    again = fit_curve(q, 7, 3, parameters=t, knots=KNOTS, iterations=5)
    assert again.max_error < 1e-13


def test_interior_least_squares_matches_scipy(known):
    """With the end points interpolated the rest is plain least squares: scipy on the residual."""
    _, t, q = known
    rng = np.random.default_rng(2)
    noisy = q + np.concatenate([[[0, 0]], 1e-3 * rng.normal(size=(q.shape[0] - 2, 2)), [[0, 0]]])
    fit = fit_curve(noisy, 7, 3, parameters=t, knots=KNOTS, iterations=0)
    p = np.asarray(fit.curve.control_points)
    np.testing.assert_array_equal(p[0], noisy[0])
    np.testing.assert_array_equal(p[-1], noisy[-1])
    # scipy, with a huge weight on the end points, solves the same constrained problem
    w = np.ones(t.size)
    w[[0, -1]] = 1e8
    ref = make_lsq_spline(t, noisy, KNOTS, k=3, w=w)
    np.testing.assert_allclose(p, ref.c, atol=1e-7)


def test_tangent_constraint_and_errors_are_distances():
    s = np.linspace(0, np.pi, 40)
    q = np.stack([1 - np.cos(s), np.sin(s)], axis=1)  # a half circle from (0, 0), vertical tangent
    fit = fit_curve(q, 8, 3, start_tangent=(0, 1), end_tangent=(0, -1))
    p = np.asarray(fit.curve.control_points)
    assert p[1, 0] == p[0, 0] and p[1, 1] > 0  # P1 = P0 + a (0, 1), a > 0
    assert abs(p[-2, 0] - p[-1, 0]) < 1e-15
    occ = curve_to_occ(fit.curve)
    dist = []
    for x in q[1:-1]:
        proj = Geom2dAPI_ProjectPointOnCurve(gp_Pnt2d(*x), occ)
        dist.append(proj.LowerDistance())
    np.testing.assert_allclose(fit.errors[1:-1], dist, atol=1e-12)
    assert fit.max_error < 1e-3


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_control_points=3), "n_control_points"),
    (dict(n_control_points=8, degree=0), "degree"),
    (dict(n_control_points=8, parameterization="arc"), "parameterization"),
    (dict(n_control_points=8, start_tangent=(0, 0)), "start_tangent"),
    (dict(n_control_points=8, knots=np.zeros(12)), "knots"),
])
def test_bad_arguments(kwargs, match):
    q = np.stack([np.linspace(0, 1, 20), np.linspace(0, 1, 20) ** 2], axis=1)
    with pytest.raises(ValueError, match=match):
        fit_curve(q, **kwargs)
