"""First use of ``jaxmorph demo``: a fresh compilation cache, then the same cache (issue #24).

Not a test: run it by hand.  It runs ``jaxmorph demo`` twice, each time in a
new empty folder and as a new process, with ``JAXMORPH_CACHE_DIR`` pointing
to one temporary folder that starts empty:

1. first run: an empty cache (what a new user sees; every function compiled
   and written to the cache);
2. second run: the cache the first run filled (what every later run sees).

It prints both wall times and CPU times (user + system of the demo process,
all threads; on a shared machine the wall time grows with the others' load,
the CPU time much less), then checks that the two runs made the same
outputs: ``report.json`` equal apart from its timings and the run folder
in its paths, ``morphed.step`` equal apart from its time-stamp line
(``FILE_NAME``), ``surface.vtu`` byte for byte.  Each run also records,
through ``jax.monitoring``, where its time went: importing, tracing
(jaxpr), lowering to MLIR, XLA compiles or cache loads (with the number of
cache hits and misses), and the demo's own stages (``report.json``'s
``timings_s``).

    python benchmarks/bench_first_use.py [--keep] [--json out.json]

Exit status 1 if the outputs differ.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Runs in each demo process: jax.monitoring listeners, then the jaxmorph command itself.
BOOT = r"""
import json, sys, time
t0 = time.perf_counter()
import jax
stats = {"durations": {}, "events": {}, "compiles": []}
def on_duration(event, duration, **kw):
    d = stats["durations"].setdefault(event, [0, 0.0])
    d[0] += 1
    d[1] += duration
    if event == "/jax/core/compile/backend_compile_duration":
        stats["compiles"].append([kw.get("fun_name", "?"), duration])
def on_event(event, **kw):
    stats["events"][event] = stats["events"].get(event, 0) + 1
jax.monitoring.register_event_duration_secs_listener(on_duration)
jax.monitoring.register_event_listener(on_event)
import logging
class CacheLog(logging.Handler):  # JAX's debug lines: which module was loaded, written, or why not
    def emit(self, record):
        m = record.getMessage()
        for kind in ("cache hit for", "Not writing persistent cache entry for"):
            if kind in m:
                stats.setdefault("cache_log", []).append([kind.split()[0], m.split("'")[1], m[:160]])
log = logging.getLogger("jax._src.compiler")
log.addHandler(CacheLog())
log.setLevel(logging.DEBUG)
log.propagate = False
from jaxmorph.cli import main
stats["import_s"] = time.perf_counter() - t0
try:
    code = main(["demo", "--quiet"])
finally:
    stats["total_s"] = time.perf_counter() - t0
    with open(sys.argv[1], "w") as f:
        json.dump(stats, f)
