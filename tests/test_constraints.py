"""Geometric constraints (issue 9): values against independent references, gradients against FD.

References: closed forms (a NURBS circle, a parabola, a tube), OpenCASCADE
(face areas and solid volumes by ``BRepGProp``, curve/line intersections by
``Geom2dAPI_InterCurveCurve``, distances by ``BRepExtrema_DistShapeShape`` and
``GeomAPI_ProjectPointOnSurf``) and a dense shoelace polygon.  Gradients:
``jax.grad`` / ``jax.jacfwd`` against central finite differences of the
same (jit-compiled) function.  Run with ``-s`` to see the measured figures.
"""

from __future__ import annotations

import math

import cadquery as cq
import equinox as eqx
import jax
import jax.numpy as jnp
import models
import numpy as np
import pytest
from OCP.BRepBuilderAPI import (
    BRepBuilderAPI_MakeEdge,
    BRepBuilderAPI_MakeFace,
    BRepBuilderAPI_MakeVertex,
    BRepBuilderAPI_MakeWire,
)
from OCP.BRepExtrema import BRepExtrema_DistShapeShape
from OCP.BRepGProp import BRepGProp
from OCP.Geom2d import Geom2d_Line
from OCP.Geom2dAPI import Geom2dAPI_InterCurveCurve
from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
from OCP.gp import gp_Dir2d, gp_Pnt, gp_Pnt2d
from OCP.GProp import GProp_GProps
from OCP.TopAbs import TopAbs_SHELL
from OCP.TopExp import TopExp_Explorer

import jaxmorph  # noqa: F401  (float64)
from jaxmorph.design import (
    Cylinder,
    area,
    min_distance,
    point_offset,
    thickness,
    volume,
    volume_breakpoints,
)
from jaxmorph.io import brep_from_occ, curve_to_occ, surface_to_occ
from jaxmorph.nurbs import NurbsCurve, NurbsSurface, fit_curve


def _report(name, value):
    print(f"\n  {name}: {value}")


def _bump(x, i, h):
    """x with entry i moved by h (in NumPy: an eager ``x.at[i].add`` compiles per index)."""
    y = np.array(x)
    y[i] += h
    return jnp.asarray(y)


def _largest(grad, n):
    """Indices of the n entries of largest magnitude."""
    g = np.abs(np.asarray(grad))
    return [np.unravel_index(k, g.shape) for k in np.argsort(g.ravel())[::-1][:n]]


def _fd_check(f, x, grad, indices, h=1e-6):
    """Largest |grad - central FD| over ``indices`` of x, and the largest |grad| there."""
    err, scale = 0.0, 0.0
    for i in indices:
        i = tuple(int(k) for k in i)
        fd = (float(f(_bump(x, i, h))) - float(f(_bump(x, i, -h)))) / (2 * h)
        err = max(err, abs(float(grad[i]) - fd))
        scale = max(scale, abs(fd))
    return err, scale


# ---------------------------------------------------------------------------
# 2-D curves: a NURBS circle, a parabola, a NACA 2412
# ---------------------------------------------------------------------------


def nurbs_circle(radius=1.3, centre=(0.4, -0.2)):
    """The classic 9-point rational quadratic circle (4 quarter-circle spans)."""
    s = math.sqrt(0.5)
    pts = np.array([[1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1], [1, -1], [1, 0]], float)
    w = np.array([1, s, 1, s, 1, s, 1, s, 1])
    knots = [0, 0, 0, 0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 1, 1, 1]
    return NurbsCurve(pts * radius + np.asarray(centre), knots, 2, w)


@pytest.fixture(scope="module")
def airfoil():
    """Upper and lower NACA 2412 curves, each from the leading to the (blunt) trailing edge."""
    up, lo = models.naca4("2412", n=60)
    upper = fit_curve(up, 12, 3, start_tangent=(0.0, 1.0)).curve
    lower = fit_curve(lo, 12, 3, start_tangent=(0.0, -1.0)).curve
    return upper, lower


