r"""`Retrim`: new junction curves where morphed faces meet fixed faces (the paper, sections 3 and 5.3-5.4).

Some faces must keep their surfaces while their neighbours morph: a
fuselage, the hub and shroud of a compressor (surfaces of revolution).  The
line where a deformable face meets a fixed one then moves over the fixed
surface, and the two faces' trimming p-curves along it have to follow.
`Retrim` computes that line again on every call.

The modelling rule
------------------
The deformable surface must extend past the fixed one in its untrimmed
part (a wing root inside the fuselage, a blade running into the hub and
the shroud): the new intersection is then found on the deformable
*surface* wherever the morph moves it.  When a morph pulls the deformable
surface back so far that it no longer reaches the fixed surface, the
intersection would lie outside the deformable surface's parametric domain:
the call fails with an error naming the edge (``eqx.error_if``; set
``EQX_ON_ERROR=nan`` for NaNs instead).

What is computed
----------------
For every *junction* edge (one coedge on a deformable face ``a``, one on a
fixed face ``b``) at ``N`` fixed edge parameters $t_i$ (Gauss points in
every knot span of the new curves, and the two ends):

* the intersection point: ``(u, v, s, t)`` with $S_a(u, v) = S_b(s, t)$ and
  one *marching* condition (:mod:`._intersect`).  Inside the edge the
  condition is an iso-parametric line of face ``a``, $u = u(t_i)$ (or $v$),
  with $u(t)$ linear in the edge parameter between its values at the edge's
  ends; the coordinate is chosen per edge on the reference (the one that
  runs monotonically and transversally along the junction).  Knot lines of
  face ``a`` are thus crossed at fixed parameters, where the new curves
  have knots.  At an edge's end the condition is the straight p-curve of
  the neighbouring edge (e.g. a wing's trailing-edge line), so the new
  vertex lies on it.
* Newton's method from the reference intersection, derivatives by the
  implicit function theorem.
* end-pinned least-squares cubic B-splines (:mod:`._retrim_fit`) through
  the points, the ``(u, v)`` and the ``(s, t)``: the new 3-D edge curve
  and the two p-curves, all three on the same parameter (OCC's same
  parameter property) and the edge's original range.  Knots are chosen
  once, on the reference: at the parameters where the junction crosses
  knot lines of either surface (with the multiplicity that matches the
  surface's continuity there: lofts carry pairs of knots ~1e-6 apart,
  where a morphed surface bends sharply), then halving spans until the
  fit of the reference junction is within ``tolerance`` (a fraction of the
  bounding-box diagonal) of the exact intersection between the samples.
  Shapes are static: a morph never retraces.
* vertices where junction edges meet: the mean of the edge ends (which
  agree up to the gap between the deformable faces along the neighbouring
  edge).

Neighbouring edges
------------------
A junction vertex also ends an edge between deformable faces (a wing's
trailing-edge line, between the skin and the trailing-edge strip).  When
the vertex slides along that edge, the edge is lengthened or shortened:
its p-curves, which must be straight and linearly parameterized (as
iso-parametric boundary lines are), are re-parameterized so that the
static range maps to the new end parameters, and its 3-D curve is refitted
(its own knot vector, end-pinned least squares) to the first deformable
face's surface along the new p-curve, ending at the new vertex and at the
vertex at its other end.  For a single-span edge curve on a polynomial
face this is exact; otherwise it is a least-squares approximation.

Closed junctions
----------------
A junction may be ONE closed edge, starting and ending at one vertex: what
a boolean union of a wing lofted through closed (periodic, or sharp
trailing-edge) sections with a fuselage gives.  Its neighbouring edge is
then the seam of the deformable face (the skin), used twice by that face:
each end of the junction takes the seam coedge its reference p-curve ends
on (``u = u_0`` at the start, ``u = u_0 + P`` at the end for a skin closed
in ``u``), the two ends solve the same intersection problem and meet at the
one vertex, which slides along the seam.  The fixed face's p-curve is a
closed loop; its ends are the vertex's parameters.

Fixed faces keep their surfaces (the same arrays, bit for bit); only their
p-curves along the junction change.  Supported: every junction vertex is
met by exactly one non-junction edge, between deformable faces, with
straight p-curves (a seam of the deformable face included); other
configurations (e.g. a junction that crosses the fixed face's seam, where
the fixed face's seam edges meet the junction vertex) raise
``NotImplementedError`` at construction, naming the vertex.

Failures at call time (``eqx.error_if``, each naming the edge or vertex):
the morphed face no longer reaches the fixed one (Newton did not converge,
or the solution left the deformable surface's domain); the solution left
the fixed surface's domain; a fitted curve misses its points by more than
``max_fit_error`` (the morphed junction is too wavy for the knots chosen
on the reference, or the intersection jumped); the junction edges meeting
at a vertex end apart (the deformable faces do not meet along the
neighbouring edge); a neighbouring edge vanished.

Order with continuity repair: morph, G0 repair, then re-trimming.  The
deformable faces must meet each other (G0) before re-trimming, and the
junction edges are re-trimming's, not a G0 repair's: a repair that sews
the deformable faces to their *morphed* junction curves, or to the
junction after re-trimming at the reference p-curves, moves the faces off
the new junction.  Build the repair with this `Retrim`'s fixed faces,
``G0Repair(retrim.reference, deformable, fixed=retrim.fixed)``: it then
leaves the junction edges, and the control points whose support reaches
them, alone (see `G0Repair`), and ``retrim(g0(morphed))`` with
``morphed`` a morph of ``g0.reference`` is jit- and jacfwd-able.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..brep import BRep, Coedge, CoedgeRef, Edge, Face, Loop
from ..nurbs import NurbsCurve, NurbsSurface
from ._intersect import newton_host, solve_on_lines
from ._retrim_fit import basis_matrix, fit_operator, gauss_samples, greville
from ._setup import select_fixed

__all__ = ["JunctionPoints", "Retrim"]

_DEGREE = 3  # new junction curves: cubic
_DOMAIN_SLACK = 1e-9  # relative slack on parametric domains


class JunctionPoints(NamedTuple):
    """The intersection points of one junction edge (see `Retrim.intersection`).

    Attributes:
        edge: edge number.
        t: ``(N,)`` edge parameters of the points.
        points: ``(N, 3)`` intersection points (midpoints of the two surface points).
        uv: ``(N, 2)`` parameters on the deformable face's surface.
        st: ``(N, 2)`` parameters on the fixed face's surface.
    """

    edge: int
    t: Array
    points: Array
    uv: Array
    st: Array


class _Junction(eqx.Module):
    """Static data of one junction edge."""

    y0: Float[Array, "n 4"]
    m: Float[Array, "n 2"]
    c: Float[Array, " n"]
    fit: Float[Array, "k n"]
    basis: Float[Array, "n k"]
    t: Float[Array, " n"]
    edge: int = eqx.field(static=True)
    face_a: int = eqx.field(static=True)
    face_b: int = eqx.field(static=True)
    ref_a: CoedgeRef = eqx.field(static=True)
    ref_b: CoedgeRef = eqx.field(static=True)
    knots: tuple[float, ...] = eqx.field(static=True)
    vertices: tuple[int, int] = eqx.field(static=True)
    marching: str = eqx.field(static=True)
    fit_error: float = eqx.field(static=True)
    message_a: str = eqx.field(static=True)
    message_b: str = eqx.field(static=True)
    message_fit: str = eqx.field(static=True)
    fit_limits: tuple[float, float, float] = eqx.field(static=True)  # curve, p-curve on a, on b


class _Neighbour(eqx.Module):
    """Static data of an edge between deformable faces that ends at a junction vertex."""

    origin: Float[Array, "r 2"]  # per coedge: p-curve(tau) = origin + tau * direction
    direction: Float[Array, "r 2"]
    fit: Float[Array, "k n"]
    sigma: Float[Array, " n"]
    greville: tuple[Float[Array, " g"], ...]
    edge: int = eqx.field(static=True)
    refs: tuple[CoedgeRef, ...] = eqx.field(static=True)
    knots: tuple[float, ...] = eqx.field(static=True)
    degree: int = eqx.field(static=True)
    moving: tuple[bool, bool] = eqx.field(static=True)
    message: str = eqx.field(static=True)


class _VertexEnd(NamedTuple):
    junction: int  # slot in Retrim.junctions
    end: int  # 0: the edge's start, 1: its end
    neighbour: int  # slot in Retrim.neighbours
    line: int  # the neighbour's coedge (on the junction's deformable face)


def _np(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _curve_values(curve: NurbsCurve, t) -> np.ndarray:
    """Points of a curve at fixed parameters (numpy; static precomputation)."""
    B = basis_matrix(t, curve.knots, curve.degree)
    pts = _np(curve.control_points)
    if curve.weights is None:
        return B @ pts
    w = _np(curve.weights)
    return (B @ (pts * w[:, None])) / (B @ w)[:, None]


_N_CROSSING = 1024  # construction-time samples for locating the knot-line crossings


def _surface_values(surface: NurbsSurface, u, v) -> np.ndarray:
    """Points of a surface at fixed parameters (numpy; static precomputation)."""
    bu = basis_matrix(u, surface.knots_u, surface.degree_u)
    bv = basis_matrix(v, surface.knots_v, surface.degree_v)
    pts = _np(surface.control_points)
    if surface.weights is None:
        return np.einsum("ni,ijc,nj->nc", bu, pts, bv)
    w = _np(surface.weights)
    num = np.einsum("ni,ijc,nj->nc", bu, pts * w[..., None], bv)
    return num / np.einsum("ni,ij,nj->n", bu, w, bv)[:, None]


def _straight_line(pcurve: NurbsCurve, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray] | None:
    """``(origin, direction)`` if the p-curve is ``origin + tau * direction`` (else None)."""
    if pcurve.weights is not None:
        return None
    ends = _curve_values(pcurve, np.array([lo, hi]))
    direction = (ends[1] - ends[0]) / (hi - lo)
    origin = ends[0] - lo * direction
    g = greville(pcurve.knots, pcurve.degree)
    expected = origin[None, :] + g[:, None] * direction[None, :]
    scale = 1.0 + float(np.abs(ends).max())
    if np.abs(_np(pcurve.control_points) - expected).max() > 1e-9 * scale:
        return None
    if not np.linalg.norm(direction) > 0:
        return None
    return origin, direction


def _in_domain(x: Array, domain) -> Array:
    (lo0, hi0), (lo1, hi1) = domain
    s0 = _DOMAIN_SLACK * (hi0 - lo0)
    s1 = _DOMAIN_SLACK * (hi1 - lo1)
    return ((x[:, 0] >= lo0 - s0) & (x[:, 0] <= hi0 + s0)
            & (x[:, 1] >= lo1 - s1) & (x[:, 1] <= hi1 + s1))


class _EdgeSetup:
    """Construction-time intersection of one reference junction edge at any parameters (numpy results)."""

    def __init__(self, brep: BRep, edge: int, ref_a: CoedgeRef, ref_b: CoedgeRef, end_lines,
                 newton_steps: int, dense: int = 2049):
        self.edge = edge
        self.surface_a = brep.faces[ref_a.face].surface
        self.surface_b = brep.faces[ref_b.face].surface
        self.range = brep.edges[edge].range
        self.end_lines = end_lines  # ((m, c) at the start, (m, c) at the end)
        self.steps = newton_steps
        lo, hi = self.range
        pa, pb = brep.coedge(ref_a).pcurve, brep.coedge(ref_b).pcurve
        td = np.linspace(lo, hi, dense)
        self.uv_ref = _curve_values(pa, td)
        duv = np.gradient(self.uv_ref, td, axis=0)
        self.st_ref = _curve_values(pb, td)
        # partial derivatives by central differences (a transversality check only)
        (u0, u1), (v0, v1) = self.surface_a.domain
        hu, hv = 1e-6 * (u1 - u0), 1e-6 * (v1 - v0)
        u, v = self.uv_ref[:, 0], self.uv_ref[:, 1]
        pts = _surface_values(self.surface_a, np.concatenate([u + hu, u - hu, u, u]),
                              np.concatenate([v, v, v + hv, v - hv])).reshape(4, -1, 3)
        s_u, s_v = (pts[0] - pts[1]) / (2 * hu), (pts[2] - pts[3]) / (2 * hv)
        tangent = s_u * duv[:, :1] + s_v * duv[:, 1:]
        best = None
        for k, iso in ((0, s_v), (1, s_u)):
            d = duv[:, k]
            if not (np.all(d > 0) or np.all(d < 0)):
                continue
            sin = np.linalg.norm(np.cross(tangent, iso), axis=-1) / np.maximum(
                np.linalg.norm(tangent, axis=-1) * np.linalg.norm(iso, axis=-1), 1e-300)
            if best is None or sin.min() > best[1]:
                best = (k, float(sin.min()))
        if best is None or best[1] < 0.1:
            raise NotImplementedError(
                f"Retrim: junction edge {edge}: its p-curve on face {ref_a.face} runs monotonically "
                "and transversally in neither u nor v; split the face or the edge"
            )
        self.k = best[0]
        self.c0, self.c1 = float(self.uv_ref[0, self.k]), float(self.uv_ref[-1, self.k])
        order = np.argsort(self.uv_ref[:, self.k])
        self._table = (self.uv_ref[order, self.k], order)

    def marching(self, t: np.ndarray) -> np.ndarray:
        lo, hi = self.range
        return self.c0 + (self.c1 - self.c0) * (np.asarray(t) - lo) / (hi - lo)

    def lines(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=np.float64)
        m = np.zeros((t.size, 2))
        m[:, self.k] = 1.0
        c = self.marching(t)
        lo, hi = self.range
        for where, (mm, cc) in ((t == lo, self.end_lines[0]), (t == hi, self.end_lines[1])):
            m[where] = mm
            c[where] = cc
        return m, c

    def guess(self, t: np.ndarray) -> np.ndarray:
        keys, order = self._table
        x = np.interp(self.marching(t), keys, np.arange(keys.size))
        i0 = np.clip(np.floor(x).astype(int), 0, keys.size - 2)
        w = (x - i0)[:, None]
        a, b = order[i0], order[i0 + 1]
        y = np.concatenate([(1 - w) * self.uv_ref[a] + w * self.uv_ref[b],
                            (1 - w) * self.st_ref[a] + w * self.st_ref[b]], axis=1)
        lo, hi = self.range
        y[t == lo] = np.concatenate([self.uv_ref[0], self.st_ref[0]])
        y[t == hi] = np.concatenate([self.uv_ref[-1], self.st_ref[-1]])
        return y

    def solve(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y, points)`` of the exact reference intersection at parameters ``t``."""
        t = np.asarray(t, dtype=np.float64)
        m, c = self.lines(t)
        y = self.guess(t)
        y, r, x, jac = newton_host(self.surface_a, self.surface_b, m, c, y, self.steps)
        self.last_jacobian = jac[:, :3]  # (N, 3, 4): S_u, S_v, -S_s, -S_t at the solution
        scale = 1.0 + float(np.abs(x).max())
        bad = ~np.all(np.isfinite(y), axis=1) | (np.abs(r).max(1) > 1e-10 * scale)
        if bad.any():
            raise ValueError(
                f"Retrim: junction edge {self.edge}: Newton did not converge on the reference model at "
                f"{int(bad.sum())} of {t.size} points (largest residual {np.abs(r).max():.3g}); "
                "is this edge the intersection of its two faces?"
            )
        return y, x

    def crossings(self) -> tuple[np.ndarray, np.ndarray]:
        """Edge parameters where the reference junction crosses knot lines: ``(fixed, moving)``.

        ``fixed``: ``(t, multiplicity)`` for the knot lines of face a's marching
        coordinate (crossed at the same parameters after any morph; the
        surface is ``C^(p - multiplicity)`` there); ``moving``: the parameters where
        the others are crossed (face a's other coordinate, face b's knots),
        which a morph shifts.
        """
        lo, hi = self.range
        out, moving = [], []
        ka = self.surface_a.knots_u if self.k == 0 else self.surface_a.knots_v
        for knot in np.unique(ka):  # exact: the marching coordinate is linear in t
            x = (knot - self.c0) / (self.c1 - self.c0)
            if 0 < x < 1:
                out.append((lo + x * (hi - lo), int(np.sum(np.asarray(ka) == knot))))
        td = np.linspace(lo, hi, _N_CROSSING + 2)[1:-1]
        y, _ = self.solve(td)
        other = [(1 - self.k, self.surface_a.knots_v if self.k == 0 else self.surface_a.knots_u),
                 (2, self.surface_b.knots_u), (3, self.surface_b.knots_v)]
        for col, knots in other:
            for knot in np.unique(knots):
                f = y[:, col] - knot
                idx = np.nonzero(f[:-1] * f[1:] < 0)[0]
                for i in idx:
                    moving.append(td[i] + (td[i + 1] - td[i]) * f[i] / (f[i] - f[i + 1]))
        return sorted(out), np.sort(np.asarray(moving, dtype=np.float64))


