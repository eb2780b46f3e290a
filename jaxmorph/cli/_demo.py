"""``jaxmorph demo``: the bundled wing-body case (a wing fused to a fuselage), end to end.

The case file ``data/wing_body.toml`` (format: ``CASE_FORMAT.md``) morphs
the wing of ``data/wing_body.step`` in two steps -- one handle at the tip
moving in the XZ plane, then four local handles near the leading and
trailing edges moving in z -- while the fuselage keeps its surface and is
re-trimmed along the junction (`jaxmorph.Retrim`), and `jaxmorph.G0Repair`
closes the gaps the morph opens between the wing's faces.  The bundled
surface grid (``data/wing_body_surface.vtu``, made with gmsh by
``examples/wing_body/make_grid.py``; gmsh is not needed here) follows the
morphed model through its (face, u, v) coordinates.

Outputs in the demo folder: ``morphed.step`` (checked by re-reading it with
OpenCASCADE), ``surface.vtu`` (the updated grid, with the node displacement
as point fields ``displacement`` and ``displacement_magnitude``),
``before_after.png`` (sections, a front view, the G0 gap of every edge
before and after the repair, and a 3-D view of the morphed surface grid
coloured by the displacement magnitude), ``surface_projection.npz`` (the grid's projection, reused by a
second run) and ``report.json`` (continuity of the reference, of the
morphed model before repair and of the repaired one, the junction gaps,
the STEP check and the timings).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["bundled_case", "bundled_model", "draw", "run_demo"]


def bundled_model() -> Path:
    """Path of the small STEP wing shipped with jaxmorph (used by tests and examples)."""
    return Path(str(resources.files("jaxmorph.cli").joinpath("data/demo_wing.step")))


def bundled_case() -> Path:
    """Path of the demo's case file (the wing-body, ``data/wing_body.toml``)."""
    return Path(str(resources.files("jaxmorph.cli").joinpath("data/wing_body.toml")))


def _main_face(brep, faces) -> int:
    """The widest face among ``faces`` (the wing's skin): the largest product of the two longest
    sides of its control net's bounding box.  (Not the most control points: G0 repair may refine
    a small cap past the skin.)"""
    def extent(i):
        sides = np.sort(np.ptp(np.asarray(brep.faces[i].surface.control_points).reshape(-1, 3), axis=0))
        return float(sides[-1] * sides[-2])

    return max(faces, key=extent)


def _points(surface, u, v) -> np.ndarray:
    """Points of a surface at (u, v), on the host (NumPy): the picture compiles nothing."""
    from ..io import surface_points

    return surface_points(surface, u, v)


def _section(surface, y: float, n: int = 241) -> np.ndarray:
    """Points of an (untrimmed) face near the plane Y = y: for each u, the v whose point is nearest."""
    (u0, u1), (v0, v1) = surface.domain
    u = np.linspace(u0, u1, n)
    v = np.linspace(v0, v1, 161)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    pts = _points(surface, uu.ravel(), vv.ravel()).reshape(n, v.size, 3)
    pick = np.argmin(np.abs(pts[..., 1] - y), axis=1)
    return pts[np.arange(n), pick]


def _triangles(cells: dict) -> np.ndarray:
    """The surface grid's triangles, quads split in two."""
    parts = [np.asarray(cells["triangle"])] if "triangle" in cells else []
    if "quad" in cells:
        q = np.asarray(cells["quad"])
        parts += [q[:, [0, 1, 2]], q[:, [0, 2, 3]]]
    return np.concatenate(parts) if parts else np.zeros((0, 3), dtype=np.int64)