def _edge(curve2d):
    cp = np.asarray(curve2d.control_points)
    c3 = NurbsCurve(np.c_[cp, np.zeros(len(cp))], curve2d.knots, curve2d.degree, curve2d.weights)
    return BRepBuilderAPI_MakeEdge(curve_to_occ(c3)).Edge()


def _occ_area(upper, lower):
    """OCC area of the planar face bounded by upper, the trailing-edge segment and lower."""
    te_u = np.asarray(upper.evaluate(1.0))
    te_l = np.asarray(lower.evaluate(1.0))
    wire = BRepBuilderAPI_MakeWire()
    wire.Add(_edge(upper))
    wire.Add(BRepBuilderAPI_MakeEdge(gp_Pnt(*te_u, 0.0), gp_Pnt(*te_l, 0.0)).Edge())
    wire.Add(_edge(lower))
    face = BRepBuilderAPI_MakeFace(wire.Wire(), True).Face()
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props, 1e-13)
    return props.Mass()


def test_area_circle_and_parabola():
    c = nurbs_circle()
    a = float(area(c))
    _report("NURBS circle area rel. error", abs(a / (math.pi * 1.3**2) - 1))
    assert a == pytest.approx(math.pi * 1.3**2, rel=1e-14)
    assert float(area(c, signed=True)) > 0  # counter-clockwise
    assert float(area(c, [True], signed=True)) == pytest.approx(-a, rel=1e-15)
    # y = x (1 - x) as a quadratic Bezier, closed by the straight segment back to 0: 1/6
    parabola = NurbsCurve([[0, 0], [0.5, 0.5], [1, 0]], [0, 0, 0, 1, 1, 1], 2)
    assert float(area(parabola)) == pytest.approx(1 / 6, rel=1e-15)
    # the same region closed by a curve (clockwise: negative signed area); walking that
    # curve backwards makes it cancel against the closing segments
    down = NurbsCurve([[1, 0], [0.5, 0.0], [0, 0]], [0, 0, 0, 1, 1, 1], 2)
    assert float(area([parabola, down], signed=True)) == pytest.approx(-1 / 6, rel=1e-15)
    assert float(area([parabola, down], [False, True], signed=True)) == pytest.approx(-1 / 6, rel=1e-15)
    assert float(area([down, parabola], [True, True], signed=True)) == pytest.approx(1 / 6, rel=1e-15)


def test_area_airfoil_against_occ_and_shoelace(airfoil):
    upper, lower = airfoil
    a = float(area([upper, lower], [False, True]))
    ref = _occ_area(upper, lower)
    t = np.linspace(0, 1, 200_001)
    poly = np.concatenate([np.asarray(upper.evaluate(t)), np.asarray(lower.evaluate(t[::-1]))])
    x, y = poly[:, 0], poly[:, 1]
    shoelace = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    _report("airfoil area", f"{a:.15f}; OCC rel. diff {a / ref - 1:.2e}; "
            f"shoelace (4e5 points) rel. diff {a / shoelace - 1:.2e}")
    assert a == pytest.approx(ref, rel=1e-12)
    assert a == pytest.approx(shoelace, rel=1e-9)
    assert a == pytest.approx(0.0822, rel=0.02)  # the NACA 4-digit area ~0.685 t c


def test_area_gradient(airfoil):
    upper, lower = airfoil

    @jax.jit
    def f_area(cp):
        return area([eqx.tree_at(lambda c: c.control_points, upper, cp), lower], [False, True])

    cp = upper.control_points
    g = jax.jit(jax.grad(f_area))(cp)
    err, scale = _fd_check(f_area, cp, g, np.ndindex(*cp.shape))
    _report("area gradient vs FD", f"max abs error {err:.1e} (max |dA/dP| {scale:.2e})")
    assert err < 1e-9 * max(scale, 1.0)
    # circle: dA/dr = 2 pi r through the control points (and weights untouched)
    c = nurbs_circle()
    centre = jnp.array([0.4, -0.2])
    dadr = jax.jit(jax.grad(lambda r: area(eqx.tree_at(lambda c: c.control_points, c,
                                                       centre + (c.control_points - centre) * r / 1.3))))(1.3)
    assert float(dadr) == pytest.approx(2 * math.pi * 1.3, rel=1e-13)


