"""Mesh I/O (jaxmorph.io.read_mesh / write_mesh): SU2 markers, VTU and Gmsh round trips, atomic writes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import jaxmorph
from jaxmorph.io import Mesh, read_mesh, write_mesh
from jaxmorph.volume import quality

DATA = Path(__file__).parent / "data"
RAE = DATA / "mesh_RAE2822_turb.su2"


@pytest.fixture(scope="module")
def rae():
    return read_mesh(RAE)


def _assert_same(a: Mesh, b: Mesh):
    assert a.points.shape == b.points.shape and np.array_equal(a.points, b.points)
    assert a.element_counts() == b.element_counts()
    for t in a.cells:
        np.testing.assert_array_equal(a.cells[t], b.cells[t])
    assert sorted(a.markers) == sorted(b.markers)
    for name in a.markers:
        assert sorted(a.markers[name]) == sorted(b.markers[name])
        for t in a.markers[name]:
            np.testing.assert_array_equal(a.markers[name][t], b.markers[name][t])


def test_reads_rae2822_with_marker_names(rae):
    assert rae.points.shape == (13937, 2)
    assert rae.element_counts() == {"triangle": 18042, "quad": 4800}
    assert sum(rae.element_counts().values()) == 22842
    assert rae.marker_counts() == {"AIRFOIL": 192, "FARFIELD": 40}
    assert rae.marker_nodes("AIRFOIL").size == 192
    assert np.abs(rae.points[rae.marker_nodes("FARFIELD")]).max() == pytest.approx(100.0)
    # why io/_mesh.py recovers the names itself: meshio 5.3.5 alone keeps integers only
    import meshio

    raw = meshio.read(RAE)
    assert not raw.field_data and set(np.unique(raw.cell_data["su2:tag"][-1])) == {1, 2}
    with pytest.raises(ValueError, match="marker must be one of"):
        rae.marker_nodes("WALL")


@pytest.mark.parametrize("suffix", [".su2", ".vtu", ".msh"])
def test_rae2822_round_trip(rae, tmp_path, suffix):
    out = write_mesh(rae, tmp_path / f"rae{suffix}")
    _assert_same(rae, read_mesh(out))


def _mixed_3d() -> Mesh:
    """A small 3-D mesh with every volume type and triangle + quad boundary markers."""
    points = np.array([
        [0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1],  # hex 0-7
        [2, 0, 0], [2, 1, 0], [2, 0, 1], [2, 1, 1],  # 8-11: wedge (1, 8, 2, 5, 10, 6) and outlet
        [0.5, 0.5, 2.0],  # pyramid apex over the top face
        [0.5, -1.0, 0.5],  # tetra below
    ], dtype=float)
    cells = {
        "hexahedron": np.array([[0, 1, 2, 3, 4, 5, 6, 7]]),
        "wedge": np.array([[1, 8, 2, 5, 10, 6]]),
        "pyramid": np.array([[4, 5, 6, 7, 12]]),
        "tetra": np.array([[0, 13, 1, 4]]),
    }
    markers = {
        "wall": {"quad": np.array([[0, 3, 2, 1]]), "triangle": np.array([[0, 13, 1]])},
        "42": {"triangle": np.array([[4, 5, 12], [5, 6, 12]])},
        "outlet": {"quad": np.array([[8, 9, 11, 10]])},
    }
    return Mesh(points, cells, markers)


@pytest.mark.parametrize("suffix", [".su2", ".vtu", ".msh"])
def test_mixed_3d_round_trip_keeps_types_and_markers(tmp_path, suffix):
    mesh = _mixed_3d()
    again = read_mesh(write_mesh(mesh, tmp_path / f"mixed{suffix}"))
    _assert_same(mesh, again)
    assert again.dim == 3 and again.marker_counts() == {"wall": 2, "42": 2, "outlet": 1}
    # every cell positive in meshio's node order, before and after (VTU reorders wedges on the way)
    report = quality(again)
    assert report.n_inverted == 0 and report.min_measure > 0
    assert report.measures["hexahedron"][0] == pytest.approx(1.0)
    assert report.measures["wedge"][0] == pytest.approx(0.5)


def test_writes_are_atomic_and_inputs_protected(rae, tmp_path):
    target = tmp_path / "out.su2"
    target.write_text("previous content\n")
    # a check that fails: nothing written, the old file untouched
    def refuse(mesh):
        raise ValueError("3 inverted cell(s)")

    with pytest.raises(ValueError, match="inverted"):
        write_mesh(rae, target, check=refuse)
    assert target.read_text() == "previous content\n"
    # a failure in the middle of writing (SU2 has no 6-node triangles): no partial or temp file
    bad = Mesh(rae.points, {"triangle6": np.zeros((1, 6), dtype=int)}, {})
    with pytest.raises(ValueError, match="SU2 cannot store"):
        write_mesh(bad, target)
    assert target.read_text() == "previous content\n"
    assert sorted(os.listdir(tmp_path)) == ["out.su2"]
    # the file a mesh was read from is not overwritten unless asked
    copy = tmp_path / "copy.su2"
    write_mesh(rae, copy)
    mesh = read_mesh(copy)
    with pytest.raises(ValueError, match="read from"):
        write_mesh(mesh, copy)
    write_mesh(mesh, copy, overwrite_input=True)
    _assert_same(rae, read_mesh(copy))


def test_argument_errors(rae, tmp_path):
    with pytest.raises(ValueError, match="unknown mesh format"):
        write_mesh(rae, tmp_path / "x.stl")
    with pytest.raises(FileNotFoundError):
        read_mesh(tmp_path / "missing.su2")
    truncated = tmp_path / "truncated.su2"
    truncated.write_text("NDIME= 2\nNELEM= 3\n5 0 1 2 0\n")
    with pytest.raises(ValueError, match="truncated.su2: not a readable su2 mesh"):
        read_mesh(truncated)
    with pytest.raises(FileNotFoundError, match="no such folder"):
        write_mesh(rae, tmp_path / "nope" / "x.su2")
    with pytest.raises(ValueError, match="points must have shape"):
        rae.with_points(rae.points[:-1])
    with pytest.raises(ValueError, match="outside"):
        Mesh(np.zeros((3, 2)), {"triangle": np.array([[0, 1, 3]])})
    with pytest.raises(TypeError, match="jaxmorph.io.Mesh"):
        write_mesh(object(), tmp_path / "x.su2")


def test_top_level_names_are_lazy_and_the_same():
    assert jaxmorph.read_mesh is read_mesh and jaxmorph.write_mesh is write_mesh
