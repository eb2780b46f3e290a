"""Face names and colours from STEP files (issue #4): read, selected by, kept on export.

The files are written here with OpenCASCADE's XCAF writer directly (not
with jaxmorph): the lofted wing of ``models.py`` with a name on every face,
a grey colour on the solid and own colours on the root and tip faces, so
the skin and trailing-edge strip inherit the solid's colour.  Faces are
matched to what was written by their centroids, never by number.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import cadquery as cq
import equinox as eqx
import jax
import models
import numpy as np
import pytest
from OCP.BRepGProp import BRepGProp
from OCP.GProp import GProp_GProps
from OCP.Interface import Interface_Static
from OCP.Quantity import Quantity_Color, Quantity_TOC_sRGB
from OCP.STEPCAFControl import STEPCAFControl_Controller, STEPCAFControl_Reader, STEPCAFControl_Writer
from OCP.STEPControl import STEPControl_AsIs
from OCP.TCollection import TCollection_ExtendedString
from OCP.TDataStd import TDataStd_Name
from OCP.TDF import TDF_Label, TDF_LabelSequence
from OCP.TDocStd import TDocStd_Document
from OCP.TopAbs import TopAbs_FACE
from OCP.TopExp import TopExp
from OCP.TopTools import TopTools_IndexedMapOfShape
from OCP.XCAFApp import XCAFApp_Application
from OCP.XCAFDoc import XCAFDoc_ColorSurf, XCAFDoc_DocumentTool

import jaxmorph as jm
import jaxmorph.io._step as step_module
from jaxmorph.brep import Face
from jaxmorph.io import brep_from_occ, read_step, write_step
from jaxmorph.morph import select_faces

DATA = Path(__file__).parent / "data"
GREY = (0.6, 0.6, 0.6)
COLOURS = {"root": (0.8, 0.1, 0.1), "tip": (0.1, 0.2, 0.9)}  # the skin and TE strip: GREY (the solid's)
NAMES = ("skin", "trailing_edge", "root", "tip")


def _faces(shape) -> list:
    m = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_FACE, m)
    return [m(i) for i in range(1, m.Extent() + 1)]


def _centroid_and_area(face) -> tuple[np.ndarray, float]:
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props)
    return np.array(props.CentreOfMass().Coord()), props.Mass()


def _wing_face_names(shape) -> list[str]:
    """Names of the lofted wing's faces by geometry.

    The root is at y = 0, the tip at y = 3, the TE strip is the smallest of the others, the skin the largest.
    """
    props = [_centroid_and_area(f) for f in _faces(shape)]
    names = [""] * len(props)
    for i, (c, _) in enumerate(props):
        if abs(c[1]) < 1e-6:
            names[i] = "root"
        elif abs(c[1] - 3.0) < 1e-6:
            names[i] = "tip"
    rest = sorted((a, i) for i, (_, a) in enumerate(props) if not names[i])
    names[rest[0][1]], names[rest[-1][1]] = "trailing_edge", "skin"
    assert sorted(names) == sorted(NAMES)
    return names


def write_xcaf(shape, path, names=None, face_colours=None, solid_colour=None) -> None:
    """Write ``shape`` with OCC's XCAF writer: names / colours per face number, a colour on the shape."""
    STEPCAFControl_Controller.Init_s()
    doc = TDocStd_Document(TCollection_ExtendedString("MDTV-XCAF"))
    XCAFApp_Application.GetApplication_s().InitDocument(doc)
    shapes = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    colours = XCAFDoc_DocumentTool.ColorTool_s(doc.Main())
    label = shapes.AddShape(shape, False)
    assert not shapes.IsReference_s(label)  # an unlocated shape: faces are sub-shapes of the label
    if solid_colour is not None:
        colours.SetColor(label, Quantity_Color(*solid_colour, Quantity_TOC_sRGB), XCAFDoc_ColorSurf)
    for i, face in enumerate(_faces(shape)):
        name = names[i] if names else ""
        colour = (face_colours or {}).get(i)
        if not name and colour is None:
            continue
        sub = shapes.AddSubShape(label, face)
        assert not sub.IsNull()
        if name:
            TDataStd_Name.Set_s(sub, TCollection_ExtendedString(name))
        if colour is not None:
            colours.SetColor(sub, Quantity_Color(*colour, Quantity_TOC_sRGB), XCAFDoc_ColorSurf)
    Interface_Static.SetIVal_s("write.stepcaf.subshapes.name", 1)
    writer = STEPCAFControl_Writer()
    writer.SetNameMode(True)
    writer.SetColorMode(True)
    assert writer.Transfer(doc, STEPControl_AsIs)
    assert str(writer.Write(str(path))).endswith("RetDone")


