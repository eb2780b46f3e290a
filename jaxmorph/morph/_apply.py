"""Applying a morph to a `BRep`: control points of deformable faces and their edges."""

from __future__ import annotations

from collections.abc import Iterable
from numbers import Real

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..brep import BRep
from ..nurbs import NurbsCurve, NurbsSurface
from ._multistep import MultiStepMorph

__all__ = ["morph_brep", "select_faces"]


#: Largest difference per channel for a colour in ``deformable`` to match a face's colour.
COLOUR_TOL = 1e-3


def select_faces(brep: BRep, deformable=None) -> tuple[int, ...]:
    """Face numbers chosen by ``deformable``, sorted.

    ``deformable`` may be

    * None: every face;
    * a predicate ``f(index, face) -> bool``;
    * one item, or a sequence of items, each of them
        - a face number (int),
        - a face name (str): every face with that ``Face.name`` (as read
          from the STEP file),
        - a colour: an RGB tuple / list / array of 3 numbers in [0, 1],
          selecting every face whose ``Face.colour`` matches it within
          1e-3 per channel (colours as read from the STEP file, a solid's
          colour inherited by its faces).  ``deformable`` itself may be one
          colour if at least one of its 3 numbers is a float (3 ints are
          3 face numbers).

    Raises ValueError for a face number out of range, and for a name or a
    colour that no face has (the message lists the names / colours present).
    """
    n = len(brep.faces)
    if deformable is None:
        return tuple(range(n))
    if callable(deformable):
        return tuple(i for i, f in enumerate(brep.faces) if deformable(i, f))
    if isinstance(deformable, (int, str)) or _is_colour(deformable, top=True):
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
        elif _is_colour(item):
            rgb = np.asarray(item, dtype=np.float64)
            found = [i for i, f in enumerate(brep.faces)
                     if f.colour is not None and np.all(np.abs(np.asarray(f.colour) - rgb) <= COLOUR_TOL)]
            if not found:
                present = sorted({f.colour for f in brep.faces if f.colour is not None})
                known = ", ".join("(" + ", ".join(f"{c:.4g}" for c in p) + ")" for p in present) or "none"
                raise ValueError(
                    f"deformable: no face has the colour {tuple(float(c) for c in rgb)} "
                    f"(within {COLOUR_TOL} per channel; face colours: {known})"
                )
            chosen.update(found)
        else:
            if isinstance(item, (bool, np.bool_)) or not isinstance(item, (int, np.integer)):
                raise ValueError(
                    f"deformable: expected face numbers, names, colours or a predicate, got {item!r}"
                )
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
        deformable: which faces move: None (all), face numbers, face names,
            RGB colours or a predicate (see :func:`select_faces`).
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


def _is_colour(item, top: bool = False) -> bool:
    """An RGB colour: a tuple / list / 1-D array of 3 real numbers.

    ``top``: ``deformable`` itself, where 3 ints are 3 face numbers; there
    a colour needs at least one float.  As an item of the sequence, 3
    numbers are always a colour.
    """
    if isinstance(item, np.ndarray):
        return item.shape == (3,) and (np.issubdtype(item.dtype, np.floating) or
                                       (not top and np.issubdtype(item.dtype, np.integer)))
    if not isinstance(item, (tuple, list)) or len(item) != 3:
        return False
    if not all(isinstance(c, (Real, np.floating, np.integer)) and not isinstance(c, bool) for c in item):
        return False
    return not top or any(isinstance(c, (float, np.floating)) for c in item)
