"""Geometry at parameters fixed on the host: basis rows in NumPy, a small gather-and-sum in JAX.

The wing constraints find their parameters (piercing points, leading-edge
points, quadrature nodes) without derivatives, on the host.  At those
parameters the basis functions are constants, so the geometry there is a
gather of control points and a weighted sum: cheap to compile (no general
NURBS evaluator in the traced graph) and exactly differentiable in the
control points and weights.  Where the parameters themselves move with the
model, the callers shift the values to first order with the next
derivative (a Taylor step of zero length: exact derivatives).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array

from ._constraints import _basis_ders_np
from ._constraints import _curve_rows as _curve_rows  # noqa: F401  (the slab volume's)

__all__: list[str] = []


def _rows_np(surface, u: np.ndarray, v: np.ndarray, order: int):
    """Basis rows of ``surface`` at fixed (u, v) (NumPy): indices ``(N, p+1)``, ``(N, q+1)`` and
    derivatives ``(N, order+1, p+1)``, ``(N, order+1, q+1)``."""
    su, bu = _basis_ders_np(np.asarray(u, dtype=np.float64), surface.knots_u, surface.degree_u, order)
    sv, bv = _basis_ders_np(np.asarray(v, dtype=np.float64), surface.knots_v, surface.degree_v, order)
    iu = (su[:, None] - surface.degree_u + np.arange(surface.degree_u + 1)).astype(np.int32)
    iv = (sv[:, None] - surface.degree_v + np.arange(surface.degree_v + 1)).astype(np.int32)
    return iu, iv, bu, bv


def _rows_shapes(surface, n: int, order: int):
    p1, q1 = surface.degree_u + 1, surface.degree_v + 1
    return (jax.ShapeDtypeStruct((n, p1), jnp.int32), jax.ShapeDtypeStruct((n, q1), jnp.int32),
            jax.ShapeDtypeStruct((n, order + 1, p1), jnp.float64),
            jax.ShapeDtypeStruct((n, order + 1, q1), jnp.float64))


def _from_rows(surface, rows, order: int) -> Array:
    """``(N, order+1, order+1, 3)`` surface derivatives from host basis rows: a small gather and sum,
    differentiable in the control points and weights (the parameters are constants)."""
    iu, iv, bu, bv = lax.stop_gradient(rows)
    cp = surface.control_points
    if surface.weights is not None:
        cp = jnp.concatenate([cp * surface.weights[..., None], surface.weights[..., None]], axis=-1)
    local = cp[iu[:, :, None], iv[:, None, :]]  # (N, p+1, q+1, c)
    h = jnp.einsum("nlb,nkbc->nklc", bv, jnp.einsum("nka,nabc->nkbc", bu, local))
    if surface.weights is None:
        return h
    a, w = h[..., :3], h[..., 3]
    out = [[None] * (order + 1) for _ in range(order + 1)]
    for k in range(order + 1):
        for l in range(order + 1):
            val = a[:, k, l]
            for i in range(k + 1):
                for j in range(l + 1):
                    if i or j:
                        val = val - math.comb(k, i) * math.comb(l, j) * w[:, i, j, None] * out[k - i][l - j]
            out[k][l] = val / w[:, 0, 0, None]
    return jnp.stack([jnp.stack(row, axis=1) for row in out], axis=1)
