r"""Parametric-domain adaptation (the paper, section 4) and local Wendland-C0 corrections.

When a morph changes a face's p-curves (re-trimming), the grid's parameters
$(u, v) \in \Omega$ are carried into the new domain $\hat\Omega$ by a
thin-plate-spline RBF $d_{PAR}: \mathbb{R}^2 \to \mathbb{R}^2$ trained on
points spaced equally (in parameter space) along the reference p-curves and
their counterparts on the morphed ones: $(\hat u, \hat v) = (u, v) +
d_{PAR}(u, v)$.

Counterparts are found by the p-curve parameter (``correspondence =
"parameter"``, default: the training point at parameter $t$ of a reference
p-curve moves to the morphed p-curve's point at the same parameter, mapped
affinely between the two parameter ranges) or by equal fractions of the
parametric arc length on both curves (``"arclength"``, the paper's wording).
The parameter is the edge's own parameter on every face that uses the edge
(OCC's *same parameter* property), so it names the same point of the edge
on both sides of a joint; arc-length fractions on two faces' p-curves do
not, in general.

Nodes on an adapted face's boundary are then put exactly on the morphed
p-curves (at their edge parameter), and the small difference between that
and the RBF's value at those nodes is spread to their neighbours by a local
Wendland-C0 interpolation in parameter space, so that every node stays on
its surface and inside the new domain.  At joints (nodes of several faces)
the positions are averaged in 3-D and the difference between the average
and each face's position is spread the same way to that face's neighbouring
nodes (the paper's "surrounding nodes are adjusted by local RBF
interpolation based on the Wendland C0 function").

Everything that depends only on the reference (training parameters, the
sparse Wendland interpolation matrices, basis rows) is computed once, with
numpy and scipy; what depends on the morphed model is JAX.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.linalg import lu_solve
from scipy.linalg import LinAlgWarning, lu_factor
from scipy.sparse import coo_matrix, identity
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from ..brep import Face
from ..nurbs import NurbsCurve
from ..rbf import kernel_function, kernel_matrix, polynomial_matrix
from ._coincident import coincident_groups
from ._rows import apply_rows, curve_points_numpy, curve_rows
from ._trim import curve_samples

__all__ = ["FacePlan", "face_plan", "adapt_face", "wendland_matrix"]

#: Largest (pairs x training points) TPS kernel matrix of a face kept from the set-up (float64
#: entries; 2**24 = 128 MB): the kernel (its logarithms) is then not recomputed at every update.
TPS_ROWS_BUDGET = 1 << 24


def _phi(r: np.ndarray, sigma: float) -> np.ndarray:
    """The Wendland-C0 kernel of `jaxmorph.rbf` (numpy values for the static set-up).

    Evaluated at once even when the set-up runs while a caller's function is
    being traced (the first `ProjectedGrid.update` inside ``jax.jit``).
    """
    with jax.ensure_compile_time_eval():
        return np.asarray(kernel_function("wendland_c0")(jnp.asarray(r) ** 2, sigma))


class Sparse(NamedTuple):
    """``out[rows] += vals * x[cols]`` (a static sparse matrix)."""

    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray

    def apply(self, x, n_rows: int):
        if self.rows.size == 0:
            return jnp.zeros((n_rows,) + x.shape[1:], dtype=x.dtype)
        contrib = jnp.asarray(self.vals)[:, None] * x[jnp.asarray(self.cols)]
        return jnp.zeros((n_rows,) + x.shape[1:], dtype=x.dtype).at[jnp.asarray(self.rows)].add(contrib)


def wendland_matrix(centers: np.ndarray, points: np.ndarray, sigma: float, chunk: int = 2048,
                    drop: float = 1e-13) -> Sparse:
    r"""The Wendland-C0 interpolation operator from values at ``centers`` to ``points``.

    With $K_{ij} = \phi(|c_i - c_j|)$ and $E_{kj} = \phi(|x_k - c_j|)$,
    $\phi(r) = (1 - r/\sigma)_+^2$, returns $E K^{-1}$ as a sparse matrix
    (entries below ``drop`` times the largest dropped): the local RBF
    interpolant of any values at the centers, evaluated at the points.
    $K$ is sparse and positive definite for distinct centers (up to 3-D); it
    is factorised once with a sparse LU.  Coincident centers (closer than
    1e-12 of ``sigma``: duplicated grid nodes) would make it singular: each
    group is kept once (its first center), so the operator reads the values
    of that one; callers give coincident centers equal values.
    """
    centers = np.asarray(centers, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    nc, npnt = centers.shape[0], points.shape[0]
    if nc == 0 or npnt == 0:
        z = np.zeros(0, dtype=np.int64)
        return Sparse(z, z, np.zeros(0))
    first = coincident_groups(centers, 1e-12 * sigma)
    if np.any(first != np.arange(nc)):
        kept = np.flatnonzero(first == np.arange(nc))
        inner = wendland_matrix(centers[kept], points, sigma, chunk, drop)
        return Sparse(inner.rows, kept[inner.cols], inner.vals)
    tc = cKDTree(centers)
    kc = tc.sparse_distance_matrix(tc, sigma, output_type="coo_matrix")
    off = kc.row != kc.col
    K = coo_matrix((_phi(kc.data[off], sigma), (kc.row[off], kc.col[off])), shape=(nc, nc))
    K = (K + identity(nc)).tocsc()
    lu = splu(K)
    ke = cKDTree(points).sparse_distance_matrix(tc, sigma, output_type="coo_matrix").tocsr()
    ke.data = _phi(ke.data, sigma)
    rows, cols, vals = [], [], []
    for s in range(0, npnt, chunk):
        block = ke[s:s + chunk]
        if block.nnz == 0:
            continue
        used = np.flatnonzero(np.diff(block.indptr) > 0)
        dense = lu.solve(block[used].toarray().T)  # (nc, m)
        big = np.abs(dense) > drop * max(1e-300, np.abs(dense).max())
        c, r = np.nonzero(big)
        rows.append(s + used[r])
        cols.append(c)
        vals.append(dense[c, r])
    if not rows:
        z = np.zeros(0, dtype=np.int64)
        return Sparse(z, z, np.zeros(0))
    return Sparse(np.concatenate(rows).astype(np.int64), np.concatenate(cols).astype(np.int64),
                  np.concatenate(vals))


class FacePlan(NamedTuple):
    """Static data for adapting one face's parameters."""

    coedges: tuple[tuple[int, int], ...]  # (loop, index) of every coedge
    train_coedge: np.ndarray  # (K,) which coedge each training point is on
    train_t: np.ndarray  # (K,) its reference p-curve parameter
    train_s: np.ndarray  # (K,) its fraction of the p-curve's parametric arc length
    train_uv: np.ndarray  # (K, 2) reference positions (the TPS centers)
    dense_t: tuple[np.ndarray, ...]  # per coedge: dense parameters (arc length)
    uv: np.ndarray  # (M, 2) reference parameters of the face's pairs
    boundary: np.ndarray  # local indices of the pairs on the face's boundary
    boundary_coedge: np.ndarray  # their coedge
    boundary_t: np.ndarray  # their reference parameter on it
    spread: Sparse  # boundary corrections -> other pairs (local indices)
    tps_rows: np.ndarray | None  # (M, K) TPS kernel at the pairs (None: computed at each update)
    tps_lu: tuple[np.ndarray, np.ndarray]  # LU factors of the TPS saddle-point matrix
    tps_shift: np.ndarray  # (2,) and scale of the affine part (as RBFInterpolator's)
    tps_scale: float


