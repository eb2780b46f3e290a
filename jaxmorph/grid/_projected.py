"""`ProjectedGrid`: a surface grid's (face, u, v) on a reference B-Rep, and its update after a morph."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float
from scipy import sparse
from scipy.spatial import cKDTree

from ..brep import BRep
from ._adapt import Sparse, adapt_face, face_plan, wendland_matrix
from ._cache import grid_fields, save_grid
from ._coincident import COINCIDENT, coincident_groups, faces_size
from ._rows import apply_rows, surface_points_numpy, surface_rows

__all__ = ["ProjectedGrid"]

_CORRESPONDENCES = ("parameter", "arclength")

#: Floor of the default tolerance, relative to the size of the grid's faces.
TOLERANCE_FLOOR = 1e-9
#: Nodes up to this many times their tolerance are accepted with a warning.
WARN_FACTOR = 10.0


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _same_array(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    if _is_traced(a) or _is_traced(b):
        return False
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.array_equal(a, b))


class ProjectedGrid:
    """A surface grid projected onto a reference B-Rep (see `project_surface_grid`).

    Every node has one or more *pairs* ``(face, u, v)``: one for a node
    inside a face, one per face for a node on a joint (edge or corner).
    Pairs are stored grouped by face.

    Attributes (numpy, per node, in the grid's order):
        face, u, v: the nearest face and the node's parameters on it.
        residual: distance to the B-Rep relative to `size`.
        limit: the residual accepted silently (the tolerance; see
            `project_surface_grid`).
        n_faces: number of faces of each node (2 or more on a joint).
        outside: True where no face's trimmed domain held the foot.
        coincident: the representative of the node's group of coincident
            nodes (the group's lowest node number; the node itself when
            alone); every member has the representative's pairs.
    and ``size`` (the diagonal of the bounding box of the control points of
    the faces the grid lies on) and ``coincident_groups`` (how many groups of
    coincident nodes there are).

    The update after a morph is `update`; it is pure JAX (jit-able,
    differentiable in the morphed B-Rep's arrays).  Set-up that depends only
    on the reference is computed once, on first use.
    """

    def __init__(self, brep: BRep, nodes, *, pair_node, pair_face, pair_u, pair_v, pair_distance,
                 pair_coedge, pair_t, pair_edge_distance, residual, outside, tolerance: float | None,
                 joint_tolerance: float | None, joint_support: float = 3.0, adapt_points: int = 200):
        self.brep = brep
        self.nodes = np.asarray(nodes, dtype=np.float64)
        self.pair_node = np.asarray(pair_node, dtype=np.int64)
        self.pair_face = np.asarray(pair_face, dtype=np.int64)
        self.pair_u = np.asarray(pair_u, dtype=np.float64)
        self.pair_v = np.asarray(pair_v, dtype=np.float64)
        self.pair_distance = np.asarray(pair_distance, dtype=np.float64)
        self.pair_coedge = np.asarray(pair_coedge, dtype=np.int64)
        self.pair_t = np.asarray(pair_t, dtype=np.float64)
        self.pair_edge_distance = np.asarray(pair_edge_distance, dtype=np.float64)
        self.residual = np.asarray(residual, dtype=np.float64)
        self.outside = np.asarray(outside, dtype=bool)
        self.tolerance = None if tolerance is None else float(tolerance)
        self.joint_tolerance = None if joint_tolerance is None else float(joint_tolerance)
        self.joint_support = float(joint_support)
        self.adapt_points = int(adapt_points)
        n = self.nodes.shape[0]
        if np.any(np.diff(self.pair_face) < 0):
            raise ValueError("pairs must be grouped by face (pair_face non-decreasing)")
        self.n_faces = np.bincount(self.pair_node, minlength=n)
        if np.any(self.n_faces == 0):
            raise ValueError(f"nodes without a face: {np.flatnonzero(self.n_faces == 0)[:10].tolist()}")
        best = np.full(n, -1)
        order = np.lexsort((self.pair_distance, self.pair_node))
        first = np.ones(order.size, bool)
        first[1:] = self.pair_node[order][1:] != self.pair_node[order][:-1]
        best[self.pair_node[order[first]]] = order[first]
        self._best = best
        self.face = self.pair_face[best]
        self.u = self.pair_u[best]
        self.v = self.pair_v[best]
        #: the size of the grid's faces (diagonal of their control points' box): distances are
        #: relative to it
        self.size = faces_size(brep, np.unique(self.pair_face))
        #: per node, the representative of its group of coincident nodes (itself when alone)
        self.coincident = coincident_groups(self.nodes, COINCIDENT * self.size)
        #: per node, the residual accepted silently (relative to `size`)
        self.limit = self._limits()
        self._plan = None
        self._face_plans: dict[int, object] = {}
        self._jit = None
        self._jit_parameters = None
        self._linear = None

    # -- description ----------------------------------------------------------

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def joint(self) -> np.ndarray:
        """Nodes on joints (two or more faces)."""
        return self.n_faces >= 2

    @property
    def coincident_groups(self) -> int:
        """Number of groups of two or more coincident nodes (block interfaces, seams, duplicates)."""
        members = np.bincount(self.coincident, minlength=self.n_nodes)
        return int(np.count_nonzero(members >= 2))

    def _limits(self) -> np.ndarray:
        if self.tolerance is not None:
            limit = np.full(self.n_nodes, self.tolerance)
        else:
            # the CAD's own tolerance of the node's faces, with a floor of 1e-9 of the size
            face_tol = np.asarray(self.brep.face_tolerances(), dtype=np.float64) / max(self.size, 1e-300)
            limit = np.full(self.n_nodes, TOLERANCE_FLOOR)
            np.maximum.at(limit, self.pair_node, face_tol[self.pair_face])
        if self.joint_tolerance is not None:
            limit = np.where(self.joint, np.maximum(limit, self.joint_tolerance), limit)
        return limit

    def failed_nodes(self) -> np.ndarray:
        """Nodes beyond 10 times their tolerance (`limit`), or outside every trimmed domain."""
        return np.flatnonzero((self.residual > WARN_FACTOR * self.limit) | self.outside)

    def warned_nodes(self) -> np.ndarray:
        """Nodes accepted with a warning: residual above the tolerance, at most 10 times it."""
        r = self.residual
        return np.flatnonzero((r > self.limit) & (r <= WARN_FACTOR * self.limit) & ~self.outside)

    def pairs(self, node: int) -> list[tuple[int, float, float]]:
        """``[(face, u, v), ...]`` of one node."""
        sel = np.flatnonzero(self.pair_node == node)
        return [(int(self.pair_face[k]), float(self.pair_u[k]), float(self.pair_v[k])) for k in sel]

    def __repr__(self) -> str:
        return (f"ProjectedGrid({self.n_nodes} nodes on {len(self.brep.faces)} faces, "
                f"{int(self.joint.sum())} on joints, {self.coincident_groups} coincident groups, "
                f"max residual {self.residual.max():.3g})")

    # -- static set-up ----------------------------------------------------------

    def _setup(self):
        if self._plan is not None:
            return self._plan
        n_faces = len(self.brep.faces)
        blocks = []
        offsets = np.zeros((self.pair_node.size, 3))
        starts = np.searchsorted(self.pair_face, np.arange(n_faces + 1))
        for f in range(n_faces):
            a, b = int(starts[f]), int(starts[f + 1])
            if a == b:
                blocks.append(None)
                continue
            surface = self.brep.faces[f].surface
            blocks.append((a, b) + surface_rows(surface, self.pair_u[a:b], self.pair_v[a:b]))
            # the node minus its foot: added back at every update, so that the reference
            # model gives the input nodes exactly (to rounding), whatever their residual
            offsets[a:b] = self.nodes[self.pair_node[a:b]] - surface_points_numpy(
                surface, self.pair_u[a:b], self.pair_v[a:b])
        joint_pair = np.flatnonzero(self.n_faces[self.pair_node] >= 2)
        spread = Sparse(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        if joint_pair.size:
            # node spacing from distinct positions (coincident nodes are 0 apart)
            distinct = np.flatnonzero(self.coincident == np.arange(self.n_nodes))
            joint_nodes = np.intersect1d(np.unique(self.pair_node[joint_pair]), distinct)
            nn, _ = cKDTree(self.nodes[distinct]).query(self.nodes[joint_nodes], k=2)
            h = float(np.median(nn[:, 1])) if joint_nodes.size else 0.0
            sigma = self.joint_support * h
            rows, cols, vals = [], [], []
            single = self.n_faces[self.pair_node] == 1
            own = self.coincident[self.pair_node] == self.pair_node  # a representative's pair
            for f in range(n_faces):
                a, b = int(starts[f]), int(starts[f + 1])
                # centres at distinct positions: a coincident node's pairs (and so its joint
                # difference) are its representative's
                centers = joint_pair[(joint_pair >= a) & (joint_pair < b) & own[joint_pair]]
                others = a + np.flatnonzero(single[a:b])
                if centers.size == 0 or others.size == 0 or not sigma > 0:
                    continue
                m = wendland_matrix(self.nodes[self.pair_node[centers]], self.nodes[self.pair_node[others]],
                                    sigma)
                rows.append(self.pair_node[others[m.rows]])
                # columns index the joint pairs (position in joint_pair)
                cols.append(np.searchsorted(joint_pair, centers[m.cols]))
                vals.append(m.vals)
            if rows:
                spread = Sparse(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals))
        self._plan = dict(blocks=blocks, starts=starts, joint_pair=joint_pair, spread=spread,
                          count=self.n_faces.astype(np.float64), offsets=offsets)
        return self._plan

    def _face_plan(self, f: int):
        if f not in self._face_plans:
            plan = self._setup()
            a, b = int(plan["starts"][f]), int(plan["starts"][f + 1])
            face = self.brep.faces[f]
            keys = tuple((li, ci) for li, loop in enumerate(face.loops) for ci in range(len(loop.coedges)))
            uv = np.stack([self.pair_u[a:b], self.pair_v[a:b]], axis=1)
            self._face_plans[f] = face_plan(face, uv, self.pair_coedge[a:b], self.pair_t[a:b], keys,
                                            self.adapt_points, self.joint_support)
        return self._face_plans[f]

    # -- update -------------------------------------------------------------------

    def _check_structure(self, morphed: BRep) -> None:
        ref = self.brep
        if not isinstance(morphed, BRep):
            raise ValueError(f"morphed must be a BRep, got {type(morphed).__name__}")
        if len(morphed.faces) != len(ref.faces):
            raise ValueError(f"morphed has {len(morphed.faces)} faces, the reference {len(ref.faces)}")
        for f, (a, b) in enumerate(zip(ref.faces, morphed.faces)):
            if [len(lp.coedges) for lp in a.loops] != [len(lp.coedges) for lp in b.loops]:
                raise ValueError(f"morphed face {f}: loops/coedges differ from the reference's")
            if a.surface.control_points.shape != b.surface.control_points.shape:
                raise ValueError(f"morphed face {f}: control net shape differs from the reference's")

    def changed_faces(self, morphed: BRep) -> tuple[int, ...]:
        """Faces whose trimming (p-curves) differs from the reference, or is traced."""
        out = []
        for f, (a, b) in enumerate(zip(self.brep.faces, morphed.faces)):
            if not a.loops:
                continue
            for la, lb in zip(a.loops, b.loops):
                if any(ca.pcurve.knots != cb.pcurve.knots or ca.pcurve.degree != cb.pcurve.degree
                       or not _same_array(ca.pcurve.control_points, cb.pcurve.control_points)
                       or not _same_array(ca.pcurve.weights, cb.pcurve.weights)
                       for ca, cb in zip(la.coedges, lb.coedges)):
                    out.append(f)
                    break
        return tuple(out)

    def _adapt_set(self, morphed: BRep, adapt) -> tuple[int, ...]:
        if adapt is None:
            return self.changed_faces(morphed)
        faces = tuple(sorted({int(f) for f in adapt}))
        for f in faces:
            if not 0 <= f < len(self.brep.faces):
                raise ValueError(f"adapt: face {f} out of range")
        return tuple(f for f in faces if self.brep.faces[f].loops)

    def parameters(self, morphed: BRep, adapt=None, correspondence: str = "parameter"):
        """Parameters ``(P, 2)`` of every pair (grouped by face, as ``pair_face``) on the morphed B-Rep.

        Faces whose trimming did not change keep their parameters exactly;
        the others are adapted (see :mod:`jaxmorph.grid._adapt`).
        """
        self._check_structure(morphed)
        if correspondence not in _CORRESPONDENCES:
            raise ValueError(f"correspondence must be one of {_CORRESPONDENCES}, got {correspondence!r}")
        adapted = self._adapt_set(morphed, adapt)
        self._setup()
        for f in adapted:
            self._face_plan(f)
        if self._jit_parameters is None:
            self._jit_parameters = eqx.filter_jit(self._parameters)
        return self._jit_parameters(morphed, adapted, correspondence)

    def _parameters(self, morphed: BRep, adapted: tuple[int, ...], correspondence: str):
        plan = self._setup()
        uv = jnp.asarray(np.stack([self.pair_u, self.pair_v], axis=1))
        for f in adapted:
            a, b = int(plan["starts"][f]), int(plan["starts"][f + 1])
            if a == b:
                continue
            new = adapt_face(self._face_plan(f), self.brep.faces[f], morphed.faces[f], correspondence)
            uv = uv.at[a:b].set(new)
        return uv

    def update(self, morphed: BRep, adapt=None, correspondence: str = "parameter") -> Float[Array, "n 3"]:
        r"""New node coordinates ``(N, 3)`` on the morphed B-Rep, in the grid's order.

        $\hat s = \hat S(\hat u, \hat v) + (s - S(u, v))$ per pair (the
        node's offset from its foot on the reference is kept, so the
        reference model returns the input nodes exactly, whatever their
        residual); nodes on joints take the average over their faces and
        their neighbours on each face are moved by a local Wendland-C0
        interpolation of the difference.  Coincident nodes share their
        pairs and so move identically.

        Args:
            morphed: the morphed B-Rep (same topology as the reference).
            adapt: faces whose parameters are adapted to new p-curves: None
                (those whose p-curves differ from the reference's or are
                traced under jit -- a jitted function that takes the whole
                morphed B-Rep as an argument traces all of them), or a
                sequence of face numbers (``()``: none).
            correspondence: ``"parameter"`` or ``"arclength"``, how training
                points on the reference and morphed p-curves are paired
                (see :mod:`jaxmorph.grid._adapt`).

        Differentiable in every array of ``morphed`` (``jax.jacfwd`` of the
        nodes with respect to a design vector through `morph_brep` works).
        """
        self._check_structure(morphed)
        if correspondence not in _CORRESPONDENCES:
            raise ValueError(f"correspondence must be one of {_CORRESPONDENCES}, got {correspondence!r}")
        adapted = self._adapt_set(morphed, adapt)
        self._setup()
        for f in adapted:
            self._face_plan(f)
        if self._jit is None:
            self._jit = eqx.filter_jit(self._update)
        return self._jit(morphed, adapted, correspondence)

    def _update(self, morphed: BRep, adapted: tuple[int, ...], correspondence: str):
        plan = self._setup()
        adapted = set(adapted)
        uv_all = self._parameters(morphed, tuple(adapted), correspondence) if adapted else None
        pieces = []
        for f, block in enumerate(plan["blocks"]):
            if block is None:
                continue
            a, b, idx, values = block
            s = morphed.faces[f].surface
            if f in adapted:
                foot = s.evaluate(uv_all[a:b, 0], uv_all[a:b, 1])
            else:
                w = None if s.weights is None else s.weights.reshape(-1)
                foot = apply_rows(idx, values, s.control_points.reshape(-1, 3), w)
            pieces.append(foot + jnp.asarray(plan["offsets"][a:b]))
        x_pair = jnp.concatenate(pieces, axis=0)
        n = self.n_nodes
        node = jnp.asarray(self.pair_node)
        if plan["joint_pair"].size == 0:
            return jnp.zeros((n, 3), x_pair.dtype).at[node].set(x_pair)
        total = jnp.zeros((n, 3), x_pair.dtype).at[node].add(x_pair)
        x = total / jnp.asarray(plan["count"])[:, None]
        jp = jnp.asarray(plan["joint_pair"])
        delta = x[node[jp]] - x_pair[jp]
        return x + plan["spread"].apply(delta, n)

    def linear_operator(self) -> sparse.csr_matrix:
        r"""The update at fixed parameters as a sparse matrix $L$: ``nodes = L @ P + c`` (numpy, cached).

        ``c`` (`linear_offset`) carries the nodes' offsets from their feet on
        the reference (zero for nodes exactly on it, at most their residual).

        ``P`` stacks every face's control points, faces in order, each face's
        net flattened row by row (``control_points.reshape(-1, 3)``); the
        same matrix acts on every coordinate.  It composes the three linear
        stages of `update` when no face is adapted: the (rational) basis
        rows at the stored parameters (with the reference's weights), the
        mean over the faces of a joint node, and the Wendland-C0 spread of
        the joint differences.  So it holds for morphed models that keep the
        reference's weights and trimming (``adapt=()``), and then
        ``d nodes = L @ dP`` for any tangent ``dP``: the Jacobian of the
        nodes with respect to the control points, exactly.
        """
        if self._linear is not None:
            return self._linear
        plan = self._setup()
        faces = self.brep.faces
        offsets = np.concatenate([[0], np.cumsum([f.surface.control_points.shape[0]
                                                  * f.surface.control_points.shape[1] for f in faces])])
        rows, cols, vals = [], [], []
        for f, block in enumerate(plan["blocks"]):
            if block is None:
                continue
            a, b, idx, values = block
            weights = faces[f].surface.weights
            v = np.asarray(values, dtype=np.float64)
            if weights is not None:
                v = v * np.asarray(weights, dtype=np.float64).reshape(-1)[idx]
                v = v / v.sum(axis=1, keepdims=True)
            rows.append(np.repeat(np.arange(a, b), idx.shape[1]))
            cols.append((offsets[f] + idx).ravel())
            vals.append(v.ravel())
        n_pairs, n = self.pair_node.size, self.n_nodes
        basis = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                  shape=(n_pairs, int(offsets[-1])))
        mean = sparse.csr_matrix((1.0 / plan["count"][self.pair_node], (self.pair_node, np.arange(n_pairs))),
                                 shape=(n, n_pairs))
        out = mean @ basis
        jp = plan["joint_pair"]
        spread = plan["spread"]
        if jp.size and spread.rows.size:
            delta = out[self.pair_node[jp]] - basis[jp]
            spread = sparse.csr_matrix((spread.vals, (spread.rows, spread.cols)), shape=(n, jp.size))
            out = out + spread @ delta
        out = sparse.csr_matrix(out)
        out.sum_duplicates()
        self._linear = out
        return out

    @property
    def linear_offset(self) -> np.ndarray:
        """The constant ``c`` ``(N, 3)`` of `linear_operator`: ``update(morphed, adapt=()) = L @ P + c``."""
        if getattr(self, "_offset", None) is None:
            plan = self._setup()
            n = self.n_nodes
            off = plan["offsets"]
            x = np.zeros((n, 3))
            np.add.at(x, self.pair_node, off)
            x /= plan["count"][:, None]
            jp = plan["joint_pair"]
            spread = plan["spread"]
            if jp.size and spread.rows.size:
                delta = x[self.pair_node[jp]] - off[jp]
                np.add.at(x, spread.rows, spread.vals[:, None] * delta[spread.cols])
            self._offset = x
        return self._offset

    # -- cache ----------------------------------------------------------------------

    def save(self, path) -> None:
        """Write the projection to a ``.npz`` file (atomically), keyed by content hashes."""
        save_grid(self, path)

    @classmethod
    def load(cls, path, brep: BRep, nodes) -> ProjectedGrid:
        """Read a projection saved for this B-Rep and these nodes (ValueError otherwise)."""
        nodes = np.asarray(nodes, dtype=np.float64)
        return cls(brep, nodes, **grid_fields(path, brep, nodes, None))
