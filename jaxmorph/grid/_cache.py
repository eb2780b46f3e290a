"""Projection cache: ``.npz`` files keyed by content hashes of the B-Rep and the grid.

A cache holds a format tag, the SHA-256 of the B-Rep (every geometry array
and the static topology) and of the node array, the projection settings and
the projection itself.  Loading checks all of them and refuses, with a
`StaleCacheError` (a ValueError) naming the file and what differs, a cache written for another
model, other nodes, other settings or by something else.  Files are written
to a temporary name in the same folder and renamed (atomic on POSIX).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ..brep import BRep
from ._errors import StaleCacheError

__all__ = ["brep_hash", "cache_exists", "curve_grid_fields", "curves_hash", "grid_fields", "nodes_hash",
           "save_curve_grid", "save_grid"]

FORMAT = "jaxmorph.ProjectedGrid"
CURVE_FORMAT = "jaxmorph.ProjectedCurveGrid"
VERSION = 2  # 2: residuals relative to the grid faces' size, coincident nodes, tolerance None
_ARRAYS = ("pair_node", "pair_face", "pair_u", "pair_v", "pair_distance", "pair_coedge", "pair_t",
           "pair_edge_distance", "residual", "outside")
_SETTINGS = ("tolerance", "joint_tolerance", "joint_support", "adapt_points")
_CURVE_ARRAYS = ("pair_node", "pair_curve", "pair_t", "pair_distance", "residual")
_CURVE_SETTINGS = ("tolerance", "joint_tolerance")


def _feed(h, a) -> None:
    if a is None:
        h.update(b"none")
        return
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    h.update(repr(a.shape).encode())
    h.update(a.tobytes())


def brep_hash(brep: BRep) -> str:
    """SHA-256 of a B-Rep's geometry arrays and static topology (names and colours excluded)."""
    h = hashlib.sha256()
    for face in brep.faces:
        s = face.surface
        h.update(repr((s.knots_u, s.knots_v, s.degree_u, s.degree_v, face.reversed)).encode())
        _feed(h, s.control_points)
        _feed(h, s.weights)
        for loop in face.loops:
            h.update(repr(("loop", loop.outer, len(loop.coedges))).encode())
            for co in loop.coedges:
                pc = co.pcurve
                h.update(repr((co.edge, co.reversed, pc.knots, pc.degree)).encode())
                _feed(h, pc.control_points)
                _feed(h, pc.weights)
    for edge in brep.edges:
        h.update(repr((edge.range, edge.vertices, tuple(edge.coedges), edge.degenerate)).encode())
        if edge.curve is not None:
            h.update(repr((edge.curve.knots, edge.curve.degree)).encode())
            _feed(h, edge.curve.control_points)
            _feed(h, edge.curve.weights)
    _feed(h, brep.vertices)
    h.update(repr((brep.shells, brep.solids, brep.free_faces, brep.unit)).encode())
    return h.hexdigest()


def curves_hash(curves) -> str:
    """SHA-256 of a sequence of curves (control points, weights, knots, degrees)."""
    h = hashlib.sha256()
    for c in curves:
        h.update(repr((c.knots, c.degree)).encode())
        _feed(h, c.control_points)
        _feed(h, c.weights)
    return h.hexdigest()


def nodes_hash(nodes) -> str:
    h = hashlib.sha256()
    _feed(h, nodes)
    return h.hexdigest()


def cache_exists(path) -> bool:
    return Path(path).exists()


def _write(path, meta: dict, arrays: dict) -> Path:
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"cache: the file name must end in .npz, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta)), **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _read(path, fmt: str, names) -> tuple[dict, dict]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: np.array(data[k]) for k in names}
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"cache {path}: not a jaxmorph projection cache ({exc})") from None
    if meta.get("format") != fmt:
        raise ValueError(f"cache {path}: not a {fmt} cache (format {meta.get('format')!r})")
    if meta.get("version") != VERSION:
        raise ValueError(f"cache {path}: format version {meta.get('version')}, this jaxmorph reads "
                         f"{VERSION}; delete the file to project again")
    return meta, arrays


def _check(path, meta: dict, geometry: str, what: str, count_there, count_here, nodes, settings):
    problems = []
    if meta["geometry"] != geometry:
        problems.append(f"it was written for another {what} (sha256 {meta['geometry'][:12]}..., "
                        f"this one {geometry[:12]}..., {count_there} there, {count_here} here)")
    theirs = nodes_hash(nodes)
    if meta["nodes"] != theirs:
        problems.append(f"it was written for other nodes (sha256 {meta['nodes'][:12]}..., these "
                        f"{theirs[:12]}..., {meta.get('n_nodes')} nodes there, {nodes.shape[0]} here)")
    if settings is not None:
        diff = {k: (meta["settings"].get(k), v) for k, v in settings.items()
                if meta["settings"].get(k) != v}
        if diff:
            problems.append("its settings differ: " + ", ".join(
                f"{k} {a!r} there, {b!r} here" for k, (a, b) in diff.items()))
    if problems:
        raise StaleCacheError(f"cache {path} is stale or foreign: " + "; ".join(problems)
                              + ". Delete it (or pass another cache path) to project again.", path, problems)


def save_grid(grid, path) -> Path:
    meta = dict(format=FORMAT, version=VERSION, geometry=brep_hash(grid.brep), nodes=nodes_hash(grid.nodes),
                settings={k: getattr(grid, k) for k in _SETTINGS}, n_nodes=grid.n_nodes,
                n_faces=len(grid.brep.faces))
    return _write(path, meta, {k: getattr(grid, k) for k in _ARRAYS})


def grid_fields(path, brep: BRep, nodes: np.ndarray, settings: dict | None) -> dict:
    """A `ProjectedGrid` cache's arrays and settings (its constructor's keywords), checked against
    the B-Rep, the nodes and (if given) the settings (`StaleCacheError` otherwise)."""
    meta, arrays = _read(path, FORMAT, _ARRAYS)
    _check(path, meta, brep_hash(brep), "B-Rep", f"{meta.get('n_faces')} faces", f"{len(brep.faces)} faces",
           nodes, settings)
    return {**arrays, **meta["settings"]}


def save_curve_grid(grid, path) -> Path:
    meta = dict(format=CURVE_FORMAT, version=VERSION, geometry=curves_hash(grid.curves),
                nodes=nodes_hash(grid.nodes), settings={k: getattr(grid, k) for k in _CURVE_SETTINGS},
                n_nodes=grid.n_nodes, n_curves=len(grid.curves))
    return _write(path, meta, {k: getattr(grid, k) for k in _CURVE_ARRAYS})


def curve_grid_fields(path, curves, nodes: np.ndarray, settings: dict | None) -> dict:
    """A `ProjectedCurveGrid` cache's constructor keywords, checked as in `grid_fields`."""
    meta, arrays = _read(path, CURVE_FORMAT, _CURVE_ARRAYS)
    _check(path, meta, curves_hash(curves), "set of curves", f"{meta.get('n_curves')} curves",
           f"{len(curves)} curves", nodes, settings)
    return {**arrays, **meta["settings"]}
