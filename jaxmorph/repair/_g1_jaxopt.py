r"""The jaxopt G1 backend: Gauss-Newton steps, each an equality-constrained QP.

The only module of jaxmorph that imports jaxopt.  It solves

$$\min_x \varphi(x) = \tfrac12 \|g(x, \theta)\|^2 + \tfrac12 \mu \|x\|^2
  \quad\text{s.t.}\quad A x = c, \qquad \mu = \lambda / L^2,$$

by Gauss-Newton: at $x_k$ (feasible), with $J = \partial g / \partial x$,
the step $d$ solves the QP $\min_d \tfrac12 d^T (J^T J + \mu I) d +
(J^T g + \mu x_k)^T d$ s.t. $A d = c - A x_k$
(`jaxopt.EqualityConstrainedQP`, its KKT system solved densely by LU).

jaxopt's solvers carry custom VJPs only, so `jax.jacfwd` cannot go through
them.  The whole solve is therefore a `jax.custom_jvp`: at the converged
$x^*$ (with multiplier $\nu$), the KKT conditions
$\nabla_x \varphi(x^*, \theta) + A^T \nu = 0$, $A x^* = c$ give the tangent

$$\begin{pmatrix} \nabla^2_{xx}\varphi & A^T \\ A & 0 \end{pmatrix}
  \begin{pmatrix} \dot x \\ \dot\nu \end{pmatrix}
  = \begin{pmatrix} -\partial_\theta \nabla_x \varphi\, \dot\theta \\ \dot c \end{pmatrix}$$

with the exact Hessian (second derivatives of $g$ included); both this system
and the QPs get the augmented-Lagrangian term $\rho A^T A$ in their (1, 1)
block ($\rho = \max |H|$; exact, since $A \dot x = \dot c$), without which the
directions fixed by the constraints carry only $\mu$.  The rule is
linear in the tangents, so reverse mode works through it too (JAX transposes
it).  The constraint rows $A$ and the static data are constants: their
tangents are ignored.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import jaxopt
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float

__all__ = ["solve"]


def _dense_solve(matvec, b, init=None, tol=None, maxiter=None, **kwargs):
    """A ``solve`` for jaxopt: materialise the (small) linear operator and LU-solve it."""
    flat, unravel = ravel_pytree(b)

    def mv(v):
        return ravel_pytree(matvec(unravel(v)))[0]

    K = jax.jacfwd(mv)(jnp.zeros_like(flat))
    return unravel(jnp.linalg.solve(K, flat))


def _gauss_newton(residual, A, c, theta, data, mu, scale, tol, max_steps):
    qp = jaxopt.EqualityConstrainedQP(solve=_dense_solve)
    eye = jnp.eye(A.shape[1], dtype=c.dtype)

    def fun(x):
        return residual(x, theta, data)

    def body(state):
        k, x, _ = state
        g = fun(x)
        J = jax.jacfwd(fun)(x)
        Q = J.T @ J + mu * eye
        q = J.T @ g + mu * x
        b = c - A @ x
        # augmented Lagrangian term rho |A d - b|^2 / 2: the same QP solution, a better-conditioned
        # KKT matrix (directions fixed by the constraints otherwise carry only mu)
        rho = jnp.max(jnp.abs(Q))
        step = qp.run(params_obj=(Q + rho * (A.T @ A), q - rho * (A.T @ b)),
                      params_eq=(A, b)).params.primal
        return k + 1, x + step, jnp.max(jnp.abs(step))

    def cond(state):
        k, _, size = state
        return (k < max_steps) & (size > tol * scale)

    x0 = A.T @ c  # A has orthonormal rows: the minimum-norm feasible point
    k, x, size = jax.lax.while_loop(cond, body, (0, x0, jnp.asarray(jnp.inf, c.dtype)))
    return x, size <= tol * scale


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 5))
def _solve(residual, A, c, theta, data, options):
    mu, scale, tol, max_steps, throw = options
    x, converged = _gauss_newton(residual, A, c, theta, data, mu, scale, tol, max_steps)
    if throw:
        x = eqx.error_if(x, jnp.logical_not(converged),
                         "G1Repair (jaxopt): Gauss-Newton did not converge; raise max_steps or "
                         "check that the reference model is G1 on the selected edges")
    return x


@_solve.defjvp
def _solve_jvp(residual, options, primals, tangents):
    A, c, theta, data = primals
    _, dc, dtheta, _ = tangents
    mu = options[0]
    x = _solve(residual, A, c, theta, data, options)

    def gradient(x, theta):
        g, pullback = jax.vjp(lambda y: residual(y, theta, data), x)
        return pullback(g)[0] + mu * x

    H = jax.jacfwd(gradient, argnums=0)(x, theta)
    _, dF = jax.jvp(lambda t: gradient(x, t), (theta,), (dtheta,))
    n, m = x.shape[0], A.shape[0]
    # first row plus rho A^T (A dx - dc) = 0: the same solution, a well-conditioned (1, 1) block
    rho = jnp.max(jnp.abs(H))
    K = jnp.block([[H + rho * (A.T @ A), A.T], [A, jnp.zeros((m, m), A.dtype)]])
    lu = jsl.lu_factor(K)
    dx = jsl.lu_solve(lu, jnp.concatenate([-dF + rho * (A.T @ dc), dc]))[:n]
    return x, dx


def solve(residual: Callable, A: Float[Array, "m n"], c: Float[Array, " m"], theta, data, *,
          regularization: float, scale: float, tol: float, max_steps: int,
          throw: bool) -> Float[Array, " n"]:
    """``argmin 1/2 |residual(x, theta, data)|^2 + 1/2 (regularization / scale^2) |x|^2`` s.t.
    ``A x = c`` (``A``: orthonormal rows), forward- and reverse-mode differentiable in ``c, theta``."""
    if A.shape[0] == A.shape[1]:
        return A.T @ c  # no freedom left
    options = (float(regularization) / scale**2, float(scale), float(tol), int(max_steps), bool(throw))
    return _solve(residual, A, c, theta, data, options)
