r"""`VolumeDeformer`: wall displacements -> volume-grid node coordinates (RBF, reduced, exact at the wall).

The map, for every node x of the volume grid,

$$u(x) = m(x)\, s(x) + c(x), \qquad x' = x + u(x),$$

* $s$: an RBF interpolant of the wall displacements on a reduced set of
  sources (greedy selection at build time, with mirror images for symmetry
  planes; :mod:`jaxmorph.volume._reduction`); its weights are recomputed
  from the wall displacements at every call (a Cholesky solve, factor fixed);
* $m$: a smooth decay factor, about 1 at the wall, exactly 0 at fixed
  (far-field) nodes and beyond the decay distance;
* $c$: a compact-support correction that interpolates the remaining wall
  residual $e = d - m\, s$ exactly at the wall nodes and vanishes beyond the
  correction radius (:mod:`jaxmorph.volume._correction`).

Once the deformer is built (sources, factorization, neighbour lists, decay
factors all fixed), $x'$ is an affine function of the wall displacements:
``jax.vjp`` (the mesh adjoint: dF/dx' -> dF/d(wall displacements), i.e. dF/d
wall-node positions) and ``jax.jacfwd`` are exact, and cost one evaluation.

Exactness: wall nodes end at ``nodes[wall] + d`` to rounding (the correction
is one-hot there); fixed nodes and nodes beyond the decay distance or every
support are returned bit-for-bit unchanged (they are not touched at all);
nodes on a symmetry plane keep their coordinate normal to it bit-for-bit.

Evaluation is chunked (``lax.map`` over blocks of nodes, kernel matrices of
about 2**23 entries, 64 MB, per block; pairwise distances from separate
coordinate columns) and optionally sharded over devices.

Multi-host use: the node arrays are placed with ``jax.make_array_from_callback``
on a ``NamedSharding`` over the given devices, so the same code runs under
``jax.distributed``: call ``jax.distributed.initialize()`` on every process,
build the deformer on every process from the same inputs with
``devices=jax.devices()`` (all processes' devices); each process only
materializes its own shards, and the result is a globally sharded array
(gather it with ``jax.experimental.multihost_utils.process_allgather``).  This
path is tested on one host with several (forced) CPU devices only.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int
from scipy.spatial import cKDTree

from jaxmorph.rbf import COMPACT_KERNELS, kernel_function, kernel_matrix

from ._correction import decay_profile, shepard_weights
from ._reduction import SymmetryImages, farthest_points, fit_factors, greedy_sources

__all__ = ["VolumeDeformer"]

_CHUNK_ENTRIES = 2**23
_POSITIVE_DEFINITE = ("wendland_c2", "wendland_c4", "wendland_c0", "inverse_multiquadric", "gaussian")


class VolumeDeformer(eqx.Module):
    r"""RBF volume-grid deformation from wall displacements, built once.

    Args:
        nodes: (N, 2) or (N, 3) reference node coordinates of the volume grid.
        wall_indices: (W,) indices of the wall (surface) nodes whose displacements
            are prescribed.
        fixed_indices: optional indices of nodes that must not move (far field).
        reference_displacements: (W, dim) or (R, W, dim) representative wall
            displacements for the greedy source selection.  Without them the
            sources are ``max_sources`` wall nodes by farthest-point sampling.
        kernel: a positive-definite kernel of :mod:`jaxmorph.rbf`:
            ``"wendland_c2"`` (default), ``"wendland_c4"``, ``"wendland_c0"``,
            ``"inverse_multiquadric"``, ``"gaussian"``.
        sigma: the kernel's scale (support radius of the Wendland kernels);
            default: the diagonal of the wall's bounding box.
        support_radius: the old name of ``sigma`` (works for one release,
            with a DeprecationWarning).
        decay_distance: distance from the sources beyond which nodes do not
            move (smooth decay to 0, see `_correction`); default: the distance
            of the nearest fixed node, or no decay without fixed nodes.  Fixed
            nodes closer than a user's decay distance are still held (a kink).
        symmetry_planes: axis-aligned symmetry planes as ``(axis, value)``
            pairs (e.g. ``[(1, 0.0)]`` for y = 0).  Non-wall nodes within
            ``plane_tolerance`` of a plane keep their coordinate along its axis;
            the interpolant uses mirror-image sources, so this is smooth.
        tolerance: greedy stopping criterion: largest wall error of the
            reduced interpolant <= tolerance x largest reference displacement.
        max_sources: upper bound on the number of sources.
        correction_radius: support of the wall-residual correction; default
            0.1 x the wall's bounding-box diagonal, never more than the wall
            distance of the nearest fixed node.
        correction_neighbors: wall nodes per correction stencil (k).
        plane_tolerance: distance within which a node counts as on a symmetry
            plane; default 1e-10 x the grid's bounding-box diagonal.
        chunk_size: nodes per evaluation block (default: ~2**23 kernel entries).
        devices: optional sequence of devices (e.g. ``jax.devices()``) to shard
            the node blocks over; None: the default device.

    Attributes:
        n_sources: number of retained wall nodes (``source_indices`` into
            ``wall_indices``); ``history``: the greedy rounds as (sources, largest
            wall error); ``n_moving``: nodes the map can move.

    Notes:
        The wall map $d \mapsto x'$ is affine once built: the source set and
        every neighbour list were chosen at build time from the reference
        displacements, and nothing at call time depends on $d$ other than
        linearly.  A deformation very different from the reference ones is
        still exact at the wall (the correction absorbs any residual), but its
        interior smoothness then rests on the correction, whose weights are
        only continuous; rebuild with representative reference displacements.
    """

    nodes: Float[Array, "n dim"]
    wall_indices: Int[Array, " w"]
    fixed_indices: Int[Array, " f"]
    source_indices: Int[Array, " s"]
    centers: Float[Array, "gs dim"]
    signs: Float[Array, "g dim"]
    factors: tuple
    factor_rows: tuple
    sigma: Float[Array, ""]
    wall_points: Float[Array, "w dim"]
    wall_decay: Float[Array, " w"]
    active: Int[Array, " a"]
    block_points: Float[Array, "c b dim"]
    block_decay: Float[Array, "c b"]
    block_neighbors: Int[Array, "c b k"]
    block_weights: Float[Array, "c b k"]
    symmetry_nodes: tuple
    kernel: str = eqx.field(static=True)
    symmetry_planes: tuple = eqx.field(static=True)
    factor_of_component: tuple = eqx.field(static=True)
    devices: tuple | None = eqx.field(static=True)
    wall_chunk: int = eqx.field(static=True)
    history: tuple = eqx.field(static=True)  # greedy rounds: (sources, max wall error or None)

    def __init__(
        self,
        nodes: ArrayLike,
        wall_indices: ArrayLike,
        fixed_indices: ArrayLike | None = None,
        *,
        reference_displacements: ArrayLike | None = None,
        kernel: str = "wendland_c2",
        sigma: float | None = None,
        support_radius: float | None = None,
        decay_distance: float | None = None,
        symmetry_planes=(),
        tolerance: float = 1e-3,
        max_sources: int = 1000,
        correction_radius: float | None = None,
        correction_neighbors: int = 4,
        plane_tolerance: float | None = None,
        chunk_size: int | None = None,
        devices=None,
    ):
        if support_radius is not None:
            warnings.warn("VolumeDeformer(support_radius=) is deprecated: pass sigma=", DeprecationWarning,
                          stacklevel=2)
            if sigma is not None:
                raise ValueError("pass sigma or support_radius (its old name), not both")
            sigma = support_radius
        nodes_np = np.asarray(nodes, dtype=np.float64)
        if nodes_np.ndim != 2 or nodes_np.shape[1] not in (2, 3):
            raise ValueError(f"nodes must have shape (N, 2) or (N, 3), got {nodes_np.shape}")
        if not np.all(np.isfinite(nodes_np)):
            raise ValueError("nodes has non-finite coordinates")
        n, dim = nodes_np.shape
        wall = _indices(wall_indices, n, "wall_indices")
        if wall.size == 0:
            raise ValueError("wall_indices is empty")
        fixed = _indices(fixed_indices, n, "fixed_indices") if fixed_indices is not None else np.zeros(0, int)
        both = np.intersect1d(wall, fixed)
        if both.size:
            raise ValueError(
                f"wall_indices and fixed_indices share {both.size} nodes, e.g. {both[:5].tolist()}"
            )
        if kernel not in _POSITIVE_DEFINITE:
            kernel_function(kernel)  # unknown names: the rbf package's message
            raise ValueError(
                f"kernel must be positive definite, one of {list(_POSITIVE_DEFINITE)}, got {kernel!r}"
            )
        for name, value in (("tolerance", tolerance),):
            if not value >= 0:
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if int(max_sources) < 1:
            raise ValueError(f"max_sources must be >= 1, got {max_sources!r}")
        if int(correction_neighbors) < 1:
            raise ValueError(f"correction_neighbors must be >= 1, got {correction_neighbors!r}")

        wall_np = nodes_np[wall]
        wall_diag = float(np.linalg.norm(np.ptp(wall_np, axis=0))) if wall.size > 1 else 0.0
        grid_diag = float(np.linalg.norm(np.ptp(nodes_np, axis=0)))
        scale = wall_diag if wall_diag > 0 else max(grid_diag, 1.0)
        sigma = float(sigma) if sigma is not None else scale
        rho = float(correction_radius) if correction_radius is not None else 0.1 * scale
        for name, value in (("sigma", sigma), ("correction_radius", rho)):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value!r}")
        if decay_distance is not None and not float(decay_distance) > 0:
            raise ValueError(f"decay_distance must be positive, got {decay_distance!r}")
        plane_tol = float(plane_tolerance) if plane_tolerance is not None else 1e-10 * max(grid_diag, 1e-300)

        images = SymmetryImages(symmetry_planes, dim)
        for a, v in images.planes:
            side = np.sign(np.where(np.abs(wall_np[:, a] - v) <= plane_tol, 0.0, wall_np[:, a] - v))
            if np.any(side > 0) and np.any(side < 0):
                raise ValueError(f"symmetry plane x[{a}] = {v}: wall nodes lie on both sides of it")

        # ---- sources: greedy on the reference displacements, or farthest points
        if reference_displacements is not None:
            refs = np.asarray(reference_displacements, dtype=np.float64)
            if refs.ndim == 2:
                refs = refs[None]
            if refs.ndim != 3 or refs.shape[1:] != (wall.size, dim):
                raise ValueError(
                    f"reference_displacements must have shape ({wall.size}, {dim}) or "
                    f"(R, {wall.size}, {dim}), got {np.shape(reference_displacements)}"
                )
            selected, history = greedy_sources(
                wall_np, refs, images, kernel, sigma, tolerance=float(tolerance),
                max_sources=int(max_sources), plane_tol=plane_tol,
            )
        else:
            selected = farthest_points(wall_np, int(max_sources))
            history = [(int(selected.size), None)]
        sources = wall_np[selected]
        fitted = fit_factors(sources, images, kernel, sigma, plane_tol)
        unique, factor_of = [], []
        for rows, factor in fitted:
            for u, (_, f) in enumerate(unique):
                if f is factor:
                    factor_of.append(u)
                    break
            else:
                unique.append((rows, factor))
                factor_of.append(len(unique) - 1)
        imaged = images.images(sources)  # (G, s, dim)

        # ---- per-node data: decay, which nodes move, correction stencils.  Only bounded
        # nearest-neighbour queries: distances to the (few) sources for the decay, to the wall
        # nodes only within the correction radius (an unbounded query of 10^6 nodes against a
        # 10^4-node wall costs ~10 s, most of it for far nodes almost equidistant from the wall).
        source_tree = cKDTree(imaged.reshape(-1, dim))
        wall_tree = cKDTree(wall_np)
        if fixed.size:
            rho = min(rho, float(wall_tree.query(nodes_np[fixed], workers=-1)[0].min()))
        if decay_distance is not None:
            decay_length = float(decay_distance)
        elif fixed.size:
            decay_length = float(source_tree.query(nodes_np[fixed], workers=-1)[0].min())
        else:
            decay_length = None
        reach = min(decay_length or np.inf, sigma if kernel in COMPACT_KERNELS else np.inf)
        if np.isfinite(reach):
            d_source, _ = source_tree.query(nodes_np, distance_upper_bound=reach, workers=-1)
            decay = decay_profile(d_source / decay_length) if decay_length else np.ones(n)
            decay[~(d_source < reach)] = 0.0
        else:
            decay = np.ones(n)
        decay[fixed] = 0.0
        d_wall, _ = wall_tree.query(nodes_np, distance_upper_bound=rho, workers=-1)
        d_wall[wall] = 0.0
        moving = (decay > 0) | (d_wall < rho)
        moving[fixed] = False
        active = np.flatnonzero(moving)
        near = d_wall[active] < rho
        k = max(1, min(int(correction_neighbors), wall.size))
        neighbors = np.zeros((active.size, k), dtype=np.int32)
        weights = np.zeros((active.size, k))
        if np.any(near):
            nb, w = shepard_weights(nodes_np[active[near]], wall_np, wall_tree, k, rho)
            neighbors[near], weights[near] = nb, w
        symmetric = []
        is_wall = np.zeros(n, dtype=bool)
        is_wall[wall] = True
        for a, v in images.planes:
            symmetric.append(np.flatnonzero((np.abs(nodes_np[:, a] - v) <= plane_tol) & ~is_wall))

        # ---- blocks (padded to whole chunks, and to a multiple of the device count)
        devices = tuple(devices) if devices is not None else None
        n_dev = len(devices) if devices else 1
        n_centers = imaged.shape[0] * imaged.shape[1]
        chunk = int(chunk_size) if chunk_size else max(256, _CHUNK_ENTRIES // max(1, n_centers))
        chunk = max(1, min(chunk, -(-max(active.size, 1) // n_dev)))
        n_chunks = -(-max(active.size, 1) // chunk)
        n_chunks = -(-n_chunks // n_dev) * n_dev
        pad = n_chunks * chunk - active.size
        take = np.concatenate([active, np.full(pad, active[0] if active.size else 0, dtype=active.dtype)])
        blocks = {
            "points": nodes_np[take],
            "decay": np.concatenate([decay[active], np.zeros(pad)]),
            "neighbors": np.concatenate([neighbors, np.zeros((pad, k), np.int32)]),
            "weights": np.concatenate([weights, np.zeros((pad, k))]),
        }
        blocks = {key: v.reshape(n_chunks, chunk, *v.shape[1:]) for key, v in blocks.items()}
        blocks = {key: _place(v, devices) for key, v in blocks.items()}

        self.nodes = jnp.asarray(nodes_np)
        self.wall_indices = jnp.asarray(wall)
        self.fixed_indices = jnp.asarray(fixed)
        self.source_indices = jnp.asarray(selected)
        self.centers = jnp.asarray(imaged.reshape(-1, dim))
        self.signs = jnp.asarray(images.signs)
        self.factors = tuple(jnp.asarray(f) for _, f in unique)
        self.factor_rows = tuple(jnp.asarray(r) for r, _ in unique)
        self.sigma = jnp.asarray(sigma)
        self.wall_points = jnp.asarray(wall_np)
        self.wall_decay = jnp.asarray(decay[wall])
        self.active = jnp.asarray(active)
        self.block_points = blocks["points"]
        self.block_decay = blocks["decay"]
        self.block_neighbors = blocks["neighbors"]
        self.block_weights = blocks["weights"]
        self.symmetry_nodes = tuple(jnp.asarray(s) for s in symmetric)
        self.kernel = kernel
        self.symmetry_planes = images.planes
        self.factor_of_component = tuple(factor_of)
        self.devices = devices
        self.wall_chunk = max(1, min(wall.size, _CHUNK_ENTRIES // max(1, n_centers)))
        self.history = tuple(history)

    # ------------------------------------------------------------ properties

    @property
    def n_sources(self) -> int:
        """Number of retained wall nodes (RBF sources, images not counted)."""
        return int(self.source_indices.shape[0])

    @property
    def n_moving(self) -> int:
        """Number of nodes the map can move (the others are returned unchanged)."""
        return int(self.active.shape[0])

    # ------------------------------------------------------------ evaluation

    def _check(self, wall_displacements) -> Array:
        d = jnp.asarray(wall_displacements, dtype=jnp.float64)
        want = self.wall_points.shape
        if d.shape != want:
            raise ValueError(f"wall_displacements must have shape {want}, got {d.shape}")
        return d

    def weights(self, wall_displacements: ArrayLike) -> Float[Array, "s dim"]:
        """RBF weights of the reduced interpolant for these wall displacements."""
        return _weights(self, self._check(wall_displacements))

    def interpolant(self, wall_displacements: ArrayLike, points: ArrayLike) -> Float[Array, "m dim"]:
        """The reduced RBF part s(x) alone at arbitrary points (no correction, no decay)."""
        d = self._check(wall_displacements)
        x = jnp.asarray(points, dtype=jnp.float64)
        if x.ndim != 2 or x.shape[1] != self.nodes.shape[1]:
            raise ValueError(f"points must have shape (M, {self.nodes.shape[1]}), got {x.shape}")
        return _interpolant_jit(self, _weights(self, d), x)

    def wall_error(self, wall_displacements: ArrayLike) -> Float[Array, ""]:
        """Largest |d_i - s(x_i)| over the wall nodes: what the reduced interpolant misses
        before the correction step (the correction makes the final map exact)."""
        d = self._check(wall_displacements)
        return jnp.max(jnp.linalg.norm(d - _wall_values(self, _weights(self, d)), axis=1))

    def displacements(self, wall_displacements: ArrayLike) -> Float[Array, "n dim"]:
        """Node displacements (N, dim) for wall displacements (W, dim)."""
        return self(wall_displacements) - self.nodes

    def __call__(self, wall_displacements: ArrayLike) -> Float[Array, "n dim"]:
        """All node coordinates (N, dim) after moving the wall nodes by ``wall_displacements`` (W, dim)."""
        return _deform(self, self._check(wall_displacements))


def _indices(values, n: int, name: str) -> np.ndarray:
    idx = np.asarray(values)
    if idx.ndim != 1 or not (np.issubdtype(idx.dtype, np.integer) or idx.size == 0):
        raise ValueError(f"{name} must be a 1-D integer array, got {idx.dtype} {idx.shape}")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ValueError(f"{name} has indices outside [0, {n})")
    if np.unique(idx).size != idx.size:
        raise ValueError(f"{name} has repeated indices")
    return idx


def _place(array: np.ndarray, devices):
    """Put a block array on the devices, split along its first axis (make_array_from_callback:
    each process materializes only its own shards, which is what multi-host runs need)."""
    if not devices:
        return jnp.asarray(array)
    mesh = jax.sharding.Mesh(np.array(devices), ("nodes",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("nodes"))
    return jax.make_array_from_callback(array.shape, sharding, lambda index: array[index])


@eqx.filter_jit
def _weights(self: VolumeDeformer, d: Array) -> Array:
    ds = d[self.source_indices]
    w = jnp.zeros_like(ds)
    for k, f in enumerate(self.factor_of_component):
        rows, factor = self.factor_rows[f], self.factors[f]
        if rows.shape[0] == 0:
            continue
        y = jax.scipy.linalg.solve_triangular(factor, ds[rows, k], lower=True)
        w = w.at[rows, k].set(jax.scipy.linalg.solve_triangular(factor.T, y, lower=False))
    return w


def _imaged_weights(self: VolumeDeformer, w: Array) -> Array:
    return (self.signs[:, None, :] * w[None]).reshape(-1, w.shape[1])


def _interpolant_at(self: VolumeDeformer, w: Array, x: Array) -> Array:
    wi = _imaged_weights(self, w)

    def block(xb):
        return kernel_matrix(xb, self.centers, self.kernel, self.sigma) @ wi

    return _chunked(block, x, self.wall_chunk)


_interpolant_jit = eqx.filter_jit(_interpolant_at)


@eqx.filter_jit
def _wall_values(self: VolumeDeformer, w: Array) -> Array:
    return _interpolant_at(self, w, self.wall_points)


def _chunked(fn, x: Array, chunk: int) -> Array:
    m = x.shape[0]
    if m <= chunk:
        return fn(x)
    n_chunks = -(-m // chunk)
    pad = n_chunks * chunk - m
    xp = jnp.concatenate([x, jnp.broadcast_to(x[:1], (pad, x.shape[1]))]) if pad else x
    out = jax.lax.map(jax.checkpoint(fn), xp.reshape(n_chunks, chunk, -1))
    return out.reshape(n_chunks * chunk, -1)[:m]


def _field_blocks(centers, wi, sigma, residual, points, decay, neighbors, weights, kernel: str):
    """u = m s + c over blocks (c, b, ...) -> (c, b, dim)."""

    def block(args):
        x, m, nb, cw = args
        u = m[:, None] * (kernel_matrix(x, centers, kernel, sigma) @ wi)
        for j in range(nb.shape[1]):
            u = u + cw[:, j, None] * residual[nb[:, j]]
        return u

    return jax.lax.map(jax.checkpoint(block), (points, decay, neighbors, weights))


@eqx.filter_jit
def _deform(self: VolumeDeformer, d: Array) -> Array:
    w = _weights(self, d)
    residual = d - self.wall_decay[:, None] * _interpolant_at(self, w, self.wall_points)
    wi = _imaged_weights(self, w)
    args = (self.block_points, self.block_decay, self.block_neighbors, self.block_weights)
    if self.devices and len(self.devices) > 1:
        mesh = jax.sharding.Mesh(np.array(self.devices), ("nodes",))
        spec, rep = jax.sharding.PartitionSpec("nodes"), jax.sharding.PartitionSpec()
        fn = jax.shard_map(
            lambda c, wi_, s_, r_, *a: _field_blocks(c, wi_, s_, r_, *a, self.kernel),
            mesh=mesh, in_specs=(rep, rep, rep, rep, spec, spec, spec, spec), out_specs=spec,
        )
        u = fn(self.centers, wi, self.sigma, residual, *args)
    else:
        u = _field_blocks(self.centers, wi, self.sigma, residual, *args, self.kernel)
    n_active = self.active.shape[0]
    u = u.reshape(-1, u.shape[-1])[:n_active]
    x = self.nodes.at[self.active].add(u)
    for (axis, _), idx in zip(self.symmetry_planes, self.symmetry_nodes):
        x = x.at[idx, axis].set(self.nodes[idx, axis])
    return x.at[self.fixed_indices].set(self.nodes[self.fixed_indices])
