"""CFD surface grids from files: SU2 markers, CGNS, meshio formats, plot3d.

`read_surface_grid` returns the nodes and the surface cells of a grid, with
the nodes renumbered from 0 in the order of the file's own node numbers
(``node_ids`` maps back), so a `jaxmorph.grid.ProjectedGrid` built on
``points`` returns coordinates that can be written back by ``node_ids``.

* SU2 (``.su2``): read with `read_mesh` (which keeps the marker names); with
  ``marker=`` only that marker's elements, e.g. the 192 line elements of
  an airfoil wall (``NDIME= 2`` gives ``(N, 2)`` points).  Without a
  marker, every marker's elements.
* CGNS (``.cgns``, ADF or HDF5, structured and unstructured zones; read as
  `read_mesh` reads it): a surface-grid file (base cell dimension below the
  physical one, e.g. structured surface blocks in 3-D) gives its cells; a
  volume (or 2-D) grid gives its boundary-condition elements.  ``marker=``
  selects boundary conditions by family (or BC name).  Nodes are the zones'
  nodes in the file's order, once per zone: a node on a block interface is
  there once for each block that stores it.  ``zones`` gives each zone's
  range of ``points`` (and its structured shape when the whole zone is
  there); `write_surface_grid` with ``like=`` writes moved nodes back into a
  copy of the file.
* meshio formats (VTU/VTK, Gmsh ``.msh``, STL): the triangles and quads
  (line cells for a 2-D grid); ``marker=`` selects a Gmsh physical group or
  a meshio cell set by name.
* plot3d (``.x``, ``.xyz``, ``.p3d``, ``.g``): ASCII or Fortran-unformatted
  multi-block (or single-block) grids with one index dimension of size 1,
  or 2-D (x, y) grids; each block becomes quads, blocks in file order.
"""

from __future__ import annotations

import types
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ._files import atomic_output, path_first, same_file
from ._mesh import Zone, read_mesh, summary

__all__ = ["SurfaceGrid", "read_plot3d", "read_su2_markers", "read_surface_grid", "write_surface_grid"]

_SURFACE = ("triangle", "quad")
_PLOT3D = {".x", ".xyz", ".p3d", ".g", ".grd", ".p2d"}


class SurfaceGrid(NamedTuple):
    """Surface-grid nodes and cells.

    Attributes:
        points: ``(N, 3)`` (or ``(N, 2)`` for a 2-D grid) node coordinates.
        cells: cell type (``"triangle"``, ``"quad"``, ``"line"``) -> ``(M, k)``
            node indices into ``points``.
        node_ids: ``(N,)`` each node's index in the file's own node list.
        markers: marker name -> indices into ``points`` of its nodes (SU2
            markers, Gmsh physical groups, CGNS boundary conditions; one
            entry per selected marker).
        zones: zone name -> `jaxmorph.io.Zone`, its range of ``points``
            (multi-zone CGNS grids; empty for other formats).
        source: the file the grid was read from.
    """

    points: np.ndarray
    cells: dict[str, np.ndarray]
    node_ids: np.ndarray
    markers: dict[str, np.ndarray]
    zones: Mapping[str, Zone] = types.MappingProxyType({})
    source: str | None = None

    @property
    def n_nodes(self) -> int:
        return int(self.points.shape[0])

    def __repr__(self) -> str:
        """One line (a NamedTuple would print every array): nodes, cells by type, markers."""
        return summary(self)