def _surface_view(fig, ax, grids, nodes, unit: str) -> None:
    """3-D view of the morphed surface grid, each cell coloured by the nodes' mean displacement."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tri = _triangles(grids.cells) if grids is not None else np.zeros((0, 3), dtype=np.int64)
    if nodes is None or tri.size == 0:
        ax.set_title("morphed surface (no surface grid in the case)")
        return
    import matplotlib as mpl

    nodes = np.asarray(nodes)
    magnitude = np.linalg.norm(nodes - grids.nodes, axis=1)
    per_cell = magnitude[tri].mean(axis=1)
    norm = mpl.colors.Normalize(vmin=0.0, vmax=max(float(magnitude.max()), 1e-300))
    cmap = mpl.colormaps["viridis"]
    ax.add_collection3d(Poly3DCollection(nodes[tri], facecolors=cmap(norm(per_cell)), edgecolors="none"))
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2
    for axis, c in zip("xyz", centre):
        getattr(ax, f"set_{axis}lim")(c - half, c + half)
        getattr(ax, f"set_{axis}label")(f"{axis} [{unit}]")
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=35, azim=-60)
    ax.set_title("morphed surface grid: |displacement|")
    bar = fig.colorbar(mpl.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.7, pad=0.08)
    bar.set_label(f"|displacement| [{unit}]")


def draw(path: Path, case, param, models: dict, reports: dict, grids=None) -> None:
    """Before/after picture: two wing sections, a front view, the G0 gap per edge, and a 3-D view of
    the morphed surface grid coloured by the displacement magnitude (``grids``: the case's grids,
    ``models["nodes"]`` the morphed nodes).

    Legends count steps as the case file does (``steps[0]``, ``steps[1]``); a G0 gap below the
    bar chart's floor is drawn at the floor, hatched, and named as such in the legend.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import io

    reference, repaired = models["reference"], models["repaired"]
    main = _main_face(param.reference, param.deformable)
    unit = reference.unit
    fig = plt.figure(figsize=(25, 4.8))
    grid = fig.add_gridspec(1, 5, width_ratios=[1.2, 1.2, 1.3, 1.3, 1.4])
    axes = [fig.add_subplot(grid[0, k]) for k in range(4)] + [fig.add_subplot(grid[0, 4], projection="3d")]
    styles = (("0.55", "reference", "--"), ("tab:blue", "morphed", "-"))
    handles = models.get("handles")
    if handles is None:
        result = param.design.morph(np.zeros((1, 3)), param.design.displacements(case.b))
        handles = [(np.asarray(h.initial), np.asarray(h.final)) for h in result.handles]
    # the sections: at the span stations of the last step's handles (two of them)
    stations = np.unique(np.round(np.asarray(param.design.steps[-1].handles)[:, 1], 3))
    if stations.size < 2:
        lo, hi = (np.asarray(a)[1] for a in param.reference.bounding_box())
        stations = np.array([lo + (hi - lo) / 3, lo + 2 * (hi - lo) / 3])
    for ax, y in zip(axes[:2], stations[[0, -1]]):
        for brep, (colour, label, ls) in zip((param.reference, repaired), styles):
            sec = _section(brep.faces[main].surface, y)
            ax.plot(sec[:, 0], sec[:, 2], ls, color=colour, label=label)
        for s, (initial, final) in enumerate(handles):
            near = np.abs(initial[:, 1] - y) < 0.05
            if np.any(near):
                for pts, colour, what in ((initial, "tab:green", "initial"), (final, "tab:red", "final")):
                    p = pts[near]
                    ax.scatter(p[:, 0], p[:, 2], c=colour, s=18, marker="so^D"[s % 4],
                               label=f"steps[{s}] handles: {what}")
        ax.set_title(f"section near y = {y:g} (untrimmed skin)")
        ax.set_xlabel(f"x [{unit}]")
        ax.set_ylabel(f"z [{unit}]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7, loc="lower right")

    ax = axes[2]
    (u0, u1), (v0, v1) = param.reference.faces[main].surface.domain
    v = np.linspace(v0, v1, 80)
    for brep, (colour, label, ls) in zip((param.reference, repaired), styles):
        for frac in (0.0, 0.5):
            line = _points(brep.faces[main].surface, np.full_like(v, u0 + frac * (u1 - u0)), v)
            ax.plot(line[:, 1], line[:, 2], ls, color=colour, label=label if frac == 0 else None)
    body = [f for f in param.retrim.fixed] if param.retrim is not None else []
    for f in body:
        (a0, a1), (b0, b1) = reference.faces[f].surface.domain
        uu, vv = np.meshgrid(np.linspace(a0, a1, 60), np.linspace(b0, b1, 90), indexing="ij")
        pts = _points(reference.faces[f].surface, uu.ravel(), vv.ravel())
        sel = np.abs(pts[:, 0] - 0.5) < 0.05
        ax.scatter(pts[sel, 1], pts[sel, 2], s=1, c="0.3",
                   label="fuselage near x = 0.5" if f == body[0] else None)
    initial, final = handles[0]
    for pts, colour, what in ((initial, "tab:green", "initial"), (final, "tab:red", "final")):
        ax.scatter(pts[:, 1], pts[:, 2], c=colour, marker="s", s=24, label=f"steps[0] handles: {what}")
    ax.set_title("front view: trailing edge and mid-chord line")
    ax.set_xlabel(f"y [{unit}]")
    ax.set_ylabel(f"z [{unit}]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, loc="upper left")

    ax = axes[3]
    names = (("reference", "reference"), ("morphed_before_repair", "morphed, before repair"),
             ("repaired", "after G0 repair and re-trim"))
    edges = sorted({e.edge for r in reports.values() for e in r.edges})
    width = 0.27
    floor = 1e-12
    junction = {j.edge for j in param.retrim.junctions} if param.retrim is not None else set()
    below_any = False
    colours = ("tab:blue", "tab:orange", "tab:green")
    for k, (key, label) in enumerate(names):
        gaps = {e.edge: e.g0 for e in reports[key].edges}
        values = np.array([gaps.get(e, 0.0) for e in edges])
        bars = ax.bar(np.arange(len(edges)) + (k - 1) * width, np.maximum(values, floor), width,
                      color=colours[k], label=label)
        for bar, value in zip(bars, values):
            if value < floor:  # drawn at the floor: say so
                bar.set_hatch("///")
                bar.set_edgecolor("k")
                below_any = True
    ax.axhline(floor, color="0.4", lw=0.6, ls=":")
    ax.set_xticks(np.arange(len(edges)),
                  [f"{e}{'*' if e in junction else ''}\n{'/'.join(map(str, param.reference.edges[e].faces))}"
                   for e in edges], fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel("edge (* junction with the fuselage) / its faces")
    ax.set_ylabel(f"largest G0 gap [{unit}]")
    ax.set_ylim(bottom=floor / 3)
    ax.set_title("G0 gap per edge")
    from matplotlib.patches import Patch

    legend = [Patch(facecolor=c, label=label) for c, (_, label) in zip(colours, names)]
    if below_any:
        legend.append(Patch(facecolor="none", edgecolor="k", hatch="///",
                            label=f"below {floor:g}: drawn at the floor"))
    ax.legend(handles=legend, fontsize=7)
    _surface_view(fig, axes[4], grids, models.get("nodes"), unit)
    fig.tight_layout()
    path = Path(path)
    with io.atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def run_demo(out_dir="jaxmorph-demo", progress: bool = True, case_file=None, profile: bool = False) -> dict:
    """Run the bundled wing-body case into ``out_dir``; returns the report (also ``report.json``).

    ``profile=True`` (``jaxmorph demo --profile``) adds the per-stage split of
    JAX's trace, lower and compile time (``"profile"``, ``"profile_text"``).
    """
    from ._case import load_case
    from ._run import run_morph

    case = load_case(case_file or bundled_case(), out_dir=out_dir)

    def picture(case, param, grids, results, models):
        target = case.outputs["dir"] / "before_after.png"
        draw(target, case, param, models, models["continuity"], grids)
        results["outputs"]["picture"] = str(target)

    return run_morph(case, progress=progress, extra=picture, profile=profile)
