"""Benchmark of the CFD surface grid (issue 7).  Not a test: run it by hand.

A gmsh surface mesh of the cadquery wing-body (about 10^5 nodes) is
projected onto the B-Rep, and OpenCASCADE's ``GeomAPI_ProjectPointOnSurf``
(initialised once per face) projects 10^3 of its nodes in the same run:

* jaxmorph, first call (compilation included) and steady state, per node;
* OCC per node, on the node's own face only (a lower bound of its cost: OCC
  has no face preselection) and on every face, with the accuracy of both;
* the node update after a morph (jitted ``update(morph_brep(b))`` and the
  update alone), steady state; and after a morph of the wing's root that
  ``jaxmorph.Retrim`` re-trims on the fixed body (parametric adaptation of
  the body, skin and strip).

* issue 21: a wing with 510 control points along the span
  (``tests/wing_cases.dense_wing``: skin 83 x 510, trailing-edge strip
  2 x 510, two planar caps) and a structured 4+2-block grid of 51,204
  nodes on it whose interface nodes are stored once per block: first call
  (compilation included: every case starts after ``jax.clear_caches()``)
  and steady state beside the gmsh grid's per-node time, and beside the OCC
  loop over every face, estimated from ``--occ-dense`` nodes (OCC takes
  tens of milliseconds per node on the 83 x 510 skin).

    python benchmarks/bench_grid.py [--size 0.0118] [--occ 1000] [--occ-dense 100] [--repeats 5]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
from OCP.gp import gp_Pnt

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import grid_cases  # noqa: E402
import models  # noqa: E402

import jaxmorph as jm  # noqa: E402
from jaxmorph.grid import project_surface_grid  # noqa: E402
from jaxmorph.io import surface_to_occ  # noqa: E402


def steady(fn, repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return first, min(times), float(np.median(times))




def _occ_projectors(brep) -> list:
    """One OCC point-on-surface projector per face, initialized once."""
    occ = []
    for face in brep.faces:
        s = surface_to_occ(face.surface)
        proj = GeomAPI_ProjectPointOnSurf()
        proj.Init(s, *s.Bounds())
        occ.append(proj)
    return occ

def _time_projection(brep, nodes, repeats: int):
    """The grid, the first call's time (compilation included, caches cleared) and the best steady time."""
    jax.clear_caches()
    t0 = time.perf_counter()
    grid = project_surface_grid(brep, nodes, progress=False)
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(max(1, repeats // 2)):
        t0 = time.perf_counter()
        grid = project_surface_grid(brep, nodes, progress=False)
        warm.append(time.perf_counter() - t0)
    return grid, cold, min(warm)

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=float, default=0.0118, help="gmsh element size (0.0118: ~1e5 nodes)")
    ap.add_argument("--occ", type=int, default=1000, help="nodes projected by OCC")
    ap.add_argument("--occ-dense", type=int, default=100, help="nodes projected by OCC on the dense wing")
    ap.add_argument("--sections", type=int, default=510, help="sections (control points) of the dense wing")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        step = grid_cases.wing_body_step(Path(tmp) / "wing_body.step")
        brep = jm.read_step(step)
        t0 = time.perf_counter()
        mesh = grid_cases.gmsh_surface_mesh(step, args.size)
    nodes = mesh.nodes
    n = nodes.shape[0]
    diag = float(brep.diagonal)
    print(f"wing-body: {len(brep.faces)} faces, gmsh mesh of {n} nodes, {mesh.triangles.shape[0]} "
          f"triangles ({time.perf_counter() - t0:.1f} s to mesh)")
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; shared machine, timings are noisy\n")

    # -- projection --------------------------------------------------------------------------
    grid, cold, warm = _time_projection(brep, nodes, args.repeats)
    inner = mesh.dim == 2
    print(f"projection, jaxmorph: first call {cold:.2f} s ({1e6 * cold / n:.1f} us/node, compilation "
          f"included), steady {warm:.2f} s ({1e6 * warm / n:.2f} us/node)")
    print(f"  residuals (of the diagonal): interior max {grid.residual[inner].max():.1e}, "
          f"joint nodes ({int(grid.joint.sum())}) max {grid.residual[grid.joint].max():.1e}")

    rng = np.random.default_rng(0)
    sel = rng.choice(n, min(args.occ, n), replace=False)
    occ = _occ_projectors(brep)
    ours = grid.residual[sel] * diag
    t0 = time.perf_counter()
    own = np.full(sel.size, np.inf)
    for k, i in enumerate(sel):
        proj = occ[grid.face[i]]
        proj.Perform(gp_Pnt(*nodes[i]))
        if proj.NbPoints():
            own[k] = proj.LowerDistance()
    t_own = (time.perf_counter() - t0) / sel.size
    t0 = time.perf_counter()
    every = np.full(sel.size, np.inf)
    for k, i in enumerate(sel):
        p = gp_Pnt(*nodes[i])
        for proj in occ:
            proj.Perform(p)
            if proj.NbPoints():
                every[k] = min(every[k], proj.LowerDistance())
    t_all = (time.perf_counter() - t0) / sel.size
    found = np.isfinite(own)
    print(f"projection, OCC GeomAPI_ProjectPointOnSurf on {sel.size} nodes: {1e6 * t_own:.0f} us/node "
          f"on the node's face, {1e6 * t_all:.0f} us/node on all {len(occ)} faces")
    gap = own[found] - ours[found]
    print(f"  accuracy: OCC - jaxmorph distance on the node's face: max {gap.max():+.1e}, "
          f"min {gap.min():+.1e} ({int((~found).sum())} nodes without an OCC foot); "
          f"OCC on all faces is nearer than jaxmorph for {int(np.sum(every < ours - 1e-12 * diag))} nodes")
    print(f"  speed-up per node (steady): {t_own / (warm / n):.0f}x against OCC on the node's face, "
          f"{t_all / (warm / n):.0f}x against OCC on all faces (first call: {t_own / (cold / n):.0f}x / "
          f"{t_all / (cold / n):.0f}x); target >= 50x\n")

    dense_wing(args, warm / n)

    # -- update after a morph --------------------------------------------------------------------
    morph = models.three_handle_morph(brep)
    b = jnp.asarray(rng.normal(size=9) * 0.05)
    pipeline = jax.jit(lambda b: grid.update(jm.morph_brep(brep, morph, [jnp.reshape(b, (3, 3))])))
    first, best, median = steady(lambda: pipeline(b), args.repeats)
    print(f"update after a morph, {n} nodes: jit(update(morph_brep(b))) first {first:.2f} s, steady "
          f"best {1e3 * best:.1f} ms, median {1e3 * median:.1f} ms")
    morphed = jm.morph_brep(brep, morph, [jnp.reshape(b, (3, 3))])
    alone = jax.jit(lambda m: grid.update(m, adapt=()))
    first, best, median = steady(lambda: alone(morphed), args.repeats)
    print(f"  the update alone (morphed B-Rep given): best {1e3 * best:.1f} ms, median {1e3 * median:.1f} ms;"
          f" target <= 100 ms")
    # a morph of the wing at its root, re-trimmed on the fixed body by jaxmorph.Retrim
    retrim = jm.Retrim(brep, [0])
    reference = retrim.reference
    grid_rt = project_surface_grid(reference, nodes, progress=False)
    handles = np.array([[0.0, 0.35, 0.0], [1.0, 0.35, 0.0], [0.5, 0.0, 0.0], [0.25, 1.0, 0.03],
                        [0.95, 1.0, 0.03]])
    root = jm.MultiStepMorph([jm.MorphStep(handles, "wendland_c2", 1.8)])
    d = jnp.asarray(rng.uniform(-1.0, 1.0, handles.shape) * 0.05)
    full = jax.jit(lambda d: grid_rt.update(retrim(jm.morph_brep(reference, root, [d], deformable=(1, 2, 3))),
                                            adapt=(0, 1, 2)))
    first, best, median = steady(lambda: full(d), args.repeats)
    print(f"morph + Retrim + update (faces 0-2 adapted, {int(np.sum(grid_rt.pair_face <= 2))} node "
          f"parameters): first {first:.2f} s, steady best {1e3 * best:.1f} ms, median {1e3 * median:.1f} ms")
    morphed = jm.morph_brep(reference, root, [d], deformable=(1, 2, 3))
    retrimmed = eqx.filter_jit(lambda r, m: r(m))(retrim, morphed)
    adapted = jax.jit(lambda m: grid_rt.update(m, adapt=(0, 1, 2)))
    first, best, median = steady(lambda: adapted(retrimmed), args.repeats)
    print(f"  the update alone (re-trimmed B-Rep given): best {1e3 * best:.1f} ms, median "
          f"{1e3 * median:.1f} ms; target <= 100 ms")

def occ_loop(brep, nodes):
    """Nearest foot of every node over every face by OCC (projectors made once): (seconds, distances)."""
    occ = _occ_projectors(brep)
    out = np.full(nodes.shape[0], np.inf)
    t0 = time.perf_counter()
    for k, x in enumerate(nodes):
        p = gp_Pnt(*x)
        for proj in occ:
            proj.Perform(p)
            if proj.NbPoints():
                out[k] = min(out[k], proj.LowerDistance())
    return time.perf_counter() - t0, out


def dense_wing(args, gmsh_per_node: float):
    """Issue 21: 510 control points along the span, a 5e4-node multi-block grid."""
    import wing_cases

    t0 = time.perf_counter()
    brep, skin, strip = wing_cases.dense_wing(args.sections)
    nodes, starts = wing_cases.multiblock_grid(brep, skin, strip)
    n = nodes.shape[0]
    nets = " + ".join(f"{a}x{b}" for a, b in (f.surface.control_points.shape[:2] for f in brep.faces))
    print(f"dense wing (issue 21): {len(brep.faces)} faces, control nets {nets}; {starts.size}-block "
          f"grid of {n} nodes ({time.perf_counter() - t0:.1f} s to build)")
    grid, cold, warm = _time_projection(brep, nodes, args.repeats)
    back = np.linalg.norm(np.asarray(grid.update(brep)) - nodes, axis=1).max() / grid.size
    print(f"projection, jaxmorph: first call {cold:.2f} s ({1e6 * cold / n:.1f} us/node, compilation "
          f"included), steady {warm:.2f} s ({1e6 * warm / n:.2f} us/node: {warm / n / gmsh_per_node:.2f}x "
          f"the gmsh grid's {1e6 * gmsh_per_node:.2f} us/node; target <= 2x)")
    print(f"  {grid.coincident_groups} coincident groups, {int(grid.joint.sum())} joint nodes, max residual "
          f"{grid.residual.max():.1e}; b = 0 gives the nodes back to {back:.1e} of the size")
    rng = np.random.default_rng(0)
    sel = rng.choice(n, min(args.occ_dense, n), replace=False)
    t_occ, dist = occ_loop(brep, nodes[sel])
    per = t_occ / sel.size
    total = per * n
    gap = np.abs(dist - grid.residual[sel] * grid.size).max() / grid.size
    print(f"projection, OCC on every face, {sel.size} nodes: {1e3 * per:.1f} ms/node, so about {total:.0f} s "
          f"for the grid (estimated from the {sel.size} nodes); distances agree with jaxmorph's to "
          f"{gap:.1e} of the size")
    print(f"  speed-up against the OCC loop: first call {total / cold:.0f}x, steady {total / warm:.0f}x; "
          f"target >= 100x on the first call\n")


if __name__ == "__main__":
    main()
