r"""OpenMDAO + SLSQP on the demo wing with jaxmorph's `GeometryComponent`, in both derivative modes.

No flow solver: the objective is a documented analytic stand-in with a
known dF/dx on the surface nodes, so the example runs in minutes and takes
the path an adjoint-based loop takes (surface-node sensitivities chained to
the design variables by the component's derivatives).

Geometry
--------
The bundled demo wing (``jaxmorph demo``'s STEP: skin, trailing-edge strip,
planar root face and tip cap), a gmsh surface grid (element size 0.2),
G0 repair (the morph opens the planar tip cap; the repair closes it).

Design space
------------
One inverse-multiquadric step (sigma 0.6) with three handles: above and below
the wing at mid span (0.3 off the chord plane) and beyond the tip; the root
section held by four fixed handles.  Four DoFs: z of each handle (input ``shape``, bounds
[-2, 2]) and x of the tip handle (input ``sweep``, bounds [-2, 2]); 0.05
length units per unit of b.

Problem
-------
Stand-in objective: the mean squared z of the surface nodes over the
reference's, $F = \overline{z^2} / \overline{z_0^2}$ (a flatter, thinner wing
has a smaller F: a "drag" that pushes the skins together), subject to

* 3-D thickness (`jaxmorph.design.thickness_3d`): a 3 x 4 lattice of
  toothpicks along z between 15 % and 85 % chord at three span stations,
  each at least 90 % of its reference thickness;
* volume (`jaxmorph.design.volume`): at least 95 % of the reference.

Solved with ``ScipyOptimizeDriver(optimizer="SLSQP", tol=1e-10)`` twice:
with the dense component (``compute_partials`` from ``jax.jacfwd``,
problem in forward mode) and with the matrix-free one
(``compute_jacvec_product``, reverse mode).  Both must reach the same design
(largest difference in b <= 1e-6).  Writes ``optimized.step`` and
``figures/convergence.png`` (objective per driver iteration, both modes).

    python examples/openmdao_wing/openmdao_wing.py [--out DIR] [--size 0.2]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "tests"))  # gmsh surface meshes (tests/grid_cases.py)


def build(size: float):
    import grid_cases
    import jax.numpy as jnp

    import jaxmorph as jm
    from jaxmorph.cli import bundled_model
    from jaxmorph.design import Parameterization, thickness_3d, volume, volume_breakpoints

    brep = jm.read_step(bundled_model())
    mesh = grid_cases.gmsh_surface_mesh(bundled_model(), size)
    handles = [[0.45, 1.2, 0.3], [0.45, 1.2, -0.3], [0.6, 2.6, 0.1]]  # above, below mid span; beyond the tip
    root = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.0, 0.08], [0.3, 0.0, -0.05]]
    step = jm.MorphStep(handles, "inverse_multiquadric", 0.6, fixed=root)
    dofs = [jm.Dof(0, k, "z", 0.05, lower=-2.0, upper=2.0) for k in range(3)]
    dofs.append(jm.Dof(0, 2, "x", 0.05, lower=-2.0, upper=2.0))
    param = Parameterization(brep, jm.DesignSpace([step], dofs), repair="g0", surface_grid=mesh.nodes)
    ys = np.array([0.3, 1.2, 2.1])
    le, te = 0.45 * ys / 2.4, 1.0 - 0.1 * ys / 2.4  # the demo wing's leading and trailing edges
    fr = np.array([0.15, 0.35, 0.6, 0.85])
    lattice = np.stack([np.stack([le[i] + fr * (te[i] - le[i]), np.full(fr.size, ys[i]), np.zeros(fr.size)],
                                 axis=-1) for i in range(ys.size)])
    skin = 0  # the skin (G0 repair refines the faces, may give the caps more control points; keeps the order)
    breaks = volume_breakpoints(param.reference)
    v0 = float(volume(param.reference, breaks=breaks))
    constraints = {"thickness": thickness_3d(param.reference, lattice, faces=[skin], relative=True),
                   "volume": lambda m: volume(m, breaks=breaks) / v0}
    z0 = float(jnp.mean(jnp.asarray(param.surface_grid.nodes)[:, 2] ** 2))
    return param, constraints, z0


def solve(param, constraints, z0: float, derivatives: str):
    import openmdao.api as om

    from jaxmorph.openmdao import GeometryComponent

    class Drag(om.ExplicitComponent):
        """F = mean(z^2) / mean(z0^2) of the surface nodes; keeps F of every evaluation."""

        def setup(self):
            self.add_input("x", shape_by_conn=True)
            self.add_output("f")
            self.history: list[float] = []

        def setup_partials(self):
            self.declare_partials("f", "x")

        def compute(self, inputs, outputs):
            z = inputs["x"][2::3]
            outputs["f"] = np.mean(z ** 2) / z0
            self.history.append(float(outputs["f"][0]))

        def compute_partials(self, inputs, partials):
            d = np.zeros(inputs["x"].size)
            d[2::3] = 2.0 * inputs["x"][2::3] / (inputs["x"].size // 3 * z0)
            partials["f", "x"] = d

    prob = om.Problem(reports=False)
    geo = GeometryComponent(param, constraints=constraints, groups={"shape": [0, 1, 2], "sweep": [3]},
                            derivatives=derivatives)
    prob.model.add_subsystem("geo", geo)
    drag = prob.model.add_subsystem("drag", Drag())
    prob.model.connect("geo.x_aero0", "drag.x")
    geo.add_design_vars(prob.model, "geo.")
    prob.model.add_objective("drag.f")
    prob.model.add_constraint("geo.thickness", lower=0.9)
    prob.model.add_constraint("geo.volume", lower=0.95)
    prob.driver = om.ScipyOptimizeDriver(optimizer="SLSQP", tol=1e-10, maxiter=60, disp=False)
    prob.setup(mode="fwd" if derivatives == "dense" else "rev")
    start = time.perf_counter()
    prob.run_driver()
    seconds = time.perf_counter() - start
    b = np.zeros(param.size)
    for group, idx in geo.groups.items():
        b[idx] = prob.get_val("geo." + group)
    return {"b": b, "objective": float(prob.get_val("drag.f")[0]), "history": drag.history,
            "thickness": np.asarray(prob.get_val("geo.thickness")),
            "volume": float(prob.get_val("geo.volume")[0]),
            "seconds": seconds, "counts": dict(geo.counts), "success": bool(prob.driver.result.success),
            "iterations": int(prob.driver.iter_count)}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("openmdao_wing_out"),
                        help="folder for optimized.step and summary.json (default: ./openmdao_wing_out)")
    parser.add_argument("--size", type=float, default=0.2, help="gmsh element size of the surface grid")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("OPENMDAO_WORKDIR", str(args.out))  # OpenMDAO's own output folders
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import jaxmorph as jm

    param, constraints, z0 = build(args.size)
    print(param)
    results = {mode: solve(param, constraints, z0, mode) for mode in ("dense", "matrix_free")}
    for mode, r in results.items():
        print(f"{mode:12s}: F = {r['objective']:.10f} after {r['iterations']} driver iterations "
              f"({r['seconds']:.1f} s, success {r['success']}), b = {np.array2string(r['b'], precision=8)}, "
              f"min thickness {r['thickness'].min():.6f}, volume {r['volume']:.6f}, calls {r['counts']}")
    diff = float(np.abs(results["dense"]["b"] - results["matrix_free"]["b"]).max())
    print(f"largest difference in b between the modes: {diff:.2e} (target <= 1e-6)")
    jm.write_step(param.brep(results["matrix_free"]["b"]), args.out / "optimized.step")
    figures = HERE / "figures"
    figures.mkdir(exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    for mode, r in results.items():
        ax.plot(np.arange(len(r["history"])), r["history"], marker="o" if mode == "dense" else "x",
                label=f"{mode} ({'fwd' if mode == 'dense' else 'rev'} mode)")
    ax.set_xlabel("objective evaluation")
    ax.set_ylabel("F (mean squared z / reference)")
    ax.set_title("demo wing: SLSQP with thickness and volume constraints")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(figures / "convergence.png", dpi=120)
    summary = {mode: {"b": r["b"].tolist(), "objective": r["objective"], "iterations": r["iterations"],
                      "seconds": r["seconds"], "min_thickness": float(r["thickness"].min()),
                      "volume": r["volume"]} for mode, r in results.items()}
    summary["max_b_difference"] = diff
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
