"""STEP / IGES import and STEP export (issue #3): topology kept, geometry from the arrays, valid.

Every model is read (real STEP files from ``tests/data``, cadquery models
from ``models.py``), written back unchanged and re-imported with
OpenCASCADE; the re-imported shape is compared with the source by counts,
validity, sampled surface points, edge tolerances and volume.  A model
scaled by 1.1 through its jaxmorph arrays must come back with 1.331 times
the volume: proof that the written geometry is the arrays'.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import warnings
from pathlib import Path

import equinox as eqx
import models
import numpy as np
import pytest
from occ_reference import occ_curve_d0, occ_surface_d0
from OCP.BRep import BRep_Tool
from OCP.BRepBuilderAPI import BRepBuilderAPI_Copy, BRepBuilderAPI_MakeEdge
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepGProp import BRepGProp
from OCP.BRepTools import BRepTools
from OCP.Geom import Geom_Circle
from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt
from OCP.GProp import GProp_GProps
from OCP.IGESControl import IGESControl_Controller, IGESControl_Writer
from OCP.STEPControl import STEPControl_AsIs, STEPControl_Controller, STEPControl_Reader, STEPControl_Writer
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID, TopAbs_VERTEX
from OCP.TopExp import TopExp
from OCP.TopoDS import TopoDS
from OCP.TopTools import TopTools_IndexedMapOfShape

import jaxmorph
import jaxmorph.io._step as step_module
from jaxmorph.io import (
    brep_from_occ,
    brep_to_occ,
    check_step,
    curve_to_occ,
    read_iges,
    read_step,
    surface_to_occ,
    write_step,
)
from jaxmorph.io._brep_occ import _convert_curve

DATA = Path(__file__).parent / "data"
FILES = ("ubend2.stp", "test_pipe.step", "simple_wing.stp")
BUILT = ("filleted_box", "lofted_wing", "wing_body")
MODELS = FILES + BUILT
MM_PER = {"mm": 1.0, "ft": 304.8, "in": 25.4, "m": 1000.0}
KINDS = {"solids": TopAbs_SOLID, "shells": TopAbs_SHELL, "faces": TopAbs_FACE,
         "edges": TopAbs_EDGE, "vertices": TopAbs_VERTEX}
SURFACE_TOL = 1e-9  # relative to the bounding-box diagonal
VOLUME_TOL = 1e-9  # relative


# ---------------------------------------------------------------------------
# OCC helpers
# ---------------------------------------------------------------------------


def _map(shape, kind):
    m = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, kind, m)
    return m


def occ_counts(shape) -> dict:
    return {name: _map(shape, kind).Extent() for name, kind in KINDS.items()}


def edge_tolerances(shape) -> np.ndarray:
    m = _map(shape, TopAbs_EDGE)
    return np.array([BRep_Tool.Tolerance_s(TopoDS.Edge_s(m(i))) for i in range(1, m.Extent() + 1)])


def edge_points(shape) -> np.ndarray:
    """``(n_edges, 3, 3)``: start, middle and end of each edge's 3-D curve (a degenerate one: its vertex)."""
    m = _map(shape, TopAbs_EDGE)
    out = []
    for i in range(1, m.Extent() + 1):
        e = TopoDS.Edge_s(m(i))
        first, last = BRep_Tool.Range_s(e)
        curve = BRep_Tool.Curve_s(e, 0.0, 0.0)
        if curve is None:
            p = BRep_Tool.Pnt_s(TopExp.FirstVertex_s(e)).Coord()
            out.append([p, p, p])
        else:
            out.append([curve.Value(t).Coord() for t in (first, 0.5 * (first + last), last)])
    return np.array(out)


def matched_tolerances(source, other):
    """Edge tolerances of ``other`` and of the source edge that matches each one.

    The STEP reader numbers edges and vertices its own way (faces keep their
    order), so edges are matched by their start, middle and end points.
    """
    a, b = edge_points(source), edge_points(other)
    flipped = a[:, ::-1]
    d = np.minimum(np.abs(b[:, None] - a[None]).max(axis=(2, 3)),
                   np.abs(b[:, None] - flipped[None]).max(axis=(2, 3)))
    return edge_tolerances(other), edge_tolerances(source)[d.argmin(axis=1)], d.min(axis=1)


