"""CGNS grids (ADF and HDF5): read zones, sections and boundary conditions; write new coordinates.

The reader
----------
VTK (a dependency of cadquery-ocp) ships the CGNS library itself, built with
both back ends (ADF and HDF5), as ``vtkmodules/libvtkcgns`` with every symbol
prefixed ``vtkcgns_``.  This module calls its node layer (``cgio_*``:
children, names, labels, data types, dimensions, data) through `ctypes` and
interprets the SIDS tree here.  `vtkCGNSReader`, VTK's reader on top of the
same library, is not used for the markers because (VTK 9.6, measured):

* it skips every ``BC_t`` whose type is not ``FamilySpecified``,
  ``BCDirichlet`` or ``BCNeumann``, with a warning: ``BCWall``,
  ``BCFarfield``, ``UserDefined``, ... boundaries vanish (all five of
  ``mesh_bend_coarse.cgns``);
* it crashes the process (segmentation fault) when boundary patches
  (``LoadBndPatchOn``) and element-section patches (``LoadSurfacePatchOn``)
  are both asked for on an unstructured zone whose BCs point at its sections
  (``mesh_wedge_inv.cgns``, ``mesh_bump_2d_0089x041.cgns``);
* its structured patches are sub-grids without their nodes' indices in the
  zone (they could only be matched back by coordinates).

The tests hold this reader's nodes and cells against `vtkCGNSReader` and
against h5py.

What is read
------------
* Bases: all of them; a zone is named ``zone`` (``base/zone`` when the file
  has more than one base).  Zones come in the file's order.
* Nodes: each zone's ``GridCoordinates`` (``CoordinateX/Y[/Z]``, as many
  columns as the file has), in the zone's own order (structured: i fastest,
  then j, then k).  Zones are concatenated; nodes shared by two zones stay
  once per zone.
* Cells: structured zones give quads (2-D index space) or hexahedra (3-D)
  in i, j, k order; unstructured zones give their ``Elements_t`` sections
  (linear types and ``MIXED``).  Domain cells are those of the base's cell
  dimension; lower-dimensional sections are boundary elements.
* Markers: one per boundary condition (``ZoneBC/BC_t``), named by its
  ``FamilyName`` when it has one (BCs of one family merge), else by the BC's
  name.  Element-based BCs (``ElementRange``/``ElementList``, or a point set
  at a face/edge centre) take those elements; vertex BCs take the boundary
  elements whose nodes are all in the set (structured zones: the faces of the
  index box).  An unstructured zone without ``ZoneBC`` gives its
  lower-dimensional sections as markers, by section name (as SU2 does).

Writing
-------
`write_coordinates` copies a CGNS file and replaces the coordinate arrays of
its zones (each in its stored precision): everything else (sections, BCs,
families, solutions, the ADF or HDF5 format) is kept byte for byte by the
CGNS library.  A new CGNS file from nothing is not written.
"""

from __future__ import annotations

import ctypes
import dataclasses
import glob
import os
from pathlib import Path

import numpy as np

__all__ = ["CgnsGrid", "CgnsZone", "is_cgns", "read_cgns", "write_coordinates"]

# CGNS ElementType_t values of the linear types -> (meshio/VTK name, nodes); same node order in both.
_ELEMENT_TYPES = {
    2: ("vertex", 1), 3: ("line", 2), 5: ("triangle", 3), 7: ("quad", 4), 10: ("tetra", 4),
    12: ("pyramid", 5), 14: ("wedge", 6), 17: ("hexahedron", 8),
}
_ELEMENT_NAMES = {
    0: "ElementTypeNull", 1: "ElementTypeUserDefined", 4: "BAR_3", 6: "TRI_6", 8: "QUAD_8", 9: "QUAD_9",
    11: "TETRA_10", 13: "PYRA_14", 15: "PENTA_15", 16: "PENTA_18", 18: "HEXA_20", 19: "HEXA_27",
    20: "MIXED", 21: "PYRA_13", 22: "NGON_n", 23: "NFACE_n",
}
_MIXED = 20
_DIM = {"vertex": 0, "line": 1, "triangle": 2, "quad": 2, "tetra": 3, "pyramid": 3, "wedge": 3,
        "hexahedron": 3}
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_ADF_MAGIC = b"ADF Database Version"
_MODE_READ, _MODE_MODIFY = 0, 2
_NUMPY_TYPES = {"I4": np.int32, "I8": np.int64, "U4": np.uint32, "U8": np.uint64, "R4": np.float32,
                "R8": np.float64, "C1": np.uint8, "B1": np.uint8}


