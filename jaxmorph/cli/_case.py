"""TOML case files for the ``jaxmorph`` command: load, validate, build, run.

A case file says which STEP model to morph, which faces move and which stay
(re-trimmed against), the morph steps with their handles, the design
variables, the design vector, the CFD grids and where the outputs go.  The
format is described in ``CASE_FORMAT.md`` next to this module; in short::

    [model]
    step = "wing_body.step"          # relative to the case file
    fixed = [0]                      # faces that keep their surface (re-trimmed against)
    deformable = "all"               # or face numbers; "all" = every face not fixed
    repair = "g0"                    # "g0", "g1" or "none"

    [[steps]]                        # one table per morph step, applied in order
    kernel = "wendland_c2"
    sigma = 3.2
    handles = [[0.75, 3.0, 0.11]]
    fixed = [[0.0, 0.5, 0.0]]        # optional: points that never move
    fixed_plane = { point = [0, 0, 0], normal = [0, 1, 0] }  # optional rule

    [[dofs]]                         # one table per design variable
    name = "tip_z"
    step = 0                         # 0-based, like steps[0]
    handles = [0]
    direction = "z"                  # "x" "y" "z", [vx, vy, vz], "radial" "azimuthal" "axial"
    scale = 0.1
    lower = -1.0
    upper = 1.0

    [design]
    b = [1.0]                        # default: zeros

    [grid]
    surface = "surface.vtu"          # any format read_surface_grid reads
    marker = "WALL"                  # optional
    cache = "surface_projection.npz" # default: in the output folder

    [outputs]
    dir = "out"                      # relative to the case file
    step = "morphed.step"

    [check]
    tolerance = 1e-5

Every problem is a `CaseError` (a ValueError) whose message starts with
``FILE:LINE: KEY:`` -- the case file, the line of the offending key (of
its table for a missing key) and the dotted key, e.g. ``steps[1].sigma``.
Array-of-table indices (``steps[1]``, ``dofs[0]``) count from 0.

The sub-commands are functions here (`run_morph`, `run_project`,
`run_gradient`, `run_check`); ``jaxmorph/cli/_main.py`` only parses the
command line and prints.
"""

from __future__ import annotations

import contextlib
import csv
import io as _stdio
import json
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["Case", "CaseError", "load_case", "run_check", "run_gradient", "run_morph", "run_project"]

_REQUIRED = object()
_REPAIRS = ("g0", "g1", "none")
_AXES = ("x", "y", "z")
_CYLINDRICAL = ("radial", "azimuthal", "axial")
_SECTIONS = {
    "model": {"step", "fixed", "deformable", "repair"},
    "steps": {"kernel", "sigma", "handles", "fixed", "fixed_plane", "degree"},
    "dofs": {"name", "step", "handles", "direction", "scale", "lower", "upper", "axis_point",
             "axis_direction", "measure"},
    "design": {"b"},
    "grid": {"surface", "marker", "cache", "volume", "volume_marker"},
    "outputs": {"dir", "step", "surface_grid", "volume_grid", "report", "gradient"},
    "check": {"tolerance", "step", "g0_tolerance", "dofs", "output"},
}
_OUTPUT_DEFAULTS = {"step": "morphed.step", "surface_grid": "surface.vtu", "volume_grid": "volume.vtu",
                    "report": "report.json", "gradient": "gradient.csv"}


class CaseError(ValueError):
    """A problem in a case file: the message names the file, the line and the dotted key."""


# ----------------------------------------------------------------------------- line locator

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_BARE = r"(?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*')"
_KEY = re.compile(rf"^\s*({_BARE}(?:\s*\.\s*{_BARE})*)\s*=")


def _key_parts(text: str) -> list[str]:
    return [p.strip().strip("\"'") for p in re.split(r"\.(?=(?:[^\"']*[\"'][^\"']*[\"'])*[^\"']*$)", text)]


class _Lines:
    """Line numbers (1-based) of the tables and keys of a TOML text, by dotted path.

    A small scanner over the text (``tomllib`` gives no positions): it follows
    ``[table]`` and ``[[array]]`` headers (counting the array's entries) and
    ``key = value`` lines at the start of a line.  Lines inside multi-line
    strings or arrays are skipped by the simple rule that they do not look
    like ``key =`` -- good enough to point at a key; a path it does not know
    gets the line of its nearest known parent.
    """

    def __init__(self, text: str):
        self.where: dict[str, int] = {}
        counts: dict[str, int] = {}
        prefix = ""
        in_string = False
        depth = 0  # open brackets of a multi-line value
        for number, line in enumerate(text.splitlines(), start=1):
            if line.count('"""') % 2 or line.count("'''") % 2:
                in_string = not in_string
                continue
            if in_string:
                continue
            if depth > 0:
                depth += _bracket_balance(line)
                continue
            m = _HEADER.match(line)
            if m and "=" not in line.split("#")[0]:
                name = ".".join(_key_parts(m.group(2)))
                if m.group(1) == "[[":
                    index = counts.get(name, 0)
                    counts[name] = index + 1
                    prefix = f"{name}[{index}]"
                else:
                    prefix = name
                self.where.setdefault(prefix, number)
                continue
            k = _KEY.match(line)
            if k:
                path = ".".join(_key_parts(k.group(1)))
                full = f"{prefix}.{path}" if prefix else path
                self.where.setdefault(full, number)
                depth = max(0, _bracket_balance(line[k.end():]))

    def line(self, path: str) -> int | None:
        while path:
            if path in self.where:
                return self.where[path]
            cut = max(path.rfind("."), path.rfind("["))
            if cut <= 0:
                return self.where.get(path)
            path = path[:cut]
        return None