def test_area_errors():
    c = nurbs_circle()
    with pytest.raises(ValueError, match="reversed must have one entry"):
        area([c], [True, False])
    with pytest.raises(ValueError, match="2-D curve"):
        area(NurbsCurve(np.zeros((3, 3)) + np.arange(3)[:, None], [0, 0, 0, 1, 1, 1], 2))
    with pytest.raises(ValueError, match="empty"):
        area([])
    with pytest.raises(ValueError, match="must be a NurbsCurve"):
        area([c, "nope"])


def _occ_y_at(curve, x):
    inter = Geom2dAPI_InterCurveCurve(curve_to_occ(curve), Geom2d_Line(gp_Pnt2d(x, 0.0), gp_Dir2d(0, 1)),
                                      1e-14)
    assert inter.NbPoints() == 1
    return inter.Point(1).Y()


THICKNESS = jax.jit(thickness)


def test_thickness_against_occ(airfoil):
    upper, lower = airfoil
    xs = np.array([0.02, 0.1, 0.3, 0.5, 0.77, 0.95])
    th = np.asarray(THICKNESS(upper, lower, xs))
    ref = np.array([_occ_y_at(upper, x) - _occ_y_at(lower, x) for x in xs])
    _report("thickness vs OCC intersections", f"max abs diff {np.abs(th - ref).max():.1e}")
    np.testing.assert_allclose(th, ref, rtol=0, atol=1e-13)
    assert float(th.max()) == pytest.approx(0.12, abs=0.003)
    assert THICKNESS(upper, lower, 0.3).shape == ()
    assert THICKNESS(upper, lower, np.ones((2, 3)) * 0.4).shape == (2, 3)
    # analytic: y = +-x(1-x)/(1, 2) with a non-linear x(t): thickness 1.5 x (1 - x)
    up = NurbsCurve([[0, 0], [0.1, 0.25], [0.6, 0.25], [1, 0]], [0, 0, 0, 0, 1, 1, 1, 1], 3)
    x_of_t = lambda t: 0.3 * t * (1 - t) ** 2 + 1.8 * t**2 * (1 - t) + t**3  # noqa: E731
    t = np.array([0.2, 0.5, 0.9])
    y_up = np.asarray(up.evaluate(t))[:, 1]
    lo = NurbsCurve([[0, 0], [0.5, -0.25], [1, 0]], [0, 0, 0, 1, 1, 1], 2)  # y = -x(1-x)/2
    x = x_of_t(t)
    np.testing.assert_allclose(np.asarray(THICKNESS(up, lo, x)), y_up + 0.5 * x * (1 - x), atol=1e-15)


def test_thickness_gradients(airfoil):
    upper, lower = airfoil
    xs = jnp.array([0.05, 0.3, 0.8])

    @jax.jit
    def f_thickness(cp):
        return thickness(eqx.tree_at(lambda c: c.control_points, upper, cp), lower, xs)

    cp = upper.control_points
    jac = jax.jacfwd(f_thickness)(cp)  # (3, n, 2)
    h = 1e-6
    fd = np.stack([(np.asarray(f_thickness(_bump(cp, i, h))) - np.asarray(f_thickness(_bump(cp, i, -h))))
                   / (2 * h) for i in np.ndindex(*cp.shape)], axis=-1).reshape(jac.shape)
    err = np.abs(np.asarray(jac) - fd).max()
    # and with respect to x: the slope difference
    dtdx = jax.jit(jax.jacfwd(lambda x: thickness(upper, lower, x)))(xs)
    fdx = (np.asarray(THICKNESS(upper, lower, xs + h)) - np.asarray(THICKNESS(upper, lower, xs - h)))
    fdx = fdx / (2 * h)
    errx = np.abs(np.diag(np.asarray(dtdx)) - fdx).max()
    _report("thickness jacobian vs FD", f"control points {err:.1e}, x {errx:.1e}")
    assert err < 1e-9
    assert errx < 1e-8


