r"""Least-squares B-spline curve fitting (The NURBS Book, section 9.4.1), with parameter correction.

Given data points $Q_k$ at parameters $\bar u_k$, the fit is the non-rational
B-spline of ``n`` control points that passes through $Q_0$ and $Q_m$ and
minimises $\sum_k |C(\bar u_k) - Q_k|^2$ over the others.  Optionally the
end tangent directions are prescribed: $P_1 = P_0 + \alpha\, t_0$ with the
scalar $\alpha$ free (and likewise at the end), which keeps the problem
linear.  After each solve the parameters are moved to the feet of the data
points on the curve (Newton steps, Hoschek's parameter correction) and the
fit is repeated on the same knots.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._curve import NurbsCurve
from ._knots import local_basis_numpy

__all__ = ["CurveFit", "fit_curve"]


class CurveFit(NamedTuple):
    """A fitted curve and how well it fits.

    Attributes:
        curve: the fitted `NurbsCurve` (non-rational, clamped).
        parameters: ``(m + 1,)`` parameters of the data points' feet on it.
        errors: ``(m + 1,)`` distances ``|C(parameters_k) - Q_k|``; after
            the parameter correction these are the distances of the data
            points to the curve (at their feet).
    """

    curve: NurbsCurve
    parameters: np.ndarray
    errors: np.ndarray

    @property
    def max_error(self) -> float:
        return float(self.errors.max())

    @property
    def rms_error(self) -> float:
        return float(np.sqrt(np.mean(self.errors**2)))


def _parameters(points: np.ndarray, kind: str) -> np.ndarray:
    chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
    if kind == "centripetal":
        chords = np.sqrt(chords)
    elif kind == "uniform":
        chords = np.ones_like(chords)
    elif kind != "chord":
        raise ValueError(f"parameterization must be 'chord', 'centripetal' or 'uniform', got {kind!r}")
    if np.any(chords <= 0):
        k = int(np.argmax(chords <= 0))
        raise ValueError(f"points: points {k} and {k + 1} coincide")
    t = np.concatenate([[0.0], np.cumsum(chords)])
    return t / t[-1]


def _averaged_knots(t: np.ndarray, n: int, p: int) -> np.ndarray:
    """Knots by the averaging technique for least squares (The NURBS Book eq. 9.69)."""
    m = t.size - 1
    d = (m + 1) / (n - p)
    inner = []
    for j in range(1, n - p):
        i = int(j * d)
        a = j * d - i
        inner.append((1.0 - a) * t[i - 1] + a * t[i])
    return np.concatenate([np.zeros(p + 1), inner, np.ones(p + 1)])


def _basis_matrix(t: np.ndarray, knots: np.ndarray, p: int, n: int) -> np.ndarray:
    span, values = local_basis_numpy(t, knots, p)
    rows = np.zeros((t.size, n))
    cols = span[:, None] - p + np.arange(p + 1)[None, :]
    np.put_along_axis(rows, cols, values, axis=1)
    return rows


def _unit(direction, dim: int, name: str) -> np.ndarray:
    d = np.asarray(direction, dtype=np.float64)
    if d.shape != (dim,) or not np.all(np.isfinite(d)) or not np.linalg.norm(d) > 0:
        raise ValueError(f"{name} must be a non-zero vector of length {dim}, got {direction!r}")
    return d / np.linalg.norm(d)


def _solve(B: np.ndarray, Q: np.ndarray, t0, t1) -> np.ndarray:
    """Control points: ends interpolated, optional end directions, the rest by least squares."""
    n = B.shape[1]
    dim = Q.shape[1]
    P0, Pn = Q[0], Q[-1]
    rhs = Q[1:-1] - np.outer(B[1:-1, 0], P0) - np.outer(B[1:-1, n - 1], Pn)
    Bi = B[1:-1]
    free = list(range(1, n - 1))
    # unknowns: alpha (start), beta (end) scalars, then free poles (dim each)
    if t0 is not None:
        free.remove(1)
        rhs = rhs - np.outer(Bi[:, 1], P0)
    if t1 is not None:
        free.remove(n - 2)
        rhs = rhs - np.outer(Bi[:, n - 2], Pn)
    # Build the stacked system over all coordinates: x = [alpha, beta, P_free.ravel()]
    m = Bi.shape[0]
    blocks = []
    if t0 is not None:
        blocks.append((Bi[:, 1][:, None] * t0[None, :]).reshape(-1, 1))
    if t1 is not None:
        blocks.append((-Bi[:, n - 2][:, None] * t1[None, :]).reshape(-1, 1))
    for j in free:
        for c in range(dim):
            col = np.zeros((m, dim))
            col[:, c] = Bi[:, j]
            blocks.append(col.reshape(-1, 1))
    cols = np.concatenate(blocks, axis=1)
    x, *_ = np.linalg.lstsq(cols, rhs.reshape(-1), rcond=None)
    P = np.zeros((n, dim))
    P[0], P[-1] = P0, Pn
    k = 0
    if t0 is not None:
        P[1] = P0 + x[k] * t0
        k += 1
    if t1 is not None:
        P[n - 2] = Pn - x[k] * t1
        k += 1
    P[free] = x[k:].reshape(len(free), dim)
    return P


def _correct(curve: NurbsCurve, Q: np.ndarray, t: np.ndarray, steps: int = 4) -> np.ndarray:
    """Newton steps moving each interior parameter to the foot of its point on the curve."""
    t = t.copy()
    for _ in range(steps):
        d = np.asarray(curve.derivatives(t[1:-1], 2))
        r = d[:, 0] - Q[1:-1]
        g = np.sum(r * d[:, 1], axis=1)
        h = np.sum(d[:, 1] ** 2, axis=1) + np.sum(r * d[:, 2], axis=1)
        h = np.where(h > 0, h, np.sum(d[:, 1] ** 2, axis=1))
        t[1:-1] = np.clip(t[1:-1] - g / h, 0.0, 1.0)
    return t


def fit_curve(points, n_control_points: int, degree: int = 3, *,
              parameterization: str = "centripetal", parameters=None, knots=None,
              start_tangent=None, end_tangent=None, iterations: int = 10) -> CurveFit:
    r"""Least-squares B-spline through the end points of ``points``, close to the others.

    Args:
        points: ``(m + 1, d)`` data points in order along the curve, d = 2 or 3.
        n_control_points: ``n``, with ``degree < n <= m + 1``.
        degree: polynomial degree ``p``.
        parameterization: initial parameters of the points: ``"chord"``
            (chord length), ``"centripetal"`` (square roots of the chords,
            better at sharp turns such as an airfoil's leading edge) or
            ``"uniform"``; knots follow by averaging (The NURBS Book eq. 9.69),
            domain ``[0, 1]``.
        parameters: optional ``(m + 1,)`` initial parameters instead
            (increasing, from 0 to 1).
        knots: optional full clamped knot vector on ``[0, 1]`` (``n + p + 1``
            values) instead of the averaged one.
        start_tangent, end_tangent: optional directions (length-d vectors)
            of the curve's tangent at its ends: the second (second to last)
            control point then lies on the line through the end point in that
            direction (e.g. ``(0, 1)`` at an airfoil's leading edge makes the
            upper and lower curves meet with a common vertical tangent).
        iterations: parameter-correction rounds (each moves every parameter to
            its point's foot on the current fit and solves again).

    Returns:
        A `CurveFit`: the curve, the final parameters and the distances of
        the points to the curve.

    Notes:
        The end points are interpolated exactly, so two curves fitted to
        pieces that share an end point (an airfoil's upper and lower sides)
        share that point bit for bit.  The problem is well posed when every
        knot span holds data points (Schoenberg-Whitney); the averaged knots
        guarantee it for ``n <= m + 1``.
    """
    Q = np.asarray(points, dtype=np.float64)
    if Q.ndim != 2 or Q.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (m + 1, 2) or (m + 1, 3), got {Q.shape}")
    if not np.all(np.isfinite(Q)):
        raise ValueError("points must be finite")
    p = int(degree)
    n = int(n_control_points)
    if p < 1:
        raise ValueError(f"degree must be >= 1, got {degree!r}")
    min_n = p + 1 + (start_tangent is not None) + (end_tangent is not None)
    if n < max(min_n, p + 1) or n > Q.shape[0]:
        raise ValueError(
            f"n_control_points must be in [{max(min_n, p + 1)}, {Q.shape[0]}] (degree {p}, "
            f"{Q.shape[0]} points), got {n_control_points!r}"
        )
    dim = Q.shape[1]
    t0 = None if start_tangent is None else _unit(start_tangent, dim, "start_tangent")
    t1 = None if end_tangent is None else _unit(end_tangent, dim, "end_tangent")
    if parameters is None:
        t = _parameters(Q, parameterization)
    else:
        t = np.asarray(parameters, dtype=np.float64)
        if t.shape != (Q.shape[0],) or np.any(np.diff(t) <= 0) or t[0] != 0.0 or t[-1] != 1.0:
            raise ValueError(f"parameters must be {Q.shape[0]} increasing values from 0 to 1")
    if knots is None:
        knots = _averaged_knots(t, n, p)
    else:
        knots = np.asarray(knots, dtype=np.float64)
        if (knots.shape != (n + p + 1,) or np.any(np.diff(knots) < 0) or np.any(knots[:p + 1] != 0.0)
                or np.any(knots[n:] != 1.0)):
            raise ValueError(f"knots must be a clamped knot vector on [0, 1] with n + p + 1 = {n + p + 1} "
                             f"values")
    curve = None
    for it in range(int(iterations) + 1):
        P = _solve(_basis_matrix(t, knots, p, n), Q, t0, t1)
        curve = NurbsCurve(P, knots, p)
        steps = 4 if it < iterations else 8
        t = _correct(curve, Q, t, steps)
    errors = np.linalg.norm(np.asarray(curve.evaluate(t)) - Q, axis=1)
    return CurveFit(curve, t, errors)
