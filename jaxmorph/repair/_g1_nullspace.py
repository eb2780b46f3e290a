r"""The jaxopt-free G1 backend: null-space elimination + optimistix Gauss-Newton.

The linear constraints $A x = c$ ($A$ with orthonormal rows) are eliminated by
$x = A^T c + L N z$, $N$ an orthonormal basis of $\ker A$ and $L$ a length
scale; since $A^T c \perp N z$,

$$\tfrac12 \|g(x)\|^2 + \tfrac12 \frac{\lambda}{L^2} \|x\|^2
  = \tfrac12 \|g(A^T c + L N z)\|^2 + \tfrac12 \lambda \|z\|^2 + \text{const},$$

an unconstrained least-squares problem in $z$ with residual
$(g, \sqrt\lambda\, z)$, solved by `optimistix.least_squares` (Gauss-Newton)
and differentiated by `optimistix.ImplicitAdjoint`: forward and reverse mode
work natively.

The G1 residual depends on the corrections $X$ (``x = X.reshape(-1)``) only
through $\theta + G X$ (surface derivatives at the test points,
``G = data[0]``), so the elimination is applied to $G$ and $\theta$ once and
Gauss-Newton works with $\theta + G X_p$ and $L\,G N$ (``(4, T, 3, z)``, computed
once by `reduce`).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

__all__ = ["reduce", "solve"]


def reduce(G: np.ndarray, null: np.ndarray, scale: float) -> np.ndarray:
    """``scale * G N`` as ``(4, T, 3, z)`` (numpy): the derivative rows on the reduced coordinates."""
    n_u = G.shape[2]
    return scale * np.einsum("ktu,ujz->ktjz", G, null.reshape(n_u, 3, null.shape[1]))


def _residual(residual, z, args):
    theta, data, sqrt_weight = args
    return residual(z, theta, data), sqrt_weight * z


def solve(residual: Callable, theta, data, A: Float[Array, "m n"], c: Float[Array, " m"],
          null: Float[Array, "n z"], reduced: Float[Array, "4 t 3 z"], *, regularization: float,
          scale: float, rtol: float, atol: float, max_steps: int, throw: bool) -> Float[Array, "u 3"]:
    """``argmin 1/2 |residual(x, theta, data)|^2 + 1/2 (regularization / scale^2) |x|^2`` s.t.
    ``A x = c``, returned as ``X = x.reshape(-1, 3)``.

    ``A`` has orthonormal rows and ``null`` is an orthonormal basis of its
    kernel; ``residual`` depends on ``x`` only through
    ``theta + einsum("ktu,uj->ktj", data[0], X)`` and accepts the reduced
    ``data[0]`` of shape ``(4, T, 3, z)``; ``reduced`` = ``reduce(data[0], null, scale)``.
    """
    X_p = (A.T @ c).reshape(-1, 3)
    if null.shape[1] == 0:
        return X_p
    G = data[0]
    theta_z = theta + jnp.einsum("ktu,uj->ktj", G, X_p)
    solver = optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lx.QR())
    args = (theta_z, (reduced,) + tuple(data[1:]), jnp.sqrt(regularization))
    fn = eqx.Partial(_residual, residual)
    sol = optx.least_squares(fn, solver, jnp.zeros(null.shape[1], X_p.dtype), args=args,
                             max_steps=max_steps, adjoint=optx.ImplicitAdjoint(), throw=throw)
    return X_p + scale * (null @ sol.value).reshape(-1, 3)
