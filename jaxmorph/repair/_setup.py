"""What `G0Repair` computes once, on the reference model (numpy, static).

* test points: per shared edge, ``edge_test_parameters`` plus points in every
  knot cell of the face that the p-curve crosses; per adjacent face, the
  p-curve parameter refined by Gauss-Newton on ``|S(pc(s)) - C(t)|``;
* per face: sparse basis rows of the surface at the p-curve points and of
  the edge curves at ``t``, the selected control points Gamma and the
  minimum-norm pseudo-inverse of ``B = R[:, Gamma]``;
* the refinement policy: degree elevation and knot insertion of the
  reference face until smooth probe displacements can be repaired.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from ..brep import BRep, edge_test_parameters, select_faces
from ..nurbs import KnotVector, NurbsSurface, elevated_knot_vector, refine_surface
from ._basis import apply_rows, curve_rows, spans, surface_rows

__all__ = ["GAMMA_MODES", "RCOND", "FaceProblem", "FaceRefinement", "Side", "build_problem",
           "check_like_reference", "junction_edges", "probe_face", "refine_face",
           "select_deformable", "select_fixed", "sides_of", "touching"]


@dataclass(frozen=True)
class Side:
    """One use of a shared edge by a face: test parameters on the edge and on the p-curve."""

    edge: int
    t: np.ndarray  # edge-curve parameters
    s: np.ndarray  # p-curve parameters (refined by Newton)
    uv: np.ndarray  # p-curve points (N, 2)


@dataclass(frozen=True)
class FaceRefinement:
    """What the knot-insertion policy did to one face of the reference model.

    Attributes:
        face: face number.
        degrees: (degree_u, degree_v) before and after: ``((p, q), (p', q'))``.
        knots_u, knots_v: the knot values inserted (after any elevation).
        control_points: number of control points before and after.
        probe_reduction: worst ratio (repaired / unrepaired gap of smooth
            probe displacements, at points between the test points) before
            and after the refinement: displacements of the face and its edge
            curves with ``gamma="mean"``, of the edge curves alone with
            ``"weighted"`` (see `_probe`).
        geometry_change: largest distance between the reference and the
            refined surface at sample points (should be ~1e-15).
        gamma: the control points the repair corrects on this face,
            ``"mean"`` or ``"weighted"`` (see `G0Repair`'s ``gamma``).
    """

    face: int
    degrees: tuple[tuple[int, int], tuple[int, int]]
    knots_u: tuple[float, ...]
    knots_v: tuple[float, ...]
    control_points: tuple[int, int]
    probe_reduction: tuple[float, float]
    geometry_change: float
    gamma: str = "mean"

    @property
    def refined(self) -> bool:
        return self.control_points[1] != self.control_points[0]


@dataclass(frozen=True)
class FaceProblem:
    """The static data of one face's G0 problem (numpy)."""

    face: int
    r_idx: np.ndarray  # (N, K) into the face's flattened control points
    r_val: np.ndarray
    e_idx: np.ndarray  # (N, KE) into the concatenated edge control points
    e_val: np.ndarray
    gamma: np.ndarray  # selected control points
    others: np.ndarray  # the rest (RBF spreading)
    pinv: np.ndarray  # (len(gamma), N)
    rank: int


_GAUSS = {k: 0.5 * (np.polynomial.legendre.leggauss(k)[0] + 1.0) for k in range(1, 9)}


def select_deformable(brep: BRep, deformable, what: str = "deformable") -> tuple[int, ...]:
    """Face numbers from ``deformable`` (`jaxmorph.brep.select_faces`: None for all, numbers, names,
    colours or a predicate); messages name the argument ``what``."""
    return select_faces(brep, deformable, what=what)


def select_fixed(brep: BRep, fixed) -> tuple[int, ...]:
    """Face numbers from ``fixed``, chosen as `jaxmorph.brep.select_faces` chooses them."""
    if fixed is None:
        return ()
    return select_faces(brep, fixed, what="fixed")


def junction_edges(brep: BRep, fixed) -> tuple[int, ...]:
    """Edges with a coedge on a face in ``fixed`` and one on a face not in it (`Retrim`'s junctions)."""
    fixed = set(fixed)
    return tuple(i for i, e in enumerate(brep.edges)
                 if any(r.face in fixed for r in e.coedges) and any(r.face not in fixed for r in e.coedges))


def check_like_reference(brep, reference: BRep, faces, hint: str = "") -> None:
    """ValueError unless ``brep`` is a BRep with ``reference``'s faces and control-point shapes."""
    if not isinstance(brep, BRep):
        raise ValueError(f"brep must be a BRep, got {type(brep).__name__}")
    if len(brep.faces) != len(reference.faces):
        raise ValueError(f"brep: {len(brep.faces)} faces, the reference has {len(reference.faces)}")
    for f in faces:
        a = brep.faces[f].surface.control_points.shape
        b = reference.faces[f].surface.control_points.shape
        if a != b:
            raise ValueError(f"brep: face {f} has {a[:2]} control points, the reference {b[:2]}{hint}")


def _cell_parameters(surface: NurbsSurface, pcurve, lo: float, hi: float, per_cell: int,
                     samples: int = 4096) -> np.ndarray:
    """Gauss points in every interval of ``t`` over which the p-curve stays in one knot cell."""
    t = np.linspace(lo, hi, samples + 1)
    idx, val = curve_rows(pcurve, t)
    uv = apply_rows(idx, val, np.asarray(pcurve.control_points))
    nu, nv = surface.control_points.shape[:2]
    cu = spans(uv[:, 0], surface.knots_u, surface.degree_u, nu)
    cv = spans(uv[:, 1], surface.knots_v, surface.degree_v, nv)
    cell = cu * (nv + 1) + cv
    change = np.nonzero(np.diff(cell))[0]
    bounds = np.concatenate([[lo], 0.5 * (t[change] + t[change + 1]), [hi]])
    nodes = _GAUSS[per_cell]
    a, b = bounds[:-1, None], bounds[1:, None]
    return (a + (b - a) * nodes[None, :]).ravel()


def _newton(surface: NurbsSurface, pcurve, target: np.ndarray, s: np.ndarray, lo: float, hi: float,
            steps: int) -> np.ndarray:
    """Gauss-Newton on ``|S(pc(s)) - target|`` (numpy, vectorised), keeping improvements.

    The slope d S(pc(s)) / ds is a central difference of the exact values
    (precomputed-row evaluation): a slope error only slows the iteration,
    it does not move the point it converges to.  (JAX op by op was 50 s of
    a 4-face model's set-up.)
    """
    P = np.asarray(surface.control_points).reshape(-1, 3)
    C = np.asarray(pcurve.control_points)

    def point(s):
        idx, val = curve_rows(pcurve, s)
        uv = apply_rows(idx, val, C)
        idx, val = surface_rows(surface, uv[:, 0], uv[:, 1])
        return apply_rows(idx, val, P)

    h = 1e-7 * max(hi - lo, 1e-300)

    def gap_and_slope(s):
        a, b = np.clip(s - h, lo, hi), np.clip(s + h, lo, hi)
        slope = (point(b) - point(a)) / np.where(b > a, b - a, 1.0)[:, None]
        return point(s) - target, slope

    g, slope = gap_and_slope(s)
    for _ in range(steps):
        den = np.sum(slope * slope, -1)
        step = np.where(den > 0, -np.sum(g * slope, -1) / np.where(den > 0, den, 1.0), 0.0)
        s_new = np.clip(s + step, lo, hi)
        g_new, slope_new = gap_and_slope(s_new)
        better = np.linalg.norm(g_new, axis=-1) < np.linalg.norm(g, axis=-1)
        s = np.where(better, s_new, s)
        g = np.where(better[:, None], g_new, g)
        slope = np.where(better[:, None], slope_new, slope)
    return s


def sides_of(brep: BRep, face: int, surface: NurbsSurface, per_span: int, n_arc: int, per_cell: int,
             newton_steps: int, edges=None) -> list[Side]:
    """Test points of every shared, non-degenerate edge used by ``face`` (``surface``: its surface);
    ``edges``: only those edges (None: all)."""
    out = []
    for loop in brep.faces[face].loops:
        for co in loop.coedges:
            e = brep.edges[co.edge]
            if e.degenerate or not e.is_shared or e.curve is None:
                continue
            if edges is not None and co.edge not in edges:
                continue
            lo, hi = e.range
            t = np.unique(np.concatenate([
                edge_test_parameters(brep, co.edge, per_span, n_arc),
                _cell_parameters(surface, co.pcurve, lo, hi, per_cell),
            ]))
            idx, val = curve_rows(e.curve, t)
            target = apply_rows(idx, val, np.asarray(e.curve.control_points))
            s = t.copy()
            if newton_steps:
                s = _newton(surface, co.pcurve, target, s, lo, hi, newton_steps)
            idx, val = curve_rows(co.pcurve, s)
            uv = apply_rows(idx, val, np.asarray(co.pcurve.control_points))
            out.append(Side(co.edge, t, s, uv))
    return out


def _between(t: np.ndarray, fractions=(0.25, 0.5, 0.75)) -> np.ndarray:
    a, b = t[:-1, None], t[1:, None]
    return (a + (b - a) * np.asarray(fractions)[None, :]).ravel()


def _uv_on(brep: BRep, face: int, edge: int, t: np.ndarray, which: int) -> np.ndarray:
    refs = [r for r in brep.edges[edge].coedges if r.face == face]
    pc = brep.coedge(refs[which]).pcurve
    idx, val = curve_rows(pc, t)
    return apply_rows(idx, val, np.asarray(pc.control_points))


def _stack_rows(surface, sides, edge_offset, edge_curves):
    """R rows at the sides' uv and E rows (global indices) at the sides' t."""
    uv = np.concatenate([s.uv for s in sides])
    r_idx, r_val = surface_rows(surface, uv[:, 0], uv[:, 1])
    e_idx, e_val = [], []
    for s in sides:
        i, v = curve_rows(edge_curves[s.edge], s.t)
        e_idx.append(i + edge_offset[s.edge])
        e_val.append(v)
    width = max(i.shape[1] for i in e_idx)
    e_idx = np.concatenate([np.pad(i, ((0, 0), (0, width - i.shape[1])), constant_values=i[0, 0])
                            for i in e_idx])
    e_val = np.concatenate([np.pad(v, ((0, 0), (0, width - v.shape[1]))) for v in e_val])
    return r_idx, r_val, e_idx, e_val


def _dense(idx, val, n):
    rows = np.repeat(np.arange(idx.shape[0]), idx.shape[1])
    return sparse.csr_matrix((val.ravel(), (rows, idx.ravel())), shape=(idx.shape[0], n))


GAMMA_MODES = ("mean", "weighted")


def _normalized(r_idx, r_val):
    """Basis values divided by the mean non-zero value of their row (test point)."""
    nnz = np.maximum((r_val > 0).sum(1, keepdims=True), 1)
    mean = r_val.sum(1, keepdims=True) / nnz
    return r_val / np.where(mean > 0, mean, 1.0)


def _select(r_idx, r_val, n, frozen=(), gamma: str = "mean"):
    """The unknowns, their weights, and the spreading targets.

    ``gamma="mean"`` (the paper's threshold): the unknowns are the control
    points whose normalized basis value (basis value over the mean non-zero
    value at that test point) is at least 1 at some test point, all with
    weight 1.  ``gamma="weighted"``: every control point whose basis value is
    non-zero at some test point, weighted by its largest normalized basis
    value capped at 1 -- the paper's points keep weight 1, a point that only
    grazes the test points gets a small one (see `build_problem`).

    Spreading targets: the control points with no basis value at any test
    point, so the spreading cannot reopen the gaps the solve closed (moving
    points that touch the test points left 20x the least-squares residual
    there on the filleted box).  ``frozen`` control points are neither (they
    keep the morph).
    """
    if gamma not in GAMMA_MODES:
        raise ValueError(f"gamma must be one of {GAMMA_MODES}, got {gamma!r}")
    normalized = _normalized(r_idx, r_val)
    touched = np.unique(r_idx[r_val != 0])
    others = np.setdiff1d(np.arange(n), touched)
    frozen = np.asarray(frozen, dtype=int)
    if gamma == "mean":
        chosen = np.unique(r_idx[normalized >= 1.0 - 1e-12])
        chosen = np.setdiff1d(chosen, frozen)
        weights = np.ones(chosen.size)
    else:
        chosen = np.setdiff1d(touched, frozen)
        best = np.zeros(n)
        np.maximum.at(best, r_idx.ravel(), normalized.ravel())
        weights = np.minimum(best[chosen], 1.0)
    return chosen, weights, np.setdiff1d(others, frozen)


def touching(surface: NurbsSurface, sides: list[Side]) -> np.ndarray:
    """The control points (flattened indices) whose basis function is non-zero at some of the
    sides' test points: those whose support reaches the edges (every knot cell the p-curves
    cross has test points)."""
    if not sides:
        return np.zeros(0, dtype=int)
    uv = np.concatenate([s.uv for s in sides])
    idx, val = surface_rows(surface, uv[:, 0], uv[:, 1])
    return np.unique(idx[val != 0])


def build_problem(face: int, surface: NurbsSurface, sides: list[Side], edge_offset: dict,
                  edge_curves: dict, rcond: float, frozen=(), gamma: str = "mean") -> FaceProblem:
    """The G0 problem of one face; ``frozen`` control points keep the morph (not in Gamma, not
    spread to).

    The correction ``x`` of the unknowns is the weighted minimum-norm least-squares solution of
    ``B x = r``: with ``x = W y`` (``W`` the weights of `_select`), ``y`` is the minimum-norm
    solution of ``B W y = r`` (truncated SVD, relative cutoff ``rcond``).  A control point with a
    small weight -- one that barely reaches the test points, such as a corner point of a trimmed
    face outside its trimming loop -- can then only take a small part of the correction, which
    the plain minimum-norm solution over every touching point would blow up (1e4 model units on
    the filleted box's top face).
    """
    n = surface.control_points.shape[0] * surface.control_points.shape[1]
    r_idx, r_val, e_idx, e_val = _stack_rows(surface, sides, edge_offset, edge_curves)
    chosen, weights, others = _select(r_idx, r_val, n, frozen, gamma)
    B = _dense(r_idx, r_val, n)[:, chosen].toarray() * weights
    u, sv, vt = np.linalg.svd(B, full_matrices=False)
    keep = sv > rcond * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.shape, bool)
    pinv = weights[:, None] * ((vt[keep].T / sv[keep]) @ u[:, keep].T)
    return FaceProblem(face, r_idx, r_val, e_idx, e_val, chosen, others, pinv, int(keep.sum()))