def volume(shape) -> float:
    """Adaptive GProp volume: the default Gauss rule was 21% off on the lofted wing."""
    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape, props, 1e-12, True)
    return props.Mass()


def occ_read(path, unit: str):
    """A plain OCC read (no jaxmorph), in ``unit``."""
    reader = STEPControl_Reader()
    assert str(reader.ReadFile(str(path))).endswith("RetDone")
    reader.SetSystemLengthUnit(MM_PER[unit])
    reader.TransferRoots()
    return reader.OneShape()


def occ_write(shape, path) -> None:
    STEPControl_Controller.Init_s()
    writer = STEPControl_Writer()
    writer.Transfer(shape, STEPControl_AsIs)
    assert str(writer.Write(str(path))).endswith("RetDone")


def face_grids(shape, n: int = 9):
    """Per face of the shape: (surface, u grid, v grid) over the face's UV bounds."""
    faces = _map(shape, TopAbs_FACE)
    out = []
    for i in range(1, faces.Extent() + 1):
        face = TopoDS.Face_s(faces(i))
        u0, u1, v0, v1 = BRepTools.UVBounds_s(face)
        u, v = np.meshgrid(np.linspace(u0, u1, n), np.linspace(v0, v1, n), indexing="ij")
        out.append((BRep_Tool.Surface_s(face), u, v))
    return out


def scaled(brep, factor: float):
    """The BRep with surface and edge control points and vertices scaled about the origin."""
    faces = tuple(eqx.tree_at(lambda f: f.surface.control_points, f, f.surface.control_points * factor)
                  for f in brep.faces)
    edges = tuple(e if e.curve is None else
                  eqx.tree_at(lambda e: e.curve.control_points, e, e.curve.control_points * factor)
                  for e in brep.edges)
    return eqx.tree_at(lambda b: (b.faces, b.edges, b.vertices), brep, (faces, edges, brep.vertices * factor))


# ---------------------------------------------------------------------------
# the models and their round trips (built once per module)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def originals():
    """name -> (input OCC shape before conversion, BRep)."""
    out = {}
    for name in FILES:
        path = DATA / name
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # simple_wing: point faces dropped (tested below)
            brep = read_step(path)
        out[name] = (occ_read(path, brep.unit), brep)
    for name in BUILT:
        shape = getattr(models, name)()
        out[name] = (shape.wrapped, brep_from_occ(shape, name=name))
    return out


@pytest.fixture(scope="module")
def round_trips(originals, tmp_path_factory):
    """name -> (written file, OCC re-import, jaxmorph re-import)."""
    folder = tmp_path_factory.mktemp("round_trip")
    out = {}
    for name, (_, brep) in originals.items():
        path = folder / f"{name}.step"
        assert write_step(brep, path) == path
        out[name] = (path, occ_read(path, brep.unit), read_step(path))
    return out