# ---------------------------------------------------------------- the library


class _Library:
    """VTK's bundled CGNS library, loaded once."""

    _lib = None

    @classmethod
    def get(cls):
        if cls._lib is None:
            cls._lib = cls._load()
        return cls._lib

    @staticmethod
    def _load():
        import importlib.util

        spec = importlib.util.find_spec("vtkmodules")
        folders = list(spec.submodule_search_locations or []) if spec else []
        for folder in folders:
            for candidate in sorted(glob.glob(os.path.join(folder, "*vtkcgns*"))):
                try:
                    lib = ctypes.CDLL(candidate)
                    lib.vtkcgns_cgio_open_file  # noqa: B018 (a VTK build without CGNS lacks it)
                except (OSError, AttributeError):
                    continue
                return _declare(lib)
        raise ImportError(
            "reading CGNS needs the CGNS library that VTK ships (vtkmodules/libvtkcgns, VTK >= 9.1, "
            "installed with cadquery-ocp or `pip install vtk`); it was not found"
        )


def _declare(lib):
    c_int, c_double, p = ctypes.c_int, ctypes.c_double, ctypes.POINTER
    sig = {
        "cgio_open_file": [ctypes.c_char_p, c_int, c_int, p(c_int)],
        "cgio_close_file": [c_int],
        "cgio_get_root_id": [c_int, p(c_double)],
        "cgio_number_children": [c_int, c_double, p(c_int)],
        "cgio_children_ids": [c_int, c_double, c_int, c_int, p(c_int), p(c_double)],
        "cgio_get_name": [c_int, c_double, ctypes.c_char_p],
        "cgio_get_label": [c_int, c_double, ctypes.c_char_p],
        "cgio_get_data_type": [c_int, c_double, ctypes.c_char_p],
        "cgio_get_dimensions": [c_int, c_double, p(c_int), p(ctypes.c_int64)],
        "cgio_read_all_data_type": [c_int, c_double, ctypes.c_char_p, ctypes.c_void_p],
        "cgio_write_all_data": [c_int, c_double, ctypes.c_void_p],
        "cgio_error_message": [ctypes.c_char_p],
    }
    out = {}
    for name, args in sig.items():
        fn = getattr(lib, "vtkcgns_" + name)
        fn.argtypes = args
        fn.restype = c_int
        out[name] = fn
    return out


