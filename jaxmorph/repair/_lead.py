"""Trimmed faces that lead their edges (`G0Repair`'s ``lead``).

A trimmed face whose trimming loop has tangent (G1) corners -- the top of a
filleted box, where each fillet arc meets a straight edge tangentially --
cannot follow its morphed edges: after a control-point morph the arcs and
lines meet with a kink and a jump in normal curvature, which no smooth
surface reproduces on either side of a corner that is tangent in (u, v).
Measured on the filleted box (a morph opening 1.7e-3 of the diagonal): the
face's own least-squares correction stalls at 1e-5 to 4e-6 of the diagonal
however far it is refined.

The other way round works.  A *lead* face keeps its morphed surface, and
each edge it shares with an untrimmed face (a face whose boundary row *is*
the edge) becomes the least-squares fit of the morphed lead surface along
the edge's p-curve, its end points interpolated; the vertices move there,
with the end points of the other edges meeting them; the untrimmed
neighbours then follow their new edges exactly in the ordinary G0 solve.
For that, the reference is refined once (exactly, before any morph): the
lead faces to bicubic with ``face_spans`` uniform spans; the lead edges to
cubic with ``edge_spans`` uniform spans plus knots wherever the lead face's
p-curve crosses one of its knot lines (the fitted function ``S(p(t))`` has
its breakpoints there: with uniform knots alone the box reached 8.6e-8 of
the diagonal, with them 2.4e-11); each neighbour likewise in the direction
along its lead edge, with the union of the knots of every lead edge on that
side, so its boundary rows and the edges share their control points.  The
fit is linear in the lead face's control points and taken in displacement
form (a zero morph changes nothing, bit for bit); its matrices are
computed once.

Limits: the edges of a lead face must be shared with faces whose p-curve of
that edge is an affine iso-line over one whole side of their domain
(checked, with a clear error); an edge between two lead faces keeps the
ordinary treatment; junction edges (re-trimming) are not allowed on a lead
face.
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import numpy as np

from ..brep import BRep
from ..nurbs import (
    KnotVector,
    curve_derivatives_numpy,
    elevated_knot_vector,
    refine_curve,
    refine_surface,
    surface_derivatives_numpy,
)
from ._basis import apply_rows, curve_rows, surface_rows
from ._setup import _insert_values

_MIN_GAP = 1e-6  # knots closer than this (of the domain) to one already there are not added

#: A corner of a trimming loop is *tangent* when its two edges leave the vertex in opposite
#: directions to within this angle (radians): the edges continue each other smoothly.
TANGENT_ANGLE = float(np.radians(1.0))

__all__ = ["Lead", "LeadEdge", "LeadFollower", "TANGENT_ANGLE", "auto_lead", "lead_plan", "refine_for_lead",
           "tangent_corners"]


@dataclass(frozen=True)
class LeadEdge:
    """An edge led by a face: ``Q = Q_ref + F (P - P_ref)`` with ``P`` the face's control points."""

    edge: int
    face: int
    F: np.ndarray  # (n_edge, n_face)


@dataclass(frozen=True)
class LeadFollower:
    """An end control point of another edge at a vertex a lead edge moved."""

    edge: int
    index: int  # 0 or -1
    face: int
    row: np.ndarray  # (n_face,): the lead face's basis at the vertex


def _uniform(kv: KnotVector, spans: int, degree: int = 3) -> KnotVector:
    """``kv`` elevated to ``degree`` with the knots of ``spans`` uniform spans added."""
    kv = elevated_knot_vector(kv, max(0, degree - kv.degree))
    lo, hi = kv.domain
    return _insert_values(kv, [lo + (hi - lo) * k / spans for k in range(1, spans)], _MIN_GAP)