def test_thickness_errors(airfoil):
    upper, lower = airfoil
    with pytest.raises(ValueError, match="axis"):
        thickness(upper, lower, 0.5, axis=2)
    with pytest.raises(ValueError, match="single NurbsCurve"):
        thickness([upper, upper], lower, 0.5)
    with pytest.raises(Exception, match="outside the range"):
        jax.block_until_ready(THICKNESS(upper, lower, 1.5))


def test_point_offset(airfoil):
    upper, _ = airfoil
    le = np.asarray(upper.control_points[0])
    assert np.abs(np.asarray(point_offset(upper, 0.0, le))).max() == 0.0
    moved = eqx.tree_at(lambda c: c.control_points, upper, _bump(upper.control_points, (0, 1), 0.01))
    np.testing.assert_allclose(np.asarray(point_offset(moved, 0.0, le)), [0.0, 0.01], atol=1e-16)
    jac = jax.jacfwd(lambda cp: point_offset(eqx.tree_at(lambda c: c.control_points, upper, cp), 0.0, le))(
        upper.control_points)
    expected = np.zeros(jac.shape)
    expected[0, 0, 0] = expected[1, 0, 1] = 1.0  # clamped end: only P0 moves it
    np.testing.assert_allclose(np.asarray(jac), expected, atol=1e-15)
    surf = NurbsSurface(np.random.default_rng(0).normal(size=(3, 4, 3)), [0, 0, 0, 1, 1, 1],
                        [0, 0, 0.3, 0.6, 1, 1], 2, 1)
    uv = np.array([[0.0, 0.0], [0.3, 0.7]])
    ref = np.asarray(surf.evaluate(uv[:, 0], uv[:, 1]))
    np.testing.assert_allclose(np.asarray(point_offset(surf, uv, ref)), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(point_offset(surf, uv[0], np.zeros(3))),
                               np.asarray(surf.control_points[0, 0]), atol=1e-15)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        point_offset(surf, 0.5, ref[0])
    with pytest.raises(ValueError, match=r"reference must have shape \(\.\.\., 2\)"):
        point_offset(upper, 0.5, np.zeros(3))
    with pytest.raises(ValueError, match="does not broadcast"):
        point_offset(upper, np.zeros(3), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="NurbsCurve or NurbsSurface"):
        point_offset("curve", 0.5, np.zeros(2))


# ---------------------------------------------------------------------------
# volume
# ---------------------------------------------------------------------------


def _occ_volume(brep, eps=1e-12):
    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(brep.source.shape, props, eps)
    return props.Mass()


@pytest.fixture(scope="module")
def solids():
    return {
        "box": brep_from_occ(cq.Workplane().box(2.0, 1.0, 0.5).val(), name="box"),
        "tube": brep_from_occ(cq.Workplane().circle(1.0).circle(0.6).extrude(2.0).val(), name="tube"),
        "wing": brep_from_occ(models.lofted_wing(), name="wing"),
    }


def _jit_volume(brep):
    breaks = volume_breakpoints(brep)
    return jax.jit(lambda b: volume(b, breaks=breaks))


def test_volume_against_references(solids):
    box, tube, wing = solids["box"], solids["tube"], solids["wing"]
    v_box = float(_jit_volume(box)(box))
    v_tube = float(_jit_volume(tube)(tube))
    v_wing = float(_jit_volume(wing)(wing))
    exact_tube = math.pi * (1.0 - 0.36) * 2.0
    occ_wing = _occ_volume(wing)
    _report("volume rel. errors", f"box {v_box - 1:.1e} (exact 1), tube {v_tube / exact_tube - 1:.1e} "
            f"(exact; OCC eps=1e-12: {_occ_volume(tube) / exact_tube - 1:.1e}), "
            f"lofted wing vs OCC {v_wing / occ_wing - 1:.1e}")
    assert v_box == pytest.approx(1.0, rel=1e-14)
    assert v_tube == pytest.approx(exact_tube, rel=1e-13)  # rational faces, holes, seams
    assert v_wing == pytest.approx(occ_wing, rel=1e-9)


