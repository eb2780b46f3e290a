"""CFD volume meshes: `Mesh`, `read_mesh` and `write_mesh` (SU2, VTU, Gmsh through meshio; CGNS).

The container
-------------
`Mesh` holds plain numpy arrays: ``points`` (N, 2) or (N, 3), ``cells`` (the
domain cells, the highest topological dimension present, by meshio type:
``"triangle"``, ``"quad"``, ``"tetra"``, ``"hexahedron"``, ``"wedge"``,
``"pyramid"``, ...) and ``markers`` (named boundary element sets, each a
dict by type of lower-dimensional cells).  Node orderings are meshio's, i.e.
VTK's.  It lives here, in :mod:`jaxmorph.io`, because only this package may
import meshio; :func:`jaxmorph.volume.quality` reads any object with
``points`` and ``cells`` (or a ``(points, cells)`` pair), so a `Mesh` goes
straight in without :mod:`jaxmorph.volume` knowing this class.

Formats
-------
* SU2 (``.su2``, 2-D and 3-D).  meshio 5.3.5 reads points and elements but
  replaces string marker names by integers (``AIRFOIL`` -> 1, with a
  warning) and writes integer ``MARKER_TAG`` lines.  `read_mesh` therefore
  takes points and elements from meshio and the marker names from the
  file's own ``MARKER_TAG`` lines (numbered the way meshio numbers them);
  `write_mesh` writes SU2 itself (same layout as meshio's writer: ``NDIME``,
  ``NPOIN``, ``NELEM`` with VTK type ids, ``NMARK`` and one
  ``MARKER_TAG`` / ``MARKER_ELEMS`` block per marker, names kept).
  Coordinates are written with 17 significant digits, so float64 survives
  the round trip exactly.
* VTU (``.vtu``): meshio, binary.  Markers are written as extra cell blocks
  with one cell-data array ``marker:<name>`` per marker (1 on its cells),
  which ParaView shows as fields; a VTU without such arrays gives its
  lower-dimensional cells as one marker ``"boundary"``.  ``point_data``
  (node fields such as the displacement) is written and read back.
* Gmsh (``.msh``): meshio; written as MSH 2.2 (meshio's MSH 4.1 writer
  needs entity data a plain mesh does not have), read in any version meshio
  reads.  Markers are physical groups of lower dimension, named through
  ``$PhysicalNames``; domain cells are written in a physical group named
  ``"domain"``.

* CGNS (``.cgns``, ADF or HDF5; see :mod:`jaxmorph.io._cgns`): every base
  and zone, structured or unstructured.  Nodes are the zones' nodes one after
  the other in the file's zone order, each zone in its own order (structured:
  i fastest), so nodes on a block interface are there once per block;
  ``zones`` gives each zone's node range and, for structured zones, its
  shape.  Domain cells are those of the base's cell dimension (structured
  zones: quads or hexahedra); markers are the boundary conditions, named by
  their family (else by the BC's name).  Points have as many columns as the
  file has coordinate arrays.  `write_mesh` writes CGNS only over the layout
  the mesh was read from (``layout``): a copy of that file, same format,
  with its coordinate arrays replaced; a mesh from another format goes to
  SU2, VTU or Gmsh.

VTU and Gmsh store 3 coordinates per point: a mesh whose cells are at most
2-D and whose third coordinate is exactly 0 everywhere is read back with 2.

Writing is atomic: the file is written next to the target under a temporary
name and moved into place with ``os.replace``; on any failure no file is
left, and an existing target is untouched.  The file a mesh was read from
is not overwritten unless ``overwrite_input=True``.  ``check=`` runs a test
(for example ``lambda m: jaxmorph.volume.quality(m, reference=ref).check()``)
before anything is written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io as _stdio
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ._files import atomic_output, same_file

__all__ = ["Mesh", "Zone", "read_mesh", "summary", "write_mesh"]

# VTK cell type ids, which SU2 uses too.
_SU2_IDS = {"line": 3, "triangle": 5, "quad": 9, "tetra": 10, "hexahedron": 12, "wedge": 13, "pyramid": 14}
_TOPOLOGICAL_DIM = {
    "vertex": 0, "line": 1, "line3": 1, "triangle": 2, "triangle6": 2, "quad": 2, "quad8": 2, "quad9": 2,
    "polygon": 2, "tetra": 3, "tetra10": 3, "hexahedron": 3, "hexahedron20": 3, "hexahedron27": 3,
    "wedge": 3, "wedge15": 3, "pyramid": 3, "pyramid13": 3,
}
_FORMATS = {".su2": "su2", ".vtu": "vtu", ".msh": "gmsh", ".cgns": "cgns"}


class Zone(NamedTuple):
    """A zone (block) of a multi-zone grid: its nodes are ``points[start:stop]``.

    Attributes:
        start, stop: the zone's node index range in the grid's ``points``.
        shape: a structured zone's node counts ``(ni, nj[, nk])``, its nodes
            in CGNS order (i fastest: node ``i + ni * (j + nj * k)``); None for
            an unstructured zone (or a part of a zone).
    """

    start: int
    stop: int
    shape: tuple[int, ...] | None = None

    @property
    def nodes(self) -> slice:
        """``slice(start, stop)``: ``points[zone.nodes]`` are the zone's nodes."""
        return slice(self.start, self.stop)

    @property
    def n_nodes(self) -> int:
        return self.stop - self.start


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """A volume (or 2-D) mesh: points, domain cells by type, named boundary markers.

    Attributes:
        points: (N, 2) or (N, 3) float64 node coordinates.
        cells: domain cells by meshio type, each an (n, k) int64 array of node
            indices (VTK node order).
        markers: boundary markers by name, each a dict by cell type of (m, k)
            int64 arrays (lines in 2-D, triangles / quads in 3-D).
        source: the file the mesh was read from (None if built in memory).
        zones: zone name -> `Zone` (node range, structured shape) for a
            multi-zone grid (CGNS); empty otherwise.
        layout: the CGNS file whose layout (zones, sections, boundary
            conditions) these nodes follow; kept by `with_points`, so that
            `write_mesh` can write a morphed grid back as CGNS.
        point_data: named fields on the nodes, each (N,) or (N, k) float64
            (e.g. ``"displacement"``), written to VTU and Gmsh (ParaView shows
            them) and read back from VTU; SU2 and CGNS do not store them.
            `with_points` drops them (they describe one set of coordinates).
    """

    points: np.ndarray
    cells: dict[str, np.ndarray]
    markers: dict[str, dict[str, np.ndarray]] = dataclasses.field(default_factory=dict)
    source: str | None = None
    zones: dict[str, Zone] = dataclasses.field(default_factory=dict)
    layout: str | None = None
    point_data: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        points = np.asarray(self.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] not in (2, 3):
            raise ValueError(f"points must have shape (N, 2) or (N, 3), got {points.shape}")
        n = points.shape[0]
        cells = {t: _connectivity(c, n, f"cells[{t!r}]") for t, c in dict(self.cells).items()}
        markers = {
            str(name): {t: _connectivity(c, n, f"markers[{name!r}][{t!r}]") for t, c in dict(m).items()}
            for name, m in dict(self.markers).items()
        }
        zones = {str(name): Zone(*z) for name, z in dict(self.zones).items()}
        for name, z in zones.items():
            if not 0 <= z.start <= z.stop <= n:
                raise ValueError(f"zones[{name!r}] = {z.start}:{z.stop} is outside the {n} points")
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "cells", cells)
        object.__setattr__(self, "markers", markers)
        object.__setattr__(self, "zones", zones)
        fields = {}
        for name, value in dict(self.point_data).items():
            value = np.asarray(value, dtype=np.float64)
            if value.ndim not in (1, 2) or value.shape[0] != n:
                raise ValueError(f"point_data[{name!r}] must have shape ({n},) or ({n}, k), "
                                 f"got {value.shape}")
            fields[str(name)] = value
        object.__setattr__(self, "point_data", fields)

    @property
    def dim(self) -> int:
        """Number of coordinates per point (2 or 3)."""
        return self.points.shape[1]

    def __repr__(self) -> str:
        """One line (the dataclass's would print every array): nodes, cells by type, markers."""
        return summary(self)

    def element_counts(self) -> dict[str, int]:
        """Number of domain cells per type."""
        return {t: int(c.shape[0]) for t, c in self.cells.items()}

    def marker_counts(self) -> dict[str, int]:
        """Number of boundary elements per marker."""
        return {name: int(sum(c.shape[0] for c in m.values())) for name, m in self.markers.items()}

    def marker_nodes(self, name: str) -> np.ndarray:
        """Sorted unique node indices of a marker's elements."""
        if name not in self.markers:
            raise ValueError(f"marker must be one of {sorted(self.markers)}, got {name!r}")
        parts = [c.ravel() for c in self.markers[name].values()]
        return np.unique(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)

    def with_points(self, points) -> Mesh:
        """The same mesh (cells, markers, zones, layout) with new node coordinates (same shape)."""
        points = np.asarray(points, dtype=np.float64)
        if points.shape != self.points.shape:
            raise ValueError(f"points must have shape {self.points.shape}, got {points.shape}")
        return Mesh(points, self.cells, self.markers, source=None, zones=self.zones, layout=self.layout)


