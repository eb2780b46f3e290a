"""Wing constraints of issue 22: `volume` between stations, `le_te`, `le_radius`, `curvature`.

The model: the bundled demo wing (skin, blunt trailing-edge strip, root and
tip caps; span along y).  Two morphs, no repair (a morph-only pipeline
compiles quickly):

* ``bend``: an inverse-multiquadric step (nonlinear; it opens small gaps
  between the faces), for derivatives against central differences;
* ``affine``: four handles and a linear polynomial, so the displacement
  field is affine and the morphed model stays watertight (NURBS are affine
  invariant): for comparisons with OCC on a morphed model.

References: OCC (BRepAlgoAPI_Common of the solid with a box between two
stations and BRepGProp volumes; GeomAPI_IntCS of the skin's spanwise isolines
with a station plane, for the trailing edge and the leading edge's minimum;
GeomLProp_SLProps curvatures), central differences, and J^T w against vjp.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common
from OCP.BRepGProp import BRepGProp
from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
from OCP.Geom import Geom_Plane
from OCP.GeomAPI import GeomAPI_IntCS
from OCP.GeomLProp import GeomLProp_SLProps
from OCP.gp import gp_Dir, gp_Pln, gp_Pnt
from OCP.GProp import GProp_GProps

import jaxmorph as jm
from jaxmorph.design import curvature, le_radius, le_te, volume, volume_breakpoints
from jaxmorph.io import brep_to_occ, surface_to_occ

STEP = 1e-4
STATIONS = np.array([0.3, 1.2, 2.1])
TRAILING = (1, 3)  # the edges between the skin and the trailing-edge strip


@pytest.fixture(scope="module")
def wing():
    from jaxmorph.cli._demo import bundled_model

    brep = jm.read_step(bundled_model())
    skin = int(np.argmax([f.surface.control_points.size for f in brep.faces]))
    bend = jm.DesignSpace([jm.MorphStep([[0.5, 1.2, 0.3], [0.5, 2.6, 0.0]], "inverse_multiquadric", 2.0)],
                          [jm.Dof(0, 0, "z", 0.05), jm.Dof(0, 1, "x", 0.05), jm.Dof(0, 0, "y", 0.05)])
    corners = [[0.0, 0.0, -1.0], [3.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 1.0]]
    affine = jm.DesignSpace([jm.MorphStep(corners, "inverse_multiquadric", 2.0, degree=1)],
                            [jm.Dof(0, 3, "z", 0.05), jm.Dof(0, 1, "x", 0.05), jm.Dof(0, 2, "y", 0.05)])
    return brep, skin, bend, affine


def _morphed(brep, design, b):
    return jm.morph_brep(brep, design.morph, design.displacements(jnp.asarray(b, dtype=jnp.float64)))


B = np.array([0.5, -0.3, 0.2])


def _check_derivatives(brep, design, constraint, tol=1e-6):
    """jacfwd vs central differences (relative to the largest entry) and vjp vs J^T w."""
    def f(b):
        return constraint(_morphed(brep, design, b))

    b = jnp.asarray(B)
    value = jax.jit(f)
    J = np.asarray(jax.jit(jax.jacfwd(f))(b))
    fd = np.stack([(np.asarray(value(b + STEP * e)) - np.asarray(value(b - STEP * e))) / (2 * STEP)
                   for e in np.eye(B.size)], axis=-1)
    assert np.abs(fd).max() > 1e-4  # the morph changes the constraint
    err = np.abs(J - fd).max() / np.abs(fd).max()
    assert err <= tol, err
    w = np.random.default_rng(0).normal(size=J.shape[:-1])
    g = np.asarray(jax.jit(lambda b, w: jax.vjp(f, b)[1](w)[0])(b, jnp.asarray(w)))
    assert np.abs(g - np.tensordot(w, J, axes=w.ndim)).max() <= 1e-12 * np.abs(w).sum() * np.abs(J).max()
    return err


# -- volume between stations ------------------------------------------------------------------


def _occ_slab(brep, c0: float, c1: float) -> float:
    box = BRepPrimAPI_MakeBox(gp_Pnt(-5.0, c0, -5.0), gp_Pnt(5.0, c1, 5.0)).Shape()
    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(BRepAlgoAPI_Common(brep_to_occ(brep), box).Shape(), props, 1e-13)
    return props.Mass()


@pytest.fixture(scope="module")
def slab_volume(wing):
    brep = wing[0]
    breaks = volume_breakpoints(brep)
    return jax.jit(lambda m: volume(m, stations=STATIONS, breaks=breaks))


def test_volume_between_stations_matches_occ(wing, slab_volume):
    brep, _, _, affine = wing
    for model in (brep, _morphed(brep, affine, B)):
        v = np.asarray(slab_volume(model))
        occ = np.array([_occ_slab(model, STATIONS[k], STATIONS[k + 1]) for k in range(2)])
        # OCC's cut solid carries section edges of tolerance 5e-6: its volumes agree to ~1e-8
        assert np.abs(v / occ - 1.0).max() <= 1e-7
    # over the whole span the slabs add up to the enclosed volume
    whole = np.asarray(volume(brep, stations=[-1.0, 0.5, 3.0]))
    assert abs(whole.sum() / float(volume(brep)) - 1.0) <= 1e-13


def test_volume_between_stations_derivatives(wing, slab_volume):
    brep, _, bend, _ = wing
    _check_derivatives(brep, bend, slab_volume)


def test_closed_volume_two_evaluators_agree(wing):
    """The enclosed volume with ``breaks`` (the tensor-product evaluator and its derivative rule)
    against the closed-volume function of `_constraints` (the gather evaluator): same nodes, so
    values and derivatives agree to rounding."""
    from jaxmorph.design._constraints import volume as gather_volume

    brep, _, bend, _ = wing
    breaks = volume_breakpoints(brep)

    def f(b):
        return volume(_morphed(brep, bend, b), breaks=breaks)

    def g(b):
        return gather_volume(_morphed(brep, bend, b), breaks=breaks)

    b = jnp.asarray(B)
    assert abs(float(jax.jit(f)(b)) / float(jax.jit(g)(b)) - 1.0) <= 1e-14
    value, _ = jax.jit(lambda b: jax.jvp(f, (b,), (b,)))(b)
    assert float(value) == float(jax.jit(f)(b))  # the derivative rule's value is the evaluator's
    jf, jg = (np.asarray(jax.jit(jax.jacfwd(h))(b)) for h in (f, g))
    assert np.abs(jf - jg).max() <= 1e-13 * np.abs(jg).max()
    rf = np.asarray(jax.jit(jax.grad(f))(b))
    assert np.abs(rf - jg).max() <= 1e-13 * np.abs(jg).max()


def test_volume_errors(wing):
    brep = wing[0]
    with pytest.raises(ValueError, match="stations"):
        volume(brep, stations=[1.0, 0.5])
    with pytest.raises(ValueError, match="axis"):
        volume(brep, stations=[0.5, 1.0], axis="w")
    with pytest.raises(ValueError, match="origin and subdivide"):
        volume(brep, stations=[0.5, 1.0], subdivide=2)


# -- leading and trailing edges ----------------------------------------------------------------


@pytest.fixture(scope="module")
def edges(wing):
    brep, skin, _, _ = wing
    return le_te(brep, STATIONS, trailing_edges=TRAILING, faces=[skin], free="x")


def _occ_trailing(brep, skin: int) -> np.ndarray:
    """The trailing-edge points (midpoints of the two edges' crossings), by OCC."""
    face = brep.faces[skin]
    occ = surface_to_occ(face.surface)
    out = np.zeros((STATIONS.size, 3))
    for e in TRAILING:
        ref = brep.edges[e].coedges[0]
        pc = np.asarray(face.loops[ref.loop].coedges[ref.index].pcurve.control_points)
        assert np.ptp(pc[:, 0]) < 1e-12  # the trailing edges are u-isolines of the skin
        iso = occ.UIso(float(pc[0, 0]))
        for k, c in enumerate(STATIONS):
            inter = GeomAPI_IntCS(iso, Geom_Plane(gp_Pln(gp_Pnt(0.0, c, 0.0), gp_Dir(0.0, 1.0, 0.0))))
            assert inter.NbPoints() == 1
            out[k] += 0.5 * np.array(inter.Point(1).Coord())
    return out


def _occ_leading_x(brep, skin: int, c: float, u_guess: float) -> float:
    """The smallest x of the skin's section by the plane y = c, by OCC: each u-isoline of the skin
    (spanwise) cut by the plane (GeomAPI_IntCS), golden-section search over u near ``u_guess``."""
    occ = surface_to_occ(brep.faces[skin].surface)
    plane = Geom_Plane(gp_Pln(gp_Pnt(0.0, c, 0.0), gp_Dir(0.0, 1.0, 0.0)))

    def x(u):
        inter = GeomAPI_IntCS(occ.UIso(u), plane)
        assert inter.NbPoints() == 1
        return inter.Point(1).X()

    lo, hi = u_guess - 0.02, u_guess + 0.02
    for _ in range(80):
        a, b = lo + 0.381966 * (hi - lo), lo + 0.618034 * (hi - lo)
        if x(a) < x(b):
            hi = b
        else:
            lo = a
    return x(0.5 * (lo + hi))


def test_le_te_points_match_occ(wing, edges):
    brep, skin, _, affine = wing
    for model in (brep, _morphed(brep, affine, B)):
        x = np.asarray(jax.jit(edges.edges.points)(model))
        assert np.abs(x[..., 1] - STATIONS[:, None]).max() <= 1e-12  # at their stations
        assert np.abs(x[:, 1] - _occ_trailing(model, skin)).max() <= 1e-9
        for k, c in enumerate(STATIONS):
            uv = edges.edges.leading_parameters(model)[k]
            assert abs(x[k, 0, 0] - _occ_leading_x(model, skin, c, uv[0])) <= 1e-12
            # OCC's normal there is orthogonal to the thickness direction z
            props = GeomLProp_SLProps(surface_to_occ(model.faces[skin].surface), *uv, 1, 1e-12)
            assert abs(props.Normal().Z()) <= 1e-9
    np.testing.assert_allclose(np.asarray(edges(brep)), 0.0, atol=1e-13)
    assert edges(brep).shape == (3, 2, 1)


def test_le_te_derivatives(wing, edges):
    brep, _, bend, _ = wing
    _check_derivatives(brep, bend, edges)


# -- leading-edge radius --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def radius(wing):
    brep, skin, _, _ = wing
    return le_radius(brep, STATIONS, faces=[skin])


def _occ_radius(surface, u: float, v: float) -> float:
    """1 / curvature of the section y = const at (u, v): OCC's principal curvatures (Euler's formula
    for the normal curvature along the section's tangent) and Meusnier's theorem."""
    axis = np.array([0.0, 1.0, 0.0])
    props = GeomLProp_SLProps(surface_to_occ(surface), u, v, 2, 1e-12)
    n = np.array(props.Normal().Coord())
    tangent = np.cross(axis, n)
    tangent /= np.linalg.norm(tangent)
    d_max, d_min = gp_Dir(), gp_Dir()
    props.CurvatureDirections(d_max, d_min)
    cos = tangent @ np.array(d_max.Coord())
    kappa_n = props.MaxCurvature() * cos ** 2 + props.MinCurvature() * (1.0 - cos ** 2)
    in_plane = np.cross(axis, tangent)
    return abs(n @ in_plane) / abs(kappa_n)


def test_le_radius_matches_occ(wing, radius):
    brep, skin, _, affine = wing
    for model in (brep, _morphed(brep, affine, B)):
        r = np.asarray(jax.jit(radius)(model))
        uv = radius.edges.leading_parameters(model)
        occ = np.array([_occ_radius(model.faces[skin].surface, *uv[k]) for k in range(STATIONS.size)])
        assert np.abs(r / occ - 1.0).max() <= 1e-9
    assert 0.005 < r.min() and r.max() < 0.02  # about 1 % of the chord (NACA-like sections)


def test_le_radius_derivatives(wing, radius):
    brep, _, bend, _ = wing
    _check_derivatives(brep, bend, radius)


# -- curvature ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bending(wing):
    brep, skin, _, _ = wing
    return curvature(brep, [skin], kind="combined", relative=True)


def test_curvature_matches_occ(wing, bending):
    brep, skin, _, _ = wing
    u, v, w = bending.nodes[0]
    occ = surface_to_occ(brep.faces[skin].surface)
    h, k = np.zeros(u.size), np.zeros(u.size)
    for i in range(u.size):
        props = GeomLProp_SLProps(occ, u[i], v[i], 2, 1e-12)
        h[i], k[i] = props.MeanCurvature(), props.GaussianCurvature()
    sq, area = (np.asarray(x) for x in bending.density(brep)[0])
    assert np.abs(sq - (4 * h ** 2 - 2 * k)).max() <= 1e-11 * np.abs(sq).max()
    assert abs(np.sum(sq * area * w) / bending.reference_value - 1.0) <= 1e-14
    finer = curvature(brep, [skin], kind="combined", points=14)
    assert abs(finer.reference_value / bending.reference_value - 1.0) <= 1e-8  # converged quadrature
    assert float(bending(brep)) == pytest.approx(1.0, abs=1e-14)


def test_curvature_derivatives(wing, bending):
    brep, _, bend, _ = wing
    _check_derivatives(brep, bend, bending)


def test_section_errors(wing):
    brep, skin, _, _ = wing
    with pytest.raises(ValueError, match="does not cut"):
        le_radius(brep, [5.0], faces=[skin])
    with pytest.raises(ValueError, match="trailing_edges: edge 9"):
        le_te(brep, STATIONS, trailing_edges=[9], faces=[skin])
    with pytest.raises(ValueError, match="chord"):
        le_radius(brep, STATIONS, chord="y")
    with pytest.raises(ValueError, match="kind"):
        curvature(brep, [skin], kind="total")
    with pytest.raises(ValueError, match="face 2 is trimmed"):
        curvature(brep, [2])
