r"""`G1Repair`: restore tangent-plane (G1) continuity on edges that were smooth in the
reference model, keeping G0 (the paper, section 3.2, eq. 7).

Unknowns.  For every deformable face next to a selected edge, the corrections
$X$ of the control points that the test points see: those with a non-zero
rational basis value at a G0 test point of any of the face's shared edges, or a
non-zero value or first derivative at a G1 test point (the boundary rows and
the next row inward).  Edge curves are not moved.

G0 constraints (linear).  With $R$ the face's basis rows at the G0 test points
(the ones `G0Repair` uses, ``sides_of``), $E$ the edge curves' rows there and the
residual in displacement form $r = R(\hat P - P) - E(\hat Q - Q)$,

$$R_{:,U}\,X = -r$$

in the least-squares sense: with the SVD $R_{:,U} = U_k S_k V_k^T$ (relative
cutoff ``rcond``), $A X = c$ with $A = V_k^T$ (orthonormal rows) and
$c = -S_k^{-1} U_k^T r$.  So G1Repair contains its own G0 repair of those
faces (against the morphed edge curves) and may be applied to a morphed model
directly or after `G0Repair` (then $r$ is already at round-off and the
constraints only keep it there).

G1 objective (nonlinear).  At test points $t$ on each selected edge, with the
oriented unit normals $n_a, n_b$ of the two faces at their p-curve points,

$$\min_X \tfrac12 \sum_t w_t^2 \,\|n_a \times n_b - (n_a \times n_b)_{\rm ref}\|^2
        + \tfrac12 \frac{\lambda}{L^2} \|X\|^2 \quad\text{s.t.}\quad A X = c,$$

$|n_a \times n_b| = \sin\theta$ (scale-free), $w_t = 1/\sqrt{N_T}$, $L$ the
reference diagonal and $\lambda$ = ``regularization`` (Tikhonov: directions
that do not change any normal stay put).  The reference term keeps the
reference's own round-off mismatch, so a zero morph changes nothing
(``target="tangent"`` drops it).

Backends (``backend=``):

* ``"nullspace"`` (default, no jaxopt): $X = A^T c + L N z$ with $N$ an
  orthonormal basis of $\ker A$; $z$ by `optimistix` Gauss-Newton on the
  residual $(w\,(n_a \times n_b - \cdot_{\rm ref}),\ \sqrt\lambda\, z)$,
  differentiated by `ImplicitAdjoint` (forward and reverse mode).
* ``"jaxopt"``: Gauss-Newton steps, each an equality-constrained QP
  (`jaxopt.EqualityConstrainedQP`, dense KKT solve), under a `jax.custom_jvp`
  whose rule solves the KKT system of the converged solution (exact Hessian
  of the objective) for the tangent.  jaxopt lives in `_g1_jaxopt` only.

Spreading.  The corrections are spread to the face's remaining control points
(those no test point sees, so the constraints and the normals at the test
points are unchanged) by a Wendland-C0 RBF centred at the unknowns with
$\sigma = 4 \max \|X\|$ per face, as `G0Repair` does.

Notes:
    A face needs control points inside its boundary rows to turn its tangent
    plane: a bilinear 2 x 2 patch between two G1 edges has none (every point
    is fixed by G0), so refine such faces first (degree elevation / knot
    insertion, `jaxmorph.nurbs.refine_surface`).  At a vertex the normals of
    both faces are fixed by the (unmoved) edge curves through it; a morph
    that breaks G1 there cannot be repaired by this step.  G0 between the
    test points is kept exactly where a face's boundary is an iso-line with
    at least ``degree + 1`` test points per knot cell (``per_cell``).
"""

from __future__ import annotations

import importlib.util

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ..brep import BRep, edge_test_parameters
from ..nurbs import NurbsSurface, local_basis_derivatives_numpy
from ..rbf import kernel_function
from . import _g1_nullspace
from ._basis import apply_rows, curve_rows, spans, surface_rows
from ._setup import check_like_reference, select_deformable, sides_of

__all__ = ["G1Repair", "basis_with_derivatives", "surface_derivative_rows"]

