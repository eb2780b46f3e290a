r"""Source reduction for volume RBFs: symmetric image kernels, fitting and greedy selection.

Everything here runs once, when a `VolumeDeformer` is built (numpy/scipy and
eager JAX; no derivative is taken through it).

Symmetry planes
---------------
A symmetry plane $x_a = v$ (axis-aligned) is honoured with image sources:
every source $c_j$ has mirror images $R_g c_j$ for every combination $g$ of
the planes, and the interpolant of component $k$ is

$$s_k(x) = \sum_g \sigma_{g,k} \sum_j \phi(|x - R_g c_j|)\, w_{jk},$$

with $\sigma_{g,k} = -1$ for each plane of $g$ whose normal is axis $k$
(the normal component is odd across the plane, the tangential ones even).
On a plane the normal component is then exactly antisymmetric, i.e. zero up
to rounding, and nodes on it can be held on it without a kink.  The fitting
matrix of component $k$ is $A_k = \sum_g \sigma_{g,k} \Phi(C, R_g C)$; a
source lying on a plane has a zero column in the odd matrix of that plane's
normal component and is left out of that component's fit (its weight is 0).

Greedy selection
----------------
Starting from a few spread-out wall nodes, the interpolant is refitted on
the selected sources and evaluated at all wall nodes; the nodes with the
largest error $|d_i - s(x_i)|$ are added (a batch of about 10% of the set per
round, each at least half its distance-to-the-selection away from the others
of the batch), until the largest error is below ``tolerance`` times the largest
reference displacement or ``max_sources`` is reached.
"""

from __future__ import annotations

import functools
import itertools
import math

import jax
import numpy as np
import scipy.linalg
from scipy.spatial import cKDTree

from jaxmorph.rbf import kernel_matrix

__all__ = ["SymmetryImages", "farthest_points", "fit_factors", "greedy_sources", "solve_weights"]

_BLOCK_ENTRIES = 2**22  # kernel entries per evaluation block at build time (32 MB)


class SymmetryImages:
    """The reflection group of axis-aligned symmetry planes ((axis, value) pairs, distinct axes)."""

    def __init__(self, planes, dim: int):
        planes = tuple((int(a), float(v)) for a, v in planes)
        axes = [a for a, _ in planes]
        if any(a < 0 or a >= dim for a in axes):
            raise ValueError(f"symmetry_planes: axis must be in [0, {dim}), got {axes}")
        if len(set(axes)) != len(axes):
            raise ValueError(f"symmetry_planes: at most one plane per axis (two parallel planes "
                             f"would need infinitely many images), got axes {axes}")
        self.planes = planes
        self.dim = dim
        n_planes = len(planes)
        self.groups = [g for r in range(n_planes + 1) for g in itertools.combinations(range(n_planes), r)]
        # signs[g, k]: parity of component k under image g
        self.signs = np.array([[math.prod(-1.0 if planes[p][0] == k else 1.0 for p in g) for k in range(dim)]
                               for g in self.groups])

    def reflect(self, points: np.ndarray, g) -> np.ndarray:
        out = np.array(points, dtype=np.float64, copy=True)
        for p in g:
            a, v = self.planes[p]
            out[:, a] = 2.0 * v - out[:, a]
        return out

    def images(self, points: np.ndarray) -> np.ndarray:
        """(G, n, dim): the points under every group element (the identity first)."""
        return np.stack([self.reflect(points, g) for g in self.groups])

    def on_plane(self, points: np.ndarray, tol: float) -> np.ndarray:
        """(n, dim) bool: point lies on a plane whose normal is that axis."""
        out = np.zeros(points.shape, dtype=bool)
        for a, v in self.planes:
            out[:, a] |= np.abs(points[:, a] - v) <= tol
        return out


@functools.partial(jax.jit, static_argnums=(2,))
def _kernel_jit(x, centers, kernel, sigma):
    return kernel_matrix(x, centers, kernel, sigma)


def _bucket(n: int) -> int:
    return max(64, 1 << max(0, int(n - 1).bit_length()))


def _pad(a: np.ndarray, rows: int) -> np.ndarray:
    if rows <= a.shape[0]:
        return a
    return np.concatenate([a, np.broadcast_to(a[:1], (rows - a.shape[0], a.shape[1]))])


def _kernel_block(x, centers, kernel, sigma) -> np.ndarray:
    """phi(|x_i - c_j|) (numpy), through one jitted kernel per power-of-two size bucket
    (eager JAX would compile every operation again for every new shape)."""
    x = np.asarray(x, dtype=np.float64)
    centers = np.asarray(centers, dtype=np.float64)
    xp, cp = _pad(x, _bucket(x.shape[0])), _pad(centers, _bucket(centers.shape[0]))
    out = _kernel_jit(xp, cp, kernel, float(sigma))
    return np.asarray(out)[: x.shape[0], : centers.shape[0]]


