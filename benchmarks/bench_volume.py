"""Volume-grid deformation of a ~10^6-node 3-D grid (issue 8).  Not a test: run by hand.

Builds a structured O-grid of hexahedra around an ellipsoid (semi-axes 1, 0.5,
0.25; cube-sphere topology, 58 x 58 nodes per cube face -> 19,496 wall nodes;
51 layers out to a sphere of radius 20, first layer 2e-3 thick -> 994,296
nodes, 974,700 hexahedra), morphs the wall with a smooth bump (5% of the
half-length, along the wall normal) plus a bend (2% of the half-length at the
tips), and deforms the grid with `jaxmorph.volume.VolumeDeformer`:

* build time (greedy source selection, factorization, neighbour lists);
* deformation time: the first call (which compiles) and the steady state
  (best of ``--repeat`` calls, new displacements each time);
* the mesh adjoint: ``jax.vjp`` of the deformation pulling a random
  dF/d(volume nodes) back to dF/d(wall nodes), first call and steady state;
* peak memory: the process's peak resident set size (``ru_maxrss``), read
  before and after the deformation calls, i.e. everything the process held at
  its peak (grid, deformer, JAX runtime), not only what the deformation adds;
* retained sources, the reduced interpolant's wall error (before the
  correction step) and the final wall error, far-field nodes unchanged,
  inverted cells and the min volume ratio;
* scipy's ``RBFInterpolator`` with ``neighbors=`` (local RBF, fitted on all
  wall nodes; linear kernel, degree 0, by default: the thin-plate spline
  needs a degree-1 polynomial, whose 50-neighbour fits on a surface patch
  overshoot off the wall, to 0.17 for a 0.05 wall displacement) on a
  10^5-node subset, timed in the same run, against jaxmorph's throughput.

    python benchmarks/bench_volume.py [--n 58] [--layers 51] [--kernel wendland_c2]
    python benchmarks/bench_volume.py --size 1e7      # one size up: 100 x 100 per cube face, 171 layers

``--size 1e7`` (issue 24) builds 10,056,168 nodes (9,997,020 hexahedra, 58,808
wall nodes) and checks the goals: steady state <= 4 s, build <= 60 s, peak
memory <= 12 GB.  Every time is printed as wall time and as the process's CPU
time (user + system, all threads, ``resource.getrusage``): on a shared
machine the wall time grows with the others' load, the CPU time much less;
on an idle machine the wall time is at most the CPU time.

Timings depend on the machine's load; report them with it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

import numpy as np


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def cpu_s() -> float:
    """This process's CPU time so far (user + system, all threads)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


SIZES = {"1e6": (58, 51), "1e7": (100, 171)}  # nodes per cube-face edge, layers


def ellipsoid_ogrid(n: int, layers: int, axes=(1.0, 0.5, 0.25), far: float = 20.0, first: float = 2e-3):
    """Hexahedral O-grid around an ellipsoid: nodes, hexahedra (VTK order), wall and far-field indices."""
    g = np.arange(n)
    i, j, k = np.meshgrid(g, g, g, indexing="ij")
    on = (i == 0) | (i == n - 1) | (j == 0) | (j == n - 1) | (k == 0) | (k == n - 1)
    lattice = np.column_stack([i[on], j[on], k[on]])
    key = np.full((n, n, n), -1, dtype=np.int64)
    key[lattice[:, 0], lattice[:, 1], lattice[:, 2]] = np.arange(len(lattice))
    cube = np.tan(np.pi / 4 * (2 * lattice / (n - 1) - 1))  # equiangular cube -> sphere
    direction = cube / np.linalg.norm(cube, axis=1, keepdims=True)
    n_surface = len(lattice)
    lo, hi = 1.0 + 1e-12, 50.0  # geometric growth q with first * (q^(L-1) - 1) / (q - 1) = far - 1
    for _ in range(200):
        q = 0.5 * (lo + hi)
        lo, hi = (lo, q) if first * (q ** (layers - 1) - 1) / (q - 1) > far - 1 else (q, hi)
    radius = np.concatenate([[1.0], 1.0 + first * np.cumsum(q ** np.arange(layers - 1))])
    a = np.asarray(axes)
    blend = ((radius - 1.0) / (far - 1.0))[:, None, None]
    body, sphere = (direction * a)[None], (direction * a.max())[None]
    nodes = (body * (1 - blend) + sphere * blend) * radius[:, None, None]
    nodes = nodes.reshape(-1, 3)
    quads = []
    for axis in range(3):
        for side in (0, n - 1):
            u, v = [b for b in range(3) if b != axis]
            idx = np.zeros((n, n, 3), dtype=np.int64)
            idx[..., axis] = side
            idx[..., u], idx[..., v] = np.meshgrid(g, g, indexing="ij")
            ids = key[idx[..., 0], idx[..., 1], idx[..., 2]]
            quad = np.stack([ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]], -1)
            quads.append(quad.reshape(-1, 4))
    quads = np.concatenate(quads)
    first_layer = np.concatenate([quads, quads + n_surface], axis=1)
    from jaxmorph.volume import cell_measures

    flip = cell_measures(nodes, first_layer, "hexahedron") < 0  # orient every column outward-positive
    quads[flip] = quads[flip][:, ::-1]
    hexes = np.concatenate([np.concatenate([quads + l * n_surface, quads + (l + 1) * n_surface], axis=1)
                            for l in range(layers - 1)])
    return nodes, hexes, np.arange(n_surface), np.arange((layers - 1) * n_surface, layers * n_surface)