def _lead_edges(brep: BRep, lead: tuple[int, ...], shared: set[int], junctions: set[int]):
    """``{edge: (lead face, neighbour, neighbour's direction 0 (u) or 1 (v), reversed)}``."""
    out = {}
    for f in lead:
        for loop in brep.faces[f].loops:
            for co in loop.coedges:
                e = co.edge
                if e in junctions:
                    raise ValueError(f"lead: face {f} has junction edge {e} (left to re-trimming); "
                                     "a lead face cannot have one")
                if e not in shared:
                    continue
                others = [r for r in brep.edges[e].coedges if r.face != f]
                if len(others) != 1:
                    raise ValueError(f"lead: edge {e} of face {f} is not shared with exactly one "
                                     "other face")
                g = others[0].face
                if g in lead:
                    continue  # between two lead faces: the ordinary treatment
                p = np.asarray(brep.coedge(others[0]).pcurve.control_points)
                (u0, u1), (v0, v1) = brep.faces[g].surface.domain
                lo, hi = brep.edges[e].range
                t = np.linspace(lo, hi, 7)
                uv = apply_rows(*curve_rows(brep.coedge(others[0]).pcurve, t), p)
                direction = flipped = None
                for k, (a, b) in enumerate(((u0, u1), (v0, v1))):
                    other = uv[:, 1 - k]
                    span = b - a
                    if np.ptp(other) <= 1e-12 * max(1.0, abs(span)):
                        s = (uv[:, k] - a) / span
                        x = (t - lo) / (hi - lo)
                        if np.allclose(s, x, atol=1e-12):
                            direction, flipped = k, False
                        elif np.allclose(s, 1 - x, atol=1e-12):
                            direction, flipped = k, True
                if direction is None:
                    raise ValueError(f"lead: edge {e} of lead face {f} is not an affine iso-line "
                                     f"over a whole side of face {g}'s domain; face {g} cannot "
                                     "follow a refitted edge (lead only trimmed faces whose "
                                     "neighbours are untrimmed there)")
                out[e] = (f, g, direction, flipped)
    return out


def _coedge_ends(brep: BRep, f: int, co) -> tuple[np.ndarray, np.ndarray] | None:
    """``(points (2, 3), directions (2, 3))`` at the two ends of a coedge's p-curve, each direction
    the unit 3-D tangent pointing *into* the curve from that end; None for a degenerate edge."""
    if brep.edges[co.edge].degenerate:
        return None
    pc = co.pcurve
    lo, hi = float(pc.knots[pc.degree]), float(pc.knots[-pc.degree - 1])
    c = curve_derivatives_numpy(pc, np.array([lo, hi]), 1)  # (2, 2, 2): value, d/dt in (u, v)
    d = surface_derivatives_numpy(brep.faces[f].surface, c[:, 0, 0], c[:, 0, 1], 1)
    tangent = d[:, 1, 0] * c[:, 1, 0:1] + d[:, 0, 1] * c[:, 1, 1:2]
    size = np.linalg.norm(tangent, axis=1)
    if not np.all(size > 0):
        return None
    tangent = tangent / size[:, None]
    return d[:, 0, 0], np.stack([tangent[0], -tangent[1]])


def tangent_corners(brep: BRep, f: int) -> int:
    """How many vertices of face ``f``'s trimming loops are tangent corners: the two coedges
    meeting there leave it in opposite directions (within `TANGENT_ANGLE`), as where a fillet
    arc meets a straight side on a filleted box's top."""
    count = 0
    for loop in brep.faces[f].loops:
        ends = [e for e in (_coedge_ends(brep, f, co) for co in loop.coedges) if e is not None]
        if len(ends) < 2:
            continue
        for k in range(len(ends)):
            (pa, ta), (pb, tb) = ends[k], ends[(k + 1) % len(ends)]
            gaps = np.linalg.norm(pa[:, None] - pb[None], axis=2)  # which ends meet
            i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
            if float(np.dot(ta[i], tb[j])) < -np.cos(TANGENT_ANGLE):
                count += 1
    return count


def auto_lead(brep: BRep, chosen, shared: set[int], junctions: set[int]) -> tuple[int, ...]:
    """``lead="auto"``: the deformable faces to lead their edges -- trimmed faces with tangent
    corners in their loops whose every shared edge (none a junction) meets a deformable face that
    is untrimmed along it (what `refine_for_lead` needs).  Empty when no face qualifies."""
    chosen = set(chosen)
    out = []
    for f in sorted(chosen):
        edges = {co.edge for loop in brep.faces[f].loops for co in loop.coedges}
        if edges & junctions or not tangent_corners(brep, f):
            continue
        try:
            led = _lead_edges(brep, (f,), shared, junctions)
        except ValueError:
            continue
        if led and all(g in chosen for _, g, _, _ in led.values()):
            out.append(f)
    return tuple(out)


