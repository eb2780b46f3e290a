r"""Adjoint sensitivities on wall nodes: SU2 files and plain arrays.

An adjoint solver gives the derivative of an objective F with respect to the
wall node coordinates.  Every reader here returns it as a pair
``(indices, dFdx)``: ``indices`` are 0-based node numbers of the mesh (the
node numbers of the ``.su2`` file, which is what SU2 calls ``PointID``) of the
chosen wall marker(s), sorted as `Mesh.marker_nodes` sorts them, and
``dFdx`` is an (n, dim) float64 array defined so that

.. math::  \delta F \approx \sum_i \frac{dF}{dx_i} \cdot \delta x_i

for a small displacement :math:`\delta x_i` of the wall nodes.  That is the
vector `jaxmorph.design` chains through ``jax.vjp`` into dF/db.

Readers
-------
* :func:`read_su2_sensitivity`: SU2 output.

  - CSV with named columns: the v7+ surface file ``surface_adjoint.csv``
    (``PointID``, ``x``, ``y``, [``z``], ``Sensitivity_x/y/z``,
    ``Surface_Sensitivity``), restart / solution CSVs (one row per mesh node,
    old quoted headers, rows that may end in a trailing comma) and the legacy
    (v4-v6) surface CSV (``"Point","Sensitivity",...,"x_coord","y_coord"``,
    optionally ``x_Sens``, ``y_Sens``, after a ``SENS_AOA=`` line).  Column
    names are matched without regard to case or quotes.
  - ``surface_sensitivity.dat`` (SU2_DOT's ``DV_SENS_FILENAME``): rows of
    ``x y [z] dJ/dx dJ/dy [dJ/dz]``, whitespace separated, with or without a
    Tecplot-like header (``TITLE=``, ``VARIABLES=``, ``ZONE``).  In 2-D SU2
    writes four columns; six columns with z = 0 are accepted too.

* :func:`read_sensitivity`: plain arrays, ``.npy`` (an (n, 2 dim) array of
  coordinates then components), ``.npz`` (``dFdx`` with ``indices`` and/or
  ``points``) and text/CSV with ``x y [z]`` and the components;
  :func:`write_sensitivity` writes them.

Matching rows to nodes
----------------------
With a ``PointID`` (or legacy ``Point``) column, a row belongs to that mesh
node; when the row also has coordinates they must lie within ``tolerance``
of the node (a check that the file belongs to this mesh).  Without one, each
row is matched to the nearest mesh node, which must be within ``tolerance``
and at most half as far as the second-nearest node (coincident nodes, or
rounded coordinates between near-wall RANS nodes, are refused rather than
guessed).  Rows of other markers or of volume nodes are
ignored; every wall node must get exactly one row.  Missing wall nodes,
duplicate rows, rows that match no node, NaNs, non-numeric entries and
missing columns raise ``ValueError`` naming the file and the line / column.
The default tolerance is 1e-7 times the diagonal of the mesh's bounding box.

SU2's ``Surface_Sensitivity``: storage and sign
-----------------------------------------------
``Surface_Sensitivity`` (legacy name ``Sensitivity``) is a *normal*
sensitivity, one number :math:`s_i` per wall node.  It is the derivative of
F with respect to a displacement :math:`\alpha_i = \hat n_i\cdot\delta x_i`
of node i along the unit normal :math:`\hat n_i` pointing **out of the flow
domain** (into the body for an airfoil or a wing).  So a positive
:math:`s_i` means F grows when the wall at node i moves into the body.

SU2 stores it in two ways under the same column name, decided by the SU2
writer and not by the solver (the evidence, from SU2's source and from the
two restarts in the tests, is in the notes of ``_su2_convention.py``):

* ``normal="integrated"``: :math:`dF/dx_i = s_i \hat n_i`.  The value
  already carries the node's share of the wall length / area.  SU2 7 and
  later write this in every file, and so does SU2 6's ``surface_adjoint.csv``.
* ``normal="density"``: :math:`dF/dx_i = s_i |N_i| \hat n_i`, a value per
  unit length / area.  :math:`|N_i|` is the length of the node's median-dual
  normal, which SU2 calls the vertex area.  SU2 6 and earlier write this in
  restart and solution files.

A file read through its normal column therefore needs ``config=`` (the
run's ``.cfg``, from which `su2_convention` decides) or ``normal=``.  With
neither, the reader raises a ``ValueError`` that says why; it never guesses.

Where the sign comes from: SU2 stores at every boundary vertex a normal whose
length is the vertex's dual area and which points *into* the flow domain.
SU2_DOT (``SetProjection_FD``) turns the surface file into a design gradient
as ``sum(Sensitivity * dalpha)`` with ``dalpha = -(Normal/|Normal|) . dx``,
which is exactly the integrated formula above.  The discrete adjoint's
``Surface_Sensitivity`` is its nodal derivative projected on the same unit
normal (integrated).  Its ``Sensitivity_x/y/z`` columns are dF/dx itself.

A continuous-adjoint file also has ``Sensitivity_x/y`` columns, all zero
(SU2 fills them only in discrete-adjoint runs).  ``field="auto"`` therefore
uses the vector columns only where they are not all zero on the wall, and
falls back to ``Surface_Sensitivity`` otherwise.  The vector built from a
normal sensitivity has no tangential part: to first order, a tangential
motion of the wall nodes does not change the shape.

:func:`wall_normals` gives the unit normals out of the flow domain and the
node lengths / areas (half the adjacent edges), which weight wall norms.
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._files import atomic_output, path_first
from ._mesh import Mesh, read_mesh
from ._su2_convention import NORMALS, read_su2_config, su2_convention

__all__ = ["read_sensitivity", "read_su2_sensitivity", "wall_normals", "write_sensitivity"]

# SU2 column names by role, lower case, "-" read as "_" (first match wins).
_ALIASES = {
    "point_id": ("pointid", "point_id", "point", "global_index"),
    "x": ("x", "x_coord", "coordinatex"),
    "y": ("y", "y_coord", "coordinatey"),
    "z": ("z", "z_coord", "coordinatez"),
    "normal": ("surface_sensitivity", "sensitivity"),
    "vx": ("sensitivity_x", "x_sens", "dj/dx"),
    "vy": ("sensitivity_y", "y_sens", "dj/dy"),
    "vz": ("sensitivity_z", "z_sens", "dj/dz"),
}
_SHOWN = {"point_id": "PointID", "x": "x", "y": "y", "z": "z", "normal": "Surface_Sensitivity",
          "vx": "Sensitivity_x", "vy": "Sensitivity_y", "vz": "Sensitivity_z"}
_FIELDS = ("auto", "vector", "normal")
_MATCHES = ("auto", "point_id", "coordinates")


# ---------------------------------------------------------------- arguments


def _as_path(path, what: str) -> Path:
    try:
        return Path(os.fspath(path))
    except TypeError as exc:
        raise TypeError(f"{what} must be a str or os.PathLike, got {type(path).__name__}") from exc


def _as_mesh(mesh) -> Mesh:
    if isinstance(mesh, Mesh):
        return mesh
    if isinstance(mesh, (str, os.PathLike)):
        return read_mesh(mesh)
    raise TypeError(f"mesh must be a jaxmorph.io.Mesh or the path of a mesh file, got {type(mesh).__name__}")


def _marker_names(mesh: Mesh, marker) -> tuple[str, ...]:
    names = (marker,) if isinstance(marker, str) else tuple(marker) if isinstance(marker, Sequence) else None
    if not names or not all(isinstance(n, str) for n in names):
        raise ValueError(f"marker must be a marker name or a non-empty list of names, got {marker!r}")
    for name in names:
        if name not in mesh.markers:
            raise ValueError(f"marker must be one of {sorted(mesh.markers)}, got {name!r}")
    return names


def _wall_nodes(mesh: Mesh, names: tuple[str, ...]) -> np.ndarray:
    nodes = np.unique(np.concatenate([mesh.marker_nodes(n) for n in names]))
    if nodes.size == 0:
        raise ValueError(f"marker {names if len(names) > 1 else names[0]!r} has no nodes")
    return nodes


def _tolerance(mesh: Mesh, tolerance) -> float:
    if tolerance is None:
        diagonal = float(np.linalg.norm(np.ptp(mesh.points, axis=0))) if len(mesh.points) else 0.0
        return 1e-7 * diagonal if diagonal > 0 else 1e-12
    tolerance = float(tolerance)
    if not np.isfinite(tolerance) or tolerance < 0:
        raise ValueError(f"tolerance must be a finite distance >= 0, got {tolerance}")
    return tolerance


def _check_choice(value, choices, what: str) -> str:
    if value not in choices:
        raise ValueError(f"{what} must be one of {list(choices)}, got {value!r}")
    return value


# ---------------------------------------------------------------- wall normals


def wall_normals(mesh, marker) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Unit wall normals pointing out of the flow domain, and node lengths / areas.

    Args:
        mesh: a `Mesh` or the path of a mesh file (`read_mesh` formats); it
            needs its domain cells, which decide the orientation.
        marker: a marker name or a list of names (their elements together).

    Returns:
        ``(indices, normals, areas)``: the marker's node numbers (sorted, as
        `Mesh.marker_nodes`), (n, dim) unit normals pointing *out of* the
        flow domain (into an airfoil / a wing: SU2's direction of a positive
        ``Surface_Sensitivity``), and (n,) node lengths (2-D: half the
        adjacent edge lengths) or areas (3-D: a third of each adjacent
        triangle, the quarter of each adjacent quad cut by its edge midpoints
        and centroid, i.e. a quarter of a planar parallelogram).

    The node normal is the direction of the sum of those pieces' area vectors
    (SU2's median-dual vertex normal).  Each boundary element is oriented by
    the domain cell that contains all its nodes, so the element node order in
    the file does not matter.  A normal sensitivity given as a density per
    unit length / area turns into dF/dx as ``(s * areas)[:, None] * normals``;
    SU2's own ``Surface_Sensitivity`` needs no ``areas`` (module notes).

    Raises:
        ValueError: unknown marker, element types other than lines (2-D) or
            triangles / quads (3-D), a boundary element with no domain cell
            on either side, or a node whose normal vanishes.
    """
    mesh = _as_mesh(mesh)
    names = _marker_names(mesh, marker)
    nodes, total, areas = _vertex_normals(mesh, names)
    return nodes, total / np.linalg.norm(total, axis=1)[:, None], areas


