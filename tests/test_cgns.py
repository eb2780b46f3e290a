"""CGNS grids (issue 21): ADF and HDF5, unstructured and structured multi-zone, markers, writing back.

References: VTK's own CGNS reader (`vtkCGNSReader`: nodes and domain cells),
h5py reading the HDF5 nodes directly, a structured 2-zone grid written here
with h5py after the SIDS-to-HDF5 mapping (its nodes known by construction),
and jaxmorph's cell-quality check (no inverted cell: the element node order
is right).
"""

from __future__ import annotations

from pathlib import Path

import cadquery as cq
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmorph as jm
from jaxmorph.grid import project_surface_grid
from jaxmorph.io import Zone, brep_from_occ, read_mesh, read_surface_grid, write_mesh, write_surface_grid
from jaxmorph.volume import quality

h5py = pytest.importorskip("h5py")

DATA = Path(__file__).parent / "data"
# file, format, nodes, domain cells (of the base's cell dimension), markers (BC families)
MESHES = [
    ("mesh_bump_2d_0089x041.cgns", "ADF", 3649, {"quad": 3520},
     {"bump": 40, "inlet": 40, "lower_downstream": 24, "lower_upstream": 24, "outlet": 40, "upper": 88}),
    ("mesh_bend_coarse.cgns", "ADF", 1259, {"tetra": 154, "hexahedron": 770, "wedge": 31, "pyramid": 333},
     {"INLET": 35, "OUTLET": 25, "SYMMETRY": 210, "WALL1": 101, "WALL2": 249}),
    ("mesh_wedge_inv.cgns", "HDF5", 3750, {"quad": 3626},
     {"inlet": 49, "lower": 74, "outlet": 49, "upper": 74}),
]
NI, NJ = 7, 5  # nodes per zone of the structured test grid


# ---------------------------------------------------------------- a CGNS/HDF5 writer (h5py, SIDS layout)


def _node(parent, name: str, label: str, kind: str = "MT", data=None):
    """One CGNS node: a group with name/label/type/flags attributes and its data in ' data'."""
    g = parent.create_group(name, track_order=True)
    g.attrs.create("name", np.bytes_(name), dtype="S33")
    g.attrs.create("label", np.bytes_(label), dtype="S33")
    g.attrs.create("type", np.bytes_(kind), dtype="S3")
    g.attrs.create("flags", np.array([1], dtype=np.int32))
    if data is not None:
        if kind == "C1":
            data = np.frombuffer(data.encode(), dtype=np.int8)
        g.create_dataset(" data", data=data)  # HDF5 dims are the CGNS (Fortran) dims reversed
    return g


def write_structured(path, zones, *, cell_dim=2, phys_dim=3, families=(), zone_type="Structured"):
    """zones: (name, [X, Y, Z] arrays of shape (nj, ni), [(bc, type, family, lo, hi), ...])."""
    with h5py.File(path, "w", track_order=True) as f:
        f.attrs.create("name", np.bytes_("HDF5 MotherNode"), dtype="S33")
        f.attrs.create("label", np.bytes_("Root Node of HDF5 File"), dtype="S33")
        f.attrs.create("type", np.bytes_("MT"), dtype="S3")
        f.create_dataset(" format", data=np.frombuffer(b"IEEE_LITTLE_32\0", dtype=np.int8))
        f.create_dataset(" hdf5version", data=np.frombuffer(b"HDF5 Version 1.12.0".ljust(33, b"\0"), np.int8))
        _node(f, "CGNSLibraryVersion", "CGNSLibraryVersion_t", "R4", np.array([4.2], dtype=np.float32))
        base = _node(f, "Base", "CGNSBase_t", "I4", np.array([cell_dim, phys_dim], dtype=np.int32))
        for family in families:
            _node(base, family, "Family_t")
        for name, xyz, bcs in zones:
            shape = xyz[0].shape[::-1]  # (ni, nj)
            size = np.array([shape, [s - 1 for s in shape], [0] * len(shape)], dtype=np.int32)
            zone = _node(base, name, "Zone_t", "I4", size)
            _node(zone, "ZoneType", "ZoneType_t", "C1", zone_type)
            coords = _node(zone, "GridCoordinates", "GridCoordinates_t")
            for axis, c in zip("XYZ", xyz):
                _node(coords, f"Coordinate{axis}", "DataArray_t", "R8", np.ascontiguousarray(c, np.float64))
            if bcs:
                zbc = _node(zone, "ZoneBC", "ZoneBC_t")
                for bc_name, bc_type, family, lo, hi in bcs:
                    bc = _node(zbc, bc_name, "BC_t", "C1", bc_type)
                    _node(bc, "PointRange", "IndexRange_t", "I4", np.array([lo, hi], dtype=np.int32))
                    if family:
                        _node(bc, "FamilyName", "FamilyName_t", "C1", family)