def _arclength(uv: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=1))])


def face_plan(face: Face, uv: np.ndarray, coedge_of_pair: np.ndarray, t_of_pair: np.ndarray,
              coedge_keys: tuple[tuple[int, int], ...], n_points: int, support: float) -> FacePlan:
    """Training points along the reference p-curves and the boundary-correction operator."""
    curves = [face.loops[li].coedges[ci].pcurve for li, ci in coedge_keys]
    dense = [curve_samples(c) for c in curves]
    lengths = [_arclength(curve_points_numpy(c, t)) for c, t in zip(curves, dense)]
    total = sum(float(L[-1]) for L in lengths) or 1.0
    tc, tt, ts, tuv = [], [], [], []
    for k, (c, t, L) in enumerate(zip(curves, dense, lengths)):
        count = max(4, int(round(n_points * float(L[-1]) / total)))
        s = np.linspace(0.0, 1.0, count + 1)
        if L[-1] > 0:
            tk = np.interp(s * L[-1], L, t)
        else:  # a p-curve of zero parametric length: its two end points
            tk = np.array([t[0], t[-1]])
            s = np.array([0.0, 1.0])
        tc.append(np.full(tk.size, k))
        tt.append(tk)
        ts.append(s)
        tuv.append(curve_points_numpy(c, tk))
    tc, tt, ts, tuv = (np.concatenate(a) for a in (tc, tt, ts, tuv))
    # drop repeated points (loop vertices are the end of one coedge and the start of the next)
    span = float(np.ptp(tuv, axis=0).max()) or 1.0
    keep = np.ones(tuv.shape[0], bool)
    for i, j in sorted(cKDTree(tuv).query_pairs(1e-10 * span)):
        if keep[i]:
            keep[j] = False
    tc, tt, ts, tuv = tc[keep], tt[keep], ts[keep], tuv[keep]
    boundary = np.flatnonzero(coedge_of_pair >= 0)
    others = np.flatnonzero(coedge_of_pair < 0)
    spread = Sparse(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if boundary.size and others.size:
        nn, _ = cKDTree(uv[others]).query(uv[boundary])
        h = float(np.median(nn))
        if h > 0:
            local = wendland_matrix(uv[boundary], uv[others], support * h)
            spread = Sparse(others[local.rows], local.cols, local.vals)
    # the TPS interpolation matrix depends on the reference only: factorised once
    shift = 0.5 * (tuv.max(0) + tuv.min(0))
    scale = max(0.5 * float(np.max(tuv.max(0) - tuv.min(0))), 1e-300)
    with jax.ensure_compile_time_eval():
        a = np.asarray(kernel_matrix(jnp.asarray(tuv), jnp.asarray(tuv), "thin_plate_spline", 1.0))
        p = np.asarray(polynomial_matrix(jnp.asarray(tuv), 1, jnp.asarray(shift), jnp.asarray(scale)))
        rows = None
        if uv.shape[0] * tuv.shape[0] <= TPS_ROWS_BUDGET:
            rows = np.asarray(kernel_matrix(jnp.asarray(uv), jnp.asarray(tuv), "thin_plate_spline", 1.0))
    k = tuv.shape[0]
    system = np.block([[a, p], [p.T, np.zeros((3, 3))]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", LinAlgWarning)
        try:
            lu, piv = lu_factor(system)
        except (LinAlgWarning, np.linalg.LinAlgError, ValueError) as exc:
            raise ValueError(f"face {face.name or ''}: the p-curve training points give a singular "
                             f"thin-plate-spline system ({k} points): {exc}") from None
    return FacePlan(tuple(coedge_keys), tc, tt, ts, tuv, tuple(dense), uv, boundary,
                    coedge_of_pair[boundary], t_of_pair[boundary], spread, rows,
                    (lu, piv.astype(np.int32)), shift, scale)


def _affine(t: np.ndarray, old: tuple[float, float], new: tuple[float, float]) -> np.ndarray:
    a, b = old
    c, d = new
    if (a, b) == (c, d):
        return t
    return c + (np.asarray(t) - a) * (d - c) / (b - a)


def _points(curve: NurbsCurve, t: np.ndarray):
    """Points of a (possibly traced) p-curve at static parameters."""
    idx, values = curve_rows(curve, t)
    return apply_rows(idx, values, curve.control_points, curve.weights)


def _by_arclength(curve: NurbsCurve, t_dense: np.ndarray, fractions: np.ndarray):
    """Points at given fractions of the parametric arc length (polyline through dense samples)."""
    pts = _points(curve, t_dense)
    seg = jnp.sqrt(jnp.sum((pts[1:] - pts[:-1]) ** 2, axis=1))
    cum = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg)])
    tk = jnp.interp(jnp.asarray(fractions) * cum[-1], cum, jnp.asarray(t_dense))
    return curve.evaluate(tk)


