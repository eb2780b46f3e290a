"""The `BRep` pytree: NURBS geometry as arrays, topology as static data.

A B-Rep is stored as flat, indexed tables (as OpenCASCADE's indexed maps
give them): faces, edges and vertices are numbered from 0, and topology
refers to those numbers.  Geometry -- surface control points and weights,
edge-curve and p-curve control points, vertex positions -- is made of arrays
(traced under jit, differentiable); everything else is static pytree data,
so a morph that changes only geometry never retraces.

Vocabulary
----------
Face
    A `NurbsSurface` and its trimming loops (outer loop first, then inner
    loops / holes).  A bare, untrimmed patch has one loop along its
    parametric boundary.  ``reversed`` is the face's orientation in its
    shell (its outward normal is ``-S_u x S_v`` when reversed).
Loop
    A closed chain of coedges; ``outer`` tells the outer boundary from holes.
Coedge
    One use of an edge by a face: the edge number, the p-curve (a 2-D
    `NurbsCurve` in the face's (u, v) space, whose parameter is the edge
    curve's parameter: OCC's *same parameter* property) and whether the
    edge is used reversed in the loop.
Edge
    Its 3-D curve (the curve-on-surface, a 3-D `NurbsCurve`; None for a
    degenerate edge at a pole), parameter range, end vertices and the
    coedges that use it.  A *seam* edge is used twice by the same face (a
    closed surface); a *degenerate* edge collapses to a vertex.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..nurbs import NurbsCurve, NurbsSurface

__all__ = ["BRep", "Coedge", "CoedgeRef", "Edge", "Face", "Loop", "Shell", "Solid", "SourceShape"]


class CoedgeRef(NamedTuple):
    """Address of a coedge: ``brep.faces[face].loops[loop].coedges[index]``."""

    face: int
    loop: int
    index: int


class Coedge(eqx.Module):
    """One use of an edge by a face: edge number, p-curve, orientation."""

    pcurve: NurbsCurve
    edge: int = eqx.field(static=True)
    reversed: bool = eqx.field(static=True, default=False)


class Loop(eqx.Module):
    """A closed chain of coedges of one face."""

    coedges: tuple[Coedge, ...]
    outer: bool = eqx.field(static=True, default=True)


def _colour(value) -> tuple[float, float, float] | None:
    """None, or an (r, g, b) tuple of floats in [0, 1] (static, hashable)."""
    if value is None:
        return None
    try:
        rgb = tuple(float(c) for c in value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"Face.colour must be None or 3 floats (r, g, b), got {value!r}") from exc
    if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
        raise ValueError(f"Face.colour must be 3 floats in [0, 1] (r, g, b), got {value!r}")
    return rgb


def _tolerance(value) -> float:
    value = float(value)
    if not value >= 0.0:
        raise ValueError(f"tolerance must be a non-negative length, got {value!r}")
    return value


class Face(eqx.Module):
    """A trimmed NURBS surface.

    ``name`` and ``colour`` (RGB in [0, 1], None when unset) are static
    labels, e.g. the face's name and surface colour in a STEP file.
    ``tolerance`` is the CAD's own tolerance of the face (a length in the
    model's unit, OCC's ``BRep_Tool.Tolerance`` when read from a file; 0:
    unknown); the surface-grid projection accepts nodes that close to it.
    """

    surface: NurbsSurface
    loops: tuple[Loop, ...]
    reversed: bool = eqx.field(static=True, default=False)
    name: str = eqx.field(static=True, default="")
    colour: tuple[float, float, float] | None = eqx.field(static=True, default=None, converter=_colour)
    tolerance: float = eqx.field(static=True, default=0.0, converter=_tolerance)

    @property
    def is_trimmed(self) -> bool:
        """True unless the face is bounded by its parametric rectangle alone."""
        return _is_trimmed(self)

    def __repr__(self) -> str:
        """One line (equinox would print every control point): degrees, net, loops, name."""
        s = self.surface
        nu, nv = s.control_points.shape[:2]
        parts = [f"degree {s.degree_u}x{s.degree_v}", f"{nu}x{nv} control points",
                 f"{len(self.loops)} loop{'s' if len(self.loops) != 1 else ''}"]
        if s.is_rational:
            parts.append("rational")
        if self.name:
            parts.append(repr(self.name))
        return "Face(" + ", ".join(parts) + ")"


class Edge(eqx.Module):
    """An edge: its 3-D curve (None when degenerate), range, vertices, users.

    ``tolerance``: the CAD's own tolerance of the edge (how far its curve
    may be from the faces it joins; a length, 0: unknown).
    """

    curve: NurbsCurve | None
    range: tuple[float, float] = eqx.field(static=True)
    vertices: tuple[int, int] = eqx.field(static=True)
    coedges: tuple[CoedgeRef, ...] = eqx.field(static=True)
    degenerate: bool = eqx.field(static=True, default=False)
    tolerance: float = eqx.field(static=True, default=0.0, converter=_tolerance)

    @property
    def faces(self) -> tuple[int, ...]:
        """Faces that use the edge (a seam's face appears twice)."""
        return tuple(c.face for c in self.coedges)

    @property
    def is_seam(self) -> bool:
        f = self.faces
        return len(f) != len(set(f))

    @property
    def is_shared(self) -> bool:
        """Used by more than one coedge (an edge between faces, or a seam)."""
        return len(self.coedges) > 1


class Shell(NamedTuple):
    """Faces of a shell, and whether the shell is closed."""

    faces: tuple[int, ...]
    closed: bool


class Solid(NamedTuple):
    """Shells of a solid (the first is the outer one)."""

    shells: tuple[int, ...]


class SourceShape:
    """Identity-compared holder of the OCC shape a BRep was read from (``BRep.source``).

    Kept as static data so `write_step` can update the original topology in
    place; comparing by identity keeps jit caching cheap and correct.  This
    package never looks inside ``shape``: `jaxmorph.io` makes and reads it.
    """

    __slots__ = ("shape",)

    def __init__(self, shape):
        self.shape = shape

    def __eq__(self, other):
        return isinstance(other, SourceShape) and other.shape is self.shape

    def __hash__(self):
        return id(self.shape)

    def __repr__(self):
        return "<OCC shape>"


class _Diagonal(float):
    """`BRep.diagonal`'s value: a float that can still be called like the old method."""

    def __call__(self) -> float:
        warnings.warn("BRep.diagonal is a property: write brep.diagonal, not brep.diagonal() "
                      "(the call will stop working in the next release)", DeprecationWarning, stacklevel=2)
        return float(self)


class BRep(eqx.Module):
    """A boundary representation made of NURBS faces and edges.

    Attributes:
        faces: the faces (``Face``), numbered from 0.
        edges: the edges (``Edge``), numbered from 0.
        vertices: ``(n_vertices, 3)`` vertex positions.
        shells: static: the faces of each shell and whether it is closed.
        solids: static: the shells of each solid.
        free_faces: static: faces that belong to no shell (bare patches).
        unit: the length unit of all coordinates (the file's own unit when
            read from STEP, e.g. ``"mm"``, ``"ft"``).
        name: where the model came from (file name), for messages.
    """

    faces: tuple[Face, ...]
    edges: tuple[Edge, ...]
    vertices: Float[Array, "n_vertices 3"] = eqx.field(converter=lambda x: jnp.asarray(x, jnp.float64))
    shells: tuple[Shell, ...] = eqx.field(static=True)
    solids: tuple[Solid, ...] = eqx.field(static=True)
    free_faces: tuple[int, ...] = eqx.field(static=True, default=())
    unit: str = eqx.field(static=True, default="mm")
    name: str = eqx.field(static=True, default="")
    source: SourceShape | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        _check_topology(self)

    def __repr__(self) -> str:
        """One line, like the head of ``jaxmorph info`` (equinox would print every array)."""
        c = self.counts
        parts = [f"{c['faces']} faces", f"{c['edges']} edges", f"{c['vertices']} vertices"]
        if c["solids"]:
            parts.append(f"{c['solids']} solid{'s' if c['solids'] != 1 else ''}")
        parts.append(f"unit {self.unit}")
        points = [f.surface.control_points for f in self.faces]
        if points and not any(isinstance(p, jax.core.Tracer) for p in points):
            parts.append(f"diagonal {self.diagonal:.4g} {self.unit}")
        return f"BRep({self.name or '(in memory)'}: " + ", ".join(parts) + ")"

    __str__ = __repr__

    # -- counts and lookups -------------------------------------------------

    @property
    def counts(self) -> dict[str, int]:
        """Numbers of solids, shells, faces, edges and vertices."""
        return {
            "solids": len(self.solids),
            "shells": len(self.shells),
            "faces": len(self.faces),
            "edges": len(self.edges),
            "vertices": int(self.vertices.shape[0]),
        }

    def coedge(self, ref: CoedgeRef) -> Coedge:
        return self.faces[ref.face].loops[ref.loop].coedges[ref.index]

    def shared_edges(self) -> tuple[int, ...]:
        """Edges used by two or more coedges (face junctions and seams)."""
        return tuple(i for i, e in enumerate(self.edges) if e.is_shared and not e.degenerate)

    def n_control_points(self) -> int:
        """Total number of surface control points."""
        return sum(int(f.surface.control_points.shape[0] * f.surface.control_points.shape[1])
                   for f in self.faces)

    def bounding_box(self) -> tuple[Array, Array]:
        """Axis-aligned box of all surface control points (contains the model)."""
        pts = jnp.concatenate([f.surface.control_points.reshape(-1, 3) for f in self.faces])
        return pts.min(0), pts.max(0)

    @property
    def diagonal(self) -> float | Array:
        """Diagonal of `bounding_box` (a property, as every size and diagonal in jaxmorph).

        A float; a traced scalar when the BRep is traced (inside jit).  The
        old method spelling ``brep.diagonal()`` still works for one release,
        with a DeprecationWarning.
        """
        lo, hi = self.bounding_box()
        d = jnp.linalg.norm(hi - lo)
        return d if isinstance(d, jax.core.Tracer) else _Diagonal(d)

    def face_tolerances(self) -> tuple[float, ...]:
        """Per face, the CAD tolerance that bounds a point of it: the largest of the face's
        own tolerance and those of its edges (lengths; 0 where the model carries none)."""
        out = []
        for face in self.faces:
            tol = face.tolerance
            for loop in face.loops:
                for co in loop.coedges:
                    tol = max(tol, self.edges[co.edge].tolerance)
            out.append(tol)
        return tuple(out)

    # -- functional updates -------------------------------------------------

    def with_surfaces(self, surfaces) -> BRep:
        """The same B-Rep with new face surfaces (a sequence, one per face)."""
        surfaces = tuple(surfaces)
        if len(surfaces) != len(self.faces):
            raise ValueError(f"surfaces: expected {len(self.faces)}, got {len(surfaces)}")
        faces = tuple(eqx.tree_at(lambda f: f.surface, face, s)
                      for face, s in zip(self.faces, surfaces))
        return eqx.tree_at(lambda b: b.faces, self, faces)


def _is_trimmed(face: Face) -> bool:
    if len(face.loops) != 1:
        return True
    (u0, u1), (v0, v1) = face.surface.domain
    for co in face.loops[0].coedges:
        pc = co.pcurve
        # an untrimmed face's boundary p-curves are straight lines on the
        # domain boundary: every control point on one side of the rectangle
        pts = pc.control_points
        on_u = bool(jnp.all(jnp.abs(pts[:, 0] - u0) < 1e-9 * (1 + abs(u0))) or
                    jnp.all(jnp.abs(pts[:, 0] - u1) < 1e-9 * (1 + abs(u1))))
        on_v = bool(jnp.all(jnp.abs(pts[:, 1] - v0) < 1e-9 * (1 + abs(v0))) or
                    jnp.all(jnp.abs(pts[:, 1] - v1) < 1e-9 * (1 + abs(v1))))
        if not (on_u or on_v):
            return True
    return False


def _check_topology(brep: BRep) -> None:
    """Static consistency checks (raise ValueError naming the entity)."""
    n_f, n_e = len(brep.faces), len(brep.edges)
    if brep.vertices.ndim != 2 or brep.vertices.shape[-1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {brep.vertices.shape}")
    n_v = brep.vertices.shape[0]
    for i, face in enumerate(brep.faces):
        for j, loop in enumerate(face.loops):
            for k, co in enumerate(loop.coedges):
                if not 0 <= co.edge < n_e:
                    raise ValueError(f"face {i} loop {j} coedge {k}: edge {co.edge} out of range")
                if co.pcurve.dimension != 2:
                    raise ValueError(f"face {i} loop {j} coedge {k}: p-curve must be 2-D")
                if CoedgeRef(i, j, k) not in brep.edges[co.edge].coedges:
                    raise ValueError(
                        f"face {i} loop {j} coedge {k}: edge {co.edge} does not list it"
                    )
    for i, edge in enumerate(brep.edges):
        if any(not 0 <= v < n_v for v in edge.vertices):
            raise ValueError(f"edge {i}: vertex index out of range in {edge.vertices}")
        if edge.curve is None and not edge.degenerate:
            raise ValueError(f"edge {i}: only a degenerate edge may have no 3-D curve")
        for ref in edge.coedges:
            if not 0 <= ref.face < n_f:
                raise ValueError(f"edge {i}: coedge reference {ref} names no face")
    for s, shell in enumerate(brep.shells):
        if any(not 0 <= f < n_f for f in shell.faces):
            raise ValueError(f"shell {s}: face index out of range")
    for s, solid in enumerate(brep.solids):
        if any(not 0 <= sh < len(brep.shells) for sh in solid.shells):
            raise ValueError(f"solid {s}: shell index out of range")