def _vertex_normals(mesh: Mesh, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wall nodes, their median-dual normal vectors N_i (out of the domain) and their piece-area sums.

    |N_i| is SU2's vertex area; the piece-area sum (half the adjacent edges in
    2-D) equals it on a smooth wall and exceeds it where the wall turns.
    """
    nodes = _wall_nodes(mesh, names)
    vectors, elements = _piece_vectors(mesh, names)
    total = np.zeros_like(mesh.points)
    areas = np.zeros(len(mesh.points))
    for conn, pieces in zip(elements, vectors):
        for k in range(conn.shape[1]):
            np.add.at(total, conn[:, k], pieces[:, k])
            np.add.at(areas, conn[:, k], np.linalg.norm(pieces[:, k], axis=1))
    norm = np.linalg.norm(total[nodes], axis=1)
    bad = np.flatnonzero(~(norm > 0))
    if bad.size:
        i = nodes[bad[0]]
        raise ValueError(
            f"marker {names[0] if len(names) == 1 else names!r}: the wall normal at node {i} "
            f"({mesh.points[i]}) vanishes (its elements' normals cancel)"
        )
    return nodes, total[nodes], areas[nodes]


def _piece_vectors(mesh: Mesh, names: tuple[str, ...]):
    """Per boundary element and node, the area vector of the node's piece, oriented out of the domain."""
    dim = mesh.dim
    allowed = {2: ("line",), 3: ("triangle", "quad")}[dim]
    blocks = []
    for name in names:
        for kind, conn in mesh.markers[name].items():
            if kind not in allowed:
                raise ValueError(
                    f"marker {name!r}: wall normals need {' / '.join(allowed)} elements in {dim}-D, "
                    f"got {kind!r}"
                )
            if len(conn):
                blocks.append((name, kind, conn))
    if not blocks:
        raise ValueError(f"marker {names[0] if len(names) == 1 else names!r} has no boundary elements")
    p = mesh.points
    vectors, elements = [], []
    for name, kind, conn in blocks:
        x = p[conn]
        if kind == "line":
            t = x[:, 1] - x[:, 0]
            full = np.column_stack([t[:, 1], -t[:, 0]])
            pieces = np.repeat(0.5 * full[:, None, :], 2, axis=1)
        elif kind == "triangle":
            full = 0.5 * np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
            pieces = np.repeat(full[:, None, :] / 3.0, 3, axis=1)
        else:  # quad: piece k is (x_k, mid(k, k+1), centroid, mid(k-1, k))
            centroid = x.mean(axis=1)
            mid_next = 0.5 * (x + np.roll(x, -1, axis=1))
            mid_prev = 0.5 * (x + np.roll(x, 1, axis=1))
            pieces = 0.5 * np.cross(centroid[:, None, :] - x, mid_prev - mid_next)
            full = pieces.sum(axis=1)
        inside = _adjacent_cell_centroids(mesh, conn, name)
        flip = np.einsum("ij,ij->i", full, inside - x.mean(axis=1)) > 0
        pieces[flip] *= -1.0
        vectors.append(pieces)
        elements.append(conn)
    return vectors, elements