def expected_labels(brep, written_shape, names, colours) -> list[tuple[str, tuple | None]]:
    """(name, colour) each face of ``brep`` should have: those of the written face with the same centroid."""
    written = np.array([_centroid_and_area(f)[0] for f in _faces(written_shape)])
    out = []
    for f in _faces(brep.source.shape):  # the BRep's face i is face i + 1 of its source's map
        d = np.linalg.norm(written - _centroid_and_area(f)[0], axis=1)
        assert d.min() < 1e-6 * (1 + np.abs(written).max()) and np.sort(d)[1] > 1e-3
        k = int(d.argmin())
        out.append((names[k], colours[k]))
    return out


@pytest.fixture(scope="module")
def wing_file(tmp_path_factory):
    """(path, written OCC shape, name per written face, colour per written face)."""
    shape = brep_from_occ(models.lofted_wing()).source.shape  # B-spline faces, unlocated
    names = _wing_face_names(shape)
    face_colours = {i: COLOURS[n] for i, n in enumerate(names) if n in COLOURS}
    path = tmp_path_factory.mktemp("names") / "wing_named.step"
    write_xcaf(shape, path, names, face_colours, solid_colour=GREY)
    colours = [face_colours.get(i, GREY) for i in range(len(names))]
    return path, shape, names, colours


@pytest.fixture(scope="module")
def wing(wing_file):
    return read_step(wing_file[0])


@pytest.fixture(scope="module")
def morph(wing):
    return models.three_handle_morph(wing)


D = [np.array([[0, 0, 0.1], [0.0, 0.05, 0], [0, 0, 0.02]])]


def _moved_faces(before, after) -> set[int]:
    return {i for i, (a, b) in enumerate(zip(before.faces, after.faces))
            if not np.array_equal(np.asarray(a.surface.control_points), np.asarray(b.surface.control_points))}


# ---------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------


def test_the_file_holds_names_and_colours(wing_file):
    text = wing_file[0].read_text()
    assert sorted(re.findall(r"ADVANCED_FACE\('(\w*)'", text)) == sorted(NAMES)
    # colours are written as given (sRGB), the solid's and the two faces' own
    found = re.findall(r"COLOUR_RGB\('[^']*',([^,]+),([^,]+),([^)]+)\)", text)
    rgb = {tuple(round(float(c), 6) for c in m) for m in found}
    assert rgb == {GREY, *COLOURS.values()}


def test_names_and_colours_on_the_right_faces(wing_file, wing):
    path, shape, names, colours = wing_file
    expected = expected_labels(wing, shape, names, colours)
    assert sorted(n for n, _ in expected) == sorted(NAMES)
    for i, (face, (name, colour)) in enumerate(zip(wing.faces, expected)):
        assert face.name == name, i
        np.testing.assert_allclose(face.colour, colour, atol=1e-6, err_msg=f"face {i} ({name})")
        assert isinstance(face.colour, tuple) and all(isinstance(c, float) for c in face.colour)


def test_colours_agree_with_occ_xcaf_reader(wing_file, wing):
    """OCC's own XCAF reader gives the same face colours (own, else the solid's)."""
    doc = TDocStd_Document(TCollection_ExtendedString("MDTV-XCAF"))
    XCAFApp_Application.GetApplication_s().InitDocument(doc)
    reader = STEPCAFControl_Reader()
    reader.SetColorMode(True)
    assert str(reader.ReadFile(str(wing_file[0]))).endswith("RetDone")
    assert reader.Transfer(doc)
    shapes = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    colours = XCAFDoc_DocumentTool.ColorTool_s(doc.Main())
    roots = TDF_LabelSequence()
    shapes.GetFreeShapes(roots)
    assert roots.Length() == 1
    root = roots.Value(1)
    if shapes.IsReference_s(root):
        proto = TDF_Label()
        shapes.GetReferredShape_s(root, proto)
        root = proto
    solid_colour = Quantity_Color()
    assert colours.GetColor_s(root, XCAFDoc_ColorSurf, solid_colour)
    occ = {}
    for face in _faces(shapes.GetShape_s(root)):
        c = Quantity_Color()
        if not colours.GetColor(face, XCAFDoc_ColorSurf, c):
            c = solid_colour
        occ[tuple(np.round(_centroid_and_area(face)[0], 6))] = c.Values(Quantity_TOC_sRGB)
    ours = {tuple(np.round(_centroid_and_area(f)[0], 6)): wing.faces[i].colour
            for i, f in enumerate(_faces(wing.source.shape))}
    assert occ.keys() == ours.keys()
    for k in occ:
        np.testing.assert_allclose(ours[k], occ[k], atol=1e-6)