BACKENDS = ("nullspace", "jaxopt")
# basis values (and derivatives, relative to the largest in their row) below this count as zero
# when choosing the unknowns: the p-curve points are a round-off off the domain ends
_TINY = 1e-10
_GAUSS = {k: 0.5 * (np.polynomial.legendre.leggauss(k)[0] + 1.0) for k in range(1, 9)}


# -- static helpers (numpy) --------------------------------------------------------------


def basis_with_derivatives(u, knots, degree: int):
    """``(span, N, N')``: the non-zero basis functions and their first derivatives (numpy)."""
    return local_basis_derivatives_numpy(u, knots, degree)


def surface_derivative_rows(surface: NurbsSurface, u, v):
    """``(idx, R, R_u, R_v)``: rows of the rational basis and its first derivatives at ``(u, v)``.

    ``idx`` ``(N, (p+1)(q+1))`` indexes the flattened control points (as
    `surface_rows`); ``S = sum R P``, ``S_u = sum R_u P``, ``S_v = sum R_v P``
    with the surface's (fixed) weights.
    """
    u = np.asarray(u, dtype=np.float64).ravel()
    v = np.asarray(v, dtype=np.float64).ravel()
    p, q = surface.degree_u, surface.degree_v
    nv = surface.control_points.shape[1]
    su, bu, du = basis_with_derivatives(u, surface.knots_u, p)
    sv, bv, dv = basis_with_derivatives(v, surface.knots_v, q)
    iu = su[:, None] - p + np.arange(p + 1)[None, :]
    iv = sv[:, None] - q + np.arange(q + 1)[None, :]
    idx = (iu[:, :, None] * nv + iv[:, None, :]).reshape(u.size, -1)

    def outer(a, b):
        return (a[:, :, None] * b[:, None, :]).reshape(u.size, -1)

    w = np.ones(idx.shape) if surface.weights is None else np.asarray(surface.weights).reshape(-1)[idx]
    a0, au, av = outer(bu, bv) * w, outer(du, bv) * w, outer(bu, dv) * w
    W, Wu, Wv = (x.sum(1, keepdims=True) for x in (a0, au, av))
    return idx, a0 / W, (au * W - a0 * Wu) / W**2, (av * W - a0 * Wv) / W**2


def _cell_points(surface: NurbsSurface, pcurve, lo: float, hi: float, per_cell: int,
                 samples: int = 2048) -> np.ndarray:
    """Gauss points in every stretch of ``t`` over which the p-curve stays in one knot cell."""
    t = np.linspace(lo, hi, samples + 1)
    uv = apply_rows(*curve_rows(pcurve, t), np.asarray(pcurve.control_points))
    nu, nv = surface.control_points.shape[:2]
    cell = (spans(uv[:, 0], surface.knots_u, surface.degree_u, nu) * (nv + 1)
            + spans(uv[:, 1], surface.knots_v, surface.degree_v, nv))
    change = np.nonzero(np.diff(cell))[0]
    bounds = np.concatenate([[lo], 0.5 * (t[change] + t[change + 1]), [hi]])
    a, b = bounds[:-1, None], bounds[1:, None]
    return (a + (b - a) * _GAUSS[per_cell][None, :]).ravel()


def _unit_normals_np(du, dv, sign):
    n = np.cross(du, dv) * sign
    norm = np.linalg.norm(n, axis=-1)
    scale = np.linalg.norm(du, axis=-1) * np.linalg.norm(dv, axis=-1)
    ok = norm > 1e-10 * np.maximum(scale, 1e-300)
    return n / np.where(ok, norm, 1.0)[:, None], ok


def _pad_rows(idx, vals, width, fill):
    pad = width - idx.shape[1]
    return (np.pad(idx, ((0, 0), (0, pad)), constant_values=fill),
            [np.pad(v, ((0, 0), (0, pad))) for v in vals])


# -- traced helpers ----------------------------------------------------------------------


def _rows(idx: Array, val: Array, x: Array) -> Array:
    """``sum_k val[:, k] * x[idx[:, k]]`` written out over k."""
    out = val[:, 0, None] * x[idx[:, 0]]
    for k in range(1, idx.shape[1]):
        out = out + val[:, k, None] * x[idx[:, k]]
    return out


