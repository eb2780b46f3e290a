r"""Build-time node data for the volume map: decay factor and the wall-residual correction.

Decay
-----
The reduced interpolant is multiplied by $m = \psi(d_s / D)$, with
$\psi(t) = (1 - t)^4_+ (1 + 4t)$ (the Wendland C2 profile: $\psi(0) = 1$,
$\psi'(0) = 0$, $\psi(1) = \psi'(1) = \psi''(1) = 0$), $d_s$ the distance to the
nearest source (mirror images included) and $D$ the decay distance: the
user's, else the smallest such distance of a fixed (far-field) node, else no
decay ($m = 1$).  So $m s$ is exactly 0 at every fixed node and beyond $D$.
Distances to the few hundred sources, not to all wall nodes, keep the build
cheap for 10^6 nodes; at the wall $m$ is slightly below 1 (by about
$10 (h/D)^2$, h the source spacing), which the correction takes up.

Correction
----------
The decayed interpolant misses the wall displacements by a residual
$e_i = d_i - m_i s(x_i)$ (about the greedy tolerance).  A node $x$ within the correction radius
$\rho$ of the wall receives

$$c(x) = \psi(d_w/\rho) \sum_{j \le k} \hat w_j\, e_{i_j}, \qquad
  \hat w_j = \frac{w_j}{\sum_l w_l},\quad w_j = \Big(\frac{R - d_j}{R\, d_j}\Big)^2$$

over its k nearest wall nodes $i_j$ at distances $d_j$, $R$ the distance to
the (k+1)-th (Franke and Nielson's modified Shepard weights: continuous, and
$\hat w$ is one-hot at a wall node).  So $c = e$ at every wall node, i.e. the
wall is matched exactly, and $c = 0$ farther than $\rho$ from the wall.  The
weights are fixed at build time: at run time the correction is a gather.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from jaxmorph.rbf import kernel_function

__all__ = ["decay_profile", "shepard_weights"]


@jax.jit
def _wendland_c2(t):
    return kernel_function("wendland_c2")(t * t, 1.0)


def decay_profile(t: np.ndarray) -> np.ndarray:
    """Wendland C2 profile (1 - t)_+^4 (1 + 4 t) (the ``wendland_c2`` kernel of :mod:`jaxmorph.rbf`
    with sigma = 1): exactly 1 at t = 0 and exactly 0 for t >= 1.

    One compiled function (op by op, the kernel's ten-odd array operations
    each materialised the whole array: about 1.3 s for 3 x 10^6 nodes against
    3 ms); the compiled kernel's values differ from the op-by-op ones by at
    most about 1e-15 (a contracted multiply-add), never at t = 0 or t >= 1.
    """
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    return np.array(_wendland_c2(jnp.asarray(t)))


def shepard_weights(x: np.ndarray, wall: np.ndarray, wall_tree: cKDTree, k: int, radius: float):
    """Correction neighbours and weights for nodes x: (indices (n, k) int, weights (n, k)).

    Weights include the decay psi(d_w / radius); rows of nodes farther than
    ``radius`` from the wall are zero.
    """
    n_wall = wall.shape[0]
    k = max(1, min(k, n_wall))
    kq = min(k + 1, n_wall)
    dist, idx = wall_tree.query(x, kq, workers=-1)
    dist = dist.reshape(len(x), kq)
    idx = idx.reshape(len(x), kq)
    d = dist[:, :k]
    big_r = dist[:, k] if kq > k else 2.0 * dist[:, k - 1] + 1e-300
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(d > 0, ((big_r[:, None] - d) / (big_r[:, None] * d)) ** 2, 0.0)
    total = w.sum(axis=1)
    # all k at the same distance as the (k+1)-th: equal weights
    tie = total == 0
    w[tie] = 1.0
    total[tie] = k
    w = w / total[:, None]
    at_wall = d[:, 0] == 0
    w[at_wall] = 0.0
    w[at_wall, 0] = 1.0
    w *= decay_profile(d[:, 0] / radius)[:, None]
    return idx[:, :k].astype(np.int32), w