def test_numbering_is_that_of_the_plain_reader(wing_file, wing, tmp_path):
    """Names and colours change nothing else: the same BRep as from the file without them."""
    plain = tmp_path / "plain.step"
    write_xcaf(wing_file[1], plain)
    bare = read_step(plain)
    assert all(f.name == "" and f.colour is None for f in bare.faces)
    assert bare.counts == wing.counts
    assert (bare.shells, bare.solids, bare.free_faces) == (wing.shells, wing.solids, wing.free_faces)
    for a, b in zip(bare.faces, wing.faces):
        assert a.reversed == b.reversed
        np.testing.assert_array_equal(a.surface.control_points, b.surface.control_points)
        assert [[(c.edge, c.reversed) for c in lp.coedges] for lp in a.loops] == \
            [[(c.edge, c.reversed) for c in lp.coedges] for lp in b.loops]
    for a, b in zip(bare.edges, wing.edges):
        assert (a.vertices, a.coedges, a.range) == (b.vertices, b.coedges, b.range)
    np.testing.assert_array_equal(bare.vertices, wing.vertices)


@pytest.mark.parametrize("name", ["ubend2.stp", "test_pipe.step"])
def test_files_without_names_or_colours(name):
    brep = read_step(DATA / name)
    assert all(f.name == "" and f.colour is None for f in brep.faces)


def test_model_without_names_written_by_jaxmorph(tmp_path):
    path = write_step(brep_from_occ(models.filleted_box()), tmp_path / "box.step")
    assert "STYLED_ITEM" not in path.read_text()
    assert all(f.name == "" and f.colour is None for f in read_step(path).faces)


def test_assembly_colours_from_cadquery(tmp_path):
    """cadquery's Assembly export: a predefined colour ('red', 'blue') on each solid, for its faces."""
    part = cq.Workplane().box(1.0, 1.0, 1.0)
    asm = cq.Assembly()
    asm.add(part, name="a", color=cq.Color(1, 0, 0))
    asm.add(part, name="b", loc=cq.Location((3, 0, 0)), color=cq.Color(0, 0, 1))
    path = tmp_path / "asm.step"
    asm.export(str(path))
    brep = read_step(path)
    assert brep.counts["faces"] == 12
    for i, f in enumerate(_faces(brep.source.shape)):
        x = _centroid_and_area(f)[0][0]
        assert brep.faces[i].colour == ((1.0, 0.0, 0.0) if x < 1.5 else (0.0, 0.0, 1.0))
        assert brep.faces[i].name == ""
    assert select_faces(brep, [(0.0, 0.0, 1.0)]) == tuple(
        i for i, f in enumerate(_faces(brep.source.shape)) if _centroid_and_area(f)[0][0] > 1.5)


# ---------------------------------------------------------------------------
# selection and morphing
# ---------------------------------------------------------------------------


def test_morph_by_name_moves_exactly_those_faces(wing, morph):
    for name in NAMES:
        moved = jm.morph_brep(wing, morph, D, deformable=[name])
        assert _moved_faces(wing, moved) == {i for i, f in enumerate(wing.faces) if f.name == name}
    moved = jm.morph_brep(wing, morph, D, deformable=["root", "tip"])
    assert {wing.faces[i].name for i in _moved_faces(wing, moved)} == {"root", "tip"}
    # labels survive the morph
    assert [f.name for f in moved.faces] == [f.name for f in wing.faces]
    assert [f.colour for f in moved.faces] == [f.colour for f in wing.faces]


def test_morph_by_colour_moves_exactly_those_faces(wing, morph):
    moved = jm.morph_brep(wing, morph, D, deformable=[GREY])  # the solid's colour, inherited
    assert {wing.faces[i].name for i in _moved_faces(wing, moved)} == {"skin", "trailing_edge"}
    # within 1e-3 per channel, as a list, an array, or deformable itself
    r, g, b = COLOURS["tip"]
    for spec in ([[r + 9e-4, g - 9e-4, b]], [np.array([r, g, b])], (r, g, b)):
        moved = jm.morph_brep(wing, morph, D, deformable=spec)
        assert {wing.faces[i].name for i in _moved_faces(wing, moved)} == {"tip"}
    both = select_faces(wing, [COLOURS["root"], "tip"])
    assert {wing.faces[i].name for i in both} == {"root", "tip"}


def test_selection_errors_and_ambiguity(wing):
    with pytest.raises(ValueError, match=r"no face has the colour .*face colours: \(0\.1, 0\.2, 0\.9\), "
                                         r"\(0\.6, 0\.6, 0\.6\), \(0\.8, 0\.1, 0\.1\)"):
        select_faces(wing, [(0.6, 0.6, 0.602)])
    with pytest.raises(ValueError, match=r"no face named 'nose' \(face names: root, skin, tip, trailing"):
        select_faces(wing, ["nose"])
    bare = read_step(DATA / "ubend2.stp")
    with pytest.raises(ValueError, match=r"face colours: none"):
        select_faces(bare, [(1.0, 0.0, 0.0)])
    assert select_faces(bare, [0, 1, 2]) == (0, 1, 2)  # 3 ints: face numbers, not a colour
    assert select_faces(bare, np.array([1, 2, 3])) == (1, 2, 3)


