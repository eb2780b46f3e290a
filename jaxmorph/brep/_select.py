"""Choosing faces of a `BRep`: by number, name, colour or predicate (one selector for the library)."""

from __future__ import annotations

from collections.abc import Iterable
from numbers import Real

import numpy as np

from ._topology import BRep

__all__ = ["COLOUR_TOL", "select_faces"]

#: Largest difference per channel for a colour in ``deformable`` to match a face's colour.
COLOUR_TOL = 1e-3


def select_faces(brep: BRep, deformable=None, *, what: str = "deformable") -> tuple[int, ...]:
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
                raise ValueError(f"{what}: no face named {item!r} (face names: {known})")
            chosen.update(names[item])
        elif _is_colour(item):
            rgb = np.asarray(item, dtype=np.float64)
            found = [i for i, f in enumerate(brep.faces)
                     if f.colour is not None and np.all(np.abs(np.asarray(f.colour) - rgb) <= COLOUR_TOL)]
            if not found:
                present = sorted({f.colour for f in brep.faces if f.colour is not None})
                known = ", ".join("(" + ", ".join(f"{c:.4g}" for c in p) + ")" for p in present) or "none"
                raise ValueError(
                    f"{what}: no face has the colour {tuple(float(c) for c in rgb)} "
                    f"(within {COLOUR_TOL} per channel; face colours: {known})"
                )
            chosen.update(found)
        else:
            if isinstance(item, (bool, np.bool_)) or not isinstance(item, (int, np.integer)):
                raise ValueError(
                    f"{what}: expected face numbers, names, colours or a predicate, got {item!r}"
                )
            i = int(item)
            if not 0 <= i < n:
                raise ValueError(f"{what}: face {i} out of range (the model has {n} faces)")
            chosen.add(i)
    return tuple(sorted(chosen))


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
