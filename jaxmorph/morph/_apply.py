"""Applying a morph to a `BRep`: control points of deformable faces and their edges."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..brep import BRep, select_faces
from ..nurbs import NurbsCurve, NurbsSurface
from ._multistep import MultiStepMorph

__all__ = ["morph_brep", "select_faces"]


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
        deformable: which faces move: None (all), face numbers, face names,
            RGB colours or a predicate (see :func:`select_faces`).
    """
    if morph.dimension != 3:
        raise ValueError(f"morph_brep needs 3-D handles, got {morph.dimension}-D")
    for k, d in enumerate(displacements):
        if isinstance(d, jax.core.Tracer):
            continue
        bad = np.argwhere(~np.isfinite(np.asarray(d, dtype=np.float64)))
        if bad.size:
            h = int(bad[0][0])
            value = np.asarray(d)[h].tolist()
            raise ValueError(f"displacements[{k}][{h}] (step {k}, handle {h}) is {value}: handle "
                             "displacements must be finite")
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


