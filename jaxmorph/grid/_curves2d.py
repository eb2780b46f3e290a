"""Grids on curves (2-D): nodes of a boundary marker projected to (curve, t), and their update.

The 2-D counterpart of `project_surface_grid`: an airfoil given as its
upper and lower NURBS curves, and the nodes of the SU2 marker on it.  Each
node gets the parameter ``t`` minimising ``|C(t) - s|`` on its nearest
curve(s); nodes at a shared curve end (leading and trailing edge) get both
curves.  Curves keep their parameter domain under a morph of their control
points, so the parametric adaptation is the identity (an affine map of the
parameter if a morphed curve's domain differs) and the update is
``s_hat = C_hat(t)``, averaged over the curves of a joint node.

Curves are cheap to evaluate, so the projection is plain numpy (Newton with
the exact second derivative, the bounds clipped: in one dimension that is
the exact active set; backtracking keeps every step a descent).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float
from scipy.spatial import cKDTree

from ..nurbs import NurbsCurve
from ._cache import cache_exists, curve_grid_fields, save_curve_grid
from ._errors import ProjectionError
from ._rows import apply_rows, curve_derivatives_numpy, curve_points_numpy, curve_rows
from ._trim import curve_samples

__all__ = ["ProjectedCurveGrid", "project_curve_grid"]


def _check_curves(curves, dim: int | None = None) -> tuple[NurbsCurve, ...]:
    curves = tuple(curves)
    if not curves or not all(isinstance(c, NurbsCurve) for c in curves):
        raise ValueError("curves must be a non-empty sequence of NurbsCurve")
    dims = {c.dimension for c in curves}
    if len(dims) != 1 or (dim is not None and dims != {dim}):
        raise ValueError(f"curves must all have the nodes' dimension {dim}, got {sorted(dims)}")
    return curves


def _diagonal(curves) -> float:
    pts = np.concatenate([np.asarray(c.control_points) for c in curves])
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def _newton(curve: NurbsCurve, x: np.ndarray, t: np.ndarray, iterations: int = 40):
    lo, hi = curve.domain
    c = curve_points_numpy(curve, t)
    d2 = np.sum((c - x) ** 2, axis=1)
    # rounding of d2 = |C - x|^2 (coordinates of size |x|): steps within it are accepted
    scale = 4e-16 * (1.0 + np.linalg.norm(x, axis=1))
    for _ in range(iterations):
        c, d1, dd = curve_derivatives_numpy(curve, t)
        r = c - x
        g = np.sum(r * d1, axis=1)
        h = np.sum(d1 * d1, axis=1) + np.sum(r * dd, axis=1)
        h = np.where(h > 0, h, np.sum(d1 * d1, axis=1))
        step = np.where(h > 0, -g / np.where(h > 0, h, 1.0), 0.0)
        alpha = np.ones_like(t)
        for _ in range(30):  # backtracking: never increase the distance
            tn = np.clip(t + alpha * step, lo, hi)
            dn = np.sum((curve_points_numpy(curve, tn) - x) ** 2, axis=1)
            bad = dn > d2 + scale * np.sqrt(d2)
            if not bad.any():
                break
            alpha = np.where(bad, 0.5 * alpha, alpha)
        ok = dn <= d2 + scale * np.sqrt(d2)
        tn = np.where(ok, tn, t)
        moved = np.abs(tn - t)
        t, d2 = tn, np.where(ok, dn, d2)
        if np.all(moved <= 1e-15 * (hi - lo)):
            break
    return t, np.sqrt(d2)


class ProjectedCurveGrid:
    """Nodes projected onto curves (see `project_curve_grid`).

    Attributes (numpy, per node, in the grid's order): ``curve``, ``t`` (the
    nearest curve and the parameter on it), ``residual`` (distance relative
    to the curves' bounding-box diagonal) and ``n_curves``.  Pairs
    ``(pair_node, pair_curve, pair_t)`` list every curve of every node.
    """

    def __init__(self, curves, nodes, *, pair_node, pair_curve, pair_t, pair_distance, residual,
                 tolerance: float, joint_tolerance: float):
        self.curves = _check_curves(curves)
        self.nodes = np.asarray(nodes, dtype=np.float64)
        self.pair_node = np.asarray(pair_node, dtype=np.int64)
        self.pair_curve = np.asarray(pair_curve, dtype=np.int64)
        self.pair_t = np.asarray(pair_t, dtype=np.float64)
        self.pair_distance = np.asarray(pair_distance, dtype=np.float64)
        self.residual = np.asarray(residual, dtype=np.float64)
        self.tolerance = float(tolerance)
        self.joint_tolerance = float(joint_tolerance)
        n = self.nodes.shape[0]
        self.n_curves = np.bincount(self.pair_node, minlength=n)
        order = np.lexsort((self.pair_distance, self.pair_node))
        first = np.ones(order.size, bool)
        first[1:] = self.pair_node[order][1:] != self.pair_node[order][:-1]
        best = np.full(n, -1)
        best[self.pair_node[order[first]]] = order[first]
        self.curve = self.pair_curve[best]
        self.t = self.pair_t[best]
        self._rows = [curve_rows(c, self.pair_t[self.pair_curve == k]) for k, c in enumerate(self.curves)]
        self._jit = None

    @property
    def diagonal(self) -> float:
        """Diagonal of the curves' control-point bounding box (the residuals' unit)."""
        return _diagonal(self.curves)

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def joint(self) -> np.ndarray:
        return self.n_curves >= 2

    def failed_nodes(self) -> np.ndarray:
        limit = np.where(self.joint, max(self.tolerance, self.joint_tolerance), self.tolerance)
        return np.flatnonzero(self.residual > limit)

    def __repr__(self) -> str:
        return (f"ProjectedCurveGrid({self.n_nodes} nodes on {len(self.curves)} curves, "
                f"{int(self.joint.sum())} on joints, max residual {self.residual.max():.3g})")

    def update(self, curves: Sequence[NurbsCurve]) -> Float[Array, "n d"]:
        """Node coordinates on the morphed curves, in the grid's order (pure JAX, differentiable)."""
        curves = _check_curves(curves, self.nodes.shape[1])
        if len(curves) != len(self.curves):
            raise ValueError(f"expected {len(self.curves)} curves, got {len(curves)}")
        for k, (a, b) in enumerate(zip(self.curves, curves)):
            if a.control_points.shape != b.control_points.shape or a.knots != b.knots:
                raise ValueError(f"curve {k}: control points / knots differ from the reference's")
        if self._jit is None:
            self._jit = eqx.filter_jit(self._update)
        return self._jit(curves)

    def _update(self, curves):
        n, d = self.nodes.shape
        total = jnp.zeros((n, d))
        for k, c in enumerate(curves):
            idx, values = self._rows[k]
            if idx.shape[0] == 0:
                continue
            x = apply_rows(idx, values, c.control_points, c.weights)
            total = total.at[jnp.asarray(self.pair_node[self.pair_curve == k])].add(x)
        return total / jnp.asarray(self.n_curves, dtype=jnp.float64)[:, None]

    def save(self, path) -> None:
        save_curve_grid(self, path)

    @classmethod
    def load(cls, path, curves, nodes) -> ProjectedCurveGrid:
        curves, nodes = _check_curves(curves), np.asarray(nodes, dtype=np.float64)
        return cls(curves, nodes, **curve_grid_fields(path, curves, nodes, None))