def _fixed_breaks(fixed, degree: int, lo: float, hi: float, min_gap: float) -> dict[float, int]:
    """Knots (value -> multiplicity) at the fixed crossings; clusters closer than ``min_gap`` merge.

    A cluster of knot lines of a degree-``p`` surface acts like one knot of
    their summed multiplicity ``M``: the surface, and so the junction, is
    ``C^(p - M)`` there, and the cubic fit gets the multiplicity
    ``3 - (p - M)`` (1 to 3) at the cluster's mean.  (Lofts have pairs of
    knots ~1e-6 apart: after a morph the surface bends sharply between them.)
    """
    out: dict[float, int] = {}
    clusters: list[list[tuple[float, int]]] = []
    for t, m in fixed:
        if clusters and t - clusters[-1][-1][0] <= min_gap:
            clusters[-1].append((t, m))
        else:
            clusters.append([(t, m)])
    for cl in clusters:
        t = float(np.mean([c[0] for c in cl]))
        if t - lo <= min_gap or hi - t <= min_gap:
            continue
        continuity = degree - sum(c[1] for c in cl)
        out[t] = int(np.clip(_DEGREE - continuity, 1, _DEGREE))
    return out


def _knot_vector(breaks: dict[float, int], lo: float, hi: float) -> tuple[float, ...]:
    inner = [k for t in sorted(breaks) for k in [t] * breaks[t]]
    return tuple([float(lo)] * (_DEGREE + 1) + inner + [float(hi)] * (_DEGREE + 1))