def summary(grid) -> str:
    """``Kind(N nodes in d-D, cells by type, markers, zones, source)``: the one-line repr of a
    `Mesh` or a `SurfaceGrid` (anything with points, cells, markers, zones and source)."""
    cells = ", ".join(f"{len(c)} {t}" for t, c in grid.cells.items()) or "no cells"
    parts = [f"{grid.points.shape[0]} nodes in {grid.points.shape[1]}-D", cells,
             f"markers {sorted(grid.markers)}"]
    if grid.zones:
        parts.append(f"{len(grid.zones)} zones")
    if grid.source:
        parts.append(f"from {grid.source}")
    return f"{type(grid).__name__}(" + ", ".join(parts) + ")"


def _connectivity(c, n_points: int, name: str) -> np.ndarray:
    c = np.asarray(c)
    if c.ndim != 2 or not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"{name} must be a 2-D integer array, got {c.dtype} {c.shape}")
    c = c.astype(np.int64, copy=False)
    if c.size and (c.min() < 0 or c.max() >= n_points):
        raise ValueError(f"{name} has node indices outside [0, {n_points})")
    return c


def _format(path: Path, file_format: str | None) -> str:
    if file_format is not None:
        if file_format not in _FORMATS.values():
            raise ValueError(f"file_format must be one of {sorted(_FORMATS.values())}, got {file_format!r}")
        return file_format
    try:
        return _FORMATS[path.suffix.lower()]
    except KeyError:
        raise ValueError(
            f"{path}: unknown mesh format {path.suffix!r}; use one of {sorted(_FORMATS)} or file_format="
        ) from None


