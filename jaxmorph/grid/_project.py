"""`project_surface_grid`: every CFD surface-grid node to (face, u, v) on a B-Rep (the paper, eq. 8).

Steps (numpy/scipy set-up around one JAX kernel):

1. Each face is sampled on a parameter grid (spaced about evenly in 3-D)
   and its p-curves into dense polylines (`_trim`).  The grid samples
   inside the trimmed domain and the p-curve samples are points of the
   face, so the distance ``d0`` of a node to the nearest of them bounds its
   distance to the B-Rep from above.
2. A face is a candidate for a node when the node's nearest sample of that
   face (KD-tree) is within ``d0 + band + h_f`` (``h_f``: the largest sample
   cell of the face plus the p-curve sample spacing: every point of the
   trimmed face is that close to a sample), so no face that could hold the
   foot is missed.
3. Batched Gauss-Newton with an active set on every (node, face)
   candidate (`_newton`), from the nearest sample of the face; a foot on the
   domain boundary that is not on the surface is tried again from other
   near samples.
4. The foot must lie in the face's trimmed domain: inside the p-curve
   polygon (even-odd), or the node within ``band`` of one of the face's
   edges (nodes on edges and at corners).
5. A node's faces: the nearest accepted foot, plus every other accepted foot
   within ``band`` more whose node sits on one of that face's edges (a
   joint node: it gets all its faces).

Coincident nodes are found first (`_coincident`); only the lowest-numbered
node of each group is projected and the others get its pairs.  Distances
are relative to the size of the faces the nodes lie on; the accepted
residual follows the CAD's tolerances (`ProjectedGrid.limit`), and
`_report` warns once for nodes up to 10x it and raises beyond.
"""

from __future__ import annotations

import sys
import time
import warnings

import numpy as np
from scipy.spatial import cKDTree

from ..brep import BRep
from ._cache import cache_exists, grid_fields, save_grid
from ._coincident import COINCIDENT, coincident_groups, faces_size
from ._errors import ProjectionError, ProjectionWarning
from ._newton import face_geometries, invert_points
from ._projected import ProjectedGrid
from ._rows import curve_points_numpy, surface_points_numpy
from ._trim import edge_proximity, face_polygon, inside

__all__ = ["ProjectionError", "ProjectionWarning", "project_surface_grid"]

#: Extra starts (the next nearest samples) for feet that did not land on the surface.
_RESTARTS = 3


#: Default `joint_tolerance`: a node this close to an edge (relative to the grid's size) is on it.
_JOINT_BAND = 1e-5


