r"""SQP on the RAE 2822 with jaxmorph gradients: inverse design with area and thickness constraints.

SciPy's SLSQP drives a two-step handle parameterization of the RAE 2822
toward a target shape, with every derivative from `jaxmorph` and the
paper's continuation: first the global (step-1) handles alone, then the
local (step-2) handles added, starting from the step-1 optimum.

No flow solver here: the objective is a geometric one with a known
analytic dF/dx, so the example stays fast and its gradients can be checked
exactly, while it takes the same path as an adjoint-based loop (dF/dx on the
CFD wall nodes, chained to the design variables by ``Parameterization.gradient``).

Geometry
--------
``tests/data/rae2822.dat`` fitted by two cubic NURBS curves, 10 control
points per side (upper and lower, both from the leading to the trailing
edge, common vertical tangent at the leading edge).  The surface grid is the
192 wall nodes of marker ``AIRFOIL`` in ``tests/data/mesh_RAE2822_turb.su2``,
projected once onto the fit (`jaxmorph.grid.project_curve_grid`; the mesh's
airfoil lies up to 1.7e-3 chord off the fit, which is reported and not fatal).

Design space (`jaxmorph.DesignSpace`, two `jaxmorph.MorphStep`)
----------------------------------------------------------------
* step 1, global: 4 inverse-multiquadric handles off the airfoil, at
  (0.25, +-0.15) and (0.75, +-0.12), sigma = 1 chord; 4 DoFs (y moves,
  0.01 chord per unit of b);
* step 2, local: 8 Wendland-C2 handles on the surface, at x/c = 0.1, 0.3,
  0.5, 0.7 on each side, sigma = 0.3 chord; 8 DoFs (y, 0.01 chord per unit).
  Step 1 carries these handles along with the shape (multi-step morph);
* in both steps the leading edge (0, 0) and the trailing edge (1, 0) are
  held by fixed handles, so the chord does not change.

Every b_k is bounded to [-4, 4] (0.04 chord of handle travel).

Problem
-------
Target: the reference wall nodes $x_i = (x_i, y_i)$ moved to
$(x_i,\; (1 - \tau)\, y_i + c \sin(\pi x_i))$ with $\tau = 0.05$ (5 % thinner)
and $c = 0.02$ (added camber).  Objective (mean squared wall-node distance,
in units of (0.01 chord)^2):

$$F(b) = \frac{1}{N h^2} \sum_{i=1}^{N} |x_i(b) - x_i^{t}|^2, \qquad h = 0.01,$$

so $dF/dx_i = 2 (x_i(b) - x_i^t) / (N h^2)$, computed in NumPy from the nodes
and chained by ``param.gradient(b, dFdx)`` (one ``jax.vjp``).

Constraints (SLSQP ``ineq``: $c(b) \ge 0$), both relative to the reference:

* area: $A(b) / A_0 - 1 \ge 0$, `jaxmorph.design.area` of the two curves;
* thickness at x/c = 0.3: $t(b) / t_0 - 1 \ge 0$,
  `jaxmorph.design.thickness`.

The target is thinner than the reference, so the optimum trades shape
match against both constraints: they end active.  Their Jacobians are
``param.jacobian(b, output=constraints)`` (``jax.jacfwd``) where
``constraints`` is a function of the morphed curves.

Continuation
------------
Phase 1 optimizes b[:4] (step-1 DoFs) with b[4:] = 0, through a wrapper
that scatters the sub-vector into the full b; phase 2 optimizes all 12 from
(b1*, 0).  One `Parameterization` serves both phases, so every function is
compiled once.  Before phase 1, `jaxmorph.design.check_gradient` compares
the objective's chained gradient and the constraint Jacobian with central
differences at b = 0; the largest relative errors go into the report.

Outputs (``--out DIR``, default ``./sqp-airfoil/``), each written to a
temporary file in DIR and renamed onto its name:

* ``convergence.png``: objective and constraints per SLSQP iteration (both
  phases), and the shapes (reference, target, phase 1 and 2 optima);
* ``report.json``: iterations, objective, constraint values and active
  constraints per phase, the final b, the gradient check and the run time.

Run: ``python examples/sqp_airfoil/sqp_airfoil.py [--out DIR]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

import jaxmorph as jm
from jaxmorph.design import Parameterization, area, check_gradient, thickness
from jaxmorph.grid import project_curve_grid
from jaxmorph.io import atomic_output, read_surface_grid
from jaxmorph.nurbs import fit_curve

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
MARKER = "AIRFOIL"

STEP1_HANDLES = [[0.25, 0.15], [0.75, 0.12], [0.25, -0.15], [0.75, -0.12]]
STEP1_SIGMA = 1.0
STEP2_STATIONS = (0.1, 0.3, 0.5, 0.7)  # x/c of the surface handles, on each side
STEP2_SIGMA = 0.3
SCALE = 0.01  # handle displacement (chord) per unit of b
BOUND = 4.0
THINNING, CAMBER = 0.05, 0.02
UNIT = 0.01  # objective in units of (UNIT chord)^2
X_THICKNESS = 0.3
ACTIVE_TOL = 1e-6
CONSTRAINT_NAMES = ("area", f"thickness(x/c={X_THICKNESS})")


class Problem(NamedTuple):
    """The parameterization, the target nodes and the reference constraint values."""

    param: Parameterization
    target: np.ndarray  # (N, 2) target wall nodes
    area0: float
    thickness0: float
    n1: int  # number of step-1 DoFs (the first n1 entries of b)
    constraints: object  # c(model) >= 0, a JAX function of the morphed curves (see `margins`)

    def objective(self, b) -> float:
        """F(b): mean squared wall-node distance to the target, in (UNIT chord)^2."""
        x = np.asarray(self.param.surface_nodes(b))
        return float(np.sum((x - self.target) ** 2) / (x.shape[0] * UNIT**2))

    def objective_and_gradient(self, b) -> tuple[float, np.ndarray]:
        """F(b) and dF/db = (dx/db)^T dF/dx, with dF/dx analytic from the nodes."""
        x = np.asarray(self.param.surface_nodes(b))
        r = x - self.target
        n = x.shape[0]
        dFdx = 2.0 * r / (n * UNIT**2)
        return float(np.sum(r**2) / (n * UNIT**2)), np.asarray(self.param.gradient(b, dFdx))



class Results(NamedTuple):
    """What `main` computed: the report (as written), the problem and the final design."""

    report: dict
    problem: Problem
    b: np.ndarray  # final (phase 2) design
    b1: np.ndarray  # phase 1 optimum (full vector, step-2 entries 0)


def build_problem() -> Problem:
    """Fit, grid, two-step design space, target and reference constraint values."""
    data = np.loadtxt(DATA / "rae2822.dat", skiprows=1)  # TE -> upper -> LE -> lower
    le = int(np.argmin(data[:, 0]))
    up, lo = data[: le + 1][::-1], data[le:]
    upper = fit_curve(up, 10, 3, start_tangent=(0.0, 1.0)).curve
    lower = fit_curve(lo, 10, 3, start_tangent=(0.0, -1.0)).curve
    marker = read_surface_grid(DATA / "mesh_RAE2822_turb.su2", marker=MARKER)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # mesh nodes ~2e-3 chord off the fit: reported, not fatal
        grid = project_curve_grid([upper, lower], marker.points, on_error="warn")

    ends = [[0.0, 0.0], [1.0, 0.0]]
    step1 = jm.MorphStep(STEP1_HANDLES, "inverse_multiquadric", STEP1_SIGMA, fixed=ends)
    stations = np.asarray(STEP2_STATIONS)
    on_surface = [[x, np.interp(x, up[:, 0], up[:, 1])] for x in stations]
    on_surface += [[x, np.interp(x, lo[:, 0], lo[:, 1])] for x in stations]
    step2 = jm.MorphStep(on_surface, "wendland_c2", STEP2_SIGMA, fixed=ends)
    dofs = [jm.Dof(0, k, "y", SCALE, -BOUND, BOUND) for k in range(len(STEP1_HANDLES))]
    dofs += [jm.Dof(1, k, "y", SCALE, -BOUND, BOUND) for k in range(len(on_surface))]
    design = jm.DesignSpace([step1, step2], dofs)
    param = Parameterization([upper, lower], design, surface_grid=grid)

    x0 = np.asarray(param.surface_nodes(param.zeros()))
    target = np.column_stack([x0[:, 0], (1.0 - THINNING) * x0[:, 1] + CAMBER * np.sin(np.pi * x0[:, 0])])
    curves = param.curves(param.zeros())
    a0 = float(area(list(curves), [False, True]))
    t0 = float(thickness(curves[0], curves[1], X_THICKNESS))
    def margins(model):
        """c(model) >= 0: relative area and thickness margins of the morphed curves (JAX)."""
        upper, lower = model
        a = area([upper, lower], [False, True]) / a0 - 1.0
        t = thickness(upper, lower, X_THICKNESS) / t0 - 1.0
        return jnp.stack([a, t])

    return Problem(param, target, a0, t0, len(STEP1_HANDLES), margins)


def _phase(problem: Problem, b_start: np.ndarray, free: np.ndarray, constraint_fn, maxiter: int,
           ftol: float) -> tuple[np.ndarray, dict]:
    """SLSQP over b[free] (the other entries stay at b_start); returns the full b and a record."""
    param = problem.param
    lower, upper = (np.asarray(v) for v in param.bounds)

    def full(z):
        b = np.array(b_start, dtype=np.float64)
        b[free] = z
        return b

    def fun(z):
        f, g = problem.objective_and_gradient(full(z))
        return f, g[free]

    def con(z):
        return np.asarray(param.evaluate(full(z), constraint_fn))

    def con_jac(z):
        return np.asarray(param.jacobian(full(z), constraint_fn))[:, free]

    history = {"objective": [], "constraints": []}

    def record(z):
        history["objective"].append(problem.objective(full(z)))
        history["constraints"].append(con(z).tolist())

    z0 = np.asarray(b_start)[free]
    record(z0)
    res = minimize(fun, z0, jac=True, method="SLSQP",
                   bounds=list(zip(lower[free], upper[free])),
                   constraints=[{"type": "ineq", "fun": con, "jac": con_jac}],
                   callback=lambda z: record(np.asarray(z)),
                   options={"maxiter": maxiter, "ftol": ftol})
    b = full(res.x)
    c = con(res.x)
    record_final = {
        "n_dof": int(np.count_nonzero(free)),
        "iterations": int(res.nit),
        "function_evaluations": int(res.nfev),
        "gradient_evaluations": int(res.njev),
        "success": bool(res.success),
        "message": str(res.message),
        "objective_start": history["objective"][0],
        "objective": problem.objective(b),
        "constraints": dict(zip(CONSTRAINT_NAMES, c.tolist())),
        "active_constraints": [n for n, v in zip(CONSTRAINT_NAMES, c) if v <= ACTIVE_TOL],
        "bounds_active": int(np.sum((res.x <= lower[free] + 1e-9) | (res.x >= upper[free] - 1e-9))),
        "b": b.tolist(),
        "history": history,
    }
    return b, record_final


# -- output ------------------------------------------------------------------------------------


def _atomic(path: Path, write) -> None:
    """``write(tmp)`` into a temporary file next to ``path``, renamed onto it on success."""
    with atomic_output(Path(path)) as tmp:
        write(tmp)


def plot(path: Path, problem: Problem, phases: list[dict], designs: list[np.ndarray]) -> None:
    """Objective and constraints per iteration (both phases), and the shapes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_f, ax_c, ax_s) = plt.subplots(3, 1, figsize=(8, 10.5), height_ratios=[1, 1, 1])
    start = 0
    for k, (phase, colour) in enumerate(zip(phases, ("C0", "C3"))):
        f = np.asarray(phase["history"]["objective"])
        c = np.asarray(phase["history"]["constraints"])
        it = start + np.arange(f.size)
        label = f"phase {k + 1} ({phase['n_dof']} DoF)"
        ax_f.semilogy(it, f, "o-", color=colour, ms=3, label=label)
        for j, (name, style) in enumerate(zip(CONSTRAINT_NAMES, ("o-", "s--"))):
            ax_c.plot(it, c[:, j], style, color=colour, ms=3, label=f"{name}, {label}")
        start = it[-1]
    for ax in (ax_f, ax_c):
        ax.axvline(len(phases[0]["history"]["objective"]) - 1, color="0.6", lw=0.8)
        ax.set_xlabel("SLSQP iteration (phase 2 starts at the step-1 optimum)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    ax_f.set_ylabel("F: mean squared distance / (0.01 c)$^2$")
    ax_c.axhline(0.0, color="k", lw=0.8)
    ax_c.set_ylabel("c(b) >= 0 (relative margins)")
    ax_c.set_yscale("symlog", linthresh=1e-4)

    param = problem.param
    x0 = np.asarray(param.surface_nodes(param.zeros()))
    shapes = [("target", problem.target, "k", ":")]
    shapes += [(f"phase {k + 1} optimum", np.asarray(param.surface_nodes(b)), colour, "-")
               for k, (b, colour) in enumerate(zip(designs, ("C0", "C3")))]
    grid = param.surface_grid
    curve = np.zeros(grid.n_nodes, dtype=int)
    curve[np.asarray(grid.pair_node)] = np.asarray(grid.pair_curve)  # the side each node lies on
    for side, mask in (("upper", curve == 0), ("lower", curve == 1)):
        order = np.flatnonzero(mask)[np.argsort(x0[mask, 0])]
        for name, x, colour, style in shapes:
            ax_s.plot(x0[order, 0], x[order, 1] - x0[order, 1], style, color=colour, lw=1.2,
                      alpha=1.0 if side == "upper" else 0.55,
                      label=f"{name}, {side}")
    ax_s.axhline(0.0, color="k", lw=0.6)
    ax_s.set_xlabel("x/c")
    ax_s.set_ylabel("y - y_reference (chord)")
    ax_s.legend(fontsize=7, ncol=2)
    ax_s.grid(alpha=0.3)
    fig.tight_layout()
    _atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)


