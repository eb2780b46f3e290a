"""``sew=`` of read_iges / read_step (issue 20): unsewn patches read back with shared edges.

Corpus model (i), the five patches of the wing of (f) written as IGES
without any topology, is the main case: its leading edge joins two
independent lofts whose edge curves differ by ~4.5e-7, so the file's own
resolution (1e-7; 3.2e-7 with the floor of 1e-7 of the diagonal) leaves
that one pair open and a tolerance of 1e-5 closes it.  OCC only, no JAX compilation.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import equinox as eqx
import numpy as np
import pytest
from topology_corpus import CORPUS, occ_topology, write_iges_unsewn

from jaxmorph.io import SewReport, brep_from_occ, read_iges, read_step, write_step

DATA_STEP = Path(__file__).parent / "data" / "simple_wing.stp"


@pytest.fixture(scope="module")
def patch_iges(tmp_path_factory):
    return write_iges_unsewn(CORPUS["i"].build(), tmp_path_factory.mktemp("sew") / "wing.igs")


def _poles(brep):
    return [np.asarray(f.surface.control_points) for f in brep.faces]


def test_unsewn_iges_reads_as_free_faces_without_sewing(patch_iges):
    brep, report = read_iges(patch_iges, sew=False, return_report=True)
    assert report is None
    assert len(brep.faces) == 5 and brep.shells == () and len(brep.free_faces) == 5
    assert brep.shared_edges() == ()


def test_default_sews_at_the_file_resolution(patch_iges):
    brep, report = read_iges(patch_iges, return_report=True)  # sew="auto" for IGES
    assert isinstance(report, SewReport) and report.source in ("file", "diagonal")
    assert report.tolerance == pytest.approx(max(1e-7, 1e-7 * 3.1676), rel=1e-3)
    # 8 of the 9 edges of (f) joined; the leading edge's two curves differ by more than 1e-7
    assert (report.edges_joined, report.free_edges, report.free_faces) == (8, 2, 0)
    assert report.largest_gap < report.tolerance
    assert len(brep.shells) == 1 and not brep.shells[0].closed and len(brep.shared_edges()) == 8


def test_sew_tolerance_closes_the_wing(patch_iges):
    unsewn = read_iges(patch_iges, sew=False)
    brep, report = read_iges(patch_iges, sew=1e-5, return_report=True)
    model = CORPUS["f"]
    assert (len(brep.faces), len(brep.edges)) == (model.faces, model.edges)
    assert (report.edges_joined, report.free_edges, report.free_faces, report.closed_shells) == (9, 0, 0, 1)
    assert 3e-7 < report.largest_gap < 1e-6  # the leading-edge mismatch of the two lofts
    assert len(brep.shells) == 1 and brep.shells[0].closed and len(brep.shared_edges()) == 9
    # sewing joins edges; the faces' surfaces are the file's, bit for bit
    for a, b in zip(_poles(unsewn), _poles(brep), strict=True):
        np.testing.assert_array_equal(a, b)
    assert "9 edge(s) joined" in str(report) and "0 of 5 face(s) left free" in str(report)


def test_auto_leaves_a_sewn_iges_alone(tmp_path):
    from OCP.IGESControl import IGESControl_Controller, IGESControl_Writer

    IGESControl_Controller.Init_s()
    writer = IGESControl_Writer("MM", 1)  # B-Rep mode: edges shared in the file
    writer.AddShape(CORPUS["f"].build().wrapped)
    writer.ComputeModel()
    assert writer.Write(str(tmp_path / "solid.igs"))
    brep, report = read_iges(tmp_path / "solid.igs", return_report=True)
    assert report is None and len(brep.shared_edges()) == 9


def test_step_of_bare_patches_sews_on_request_and_keeps_names(tmp_path):
    bare = brep_from_occ(CORPUS["i"].build().wrapped, unit="mm")
    names = ("upper", "lower", "strip", "root", "tip")
    named = dataclasses.replace(
        eqx.tree_at(lambda b: b.faces, bare, tuple(dataclasses.replace(f, name=n)
                                                    for f, n in zip(bare.faces, names, strict=True))),
        source=None)
    path = tmp_path / "patches.step"
    write_step(named, path)
    plain = read_step(path)  # STEP default: no sewing
    assert plain.shared_edges() == ()
    sewn, report = read_step(path, sew=1e-5, return_report=True)
    assert report.edges_joined == 9 and report.closed_shells == 1
    assert sorted(f.name for f in sewn.faces) == sorted(names)
    for f in sewn.faces:  # each name still on its own face (same control net as before sewing)
        g = plain.faces[[h.name for h in plain.faces].index(f.name)]
        np.testing.assert_array_equal(*(np.asarray(h.surface.control_points) for h in (f, g)))


def test_step_with_collapsed_patches(recwarn):
    brep, report = read_step(DATA_STEP, sew=True, return_report=True)
    assert report.edges_joined == 7 and report.free_faces == 0 and report.dropped_faces == 4
    assert len(brep.shared_edges()) >= 7


def test_bad_sew_argument(patch_iges):
    for bad in ("yes", -1.0, 0.0, float("nan"), None):
        with pytest.raises(ValueError, match="sew: expected True, False, 'auto' or a positive tolerance"):
            read_iges(patch_iges, sew=bad)


def test_free_faces_left_are_warned_about(tmp_path):
    # two patches 0.01 apart: nothing joins at the file's resolution
    import cadquery as cq

    a = cq.Face.makePlane(1.0, 1.0, (0.5, 0.5, 0.0))
    b = cq.Face.makePlane(1.0, 1.0, (1.51, 0.5, 0.0))
    path = write_iges_unsewn(cq.Compound.makeCompound([a, b]), tmp_path / "apart.igs")
    with pytest.warns(UserWarning, match=r"apart\.igs: 2 of 2 face\(s\) share no edge after sewing"):
        read_iges(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        brep, report = read_iges(path, sew=0.02, return_report=True)
    assert report.edges_joined == 1 and report.largest_gap == pytest.approx(0.01, rel=1e-6)


def test_a_meshed_shape_still_converts():
    """OCC's NurbsConvert of a meshed B-spline face dropped its surface; brep_from_occ copies first."""
    shape = CORPUS["h"].build()
    for face in shape.Faces():
        face.tessellate(1e-3, 0.1)
    brep = brep_from_occ(shape.wrapped, unit="m")
    assert len(brep.faces) == 4 and occ_topology(shape)["faces"] == 4
