"""The ``[[constraints]]`` tables of a case file: checked into `ConstraintSpec` s, built into the
`jaxmorph.design` constraints they name (format: ``CASE_FORMAT.md``).

``case`` arguments are the `Case` being read (``_case.py``, which imports
this module; nothing here imports it back).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

__all__ = ["AXES", "CONSTRAINT_KEYS", "ConstraintSpec", "constraint_functions", "read_constraint", "shown"]

AXES = ("x", "y", "z")
CONSTRAINT_COMMON = {"name", "kind", "lower", "upper", "equals"}
CONSTRAINT_KEYS = {
    "thickness_3d": {"points", "direction", "faces", "relative"},
    "volume": {"stations", "axis"},
    "le_te": {"stations", "trailing_edges", "axis", "chord", "faces", "free"},
    "le_radius": {"stations", "axis", "chord", "faces", "relative"},
    "curvature": {"faces", "curvature", "relative"},
}
CURVATURES = ("mean", "gaussian", "combined")


def shown(value) -> str:
    """A value as an error message quotes it (at most 60 characters)."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."



@dataclass
class ConstraintSpec:
    """One checked ``[[constraints]]`` table: its name, kind, the builder's keyword arguments
    (``jaxmorph.design.<kind>``), the bounds and where it is in the case file (``path``)."""

    name: str
    kind: str
    options: dict
    lower: float | None = None
    upper: float | None = None
    equals: float | None = None
    path: str = ""


def _direction(case, table: dict, path: str, key: str, default):
    if key not in table:
        return default
    raw = table[key]
    if isinstance(raw, str):
        if raw not in AXES:
            raise case.error(f"{path}.{key}", f"must be one of {list(AXES)} or [vx, vy, vz], got {raw!r}")
        return raw
    vec = case.convert(raw, f"{path}.{key}", "vector")
    if not np.linalg.norm(vec) > 0:
        raise case.error(f"{path}.{key}", "must be a non-zero vector")
    return tuple(vec)


def read_constraint(case, table: dict, path: str, n_faces: int) -> ConstraintSpec:
    k = int(path[path.index("[") + 1:-1])
    kind = case.get(table, path, "kind", "str")
    if kind not in CONSTRAINT_KEYS:
        raise case.error(f"{path}.kind", f"must be one of {list(CONSTRAINT_KEYS)}, got {kind!r}")
    case.unknown_keys(table, path, CONSTRAINT_COMMON | CONSTRAINT_KEYS[kind])
    name = case.get(table, path, "name", "str", f"{kind}{k}")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise case.error(f"{path}.name", f"must be an identifier (letters, digits, _), got {name!r}")
    options: dict = {}
    allowed = CONSTRAINT_KEYS[kind]
    if "faces" in allowed and ("faces" in table or kind == "curvature"):
        faces = case.get(table, path, "faces", "ints")
        for f in faces:
            if not 0 <= f < n_faces:
                raise case.error(f"{path}.faces", f"face {f} out of range (the model has {n_faces} faces, "
                                 f"0 to {n_faces - 1})")
        options["faces"] = faces
    if "stations" in allowed:
        stations = case.get(table, path, "stations", "numbers")
        if not stations:
            raise case.error(f"{path}.stations", "needs at least one station")
        if kind == "volume" and (len(stations) < 2 or not all(np.diff(stations) > 0)):
            raise case.error(f"{path}.stations", f"must be two or more increasing numbers, got {stations}")
        options["stations"] = stations
    if "relative" in allowed and "relative" in table:
        if not isinstance(table["relative"], bool):
            raise case.error(f"{path}.relative", f"expected true or false, got {shown(table['relative'])}")
        options["relative"] = table["relative"]
    for key, default in (("axis", "y"), ("chord", "x"), ("direction", "z"), ("free", None)):
        if key in allowed and key in table:
            options[key] = _direction(case, table, path, key, default)
    if kind == "thickness_3d":
        options["points"] = case.get(table, path, "points", "points")
    if kind == "le_te":
        options["trailing_edges"] = case.get(table, path, "trailing_edges", "ints")
    if kind == "curvature" and "curvature" in table:
        measure = case.get(table, path, "curvature", "str")
        if measure not in CURVATURES:
            raise case.error(f"{path}.curvature", f"must be one of {list(CURVATURES)}, got {measure!r}")
        options["kind"] = measure
    bounds = {key: case.get(table, path, key, "number", None) for key in ("lower", "upper", "equals")}
    if bounds["equals"] is not None and (bounds["lower"] is not None or bounds["upper"] is not None):
        raise case.error(f"{path}.equals", "an equality constraint takes no lower or upper bound")
    if bounds["lower"] is not None and bounds["upper"] is not None and not bounds["lower"] <= bounds["upper"]:
        raise case.error(f"{path}.upper", f"upper {bounds['upper']} < lower {bounds['lower']}")
    return ConstraintSpec(name, kind, options, path=path, **bounds)


def constraint_functions(case, reference) -> dict:
    """``{name: constraint}`` for the case's ``[[constraints]]``, built on ``reference`` (e.g.
    ``Parameterization.reference``): callables of the morphed model, for
    `jaxmorph.design.OutputSet`, `jaxmorph.openmdao.GeometryComponent` or a `Parameterization`
    output.  A constraint the geometry refuses (a station that misses the wing, a line that
    does not pierce it twice) raises a `CaseError` naming its table."""
    from .. import design

    out = {}
    for spec in case.constraints:
        opts = dict(spec.options)
        try:
            if spec.kind == "volume":
                breaks = design.volume_breakpoints(reference)
                stations, axis = opts["stations"], opts.get("axis", "y")

                def fn(model, stations=stations, axis=axis, breaks=breaks):
                    return design.volume(model, stations=stations, axis=axis, breaks=breaks)
            elif spec.kind == "thickness_3d":
                points, direction = opts.pop("points"), opts.pop("direction", "z")
                if isinstance(direction, str):
                    direction = np.eye(3)[AXES.index(direction)]
                fn = design.thickness_3d(reference, points, direction, **opts)
            elif spec.kind == "le_te":
                fn = design.le_te(reference, opts.pop("stations"), **opts)
            elif spec.kind == "le_radius":
                fn = design.le_radius(reference, opts.pop("stations"), **opts)
            else:
                fn = design.curvature(reference, opts.pop("faces"), **opts)
        except ValueError as exc:
            raise case.error(spec.path, str(exc)) from None
        out[spec.name] = fn
    return out