def _bracket_balance(text: str) -> int:
    text = re.sub(r"\"[^\"]*\"|'[^']*'", "", text).split("#")[0]
    return text.count("[") + text.count("{") - text.count("]") - text.count("}")


# ----------------------------------------------------------------------------- the case


@dataclass
class Case:
    """A loaded and checked case file (see the module docstring for the format).

    Attributes:
        path: the case file; ``folder`` its folder (relative paths start there).
        brep: the reference model read from ``model.step``.
        steps, dofs, dof_names, b: the morph steps (`jaxmorph.MorphStep`), the
            design variables (`jaxmorph.Dof`), their names and the design vector.
        fixed, deformable, repair: the model settings (face numbers, "g0" ...).
        surface, marker, volume, volume_marker, cache: grid files (Paths or None).
        outputs: output name -> Path (``dir``, ``step``, ``surface_grid``, ...).
        check: the ``[check]`` settings.
    """

    path: Path
    text: str
    data: dict
    brep: object = None
    model_step: Path | None = None
    fixed: tuple[int, ...] = ()
    deformable: tuple[int, ...] = ()
    repair: str = "g0"
    steps: list = field(default_factory=list)
    dofs: list = field(default_factory=list)
    dof_names: list = field(default_factory=list)
    b: np.ndarray | None = None
    surface: Path | None = None
    marker: str | None = None
    volume: Path | None = None
    volume_marker: str | None = None
    cache: Path | None = None
    outputs: dict = field(default_factory=dict)
    check: dict = field(default_factory=dict)

    @property
    def folder(self) -> Path:
        return self.path.parent

    def error(self, key: str, message: str) -> CaseError:
        line = self._lines.line(key)
        where = f"{self.path}:{line}" if line else f"{self.path}"
        return CaseError(f"{where}: {key}: {message}")

    @property
    def _lines(self) -> _Lines:
        lines = self.__dict__.get("_line_index")
        if lines is None:
            lines = self.__dict__["_line_index"] = _Lines(self.text)
        return lines

    # -- typed getters ------------------------------------------------------------------

    def get(self, table: dict, path: str, key: str, kind: str, default=_REQUIRED):
        full = f"{path}.{key}" if path else key
        if key not in table:
            if default is _REQUIRED:
                raise self.error(full, f"missing (required in [{path}])" if path else "missing")
            return default
        return self.convert(table[key], full, kind)

    def convert(self, value, full: str, kind: str):
        def bad(expected):
            return self.error(full, f"expected {expected}, got {_shown(value)}")

        if kind == "str":
            if not isinstance(value, str):
                raise bad("a string")
            return value
        if kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise bad("an integer")
            return value
        if kind == "number":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise bad("a finite number")
            return float(value)
        if kind == "ints":
            if isinstance(value, int) and not isinstance(value, bool):
                return [value]
            if not isinstance(value, list) or not value:
                raise bad("an integer or a non-empty list of integers")
            return [self.convert(v, f"{full}[{i}]", "int") for i, v in enumerate(value)]
        if kind == "numbers":
            if not isinstance(value, list):
                raise bad("a list of numbers")
            return [self.convert(v, f"{full}[{i}]", "number") for i, v in enumerate(value)]
        if kind == "vector":
            if not isinstance(value, list) or len(value) != 3:
                raise bad("a list of 3 numbers [x, y, z]")
            return [self.convert(v, f"{full}[{i}]", "number") for i, v in enumerate(value)]
        if kind == "points":
            if not isinstance(value, list) or not value:
                raise bad("a non-empty list of points [[x, y, z], ...]")
            return np.array([self.convert(v, f"{full}[{i}]", "vector") for i, v in enumerate(value)])
        if kind == "table":
            if not isinstance(value, dict):
                raise bad("a table")
            return value
        raise AssertionError(kind)  # pragma: no cover

    def file(self, table: dict, path: str, key: str, required: bool = True) -> Path | None:
        name = self.get(table, path, key, "str", _REQUIRED if required else None)
        if name is None:
            return None
        p = (self.folder / name).resolve()
        if not p.is_file():
            raise self.error(f"{path}.{key}", f"no such file: {p}")
        return p

    def unknown_keys(self, table: dict, path: str, allowed: set) -> None:
        for key in table:
            if key not in allowed:
                raise self.error(f"{path}.{key}" if path else key,
                                 f"unknown key (known here: {', '.join(sorted(allowed))})")

    def output(self, name: str) -> Path:
        return self.outputs[name]

    def inputs(self) -> list[Path]:
        return [p for p in (self.path, self.model_step, self.surface, self.volume) if p is not None]


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def load_case(path, *, out_dir=None) -> Case:
    """Read and check a case file; reads its STEP model.  ``out_dir`` replaces ``[outputs] dir``.

    Raises `CaseError` (a ValueError naming file, line and key) for any
    problem, FileNotFoundError for a missing case file.
    """
    import jaxmorph as jm

    from .. import io

    path = Path(path).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such case file")
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column \d+\)", str(exc))
        where = f"{path}:{m.group(1)}" if m else f"{path}"
        raise CaseError(f"{where}: not valid TOML: {exc}") from None
    case = Case(path=path, text=text, data=data)
    for key in data:
        if key not in _SECTIONS:
            raise case.error(key, f"unknown section (known: {', '.join(sorted(_SECTIONS))})")

    # [model]
    model = case.get(data, "", "model", "table")
    case.unknown_keys(model, "model", _SECTIONS["model"])
    case.model_step = case.file(model, "model", "step")
    try:
        case.brep = io.read_step(case.model_step)
    except ValueError as exc:
        raise case.error("model.step", str(exc)) from None
    n_faces = len(case.brep.faces)
    case.fixed = tuple(_faces(case, model, "fixed", n_faces, []))
    raw = model.get("deformable", "all")
    if raw == "all":
        deformable = [f for f in range(n_faces) if f not in case.fixed]
    elif isinstance(raw, str):
        raise case.error("model.deformable", f"expected \"all\" or a list of face numbers, got {raw!r}")
    else:
        deformable = _faces(case, model, "deformable", n_faces, None)
        both = sorted(set(deformable) & set(case.fixed))
        if both:
            raise case.error("model.deformable", f"faces {both} are also in model.fixed")
    if not deformable:
        raise case.error("model.deformable", "no deformable face")
    case.deformable = tuple(sorted(set(deformable)))
    case.repair = case.get(model, "model", "repair", "str", "g0").lower()
    if case.repair not in _REPAIRS:
        raise case.error("model.repair", f"must be one of {list(_REPAIRS)}, got {model['repair']!r}")

    # [[steps]]
    steps = data.get("steps")
    if not isinstance(steps, list) or not steps or not all(isinstance(s, dict) for s in steps):
        raise case.error("steps", "expected one or more [[steps]] tables" if steps is not None
                         else "missing: a case needs one or more [[steps]] tables")
    for i, step in enumerate(steps):
        case.steps.append(_step(case, step, f"steps[{i}]", jm))

    # [[dofs]]
    dofs = data.get("dofs")
    if not isinstance(dofs, list) or not dofs or not all(isinstance(d, dict) for d in dofs):
        raise case.error("dofs", "expected one or more [[dofs]] tables" if dofs is not None
                         else "missing: a case needs one or more [[dofs]] tables")
    for k, dof in enumerate(dofs):
        name, d = _dof(case, dof, f"dofs[{k}]", jm)
        if name in case.dof_names:
            raise case.error(f"dofs[{k}].name", f"{name!r} is used twice")
        case.dof_names.append(name)
        case.dofs.append(d)
    try:
        jm.DesignSpace(case.steps, case.dofs)
    except ValueError as exc:  # e.g. a handle on the axis of a cylindrical direction
        m = re.match(r"dofs\[(\d+)\]", str(exc))
        raise case.error(m.group(0) if m else "dofs", str(exc)) from None

    # [design]
    design = case.get(data, "", "design", "table", {})
    case.unknown_keys(design, "design", _SECTIONS["design"])
    b = case.get(design, "design", "b", "numbers", None)
    if b is None:
        b = [0.0] * len(case.dofs)
    if len(b) != len(case.dofs):
        raise case.error("design.b", f"has {len(b)} values for {len(case.dofs)} design variables")
    case.b = np.asarray(b, dtype=np.float64)
    for k, d in enumerate(case.dofs):
        if (d.lower is not None and case.b[k] < d.lower) or (d.upper is not None and case.b[k] > d.upper):
            raise case.error("design.b", f"b[{k}] = {case.b[k]} ({case.dof_names[k]}) is outside "
                             f"[{d.lower}, {d.upper}]")

    # [grid]
    grid = case.get(data, "", "grid", "table", None)
    if grid is not None:
        case.unknown_keys(grid, "grid", _SECTIONS["grid"])
        case.volume = case.file(grid, "grid", "volume", required=False)
        case.surface = case.file(grid, "grid", "surface", required=case.volume is None)
        case.marker = case.get(grid, "grid", "marker", "str", None)
        case.volume_marker = case.get(grid, "grid", "volume_marker", "str", None)
        if case.volume is not None and case.surface is None and case.volume_marker is None:
            raise case.error("grid.volume_marker", "missing: the wall marker of the volume grid "
                             "(its nodes are the surface grid) is required without grid.surface")

    # [outputs]
    outputs = case.get(data, "", "outputs", "table", {})
    case.unknown_keys(outputs, "outputs", _SECTIONS["outputs"])
    folder = Path(out_dir).resolve() if out_dir is not None else (
        case.folder / case.get(outputs, "outputs", "dir", "str", f"{path.stem}-out")).resolve()
    case.outputs["dir"] = folder
    for key, default in _OUTPUT_DEFAULTS.items():
        name = case.get(outputs, "outputs", key, "str", default)
        target = (folder / name).resolve()
        if any(target == p for p in case.inputs()):
            raise case.error(f"outputs.{key}", f"{target} is an input of this case; outputs never "
                             "overwrite inputs")
        case.outputs[key] = target
    if grid is not None:
        cache = case.get(grid, "grid", "cache", "str", None)
        case.cache = (case.folder / cache).resolve() if cache else folder / "surface_projection.npz"

    # [check]
    check = case.get(data, "", "check", "table", {})
    case.unknown_keys(check, "check", _SECTIONS["check"])
    case.check = {
        "tolerance": case.get(check, "check", "tolerance", "number", 1e-5),
        "step": case.get(check, "check", "step", "number", 1e-6),
        "g0_tolerance": case.get(check, "check", "g0_tolerance", "number", 1e-7),
        "dofs": case.get(check, "check", "dofs", "ints", None),
        "output": case.get(check, "check", "output", "str",
                           "surface_nodes" if grid is not None else "control_points"),
    }
    for key in ("tolerance", "step", "g0_tolerance"):
        if not case.check[key] > 0:
            raise case.error(f"check.{key}", f"must be positive, got {case.check[key]}")
    if case.check["output"] not in ("surface_nodes", "control_points", "volume_nodes"):
        raise case.error("check.output", "must be 'surface_nodes', 'control_points' or 'volume_nodes', "
                         f"got {case.check['output']!r}")
    return case