def _as_path(path, what: str) -> Path:
    try:
        return Path(os.fspath(path))
    except TypeError as exc:
        raise TypeError(f"{what} must be a str or os.PathLike, got {type(path).__name__}") from exc


@contextlib.contextmanager
def _quiet_meshio():
    """meshio prints warnings (e.g. about SU2 string tags) to stderr through rich: hide them."""
    with open(os.devnull, "w") as null, contextlib.redirect_stderr(null):
        yield


# ---------------------------------------------------------------- reading


def read_mesh(path, file_format: str | None = None) -> Mesh:
    """Read an SU2, VTU, Gmsh or CGNS mesh (format from the extension unless given).

    Returns a `Mesh` whose ``cells`` are the domain cells (highest topological
    dimension; for CGNS the base's cell dimension) merged by type and whose
    ``markers`` are the named boundary element sets (SU2 markers, Gmsh
    physical groups, VTU ``marker:<name>`` cell data, CGNS boundary
    conditions by family).  CGNS files (ADF or HDF5, structured and
    unstructured zones) also give ``zones``: each zone's node range, nodes in
    the file's order and never merged across zones.  See the module notes for
    what each format keeps.
    """
    path = _as_path(path, "path")
    fmt = _format(path, file_format)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    if fmt == "cgns":
        return _read_cgns_mesh(path)
    import meshio

    try:
        with _quiet_meshio():
            raw = meshio.read(path, file_format=fmt)
    except Exception as exc:  # meshio raises anything from StopIteration to KeyError on bad files
        raise ValueError(f"{path}: not a readable {fmt} mesh ({type(exc).__name__}: {exc})") from exc
    points = np.asarray(raw.points, dtype=np.float64)
    dims = {_TOPOLOGICAL_DIM.get(b.type, 3) for b in raw.cells}
    top = max(dims) if dims else 0
    if fmt == "su2":
        names = _su2_marker_names(path)
        tags = raw.cell_data.get("su2:tag")
        labels = [np.asarray(t) for t in tags] if tags else [np.zeros(len(b.data), int) for b in raw.cells]
    elif fmt == "gmsh":
        names = {int(v[0]): k for k, v in raw.field_data.items() if int(v[1]) < top}
        phys = raw.cell_data.get("gmsh:physical")
        labels = [np.asarray(t) for t in phys] if phys else [np.zeros(len(b.data), int) for b in raw.cells]
    else:
        names, labels = _vtu_labels(raw)
    if points.shape[1] == 3 and top <= 2 and fmt != "su2" and not np.any(points[:, 2]):
        points = np.ascontiguousarray(points[:, :2])
    cells: dict[str, list] = {}
    markers: dict[str, dict[str, list]] = {name: {} for name in names.values()}
    for block, label in zip(raw.cells, labels):
        data = np.asarray(block.data, dtype=np.int64)
        if _TOPOLOGICAL_DIM.get(block.type, 3) == top:
            cells.setdefault(block.type, []).append(data)
            continue
        for tag in np.unique(label):
            name = names.get(int(tag), str(int(tag)) if fmt != "vtu" else "boundary")
            markers.setdefault(name, {}).setdefault(block.type, []).append(data[label == tag])
    fields = {}
    if fmt == "vtu":
        fields = {str(k): np.asarray(v, dtype=np.float64) for k, v in raw.point_data.items()
                  if np.issubdtype(np.asarray(v).dtype, np.number)}
    return Mesh(
        points,
        {t: np.concatenate(v) for t, v in cells.items()},
        {n: {t: np.concatenate(v) for t, v in m.items()} for n, m in markers.items()},
        source=str(path),
        point_data=fields,
    )


