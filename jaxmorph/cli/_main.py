"""The ``jaxmorph`` command line.  Sub-commands are thin wrappers over the library."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

__all__ = ["main"]


def _info(args: argparse.Namespace) -> int:
    import jaxmorph

    from .. import io

    path = args.model
    lower = path.lower()
    brep = io.read_iges(path) if lower.endswith((".igs", ".iges")) else io.read_step(path)
    print(describe(brep))
    if not args.no_continuity:
        print(jaxmorph.continuity(brep).summary())
    return 0


def describe(brep) -> str:
    """A human-readable inventory of a B-Rep (used by ``jaxmorph info``)."""
    c = brep.counts
    lines = [
        f"model: {brep.name or '(in memory)'}",
        f"unit: {brep.unit}",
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
    lines.append("  face  degree  poles    rational  trimmed  loops")
    for i, face in enumerate(brep.faces):
        s = face.surface
        nu, nv = s.control_points.shape[:2]
        lines.append(
            f"  {i:4d}  {s.degree_u}x{s.degree_v:<4d} {nu:3d}x{nv:<4d} "
            f"{'yes' if s.is_rational else 'no':8s}  {'yes' if face.is_trimmed else 'no':7s}  "
            f"{len(face.loops)}"
        )
    return "\n".join(lines)


def _demo(args: argparse.Namespace) -> int:
    from ._demo import run_demo

    report = run_demo(args.out, progress=not args.quiet)
    print(f"morphed STEP:   {report['outputs']['step']} "
          f"(valid: {report['valid_after_reimport']}, counts {report['morphed_counts_after_reimport']})")
    print(f"picture:        {report['outputs']['picture']}")
    print(f"report:         {report['outputs']['report']}")
    g = report["max_g0_gap_relative"]
    print(f"max G0 gap / diagonal: reference {g['reference']:.1e}, morphed {g['morphed']:.1e}, "
          f"after G0 repair {g['repaired']:.1e}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxmorph",
        description="Differentiable RBF morphing of B-Rep (NURBS) CAD models.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    info = sub.add_parser("info", help="inventory and continuity summary of a STEP/IGES model")
    info.add_argument("model", help="STEP (.stp/.step) or IGES (.igs/.iges) file")
    info.add_argument("--no-continuity", action="store_true",
                      help="skip the G0/G1 continuity measurement")
    info.set_defaults(func=_info)
    demo = sub.add_parser("demo", help="morph the bundled wing model in two steps, end to end")
    demo.add_argument("--out", default="jaxmorph-demo", help="output folder (default ./jaxmorph-demo)")
    demo.add_argument("--quiet", action="store_true", help="no progress display")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return args.func(args)
    except (OSError, ValueError) as exc:
        print(f"jaxmorph {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