# -- the refinement policy -------------------------------------------------------------


def _probe_fields(points: np.ndarray, centre: np.ndarray, half: float) -> np.ndarray:
    """Smooth scalar probe displacements: monomials of degree 2-4 in normalised coordinates."""
    x = (np.asarray(points) - centre) / half
    cols = []
    for a in range(5):
        for b in range(5 - a):
            for c in range(5 - a - b):
                if 2 <= a + b + c <= 4:
                    cols.append(x[:, 0] ** a * x[:, 1] ** b * x[:, 2] ** c)
    return np.stack(cols, 1)


def _probe(brep, face, surface, sides, checks, edge_offset, edge_curves, all_q, centre, half, rcond,
           gamma="mean"):
    """Worst repaired/unrepaired probe-gap ratio between test points, and where it is too large.

    ``gamma="weighted"``: the probes move the edge curves' control points by smooth fields and
    keep the face, which must follow any smooth move of its boundary (the gap a morph opens at
    a trimmed face that it left, or moved differently).  ``gamma="mean"`` (the paper's set, kept
    as it was measured before the weighted mode existed): the face's control points move by the
    same fields as the edges', which probes only the mismatch of sampling one field at two sets
    of control points.  On the planar caps of the lofted wing that ratio stays near 5e-3
    however far the cap is refined, while the edge-only ratio of the weighted mode falls with
    refinement (1e-3 at 2 spans, 2e-5 at 32), as the repaired gaps of real morphs do.
    """
    prob = build_problem(face, surface, sides, edge_offset, edge_curves, rcond, gamma=gamma)
    fq = _probe_fields(all_q, centre, half)
    n = surface.control_points.shape[0] * surface.control_points.shape[1]
    if gamma == "mean":
        fp = _probe_fields(np.asarray(surface.control_points).reshape(-1, 3), centre, half)
    else:
        fp = np.zeros((n, fq.shape[1]))
    r = apply_rows(prob.r_idx, prob.r_val, fp) - apply_rows(prob.e_idx, prob.e_val, fq)
    dg = -prob.pinv @ r
    v_idx, v_val, ve_idx, ve_val = _stack_rows(surface, checks, edge_offset, edge_curves)
    before = apply_rows(v_idx, v_val, fp) - apply_rows(ve_idx, ve_val, fq)
    corr = np.zeros_like(fp)
    corr[prob.gamma] = dg
    after = before + apply_rows(v_idx, v_val, corr)
    scale = np.abs(before).max(0)
    size = np.abs(fp if gamma == "mean" else fq).max()
    live = scale > 1e-12 * max(1.0, float(size))
    if not live.any():
        return 0.0, np.zeros(before.shape[0])
    ratio = np.abs(after[:, live]) / scale[live]
    return float(ratio.max()), ratio.max(1)


