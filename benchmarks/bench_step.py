"""Benchmark of STEP import and export (issue #3).  Not a test: run it by hand.

For each model it measures (minimum over ``--repeats`` runs):

* ``read``: :func:`jaxmorph.read_step` on the file, split into OCC's own
  parsing + translation (``STEPControl_Reader``) and jaxmorph's part
  (NURBS conversion, tables, `BRep` construction);
* ``write``: :func:`jaxmorph.write_step` of the unchanged model, split into
  rebuilding the OCC shape from the arrays (``brep_to_occ``, tolerances
  included) and OCC's STEP translation + file writing.

Models: the largest real file of the tests (``tests/data/ubend2.stp``,
69 kB), the wing-body of ``tests/models.py`` (largest built model) and a
plate with 10 x 10 holes (106 faces, 312 edges) built with cadquery.

    python benchmarks/bench_step.py [--repeats 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import models  # noqa: E402  (tests/models.py)
from OCP.STEPControl import STEPControl_Reader  # noqa: E402
from OCP.StepShape import StepShape_FaceSurface  # noqa: E402

import jaxmorph as jm  # noqa: E402
from jaxmorph.io import brep_from_occ, brep_to_occ  # noqa: E402
from jaxmorph.io._step import _brep_from_occ, _quiet, _transfer  # noqa: E402


def best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def occ_read(path: Path):
    reader = STEPControl_Reader()
    with _quiet():
        reader.ReadFile(str(path))
        return _transfer(reader, path, face_type=StepShape_FaceSurface)


def bench(name: str, path: Path, folder: Path, repeats: int) -> dict:
    t_read, brep = best_of(lambda: jm.read_step(path), repeats)
    t_occ_read, shape = best_of(lambda: occ_read(path), repeats)
    t_convert, _ = best_of(lambda: _brep_from_occ(shape, brep.unit, str(path), stacklevel=3), repeats)
    out = folder / f"{name}.out.step"
    t_write, _ = best_of(lambda: jm.write_step(brep, out), repeats)
    t_rebuild, _ = best_of(lambda: brep_to_occ(brep), repeats)
    row = {
        "model": name,
        "file_kB": round(path.stat().st_size / 1024, 1),
        **brep.counts,
        "control_points": brep.n_control_points(),
        "read_s": t_read,
        "read_occ_s": t_occ_read,
        "read_convert_s": t_convert,
        "write_s": t_write,
        "write_rebuild_s": t_rebuild,
        "write_occ_s": t_write - t_rebuild,
    }
    return row


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cases = [("ubend2", ROOT / "tests" / "data" / "ubend2.stp")]
        for name, build in (("wing_body", models.wing_body), ("plate_10x10_holes", models.plate_with_holes)):
            path = folder / f"{name}.step"
            jm.write_step(brep_from_occ(build(), name=name), path)
            cases.append((name, path))
        for name, path in cases:
            rows.append(bench(name, path, folder, args.repeats))

    print(f"jaxmorph {jm.__version__}, {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}; best of {args.repeats}")
    header = (f"{'model':<18} {'kB':>6} {'faces':>5} {'edges':>5} {'ctrl pts':>8} | "
              f"{'read':>7} {'(occ':>7} {'+ conv)':>7} | {'write':>7} {'(rebuild':>8} {'+ occ)':>7}")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['model']:<18} {r['file_kB']:>6} {r['faces']:>5} {r['edges']:>5} "
              f"{r['control_points']:>8} | "
              f"{r['read_s']:>6.3f}s {r['read_occ_s']:>6.3f}s {r['read_convert_s']:>6.3f}s | "
              f"{r['write_s']:>6.3f}s {r['write_rebuild_s']:>7.3f}s {r['write_occ_s']:>6.3f}s")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
