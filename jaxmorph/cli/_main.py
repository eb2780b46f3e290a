"""The ``jaxmorph`` command line.  Sub-commands are thin wrappers over ``_case.py`` and the library."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

__all__ = ["main"]


def _sew_argument(text: str):
    """``--sew`` values: yes / no / auto, or a tolerance in the model's unit."""
    key = text.strip().lower()
    if key in ("yes", "true", "on"):
        return True
    if key in ("no", "false", "off"):
        return False
    if key == "auto":
        return "auto"
    try:
        value = float(key)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected yes, no, auto or a tolerance, got {text!r}") \
            from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"a tolerance must be positive, got {text!r}")
    return value


def _read(path: str, sew):
    from .. import io

    iges = path.lower().endswith((".igs", ".iges"))
    reader = io.read_iges if iges else io.read_step
    kwargs = {} if sew is None else {"sew": sew}
    return reader(path, return_report=True, **kwargs), iges


def _info(args: argparse.Namespace) -> int:
    import jaxmorph

    (brep, report), iges = _read(args.model, args.sew)
    print(describe(brep))
    print(sewing_advice(brep, report, args, iges))
    if not args.no_continuity:
        print(jaxmorph.continuity(brep).summary())
    return 0


def _linked_faces(brep) -> tuple[int, set[int]]:
    """(edges shared by two different faces, faces that share an edge with another face)."""
    shared, linked = 0, set()
    for e in brep.edges:
        faces = set(e.faces)
        if len(faces) > 1:
            shared += 1
            linked |= faces
    return shared, linked


def sewing_advice(brep, report, args, iges: bool) -> str:
    """What ``jaxmorph info`` says about sewing: what was done on reading, or what to pass."""
    reader = "read_iges" if iges else "read_step"
    default = "'auto'" if iges else "False"
    lines = []
    if report is not None:
        lines.append(f"sewing: {report}")
        if report.free_edges and report.closed_shells < report.shells:
            lines.append(f"  {report.free_edges} edge(s) stay free (an open shell's boundary, or gaps "
                         f"wider than {report.tolerance:.3g}: try --sew {100 * report.tolerance:.3g})")
        return "\n".join(lines)
    shared, linked = _linked_faces(brep)
    n = len(brep.faces)
    if n > 1 and shared == 0:
        lines.append(f"sewing: none; the model looks UNSEWN: {n} faces and no edge shared between two "
                     "of them, so continuity, G0 repair and re-trimming have nothing to hold together")
        wider = "1e-5"
        try:
            (_, trial), _ = _read(args.model, True)
        except ValueError as exc:
            lines.append(f"  sewing at the file's tolerance failed: {exc}")
        else:
            lines.append(f"  trial: {trial}")
            wider = f"{100 * trial.tolerance:.3g}"
        lines.append(f"  pass sew=True to jaxmorph.{reader} (default sew={default}), or a wider tolerance "
                     f"(e.g. sew={wider}, in {brep.unit}); see it here with: jaxmorph info --sew yes "
                     f"{args.model}")
    elif n > 1 and len(linked) < n:
        lonely = sorted(set(range(n)) - linked)
        shown = ", ".join(map(str, lonely[:10])) + (" ..." if len(lonely) > 10 else "")
        lines.append(f"sewing: none; {len(lonely)} face(s) share no edge with any other face ({shown}); "
                     f"if they should, pass sew=True (or a tolerance) to jaxmorph.{reader}")
    else:
        lines.append("sewing: none needed (faces share their edges)" if n > 1 else "sewing: one face")
    return "\n".join(lines)


def face_boxes(brep, n: int = 17):
    """Per face, the axis-aligned box ``(lo, hi)`` of points sampled on it (host NumPy, no compiles).

    Points: each edge curve of the face at ``2 n`` parameters, and the surface on an
    ``n x n`` grid over the (u, v) box of the face's p-curves, kept where inside its
    loops (even-odd rule on the p-curve polygons), so trimmed-away parts do not count.
    """
    import numpy as np

    from ..io import curve_points, surface_points

    boxes = []
    for face in brep.faces:
        pts, polygons = [], []
        for loop in face.loops:
            ring = []
            for co in loop.coedges:
                edge = brep.edges[co.edge]
                t = np.linspace(edge.range[0], edge.range[1], 2 * n)
                uv = curve_points(co.pcurve, t)
                ring.append(uv[::-1] if co.reversed else uv)
                if edge.curve is not None:
                    pts.append(curve_points(edge.curve, t))
            if ring:
                polygons.append(np.concatenate(ring))
        s = face.surface
        if polygons:
            allv = np.concatenate(polygons)
            (u0, v0), (u1, v1) = allv.min(0), allv.max(0)
        else:
            (u0, u1), (v0, v1) = s.domain
        grid = np.meshgrid(np.linspace(u0, u1, n), np.linspace(v0, v1, n), indexing="ij")
        uu, vv = (a.ravel() for a in grid)
        inside = np.zeros(uu.shape, bool)
        for poly in polygons:
            inside ^= _in_polygon(uu, vv, poly)
        if inside.any():
            pts.append(surface_points(s, uu[inside], vv[inside]))
        if not pts:
            pts.append(np.asarray(s.control_points).reshape(-1, 3))
        pts = np.concatenate(pts)
        boxes.append((pts.min(0), pts.max(0)))
    return boxes