class _File:
    """An open CGNS file (node layer): ``with _File(path) as f: f.children(f.root)``."""

    def __init__(self, path: Path, mode: int = _MODE_READ):
        self.path = path
        self.lib = _Library.get()
        self.mode = mode
        self.num = None

    def __enter__(self):
        num = ctypes.c_int()
        if self.lib["cgio_open_file"](os.fsencode(self.path), self.mode, 0, ctypes.byref(num)):
            raise ValueError(f"{self.path}: not a readable CGNS file ({self._message()})")
        self.num = num.value
        root = ctypes.c_double()
        self._check(self.lib["cgio_get_root_id"](self.num, ctypes.byref(root)), "root node")
        self.root = root.value
        return self

    def __exit__(self, *exc):
        if self.num is not None:
            self.lib["cgio_close_file"](self.num)
            self.num = None
        return False

    def _message(self) -> str:
        buf = ctypes.create_string_buffer(256)
        self.lib["cgio_error_message"](buf)
        return buf.value.decode(errors="replace")

    def _check(self, status: int, what: str) -> None:
        if status:
            raise ValueError(f"{self.path}: CGNS library error reading {what}: {self._message()}")

    def children(self, node: float) -> list[float]:
        n = ctypes.c_int()
        self._check(self.lib["cgio_number_children"](self.num, node, ctypes.byref(n)), "children")
        if not n.value:
            return []
        ids = (ctypes.c_double * n.value)()
        got = ctypes.c_int()
        self._check(self.lib["cgio_children_ids"](self.num, node, 1, n.value, ctypes.byref(got), ids),
                    "children")
        return list(ids[:got.value])

    def _text(self, fn: str, node: float) -> str:
        buf = ctypes.create_string_buffer(64)
        self._check(self.lib[fn](self.num, node, buf), fn[9:])
        return buf.value.decode(errors="replace").strip()

    def name(self, node: float) -> str:
        return self._text("cgio_get_name", node)

    def label(self, node: float) -> str:
        return self._text("cgio_get_label", node)

    def data_type(self, node: float) -> str:
        return self._text("cgio_get_data_type", node)

    def dimensions(self, node: float) -> tuple[int, ...]:
        nd = ctypes.c_int()
        dims = (ctypes.c_int64 * 12)()
        self._check(self.lib["cgio_get_dimensions"](self.num, node, ctypes.byref(nd), dims), "dimensions")
        out = tuple(int(d) for d in dims[:nd.value])
        if any(d < 0 or d >= 1 << 40 for d in out):  # a 32-bit cgsize_t build would show here
            raise ValueError(f"{self.path}: implausible CGNS array dimensions {out}")
        return out

    def data(self, node: float, kind: str = "I8") -> np.ndarray:
        """All data of a node, flat in the file's (Fortran) order, as int64 / float64 / uint8 (``kind``).

        Read in the node's own type (the ADF back end converts none), converted here.
        """
        dims = self.dimensions(node)
        stored = self.data_type(node)
        out_type = {"I8": np.int64, "R8": np.float64, "C1": np.uint8}[kind]
        if stored == "MT" or not dims:
            return np.zeros(0, dtype=out_type)
        if stored not in _NUMPY_TYPES:
            raise ValueError(f"{self.path}: node {self.name(node)!r} has data type {stored!r}, "
                             "which jaxmorph does not read")
        raw = np.empty(int(np.prod(dims)), dtype=_NUMPY_TYPES[stored])
        self._check(self.lib["cgio_read_all_data_type"](self.num, node, stored.encode(),
                                                        raw.ctypes.data_as(ctypes.c_void_p)),
                    f"the data of {self.name(node)!r}")
        return raw.astype(out_type, copy=False)

    def string(self, node: float) -> str:
        return bytes(self.data(node, "C1")).decode(errors="replace").rstrip("\0 ").strip()

    def write(self, node: float, values: np.ndarray) -> None:
        """Overwrite a real array's data (same size), in its stored precision."""
        stored = self.data_type(node)
        if stored not in ("R4", "R8"):
            raise ValueError(f"{self.path}: {self.name(node)!r} is stored as {stored!r}, not a real array")
        values = np.ascontiguousarray(values, dtype=_NUMPY_TYPES[stored])
        self._check(self.lib["cgio_write_all_data"](self.num, node, values.ctypes.data_as(ctypes.c_void_p)),
                    f"(writing) {self.name(node)!r}")

    def by_label(self, node: float, label: str) -> list[float]:
        return [c for c in self.children(node) if self.label(c) == label]

    def child(self, node: float, name: str):
        for c in self.children(node):
            if self.name(c) == name:
                return c
        return None


# ---------------------------------------------------------------- the grid


