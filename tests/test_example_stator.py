"""The compressor-stator example (``--quick``): holes, gradients, STEP, junctions, fixed hub and shroud.

References that do not go through the example's code path:

* central finite differences of the hole constraints and of the objective
  (the example's exact chain-rule gradients against them, along random
  directions in b);
* OpenCASCADE's ``BRepExtrema_DistShapeShape`` between a solid cylinder
  (``BRepPrimAPI_MakeCylinder``) and the blade surfaces read back from the
  exported STEP, against the example's hole distances;
* OCC's reading and checking of the exported STEP (``BRepCheck_Analyzer``,
  free edges), and its point classifier: the holes lie in the material;
* the junction edges of the exported STEP projected by OCC onto the hub and
  shroud surfaces of the cadquery model (built independently of jaxmorph),
  and the exported hub and shroud surfaces sampled and projected the same
  way (they must be unchanged).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from example_loader import load_example
from occ_reference import occ_read_step
from OCP.Bnd import Bnd_Box
from OCP.BRep import BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepClass3d import BRepClass3d_SolidClassifier
from OCP.BRepExtrema import BRepExtrema_DistShapeShape
from OCP.BRepPrimAPI import BRepPrimAPI_MakeCylinder
from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_IN, TopAbs_SOLID
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TopoDS import TopoDS
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape

from jaxmorph.io import check_step

EXAMPLE = Path(__file__).resolve().parents[1] / "examples/compressor_stator/stator_case.py"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    module = load_example(EXAMPLE)
    out = tmp_path_factory.mktemp("stator")
    report, case, fns, b = module.main(out, quick=True, verbose=False)
    return module, report, case, fns, b, out


def _faces(shape):
    out, ex = [], TopExp_Explorer(shape, TopAbs_FACE)
    while ex.More():
        out.append(TopoDS.Face_s(ex.Current()))
        ex.Next()
    return out


def _y_extent(face) -> float:
    box = Bnd_Box()
    BRepBndLib.Add_s(face, box)
    _, y0, _, _, y1, _ = box.Get()
    return y1 - y0


def _split(shape):
    """(blade faces, hub-and-shroud faces, junction edges) of a stator shape, found by OCC topology."""
    faces = _faces(shape)
    blade = [f for f in faces if _y_extent(f) < 300.0]  # the rings span the whole circle
    ancestors = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, ancestors)
    flow_path, junctions = [], []
    for i in range(1, ancestors.Extent() + 1):
        owners = list(ancestors.FindFromIndex(i))
        in_blade = [any(o.IsSame(b) for b in blade) for o in owners]
        if any(in_blade) and not all(in_blade):
            junctions.append(TopoDS.Edge_s(ancestors.FindKey(i)))
            for o, inside in zip(owners, in_blade):
                if not inside and not any(o.IsSame(f) for f in flow_path):
                    flow_path.append(TopoDS.Face_s(o))
    return blade, flow_path, junctions


def _distance_to_surfaces(points, faces) -> np.ndarray:
    """Per point, the smallest OCC projection distance onto the faces' (untrimmed) surfaces."""
    best = np.full(len(points), np.inf)
    for face in faces:
        surface = BRep_Tool.Surface_s(face)
        for k, p in enumerate(points):
            proj = GeomAPI_ProjectPointOnSurf(gp_Pnt(*map(float, p)), surface)
            if proj.NbPoints():
                best[k] = min(best[k], proj.LowerDistance())
    return best