# ---------------------------------------------------------------------------
# import: numbering and conventions
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODELS)
def test_import_numbering_and_conventions(originals, name):
    _, brep = originals[name]
    source = brep.source.shape
    assert brep.counts == occ_counts(source)
    diag = float(brep.diagonal)
    vertices = np.asarray(brep.vertices)
    surfaces = [surface_to_occ(f.surface) for f in brep.faces]
    for i, face in enumerate(brep.faces):
        assert face.loops[0].outer and not any(lp.outer for lp in face.loops[1:])
        for j, loop in enumerate(face.loops):
            uv_loop = []
            for k, co in enumerate(loop.coedges):
                edge = brep.edges[co.edge]
                # a p-curve's domain is its edge's range (same parameter)
                assert np.allclose(co.pcurve.domain, edge.range, rtol=0, atol=1e-9 * (1 + abs(edge.range[1])))
                t = np.linspace(*edge.range, 7)
                pc = curve_to_occ(co.pcurve)
                uv = np.array([pc.Value(s).Coord() for s in t])
                on_surface = np.array([surfaces[i].Value(a, b).Coord() for a, b in uv])
                along = vertices[edge.vertices[0]][None] if edge.degenerate else np.array(
                    [curve_to_occ(edge.curve).Value(s).Coord() for s in t])
                assert np.abs(on_surface - along).max() <= 1e-5 * diag, (i, j, k)
                uv_loop.append(uv[::-1] if co.reversed else uv)
            # the outer loop runs counter-clockwise in (u, v), holes clockwise
            poly = np.concatenate(uv_loop)
            area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
            assert (area > 0) == loop.outer, (i, j, area)
    for e, edge in enumerate(brep.edges):
        assert edge.degenerate == (edge.curve is None)
        for ref in edge.coedges:
            assert brep.coedge(ref).edge == e
        if edge.is_seam:  # one use of each orientation
            assert sorted(brep.coedge(r).reversed for r in edge.coedges) == [False, True]
        if not edge.degenerate:  # ends by OCC, as the points along the edges above
            ends = occ_curve_d0(curve_to_occ(edge.curve), np.array(edge.range))
            assert np.abs(ends - vertices[list(edge.vertices)]).max() <= 1e-6 * diag
    in_shells = {f for s in brep.shells for f in s.faces}
    assert sorted(in_shells | set(brep.free_faces)) == list(range(len(brep.faces)))


def test_import_topology_of_each_model(originals):
    counts = {name: brep.counts for name, (_, brep) in originals.items()}
    box, wing, wing_body = (originals[n][1] for n in BUILT)
    assert counts["filleted_box"] == {"solids": 1, "shells": 1, "faces": 10, "edges": 24, "vertices": 16}
    assert [s.closed for s in box.shells] == [True]
    # lofted wing: skin, trailing-edge strip, root face, tip cap
    assert counts["lofted_wing"]["faces"] == 4 and wing.shells[0].closed
    # wing-body: the body's face has an inner loop where the wing enters it;
    # the body of revolution has a seam and two degenerate edges at its poles
    assert any(len(f.loops) == 2 for f in wing_body.faces)
    assert sum(e.degenerate for e in wing_body.edges) == 2
    assert sum(e.is_seam for e in wing_body.edges) == 1
    assert any(f.is_trimmed for f in wing_body.faces)
    # ubend: one open shell of 4 faces sharing edges; pipe: 6 one-face shells
    ubend, pipe, simple = (originals[n][1] for n in FILES)
    assert len(ubend.shells) == 1 and not ubend.shells[0].closed and len(ubend.shared_edges()) > 0
    assert len(pipe.shells) == 6 and not pipe.shared_edges()
    # simple_wing: bare patches, no shells, no shared edges
    assert simple.shells == () and len(simple.free_faces) == len(simple.faces) == 9
    assert all(len(set(e.faces)) == 1 for e in simple.edges)  # seams of closed patches only


def test_point_faces_are_dropped_with_a_warning():
    with pytest.warns(UserWarning, match=r"dropped 4 face\(s\) collapsed to a point"):
        brep = read_step(DATA / "simple_wing.stp")
    assert len(brep.faces) == 9
    assert brep.name == str((DATA / "simple_wing.stp").resolve())


# ---------------------------------------------------------------------------
# export of unchanged arrays: the round trip
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODELS)
def test_round_trip_counts_and_validity(originals, round_trips, name):
    _, brep = originals[name]
    _, occ_shape, again = round_trips[name]
    expected = dict(brep.counts)
    # STEP has no free faces: the writer puts each in a shell of its own
    expected["shells"] += len(brep.free_faces)
    assert occ_counts(occ_shape) == expected
    assert again.counts == expected
    assert BRepCheck_Analyzer(occ_shape).IsValid()
    assert BRepCheck_Analyzer(brep_to_occ(brep)).IsValid()
    assert again.unit == brep.unit


