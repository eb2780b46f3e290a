"""RBF evaluation at 10^7 points in bounded memory (issue #4).  Not a test: run by hand.

Fits a 3-D RBF (``--centers`` centers, displacement values) and evaluates it
at ``--points`` points in a fresh process, reporting the wall time and the
peak resident memory of that process (``ru_maxrss``), next to scipy's
``RBFInterpolator`` at 10^6 points (the reference; scipy is also chunked).

    python benchmarks/bench_rbf.py [--points 10000000] [--centers 34] [--kernel inverse_multiquadric]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import numpy as np
import jax
import jaxmorph
from jaxmorph.rbf import RBFInterpolator
n_points, n_centers, kernel, which = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
rng = np.random.default_rng(0)
centers = rng.uniform(0, 1, (n_centers, 3))
values = rng.normal(size=(n_centers, 3))
x = rng.uniform(0, 1, (n_points, 3))
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
if which == "jaxmorph":
    f = RBFInterpolator(centers, values, kernel=kernel, sigma=0.5)
    out = jax.block_until_ready(f(x))
else:
    from scipy.interpolate import RBFInterpolator as S
    out = S(centers, values, kernel=kernel, epsilon=2.0, degree=-1)(x)
t = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"seconds": t, "peak_rss_mb": peak / 1024, "rss_before_mb": base / 1024,
                  "input_mb": x.nbytes / 2**20, "checksum": float(np.asarray(out)[::1000].sum())}))
"""


def run(which, points, centers, kernel):
    out = subprocess.run([sys.executable, "-c", CHILD, str(points), str(centers), kernel, which],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=10_000_000)
    parser.add_argument("--centers", type=int, default=34)
    parser.add_argument("--kernel", default="inverse_multiquadric")
    args = parser.parse_args(argv)
    ours = run("jaxmorph", args.points, args.centers, args.kernel)
    ref = run("scipy", 1_000_000, args.centers, args.kernel)
    print(f"{args.kernel} RBF, {args.centers} centers")
    print(f"  jaxmorph, {args.points:,} points: {ours['seconds']:.2f} s, "
          f"peak RSS {ours['peak_rss_mb']:.0f} MB (process before: {ours['rss_before_mb']:.0f} MB; "
          f"points alone {ours['input_mb']:.0f} MB)")
    print(f"  scipy,    1,000,000 points: {ref['seconds']:.2f} s, peak RSS {ref['peak_rss_mb']:.0f} MB")
    rate_ours = args.points / ours["seconds"]
    rate_ref = 1_000_000 / ref["seconds"]
    print(f"  points/s: jaxmorph {rate_ours:.3g}, scipy {rate_ref:.3g} (ratio {rate_ours / rate_ref:.1f}x)")
    ok = ours["peak_rss_mb"] <= 2200
    print(f"  [{'PASS' if ok else 'MISS'}] 10^7 points within about 2 GB")


if __name__ == "__main__":
    main()