def _fit_error(setup: _EdgeSetup, knots, ts, y, x, check) -> np.ndarray:
    """Largest distance between fit and exact intersection per knot span (at the ``check`` parameters)."""
    M = fit_operator(ts, knots, _DEGREE)
    B = basis_matrix(check, knots, _DEGREE)
    yc, xc = setup.solve(check)
    jac = setup.last_jacobian
    curve = B @ (M @ x)
    # the surfaces at the fitted p-curves, to first order about the exact solution (the
    # parameter errors are ~1e-9: the neglected terms are ~1e-18)
    d = B @ (M @ y) - yc
    on_a = xc + jac[:, :, 0] * d[:, :1] + jac[:, :, 1] * d[:, 1:2]
    on_b = xc - jac[:, :, 2] * d[:, 2:3] - jac[:, :, 3] * d[:, 3:4]
    err = np.maximum.reduce([np.linalg.norm(curve - xc, axis=1), np.linalg.norm(on_a - xc, axis=1),
                             np.linalg.norm(on_b - xc, axis=1), np.linalg.norm(curve - on_a, axis=1),
                             np.linalg.norm(curve - on_b, axis=1)])
    return err


def _choose_knots(setup: _EdgeSetup, tol: float, per_span: int, max_rounds: int,
                  max_control_points: int):
    lo, hi = setup.range
    fixed, moving = setup.crossings()
    min_gap = 1e-4 * (hi - lo)
    pa = setup.surface_a.degree_u if setup.k == 0 else setup.surface_a.degree_v
    breaks = _fixed_breaks(fixed, pa, lo, hi, min_gap)
    for t in moving:
        if min(abs(t - k) for k in [lo, hi, *breaks]) > min_gap:
            breaks[float(t)] = 1
    for rounds in range(max_rounds + 1):
        knots = _knot_vector(breaks, lo, hi)
        ts = gauss_samples(knots, per_span)
        y, x = setup.solve(ts)
        mids = 0.5 * (ts[:-1] + ts[1:])
        err = _fit_error(setup, knots, ts, y, x, mids)
        ends = np.array([lo, *sorted(breaks), hi])
        span = np.clip(np.searchsorted(ends, mids, side="right") - 1, 0, ends.size - 2)
        per = np.zeros(ends.size - 1)
        np.maximum.at(per, span, err)
        bad = np.nonzero(per > tol)[0]
        n_ctrl = len(knots) - _DEGREE - 1
        if bad.size == 0 or rounds == max_rounds or n_ctrl + bad.size > max_control_points:
            return knots, ts, y, x, float(per.max())
        breaks.update({float(t): 1 for t in 0.5 * (ends[bad] + ends[bad + 1])})
    raise AssertionError("unreachable")


