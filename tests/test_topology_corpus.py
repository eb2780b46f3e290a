"""The topology corpus of issue 20 (tests/topology_corpus.py), held against OCC.

Each builder must give an OCC-valid shape with the counts its docstring and
``CORPUS`` state, read into a `jaxmorph.BRep` with the same faces and edges,
and its face selectors must pick faces.  No JAX compilation here: OCC only.
"""

from __future__ import annotations

import pytest
from topology_corpus import CORPUS, occ_topology, occ_volume, tessellated_volume, write_iges_unsewn

from jaxmorph.brep import select_faces
from jaxmorph.io import brep_from_occ

NAMES = sorted(CORPUS)


@pytest.fixture(scope="module")
def shapes():
    return {name: CORPUS[name].build() for name in NAMES}


@pytest.fixture(scope="module")
def breps(shapes):
    return {name: brep_from_occ(shapes[name].wrapped, unit="m") for name in NAMES}


@pytest.mark.parametrize("name", NAMES)
def test_valid_with_stated_counts(shapes, name):
    model = CORPUS[name]
    top = occ_topology(shapes[name])
    assert top["valid"], name
    got = (top["faces"], top["edges"], top["free_edges"], top["closed_edges"], top["seam_edges"])
    want = (model.faces, model.edges, model.free_edges, model.closed_edges, model.seam_edges)
    assert got == want, (name, top)
    kind = shapes[name].wrapped.ShapeType().name
    assert kind == {"solid": "TopAbs_SOLID", "shell": "TopAbs_SHELL", "faces": "TopAbs_COMPOUND"}[model.kind]


@pytest.mark.parametrize("name", NAMES)
def test_tolerances_small(shapes, name):
    """OCC's edge tolerances stay small: 'valid' must not hide a curve lying off its faces."""
    from OCP.BRep import BRep_Tool

    assert max(BRep_Tool.Tolerance_s(e.wrapped) for e in shapes[name].Edges()) <= 2e-4, name


@pytest.mark.parametrize("name", [n for n in NAMES if CORPUS[n].volume is not None])
def test_volume_as_stated(shapes, name):
    assert occ_volume(shapes[name]) == pytest.approx(CORPUS[name].volume, rel=1e-4)


@pytest.mark.parametrize("name", ["f", "g"])
def test_volume_agrees_with_tessellation(shapes, name):
    # the sewn five-patch wing and the blade row: OCC's mass properties and its own
    # triangulation agree (the closed-wire lofts of a-e do not; see the module note)
    assert occ_volume(shapes[name]) == pytest.approx(tessellated_volume(shapes[name], 2e-4), rel=1e-2)


@pytest.mark.parametrize("name", NAMES)
def test_reads_into_brep_with_same_topology(shapes, breps, name):
    model, brep = CORPUS[name], breps[name]
    assert len(brep.faces) == model.faces
    assert len(brep.edges) == model.edges
    deformable = select_faces(brep, model.deformable)
    assert deformable, name
    if model.fixed is not None:
        fixed = select_faces(brep, model.fixed)
        assert fixed and not set(fixed) & set(deformable), (name, fixed, deformable)


def test_sewn_patch_wing_is_closed(shapes):
    """(f): every edge shared by two faces; the sewn leading edge is within 1e-5."""
    from OCP.BRep import BRep_Tool

    top = occ_topology(shapes["f"])
    assert top["free_edges"] == 0 and len(shapes["f"].Vertices()) == 6
    assert max(BRep_Tool.Tolerance_s(e.wrapped) for e in shapes["f"].Edges()) < 1e-5


def test_unsewn_iges_holds_free_faces(shapes, tmp_path):
    """(i) written as IGES reads back as five faces, every edge free (nothing sewn)."""
    from OCP.IGESControl import IGESControl_Reader

    path = write_iges_unsewn(shapes["i"], tmp_path / "wing.igs")
    reader = IGESControl_Reader()
    reader.ReadFile(str(path))
    reader.TransferRoots()
    top = occ_topology(reader.OneShape())
    assert top["faces"] == 5 and top["free_edges"] == top["edges"] - top["degenerated"]