RCOND = {"weighted": 1e-6, "mean": 1e-6}  # default relative cutoffs of the pseudo-inverse


def probe_face(brep: BRep, face: int, surface: NurbsSurface, *, per_span: int, n_arc: int,
               per_cell: int, rcond: float, edge_offset: dict, edge_curves: dict,
               all_q: np.ndarray, centre: np.ndarray, half: float, gamma: str = "mean"):
    """``(ratio, per_point, uv)``: the probe of `_probe` on ``surface``, at points between the
    test points ``uv``."""
    sides = sides_of(brep, face, surface, per_span, n_arc, per_cell, newton_steps=0)
    checks = [Side(sd.edge, t, t, _uv_on(brep, face, sd.edge, t, 0)) for sd, t in
              ((sd, _between(sd.t)) for sd in sides)]
    # a seam: the second use of the edge takes the second p-curve
    seen: dict[int, int] = {}
    fixed = []
    for sd, ck in zip(sides, checks):
        k = seen.get(sd.edge, 0)
        seen[sd.edge] = k + 1
        fixed.append(ck if k == 0 else Side(ck.edge, ck.t, ck.t, _uv_on(brep, face, ck.edge, ck.t, k)))
    uv = np.concatenate([c.uv for c in fixed])
    ratio, per_point = _probe(brep, face, surface, sides, fixed, edge_offset, edge_curves, all_q,
                              centre, half, rcond, gamma)
    return ratio, per_point, uv