class Retrim(eqx.Module):
    """Re-trimming where deformable faces meet fixed faces, built once on the reference model.

    Args:
        reference: the reference `BRep`.
        fixed: the faces that keep their surfaces: face numbers, face names,
            or a predicate ``f(index, face) -> bool``.  Every other face is
            deformable.
        tolerance: target of the fitted junction curves, a fraction of the
            bounding-box diagonal (checked on the reference between the
            sample points).
        per_span: sample points per knot span of the new curves.
        newton_steps: Newton steps per call (fixed: jit-friendly).
        max_rounds, max_control_points: limits of the knot refinement.
        max_fit_error: largest distance (a fraction of the diagonal) between
            a fitted curve and the intersection at the sample points that a
            call accepts; beyond it the call fails (the morphed junction is
            too wavy for the knots chosen on the reference).

    Attributes:
        reference: the reference model with its junctions re-trimmed (the
            new curve shapes; geometry equal to the input's up to the
            accuracy of its original intersection curves).
        fixed: the fixed faces.
        junctions: static data per junction edge (``.edge``, ``.fit_error``, ...).
        neighbours: static data per edge re-parameterized at a junction vertex.

    Calling it on a morphed copy of the reference (same faces and edges;
    surfaces may be refined) returns the `BRep` with new junction edge
    curves, both faces' junction p-curves, junction vertices and the
    neighbouring edges updated.  Pure in the arrays: ``jit``, ``jacfwd``
    and ``vjp`` work (implicit-function-theorem derivatives).
    """

    junctions: tuple[_Junction, ...]
    neighbours: tuple[_Neighbour, ...]
    reference: BRep
    fixed: tuple[int, ...] = eqx.field(static=True)
    vertex_ends: tuple[tuple[int, tuple[_VertexEnd, ...]], ...] = eqx.field(static=True)
    residual_tolerance: float = eqx.field(static=True)
    newton_steps: int = eqx.field(static=True)
    n_faces: int = eqx.field(static=True)
    n_edges: int = eqx.field(static=True)

    def __init__(self, reference: BRep, fixed, *, tolerance: float = 1e-9, per_span: int = 6,
                 newton_steps: int = 12, max_rounds: int = 6, max_control_points: int = 4000,
                 max_fit_error: float = 1e-6):
        if not isinstance(reference, BRep):
            raise ValueError(f"reference must be a BRep, got {type(reference).__name__}")
        if not tolerance > 0:
            raise ValueError(f"tolerance must be positive, got {tolerance}")
        fixed = select_fixed(reference, fixed)
        if not fixed:
            raise ValueError("fixed: no face selected")
        if len(fixed) == len(reference.faces):
            raise ValueError("fixed: every face is fixed; nothing can move")
        is_fixed = set(fixed)
        diag = float(reference.diagonal)

        # junction edges: one coedge on a fixed face, one on a deformable face
        junction_edges = []
        for i, e in enumerate(reference.edges):
            on_fixed = [r for r in e.coedges if r.face in is_fixed]
            on_free = [r for r in e.coedges if r.face not in is_fixed]
            if not on_fixed or not on_free:
                continue
            if e.degenerate or e.curve is None or len(on_fixed) != 1 or len(on_free) != 1:
                raise NotImplementedError(
                    f"Retrim: edge {i} between fixed and deformable faces is used by faces {e.faces}; "
                    "only edges with one coedge on each side are supported"
                )
            junction_edges.append((i, on_free[0], on_fixed[0]))
        if not junction_edges:
            raise ValueError("fixed: no edge joins a fixed face to a deformable face")
        slot_of = {e: k for k, (e, _, _) in enumerate(junction_edges)}

        # junction vertices and the neighbouring edge at each
        at_vertex: dict[int, list[tuple[int, int]]] = {}
        for k, (e, _, _) in enumerate(junction_edges):
            for end, v in enumerate(reference.edges[e].vertices):
                at_vertex.setdefault(v, []).append((k, end))
        neighbour_of: dict[int, int] = {}
        for v in at_vertex:
            others = [i for i, e in enumerate(reference.edges)
                      if v in e.vertices and i not in slot_of and not e.degenerate]
            if len(others) != 1:
                raise NotImplementedError(
                    f"Retrim: junction vertex {v} is met by {len(others)} other edges {others}; "
                    "exactly one (between deformable faces) is supported"
                )
            n = others[0]
            if any(r.face in is_fixed for r in reference.edges[n].coedges):
                raise NotImplementedError(
                    f"Retrim: edge {n} at junction vertex {v} lies on a fixed face; not supported"
                )
            neighbour_of[v] = n
        neighbour_edges = sorted(set(neighbour_of.values()))
        n_slot = {n: k for k, n in enumerate(neighbour_edges)}
        lines = {}
        for n in neighbour_edges:
            e = reference.edges[n]
            for j, r in enumerate(e.coedges):
                line = _straight_line(reference.coedge(r).pcurve, *e.range)
                if line is None:
                    raise NotImplementedError(
                        f"Retrim: edge {n} (at a junction vertex) has a p-curve on face {r.face} that is "
                        "not a straight, linearly parameterized line; not supported"
                    )
                lines[n, j] = line

        def end_line(e, ref_a, v, end):
            """The neighbour's coedge on face a that the junction's end ``end`` lies on, and its line.

            A seam of face a (a closed junction's neighbour, e.g. the skin's seam at a
            wing's trailing edge) has two coedges on face a: the end picks the one its
            reference p-curve ends on.
            """
            n, face = neighbour_of[v], ref_a.face
            refs = reference.edges[n].coedges
            on_face = [j for j, r in enumerate(refs) if r.face == face]
            if not on_face:
                raise NotImplementedError(
                    f"Retrim: junction edge {e}: the edge {n} at vertex {v} is not used by face {face}; "
                    "not supported"
                )
            lo, hi = reference.edges[e].range
            uv = _curve_values(reference.coedge(ref_a).pcurve, np.array([(lo, hi)[end]]))[0]

            def distance(j):
                origin, direction = lines[n, j]
                normal = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
                return abs(float(normal @ (uv - origin)))

            j = min(on_face, key=distance)
            (u0, u1), (v0, v1) = reference.faces[face].surface.domain
            if len(on_face) > 1 and distance(j) > 1e-6 * float(np.hypot(u1 - u0, v1 - v0)):
                raise NotImplementedError(
                    f"Retrim: junction edge {e}: its end at vertex {v} lies on neither p-curve of the "
                    f"seam edge {n} on face {face}; not supported"
                )
            origin, direction = lines[n, j]
            normal = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
            return j, (normal, float(normal @ origin))

        junctions, points = [], []
        vertex_ends: dict[int, list[_VertexEnd]] = {}
        for k, (e, ref_a, ref_b) in enumerate(junction_edges):
            edge = reference.edges[e]
            ends = [end_line(e, ref_a, v, end) for end, v in enumerate(edge.vertices)]
            for end, (v, (j, _)) in enumerate(zip(edge.vertices, ends)):
                vertex_ends.setdefault(v, []).append(_VertexEnd(k, end, n_slot[neighbour_of[v]], j))
            setup = _EdgeSetup(reference, e, ref_a, ref_b, (ends[0][1], ends[1][1]), newton_steps)
            knots, ts, y, x, err = _choose_knots(setup, tolerance * diag, per_span, max_rounds,
                                                 max_control_points)
            if err > tolerance * diag:
                warnings.warn(
                    f"Retrim: junction edge {e}: the fitted curves reach {err / diag:.2e} of the diagonal "
                    f"on the reference, not the tolerance {tolerance:.2e}", stacklevel=2,
                )
            m, c = setup.lines(ts)
            points.append(x)
            reach = (f"Retrim: junction edge {e}: the morphed face {ref_a.face} no longer reaches the fixed "
                     f"face {ref_b.face} (the intersection left face {ref_a.face}'s surface, or Newton did "
                     "not converge). Modelling rule: the deformable surface must extend past the fixed "
                     "one; extend it or reduce the morph")
            leave = (f"Retrim: junction edge {e}: the new intersection left the parametric domain of the "
                     f"fixed face {ref_b.face}")
            (u0, u1), (v0, v1) = reference.faces[ref_a.face].surface.domain
            (s0, s1), (w0, w1) = reference.faces[ref_b.face].surface.domain
            limits = (max_fit_error * diag, max_fit_error * float(np.hypot(u1 - u0, v1 - v0)),
                      max_fit_error * float(np.hypot(s1 - s0, w1 - w0)))
            junctions.append(_Junction(
                y0=jnp.asarray(y), m=jnp.asarray(m), c=jnp.asarray(c),
                fit=jnp.asarray(fit_operator(ts, knots, _DEGREE)),
                basis=jnp.asarray(basis_matrix(ts, knots, _DEGREE)), t=jnp.asarray(ts),
                edge=e, face_a=ref_a.face, face_b=ref_b.face, ref_a=ref_a, ref_b=ref_b, knots=knots,
                vertices=edge.vertices, marching="uv"[setup.k], fit_error=err / diag,
                message_a=reach, message_b=leave, fit_limits=limits,
                message_fit=(f"Retrim: junction edge {e}: the new junction cannot be fitted within "
                             f"{max_fit_error:.1e} of the diagonal with the knots chosen on the reference "
                             "(the morphed surfaces bend too much along it, or the intersection jumped)"),
            ))

        neighbours = []
        for n in neighbour_edges:
            e = reference.edges[n]
            lo, hi = e.range
            p = e.curve.degree  # the curve's own knots, clamped to the edge's range
            interior = [k for k in e.curve.knots if lo < k < hi]
            knots = tuple([float(lo)] * (p + 1) + interior + [float(hi)] * (p + 1))
            sigma = gauss_samples(knots, per_span)
            refs = e.coedges
            neighbours.append(_Neighbour(
                origin=jnp.asarray(np.stack([lines[n, j][0] for j in range(len(refs))])),
                direction=jnp.asarray(np.stack([lines[n, j][1] for j in range(len(refs))])),
                fit=jnp.asarray(fit_operator(sigma, knots, e.curve.degree)), sigma=jnp.asarray(sigma),
                greville=tuple(jnp.asarray(greville(reference.coedge(r).pcurve.knots,
                                                    reference.coedge(r).pcurve.degree)) for r in refs),
                edge=n, refs=refs, knots=knots, degree=e.curve.degree,
                moving=tuple(v in at_vertex for v in e.vertices),
                message=(f"Retrim: edge {n}: the junction vertices moved so far along it that it "
                         "vanished or turned over"),
            ))

        self.junctions = tuple(junctions)
        self.neighbours = tuple(neighbours)
        self.fixed = fixed
        self.vertex_ends = tuple((v, tuple(vertex_ends[v])) for v in sorted(vertex_ends))
        self.residual_tolerance = 1e-9 * diag
        self.newton_steps = int(newton_steps)
        self.n_faces = len(reference.faces)
        self.n_edges = len(reference.edges)
        solutions = [(j.y0, jnp.asarray(x)) for j, x in zip(self.junctions, points)]
        self.reference = eqx.filter_jit(_assemble)(self.junctions, self.neighbours, self.vertex_ends,
                                                   reference, solutions)

    # -- calling --------------------------------------------------------------------

    def _check(self, brep: BRep) -> None:
        if not isinstance(brep, BRep):
            raise ValueError(f"brep must be a BRep, got {type(brep).__name__}")
        if len(brep.faces) != self.n_faces or len(brep.edges) != self.n_edges:
            raise ValueError(
                f"brep: {len(brep.faces)} faces and {len(brep.edges)} edges, the reference has "
                f"{self.n_faces} and {self.n_edges}"
            )

    def _solve(self, brep: BRep) -> list[tuple[Array, Array]]:
        out = []
        for j in self.junctions:
            sa, sb = brep.faces[j.face_a].surface, brep.faces[j.face_b].surface
            y, x, r = solve_on_lines(sa, sb, j.m, j.c, j.y0, self.newton_steps)
            size = jnp.max(jnp.abs(r[:, :3]), axis=1)
            line = jnp.abs(r[:, 3]) / (1.0 + jnp.abs(j.c))
            ok_a = (jnp.all(jnp.isfinite(y), axis=1) & (size <= self.residual_tolerance)
                    & (line <= 1e-9) & _in_domain(y[:, :2], sa.domain))
            x = eqx.error_if(x, ~jnp.all(ok_a), j.message_a)
            x = eqx.error_if(x, ~jnp.all(_in_domain(y[:, 2:], sb.domain)), j.message_b)
            out.append((y, x))
        return out

    def intersection(self, brep: BRep) -> tuple[JunctionPoints, ...]:
        """The new intersection points of every junction edge (before fitting)."""
        self._check(brep)
        return tuple(JunctionPoints(j.edge, j.t, x, y[:, :2], y[:, 2:])
                     for j, (y, x) in zip(self.junctions, self._solve(brep)))

    def __call__(self, brep: BRep) -> BRep:
        """The re-trimmed B-Rep (``brep``: a morphed copy of the reference)."""
        self._check(brep)
        return _assemble(self.junctions, self.neighbours, self.vertex_ends, brep, self._solve(brep))