def main(out_dir: str | os.PathLike = "sqp-airfoil", *, maxiter: int = 100, ftol: float = 1e-10,
         verbose: bool = True) -> Results:
    """Build the problem, check its gradients, run both SLSQP phases, write the plot and the report."""
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    problem = build_problem()
    param = problem.param
    n = param.size
    constraint_fn = problem.constraints  # the same callable throughout: compiled once

    b0 = np.zeros(n)
    _, g0 = problem.objective_and_gradient(b0)
    x0 = np.asarray(param.surface_nodes(b0))
    dFdx0 = 2.0 * (x0 - problem.target) / (x0.shape[0] * UNIT**2)
    check_f = check_gradient(param, b0, dFdx=dFdx0, step=1e-5)
    check_c = check_gradient(param, b0, step=1e-5, output=constraint_fn)
    if verbose:
        print(check_f)
        print(check_c)

    step1 = np.arange(n) < problem.n1
    b1, phase1 = _phase(problem, b0, step1, constraint_fn, maxiter, ftol)
    b2, phase2 = _phase(problem, b1, np.ones(n, dtype=bool), constraint_fn, maxiter, ftol)
    seconds = time.perf_counter() - t_start

    report = {
        "problem": {
            "objective": "mean squared distance of the 192 AIRFOIL wall nodes to the target, "
                         f"in ({UNIT} chord)^2",
            "target": f"y -> (1 - {THINNING}) y + {CAMBER} sin(pi x)",
            "constraints": {"area": "A / A0 - 1 >= 0",
                            CONSTRAINT_NAMES[1]: "t / t0 - 1 >= 0"},
            "area0": problem.area0,
            "thickness0": problem.thickness0,
            "n_dof": {"step1": int(problem.n1), "step2": int(n - problem.n1)},
            "bounds": [-BOUND, BOUND],
            "dof_scale_chord": SCALE,
        },
        "gradient_check": {
            "point": "b = 0",
            "scheme": "central",
            "step": 1e-5,
            "objective_max_relative_error": check_f.max_relative_error,
            "constraints_max_relative_error": check_c.max_relative_error,
        },
        "objective_reference": problem.objective(b0),
        "phases": [phase1, phase2],
        "seconds": seconds,
    }
    if verbose:
        for k, p in enumerate(report["phases"]):
            print(f"phase {k + 1}: {p['n_dof']} DoF, {p['iterations']} iterations, "
                  f"F {p['objective_start']:.6g} -> {p['objective']:.6g}, constraints "
                  f"{p['constraints']}, active {p['active_constraints']}, {p['message']}")
        print(f"gradient check: objective {check_f.max_relative_error:.2e}, "
              f"constraints {check_c.max_relative_error:.2e}; {seconds:.1f} s")

    plot(out / "convergence.png", problem, [phase1, phase2], [b1, b2])
    text = json.dumps(report, indent=1)
    _atomic(out / "report.json", lambda tmp: Path(tmp).write_text(text))
    return Results(report, problem, b2, b1)


def _cli(argv=None) -> Results:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="sqp-airfoil", help="output folder (default: ./sqp-airfoil/)")
    ap.add_argument("--maxiter", type=int, default=100, help="SLSQP iterations per phase")
    args = ap.parse_args(argv)
    return main(args.out, maxiter=args.maxiter)


if __name__ == "__main__":
    _cli()