def project_curve_grid(curves: Sequence[NurbsCurve], nodes, *, tolerance: float = 1e-9,
                       joint_tolerance: float = 1e-9, on_error: str = "raise",
                       cache=None) -> ProjectedCurveGrid:
    r"""Project nodes onto curves: per node its curve(s) and parameter ``t``.

    Solves $\min_{t \in [t_0, t_1]} |C_k(t) - s|$ on every curve ``k``
    near the node (KD-tree over curve samples); the nearest wins, and a node
    at a curve end shared with other curves (within ``joint_tolerance``
    more) also gets those.

    Args:
        curves: NURBS curves (2-D or 3-D, the nodes' dimension).
        nodes: ``(N, d)`` node coordinates (e.g. an SU2 marker's nodes).
        tolerance: largest accepted residual (distance to the nearest curve
            relative to the curves' bounding-box diagonal).
        joint_tolerance: relative distance within which a node at a curve
            end also belongs to the other curves ending there.
        on_error: ``"raise"`` (a ValueError listing the nodes above
            tolerance) or ``"warn"``.
        cache: optional ``.npz`` path, as in `project_surface_grid`.
    """
    nodes = np.asarray(nodes, dtype=np.float64)
    if nodes.ndim != 2 or nodes.shape[1] not in (2, 3) or nodes.shape[0] < 1:
        raise ValueError(f"nodes must have shape (N, 2) or (N, 3), got {nodes.shape}")
    if not np.all(np.isfinite(nodes)):
        raise ValueError("nodes must be finite")
    curves = _check_curves(curves, nodes.shape[1])
    if on_error not in ("raise", "warn"):
        raise ValueError(f"on_error must be 'raise' or 'warn', got {on_error!r}")
    settings = dict(tolerance=float(tolerance), joint_tolerance=float(joint_tolerance))
    if cache is not None:
        if cache_exists(cache):
            grid = ProjectedCurveGrid(curves, nodes, **curve_grid_fields(cache, curves, nodes, settings))
            _report(grid, on_error)
            return grid
    diag = _diagonal(curves)
    band = joint_tolerance * diag
    samples = []
    for c in curves:
        t = curve_samples(c, per_span=8)
        p = curve_points_numpy(c, t)
        samples.append((t, p, float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)))))
    d0, _ = cKDTree(np.concatenate([p for _, p, _ in samples])).query(nodes)
    p_node, p_curve, p_t, p_d = [], [], [], []
    for k, (c, (t, p, h)) in enumerate(zip(curves, samples)):
        reach = d0 + band + h
        dist, j = cKDTree(p).query(nodes)
        cand = np.flatnonzero(dist <= reach)
        tt, dd = _newton(c, nodes[cand], t[j[cand]])
        p_node.append(cand)
        p_curve.append(np.full(cand.size, k))
        p_t.append(tt)
        p_d.append(dd)
    p_node, p_curve, p_t, p_d = (np.concatenate(a) for a in (p_node, p_curve, p_t, p_d))
    best = np.full(nodes.shape[0], np.inf)
    np.minimum.at(best, p_node, p_d)
    lo = np.array([c.domain[0] for c in curves])[p_curve]
    hi = np.array([c.domain[1] for c in curves])[p_curve]
    at_end = (p_t <= lo) | (p_t >= hi)
    first = np.full(nodes.shape[0], -1)
    is_best = np.flatnonzero(p_d == best[p_node])
    first[p_node[is_best[::-1]]] = is_best[::-1]
    keep = np.zeros(p_node.size, bool)
    keep[first] = True
    keep |= at_end & at_end[first[p_node]] & (p_d <= best[p_node] + band)
    sel = np.flatnonzero(keep)
    sel = sel[np.lexsort((p_node[sel], p_curve[sel]))]
    grid = ProjectedCurveGrid(curves, nodes, pair_node=p_node[sel], pair_curve=p_curve[sel],
                              pair_t=p_t[sel], pair_distance=p_d[sel], residual=best / diag, **settings)
    if cache is not None:
        save_curve_grid(grid, cache)
    _report(grid, on_error)
    return grid


def _report(grid: ProjectedCurveGrid, on_error: str) -> None:
    bad = grid.failed_nodes()
    if bad.size == 0:
        return
    shown = ", ".join(f"{int(i)} (residual {grid.residual[i]:.3g}, curve {int(grid.curve[i])})"
                      for i in bad[:10])
    more = f" and {bad.size - 10} more" if bad.size > 10 else ""
    msg = (f"project_curve_grid: {bad.size} of {grid.n_nodes} nodes are farther than tolerance "
           f"{grid.tolerance:g} of the curves' diagonal from them: nodes {shown}{more}")
    if on_error == "raise":
        raise ProjectionError(msg, bad)
    warnings.warn(msg, stacklevel=3)