def _check_file(path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return path


def _subset(points: np.ndarray, blocks: dict[str, list[np.ndarray]], ids_of: dict[str, np.ndarray],
            path: Path) -> SurfaceGrid:
    """Keep only the nodes the cells use, renumbered in the order of their file index."""
    cells = {t: np.concatenate(v).astype(np.int64) for t, v in blocks.items() if v}
    if not cells:
        raise ValueError(f"{path}: no surface cells found")
    used = np.unique(np.concatenate([c.ravel() for c in cells.values()]))
    if used.size and (used[0] < 0 or used[-1] >= points.shape[0]):
        raise ValueError(f"{path}: cells refer to node {int(used[-1])}, the file has {points.shape[0]} nodes")
    new = np.full(points.shape[0], -1, dtype=np.int64)
    new[used] = np.arange(used.size)
    cells = {t: new[c] for t, c in cells.items()}
    markers = {name: new[np.unique(ids)] for name, ids in ids_of.items()}
    return SurfaceGrid(points[used], cells, used, markers)


# ---------------------------------------------------------------------------
# SU2
# ---------------------------------------------------------------------------


def _su2_tokens(path: Path):
    with open(path) as fh:
        for line in fh:
            line = line.split("%", 1)[0].strip()
            if line:
                yield line


def _su2_value(line: str, key: str) -> str:
    return line.split("=", 1)[1].strip() if line.upper().startswith(key) else ""


def _read_su2(path: Path):
    """Points, markers {name: {type: connectivity}} of an SU2 file (read by `read_mesh`)."""
    mesh = read_mesh(path, "su2")
    for name, blocks in mesh.markers.items():
        for kind in blocks:
            if kind not in ("line", "triangle", "quad"):
                raise ValueError(f"{path}: marker {name!r}: {kind} elements are not a line, triangle or quad")
    return mesh.points, mesh.markers


def read_su2_markers(path) -> list[str]:
    """Names of the markers of an SU2 mesh, in file order."""
    path = _check_file(path)
    return [_su2_value(line, "MARKER_TAG") for line in _su2_tokens(path)
            if line.upper().startswith("MARKER_TAG")]


def _su2_grid(path: Path, marker) -> SurfaceGrid:
    points, markers = _read_su2(path)
    names = list(markers)
    wanted = names if marker is None else ([marker] if isinstance(marker, str) else list(marker))
    for name in wanted:
        if name not in markers:
            raise ValueError(f"{path}: no marker {name!r} (markers: {', '.join(names) or 'none'})")
    blocks: dict[str, list] = {}
    ids_of = {}
    for name in wanted:
        for t, c in markers[name].items():
            blocks.setdefault(t, []).append(c)
        ids_of[name] = np.concatenate([c.ravel() for c in markers[name].values()])
    return _subset(points, blocks, ids_of, path)


# ---------------------------------------------------------------------------
# CGNS
# ---------------------------------------------------------------------------


def _cgns_grid(path: Path, marker) -> SurfaceGrid:
    mesh = read_mesh(path, "cgns")
    names = list(mesh.markers)
    surface_file = max((_surface_dim(t) for t in mesh.cells), default=0) < mesh.dim
    if marker is None and surface_file:
        blocks = {t: [c] for t, c in mesh.cells.items()}
        ids_of = {}
    else:
        wanted = names if marker is None else ([marker] if isinstance(marker, str) else list(marker))
        for name in wanted:
            if name not in mesh.markers:
                raise ValueError(f"{path}: no marker {name!r} (CGNS boundary-condition families / names: "
                                 f"{', '.join(names) or 'none'})")
        blocks, ids_of = {}, {}
        for name in wanted:
            for t, c in mesh.markers[name].items():
                blocks.setdefault(t, []).append(c)
            ids_of[name] = np.concatenate([c.ravel() for c in mesh.markers[name].values()])
    grid = _subset(mesh.points, blocks, ids_of, path)
    zones = {}
    for name, z in mesh.zones.items():
        lo, hi = np.searchsorted(grid.node_ids, [z.start, z.stop])
        if hi > lo:
            whole = hi - lo == z.n_nodes
            zones[name] = Zone(int(lo), int(hi), z.shape if whole else None)
    return grid._replace(zones=zones, source=str(path))


def _surface_dim(cell_type: str) -> int:
    return {"line": 1, "triangle": 2, "quad": 2}.get(cell_type, 3)


# ---------------------------------------------------------------------------
# meshio formats
# ---------------------------------------------------------------------------


def _meshio_grid(path: Path, marker, file_format) -> SurfaceGrid:
    import meshio

    try:
        mesh = meshio.read(path, file_format=file_format)
    except Exception as exc:  # meshio raises its own ReadError and plain errors
        raise ValueError(f"{path}: meshio could not read it: {exc}") from exc
    points = np.asarray(mesh.points, dtype=np.float64)
    kinds = _SURFACE if any(b.type in _SURFACE for b in mesh.cells) else ("line",)
    selected = [i for i, b in enumerate(mesh.cells) if b.type in kinds]
    if marker is None:
        masks = {i: np.ones(len(mesh.cells[i].data), bool) for i in selected}
        ids_of = {}
    else:
        masks, ids_of = _meshio_marker(mesh, marker, selected, path)
    blocks: dict[str, list] = {}
    for i, mask in masks.items():
        if mask.any():
            blocks.setdefault(mesh.cells[i].type, []).append(np.asarray(mesh.cells[i].data)[mask])
    if points.shape[1] == 3 and kinds == ("line",) and np.all(points[:, 2] == 0):
        points = points[:, :2]
    return _subset(points, blocks, ids_of, path)


def _meshio_marker(mesh, marker: str, selected, path: Path):
    names = []
    if "gmsh:physical" in mesh.cell_data and mesh.field_data:
        names = list(mesh.field_data)
        if marker in mesh.field_data:
            tag = int(mesh.field_data[marker][0])
            masks = {i: np.asarray(mesh.cell_data["gmsh:physical"][i]) == tag for i in selected}
            ids = np.concatenate([np.asarray(mesh.cells[i].data)[m].ravel() for i, m in masks.items()])
            return masks, {marker: ids}
    if mesh.cell_sets:
        names += list(mesh.cell_sets)
        if marker in mesh.cell_sets:
            masks = {}
            for i in selected:
                m = np.zeros(len(mesh.cells[i].data), bool)
                part = mesh.cell_sets[marker][i]
                if part is not None and len(part):
                    m[np.asarray(part, dtype=np.int64)] = True
                masks[i] = m
            ids = np.concatenate([np.asarray(mesh.cells[i].data)[m].ravel() for i, m in masks.items()])
            return masks, {marker: ids}
    raise ValueError(f"{path}: no marker (physical group or cell set) {marker!r} "
                     f"(found: {', '.join(names) or 'none'})")


# ---------------------------------------------------------------------------
# plot3d
# ---------------------------------------------------------------------------


def _plot3d_layout(values: np.ndarray):
    """Try the layouts (multi/single block, 3-D/2-D); return (dims per block, dim, offset)."""
    n = values.size
    for multi in (True, False):
        for dim in (3, 2):
            if multi:
                nb = values[0]
                if nb != int(nb) or not 1 <= nb <= 100000:
                    continue
                nb = int(nb)
                head = 1 + dim * nb
            else:
                nb, head = 1, dim
            if head > n:
                continue
            dims = values[head - dim * nb:head].reshape(nb, dim)
            if np.any(dims != np.round(dims)) or np.any(dims < 1):
                continue
            dims = dims.astype(np.int64)
            if head + dim * int(np.prod(dims, axis=1).sum()) == n:
                return dims, dim, head
    return None


def _read_plot3d_ascii(path: Path):
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except ValueError:
        return None
    layout = _plot3d_layout(values)
    if layout is None:
        return None
    dims, dim, head = layout
    blocks, pos = [], head
    for d in dims:
        m = int(np.prod(d))
        xyz = values[pos:pos + dim * m].reshape(dim, m).T
        pos += dim * m
        blocks.append((d, xyz))
    return blocks, dim


def _fortran_records(raw: bytes):
    for endian in ("<", ">"):
        recs, pos, ok = [], 0, True
        while pos < len(raw):
            if pos + 4 > len(raw):
                ok = False
                break
            size = int(np.frombuffer(raw, f"{endian}i4", 1, pos)[0])
            if size < 0 or pos + 8 + size > len(raw):
                ok = False
                break
            end = int(np.frombuffer(raw, f"{endian}i4", 1, pos + 4 + size)[0])
            if end != size:
                ok = False
                break
            recs.append(raw[pos + 4:pos + 4 + size])
            pos += 8 + size
        if ok and recs:
            return recs, endian
    return None, None


def _read_plot3d_binary(path: Path):
    recs, endian = _fortran_records(path.read_bytes())
    if recs is None:
        return None
    ints = [np.frombuffer(r, f"{endian}i4") for r in recs[:2]]
    if ints[0].size == 1 and len(recs) >= 2:
        nb, dims_rec, data = int(ints[0][0]), ints[1], recs[2:]
    else:
        nb, dims_rec, data = 1, ints[0], recs[1:]
    dim = dims_rec.size // nb
    if dim not in (2, 3) or dims_rec.size != dim * nb or len(data) != nb:
        return None
    dims = dims_rec.reshape(nb, dim).astype(np.int64)
    blocks = []
    for d, rec in zip(dims, data):
        m = int(np.prod(d))
        for dtype in (f"{endian}f8", f"{endian}f4"):
            if len(rec) == dim * m * np.dtype(dtype).itemsize:
                blocks.append((d, np.frombuffer(rec, dtype).astype(np.float64).reshape(dim, m).T))
                break
        else:
            return None
    return blocks, dim


def read_plot3d(path) -> SurfaceGrid:
    """Read a plot3d surface grid (ASCII or Fortran unformatted, multi- or single-block)."""
    path = _check_file(path)
    parsed = _read_plot3d_binary(path)
    if parsed is None:
        parsed = _read_plot3d_ascii(path)
    if parsed is None:
        raise ValueError(f"{path}: not a plot3d grid (neither ASCII nor Fortran-unformatted layout fits)")
    blocks, dim = parsed
    points, quads, start = [], [], 0
    for b, (d, xyz) in enumerate(blocks):
        shape = [int(k) for k in d]
        big = [k for k in shape if k > 1]
        if len(big) > 2:
            raise ValueError(f"{path}: block {b} has dimensions {shape}: a surface grid needs one of "
                             f"them to be 1")
        ni, nj = (big + [1, 1])[:2]
        if ni < 2 or nj < 2:
            raise ValueError(f"{path}: block {b} ({shape}) has no quads")
        idx = start + np.arange(ni * nj).reshape(nj, ni)  # i fastest (Fortran order)
        quads.append(np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4))
        points.append(xyz)
        start += ni * nj
    pts = np.concatenate(points)
    return SurfaceGrid(pts, {"quad": np.concatenate(quads)}, np.arange(pts.shape[0]), {})