@pytest.mark.slow
def test_volume_wing_body_and_quadrature_convergence(solids):
    wb = brep_from_occ(models.wing_body(), name="wing_body")
    v = float(_jit_volume(wb)(wb))
    ref = _occ_volume(wb)
    # breakpoints matter where p-curves cross knot lines (the wing's skin): without
    # them the quadrature is only accurate; halving every interval changes nothing
    wing = solids["wing"]
    v_wing = float(_jit_volume(wing)(wing))
    no_breaks = tuple(tuple(tuple(() for _ in lp.coedges) for lp in f.loops) for f in wing.faces)
    v_no = float(jax.jit(lambda b: volume(b, breaks=no_breaks))(wing))
    breaks = volume_breakpoints(wing)
    v_half = float(jax.jit(lambda b: volume(b, breaks=breaks, subdivide=2))(wing))
    _report("wing-body volume vs OCC", f"{v / ref - 1:.1e}; wing without breakpoints "
            f"{v_no / v_wing - 1:.1e}, subdivided {v_half / v_wing - 1:.1e}")
    assert v == pytest.approx(ref, rel=1e-9)
    assert 1e-7 < abs(v_no / v_wing - 1) < 1e-3
    assert v_half == pytest.approx(v_wing, rel=1e-13)


def test_volume_gradient(solids):
    tube = solids["tube"]
    breaks = volume_breakpoints(tube)
    face = next(i for i, f in enumerate(tube.faces) if f.surface.is_rational)  # a cylinder

    @jax.jit
    def f_volume(cp):
        return volume(eqx.tree_at(lambda b: b.faces[face].surface.control_points, tube, cp), breaks=breaks,
                      check_closed=False)

    cp = tube.faces[face].surface.control_points
    g = jax.jit(jax.grad(f_volume))(cp)
    err, scale = _fd_check(f_volume, cp, g, np.ndindex(*cp.shape))
    _report("volume gradient (tube's outer cylinder, all control points) vs FD",
            f"max abs error {err:.1e} (max |dV/dP| {scale:.2e})")
    assert err < 1e-8 * scale


def test_volume_derivative_rule_is_autodiff(solids):
    """The enclosed volume's derivative rule (per-face gradients run with the value) against
    plain autodiff of the same quadrature, on the tube: rational cylinders and planar faces
    with holes.  Every array leaf perturbed (control points, weights, p-curves) and the origin:
    reverse and forward mode agree with autodiff to rounding, face by face."""
    from jaxmorph.design._constraints_slab import _face_flux

    tube = solids["tube"]
    breaks = volume_breakpoints(tube)
    arrays, static = eqx.partition(tube, eqx.is_inexact_array)
    origin = jnp.asarray([0.3, -0.2, 0.5])
    assert {f.surface.is_rational for f in tube.faces} == {True, False}

    def rule(a, o):
        return volume(eqx.combine(a, static), breaks=breaks, origin=o)

    def plain(a, o):
        model = eqx.combine(a, static)
        return sum(_face_flux(f, fb, o) for f, fb in zip(model.faces, breaks)) / 3.0

    g_rule, g_plain = (jax.jit(jax.grad(fn, argnums=(0, 1)))(arrays, origin) for fn in (rule, plain))
    for rational in (True, False):
        faces = [i for i, f in enumerate(tube.faces) if f.surface.is_rational == rational]
        a = jax.tree_util.tree_leaves([g_rule[0].faces[i] for i in faces])
        b = jax.tree_util.tree_leaves([g_plain[0].faces[i] for i in faces])
        scale = max(float(jnp.abs(x).max()) for x in b)
        err = max(float(jnp.abs(x - y).max()) for x, y in zip(a, b))
        assert scale > 0 and err <= 1e-12 * scale, (rational, err, scale)
    # dV/do vanishes for a closed surface (rounding only): against the control points' scale
    assert float(jnp.abs(g_rule[1] - g_plain[1]).max()) <= 1e-12 * scale
    rng = np.random.default_rng(1)
    tangent = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=x.shape)), arrays)
    t_o = jnp.asarray(rng.normal(size=3))
    (v_rule, d_rule), (v_plain, d_plain) = (jax.jit(lambda a, o, fn=fn: jax.jvp(fn, (a, o), (tangent, t_o)))(
        arrays, origin) for fn in (rule, plain))
    assert abs(float(v_rule) / float(v_plain) - 1.0) <= 1e-14
    scale = sum(float(jnp.vdot(jnp.abs(g), jnp.abs(t))) for g, t in
                zip(jax.tree_util.tree_leaves(g_plain), jax.tree_util.tree_leaves((tangent, t_o))))
    assert abs(float(d_rule) - float(d_plain)) <= 1e-12 * scale


