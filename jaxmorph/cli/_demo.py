"""``jaxmorph demo``: a two-step morph of the bundled wing, end to end.

Reads the bundled STEP wing (built by ``examples/demo_model/make_demo_model.py``),
applies a two-step morph -- four global inverse-multiquadric handles that
bend the wing up towards the tip, then nine local Wendland-C2 handles on the
upper surface that add a bump -- writes the morphed STEP, checks it with
OpenCASCADE, draws a before/after picture with the handles, and writes
``report.json``.  The root section is held by fixed handles (zero
displacement at its control points), so the planar root face stays where it
is (to about 1e-9 of the model size: the interpolation over many closely
spaced fixed handles is not better conditioned than that).  The tip moves:
its planar cap cannot follow the bent tip section, so `G0Repair` (built once
on the reference, which it refines where needed) closes that gap; the
report gives `jaxmorph.continuity` of the reference, of the morphed model
and of the repaired one.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["run_demo", "bundled_model"]


def bundled_model() -> Path:
    """Path of the STEP model shipped with jaxmorph."""
    return Path(str(resources.files("jaxmorph.cli").joinpath("data/demo_wing.step")))


def _write_atomically(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _root_control_points(brep) -> np.ndarray:
    """Every face and edge control point lying in the root plane (the lowest y)."""
    lo, hi = (np.asarray(a) for a in brep.bounding_box())
    tol = 1e-9 * float(np.linalg.norm(hi - lo))
    pts = [np.asarray(f.surface.control_points).reshape(-1, 3) for f in brep.faces]
    pts += [np.asarray(e.curve.control_points) for e in brep.edges if e.curve is not None]
    pts = np.concatenate(pts)
    return np.unique(pts[np.abs(pts[:, 1] - lo[1]) < tol], axis=0)


def build_case(brep):
    """The demo's morph, design space and design vector for the bundled wing."""
    import jaxmorph as jm

    lo, hi = (np.asarray(a) for a in brep.bounding_box())
    chord = hi[0] - lo[0]
    span = hi[1] - lo[1]
    # fixed handles: every control point in the root plane
    fixed = _root_control_points(brep)
    # step 1: four global handles around the outer half span, above and below
    y1 = lo[1] + 0.55 * span
    global_handles = np.array([
        [lo[0] - 0.5 * chord, y1, lo[2] - 0.5 * chord],
        [hi[0] + 0.5 * chord, y1, lo[2] - 0.5 * chord],
        [lo[0] - 0.5 * chord, y1, hi[2] + 0.5 * chord],
        [hi[0] + 0.5 * chord, y1, hi[2] + 0.5 * chord],
    ])
    # step 2: a 3 x 3 patch of handles on the upper surface, mid span
    main = _main_face(brep)
    surface = brep.faces[main].surface
    (u0, u1), (v0, v1) = surface.domain
    uu, vv = np.meshgrid(np.linspace(0.12, 0.32, 3), np.linspace(0.35, 0.65, 3), indexing="ij")
    local_handles = np.asarray(surface.evaluate(u0 + (u1 - u0) * uu.ravel(),
                                                v0 + (v1 - v0) * vv.ravel()))
    steps = [
        jm.MorphStep(global_handles, "inverse_multiquadric", sigma=span, fixed=fixed),
        jm.MorphStep(local_handles, "wendland_c2", sigma=0.45 * span, fixed=fixed),
    ]
    dofs = [jm.Dof(0, [0, 1, 2, 3], "z", scale=0.06 * chord, lower=-2, upper=2),
            jm.Dof(0, [0, 2], "x", scale=0.05 * chord, lower=-2, upper=2)]
    dofs += [jm.Dof(1, k, "z", scale=0.015 * chord, lower=-2, upper=2) for k in range(9)]
    space = jm.DesignSpace(steps, dofs)
    b = np.array([1.0, -0.6] + [0.6, 1.0, 0.6, 1.0, 1.6, 1.0, 0.6, 1.0, 0.6])
    return space, b