def _faces(case: Case, table: dict, key: str, n_faces: int, default):
    if key not in table and default is not None:
        return default
    raw = table.get(key)
    if isinstance(raw, list) and not raw:
        return []
    faces = case.get(table, "model", key, "ints")
    for i, f in enumerate(faces):
        if not 0 <= f < n_faces:
            raise case.error(f"model.{key}[{i}]" if isinstance(raw, list) else f"model.{key}",
                             f"face {f} out of range (the model has {n_faces} faces, 0 to {n_faces - 1})")
    if len(set(faces)) != len(faces):
        raise case.error(f"model.{key}", f"a face is listed twice in {faces}")
    return faces


def _step(case: Case, step: dict, path: str, jm):
    case.unknown_keys(step, path, _SECTIONS["steps"])
    kernel = case.get(step, path, "kernel", "str")
    sigma = case.get(step, path, "sigma", "number")
    handles = case.get(step, path, "handles", "points")
    fixed = case.get(step, path, "fixed", "points", None)
    plane = case.get(step, path, "fixed_plane", "table", None)
    degree = case.get(step, path, "degree", "int", None)
    parts = [] if fixed is None else [fixed]
    if plane is not None:
        parts.append(_plane_points(case, plane, f"{path}.fixed_plane"))
    fixed_points = np.concatenate(parts) if parts else None
    try:
        return jm.MorphStep(handles, kernel, sigma=sigma, fixed=fixed_points, degree=degree)
    except ValueError as exc:
        message = str(exc)
        key = ("kernel" if message.startswith("kernel") else "sigma" if message.startswith("sigma")
               else "degree" if message.startswith("degree") else "handles")
        raise case.error(f"{path}.{key}", message) from None