def test_colour_is_static_and_checked(wing):
    assert jax.jit(lambda b: b.vertices.sum())(wing) == wing.vertices.sum()
    leaves = jax.tree_util.tree_leaves(wing)
    bare = eqx.tree_at(lambda b: b.faces, wing, tuple(dataclasses.replace(f, name="", colour=None)
                                                      for f in wing.faces))
    assert len(jax.tree_util.tree_leaves(bare)) == len(leaves)
    face = wing.faces[0]
    assert Face(face.surface, face.loops, colour=[1, 0, 0.5]).colour == (1.0, 0.0, 0.5)
    with pytest.raises(ValueError, match="3 floats in"):
        Face(face.surface, face.loops, colour=(1.2, 0, 0))
    with pytest.raises(ValueError, match="3 floats in"):
        Face(face.surface, face.loops, colour=(1.0, 0.0))


# ---------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------


def test_round_trip_keeps_names_and_colours(wing, morph, tmp_path):
    moved = jm.morph_brep(wing, morph, D)  # every face: the model stays closed
    back = read_step(write_step(moved, tmp_path / "moved.step"))
    assert back.counts == moved.counts
    assert [f.name for f in back.faces] == [f.name for f in moved.faces]
    for a, b in zip(back.faces, moved.faces):
        np.testing.assert_allclose(a.colour, b.colour, atol=1e-6)
    # the geometry is the one written without labels
    bare = eqx.tree_at(lambda b: b.faces, moved, tuple(dataclasses.replace(f, name="", colour=None)
                                                       for f in moved.faces))
    plain = read_step(write_step(bare, tmp_path / "plain.step"))
    assert "STYLED_ITEM" not in (tmp_path / "plain.step").read_text()
    for a, b in zip(back.faces, plain.faces):
        np.testing.assert_array_equal(a.surface.control_points, b.surface.control_points)
    np.testing.assert_array_equal(back.vertices, plain.vertices)


def test_round_trip_in_feet_and_without_source(tmp_path):
    """Labels set in code on a BRep without source shape, written in feet: unit and labels come back."""
    brep = brep_from_occ(models.filleted_box())
    faces = tuple(dataclasses.replace(f, name=f"f{i}", colour=(i / 10, 0.5, 0.25) if i % 3 == 0 else None)
                  for i, f in enumerate(brep.faces))
    brep = dataclasses.replace(eqx.tree_at(lambda b: b.faces, brep, faces), source=None, unit="ft")
    back = read_step(write_step(brep, tmp_path / "box_ft.step"))
    assert back.unit == "ft" and back.counts == brep.counts
    np.testing.assert_allclose(back.bounding_box()[0], brep.bounding_box()[0], atol=1e-9)
    by_centre = {tuple(np.round(np.asarray(f.surface.control_points).reshape(-1, 3).mean(0), 6)): f
                 for f in back.faces}
    for f in brep.faces:
        g = by_centre[tuple(np.round(np.asarray(f.surface.control_points).reshape(-1, 3).mean(0), 6))]
        assert g.name == f.name
        if f.colour is None:
            assert g.colour is None
        else:
            np.testing.assert_allclose(g.colour, f.colour, atol=1e-6)


def test_labelled_writer_with_a_located_shape(tmp_path):
    """A located shape (a cadquery box): XCAF stores a reference, the faces are labelled on its prototype."""
    solid = cq.Workplane().box(2.0, 1.0, 0.5).translate((1.0, 2.0, 3.0)).val().wrapped
    assert not solid.Location().IsIdentity()
    faces = _faces(solid)
    labels = [(f, f"side{i}", (i / 6, 0.25, 0.75)) for i, f in enumerate(faces) if i != 2]
    path = tmp_path / "located.step"
    step_module._write_labelled_shape(solid, labels, str(path), "mm", path)
    brep = read_step(path)
    written = {tuple(np.round(_centroid_and_area(f)[0], 6)): i for i, f in enumerate(faces)}
    for i, f in enumerate(_faces(brep.source.shape)):
        k = written[tuple(np.round(_centroid_and_area(f)[0], 6))]
        if k == 2:
            assert (brep.faces[i].name, brep.faces[i].colour) == ("", None)
        else:
            assert brep.faces[i].name == f"side{k}"
            np.testing.assert_allclose(brep.faces[i].colour, (k / 6, 0.25, 0.75), atol=1e-6)
