"""The double-elbow duct example (``--quick``): geometry, sensitivities, SQP, fixed ends.

References that do not go through the example's code path:

* OpenCASCADE: the duct's STEP files re-read by OCC's own reader, the
  surfaces evaluated by ``Geom_BSplineSurface.D0/D1``; the volumes from
  those evaluations by the divergence theorem (Gauss-Legendre here, not
  `jaxmorph.design.volume`'s Green's-theorem loop integrals), the inlet and
  outlet sections closed by polygons of OCC samples;
* central finite differences of the surface nodes for a Jacobian column;
* the tube formula V = pi r^2 L (circle swept along a curve) for the
  reference volume, to the accuracy of the built surface.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from example_loader import load_example

sys.path.insert(0, str(Path(__file__).resolve().parent))

from occ_reference import occ_surface_d0, occ_surface_d1  # noqa: E402

FOLDER = Path(__file__).resolve().parents[1] / "examples" / "double_elbow_duct"
OUTPUTS = ["convergence.png", "grid_morphed.vtu", "grid_reference.vtu", "morphed.step", "reference.step",
           "report.json", "sensitivity.png"]


def _load(name: str):
    return load_example(FOLDER / f"{name}.py")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    module = _load("duct_case")
    out = tmp_path_factory.mktemp("duct")
    return module, module.main(out, quick=True, verbose=False), out


def _occ_face(path: Path):
    """(face, surface) of the only face of a STEP file, read by OCC's own STEP reader."""
    from occ_reference import occ_read_step
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    shape = occ_read_step(path)
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    face = TopoDS.Face_s(explorer.Current())
    explorer.Next()
    assert not explorer.More(), "one face expected"
    return shape, BRep_Tool.Surface_s(face)


