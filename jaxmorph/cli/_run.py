"""Running a case: its `jaxmorph.Parameterization`, and the sub-commands morph, project, gradient, check.

Each ``run_*`` function takes a `Case` (``_case.load_case``) and returns a
dict that ``_main.py`` prints; files are written atomically, never over an
input of the case.
"""

from __future__ import annotations

import contextlib
import csv
import io as _stdio
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._case import Case

__all__ = ["Grids", "build", "read_dfdx", "read_gradient", "read_grids", "run_check", "run_gradient",
           "run_morph", "run_project"]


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
    if nodes.shape[1] == 2:  # a 2-D mesh's wall: the model is a section extruded through z = 0
        if volume is not None:
            raise case.error("grid.volume", "a 2-D volume grid cannot follow a 3-D model; leave grid.volume "
                             "out (the 2-D wall is taken at z = 0)")
        nodes = np.column_stack([nodes, np.zeros(len(nodes))])
    if volume is not None and nodes.shape[0] != wall.size:
        raise case.error("grid.volume_marker", f"the volume grid's wall has {wall.size} nodes, the "
                         f"surface grid {nodes.shape[0]}: they must be the same nodes")
    if volume is not None and case.surface is not None and not np.allclose(
            nodes, volume.points[wall], rtol=0, atol=1e-9 * float(case.brep.diagonal)):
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
    if case.repair != "none":
        g0 = {"gamma": case.g0_gamma}
        if case.g0_lead:
            g0["lead"] = list(case.g0_lead)
        if g0:
            kwargs["g0_options"] = g0
    try:
        return jm.Parameterization(case.brep, space, deformable=list(case.deformable),
                                   repair=None if case.repair == "none" else case.repair,
                                   retrim=list(case.fixed) or None, **kwargs)
    except jm.StaleCacheError as exc:
        raise jm.StaleCacheError(f"{exc} To project again and replace it: `jaxmorph project {case.path} "
                              "--force`.", exc.path, exc.problems) from None


# ----------------------------------------------------------------------------- progress


_TRACE = "/jax/core/compile/jaxpr_trace_duration"
_LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
_COMPILE = "/jax/core/compile/backend_compile_duration"
_CACHE_HIT = "/jax/compilation_cache/cache_hits"


