"""Wall normals of a mesh marker (out of the flow domain) and the nodes' lengths / areas.

`read_su2_sensitivity` turns SU2's normal sensitivities into vectors with
them; `wall_normals` gives them to users (e.g. to weight wall norms).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from ._mesh import Mesh, read_mesh

__all__ = ["as_mesh", "marker_names", "vertex_normals", "wall_nodes", "wall_normals"]


# ---------------------------------------------------------------- arguments


def as_mesh(mesh) -> Mesh:
    if isinstance(mesh, Mesh):
        return mesh
    if isinstance(mesh, (str, os.PathLike)):
        return read_mesh(mesh)
    raise TypeError(f"mesh must be a jaxmorph.io.Mesh or the path of a mesh file, got {type(mesh).__name__}")


def marker_names(mesh: Mesh, marker) -> tuple[str, ...]:
    names = (marker,) if isinstance(marker, str) else tuple(marker) if isinstance(marker, Sequence) else None
    if not names or not all(isinstance(n, str) for n in names):
        raise ValueError(f"marker must be a marker name or a non-empty list of names, got {marker!r}")
    for name in names:
        if name not in mesh.markers:
            raise ValueError(f"marker must be one of {sorted(mesh.markers)}, got {name!r}")
    return names


def wall_nodes(mesh: Mesh, names: tuple[str, ...]) -> np.ndarray:
    nodes = np.unique(np.concatenate([mesh.marker_nodes(n) for n in names]))
    if nodes.size == 0:
        raise ValueError(f"marker {names if len(names) > 1 else names[0]!r} has no nodes")
    return nodes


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
    mesh = as_mesh(mesh)
    names = marker_names(mesh, marker)
    nodes, total, areas = vertex_normals(mesh, names)
    return nodes, total / np.linalg.norm(total, axis=1)[:, None], areas


def vertex_normals(mesh: Mesh, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wall nodes, their median-dual normal vectors N_i (out of the domain) and their piece-area sums.

    |N_i| is SU2's vertex area; the piece-area sum (half the adjacent edges in
    2-D) equals it on a smooth wall and exceeds it where the wall turns.
    """
    nodes = wall_nodes(mesh, names)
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

