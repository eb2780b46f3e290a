"""Trimmed domains: p-curve polygons, the point-in-loop test, edge proximity (numpy, set-up only).

A face's trimmed domain is the region of its (u, v) rectangle enclosed by
its loops.  Each coedge's p-curve is sampled densely into a polyline; the
union of all polylines is the domain's boundary polygon, and a parameter
point is inside when a ray towards +u crosses it an odd number of times
(even-odd rule: outer loop and holes need no orientation).  The polygon
lies on a grid of cells, each with a reference point whose side is known;
a point is decided by the few segments of its own cell.

Points *on* the boundary are decided by 3-D distance instead (a polygon
cannot decide them): a node within the joint tolerance of one of the face's
edges belongs to the face whatever the polygon says.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ..brep import BRep, Face
from ..nurbs import NurbsCurve
from ._rows import curve_derivatives_numpy, curve_points_numpy

__all__ = ["Polygon", "edge_proximity", "face_polygon", "inside", "curve_samples"]

_CHUNK = 1 << 13


def _spans(knots: tuple[float, ...], degree: int) -> int:
    k = np.asarray(knots)
    n = k.size - degree - 1
    inner = k[degree:n + 1]
    return max(1, int(np.count_nonzero(np.diff(inner) > 0)))


def curve_samples(curve: NurbsCurve, per_span: int = 4, lo: int = 64, hi: int = 4096) -> np.ndarray:
    """Static sample parameters along a curve: ``per_span * (p + 1)`` per knot span, uniform in each."""
    n = int(np.clip(_spans(curve.knots, curve.degree) * (curve.degree + 1) * per_span, lo, hi))
    t0, t1 = curve.domain
    k = np.asarray(curve.knots)
    p = curve.degree
    breaks = np.unique(k[p:k.size - p])
    breaks = breaks[(breaks >= t0) & (breaks <= t1)]
    per = max(2, int(np.ceil(n / max(1, breaks.size - 1))))
    pieces = [np.linspace(a, b, per, endpoint=False) for a, b in zip(breaks[:-1], breaks[1:])]
    return np.concatenate(pieces + [[t1]])


class Polygon(NamedTuple):
    """A face's boundary polygon in (u, v), on a grid of cells, and its coedge samples.

    ``coedges[c]`` is ``(loop, index)``; ``sample_coedge``, ``sample_t`` and
    ``sample_uv`` describe the dense p-curve samples the segments join.
    """

    segments: np.ndarray  # (K, 2, 2)
    origin: np.ndarray  # (2,) lower corner of the cell grid
    cell: np.ndarray  # (2,) cell size
    shape: tuple[int, int]  # cells along u and v
    table: np.ndarray  # (cells, width) segment indices per cell, -1 padded
    reference: np.ndarray  # (cells, 2) a reference point per cell
    reference_inside: np.ndarray  # (cells,) whether it is inside
    coedges: tuple[tuple[int, int], ...]
    sample_coedge: np.ndarray
    sample_t: np.ndarray
    sample_uv: np.ndarray


def _ray_parity(u: np.ndarray, v: float, segs: np.ndarray) -> np.ndarray:
    """Even-odd rule for points on one line ``v = const``, by rays towards +u."""
    ua, va, ub, vb = segs[:, 0, 0], segs[:, 0, 1], segs[:, 1, 0], segs[:, 1, 1]
    straddle = (va > v) != (vb > v)
    x = ua[straddle] + (v - va[straddle]) * (ub[straddle] - ua[straddle]) / (vb[straddle] - va[straddle])
    x.sort()
    right = x.size - np.searchsorted(x, u, side="right")
    return right % 2 == 1


def face_polygon(face: Face) -> Polygon:
    """Sample every p-curve of the face (or its rectangle when it has no loops)."""
    coedges, seg_list, s_co, s_t, s_uv = [], [], [], [], []
    for li, loop in enumerate(face.loops):
        for ci, co in enumerate(loop.coedges):
            t = curve_samples(co.pcurve)
            uv = curve_points_numpy(co.pcurve, t)
            c = len(coedges)
            coedges.append((li, ci))
            seg_list.append(np.stack([uv[:-1], uv[1:]], axis=1))
            s_co.append(np.full(t.size, c))
            s_t.append(t)
            s_uv.append(uv)
    if not coedges:
        (u0, u1), (v0, v1) = face.surface.domain
        box = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1], [u0, v0]])
        seg_list.append(np.stack([box[:-1], box[1:]], axis=1))
        s_co, s_t, s_uv = [np.zeros(0, int)], [np.zeros(0)], [np.zeros((0, 2))]
    segs = np.concatenate(seg_list)
    segs = segs[np.any(segs[:, 0] != segs[:, 1], axis=1)]
    lo = segs.reshape(-1, 2).min(0)
    hi = segs.reshape(-1, 2).max(0)
    size = np.maximum(hi - lo, 1e-300)
    lo, size = lo - 1e-9 * size, size * (1 + 2e-9)
    g = int(np.clip(4 * np.sqrt(segs.shape[0]), 16, 1024))
    shape = (g, g)
    cell = size / g
    smin = np.minimum(segs[:, 0], segs[:, 1])
    smax = np.maximum(segs[:, 0], segs[:, 1])
    i0 = np.clip(((smin - lo) / cell).astype(int), 0, g - 1)
    i1 = np.clip(((smax - lo) / cell).astype(int), 0, g - 1)
    nu, nv = i1[:, 0] - i0[:, 0] + 1, i1[:, 1] - i0[:, 1] + 1
    counts = nu * nv
    seg_ids = np.repeat(np.arange(segs.shape[0]), counts)
    k = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    cu = np.repeat(i0[:, 0], counts) + k % np.repeat(nu, counts)
    cv = np.repeat(i0[:, 1], counts) + k // np.repeat(nu, counts)
    cells = cu * g + cv
    order = np.argsort(cells, kind="stable")
    cells, seg_ids = cells[order], seg_ids[order]
    per_cell = np.bincount(cells, minlength=g * g)
    width = max(1, int(per_cell.max()))
    table = np.full((g * g, width), -1, dtype=np.int64)
    start = np.cumsum(per_cell) - per_cell
    table[cells, np.arange(cells.size) - start[cells]] = seg_ids
    # reference points off any likely alignment with the samples
    iu, iv = np.meshgrid(np.arange(g), np.arange(g), indexing="ij")
    frac = np.array([0.5 + 0.0123456789, 0.5 - 0.0098765432])
    ref = lo + (np.stack([iu.ravel(), iv.ravel()], axis=1) + frac) * cell
    ref_in = np.zeros(g * g, bool)
    for j in range(g):
        rows = np.arange(g) * g + j
        ref_in[rows] = _ray_parity(ref[rows, 0], float(ref[j, 1]), segs)
    return Polygon(segs, lo, cell, shape, table, ref, ref_in, tuple(coedges),
                   np.concatenate(s_co), np.concatenate(s_t), np.concatenate(s_uv))


def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


def inside(poly: Polygon, uv: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test of ``(M, 2)`` parameter points (boundary points: undecided).

    A point is inside when its cell's reference point is, flipped once for
    every polygon segment that crosses the short segment from the reference
    point to the point (only segments of that cell can).  Points in cells
    that no segment touches take their reference point's side directly.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    g = poly.shape[0]
    ij = np.floor((uv - poly.origin) / poly.cell).astype(np.int64)
    box = np.all((ij >= 0) & (ij < g), axis=1)
    cell = np.clip(ij[:, 0], 0, g - 1) * g + np.clip(ij[:, 1], 0, g - 1)
    out = box & poly.reference_inside[cell]
    counts = np.count_nonzero(poly.table >= 0, axis=1)
    busy = np.flatnonzero(box & (counts[cell] > 0))
    busy = busy[np.argsort(counts[cell[busy]], kind="stable")]
    segs = poly.segments
    s = 0
    while s < busy.size:
        width = int(counts[cell[busy[min(busy.size, s + _CHUNK) - 1]]])
        step = max(256, min(_CHUNK, (1 << 22) // max(1, width)))
        pts = busy[s:s + step]
        s += step
        c_id = cell[pts]
        width = int(counts[c_id].max())
        ids = poly.table[c_id, :width]
        valid = ids >= 0
        sg = segs[np.where(valid, ids, 0)]
        ax, ay, bx, by = sg[..., 0, 0], sg[..., 0, 1], sg[..., 1, 0], sg[..., 1, 1]
        c = poly.reference[c_id]
        cx, cy = c[:, 0, None], c[:, 1, None]
        px, py = uv[pts, 0, None], uv[pts, 1, None]
        o1 = _orient(ax, ay, bx, by, cx, cy) > 0
        o2 = _orient(ax, ay, bx, by, px, py) > 0
        o3 = _orient(cx, cy, px, py, ax, ay) > 0
        o4 = _orient(cx, cy, px, py, bx, by) > 0
        cross = valid & (o1 != o2) & (o3 != o4)
        flips = np.count_nonzero(cross, axis=1) % 2 == 1
        out[pts] = poly.reference_inside[c_id] != flips
    return out


def _edge_newton(curve: NurbsCurve, x: np.ndarray, t: np.ndarray, iterations: int = 12):
    """Foot of points ``x`` on a 3-D curve from starts ``t`` (Newton, bounded)."""
    t0, t1 = curve.domain
    for _ in range(iterations):
        c, d1, d2 = curve_derivatives_numpy(curve, t)
        r = c - x
        g = np.sum(r * d1, axis=1)
        h = np.sum(d1 * d1, axis=1) + np.sum(r * d2, axis=1)
        gn = np.sum(d1 * d1, axis=1)
        h = np.where(h > 0, h, gn)
        step = np.where(h > 0, -g / np.where(h > 0, h, 1.0), 0.0)
        t = np.clip(t + step, t0, t1)
    c = curve_points_numpy(curve, t)
    return t, np.linalg.norm(c - x, axis=1)


class EdgeHits(NamedTuple):
    """Nodes near edges: ``node[k]`` is ``distance[k]`` from edge ``edge[k]`` at parameter ``t[k]``."""

    node: np.ndarray
    edge: np.ndarray
    t: np.ndarray
    distance: np.ndarray


def edge_proximity(brep: BRep, nodes: np.ndarray, band: float) -> EdgeHits:
    """Every (node, edge) pair closer than ``band`` (3-D), with the edge parameter of the foot.

    Degenerate edges count by the distance to their vertex (t is then the
    middle of the edge's range; callers pick the p-curve parameter).
    """
    out_n, out_e, out_t, out_d = [], [], [], []
    for e, edge in enumerate(brep.edges):
        if edge.degenerate or edge.curve is None:
            vtx = np.asarray(brep.vertices)[edge.vertices[0]]
            d = np.linalg.norm(nodes - vtx, axis=1)
            sel = np.flatnonzero(d <= band)
            out_n.append(sel)
            out_e.append(np.full(sel.size, e))
            out_t.append(np.full(sel.size, 0.5 * (edge.range[0] + edge.range[1])))
            out_d.append(d[sel])
            continue
        curve = edge.curve
        t = curve_samples(curve)
        pts = curve_points_numpy(curve, t)
        spacing = float(np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1))) if t.size > 1 else 0.0
        r = spacing + band
        lo, hi = pts.min(0) - r, pts.max(0) + r
        cand = np.flatnonzero(np.all((nodes >= lo) & (nodes <= hi), axis=1))
        if cand.size == 0:
            continue
        dist, idx = cKDTree(pts).query(nodes[cand], distance_upper_bound=r)
        ok = np.isfinite(dist)
        cand, idx = cand[ok], idx[ok]
        if cand.size == 0:
            continue
        tt, d = _edge_newton(curve, nodes[cand], t[idx])
        keep = d <= band
        out_n.append(cand[keep])
        out_e.append(np.full(int(keep.sum()), e))
        out_t.append(tt[keep])
        out_d.append(d[keep])
    if not out_n:
        z = np.zeros(0)
        return EdgeHits(z.astype(int), z.astype(int), z, z)
    return EdgeHits(np.concatenate(out_n).astype(np.int64), np.concatenate(out_e).astype(np.int64),
                    np.concatenate(out_t), np.concatenate(out_d))
