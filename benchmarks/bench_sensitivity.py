"""Benchmark of the sensitivities of a `Parameterization` (issue #9).  Not a test: run it by hand.

The model: the real U-bend duct ``tests/data/ubend2.stp`` (4 untrimmed
B-spline faces sharing edges), its surface meshed with gmsh (PyPI ``gmsh``),
G0 repair on, the surface grid projected once.  Two design spaces, in the
paper's duct layout:

* 12 DoF: 4 global inverse-multiquadric handles off the surface, 3 DoF each;
* 102 DoF: the same 4 plus 30 local Wendland-C2 handles on the surface (a
  second morph step), 3 DoF each.

The inlet and outlet are held by fixed handles at their edges' control points.
Timed in the same run, steady state (after compilation), median of repeats:

* ``surface_nodes(b)``: one evaluation of the whole pipeline;
* ``gradient(b, dFdx)``: the adjoint chaining (``jax.vjp``) -- target <= 3x
  one evaluation, flat in the number of DoFs;
* ``jacobian(b)``: ``jax.jacfwd``, against central finite differences
  (2 evaluations per DoF, measured as that many timed evaluations) --
  target <= 0.1x for 102 DoFs.

    python benchmarks/bench_sensitivity.py [--size 0.1] [--repeats 5] [--cpu-time] [--one-core]

On a machine shared with other jobs, process CPU time (``--cpu-time``) is
steadier than the wall clock, but it also counts threads that busy-wait.
jaxlib's LAPACK kernels (the LU solves of the RBF fits and of the G0
spreading) call scipy's OpenBLAS, whose pool threads spin while they wait:
with the 102 (or 306) right-hand sides of the jacobian's tangents they go
parallel, and while the other core was busy the same compiled jacobian
measured 110-140 ms instead of 19 ms (an evaluation, with 3 right-hand
sides, stayed at 2-4 ms).  So the script runs OpenBLAS on one thread unless
``OPENBLAS_NUM_THREADS`` is set; XLA's own threads are left alone.
``--one-core`` pins the whole process to one CPU instead (set before JAX
starts).
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy / scipy load OpenBLAS
if __name__ == "__main__" and "--one-core" in sys.argv[1:]:
    # before JAX starts its thread pool: XLA sizes it from the CPUs this process may use
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import grid_cases  # noqa: E402

import jaxmorph as jm  # noqa: E402
from jaxmorph.design import Parameterization  # noqa: E402

CLOCK = time.perf_counter


def _timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = CLOCK()
        out = fn()
        getattr(out, "block_until_ready", lambda: None)()
        times.append(CLOCK() - t)
    return statistics.median(times)


def _design(brep, n_local: int, seed: int = 0):
    lo, hi = (np.asarray(a) for a in brep.bounding_box())
    size = float(np.linalg.norm(hi - lo))
    centre = 0.5 * (lo + hi)
    # fixed handles: the control points of the open ends (edges bounding one face)
    shared = set(brep.shared_edges())
    ends = [np.asarray(e.curve.control_points) for i, e in enumerate(brep.edges)
            if i not in shared and e.curve is not None and not e.degenerate]
    fixed = np.unique(np.round(np.concatenate(ends), 12), axis=0)
    half = 0.5 * (hi - lo)
    global_h = np.array([centre + half * np.array(s) for s in
                         ([0.6, 0.0, 0.9], [-0.6, 0.0, 0.9], [0.0, 0.6, -0.9], [0.0, -0.6, -0.9])])
    steps = [jm.MorphStep(global_h, "inverse_multiquadric", sigma=0.5 * size, fixed=fixed)]
    dofs = [jm.Dof(0, k, d, scale=0.01 * size) for k in range(4) for d in "xyz"]
    if n_local:
        rng = np.random.default_rng(seed)
        pts = []
        faces = brep.faces
        for k in range(n_local):
            s = faces[k % len(faces)].surface
            (u0, u1), (v0, v1) = s.domain
            u, v = rng.uniform(0.2, 0.8, 2)
            pts.append(np.asarray(s.evaluate(u0 + u * (u1 - u0), v0 + v * (v1 - v0))))
        steps.append(jm.MorphStep(np.array(pts), "wendland_c2", sigma=0.25 * size, fixed=fixed))
        dofs += [jm.Dof(1, k, d, scale=0.003 * size) for k in range(n_local) for d in "xyz"]
    return jm.DesignSpace(steps, dofs)


def _measure(param, b, g, repeats: int):
    """Compile times, then steady times of one evaluation, gradient, jacobian and central FD."""
    compile_s = {}
    for name, fn in (("eval", lambda: param.surface_nodes(b)),
                     ("grad", lambda: param.gradient(b, g)),
                     ("jac", lambda: param.jacobian(b))):
        print(f"  compiling {name} ...", flush=True)
        t = time.perf_counter()
        fn().block_until_ready()
        compile_s[name] = time.perf_counter() - t
    t_eval = _timed(lambda: param.surface_nodes(b), repeats)
    t_grad = _timed(lambda: param.gradient(b, g), repeats)
    t_jac = _timed(lambda: param.jacobian(b), repeats)
    # central differences: 2 evaluations per DoF, timed on 4 DoFs and scaled
    t_fd = _timed(lambda: [param.surface_nodes(b + 1e-4 * e).block_until_ready()
                           for e in np.eye(param.size)[:4] for _ in (0, 1)], 1) * param.size / 4
    return compile_s, t_eval, t_grad, t_jac, t_fd


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=float, default=None,
                        help="gmsh element size (default: 1/60 of the diagonal)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cpu-time", action="store_true",
                        help="time with the process's CPU time instead of the wall clock (steadier on a "
                             "machine shared with other jobs)")
    parser.add_argument("--one-core", action="store_true",
                        help="run on one CPU only (set when the script starts; see the module docstring)")
    args = parser.parse_args(argv)
    global CLOCK
    if args.cpu_time:
        CLOCK = time.process_time
    print(f"clock: {'process CPU time' if args.cpu_time else 'wall'}, "
          f"CPUs: {len(os.sched_getaffinity(0))}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")

    step_file = ROOT / "tests" / "data" / "ubend2.stp"
    brep = jm.read_step(step_file)
    diag = float(brep.diagonal)
    mesh = grid_cases.gmsh_surface_mesh(step_file, args.size or diag / 60)
    print(f"ubend2: {len(brep.faces)} faces, {brep.n_control_points()} control points, "
          f"{mesh.nodes.shape[0]} surface nodes")
    rng = np.random.default_rng(1)
    rows = []
    for n_local in (0, 30):
        design = _design(brep, n_local)
        t = time.perf_counter()
        param = Parameterization(brep, design, repair="g0", surface_grid=mesh.nodes)
        setup = time.perf_counter() - t
        b = rng.uniform(-1.0, 1.0, param.size)
        g = rng.normal(size=mesh.nodes.shape)
        compile_s, t_eval, t_grad, t_jac, t_fd = _measure(param, b, g, args.repeats)
        gap = jm.continuity(param.brep(b)).max_g0_relative
        rows.append((param.size, setup, compile_s, t_eval, t_grad, t_jac, t_fd, gap))
        print(f"\n{param}: set-up {setup:.1f} s, compile eval/grad/jac "
              f"{compile_s['eval']:.1f}/{compile_s['grad']:.1f}/{compile_s['jac']:.1f} s, "
              f"max G0 gap after repair {gap:.1e} of the diagonal")
        print(f"  surface_nodes(b)   {t_eval * 1e3:9.2f} ms")
        print(f"  gradient(b, dFdx)  {t_grad * 1e3:9.2f} ms   = {t_grad / t_eval:5.2f} x one evaluation "
              "(target <= 3)")
        print(f"  jacobian(b)        {t_jac * 1e3:9.2f} ms   = {t_jac / t_eval:5.2f} evaluations")
        print(f"  central FD ({2 * param.size} evals) {t_fd * 1e3:9.2f} ms   jacobian / FD = "
              f"{t_jac / t_fd:6.3f} (target <= 0.1)")
    print("\nDoFs  gradient/eval  jacobian/FD")
    for n, _, _, t_eval, t_grad, t_jac, t_fd, _ in rows:
        print(f"{n:4d}  {t_grad / t_eval:13.2f}  {t_jac / t_fd:11.3f}")


if __name__ == "__main__":
    main()