#: A vertex image becomes a knot only this far (a fraction of the domain's width) from every other
#: knot.  Closer, it makes a knot span so short that the least squares is nearly rank deficient: on
#: the ONERA M6 domain STEP a planar trailing-edge strip got a span of 1e-3 of its width next to its
#: root vertex, singular values down to 3e-10 of the largest, and corrections of 234 mm for a morph
#: of 0.03 mm; at 2 % the same morph is corrected by at most 0.93 times the morph and closes to
#: 2e-8 of the diagonal.
VERTEX_KNOT_GAP = 0.02


def _insert_values(kv: KnotVector, values, min_gap: float = 1e-3) -> KnotVector:
    """``kv`` with the interior ``values`` added as knots, each value more than ``min_gap`` times
    the domain's width away from every knot already there (or just added)."""
    lo, hi = kv.domain
    width = hi - lo
    existing = sorted(set(kv.knots))
    new = []
    for x in sorted(set(float(v) for v in values)):
        if not lo < x < hi:
            continue
        if min(abs(x - k) for k in existing + new) <= min_gap * width:
            continue
        new.append(x)
    if not new:
        return kv
    knots = tuple(sorted(kv.knots + tuple(new)))
    return KnotVector(knots, kv.degree, kv.n + len(new))


def _span_midpoints(kv: KnotVector, u: np.ndarray) -> list[float]:
    k = np.asarray(kv.knots)
    s = np.unique(spans(u, kv.knots, kv.degree, kv.n))
    return [0.5 * (k[i] + k[i + 1]) for i in s]


