"""Continuity measures of a B-Rep: G0 gaps and G1 angles along shared edges.

For every shared edge, test parameters are placed on the edge curve (the
curve-on-surface) so that no part of it is missed:

* every knot span -- of the edge curve and of each p-curve -- gets
  ``per_span`` points (Gauss-Legendre nodes inside the span);
* ``n_arc`` more points are spread evenly in a measure that grows with arc
  length and with curvature (``ds * (1 + L * kappa / pi)``, L the edge length),
  so long and strongly curved stretches get more;
* both end points.

The p-curves share the edge curve's parameter (OCC's *same parameter*
property of valid edges), so at a test parameter ``t`` the G0 gap of a face is
``|S(p(t)) - C(t)|`` with ``p`` the face's p-curve, and the G1 angle is the
angle between the two faces' oriented unit normals at their p-curve points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..nurbs import NurbsCurve, curve_derivatives_numpy, surface_derivatives_numpy
from ._topology import BRep

__all__ = ["ContinuityReport", "EdgeContinuity", "continuity", "edge_test_parameters"]


@dataclass(frozen=True)
class EdgeContinuity:
    """Continuity along one shared edge.

    Attributes:
        edge: edge number.
        faces: the faces of its coedges (a seam's face twice).
        g0: largest distance between the edge curve and any adjacent surface
            evaluated on its p-curve (model units).
        g1_degrees: largest angle between the oriented normals of two faces
            sharing the edge (0 for a tangent-continuous junction, 90 for a
            box edge); NaN where a normal is undefined at every test point.
        n_points: number of test points.
    """

    edge: int
    faces: tuple[int, ...]
    g0: float
    g1_degrees: float
    n_points: int


@dataclass(frozen=True)
class ContinuityReport:
    """Per-edge and overall continuity of a B-Rep (see :func:`continuity`)."""

    edges: tuple[EdgeContinuity, ...]
    diagonal: float
    unit: str = ""
    _by_edge: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        self._by_edge.update({e.edge: e for e in self.edges})

    def __getitem__(self, edge: int) -> EdgeContinuity:
        return self._by_edge[edge]

    @property
    def max_g0(self) -> float:
        return max((e.g0 for e in self.edges), default=0.0)

    @property
    def max_g0_relative(self) -> float:
        """Largest gap divided by the bounding-box diagonal."""
        return self.max_g0 / self.diagonal if self.diagonal > 0 else 0.0

    @property
    def max_g1_degrees(self) -> float:
        """Largest G1 angle over the edges where it is defined (NaN if defined nowhere)."""
        if not self.edges:
            return 0.0
        values = [e.g1_degrees for e in self.edges if np.isfinite(e.g1_degrees)]
        return max(values, default=float("nan"))

    def worst_g0(self) -> EdgeContinuity | None:
        return max(self.edges, key=lambda e: e.g0, default=None)

    def summary(self) -> str:
        w = self.worst_g0()
        unit = f" {self.unit}" if self.unit else ""
        if w is None:
            return "continuity: no shared edges"
        undefined = sum(1 for e in self.edges if not np.isfinite(e.g1_degrees))
        if undefined == len(self.edges):
            angle = "angle between normals undefined (degenerate normals)"
        else:
            angle = f"max angle between normals {self.max_g1_degrees:.4g} deg"
            if undefined:
                angle += f" (undefined on {undefined} edge(s))"
        return (
            f"continuity over {len(self.edges)} shared edges: max G0 gap {self.max_g0:.3e}{unit} "
            f"({self.max_g0_relative:.2e} of the diagonal, edge {w.edge}), {angle}"
        )


def _gauss_nodes(count: int) -> np.ndarray:
    x, _ = np.polynomial.legendre.leggauss(count)
    return 0.5 * (x + 1.0)  # in (0, 1)


def _breakpoints(curve: NurbsCurve, lo: float, hi: float) -> list[float]:
    return [k for k in sorted(set(curve.knots)) if lo < k < hi]


def edge_test_parameters(brep: BRep, edge: int, per_span: int = 4, n_arc: int = 24) -> np.ndarray:
    """Sorted test parameters on an edge curve (see the module docstring)."""
    e = brep.edges[edge]
    lo, hi = e.range
    curves = [brep.coedge(ref).pcurve for ref in e.coedges]
    if e.curve is not None:
        curves.append(e.curve)
    breaks = sorted({lo, hi, *[k for c in curves for k in _breakpoints(c, lo, hi)]})
    nodes = _gauss_nodes(per_span)
    params = [lo, hi]
    for a, b in zip(breaks[:-1], breaks[1:]):
        if b > a:
            params.extend(a + (b - a) * nodes)
    if e.curve is not None and n_arc > 0:
        dense = np.linspace(lo, hi, 16 * n_arc + 1)
        d = curve_derivatives_numpy(e.curve, dense, 2)
        speed = np.linalg.norm(d[:, 1], axis=-1)
        cross = np.linalg.norm(np.cross(d[:, 1], d[:, 2]), axis=-1)
        kappa = np.where(speed > 0, cross / np.maximum(speed, 1e-300) ** 3, 0.0)
        ds = 0.5 * (speed[1:] + speed[:-1]) * np.diff(dense)
        length = ds.sum()
        if length > 0:
            k_mid = 0.5 * (kappa[1:] + kappa[:-1])
            measure = np.concatenate([[0.0], np.cumsum(ds * (1.0 + length * k_mid / np.pi))])
            targets = np.linspace(0.0, measure[-1], n_arc + 2)[1:-1]
            params.extend(np.interp(targets, measure, dense))
    return np.unique(np.asarray(params, dtype=np.float64))


def _oriented_normal(face, d):
    """Unit normals from first derivatives ``d`` (`surface_derivatives_numpy`, order 1), and
    where they are defined."""
    n = np.cross(d[:, 1, 0], d[:, 0, 1])
    if face.reversed:
        n = -n
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    scale = np.linalg.norm(d[:, 1, 0], axis=-1) * np.linalg.norm(d[:, 0, 1], axis=-1)
    ok = norm[:, 0] > 1e-10 * scale
    return n / np.where(norm > 0, norm, 1.0), ok


def continuity(brep: BRep, per_span: int = 4, n_arc: int = 24, *,
               diagonal: float | None = None) -> ContinuityReport:
    """G0 gap and G1 angle along every shared edge of ``brep``.

    ``diagonal``: the size relative gaps refer to (default: ``brep``'s own
    bounding-box diagonal).  Pass the reference model's for a morphed
    model, so that a repair that blew the model up cannot look small.

    Evaluated on the host (`jaxmorph.nurbs.curve_derivatives_numpy` and
    `surface_derivatives_numpy`): each edge has its own knot vectors, and
    compiling JAX kernels per edge would cost far more than the sums for a
    diagnostic that is never differentiated.
    """
    results = []
    for index in brep.shared_edges():
        e = brep.edges[index]
        t = edge_test_parameters(brep, index, per_span, n_arc)
        x = curve_derivatives_numpy(e.curve, t)[:, 0]
        gaps, normals, valid = [], [], []
        for ref in e.coedges:
            face = brep.faces[ref.face]
            uv = curve_derivatives_numpy(brep.coedge(ref).pcurve, t)[:, 0]
            d = surface_derivatives_numpy(face.surface, uv[:, 0], uv[:, 1], 1)  # S, S_u, S_v at once
            gaps.append(np.linalg.norm(d[:, 0, 0] - x, axis=-1).max())
            n, ok = _oriented_normal(face, d)
            normals.append(n)
            valid.append(ok)
        angle = np.nan
        for a in range(len(normals)):
            for b in range(a + 1, len(normals)):
                ok = valid[a] & valid[b]
                if ok.any():
                    cos = np.clip(np.sum(normals[a][ok] * normals[b][ok], -1), -1.0, 1.0)
                    worst = float(np.degrees(np.arccos(cos)).max())
                    angle = worst if np.isnan(angle) else max(angle, worst)
        results.append(EdgeContinuity(index, e.faces, float(max(gaps)), angle, int(t.size)))
    size = float(brep.diagonal) if diagonal is None else float(diagonal)
    return ContinuityReport(tuple(results), size, brep.unit)