def _block(x0: float, x1: float, z: float = 0.25):
    """A (NJ, NI) block of the top face of the 2 x 1 x 0.5 box, x in [x0, x1], y in [-0.4, 0.4]."""
    x, y = np.meshgrid(np.linspace(x0, x1, NI), np.linspace(-0.4, 0.4, NJ))
    return [x, y, np.full_like(x, z)]


@pytest.fixture(scope="module")
def two_zones(tmp_path_factory) -> Path:
    """Two structured surface zones sharing the column x = 0 (stored once per zone), with BCs."""
    path = tmp_path_factory.mktemp("cgns") / "two_zones.cgns"
    write_structured(path, [
        ("left", _block(-0.8, 0.0), [("left_wall", "BCWall", "", [1, 1], [NI, 1]),
                                     ("inflow", "UserDefined", "INFLOW", [1, 1], [1, NJ]),
                                     ("top_l", "BCFarfield", "FAR", [1, NJ], [NI, NJ])]),
        ("right", _block(0.0, 0.8), [("right_wall", "FamilySpecified", "WALLS", [1, 1], [NI, 1]),
                                     ("top_r", "BCFarfield", "FAR", [NI, NJ], [1, NJ])]),
    ], families=["INFLOW", "WALLS", "FAR"])
    return path


