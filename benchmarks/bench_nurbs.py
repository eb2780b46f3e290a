"""Benchmark of the NURBS core (issue #2).  Not a test: run it by hand.

Measures in one run, on a bicubic rational 20 x 20 surface with non-uniform
clamped knots:

* jit steady-state evaluation of 10^6 points (``NurbsSurface.evaluate``);
* first derivatives at 10^6 points (``NurbsSurface.derivatives(u, v, 1)``,
  which returns S, S_u, S_v and S_uv);
* OpenCASCADE's ``Geom_BSplineSurface.D0`` called per point from Python at
  10^4 points (the reference);
* the first-call time (trace + compile + one run) of each jitted function.

It prints points/s, the ratio to the OCC loop, and each target from the issue
with PASS/MISS.  Timings are the minimum over ``--repeats`` runs, as wall time
and as the process's CPU time (user + system, all threads): on a shared
machine the wall time grows with the others' load, and the CPU rate is what
a quiet 2-core machine would reach if both cores were kept busy, i.e.
``2 x`` the CPU rate bounds the quiet wall rate from above.

    python benchmarks/bench_nurbs.py [--points 1000000] [--repeats 7] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import tempfile
import time

import jax
import numpy as np

import jaxmorph as jm
from jaxmorph.io import surface_to_occ


def make_surface(rng) -> jm.NurbsSurface:
    n, p = 20, 3
    inner = np.sort(rng.uniform(0.0, 1.0, n - p - 1))
    knots = (0.0,) * (p + 1) + tuple(inner) + (1.0,) * (p + 1)
    grid = np.stack(np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij"), -1)
    points = np.concatenate([grid, 0.1 * rng.normal(size=(n, n, 1))], -1)
    weights = rng.uniform(0.5, 2.0, size=(n, n))
    return jm.NurbsSurface(points, knots, knots, p, p, weights)


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def timed(fn, *args, repeats: int) -> tuple[float, float, float]:
    """(first-call seconds, best steady-state wall seconds, best steady-state CPU seconds)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = best_cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), cpu_s()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, cpu_s() - c0)
    return first, best, best_cpu


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--occ-points", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    surface = make_surface(rng)
    u = jax.numpy.asarray(rng.uniform(0, 1, args.points))
    v = jax.numpy.asarray(rng.uniform(0, 1, args.points))

    evaluate = jax.jit(lambda s, a, b: s.evaluate(a, b))
    first_derivs = jax.jit(lambda s, a, b: s.derivatives(a, b, 1))
    first_eval, t_eval, cpu_eval = timed(evaluate, surface, u, v, repeats=args.repeats)
    first_d1, t_d1, cpu_d1 = timed(first_derivs, surface, u, v, repeats=args.repeats)

    geom = surface_to_occ(surface)
    from OCP.gp import gp_Pnt

    uo = np.asarray(u[: args.occ_points]).tolist()
    vo = np.asarray(v[: args.occ_points]).tolist()
    pnt = gp_Pnt()
    d0 = geom.D0
    t0, c0 = time.perf_counter(), cpu_s()
    occ = []
    for a, b in zip(uo, vo):
        d0(a, b, pnt)
        occ.append(pnt.Coord())
    t_occ, cpu_occ = time.perf_counter() - t0, cpu_s() - c0
    ours = np.asarray(surface.evaluate(np.asarray(uo), np.asarray(vo)))
    max_dev = float(np.abs(ours - np.array(occ)).max())

    rate_eval = args.points / t_eval
    rate_d1 = args.points / t_d1
    rate_occ = args.occ_points / t_occ
    results = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}",
        "points": args.points,
        "values_points_per_s": rate_eval,
        "values_points_per_cpu_s": args.points / cpu_eval,
        "first_derivatives_points_per_cpu_s": args.points / cpu_d1,
        "occ_d0_loop_points_per_cpu_s": args.occ_points / cpu_occ,
        "first_derivatives_points_per_s": rate_d1,
        "occ_d0_loop_points_per_s": rate_occ,
        "values_vs_occ_ratio": rate_eval / rate_occ,
        "first_derivatives_vs_occ_ratio": rate_d1 / rate_occ,
        "first_call_values_s": first_eval,
        "first_call_first_derivatives_s": first_d1,
        "max_abs_deviation_from_occ": max_dev,
    }
    targets = [
        ("values >= 20 M points/s", rate_eval >= 20e6),
        ("values >= 50 M points/s (issue 24)", rate_eval >= 50e6),
        ("first derivatives >= 5 M points/s", rate_d1 >= 5e6),
        ("values >= 20x the OCC D0 loop", rate_eval / rate_occ >= 20),
        ("first call <= 3 s (values)", first_eval <= 3.0),
        ("first call <= 3 s (first derivatives)", first_d1 <= 3.0),
    ]
    print(f"bicubic rational 20x20 surface, {args.points:,} points, {results['machine']}")
    print(f"  values            {rate_eval / 1e6:8.2f} M points/s   (first call {first_eval:.2f} s; "
          f"{args.points / cpu_eval / 1e6:.2f} M points per CPU second)")
    print(f"  first derivatives {rate_d1 / 1e6:8.2f} M points/s   (first call {first_d1:.2f} s; "
          f"{args.points / cpu_d1 / 1e6:.2f} M points per CPU second)")
    print(f"  OCC D0 loop       {rate_occ / 1e6:8.2f} M points/s   ({args.occ_points:,} points; "
          f"{args.occ_points / cpu_occ / 1e6:.2f} M points per CPU second)")
    print(f"  ratio values / OCC loop            {rate_eval / rate_occ:8.1f}x")
    print(f"  ratio first derivatives / OCC loop {rate_d1 / rate_occ:8.1f}x")
    print(f"  max |jaxmorph - OCC| on the OCC points: {max_dev:.2e}")
    for name, ok in targets:
        print(f"  [{'PASS' if ok else 'MISS'}] {name}")
    if args.json:
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(args.json)), suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            json.dump(results, f, indent=2)
        os.replace(tmp, args.json)
    return results


if __name__ == "__main__":
    main()