def _unit_normal(du, dv, sign, valid):
    n = jnp.cross(du, dv) * sign[:, None]
    n2 = jnp.sum(n * n, axis=-1, keepdims=True)
    safe = jnp.where(valid[:, None], n2, 1.0)
    return jnp.where(valid[:, None], n / jnp.sqrt(safe), 0.0)


def _derivatives(P, g1):
    """``(S_u, S_v)`` of side a and of side b at the G1 test points: ``(4, T, 3)``."""
    ia, ua, va, ib, ub, vb = g1[:6]
    return jnp.stack([_rows(ia, ua, P), _rows(ia, va, P), _rows(ib, ub, P), _rows(ib, vb, P)])


def _mismatch(S, sa, sb, valid):
    """``n_a x n_b`` (``(T, 3)``) from the derivatives ``S`` of `_derivatives`."""
    na = _unit_normal(S[0], S[1], sa, valid)
    nb = _unit_normal(S[2], S[3], sb, valid)
    return jnp.cross(na, nb)


def g1_residual(x: Array, theta: Array, data) -> Array:
    """The weighted G1 residual (flat) at corrections ``x`` of the unknowns.

    ``theta``: the derivatives of the uncorrected faces at the test points
    (`_derivatives`, ``(4, T, 3)``); ``data``: the dense derivative rows ``G``
    on the unknowns, orientation signs, valid-point mask, weights and the
    reference mismatch.  ``G`` is ``(4, T, u)`` for corrections ``x = X.reshape(-1)``
    of ``u`` points, or ``(4, T, 3, z)`` for ``z`` reduced coordinates (`_g1_nullspace`).
    """
    G, sa, sb, valid, weight, reference = data
    if G.ndim == 3:
        S = theta + jnp.einsum("ktu,uj->ktj", G, x.reshape(-1, 3))
    else:
        S = theta + jnp.einsum("ktjz,z->ktj", G, x)
    return ((_mismatch(S, sa, sb, valid) - reference) * weight[:, None]).reshape(-1)


def _squared_distances(x: Array, y: Array) -> Array:
    r2 = 0.0
    for q in range(3):
        r2 = r2 + (x[:, q, None] - y[None, :, q]) ** 2
    return r2


def _spread(P, dU, u_idx, u_face, o_idx, o_face, n_faces):
    """Wendland-C0 spreading of the corrections ``dU`` to the other control points, face by face."""
    s2 = jax.ops.segment_max(jnp.sum(dU * dU, axis=-1), u_face, num_segments=n_faces)
    s2 = jnp.maximum(s2, 0.0)
    moved = s2 > 0
    sigma = jnp.where(moved, 4.0 * jnp.sqrt(jnp.where(moved, s2, 1.0)), 1.0)
    phi = kernel_function("wendland_c0")
    XU, XO = P[u_idx], P[o_idx]
    same = u_face[:, None] == u_face[None, :]
    A = jnp.where(same, phi(_squared_distances(XU, XU), sigma[u_face][:, None]), 0.0)
    A = A + 1e-12 * jnp.eye(XU.shape[0])  # coincident control points stay solvable
    K = jnp.where(o_face[:, None] == u_face[None, :],
                  phi(_squared_distances(XO, XU), sigma[o_face][:, None]), 0.0)
    dO = jnp.where(moved[o_face][:, None], K @ jnp.linalg.solve(A, dU), 0.0)
    return P.at[u_idx].add(dU).at[o_idx].add(dO)


# -- the module ---------------------------------------------------------------------------