def _plane_points(case: Case, plane: dict, path: str) -> np.ndarray:
    """Control points of the deformable faces (and of their edges) on a plane of the reference."""
    case.unknown_keys(plane, path, {"point", "normal", "tolerance"})
    point = np.asarray(case.get(plane, path, "point", "vector"))
    normal = np.asarray(case.get(plane, path, "normal", "vector"))
    if not np.linalg.norm(normal) > 0:
        raise case.error(f"{path}.normal", "must be a non-zero vector")
    normal = normal / np.linalg.norm(normal)
    brep = case.brep
    tol = case.get(plane, path, "tolerance", "number", 1e-9) * float(brep.diagonal())
    pts = [np.asarray(brep.faces[f].surface.control_points).reshape(-1, 3) for f in case.deformable]
    edges = {co.edge for f in case.deformable for lp in brep.faces[f].loops for co in lp.coedges}
    pts += [np.asarray(brep.edges[e].curve.control_points) for e in sorted(edges)
            if brep.edges[e].curve is not None]
    pts = np.concatenate(pts)
    on = np.unique(pts[np.abs((pts - point) @ normal) <= tol], axis=0)
    if on.shape[0] == 0:
        raise case.error(path, "no control point of the deformable faces lies on this plane")
    return on


def _dof(case: Case, dof: dict, path: str, jm):
    case.unknown_keys(dof, path, _SECTIONS["dofs"])
    k = int(path[path.index("[") + 1:-1])
    name = case.get(dof, path, "name", "str", f"dof{k}")
    step = case.get(dof, path, "step", "int")
    if not 0 <= step < len(case.steps):
        raise case.error(f"{path}.step", f"step {step} out of range ({len(case.steps)} steps, 0 to "
                         f"{len(case.steps) - 1})")
    handles = case.get(dof, path, "handles", "ints")
    n = case.steps[step].n_handles
    for h in handles:
        if not 0 <= h < n:
            raise case.error(f"{path}.handles", f"handle {h} out of range (steps[{step}] has {n} handles)")
    raw = dof.get("direction", "z")
    if isinstance(raw, str):
        if raw in _CYLINDRICAL:
            cyl = {"component": raw}
            if "axis_point" in dof:
                cyl["axis_point"] = tuple(case.get(dof, path, "axis_point", "vector"))
            if "axis_direction" in dof:
                cyl["axis_direction"] = tuple(case.get(dof, path, "axis_direction", "vector"))
            if "measure" in dof:
                cyl["measure"] = case.get(dof, path, "measure", "str")
            try:
                direction = jm.Cylindrical(**cyl)
            except ValueError as exc:
                raise case.error(path, str(exc)) from None
        elif raw in _AXES:
            direction = raw
        else:
            raise case.error(f"{path}.direction", f"must be one of {list(_AXES + _CYLINDRICAL)} or "
                             f"[vx, vy, vz], got {raw!r}")
    else:
        direction = case.convert(raw, f"{path}.direction", "vector")
        if not np.linalg.norm(direction) > 0:
            raise case.error(f"{path}.direction", "must be a non-zero vector")
    for key in ("axis_point", "axis_direction", "measure"):
        if key in dof and not (isinstance(raw, str) and raw in _CYLINDRICAL):
            raise case.error(f"{path}.{key}", "only for the cylindrical directions "
                             "'radial', 'azimuthal' and 'axial'")
    scale = case.get(dof, path, "scale", "number", 1.0)
    lower = case.get(dof, path, "lower", "number", None)
    upper = case.get(dof, path, "upper", "number", None)
    if lower is not None and upper is not None and not lower <= upper:
        raise case.error(f"{path}.upper", f"upper {upper} < lower {lower}")
    return name, jm.Dof(step, handles, direction, scale=scale, lower=lower, upper=upper)


