"""Coincident nodes and the size of a grid's faces (numpy, set-up only).

Surface grids from multi-block meshers store a block-interface node once
per block, periodic seams twice and nodes on face edges once per face: the
same point several times.  `coincident_groups` finds them (nodes closer
than ``eps``, grouped transitively), so that the projection gives every
member of a group the (face, u, v) pairs of one representative (the
group's lowest node number) and the members move identically after a
morph; the interpolation operators then see each position once (a
repeated centre makes an RBF interpolation matrix singular).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..brep import BRep

__all__ = ["COINCIDENT", "coincident_groups", "faces_size"]

#: Nodes closer than this (relative to the size of the grid's faces) coincide.
COINCIDENT = 1e-10


def coincident_groups(points: np.ndarray, eps: float) -> np.ndarray:
    """Per point, the representative of its group (the group's lowest index; itself when alone)."""
    points = np.asarray(points, dtype=np.float64)
    n = points.shape[0]
    rep = np.arange(n)
    if n < 2:
        return rep
    pairs = cKDTree(points).query_pairs(max(float(eps), 0.0), output_type="ndarray")
    if pairs.size == 0:
        return rep
    graph = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, n)
    np.minimum.at(first, label, np.arange(n))
    return first[label]


def faces_size(brep: BRep, faces) -> float:
    """Diagonal of the bounding box of the control points of the given faces (a length)."""
    faces = sorted({int(f) for f in np.atleast_1d(np.asarray(faces, dtype=np.int64))})
    if not faces:
        return float(brep.diagonal)
    pts = np.concatenate([np.asarray(brep.faces[f].surface.control_points).reshape(-1, 3) for f in faces])
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))