class JaxClock:
    """Where JAX's time goes, from ``jax.monitoring``: tracing, lowering and XLA compiles by function.

    ``records`` holds ``(stage, kind, function, seconds)`` for every top-level
    trace (``"trace"``), lowering to MLIR (``"lower"``) and XLA compile or
    cache load (``"compile"``); ``hits`` counts persistent-cache hits per
    stage.  Whatever is not one of these is running (and Python) time.
    Listeners are removed by `close`.
    """

    _KINDS = {_TRACE: "trace", _LOWER: "lower", _COMPILE: "compile"}

    def __init__(self):
        import jax

        self.stage = "(before)"
        self.records: list[tuple[str, str, str, float]] = []
        self.hits: dict[str, int] = {}
        self._monitoring = jax.monitoring
        jax.monitoring.register_event_duration_secs_listener(self._on_duration)
        jax.monitoring.register_event_listener(self._on_event)

    def _on_duration(self, event, duration, **kw):
        kind = self._KINDS.get(event)
        if kind is not None:
            self.records.append((self.stage, kind, str(kw.get("fun_name", "?")), float(duration)))

    def _on_event(self, event, **kw):
        if event == _CACHE_HIT:
            self.hits[self.stage] = self.hits.get(self.stage, 0) + 1

    def close(self) -> None:
        for remove, listener in ((self._monitoring.unregister_event_duration_listener, self._on_duration),
                                 (self._monitoring.unregister_event_listener, self._on_event)):
            with contextlib.suppress(Exception):
                remove(listener)

    def by_stage(self, timings: dict[str, float]) -> dict[str, dict]:
        """Per stage: wall, trace / lower / compile seconds and counts, cache hits, and the rest (run)."""
        out = {}
        for stage, wall in timings.items():
            row = {"wall_s": wall, "cache_hits": self.hits.get(stage, 0)}
            spent = 0.0
            for kind in ("trace", "lower", "compile"):
                times = [t for s, k, _, t in self.records if s == stage and k == kind]
                row[f"{kind}_s"], row[f"{kind}_n"] = round(sum(times), 3), len(times)
                spent += sum(times)
            row["run_s"] = round(max(wall - spent, 0.0), 3)
            out[stage] = row
        return out

    def repeated(self, kind: str = "trace") -> list[tuple[str, int, float]]:
        """Functions traced (or compiled) more than once: name, count, seconds, costliest first."""
        seen: dict[str, list[float]] = {}
        for _, k, name, t in self.records:
            if k == kind:
                seen.setdefault(name, []).append(t)
        rows = [(n, len(ts), sum(ts)) for n, ts in seen.items() if len(ts) > 1]
        return sorted(rows, key=lambda r: -r[2])

    def table(self, timings: dict[str, float], top: int = 8) -> str:
        """The printed profile: one line per stage, the totals, then the costliest functions."""
        rows = self.by_stage(timings)
        head = f"{'stage':16s} {'wall':>7s} {'trace':>13s} {'lower':>13s} {'compile/load':>14s} " \
               f"{'hits':>5s} {'run':>7s}"
        lines = ["profile (seconds; (n) = count; run = wall less trace, lower and compile)", head]
        total = {k: 0.0 for k in ("wall_s", "trace_s", "lower_s", "compile_s", "run_s")}
        counts = {k: 0 for k in ("trace_n", "lower_n", "compile_n", "cache_hits")}
        for stage, r in rows.items():
            lines.append(f"{stage:16s} {r['wall_s']:7.2f} {r['trace_s']:7.2f} ({r['trace_n']:3d}) "
                         f"{r['lower_s']:7.2f} ({r['lower_n']:3d}) "
                         f"{r['compile_s']:8.2f} ({r['compile_n']:3d}) "
                         f"{r['cache_hits']:5d} {r['run_s']:7.2f}")
            for k in total:
                total[k] += r[k]
            for k in counts:
                counts[k] += r[k]
        lines.append(f"{'total':16s} {total['wall_s']:7.2f} {total['trace_s']:7.2f} ({counts['trace_n']:3d}) "
                     f"{total['lower_s']:7.2f} ({counts['lower_n']:3d}) {total['compile_s']:8.2f} "
                     f"({counts['compile_n']:3d}) {counts['cache_hits']:5d} {total['run_s']:7.2f}")
        for kind in ("trace", "compile"):
            cost: dict[tuple[str, str], list[float]] = {}
            for stage, k, name, t in self.records:
                if k == kind:
                    cost.setdefault((stage, name), []).append(t)
            worst = sorted(cost.items(), key=lambda kv: -sum(kv[1]))[:top]
            lines.append(f"costliest {kind}s: " + ", ".join(
                f"{name} [{stage}] {sum(ts):.2f} s" + (f" ({len(ts)}x)" if len(ts) > 1 else "")
                for (stage, name), ts in worst))
        twice = self.repeated("trace")[:top]
        if twice:
            lines.append("traced more than once: " + ", ".join(f"{n} {c}x {t:.2f} s" for n, c, t in twice))
        return "\n".join(lines)


class Stages:
    """A rich progress bar over named stages, with the time of each (``timings``).

    ``profile=True`` also records, per stage, JAX's tracing, lowering and
    compile time (`JaxClock`, in ``clock``; ``jaxmorph demo --profile``).
    """

    def __init__(self, title: str, total: int, enabled: bool = True, profile: bool = False):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                 TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
                                 disable=not enabled, transient=True)
        self.title = title
        self.total = total
        self.timings: dict[str, float] = {}
        self.clock = JaxClock() if profile else None

    def __enter__(self):
        self.progress.__enter__()
        self.task = self.progress.add_task(self.title, total=self.total)
        return self

    def __exit__(self, *exc):
        if self.clock is not None:
            self.clock.close()
        return self.progress.__exit__(*exc)

    @contextlib.contextmanager
    def __call__(self, key: str, description: str):
        self.progress.update(self.task, description=f"{self.title}: {description}")
        if self.clock is not None:
            self.clock.stage = key
        t = time.perf_counter()
        try:
            yield
        finally:
            self.timings[key] = round(time.perf_counter() - t, 3)
            if self.clock is not None:
                self.clock.stage = "(between)"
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


