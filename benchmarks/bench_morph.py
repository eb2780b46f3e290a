"""Benchmark of the two-step morph (issue #4).  Not a test: run it by hand.

Fits and applies a two-step morph -- 4 global inverse-multiquadric handles,
then 30 local Wendland-C2 handles -- to 2 x 10^5 control points (the scale of
a wing-body model), and times in the same run:

* the jitted steady state of b -> displaced control points (102 DoFs: 3 per handle);
* ``jax.jacfwd`` of all displaced control points with respect to the 102 DoFs;
* the same two interpolations with ``scipy.interpolate.RBFInterpolator``
  (fit + evaluate, step after step), the reference.

    python benchmarks/bench_morph.py [--points 200000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.interpolate import RBFInterpolator as ScipyRBF

import jaxmorph as jm


def best_time(fn, repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return first, best


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    points = jnp.asarray(rng.uniform(0, 1, (args.points, 3)) * [4.0, 1.0, 0.3])
    global_h = np.array([[-1, -1, -1], [5, -1, -1], [-1, 2, 1], [5, 2, 1.0]])
    local_h = rng.uniform(0, 1, (30, 3)) * [4.0, 1.0, 0.3]
    steps = [jm.MorphStep(global_h, "inverse_multiquadric", 3.0),
             jm.MorphStep(local_h, "wendland_c2", 0.8)]
    morph = jm.MultiStepMorph(steps)
    dofs = [jm.Dof(s, h, axis, scale=0.05) for s, n in ((0, 4), (1, 30)) for h in range(n)
            for axis in "xyz"]
    space = jm.DesignSpace(morph, dofs)
    b = jnp.asarray(rng.normal(size=space.size))

    apply = jax.jit(lambda b: morph(points, space.displacements(b)).points)
    jac = jax.jit(jax.jacfwd(lambda b: morph(points, space.displacements(b)).points))
    first_apply, t_apply = best_time(lambda: apply(b), args.repeats)
    first_jac, t_jac = best_time(lambda: jac(b), max(1, args.repeats // 2))

    # scipy reference: the same two steps, fitted and evaluated in turn
    deltas = [np.asarray(d) for d in space.displacements(b)]
    pts = np.asarray(points)

    def scipy_morph():
        x = pts.copy()
        h2 = local_h.copy()
        f1 = ScipyRBF(global_h, deltas[0], kernel="inverse_multiquadric", epsilon=1 / 3.0, degree=-1)
        x = x + f1(x)
        h2 = h2 + f1(h2)
        # scipy has no Wendland kernel: the same cost class with a global kernel of its own
        f2 = ScipyRBF(h2, deltas[1], kernel="inverse_multiquadric", epsilon=1 / 0.8, degree=-1)
        return x + f2(x)

    t0 = time.perf_counter()
    scipy_morph()
    t_scipy = time.perf_counter() - t0
    check = np.asarray(MultiStepMorph_ref := jm.MultiStepMorph(
        [steps[0], jm.MorphStep(local_h, "inverse_multiquadric", 0.8)])(points, deltas).points)
    dev = float(np.abs(check - scipy_morph()).max())
    del MultiStepMorph_ref

    print(f"two-step morph (4 + 30 handles, {space.size} DoFs) of {args.points:,} control points")
    print(f"  apply (fit both steps + evaluate)  {t_apply * 1e3:8.1f} ms   (first call {first_apply:.2f} s)")
    print(f"  jacfwd, {space.size} DoFs              {t_jac * 1e3:8.1f} ms   (first call {first_jac:.2f} s)")
    print(f"  scipy RBFInterpolator, same steps  {t_scipy * 1e3:8.1f} ms   "
          f"(ratio scipy / jaxmorph apply {t_scipy / t_apply:.1f}x; max deviation {dev:.1e})")
    print(f"  [{'PASS' if t_apply <= 0.05 else 'MISS'}] apply <= 50 ms")
    print(f"  [{'PASS' if t_jac <= 1.0 else 'MISS'}] jacfwd of all control points <= 1 s")


if __name__ == "__main__":
    main()