@pytest.mark.parametrize("name", MODELS)
def test_check_step_counts_free_edges(originals, round_trips, name):
    """OCC's free edges in the written file = the BRep's edges used by one coedge (not seams)."""
    _, brep = originals[name]
    path, _, _ = round_trips[name]
    ours = sum(1 for e in brep.edges if not e.degenerate and len(e.coedges) == 1)
    assert check_step(path).free_edges == ours


@pytest.mark.parametrize("name", MODELS)
def test_round_trip_surfaces(originals, round_trips, name):
    _, brep = originals[name]
    _, _, again = round_trips[name]
    diag = float(brep.diagonal)
    grids = face_grids(brep.source.shape)
    again_faces = _map(again.source.shape, TopAbs_FACE)
    worst_file = worst_jax = 0.0
    for i, (surface, u, v) in enumerate(grids):
        reference = occ_surface_d0(surface, u, v)
        reimported = occ_surface_d0(BRep_Tool.Surface_s(TopoDS.Face_s(again_faces(i + 1))), u, v)
        ours = np.asarray(brep.faces[i].surface.evaluate(u.ravel(), v.ravel()))
        worst_file = max(worst_file, np.abs(reimported - reference).max())
        worst_jax = max(worst_jax, np.abs(ours - reference).max())
    assert worst_file <= SURFACE_TOL * diag
    assert worst_jax <= SURFACE_TOL * diag


@pytest.mark.parametrize("name", MODELS)
def test_round_trip_edge_tolerances(originals, round_trips, name):
    original, brep = originals[name]
    _, occ_shape, _ = round_trips[name]
    source = edge_tolerances(brep.source.shape)
    # what was written (route 1 keeps the numbering)
    assert np.all(edge_tolerances(brep_to_occ(brep)) <= np.maximum(1e-7, 1.01 * source))
    # what OCC reads back, edge by matching edge
    tol, tol_source, distance = matched_tolerances(brep.source.shape, occ_shape)
    assert distance.max() <= 1e-9 * float(brep.diagonal)
    # STEP holds no edge tolerances: OCC's reader measures each edge again and
    # adds its own margin (up to 10% seen on test_pipe.step's caps)
    assert np.all(tol <= np.maximum(1e-7, 1.1 * tol_source))
    # the conversion to NURBS kept the input's tolerance level
    assert source.max() <= max(1e-7, 1.01 * edge_tolerances(original).max())


@pytest.mark.parametrize("name", BUILT)
def test_round_trip_volume(originals, round_trips, name):
    original, brep = originals[name]
    _, occ_shape, _ = round_trips[name]
    assert [s.closed for s in brep.shells] == [True]
    v_source = volume(brep.source.shape)
    assert abs(volume(occ_shape) / v_source - 1) <= VOLUME_TOL
    assert abs(volume(brep_to_occ(brep)) / v_source - 1) <= VOLUME_TOL
    # NURBS conversion vs the cadquery input (measured: wing-body 6e-10)
    assert abs(v_source / volume(original) - 1) <= 2 * VOLUME_TOL


def test_occ_alone_loses_the_wing_body(originals, tmp_path):
    """Why write_step rewrites pole edges (``prepare_for_step``): OCC's own round trip
    of the wing-body reads back a "valid" solid with a tenth of the volume."""
    original, brep = originals["wing_body"]
    occ_write(original, tmp_path / "occ.step")
    back = occ_read(tmp_path / "occ.step", "mm")
    assert BRepCheck_Analyzer(back).IsValid()
    assert volume(back) < 0.2 * volume(original)


def test_copy_keeps_the_numbering(originals):
    """Route 1 relies on BRepBuilderAPI_Copy's indexed maps being in the source's order."""
    _, brep = originals["wing_body"]
    source = brep.source.shape
    copy = BRepBuilderAPI_Copy(source, True, False).Shape()
    for kind in (TopAbs_VERTEX,):
        a, b = _map(source, kind), _map(copy, kind)
        for i in range(1, a.Extent() + 1):
            pa = BRep_Tool.Pnt_s(TopoDS.Vertex_s(a(i))).Coord()
            pb = BRep_Tool.Pnt_s(TopoDS.Vertex_s(b(i))).Coord()
            assert pa == pb
    fa, fb = face_grids(source, 3), face_grids(copy, 3)
    for (sa, u, v), (sb, _, _) in zip(fa, fb):
        assert np.array_equal(occ_surface_d0(sa, u, v), occ_surface_d0(sb, u, v))


