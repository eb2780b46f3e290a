"""2-D surface grid: the RAE 2822 SU2 airfoil marker on a NURBS fit of rae2822.dat (issue 7).

References: OpenCASCADE's 2-D point projection (`Geom2dAPI_ProjectPointOnCurve`)
for the distances of the updated nodes to the morphed curves, central finite
differences for ``jax.jacfwd``, the data points themselves for the fit.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from occ_reference import occ_curve_d0
from OCP.Geom2dAPI import Geom2dAPI_ProjectPointOnCurve
from OCP.gp import gp_Pnt2d

import jaxmorph as jm
from jaxmorph.grid import ProjectedCurveGrid, ProjectionError, StaleCacheError, project_curve_grid
from jaxmorph.io import curve_to_occ, read_surface_grid
from jaxmorph.nurbs import NurbsCurve, fit_curve

DATA = Path(__file__).parent / "data"
CHORD_TOL = 1e-12


@pytest.fixture(scope="module")
def airfoil():
    """Upper and lower NURBS (10 control points each, LE and TE shared) and the fits."""
    d = np.loadtxt(DATA / "rae2822.dat", skiprows=1)
    le = int(np.argmin(d[:, 0]))
    upper, lower = d[:le + 1][::-1], d[le:]
    fu = fit_curve(upper, 10, 3, start_tangent=(0.0, 1.0))
    fl = fit_curve(lower, 10, 3, start_tangent=(0.0, -1.0))
    return fu, fl, upper, lower


@pytest.fixture(scope="module")
def marker():
    return read_surface_grid(DATA / "mesh_RAE2822_turb.su2", marker="AIRFOIL")


@pytest.fixture(scope="module")
def projected(airfoil, marker):
    fu, fl, _, _ = airfoil
    with pytest.warns(UserWarning, match="farther than tolerance"):
        grid = project_curve_grid([fu.curve, fl.curve], marker.points, on_error="warn")
    return grid


# the same handles as a designer would put on an airfoil: two per side, LE and TE fixed
HANDLES = np.array([[0.3, 0.06], [0.3, -0.06], [0.7, 0.04], [0.7, -0.03]])
FIXED = np.array([[0.0, 0.0], [1.0, 0.0]])
B = np.array([0.0, 0.01, 0.0, -0.005, 0.0, 0.004, 0.0, 0.002])


def _morphed(curves, b):
    morph = jm.MultiStepMorph([jm.MorphStep(HANDLES, "wendland_c2", 0.5, fixed=FIXED)])
    out = []
    for c in curves:
        p = morph(c.control_points, [jnp.reshape(b, (4, 2))]).points
        out.append(NurbsCurve(p, c.knots, c.degree, c.weights))
    return out


def _occ_distance(curves, x) -> np.ndarray:
    """Distance of each point to the nearest curve: OCC perpendicular feet and the curve ends."""
    occ = [curve_to_occ(c) for c in curves]
    ends = np.concatenate([occ_curve_d0(o, c.domain) for o, c in zip(occ, curves)])
    out = np.empty(x.shape[0])
    for i, p in enumerate(x):
        best = float(np.min(np.linalg.norm(ends - p, axis=1)))
        for c in occ:
            proj = Geom2dAPI_ProjectPointOnCurve(gp_Pnt2d(*p), c)
            if proj.NbPoints():
                best = min(best, proj.LowerDistance())
        out[i] = best
    return out


def test_fit_error_of_rae2822(airfoil):
    """10 control points per side (the paper): the fit error, reported; ends and LE tangent shared."""
    fu, fl, upper, lower = airfoil
    print(f"\nRAE 2822 fit, 10 control points per side: max error upper {fu.max_error:.3e}, "
          f"lower {fl.max_error:.3e} (chord 1); rms {fu.rms_error:.2e} / {fl.rms_error:.2e}")
    assert fu.max_error < 3e-4 and fl.max_error < 3e-4
    pu, pl = np.asarray(fu.curve.control_points), np.asarray(fl.curve.control_points)
    np.testing.assert_array_equal(pu[0], pl[0])  # leading edge, bit for bit
    np.testing.assert_array_equal(pu[-1], pl[-1])  # trailing edge
    assert pu[1, 0] == pu[0, 0] and pl[1, 0] == pl[0, 0]  # vertical tangent at the LE: G1 there
    # the errors are distances to the curves: OCC agrees
    occ = _occ_distance([fu.curve], upper)
    np.testing.assert_allclose(fu.errors, occ, atol=1e-12)


def test_marker_nodes_project_exactly(airfoil, marker, projected):
    """Feet are exact (orthogonality <= 1e-12 chord); LE node on both curves; order kept."""
    fu, fl, _, _ = airfoil
    g = projected
    assert g.n_nodes == 192 == marker.points.shape[0]
    curves = [fu.curve, fl.curve]
    for k, c in enumerate(curves):
        sel = g.pair_curve == k
        d = np.asarray(c.derivatives(g.pair_t[sel], 1))
        r = d[:, 0] - marker.points[g.pair_node[sel]]
        tangent = d[:, 1] / np.linalg.norm(d[:, 1], axis=1, keepdims=True)
        interior = (g.pair_t[sel] > 0) & (g.pair_t[sel] < 1)
        assert np.abs(np.sum(r * tangent, axis=1))[interior].max() <= CHORD_TOL
    # distances agree with OCC's projection
    np.testing.assert_allclose(g.residual * g.diagonal, _occ_distance(curves, marker.points),
                               atol=CHORD_TOL)
    # the SU2 mesh's RAE 2822 is not the pygeo one: its camber differs by up to 1.6e-3 chord
    gap = g.residual.max() * g.diagonal
    print(f"\nSU2 AIRFOIL nodes to the rae2822.dat fit: max {gap:.3e} chord")
    assert 1e-3 < gap < 2e-3
    le = int(np.argmin(marker.points[:, 0]))
    assert g.joint[le] and g.n_curves[le] == 2 and g.joint.sum() == 1
    # nodes placed on the curves project back onto themselves
    on = np.asarray(g.update(curves))
    again = project_curve_grid(curves, on)
    assert again.residual.max() <= CHORD_TOL
    np.testing.assert_allclose(again.pair_t, g.pair_t, atol=1e-12)


def test_tolerance_error_lists_nodes(airfoil, marker):
    fu, fl, _, _ = airfoil
    with pytest.raises(ProjectionError, match=r"191 of 192 nodes .* nodes 0 \(residual") as info:
        project_curve_grid([fu.curve, fl.curve], marker.points)
    assert info.value.nodes.size == 191
    grid = project_curve_grid([fu.curve, fl.curve], marker.points, tolerance=2e-3)
    assert grid.failed_nodes().size == 0


def test_update_after_morph(airfoil, marker, projected):
    """Every node on the morphed curves within 1e-12 chord (OCC), order and monotonicity kept."""
    fu, fl, _, _ = airfoil
    curves = [fu.curve, fl.curve]
    morphed = _morphed(curves, jnp.asarray(B))
    x = np.asarray(projected.update(morphed))
    assert x.shape == marker.points.shape
    assert np.linalg.norm(x - marker.points, axis=1).max() > 1e-3  # it did move
    d = _occ_distance(morphed, x)
    print(f"\nupdated nodes to the morphed curves (OCC): max {d.max():.2e} chord")
    assert d.max() <= CHORD_TOL
    # order along the marker's line elements: consecutive nodes stay consecutive on each curve
    line = marker.cells["line"]
    g = projected
    for k in range(2):
        on = g.curve == k
        t_ref = np.where(on, g.t, np.nan)
        both = on[line[:, 0]] & on[line[:, 1]]
        steps = np.sign(t_ref[line[both, 1]] - t_ref[line[both, 0]])
        assert np.all(steps == steps[0]), "the marker's nodes are not monotone along a curve"
        # on the morphed curve: the arc length from the LE is monotone in t as well
        c = morphed[k]
        ts = np.sort(g.t[on])
        pts = np.asarray(c.evaluate(jnp.asarray(ts)))
        assert np.all(np.linalg.norm(np.diff(pts, axis=0), axis=1) > 0)
        xs = pts[:, 0]
        assert np.all(np.diff(xs) > 0), "x along each side must stay increasing"


def test_update_identity_and_jit(airfoil, projected):
    fu, fl, _, _ = airfoil
    curves = [fu.curve, fl.curve]
    x0 = np.asarray(projected.update(curves))
    xz = np.asarray(projected.update(_morphed(curves, jnp.zeros(8))))
    np.testing.assert_array_equal(x0, xz)
    jitted = jax.jit(lambda b: projected.update(_morphed(curves, b)))
    np.testing.assert_allclose(np.asarray(jitted(jnp.asarray(B))),
                               np.asarray(projected.update(_morphed(curves, jnp.asarray(B)))),
                               rtol=0, atol=1e-15)


def test_jacfwd_matches_finite_differences(airfoil, projected):
    fu, fl, _, _ = airfoil
    curves = [fu.curve, fl.curve]

    def f(b):
        return projected.update(_morphed(curves, b))

    b = jnp.asarray(B)
    jac = np.asarray(jax.jacfwd(f)(b))
    h = 1e-6
    fd = np.stack([(np.asarray(f(b + h * e)) - np.asarray(f(b - h * e))) / (2 * h)
                   for e in jnp.eye(b.size)], axis=-1)
    assert np.abs(jac).max() > 0.1
    np.testing.assert_allclose(jac, fd, atol=1e-8)


def test_cache_round_trip_and_refusal(airfoil, marker, projected, tmp_path):
    fu, fl, _, _ = airfoil
    curves = [fu.curve, fl.curve]
    path = tmp_path / "airfoil.npz"
    projected.save(path)
    back = ProjectedCurveGrid.load(path, curves, marker.points)
    np.testing.assert_array_equal(back.pair_t, projected.pair_t)
    np.testing.assert_array_equal(back.residual, projected.residual)
    with pytest.raises(ValueError, match="stale or foreign.*other nodes"):
        ProjectedCurveGrid.load(path, curves, marker.points + 1e-9)
    with pytest.raises(ValueError, match="stale or foreign.*another set of curves"):
        ProjectedCurveGrid.load(path, _morphed(curves, jnp.asarray(B)), marker.points)
    # the refusal has its own class (the CLI tells a stale cache from other errors by it)
    with pytest.raises(StaleCacheError) as info:
        ProjectedCurveGrid.load(path, curves, marker.points + 1e-9)
    assert info.value.path == path and any("other nodes" in p for p in info.value.problems)
