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

Building the `jaxmorph.Parameterization` of a case and running the
sub-commands is in ``_run.py``; ``_main.py`` only parses the command line
and prints.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..design import FD_STEP
from ._case_constraints import AXES as _AXES
from ._case_constraints import ConstraintSpec, constraint_functions, read_constraint, shown

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["Case", "CaseError", "ConstraintSpec", "constraint_functions", "load_case"]

_REQUIRED = object()
_REPAIRS = ("g0", "g1", "none")
_G0_GAMMAS = ("auto", "mean", "weighted")
_CYLINDRICAL = ("radial", "azimuthal", "axial")
_SECTIONS = {
    "model": {"step", "fixed", "deformable", "repair", "g0_gamma", "g0_lead"},
    "steps": {"kernel", "sigma", "handles", "fixed", "fixed_plane", "degree"},
    "dofs": {"name", "step", "handles", "direction", "scale", "lower", "upper", "axis_point",
             "axis_direction", "measure"},
    "design": {"b"},
    "grid": {"surface", "marker", "cache", "volume", "volume_marker"},
    "outputs": {"dir", "step", "surface_grid", "volume_grid", "report", "gradient"},
    "check": {"tolerance", "step", "g0_tolerance", "dofs", "output"},
    "gradient": {"su2_config", "normal"},
    "constraints": set(),  # per kind: _case_constraints.CONSTRAINT_KEYS
}
_NORMALS = ("density", "integrated")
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
        value = None  # [dotted key, bracket depth, element count] of a value still open
        for number, line in enumerate(text.splitlines(), start=1):
            if line.count('"""') % 2 or line.count("'''") % 2:
                in_string = not in_string
                continue
            if in_string:
                continue
            if value is not None:
                value = self._elements(value, line, number)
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
                value = self._elements([full, 0, 0], line[k.end():], number)

    def _elements(self, value: list, text: str, number: int):
        """Follow an array over a line: the line of each entry that is itself an array
        (``handles[2]``); returns the still open value or None."""
        full, depth, count = value
        text = re.sub(r"\"[^\"]*\"|'[^']*'", '""', text).split("#")[0]
        for ch in text:
            if ch in "[{":
                depth += 1
                if depth == 2:
                    self.where.setdefault(f"{full}[{count}]", number)
                    count += 1
            elif ch in "]}":
                depth -= 1
        return [full, depth, count] if depth > 0 else None

    def line(self, path: str) -> int | None:
        while path:
            if path in self.where:
                return self.where[path]
            cut = max(path.rfind("."), path.rfind("["))
            if cut <= 0:
                return self.where.get(path)
            path = path[:cut]
        return None


# ----------------------------------------------------------------------------- the case


@dataclass
class Case:
    """A loaded and checked case file (see the module docstring for the format).

    Attributes:
        path: the case file; ``folder`` its folder (relative paths start there).
        brep: the reference model read from ``model.step``.
        steps, dofs, dof_names, b: the morph steps (`jaxmorph.MorphStep`), the
            design variables (`jaxmorph.Dof`), their names and the design vector.
        fixed, deformable, repair, g0_gamma, g0_lead: the model settings (face
            numbers, "g0", `jaxmorph.G0Repair`'s ``gamma`` and ``lead`` ...).
        surface, marker, volume, volume_marker, cache: grid files (Paths or None).
        su2_config, normal: how ``gradient`` reads SU2's ``Surface_Sensitivity``
            (the run's ``.cfg``, or "density" / "integrated"; None when unset).
        outputs: output name -> Path (``dir``, ``step``, ``surface_grid``, ...).
        check: the ``[check]`` settings.
        constraints: the ``[[constraints]]`` tables, checked (`ConstraintSpec`);
            `constraint_functions` builds them on a reference model.
    """

    path: Path
    text: str
    data: dict
    brep: object = None
    model_step: Path | None = None
    fixed: tuple[int, ...] = ()
    deformable: tuple[int, ...] = ()
    repair: str = "g0"
    g0_gamma: str = "auto"
    g0_lead: tuple[int, ...] = ()
    steps: list = field(default_factory=list)
    dofs: list = field(default_factory=list)
    dof_names: list = field(default_factory=list)
    b: np.ndarray | None = None
    surface: Path | None = None
    marker: str | None = None
    volume: Path | None = None
    volume_marker: str | None = None
    cache: Path | None = None
    su2_config: Path | None = None
    normal: str | None = None
    outputs: dict = field(default_factory=dict)
    check: dict = field(default_factory=dict)
    constraints: list = field(default_factory=list)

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
            return self.error(full, f"expected {expected}, got {shown(value)}")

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
        return [p for p in (self.path, self.model_step, self.surface, self.volume, self.su2_config)
                if p is not None]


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
    case.g0_gamma = case.get(model, "model", "g0_gamma", "str", "auto").lower()
    if case.g0_gamma not in _G0_GAMMAS:
        raise case.error("model.g0_gamma", f"must be one of {list(_G0_GAMMAS)}, got {model['g0_gamma']!r}")
    case.g0_lead = tuple(_faces(case, model, "g0_lead", n_faces, []))
    if case.g0_lead and case.repair == "none":
        raise case.error("model.g0_lead", 'lead faces need a repair (model.repair is "none")')
    not_deformable = sorted(set(case.g0_lead) - set(case.deformable))
    if not_deformable:
        raise case.error("model.g0_lead", f"faces {not_deformable} are not deformable")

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

    # [gradient]
    gradient = case.get(data, "", "gradient", "table", {})
    case.unknown_keys(gradient, "gradient", _SECTIONS["gradient"])
    case.su2_config = case.file(gradient, "gradient", "su2_config", required=False)
    case.normal = case.get(gradient, "gradient", "normal", "str", None)
    if case.normal is not None and case.normal not in _NORMALS:
        raise case.error("gradient.normal", f"must be one of {list(_NORMALS)}, got {case.normal!r}")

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
        if case.cache.suffix != ".npz" or case.cache in case.inputs():
            raise case.error("grid.cache", f"{case.cache}: the projection cache must be a .npz file "
                             "that is not an input of the case")

    # [[constraints]]
    raw = data.get("constraints", [])
    if not isinstance(raw, list) or not all(isinstance(c, dict) for c in raw):
        raise case.error("constraints", "expected [[constraints]] tables")
    for i, table in enumerate(raw):
        spec = read_constraint(case, table, f"constraints[{i}]", n_faces)
        if any(spec.name == other.name for other in case.constraints):
            raise case.error(f"constraints[{i}].name", f"{spec.name!r} is used twice")
        case.constraints.append(spec)

    # [check]
    check = case.get(data, "", "check", "table", {})
    case.unknown_keys(check, "check", _SECTIONS["check"])
    case.check = {
        "tolerance": case.get(check, "check", "tolerance", "number", 1e-5),
        "step": case.get(check, "check", "step", "number", FD_STEP),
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
    tol = case.get(plane, path, "tolerance", "number", 1e-9) * float(brep.diagonal)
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