def node_normals(nodes: np.ndarray, cells: dict) -> np.ndarray:
    """Unit normals at the nodes of a surface grid: the area-weighted mean of the normals of the
    triangles and quads (split into two triangles) around each node, oriented by the cells'
    winding; (0, 0, 0) at a node in no such cell."""
    nodes = np.asarray(nodes, dtype=np.float64)
    tris = [np.asarray(cells["triangle"])] if "triangle" in cells else []
    if "quad" in cells:
        q = np.asarray(cells["quad"])
        tris += [q[:, [0, 1, 2]], q[:, [0, 2, 3]]]
    out = np.zeros((nodes.shape[0], 3))
    if nodes.shape[1] != 3 or not tris:
        return out
    t = np.concatenate(tris)
    area = np.cross(nodes[t[:, 1]] - nodes[t[:, 0]], nodes[t[:, 2]] - nodes[t[:, 0]])  # 2 x area, normal
    for k in range(3):
        np.add.at(out, t[:, k], area)
    size = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, size, out=np.zeros_like(out), where=size > 0)


def node_fields(grids: Grids, nodes, dfdx=None) -> dict[str, np.ndarray]:
    """The point fields written with the morphed surface grid.

    ``displacement`` (N, 3): morphed minus reference node; ``displacement_magnitude``
    (N,); with a sensitivity ``dfdx`` (N, 3) on the same nodes also ``dFdx`` and
    ``dFdx_normal``, its component along `node_normals` of the morphed grid.
    """
    nodes = np.asarray(nodes, dtype=np.float64)
    d = nodes - grids.nodes
    fields = {"displacement": d, "displacement_magnitude": np.linalg.norm(d, axis=1)}
    if dfdx is not None:
        dfdx = np.asarray(dfdx, dtype=np.float64)
        if dfdx.shape != nodes.shape:
            raise ValueError(f"dfdx must have shape {nodes.shape} (the surface grid's nodes), "
                             f"got {dfdx.shape}")
        fields["dFdx"] = dfdx
        fields["dFdx_normal"] = np.einsum("nd,nd->n", dfdx, node_normals(nodes, grids.cells))
    return fields


def write_grids(case: Case, grids: Grids, param, b, nodes=None, dfdx=None) -> dict:
    """Write the morphed surface grid (and volume grid); returns the paths written.

    The surface grid carries `node_fields` (the displacement, and dF/dx with
    its normal component where ``dfdx`` is given) as point data.
    """
    from .. import io

    written = {}
    if nodes is None:
        nodes = param.surface_nodes(b)
    nodes = np.asarray(nodes)
    moved = np.linalg.norm(nodes - grids.nodes, axis=1)
    target = case.outputs["surface_grid"]
    cells = {t: c for t, c in grids.cells.items() if t in ("triangle", "quad", "line")}
    fields = node_fields(grids, nodes, dfdx) if nodes.shape[1] == 3 else {}
    io.write_mesh(io.Mesh(nodes, cells, point_data=fields), target)
    written["surface_grid"] = str(target)
    if grids.volume is not None:
        volume = np.asarray(param.volume_nodes(b))
        io.write_mesh(grids.volume.with_points(volume), case.outputs["volume_grid"])
        written["volume_grid"] = str(case.outputs["volume_grid"])
    written["max_node_displacement"] = float(moved.max())
    return written


class _Recorded:
    """A `MultiStepMorph` stand-in that keeps the result of its one call (the handles' positions)."""

    def __init__(self, morph):
        self.morph = morph
        self.dimension = morph.dimension
        self.result = None

    def __call__(self, points, displacements):
        self.result = self.morph(points, displacements)
        return self.result


def _unrepaired(param, b):
    """The morphed model before repair, and each step's handles (initial and final positions).

    One `jaxmorph.morph_brep` call; its morph is recorded, so the picture's
    handles come from the same compiled composition (a separate morph of one
    point compiled the composition a second time, and it holds host callbacks,
    so it is never cached).  Compiled as one function, the whole morph took
    longer to compile than its pieces do op by op, and could not be cached
    either; op by op, the small pieces are cached.
    """
    import jaxmorph as jm

    recorded = _Recorded(param.design.morph)
    raw = jm.morph_brep(param.reference, recorded, param.design.displacements(b),
                        deformable=param.deformable)
    if recorded.result is None:  # no deformable block: the handles alone
        recorded(np.zeros((1, 3)), param.design.displacements(b))
    handles = [(np.asarray(h.initial), np.asarray(h.final)) for h in recorded.result.handles]
    return raw, handles


