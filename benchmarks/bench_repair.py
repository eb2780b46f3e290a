"""Benchmark of the G0 repair (issue #5).  Not a test: run it by hand.

The model: a 30-sided prism made with cadquery (30 side faces + 2 caps, 32
faces), every face refined to bicubic with uniform knots so that the model
holds about 10^5 control points.  A smooth two-handle morph plus a
non-affine random move of the side faces' control points opens gaps; the
G0 repair closes them.  Timed in the same run:

* set-up (test points, basis rows, Gamma, pseudo-inverses; once per model);
* the jitted repair, steady state (precomputed basis rows and factorization);
* the same repair when the basis rows and the pseudo-inverses are computed
  again at every call (what an implementation without the precomputation
  pays per iteration): ``build_problem`` for every face + the jitted repair.

    python benchmarks/bench_repair.py [--side 56] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import cadquery as cq
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxmorph as jm
from jaxmorph.io import brep_from_occ
from jaxmorph.nurbs import elevated_knot_vector, refine_surface
from jaxmorph.repair._setup import build_problem, sides_of


def _uniform(surface, n_u: int, n_v: int):
    """The same surface, bicubic, on uniform knots giving n_u x n_v control points."""
    s = surface.clamped()
    ku = elevated_knot_vector(s.knot_vector_u, max(0, 3 - s.degree_u))
    kv = elevated_knot_vector(s.knot_vector_v, max(0, 3 - s.degree_v))
    from jaxmorph.repair._setup import _insert_values

    (u0, u1), (v0, v1) = s.domain
    ku = _insert_values(ku, np.linspace(u0, u1, n_u - ku.n + 2)[1:-1])
    kv = _insert_values(kv, np.linspace(v0, v1, n_v - kv.n + 2)[1:-1])
    return refine_surface(s, ku, kv)


def model(side: int):
    prism = cq.Workplane().polygon(30, 2.0).extrude(0.6).val()
    brep = brep_from_occ(prism.wrapped, name="30-sided prism")
    surfaces = []
    for f in brep.faces:
        cap = f.surface.control_points.shape[:2] == (2, 2) and f.is_trimmed
        surfaces.append(_uniform(f.surface, side // 2 if cap else side, side // 2 if cap else side))
    return brep.with_surfaces(surfaces)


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
    parser.add_argument("--side", type=int, default=56, help="control points per side face direction")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)

    ref = model(args.side)
    n_cp = ref.n_control_points()
    diag = float(ref.diagonal)
    print(f"model: {len(ref.faces)} faces, {n_cp} control points, diagonal {diag:.3g}")

    t0 = time.perf_counter()
    repair = jm.G0Repair(ref, refine=False)
    setup = time.perf_counter() - t0
    print(f"set-up: {setup:.1f} s, {sum(repair.n_test_points)} test points, "
          f"Gamma {sum(int(np.asarray(b.g_mask).sum()) for b in repair.buckets)} control points, "
          f"{len(repair.buckets)} groups of faces of similar size")

    lo, hi = (np.asarray(a) for a in ref.bounding_box())
    handles = np.array([lo, hi])
    morph = jm.MultiStepMorph([jm.MorphStep(handles, "inverse_multiquadric", 2.0)])
    space = jm.DesignSpace(morph, [jm.Dof(0, 0, "z", 0.05), jm.Dof(0, 1, "x", 0.05)])
    moved = jm.morph_brep(ref, morph, space.displacements(jnp.array([1.0, -1.0])))
    rng = np.random.default_rng(0)
    for f in range(len(ref.faces)):  # design-independent extra moves open gaps everywhere
        pts = moved.faces[f].surface.control_points
        moved = eqx.tree_at(lambda b, f=f: b.faces[f].surface.control_points, moved,
                            pts + rng.normal(size=pts.shape) * 2e-3 * diag)

    run = eqx.filter_jit(lambda r, m: r(m))
    first, best = best_time(lambda: run(repair, moved).faces[0].surface.control_points, args.repeats)
    repaired = run(repair, moved)
    before = np.asarray(repair.test_point_gaps(moved)) / diag
    after = np.asarray(repair.test_point_gaps(repaired)) / diag
    caps = np.array([ref.faces[f].surface.control_points.shape[0] < args.side for f in repair.faces])
    print(f"repair (precomputed): first call {first:.2f} s, steady state {best:.3f} s")
    print("largest gap at the test points / diagonal, before -> after repair:")
    print(f"  30 side faces (untrimmed): {before[~caps].max():.2e} -> {after[~caps].max():.2e}")
    print(f"  2 caps (planes trimmed by the 30-gon; random moves are not smooth, so a cap "
          f"cannot follow them): {before[caps].max():.2e} -> {after[caps].max():.2e}")

    surfaces = [f.surface for f in ref.faces]
    offset, start = {}, 0
    curves = {e: ref.edges[e].curve for e in repair.edges}
    for e in repair.edges:
        offset[e] = start
        start += curves[e].control_points.shape[0]

    def without_precomputation():
        for f in repair.faces:  # what the precomputation saves: rows, Gamma, SVD, per face
            sides = sides_of(ref, f, surfaces[f], 4, 24, 4, 3)
            build_problem(f, surfaces[f], sides, offset, curves, repair.rcond, gamma=repair.gamma)
        return run(repair, moved).faces[0].surface.control_points

    t0 = time.perf_counter()
    jax.block_until_ready(without_precomputation())
    slow = time.perf_counter() - t0
    print(f"repair recomputing basis rows and pseudo-inverses at every call: {slow:.2f} s")
    print(f"ratio (without / with precomputation): {slow / best:.0f}x")
    print(f"target: <= 1 s steady state for ~30 faces and 1e5 control points: "
          f"{'met' if best <= 1.0 and n_cp >= 9e4 else 'NOT met'}")


if __name__ == "__main__":
    main()
