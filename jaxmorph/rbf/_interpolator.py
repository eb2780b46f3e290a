"""`RBFInterpolator`: RBF interpolation with optional polynomial, fitted with lineax."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._kernels import kernel_function, min_degree, needs_sigma
from ._sum import rbf_sum, squared_distances

__all__ = ["RBFInterpolator", "coincident_pairs", "kernel_matrix", "polynomial_matrix"]

# Kernel-matrix entries per evaluation chunk: 2**23 float64 = 64 MB.
_CHUNK_ENTRIES = 2**23


def kernel_matrix(x: Array, y: Array, kernel: str, sigma: float | Array) -> Array:
    """``phi(|x_i - y_j|)`` as an (M, N) matrix."""
    return kernel_function(kernel)(squared_distances(x, y), sigma)


def polynomial_matrix(x: Array, degree: int, shift: Array, scale: Array) -> Array:
    """Monomials of degree <= ``degree`` (0 or 1) of the shifted, scaled points: (M, m)."""
    if degree < 0:
        return jnp.zeros((x.shape[0], 0), dtype=x.dtype)
    cols = [jnp.ones((x.shape[0],), dtype=x.dtype)]
    if degree >= 1:
        xs = (x - shift) / scale
        cols += [xs[:, q] for q in range(x.shape[1])]
    return jnp.stack(cols, axis=-1)


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def coincident_pairs(points) -> list[tuple[int, int]]:
    """Index pairs (i < j) of points closer than 1e-12 of the set's extent (sorted)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    span = float(np.ptp(points, axis=0).max()) if points.shape[0] > 1 else 1.0
    return sorted(cKDTree(points).query_pairs(1e-12 * max(span, 1e-300)))


def _check_coincident(centers: np.ndarray, name: str = "centers") -> None:
    pairs = coincident_pairs(centers)
    if pairs:
        shown = ", ".join(f"({i}, {j})" for i, j in pairs[:10])
        more = f" and {len(pairs) - 10} more" if len(pairs) > 10 else ""
        raise ValueError(f"{name} has coincident points: indices {shown}{more}")


