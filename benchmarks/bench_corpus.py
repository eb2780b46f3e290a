"""Benchmark: the topology corpus (tests/topology_corpus.py) through the whole pipeline; a table.

    python benchmarks/bench_corpus.py [--designs 20] [a b c ...]

For each model: ``Parameterization(repair="g0", retrim=<its fixed faces>)``
(no re-trimming for the models without fixed faces) with a two-step morph
(an inverse-multiquadric bend of the wing, a Wendland bump near its root;
5 DoFs), then for random in-bounds designs: the model written to STEP,
checked by OCC (valid, the reference's counts, 0 free edges for solids),
read back, its largest G0 gap measured (``jaxmorph.continuity``, relative
to the diagonal; ``beyond own``: less the read reference's own gap on the
same edge, as OCC's booleans leave junctions open by 1e-6 or so), the fixed
faces compared with the reference's, and the control-point jacobian held
against central differences on 4 random DoFs (the five-point stencil at step
3e-4: the weighted G0 repair rounds off near 1e-10, which the two-point
stencil at 1e-5 turned into 3e-6 to 3e-5 of "error").
Model (i) is written as IGES without any topology and read back with
``sew=1e-5``.  A model that ``Retrim`` does not support prints the error.
Not a test (it runs for minutes); the table is the README's topology-corpus table.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from topology_corpus import CORPUS, write_iges_unsewn  # noqa: E402

import jaxmorph as jm  # noqa: E402
from jaxmorph.brep import select_faces  # noqa: E402
from jaxmorph.io import brep_from_occ, check_step, read_iges, read_step, write_step  # noqa: E402


def _model(name: str, folder: str):
    model = CORPUS[name]
    if name == "i":
        return model, read_iges(write_iges_unsewn(model.build(), Path(folder) / "i.igs"), sew=1e-5)
    return model, brep_from_occ(model.build().wrapped, unit="m", name=name)


def _design() -> jm.DesignSpace:
    bend = np.array([[0.0, 0.4, 0.0], [1.0, 0.4, 0.0], [0.5, 1.5, 0.05], [0.7, 3.0, 0.12]])
    bump = np.array([[0.3, 0.45, 0.05], [0.7, 0.45, 0.02]])
    steps = [jm.MorphStep(bend, "inverse_multiquadric", 2.0), jm.MorphStep(bump, "wendland_c2", 0.6)]
    dofs = [jm.Dof(0, 0, "z", 0.02, -1, 1), jm.Dof(0, 1, "z", 0.02, -1, 1), jm.Dof(0, 3, "z", 0.05, -1, 1),
            jm.Dof(1, 0, "z", 0.02, -1, 1), jm.Dof(1, 1, "x", 0.02, -1, 1)]
    return jm.DesignSpace(steps, dofs)


def _control_points(brep) -> np.ndarray:
    return np.concatenate([np.asarray(f.surface.control_points).ravel() for f in brep.faces])


def run(name: str, designs: int, folder: str) -> str:
    model, brep = _model(name, folder)
    fixed = select_faces(brep, model.fixed) if model.fixed is not None else ()
    deformable = [i for i in range(len(brep.faces)) if i not in fixed]
    design = _design()
    n = len(design.dofs)
    start = time.perf_counter()
    try:
        param = jm.Parameterization(brep, design, deformable=deformable, repair="g0",
                                    retrim=list(fixed) or None)
    except (NotImplementedError, ValueError) as exc:
        return f"{name:5s} set-up failed: {type(exc).__name__}: {exc}"
    setup = time.perf_counter() - start
    rng = np.random.default_rng(0)
    own = {e.edge: e.g0 for e in jm.continuity(param.reference).edges}
    valid, gap, beyond, fixed_change, times = 0, 0.0, 0.0, 0.0, []
    for k in range(designs):
        b = rng.uniform(-1.0, 1.0, n)
        t = time.perf_counter()
        morphed = param.brep(b)
        path = os.path.join(folder, f"{name}_{k}.step")
        write_step(morphed, path)
        times.append(time.perf_counter() - t)
        check = check_step(path)
        back = read_step(path)
        valid += bool(check.valid and back.counts == brep.counts
                      and (model.kind != "solid" or check.free_edges == 0))
        report = jm.continuity(back)
        gap = max(gap, float(report.max_g0_relative))
        beyond = max(beyond, max((e.g0 - own.get(e.edge, 0.0) for e in report.edges), default=0.0)
                     / float(brep.diagonal))
        for f in fixed:
            a, r = (np.asarray(m.faces[f].surface.control_points) for m in (morphed, brep))
            fixed_change = max(fixed_change, float(np.abs(a - r).max()))
    b = rng.uniform(-0.5, 0.5, n)
    jac = np.asarray(param.jacobian(b, output="control_points")).reshape(-1, n)
    fd_error, h = 0.0, 3e-4
    for k in rng.choice(n, 4, replace=False):
        e = np.zeros(n)
        e[k] = h
        fd = (8 * (_control_points(param.brep(b + e)) - _control_points(param.brep(b - e)))
              - (_control_points(param.brep(b + 2 * e)) - _control_points(param.brep(b - 2 * e)))) / (12 * h)
        fd_error = max(fd_error, float(np.abs(fd - jac[:, k]).max() / np.abs(jac[:, k]).max()))
    per = np.mean(times[1:]) if len(times) > 1 else float("nan")
    return (f"{name:5s} {valid:3d}/{designs:<3d}  {gap:9.2e}  {beyond:10.2e}  {fixed_change:9.1e}  "
            f"{fd_error:9.1e}  {per:8.2f}  {times[0]:8.1f}  {setup:8.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", default=sorted(CORPUS))
    parser.add_argument("--designs", type=int, default=20)
    args = parser.parse_args()
    print("model valid    worst G0  beyond own  fixed chg  worst FD  s/design  first s  set-up s")
    with tempfile.TemporaryDirectory() as folder:
        for name in args.models:
            print(run(name, args.designs, folder), flush=True)


if __name__ == "__main__":
    main()
