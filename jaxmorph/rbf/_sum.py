r"""The RBF sum $f(x_i) = \sum_j \phi(|x_i - c_j|)\, w_j$ with a structured forward-mode rule.

Differentiating the sum naively (what ``jax.jvp`` does by itself) pushes every
tangent through the whole (N, M) kernel matrix: for ``jax.jacfwd`` with
respect to 100 design variables at 2e5 points that is 6e8 kernel tangents
and several GB.  With $A_{ij} = 2\phi'(r^2_{ij})$, the tangent is

$$df_i = \sum_j A_{ij} w_j (x_i - c_j)\cdot(dx_i - dc_j) + \sum_j \phi_{ij}\, dw_j
        + \sum_j \partial_\sigma\phi_{ij}\, w_j\, d\sigma ,$$

which is a few matrix products with the same (N, M) matrices for every
tangent: batched over many tangents (``jacfwd``) they become dense GEMMs.
Tangents that are symbolically zero (points or centers that do not depend on
the design) cost nothing.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from ._kernels import kernel_function

__all__ = ["rbf_sum", "squared_distances"]


def squared_distances(x, y):
    """``|x_i - y_j|^2`` for x (M, Q), y (N, Q), summed coordinate by coordinate.

    Writing the sum over the Q coordinates out (instead of reducing a
    trailing axis) was several times faster on the CPU.
    """
    r2 = 0.0
    for q in range(x.shape[-1]):
        r2 = r2 + (x[:, q, None] - y[None, :, q]) ** 2
    return r2


@functools.partial(jax.custom_jvp, nondiff_argnums=(4,))
def rbf_sum(x, centers, weights, sigma, kernel: str):
    """``phi(|x_i - c_j|) @ weights``: (N, Q), (M, Q), (M, D) -> (N, D)."""
    return kernel_function(kernel)(squared_distances(x, centers), sigma) @ weights


def _zero(t) -> bool:
    return isinstance(t, SymbolicZero)


@functools.partial(rbf_sum.defjvp, symbolic_zeros=True)
def _rbf_sum_jvp(kernel, primals, tangents):
    x, c, w, sigma = primals
    dx, dc, dw, dsigma = tangents
    phi = kernel_function(kernel)
    r2 = squared_distances(x, c)
    K, dK = jax.jvp(lambda r: phi(r, sigma), (r2,), (jnp.ones_like(r2),))
    out = K @ w
    tangent = jnp.zeros_like(out)
    A = 2.0 * dK
    n_q = x.shape[1]
    if not _zero(dx):
        # sum_j A_ij w_jd (x_i - c_j) . dx_i = [ (A w)_id x_ia - (A (w c))_ida ] dx_ia
        Aw = A @ w
        Awc = (A @ (w[:, :, None] * c[:, None, :]).reshape(c.shape[0], -1)).reshape(
            x.shape[0], w.shape[1], n_q
        )
        jac_x = Aw[:, :, None] * x[:, None, :] - Awc
        # written out over the Q coordinates: an einsum here became a batched
        # tiny matrix-vector product under jacfwd, several times slower
        for a in range(n_q):
            tangent = tangent + jac_x[:, :, a] * dx[:, a, None]
    # the center and weight terms share one product: [B | K] @ [V ; dw], with
    # B^a_ij = A_ij (c_ja - x_ia) and V^a_jd = w_jd dc_ja, since
    # - sum_j A_ij w_jd (x_i - c_j) . dc_j = sum_a sum_j B^a_ij V^a_jd
    blocks, factors = [], []
    if not _zero(dc):
        blocks += [A * (c[None, :, a] - x[:, a, None]) for a in range(n_q)]
        factors += [w * dc[:, a, None] for a in range(n_q)]
    if not _zero(dw):
        blocks.append(K)
        factors.append(dw)
    if blocks:
        tangent = tangent + jnp.concatenate(blocks, axis=1) @ jnp.concatenate(factors, axis=0)
    if not _zero(dsigma):
        _, dK_ds = jax.jvp(lambda s: phi(r2, s), (sigma,), (jnp.ones_like(sigma),))
        tangent = tangent + (dK_ds @ w) * dsigma
    return out, tangent