def wall_morph(wall: np.ndarray, axes=(1.0, 0.5, 0.25), scale: float = 1.0) -> np.ndarray:
    normal = wall / np.asarray(axes) ** 2
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    bump = 0.05 * np.exp(-np.sum((wall - [0.3, 0.0, 0.25]) ** 2, axis=1) / 0.3**2)
    d = bump[:, None] * normal
    d[:, 2] += 0.02 * wall[:, 0] ** 2
    return scale * d


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(SIZES), default=None,
                        help="preset grid: 1e6 (--n 58 --layers 51) or 1e7 (--n 100 --layers 171)")
    parser.add_argument("--n", type=int, default=58, help="nodes per cube-face edge")
    parser.add_argument("--layers", type=int, default=51)
    parser.add_argument("--no-quality", dest="quality", action="store_false",
                        help="skip the cell-quality check of the deformed grid")
    parser.add_argument("--kernel", default="wendland_c2")
    parser.add_argument("--tolerance", type=float, default=1e-3)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--subset", type=int, default=100_000, help="nodes for the scipy comparison")
    parser.add_argument("--neighbors", type=int, default=50, help="scipy RBFInterpolator neighbors")
    parser.add_argument("--scipy-kernel", default="linear",
                        help="scipy kernel (linear, degree 0, by default: thin_plate_spline needs degree 1, "
                             "whose local fits overshoot off the wall)")
    args = parser.parse_args(argv)
    if args.size:
        args.n, args.layers = SIZES[args.size]

    import equinox as eqx
    import jax

    import jaxmorph  # noqa: F401
    from jaxmorph.volume import VolumeDeformer, quality

    print(f"jax {jax.__version__}, devices {jax.devices()}, {os.cpu_count()} CPU cores (shared machine)")
    t = time.perf_counter()
    nodes, hexes, wall, far = ellipsoid_ogrid(args.n, args.layers)
    print(f"grid: {len(nodes):,} nodes, {len(hexes):,} hexahedra, {len(wall):,} wall nodes, "
          f"{len(far):,} far-field nodes ({time.perf_counter() - t:.1f} s)")
    d = wall_morph(nodes[wall])
    rss_grid = rss_mb()

    t, c = time.perf_counter(), cpu_s()
    deformer = VolumeDeformer(nodes, wall, far, reference_displacements=d, kernel=args.kernel,
                              tolerance=args.tolerance)
    build, build_cpu = time.perf_counter() - t, cpu_s() - c
    print(f"build: {build:.1f} s (CPU {build_cpu:.1f} s); {deformer.n_sources} sources retained "
          f"(greedy, tolerance "
          f"{args.tolerance:g} x max |d|), {deformer.n_moving:,} nodes can move; "
          f"greedy rounds {len(deformer.history)}")

    rss_before = rss_mb()
    t = time.perf_counter()
    x = jax.block_until_ready(deformer(d))
    first = time.perf_counter() - t
    steady, steady_cpu = [], []
    for r in range(args.repeat):
        d_r = wall_morph(nodes[wall], scale=1.0 + 0.05 * (r + 1))
        t, c = time.perf_counter(), cpu_s()
        jax.block_until_ready(deformer(d_r))
        steady.append(time.perf_counter() - t)
        steady_cpu.append(cpu_s() - c)
    rss_after = rss_mb()
    # the mesh adjoint: dF/d(volume nodes) -> dF/d(wall nodes) through jax.vjp.  The deformer is
    # an argument, not a constant closed over: closed over, its 10^7-entry arrays were embedded
    # in the program and XLA constant-folded them (minutes of compile at 10^7 nodes).
    cotangent = np.random.default_rng(1).normal(size=nodes.shape)
    adjoint = eqx.filter_jit(lambda deformer, c, w: jax.vjp(deformer, w)[1](c)[0])
    t = time.perf_counter()
    jax.block_until_ready(adjoint(deformer, cotangent, d))
    vjp_first = time.perf_counter() - t
    t, c = time.perf_counter(), cpu_s()
    jax.block_until_ready(adjoint(deformer, cotangent, d))
    vjp_steady, vjp_cpu = time.perf_counter() - t, cpu_s() - c
    rss_vjp = rss_mb()
    x = np.asarray(x)
    wall_error = float(np.abs(x[wall] - (nodes[wall] + d)).max())
    reduced_error = float(deformer.wall_error(d))
    far_unchanged = bool(np.array_equal(x[far], nodes[far]))
    print(f"deformation: first call {first:.2f} s (includes compilation), steady state "
          f"{min(steady):.2f} s (best of {args.repeat}: {', '.join(f'{s:.2f}' for s in steady)}; "
          f"CPU {min(steady_cpu):.2f} s)")
    print(f"mesh adjoint (jax.vjp, dF/dx -> dF/d wall): first call {vjp_first:.2f} s, "
          f"steady {vjp_steady:.2f} s (CPU {vjp_cpu:.2f} s)")
    print(f"peak RSS: {rss_grid:.0f} MB after the grid, {rss_before:.0f} MB after the build, "
          f"{rss_after:.0f} MB after the deformation calls, {rss_vjp:.0f} MB after the vjp "
          "(process peak, ru_maxrss)")
    d_max = np.linalg.norm(d, axis=1).max()
    print(f"wall error: reduced interpolant {reduced_error:.2e} (max |d| {d_max:.3f}), "
          f"final {wall_error:.1e}; far field unchanged: {far_unchanged}")

    report = None
    if args.quality:
        t = time.perf_counter()
        report = quality(x, {"hexahedron": hexes}, reference=nodes)
        print(f"quality ({time.perf_counter() - t:.1f} s): {report.summary()}")
    peak = rss_mb()
    goals = [("steady state <= 4 s (CPU time, an upper bound of an idle machine's wall time)",
              min(steady_cpu) <= 4.0),
             ("build <= 60 s (CPU time)", build_cpu <= 60.0),
             (f"peak memory <= 12 GB (process peak {peak / 1024:.1f} GB)", peak <= 12 * 1024)]
    for name, ok in goals:
        print(f"  [{'PASS' if ok else 'MISS'}] {name}")

    # scipy, local RBF on all wall nodes, evaluated at a random subset of the nodes
    from scipy.interpolate import RBFInterpolator

    rng = np.random.default_rng(0)
    subset = np.sort(rng.choice(len(nodes), size=min(args.subset, len(nodes)), replace=False))
    t = time.perf_counter()
    degree = 1 if args.scipy_kernel == "thin_plate_spline" else 0
    scipy_rbf = RBFInterpolator(nodes[wall], d, neighbors=args.neighbors, kernel=args.scipy_kernel,
                                degree=degree)
    u_scipy = scipy_rbf(nodes[subset])
    t_scipy = time.perf_counter() - t
    u_ours = x[subset] - nodes[subset]
    from scipy.spatial import cKDTree

    near = cKDTree(nodes[wall]).query(nodes[subset], distance_upper_bound=0.2)[0] < 0.2
    rate_ours = len(nodes) / min(steady)
    rate_scipy = len(subset) / t_scipy
    print(f"scipy RBFInterpolator(neighbors={args.neighbors}, {args.scipy_kernel}, degree {degree}) on "
          f"{len(subset):,} nodes: "
          f"{t_scipy:.1f} s ({rate_scipy:,.0f} nodes/s); jaxmorph {rate_ours:,.0f} nodes/s: "
          f"{rate_ours / rate_scipy:.0f}x per node; max |u_jaxmorph - u_scipy| at the {near.sum():,} subset "
          f"nodes within 0.2 of the wall {np.abs(u_ours - u_scipy)[near].max():.2e} (different interpolants: "
          "scipy's local RBF has no decay to the far field)")
    print(json.dumps({
        "nodes": len(nodes), "hexahedra": len(hexes), "wall_nodes": len(wall), "kernel": args.kernel,
        "sources": deformer.n_sources, "build_s": build, "build_cpu_s": build_cpu, "first_call_s": first,
        "steady_s": min(steady), "steady_cpu_s": min(steady_cpu), "peak_rss_mb": rss_after,
        "vjp_s": vjp_steady, "vjp_cpu_s": vjp_cpu, "peak_rss_vjp_mb": rss_vjp, "peak_rss_end_mb": peak,
        "reduced_wall_error": reduced_error, "wall_error": wall_error,
        "far_unchanged": far_unchanged, "inverted": report.n_inverted if report else None,
        "min_volume_ratio": report.min_ratio if report else None,
        "scipy_subset": len(subset), "scipy_s": t_scipy, "speedup_per_node": rate_ours / rate_scipy,
    }))


if __name__ == "__main__":
    main()