def _in_polygon(x, y, poly):
    """Even-odd test of points (x, y) against a closed polygon (m, 2)."""
    import numpy as np

    px, py = poly[:, 0], poly[:, 1]
    qx, qy = np.roll(px, -1), np.roll(py, -1)
    crosses = (py[None, :] > y[:, None]) != (qy[None, :] > y[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        at = px[None, :] + (y[:, None] - py[None, :]) * (qx - px)[None, :] / (qy - py)[None, :]
    return (crosses & (x[:, None] < at)).sum(1) % 2 == 1


def describe(brep) -> str:
    """A human-readable inventory of a B-Rep (used by ``jaxmorph info``).

    Per face: degrees, control net, and the box of the face (sampled on its edges and on
    its trimmed surface: what a user needs to place handles) with its size.
    """
    import numpy as np

    c = brep.counts
    lo, hi = (np.asarray(a) for a in brep.bounding_box())
    lines = [
        f"model: {brep.name or '(in memory)'}",
        f"unit: {brep.unit} (the model's length unit: coordinates, handles and sigma are in {brep.unit})",
        f"bodies: {c['solids']} solid(s), {c['shells']} shell(s) "
        f"({sum(s.closed for s in brep.shells)} closed), {len(brep.free_faces)} free face(s)",
        f"faces: {c['faces']}   edges: {c['edges']}   vertices: {c['vertices']}",
    ]
    shared = brep.shared_edges()
    seams = sum(1 for e in brep.edges if e.is_seam)
    degenerate = sum(1 for e in brep.edges if e.degenerate)
    lines.append(
        f"edges: {len(shared)} shared (of which {seams} seam), "
        f"{c['edges'] - len(shared) - degenerate} free, {degenerate} degenerate"
    )
    lines.append(f"control points (all faces): {brep.n_control_points()}")
    boxes = face_boxes(brep)
    every = np.array([b for pair in boxes for b in pair])
    lo, hi = every.min(0), every.max(0)
    lines.append(f"model box ({brep.unit}): min {_xyz(lo)}  max {_xyz(hi)}  size {_xyz(hi - lo)}  "
                 f"diagonal {np.linalg.norm(hi - lo):.4g}")
    lines.append(f"  face  degree  poles    rational  trimmed  loops  box min (x, y, z) / max (x, y, z) "
                 f"/ size, in {brep.unit}")
    for i, face in enumerate(brep.faces):
        s = face.surface
        nu, nv = s.control_points.shape[:2]
        flo, fhi = boxes[i]
        lines.append(
            f"  {i:4d}  {s.degree_u}x{s.degree_v:<4d} {nu:3d}x{nv:<4d} "
            f"{'yes' if s.is_rational else 'no':8s}  {'yes' if face.is_trimmed else 'no':7s}  "
            f"{len(face.loops):<5d}  min {_xyz(flo)}  max {_xyz(fhi)}  size {_xyz(fhi - flo)}"
            + (f"  '{face.name}'" if face.name else "")
        )
    return "\n".join(lines)


def _xyz(p) -> str:
    return "(" + ", ".join(f"{float(x):.4g}" for x in p) + ")"


def _summary(report: dict) -> None:
    c = report["step_check"]
    print(f"morphed STEP:   {report['outputs']['step']} (valid: {c['valid']}, free edges "
          f"{c['free_edges']}, faces {c['counts']['faces']})")
    if report.get("grid"):
        g = report["grid"]
        cache = "reused" if g["cache_reused"] else "written"
        print(f"surface grid:   {g['surface_grid']} ({g['nodes']} nodes, moved up to "
              f"{g['max_node_displacement']:.3g}; projection cache {cache}: {g['cache']})")
    if report["outputs"].get("picture"):
        print(f"picture:        {report['outputs']['picture']}")
    print(f"report:         {report['outputs']['report']}")
    g = {k: v["max_g0_relative"] for k, v in report["continuity"].items()}
    print(f"max G0 gap / diagonal: reference {g['reference']:.1e}, morphed before repair "
          f"{g['morphed_before_repair']:.1e}, repaired {g['repaired']:.1e}")
    print(f"time: {sum(report['timings_s'].values()):.1f} s")


def _demo(args: argparse.Namespace) -> int:
    from ._demo import run_demo

    report = run_demo(args.out, progress=not args.quiet, profile=args.profile)
    _summary(report)
    if args.profile:
        print(report["profile_text"])
    return 0


def _load(args: argparse.Namespace):
    from ._case import load_case

    return load_case(args.case, out_dir=getattr(args, "out_dir", None))


def _morph(args: argparse.Namespace) -> int:
    from ._run import run_morph

    report = run_morph(_load(args), progress=not args.quiet)
    _summary(report)
    return 0 if report["step_check"]["valid"] and report["step_check"]["free_edges"] == 0 else 1


def _project(args: argparse.Namespace) -> int:
    from ._run import run_project

    r = run_project(_load(args), force=args.force, progress=not args.quiet)
    print(f"projection cache: {r['cache']} ({'valid, reused' if r['reused'] else 'written'}; "
          f"{r['nodes']} nodes, largest residual {r['max_residual']:.2e})")
    return 0


def _gradient(args: argparse.Namespace) -> int:
    from ._run import run_gradient

    r = run_gradient(_load(args), args.sensitivity, marker=args.marker, out=args.out, progress=not args.quiet,
                     su2_config=args.su2_config, normal=args.normal)
    if r.get("convention"):
        print(f"Surface_Sensitivity read as {r['convention']['normal']}: {r['convention']['reason']}")
    width = max(len(n) for n in r["names"])
    for name, g in zip(r["names"], r["dFdb"]):
        print(f"  {name:{width}s}  {g: .10e}")
    print(f"dF/db written to {r['output']}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from ._run import run_check

    dofs = None if args.dofs is None else [int(k) for k in args.dofs.split(",") if k.strip()]
    r = run_check(_load(args), dofs=dofs, step=args.step, tolerance=args.tolerance,
                  g0_tolerance=args.g0_tolerance, progress=not args.quiet)
    print(r["text"])
    return 0 if r["ok"] else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxmorph",
        description="Differentiable RBF morphing of B-Rep (NURBS) CAD models.",
        epilog="Exit status: 0 success, 1 a check failed, 2 an error (bad file, case or argument).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    info = sub.add_parser("info", help="inventory and continuity summary of a STEP/IGES model")
    info.add_argument("model", help="STEP (.stp/.step) or IGES (.igs/.iges) file")
    info.add_argument("--no-continuity", action="store_true",
                      help="skip the G0/G1 continuity measurement")
    info.add_argument("--sew", type=_sew_argument, default=None, metavar="yes|no|auto|TOL",
                      help="sew the faces on reading (default: the reader's, IGES auto, STEP no); "
                           "TOL: a tolerance in the model's unit")
    info.set_defaults(func=_info)

    demo = sub.add_parser("demo", help="run the bundled wing-body case (morph, repair, re-trim, grid)")
    demo.add_argument("--out", default="jaxmorph-demo", help="output folder (default ./jaxmorph-demo)")
    demo.add_argument("--quiet", action="store_true", help="no progress display")
    demo.add_argument("--profile", action="store_true",
                      help="print, per stage, JAX's tracing, lowering and compile time against the rest")
    demo.set_defaults(func=_demo)

    def case_command(name, help_text, func):
        p = sub.add_parser(name, help=help_text)
        p.add_argument("case", help="TOML case file (see CASE_FORMAT.md)")
        p.add_argument("--out-dir", dest="out_dir", default=None,
                       help="output folder (default: [outputs] dir of the case)")
        p.add_argument("--quiet", action="store_true", help="no progress display")
        p.set_defaults(func=func)
        return p

    case_command("morph", "morph a case: STEP (checked), updated grids, report.json", _morph)
    p = case_command("project", "project the case's surface grid once and write the (u, v) cache", _project)
    p.add_argument("--force", action="store_true", help="replace a stale cache")
    p = case_command("gradient", "chain an adjoint dF/dx file into dF/db (jax.vjp)", _gradient)
    p.add_argument("--sensitivity", required=True,
                   help="dF/dx on the surface grid: SU2 surface_adjoint.csv / .dat, .npy, .npz, or text")
    p.add_argument("--marker", default=None, help="wall marker of the sensitivity (default: the grid's)")
    p.add_argument("--out", default=None, help="output .csv or .json (default: [outputs] gradient)")
    p.add_argument("--su2-config", dest="su2_config", default=None,
                   help="the SU2 .cfg of the adjoint run: decides how Surface_Sensitivity is stored "
                        "(default: [gradient] su2_config)")
    p.add_argument("--normal", choices=("density", "integrated"), default=None,
                   help="Surface_Sensitivity per unit length/area (density) or already integrated over "
                        "each node's dual area (default: [gradient] normal, else from --su2-config)")
    p = case_command("check", "AD against finite differences and a continuity report (exit 1 on failure)",
                     _check)
    p.add_argument("--dofs", default=None, help="comma-separated design variables to check (default all)")
    p.add_argument("--step", type=float, default=None, help="finite-difference step in units of b")
    p.add_argument("--tolerance", type=float, default=None, help="largest accepted relative error")
    p.add_argument("--g0-tolerance", dest="g0_tolerance", type=float, default=None,
                   help="largest accepted G0 gap of the morphed model, relative to its diagonal")
    for command in sub.choices.values():
        command.add_argument("--no-cache", dest="no_cache", action="store_true",
                             help="do not use the compilation cache (also: JAXMORPH_CACHE_DIR=off)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        if not getattr(args, "no_cache", False):  # before any compile: load what earlier runs compiled
            import jaxmorph

            jaxmorph.enable_compilation_cache()
        return args.func(args)
    except (OSError, ValueError) as exc:
        print(f"jaxmorph {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
