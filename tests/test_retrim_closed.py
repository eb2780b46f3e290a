"""Re-trimming a closed junction edge: corpus model (a), a wing lofted through closed periodic
sections and fused to a body of revolution (issue 20).

The junction is ONE closed edge (it starts and ends at the vertex where the
skin's seam meets the body); ``Retrim`` refused it before ("junction edge 3
is closed").  Held here against OCC (the re-trimmed edge on both surfaces,
the written STEP's validity and counts), the fixed body's arrays (bit for
bit) and central differences (the implicit-function derivatives).  One
compiled function gives the model and its jacobian.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from occ_reference import occ_curve_d0, occ_surface_d0
from topology_corpus import CORPUS

import jaxmorph as jm
from jaxmorph.brep import select_faces
from jaxmorph.io import brep_from_occ, check_step, curve_to_occ, read_step, surface_to_occ, write_step

HANDLES = np.array([[0.1, 0.45, 0.0], [0.9, 0.45, 0.0], [0.5, 0.3, 0.08], [0.5, 1.2, 0.1]])
N_DOF = 3  # z of handles 0 and 2, x of handle 1: the root section moves up, tilts and slides


class Closed:
    def __init__(self):
        model = CORPUS["a"]
        self.brep = brep_from_occ(model.build().wrapped, unit="m", name="corpus (a)")
        self.fixed = select_faces(self.brep, model.fixed)
        self.deformable = [i for i in range(len(self.brep.faces)) if i not in self.fixed]
        self.retrim = jm.Retrim(self.brep, self.fixed)
        self.reference = self.retrim.reference
        self.diag = float(self.reference.diagonal)
        self.morph = jm.MultiStepMorph([jm.MorphStep(HANDLES, "wendland_c2", 1.2)])
        junction = self.retrim.junctions[0].edge

        def both(b, retrim):
            d = jnp.zeros(HANDLES.shape).at[0, 2].set(b[0]).at[2, 2].set(b[1]).at[1, 0].set(b[2])
            morphed = jm.morph_brep(retrim.reference, self.morph, [d], deformable=self.deformable)
            out = retrim(morphed)
            return out.edges[junction].curve.control_points, (out, retrim.intersection(morphed))

        self.both = eqx.filter_jit(jax.jacfwd(both, has_aux=True))
        self.junction = junction
        self._cache = {}

    def at(self, b):
        key = tuple(np.round(np.asarray(b), 15))
        if key not in self._cache:
            jac, (out, points) = self.both(jnp.asarray(b, dtype=jnp.float64), self.retrim)
            self._cache[key] = (np.asarray(jac), out, points)
        return self._cache[key]


@pytest.fixture(scope="module")
def closed():
    return Closed()


B = np.array([0.03, -0.02, 0.025])


def test_the_junction_is_one_closed_edge(closed):
    rt = closed.retrim
    assert len(rt.junctions) == 1 and rt.junctions[0].face_b in closed.fixed
    edge = closed.brep.edges[closed.junction]
    assert edge.vertices[0] == edge.vertices[1]
    # its neighbour: the skin's seam, two coedges on the skin
    (nb,) = rt.neighbours
    assert closed.brep.edges[nb.edge].is_seam and nb.moving.count(True) == 1


def test_reference_is_kept(closed):
    """Re-trimmed at b = 0, the junction is the original one (within its fit tolerance)."""
    from OCP.GeomAPI import GeomAPI_ProjectPointOnCurve
    from OCP.gp import gp_Pnt

    e0, e1 = closed.brep.edges[closed.junction], closed.reference.edges[closed.junction]
    original = curve_to_occ(e0.curve)
    new = occ_curve_d0(curve_to_occ(e1.curve), np.linspace(*e1.range, 201))  # parameterized anew
    far = max(GeomAPI_ProjectPointOnCurve(gp_Pnt(*map(float, p)), original).LowerDistance() for p in new)
    assert far <= 1e-4  # OCC's boolean gave the original edge a tolerance of 1.4e-4


def test_morphed_junction_on_both_surfaces_and_fixed_face_kept(closed):
    _, out, (points,) = closed.at(B)
    diag = closed.diag
    # the intersection points lie on both surfaces
    j = closed.retrim.junctions[0]
    xa = occ_surface_d0(surface_to_occ(out.faces[j.face_a].surface), points.uv[:, 0], points.uv[:, 1])
    xb = occ_surface_d0(surface_to_occ(out.faces[j.face_b].surface), points.st[:, 0], points.st[:, 1])
    assert np.linalg.norm(xa - xb, axis=1).max() <= 1e-9 * diag
    # the fitted edge curve on each face's p-curve (OCC evaluation between the samples too)
    e = out.edges[closed.junction]
    t = np.linspace(*e.range, 301)
    x = occ_curve_d0(curve_to_occ(e.curve), t)
    for ref in e.coedges:
        uv = occ_curve_d0(curve_to_occ(out.coedge(ref).pcurve), t)
        on = occ_surface_d0(surface_to_occ(out.faces[ref.face].surface), uv[:, 0], uv[:, 1])
        assert np.linalg.norm(on - x, axis=1).max() <= 1e-8 * diag, ref
    # the junction really moved, and closes on its one vertex
    moved = np.abs(np.asarray(e.curve.control_points) - np.asarray(closed.reference.edges[closed.junction]
                                                                   .curve.control_points)).max()
    assert moved > 1e-3
    cp = np.asarray(e.curve.control_points)
    np.testing.assert_array_equal(cp[0], cp[-1])
    np.testing.assert_array_equal(cp[0], np.asarray(out.vertices[e.vertices[0]]))
    # the fixed body: the same arrays, bit for bit
    for f in closed.fixed:
        a, b = closed.brep.faces[f].surface, out.faces[f].surface
        np.testing.assert_array_equal(np.asarray(a.control_points), np.asarray(b.control_points))
        assert (a.knots_u, a.knots_v) == (b.knots_u, b.knots_v)


def test_jacobian_against_central_differences(closed):
    jac, _, _ = closed.at(B)
    h = 1e-5
    for k in range(N_DOF):
        step = np.zeros(N_DOF)
        step[k] = h
        plus, minus = (np.asarray(closed.at(B + s)[1].edges[closed.junction].curve.control_points)
                       for s in (step, -step))
        fd = (plus - minus) / (2 * h)
        scale = np.abs(jac[..., k]).max()
        assert scale > 1e-2
        assert np.abs(fd - jac[..., k]).max() <= 1e-6 * scale, k


def test_written_step_keeps_the_topology(closed, tmp_path):
    _, out, _ = closed.at(B)
    path = tmp_path / "closed.step"
    write_step(out, path)
    check = check_step(path)
    assert check.valid and check.free_edges == 0
    back = read_step(path)
    assert back.counts == closed.brep.counts
    assert check.max_edge_tolerance <= 1e-6 * closed.diag * 1000  # in mm


def test_sharp_trailing_edge_closed_junction():
    """Corpus (b): the closed junction's vertex sits on the skin's C0 seam (a sharp trailing edge)."""
    model = CORPUS["b"]
    brep = brep_from_occ(model.build().wrapped, unit="m")
    retrim = jm.Retrim(brep, model.fixed)
    (j,) = retrim.junctions
    edge = retrim.reference.edges[j.edge]
    assert edge.vertices[0] == edge.vertices[1] and j.fit_error <= 1e-9
    # the re-trimmed reference junction on both faces, evaluated by OCC between the samples
    t = np.linspace(*edge.range, 301)
    x = occ_curve_d0(curve_to_occ(edge.curve), t)
    for ref in edge.coedges:
        uv = occ_curve_d0(curve_to_occ(retrim.reference.coedge(ref).pcurve), t)
        on = occ_surface_d0(surface_to_occ(retrim.reference.faces[ref.face].surface), uv[:, 0], uv[:, 1])
        assert np.linalg.norm(on - x, axis=1).max() <= 1e-8 * float(brep.diagonal), ref