def _assemble(junctions, neighbours, vertex_ends, brep: BRep, solutions) -> BRep:
    """The re-trimmed B-Rep from the junction solutions ``[(y, points), ...]``."""
    # vertices: mean of the junction edge ends; tau on each neighbour edge
    vertex_pos, tau = {}, {}
    for v, ends in vertex_ends:
        pts, taus = [], []
        for end in ends:
            y, x = solutions[end.junction]
            i = 0 if end.end == 0 else -1
            pts.append(x[i])
            nb = neighbours[end.neighbour]
            o, d = nb.origin[end.line], nb.direction[end.line]
            taus.append(jnp.dot(y[i, :2] - o, d) / jnp.dot(d, d))
        mean = sum(pts) / len(pts)
        spread = jnp.max(jnp.stack([jnp.linalg.norm(p - mean) for p in pts]))
        limit = junctions[ends[0].junction].fit_limits[0]
        edges = sorted({junctions[end.junction].edge for end in ends})
        neighbour = neighbours[ends[0].neighbour].edge
        vertex_pos[v] = eqx.error_if(
            mean, ~(spread <= limit),
            f"Retrim: vertex {v}: the junction edges {edges} end apart from each other: the deformable "
            f"faces do not meet along edge {neighbour} (close that gap first, e.g. with G0Repair)")
        tau[v] = sum(taus) / len(taus)
    vertices = brep.vertices
    if vertex_pos:
        idx = jnp.asarray(sorted(vertex_pos))
        vertices = vertices.at[idx].set(jnp.stack([vertex_pos[v] for v in sorted(vertex_pos)]))

    curves: dict[int, NurbsCurve] = {}
    pcurves: dict[CoedgeRef, NurbsCurve] = {}
    for j, (y, x) in zip(junctions, solutions):
        v0, v1 = j.vertices
        x = x.at[0].set(vertices[v0]).at[-1].set(vertices[v1])
        q, pa, pb = j.fit @ x, j.fit @ y[:, :2], j.fit @ y[:, 2:]
        worst = jnp.stack([jnp.max(jnp.abs(j.basis @ fit - data) / limit) for fit, data, limit in
                           zip((q, pa, pb), (x, y[:, :2], y[:, 2:]), j.fit_limits)])
        q = eqx.error_if(q, ~(jnp.max(worst) <= 1.0), j.message_fit)
        curves[j.edge] = NurbsCurve(q, j.knots, _DEGREE)
        pcurves[j.ref_a] = NurbsCurve(pa, j.knots, _DEGREE)
        pcurves[j.ref_b] = NurbsCurve(pb, j.knots, _DEGREE)

    for nb in neighbours:
        e = brep.edges[nb.edge]
        lo, hi = e.range
        v0, v1 = e.vertices
        t0 = tau[v0] if nb.moving[0] else lo
        t1 = tau[v1] if nb.moving[1] else hi
        t0 = eqx.error_if(t0, ~((t1 - t0) * (hi - lo) > 1e-9 * (hi - lo) ** 2), nb.message)

        def phi(s, t0=t0, t1=t1, lo=lo, hi=hi):
            return t0 + (s - lo) * (t1 - t0) / (hi - lo)

        for r, o, d, g in zip(nb.refs, nb.origin, nb.direction, nb.greville):
            old = brep.coedge(r).pcurve
            pcurves[r] = NurbsCurve(o[None, :] + phi(g)[:, None] * d[None, :], old.knots, old.degree)
        face = nb.refs[0].face
        uv = nb.origin[0][None, :] + phi(nb.sigma)[:, None] * nb.direction[0][None, :]
        pts = brep.faces[face].surface.evaluate(uv[:, 0], uv[:, 1])
        pts = pts.at[0].set(vertices[v0]).at[-1].set(vertices[v1])
        curves[nb.edge] = NurbsCurve(nb.fit @ pts, nb.knots, nb.degree)
    return _replace(brep, curves, pcurves, vertices)


def _replace(brep: BRep, curves: dict, pcurves: dict, vertices) -> BRep:
    """``brep`` with new edge curves, p-curves (by coedge) and vertex positions; topology kept."""
    faces = []
    for i, face in enumerate(brep.faces):
        loops = []
        for j, loop in enumerate(face.loops):
            coedges = tuple(Coedge(pcurves.get(CoedgeRef(i, j, k), co.pcurve), co.edge, co.reversed)
                            for k, co in enumerate(loop.coedges))
            loops.append(Loop(coedges, loop.outer))
        faces.append(Face(face.surface, tuple(loops), face.reversed, face.name, face.colour))
    edges = tuple(Edge(curves.get(i, e.curve), e.range, e.vertices, e.coedges, e.degenerate)
                  for i, e in enumerate(brep.edges))
    return BRep(faces=tuple(faces), edges=edges, vertices=vertices, shells=brep.shells,
                solids=brep.solids, free_faces=brep.free_faces, unit=brep.unit, name=brep.name,
                source=brep.source)