# ----------------------------------------------------------------------------- building


@dataclass
class Grids:
    """The case's grids as read: surface nodes and cells, and the volume mesh (or None)."""

    nodes: np.ndarray
    cells: dict
    node_ids: np.ndarray | None  # node numbers in the file the surface grid came from
    mesh: object  # the jaxmorph.io.Mesh the sensitivities are matched on
    marker: str
    volume: object = None  # jaxmorph.io.Mesh
    wall: np.ndarray | None = None  # wall node indices into the volume mesh


def read_grids(case: Case) -> Grids | None:
    """Read the surface grid (and the volume grid) of a case."""
    from .. import io

    if case.surface is None and case.volume is None:
        return None
    volume = wall = None
    if case.volume is not None:
        try:
            volume = io.read_mesh(case.volume)
        except ValueError as exc:
            raise case.error("grid.volume", str(exc)) from None
        marker = case.volume_marker or case.marker
        if marker is None or marker not in volume.markers:
            raise case.error("grid.volume_marker", f"the wall marker must be one of "
                             f"{sorted(volume.markers)}, got {marker!r}")
        wall = volume.marker_nodes(marker)
    if case.surface is not None:
        try:
            g = io.read_surface_grid(case.surface, marker=case.marker)
        except ValueError as exc:
            raise case.error("grid.marker" if case.marker else "grid.surface", str(exc)) from None
        nodes, cells, ids = g.points, g.cells, g.node_ids
        if case.surface.suffix.lower() in (".su2", ".vtu", ".msh") and case.marker is not None:
            mesh, marker = io.read_mesh(case.surface), case.marker
        else:
            mesh, marker = io.Mesh(nodes, {}, {"wall": {t: c for t, c in cells.items()
                                                        if t in ("triangle", "quad")}}), "wall"
            ids = None
    else:  # the volume grid's wall nodes
        nodes = volume.points[wall]
        cells = {}
        renumber = np.full(volume.points.shape[0], -1)
        renumber[wall] = np.arange(wall.size)
        for t, c in volume.markers[marker].items():
            cells[t] = renumber[c]
        mesh, ids = volume, wall
    if volume is not None and nodes.shape[0] != wall.size:
        raise case.error("grid.volume_marker", f"the volume grid's wall has {wall.size} nodes, the "
                         f"surface grid {nodes.shape[0]}: they must be the same nodes")
    if volume is not None and case.surface is not None and not np.allclose(
            nodes, volume.points[wall], rtol=0, atol=1e-9 * float(case.brep.diagonal())):
        raise case.error("grid.surface", "the surface grid's nodes are not the volume grid's wall nodes "
                         "in the same order")
    return Grids(nodes, cells, ids, mesh, marker, volume, wall)


def _file_state(path: Path | None):
    if path is None or not path.is_file():
        return None
    st = path.stat()
    return (str(path), st.st_mtime_ns, st.st_size)


def _build_key(case: Case, cache: bool) -> str:
    """What a case's `Parameterization` depends on: its model, steps, DoFs and grid settings and
    the state (name, time, size) of the files they name, the projection cache included."""
    parts = {k: case.data.get(k) for k in ("model", "steps", "dofs", "grid")}
    files = [_file_state(p) for p in (case.model_step, case.surface, case.volume)]
    return json.dumps([str(case.folder), parts, files, cache and _file_state(case.cache)],
                      sort_keys=True, default=str)


#: Parameterizations built in this process, by `_build_key` (at most a few): commands run one
#: after the other in one process (tests, a notebook calling `main`) share the set-up and the
#: compiled functions.  A changed input or cache file changes the key.
_BUILT: dict[str, object] = {}