def _system(centers: np.ndarray, images: SymmetryImages, kernel: str, sigma: float, k: int) -> np.ndarray:
    a = 0.0
    for g, sign in zip(images.groups, images.signs[:, k]):
        a = a + sign * _kernel_block(centers, images.reflect(centers, g), kernel, sigma)
    return a


def fit_factors(centers, images: SymmetryImages, kernel: str, sigma: float, plane_tol: float):
    """Per component k: (indices of the sources in its fit, Cholesky factor (lower) of A_k).

    Components with the same parity pattern share one factorization.
    """
    centers = np.asarray(centers, dtype=np.float64)
    on = images.on_plane(centers, plane_tol)
    cache, out = {}, []
    for k in range(images.dim):
        keep = np.flatnonzero(~on[:, k])
        key = (tuple(images.signs[:, k]), keep.tobytes())
        if key not in cache:
            if keep.size == 0:
                cache[key] = (keep, np.zeros((0, 0)))
            else:
                a = _system(centers[keep], images, kernel, sigma, k)
                try:
                    factor = scipy.linalg.cholesky(a, lower=True)
                except np.linalg.LinAlgError:
                    raise ValueError(
                        f"the RBF system on {keep.size} sources is not numerically positive definite "
                        f"(kernel {kernel!r}, support radius {sigma:.4g}); use a smaller support radius "
                        "or fewer sources (a larger tolerance)"
                    ) from None
                cache[key] = (keep, factor)
        out.append(cache[key])
    return out


def solve_weights(factors, values: np.ndarray) -> np.ndarray:
    """Weights (n, dim) of the interpolant of values (n, dim) at the sources (numpy)."""
    weights = np.zeros_like(values)
    for k, (keep, factor) in enumerate(factors):
        if keep.size:
            weights[keep, k] = scipy.linalg.cho_solve((factor, True), values[keep, k])
    return weights


def evaluate(x, centers, weights, images: SymmetryImages, kernel: str, sigma: float) -> np.ndarray:
    """s(x) (m, dim) for sources, weights, images (numpy, blocked over x)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.zeros((x.shape[0], images.dim))
    n_centers = centers.shape[0] * len(images.groups)
    block = max(64, _BLOCK_ENTRIES // max(1, n_centers))
    imaged = images.images(centers)
    for s in range(0, x.shape[0], block):
        xb = x[s:s + block]
        for g, img in enumerate(imaged):
            out[s:s + block] += _kernel_block(xb, img, kernel, sigma) @ (weights * images.signs[g])
    return out


def farthest_points(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Indices of n points by farthest-point sampling from ``start``."""
    points = np.asarray(points, dtype=np.float64)
    n = min(n, points.shape[0])
    chosen = [start]
    dist = np.linalg.norm(points - points[start], axis=1)
    for _ in range(n - 1):
        i = int(np.argmax(dist))
        if dist[i] == 0.0:
            break
        chosen.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
    return np.array(chosen, dtype=np.int64)


def greedy_sources(points, references, images: SymmetryImages, kernel: str, sigma: float, *,
                   tolerance: float, max_sources: int, plane_tol: float, initial: int | None = None):
    """Greedy source selection on wall points (n, dim) for reference displacements (r, n, dim).

    Returns (selected indices, history of (number of sources, max wall error)).
    """
    points = np.asarray(points, dtype=np.float64)
    references = np.asarray(references, dtype=np.float64)
    n = points.shape[0]
    scale = float(np.linalg.norm(references, axis=-1).max()) if references.size else 0.0
    if initial is None:
        initial = min(n, max(1, min(max_sources, 2 ** points.shape[1])))
    if scale == 0.0:
        return farthest_points(points, min(initial, max_sources)), [(min(initial, max_sources), 0.0)]
    start = int(np.argmax(np.linalg.norm(references, axis=-1).max(axis=0)))
    selected = farthest_points(points, min(initial, max_sources), start=start)
    history = []
    target = tolerance * scale
    while True:
        factors = fit_factors(points[selected], images, kernel, sigma, plane_tol)
        error = np.zeros(n)
        for ref in references:
            w = solve_weights(factors, ref[selected])
            s = evaluate(points, points[selected], w, images, kernel, sigma)
            error = np.maximum(error, np.linalg.norm(ref - s, axis=1))
        error[selected] = 0.0  # interpolated exactly (up to rounding)
        worst = float(error.max())
        history.append((int(selected.size), worst))
        if worst <= target or selected.size >= min(max_sources, n):
            return selected, history
        batch = max(1, min(max_sources - selected.size, math.ceil(0.1 * selected.size)))
        order = np.argsort(-error)
        order = order[error[order] > target][: 20 * batch]
        gap, _ = cKDTree(points[selected]).query(points[order])
        accepted: list[int] = []
        for i, g in zip(order, gap):
            if all(np.linalg.norm(points[i] - points[j]) > 0.5 * g for j in accepted):
                accepted.append(int(i))
                if len(accepted) == batch:
                    break
        selected = np.concatenate([selected, np.array(accepted, dtype=np.int64)])
