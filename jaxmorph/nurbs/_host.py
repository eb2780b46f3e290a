"""Host-side (NumPy) evaluation of NURBS curves and surfaces.

For set-up work and diagnostics that run once per model and are never
differentiated: test-point placement, continuity reports.  Evaluating a few
hundred points per edge op by op through JAX costs about a second per edge
in dispatch and compilation, because every edge has its own static knot
vectors; these functions do the same sums in NumPy in microseconds.

They are the textbook algorithms (The NURBS Book A2.3 for the basis
derivatives, eq. 4.8 / 4.20 for the rational quotient rule) and agree with
the JAX kernels (`NurbsCurve.derivatives`, `NurbsSurface.derivatives`) to
round-off; the test suite checks both against OpenCASCADE.  The JAX kernels
remain the only evaluators used inside the differentiable pipeline.
"""

from __future__ import annotations

from math import comb

import numpy as np

from ._knots import _span_numpy

__all__ = ["basis_derivatives_numpy", "curve_derivatives_numpy", "surface_derivatives_numpy"]


def basis_derivatives_numpy(u, knots, degree: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """``(span, ders)``: the span of every parameter and the derivatives
    ``ders[:, k, a]`` of order ``k = 0..order`` of the ``degree + 1`` non-zero
    basis functions ``N_{span - p + a}`` (The NURBS Book A2.3, vectorized over
    the points).  Parameters are clamped to the domain; derivatives of order
    above the degree are zero.
    """
    k = np.asarray(knots, dtype=np.float64)
    p = int(degree)
    u = np.clip(np.asarray(u, dtype=np.float64).ravel(), k[p], k[k.size - p - 1])
    span = _span_numpy(u, k, p)
    m = u.size
    # ndu[:, j, r] for r <= j: basis functions of degree j (upper triangle),
    # ndu[:, j, r] for r < j: knot differences (lower triangle)
    ndu = np.zeros((m, p + 1, p + 1))
    ndu[:, 0, 0] = 1.0
    left = np.zeros((m, p + 1))
    right = np.zeros((m, p + 1))
    for j in range(1, p + 1):
        left[:, j] = u - k[span + 1 - j]
        right[:, j] = k[span + j] - u
        saved = np.zeros(m)
        for r in range(j):
            ndu[:, j, r] = right[:, r + 1] + left[:, j - r]
            temp = ndu[:, r, j - 1] / ndu[:, j, r]
            ndu[:, r, j] = saved + right[:, r + 1] * temp
            saved = left[:, j - r] * temp
        ndu[:, j, j] = saved
    n = int(order)
    ders = np.zeros((m, n + 1, p + 1))
    ders[:, 0, :] = ndu[:, :, p]
    for r in range(p + 1):
        s1, s2 = 0, 1
        a = np.zeros((m, 2, p + 1))
        a[:, 0, 0] = 1.0
        for kk in range(1, min(n, p) + 1):
            d = np.zeros(m)
            rk, pk = r - kk, p - kk
            if r >= kk:
                a[:, s2, 0] = a[:, s1, 0] / ndu[:, pk + 1, rk]
                d = a[:, s2, 0] * ndu[:, rk, pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = kk - 1 if r - 1 <= pk else p - r
            for j in range(j1, j2 + 1):
                a[:, s2, j] = (a[:, s1, j] - a[:, s1, j - 1]) / ndu[:, pk + 1, rk + j]
                d = d + a[:, s2, j] * ndu[:, rk + j, pk]
            if r <= pk:
                a[:, s2, kk] = -a[:, s1, kk - 1] / ndu[:, pk + 1, r]
                d = d + a[:, s2, kk] * ndu[:, r, pk]
            ders[:, kk, r] = d
            s1, s2 = s2, s1
    factor = p
    for kk in range(1, min(n, p) + 1):
        ders[:, kk, :] *= factor
        factor *= p - kk
    return span, ders


def _homogeneous(control_points, weights) -> np.ndarray:
    """Control points with the weight appended, multiplied through: ``(..., d + 1)``."""
    pts = np.asarray(control_points, dtype=np.float64)
    w = np.ones(pts.shape[:-1]) if weights is None else np.asarray(weights, dtype=np.float64)
    return np.concatenate([pts * w[..., None], w[..., None]], axis=-1)


def _rational(h: np.ndarray, order: int) -> np.ndarray:
    """Curve derivatives ``(m, order + 1, d)`` from homogeneous ones ``(m, order + 1, d + 1)``."""
    a, w = h[..., :-1], h[..., -1]
    out = np.zeros_like(a)
    for k in range(order + 1):
        v = a[:, k].copy()
        for i in range(1, k + 1):
            v -= comb(k, i) * w[:, i, None] * out[:, k - i]
        out[:, k] = v / w[:, 0, None]
    return out


def curve_derivatives_numpy(curve, u, order: int = 0) -> np.ndarray:
    """Derivatives ``(m, order + 1, d)`` of a `NurbsCurve` at the parameters ``u`` (flattened)."""
    p = curve.degree
    span, ders = basis_derivatives_numpy(u, curve.knots, p, order)
    h = _homogeneous(curve.control_points, curve.weights)
    rows = (span - p)[:, None] + np.arange(p + 1)  # (m, p + 1)
    hd = np.einsum("mka,mad->mkd", ders, h[rows])
    return _rational(hd, order)


def surface_derivatives_numpy(surface, u, v, order: int = 1) -> np.ndarray:
    """Derivatives ``(m, order + 1, order + 1, 3)`` of a `NurbsSurface` at the points
    ``(u, v)`` (flattened, equal sizes): entry ``[:, i, j]`` is the derivative of
    order ``i`` in u and ``j`` in v (entries with ``i + j > order`` are zero)."""
    p, q = surface.degree_u, surface.degree_v
    u = np.asarray(u, dtype=np.float64).ravel()
    v = np.asarray(v, dtype=np.float64).ravel()
    if u.shape != v.shape:
        raise ValueError(f"u and v must have the same size, got {u.size} and {v.size}")
    su, du = basis_derivatives_numpy(u, surface.knots_u, p, order)
    sv, dv = basis_derivatives_numpy(v, surface.knots_v, q, order)
    h = _homogeneous(surface.control_points, surface.weights)  # (nu, nv, 4)
    ru = (su - p)[:, None] + np.arange(p + 1)
    rv = (sv - q)[:, None] + np.arange(q + 1)
    local = h[ru[:, :, None], rv[:, None, :]]  # (m, p + 1, q + 1, 4)
    hd = np.einsum("mia,mjb,mabd->mijd", du, dv, local)  # (m, order + 1, order + 1, 4)
    a, w = hd[..., :3], hd[..., 3]
    out = np.zeros_like(a)
    for k in range(order + 1):
        for l in range(order + 1 - k):  # noqa: E741 (The NURBS Book's index names)
            val = a[:, k, l].copy()
            for j in range(1, l + 1):
                val -= comb(l, j) * w[:, 0, j, None] * out[:, k, l - j]
            for i in range(1, k + 1):
                val -= comb(k, i) * w[:, i, 0, None] * out[:, k - i, l]
                for j in range(1, l + 1):
                    val -= comb(k, i) * comb(l, j) * w[:, i, j, None] * out[:, k - i, l - j]
            out[:, k, l] = val / w[:, 0, 0, None]
    return out