def _face_samples(surface, target: int = 8192, cap: int = 1024):
    """Parameter grid and its points: about ``target`` points spaced evenly in 3-D.

    The counts follow the lengths of the iso-parametric lines (measured on
    a coarse grid), so samples are about as far apart along u as along v.
    A direction with up to 128 knot spans gets at least two samples per
    span (a thin trailing edge then has samples on both sides near its
    end); one with more (a dense control net) gets them spaced by arc
    length along its longest iso-line instead, so the number of samples,
    and the cost of the search, does not grow with the control net.
    """

    def breaks(knots, degree):
        k = np.asarray(knots)
        n = k.size - degree - 1
        return np.unique(k[degree:n + 1])

    def per_span(br, count):
        per = max(2, int(np.ceil(count / (br.size - 1))))
        pieces = [np.linspace(a, b, per, endpoint=False) for a, b in zip(br[:-1], br[1:])]
        return np.concatenate(pieces + [[br[-1]]])

    def coarse(br):
        if br.size - 1 <= 32:
            return per_span(br, 2 * (br.size - 1) + 8)
        return np.linspace(br[0], br[-1], 129)

    bu, bv = breaks(surface.knots_u, surface.degree_u), breaks(surface.knots_v, surface.degree_v)
    cu, cv = coarse(bu), coarse(bv)
    uu, vv = np.meshgrid(cu, cv, indexing="ij")
    grid = surface_points_numpy(surface, uu.ravel(), vv.ravel()).reshape(cu.size, cv.size, 3)
    steps_u = np.linalg.norm(np.diff(grid, axis=0), axis=-1)  # (cu - 1, cv)
    steps_v = np.linalg.norm(np.diff(grid, axis=1), axis=-1)  # (cu, cv - 1)
    length_u = float(steps_u.sum(0).max())
    length_v = float(steps_v.sum(1).max())
    h = np.sqrt(max(length_u * length_v, 1e-300) / target)

    def axis(br, c, length, steps):
        count = int(np.clip(np.ceil(length / h), 8, cap))
        if 2 * (br.size - 1) <= max(count, 256):
            return per_span(br, max(count, 2 * (br.size - 1)))
        # many spans: equal arc length along the iso-line of largest length (at least a
        # quarter of the count uniform in the parameter, for flat stretches)
        cum = np.concatenate([[0.0], np.cumsum(steps)])
        if not cum[-1] > 0:
            return np.linspace(br[0], br[-1], count)
        s = np.linspace(0.0, cum[-1], count)
        return np.unique(np.concatenate([np.interp(s, cum, c), np.linspace(br[0], br[-1], count // 4)]))

    us = axis(bu, cu, length_u, steps_u[:, int(np.argmax(steps_u.sum(0)))])
    vs = axis(bv, cv, length_v, steps_v[int(np.argmax(steps_v.sum(1))), :])
    uu, vv = np.meshgrid(us, vs, indexing="ij")
    pts = surface_points_numpy(surface, uu.ravel(), vv.ravel()).reshape(us.size, vs.size, 3)
    # the largest cell diagonal bounds how far a surface point is from its nearest sample
    d1 = np.linalg.norm(pts[1:, 1:] - pts[:-1, :-1], axis=-1)
    d2 = np.linalg.norm(pts[1:, :-1] - pts[:-1, 1:], axis=-1)
    diam = float(max(d1.max(), d2.max()))
    return uu.ravel(), vv.ravel(), pts.reshape(-1, 3), diam


def _restart(surface, geom, x, reach, uu, vv, pts, sel, u, v, d, ok, max_iterations, k: int = 24):
    """Try feet again from other near samples, far in (u, v) from the foot found; keep the best.

    Only samples within ``reach`` are tried: a foot that matters (within
    the node's distance bound) has a sample that near.  All restarts of a
    face run as one batch.
    """
    dist, near = cKDTree(pts).query(x, k=min(k, pts.shape[0]))
    (u0, u1), (v0, v1) = surface.domain
    du = (uu[near] - u[sel, None]) / (u1 - u0)
    dv = (vv[near] - v[sel, None]) / (v1 - v0)
    far = (np.hypot(du, dv) > 0.05) & (dist <= reach[:, None])
    rank = np.cumsum(far, axis=1)
    rows_all, starts = [], []
    for r in range(_RESTARTS):
        # the r-th nearest sample (within reach) that is far in (u, v) from the foot found
        mine = far & (rank == r + 1)
        rows = np.flatnonzero(np.any(mine, axis=1))
        rows_all.append(rows)
        starts.append(near[rows, np.argmax(mine[rows], axis=1)])
    rows = np.concatenate(rows_all)
    if rows.size == 0:
        return
    j = np.concatenate(starts)
    u2, v2, d2, ok2 = invert_points(geom, x[rows], uu[j], vv[j], max_iterations)
    for i in np.argsort(d2)[::-1]:  # the best last wins
        t = sel[rows[i]]
        if d2[i] < d[t]:
            u[t], v[t], d[t], ok[t] = u2[i], v2[i], d2[i], ok2[i]


def _finish_with_newton(geoms, nodes, pair_node, pair_face, pair_u, pair_v, pair_d, ok, band,
                        max_iterations):
    """Newton for the feet that matter where Gauss-Newton is slow or its stopping rule loose.

    Gauss-Newton converges slowly far from a curved face, and it stops when
    the residual is normal to the surface within 1e-8 (a foot error of about
    1e-8 of the distance).  Feet off the surface by more than ``band`` that
    are within ``band`` of their node's nearest candidate (its possible
    faces) are finished by Newton's method; on a grid made from the model
    there are few or none, and the Newton kernel is then never compiled.
    """
    nearest = np.full(nodes.shape[0], np.inf)
    np.minimum.at(nearest, pair_node, pair_d)
    slow = (~ok | (pair_d > band)) & (pair_d <= nearest[pair_node] + band)
    for f in np.unique(pair_face[slow]):
        sel = np.flatnonzero(slow & (pair_face == f))
        u, v, d, _ = invert_points(geoms[f], nodes[pair_node[sel]], pair_u[sel], pair_v[sel],
                                   max_iterations, angle=1e-14, newton=True)
        pair_u[sel], pair_v[sel], pair_d[sel] = u, v, d


def _box_distance(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.maximum(0.0, np.maximum(lo - x, x - hi)), axis=1)


class _Progress:
    """Prints a one-line progress display on stderr (or calls the user's callback)."""

    def __init__(self, total: int, enabled, label: str):
        self.total, self.done, self.label = total, 0, label
        self.callback = enabled if callable(enabled) else None
        if enabled is None:
            enabled = total >= 50_000 and sys.stderr.isatty()
        self.enabled = bool(enabled)
        self.t0 = time.perf_counter()

    def __call__(self, n: int, stage: str = ""):
        self.done += n
        if self.callback is not None:
            self.callback(self.done, self.total, stage)
        elif self.enabled:
            frac = self.done / max(1, self.total)
            bar = "#" * int(30 * frac)
            sys.stderr.write(f"\r{self.label}: [{bar:<30}] {100 * frac:5.1f}% {stage:<24}"
                             f"{time.perf_counter() - self.t0:6.1f} s")
            sys.stderr.flush()

    def close(self):
        if self.enabled and self.callback is None:
            sys.stderr.write("\n")
            sys.stderr.flush()


def project_surface_grid(
    brep: BRep,
    nodes,
    *,
    tolerance: float | None = None,
    joint_tolerance: float | None = None,
    on_error: str = "raise",
    cache=None,
    progress=None,
    max_steps: int = 30,
    joint_support: float = 3.0,
    adapt_points: int = 200,
    max_iterations: int | None = None,
) -> ProjectedGrid:
    r"""Project surface-grid nodes onto a B-Rep: per node its face(s) and parameters (u, v).

    Solves $\min_{(u, v) \in \Omega_f} |S_f(u, v) - s|$ for every node ``s``
    over its candidate faces ``f`` (the paper's eq. 8), with $\Omega_f$ the
    face's trimmed domain; nodes on edges and at corners get all their faces.

    Distances are relative to the *size of the grid's faces*
    (`ProjectedGrid.size`: the diagonal of the bounding box of the faces
    the nodes lie on), not to the whole model, whose farfield may be
    hundreds of chords.

    Args:
        brep: the reference model.
        nodes: ``(N, 3)`` node coordinates, in the grid's order (kept).
        tolerance: largest residual (distance to the B-Rep relative to the
            size) accepted silently.  None (default): the CAD's own
            tolerance of the node's face (`BRep.face_tolerances`: the
            largest of the face's and its edges' tolerances, as read from
            the STEP / IGES file), with a floor of 1e-9.  Nodes between the
            tolerance and 10 times it are accepted with one warning that
            gives their count and largest residual; nodes beyond are
            errors (see ``on_error``).
        joint_tolerance: how close to an edge (relative to the size) a node
            lies on it and gets the faces of that edge.  None (default):
            1e-5.  When given, it is also the accepted residual of such
            joint nodes (the behaviour before the CAD tolerances).
        on_error: ``"raise"`` (a `ProjectionError`, a ValueError, naming the
            nodes beyond 10 times the tolerance, their residuals and the
            ``tolerance`` that would accept them) or ``"warn"`` (a warning;
            the result is returned with the residuals showing which nodes).
        cache: optional path of a ``.npz`` file: when it exists it is loaded
            (refused with a ValueError if it was written for another B-Rep,
            other nodes or other settings), otherwise the projection is
            computed and saved there (atomically).
        progress: None (a progress line on stderr for 50,000 nodes or more
            when stderr is a terminal), True / False, or a callable
            ``progress(done, total, stage)``.
        max_steps: Newton iterations per node (converged nodes stop early;
            the batch stops when all have).  ``max_iterations``, its old
            name, still works for one release (a DeprecationWarning).
        joint_support, adapt_points: settings of the update (see
            `ProjectedGrid`): the Wendland-C0 support at joints in units of
            the local node spacing, and the number of training points per
            face of the parametric adaptation.

    Coincident nodes (closer than 1e-10 of the size: block interfaces,
    periodic seams, nodes stored once per face) are projected once: every
    member of a group gets the pairs of the group's lowest-numbered node, so
    they move identically after a morph (`ProjectedGrid.coincident_groups`).

    Returns:
        A `ProjectedGrid`.
    """
    if max_iterations is not None:
        warnings.warn("project_surface_grid: max_iterations is now called max_steps (the one name for "
                      "iteration limits in jaxmorph); the old name stops working in the next release",
                      DeprecationWarning, stacklevel=2)
        max_steps = max_iterations
    nodes = np.asarray(nodes, dtype=np.float64)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or nodes.shape[0] < 1:
        raise ValueError(f"nodes must have shape (N, 3), got {nodes.shape}")
    if not np.all(np.isfinite(nodes)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(nodes), axis=1))[0])
        raise ValueError(f"nodes must be finite; node {bad} is {nodes[bad].tolist()}")
    if on_error not in ("raise", "warn"):
        raise ValueError(f"on_error must be 'raise' or 'warn', got {on_error!r}")
    for name, value in (("tolerance", tolerance), ("joint_tolerance", joint_tolerance),
                        ("joint_support", joint_support)):
        if value is not None and not float(value) > 0:
            raise ValueError(f"{name} must be positive, got {value!r}")
    settings = dict(tolerance=None if tolerance is None else float(tolerance),
                    joint_tolerance=None if joint_tolerance is None else float(joint_tolerance),
                    joint_support=float(joint_support), adapt_points=int(adapt_points))
    if cache is not None:
        if cache_exists(cache):
            grid = ProjectedGrid(brep, nodes, **grid_fields(cache, brep, nodes, settings))
            _report(grid, on_error)
            return grid

    grid = _project(brep, nodes, settings, max_steps, progress)
    if cache is not None:
        save_grid(grid, cache)
    _report(grid, on_error)
    return grid


def _project(brep: BRep, nodes: np.ndarray, settings: dict, max_iterations: int, progress) -> ProjectedGrid:
    n_all = nodes.shape[0]
    n_faces = len(brep.faces)
    bar = _Progress(n_all * 2, progress, "projecting surface grid")

    # 1. samples: face grids, p-curve polygons, valid B-Rep points
    samples, polygons, valid, owner = [], [], [], []
    for f, face in enumerate(brep.faces):
        uu, vv, pts, diam = _face_samples(face.surface)
        poly = face_polygon(face)
        if face.loops:
            # grid samples inside the trimmed domain and the p-curve samples: points of the face
            inner = inside(poly, np.stack([uu, vv], axis=1))
            buv = poly.sample_uv
            bxyz = surface_points_numpy(face.surface, buv[:, 0], buv[:, 1])
            same = poly.sample_coedge[1:] == poly.sample_coedge[:-1]
            steps = np.linalg.norm(np.diff(bxyz, axis=0), axis=1)[same]
            gap = float(np.max(steps, initial=0.0))
            uu = np.concatenate([uu[inner], buv[:, 0]])
            vv = np.concatenate([vv[inner], buv[:, 1]])
            pts = np.concatenate([pts[inner], bxyz])
            diam += gap
        samples.append((uu, vv, pts, diam))
        polygons.append(poly)
        valid.append(pts)
        owner.append(np.full(pts.shape[0], f))
    d0_all, nearest_sample = cKDTree(np.concatenate(valid)).query(nodes)
    # the size of the faces the grid lies on (the faces of the nodes' nearest samples)
    size = faces_size(brep, np.unique(np.concatenate(owner)[nearest_sample]))
    # coincident nodes: one representative each (the lowest node number) is projected
    rep = coincident_groups(nodes, COINCIDENT * size)
    reps = np.flatnonzero(rep == np.arange(n_all))
    x = nodes[reps]
    d0 = d0_all[reps]
    n = reps.size
    joint_tolerance = settings["joint_tolerance"]
    band = (_JOINT_BAND if joint_tolerance is None else joint_tolerance) * size
    geoms = face_geometries([face.surface for face in brep.faces])

    # 2-3. candidates and Newton, face by face
    pair_node, pair_face, pair_u, pair_v, pair_d, pair_ok = [], [], [], [], [], []
    for f, (uu, vv, pts, diam) in enumerate(samples):
        reach = d0 + band + diam
        cand = np.flatnonzero(_box_distance(x, pts.min(0), pts.max(0)) <= reach)
        if cand.size == 0:
            continue
        dist, idx = cKDTree(pts).query(x[cand], distance_upper_bound=float(reach[cand].max()))
        ok = dist <= reach[cand]
        cand, idx = cand[ok], idx[ok]
        if cand.size == 0:
            continue
        surface = brep.faces[f].surface
        u, v, d, ok = invert_points(geoms[f], x[cand], uu[idx], vv[idx], max_iterations,
                                    progress=lambda k, f=f: bar(0, f"face {f}"))
        # feet off the surface on the domain's boundary may be local minima (e.g. the wrong
        # side of a thin trailing edge): try again from other near samples and keep the best
        (u0, u1), (v0, v1) = surface.domain
        again = np.flatnonzero((d > band) & ((u <= u0) | (u >= u1) | (v <= v0) | (v >= v1)))
        if again.size:
            _restart(surface, geoms[f], x[cand[again]], reach[cand[again]], uu, vv, pts, again, u, v, d,
                     ok, max_iterations)
        pair_ok.append(ok)
        pair_node.append(cand)
        pair_face.append(np.full(cand.size, f))
        pair_u.append(u)
        pair_v.append(v)
        pair_d.append(d)
    # a node's nearest feet still off the surface may be interior local minima (a node near a
    # thin trailing edge whose nearest sample is on the other side): try other starts too
    if pair_node:
        best = np.full(n, np.inf)
        for cand, d in zip(pair_node, pair_d):
            np.minimum.at(best, cand, d)
        for k, (cand, f) in enumerate(zip(pair_node, (int(a[0]) for a in pair_face))):
            u, v, d, ok = pair_u[k], pair_v[k], pair_d[k], pair_ok[k]
            again = np.flatnonzero((d > band) & (d <= best[cand] + band))
            if again.size:
                uu, vv, pts, diam = samples[f]
                reach = d0[cand[again]] + band + diam
                _restart(brep.faces[f].surface, geoms[f], x[cand[again]], reach, uu, vv, pts, again, u, v, d,
                         ok, max_iterations)
    bar(n_all, "feet found")
    pair_node = np.concatenate(pair_node)
    pair_face = np.concatenate(pair_face)
    pair_u = np.concatenate(pair_u)
    pair_v = np.concatenate(pair_v)
    pair_d = np.concatenate(pair_d)
    _finish_with_newton(geoms, x, pair_node, pair_face, pair_u, pair_v, pair_d,
                        np.concatenate(pair_ok), band, max_iterations)

    # 4. trimmed domains: polygon test, or the node on one of the face's edges
    in_poly = np.zeros(pair_node.size, bool)
    for f in range(n_faces):
        sel = np.flatnonzero(pair_face == f)
        if sel.size:
            if brep.faces[f].loops:
                in_poly[sel] = inside(polygons[f], np.stack([pair_u[sel], pair_v[sel]], axis=1))
            else:
                in_poly[sel] = True
    hits = edge_proximity(brep, x, band)
    coedge, t_on, d_edge = _boundary_of_pairs(brep, polygons, hits, pair_node, pair_face, pair_u,
                                              pair_v, n)
    on_edge = coedge >= 0
    accepted = in_poly | on_edge

    # 5. the node's faces
    key = np.where(accepted, pair_d, np.inf)
    best_d = np.full(n, np.inf)
    np.minimum.at(best_d, pair_node, key)
    is_best = accepted & (key == best_d[pair_node])
    # one best pair per node (ties: the first)
    first = np.full(n, -1)
    order = np.flatnonzero(is_best)
    first[pair_node[order[::-1]]] = order[::-1]
    keep = np.zeros(pair_node.size, bool)
    keep[first[first >= 0]] = True
    joint = accepted & on_edge & (pair_d <= best_d[pair_node] + band)
    # a joint needs its best face to be on the edge too
    best_on_edge = np.zeros(n, bool)
    best_on_edge[pair_node[keep]] = on_edge[keep]
    keep |= joint & best_on_edge[pair_node]
    failed_nodes = np.flatnonzero(first < 0)
    if failed_nodes.size:
        # no foot in any trimmed domain: keep the nearest untrimmed one, flagged by its residual
        any_d = np.full(n, np.inf)
        np.minimum.at(any_d, pair_node, pair_d)
        nearest = np.full(n, -1)
        cand = np.flatnonzero(pair_d == any_d[pair_node])
        nearest[pair_node[cand[::-1]]] = cand[::-1]
        keep[nearest[failed_nodes]] = True
        best_d[failed_nodes] = any_d[failed_nodes]
    missing = np.setdiff1d(np.arange(n), pair_node)
    if missing.size:  # cannot happen with the bound above; guard anyway
        raise RuntimeError(f"project_surface_grid: nodes without a candidate face: {reps[missing[:10]]}")
    sel = np.flatnonzero(keep)
    # every member of a coincident group gets its representative's pairs
    slot = np.searchsorted(reps, rep)  # representative's position among the projected nodes
    counts = np.bincount(pair_node[sel], minlength=n)
    start = np.concatenate([[0], np.cumsum(counts)])
    by_node = sel[np.argsort(pair_node[sel], kind="stable")]
    members = np.repeat(np.arange(n_all), counts[slot])
    within = np.arange(members.size) - np.repeat(np.cumsum(counts[slot]) - counts[slot], counts[slot])
    src_pair = by_node[start[slot][members] + within]
    order = np.lexsort((members, pair_face[src_pair]))
    members, src_pair = members[order], src_pair[order]
    bar(n_all, "done")
    bar.close()
    residual_rep = best_d / size
    outside_rep = np.zeros(n, bool)
    outside_rep[failed_nodes] = True
    return ProjectedGrid(
        brep, nodes,
        pair_node=members, pair_face=pair_face[src_pair], pair_u=pair_u[src_pair], pair_v=pair_v[src_pair],
        pair_distance=pair_d[src_pair], pair_coedge=coedge[src_pair], pair_t=t_on[src_pair],
        pair_edge_distance=d_edge[src_pair], residual=residual_rep[slot], outside=outside_rep[slot],
        **settings,
    )


def _boundary_of_pairs(brep, polygons, hits, pair_node, pair_face, pair_u, pair_v, n):
    """For every pair: the face's coedge the node lies on (-1: none), its parameter and distance."""
    m = pair_node.size
    coedge = np.full(m, -1, dtype=np.int64)
    t_on = np.zeros(m)
    d_edge = np.full(m, np.inf)
    if hits.node.size == 0:
        return coedge, t_on, d_edge
    n_faces = len(brep.faces)
    # expand each hit over the coedges that use its edge
    h_idx, h_face, h_co = [], [], []
    lookup = {}
    for f, poly in enumerate(polygons):
        for c, (li, ci) in enumerate(poly.coedges):
            lookup.setdefault(brep.faces[f].loops[li].coedges[ci].edge, []).append((f, c))
    for k, e in enumerate(hits.edge):
        for f, c in lookup.get(int(e), ()):
            h_idx.append(k)
            h_face.append(f)
            h_co.append(c)
    if not h_idx:
        return coedge, t_on, d_edge
    h_idx = np.asarray(h_idx)
    h_face = np.asarray(h_face)
    h_co = np.asarray(h_co)
    h_node = hits.node[h_idx]
    pair_key = pair_node * n_faces + pair_face
    order = np.argsort(pair_key, kind="stable")
    sorted_keys = pair_key[order]
    h_key = h_node * n_faces + h_face
    pos = np.searchsorted(sorted_keys, h_key)
    pos = np.clip(pos, 0, max(0, m - 1))
    found = sorted_keys[pos] == h_key
    h_pair = order[pos]
    h_idx, h_face, h_co, h_pair = h_idx[found], h_face[found], h_co[found], h_pair[found]
    # the coedge's parameter of the foot, and how far its p-curve point is from the foot in (u, v)
    h_t = hits.t[h_idx].copy()
    h_gap = np.zeros(h_idx.size)
    for f, poly in enumerate(polygons):
        for c, (li, ci) in enumerate(poly.coedges):
            sel = np.flatnonzero((h_face == f) & (h_co == c))
            if sel.size == 0:
                continue
            co = brep.faces[f].loops[li].coedges[ci]
            edge = brep.edges[co.edge]
            uv = np.stack([pair_u[h_pair[sel]], pair_v[h_pair[sel]]], axis=1)
            if edge.degenerate or edge.curve is None:
                # a pole: any parameter of the p-curve maps to the vertex; take the nearest sample
                mine = poly.sample_coedge == c
                _, j = cKDTree(poly.sample_uv[mine]).query(uv)
                h_t[sel] = poly.sample_t[mine][j]
            lo, hi = co.pcurve.domain
            h_t[sel] = np.clip(h_t[sel], lo, hi)
            h_gap[sel] = np.linalg.norm(curve_points_numpy(co.pcurve, h_t[sel]) - uv, axis=1)
    # per pair, the hit whose p-curve point is nearest to the foot (seams: the right side)
    rank = np.lexsort((h_gap, h_pair))
    h_pair_sorted = h_pair[rank]
    first = np.ones(rank.size, bool)
    first[1:] = h_pair_sorted[1:] != h_pair_sorted[:-1]
    best = rank[first]
    coedge[h_pair[best]] = h_co[best]
    t_on[h_pair[best]] = h_t[best]
    d_edge[h_pair[best]] = hits.distance[h_idx[best]]
    return coedge, t_on, d_edge


def _report(grid: ProjectedGrid, on_error: str) -> None:
    """One warning for the nodes between the tolerance and 10x it; an error (or warning) beyond."""
    bad = grid.failed_nodes()
    loose = grid.warned_nodes()
    if loose.size:
        worst = int(loose[np.argmax(grid.residual[loose])])
        warnings.warn(
            f"project_surface_grid: {loose.size} of {grid.n_nodes} nodes are off the B-Rep by more than "
            f"their tolerance (at most 10 times it) and were accepted; largest residual "
            f"{grid.residual[worst]:.3g} of the grid's size {grid.size:.6g} (node {worst}, tolerance "
            f"{grid.limit[worst]:.3g}); pass tolerance={_round_up(grid.residual[loose].max())} to accept "
            f"them silently", ProjectionWarning, stacklevel=3)
    if bad.size == 0:
        return
    where = {True: ", outside every trimmed domain", False: ""}
    order = bad[np.argsort(-grid.residual[bad], kind="stable")]
    shown = ", ".join(f"{int(i)} (residual {grid.residual[i]:.3g}, tolerance {grid.limit[i]:.3g}"
                      f"{where[bool(grid.outside[i])]}, face {int(grid.face[i])})" for i in order[:10])
    more = f" and {bad.size - 10} more" if bad.size > 10 else ""
    off = bad[~grid.outside[bad]]
    hint = ""
    if off.size:
        hint = (f"; tolerance={_round_up(grid.residual[off].max() / 10)} would accept them with a "
                f"warning, tolerance={_round_up(grid.residual[off].max())} silently")
    msg = (f"project_surface_grid: {bad.size} of {grid.n_nodes} nodes are not on the B-Rep within 10 "
           f"times their tolerance (residuals relative to the size of the grid's faces, "
           f"{grid.size:.6g}): nodes {shown}{more}{hint}")
    if on_error == "raise":
        raise ProjectionError(msg, bad)
    warnings.warn(msg, ProjectionWarning, stacklevel=3)


def _round_up(value: float) -> str:
    """``value`` rounded up to two significant digits, as a literal."""
    if not value > 0:
        return "1e-09"
    e = int(np.floor(np.log10(value))) - 1
    return f"{np.ceil(value / 10.0 ** e) * 10.0 ** e:.2g}"