class RBFInterpolator(eqx.Module):
    r"""RBF interpolant $s(x) = \sum_i w_i \phi(|x - c_i|) + p(x)$, fitted at construction.

    Args:
        centers: (N, Q) interpolation centers, Q = 2 or 3.
        values: (N,) or (N, D) values at the centers (e.g. displacements).
        kernel: kernel name (see :mod:`jaxmorph.rbf` ``KERNELS``).
        sigma: support radius / shape parameter (ignored by the thin-plate
            spline); ``epsilon = 1 / sigma`` in scipy's convention.
        degree: polynomial augmentation: None (the kernel's minimum: 1 for
            the thin-plate spline, 0 for the multiquadric, none otherwise),
            -1 (none), 0 (constant) or 1 (affine: affine fields are then
            reproduced exactly).

    Notes:
        The saddle-point system $[A\ P; P^T\ 0]$ is solved by LU with lineax.
        It is well posed for distinct centers when the kernel is positive
        definite (inverse multiquadric, Gaussian, Wendland in up to 3-D) or
        conditionally positive definite of the given order with unisolvent
        centers (thin-plate spline with degree 1 needs Q + 1 points not on a
        hyperplane).  Coincident centers are rejected with their indices
        (checked when the centers are concrete, not under jit).  The fit is
        differentiable in centers and values; evaluation in the points too.
    """

    centers: Float[Array, "n q"]
    coefficients: Float[Array, "n d"]
    polynomial: Float[Array, "m d"]
    shift: Float[Array, " q"]
    scale: Float[Array, ""]
    sigma: Float[Array, ""]
    kernel: str = eqx.field(static=True)
    degree: int = eqx.field(static=True)
    scalar: bool = eqx.field(static=True)

    def __init__(
        self,
        centers: ArrayLike,
        values: ArrayLike,
        kernel: str = "inverse_multiquadric",
        sigma: float | ArrayLike = 1.0,
        degree: int | None = None,
    ):
        kernel_function(kernel)
        centers = jnp.asarray(centers, dtype=jnp.float64)
        values = jnp.asarray(values, dtype=jnp.float64)
        if centers.ndim != 2 or centers.shape[1] not in (1, 2, 3):
            raise ValueError(f"centers must have shape (N, 2) or (N, 3), got {centers.shape}")
        n, q = centers.shape
        scalar = values.ndim == 1
        if scalar:
            values = values[:, None]
        if values.ndim != 2 or values.shape[0] != n:
            raise ValueError(
                f"values must have shape ({n},) or ({n}, D) to match centers, got "
                f"{values.shape if not scalar else values.shape[:1]}"
            )
        lowest = min_degree(kernel)
        if degree is None:
            degree = lowest
        if degree not in (-1, 0, 1):
            raise ValueError(f"degree must be None, -1, 0 or 1, got {degree!r}")
        if degree < lowest:
            raise ValueError(
                f"kernel {kernel!r} needs a polynomial of degree >= {lowest}, got degree {degree}"
            )
        if needs_sigma(kernel) and _is_concrete(sigma) and not float(np.asarray(sigma)) > 0:
            raise ValueError(f"sigma must be positive, got {sigma!r}")
        m = 0 if degree < 0 else 1 + (q if degree >= 1 else 0)
        if n < max(m, 1):
            raise ValueError(f"centers: need at least {max(m, 1)} points for degree {degree}")
        if _is_concrete(centers):
            _check_coincident(np.asarray(centers))

        sigma = jnp.asarray(sigma, dtype=jnp.float64)
        shift = 0.5 * (centers.max(0) + centers.min(0))
        scale = jnp.maximum(0.5 * jnp.max(centers.max(0) - centers.min(0)), 1e-300)
        A = kernel_matrix(centers, centers, kernel, sigma)
        P = polynomial_matrix(centers, degree, shift, scale)
        if m:
            top = jnp.concatenate([A, P], axis=1)
            bottom = jnp.concatenate([P.T, jnp.zeros((m, m))], axis=1)
            system = jnp.concatenate([top, bottom], axis=0)
            rhs = jnp.concatenate([values, jnp.zeros((m, values.shape[1]))], axis=0)
        else:
            system, rhs = A, values
        operator = lx.MatrixLinearOperator(system)
        solve = jax.vmap(lambda b: lx.linear_solve(operator, b, solver=lx.LU()).value,
                         in_axes=1, out_axes=1)
        solution = solve(rhs)
        self.centers = centers
        self.coefficients = solution[:n]
        self.polynomial = solution[n:]
        self.shift = shift
        self.scale = scale
        self.sigma = sigma
        self.kernel = kernel
        self.degree = degree
        self.scalar = scalar

    def _evaluate_block(self, x: Array) -> Array:
        out = rbf_sum(x, self.centers, self.coefficients, self.sigma, self.kernel)
        if self.polynomial.shape[0]:
            out = out + polynomial_matrix(x, self.degree, self.shift, self.scale) @ self.polynomial
        return out

    def __call__(self, x: ArrayLike, chunk_size: int | None = None) -> Float[Array, "m d"]:
        """Evaluate at points (M, Q) -> (M, D) (or (M,) for scalar values).

        Evaluation runs in chunks of ``chunk_size`` points (default: about
        2**23 kernel entries per chunk, 64 MB), so memory stays bounded for
        any M.
        """
        x = jnp.asarray(x, dtype=jnp.float64)
        if x.ndim != 2 or x.shape[1] != self.centers.shape[1]:
            raise ValueError(
                f"points must have shape (M, {self.centers.shape[1]}), got {x.shape}"
            )
        m = x.shape[0]
        if chunk_size is None:
            chunk_size = max(256, _CHUNK_ENTRIES // max(1, self.centers.shape[0]))
        if m <= chunk_size:
            out = self._evaluate_block(x)
        else:
            n_chunks = -(-m // chunk_size)
            pad = n_chunks * chunk_size - m
            xp = jnp.concatenate([x, jnp.broadcast_to(x[:1], (pad, x.shape[1]))]) if pad else x
            blocks = jax.lax.map(self._evaluate_block, xp.reshape(n_chunks, chunk_size, -1))
            out = blocks.reshape(n_chunks * chunk_size, -1)[:m]
        return out[:, 0] if self.scalar else out
