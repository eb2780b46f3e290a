"""Basis rows at fixed parameters: static numpy set-up, JAX evaluation.

At fixed parameters a NURBS point is a fixed combination of control points,
$x = \\sum_k N_k w_k P_k / \\sum_k N_k w_k$.  The non-rational basis values
$N_k$ and the control-point indices are computed once with numpy; the
evaluation (`apply_rows`) is a short explicit loop over the ``(p + 1)(q + 1)``
local indices, with the (possibly traced) control points and weights of the
morphed geometry.  It is exact, differentiable in the control points, and
much faster than a general evaluation at traced parameters.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..nurbs import NurbsCurve, NurbsSurface, local_basis_numpy
from ..nurbs import curve_derivatives_numpy as nurbs_curve_derivatives_numpy

__all__ = ["apply_rows", "curve_rows", "surface_rows"]


def surface_rows(surface: NurbsSurface, u, v) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(N, (p+1)(q+1))`` into the flattened control net and the B-spline values."""
    u = np.asarray(u, dtype=np.float64).ravel()
    v = np.asarray(v, dtype=np.float64).ravel()
    p, q = surface.degree_u, surface.degree_v
    nv = surface.control_points.shape[1]
    su, bu = local_basis_numpy(u, surface.knots_u, p)
    sv, bv = local_basis_numpy(v, surface.knots_v, q)
    iu = su[:, None] - p + np.arange(p + 1)[None, :]
    iv = sv[:, None] - q + np.arange(q + 1)[None, :]
    idx = (iu[:, :, None] * nv + iv[:, None, :]).reshape(u.size, -1)
    values = (bu[:, :, None] * bv[:, None, :]).reshape(u.size, -1)
    return idx.astype(np.int32), values


def curve_rows(curve: NurbsCurve, t) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(N, p + 1)`` into the control points and the B-spline values."""
    t = np.asarray(t, dtype=np.float64).ravel()
    p = curve.degree
    span, values = local_basis_numpy(t, curve.knots, p)
    idx = span[:, None] - p + np.arange(p + 1)[None, :]
    return idx.astype(np.int32), values


def apply_rows(idx: np.ndarray, values: np.ndarray, points, weights=None):
    """``sum_k N_k w_k P_k / sum_k N_k w_k`` with ``points`` ``(n, d)`` and ``weights`` ``(n,)`` or None.

    ``idx`` and ``values`` are static numpy arrays from `surface_rows` /
    `curve_rows`; ``points`` and ``weights`` may be traced.
    """
    points = jnp.asarray(points)
    d = points.shape[-1]
    cols = [points[:, c] for c in range(d)]
    vals = jnp.asarray(values)
    ids = jnp.asarray(idx)
    if weights is None:
        acc = [0.0] * d
        for k in range(idx.shape[1]):
            n_k = vals[:, k]
            i_k = ids[:, k]
            acc = [acc[c] + n_k * cols[c][i_k] for c in range(d)]
        return jnp.stack(acc, axis=-1)
    w = jnp.asarray(weights)
    acc = [0.0] * d
    den = 0.0
    for k in range(idx.shape[1]):
        i_k = ids[:, k]
        nw = vals[:, k] * w[i_k]
        acc = [acc[c] + nw * cols[c][i_k] for c in range(d)]
        den = den + nw
    return jnp.stack(acc, axis=-1) / den[:, None]


# ---------------------------------------------------------------------------
# numpy evaluation for the static set-up (no compilation)
# ---------------------------------------------------------------------------


def _apply_numpy(idx: np.ndarray, values: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.einsum("nk,nkd->nd", values, points[idx])


def curve_points_numpy(curve: NurbsCurve, t) -> np.ndarray:
    """Points ``C(t)`` (numpy), rational curves included."""
    idx, values = curve_rows(curve, t)
    pts = np.asarray(curve.control_points, dtype=np.float64)
    if curve.weights is None:
        return _apply_numpy(idx, values, pts)
    w = np.asarray(curve.weights, dtype=np.float64)
    nw = values * w[idx]
    return _apply_numpy(idx, nw, pts) / nw.sum(1, keepdims=True)


def surface_points_numpy(surface: NurbsSurface, u, v) -> np.ndarray:
    """Points ``S(u, v)`` (numpy), rational surfaces included."""
    idx, values = surface_rows(surface, u, v)
    pts = np.asarray(surface.control_points, dtype=np.float64).reshape(-1, 3)
    if surface.weights is None:
        return _apply_numpy(idx, values, pts)
    w = np.asarray(surface.weights, dtype=np.float64).reshape(-1)
    nw = values * w[idx]
    return _apply_numpy(idx, nw, pts) / nw.sum(1, keepdims=True)


def curve_derivatives_numpy(curve: NurbsCurve, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``C, C', C''`` at ``t`` (numpy; `jaxmorph.nurbs.curve_derivatives_numpy`, rational included)."""
    d = nurbs_curve_derivatives_numpy(curve, t, 2)
    return d[:, 0], d[:, 1], d[:, 2]