def _draw(path: Path, reference, morphed, handles, unit: str) -> None:
    """Before/after picture: a mid-span section, a front view, and a 3-D view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    main = _main_face(reference)
    (u0, u1), (v0, v1) = reference.faces[main].surface.domain
    u = np.linspace(u0, u1, 241)
    fig = plt.figure(figsize=(15, 4.8))
    styles = (("0.55", "reference", "--"), ("tab:blue", "morphed", "-"))

    ax = fig.add_subplot(1, 3, 1)
    for brep, (colour, label, ls) in zip((reference, morphed), styles):
        sec = np.asarray(brep.faces[main].surface.evaluate(u, 0.5 * (v0 + v1)))
        ax.plot(sec[:, 0], sec[:, 2], ls, color=colour, label=label)
    h = handles[1]
    for pts, colour, label in ((h.initial, "tab:green", "initial"),
                               (h.passive, "k", "passive (after step 1)"),
                               (h.final, "tab:red", "final")):
        pts = np.asarray(pts)
        ax.scatter(pts[:, 0], pts[:, 2], c=colour, s=12, label=f"step 2 handles: {label}")
    ax.set_title("section at mid span (step 2 handles projected)")
    ax.set_xlabel(f"x [{unit}]")
    ax.set_ylabel(f"z [{unit}]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, loc="lower right")

    ax = fig.add_subplot(1, 3, 2)
    v = np.linspace(v0, v1, 60)
    for brep, (colour, label, ls) in zip((reference, morphed), styles):
        for frac in (0.0, 0.25):
            line = np.asarray(brep.faces[main].surface.evaluate(u0 + frac * (u1 - u0), v))
            ax.plot(line[:, 1], line[:, 2], ls, color=colour, label=label if frac == 0 else None)
    h = handles[0]
    for pts, colour, label in ((h.initial, "tab:green", "initial"), (h.final, "tab:red", "final")):
        pts = np.asarray(pts)
        ax.scatter(pts[:, 1], pts[:, 2], c=colour, marker="s", s=20, label=f"step 1 handles: {label}")
    ax.set_title("front view: trailing edge and an upper-surface line")
    ax.set_xlabel(f"y [{unit}]")
    ax.set_ylabel(f"z [{unit}]")
    ax.legend(fontsize=7, loc="upper left")

    ax = fig.add_subplot(1, 3, 3, projection="3d")
    for brep, (colour, _, _) in zip((reference, morphed), styles):
        for face in brep.faces:
            (a0, a1), (b0, b1) = face.surface.domain
            uu, vv = np.meshgrid(np.linspace(a0, a1, 40), np.linspace(b0, b1, 12), indexing="ij")
            g = np.asarray(face.surface.evaluate(uu, vv))
            ax.plot_wireframe(g[..., 0], g[..., 1], g[..., 2], color=colour, linewidth=0.4)
    ax.set_title("reference (grey) and morphed (blue)")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.set_box_aspect((1, 2.4, 0.5))
    ax.view_init(elev=22, azim=-65)
    ax.tick_params(labelsize=6)
    fig.tight_layout()
    _write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def _finite(x: float):
    """JSON has no NaN: an undefined angle is written as null."""
    return float(x) if np.isfinite(x) else None


def _main_face(brep) -> int:
    """The face with the most control points (the wing's lofted skin)."""
    return max(range(len(brep.faces)),
               key=lambda i: int(np.prod(brep.faces[i].surface.control_points.shape[:2])))


def run_demo(out_dir="jaxmorph-demo", model=None, progress=True) -> dict:
    """Run the demo; returns the report (also written to ``out_dir/report.json``)."""
    import equinox as eqx
    from rich.progress import Progress

    import jaxmorph as jm

    from .. import io

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = Path(model) if model is not None else bundled_model()
    timings = {}
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("jaxmorph demo", total=7)

        def stage(name):
            bar.update(task, description=name)

        t = time.perf_counter()
        stage("reading the STEP model")
        reference = io.read_step(model)
        timings["read_s"] = time.perf_counter() - t
        bar.advance(task)

        t = time.perf_counter()
        stage("setting up the G0 repair (test points, refinement, factorizations)")
        repair = jm.G0Repair(reference)
        refined = repair.reference  # the same shape, refined where a face must follow its edges
        timings["g0_setup_s"] = time.perf_counter() - t
        bar.advance(task)

        stage("building handles and design variables")
        space, b = build_case(refined)
        bar.advance(task)

        t = time.perf_counter()
        stage("morphing and repairing")
        result = space.morph(np.zeros((1, 3)), space.displacements(b))
        morphed = jm.morph_brep(refined, space.morph, space.displacements(b))
        repaired = eqx.filter_jit(lambda r, m: r(m))(repair, morphed)
        timings["morph_and_repair_s"] = time.perf_counter() - t
        bar.advance(task)

        t = time.perf_counter()
        stage("writing and checking the morphed STEP")
        step_path = out / "morphed.step"
        io.write_step(repaired, step_path)
        check = io.check_step(step_path)
        reference_check = io.check_step(model)
        timings["write_s"] = time.perf_counter() - t
        bar.advance(task)

        stage("measuring continuity")
        gaps = {"reference": jm.continuity(reference), "morphed": jm.continuity(morphed),
                "repaired": jm.continuity(repaired)}
        bar.advance(task)

        stage("drawing")
        picture = out / "before_after.png"
        _draw(picture, reference, repaired, result.handles, reference.unit)
        bar.advance(task)

    deltas = space.displacements(b)
    report = {
        "model": str(model),
        "unit": reference.unit,
        "counts": reference.counts,
        "morphed_counts_after_reimport": check.counts,
        "valid_after_reimport": check.valid,
        "free_edges_after_reimport": check.free_edges,
        "max_edge_tolerance_mm": {"reference": reference_check.max_edge_tolerance,
                                  "morphed": check.max_edge_tolerance},
        "volume_mm3": {"reference": reference_check.volume, "morphed": check.volume},
        "design_variables": {"b": b.tolist(), "lower": space.bounds[0].tolist(),
                             "upper": space.bounds[1].tolist()},
        "handle_displacements": [np.asarray(d).tolist() for d in deltas],
        # continuity (jaxmorph.continuity): the reference, the morphed model
        # before the G0 repair, and the repaired model that was written
        "max_g0_gap": {k: c.max_g0 for k, c in gaps.items()},
        "max_g0_gap_relative": {k: c.max_g0_relative for k, c in gaps.items()},
        "max_g1_degrees": {k: _finite(c.max_g1_degrees) for k, c in gaps.items()},
        "g0_gap_per_edge": {k: {str(e.edge): e.g0 for e in c.edges} for k, c in gaps.items()},
        "g0_repair": {
            "faces": list(repair.faces),
            "refined": [{"face": r.face, "degrees": r.degrees, "control_points": r.control_points,
                         "knots_inserted": [len(r.knots_u), len(r.knots_v)]}
                        for r in repair.report if r.refined],
        },
        "timings_s": timings,
        "outputs": {"step": str(step_path), "picture": str(picture),
                    "report": str(out / "report.json")},
    }
    _write_atomically(out / "report.json",
                      lambda tmp: Path(tmp).write_text(json.dumps(report, indent=2)))
    return report