@pytest.mark.parametrize("name", MODELS)
def test_export_without_source(originals, name):
    """Route 2: a BRep with no OCC source is built from its tables."""
    _, brep = originals[name]
    shape = brep_to_occ(dataclasses.replace(brep, source=None))
    assert occ_counts(shape) == brep.counts
    assert BRepCheck_Analyzer(shape).IsValid()
    assert np.all(edge_tolerances(shape) <= np.maximum(1e-7, 1.01 * edge_tolerances(brep.source.shape)))
    if brep.solids:
        assert abs(volume(shape) / volume(brep.source.shape) - 1) <= VOLUME_TOL


def test_export_without_source_orients_closed_solids(originals):
    _, brep = originals["filleted_box"]
    flipped = tuple(dataclasses.replace(f, reversed=not f.reversed) for f in brep.faces)
    inside_out = dataclasses.replace(brep, faces=flipped, source=None)
    shape = brep_to_occ(inside_out)
    assert BRepCheck_Analyzer(shape).IsValid()
    assert math.isclose(volume(shape), volume(brep.source.shape), rel_tol=VOLUME_TOL)


# ---------------------------------------------------------------------------
# export of changed arrays
# ---------------------------------------------------------------------------


def test_curves_must_cover_their_edge_range(originals, tmp_path):
    _, brep = originals["filleted_box"]
    curve = brep.edges[3].curve
    shifted = jaxmorph.NurbsCurve(curve.control_points, [k + 0.5 for k in curve.knots], curve.degree,
                                  curve.weights)
    moved = eqx.tree_at(lambda b: b.edges[3].curve, brep, shifted)
    with pytest.raises(ValueError, match=r"edge 3 curve: domain .* does not cover the edge range"):
        write_step(moved, tmp_path / "x.step")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", BUILT)
def test_scaled_arrays_are_what_is_written(originals, tmp_path, name):
    _, brep = originals[name]
    big = scaled(brep, 1.1)
    path = write_step(big, tmp_path / "scaled.step")
    back = occ_read(path, "mm")
    assert BRepCheck_Analyzer(back).IsValid()
    assert occ_counts(back) == brep.counts
    assert abs(volume(back) / volume(brep.source.shape) / 1.331 - 1) <= VOLUME_TOL
    tol, tol_source, _ = matched_tolerances(brep.source.shape, back)
    assert np.all(tol <= np.maximum(1e-7, 1.01 * 1.1 * tol_source))
    # points: 1.1 x the source's, face by face
    for (s0, u, v), (s1, _, _) in zip(face_grids(brep.source.shape, 5), face_grids(back, 5)):
        assert np.abs(occ_surface_d0(s1, u, v) - 1.1 * occ_surface_d0(s0, u, v)).max() <= 1e-9 * float(
            big.diagonal)
    # route 2 agrees
    assert abs(volume(brep_to_occ(dataclasses.replace(big, source=None))) / volume(back) - 1) <= VOLUME_TOL


# ---------------------------------------------------------------------------
# units
# ---------------------------------------------------------------------------


