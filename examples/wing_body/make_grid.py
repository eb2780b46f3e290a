"""Regenerate the wing-body data bundled with ``jaxmorph demo`` (the paper's case 3).

Writes, into ``jaxmorph/cli/data/`` (or the folder given):

* ``wing_body.step``: the cadquery wing-body of ``make_wing_body.py``,
  converted to a jaxmorph `BRep` and written with ``jaxmorph.write_step``
  (cadquery's own STEP export loses the fuselage's seam and pole edges; the
  re-imported fuselage face is then only the small patch inside the
  junction);
* ``wing_body_surface.vtu``: a coarse triangular surface grid of that STEP
  file made with gmsh (a uniform element size; Delaunay), a few thousand
  nodes (1771 at the default size).  The demo reads this file, so gmsh is
  needed only here.

    python examples/wing_body/make_grid.py [--size 0.09] [--out FOLDER]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import make_wing_body  # noqa: E402

import jaxmorph as jm  # noqa: E402
from jaxmorph.io import Mesh, brep_from_occ, write_mesh  # noqa: E402


def gmsh_triangles(step_path: Path, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (N, 3) and triangles (T, 3) of a uniform gmsh surface mesh of a STEP file."""
    import gmsh

    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.importShapes(str(step_path))
        gmsh.model.occ.synchronize()
        for name in ("Mesh.MeshSizeExtendFromBoundary", "Mesh.MeshSizeFromPoints",
                     "Mesh.MeshSizeFromCurvature"):
            gmsh.option.setNumber(name, 0)
        gmsh.option.setNumber("Mesh.Algorithm", 5)  # Delaunay
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.MeshSizeMin", size)
        gmsh.model.mesh.generate(2)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        index = np.full(int(tags.max()) + 1, -1)
        index[tags] = np.arange(tags.size)
        tri = []
        for _, e in gmsh.model.getEntities(2):
            types, _, conn = gmsh.model.mesh.getElements(2, e)
            for ty, c in zip(types, conn):
                if ty == 2:
                    tri.append(index[np.asarray(c, dtype=np.int64)].reshape(-1, 3))
        nodes, triangles = xyz.reshape(-1, 3), np.concatenate(tri)
    finally:
        gmsh.finalize()
    used = np.unique(triangles)  # drop nodes no triangle uses (none expected)
    renumber = np.full(nodes.shape[0], -1)
    renumber[used] = np.arange(used.size)
    return nodes[used], renumber[triangles]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=float, default=0.09, help="gmsh element size (model units)")
    ap.add_argument("--out", default=str(HERE.parents[1] / "jaxmorph" / "cli" / "data"),
                    help="output folder (default: the package's data folder)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    step = out / "wing_body.step"
    brep = brep_from_occ(make_wing_body.wing_body().wrapped, unit="mm", name="wing_body")
    jm.write_step(brep, step)
    nodes, triangles = gmsh_triangles(step, args.size)
    grid = out / "wing_body_surface.vtu"
    write_mesh(Mesh(nodes, {"triangle": triangles}), grid)
    print(f"wrote {step} ({step.stat().st_size} bytes) and {grid} "
          f"({nodes.shape[0]} nodes, {triangles.shape[0]} triangles, {grid.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