# ---------------------------------------------------------------------------
# entry points
# ---------------------------------------------------------------------------


def read_surface_grid(path, marker=None, file_format: str | None = None) -> SurfaceGrid:
    """Read a CFD surface grid: its nodes (used by surface cells) and cells.

    Args:
        path: an SU2 mesh (``.su2``), a CGNS file (``.cgns``, ADF or HDF5,
            structured or unstructured zones), a plot3d grid (``.x``,
            ``.xyz``, ``.p3d``, ``.g``, ``.grd``) or any format meshio reads
            (VTU, VTK, Gmsh, STL, ...).
        marker: SU2 marker name(s), CGNS boundary-condition family (or BC)
            name(s), or a Gmsh physical group / meshio cell set name: only
            those cells.
        file_format: force a meshio format name (``"vtu"``, ``"gmsh"``, ...),
            or ``"su2"`` / ``"cgns"`` / ``"plot3d"``.

    Returns:
        A `SurfaceGrid`; ``points`` are in the order of the file's node
        numbers, ``node_ids`` maps them back.  For CGNS the file's node
        numbers are the zones' nodes one zone after the other (structured
        zones in CGNS order, i fastest), and ``zones`` names their ranges.
    """
    path = _check_file(path)
    fmt = (file_format or "").lower()
    suffix = path.suffix.lower()
    if fmt == "su2" or (not fmt and suffix == ".su2"):
        return _su2_grid(path, marker)
    if fmt == "cgns" or (not fmt and suffix == ".cgns"):
        return _cgns_grid(path, marker)
    if fmt == "plot3d" or (not fmt and suffix in _PLOT3D):
        if marker is not None:
            raise ValueError(f"{path}: plot3d grids have no markers")
        return read_plot3d(path)
    return _meshio_grid(path, marker, file_format)