def test_volume_traced_pcurves_and_errors(solids):
    box = solids["box"]
    with pytest.warns(UserWarning, match="breaks=volume_breakpoints"):
        v = jax.jit(volume)(box, origin=np.array([3.0, -2.0, 7.0]))
    # a far origin changes nothing for a closed surface
    assert float(v) == pytest.approx(1.0, rel=1e-13)
    with pytest.raises(ValueError, match="traced p-curves"):
        jax.jit(volume_breakpoints)(box)
    face = brep_from_occ(cq.Workplane().rect(1.0, 1.0).extrude(1.0).faces(">Z").val(), name="face")
    with pytest.raises(ValueError, match="not closed"):
        volume(face)
    with pytest.raises(ValueError, match="breaks do not match"):
        volume(box, breaks=((),))
    with pytest.raises(ValueError, match="origin"):
        volume(box, origin=np.zeros(2))
    with pytest.raises(ValueError, match="must be a BRep"):
        volume(box.faces[0])


# ---------------------------------------------------------------------------
# minimum distance
# ---------------------------------------------------------------------------


def _shell(brep):
    exp = TopExp_Explorer(brep.source.shape, TopAbs_SHELL)
    return exp.Current()


def _occ_distance(shape_a, shape_b):
    ds = BRepExtrema_DistShapeShape(shape_a, shape_b)
    ds.Perform()
    assert ds.IsDone()
    return ds.Value()


@pytest.fixture(scope="module")
def bump():
    """A bicubic, non-rational patch with interior knots (a bump on a plate)."""
    u = np.linspace(0, 2, 6)
    v = np.linspace(0, 1, 5)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    z = 0.3 * np.exp(-((uu - 1) ** 2 + (vv - 0.5) ** 2) / 0.2)
    cp = np.stack([uu, vv, z], axis=-1)
    return NurbsSurface(cp, [0, 0, 0, 0, 0.4, 0.7, 1, 1, 1, 1], [0, 0, 0, 0, 0.5, 1, 1, 1, 1], 3, 3)


def test_min_distance_points_to_surface(bump):
    rng = np.random.default_rng(11)
    pts = np.c_[rng.uniform(0.3, 1.7, 12), rng.uniform(0.2, 0.8, 12), rng.uniform(0.05, 0.6, 12)]
    d = np.asarray(jax.jit(lambda s, p: min_distance(s, p, reduce="none"))(bump, pts))
    occ = surface_to_occ(bump)
    ref = []
    for p in pts:
        proj = GeomAPI_ProjectPointOnSurf(gp_Pnt(*p), occ)
        ref.append(proj.LowerDistance())
    err = np.abs(d - np.array(ref)).max()
    _report("points to surface vs GeomAPI_ProjectPointOnSurf", f"max abs diff {err:.1e}")
    assert err < 1e-13
    assert float(min_distance(bump, pts)) == pytest.approx(min(ref), abs=1e-13)
    # a point beyond the patch's corner: the foot is the corner (a bound), not a perpendicular foot
    corner = np.asarray(bump.control_points[-1, -1])
    far = corner + np.array([0.3, 0.4, 0.1])
    assert float(min_distance(bump, far)) == pytest.approx(np.linalg.norm(far - corner), rel=1e-14)


