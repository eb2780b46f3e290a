r"""Parametric effectiveness (Castonguay & Nadarajah; the paper's section 3.1).

How much of the first-order improvement that free boundary-node movement
could give does a parameterization reach, for the same RMS boundary
displacement?

Derivation
----------
Let ``g = dF/dx`` be the objective's gradient with respect to the boundary
nodes (flattened to ``N = n_nodes * dim`` entries), ``J = dx/db`` the
``(N, n_dof)`` Jacobian of the parameterization and ``W`` the diagonal,
positive weight matrix of the RMS norm (per-node weights repeated for each
coordinate; the identity when no weights are given).  For a step ``dx`` of
given size, $dx^T W dx = \varepsilon^2$, the first-order change of F is
$g^T dx$, so the largest first-order improvement is

* free nodes: $\max_{dx^T W dx = \varepsilon^2} -g^T dx = \varepsilon\,\sqrt{g^T W^{-1} g}$
  (Cauchy--Schwarz in the W inner product; reached by $dx \propto -W^{-1} g$);
* the parameterization, ``dx = J db``:
  $\max_{db^T J^T W J\, db = \varepsilon^2} -g^T J db = \varepsilon\,\sqrt{g^T J (J^T W J)^{+} J^T g}$
  (the same argument in the metric $J^T W J$; its pseudo-inverse ``+``
  because a rank-deficient J has directions db that move nothing, and
  $J^T g$ lies in the range of $J^T W J$).

The parametric effectiveness is their ratio,

$$\mathrm{PE} = \sqrt{\frac{g^T J (J^T W J)^{+} J^T g}{g^T W^{-1} g}} \in [0, 1].$$

With $A = W^{1/2} J$ and $q = W^{-1/2} g$ the numerator is $|P_A q|^2$,
the squared length of the orthogonal projection of q onto the range of A:
PE is the cosine of the angle between q and that range.  This is how it is
computed (thin SVD of A; singular values below ``rcond`` times the largest
are dropped, which handles rank-deficient J and is numerically better than
forming $J^T W J$).  It follows that PE is 1 when J spans the whole node
space, that it does not change under a reparameterization ``J -> J A``
(A invertible: the range is the same), and that for one column and W = I it
is $|\cos(g, J)|$.  The common scale of W (e.g. RMS over the total length
or area) cancels in the ratio.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

__all__ = ["parametric_effectiveness"]


def _as_matrices(J, g, weights):
    J = jnp.asarray(J, dtype=jnp.float64)
    g = jnp.asarray(g, dtype=jnp.float64)
    if J.ndim == 3:
        n_nodes, dim = J.shape[0], J.shape[1]
        J2 = J.reshape(n_nodes * dim, J.shape[2])
        if g.shape not in ((n_nodes, dim), (n_nodes * dim,)):
            raise ValueError(
                f"g must have shape ({n_nodes}, {dim}) or ({n_nodes * dim},) to match J of shape "
                f"{J.shape}, got {g.shape}"
            )
    elif J.ndim == 2:
        J2 = J
        if g.ndim == 2:
            n_nodes, dim = g.shape
            if n_nodes * dim != J.shape[0]:
                raise ValueError(
                    f"g of shape {g.shape} has {n_nodes * dim} entries but J has {J.shape[0]} rows"
                )
        elif g.ndim == 1:
            if g.shape[0] != J.shape[0]:
                raise ValueError(f"g has {g.shape[0]} entries but J has {J.shape[0]} rows")
            n_nodes, dim = None, None
        else:
            raise ValueError(f"g must have shape (n_nodes, dim) or (n_nodes * dim,), got {g.shape}")
    else:
        raise ValueError(
            f"J must have shape (n_nodes * dim, n_dof) or (n_nodes, dim, n_dof), got {J.shape}"
        )
    if J2.shape[1] == 0:
        raise ValueError("J has no columns (n_dof = 0)")
    if J2.shape[0] == 0:
        raise ValueError("J has no rows (no nodes)")
    g = g.reshape(-1)
    n = J2.shape[0]
    if weights is None:
        return J2, g, None
    w = jnp.asarray(weights, dtype=jnp.float64)
    if w.ndim != 1:
        raise ValueError(f"weights must be a 1-D array of per-node weights, got shape {w.shape}")
    if w.shape[0] == n:
        w_full = w  # already one weight per coordinate
    elif n_nodes is not None and w.shape[0] == n_nodes:
        w_full = jnp.repeat(w, dim)
    elif n_nodes is None and w.shape[0] > 0 and n % w.shape[0] == 0:
        w_full = jnp.repeat(w, n // w.shape[0])
    else:
        raise ValueError(
            f"weights must have one entry per node (or per coordinate, {n}), got {w.shape[0]}"
        )
    if not isinstance(w_full, jax.core.Tracer):
        wn = np.asarray(w_full)
        if not np.all(np.isfinite(wn)) or np.any(wn <= 0):
            raise ValueError("weights must be positive and finite")
    return J2, g, w_full


def parametric_effectiveness(
    J: Float[ArrayLike, "n_nodes*dim n_dof"] | Float[ArrayLike, "n_nodes dim n_dof"],
    g: Float[ArrayLike, "n_nodes dim"] | Float[ArrayLike, " n_nodes*dim"],
    weights: Float[ArrayLike, " n_nodes"] | None = None,
    *,
    rcond: float = 1e-10,
) -> Float[Array, ""]:
    r"""Parametric effectiveness of a parameterization for one objective gradient.

    $$\mathrm{PE} = \sqrt{\frac{g^T J (J^T W J)^{+} J^T g}{g^T W^{-1} g}}$$

    the ratio of the largest first-order improvement of the objective that
    the parameterization reaches (``dx = J db``) to the one free node
    movement reaches, both for the same weighted RMS boundary displacement
    (derivation in the module docstring).

    Args:
        J: ``dx/db``, either ``(n_nodes * dim, n_dof)`` (rows node-major:
            ``x0, y0, [z0,] x1, ...``) or ``(n_nodes, dim, n_dof)``.
        g: ``dF/dx``, ``(n_nodes, dim)`` or flat ``(n_nodes * dim,)`` in the
            same order as J's rows.
        weights: optional positive weights of the RMS norm, one per node
            (e.g. the boundary length or area each node stands for), or one
            per row of J.  None: all equal.
        rcond: singular values of $W^{1/2} J$ below ``rcond`` times the
            largest count as zero (rank-deficient J, e.g. DoFs that move no
            node).

    Returns:
        A scalar in [0, 1]; 0 when g is zero or J moves nothing.

    Raises:
        ValueError: for shapes of J, g, weights that do not match, or weights
            that are not positive.
    """
    J2, g, w = _as_matrices(J, g, weights)
    if w is None:
        A, q = J2, g
    else:
        sw = jnp.sqrt(w)
        A, q = J2 * sw[:, None], g / sw
    u, s, _ = jnp.linalg.svd(A, full_matrices=False)
    keep = s > rcond * jnp.max(s, initial=0.0)
    proj = jnp.where(keep, u.T @ q, 0.0)
    num = jnp.sum(proj**2)
    den = jnp.sum(q**2)
    safe = jnp.where(den > 0, den, 1.0)
    pe = jnp.where(den > 0, jnp.sqrt(jnp.clip(num / safe, 0.0, 1.0)), 0.0)
    return pe