def build(case: Case, grids: Grids | None = None, *, cache: bool = True):
    """The `jaxmorph.Parameterization` of a case (its surface grid projected or read from the cache).

    Reused within a process while the case's model, steps, DoFs, grid settings and files (the
    cache included) are unchanged.
    """
    key = _build_key(case, cache)
    if key in _BUILT:
        return _BUILT[key]
    param = _build(case, grids, cache)
    while len(_BUILT) >= 4:
        _BUILT.pop(next(iter(_BUILT)))
    _BUILT[_build_key(case, cache)] = param  # the key after a projection wrote the cache
    return param


def _build(case: Case, grids: Grids | None, cache: bool):
    import jaxmorph as jm

    if grids is None:
        grids = read_grids(case)
    space = jm.DesignSpace(case.steps, case.dofs)
    kwargs = {}
    if grids is not None:
        kwargs["surface_grid"] = grids.nodes
        if cache and case.cache is not None:
            case.cache.parent.mkdir(parents=True, exist_ok=True)
            kwargs["grid_options"] = {"cache": case.cache}
        if grids.volume is not None:
            kwargs["volume"] = jm.VolumeDeformer(grids.volume.points, grids.wall)
    try:
        return jm.Parameterization(case.brep, space, deformable=list(case.deformable),
                                   repair=None if case.repair == "none" else case.repair,
                                   retrim=list(case.fixed) or None, **kwargs)
    except ValueError as exc:
        if "stale" in str(exc):
            raise ValueError(f"{exc} To project again and replace it: `jaxmorph project {case.path} "
                             "--force`.") from None
        raise


# ----------------------------------------------------------------------------- progress


class Stages:
    """A rich progress bar over named stages, with the time of each (``timings``)."""

    def __init__(self, title: str, total: int, enabled: bool = True):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                 TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
                                 disable=not enabled, transient=True)
        self.title = title
        self.total = total
        self.timings: dict[str, float] = {}

    def __enter__(self):
        self.progress.__enter__()
        self.task = self.progress.add_task(self.title, total=self.total)
        return self

    def __exit__(self, *exc):
        return self.progress.__exit__(*exc)

    @contextlib.contextmanager
    def __call__(self, key: str, description: str):
        self.progress.update(self.task, description=f"{self.title}: {description}")
        t = time.perf_counter()
        try:
            yield
        finally:
            self.timings[key] = round(time.perf_counter() - t, 3)
            self.progress.advance(self.task)


# ----------------------------------------------------------------------------- sub-commands


def _finite(x):
    return float(x) if np.isfinite(x) else None


def _continuity(report) -> dict:
    return {"max_g0": report.max_g0, "max_g0_relative": report.max_g0_relative,
            "max_g1_degrees": _finite(report.max_g1_degrees),
            "g0_per_edge": {str(e.edge): e.g0 for e in report.edges}}


def _write_text(path: Path, text: str) -> Path:
    from .. import io

    path.parent.mkdir(parents=True, exist_ok=True)
    with io.atomic_output(path, suffix=path.suffix or ".tmp") as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return path


def _check_output_dir(case: Case) -> Path:
    folder = case.outputs["dir"]
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{folder}: exists and is not a folder (outputs.dir)")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def write_grids(case: Case, grids: Grids, param, b, nodes=None) -> dict:
    """Write the morphed surface grid (and volume grid); returns the paths written."""
    from .. import io

    written = {}
    if nodes is None:
        nodes = param.surface_nodes(b)
    nodes = np.asarray(nodes)
    moved = np.linalg.norm(nodes - grids.nodes, axis=1)
    target = case.outputs["surface_grid"]
    cells = {t: c for t, c in grids.cells.items() if t in ("triangle", "quad", "line")}
    io.write_mesh(io.Mesh(nodes, cells), target)
    written["surface_grid"] = str(target)
    if grids.volume is not None:
        volume = np.asarray(param.volume_nodes(b))
        io.write_mesh(grids.volume.with_points(volume), case.outputs["volume_grid"])
        written["volume_grid"] = str(case.outputs["volume_grid"])
    written["max_node_displacement"] = float(moved.max())
    return written