def _read_cgns_mesh(path: Path) -> Mesh:
    from ._cgns import read_cgns

    grid = read_cgns(path)
    zones = {z.name: Zone(z.start, z.stop, z.shape) for z in grid.zones}
    return Mesh(grid.points, grid.cells, grid.markers, source=str(path), zones=zones, layout=str(path))


def _su2_marker_names(path: Path) -> dict[int, str]:
    """Marker names by the integer tag meshio 5.3.5 gives them.

    meshio numbers markers in file order: a name that is an integer is its own
    tag, any other name gets the previous tag + 1 (starting from 0).
    """
    names: dict[int, str] = {}
    tag = 0
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if not line.startswith("MARKER_TAG"):
                continue
            name = line.split("=", 1)[1].strip()
            try:
                tag = int(name)
            except ValueError:
                tag += 1
            if tag in names:
                raise ValueError(
                    f"{path}: markers {names[tag]!r} and {name!r} both get tag {tag} in meshio's numbering; "
                    "rename one of them"
                )
            names[tag] = name
    return names


def _vtu_labels(raw) -> tuple[dict[int, str], list[np.ndarray]]:
    keys = [k for k in raw.cell_data if k.startswith("marker:")]
    names = {i + 1: k[len("marker:"):] for i, k in enumerate(keys)}
    labels = []
    for b, block in enumerate(raw.cells):
        label = np.zeros(len(block.data), dtype=np.int64)
        for i, k in enumerate(keys):
            label[np.asarray(raw.cell_data[k][b]) != 0] = i + 1
        labels.append(label)
    return names, labels


# ---------------------------------------------------------------- writing


def write_mesh(
    mesh: Mesh,
    path,
    file_format: str | None = None,
    *,
    overwrite_input: bool = False,
    check: Callable[[Mesh], object] | None = None,
) -> Path:
    """Write a `Mesh` as SU2, VTU, Gmsh or CGNS (format from the extension unless given), atomically.

    Args:
        mesh: the mesh (points, domain cells, markers are all written).  For
            CGNS only the coordinates are new: the file is a copy of
            ``mesh.layout`` (the CGNS file the mesh was read from, in its
            format, ADF or HDF5) with each zone's coordinate arrays
            replaced; a mesh without a CGNS layout is refused (write SU2,
            VTU or Gmsh instead).
        path: the file to write (its folder must exist).
        file_format: ``"su2"``, ``"vtu"``, ``"gmsh"`` or ``"cgns"``; default
            from the suffix.
        overwrite_input: allow writing over ``mesh.source`` (refused otherwise).
        check: called with the mesh before anything is written; an exception
            it raises (e.g. an inverted-cell ``ValueError``) stops the write.

    Returns the written path.  On any failure no file is left and an existing
    file at ``path`` is unchanged.
    """
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a jaxmorph.io.Mesh, got {type(mesh).__name__}")
    path = _as_path(path, "path")
    fmt = _format(path, file_format)
    if not overwrite_input and any(f and same_file(path, f) for f in (mesh.source, mesh.layout)):
        raise ValueError(f"{path}: this is the file the mesh was read from; pass overwrite_input=True")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder (writing {path.name})")
    if fmt == "cgns":
        _cgns_layout(mesh, path)
    if check is not None:
        check(mesh)
    with atomic_output(path, suffix=path.suffix or ".tmp") as tmp:
        if fmt == "cgns":
            from ._cgns import write_coordinates

            write_coordinates(mesh.layout, tmp, mesh.points)
        elif fmt == "su2":
            _write_su2(mesh, tmp)
        else:
            _write_meshio(mesh, tmp, fmt)
    return path


