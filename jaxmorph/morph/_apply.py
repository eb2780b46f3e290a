"""Applying a morph to a `BRep`: control points of deformable faces and their edges."""

from __future__ import annotations

from collections.abc import Iterable

import equinox as eqx
import jax.numpy as jnp

from ..brep import BRep
from ..nurbs import NurbsCurve, NurbsSurface
from ._multistep import MultiStepMorph

__all__ = ["morph_brep", "select_faces"]


def select_faces(brep: BRep, deformable=None) -> tuple[int, ...]:
    """Face numbers chosen by ``deformable``.

    ``deformable`` may be None (every face), an int, a sequence of face
    numbers and/or face names (as read from the STEP file), or a predicate
    ``f(index, face) -> bool``.
    """
    n = len(brep.faces)
    if deformable is None:
        return tuple(range(n))
    if callable(deformable):
        return tuple(i for i, f in enumerate(brep.faces) if deformable(i, f))
    if isinstance(deformable, (int, str)):
        deformable = [deformable]
    chosen: set[int] = set()
    names: dict[str, list[int]] = {}
    for i, f in enumerate(brep.faces):
        if f.name:
            names.setdefault(f.name, []).append(i)
    for item in deformable if isinstance(deformable, Iterable) else [deformable]:
        if isinstance(item, str):
            if item not in names:
                known = ", ".join(sorted(names)) or "none"
                raise ValueError(f"deformable: no face named {item!r} (face names: {known})")
            chosen.update(names[item])
        else:
            i = int(item)
            if not 0 <= i < n:
                raise ValueError(f"deformable: face {i} out of range (the model has {n} faces)")
            chosen.add(i)
    return tuple(sorted(chosen))


def morph_brep(brep: BRep, morph: MultiStepMorph, displacements, deformable=None) -> BRep:
    r"""The B-Rep with the deformable faces morphed by $d_M$ (the paper's eqs. 4-5).

    The control points of the chosen faces' surfaces, the 3-D curves of
    every edge those faces use and the edges' vertices move by the same
    morph (weights, knots and p-curves are unchanged); all other faces are
    untouched.  Edges between a deformable and a fixed face move too: the
    continuity repair and re-trimming steps reconcile them.

    Args:
        brep: the reference model.
        morph: the `MultiStepMorph` (3-D handles).
        displacements: one (n_s, 3) array per step.
        deformable: which faces move (see :func:`select_faces`).
    """
    if morph.dimension != 3:
        raise ValueError(f"morph_brep needs 3-D handles, got {morph.dimension}-D")
    faces = select_faces(brep, deformable)
    edges = sorted({co.edge for i in faces for loop in brep.faces[i].loops for co in loop.coedges})
    vertices = sorted({v for e in edges for v in brep.edges[e].vertices})
    blocks = [brep.faces[i].surface.control_points.reshape(-1, 3) for i in faces]
    curved = [e for e in edges if brep.edges[e].curve is not None]
    blocks += [brep.edges[e].curve.control_points for e in curved]
    if vertices:
        blocks.append(brep.vertices[jnp.asarray(vertices)])
    if not blocks:
        return brep
    sizes = [b.shape[0] for b in blocks]
    moved = morph(jnp.concatenate(blocks, axis=0), displacements).points
    pieces, start = [], 0
    for size in sizes:
        pieces.append(moved[start:start + size])
        start += size

    new_faces = list(brep.faces)
    for k, i in enumerate(faces):
        s = brep.faces[i].surface
        surface = NurbsSurface(pieces[k].reshape(s.control_points.shape), s.knots_u, s.knots_v,
                               s.degree_u, s.degree_v, s.weights)
        new_faces[i] = eqx.tree_at(lambda f: f.surface, brep.faces[i], surface)
    new_edges = list(brep.edges)
    for k, e in enumerate(curved):
        c = brep.edges[e].curve
        curve = NurbsCurve(pieces[len(faces) + k], c.knots, c.degree, c.weights)
        new_edges[e] = eqx.tree_at(lambda ed: ed.curve, brep.edges[e], curve)
    new_vertices = brep.vertices
    if vertices:
        new_vertices = brep.vertices.at[jnp.asarray(vertices)].set(pieces[-1])
    return eqx.tree_at(lambda b: (b.faces, b.edges, b.vertices), brep,
                       (tuple(new_faces), tuple(new_edges), new_vertices))