def run_morph(case: Case, *, progress: bool = True, extra=None) -> dict:
    """``jaxmorph morph``: morphed STEP (checked), updated grids, report.json; returns the report.

    ``extra(case, param, grids, results, models)`` is called before the
    report is written (the demo draws its picture there; ``models`` holds
    the reference, the morphed model before repair, the repaired one, the
    surface nodes and the continuity reports) and may add entries to ``results``.
    """
    import jaxmorph as jm

    from .. import io

    _check_output_dir(case)
    b = case.b
    with Stages("jaxmorph morph", 7 + (extra is not None), progress) as stage:
        with stage("grids_read_s", "reading the grids"):
            grids = read_grids(case)
        cached = grids is not None and case.cache is not None and case.cache.is_file()
        with stage("setup_s", "setting up re-trimming, G0 repair and the grid projection"):
            param = build(case, grids)
        with stage("morph_s", "morphing, repairing and re-trimming (compiles once)"):
            morphed = param.brep(b)
            nodes = param.surface_nodes(b) if grids is not None else None
        with stage("step_s", "writing and checking the morphed STEP"):
            io.write_step(morphed, case.outputs["step"])
            check = io.check_step(case.outputs["step"])
            reference_check = io.check_step(case.model_step)
        with stage("grid_write_s", "writing the updated grids"):
            written = write_grids(case, grids, param, b, nodes) if grids is not None else {}
        with stage("continuity_s", "measuring continuity"):
            raw = jm.morph_brep(param.reference, param.design.morph, param.design.displacements(b),
                                deformable=param.deformable)
            reports = {"reference": jm.continuity(case.brep), "morphed_before_repair": jm.continuity(raw),
                       "repaired": jm.continuity(morphed)}
        results = {}
        with stage("report_s", "collecting the report"):
            junctions = [j.edge for j in param.retrim.junctions] if param.retrim is not None else []
            per_edge = {k: {e.edge: e.g0 for e in r.edges} for k, r in reports.items()}
            results = {
                "case": str(case.path),
                "model": str(case.model_step),
                "unit": case.brep.unit,
                "parameterization": repr(param),
                "faces": {"deformable": list(param.deformable), "fixed": list(case.fixed)},
                "design": {"names": case.dof_names, "b": b.tolist(),
                           "lower": [d.lower for d in case.dofs], "upper": [d.upper for d in case.dofs]},
                "handle_displacements": [np.asarray(d).tolist() for d in param.design.displacements(b)],
                "step_check": {"valid": check.valid, "free_edges": check.free_edges,
                               "counts": check.counts, "reference_counts": reference_check.counts,
                               "max_edge_tolerance_mm": {"reference": reference_check.max_edge_tolerance,
                                                         "morphed": check.max_edge_tolerance},
                               "volume_mm3": {"reference": reference_check.volume, "morphed": check.volume}},
                "continuity": {k: _continuity(r) for k, r in reports.items()},
                "junction_edges": junctions,
                "junction_g0_gap": {k: {str(e): v[e] for e in junctions if e in v}
                                    for k, v in per_edge.items()},
                "grid": None if grids is None else {
                    "surface": str(case.surface) if case.surface else None,
                    "nodes": int(grids.nodes.shape[0]),
                    "cache": str(case.cache), "cache_reused": bool(cached), **written},
                "outputs": {"step": str(case.outputs["step"]), "report": str(case.outputs["report"])},
            }
        if extra is not None:
            with stage("extra_s", "drawing"):
                extra(case, param, grids, results, {"reference": case.brep, "morphed_before_repair": raw,
                                                    "repaired": morphed, "nodes": nodes,
                                                    "continuity": reports})
    results["timings_s"] = stage.timings
    _write_text(case.outputs["report"], json.dumps(results, indent=2))
    return results


def run_project(case: Case, *, force: bool = False, progress: bool = True) -> dict:
    """``jaxmorph project``: project the surface grid onto the reference, write the ``.npz`` cache.

    A valid cache is kept (``reused``: True); a stale one (another model,
    other nodes or settings) is refused unless ``force``, which projects
    again and replaces it.
    """
    if case.cache is None:
        raise case.error("grid", "missing: `project` needs a [grid] with a surface grid")
    _check_output_dir(case)
    with Stages("jaxmorph project", 2, progress) as stage:
        with stage("grids_read_s", "reading the grids"):
            grids = read_grids(case)
        existed = case.cache.is_file()
        with stage("setup_s", "setting up and projecting"):
            try:
                param = build(case, grids)
            except ValueError as exc:
                if not (force and existed and "stale" in str(exc)):
                    raise
                case.cache.unlink()
                existed = False
                param = build(case, grids)
    grid = param.surface_grid
    return {"cache": str(case.cache), "reused": existed, "nodes": grid.n_nodes,
            "max_residual": float(np.max(grid.residual)), "timings_s": stage.timings}


def read_dfdx(case: Case, grids: Grids, path, marker=None) -> np.ndarray:
    """dF/dx (N, 3) on the case's surface-grid nodes from a sensitivity file.

    ``.npy`` / ``.npz`` and plain text with columns ``x y z`` and the three
    components go through `jaxmorph.read_sensitivity`; files with SU2 column
    names (``PointID``, ``Sensitivity_x``, ``Surface_Sensitivity``, ...) and
    ``.dat`` files through `jaxmorph.read_su2_sensitivity`.
    """
    from .. import io

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such sensitivity file")
    marker = marker or grids.marker
    su2 = False
    if path.suffix.lower() not in (".npy", ".npz"):
        with open(path, encoding="utf-8", errors="replace") as f:
            head = "".join(f.readline() for _ in range(5)).lower()
        su2 = path.suffix.lower() == ".dat" or any(w in head for w in ("pointid", "sensitivity", "point\""))
    reader = io.read_su2_sensitivity if su2 else io.read_sensitivity
    indices, values = reader(path, grids.mesh, marker)
    out = np.zeros_like(grids.nodes)
    if grids.node_ids is None:
        out[indices] = values
        return out
    order = np.argsort(grids.node_ids)
    pos = order[np.searchsorted(grids.node_ids[order], indices)]
    if not np.array_equal(grids.node_ids[pos], indices):
        raise ValueError(f"{path}: sensitivity rows on nodes that are not in the surface grid")
    out[pos] = values
    return out


