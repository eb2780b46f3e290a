r"""Least-squares B-spline curve fits at fixed parameters, for re-trimming (numpy, static).

A curve $C(t) = \sum_j N_{j,p}(t) Q_j$ with a fixed clamped knot vector is
fitted to samples $X_i$ at fixed parameters $t_i$ (the first and last
samples at the two ends of the knot vector's domain).  The end control
points are pinned to the end samples, $Q_0 = X_0$ and $Q_{n-1} = X_{N-1}$
(so the curve ends exactly at its vertices), and the interior ones solve

$$\min \| B_{:,1:n-1} Q_{1:n-1} - (X - B_{:,0} X_0 - B_{:,n-1} X_{N-1}) \|_2 .$$

All of this is linear in the samples: `fit_operator` returns the dense
matrix ``M`` (``n x N``) with ``Q = M @ X``, computed once; a fit is then one
matrix product, exactly differentiable, with static shapes.

(A private helper for `Retrim`; a shared ``nurbs.fit_curve`` may replace it.)
"""

from __future__ import annotations

import numpy as np

from ..nurbs import local_basis_numpy

__all__ = ["basis_matrix", "clamped_knots", "fit_operator", "gauss_samples", "greville"]

_GAUSS = {k: 0.5 * (np.polynomial.legendre.leggauss(k)[0] + 1.0) for k in range(1, 13)}


def basis_matrix(t, knots, degree: int) -> np.ndarray:
    """Dense ``(N, n)`` matrix of the B-spline basis ``N_{j,p}(t_i)``."""
    knots = np.asarray(knots, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).ravel()
    n = knots.size - degree - 1
    span, values = local_basis_numpy(t, knots, degree)
    out = np.zeros((t.size, n))
    rows = np.arange(t.size)
    for a in range(degree + 1):
        out[rows, span - degree + a] = values[:, a]
    return out


def clamped_knots(breakpoints, degree: int) -> tuple[float, ...]:
    """The clamped knot vector with simple interior knots at ``breakpoints`` (sorted, ends included)."""
    b = np.asarray(breakpoints, dtype=np.float64)
    return tuple(float(x) for x in np.concatenate([[b[0]] * degree, b, [b[-1]] * degree]))


def gauss_samples(knots, per_span: int) -> np.ndarray:
    """Sorted parameters: ``per_span`` Gauss-Legendre nodes in every knot span, and both domain ends."""
    if per_span not in _GAUSS:
        raise ValueError(f"per_span must be 1 to {max(_GAUSS)}, got {per_span}")
    k = np.unique(np.asarray(knots, dtype=np.float64))
    a, b = k[:-1, None], k[1:, None]
    inner = (a + (b - a) * _GAUSS[per_span][None, :]).ravel()
    return np.concatenate([[k[0]], inner, [k[-1]]])


def greville(knots, degree: int) -> np.ndarray:
    """Greville abscissae: a linear function's control points are its values there."""
    k = np.asarray(knots, dtype=np.float64)
    n = k.size - degree - 1
    return np.array([k[j + 1:j + degree + 1].mean() for j in range(n)])


def fit_operator(t, knots, degree: int) -> np.ndarray:
    """``M`` (``n x N``): control points ``Q = M @ X`` of the end-pinned least-squares fit.

    ``t[0]`` and ``t[-1]`` must be the two ends of the (clamped) knot
    vector's domain.  Raises ValueError when the interior problem is rank
    deficient (a knot span without enough samples).
    """
    t = np.asarray(t, dtype=np.float64)
    knots = np.asarray(knots, dtype=np.float64)
    n = knots.size - degree - 1
    if t[0] != knots[degree] or t[-1] != knots[n]:
        raise ValueError("fit_operator: the first and last parameters must be the ends of the domain")
    B = basis_matrix(t, knots, degree)
    N = t.size
    inner = B[:, 1:n - 1]
    q, r = np.linalg.qr(inner)  # full column rank expected: pinv = R^-1 Q^T
    diag = np.abs(np.diag(r))
    if diag.size and diag.min() <= 1e-10 * diag.max():
        raise ValueError(f"fit_operator: {n} control points cannot be fitted to {N} samples "
                         "(a knot span holds too few samples)")
    pinv = np.linalg.solve(r, q.T) if diag.size else np.zeros((0, N))
    # X - B[:, 0] X_0 - B[:, -1] X_{N-1}, as a matrix acting on X
    lift = np.eye(N)
    lift[:, 0] -= B[:, 0]
    lift[:, -1] -= B[:, n - 1]
    M = np.zeros((n, N))
    M[0, 0] = 1.0
    M[n - 1, N - 1] = 1.0
    M[1:n - 1] = pinv @ lift
    return M