def refine_face(brep: BRep, face: int, *, reduction: float, min_degree: int, max_rounds: int,
                max_control_points: int,
                per_span: int, n_arc: int, per_cell: int, rcond: float, edge_offset: dict,
                edge_curves: dict, all_q: np.ndarray, centre: np.ndarray, half: float,
                gamma: str = "mean") -> tuple[NurbsSurface, FaceRefinement]:
    """Refine the reference surface of ``face`` until probe gaps shrink by ``reduction``."""
    original = brep.faces[face].surface.clamped()
    surface = original

    def check(s):
        return probe_face(brep, face, s, per_span=per_span, n_arc=n_arc,
                          per_cell=per_cell, rcond=rcond, edge_offset=edge_offset,
                          edge_curves=edge_curves, all_q=all_q, centre=centre, half=half,
                          gamma=gamma)

    ratio0, per_point, uv = check(surface)
    ratio = ratio0
    kv_u, kv_v = surface.knot_vector_u, surface.knot_vector_v
    rounds = 0
    best = (surface, ratio)
    while ratio > reduction and rounds < max_rounds:
        rounds += 1
        previous = (surface, ratio)
        if rounds == 1:
            kv_u = elevated_knot_vector(kv_u, max(0, min_degree - kv_u.degree))
            kv_v = elevated_knot_vector(kv_v, max(0, min_degree - kv_v.degree))
            # the images of the edges' end points (vertices) become knots
            ends = []
            for loop in brep.faces[face].loops:
                for co in loop.coedges:
                    e = brep.edges[co.edge]
                    lo, hi = e.range
                    idx, val = curve_rows(co.pcurve, np.array([lo, hi]))
                    ends.append(apply_rows(idx, val, np.asarray(co.pcurve.control_points)))
            ends = np.concatenate(ends)
            kv_u = _insert_values(kv_u, ends[:, 0], VERTEX_KNOT_GAP)
            kv_v = _insert_values(kv_v, ends[:, 1], VERTEX_KNOT_GAP)
        else:
            bad = per_point > reduction
            kv_u = _insert_values(kv_u, _span_midpoints(kv_u, uv[bad, 0]))
            kv_v = _insert_values(kv_v, _span_midpoints(kv_v, uv[bad, 1]))
        if kv_u.n * kv_v.n > max_control_points:
            break
        surface = refine_surface(original, kv_u, kv_v)
        ratio, per_point, uv = check(surface)
        if gamma == "mean":
            if ratio > previous[1] and rounds > 1:  # refinement made it worse: keep the last one
                best = previous
                break
            best = (surface, ratio)
        elif ratio < best[1]:
            # weighted: a round that inserts only a few knots can make the probe slightly worse
            # before the next one makes it better (the planar caps of the lofted wing): keep
            # refining, and keep the best surface seen
            best = (surface, ratio)
    surface, ratio = best
    (u0, u1), (v0, v1) = original.domain
    uu, vv = np.meshgrid(np.linspace(u0, u1, 23), np.linspace(v0, v1, 23), indexing="ij")
    uu, vv = uu.ravel(), vv.ravel()
    values = [apply_rows(*surface_rows(x, uu, vv), np.asarray(x.control_points).reshape(-1, 3))
              for x in (surface, original)]
    change = float(np.abs(values[0] - values[1]).max())
    base = original.knot_vector_u, original.knot_vector_v
    el_u = elevated_knot_vector(base[0], surface.degree_u - original.degree_u)
    el_v = elevated_knot_vector(base[1], surface.degree_v - original.degree_v)
    new_u = tuple(sorted(set(surface.knots_u) - set(el_u.knots)))
    new_v = tuple(sorted(set(surface.knots_v) - set(el_v.knots)))
    n0 = original.control_points.shape[0] * original.control_points.shape[1]
    n1 = surface.control_points.shape[0] * surface.control_points.shape[1]
    report = FaceRefinement(face, ((original.degree_u, original.degree_v),
                                   (surface.degree_u, surface.degree_v)),
                            new_u, new_v, (n0, n1), (ratio0, ratio), change, gamma)
    return surface, report


def _selection(reference: BRep, deformable, fixed) -> tuple[tuple[int, ...], tuple[int, ...], set[int]]:
    """``(deformable faces, junction edges, shared edges other than junctions)``."""
    chosen = select_deformable(reference, deformable)
    junctions: tuple[int, ...] = ()
    if fixed is not None:
        kept = select_fixed(reference, fixed)
        if not kept:
            raise ValueError("fixed: no face selected (None: no junctions)")
        both = sorted(set(kept) & set(chosen))
        if deformable is not None and both:
            raise ValueError(f"fixed: faces {both} are also deformable")
        chosen = tuple(f for f in chosen if f not in kept)
        junctions = junction_edges(reference, kept)
        if not junctions:
            raise ValueError("fixed: no edge joins a fixed face to a deformable face")
    return chosen, junctions, set(reference.shared_edges()) - set(junctions)