def run_morph(case: Case, *, progress: bool = True, extra=None, profile: bool = False) -> dict:
    """``jaxmorph morph``: morphed STEP (checked), updated grids, report.json; returns the report.

    ``extra(case, param, grids, results, models)`` is called before the
    report is written (the demo draws its picture there; ``models`` holds
    the reference, the morphed model before repair, the repaired one, the
    surface nodes and the continuity reports) and may add entries to ``results``.
    ``profile=True`` adds ``results["profile"]``: per stage, JAX's trace, lower
    and compile time and the rest (`JaxClock.by_stage`), and ``"profile_text"``,
    the printed table (not written to ``report.json``).
    """
    import jaxmorph as jm

    from .. import io

    _check_output_dir(case)
    b = case.b
    with Stages("jaxmorph morph", 7 + (extra is not None), progress, profile) as stage:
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
            raw, handles = _unrepaired(param, b)
            size = float(case.brep.diagonal)  # every relative gap refers to the reference's size
            reports = {"reference": jm.continuity(case.brep),
                       "morphed_before_repair": jm.continuity(raw, diagonal=size),
                       "repaired": jm.continuity(morphed, diagonal=size)}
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
                                                    "continuity": reports, "handles": handles})
    results["timings_s"] = stage.timings
    _write_text(case.outputs["report"], json.dumps(results, indent=2))
    if stage.clock is not None:
        results["profile"] = stage.clock.by_stage(stage.timings)
        results["profile_text"] = stage.clock.table(stage.timings)
    return results


def run_project(case: Case, *, force: bool = False, progress: bool = True) -> dict:
    """``jaxmorph project``: project the surface grid onto the reference, write the ``.npz`` cache.

    A valid cache is kept (``reused``: True); a stale one (another model,
    other nodes or settings) is refused unless ``force``, which projects
    again and replaces it.
    """
    import jaxmorph as jm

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
            except jm.StaleCacheError:
                if not (force and existed):
                    raise
                case.cache.unlink()
                existed = False
                param = build(case, grids)
    grid = param.surface_grid
    return {"cache": str(case.cache), "reused": existed, "nodes": grid.n_nodes,
            "max_residual": float(np.max(grid.residual)), "timings_s": stage.timings}


def read_dfdx(case: Case, grids: Grids, path, marker=None, *, su2_config=None, normal=None,
              report: dict | None = None) -> np.ndarray:
    """dF/dx (N, 3) on the case's surface-grid nodes from a sensitivity file.

    ``.npy`` / ``.npz`` and plain text with columns ``x y z`` and the three
    components go through `jaxmorph.read_sensitivity`; files with SU2 column
    names (``PointID``, ``Sensitivity_x``, ``Surface_Sensitivity``, ...) and
    ``.dat`` files through `jaxmorph.read_su2_sensitivity`, with ``su2_config``
    / ``normal`` (default: the case's ``[gradient]`` keys) deciding how a
    normal sensitivity is stored; ``report`` (a dict) gets the decision under
    ``"convention"``.  A 2-D mesh's dF/dx gets a zero z component.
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
    su2_config = su2_config if su2_config is not None else case.su2_config
    normal = normal if normal is not None else case.normal
    if su2:
        indices, values, decision = io.read_su2_sensitivity(path, grids.mesh, marker, config=su2_config,
                                                            normal=normal, return_convention=True)
        if report is not None and decision is not None:
            report["convention"] = {"normal": decision.normal, "writer": decision.writer,
                                    "reason": decision.reason}
    else:
        indices, values = io.read_sensitivity(path, grids.mesh, marker)
    if values.shape[1] < grids.nodes.shape[1]:  # a 2-D mesh: the model's section plane is z = 0
        values = np.column_stack([values, np.zeros(len(values))])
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


def run_gradient(case: Case, sensitivity, *, marker=None, out=None, progress: bool = True,
                 su2_config=None, normal=None) -> dict:
    """``jaxmorph gradient``: dF/db = (dx/db)^T dF/dx, written as CSV or JSON with the DoF names.

    ``su2_config`` / ``normal`` (``--su2-config`` / ``--normal``) override the
    case's ``[gradient]`` keys for how SU2's ``Surface_Sensitivity`` is stored.
    """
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
            decided: dict = {}
            dFdx = read_dfdx(case, grids, sensitivity, marker, su2_config=su2_config, normal=normal,
                             report=decided)
            param = build(case, grids)
        with stage("gradient_s", "chaining dF/dx to dF/db (jax.vjp; compiles once)"):
            g = np.asarray(param.gradient(case.b, dFdx))
        with stage("write_s", "writing"):
            result = {"case": str(case.path), "sensitivity": str(sensitivity), "names": case.dof_names,
                      "b": case.b.tolist(), "dFdb": g.tolist(), **decided}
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
            cont = jm.continuity(param.brep(case.b), diagonal=float(case.brep.diagonal))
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