def _cgns_layout(mesh: Mesh, path: Path) -> None:
    """Refuse a CGNS write that has no CGNS file to follow, or whose file no longer fits the mesh."""
    if not mesh.layout:
        raise ValueError(
            f"{path}: CGNS is written over the layout of the CGNS file a mesh was read from "
            "(Mesh.layout), and this mesh has none; write it as .su2, .vtu or .msh instead"
        )
    if not Path(mesh.layout).is_file():
        raise FileNotFoundError(f"{path}: {mesh.layout}, the CGNS file of this mesh's layout, is gone")


def _su2_block(f, cells: Mapping[str, np.ndarray], where: str) -> None:
    for t, c in cells.items():
        if t not in _SU2_IDS:
            raise ValueError(f"SU2 cannot store {where} cells of type {t!r} (supported: {sorted(_SU2_IDS)})")
        table = np.column_stack([np.full(len(c), _SU2_IDS[t], dtype=np.int64), c])
        np.savetxt(f, table, fmt="%d", delimiter="\t")


def _write_su2(mesh: Mesh, tmp: str) -> None:
    with open(tmp, "w", encoding="utf-8", newline="\n") as f:
        f.write(f"NDIME= {mesh.dim}\n")
        f.write(f"NPOIN= {mesh.points.shape[0]}\n")
        buf = _stdio.StringIO()
        np.savetxt(buf, mesh.points, fmt="%.17g", delimiter="\t")
        f.write(buf.getvalue())
        f.write(f"NELEM= {sum(len(c) for c in mesh.cells.values())}\n")
        _su2_block(f, mesh.cells, "domain")
        f.write(f"NMARK= {len(mesh.markers)}\n")
        for name, m in mesh.markers.items():
            if not name or name != name.strip() or "\n" in name:
                raise ValueError(
                    f"SU2 marker names must be non-empty without surrounding blanks, got {name!r}"
                )
            f.write(f"MARKER_TAG= {name}\n")
            f.write(f"MARKER_ELEMS= {sum(len(c) for c in m.values())}\n")
            _su2_block(f, m, f"marker {name!r}")


def _write_meshio(mesh: Mesh, tmp: str, fmt: str) -> None:
    import meshio

    points = mesh.points
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    blocks = [(t, c) for t, c in mesh.cells.items()]
    owner = [0] * len(blocks)  # 0: domain, k: marker k
    for k, m in enumerate(mesh.markers.values(), start=1):
        for t, c in m.items():
            blocks.append((t, c))
            owner.append(k)
    if fmt == "vtu":
        cell_data = {
            f"marker:{name}": [
                np.full(len(c), int(o == k), dtype=np.int32) for (_, c), o in zip(blocks, owner)
            ]
            for k, name in enumerate(mesh.markers, start=1)
        }
        out = meshio.Mesh(points, blocks, cell_data=cell_data, point_data=dict(mesh.point_data))
        meshio.write(tmp, out, file_format="vtu", binary=True)
        return
    domain_tag = len(mesh.markers) + 1
    tags = [np.full(len(c), o if o else domain_tag, dtype=np.int32) for (_, c), o in zip(blocks, owner)]
    top = max((_TOPOLOGICAL_DIM.get(t, 3) for t in mesh.cells), default=0)
    field_data = {"domain": np.array([domain_tag, top])}
    for k, (name, m) in enumerate(mesh.markers.items(), start=1):
        if name == "domain":
            raise ValueError("a marker named 'domain' clashes with the Gmsh domain group")
        dim = max((_TOPOLOGICAL_DIM.get(t, 3) for t in m), default=max(top - 1, 0))
        field_data[name] = np.array([k, dim])
    out = meshio.Mesh(points, blocks, cell_data={"gmsh:physical": tags, "gmsh:geometrical": tags},
                      field_data=field_data, point_data=dict(mesh.point_data))
    with _quiet_meshio():
        meshio.write(tmp, out, file_format="gmsh22", binary=True)
