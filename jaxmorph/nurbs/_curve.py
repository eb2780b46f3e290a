"""`NurbsCurve`: a (rational) B-spline curve in 2-D (p-curves) or 3-D."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._eval import curve_derivatives
from ._insert import clamping_matrix, insertion_matrix
from ._knots import KnotVector, _check_order, make_knot_vector

__all__ = ["NurbsCurve"]


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def check_weights(weights, shape: tuple[int, ...], name: str = "weights") -> Array | None:
    """Validate weights: None, or positive finite values of the given shape."""
    if weights is None:
        return None
    weights = jnp.asarray(weights, dtype=jnp.float64)
    if weights.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {weights.shape}")
    if _is_concrete(weights):
        w = np.asarray(weights)
        if not np.all(np.isfinite(w)) or np.any(w <= 0):
            bad = np.argwhere(~(np.isfinite(w) & (w > 0)))[0]
            raise ValueError(
                f"{name} must be positive and finite; entry {tuple(int(i) for i in bad)} "
                f"is {w[tuple(bad)]!r}"
            )
    return weights


class NurbsCurve(eqx.Module):
    r"""A non-uniform rational B-spline curve.

    $$C(u) = \frac{\sum_i N_{i,p}(u)\, w_i P_i}{\sum_i N_{i,p}(u)\, w_i}$$

    Args:
        control_points: ``(n, d)`` control points, ``d = 2`` (a p-curve in a
            face's (u, v) space) or ``d = 3``.
        knots: the full knot vector, ``n + degree + 1`` non-decreasing values,
            repeated for multiplicity.  Clamped (end multiplicity
            ``degree + 1``) or unclamped; use :meth:`clamped` for an equal
            clamped curve.  Interior multiplicities up to ``degree``.
        degree: polynomial degree ``p >= 1``.
        weights: ``(n,)`` positive weights, or None for a non-rational curve.

    Control points and weights are arrays (differentiable, traced); the knot
    vector and degree are static, so changing control points never retraces
    a jitted function.

    Parameters outside the domain ``[knots[p], knots[n]]`` are **clamped** to
    it: the curve is continued by its end points, and derivatives with
    respect to such a parameter are zero.
    """

    control_points: Float[Array, "n d"]
    weights: Float[Array, " n"] | None
    knots: tuple[float, ...] = eqx.field(static=True)
    degree: int = eqx.field(static=True)

    def __init__(
        self,
        control_points: ArrayLike,
        knots: ArrayLike,
        degree: int,
        weights: ArrayLike | None = None,
    ):
        control_points = jnp.asarray(control_points, dtype=jnp.float64)
        if control_points.ndim != 2 or control_points.shape[1] not in (2, 3):
            raise ValueError(
                f"control_points must have shape (n, 2) or (n, 3), got {control_points.shape}"
            )
        n = control_points.shape[0]
        kv = make_knot_vector(knots, degree, n)
        self.control_points = control_points
        self.weights = check_weights(weights, (n,))
        self.knots = kv.knots
        self.degree = kv.degree

    # -- static description -------------------------------------------------

    @property
    def knot_vector(self) -> KnotVector:
        """The validated, hashable knot vector."""
        return KnotVector(self.knots, self.degree, self.control_points.shape[0])

    @property
    def domain(self) -> tuple[float, float]:
        """Parametric domain ``(u_min, u_max) = (knots[p], knots[n])``."""
        return self.knot_vector.domain

    @property
    def dimension(self) -> int:
        """Dimension ``d`` of the space the curve lives in (2 or 3)."""
        return self.control_points.shape[1]

    @property
    def is_rational(self) -> bool:
        return self.weights is not None

    # -- evaluation ---------------------------------------------------------

    def evaluate(self, u: ArrayLike) -> Float[Array, "... d"]:
        """Points ``C(u)`` for parameters of any shape: ``(...,)`` -> ``(..., d)``."""
        u = jnp.asarray(u, dtype=jnp.float64)
        return curve_derivatives(self.control_points, self.weights, u, self.knot_vector, 0)[
            ..., 0, :
        ]

    __call__ = evaluate

    def derivatives(self, u: ArrayLike, order: int) -> Float[Array, "... order+1 d"]:
        """``C^{(k)}(u)`` for ``k = 0..order``: ``(...,)`` -> ``(..., order + 1, d)``.

        Rational curves get exact rational derivatives (not those of the
        homogeneous curve).
        """
        order = _check_order(order)
        u = jnp.asarray(u, dtype=jnp.float64)
        return curve_derivatives(self.control_points, self.weights, u, self.knot_vector, order)

    # -- exact refinement ---------------------------------------------------

    def _apply(self, kv: KnotVector, matrix: np.ndarray) -> NurbsCurve:
        m = jnp.asarray(matrix)
        if self.weights is None:
            return NurbsCurve(m @ self.control_points, kv.knots, kv.degree)
        w = m @ self.weights
        pts = (m @ (self.control_points * self.weights[:, None])) / w[:, None]
        return NurbsCurve(pts, kv.knots, kv.degree, w)

    def insert_knot(self, u: float, times: int = 1) -> NurbsCurve:
        """An equal curve with knot ``u`` inserted ``times`` times (Boehm).

        ``u`` is static (a Python float strictly inside the domain); the
        resulting multiplicity may not exceed the degree.
        """
        kv, matrix = insertion_matrix(self.knot_vector, float(u), times)
        return self._apply(kv, matrix)

    def clamped(self) -> NurbsCurve:
        """An equal curve with a clamped knot vector (itself when already clamped)."""
        kv, matrix = clamping_matrix(self.knot_vector)
        if kv == self.knot_vector:
            return self
        return self._apply(kv, matrix)