def _adjacent_cell_centroids(mesh: Mesh, faces: np.ndarray, name: str) -> np.ndarray:
    """Centroid of a domain cell containing all nodes of each boundary element."""
    import scipy.sparse as sp

    n_points = len(mesh.points)
    touched = np.zeros(n_points, dtype=bool)
    touched[faces.ravel()] = True
    rows, cols, centroids, offset = [], [], [], 0
    for conn in mesh.cells.values():
        conn = conn[touched[conn].any(axis=1)]
        rows.append(np.repeat(np.arange(offset, offset + len(conn)), conn.shape[1]))
        cols.append(conn.ravel())
        centroids.append(mesh.points[conn].mean(axis=1))
        offset += len(conn)
    if offset == 0:
        raise ValueError(
            f"marker {name!r}: no domain cell touches it, so the wall normals cannot be oriented"
        )
    cells = sp.csr_matrix(
        (np.ones(sum(len(r) for r in rows)), (np.concatenate(rows), np.concatenate(cols))),
        shape=(offset, n_points),
    )
    k = faces.shape[1]
    bound = sp.csr_matrix(
        (np.ones(faces.size), (np.repeat(np.arange(len(faces)), k), faces.ravel())),
        shape=(len(faces), n_points),
    )
    shared = (cells @ bound.T).tocsc()  # (cells, faces): nodes in common
    face_of_entry = np.repeat(np.arange(len(faces)), np.diff(shared.indptr))
    full = shared.data >= k
    faces_found, first = np.unique(face_of_entry[full], return_index=True)
    if len(faces_found) < len(faces):
        missing = np.setdiff1d(np.arange(len(faces)), faces_found)[0]
        raise ValueError(
            f"marker {name!r}: boundary element {missing} (nodes {faces[missing].tolist()}) is not a face "
            "of any domain cell, so its normal cannot be oriented"
        )
    return np.concatenate(centroids)[shared.indices[full][first]]