def _vtk_internal(path: Path) -> list:
    """Per zone (file order): (name, points, {vtk cell type: sorted rows}) from vtkCGNSReader."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOCGNSReader import vtkCGNSReader

    reader = vtkCGNSReader()
    reader.SetFileName(str(path))
    reader.UpdateInformation()
    reader.EnableAllBases()
    reader.DoublePrecisionMeshOn()
    reader.Update()
    out = []
    base = reader.GetOutput().GetBlock(0)
    for z in range(base.GetNumberOfBlocks()):
        name = base.GetMetaData(z).Get(base.NAME())
        block = base.GetBlock(z)
        grid = block.GetBlock(0) if block.IsA("vtkMultiBlockDataSet") else block
        points = vtk_to_numpy(grid.GetPoints().GetData()).astype(np.float64)
        cells = {}
        if grid.IsA("vtkUnstructuredGrid"):
            types = vtk_to_numpy(grid.GetCellTypes())
            offsets = vtk_to_numpy(grid.GetCells().GetOffsetsArray())
            conn = vtk_to_numpy(grid.GetCells().GetConnectivityArray())
            for t in np.unique(types):
                rows = np.stack([conn[offsets[i]:offsets[i + 1]] for i in np.flatnonzero(types == t)])
                cells[int(t)] = np.unique(np.sort(rows, axis=1), axis=0)
        out.append((name, points, cells))
    return out


_VTK_IDS = {"triangle": 5, "quad": 9, "tetra": 10, "hexahedron": 12, "wedge": 13, "pyramid": 14}


# ---------------------------------------------------------------- the three SU2 meshes


@pytest.mark.parametrize(("name", "fmt", "n_nodes", "cells", "markers"), MESHES, ids=[m[0] for m in MESHES])
def test_real_meshes_read_with_their_counts_and_markers(name, fmt, n_nodes, cells, markers):
    path = DATA / name
    magic = path.read_bytes()[:32]
    assert (b"ADF Database Version" in magic) == (fmt == "ADF")
    mesh = read_mesh(path)
    assert mesh.points.shape[0] == n_nodes
    assert mesh.element_counts() == cells
    assert mesh.marker_counts() == markers
    assert list(mesh.zones) == [("box" if "bend" in name else "dom-1")]
    assert mesh.zones[next(iter(mesh.zones))] == Zone(0, n_nodes, None)
    # the same nodes and domain cells as VTK's reader gives
    ((_, vtk_points, vtk_cells),) = _vtk_internal(path)
    np.testing.assert_array_equal(mesh.points, vtk_points[:, :mesh.dim])
    assert {_VTK_IDS[t] for t in mesh.cells} == set(vtk_cells)
    for t, c in mesh.cells.items():
        np.testing.assert_array_equal(np.unique(np.sort(c, axis=1), axis=0), vtk_cells[_VTK_IDS[t]])
    # the node order within cells is right: no inverted cell
    assert quality(mesh).n_inverted == 0
    # the surface grid of a marker: its nodes, by their file numbers
    first = next(iter(markers))
    grid = read_surface_grid(path, marker=first)
    np.testing.assert_array_equal(grid.node_ids, mesh.marker_nodes(first))
    np.testing.assert_array_equal(grid.points, mesh.points[grid.node_ids])


def test_hdf5_coordinates_equal_a_direct_h5py_reading():
    path = DATA / "mesh_wedge_inv.cgns"
    with h5py.File(path, "r") as f:
        coords = f["Base/dom-1/GridCoordinates"]
        xyz = np.column_stack([coords[f"Coordinate{a}/ data"][()] for a in "XYZ"])
        assert f["Base/dom-1"].attrs["label"] == b"Zone_t"
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.points, xyz)  # the file has 3 coordinates (z = 0)
    assert mesh.points.dtype == np.float64


def test_adf_mesh_written_back_keeps_format_and_layout(tmp_path):
    mesh = read_mesh(DATA / "mesh_bend_coarse.cgns")
    moved = mesh.with_points(mesh.points * 1.5 + 0.25)
    assert moved.layout == mesh.layout and moved.zones == mesh.zones
    out = write_mesh(moved, tmp_path / "bend_moved.cgns")
    assert b"ADF Database Version" in out.read_bytes()[:32]
    back = read_mesh(out)
    np.testing.assert_array_equal(back.points, moved.points)
    assert back.element_counts() == mesh.element_counts() and back.marker_counts() == mesh.marker_counts()
    for t in mesh.cells:
        np.testing.assert_array_equal(back.cells[t], mesh.cells[t])
    with pytest.raises(ValueError, match="read from"):
        write_mesh(back, out)


# ---------------------------------------------------------------- a structured 2-zone grid


def test_structured_two_zones_read_back_in_cgns_order(two_zones):
    mesh = read_mesh(two_zones)
    assert list(mesh.zones) == ["left", "right"]
    assert mesh.zones["left"] == Zone(0, NI * NJ, (NI, NJ))
    assert mesh.zones["right"] == Zone(NI * NJ, 2 * NI * NJ, (NI, NJ))
    for name, x0, x1 in (("left", -0.8, 0.0), ("right", 0.0, 0.8)):
        xyz = np.stack([a.ravel() for a in _block(x0, x1)], axis=1)  # (nj, ni) raveled: i fastest
        np.testing.assert_array_equal(mesh.points[mesh.zones[name].nodes], xyz)
    # interface nodes are there once per zone (not merged)
    left_edge = mesh.points[mesh.zones["left"].nodes].reshape(NJ, NI, 3)[:, -1]
    right_edge = mesh.points[mesh.zones["right"].nodes].reshape(NJ, NI, 3)[:, 0]
    np.testing.assert_array_equal(left_edge, right_edge)
    assert mesh.element_counts() == {"quad": 2 * (NI - 1) * (NJ - 1)}
    # every BC, whatever its type (VTK's reader skips BCWall, BCFarfield, UserDefined); FAR merges two
    assert mesh.marker_counts() == {"left_wall": NI - 1, "INFLOW": NJ - 1, "FAR": 2 * (NI - 1),
                                    "WALLS": NI - 1}
    np.testing.assert_array_equal(mesh.marker_nodes("left_wall"), np.arange(NI))
    np.testing.assert_array_equal(mesh.marker_nodes("INFLOW"), np.arange(NJ) * NI)
    # VTK's reader: same zones, same nodes in the same order
    vtk = _vtk_internal(two_zones)
    assert [name for name, _, _ in vtk] == ["left", "right"]
    np.testing.assert_array_equal(np.concatenate([p for _, p, _ in vtk]), mesh.points)
    # as a surface grid: all quads of both zones, zones kept with their shape
    grid = read_surface_grid(two_zones)
    assert grid.n_nodes == 2 * NI * NJ and dict(grid.zones) == mesh.zones
    np.testing.assert_array_equal(grid.points, mesh.points)
    far = read_surface_grid(two_zones, marker="FAR")
    assert far.n_nodes == 2 * NI and far.zones["right"] == Zone(NI, 2 * NI, None)


def test_projection_and_update_through_a_cgns_grid(two_zones, tmp_path):
    """Project the 2-zone grid on the box, morph, update: interface nodes of both zones move identically."""
    brep = brep_from_occ(cq.Workplane().box(2.0, 1.0, 0.5).val(), name="box")
    grid = read_surface_grid(two_zones)
    projected = project_surface_grid(brep, grid.points)
    np.testing.assert_allclose(np.asarray(projected.update(brep)), grid.points, rtol=0, atol=1e-12)
    handles = np.array([[-1.5, 0.0, 0.5], [1.5, 0.0, 0.5], [0.0, 0.0, 1.0]])
    morph = jm.MultiStepMorph([jm.MorphStep(handles, "inverse_multiquadric", 2.0)])
    d = jnp.asarray([[0.0, 0.0, 0.05], [0.02, 0.0, -0.03], [0.0, 0.04, 0.1]])
    x = np.asarray(projected.update(jm.morph_brep(brep, morph, [d])))
    assert np.abs(x - grid.points).max() > 1e-2
    left, right = (x[grid.zones[z].nodes].reshape(NJ, NI, 3) for z in ("left", "right"))
    np.testing.assert_array_equal(left[:, -1], right[:, 0])  # to 0, not to a tolerance
    # written back into a copy of the CGNS file, in its layout
    out = write_surface_grid((x, grid.cells), tmp_path / "morphed.cgns", like=grid)
    assert out.read_bytes()[:8] == b"\x89HDF\r\n\x1a\n"
    back = read_mesh(out)
    np.testing.assert_array_equal(back.points, x)
    assert back.zones == read_mesh(two_zones).zones
    assert back.marker_counts() == read_mesh(two_zones).marker_counts()


# ---------------------------------------------------------------- errors


def test_errors_name_the_file(two_zones, tmp_path):
    text = tmp_path / "text.cgns"
    text.write_text("not a grid\n")
    with pytest.raises(ValueError, match=r"text\.cgns: not a CGNS file"):
        read_mesh(text)
    with pytest.raises(ValueError, match=r"text\.cgns: not a CGNS file"):
        read_surface_grid(text)
    plain = tmp_path / "plain.cgns"
    with h5py.File(plain, "w") as f:
        f.create_dataset("x", data=np.arange(3))
    with pytest.raises(ValueError, match=r"plain\.cgns: no CGNSBase_t node"):
        read_mesh(plain)
    odd = tmp_path / "odd.cgns"
    write_structured(odd, [("z", _block(0.0, 1.0), [])], zone_type="UserDefined")
    with pytest.raises(ValueError, match=r"odd\.cgns: zone 'z': zone type 'UserDefined' is not supported"):
        read_mesh(odd)
    with pytest.raises(ValueError, match=r"two_zones\.cgns: no marker 'WALL' \(CGNS boundary-condition "
                                         r"families / names: left_wall, INFLOW, FAR, WALLS\)"):
        read_surface_grid(two_zones, marker="WALL")
    outside = tmp_path / "outside.cgns"
    write_structured(outside, [("z", _block(0.0, 1.0), [("w", "BCWall", "", [1, 1], [NI + 1, 1])])])
    with pytest.raises(ValueError, match=r"zone 'z': BC 'w' range .* is outside the zone \(7, 5\)"):
        read_mesh(outside)


def test_unsupported_elements_and_coordinates_are_refused(tmp_path):
    """An unstructured zone with a polyhedral (NGON_n) section; a zone in cylindrical coordinates."""
    path = tmp_path / "ngon.cgns"
    write_structured(path, [("z", _block(0.0, 1.0), [])], zone_type="Unstructured")
    with h5py.File(path, "r+") as f:
        zone = f["Base/z"]
        del zone[" data"]
        zone.create_dataset(" data", data=np.array([[NI * NJ], [1], [0]], dtype=np.int32))
        for name in ("CoordinateX", "CoordinateY", "CoordinateZ"):
            data = zone[f"GridCoordinates/{name}/ data"][()].ravel()
            del zone[f"GridCoordinates/{name}/ data"]
            zone[f"GridCoordinates/{name}"].create_dataset(" data", data=data)
        section = _node(zone, "faces", "Elements_t", "I4", np.array([22, 0], dtype=np.int32))
        _node(section, "ElementRange", "IndexRange_t", "I4", np.array([1, 1], dtype=np.int32))
        _node(section, "ElementConnectivity", "DataArray_t", "I4", np.array([3, 1, 2, 3], dtype=np.int32))
    with pytest.raises(ValueError, match=r"ngon\.cgns: zone 'z': section 'faces' has element type NGON_n, "
                                         r"which is not supported"):
        read_mesh(path)
    polar = tmp_path / "polar.cgns"
    write_structured(polar, [("z", _block(0.0, 1.0), [])])
    with h5py.File(polar, "r+") as f:
        f.move("Base/z/GridCoordinates/CoordinateX", "Base/z/GridCoordinates/CoordinateR")
        f["Base/z/GridCoordinates/CoordinateR"].attrs["name"] = np.bytes_("CoordinateR")
    with pytest.raises(ValueError, match=r"polar\.cgns: zone 'z': only Cartesian coordinates"):
        read_mesh(polar)


def test_cgns_output_needs_a_cgns_layout(tmp_path):
    su2 = read_mesh(DATA / "mesh_NACA0012_inv.su2")
    with pytest.raises(ValueError, match=r"x\.cgns: CGNS is written over the layout .*write it as \.su2, "
                                         r"\.vtu or \.msh instead"):
        write_mesh(su2, tmp_path / "x.cgns")
    assert not (tmp_path / "x.cgns").exists()
    pts = np.zeros((3, 3))
    with pytest.raises(ValueError, match=r"y\.cgns: CGNS is written over the layout .*like=.*"
                                         r"write \.vtu instead"):
        write_surface_grid((pts, {"triangle": np.array([[0, 1, 2]])}), tmp_path / "y.cgns")
    grid = read_surface_grid(DATA / "mesh_wedge_inv.cgns", marker="lower")
    with pytest.raises(ValueError, match="points must have the shape of like.points"):
        write_surface_grid((pts, {}), tmp_path / "y.cgns", like=grid)
    assert list(tmp_path.iterdir()) == []  # nothing left behind
