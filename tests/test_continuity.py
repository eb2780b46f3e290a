"""G0 gaps and G1 angles, checked against OpenCASCADE on deliberately perturbed models."""

from __future__ import annotations

import equinox as eqx
import numpy as np
import pytest
from models import filleted_box, lofted_wing
from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
from OCP.gp import gp_Pnt

import jaxmorph as jm
from jaxmorph.brep import edge_test_parameters
from jaxmorph.io import brep_from_occ, curve_to_occ, surface_to_occ


@pytest.fixture(scope="module")
def box():
    return brep_from_occ(filleted_box().wrapped, name="filleted box")


@pytest.fixture(scope="module")
def wing():
    return brep_from_occ(lofted_wing().wrapped, name="lofted wing")


@pytest.fixture(scope="module")
def box_report(box):
    """continuity(box), used by two tests (it runs op by op: seconds per call)."""
    return jm.continuity(box)


def _occ_gaps(brep, edge_index, t):
    """Per coedge: OCC distance between the edge curve point and the surface at the p-curve
    point, and OCC's projection distance of the edge point onto the surface (a lower bound)."""
    edge = brep.edges[edge_index]
    curve = curve_to_occ(edge.curve)
    out = []
    for ref in edge.coedges:
        surf = surface_to_occ(brep.faces[ref.face].surface)
        pcurve = curve_to_occ(brep.coedge(ref).pcurve)
        gap, proj = 0.0, 0.0
        for s in t:
            x = curve.Value(float(s))
            uv = pcurve.Value(float(s))
            y = surf.Value(uv.X(), uv.Y())
            gap = max(gap, x.Distance(y))
            projector = GeomAPI_ProjectPointOnSurf(gp_Pnt(x.X(), x.Y(), x.Z()), surf)
            if projector.NbPoints():
                proj = max(proj, projector.LowerDistance())
        out.append((gap, proj))
    return out


def test_unperturbed_models_are_watertight_and_angles_are_right(box, box_report, wing):
    rep = box_report
    assert len(rep.edges) == len(box.shared_edges()) > 0
    assert rep.max_g0_relative <= 1e-9
    # the box's fillets meet its sides tangentially; the top/bottom meet everything at 90 deg
    angles = sorted(e.g1_degrees for e in rep.edges)
    assert angles[0] <= 1e-6
    assert abs(angles[-1] - 90.0) <= 1e-6
    assert all(a <= 1e-6 or abs(a - 90.0) <= 1e-6 for a in angles)
    assert jm.continuity(wing).max_g0_relative <= 1e-9
    assert "shared edges" in rep.summary()


def test_gaps_of_a_perturbed_face_match_occ(wing):
    rng = np.random.default_rng(0)
    face = min(range(len(wing.faces)),
               key=lambda i: wing.faces[i].surface.control_points.size)  # a planar cap
    s = wing.faces[face].surface
    moved = s.control_points + rng.normal(size=s.control_points.shape) * 1e-3
    perturbed = eqx.tree_at(lambda b: b.faces[face].surface.control_points, wing, moved)
    rep = jm.continuity(perturbed)
    checked = 0
    for e in rep.edges:
        if face not in e.faces:
            assert e.g0 <= 1e-9 * rep.diagonal
            continue
        t = edge_test_parameters(perturbed, e.edge)
        occ = _occ_gaps(perturbed, e.edge, t)
        assert e.g0 == pytest.approx(max(g for g, _ in occ), rel=1e-9, abs=1e-14)
        # projection onto the perturbed face finds nothing farther than the measured gap
        assert max(p for _, p in occ) <= e.g0 * (1 + 1e-9)
        assert e.g0 > 1e-4  # the perturbation is really seen
        checked += 1
    assert checked >= 2


def test_g1_angle_of_a_bent_face(box, box_report):
    # tilt one fillet's control points: the junctions with its neighbours stop being tangent
    rep0 = box_report
    tangent = [e for e in rep0.edges if e.g1_degrees <= 1e-6]
    # the fillet (curved) face of a tangent junction
    face = next(f for f in tangent[0].faces
                if box.faces[f].surface.is_rational or box.faces[f].surface.degree_u > 1)
    s = box.faces[face].surface
    centre = s.control_points.reshape(-1, 3).mean(0)
    c, t = np.cos(0.01), np.sin(0.01)  # turn it by 0.01 rad about the vertical axis
    rot = np.array([[c, -t, 0], [t, c, 0], [0, 0, 1]])
    moved = centre + (s.control_points - centre) @ rot.T
    bent = eqx.tree_at(lambda b: b.faces[face].surface.control_points, box, moved)
    rep = jm.continuity(bent)
    changed = [e for e in rep.edges if face in e.faces and e.edge == tangent[0].edge][0]
    assert 0.3 < changed.g1_degrees < 1.0  # about 0.57 degrees
    assert changed.g0 > 0