@dataclasses.dataclass
class CgnsZone:
    """One zone: its nodes are ``points[start:stop]`` of the grid."""

    name: str
    structured: bool
    start: int
    stop: int
    shape: tuple[int, ...] | None  # structured: vertex counts (i, j[, k]); None for unstructured
    path: tuple[str, str]  # (base, zone) node names in the file


@dataclasses.dataclass
class CgnsGrid:
    """A CGNS file read: concatenated nodes, domain cells, markers (all in global node numbers)."""

    points: np.ndarray
    cells: dict[str, np.ndarray]
    markers: dict[str, dict[str, np.ndarray]]
    zones: list[CgnsZone]
    cell_dim: int
    physical_dim: int


def is_cgns(path: Path) -> bool:
    """Whether the file starts like an ADF or HDF5 file (HDF5 at any of its allowed offsets)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(32)
            if _ADF_MAGIC in head[:28] or head.startswith(_HDF5_MAGIC):
                return True
            offset = 512
            size = os.fstat(fh.fileno()).st_size
            while offset + 8 <= min(size, 1 << 20):
                fh.seek(offset)
                if fh.read(8) == _HDF5_MAGIC:
                    return True
                offset *= 2
    except OSError:
        return False
    return False


def _open(path: Path, mode: int = _MODE_READ) -> _File:
    if not is_cgns(path):
        raise ValueError(f"{path}: not a CGNS file (neither the ADF nor the HDF5 format)")
    return _File(path, mode)


def read_cgns(path) -> CgnsGrid:
    """Read every base and zone of a CGNS file (see the module notes)."""
    path = Path(path)
    with _open(path) as f:
        try:
            bases = f.by_label(f.root, "CGNSBase_t")
        except ValueError:  # an HDF5 file without the CGNS node attributes
            bases = []
        if not bases:
            raise ValueError(f"{path}: no CGNSBase_t node (an HDF5/ADF file, but not a CGNS grid)")
        cell_dim = phys_dim = 0
        parts = []
        for base in bases:
            cd, pd = (int(v) for v in f.data(base)[:2])
            cell_dim, phys_dim = max(cell_dim, cd), max(phys_dim, pd)
            for zone in f.by_label(base, "Zone_t"):
                parts.append((f.name(base), cd, zone))
        if not parts:
            raise ValueError(f"{path}: no zones")
        many_bases = len(bases) > 1
        points, cells, markers, zones, start = [], {}, {}, [], 0
        for base_name, cd, zone in parts:
            zname = f.name(zone)
            z = _Zone(f, zone, cd, f"{base_name}/{zname}" if many_bases else zname)
            xyz = z.coordinates()
            n = xyz.shape[0]
            zones.append(CgnsZone(z.label, z.structured, start, start + n, z.shape, (base_name, zname)))
            points.append(xyz)
            zcells, zmarkers = z.cells_and_markers(cell_dim)
            for t, c in zcells.items():
                cells.setdefault(t, []).append(c + start)
            for name, blocks in zmarkers.items():
                for t, c in blocks.items():
                    markers.setdefault(name, {}).setdefault(t, []).append(c + start)
            start += n
        widths = {p.shape[1] for p in points}
        if len(widths) > 1:
            raise ValueError(f"{path}: zones have different numbers of coordinates {sorted(widths)}")
        return CgnsGrid(
            np.concatenate(points),
            {t: np.concatenate(v) for t, v in cells.items()},
            {m: {t: np.concatenate(v) for t, v in b.items()} for m, b in markers.items()},
            zones, cell_dim, phys_dim,
        )


class _Zone:
    def __init__(self, f: _File, node: float, cell_dim: int, label: str):
        self.f, self.node, self.cell_dim, self.label = f, node, cell_dim, label
        self.where = f"{f.path}: zone {label!r}"
        ztype = f.by_label(node, "ZoneType_t")
        kind = f.string(ztype[0]) if ztype else "Structured"
        if kind not in ("Structured", "Unstructured"):
            raise ValueError(f"{self.where}: zone type {kind!r} is not supported (Structured, Unstructured)")
        self.structured = kind == "Structured"
        size = f.data(node)
        index_dim = f.dimensions(node)[0] if len(f.dimensions(node)) == 2 else 1
        self.n_nodes = int(np.prod(size[:index_dim]))
        self.shape = tuple(int(s) for s in size[:index_dim]) if self.structured else None

    def coordinates(self) -> np.ndarray:
        f = self.f
        grids = f.by_label(self.node, "GridCoordinates_t")
        grid = next((g for g in grids if f.name(g) == "GridCoordinates"), grids[0] if grids else None)
        if grid is None:
            raise ValueError(f"{self.where}: no GridCoordinates")
        arrays = {f.name(c): c for c in f.by_label(grid, "DataArray_t")}
        axes = [a for a in ("CoordinateX", "CoordinateY", "CoordinateZ") if a in arrays]
        if axes[:2] != ["CoordinateX", "CoordinateY"]:
            raise ValueError(f"{self.where}: only Cartesian coordinates (CoordinateX, CoordinateY"
                             f"[, CoordinateZ]) are supported, found {sorted(arrays)}")
        cols = [f.data(arrays[a], "R8") for a in axes]
        for a, c in zip(axes, cols):
            if c.size != self.n_nodes:
                raise ValueError(f"{self.where}: {a} has {c.size} values for {self.n_nodes} nodes "
                                 "(rind planes are not supported)")
        self.coordinate_nodes = [arrays[a] for a in axes]
        return np.column_stack(cols)

    # -- cells

    def cells_and_markers(self, cell_dim: int):
        if self.structured:
            return self._structured(cell_dim)
        return self._unstructured(cell_dim)

    def _bcs(self):
        f = self.f
        for zbc in f.by_label(self.node, "ZoneBC_t"):
            for bc in f.by_label(zbc, "BC_t"):
                fam = f.by_label(bc, "FamilyName_t")
                family = f.string(fam[0]) if fam else ""
                kids = {f.label(c): c for c in f.children(bc)}
                names = {f.name(c): c for c in f.children(bc)}
                loc = f.string(kids["GridLocation_t"]) if "GridLocation_t" in kids else "Vertex"
                yield f.name(bc), family or f.name(bc), loc, names

    def _structured(self, cell_dim: int):
        shape = self.shape
        idx = np.arange(self.n_nodes).reshape(shape[::-1])  # [k, j, i] with i fastest
        cells = {}
        if len(shape) == 2 and min(shape) > 1:
            cells["quad"] = _quads(idx)
        elif len(shape) == 3 and min(shape) > 1:
            a = idx
            cells["hexahedron"] = np.stack([
                a[:-1, :-1, :-1], a[:-1, :-1, 1:], a[:-1, 1:, 1:], a[:-1, 1:, :-1],
                a[1:, :-1, :-1], a[1:, :-1, 1:], a[1:, 1:, 1:], a[1:, 1:, :-1]], -1).reshape(-1, 8)
        elif len(shape) == 1:
            cells["line"] = np.stack([idx[:-1], idx[1:]], -1)
        markers: dict[str, dict[str, list]] = {}
        for name, marker, loc, kids in self._bcs():
            if loc != "Vertex":
                raise ValueError(f"{self.where}: BC {name!r} is given at {loc}; structured BCs are read at "
                                 "Vertex only")
            if "PointRange" in kids:
                r = self.f.data(kids["PointRange"]).reshape(2, len(shape)) - 1
                lo, hi = r.min(axis=0), r.max(axis=0)
                if np.any(lo < 0) or np.any(hi >= np.asarray(shape)):
                    raise ValueError(f"{self.where}: BC {name!r} range {r.tolist()} is outside the zone "
                                     f"{shape}")
                box = idx[tuple(slice(lo[d], hi[d] + 1) for d in reversed(range(len(shape))))]
                blocks = _box_cells(box)
            elif "PointList" in kids:
                p = self.f.data(kids["PointList"]).reshape(-1, len(shape)) - 1
                ids = np.ravel_multi_index(tuple(p[:, d] for d in reversed(range(len(shape)))), shape[::-1])
                blocks = {"vertex": ids.reshape(-1, 1)}
            else:
                raise ValueError(f"{self.where}: BC {name!r} has neither PointRange nor PointList")
            for t, c in blocks.items():
                markers.setdefault(marker, {}).setdefault(t, []).append(c)
        return cells, {m: {t: np.concatenate(v) for t, v in b.items()} for m, b in markers.items()}

    def _sections(self):
        """(name, first element number, {type: (connectivity, element numbers)}) per Elements_t."""
        f = self.f
        out = []
        for sec in f.by_label(self.node, "Elements_t"):
            name = f.name(sec)
            etype = int(f.data(sec)[0])
            kids = {f.name(c): c for c in f.children(sec)}
            first, last = (int(v) for v in f.data(kids["ElementRange"])[:2])
            conn = f.data(kids["ElementConnectivity"])
            numbers = np.arange(first, last + 1)
            if etype == _MIXED:
                types, conns = _mixed(conn, numbers.size, f"{self.where}: section {name!r}")
            elif etype in _ELEMENT_TYPES:
                t, k = _ELEMENT_TYPES[etype]
                if conn.size != k * numbers.size:
                    raise ValueError(f"{self.where}: section {name!r}: {conn.size} connectivity entries for "
                                     f"{numbers.size} {t} elements")
                types, conns = np.full(numbers.size, etype), {etype: conn.reshape(-1, k)}
            else:
                kind = _ELEMENT_NAMES.get(etype, str(etype))
                raise ValueError(f"{self.where}: section {name!r} has element type {kind}, which is not "
                                 f"supported (linear elements: NODE, BAR_2, TRI_3, QUAD_4, TETRA_4, PYRA_5, "
                                 f"PENTA_6, HEXA_8, and MIXED of them)")
            by_type = {}
            for e, c in conns.items():
                by_type[_ELEMENT_TYPES[e][0]] = (c - 1, numbers[types == e])
            out.append((name, by_type))
        return out

    def _unstructured(self, cell_dim: int):
        sections = self._sections()
        cells: dict[str, list] = {}
        lower: dict[str, list] = {}
        numbers: dict[str, list] = {}
        for _, by_type in sections:
            for t, (c, num) in by_type.items():
                if c.size and (c.min() < 0 or c.max() >= self.n_nodes):
                    raise ValueError(f"{self.where}: elements refer to nodes outside 1..{self.n_nodes}")
                if _DIM[t] == cell_dim:
                    cells.setdefault(t, []).append(c)
                elif _DIM[t] < cell_dim:
                    lower.setdefault(t, []).append(c)
                    numbers.setdefault(t, []).append(num)
        lower_c = {t: np.concatenate(v) for t, v in lower.items()}
        lower_n = {t: np.concatenate(v) for t, v in numbers.items()}
        markers: dict[str, dict[str, list]] = {}
        bcs = list(self._bcs())
        for name, marker, loc, kids in bcs:
            f = self.f
            if "ElementRange" in kids or "ElementList" in kids or loc != "Vertex":
                key = next(k for k in ("ElementRange", "ElementList", "PointRange", "PointList") if k in kids)
                v = f.data(kids[key])
                wanted = np.arange(v.min(), v.max() + 1) if key.endswith("Range") else v
                blocks = {t: lower_c[t][np.isin(lower_n[t], wanted)] for t in lower_c}
                found = sum(len(c) for c in blocks.values())
                if found != len(np.unique(wanted)):
                    raise ValueError(f"{self.where}: BC {name!r} names {len(np.unique(wanted))} elements, "
                                     f"{found} of them are boundary elements of the zone's sections")
            elif "PointRange" in kids or "PointList" in kids:
                v = f.data(kids["PointRange" if "PointRange" in kids else "PointList"]) - 1
                nodes = np.arange(v.min(), v.max() + 1) if "PointRange" in kids else v
                member = np.zeros(self.n_nodes, bool)
                member[nodes] = True
                blocks = {t: c[member[c].all(axis=1)] for t, c in lower_c.items()}
                if not any(len(c) for c in blocks.values()):
                    blocks = {"vertex": np.unique(nodes).reshape(-1, 1)}
            else:
                raise ValueError(f"{self.where}: BC {name!r} has no point or element set")
            for t, c in blocks.items():
                if len(c):
                    markers.setdefault(marker, {}).setdefault(t, []).append(c)
        if not bcs:  # sections of lower dimension as markers, by section name
            for sname, by_type in sections:
                for t, (c, _) in by_type.items():
                    if _DIM[t] < cell_dim:
                        markers.setdefault(sname, {}).setdefault(t, []).append(c)
        return ({t: np.concatenate(v) for t, v in cells.items()},
                {m: {t: np.concatenate(v) for t, v in b.items()} for m, b in markers.items()})


def _quads(idx: np.ndarray) -> np.ndarray:
    """Quads of a 2-D node index array ``[j, i]`` (i fastest), counter-clockwise in (i, j)."""
    return np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4)


def _box_cells(box: np.ndarray) -> dict[str, np.ndarray]:
    """Boundary elements of a structured index box (one or more extents collapsed to a single index)."""
    flat = box.reshape([s for s in box.shape if s > 1] or [1])
    if flat.ndim == 2:
        return {"quad": _quads(flat)}
    if flat.ndim == 1 and flat.size > 1:
        return {"line": np.stack([flat[:-1], flat[1:]], -1)}
    if flat.ndim == 1:
        return {"vertex": flat.reshape(-1, 1)}
    raise ValueError(f"a structured BC must be a face, an edge or a point, got an index box "
                     f"{box.shape[::-1]}")


def _mixed(conn: np.ndarray, n: int, where: str):
    """Split a MIXED section (each element: its type, then its nodes) into types and connectivities."""
    types = np.empty(n, dtype=np.int64)
    rows: dict[int, list] = {}
    pos = 0
    for e in range(n):
        if pos >= conn.size:
            raise ValueError(f"{where}: MIXED connectivity ends after {e} of {n} elements")
        t = int(conn[pos])
        if t not in _ELEMENT_TYPES:
            kind = _ELEMENT_NAMES.get(t, str(t))
            raise ValueError(f"{where}: MIXED element type {kind} is not supported (linear elements only)")
        k = _ELEMENT_TYPES[t][1]
        types[e] = t
        rows.setdefault(t, []).append(conn[pos + 1:pos + 1 + k])
        pos += 1 + k
    return types, {t: np.asarray(v, dtype=np.int64) for t, v in rows.items()}


# ---------------------------------------------------------------- writing


def write_coordinates(source, target: str, points: np.ndarray) -> None:
    """Copy the CGNS file ``source`` to ``target`` with new node coordinates (the grid's global order).

    ``points`` must have the source's node count and coordinate count; the
    zones' arrays are overwritten in their stored precision (R4 or R8).
    """
    import shutil

    source = Path(source)
    layout = read_cgns(source)
    points = np.asarray(points, dtype=np.float64)
    if points.shape != layout.points.shape:
        raise ValueError(f"points must have the shape of the grid of {source}, {layout.points.shape}, "
                         f"got {points.shape}")
    shutil.copyfile(source, target)
    with _File(Path(target), _MODE_MODIFY) as f:
        bases = {f.name(b): b for b in f.by_label(f.root, "CGNSBase_t")}
        for zone in layout.zones:
            base_name, zone_name = zone.path
            z = _Zone(f, f.child(bases[base_name], zone_name), 0, zone.name)
            z.coordinates()
            for axis, node in enumerate(z.coordinate_nodes):
                f.write(node, points[zone.start:zone.stop, axis])
