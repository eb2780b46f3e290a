"""`NurbsSurface`: a (rational) tensor-product B-spline surface in 3-D."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._curve import check_weights
from ._eval import surface_derivatives
from ._insert import clamping_matrix, insertion_matrix
from ._knots import KnotVector, _check_order, make_knot_vector

__all__ = ["NurbsSurface"]


class NurbsSurface(eqx.Module):
    r"""A non-uniform rational tensor-product B-spline surface.

    $$S(u, v) = \frac{\sum_{i,j} N_{i,p}(u) N_{j,q}(v)\, w_{ij} P_{ij}}
                     {\sum_{i,j} N_{i,p}(u) N_{j,q}(v)\, w_{ij}}$$

    Args:
        control_points: ``(nu, nv, 3)``; ``[i, j]`` is the i-th pole along u
            and the j-th along v.
        knots_u, knots_v: full knot vectors (``nu + degree_u + 1`` and
            ``nv + degree_v + 1`` values).
        degree_u, degree_v: degrees ``p, q >= 1``.
        weights: ``(nu, nv)`` positive weights or None (non-rational).

    As for :class:`NurbsCurve`, arrays are traced and knots/degrees static;
    parameters outside the domain are clamped to it.
    """

    control_points: Float[Array, "nu nv 3"]
    weights: Float[Array, "nu nv"] | None
    knots_u: tuple[float, ...] = eqx.field(static=True)
    knots_v: tuple[float, ...] = eqx.field(static=True)
    degree_u: int = eqx.field(static=True)
    degree_v: int = eqx.field(static=True)

    def __init__(
        self,
        control_points: ArrayLike,
        knots_u: ArrayLike,
        knots_v: ArrayLike,
        degree_u: int,
        degree_v: int,
        weights: ArrayLike | None = None,
    ):
        control_points = jnp.asarray(control_points, dtype=jnp.float64)
        if control_points.ndim != 3 or control_points.shape[2] != 3:
            raise ValueError(
                f"control_points must have shape (nu, nv, 3), got {control_points.shape}"
            )
        nu, nv = control_points.shape[:2]
        kv_u = make_knot_vector(knots_u, degree_u, nu, name="knots_u")
        kv_v = make_knot_vector(knots_v, degree_v, nv, name="knots_v")
        self.control_points = control_points
        self.weights = check_weights(weights, (nu, nv))
        self.knots_u, self.degree_u = kv_u.knots, kv_u.degree
        self.knots_v, self.degree_v = kv_v.knots, kv_v.degree

    # -- static description -------------------------------------------------

    @property
    def knot_vector_u(self) -> KnotVector:
        return KnotVector(self.knots_u, self.degree_u, self.control_points.shape[0])

    @property
    def knot_vector_v(self) -> KnotVector:
        return KnotVector(self.knots_v, self.degree_v, self.control_points.shape[1])

    @property
    def domain(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``((u_min, u_max), (v_min, v_max))``."""
        return (self.knot_vector_u.domain, self.knot_vector_v.domain)

    @property
    def is_rational(self) -> bool:
        return self.weights is not None

    # -- evaluation ---------------------------------------------------------

    def evaluate(self, u: ArrayLike, v: ArrayLike) -> Float[Array, "... 3"]:
        """Points ``S(u, v)``; ``u`` and ``v`` broadcast together: ``(...,)`` -> ``(..., 3)``."""
        return self.derivatives(u, v, 0)[..., 0, 0, :]

    __call__ = evaluate

    def derivatives(
        self, u: ArrayLike, v: ArrayLike, order: int
    ) -> Float[Array, "... order+1 order+1 3"]:
        r"""Partial derivatives: ``[..., k, l, :]`` = $\partial^{k+l} S / \partial u^k \partial v^l$.

        All ``k, l <= order`` are returned (also ``k + l > order``).
        """
        order = _check_order(order)
        u = jnp.asarray(u, dtype=jnp.float64)
        v = jnp.asarray(v, dtype=jnp.float64)
        return surface_derivatives(
            self.control_points,
            self.weights,
            u,
            v,
            self.knot_vector_u,
            self.knot_vector_v,
            order,
        )

    def normal(self, u: ArrayLike, v: ArrayLike) -> Float[Array, "... 3"]:
        """Unit normal ``S_u x S_v / |S_u x S_v|``."""
        d = self.derivatives(u, v, 1)
        n = jnp.cross(d[..., 1, 0, :], d[..., 0, 1, :])
        return n / jnp.linalg.norm(n, axis=-1, keepdims=True)

    # -- exact refinement ---------------------------------------------------

    def _apply(self, kv_u: KnotVector, mu: np.ndarray, kv_v: KnotVector, mv: np.ndarray):
        mu_, mv_ = jnp.asarray(mu), jnp.asarray(mv)

        def lift(x):
            return jnp.einsum("ai,ij...,bj->ab...", mu_, x, mv_)

        if self.weights is None:
            pts = lift(self.control_points)
            return NurbsSurface(pts, kv_u.knots, kv_v.knots, kv_u.degree, kv_v.degree)
        w = lift(self.weights)
        pts = lift(self.control_points * self.weights[..., None]) / w[..., None]
        return NurbsSurface(pts, kv_u.knots, kv_v.knots, kv_u.degree, kv_v.degree, w)

    def insert_knot(
        self, u: float | None = None, v: float | None = None, times: int = 1
    ) -> NurbsSurface:
        """An equal surface with knot ``u`` (or ``v``) inserted ``times`` times.

        Give exactly one of ``u`` and ``v`` (static Python floats strictly
        inside the domain); multiplicities may not exceed the degree.
        """
        if (u is None) == (v is None):
            raise ValueError("insert_knot takes exactly one of u= and v=")
        kv_u, kv_v = self.knot_vector_u, self.knot_vector_v
        mu, mv = np.eye(kv_u.n), np.eye(kv_v.n)
        if u is not None:
            kv_u, mu = insertion_matrix(kv_u, float(u), times)
        else:
            kv_v, mv = insertion_matrix(kv_v, float(v), times)
        return self._apply(kv_u, mu, kv_v, mv)

    def clamped(self) -> NurbsSurface:
        """An equal surface with clamped knot vectors in both directions."""
        kv_u, mu = clamping_matrix(self.knot_vector_u)
        kv_v, mv = clamping_matrix(self.knot_vector_v)
        if kv_u == self.knot_vector_u and kv_v == self.knot_vector_v:
            return self
        return self._apply(kv_u, mu, kv_v, mv)