def write_surface_grid(grid, path, *old, point_data=None, like: SurfaceGrid | None = None,
                       overwrite_input: bool = False) -> Path:
    """Write nodes and cells, atomically: meshio formats by the file name (``.vtu`` for ParaView), or CGNS.

    Args:
        grid: what to write: a `SurfaceGrid` (or anything with ``points``
            and ``cells``) or a ``(points, cells)`` pair; ``points``
            ``(N, 2)`` or ``(N, 3)`` node coordinates, ``cells`` cell type ->
            node indices (used by the meshio formats).
        path: the file to write; its suffix picks the format.
        point_data: optional arrays per node (meshio formats).
        like: for ``.cgns``: the `SurfaceGrid` read from a CGNS file whose
            nodes ``points`` are (same order).  The file written is a copy of
            ``like.source`` (same format, zones, sections, boundary
            conditions) whose nodes ``like.node_ids`` get ``points``; its
            other nodes keep their coordinates.  CGNS is not written without
            it (write ``.vtu`` instead).
        overwrite_input: allow writing over ``like.source``.

    The order before this one, ``write_surface_grid(path, points, cells,
    point_data=None)``, still works for one release (a DeprecationWarning).

    Returns the written path.  On any failure no file is left and an existing
    file at ``path`` is unchanged.
    """
    if path_first("write_surface_grid", grid, "(points, cells), path"):
        if len(old) > 2:
            raise TypeError(f"write_surface_grid(path, points, cells, point_data): "
                            f"{2 + len(old)} positional arguments")
        grid, path = (path, old[0] if old else {}), grid
        if len(old) == 2:
            point_data = old[1]
    elif old:
        raise TypeError(f"write_surface_grid(grid, path): {2 + len(old)} positional arguments "
                        "(point_data, like and overwrite_input are keywords)")
    points, cells = _points_and_cells(grid)
    path = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (N, 2) or (N, 3), got {pts.shape}")
    if path.suffix.lower() == ".cgns":
        return _write_cgns_surface(path, pts, like, overwrite_input)
    import meshio

    if pts.shape[1] == 2:
        pts = np.concatenate([pts, np.zeros((pts.shape[0], 1))], axis=1)
    with atomic_output(path, suffix=path.suffix or ".tmp") as tmp:
        meshio.write_points_cells(tmp, pts, [(t, np.asarray(c)) for t, c in cells.items()],
                                  point_data=point_data or {})
    return path


