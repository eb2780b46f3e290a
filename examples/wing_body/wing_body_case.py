"""The wing-body case (case 3): a wing fused to a fuselage, morphed in two steps, from its case file.

Runs the case file bundled with jaxmorph (``jaxmorph/cli/data/wing_body.toml``,
the one ``jaxmorph demo`` runs; format in ``jaxmorph/cli/CASE_FORMAT.md``),
or another one given with ``--case``:

* the fuselage (face 0) keeps its surface and is re-trimmed where the wing
  meets it; the wing's skin, trailing-edge strip and tip cap move;
* step 1: one handle at the tip moving in the XZ plane (sweep and
  dihedral, Wendland C2 with a support longer than the span); step 2: four
  handles near the leading and trailing edges of the mid-span and tip
  sections moving in z (local Wendland C2);
* G0 repair closes the gaps the morph opens between the wing's faces; the
  report gives the G0 gap of every edge before and after;
* writes ``morphed.step`` (checked by re-reading it with OpenCASCADE), the
  updated surface grid ``surface.vtu`` (the gmsh grid bundled with the case,
  made by ``make_grid.py``), ``before_after.png`` and ``report.json``.

    python examples/wing_body/wing_body_case.py [--out wing_body-out] [--quick] [--case CASE.toml]

``--quick`` leaves the surface grid out (model, picture and report only).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from jaxmorph.cli import bundled_case, draw, load_case, run_morph


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=None, help="case file (default: the bundled wing-body case)")
    ap.add_argument("--out", default="wing_body-out", help="output folder")
    ap.add_argument("--quick", action="store_true", help="without the surface grid")
    ap.add_argument("--quiet", action="store_true", help="no progress display")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    case = load_case(args.case or bundled_case(), out_dir=args.out)
    if args.quick:
        case.surface = case.cache = None

    def picture(case, param, grids, results, models):
        target = case.outputs["dir"] / "before_after.png"
        draw(target, case, param, models, models["continuity"])
        results["outputs"]["picture"] = str(target)

    report = run_morph(case, progress=not args.quiet, extra=picture)
    check = report["step_check"]
    print(f"{report['parameterization']}")
    print(f"morphed STEP {report['outputs']['step']}: valid {check['valid']}, "
          f"free edges {check['free_edges']}")
    for key, c in report["continuity"].items():
        print(f"  max G0 gap / diagonal, {key:22s} {c['max_g0_relative']:.2e}")
    gaps = {k: {e: f"{g:.1e}" for e, g in v.items()} for k, v in report["junction_g0_gap"].items()}
    print(f"  junction edges {report['junction_edges']}: G0 gap {json.dumps(gaps)}")
    if report["grid"]:
        print(f"surface grid {report['grid']['surface_grid']}: {report['grid']['nodes']} nodes")
    print(f"picture {report['outputs']['picture']}, report {report['outputs']['report']} "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0 if check["valid"] and check["free_edges"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
