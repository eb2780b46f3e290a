"""Basis rows at fixed parameters (numpy, static): the sparse rows of the evaluation matrices.

At fixed parameters a NURBS point is a fixed linear combination of control
points, ``x = sum_k R_k P_k`` with the rational basis
``R_k = N_k w_k / sum_j N_j w_j`` (reference weights; a morph keeps weights).
These helpers return those combinations as ``(indices, values)`` arrays with
one row per parameter and ``(p + 1)`` (curves) or ``(p + 1)(q + 1)``
(surfaces) entries per row.
"""

from __future__ import annotations

import numpy as np

from ..nurbs import NurbsCurve, NurbsSurface, local_basis_numpy

__all__ = ["curve_rows", "local_basis", "spans", "surface_rows"]


def spans(u: np.ndarray, knots: tuple[float, ...], degree: int, n: int) -> np.ndarray:
    """Knot span index of every parameter (the domain end in the last non-empty span)."""
    return local_basis_numpy(u, knots, degree)[0]


def local_basis(u, knots, degree: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(span, values)``: the ``degree + 1`` non-zero basis functions (A2.2), vectorised."""
    if len(knots) != n + degree + 1:
        raise ValueError(f"knots: expected {n + degree + 1} values for n = {n}, got {len(knots)}")
    return local_basis_numpy(u, knots, degree)


def curve_rows(curve: NurbsCurve, t) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(N, p + 1)`` into the curve's control points and rational basis values."""
    p, n = curve.degree, curve.control_points.shape[0]
    span, values = local_basis(t, curve.knots, p, n)
    idx = span[:, None] - p + np.arange(p + 1)[None, :]
    if curve.weights is not None:
        values = values * np.asarray(curve.weights)[idx]
        values = values / values.sum(1, keepdims=True)
    return idx, values


def surface_rows(surface: NurbsSurface, u, v) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(N, (p + 1)(q + 1))`` into the flattened ``(nu * nv)`` control points, and values."""
    p, q = surface.degree_u, surface.degree_v
    nu, nv = surface.control_points.shape[:2]
    su, bu = local_basis(u, surface.knots_u, p, nu)
    sv, bv = local_basis(v, surface.knots_v, q, nv)
    iu = su[:, None] - p + np.arange(p + 1)[None, :]
    iv = sv[:, None] - q + np.arange(q + 1)[None, :]
    idx = (iu[:, :, None] * nv + iv[:, None, :]).reshape(u.size, -1)
    values = (bu[:, :, None] * bv[:, None, :]).reshape(u.size, -1)
    if surface.weights is not None:
        values = values * np.asarray(surface.weights).reshape(-1)[idx]
        values = values / values.sum(1, keepdims=True)
    return idx, values


def apply_rows(idx: np.ndarray, values: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``sum_k values[:, k] * points[idx[:, k]]`` (numpy)."""
    return np.einsum("nk,nk...->n...", values, np.asarray(points)[idx])
