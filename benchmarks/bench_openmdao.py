"""Benchmark: reverse mode of `jaxmorph.openmdao.GeometryComponent` with only a constraint's seed (issue 22).

Not a test: run it by hand.

    python benchmarks/bench_openmdao.py [--size 0.1] [--repeats 7] [--cpu-time]

The model: the bundled demo wing (STEP), G0 repair (the morph opens its
planar tip cap), a gmsh surface grid of element size ``--size``, six DoFs;
two constraints: ``thickness`` (`jaxmorph.design.thickness_3d`, a 3 x 4
lattice of toothpicks, relative to the reference) and ``volume`` (the
enclosed volume, `jaxmorph.design.volume`).  The component runs matrix-free
(``derivatives="matrix_free"``) in an OpenMDAO problem in reverse mode.
Timed per design (a new b each repeat, median over the repeats, steady
state after compilation):

* ``<constraint>: evaluation``: the constraint at b, b -> morph -> G0 ->
  constraint (`OutputSet.values`; the surface grid not evaluated);
* ``first reverse product``: right after ``run_model`` at that b, one
  reverse product with only that constraint's seed non-zero (what
  ``compute_jacvec_product`` does for it): the constraint is linearized at
  b and pulled back, then the morph and the repair, linearized by
  ``compute``; the grid update is never run (asserted);
* ``next reverse product``: a second seed at the same b (the constraint's
  linearization is kept): backward passes only;
* ``compute_totals``: OpenMDAO's whole reverse solve for that constraint
  (one product per entry);
* ``full surface vjp``: ``Parameterization.gradient(b, dFdx)``, one adjoint
  chaining of a seed on every surface node;
* ``compute``: ``run_model`` with the matrix-free component (the forward
  pass of the morph and the repair keeps its residuals) and the dense one.

Target (issue 22): a reverse product with only the constraint's seed <= 1.5x
one constraint evaluation.  Measured (wall clock, 2 cores shared with other
jobs, 540 nodes, 3 designs; the G0 repair now refines the caps to bicubic
11 x 27 nets, so the enclosed volume integrates ~270,000 nodes):

* before (gathers of control points per quadrature node, every model leaf
  differentiated): thickness first 0.96x, next 0.30x; volume first 11.2x
  (1,508 ms against 135 ms), next 6.7x.  The volume's backward pass
  transposed the per-node gathers into scatter-adds and differentiated the
  nodes' parameters along p-curves that never change without re-trimming;
* then (`OutputSet` holds the leaves that do not depend on b constant; the
  enclosed volume's derivatives from dense tensor-product contractions):
  thickness first 0.96x, next 0.52x; volume first 4.4x (356 ms against
  81 ms), next 0.78x (63 ms); compute matrix-free / dense 1.15.  Rerun just
  before the next change: volume first 5.83x (434 ms against 74 ms), next
  1.16x; compute 151 ms matrix-free, 123 ms dense.  The derivative rule
  pushed instantiated zero tangents through the constant p-curves (the
  basis functions' parameter derivatives), and the volume's linearization
  was ~6x its value;
* now (`jaxmorph.design.volume` with ``breaks``: values and gradients from a
  per-span power form of the basis along the inner lines, coordinates
  leading, in blocks of lines (XLA:CPU's one temporary buffer per call had
  grown past glibc's 32 MB mmap threshold and was page-faulted afresh on
  every call, 3-5x slower); the derivative rule computes each face's
  gradient with respect to its perturbed leaves only, with the value, so the
  linearization keeps control-point-sized gradients and the backward pass is
  a scaling): thickness first 0.82x, next 0.47x; volume first 1.32x
  (45.7 ms against 34.6 ms), next 0.16x (5.6 ms); first / full surface vjp
  3.1.  compute 54 ms matrix-free, 38 ms dense (the volume's value is ~4x
  faster than the gather evaluator's).  What the first product still pays:
  the volume's value and gradient (about 1.7x its value alone) and the
  morph's and repair's backward pass.

OpenBLAS runs on one thread (see bench_sensitivity.py: its pool threads
spin on a shared machine).
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy / scipy load OpenBLAS

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import grid_cases  # noqa: E402
import jax  # noqa: E402
import openmdao.api as om  # noqa: E402

import jaxmorph as jm  # noqa: E402
from jaxmorph.cli._demo import bundled_model  # noqa: E402
from jaxmorph.design import Parameterization, thickness_3d, volume, volume_breakpoints  # noqa: E402
from jaxmorph.openmdao import GeometryComponent  # noqa: E402


def _parameterization(size: float) -> Parameterization:
    brep = jm.read_step(bundled_model())
    mesh = grid_cases.gmsh_surface_mesh(bundled_model(), size)
    handles = [[-0.5, 1.3, -0.5], [1.5, 1.3, -0.5], [-0.5, 1.3, 0.6], [1.5, 1.3, 0.6], [0.5, 2.6, 0.0]]
    root = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.0, 0.08], [0.3, 0.0, -0.05], [0.7, 0.0, 0.04],
            [0.7, 0.0, -0.02]]
    step = jm.MorphStep(handles, "inverse_multiquadric", 2.4, fixed=root)
    dofs = [jm.Dof(0, k, "z", 0.05) for k in range(5)] + [jm.Dof(0, 4, "x", 0.05)]
    return Parameterization(brep, jm.DesignSpace([step], dofs), repair="g0", surface_grid=mesh.nodes)


def _thickness(param):
    """A 3 x 4 lattice of toothpicks (z lines) between 15 % and 85 % chord at three span stations."""
    ys = np.array([0.3, 1.2, 2.1])
    le, te = 0.45 * ys / 2.4, 1.0 - 0.1 * ys / 2.4  # the demo wing's leading and trailing edges
    fr = np.array([0.15, 0.35, 0.6, 0.85])
    lattice = np.stack([np.stack([le[i] + fr * (te[i] - le[i]), np.full(fr.size, ys[i]),
                                  np.zeros(fr.size)], axis=-1) for i in range(ys.size)])
    skin = 0  # the skin of the demo wing (G0 repair refines the faces, keeps their order)
    return thickness_3d(param.reference, lattice, (0.0, 0.0, 1.0), faces=[skin], relative=True)


def _problem(param, constraints, derivatives: str):
    prob = om.Problem(reports=False)
    comp = GeometryComponent(param, constraints=constraints, derivatives=derivatives)
    prob.model.add_subsystem("geo", comp)
    prob.model.add_design_var("geo.b")
    for name in constraints:
        prob.model.add_constraint("geo." + name, upper=10.0)
    prob.setup(mode="rev")
    return prob, comp


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=float, default=0.1, help="gmsh element size of the surface grid")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--cpu-time", action="store_true", help="process CPU time instead of the wall clock")
    args = parser.parse_args(argv)
    clock = time.process_time if args.cpu_time else time.perf_counter

    param = _parameterization(args.size)
    breaks = volume_breakpoints(param.reference)
    constraints = {"thickness": _thickness(param), "volume": lambda m: volume(m, breaks=breaks)}
    prob, comp = _problem(param, constraints, "matrix_free")
    dense, _ = _problem(param, constraints, "dense")
    rng = np.random.default_rng(0)
    designs = [rng.uniform(-1.0, 1.0, param.size) for _ in range(args.repeats + 1)]
    seed = rng.normal(size=param.surface_grid.nodes.shape)

    def timed(fn):
        start = clock()
        jax.block_until_ready(fn())
        return clock() - start

    rows: dict[str, list[float]] = {}

    def record(name, value):
        rows.setdefault(name, []).append(value)

    for k, b in enumerate(designs):  # the first design compiles everything: not counted
        prob.set_val("geo.b", b)
        record("compute (matrix-free)", timed(prob.run_model))
        dense.set_val("geo.b", b)
        record("compute (dense)", timed(dense.run_model))
        record("full surface vjp", timed(lambda b=b: param.gradient(b, seed)))
        for name in constraints:
            size = int(np.prod(comp.output_set.shape(name)))
            record(f"{name}: evaluation", timed(lambda b=b, name=name: comp.output_set.values(b, name)))
            lin = comp._linearization  # kept by compute at this b
            first = np.zeros(size)
            first[0] = 1.0
            record(f"{name}: first reverse product", timed(lambda lin=lin, n=name, s=first: lin.vjp({n: s})))
            last = first[::-1].copy()
            record(f"{name}: next reverse product", timed(lambda lin=lin, n=name, s=last: lin.vjp({n: s})))
            record(f"{name}: compute_totals ({size} seeds)",
                   timed(lambda name=name: prob.compute_totals(of=["geo." + name], wrt=["geo.b"])))
        if k == 0:
            assert set(comp.pulled) == set(constraints), comp.pulled  # the surface was never pulled back
            for values in rows.values():
                values.clear()
    median = {name: statistics.median(values) for name, values in rows.items()}
    print(f"{param}, {args.repeats} designs, median {'CPU' if args.cpu_time else 'wall'} time:")
    for name, value in median.items():
        print(f"  {name:40s} {1e3 * value:9.2f} ms")
    for name in constraints:
        evaluation = median[f"{name}: evaluation"]
        first = median[f"{name}: first reverse product"]
        print(f"{name}: reverse product with its seed only / one evaluation: first {first / evaluation:.2f}, "
              f"next {median[f'{name}: next reverse product'] / evaluation:.2f} (target <= 1.5); "
              f"first / full surface vjp {first / median['full surface vjp']:.2f}")
    print(f"compute, matrix-free / dense (residuals kept): "
          f"{median['compute (matrix-free)'] / median['compute (dense)']:.2f}")


if __name__ == "__main__":
    main()