# ---------------------------------------------------------------- text tables


@dataclasses.dataclass
class _Table:
    path: Path
    names: list[str] | None  # column names from a header line, None if there is none
    lines: list[str]  # the numeric rows
    numbers: np.ndarray  # 1-based file line of each row
    delimiter: str | None


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _split(line: str, delimiter: str | None) -> list[str]:
    tokens = [t.strip() for t in line.split(delimiter)] if delimiter else line.split()
    while tokens and tokens[-1] == "":
        tokens.pop()  # SU2's restart rows end in a comma
    return tokens


def _clean(name: str) -> str:
    return name.strip().strip('"').strip("'").strip()


def _variable_names(text: str) -> list[str]:
    quoted = re.findall(r'"([^"]*)"', text)
    return [q.strip() for q in quoted] if quoted else [t for t in re.split(r"[,\s]+", text) if t]


def _read_table(path: Path) -> _Table:
    """Numeric rows of a CSV / whitespace table, with the column names of its header line (if any)."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with open(path, encoding="utf-8", errors="replace") as f:
        raw = f.read().splitlines()
    names: list[str] | None = None
    zone_rows: int | None = None
    lines: list[str] = []
    numbers: list[int] = []
    delimiter: str | None = None
    for number, line in enumerate(raw, start=1):
        text = line.strip()
        if not text:
            continue
        if not lines:
            head = re.split(r"[,\s]+", text)[0]
            if _is_number(head):
                delimiter = "," if "," in text else None
            else:
                upper = text.upper()
                if upper.startswith("VARIABLES"):
                    names = _variable_names(text.split("=", 1)[-1])
                elif text.startswith('"') and names is not None and '","' not in text.replace(" ", ""):
                    names += _variable_names(text)  # Tecplot VARIABLES continued, one name a line
                elif upper.startswith("ZONE"):
                    found = re.search(r"\b(?:N|NODES|I)\s*=\s*(\d+)", upper)
                    zone_rows = int(found.group(1)) if found else None
                elif upper.startswith(("TITLE", "#", "%")) or ("=" in text and "," not in text):
                    pass  # a title, a comment or a line such as SU2's "SENS_AOA=..."
                elif names is None:
                    names = [_clean(t) for t in (text.split(",") if "," in text else text.split())]
                    while names and not names[-1]:
                        names.pop()
                else:
                    raise ValueError(f"{path}: line {number} is neither a column header nor a row of numbers")
                continue
        if zone_rows is not None and len(lines) == zone_rows:
            break  # a Tecplot zone's node rows end here (element connectivity may follow)
        lines.append(text)
        numbers.append(number)
    if not lines:
        raise ValueError(f"{path}: no rows of numbers found")
    return _Table(path, names, lines, np.asarray(numbers), delimiter)


def _parse_columns(table: _Table, columns: list[int], labels: list[str]) -> np.ndarray:
    """The given columns of every row as float64, with NaN / junk / short rows named by line and column."""
    try:
        data = np.loadtxt(table.lines, delimiter=table.delimiter, usecols=columns, ndmin=2, dtype=np.float64)
    except (ValueError, IndexError):
        data = None
    if data is None or data.shape != (len(table.lines), len(columns)):
        for line, number in zip(table.lines, table.numbers):
            tokens = _split(line, table.delimiter)
            for column, label in zip(columns, labels):
                if column >= len(tokens):
                    raise ValueError(
                        f"{table.path}: line {number} has {len(tokens)} values, too few for column {label!r}"
                    ) from None
                if not _is_number(tokens[column]):
                    raise ValueError(
                        f"{table.path}: line {number}, column {label!r}: {tokens[column]!r} is not a number"
                    ) from None
        raise ValueError(f"{table.path}: the rows could not be read as numbers")
    bad = ~np.isfinite(data)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(
            f"{table.path}: line {table.numbers[row]}, column {labels[col]!r} is {data[row, col]} "
            f"({int(bad.any(axis=1).sum())} rows have non-finite values)"
        )
    return data


def _roles(names: list[str]) -> dict[str, int]:
    """Column index of each SU2 role the header names."""
    lowered = [n.lower().replace("-", "_") for n in names]
    roles = {}
    for role, aliases in _ALIASES.items():
        for alias in aliases:
            if alias in lowered:
                roles[role] = lowered.index(alias)
                break
    return roles


# ---------------------------------------------------------------- matching


def _match_rows(
    path: Path,
    numbers: np.ndarray,
    mesh: Mesh,
    nodes: np.ndarray,
    tolerance: float,
    ids: np.ndarray | None,
    coords: np.ndarray | None,
) -> np.ndarray:
    """Row index for every wall node (by PointID if given, else by nearest node)."""
    n_points = len(mesh.points)
    if ids is not None:
        node_of_row = np.rint(ids).astype(np.int64)
        bad = np.flatnonzero((np.abs(ids - node_of_row) > 0) | (node_of_row < 0) | (node_of_row >= n_points))
        if bad.size:
            raise ValueError(
                f"{path}: line {numbers[bad[0]]}: PointID {ids[bad[0]]:g} is not a node of this mesh "
                f"(0..{n_points - 1})"
            )
    else:
        from scipy.spatial import cKDTree

        k = 2 if n_points > 1 else 1
        distance, nearest = cKDTree(mesh.points).query(coords, k=k)
        distance, nearest = distance.reshape(len(coords), k), nearest.reshape(len(coords), k)
        far = np.flatnonzero(distance[:, 0] > tolerance)
        if far.size:
            r = far[0]
            raise ValueError(
                f"{path}: line {numbers[r]}: the point {coords[r].tolist()} is {distance[r, 0]:.3e} from "
                f"the nearest mesh node {nearest[r, 0]} (tolerance {tolerance:.3e}; {far.size} rows match "
                "no node)"
            )
        node_of_row = nearest[:, 0]
        if k == 2:
            # the nearest node must be clearly the nearest: at most half as far as the next one
            # (near-wall RANS nodes can be 1e-6 chords apart, so no fixed distance would do)
            wall_mask = np.zeros(n_points, dtype=bool)
            wall_mask[nodes] = True
            on_wall = wall_mask[nearest[:, 0]] | wall_mask[nearest[:, 1]]
            twin = np.flatnonzero(on_wall & (distance[:, 1] <= np.maximum(2 * distance[:, 0], 1e-300)))
            if twin.size:
                r = twin[0]
                raise ValueError(
                    f"{path}: line {numbers[r]}: the point {coords[r].tolist()} is about as close to node "
                    f"{nearest[r, 0]} ({distance[r, 0]:.3e}) as to node {nearest[r, 1]} "
                    f"({distance[r, 1]:.3e}); match by PointID"
                )
    row_of_node = np.full(n_points, -1, dtype=np.int64)
    wall = np.zeros(n_points, dtype=bool)
    wall[nodes] = True
    rows = np.flatnonzero(wall[node_of_row])
    order = np.argsort(node_of_row[rows], kind="stable")
    rows = rows[order]
    same = np.flatnonzero(np.diff(node_of_row[rows]) == 0)
    if same.size:
        a, b = rows[same[0]], rows[same[0] + 1]
        how = "PointID" if ids is not None else "nearest node"
        raise ValueError(
            f"{path}: lines {numbers[a]} and {numbers[b]} are both wall node {node_of_row[a]} ({how}); "
            "duplicate rows"
        )
    row_of_node[node_of_row[rows]] = rows
    missing = nodes[row_of_node[nodes] < 0]
    if missing.size:
        shown = ", ".join(f"{i} at {mesh.points[i].tolist()}" for i in missing[:3])
        raise ValueError(
            f"{path}: {missing.size} of the {nodes.size} wall nodes have no row (e.g. node {shown})"
        )
    matched = row_of_node[nodes]
    if ids is not None and coords is not None:
        gap = np.linalg.norm(coords[matched] - mesh.points[nodes], axis=1)
        worst = int(np.argmax(gap))
        if gap[worst] > tolerance:
            r = matched[worst]
            raise ValueError(
                f"{path}: line {numbers[r]}: PointID {nodes[worst]} is at {coords[r].tolist()}, "
                f"{gap[worst]:.3e} from that mesh node (tolerance {tolerance:.3e}); "
                "is this the mesh the file was computed on?"
            )
    return matched


def _vector_2d(path: Path, values: np.ndarray, numbers: np.ndarray, label: str) -> np.ndarray:
    """Drop a z component that must vanish on a 2-D mesh."""
    bad = np.flatnonzero(values[:, 2] != 0)
    if bad.size:
        raise ValueError(
            f"{path}: line {numbers[bad[0]]}: {label} is {values[bad[0], 2]:g} but the mesh is 2-D"
        )
    return values[:, :2]


# ---------------------------------------------------------------- SU2


def read_su2_sensitivity(
    path,
    mesh,
    marker,
    *,
    config=None,
    normal: str | None = None,
    tolerance: float | None = None,
    field: str = "auto",
    match: str = "auto",
    return_convention: bool = False,
):
    r"""Read an SU2 adjoint file as wall-node indices and dF/dx.

    Args:
        path: ``surface_adjoint.csv`` (v7+ or legacy), a restart / solution
            CSV (or an ASCII restart with a named header), or
            ``surface_sensitivity.dat`` (``x y [z] dJ/dx dJ/dy [dJ/dz]``).
        mesh: the `Mesh` the file was computed on, or the path of its mesh
            file (``.su2``, or any `read_mesh` format).
        marker: the wall marker name, or a list of names.
        config: the SU2 ``.cfg`` of the adjoint run (path).  Needed, or
            ``normal``, when the file's dF/dx comes from its normal column:
            SU2 stores that column integrated over each node's dual area or
            as a density depending on the writer (`su2_convention` and the
            module notes of ``_su2_convention.py``).  With a config, the
            file's header decides when it names its writer, else the
            config's SU2 version (``SOLVER=``: 7 and later,
            ``PHYSICAL_PROBLEM=``: 6 and earlier).
        normal: ``"integrated"`` (:math:`dF/dx_i = s_i \hat n_i`) or
            ``"density"`` (:math:`dF/dx_i = s_i |N_i| \hat n_i`, with
            :math:`|N_i|` the vertex's dual length / area): the same choice
            made explicitly; it wins over ``config``.
        tolerance: largest distance between a row's coordinates and its mesh
            node; default 1e-7 times the mesh's bounding-box diagonal.
        field: which columns give dF/dx.  ``"vector"``: ``Sensitivity_x/y/z``
            (or ``dJ/dx ...``, legacy ``x_Sens ...``), taken as dF/dx as is.
            ``"normal"``: ``Surface_Sensitivity`` (legacy ``Sensitivity``)
            :math:`s_i` along the unit wall normal :math:`\hat n_i`
            pointing **out of the flow domain** (into the body), stored as
            ``config`` / ``normal`` say.  ``"auto"``
            (default): the vector columns where they exist and are not all
            zero on the wall, else the normal column (continuous-adjoint
            files carry all-zero ``Sensitivity_x/y``).
        match: ``"point_id"`` (by the ``PointID`` / ``Point`` column; the
            coordinates, if present, are checked against the mesh),
            ``"coordinates"`` (nearest mesh node within ``tolerance``) or
            ``"auto"`` (``PointID`` when the file has it).
        return_convention: also return the `SU2Convention` used for the
            normal column (None when the vector columns were read).

    Returns:
        ``(indices, dFdx)``: the (n,) node numbers of the marker(s), sorted
        as `Mesh.marker_nodes` gives them, and (n, dim) float64 dF/dx with
        :math:`\delta F \approx \sum_i dF/dx_i \cdot \delta x_i`;
        ``(indices, dFdx, convention)`` with ``return_convention=True``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: a missing column (the message lists the file's), a row
            that matches no node or a node that has no row, duplicate rows,
            NaN or non-numeric entries (file, line and column are named),
            ``field="vector"`` on a file whose vector columns are all zero
            while its normal column is not, unknown ``field`` / ``match`` /
            ``normal``, or a normal sensitivity read with neither ``config``
            nor ``normal`` (the message says why the file cannot tell).
    """
    path = _as_path(path, "path")
    _check_choice(field, _FIELDS, "field")
    _check_choice(match, _MATCHES, "match")
    if normal is not None:
        _check_choice(normal, NORMALS, "normal")
    if config is not None:
        read_su2_config(config)  # a missing or empty configuration is named even for a vector file
    mesh = _as_mesh(mesh)
    names = _marker_names(mesh, marker)
    nodes = _wall_nodes(mesh, names)
    tolerance = _tolerance(mesh, tolerance)
    dim = mesh.dim
    table = _read_table(path)
    roles = _roles(table.names) if table.names else {}
    named = table.names is not None and bool({"normal", "vx", "vy", "point_id"} & set(roles))
    if not named:
        found = _read_positional(table, mesh, nodes, tolerance, match, "surface_sensitivity.dat")
        return (*found, None) if return_convention else found

    def need(role_list, why):
        absent = [r for r in role_list if r not in roles]
        if absent:
            raise ValueError(f"{path}: no {_SHOWN[absent[0]]!r} column ({why}); the file has {table.names}")

    coord_roles = ["x", "y", "z"][:dim]
    vec_roles = ["vx", "vy", "vz"][:dim]
    if match == "point_id":
        need(["point_id"], "match='point_id'")
    if match == "coordinates" or "point_id" not in roles:
        need(coord_roles, "rows are matched to nodes by coordinates when there is no PointID")
    if field == "vector":
        need(vec_roles, "field='vector'")
    if field == "normal":
        need(["normal"], "field='normal'")
    has_vector = all(r in roles for r in vec_roles)
    if field == "auto" and not has_vector and "normal" not in roles:
        axes = "/".join("xyz"[:dim])
        legacy = "/".join(a + "_Sens" for a in "xyz"[:dim])
        raise ValueError(
            f"{path}: no sensitivity columns: expected Sensitivity_{axes} or Surface_Sensitivity "
            f"(legacy: {legacy} or Sensitivity); the file has {table.names}"
        )

    wanted = [r for r in ["point_id", *coord_roles, "normal", *vec_roles] if r in roles]
    if dim == 2 and "vz" in roles and has_vector:
        wanted.append("vz")
    data = _parse_columns(table, [roles[r] for r in wanted], [table.names[roles[r]] for r in wanted])
    column = {r: data[:, i] for i, r in enumerate(wanted)}
    by_id = "point_id" in column and match != "coordinates"
    coords = None
    if all(r in column for r in coord_roles):
        coords = np.column_stack([column[r] for r in coord_roles])
    rows = _match_rows(
        path, table.numbers, mesh, nodes, tolerance, column["point_id"] if by_id else None, coords
    )

    vector = np.column_stack([column[r][rows] for r in vec_roles]) if has_vector else None
    if vector is not None and dim == 2 and "vz" in column:
        vector = _vector_2d(path, np.column_stack([vector, column["vz"][rows]]), table.numbers[rows],
                            table.names[roles["vz"]])
    s_normal = column["normal"][rows] if "normal" in column else None
    use_vector = field == "vector" or (
        field == "auto" and vector is not None and (s_normal is None or np.any(vector != 0))
    )
    if use_vector:
        if field == "vector" and s_normal is not None and not np.any(vector) and np.any(s_normal):
            raise ValueError(
                f"{path}: the vector sensitivity columns are all zero on the wall but "
                f"{table.names[roles['normal']]!r} is not (a continuous-adjoint file); use field='normal' "
                "or 'auto'"
            )
        vector = np.ascontiguousarray(vector, dtype=np.float64)
        return (nodes, vector, None) if return_convention else (nodes, vector)
    convention = su2_convention(path, names=table.names, config=config, normal=normal,
                                whole_mesh=len(table.lines) >= len(mesh.points))
    _, vertex, _ = _vertex_normals(mesh, names)  # the same sorted nodes
    length = np.linalg.norm(vertex, axis=1)
    factor = length if convention.normal == "density" else np.ones_like(length)
    dFdx = (s_normal * factor / length)[:, None] * vertex
    return (nodes, dFdx, convention) if return_convention else (nodes, dFdx)


def _read_positional(table: _Table, mesh: Mesh, nodes, tolerance, match, what: str):
    """Rows ``x y [z] g_x g_y [g_z]`` matched by coordinates."""
    dim = mesh.dim
    if match == "point_id":
        raise ValueError(f"{table.path}: match='point_id' but the file has no PointID column")
    width = len(_split(table.lines[0], table.delimiter))
    if width not in (2 * dim, 6):
        expect = "4 (x y dJ/dx dJ/dy) or 6 (with z)" if dim == 2 else "6 (x y z dJ/dx dJ/dy dJ/dz)"
        raise ValueError(
            f"{table.path}: a {what} row of a {dim}-D mesh has {expect} values, line {table.numbers[0]} "
            f"has {width}" + (f"; the header names {table.names}" if table.names else "")
        )
    labels = table.names if table.names and len(table.names) == width else (
        ["x", "y", "dJ/dx", "dJ/dy"] if width == 4 else ["x", "y", "z", "dJ/dx", "dJ/dy", "dJ/dz"]
    )
    data = _parse_columns(table, list(range(width)), labels)
    half = width // 2
    coords, vector = data[:, :dim], data[:, half:]
    rows = _match_rows(table.path, table.numbers, mesh, nodes, tolerance, None, coords)
    vector = vector[rows]
    if vector.shape[1] > dim:
        vector = _vector_2d(table.path, vector, table.numbers[rows], labels[-1])
    return nodes, np.ascontiguousarray(vector)


# ---------------------------------------------------------------- plain arrays


def read_sensitivity(path, mesh, marker, *, tolerance: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read dF/dx from plain arrays, matched to the wall nodes like `read_su2_sensitivity`.

    Args:
        path: ``.npy``: an (n, 2 dim) array, coordinates then dF/dx
            components per row.  ``.npz``: ``dFdx`` (n, dim) with ``indices``
            (n,) mesh node numbers and/or ``points`` (n, dim) coordinates
            (both: the points are checked against the nodes).  Anything else
            is read as text (CSV or whitespace, optional header lines):
            columns ``x y [z]`` and the dim components.  On a 2-D mesh three
            coordinates and components are accepted when z and the z
            component are 0.
        mesh: a `Mesh` or the path of a mesh file.
        marker: a marker name or a list of names.
        tolerance: largest distance from a row to its node (default 1e-7 times
            the mesh's bounding-box diagonal).

    Returns:
        ``(indices, dFdx)`` as `read_su2_sensitivity`: the marker's sorted
        node numbers and the (n, dim) float64 dF/dx there.

    Raises:
        ValueError: wrong shapes or keys (named), NaNs, rows that match no
            node, wall nodes without a row, duplicate rows.
    """
    path = _as_path(path, "path")
    mesh = _as_mesh(mesh)
    names = _marker_names(mesh, marker)
    nodes = _wall_nodes(mesh, names)
    tolerance = _tolerance(mesh, tolerance)
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".npz"):
        return _read_positional(_read_table(path), mesh, nodes, tolerance, "coordinates", "sensitivity")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    dim = mesh.dim
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ValueError(f"{path}: not a readable NumPy {suffix} file ({type(exc).__name__}: {exc})") from exc
    if suffix == ".npy":
        array = np.asarray(loaded, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] not in (2 * dim, 6):
            raise ValueError(
                f"{path}: expected an (n, {2 * dim}) array (coordinates then dF/dx components), "
                f"got shape {array.shape}"
            )
        half = array.shape[1] // 2
        points, values, ids = array[:, :half], array[:, half:], None
    else:
        with loaded:
            keys = set(loaded.files)
            if "dFdx" not in keys or not keys & {"indices", "points"}:
                raise ValueError(
                    f"{path}: an .npz sensitivity needs 'dFdx' and 'indices' and/or 'points', "
                    f"has {sorted(keys)}"
                )
            values = np.asarray(loaded["dFdx"], dtype=np.float64)
            points = np.asarray(loaded["points"], dtype=np.float64) if "points" in keys else None
            ids = np.asarray(loaded["indices"]) if "indices" in keys else None
        if values.ndim != 2 or values.shape[1] not in (dim, 3):
            raise ValueError(f"{path}: 'dFdx' must have shape (n, {dim}), got {values.shape}")
        if points is not None and (points.ndim != 2 or points.shape != (len(values), values.shape[1])):
            raise ValueError(f"{path}: 'points' must have shape {values.shape}, got {points.shape}")
        if ids is not None:
            if ids.shape != (len(values),) or not np.issubdtype(ids.dtype, np.integer):
                raise ValueError(
                    f"{path}: 'indices' must be ({len(values)},) integers, got {ids.dtype} {ids.shape}"
                )
            ids = ids.astype(np.float64)
    numbers = np.arange(1, len(values) + 1)  # "line" = row number (1-based) for arrays
    labels = ["points", "dFdx"]
    for label, block in zip(labels, (points, values)):
        if block is not None and not np.all(np.isfinite(block)):
            row, col = np.argwhere(~np.isfinite(block))[0]
            raise ValueError(f"{path}: row {row + 1} of {label!r} (component {col}) is {block[row, col]}")
    if points is not None and points.shape[1] > dim:
        points = _vector_2d(path, points, numbers, "z")
    rows = _match_rows(path, numbers, mesh, nodes, tolerance, ids, points)
    values = values[rows]
    if values.shape[1] > dim:
        values = _vector_2d(path, values, numbers[rows], "the z component of dFdx")
    return nodes, np.ascontiguousarray(values)


def write_sensitivity(sensitivity, path, *old, indices=None) -> Path:
    """Write dF/dx at points (and node indices) as ``.npz``, ``.npy`` or ``.csv``, atomically.

    Args:
        sensitivity: the ``(points, dFdx)`` pair: (n, dim) node coordinates,
            dim 2 or 3, and the (n, dim) sensitivities there.
        path: ``.npz`` (keys ``points``, ``dFdx`` and, when given,
            ``indices``), ``.npy`` (one (n, 2 dim) array: coordinates then
            components; ``indices`` are not stored) or ``.csv`` (header
            ``x,y[,z],dFdx_x,dFdx_y[,dFdx_z]``, 17 significant digits).
        indices: optional (n,) mesh node numbers (``.npz`` only).

    The order before this one, ``write_sensitivity(path, points, dFdx)``,
    still works for one release (a DeprecationWarning).

    Returns the written path; what it writes, `read_sensitivity` reads back.
    """
    if path_first("write_sensitivity", sensitivity, "(points, dFdx), path"):
        if len(old) != 1:
            raise TypeError(f"write_sensitivity(path, points, dFdx): {2 + len(old)} positional arguments")
        sensitivity, path = (path, old[0]), sensitivity
    elif old:
        raise TypeError(f"write_sensitivity(sensitivity, path): {2 + len(old)} positional arguments "
                        "(indices is a keyword)")
    if not (isinstance(sensitivity, tuple) and len(sensitivity) == 2):
        raise TypeError(f"sensitivity must be a (points, dFdx) pair, got {type(sensitivity).__name__}")
    points, dFdx = sensitivity
    path = _as_path(path, "path")
    points = np.asarray(points, dtype=np.float64)
    dFdx = np.asarray(dFdx, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (n, 2) or (n, 3), got {points.shape}")
    if dFdx.shape != points.shape:
        raise ValueError(f"dFdx must have the shape of points {points.shape}, got {dFdx.shape}")
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".npy", ".csv"):
        raise ValueError(f"{path}: write_sensitivity writes .npz, .npy or .csv, got {path.suffix!r}")
    if indices is not None:
        indices = np.asarray(indices)
        if indices.shape != (len(points),) or not np.issubdtype(indices.dtype, np.integer):
            raise ValueError(
                f"indices must be ({len(points)},) integers, got {indices.dtype} {indices.shape}"
            )
        if suffix != ".npz":
            raise ValueError(f"{path}: indices are stored in .npz files only")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder (writing {path.name})")
    with atomic_output(path, suffix=suffix) as tmp:
        if suffix == ".npz":
            arrays = {"points": points, "dFdx": dFdx}
            if indices is not None:
                arrays["indices"] = indices.astype(np.int64)
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)
        elif suffix == ".npy":
            with open(tmp, "wb") as f:
                np.save(f, np.column_stack([points, dFdx]))
        else:
            axes = "xyz"[: points.shape[1]]
            header = ",".join([*axes, *(f"dFdx_{a}" for a in axes)])
            np.savetxt(tmp, np.column_stack([points, dFdx]), fmt="%.17g", delimiter=",", header=header,
                       comments="")
    return path
