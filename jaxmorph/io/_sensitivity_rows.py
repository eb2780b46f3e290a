"""Rows of a sensitivity file: text tables, their columns by role, and matching rows to wall nodes.

The readers of `_sensitivity.py` (SU2 files and plain arrays) share these;
what the rules are (PointID or nearest node, tolerance, what is refused) is
in that module's docstring.
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np

from ._mesh import Mesh

__all__ = ["ALIASES", "Table", "as_path", "check_choice", "column_roles", "match_rows", "match_tolerance",
           "parse_columns", "read_positional", "read_table", "vector_2d"]

# SU2 column names by role, lower case, "-" read as "_" (first match wins).
ALIASES = {
    "point_id": ("pointid", "point_id", "point", "global_index"),
    "x": ("x", "x_coord", "coordinatex"),
    "y": ("y", "y_coord", "coordinatey"),
    "z": ("z", "z_coord", "coordinatez"),
    "normal": ("surface_sensitivity", "sensitivity"),
    "vx": ("sensitivity_x", "x_sens", "dj/dx"),
    "vy": ("sensitivity_y", "y_sens", "dj/dy"),
    "vz": ("sensitivity_z", "z_sens", "dj/dz"),
}


# ---------------------------------------------------------------- arguments


def as_path(path, what: str) -> Path:
    try:
        return Path(os.fspath(path))
    except TypeError as exc:
        raise TypeError(f"{what} must be a str or os.PathLike, got {type(path).__name__}") from exc

def match_tolerance(mesh: Mesh, tolerance) -> float:
    if tolerance is None:
        diagonal = float(np.linalg.norm(np.ptp(mesh.points, axis=0))) if len(mesh.points) else 0.0
        return 1e-7 * diagonal if diagonal > 0 else 1e-12
    tolerance = float(tolerance)
    if not np.isfinite(tolerance) or tolerance < 0:
        raise ValueError(f"tolerance must be a finite distance >= 0, got {tolerance}")
    return tolerance


def check_choice(value, choices, what: str) -> str:
    if value not in choices:
        raise ValueError(f"{what} must be one of {list(choices)}, got {value!r}")
    return value

# ---------------------------------------------------------------- text tables


@dataclasses.dataclass
class Table:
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


def read_table(path: Path) -> Table:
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
    return Table(path, names, lines, np.asarray(numbers), delimiter)


def parse_columns(table: Table, columns: list[int], labels: list[str]) -> np.ndarray:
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


def column_roles(names: list[str]) -> dict[str, int]:
    """Column index of each SU2 role the header names."""
    lowered = [n.lower().replace("-", "_") for n in names]
    roles = {}
    for role, aliases in ALIASES.items():
        for alias in aliases:
            if alias in lowered:
                roles[role] = lowered.index(alias)
                break
    return roles


# ---------------------------------------------------------------- matching


def match_rows(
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


def vector_2d(path: Path, values: np.ndarray, numbers: np.ndarray, label: str) -> np.ndarray:
    """Drop a z component that must vanish on a 2-D mesh."""
    bad = np.flatnonzero(values[:, 2] != 0)
    if bad.size:
        raise ValueError(
            f"{path}: line {numbers[bad[0]]}: {label} is {values[bad[0], 2]:g} but the mesh is 2-D"
        )
    return values[:, :2]

def read_positional(table: Table, mesh: Mesh, nodes, tolerance, match, what: str):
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
    data = parse_columns(table, list(range(width)), labels)
    half = width // 2
    coords, vector = data[:, :dim], data[:, half:]
    rows = match_rows(table.path, table.numbers, mesh, nodes, tolerance, None, coords)
    vector = vector[rows]
    if vector.shape[1] > dim:
        vector = vector_2d(table.path, vector, table.numbers[rows], labels[-1])
    return nodes, np.ascontiguousarray(vector)