def refine_for_lead(brep: BRep, lead: tuple[int, ...], shared: set[int], junctions: set[int],
                    edge_spans: int, face_spans: int) -> tuple[BRep, tuple[int, ...]]:
    """The reference refined for ``lead`` (exact: the geometry is unchanged), and the
    neighbour faces refined with it."""
    led = _lead_edges(brep, lead, shared, junctions)
    if not led:
        raise ValueError(f"lead: faces {list(lead)} share no edge with an untrimmed face")
    surfaces = [f.surface for f in brep.faces]
    for f in lead:
        s = surfaces[f].clamped()
        surfaces[f] = refine_surface(s, _uniform(s.knot_vector_u, face_spans),
                                     _uniform(s.knot_vector_v, face_spans))
    # new knots per (neighbour, direction), as fractions of the neighbour's side: uniform spans,
    # and where the lead face's p-curve crosses the lead face's knot lines (the fitted function
    # S(p(t)) has its breakpoints there), from every lead edge along that side
    groups: dict[tuple[int, int], list[float]] = {}
    for e, (f, g, k, flipped) in led.items():
        lo, hi = brep.edges[e].range
        ref = [r for r in brep.edges[e].coedges if r.face == f][0]
        pc = brep.coedge(ref).pcurve
        t = np.linspace(lo, hi, 4001)
        uv = apply_rows(*curve_rows(pc, t), np.asarray(pc.control_points))
        x = [j / edge_spans for j in range(1, edge_spans)]
        for c, knots in ((0, surfaces[f].knots_u), (1, surfaces[f].knots_v)):
            for kn in sorted(set(knots))[1:-1]:
                d = uv[:, c] - kn
                for i in np.nonzero(np.sign(d[:-1]) * np.sign(d[1:]) < 0)[0]:
                    ti = t[i] + (t[i + 1] - t[i]) * d[i] / (d[i] - d[i + 1])
                    x.append((ti - lo) / (hi - lo))
        groups.setdefault((g, k), []).extend(1.0 - v if flipped else v for v in x)

    new_s = {}  # (neighbour, direction): the knots added, as fractions of the side
    for (g, k), values in groups.items():
        s = surfaces[g].clamped()
        kvs = [s.knot_vector_u, s.knot_vector_v]
        old = elevated_knot_vector(kvs[k], max(0, 3 - kvs[k].degree))
        a, b = old.domain
        kvs[k] = _insert_values(old, [a + v * (b - a) for v in values], _MIN_GAP)
        new_s[g, k] = [(x - a) / (b - a) for x in sorted(set(kvs[k].knots) - set(old.knots))]
        surfaces[g] = refine_surface(s, *kvs)
    edges = list(brep.edges)
    for e, (_f, g, k, flipped) in led.items():
        c = edges[e].curve.clamped()
        kv = elevated_knot_vector(c.knot_vector, max(0, 3 - c.degree))
        lo, hi = brep.edges[e].range
        kv = _insert_values(kv, [lo + (1.0 - v if flipped else v) * (hi - lo) for v in new_s[g, k]],
                            _MIN_GAP)
        edges[e] = eqx.tree_at(lambda x: x.curve, edges[e], refine_curve(c, kv))
    neighbours = {g for g, _k in new_s}
    out = _with_edges(brep, tuple(edges)).with_surfaces(surfaces)
    # each neighbour's boundary row must now be its lead edge's control points
    for e, (_f, g, k, _flipped) in led.items():
        q = np.asarray(out.edges[e].curve.control_points)
        ref = [r for r in out.edges[e].coedges if r.face == g][0]
        lo, hi = out.edges[e].range
        t = np.linspace(lo, hi, 33)
        uv = apply_rows(*curve_rows(out.coedge(ref).pcurve, t),
                        np.asarray(out.coedge(ref).pcurve.control_points))
        on = apply_rows(*surface_rows(out.faces[g].surface, uv[:, 0], uv[:, 1]),
                        np.asarray(out.faces[g].surface.control_points).reshape(-1, 3))
        at = apply_rows(*curve_rows(out.edges[e].curve, t), q)
        scale = max(1.0, float(np.abs(q).max()))
        if np.abs(on - at).max() > 1e-9 * scale or q.shape[0] != out.faces[g].surface.control_points.shape[k]:
            raise ValueError(f"lead: after refinement, face {g}'s row along edge {e} does not share "
                             "the edge's control points (their knots differ)")
    return out, tuple(sorted(neighbours))


def _with_edges(brep: BRep, edges) -> BRep:
    return eqx.tree_at(lambda b: b.edges, brep, edges)