sys.exit(code)
"""

TRACE = "/jax/core/compile/jaxpr_trace_duration"
LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
COMPILE = "/jax/core/compile/backend_compile_duration"
RETRIEVE = "/jax/compilation_cache/cache_retrieval_time_sec"
HITS = "/jax/compilation_cache/cache_hits"
MISSES = "/jax/compilation_cache/cache_misses"  # counts entries written


def run_demo(folder: Path, cache: Path) -> tuple[float, dict]:
    folder.mkdir()
    env = dict(os.environ, JAXMORPH_CACHE_DIR=str(cache))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    stats_file = folder.parent / f"{folder.name}-stats.json"
    start = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([sys.executable, "-c", BOOT, str(stats_file)], cwd=folder, env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout + proc.stderr)
        raise SystemExit(f"jaxmorph demo failed in {folder} (exit {proc.returncode})")
    stats = json.loads(stats_file.read_text())
    stats["stdout"] = proc.stdout
    stats["cpu_s"] = cpu
    stats["warnings"] = [line for line in proc.stderr.splitlines() if "Warning" in line]
    return wall, stats


def normalized_report(folder: Path) -> dict:
    text = (folder / "jaxmorph-demo" / "report.json").read_text()
    report = json.loads(text.replace(str(folder), "<run>"))
    report.pop("timings_s", None)
    return report


def step_differences(a: Path, b: Path) -> list[str]:
    """Lines that differ between two STEP files, apart from the FILE_NAME (time stamp) entry."""
    la, lb = a.read_text().splitlines(), b.read_text().splitlines()
    if len(la) != len(lb):
        return [f"{len(la)} lines against {len(lb)}"]
    return [f"{x!r} / {y!r}" for x, y in zip(la, lb) if x != y and not x.startswith("FILE_NAME(")]


def summary(name: str, wall: float, s: dict) -> list[str]:
    d, e = s["durations"], s["events"]

    def total(event):
        n, t = d.get(event, (0, 0.0))
        return f"{t:6.1f} s ({n})"

    stages = s.get("timings", {})
    lines = [f"{name}: wall {wall:.1f} s (in process {s['total_s']:.1f} s; import {s['import_s']:.1f} s); "
             f"CPU time {s['cpu_s']:.1f} s (user + system, all threads: less sensitive to other "
             "processes' load than the wall time)",
             f"  tracing {total(TRACE)}   lowering {total(LOWER)}   XLA compile or load {total(COMPILE)}",
             f"  cache hits {e.get(HITS, 0)}, entries written {e.get(MISSES, 0)}, "
             f"load time {d.get(RETRIEVE, (0, 0.0))[1]:.2f} s"]
    if stages:
        lines.append("  demo stages: " + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()))
    return lines


def threshold_table(first: dict, second: dict) -> list[str]:
    """What each compile-time threshold would have saved: compile time of the first run's compiles
    above it, against the second run's cost of loading them (mean load time per hit)."""
    never = {module for kind, module, _ in first.get("cache_log", []) if kind == "Not"}  # host callbacks
    compiles = sorted(t for name, t in first["compiles"] if name.replace("(", "_").rstrip(")") not in never)
    hits = second["events"].get(HITS, 0)
    load = second["durations"].get(RETRIEVE, (0, 0.0))[1] / max(hits, 1)
    lines = [f"  cacheable compiles in the first run: {len(compiles)}, {sum(compiles):.1f} s; "
             f"mean load per hit {1e3 * load:.1f} ms",
             "  threshold   compiles >= it   their compile time   saved net of loading"]
    for threshold in (0.0, 0.01, 0.05, 0.1, 0.25, 0.5, 1.0):
        above = [t for t in compiles if t >= threshold]
        lines.append(f"  {threshold:7.2f} s   {len(above):14d}   {sum(above):16.1f} s   "
                     f"{sum(above) - load * len(above):17.1f} s")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder (printed)")
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="jaxmorph-first-use-"))
    cache = work / "cache"
    try:
        runs = []
        for name in ("run1", "run2"):
            wall, stats = run_demo(work / name, cache)
            stats["timings"] = json.loads((work / name / "jaxmorph-demo" / "report.json").read_text()
                                          ).get("timings_s", {})
            runs.append((name, wall, stats))
        (_, wall1, s1), (_, wall2, s2) = runs

        print(f"jaxmorph demo, {platform.machine()} with {os.cpu_count()} cores, python "
              f"{platform.python_version()}")
        print("\n".join(summary("first run, empty cache ", wall1, s1)))
        print("\n".join(summary("second run, same cache ", wall2, s2)))
        entries = list(cache.rglob("*-cache"))
        print(f"cache: {len(entries)} entries, {sum(p.stat().st_size for p in entries) / 1e6:.1f} MB")
        print("\n".join(threshold_table(s1, s2)))
        for name, _, s in runs:
            unwritten = {}
            for kind, module, message in s.get("cache_log", []):
                if kind == "Not":
                    reason = message.split("because ")[-1] if "because" in message else message
                    unwritten.setdefault(reason, []).append(module)
            for reason, modules in unwritten.items():
                print(f"  {name}: not cached ({reason[:60]}): {', '.join(sorted(set(modules)))}")
        slow = sorted(s2["compiles"], key=lambda c: -c[1])[:5]
        print("  slowest XLA steps in the second run: "
              + ", ".join(f"{n} {t:.2f} s" for n, t in slow))

        r1, r2 = (normalized_report(work / n) for n in ("run1", "run2"))
        step = step_differences(*(work / n / "jaxmorph-demo" / "morphed.step" for n in ("run1", "run2")))
        vtu = [(work / n / "jaxmorph-demo" / "surface.vtu").read_bytes() for n in ("run1", "run2")]
        same = {"report.json": r1 == r2, "morphed.step": not step, "surface.vtu": vtu[0] == vtu[1]}
        print("outputs equal: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in same.items()))
        for line in step[:5]:
            print(f"  morphed.step differs: {line[:200]}")
        for name, _, s in runs:
            for w in s["warnings"][:3]:
                print(f"  {name} warning: {w[:200]}")
        if args.json:
            Path(args.json).write_text(json.dumps({
                "wall_s": [wall1, wall2], "stats": [s1, s2], "equal": same}, indent=1))
        return 0 if all(same.values()) else 1
    finally:
        if args.keep:
            print(f"kept: {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
