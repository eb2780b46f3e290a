r"""Cell quality: signed areas / volumes, corner Jacobians, inverted-cell detection.

Conventions
-----------
Node orders are meshio's: VTK's for triangles, quads, tetrahedra,
hexahedra and pyramids, and Gmsh's for the linear wedge (meshio's choice:
triangle (0, 1, 2) turns counter-clockwise seen from the triangle (3, 4, 5)),
so a cell in that order has a positive measure.  2-D cells are measured in
the x-y plane (the first two coordinates).

For each cell this module computes

* the signed **measure**, exact for the (multi)linear cell: $\tfrac12 (b-a)\times(c-a)$
  for triangles, the shoelace formula for quads, $\det[b-a, c-a, d-a]/6$ for
  tetrahedra, $\int \det J$ with Gauss rules that are exact for the trilinear
  hexahedron ($2^3$ points) and the linear wedge, and the cone volume
  $\tfrac13 \int_{base} (x_{apex} - x)\cdot n\,dA$ over the bilinear base of a
  pyramid ($2^2$ points);
* the **corner Jacobians**: at every corner the determinant of the edge
  vectors to its neighbours (2 in 2-D, 3 in 3-D; a pyramid's four base
  corners).  All are positive for a valid cell; one that is zero or negative
  means the cell is folded there, which the measure alone can hide.

With a reference (the undeformed mesh, same cells) the figures are the
**ratios** deformed / reference: the measure ratio (the "min area / volume
ratio" figure) and, per corner, the corner-Jacobian ratio.  A cell is
**inverted** when one of its corner-Jacobian ratios is <= 0 (its orientation
changed at that corner), whatever orientation convention the file used.
Reference corners whose Jacobian is exactly 0 (collapsed cells) are left out
of that test.  Without a reference a cell is inverted when a corner Jacobian
is <= 0 in the convention above.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping

import numpy as np

__all__ = ["CELL_TYPES", "QualityReport", "cell_measures", "corner_jacobians", "quality"]

_CHUNK = 200_000  # cells per block: bounds the temporaries for 10^6-cell meshes

_NODES = {"triangle": 3, "quad": 4, "tetra": 4, "hexahedron": 8, "wedge": 6, "pyramid": 5}
_DIM = {"triangle": 2, "quad": 2, "tetra": 3, "hexahedron": 3, "wedge": 3, "pyramid": 3}
# (corner, neighbour 1, neighbour 2[, neighbour 3]) in right-handed order
_CORNERS = {
    "triangle": [(0, 1, 2)],
    "quad": [(0, 1, 3), (1, 2, 0), (2, 3, 1), (3, 0, 2)],
    "tetra": [(0, 1, 2, 3)],
    "hexahedron": [(0, 1, 3, 4), (1, 2, 0, 5), (2, 3, 1, 6), (3, 0, 2, 7),
                   (4, 7, 5, 0), (5, 4, 6, 1), (6, 5, 7, 2), (7, 6, 4, 3)],
    "wedge": [(0, 1, 2, 3), (1, 2, 0, 4), (2, 0, 1, 5), (3, 5, 4, 0), (4, 3, 5, 1), (5, 4, 3, 2)],
    "pyramid": [(0, 1, 3, 4), (1, 2, 0, 4), (2, 3, 1, 4), (3, 0, 2, 4)],
}
CELL_TYPES = tuple(_NODES)
_GAUSS = (0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0))  # 2-point rule on [0, 1], weights 1/2


def _cross2(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _det3(u, v, w):
    return (u[..., 0] * (v[..., 1] * w[..., 2] - v[..., 2] * w[..., 1])
            - u[..., 1] * (v[..., 0] * w[..., 2] - v[..., 2] * w[..., 0])
            + u[..., 2] * (v[..., 0] * w[..., 1] - v[..., 1] * w[..., 0]))


def _hexahedron_gradients() -> np.ndarray:
    """(8 Gauss points x 3 directions, 8 nodes): d N_i / d xi_k of the trilinear shape functions."""
    corners = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                        [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)
    rows = []
    for a in _GAUSS:
        for b in _GAUSS:
            for c in _GAUSS:
                p = np.array([a, b, c])
                lin = corners * p + (1 - corners) * (1 - p)  # (8, 3): factor of N_i along each direction
                sign = 2 * corners - 1
                for k in range(3):
                    rows.append(sign[:, k] * np.prod(np.delete(lin, k, axis=1), axis=1))
    return np.array(rows)


_HEX_GRADIENTS = _hexahedron_gradients()


def _hexahedron_volume(x):
    """Exact volume of trilinear hexahedra, x (n, 8, 3): 2x2x2 Gauss rule on det J
    (a polynomial of degree <= 2 in each direction)."""
    J = np.matmul(_HEX_GRADIENTS, x).reshape(x.shape[0], 8, 3, 3)  # (n, gauss, xi_k, x_d)
    return 0.125 * _det3(J[:, :, 0], J[:, :, 1], J[:, :, 2]).sum(axis=1)


def _wedge_volume(x):
    """Exact volume of linear wedges, x (n, 6, 3): det J is linear on the triangle, quadratic in zeta."""
    volume = 0.0
    xi = eta = 1.0 / 3.0
    for z in _GAUSS:
        dxi = (x[:, 1] - x[:, 0]) * (1 - z) + (x[:, 4] - x[:, 3]) * z
        deta = (x[:, 2] - x[:, 0]) * (1 - z) + (x[:, 5] - x[:, 3]) * z
        dz = (x[:, 3] - x[:, 0]) * (1 - xi - eta) + (x[:, 4] - x[:, 1]) * xi + (x[:, 5] - x[:, 2]) * eta
        volume = volume + 0.5 * 0.5 * _det3(dxi, deta, dz)  # triangle area 1/2, Gauss weight 1/2
    return volume


def _pyramid_volume(x):
    """Cone volume over the bilinear base, x (n, 5, 3): (1/3) int (apex - x) . (x_u x x_v) du dv."""
    volume = 0.0
    apex = x[:, 4]
    for u in _GAUSS:
        for v in _GAUSS:
            point = (x[:, 0] * (1 - u) * (1 - v) + x[:, 1] * u * (1 - v)
                     + x[:, 2] * u * v + x[:, 3] * (1 - u) * v)
            xu = (x[:, 1] - x[:, 0]) * (1 - v) + (x[:, 2] - x[:, 3]) * v
            xv = (x[:, 3] - x[:, 0]) * (1 - u) + (x[:, 2] - x[:, 1]) * u
            volume = volume + 0.25 * _det3(apex - point, xu, xv) / 3.0
    return volume


def _measure_block(cell_type: str, x: np.ndarray) -> np.ndarray:
    if cell_type == "triangle":
        return 0.5 * _cross2(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    if cell_type == "quad":
        return 0.5 * sum(_cross2(x[:, i], x[:, (i + 1) % 4]) for i in range(4))
    if cell_type == "tetra":
        return _det3(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]) / 6.0
    if cell_type == "hexahedron":
        return _hexahedron_volume(x)
    if cell_type == "wedge":
        return _wedge_volume(x)
    return _pyramid_volume(x)


def _corner_block(cell_type: str, x: np.ndarray) -> np.ndarray:
    out = []
    for corner in _CORNERS[cell_type]:
        edges = [x[:, j] - x[:, corner[0]] for j in corner[1:]]
        out.append(_cross2(*edges) if _DIM[cell_type] == 2 else _det3(*edges))
    return np.stack(out, axis=1)


def _coordinates(points, cell_type: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (N, 2) or (N, 3), got {points.shape}")
    dim = _DIM[cell_type]
    if points.shape[1] < dim:
        raise ValueError(f"{cell_type} cells need 3 coordinates per point, points have {points.shape[1]}")
    return points[:, :dim]


def _check_cells(cell_type: str, cells, n_points: int) -> np.ndarray:
    if cell_type not in _NODES:
        raise ValueError(f"cell type must be one of {list(CELL_TYPES)}, got {cell_type!r}")
    cells = np.asarray(cells)
    if cells.ndim != 2 or cells.shape[1] != _NODES[cell_type] or not np.issubdtype(cells.dtype, np.integer):
        raise ValueError(
            f"cells[{cell_type!r}] must be an integer array of shape (n, {_NODES[cell_type]}), "
            f"got {cells.dtype} {cells.shape}"
        )
    if cells.size and (cells.min() < 0 or cells.max() >= n_points):
        raise ValueError(f"cells[{cell_type!r}] has node indices outside [0, {n_points})")
    return cells


def _blocked(fn, cell_type, points, cells):
    if cell_type not in _NODES:
        raise ValueError(f"cell type must be one of {list(CELL_TYPES)}, got {cell_type!r}")
    x = _coordinates(points, cell_type)
    cells = _check_cells(cell_type, cells, x.shape[0])
    parts = [fn(cell_type, x[cells[s:s + _CHUNK]]) for s in range(0, len(cells), _CHUNK)]
    if not parts:
        shape = (0,) if fn is _measure_block else (0, len(_CORNERS[cell_type]))
        return np.zeros(shape)
    return np.concatenate(parts)


def cell_measures(points, cells: np.ndarray, cell_type: str) -> np.ndarray:
    """Signed area (2-D cells) or volume (3-D cells) of each cell, (n,)."""
    return _blocked(_measure_block, cell_type, points, cells)


def corner_jacobians(points, cells: np.ndarray, cell_type: str) -> np.ndarray:
    """Corner Jacobian determinants (n, corners): 1 for triangles and tetrahedra, 4 for quads
    and pyramids (base corners), 8 for hexahedra, 6 for wedges."""
    return _blocked(_corner_block, cell_type, points, cells)


@dataclasses.dataclass(frozen=True)
class QualityReport:
    """Per-type cell figures and the summary of :func:`quality`.

    Attributes:
        measures: signed area / volume per cell, by type.
        ratios: measure / reference measure per cell (None without reference).
        corner_figure: per cell, the lowest corner-Jacobian ratio (with a
            reference) or the lowest corner Jacobian (without); <= 0 means inverted.
        n_cells: number of cells checked.
        n_inverted: number of inverted cells.
        min_measure: smallest signed measure.
        min_ratio: smallest measure ratio (the min area / volume ratio), or None.
        worst: (cell type, index within that type, figure) of the cell with the
            lowest corner figure, or None for an empty mesh.
    """

    measures: dict[str, np.ndarray]
    ratios: dict[str, np.ndarray] | None
    corner_figure: dict[str, np.ndarray]
    n_cells: int
    n_inverted: int
    min_measure: float
    min_ratio: float | None
    worst: tuple[str, int, float] | None

    @property
    def ok(self) -> bool:
        return self.n_inverted == 0

    def summary(self) -> str:
        what = "corner-Jacobian ratio" if self.ratios is not None else "corner Jacobian"
        text = f"{self.n_cells} cells, {self.n_inverted} inverted, min measure {self.min_measure:.3e}"
        if self.min_ratio is not None:
            text += f", min measure ratio {self.min_ratio:.4f}"
        if self.worst is not None:
            t, i, v = self.worst
            text += f"; worst: {t} {i} ({what} {v:.4g})"
        return text

    def check(self) -> QualityReport:
        """Raise ValueError naming how many cells are inverted and the worst one; else return self."""
        if self.n_inverted:
            t, i, v = self.worst
            what = "corner-Jacobian ratio" if self.ratios is not None else "corner Jacobian"
            extra = f", measure ratio {self.ratios[t][i]:.4g}" if self.ratios is not None else ""
            raise ValueError(
                f"{self.n_inverted} inverted cell(s) of {self.n_cells}; worst: {t} {i} "
                f"({what} {v:.4g}{extra})"
            )
        return self


def _points_and_cells(mesh, cells, name: str):
    if cells is not None:
        return mesh, cells
    if isinstance(mesh, tuple) and len(mesh) == 2:
        return mesh
    if hasattr(mesh, "points") and hasattr(mesh, "cells"):
        return mesh.points, mesh.cells
    raise ValueError(f"{name} must be an object with .points and .cells, or a (points, cells) pair")


def quality(mesh, cells: Mapping[str, np.ndarray] | None = None, *, reference=None,
            on_error: str | None = None, raise_on_inverted: bool | None = None) -> QualityReport:
    """Cell quality of a mesh, optionally against a reference (the undeformed mesh).

    Args:
        mesh: an object with ``points`` (N, 2|3) and ``cells`` (dict: type -> (n, k)
            node indices; e.g. :class:`jaxmorph.io.Mesh`), or a ``(points, cells)``
            pair, or the points array itself with ``cells`` given.
        cells: the cells by type when ``mesh`` is a points array.
        reference: reference points (N, 2|3) or a mesh-like object whose points
            are the reference; the cells are ``mesh``'s.
        on_error: what inverted cells get: None (default) nothing, the report
            counts them; ``"raise"``: a ValueError naming the count and the
            worst cell; ``"warn"``: that message as a warning.
        raise_on_inverted: the old spelling of ``on_error="raise"`` (works
            for one release, with a DeprecationWarning).

    Cell types other than those in ``CELL_TYPES`` (e.g. boundary lines) are
    rejected by name; pass the domain cells only.
    """
    if raise_on_inverted is not None:
        warnings.warn("quality(raise_on_inverted=) is deprecated: pass on_error='raise'",
                      DeprecationWarning, stacklevel=2)
        if on_error is None and raise_on_inverted:
            on_error = "raise"
    if on_error not in (None, "raise", "warn"):
        raise ValueError(f"on_error must be None, 'raise' or 'warn', got {on_error!r}")
    points, cells = _points_and_cells(mesh, cells, "mesh")
    points = np.asarray(points, dtype=np.float64)
    ref_points = None
    if reference is not None:
        ref_points = np.asarray(reference.points if hasattr(reference, "points") else reference,
                                dtype=np.float64)
        if ref_points.shape != points.shape:
            raise ValueError(f"reference points must have shape {points.shape}, got {ref_points.shape}")
    measures, ratios, figure = {}, ({} if ref_points is not None else None), {}
    n_cells = n_inverted = 0
    min_measure, min_ratio, worst = np.inf, np.inf, None
    for cell_type, conn in dict(cells).items():
        m = cell_measures(points, conn, cell_type)
        corners = corner_jacobians(points, conn, cell_type)
        if ref_points is not None:
            m_ref = cell_measures(ref_points, conn, cell_type)
            c_ref = corner_jacobians(ref_points, conn, cell_type)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(m_ref != 0, m / np.where(m_ref != 0, m_ref, 1.0), np.nan)
                c_ratio = np.where(c_ref != 0, corners / np.where(c_ref != 0, c_ref, 1.0), np.inf)
            ratios[cell_type] = ratio
            fig = c_ratio.min(axis=1) if c_ratio.size else np.zeros(0)
            if ratio.size and np.any(np.isfinite(ratio)):
                min_ratio = min(min_ratio, float(np.nanmin(ratio)))
        else:
            fig = corners.min(axis=1) if corners.size else np.zeros(0)
        measures[cell_type] = m
        figure[cell_type] = fig
        n_cells += len(m)
        n_inverted += int(np.count_nonzero(fig <= 0))
        if len(m):
            min_measure = min(min_measure, float(m.min()))
            i = int(np.argmin(fig))
            if worst is None or fig[i] < worst[2]:
                worst = (cell_type, i, float(fig[i]))
    report = QualityReport(
        measures=measures,
        ratios=ratios,
        corner_figure=figure,
        n_cells=n_cells,
        n_inverted=n_inverted,
        min_measure=float(min_measure) if n_cells else float("nan"),
        min_ratio=(float(min_ratio) if np.isfinite(min_ratio) else None) if ratios is not None else None,
        worst=worst,
    )
    if on_error == "raise":
        report.check()
    elif on_error == "warn" and report.n_inverted:
        try:
            report.check()
        except ValueError as exc:
            warnings.warn(str(exc), UserWarning, stacklevel=2)
    return report