def lead_plan(brep: BRep, lead: tuple[int, ...], shared: set[int], junctions: set[int],
              samples_per_span: int = 8):
    """``(edges, followers, vertices)`` on the refined ``brep``: the lead edges' fit matrices,
    the other edges' end points at the vertices they move, and ``{vertex: (face, row)}``."""
    led = _lead_edges(brep, lead, shared, junctions)
    edges, vertex_rows = [], {}
    for e, (f, _g, _k, _flipped) in sorted(led.items()):
        surface = brep.faces[f].surface
        n_face = surface.control_points.shape[0] * surface.control_points.shape[1]
        curve = brep.edges[e].curve
        n = curve.control_points.shape[0]
        ref = [r for r in brep.edges[e].coedges if r.face == f][0]
        pc = brep.coedge(ref).pcurve
        lo, hi = brep.edges[e].range
        t = np.linspace(lo, hi, samples_per_span * n + 1)
        uv = apply_rows(*curve_rows(pc, t), np.asarray(pc.control_points))
        R = np.zeros((t.size, n_face))
        idx, val = surface_rows(surface, uv[:, 0], uv[:, 1])
        np.add.at(R, (np.repeat(np.arange(t.size), idx.shape[1]), idx.ravel()), val.ravel())
        A = np.zeros((t.size, n))
        idx, val = curve_rows(curve, t)
        np.add.at(A, (np.repeat(np.arange(t.size), idx.shape[1]), idx.ravel()), val.ravel())
        F = np.zeros((n, n_face))
        F[0], F[-1] = R[0], R[-1]
        F[1:-1] = np.linalg.pinv(A[:, 1:-1]) @ (R - A[:, [0, -1]] @ F[[0, -1]])
        edges.append(LeadEdge(e, f, F))
        for v, row in zip(brep.edges[e].vertices, (F[0], F[-1])):
            vertex_rows.setdefault(v, (f, row))
    led_edges = {le.edge for le in edges}
    followers = []
    for i, edge in enumerate(brep.edges):
        if i in led_edges or edge.curve is None:
            continue
        for index, v in ((0, edge.vertices[0]), (-1, edge.vertices[1])):
            if v in vertex_rows:
                f, row = vertex_rows[v]
                followers.append(LeadFollower(i, index, f, row))
    return edges, followers, vertex_rows


class Lead(eqx.Module):
    """The lead step as a pure function of the morphed arrays (see the module docstring)."""

    faces: tuple[int, ...] = eqx.field(static=True)
    P_ref: tuple  # per lead face: (n_face, 3)
    edges: tuple[int, ...] = eqx.field(static=True)
    edge_face: tuple[int, ...] = eqx.field(static=True)  # position in ``faces``
    F: tuple
    Q_ref: tuple
    followers: tuple[tuple[int, int, int], ...] = eqx.field(static=True)  # (edge, index, face pos)
    follower_rows: tuple
    follower_ref: tuple
    vertices: tuple[tuple[int, int], ...] = eqx.field(static=True)  # (vertex, face pos)
    vertex_rows: tuple
    vertex_ref: tuple

    def __init__(self, brep: BRep, lead: tuple[int, ...], shared: set[int], junctions: set[int]):
        import jax.numpy as jnp

        edges, followers, vertex_rows = lead_plan(brep, lead, shared, junctions)
        self.faces = tuple(lead)
        pos = {f: k for k, f in enumerate(self.faces)}
        self.P_ref = tuple(jnp.asarray(np.asarray(brep.faces[f].surface.control_points).reshape(-1, 3))
                           for f in self.faces)
        self.edges = tuple(le.edge for le in edges)
        self.edge_face = tuple(pos[le.face] for le in edges)
        self.F = tuple(jnp.asarray(le.F) for le in edges)
        self.Q_ref = tuple(jnp.asarray(brep.edges[le.edge].curve.control_points) for le in edges)
        self.followers = tuple((fl.edge, fl.index, pos[fl.face]) for fl in followers)
        self.follower_rows = tuple(jnp.asarray(fl.row) for fl in followers)
        self.follower_ref = tuple(jnp.asarray(brep.edges[fl.edge].curve.control_points[fl.index])
                                  for fl in followers)
        self.vertices = tuple((v, pos[f]) for v, (f, _row) in sorted(vertex_rows.items()))
        self.vertex_rows = tuple(jnp.asarray(row) for _v, (_f, row) in sorted(vertex_rows.items()))
        self.vertex_ref = tuple(jnp.asarray(brep.vertices[v]) for v, _ in self.vertices)

    def __call__(self, brep: BRep) -> BRep:
        dP = [brep.faces[f].surface.control_points.reshape(-1, 3) - p0
              for f, p0 in zip(self.faces, self.P_ref)]
        curves = {}
        for e, k, F, q0 in zip(self.edges, self.edge_face, self.F, self.Q_ref):
            curves[e] = q0 + F @ dP[k]
        for (e, index, k), row, x0 in zip(self.followers, self.follower_rows, self.follower_ref):
            q = curves.get(e, brep.edges[e].curve.control_points)
            curves[e] = q.at[index].set(x0 + row @ dP[k])
        edges = list(brep.edges)
        for e, q in curves.items():
            edges[e] = eqx.tree_at(lambda x: x.curve.control_points, edges[e], q)
        vertices = brep.vertices
        for (v, k), row, x0 in zip(self.vertices, self.vertex_rows, self.vertex_ref):
            vertices = vertices.at[v].set(x0 + row @ dP[k])
        out = _with_edges(brep, tuple(edges))
        return eqx.tree_at(lambda b: b.vertices, out, vertices)
