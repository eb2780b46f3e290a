"""A CFD surface grid that follows a morphed CAD model: the wing-body, meshed with gmsh.

1. The cadquery wing-body (``tests/models.py``) is written to STEP with
   ``jaxmorph.write_step`` (cadquery's own STEP export loses the body's seam
   and pole edges) and meshed by gmsh (PyPI ``gmsh``) into triangles.
2. The mesh nodes are projected onto the B-Rep once (cached in a ``.npz``).
3. A three-handle morph of the whole model moves the surfaces; the grid
   follows through its (face, u, v) coordinates, and ``jax.jacfwd`` gives the
   node sensitivities to the 9 handle displacements.
4. The reference and morphed grids are written as VTU (ParaView), with the
   projection residual and the sensitivity magnitude as point data.

    python examples/grid_wing_body/grid_wing_body.py [--size 0.0118] [--out grid-demo]

``--size 0.0118`` gives about 10^5 nodes (the benchmark's mesh); the default
0.03 about 1.6 x 10^4.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))

import grid_cases  # noqa: E402
import models  # noqa: E402

import jaxmorph as jm  # noqa: E402
from jaxmorph.grid import project_surface_grid  # noqa: E402
from jaxmorph.io import write_surface_grid  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=float, default=0.03, help="gmsh element size")
    ap.add_argument("--out", default="grid-demo", help="output folder")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    step = grid_cases.wing_body_step(out / "wing_body.step")
    brep = jm.read_step(step)
    t0 = time.perf_counter()
    mesh = grid_cases.gmsh_surface_mesh(step, args.size)
    print(f"gmsh: {mesh.nodes.shape[0]} nodes, {mesh.triangles.shape[0]} triangles "
          f"({time.perf_counter() - t0:.1f} s)")

    t0 = time.perf_counter()
    grid = project_surface_grid(brep, mesh.nodes, cache=out / f"projection_{mesh.nodes.shape[0]}.npz")
    print(f"{grid} ({time.perf_counter() - t0:.1f} s, cached for the next run)")

    morph = models.three_handle_morph(brep)
    b = jnp.asarray([0.0, 0.05, 0.1, 0.0, -0.05, 0.05, 0.0, 0.0, 0.1])

    def nodes_of(b):
        return grid.update(jm.morph_brep(brep, morph, [jnp.reshape(b, (3, 3))]))

    moved = np.asarray(jax.jit(nodes_of)(b))
    sens = np.asarray(jax.jacfwd(nodes_of)(b))  # (N, 3, 9)
    print(f"nodes moved by up to {np.linalg.norm(moved - mesh.nodes, axis=1).max():.3f}; "
          f"|dx/db| up to {np.abs(sens).max():.2f}")
    cells = {"triangle": mesh.triangles}
    write_surface_grid((mesh.nodes, cells), out / "reference.vtu",
                       point_data={"residual": grid.residual, "faces": grid.n_faces.astype(float)})
    write_surface_grid((moved, cells), out / "morphed.vtu",
                       point_data={"sensitivity": np.linalg.norm(sens, axis=(1, 2))})
    print(f"wrote {out / 'reference.vtu'} and {out / 'morphed.vtu'}")


if __name__ == "__main__":
    main()