class G1Repair(eqx.Module):
    """G1 repair of morphed B-Reps on the edges that are smooth in the reference, built once.

    Args:
        reference: the reference `BRep` (for use after `G0Repair`, its
            ``G0Repair.reference``).
        deformable: faces that may be corrected: None (all), face numbers or a
            predicate ``f(index, face) -> bool``.  An edge is repaired when
            one of its two faces is deformable.
        angle_threshold_degrees: an edge is G1 in the reference when the
            angle between its faces' normals is at most this at every G1 test
            point.
        backend: ``"nullspace"`` (optimistix, no jaxopt) or ``"jaxopt"``.
        target: ``"reference"``: restore the reference's own normal mismatch
            (round-off on truly tangent edges; a zero morph changes nothing,
            bit for bit), or ``"tangent"``: drive ``n_a x n_b`` to zero, also
            on edges the reference had a little off (up to the threshold).
        regularization: the Tikhonov weight lambda (see the module docstring).
        per_span, n_arc: test-point density on the G1 edges
            (``edge_test_parameters``); ``per_cell``: Gauss points per knot
            cell of either face that a G1 edge crosses.
        g0_per_span, g0_n_arc, g0_per_cell, newton_steps: the G0 test points
            (``sides_of``, as `G0Repair`; by default without the Newton
            refinement of the p-curve parameters, which moves them by the
            model's tolerance only and takes seconds).
        rcond: relative singular-value cutoff of the G0 constraint rows.
        rtol, atol: Gauss-Newton convergence on the reduced unknowns (scaled
            by the diagonal; optimistix's Cauchy test).  The jaxopt backend
            stops when no component of a step exceeds ``max(rtol, atol)``
            times the diagonal (its single step test; ``atol`` was ignored
            there before).
        max_steps: Gauss-Newton steps at most.
        throw: raise (``eqx.error_if``) when Gauss-Newton does not converge.

    Attributes:
        edges: the G1 edges repaired; ``faces``: the faces corrected.
        reference_angles: per repaired edge, the largest reference angle
            (degrees) at its test points; ``n_test_points``: their number.
        n_unknowns, n_free: control points corrected; free directions left
            after the constraints (scalars).

    Calling it on a morphed copy of ``reference`` returns the repaired `BRep`;
    it is a pure function of the arrays (jit, jacfwd and vjp work through it).
    """

    reference: BRep
    P_ref: Float[Array, "n 3"]
    Q_ref: Float[Array, "m 3"]
    r0_idx: Int[Array, "t k"]
    r0_val: Float[Array, "t k"]
    e0_idx: Int[Array, "t ke"]
    e0_val: Float[Array, "t ke"]
    con_map: Float[Array, "c t"]
    con_rows: Float[Array, "c u"]
    null: Float[Array, "u z"]
    unknown: Int[Array, " u"]
    u_face: Int[Array, " u"]
    others: Int[Array, " o"]
    o_face: Int[Array, " o"]
    g1_rows: tuple
    g1_dense: Float[Array, "4 s u"]
    g1_reduced: Float[Array, "4 s 3 z"]
    g1_weight: Float[Array, " s"]
    faces: tuple[int, ...] = eqx.field(static=True)
    all_faces: tuple[int, ...] = eqx.field(static=True)
    edges: tuple[int, ...] = eqx.field(static=True)
    g0_edges: tuple[int, ...] = eqx.field(static=True)
    reference_angles: tuple[float, ...] = eqx.field(static=True)
    n_test_points: tuple[int, ...] = eqx.field(static=True)
    n_unknowns: int = eqx.field(static=True)
    n_free: int = eqx.field(static=True)
    backend: str = eqx.field(static=True)
    target: str = eqx.field(static=True)
    regularization: float = eqx.field(static=True)
    scale: float = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    throw: bool = eqx.field(static=True)

    def __init__(self, reference: BRep, deformable=None, *, angle_threshold_degrees: float = 1.0,
                 backend: str = "nullspace", target: str = "reference", regularization: float = 1e-6,
                 per_span: int = 4, n_arc: int = 24, per_cell: int = 4, g0_per_span: int = 4,
                 g0_n_arc: int = 24, g0_per_cell: int = 4, newton_steps: int = 0, rcond: float = 1e-10,
                 rtol: float = 1e-12, atol: float = 1e-14, max_steps: int = 50, throw: bool = True):
        if not isinstance(reference, BRep):
            raise ValueError(f"reference must be a BRep, got {type(reference).__name__}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "jaxopt" and importlib.util.find_spec("jaxopt") is None:
            raise ValueError("backend='jaxopt' needs the jaxopt package (pip install jaxopt)")
        if target not in ("reference", "tangent"):
            raise ValueError(f"target must be 'reference' or 'tangent', got {target!r}")
        if not 0 <= angle_threshold_degrees < 90:
            raise ValueError(f"angle_threshold_degrees must be in [0, 90), got {angle_threshold_degrees}")
        if not regularization > 0:
            raise ValueError(f"regularization must be positive, got {regularization}")
        for name, value in (("per_cell", per_cell), ("g0_per_cell", g0_per_cell)):
            if value not in range(1, 9):
                raise ValueError(f"{name} must be 1 to 8, got {value}")
        chosen = set(select_deformable(reference, deformable))
        self.scale = max(float(reference.diagonal), 1e-300)
        surfaces = [f.surface for f in reference.faces]

        # 1. the G1 edges: matched test points, derivative rows, reference angles
        candidates = []
        for e in reference.shared_edges():
            edge = reference.edges[e]
            if edge.curve is None or len(edge.coedges) != 2:
                continue
            if not any(ref.face in chosen for ref in edge.coedges):
                continue
            lo, hi = edge.range
            t = [edge_test_parameters(reference, e, per_span, n_arc)]
            for ref in edge.coedges:
                t.append(_cell_points(surfaces[ref.face], reference.coedge(ref).pcurve, lo, hi, per_cell))
            t = np.unique(np.concatenate(t))
            sides = []
            for ref in edge.coedges:
                pc = reference.coedge(ref).pcurve
                uv = apply_rows(*curve_rows(pc, t), np.asarray(pc.control_points))
                idx, _, ru, rv = surface_derivative_rows(surfaces[ref.face], uv[:, 0], uv[:, 1])
                pts = np.asarray(surfaces[ref.face].control_points).reshape(-1, 3)
                sign = -1.0 if reference.faces[ref.face].reversed else 1.0
                n, ok = _unit_normals_np(apply_rows(idx, ru, pts), apply_rows(idx, rv, pts), sign)
                sides.append((ref.face, idx, ru, rv, sign, n, ok))
            ok = sides[0][6] & sides[1][6]
            if not ok.any():
                continue
            cos = np.clip(np.sum(sides[0][5] * sides[1][5], -1), -1.0, 1.0)
            angle = float(np.degrees(np.arccos(cos[ok])).max())
            if angle <= angle_threshold_degrees:
                candidates.append((e, sides, ok, angle))

        edges = tuple(c[0] for c in candidates)
        faces = tuple(sorted({s[0] for c in candidates for s in c[1]} & chosen))
        all_faces = tuple(sorted({s[0] for c in candidates for s in c[1]}))
        offset, start = {}, 0
        for f in all_faces:
            offset[f] = start
            start += surfaces[f].control_points.shape[0] * surfaces[f].control_points.shape[1]
        n_points = start
        self.P_ref = jnp.asarray(np.concatenate(
            [np.asarray(surfaces[f].control_points).reshape(-1, 3) for f in all_faces])
            if all_faces else np.zeros((0, 3)))

        # 2. G0 rows of the corrected faces (the test points of G0Repair)
        face_sides = {f: sides_of(reference, f, surfaces[f], g0_per_span, g0_n_arc, g0_per_cell,
                                  newton_steps) for f in faces}
        g0_edges = tuple(sorted({s.edge for sd in face_sides.values() for s in sd}))
        q_offset, start = {}, 0
        for e in g0_edges:
            q_offset[e] = start
            start += reference.edges[e].curve.control_points.shape[0]
        n_q = start
        self.Q_ref = jnp.asarray(np.concatenate(
            [np.asarray(reference.edges[e].curve.control_points) for e in g0_edges] + [np.zeros((1, 3))]))
        r0, e0 = {}, {}
        support = {f: set() for f in faces}  # value support at the G0 test points
        directions = {f: {} for f in faces}  # derivative support at the G1 test points: normal sums
        for f in faces:
            sd = face_sides[f]
            if not sd:
                r0[f] = (np.zeros((0, 1), int), np.zeros((0, 1)))
                e0[f] = (np.zeros((0, 1), int), np.zeros((0, 1)))
                continue
            uv = np.concatenate([s.uv for s in sd])
            idx, val = surface_rows(surfaces[f], uv[:, 0], uv[:, 1])
            r0[f] = (idx, val)
            support[f].update(idx[val > _TINY].tolist())
            ei, ev = [], []
            for s in sd:
                i, v = curve_rows(reference.edges[s.edge].curve, s.t)
                ei.append(i + q_offset[s.edge])
                ev.append(v)
            width = max(i.shape[1] for i in ei)
            e0[f] = (np.concatenate([_pad_rows(i, [v], width, n_q)[0] for i, v in zip(ei, ev)]),
                     np.concatenate([_pad_rows(i, [v], width, n_q)[1][0] for i, v in zip(ei, ev)]))
        for _, sides, ok, _ in candidates:
            for f, idx, ru, rv, _, n, _ in sides:
                if f not in directions:
                    continue
                influence = (np.abs(ru) + np.abs(rv)) * ok[:, None]
                scale = np.maximum(np.abs(ru).max(1, keepdims=True), np.abs(rv).max(1, keepdims=True))
                live = (np.abs(ru) > _TINY * scale) | (np.abs(rv) > _TINY * scale)
                for t, k in zip(*np.nonzero(live)):
                    acc = directions[f].setdefault(int(idx[t, k]), np.zeros(3))
                    acc += influence[t, k] * n[t]

        # 3. unknowns, the others (spreading targets) and the constraints.  A control point
        # that only the derivatives see moves along its surface normal (its two tangential
        # components are constrained to zero: they would not turn any tangent plane).
        unknown, u_face, others, o_face = [], [], [], []
        g0_rows, g0_map, tangent_rows, nulls = [], [], [], []
        r0_idx, r0_val, e0_idx, e0_val = [], [], [], []
        n_u = 0
        for k, f in enumerate(faces):
            n_f = surfaces[f].control_points.shape[0] * surfaces[f].control_points.shape[1]
            U = np.array(sorted(support[f] | set(directions[f])), dtype=int)
            O = np.setdiff1d(np.arange(n_f), U)
            unknown.append(U + offset[f])
            u_face.append(np.full(U.size, k))
            others.append(O + offset[f])
            o_face.append(np.full(O.size, k))
            idx, val = r0[f]
            B = np.zeros((idx.shape[0], n_f))
            np.add.at(B, (np.repeat(np.arange(idx.shape[0]), idx.shape[1]), idx.ravel()), val.ravel())
            B = B[:, U]
            uu, sv, vt = np.linalg.svd(B, full_matrices=False) if B.size else (
                np.zeros((0, 0)), np.zeros(0), np.zeros((0, U.size)))
            keep = int((sv > rcond * sv[0]).sum()) if sv.size else 0
            rows_f = np.kron(vt[:keep], np.eye(3))  # on this face's flat (point, coordinate) unknowns
            g0_map.append((uu[:, :keep] / sv[:keep]).T)
            t_rows = []
            for j, point in enumerate(U):
                if point in support[f] or point not in directions[f]:
                    continue
                d = directions[f][point]
                d = d / max(np.linalg.norm(d), 1e-300)
                tangents = np.linalg.svd(d[None, :])[2][1:]  # two unit vectors orthogonal to d
                for tv in tangents:
                    row = np.zeros(3 * U.size)
                    row[3 * j:3 * j + 3] = tv
                    t_rows.append(row)
            t_rows = np.array(t_rows).reshape(-1, 3 * U.size)
            A_f = np.concatenate([rows_f, t_rows])
            null_f = np.linalg.svd(A_f, full_matrices=True)[2][A_f.shape[0]:].T if A_f.shape[0] \
                else np.eye(3 * U.size)
            g0_rows.append(rows_f)
            tangent_rows.append(t_rows)
            nulls.append(null_f)
            r0_idx.append(idx + offset[f])
            r0_val.append(val)
            e0_idx.append(e0[f][0])
            e0_val.append(e0[f][1])
            n_u += U.size

        def block_diag(blocks, rows=None, cols=None):
            rows = sum(b.shape[0] for b in blocks) if rows is None else rows
            cols = sum(b.shape[1] for b in blocks) if cols is None else cols
            out = np.zeros((rows, cols))
            i = j = 0
            for b in blocks:
                out[i:i + b.shape[0], j:j + b.shape[1]] = b
                i, j = i + b.shape[0], j + b.shape[1]
            return out

        self.unknown = jnp.asarray(np.concatenate(unknown) if unknown else np.zeros(0, int))
        self.u_face = jnp.asarray(np.concatenate(u_face) if u_face else np.zeros(0, int))
        self.others = jnp.asarray(np.concatenate(others) if others else np.zeros(0, int))
        self.o_face = jnp.asarray(np.concatenate(o_face) if o_face else np.zeros(0, int))
        # constraints A x = c on x = X.reshape(-1) (point, coordinate), orthonormal rows:
        # first the G0 rows of every face, then the tangential rows
        G0 = block_diag(g0_rows, cols=3 * n_u)
        col = 0
        tangential = np.zeros((sum(t.shape[0] for t in tangent_rows), 3 * n_u))
        row = 0
        for t, g in zip(tangent_rows, g0_rows):
            tangential[row:row + t.shape[0], col:col + t.shape[1]] = t
            row, col = row + t.shape[0], col + g.shape[1]
        self.con_rows = jnp.asarray(np.concatenate([G0, tangential]))
        # (-con_map @ r).reshape(-1) gives the G0 rows' right-hand side
        self.con_map = jnp.asarray(block_diag(g0_map) if faces else np.zeros((0, 0)))
        self.null = jnp.asarray(block_diag(nulls, cols=sum(n.shape[1] for n in nulls)) if faces
                                else np.zeros((0, 0)))
        n_free = self.null.shape[1]
        kr = max((i.shape[1] for i in r0_idx), default=1)
        ke = max((i.shape[1] for i in e0_idx), default=1)
        pad_p = max(n_points - 1, 0)
        self.r0_idx = jnp.asarray(np.concatenate([_pad_rows(i, [], kr, pad_p)[0] for i in r0_idx])
                                  if faces else np.zeros((0, 1), int))
        self.r0_val = jnp.asarray(np.concatenate([np.pad(v, ((0, 0), (0, kr - v.shape[1])))
                                                  for v in r0_val]) if faces else np.zeros((0, 1)))
        self.e0_idx = jnp.asarray(np.concatenate([_pad_rows(i, [], ke, n_q)[0] for i in e0_idx])
                                  if faces else np.zeros((0, 1), int))
        self.e0_val = jnp.asarray(np.concatenate([np.pad(v, ((0, 0), (0, ke - v.shape[1])))
                                                  for v in e0_val]) if faces else np.zeros((0, 1)))

        # 4. G1 rows (global indices), one row per matched test point
        kg = max((s[1].shape[1] for c in candidates for s in c[1]), default=1)
        cols = [[], [], [], [], [], [], [], [], []]
        for _, sides, ok, _ in candidates:
            for j, (f, idx, ru, rv, sign, _, _) in enumerate(sides):
                gi, (pu, pv) = _pad_rows(idx + offset[f], [ru, rv], kg, offset[f])
                cols[3 * j].append(gi)
                cols[3 * j + 1].append(pu)
                cols[3 * j + 2].append(pv)
                cols[6 + j].append(np.full(idx.shape[0], sign))
            cols[8].append(ok)
        if candidates:
            g1 = tuple(np.concatenate(c) for c in cols)
        else:
            g1 = (np.zeros((0, 1), int), np.zeros((0, 1)), np.zeros((0, 1)),
                  np.zeros((0, 1), int), np.zeros((0, 1)), np.zeros((0, 1)),
                  np.zeros(0), np.zeros(0), np.zeros(0, bool))
        self.g1_rows = tuple(jnp.asarray(a) for a in g1)
        position = np.full(n_points + 1, -1)
        flat_unknown = np.concatenate(unknown) if unknown else np.zeros(0, int)
        position[flat_unknown] = np.arange(flat_unknown.size)
        dense = np.zeros((4, g1[0].shape[0], flat_unknown.size))
        for j, (gi, pu, pv) in enumerate(((g1[0], g1[1], g1[2]), (g1[3], g1[4], g1[5]))):
            rows = np.repeat(np.arange(gi.shape[0]), gi.shape[1])
            col = position[gi.ravel()]
            live = col >= 0
            np.add.at(dense[2 * j], (rows[live], col[live]), pu.ravel()[live])
            np.add.at(dense[2 * j + 1], (rows[live], col[live]), pv.ravel()[live])
        self.g1_dense = jnp.asarray(dense)
        null = np.asarray(self.null)
        self.g1_reduced = jnp.asarray(_g1_nullspace.reduce(dense, null, self.scale))
        n_valid = max(int(g1[8].sum()), 1)
        self.g1_weight = jnp.asarray(g1[8] / np.sqrt(n_valid))

        self.reference = reference
        self.faces = faces
        self.all_faces = all_faces
        self.edges = edges
        self.g0_edges = g0_edges
        self.reference_angles = tuple(c[3] for c in candidates)
        self.n_test_points = tuple(int(c[2].size) for c in candidates)
        self.n_unknowns = n_u
        self.n_free = int(n_free)
        self.backend = backend
        self.target = target
        self.regularization = float(regularization)
        self.rtol, self.atol = float(rtol), float(atol)
        self.max_steps = int(max_steps)
        self.throw = bool(throw)

    # -- calling ------------------------------------------------------------------

    def _check(self, brep: BRep) -> None:
        check_like_reference(brep, self.reference, self.all_faces)

    def _arrays(self, brep: BRep):
        P = jnp.concatenate([brep.faces[f].surface.control_points.reshape(-1, 3) for f in self.all_faces])
        Q = jnp.concatenate([brep.edges[e].curve.control_points for e in self.g0_edges]
                            + [jnp.zeros((1, 3))])
        return P, Q

    def _problem(self, brep: BRep):
        P, Q = self._arrays(brep)
        r = _rows(self.r0_idx, self.r0_val, P - self.P_ref) - _rows(self.e0_idx, self.e0_val, Q - self.Q_ref)
        c = -(self.con_map @ r).reshape(-1)
        c = jnp.concatenate([c, jnp.zeros(self.con_rows.shape[0] - c.shape[0], c.dtype)])
        sa, sb, valid = self.g1_rows[6:]
        reference = _mismatch(_derivatives(self.P_ref, self.g1_rows), sa, sb, valid)
        if self.target == "tangent":
            reference = jnp.zeros_like(reference)
        data = (self.g1_dense, sa, sb, valid, self.g1_weight, reference)
        return _derivatives(P, self.g1_rows), c, data

    def corrections(self, brep: BRep) -> Float[Array, "u 3"]:
        """The corrections of the unknown control points (before spreading)."""
        self._check(brep)
        theta, c, data = self._problem(brep)
        w = self.regularization
        if self.backend == "nullspace":
            return _g1_nullspace.solve(g1_residual, theta, data, self.con_rows, c, self.null,
                                       self.g1_reduced, regularization=w, scale=self.scale, rtol=self.rtol,
                                       atol=self.atol, max_steps=self.max_steps, throw=self.throw)
        from . import _g1_jaxopt

        x = _g1_jaxopt.solve(g1_residual, self.con_rows, c, theta, data, regularization=w,
                             scale=self.scale, tol=max(self.rtol, self.atol), max_steps=self.max_steps,
                             throw=self.throw)
        return x.reshape(-1, 3)

    def __call__(self, brep: BRep) -> BRep:
        """The repaired B-Rep (``brep``: a morphed copy of ``self.reference``)."""
        self._check(brep)
        if not self.faces:
            return brep
        P, _ = self._arrays(brep)
        dU = self.corrections(brep)
        new = _spread(P, dU, self.unknown, self.u_face, self.others, self.o_face, len(self.faces))
        surfaces = list(f.surface for f in brep.faces)
        start = 0
        for f in self.all_faces:
            s = brep.faces[f].surface
            nu, nv = s.control_points.shape[:2]
            if f in self.faces:
                surfaces[f] = NurbsSurface(new[start:start + nu * nv].reshape(nu, nv, 3), s.knots_u,
                                           s.knots_v, s.degree_u, s.degree_v, s.weights)
            start += nu * nv
        return brep.with_surfaces(surfaces)

    def test_point_angles(self, brep: BRep) -> Float[Array, " e"]:
        """Largest angle (degrees) between the faces' normals at each repaired edge's G1 test points."""
        self._check(brep)
        if not self.edges:
            return jnp.zeros(0)
        P, _ = self._arrays(brep)
        s = jnp.linalg.norm(_mismatch(_derivatives(P, self.g1_rows), *self.g1_rows[6:]), axis=-1)
        angle = jnp.degrees(jnp.arcsin(jnp.clip(s, 0.0, 1.0)))
        angle = jnp.where(self.g1_rows[8], angle, 0.0)
        counts = np.cumsum((0,) + self.n_test_points)
        return jnp.stack([jnp.max(angle[a:b]) for a, b in zip(counts[:-1], counts[1:])])