def test_units_of_simple_wing(tmp_path):
    path = DATA / "simple_wing.stp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        feet = read_step(path)
        mm = read_step(path, unit="mm")
        metres = read_step(path, unit="m")
    assert (feet.unit, mm.unit, metres.unit) == ("ft", "mm", "m")
    # OpenVSP wing: 50 ft half span
    lo, hi = (np.asarray(x) for x in feet.bounding_box())
    assert math.isclose(hi[1] - lo[1], 50.0, rel_tol=1e-12)
    np.testing.assert_allclose(mm.vertices, 304.8 * feet.vertices, rtol=1e-13, atol=1e-9)
    np.testing.assert_allclose(metres.vertices, 0.3048 * feet.vertices, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(mm.faces[2].surface.control_points,
                               304.8 * feet.faces[2].surface.control_points, rtol=1e-13, atol=1e-9)
    # written in the BRep's unit, read back in it
    out = write_step(feet, tmp_path / "wing_ft.step")
    assert "'FOOT'" in out.read_text()
    again = read_step(out)
    assert again.unit == "ft"

    def points(brep):  # the reader numbers vertices its own way
        return np.unique(np.asarray(brep.vertices).round(9), axis=0)

    np.testing.assert_allclose(points(again), points(feet), rtol=0, atol=1e-9)
    out_mm = write_step(mm, tmp_path / "wing_mm.step")
    assert "'FOOT'" not in out_mm.read_text()
    np.testing.assert_allclose(points(read_step(out_mm, unit="ft")), points(feet), rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="unknown length unit"):
        read_step(path, unit="furlong")


def test_read_iges(tmp_path):
    shape = models.filleted_box()
    IGESControl_Controller.Init_s()
    writer = IGESControl_Writer("IN", 1)  # shape in mm, file in inches, B-Rep mode
    writer.AddShape(shape.wrapped)
    writer.ComputeModel()
    path = tmp_path / "box.igs"
    assert writer.Write(str(path))
    inches = read_iges(path)
    mm = read_iges(path, unit="mm")
    assert (inches.unit, mm.unit) == ("in", "mm")
    assert inches.counts == mm.counts == occ_counts(shape.wrapped)
    np.testing.assert_allclose(25.4 * inches.vertices, mm.vertices, rtol=0, atol=1e-12)
    assert abs(volume(mm.source.shape) / shape.Volume() - 1) <= 1e-9  # IGES writes 1e-12-ish digits
    assert BRepCheck_Analyzer(brep_to_occ(inches)).IsValid()


# ---------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.step"):
        read_step(tmp_path / "nothing.step")
    with pytest.raises(FileNotFoundError, match="nothing.igs"):
        read_iges(tmp_path / "nothing.igs")


def test_not_a_step_file(tmp_path):
    path = tmp_path / "notes.step"
    path.write_text("these are my notes,\nnot a STEP file\n")
    with pytest.raises(ValueError, match=r"notes\.step: not a readable STEP file"):
        read_step(path)
    with pytest.raises(ValueError, match=r"notes\.step"):
        read_iges(path)


def test_step_without_surfaces(tmp_path):
    edge = BRepBuilderAPI_MakeEdge(gp_Pnt(0, 0, 0), gp_Pnt(1, 2, 3)).Edge()
    path = tmp_path / "curve.step"
    occ_write(edge, path)
    with pytest.raises(ValueError, match=r"curve\.step: .*no surfaces"):
        read_step(path)


def test_step_with_an_entity_occ_cannot_translate(tmp_path):
    """One broken B-spline surface: OCC drops its body; read_step must not return the rest."""
    both = models.filleted_box().fuse(models.filleted_box().translate((5, 0, 0)))
    path = write_step(brep_from_occ(both), tmp_path / "good.step")
    text = path.read_text()
    plane = "B_SPLINE_SURFACE_WITH_KNOTS('',1,1,"
    assert plane in text
    broken = tmp_path / "broken.step"
    broken.write_text(text.replace(plane, "B_SPLINE_SURFACE_WITH_KNOTS('',1,7,", 1))  # degree 7, 2 poles
    good = read_step(path)  # two bodies in one file
    assert good.counts["solids"] == 2 and good.counts["faces"] == 20
    assert all(s.closed for s in good.shells)
    with pytest.raises(ValueError, match=r"broken\.step: OpenCASCADE translated 10 of its 20 faces; "
                                         r"entity \d+ \(StepShape_ManifoldSolidBrep\): .*not translated"):
        read_step(broken)


def test_curve_that_cannot_be_converted():
    circle = Geom_Circle(gp_Ax2(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1)), 1.0)
    with pytest.raises(ValueError, match="edge 7: cannot convert a Geom_Circle"):
        _convert_curve(circle, 0.0, 1.0, "edge 7")