def _gauss_on_spans(knots: list[float], n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    k = np.asarray(knots)
    a, b = k[:-1, None], k[1:, None]
    return (0.5 * (a + b) + 0.5 * (b - a) * x).ravel(), (0.5 * (b - a) * w).ravel()


def _occ_volume(path: Path) -> float:
    r"""Volume enclosed by the duct wall of a STEP file and its inlet and outlet sections.

    The wall's part is $\frac13 \iint S \cdot (S_u \times S_v)\,du\,dv$ by Gauss-Legendre
    on OCC's knot spans (6 points: exact for a bicubic surface) with OCC's ``D1``; the two
    sections are closed by polygons of 20,000 OCC samples.  (OCC's ``BRepGProp.VolumeProperties``
    is for closed shells: on this open face it was 0.3 % off.)
    """
    _, surface = _occ_face(path)
    u, wu = _gauss_on_spans([surface.UKnot(i) for i in range(1, surface.NbUKnots() + 1)])
    v, wv = _gauss_on_spans([surface.VKnot(i) for i in range(1, surface.NbVKnots() + 1)])
    uu, vv = np.meshgrid(u, v, indexing="ij")
    d = occ_surface_d1(surface, uu, vv)
    wall = np.sum(np.outer(wu, wv).ravel() * np.sum(d[:, 0] * np.cross(d[:, 1], d[:, 2]), axis=1)) / 3.0
    u0, u1, v0, v1 = surface.Bounds()
    v = np.linspace(v0, v1, 20001)[:-1]
    caps = 0.0
    for u, outward in ((u0, -1.0), (u1, 1.0)):
        d = occ_surface_d1(surface, np.full_like(v, u), v)  # [S, S_u, S_v]
        ring = d[:, 0]
        area = 0.5 * np.sum(np.cross(ring, np.roll(ring, -1, axis=0)), axis=0)  # vector area
        if np.dot(area, outward * d[:, 1].mean(axis=0)) < 0:
            area = -area
        caps += np.dot(ring.mean(axis=0), area) / 3.0
    return wall + caps


def test_writes_its_files(run):
    _, results, out = run
    assert sorted(p.name for p in out.iterdir()) == OUTPUTS  # no temporary files left
    for name in ("sensitivity.png", "convergence.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = json.loads((out / "report.json").read_text())
    assert report == json.loads(json.dumps(results.report))
    assert report["design"]["n_dof"] == {"step1": 12, "step2": 90}
    assert [p["n_dof"] for p in report["phases"]] == [12, 102]
    import jaxmorph as jm

    for name in ("grid_reference.vtu", "grid_morphed.vtu"):
        mesh = jm.read_mesh(out / name)
        assert mesh.element_counts() == results.case.grid.element_counts()


def test_built_surface_is_the_reimported_step_by_occ(run):
    _, results, out = run
    report = results.report["geometry"]["reference_step"]
    assert report["counts"] == report["re_read_counts"] == {
        "solids": 0, "shells": 1, "faces": 1, "edges": 3, "vertices": 2}
    assert report["occ_valid"] and results.report["final"]["morphed_step"]["occ_valid"]
    assert results.report["final"]["morphed_step"]["re_read_counts"] == report["counts"]
    built = results.case.brep.faces[0].surface
    _, occ = _occ_face(out / "reference.step")
    # OCC's reader makes the closed direction periodic (27 poles for the 28 clamped ones, which
    # jaxmorph.read_step gives back): compare the geometry
    assert (occ.NbUPoles(), occ.UDegree(), occ.VDegree()) == (built.control_points.shape[0], 3, 3)
    assert occ.IsVClosed() and not occ.IsUClosed()
    u0, u1, v0, v1 = occ.Bounds()
    assert (u0, u1, v0, v1) == (0.0, 1.0, 0.0, 1.0)
    uu, vv = np.meshgrid(np.linspace(0.0, 1.0, 37), np.linspace(0.0, 1.0, 29), indexing="ij")
    ours = np.asarray(built.evaluate(uu, vv)).reshape(-1, 3)
    theirs = occ_surface_d0(occ, uu, vv)
    assert np.abs(ours - theirs).max() <= 1e-12 * float(results.case.brep.diagonal)
    # the section at the inlet: a circle of radius 1/2 in the plane x = 0 about the origin
    ring = occ_surface_d0(occ, np.zeros(200), np.linspace(0.0, 1.0, 200))
    assert np.abs(ring[:, 0]).max() <= 1e-9
    assert np.abs(np.linalg.norm(ring, axis=1) - 0.5).max() <= 2e-5


def test_reference_volume(run):
    _, results, out = run
    v0 = results.case.problem.v0
    assert v0 == pytest.approx(_occ_volume(out / "reference.step"), rel=1e-7)
    tube = results.report["geometry"]["built"]["tube_volume_pi_r2_L"]
    assert tube == pytest.approx(math.pi * 0.25 * results.report["geometry"]["built"]["centreline_length"])
    assert v0 == pytest.approx(tube, rel=2e-2)  # the quick duct's fit smooths the elbows' ends


def test_jacobian_columns_match_central_differences(run):
    _, results, _ = run
    param = results.case.param
    h = 1e-5
    for k in (2, results.case.sensitivity_dof):  # a global handle's z, the plotted local handle's z
        e = np.zeros(param.size)
        e[k] = h
        fd = (np.asarray(param.surface_nodes(e)) - np.asarray(param.surface_nodes(-e))) / (2 * h)
        assert np.abs(fd).max() > 1e-3
        assert np.abs(results.jacobian[..., k] - fd).max() <= 1e-7 * np.abs(fd).max()


def test_normal_sensitivity_uses_occ_outward_normals(run):
    module, results, out = run
    _, occ = _occ_face(out / "reference.step")
    n_u, n_v = 41, 16  # the quick grid
    u = np.linspace(0.0, 1.0, n_u)
    v = np.linspace(0.0, 1.0, n_v + 1)[:-1]
    uu, vv = np.meshgrid(u, v, indexing="ij")
    d = occ_surface_d1(occ, uu, vv)
    assert np.abs(d[:, 0] - results.case.grid.points).max() <= 1e-12 * float(results.case.brep.diagonal)
    n = np.cross(d[:, 1], d[:, 2])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    centre = np.array(module.make_duct.centreline(uu.ravel() * results.report["geometry"]["built"][
        "centreline_length"])[0])
    assert np.all(np.sum(n * (d[:, 0] - centre), axis=1) > 0.4)  # outward: away from the centreline
    k = results.case.sensitivity_dof
    expected = np.sum(n * results.jacobian[..., k], axis=1)
    assert np.abs(results.normal_sensitivity - expected).max() <= 1e-9 * np.abs(expected).max()


def test_sqp_decreases_the_objective_in_both_phases(run):
    _, results, _ = run
    one, two = results.report["phases"]
    assert one["objective_start"] == pytest.approx(1.0, rel=1e-12)
    assert one["objective"] < 0.97
    assert two["objective_start"] == pytest.approx(one["objective"], rel=1e-12)  # continuation
    assert two["objective"] < one["objective"]
    assert np.all(results.b1[12:] == 0.0) and np.any(results.b1[:12] != 0.0)
    lower, upper = (np.asarray(v) for v in results.case.param.bounds)
    assert np.all(results.b >= lower - 1e-12) and np.all(results.b <= upper + 1e-12)


def test_final_volume_constraints_hold_by_occ(run):
    module, results, out = run
    ratio = _occ_volume(out / "morphed.step") / _occ_volume(out / "reference.step")
    assert ratio == pytest.approx(results.report["final"]["volume_ratio"], rel=1e-7)
    assert 1.0 - 1e-7 <= ratio <= 1.0 + module.GROWTH + 1e-7
    c = results.report["final"]["constraints"]
    assert min(c["volume_growth"], c["volume_kept"]) >= -1e-7
    # the seam's crease: bounded in RMS by the third constraint (SLSQP's last iterate, a little slack)
    assert results.report["final"]["seam_rms_deg"] <= module.SEAM_RMS_DEG * 1.05
    assert results.report["final"]["continuity_morphed"]["max_g1_deg"] < 1.0


def test_inlet_and_outlet_stay_fixed(run):
    _, results, out = run
    _, before = _occ_face(out / "reference.step")
    _, after = _occ_face(out / "morphed.step")
    v = np.linspace(0.0, 1.0, 101)
    for u in (0.0, 1.0):
        a = occ_surface_d1(before, np.full_like(v, u), v)
        b = occ_surface_d1(after, np.full_like(v, u), v)
        assert np.abs(a[:, 0] - b[:, 0]).max() <= 1e-9  # the section
        assert np.abs(a[:, 1] - b[:, 1]).max() <= 1e-8  # and the wall's tangent across it
    # while the middle moved
    mid = np.full_like(v, 0.5)
    assert np.abs(occ_surface_d0(before, mid, v) - occ_surface_d0(after, mid, v)).max() > 1e-2
    assert results.report["final"]["inlet_outlet_max_displacement"] <= 1e-9
