"""Surface-grid files: SU2 markers, meshio formats (VTU, Gmsh with physical groups, STL), plot3d.

References: the SU2 file's own text (parsed independently here), meshio
round trips, grids written by hand in the plot3d layouts.
"""

from __future__ import annotations

import struct
from pathlib import Path

import meshio
import numpy as np
import pytest

from jaxmorph.io import SurfaceGrid, read_plot3d, read_su2_markers, read_surface_grid, write_surface_grid

DATA = Path(__file__).parent / "data"
SU2 = DATA / "mesh_RAE2822_turb.su2"


def test_su2_marker_nodes():
    assert read_su2_markers(SU2) == ["AIRFOIL", "FARFIELD"]
    grid = read_surface_grid(SU2, marker="AIRFOIL")
    assert isinstance(grid, SurfaceGrid)
    assert grid.points.shape == (192, 2)
    assert grid.cells["line"].shape == (192, 2)
    # independent parse of the file: the marker's node numbers and their coordinates
    lines = SU2.read_text().splitlines()
    start = next(i for i, s in enumerate(lines) if s.startswith("MARKER_TAG= AIRFOIL"))
    elems = np.array([[int(v) for v in s.split()[1:3]] for s in lines[start + 2:start + 2 + 192]])
    ids = np.unique(elems)
    np.testing.assert_array_equal(grid.node_ids, ids)
    npoin = next(i for i, s in enumerate(lines) if s.startswith("NPOIN"))
    coords = np.array([[float(v) for v in lines[npoin + 1 + i].split()[:2]] for i in ids])
    np.testing.assert_array_equal(grid.points, coords)
    # connectivity maps back to the file's node numbers
    np.testing.assert_array_equal(grid.node_ids[grid.cells["line"]], elems)
    np.testing.assert_array_equal(np.sort(grid.markers["AIRFOIL"]), np.arange(192))
    both = read_surface_grid(SU2)
    assert both.points.shape[0] == 192 + 40
    assert set(both.markers) == {"AIRFOIL", "FARFIELD"}


def test_su2_errors(tmp_path):
    with pytest.raises(ValueError, match=r"no marker 'WALL' \(markers: AIRFOIL, FARFIELD\)"):
        read_surface_grid(SU2, marker="WALL")
    with pytest.raises(FileNotFoundError):
        read_surface_grid(tmp_path / "missing.su2")
    bad = tmp_path / "bad.su2"
    bad.write_text("NDIME= 2\nNELEM= 0\n")
    with pytest.raises(ValueError, match="bad.su2: not a readable su2 mesh"):
        read_surface_grid(bad)


def _triangulated_sphere():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(60, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    from scipy.spatial import ConvexHull

    return p, ConvexHull(p).simplices


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning:meshio")
def test_meshio_formats_round_trip(tmp_path):
    pts, tri = _triangulated_sphere()
    extra = np.concatenate([pts, [[5.0, 5.0, 5.0]]])  # an unused point is dropped
    for name in ("sphere.vtu", "sphere.vtk", "sphere.stl"):
        path = tmp_path / name
        meshio.write_points_cells(path, extra, [("triangle", tri)])
        grid = read_surface_grid(path)
        assert grid.points.shape[0] == 60
        # same triangles, as coordinates
        np.testing.assert_allclose(np.sort(grid.points[grid.cells["triangle"]].reshape(-1, 9), axis=0),
                                   np.sort(pts[tri].reshape(-1, 9), axis=0), atol=1e-6)
    out = write_surface_grid((pts, {"triangle": tri}), tmp_path / "w.vtu", point_data={"r": np.ones(60)})
    np.testing.assert_array_equal(read_surface_grid(out).points, pts)


def test_gmsh_physical_group_marker(tmp_path):
    pts, tri = _triangulated_sphere()
    upper = pts[tri].mean(1)[:, 2] > 0
    mesh = meshio.Mesh(pts, [("triangle", tri)],
                       cell_data={"gmsh:physical": [np.where(upper, 1, 2)],
                                  "gmsh:geometrical": [np.where(upper, 1, 2)]},
                       field_data={"top": np.array([1, 2]), "bottom": np.array([2, 2])})
    path = tmp_path / "sphere.msh"
    mesh.write(path, file_format="gmsh22", binary=False)
    top = read_surface_grid(path, marker="top")
    assert top.cells["triangle"].shape[0] == int(upper.sum())
    np.testing.assert_allclose(top.points, pts[np.unique(tri[upper])], atol=1e-12)
    with pytest.raises(ValueError, match="no marker .*'side'.*top, bottom"):
        read_surface_grid(path, marker="side")


def _plot3d_blocks():
    x, y = np.meshgrid(np.linspace(0, 1, 4), np.linspace(0, 2, 3))
    return [(x + b, y, 0.1 * x * y) for b in range(2)]


def test_plot3d_ascii_multiblock_and_2d(tmp_path):
    blocks = _plot3d_blocks()
    path = tmp_path / "wing.xyz"
    with open(path, "w") as fh:
        fh.write(f"{len(blocks)}\n" + "".join("4 3 1\n" for _ in blocks))
        for b in blocks:
            for a in b:
                fh.write(" ".join(f"{v:.17g}" for v in a.ravel()) + "\n")
    grid = read_surface_grid(path)
    expect = np.concatenate([np.stack([a.ravel() for a in b], axis=1) for b in blocks])
    np.testing.assert_array_equal(grid.points, expect)
    quads = grid.cells["quad"]
    assert quads.shape == (2 * 3 * 2, 4)
    # quads are the structured cells (i, j), (i+1, j), (i+1, j+1), (i, j+1), i fastest
    np.testing.assert_array_equal(quads[:, 1] - quads[:, 0], 1)
    np.testing.assert_array_equal(quads[:, 2] - quads[:, 0], 5)
    np.testing.assert_array_equal(quads[:, 3] - quads[:, 0], 4)
    assert quads[:6].max() < 12 <= quads[6:].min()  # one block after the other
    single = tmp_path / "plate.p2d"
    x, y, _ = blocks[0]
    single.write_text("4 3\n" + " ".join(map(str, x.ravel())) + "\n" + " ".join(map(str, y.ravel())))
    g2 = read_plot3d(single)
    np.testing.assert_array_equal(g2.points, np.stack([x.ravel(), y.ravel()], axis=1))


@pytest.mark.parametrize("dtype, endian", [("f8", "<"), ("f4", ">")])
def test_plot3d_fortran_unformatted(tmp_path, dtype, endian):
    blocks = _plot3d_blocks()

    def record(raw: bytes) -> bytes:
        return struct.pack(f"{endian}i", len(raw)) + raw + struct.pack(f"{endian}i", len(raw))

    raw = record(np.array([len(blocks)], f"{endian}i4").tobytes())
    raw += record(np.array([4, 3, 1] * len(blocks), f"{endian}i4").tobytes())
    for b in blocks:
        raw += record(np.concatenate([a.ravel() for a in b]).astype(f"{endian}{dtype}").tobytes())
    path = tmp_path / "wing.x"
    path.write_bytes(raw)
    grid = read_surface_grid(path)
    expect = np.concatenate([np.stack([a.ravel() for a in b], axis=1) for b in blocks])
    np.testing.assert_allclose(grid.points, expect, rtol=1e-7 if dtype == "f4" else 0)
    bad = tmp_path / "bad.x"
    bad.write_bytes(raw[:-3])
    with pytest.raises(ValueError, match="not a plot3d grid"):
        read_surface_grid(bad)
