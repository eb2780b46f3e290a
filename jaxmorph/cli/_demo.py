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
OpenCASCADE), ``surface.vtu`` (the updated grid), ``before_after.png``
(sections, a front view and the G0 gap of every edge before and after the
repair), ``surface_projection.npz`` (the grid's projection, reused by a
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
    """The face with the most control points among ``faces`` (the wing's skin)."""
    return max(faces, key=lambda i: int(np.prod(brep.faces[i].surface.control_points.shape[:2])))


def _section(surface, y: float, n: int = 241) -> np.ndarray:
    """Points of an (untrimmed) face near the plane Y = y: for each u, the v whose point is nearest."""
    (u0, u1), (v0, v1) = surface.domain
    u = np.linspace(u0, u1, n)
    v = np.linspace(v0, v1, 161)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    pts = np.asarray(surface.evaluate(uu.ravel(), vv.ravel())).reshape(n, v.size, 3)
    pick = np.argmin(np.abs(pts[..., 1] - y), axis=1)
    return pts[np.arange(n), pick]


def draw(path: Path, case, param, models: dict, reports: dict) -> None:
    """Before/after picture: two wing sections, a front view, and the G0 gap per edge."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import io

    reference, repaired = models["reference"], models["repaired"]
    main = _main_face(param.reference, param.deformable)
    unit = reference.unit
    fig, axes = plt.subplots(1, 4, figsize=(19, 4.6), gridspec_kw={"width_ratios": [1.2, 1.2, 1.3, 1.3]})
    styles = (("0.55", "reference", "--"), ("tab:blue", "morphed", "-"))
    result = param.design.morph(np.zeros((1, 3)), param.design.displacements(case.b))
    # the sections: at the span stations of the last step's handles (two of them)
    stations = np.unique(np.round(np.asarray(param.design.steps[-1].handles)[:, 1], 3))
    if stations.size < 2:
        lo, hi = (np.asarray(a)[1] for a in param.reference.bounding_box())
        stations = np.array([lo + (hi - lo) / 3, lo + 2 * (hi - lo) / 3])
    for ax, y in zip(axes[:2], stations[[0, -1]]):
        for brep, (colour, label, ls) in zip((param.reference, repaired), styles):
            sec = _section(brep.faces[main].surface, y)
            ax.plot(sec[:, 0], sec[:, 2], ls, color=colour, label=label)
        for s, h in enumerate(result.handles):
            near = np.abs(np.asarray(h.initial)[:, 1] - y) < 0.05
            if np.any(near):
                for pts, colour, what in ((h.initial, "tab:green", "initial"), (h.final, "tab:red", "final")):
                    p = np.asarray(pts)[near]
                    ax.scatter(p[:, 0], p[:, 2], c=colour, s=18, marker="so^D"[s % 4],
                               label=f"step {s + 1} handles: {what}")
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
            line = np.asarray(brep.faces[main].surface.evaluate(np.full_like(v, u0 + frac * (u1 - u0)), v))
            ax.plot(line[:, 1], line[:, 2], ls, color=colour, label=label if frac == 0 else None)
    body = [f for f in param.retrim.fixed] if param.retrim is not None else []
    for f in body:
        (a0, a1), (b0, b1) = reference.faces[f].surface.domain
        uu, vv = np.meshgrid(np.linspace(a0, a1, 60), np.linspace(b0, b1, 90), indexing="ij")
        pts = np.asarray(reference.faces[f].surface.evaluate(uu.ravel(), vv.ravel()))
        sel = np.abs(pts[:, 0] - 0.5) < 0.05
        ax.scatter(pts[sel, 1], pts[sel, 2], s=1, c="0.3",
                   label="fuselage near x = 0.5" if f == body[0] else None)
    h = result.handles[0]
    for pts, colour, what in ((h.initial, "tab:green", "initial"), (h.final, "tab:red", "final")):
        p = np.asarray(pts)
        ax.scatter(p[:, 1], p[:, 2], c=colour, marker="s", s=24, label=f"step 1 handle: {what}")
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
    for k, (key, label) in enumerate(names):
        gaps = {e.edge: e.g0 for e in reports[key].edges}
        ax.bar(np.arange(len(edges)) + (k - 1) * width, [max(gaps.get(e, 0.0), floor) for e in edges],
               width, label=label)
    ax.set_xticks(np.arange(len(edges)),
                  [f"{e}{'*' if e in junction else ''}\n{'/'.join(map(str, param.reference.edges[e].faces))}"
                   for e in edges], fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel("edge (* junction with the fuselage) / its faces")
    ax.set_ylabel(f"largest G0 gap [{unit}]")
    ax.set_title("G0 gap per edge")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    with io.atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def run_demo(out_dir="jaxmorph-demo", progress: bool = True, case_file=None) -> dict:
    """Run the bundled wing-body case into ``out_dir``; returns the report (also ``report.json``)."""
    from ._case import load_case
    from ._run import run_morph

    case = load_case(case_file or bundled_case(), out_dir=out_dir)

    def picture(case, param, grids, results, models):
        target = case.outputs["dir"] / "before_after.png"
        draw(target, case, param, models, models["continuity"])
        results["outputs"]["picture"] = str(target)

    return run_morph(case, progress=progress, extra=picture)
