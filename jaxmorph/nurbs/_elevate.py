"""Degree elevation and general refinement of B-splines as static linear maps.

Raising the degree of a clamped B-spline by ``t`` (each distinct knot's
multiplicity grows by ``t``, the end knots included) gives a space that
contains the old one, so the old basis functions are exact linear
combinations of the new ones.  The same holds for any refinement: a knot
vector of degree ``p' >= p`` whose every interior knot of the old vector
appears with multiplicity at least ``m + p' - p``.

The matrix of those combinations depends only on the two knot vectors, so
it is computed once with numpy: both bases are evaluated at Gauss points in
every span of the new knot vector and the (overdetermined, exactly
consistent) system is solved by least squares.  Applied to homogeneous
control points it refines rational curves and surfaces as well; the
result is differentiable in control points and weights.
"""

from __future__ import annotations

import functools

import numpy as np

from ._curve import NurbsCurve
from ._knots import KnotVector, local_basis_numpy, make_knot_vector
from ._surface import NurbsSurface

__all__ = [
    "elevate_curve",
    "elevate_surface",
    "elevated_knot_vector",
    "refine_curve",
    "refine_surface",
    "refinement_matrix",
]


def _basis_dense(u: np.ndarray, kv: KnotVector) -> np.ndarray:
    """All ``n`` basis functions at ``u`` (numpy): ``(len(u), n)``."""
    span, values = local_basis_numpy(u, kv.knots, kv.degree)
    out = np.zeros((span.size, kv.n))
    rows = np.arange(span.size)
    for a in range(kv.degree + 1):
        out[rows, span - kv.degree + a] = values[:, a]
    return out


def elevated_knot_vector(kv: KnotVector, times: int) -> KnotVector:
    """The knot vector of degree ``p + times``: every distinct knot gets ``times`` more copies."""
    if isinstance(times, bool) or not isinstance(times, (int, np.integer)) or times < 0:
        raise ValueError(f"times must be a non-negative int, got {times!r}")
    if not kv.is_clamped:
        raise ValueError("degree elevation needs a clamped knot vector (use .clamped() first)")
    values, mults = kv.distinct()
    knots = [k for k, m in zip(values, mults) for _ in range(m + int(times))]
    n = len(knots) - kv.degree - int(times) - 1
    return make_knot_vector(knots, kv.degree + int(times), n)


@functools.lru_cache(maxsize=256)
def refinement_matrix(old: KnotVector, new: KnotVector) -> np.ndarray:
    """The ``(new.n, old.n)`` matrix ``M`` with ``N_old(u) = N_new(u) @ M`` on the domain.

    Raises:
        ValueError: when the domains differ or the new space does not
            contain the old one (a missing knot, too low a degree).
    """
    if old.domain != new.domain:
        raise ValueError(f"domains differ: {old.domain} and {new.domain}")
    if new.degree < old.degree:
        raise ValueError(f"new degree {new.degree} is lower than {old.degree}")
    breaks = sorted(set(new.knots) | set(old.knots))
    lo, hi = new.domain
    breaks = [b for b in breaks if lo <= b <= hi]
    x, _ = np.polynomial.legendre.leggauss(new.degree + 2)
    x = 0.5 * (x + 1.0)
    u = np.concatenate([a + (b - a) * x for a, b in zip(breaks[:-1], breaks[1:]) if b > a])
    a_new = _basis_dense(u, new)
    a_old = _basis_dense(u, old)
    matrix, *_ = np.linalg.lstsq(a_new, a_old, rcond=None)
    residual = np.abs(a_new @ matrix - a_old).max()
    if residual > 1e-10:
        raise ValueError(
            f"the new knot vector does not contain the old B-spline space (residual {residual:.2e})"
        )
    # entries that are zero in exact arithmetic
    matrix[np.abs(matrix) < 1e-15] = 0.0
    return matrix


def _check_times(times, name: str) -> int:
    if isinstance(times, bool) or not isinstance(times, (int, np.integer)) or times < 0:
        raise ValueError(f"{name} must be a non-negative int, got {times!r}")
    return int(times)


def elevate_curve(curve: NurbsCurve, times: int = 1) -> NurbsCurve:
    """An equal curve of degree ``curve.degree + times`` (clamped first when needed)."""
    times = _check_times(times, "times")
    curve = curve.clamped()
    if times == 0:
        return curve
    return refine_curve(curve, elevated_knot_vector(curve.knot_vector, times))


def refine_curve(curve: NurbsCurve, knot_vector: KnotVector) -> NurbsCurve:
    """An equal curve on a finer knot vector (higher degree and/or more knots).

    The new knot vector must span a space containing the old one on the same
    domain (ValueError otherwise).
    """
    curve = curve.clamped()
    return curve._apply(knot_vector, refinement_matrix(curve.knot_vector, knot_vector))


def refine_surface(surface: NurbsSurface, knot_vector_u: KnotVector,
                   knot_vector_v: KnotVector) -> NurbsSurface:
    """An equal surface on finer knot vectors (higher degree and/or more knots).

    The new knot vectors must span spaces containing the old ones on the
    same domain (ValueError otherwise).
    """
    surface = surface.clamped()
    mu = refinement_matrix(surface.knot_vector_u, knot_vector_u)
    mv = refinement_matrix(surface.knot_vector_v, knot_vector_v)
    return surface._apply(knot_vector_u, mu, knot_vector_v, mv)


def elevate_surface(surface: NurbsSurface, times_u: int = 0, times_v: int = 0) -> NurbsSurface:
    """An equal surface with degrees raised by ``times_u`` and ``times_v``."""
    times_u = _check_times(times_u, "times_u")
    times_v = _check_times(times_v, "times_v")
    surface = surface.clamped()
    kv_u = elevated_knot_vector(surface.knot_vector_u, times_u)
    kv_v = elevated_knot_vector(surface.knot_vector_v, times_v)
    return refine_surface(surface, kv_u, kv_v)