def test_min_distance_gradient_surface(bump):
    rng = np.random.default_rng(12)
    pts = jnp.asarray(np.c_[rng.uniform(0.5, 1.5, 6), rng.uniform(0.3, 0.7, 6), rng.uniform(0.3, 0.5, 6)])

    @jax.jit
    def f_dist_surface(cp, p):
        return min_distance(eqx.tree_at(lambda s: s.control_points, bump, cp), p)

    cp = bump.control_points
    g_cp, g_p = jax.jit(jax.grad(f_dist_surface, argnums=(0, 1)))(cp, pts)
    err, scale = _fd_check(lambda c: f_dist_surface(c, pts), cp, g_cp, _largest(g_cp, 10))
    errp, _ = _fd_check(lambda p: f_dist_surface(cp, p), pts, g_p, np.ndindex(*pts.shape))
    _report("min distance gradient (surface) vs FD", f"control points {err:.1e} (max {scale:.2f}), "
            f"points {errp:.1e}")
    assert scale > 0.05 and err < 1e-8
    assert errp < 1e-8
    # jacfwd and vmap work through the host callback
    jf = jax.jit(jax.jacfwd(f_dist_surface))(cp, pts)
    np.testing.assert_allclose(np.asarray(jf), np.asarray(g_cp), atol=1e-14)
    batch = jax.jit(jax.vmap(lambda p: f_dist_surface(cp, p)))(jnp.stack([pts, pts + 0.01]))
    assert float(batch[0]) == pytest.approx(float(f_dist_surface(cp, pts)), abs=1e-15)


@pytest.fixture(scope="module")
def wing(solids):
    return solids["wing"]


def test_min_distance_points_to_brep(wing):
    """Trimmed faces: feet inside faces, on edges and next to vertices, against BRepExtrema."""
    rng = np.random.default_rng(0)
    lo, hi = (np.asarray(a) for a in wing.bounding_box())
    pts = lo - 0.1 + (hi - lo + 0.2) * rng.random((16, 3))
    # beyond the trailing-edge corners, pushed out along the span too
    verts = np.asarray(wing.vertices)
    out = verts - verts.mean(axis=0)
    pts = np.concatenate([pts, verts + 0.2 * out / np.linalg.norm(out, axis=1, keepdims=True)])
    d = np.asarray(jax.jit(lambda b, p: min_distance(b, p, reduce="none"))(wing, pts))
    shell = _shell(wing)
    ref = np.array([_occ_distance(BRepBuilderAPI_MakeVertex(gp_Pnt(*p)).Vertex(), shell) for p in pts])
    err = np.abs(d - ref).max()
    _report("points to the lofted wing (trimmed faces) vs BRepExtrema_DistShapeShape",
            f"max abs diff {err:.1e}")
    assert err < 1e-12


HOLES = (  # axis point, radius, depth (axis along +y): nearest on the wall / at the rim / near the tip
    ((0.3, 0.1, 0.03), 0.01, 0.6),
    ((0.35, 0.2, 0.04), 0.015, 1.0),
    ((0.6, 0.2, 0.04), 0.01, 1.4),
)


@pytest.fixture(scope="module")
def skin_distance(wing):
    """Distance from a cylinder to the wing's skin (face 0) as a function of its control points."""

    @jax.jit
    def f_dist_cylinder(cp, c):
        return min_distance(eqx.tree_at(lambda b: b.faces[0].surface.control_points, wing, cp), c, faces=[0])

    return f_dist_cylinder