def test_writes_outputs_and_report(run):
    _, report, _, _, _, out = run
    names = sorted(p.name for p in out.iterdir())
    assert names == ["grid_morphed.vtu", "grid_reference.vtu", "morphed.step", "reference.step",
                     "report.json", "stator.png"]  # no temporary files left
    assert (out / "stator.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "report.json").read_text()) == report
    one, two = report["phases"]
    assert (one["n_dof"], two["n_dof"]) == (6, 30)
    assert one["objective"] < 0.5 * one["objective_start"]
    assert two["objective_start"] == pytest.approx(one["objective"], rel=1e-12)  # continuation
    assert two["objective"] < one["objective"]
    assert report["grid"]["max_displacement_mm"] > 1.0  # the grid followed the morph


def test_holes_fixed_apart_and_inside_the_material(run):
    module, report, case, _, _, out = run
    points = np.asarray(report["holes"]["points"])
    assert np.linalg.norm(points[0] - points[1]) >= 60.0
    solid = occ_read_step(out / "morphed.step")
    ex = TopExp_Explorer(solid, TopAbs_SOLID)
    body = TopoDS.Solid_s(ex.Current())
    for p, d in zip(points, np.asarray(report["holes"]["directions"])):
        for depth in np.linspace(0.5, module.HOLE_DEPTH, 5):
            for offset in (np.zeros(3), 0.9 * module.HOLE_RADIUS * np.cross(d, [1.0, 0.0, 0.0])):
                q = p + depth * d + offset
                classifier = BRepClass3d_SolidClassifier(body, gp_Pnt(*map(float, q)), 1e-7)
                assert classifier.State() == TopAbs_IN
    # the final design keeps the clearance (3 SLSQP iterations: feasible to 0.01 mm)
    assert min(report["holes"]["constraint_final_mm"]) >= -1e-2


def test_hole_distance_matches_occ(run):
    module, report, case, fns, b, out = run
    blade, _, _ = _split(occ_read_step(out / "morphed.step"))
    assert len(blade) == 2
    untrimmed = [BRepBuilderAPI_MakeFace(BRep_Tool.Surface_s(f), 1e-9).Face() for f in blade]
    c = fns.constraints(b)
    for k, (p, d) in enumerate(zip(report["holes"]["points"], report["holes"]["directions"])):
        cyl = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(*p), gp_Dir(*d)), module.HOLE_RADIUS,
                                       module.HOLE_DEPTH).Shape()
        occ = min(BRepExtrema_DistShapeShape(cyl, f).Value() for f in untrimmed)
        assert c[k] + module.MARGIN == pytest.approx(occ, abs=1e-6)
        # the trimmed faces (the real blade walls) are at least as far: the constraint is conservative
        trimmed = min(BRepExtrema_DistShapeShape(cyl, f).Value() for f in blade)
        assert trimmed >= occ - 1e-6


def test_gradients_match_central_differences(run):
    _, _, case, fns, b, _ = run
    rng = np.random.default_rng(0)
    h = 1e-4  # mm of arc
    for _ in range(2):
        d = rng.normal(size=b.size)
        d /= np.linalg.norm(d)
        fd_c = (fns.constraints(b + h * d) - fns.constraints(b - h * d)) / (2 * h)
        fd_f = (fns.objective(b + h * d)[0] - fns.objective(b - h * d)[0]) / (2 * h)
        jc = fns.constraint_jacobian(b) @ d
        jf = fns.objective(b)[1] @ d
        assert np.abs(fd_c).max() > 1e-3  # the direction moves the blade at the holes
        np.testing.assert_allclose(jc, fd_c, rtol=1e-5, atol=1e-7)
        assert jf == pytest.approx(fd_f, rel=1e-6)


def test_step_is_valid(run):
    *_, out = run
    check = check_step(out / "morphed.step")
    assert check.valid and check.free_edges == 0 and check.counts["solids"] == 1
    assert BRepCheck_Analyzer(occ_read_step(out / "morphed.step")).IsValid()


def test_junction_on_hub_and_shroud_which_are_unchanged(run):
    module, report, _, _, _, out = run
    reference = module._make_stator().stator(module.SCALE).wrapped  # cadquery, not through jaxmorph
    _, ref_flow, _ = _split(reference)
    blade, flow, junctions = _split(occ_read_step(out / "morphed.step"))
    assert len(ref_flow) == len(flow) == 2 and len(junctions) == 4
    for edge in junctions:
        curve = BRepAdaptor_Curve(edge)
        t = np.linspace(curve.FirstParameter(), curve.LastParameter(), 15)
        pts = np.array([[curve.Value(s).X(), curve.Value(s).Y(), curve.Value(s).Z()] for s in t])
        assert _distance_to_surfaces(pts, ref_flow).max() <= 1e-4  # mm, on hub or shroud
    # the hub and shroud surfaces in the file are the reference ones
    for face in flow:
        surface = BRep_Tool.Surface_s(face)
        u0, u1, v0, v1 = surface.Bounds()
        pts = [surface.Value(u, v) for u in np.linspace(u0, u1, 7) for v in np.linspace(v0, v1, 5)]
        pts = np.array([[p.X(), p.Y(), p.Z()] for p in pts])
        assert _distance_to_surfaces(pts, ref_flow).max() <= 1e-6
    assert report["continuity_final"]["max_junction_gap_mm"] <= 1e-4


def test_cylinder_from_constant_arrays_under_jit():
    """Regression: `min_distance` rebuilds its `Cylinder` from concrete arrays inside ``jit``; the
    direction check used ``float(jnp...)``, a tracer there (a ConcretizationTypeError)."""
    import jax
    import jax.numpy as jnp

    from jaxmorph.design import Cylinder

    c = Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, 2.0], 1.0, 1.0)
    f = jax.jit(lambda x: Cylinder(c.point, c.direction, c.radius, c.depth).distance(x))
    assert float(f(jnp.array([2.0, 0.0, 0.5]))) == pytest.approx(1.0, abs=1e-15)  # radial gap only
    with pytest.raises(ValueError, match="direction must be non-zero"):
        Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 1.0, 1.0)