# ---------------------------------------------------------------------------
# writing: atomic, never over the input unless asked
# ---------------------------------------------------------------------------


def test_failed_write_leaves_no_file(originals, tmp_path, monkeypatch):
    _, brep = originals["filleted_box"]

    def fail_halfway(shape, tmp, unit, path):
        Path(tmp).write_text("ISO-10303-21;\nHEADER;\n")  # a partial file
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(step_module, "_write_shape", fail_halfway)
    target = tmp_path / "out.step"
    with pytest.raises(OSError, match="simulated"):
        write_step(brep, target)
    assert list(tmp_path.iterdir()) == []
    # an existing file is left as it was
    target.write_text("old contents")
    with pytest.raises(OSError, match="simulated"):
        write_step(brep, target)
    assert target.read_text() == "old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.step"]
    monkeypatch.undo()
    # geometry OCC refuses: no file either
    broken = eqx.tree_at(lambda b: b.faces[0].surface.control_points, brep,
                         brep.faces[0].surface.control_points * np.nan)
    with pytest.raises(ValueError, match="face 0: surface"):
        write_step(broken, tmp_path / "nan.step")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.step"]
    with pytest.raises(FileNotFoundError, match="no such folder"):
        write_step(brep, tmp_path / "missing" / "out.step")


def test_input_is_not_overwritten_without_the_flag(tmp_path, monkeypatch):
    path = tmp_path / "ubend.stp"
    shutil.copy(DATA / "ubend2.stp", path)
    before = path.read_bytes()
    brep = read_step(path)
    assert brep.name == str(path.resolve())
    with pytest.raises(ValueError, match="overwrite_input=True"):
        write_step(brep, path)
    monkeypatch.chdir(tmp_path)  # the same file by another name
    with pytest.raises(ValueError, match="overwrite_input=True"):
        write_step(brep, "ubend.stp")
    assert path.read_bytes() == before
    write_step(brep, path, overwrite_input=True)
    assert path.read_bytes() != before
    assert read_step(path).counts == brep.counts


def test_top_level_names_are_lazy():
    assert jaxmorph.read_step is read_step
    assert jaxmorph.read_iges is read_iges
    assert jaxmorph.write_step is write_step
    assert {"read_step", "read_iges", "write_step"} <= set(dir(jaxmorph))
    with pytest.raises(AttributeError):
        jaxmorph.no_such_name  # noqa: B018


def test_written_files_get_ordinary_permissions(originals, tmp_path):
    """A new file gets 0o666 less the umask (not mkstemp's 0o600); a replaced file keeps its mode."""
    _, brep = originals["filleted_box"]
    umask = os.umask(0o022)
    try:
        new = write_step(brep, tmp_path / "new.step")
        assert new.stat().st_mode & 0o777 == 0o644
        old = tmp_path / "old.step"
        old.write_text("x")
        old.chmod(0o640)
        write_step(brep, old)
        assert old.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(umask)


@pytest.mark.slow
@pytest.mark.parametrize("name", [m for m in MODELS if m != "lofted_wing"])
def test_round_trip_keeps_continuity(originals, round_trips, name):
    """continuity() on every model, before and after the STEP round trip.

    Not on the lofted wing: its skin, trailing-edge strip and tip cap, and the
    edges between them, are in the wing-body too (continuity runs op by op:
    seconds per model).
    """
    _, brep = originals[name]
    _, _, again = round_trips[name]
    before, after = jaxmorph.continuity(brep), jaxmorph.continuity(again)
    assert len(after.edges) == len(before.edges)
    # watertight as read (the wing-body's boolean left 5e-6 edge tolerances in its input)
    assert before.max_g0_relative <= 1e-6
    assert abs(after.max_g0 - before.max_g0) <= 1e-9 * before.diagonal
    if np.isfinite(before.max_g1_degrees):
        assert after.max_g1_degrees == pytest.approx(before.max_g1_degrees, abs=1e-6)