def adapt_face(plan: FacePlan, reference: Face, morphed: Face, correspondence: str = "parameter"):
    """New parameters ``(M, 2)`` of the face's pairs in the morphed face's trimmed domain."""
    ref_curves = [reference.loops[li].coedges[ci].pcurve for li, ci in plan.coedges]
    new_curves = [morphed.loops[li].coedges[ci].pcurve for li, ci in plan.coedges]
    # training points on the reference and the morphed p-curves, by the same computation (so
    # that equal p-curves give displacements that are exactly zero, and the identity exactly)
    moves = []
    for k, (old, new) in enumerate(zip(ref_curves, new_curves)):
        sel = plan.train_coedge == k
        if not np.any(sel):
            continue
        if correspondence == "parameter":
            tk = plan.train_t[sel]
            if (new.knots, new.degree) == (old.knots, old.degree) and new.weights is None is old.weights:
                # same basis: move = N (P_new - P_old), exactly zero for equal control points
                idx, values = curve_rows(old, tk)
                moves.append(apply_rows(idx, values, new.control_points - old.control_points))
            else:
                moves.append(_points(new, _affine(tk, old.domain, new.domain)) - _points(old, tk))
        else:
            moves.append(_by_arclength(new, _affine(plan.dense_t[k], old.domain, new.domain),
                                       plan.train_s[sel])
                         - _by_arclength(old, plan.dense_t[k], plan.train_s[sel]))
    # (training points are grouped by coedge, in order: `moves` follows them)
    moves = jnp.concatenate(moves, axis=0)
    rhs = jnp.concatenate([moves, jnp.zeros((3, 2))], axis=0)
    solution = lu_solve((jnp.asarray(plan.tps_lu[0]), jnp.asarray(plan.tps_lu[1])), rhs)
    weights, affine = solution[:-3], solution[-3:]
    uv = jnp.asarray(plan.uv)
    poly = polynomial_matrix(uv, 1, jnp.asarray(plan.tps_shift), jnp.asarray(plan.tps_scale)) @ affine
    if plan.tps_rows is not None:
        uv = uv + jnp.asarray(plan.tps_rows) @ weights + poly
    else:  # large faces: the kernel at the pairs in chunks, at every update
        centers = jnp.asarray(plan.train_uv)
        m, chunk = uv.shape[0], 8192
        pad = (-m) % chunk
        blocks = jnp.concatenate([uv, jnp.broadcast_to(uv[:1], (pad, 2))]).reshape(-1, chunk, 2)
        sums = lax.map(lambda b: kernel_matrix(b, centers, "thin_plate_spline", 1.0) @ weights, blocks)
        uv = uv + sums.reshape(-1, 2)[:m] + poly
    if plan.boundary.size:
        snapped = []
        for k, (old, new) in enumerate(zip(ref_curves, new_curves)):
            sel = np.flatnonzero(plan.boundary_coedge == k)
            if sel.size:
                snapped.append((sel, _points(new, _affine(plan.boundary_t[sel], old.domain, new.domain))))
        idx = np.concatenate([s for s, _ in snapped])
        vals = jnp.concatenate([p for _, p in snapped], axis=0)
        target = jnp.zeros((plan.boundary.size, 2)).at[jnp.asarray(idx)].set(vals)
        delta = target - uv[jnp.asarray(plan.boundary)]
        uv = uv + plan.spread.apply(delta, uv.shape[0])
        uv = uv.at[jnp.asarray(plan.boundary)].set(target)
    return uv