def run_gradient(case: Case, sensitivity, *, marker=None, out=None, progress: bool = True) -> dict:
    """``jaxmorph gradient``: dF/db = (dx/db)^T dF/dx, written as CSV or JSON with the DoF names."""
    if case.surface is None and case.volume is None:
        raise case.error("grid", "missing: `gradient` needs a [grid] (the nodes of the sensitivities)")
    target = Path(out).resolve() if out is not None else case.outputs["gradient"]
    sensitivity = Path(sensitivity).resolve()
    if target in case.inputs() + [sensitivity]:
        raise ValueError(f"{target}: is an input; outputs never overwrite inputs")
    if target.suffix.lower() not in (".csv", ".json"):
        raise ValueError(f"{target}: the gradient is written as .csv or .json, got {target.suffix!r}")
    with Stages("jaxmorph gradient", 3, progress) as stage:
        with stage("setup_s", "setting up"):
            grids = read_grids(case)
            dFdx = read_dfdx(case, grids, sensitivity, marker)
            param = build(case, grids)
        with stage("gradient_s", "chaining dF/dx to dF/db (jax.vjp; compiles once)"):
            g = np.asarray(param.gradient(case.b, dFdx))
        with stage("write_s", "writing"):
            result = {"case": str(case.path), "sensitivity": str(sensitivity), "names": case.dof_names,
                      "b": case.b.tolist(), "dFdb": g.tolist()}
            if target.suffix.lower() == ".json":
                text = json.dumps(result, indent=2)
            else:
                buf = _stdio.StringIO()
                w = csv.writer(buf, lineterminator="\n")
                w.writerow(["name", "b", "dFdb"])
                for name, bk, gk in zip(case.dof_names, case.b, g):
                    w.writerow([name, repr(float(bk)), repr(float(gk))])
                text = buf.getvalue()
            target.parent.mkdir(parents=True, exist_ok=True)
            _write_text(target, text)
    result["output"] = str(target)
    result["timings_s"] = stage.timings
    return result


def read_gradient(path) -> tuple[list[str], np.ndarray]:
    """Names and dF/db of a file written by `run_gradient` (CSV or JSON)."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        data = json.loads(path.read_text())
        return data["names"], np.asarray(data["dFdb"], dtype=np.float64)
    rows = list(csv.DictReader(path.read_text().splitlines()))
    return [r["name"] for r in rows], np.array([float(r["dFdb"]) for r in rows])


def run_check(case: Case, *, dofs=None, step=None, tolerance=None, g0_tolerance=None,
              progress: bool = True) -> dict:
    """``jaxmorph check``: AD vs finite differences and the continuity of the morphed model.

    Returns a dict with ``ok`` (every relative error at most ``tolerance``
    and the largest G0 gap relative to the model's diagonal at most
    ``check.g0_tolerance``), the table and the continuity summary.
    """
    import jaxmorph as jm

    step = case.check["step"] if step is None else float(step)
    tolerance = case.check["tolerance"] if tolerance is None else float(tolerance)
    g0_tolerance = case.check["g0_tolerance"] if g0_tolerance is None else float(g0_tolerance)
    if dofs is None:
        dofs = case.check["dofs"]
    if dofs is not None:
        for k in dofs:
            if not 0 <= k < len(case.dofs):
                raise ValueError(f"--dofs: {k} out of range ({len(case.dofs)} design variables)")
    output = case.check["output"]
    with Stages("jaxmorph check", 3, progress) as stage:
        with stage("setup_s", "setting up"):
            param = build(case)
        if output != "control_points" and param.surface_grid is None:
            raise case.error("check.output", f"{output!r} needs a [grid]")
        with stage("gradient_check_s", "jacobian (jax.jacfwd) against central differences"):
            table = jm.check_gradient(param, case.b, step=step, dofs=dofs, output=output)
        with stage("continuity_s", "continuity of the morphed model"):
            cont = jm.continuity(param.brep(case.b))
    g0_ok = cont.max_g0_relative <= g0_tolerance
    grad_ok = table.max_relative_error <= tolerance
    lines = [table.table()]
    names = "\n".join(f"  {k:3d}  {n}" for k, n in enumerate(case.dof_names))
    lines.append("design variables:\n" + names)
    lines.append(f"gradient: largest relative error {table.max_relative_error:.3e} "
                 f"(tolerance {tolerance:g}): {'ok' if grad_ok else 'FAILED'}")
    lines.append(cont.summary())
    lines.append(f"continuity: largest G0 gap / diagonal {cont.max_g0_relative:.3e} "
                 f"(tolerance {g0_tolerance:g}): {'ok' if g0_ok else 'FAILED'}")
    return {"ok": bool(g0_ok and grad_ok), "gradient_ok": bool(grad_ok), "continuity_ok": bool(g0_ok),
            "max_relative_error": table.max_relative_error, "rel_error": table.rel_error.tolist(),
            "max_g0_relative": cont.max_g0_relative, "text": "\n".join(lines), "timings_s": stage.timings}