def test_min_distance_cylinder_to_brep(wing, skin_distance):
    """Holes inside the wing: the closest point is on the skin (face 0, trimmed by its
    four edges), so the distance to the skin is the distance to the whole shell."""
    shell = _shell(wing)
    cp = wing.faces[0].surface.control_points
    errs = []
    for point, radius, depth in HOLES:
        d = float(skin_distance(cp, Cylinder(point, [0.0, 1.0, 0.0], radius, depth)))
        solid = cq.Solid.makeCylinder(radius, depth, cq.Vector(*point), cq.Vector(0, 1, 0)).wrapped
        errs.append(abs(d - _occ_distance(solid, shell)))
    _report("fixture holes (cylinders) to the wing vs BRepExtrema_DistShapeShape",
            f"abs diffs {[f'{e:.1e}' for e in errs]}")
    assert max(errs) < 1e-12


def test_min_distance_cylinder_gradient(wing, skin_distance):
    point, radius, depth = HOLES[1]
    cyl = Cylinder(point, [0.0, 1.0, 0.0], radius, depth)
    cp = wing.faces[0].surface.control_points
    g_cp, g_c = jax.jit(jax.grad(skin_distance, argnums=(0, 1)))(cp, cyl)
    idx = _largest(g_cp, 8)
    err, scale = _fd_check(lambda c: skin_distance(c, cyl), cp, g_cp, idx)
    h = 1e-6
    fd_r = (float(skin_distance(cp, eqx.tree_at(lambda c: c.radius, cyl, cyl.radius + h)))
            - float(skin_distance(cp, eqx.tree_at(lambda c: c.radius, cyl, cyl.radius - h)))) / (2 * h)
    _report("cylinder distance gradient vs FD", f"skin control points {err:.1e} over {len(idx)} entries "
            f"(max {scale:.2f}); radius {abs(float(g_c.radius) - fd_r):.1e}")
    assert np.count_nonzero(np.abs(np.asarray(g_cp)) > 1e-3) >= 6 and err < 1e-8
    assert float(g_c.radius) == pytest.approx(fd_r, abs=1e-8)
    assert -1.0 < float(g_c.radius) < -0.99  # closest on the rim: almost, not exactly, -1


def test_min_distance_soft_and_errors(bump):
    pts = np.array([[1.0, 0.5, 0.6], [0.5, 0.5, 0.4], [1.5, 0.2, 0.5]])
    exact = float(min_distance(bump, pts))
    each = np.asarray(min_distance(bump, pts, reduce="none"))
    assert exact == pytest.approx(each.min(), abs=0)
    soft = float(min_distance(bump, pts, softness=1e-3))
    assert exact - 1e-3 * math.log(3) - 1e-15 <= soft <= exact
    assert float(min_distance(bump, pts, softness=1e-6)) == pytest.approx(exact, abs=1e-9)
    # inside the cylinder: distance 0
    inside = Cylinder([1.0, 0.5, -0.1], [0, 0, 1], 0.05, 1.0)
    assert float(min_distance(bump, inside)) == pytest.approx(0.0, abs=1e-15)
    with pytest.raises(ValueError, match="reduce"):
        min_distance(bump, pts, reduce="max")
    with pytest.raises(ValueError, match="obstacle"):
        min_distance(bump, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="faces= is for a BRep"):
        min_distance(bump, pts, faces=[0])
    with pytest.raises(ValueError, match="NurbsSurface"):
        min_distance([bump, "x"], pts)
    with pytest.raises(ValueError, match="softness"):
        min_distance(bump, pts, softness=0.0)
    with pytest.raises(ValueError, match="radius"):
        Cylinder([0, 0, 0], [0, 0, 1], -1.0, 1.0)
    with pytest.raises(ValueError, match="direction"):
        Cylinder([0, 0, 0], [0, 0, 0], 1.0, 1.0)
    with pytest.raises(ValueError, match="point must have shape"):
        Cylinder([0, 0], [0, 0, 1], 1.0, 1.0)
