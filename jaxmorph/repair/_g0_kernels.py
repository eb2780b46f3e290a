"""`G0Repair`'s JAX side: the per-face correction and its Wendland-C0 spreading, and the padded,
stacked problems of a group of faces of similar size (`_Bucket`).  Set up on the host, once."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float, Int
from scipy.spatial import cKDTree

from ..rbf import kernel_function


def _pad(a: np.ndarray, shape: tuple[int, ...], value=0) -> np.ndarray:
    out = np.full(shape, value, dtype=a.dtype)
    out[tuple(slice(0, s) for s in a.shape)] = a
    return out


def _rows(idx: Array, val: Array, x: Array) -> Array:
    """``sum_k val[:, k] * x[idx[:, k]]`` written out over k (faster than gather + einsum)."""
    out = val[:, 0, None] * x[idx[:, 0]]
    for k in range(1, idx.shape[1]):
        out = out + val[:, k, None] * x[idx[:, k]]
    return out


def _squared_distances(x: Array, y: Array) -> Array:
    r2 = 0.0
    for q in range(3):
        r2 = r2 + (x[:, q, None] - y[None, :, q]) ** 2
    return r2


_PHI = kernel_function("wendland_c0")


@jax.custom_jvp
def _kernel_sum(x: Array, c: Array, w: Array, sigma: Array) -> Array:
    """``phi(|x_i - c_j|, sigma) @ w`` (Wendland C0), with a forward rule made of matrix products.

    With $C_{ij} = 2 \\phi'(r^2_{ij})$ the tangent is
    $\\sum_j C_{ij} w_j (x_i - c_j)\\cdot(dx_i - dc_j) + \\sum_j \\phi_{ij} dw_j
    + \\sum_j \\partial_\\sigma \\phi_{ij} w_j d\\sigma$: the same (n, m) matrices for
    every tangent, so ``jax.jacfwd`` runs it as a few dense products instead
    of pushing each tangent through the kernel matrix.
    """
    return _PHI(_squared_distances(x, c), sigma) @ w


@_kernel_sum.defjvp
def _kernel_sum_jvp(primals, tangents):
    x, c, w, sigma = primals
    dx, dc, dw, dsigma = tangents
    r2 = _squared_distances(x, c)
    K, dK = jax.jvp(lambda r: _PHI(r, sigma), (r2,), (jnp.ones_like(r2),))
    _, dK_ds = jax.jvp(lambda s: _PHI(r2, s), (sigma,), (jnp.ones_like(sigma),))
    C = 2.0 * dK
    out = K @ w
    tangent = K @ dw + (dK_ds @ w) * dsigma
    for a in range(3):
        # sum_j C_ij w_j (x_ia - c_ja) dx_ia  and  - sum_j C_ij (x_ia - c_ja) w_j dc_ja.  C_ij (x_i - c_j)
        # is formed before any sum: C grows like 1/r where points (nearly) coincide, e.g. the collapsed
        # pole of a hemisphere, while C_ij (x_i - c_j) stays below 2 / sigma.  Expanded as
        # C w x_i - C (w c) the two products cancelled and left errors of C |x| eps (derivatives
        # 1e5 times too large on the hemisphere-cylinder's nose).
        M = C * (x[:, a, None] - c[None, :, a])
        tangent = tangent + (M @ w) * dx[:, a, None] - M @ (w * dc[:, a, None])
    return out, tangent


@jax.custom_batching.sequential_vmap
def _inverse(A: Array) -> Array:
    """``A^{-1}``, one matrix at a time under ``vmap``.

    jaxlib's CPU LAPACK kernels split a *batched* factorization or triangular
    solve over XLA's intra-op thread pool and wait for the pieces; with two
    such kernels running at once (two face groups) the program can wait
    forever.  Measured on the filleted box with ``lead``: 3 of 3 runs hung in
    ``block_until_ready`` with every XLA thread idle, two of them inside a
    batched ``getrf``.  With one matrix per call each kernel runs on its
    calling thread, and the inverse turns every later solve, including the tangents
    of ``jax.jacfwd``, into a plain matrix product (which also transposes for
    ``jax.vjp``).
    """
    return jsl.lu_solve(jsl.lu_factor(A), jnp.eye(A.shape[-1], dtype=A.dtype))


@jax.custom_jvp
def _spread_weights(XG: Array, sigma: Array, dG: Array, g_mask: Array) -> Array:
    """``A^{-1} dG`` with $A_{ij} = \\phi(|X_i - X_j|, \\sigma)$ on the Gamma points (identity on padding).

    The tangent $A^{-1}(d\\,dG - dA\\,W)$ reuses the inverse of A, and
    $dA\\,W$ is the forward rule of `_kernel_sum` (dense products for all
    tangents at once).  Measured on the U-bend's faces (54 x 54 systems,
    102 tangents, CPU time): the spreading's ``jax.jacfwd`` ~17 ms through
    the kernel matrices' own derivatives, ~3 ms reusing the factorization (measured
    with LU factors, before they became the inverse).
    """
    return _inverse(_spread_matrix(XG, sigma, g_mask)) @ dG


def _spread_matrix(XG, sigma, g_mask):
    both = g_mask[:, None] * g_mask[None, :]
    A = jnp.where(both > 0, _PHI(_squared_distances(XG, XG), sigma), jnp.eye(XG.shape[0]))
    return A + 1e-12 * jnp.eye(XG.shape[0])  # coincident control points stay solvable


@_spread_weights.defjvp
def _spread_weights_jvp(primals, tangents):
    XG, sigma, dG, g_mask = primals
    dXG, dsigma, ddG, _ = tangents
    A_inv = _inverse(_spread_matrix(XG, sigma, g_mask))
    W = A_inv @ dG
    # padding rows of A are constant; padding entries of W are exactly 0
    _, dAW = jax.jvp(lambda x, s: _kernel_sum(x, x, W, s), (XG, sigma), (dXG, dsigma))
    return W, A_inv @ (ddG - dAW * g_mask[:, None])


def _repair_face(P, dP, dQ, G, H, q_idx, S_g, S_n, g_mask, n_mask, s_mask):
    """One (padded) face: the repaired control points (nP, 3).

    The Gamma corrections are $\\delta P_\\Gamma = G\\,\\delta P + H\\,\\delta Q$ with
    $G = -B^+ R$ and $H = B^+ E$ (restricted to the edge points the face
    uses) assembled once; the selections of Gamma and of the spreading
    targets are one-hot matrices.  Everything is a small dense product, so
    a batch of tangents (``jax.jacfwd``) runs as matrix products rather
    than as gathers and scatters per tangent.
    """
    dG = G @ dP + H @ dQ[q_idx]
    gm, nm = g_mask[:, None], n_mask[:, None]
    s2 = jnp.max(jnp.sum(dG * dG, axis=-1))
    moved = s2 > 0
    sigma = jnp.where(moved, 4.0 * jnp.sqrt(jnp.where(moved, s2, 1.0)), 1.0)
    XG, XN = S_g.T @ P, S_n.T @ P
    # padding Gamma points have W = 0, so they add nothing to the sum
    # coincident Gamma points (a closed skin's seam rows, a collapsed pole) are one spreading centre:
    # as two, they made the kernel matrix singular up to its 1e-12 shift and the spread corrections
    # and their derivatives noise (30 % off central differences on the fused wing-body)
    W = _spread_weights(XG, sigma, dG * s_mask[:, None], s_mask)
    dN = jnp.where(moved, _kernel_sum(XN, XG, W, sigma), 0.0) * nm
    return P + S_g @ (dG * gm) + S_n @ dN


def _groups(problems, surfaces) -> list[list[int]]:
    """Faces grouped by size (powers of two of Gamma, spreading targets, test points, control
    points), so that padding inside a group costs at most ~2x and one large face does not
    make every face as large."""
    groups: dict[tuple[int, ...], list[int]] = {}
    for k, (p, s) in enumerate(zip(problems, surfaces)):
        key = (int(p.gamma.size).bit_length(), int(p.others.size).bit_length(),
               int(p.r_idx.shape[0]).bit_length(),
               int(s.control_points.shape[0] * s.control_points.shape[1]).bit_length())
        groups.setdefault(key, []).append(k)
    return list(groups.values())


def _distinct(points: np.ndarray) -> np.ndarray:
    """1 for the first of each group of coincident points (within 1e-10 of their spread), else 0."""
    keep = np.ones(points.shape[0])
    if points.shape[0] < 2:
        return keep
    tol = 1e-10 * max(float(np.ptp(points, axis=0).max()), 1e-300)
    for i, j in sorted(cKDTree(points).query_pairs(tol)):
        keep[max(i, j)] = 0.0
    return keep


class _Bucket(eqx.Module):
    """The padded, stacked G0 problems of a group of faces of similar size."""

    P_ref: Float[Array, "f n 3"]
    r_idx: Int[Array, "f t k"]
    r_val: Float[Array, "f t k"]
    e_idx: Int[Array, "f t ke"]
    e_val: Float[Array, "f t ke"]
    pinv: Float[Array, "f g t"]
    g_idx: Int[Array, "f g"]
    g_mask: Float[Array, "f g"]
    s_mask: Float[Array, "f g"]
    n_idx: Int[Array, "f o"]
    n_mask: Float[Array, "f o"]
    G: Float[Array, "f g n"]
    H: Float[Array, "f g q"]
    q_idx: Int[Array, "f q"]
    S_g: Float[Array, "f n g"]
    S_n: Float[Array, "f n o"]
    faces: tuple[int, ...] = eqx.field(static=True)

    def __init__(self, faces, surfaces, problems, n_edge_points: int):
        nP = max(s.control_points.shape[0] * s.control_points.shape[1] for s in surfaces) + 1
        nT = max(p.r_idx.shape[0] for p in problems)
        kR = max(p.r_idx.shape[1] for p in problems)
        kE = max(p.e_idx.shape[1] for p in problems)
        nG = max(max(p.gamma.size for p in problems), 1)
        nO = max(p.others.size for p in problems) + 1
        pad_p = nP - 1  # the last row is always padding
        self.P_ref = jnp.asarray(np.stack([
            _pad(np.asarray(s.control_points).reshape(-1, 3), (nP, 3)) for s in surfaces]))
        self.r_idx = jnp.asarray(np.stack([_pad(p.r_idx, (nT, kR), pad_p) for p in problems]))
        self.r_val = jnp.asarray(np.stack([_pad(p.r_val, (nT, kR)) for p in problems]))
        self.e_idx = jnp.asarray(np.stack([_pad(p.e_idx, (nT, kE), n_edge_points) for p in problems]))
        self.e_val = jnp.asarray(np.stack([_pad(p.e_val, (nT, kE)) for p in problems]))
        self.pinv = jnp.asarray(np.stack([_pad(p.pinv, (nG, nT)) for p in problems]))
        self.g_idx = jnp.asarray(np.stack([_pad(p.gamma, (nG,), pad_p) for p in problems]))
        self.g_mask = jnp.asarray(np.stack([_pad(np.ones(p.gamma.size), (nG,)) for p in problems]))
        self.s_mask = jnp.asarray(np.stack([
            _pad(_distinct(np.asarray(sf.control_points).reshape(-1, 3)[p.gamma]), (nG,))
            for sf, p in zip(surfaces, problems)]))
        self.n_idx = jnp.asarray(np.stack([_pad(p.others, (nO,), pad_p) for p in problems]))
        self.n_mask = jnp.asarray(np.stack([_pad(np.ones(p.others.size), (nO,)) for p in problems]))
        # the linear part as dense matrices: dG = G dP + H dQ[q_idx] (see _repair_face)
        used = [np.unique(p.e_idx[p.e_val != 0]) for p in problems]
        nQ = max(max(u.size for u in used), 1)
        G, H, q_idx, S_g, S_n = [], [], [], [], []
        for p, u in zip(problems, used):
            t = p.r_idx.shape[0]
            R = np.zeros((t, nP))
            np.add.at(R, (np.repeat(np.arange(t), p.r_idx.shape[1]), p.r_idx.ravel()), p.r_val.ravel())
            local = np.searchsorted(u, p.e_idx)
            E = np.zeros((t, nQ))
            keep = p.e_val != 0
            np.add.at(E, (np.nonzero(keep)[0], local[keep]), p.e_val[keep])
            G.append(_pad(-(p.pinv @ R), (nG, nP)))
            H.append(_pad(p.pinv @ E, (nG, nQ)))
            q_idx.append(_pad(u, (nQ,), n_edge_points))
            sg = np.zeros((nP, nG))
            sg[p.gamma, np.arange(p.gamma.size)] = 1.0
            sn = np.zeros((nP, nO))
            sn[p.others, np.arange(p.others.size)] = 1.0
            S_g.append(sg)
            S_n.append(sn)
        self.G, self.H = jnp.asarray(np.stack(G)), jnp.asarray(np.stack(H))
        self.q_idx = jnp.asarray(np.stack(q_idx))
        self.S_g, self.S_n = jnp.asarray(np.stack(S_g)), jnp.asarray(np.stack(S_n))
        self.faces = tuple(faces)