def _points_and_cells(grid):
    if hasattr(grid, "points") and hasattr(grid, "cells"):
        return grid.points, dict(grid.cells)
    if isinstance(grid, tuple) and len(grid) == 2:
        return grid[0], dict(grid[1])
    raise TypeError("grid must be a SurfaceGrid (anything with points and cells) or a (points, cells) "
                    f"pair, got {type(grid).__name__}")


def _write_cgns_surface(path: Path, pts: np.ndarray, like, overwrite_input: bool) -> Path:
    from ._cgns import read_cgns, write_coordinates

    if not isinstance(like, SurfaceGrid) or not like.source or Path(like.source).suffix.lower() != ".cgns":
        raise ValueError(
            f"{path}: CGNS is written over the layout of the CGNS file a grid was read from: pass "
            "like=<the SurfaceGrid read_surface_grid gave for it>; without one, write .vtu instead"
        )
    if pts.shape != like.points.shape:
        raise ValueError(f"points must have the shape of like.points, {like.points.shape}, got {pts.shape}")
    if not overwrite_input and same_file(path, like.source):
        raise ValueError(f"{path}: this is the file the grid was read from; pass overwrite_input=True")
    full = read_cgns(like.source).points.copy()
    if like.node_ids.size and like.node_ids.max() >= full.shape[0]:
        raise ValueError(f"{path}: like.node_ids do not fit {like.source} ({full.shape[0]} nodes); "
                         "has the file changed?")
    full[like.node_ids] = pts
    with atomic_output(path, suffix=".cgns") as tmp:
        write_coordinates(like.source, tmp, full)
    return path
