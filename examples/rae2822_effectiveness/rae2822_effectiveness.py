r"""Parametric effectiveness on the RAE 2822 with SU2's drag adjoint: NURBS control points vs RBF handles.

The paper (section 3.1 and its RAE 2822 study) measures how much of the
first-order drag improvement that free wall-node movement could give each
parameterization keeps, for the same RMS wall displacement; it reports PE
0.65 for 16 NURBS control-point ordinates and 0.55 for 8 RBF handles.  This
script computes the same six numbers with `jaxmorph` on data we have:

* gradient: SU2's continuous-adjoint drag restart
  ``tests/data/solution_adj_cd_rae2822.csv`` on the RANS mesh
  ``tests/data/mesh_RAE2822_turb.su2`` (marker ``AIRFOIL``, 192 nodes), read
  by `jaxmorph.io.read_su2_sensitivity` as dF/dx per wall node.  SU2 6 wrote
  that restart, whose ``Surface_Sensitivity`` is a density per unit length:
  the reader is told so by the run's configuration keys
  (``tests/data/contadj_rans_rae2822_keys.cfg``) and multiplies each value
  by the node's dual length (``jaxmorph/io/_su2_convention.py``);
* geometry: ``tests/data/rae2822.dat`` fitted by two cubic NURBS curves
  (upper and lower side, common vertical tangent at the leading edge); the
  mesh's wall nodes are projected onto the fit once (they lie up to 1.7e-3
  chord off it: the mesh's airfoil is not exactly that file's shape) and
  follow the curves through ``ProjectedCurveGrid.update``.

Parameterizations
-----------------
``NURBS-12/14/16`` (as the paper): the airfoil is fitted with 8, 9 or 10
control points per side and every interior control point moves in y: 6, 7
or 8 per side.  The leading-edge point (shared by both curves) and the
trailing-edge point stay fixed; the point next to the leading edge sits on
the vertical tangent line and, moving in y only, keeps the tangent vertical.
J = d(wall nodes)/d(control-point y) by ``jax.jacfwd`` of the grid update.
As a second reading the report also gives subsets of the 10-point fit: 14
DoF drop the control point nearest the trailing edge (index 8, x = 0.99),
12 DoF also the next one (index 7, x = 0.94) -- those two only shape the
last few per cent of the chord -- together with the lowest and highest PE
over every subset of that size (same subset on both sides).

``RBF-4/6/8``: one inverse-multiquadric step (`jaxmorph.MorphStep`) on the
10-point fit, 2, 3 or 4 handles per side moving in y (`jaxmorph.Dof`), the
leading- and trailing-edge control points held by two fixed handles (so
6, 8, 10 handles in all, as the paper).  The paper's handle figure is not
available to us, so the placement is ours: chordwise stations
$x_k = ((k + 1/2)/n)^2$, k = 0..n-1 (clustered toward the leading edge,
where the curvature is highest), 0.05 chord above the upper surface and
below the lower one; $\sigma = 0.25$ chord (IMQ is global: at one chord it
still weighs 0.24).  The spacing was picked after trying the report's
``rbf_sweep`` (three spacings, four sigmas, with this gradient): evenly
spaced stations do clearly worse (RBF-8 about 0.06 instead of 0.13), the
sigmas and the two clustered spacings little.  The distance from the
surface matters little (RBF-8: 0.129, 0.126, 0.116 at 0.02, 0.05, 0.1 chord).

Weights
-------
PE is computed twice: with the RMS norm weighted by each wall node's
boundary length (`jaxmorph.io.wall_normals`: half of its two edges), i.e. a
discrete L2 norm of the displacement along the wall, and with equal weights
(weights=None).  The formula is in `jaxmorph.design.parametric_effectiveness`.

What differs from the paper
---------------------------
The paper's gradient is its own adjoint at the case-6 conditions (M 0.725,
2.92 deg, Re 6.5e6).  Ours is SU2's continuous adjoint (RANS-SA, frozen
viscosity) at the SU2 test case's own conditions.  Chained through SU2's 38
Hicks-Henne bumps, it reproduces SU2's finite-difference drag gradient
(correlation 0.993, ``tests/test_sensitivity_io.py``).  Near the leading
edge it still varies quickly from node to node (x/c < 0.02 holds 31 % of
|g|^2).  Free node movement can follow that variation; no smooth
parameterization can.  When written, NURBS-16 kept 0.40 with length weights
and 0.60 with equal weights (paper 0.65), and RBF-8 kept 0.31 and 0.41
(paper 0.55).  So RBF-8 / NURBS-16 is 0.78 and 0.68, against the paper's
0.55 / 0.65 = 0.85.  The report also gives PE with the gradient set to zero
at x/c < 0.01, 0.02, 0.05.  That is a diagnostic, not a result: the cutoffs
were picked after looking at the data, and the values do not settle
(NURBS-16 with lengths: 0.42, 0.73, 0.69).  The fits, the handle placement
and sigma, and the norm weights (the paper does not state them) differ too.
Before the reader learnt SU2 6's density storage, every figure here was
computed from a gradient 83 times too large near the leading edge.  Those
figures (NURBS-16 0.20, RBF-8 0.13) are withdrawn.

    python examples/rae2822_effectiveness/rae2822_effectiveness.py [--out rae2822-effectiveness]

Writes ``report.json`` and ``effectiveness.png`` into the output folder
(each written to a temporary file there first, then renamed).
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxmorph as jm
from jaxmorph.design import Parameterization, parametric_effectiveness
from jaxmorph.grid import project_curve_grid
from jaxmorph.io import atomic_output, read_mesh, read_su2_sensitivity, read_surface_grid, wall_normals
from jaxmorph.nurbs import NurbsCurve, fit_curve

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
FILES = {
    "airfoil": ("rae2822.dat", "mdolab/pygeo, examples/deform_geometry/geo/rae2822.dat"),
    "mesh": ("mesh_RAE2822_turb.su2", "su2code/TestCases, cont_adj_rans/rae2822"),
    "adjoint": ("solution_adj_cd_rae2822.csv",
                "su2code/TestCases, cont_adj_rans/rae2822/solution_adj_cd.csv "
                "(continuous adjoint, drag, RANS-SA, frozen viscosity)"),
    "config": ("contadj_rans_rae2822_keys.cfg",
               "the keys of that adjoint run that say how its restart stores Surface_Sensitivity "
               "(written by SU2 6: a density per unit length)"),
}
MARKER = "AIRFOIL"
PAPER = {"NURBS-16": 0.65, "RBF-8": 0.55}

NURBS_POINTS = {12: 8, 14: 9, 16: 10}  # DoF -> control points per side of the fit
SUBSETS_OF_10 = {12: list(range(1, 7)), 14: list(range(1, 8)), 16: list(range(1, 9))}
RBF_PER_SIDE = {4: 2, 6: 3, 8: 4}
SPACINGS = {
    "quadratic": lambda n: ((np.arange(n) + 0.5) / n) ** 2,
    "half-cosine": lambda n: 1.0 - np.cos(0.5 * np.pi * (np.arange(n) + 0.5) / n),
    "uniform": lambda n: (np.arange(n) + 0.5) / n,
}
SPACING, SIGMA, OFFSET = "quadratic", 0.25, 0.05
SWEEP_SIGMAS = (0.1, 0.25, 0.5, 1.0)
LE_CUTOFFS = (0.01, 0.02, 0.05)


class Case(NamedTuple):
    """The RAE 2822 data: fits, projected wall grid, adjoint gradient and node lengths."""

    fits: dict  # control points per side -> (upper CurveFit, lower CurveFit)
    grids: dict  # control points per side -> ProjectedCurveGrid of the mesh's wall nodes
    nodes: np.ndarray  # (N, 2) mesh wall nodes, in the grid's order
    g: np.ndarray  # (N, 2) dF/dx
    normals: np.ndarray  # (N, 2) unit normals out of the flow domain
    lengths: np.ndarray  # (N,) boundary length per node

    def curves(self, n: int = 10) -> tuple[NurbsCurve, NurbsCurve]:
        return self.fits[n][0].curve, self.fits[n][1].curve


class Results(NamedTuple):
    """What `main` computed: the report (as written) and the arrays behind it."""

    report: dict
    jacobians: dict  # name -> (N, 2, n_dof)
    case: Case
    parameterizations: dict  # RBF name -> Parameterization


def load_case(sizes=(8, 9, 10)) -> Case:
    """Fits with ``sizes`` control points per side, the wall grid on each, SU2's gradient, node lengths."""
    data = np.loadtxt(DATA / FILES["airfoil"][0], skiprows=1)  # TE -> upper -> LE -> lower
    le = int(np.argmin(data[:, 0]))
    marker = read_surface_grid(DATA / FILES["mesh"][0], marker=MARKER)
    fits, grids = {}, {}
    for n in sizes:
        upper = fit_curve(data[: le + 1][::-1], n, 3, start_tangent=(0.0, 1.0))
        lower = fit_curve(data[le:], n, 3, start_tangent=(0.0, -1.0))
        fits[n] = (upper, lower)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # mesh nodes ~2e-3 chord off the fit: reported, not fatal
            grids[n] = project_curve_grid([upper.curve, lower.curve], marker.points, on_error="warn")
    mesh = read_mesh(DATA / FILES["mesh"][0])
    ids, g = read_su2_sensitivity(DATA / FILES["adjoint"][0], mesh, MARKER, config=DATA / FILES["config"][0])
    ids_n, normals, lengths = wall_normals(mesh, MARKER)
    if not (np.array_equal(ids, marker.node_ids) and np.array_equal(ids_n, ids)):
        raise RuntimeError("the adjoint file, the wall normals and the surface grid list different nodes")
    return Case(fits, grids, np.asarray(marker.points), g, normals, lengths)


# -- Jacobians ---------------------------------------------------------------------------------


def control_point_jacobian(grid, curves, moving) -> np.ndarray:
    """d(wall nodes)/d(y of the listed control points), (N, 2, m); ``moving[c]`` for curve c."""

    def nodes(dy):
        moved, k = [], 0
        for c, indices in zip(curves, moving):
            idx = jnp.asarray(indices, dtype=int)
            points = c.control_points.at[idx, 1].add(dy[k:k + len(indices)])
            moved.append(NurbsCurve(points, c.knots, c.degree, c.weights))
            k += len(indices)
        return grid.update(moved)

    m = sum(len(i) for i in moving)
    return np.asarray(jax.jit(jax.jacfwd(nodes))(jnp.zeros(m)))


def rbf_step(curves, n_per_side: int, spacing: str = SPACING, sigma: float = SIGMA,
             offset: float = OFFSET) -> jm.MorphStep:
    """Handles ``offset`` above the upper and below the lower curve; LE and TE control points fixed."""
    x = SPACINGS[spacing](n_per_side)
    handles = []
    for c, side in zip(curves, (1.0, -1.0)):
        p = np.asarray(c.evaluate(jnp.linspace(0.0, 1.0, 2001)))
        order = np.argsort(p[:, 0])
        handles += [[xi, np.interp(xi, p[order, 0], p[order, 1]) + side * offset] for xi in x]
    ends = np.concatenate([np.asarray(c.control_points)[[0, -1]] for c in curves])
    fixed = np.unique(ends, axis=0)  # LE and TE: the two curves share them
    return jm.MorphStep(handles, "inverse_multiquadric", sigma, fixed=fixed)


def rbf_parameterization(case: Case, step: jm.MorphStep) -> Parameterization:
    design = jm.DesignSpace([step], [jm.Dof(0, k, "y", 1.0) for k in range(step.n_handles)])
    return Parameterization(list(case.curves()), design, surface_grid=case.grids[10])


@eqx.filter_jit
def _control_point_moves(step: jm.MorphStep, points):
    """d(control points)/d(handle y displacements), (M, 2, n_handles), compiled once per handle count."""
    morph = jm.MultiStepMorph([step])

    def moved(b):
        return morph(points, [jnp.zeros_like(step.handles).at[:, 1].set(b)]).points

    return jax.jacfwd(moved)(jnp.zeros(step.handles.shape[0]))


def rbf_jacobian_by_chain_rule(case: Case, step: jm.MorphStep, J_all: np.ndarray) -> np.ndarray:
    """J = d(nodes)/d(all control-point y) @ d(control-point y)/d(handle y): cheap, for the sweep."""
    points = jnp.concatenate([c.control_points for c in case.curves()])
    dP = np.asarray(_control_point_moves(step, points))
    if np.abs(dP[:, 0]).max() > 1e-14:
        raise RuntimeError("y-moves of the handles moved control points in x")
    return np.einsum("ndm,mk->ndk", J_all, dP[:, 1])


# -- effectiveness -----------------------------------------------------------------------------


_pe = jax.jit(parametric_effectiveness)  # one compiled program per shape (many calls below)


def effectiveness(J, g, lengths) -> dict:
    """PE with the boundary-length weights and with equal weights."""
    return {"lengths": float(_pe(J, g, lengths)), "none": float(_pe(J, g))}


def _subset_range(J_all: np.ndarray, g, lengths, n_side: int, interior: int = 8) -> dict:
    """Lowest and highest PE (length weights) over every n-point subset of the interior points."""
    best = []
    for sub in itertools.combinations(range(interior), n_side):
        cols = list(sub) + [interior + s for s in sub]
        best.append((float(_pe(J_all[:, :, cols], g, lengths)), [s + 1 for s in sub]))
    best.sort()
    return {"min": best[0][0], "min_points": best[0][1], "max": best[-1][0], "max_points": best[-1][1],
            "subsets": len(best)}


# -- output ------------------------------------------------------------------------------------


def _atomic(path: Path, write) -> None:
    """``write(tmp)`` into a temporary file next to ``path``, renamed onto it on success."""
    with atomic_output(Path(path)) as tmp:
        write(tmp)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def best_step(J, g, lengths, rms: float) -> np.ndarray:
    """The db of the largest first-order decrease of F, scaled to a length-weighted RMS wall move ``rms``."""
    sw = np.sqrt(np.repeat(lengths, 2))
    A = J.reshape(-1, J.shape[-1]) * sw[:, None]
    db = np.linalg.lstsq(A, -g.reshape(-1) / sw, rcond=None)[0]
    move = np.sqrt(np.sum((A @ db) ** 2) / np.sum(lengths))
    return db * rms / move


def plot(path: Path, case: Case, pe: dict, masked: dict, steps: dict, params: dict, jacobians: dict,
         rms: float = 0.004) -> None:
    """PE bars, the drag gradient along the chord, and the 16-DoF NURBS / 8-DoF RBF parameterizations.

    The airfoil panels also show each parameterization's steepest first-order drag descent, scaled to
    a length-weighted RMS wall move of ``rms`` chord (exaggerated for the eye).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 10.5))
    grid_spec = fig.add_gridspec(3, 2, height_ratios=[1.3, 0.8, 0.8])
    ax = fig.add_subplot(grid_spec[0, 0])
    names = list(pe)
    x = np.arange(len(names))
    ax.bar(x - 0.27, [pe[n]["lengths"] for n in names], 0.27, label="weights: boundary lengths")
    ax.bar(x, [pe[n]["none"] for n in names], 0.27, label="weights: none")
    ax.bar(x + 0.27, [masked[n] for n in names], 0.27, color="0.7",
           label=f"lengths, g only at x/c >= {LE_CUTOFFS[1]} (diagnostic)")
    for k, n in enumerate(names):
        if n in PAPER:
            ax.plot(k, PAPER[n], "k*", ms=12, label="paper" if n == "NURBS-16" else None)
    ax.set_xticks(x, names)
    ax.set_ylim(0, 1)
    ax.set_ylabel("parametric effectiveness")
    ax.set_title("PE for the SU2 continuous-adjoint drag gradient")
    ax.legend(fontsize=8, loc="upper left")

    ax = fig.add_subplot(grid_spec[0, 1])
    s = np.einsum("nd,nd->n", case.g, case.normals)
    grid = case.grids[10]
    for k, label in ((0, "upper"), (1, "lower")):
        on = np.flatnonzero(grid.curve == k)
        on = on[np.argsort(case.nodes[on, 0])]
        ax.plot(case.nodes[on, 0], s[on], ".-", ms=3, lw=0.8, label=label)
    ax.axvspan(0.0, LE_CUTOFFS[1], color="0.85")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel("x / c")
    ax.set_ylabel(r"$dF/dx \cdot \hat n$ per node")
    ax.set_title(f"drag gradient, normal component (SU2 Surface_Sensitivity; grey: x/c < {LE_CUTOFFS[1]})",
                 fontsize=10)
    ax.legend(fontsize=8)

    ax = fig.add_subplot(grid_spec[1, :])
    n = NURBS_POINTS[16]
    dy = best_step(jacobians["NURBS-16"], case.g, case.lengths, rms)
    moved = []
    for side, c in enumerate(case.curves(n)):
        p = np.asarray(c.control_points)
        ax.plot(p[:, 0], p[:, 1], "o--", color="C0", ms=4, lw=0.5,
                label="control points (moving in y)" if side == 0 else None)
        q = p.copy()
        q[1:-1, 1] += dy[side * (n - 2):(side + 1) * (n - 2)]
        ax.plot(q[1:-1, 0], q[1:-1, 1], "x", color="C3", ms=5, label="moved" if side == 0 else None)
        moved.append(NurbsCurve(q, c.knots, c.degree, c.weights))
    ax.plot([0.0, 1.0], [0.0, 0.0], "ks", ms=6, label="fixed (LE, TE)")
    _airfoil(ax, case.curves(n), "k-", "reference")
    _airfoil(ax, moved, "C3-", f"steepest descent,\nRMS move {rms} c")
    ax.set_title("NURBS-16: 10 control points per side, the interior ones move in y "
                 f"(PE {pe['NURBS-16']['lengths']:.2f})")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))

    ax = fig.add_subplot(grid_spec[2, :])
    markers = {"RBF-4": ("C2", "D", 7), "RBF-6": ("C4", "^", 7), "RBF-8": ("C1", "o", 5)}
    for name, step in steps.items():
        colour, marker, size = markers[name]
        h = np.asarray(step.handles)
        ax.plot(h[:, 0], h[:, 1], marker, color=colour, ms=size, ls="none", label=f"{name} handles")
    f = np.asarray(steps["RBF-8"].fixed)
    ax.plot(f[:, 0], f[:, 1], "ks", ms=6, label="fixed handles (LE, TE)")
    p8 = params["RBF-8"]
    b = best_step(jacobians["RBF-8"], case.g, case.lengths, rms)
    h = np.asarray(steps["RBF-8"].handles)
    ax.plot(h[:, 0], h[:, 1] + b, "x", color="C3", ms=6, label="RBF-8 moved")
    points = np.asarray(p8.evaluate(b, "control_points"))
    ref = case.curves()
    moved = [NurbsCurve(points[10 * k:10 * (k + 1)], c.knots, c.degree, c.weights) for k, c in enumerate(ref)]
    _airfoil(ax, ref, "k-", "reference")
    _airfoil(ax, moved, "C3-", f"RBF-8 steepest descent,\nRMS move {rms} c")
    ax.set_title(f"RBF: inverse multiquadric, sigma = {SIGMA} c, {SPACING} stations, y-moves "
                 f"(RBF-8 PE {pe['RBF-8']['lengths']:.2f})")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    _atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))
    plt.close(fig)


def _airfoil(ax, curves, style: str, label: str) -> None:
    for k, c in enumerate(curves):
        p = np.asarray(c.evaluate(jnp.linspace(0.0, 1.0, 400)))
        ax.plot(p[:, 0], p[:, 1], style, lw=1, label=label if k == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlim(-0.03, 1.03)
    ax.set_ylim(-0.14, 0.15)
    ax.set_xlabel("x / c")
    ax.set_ylabel("y / c")


# -- main --------------------------------------------------------------------------------------


def main(argv=None, *, sweep: bool = True) -> Results:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="rae2822-effectiveness", help="output folder")
    ap.add_argument("--no-sweep", action="store_true", help="skip the RBF spacing / sigma sweep")
    args = ap.parse_args(argv)
    sweep = sweep and not args.no_sweep
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    case = load_case()
    g, lengths = case.g, case.lengths
    jacobians: dict[str, np.ndarray] = {}
    nurbs: dict[str, dict] = {}
    # every control point of the 10-point fit: NURBS-16 is its interior columns, the RBF chain rule uses all
    J_all = control_point_jacobian(case.grids[10], case.curves(10), [list(range(10))] * 2)
    J_interior = J_all[:, :, [k for c in range(2) for k in range(10 * c + 1, 10 * c + 9)]]
    for dof, n in NURBS_POINTS.items():
        interior = list(range(1, n - 1))
        name = f"NURBS-{dof}"
        jacobians[name] = (J_interior if n == 10 else
                           control_point_jacobian(case.grids[n], case.curves(n), [interior, interior]))
        nurbs[name] = {"control_points_per_side": n, "moving_indices_per_side": interior,
                       "moving_x_upper": np.asarray(case.curves(n)[0].control_points)[interior, 0].round(4)
                       .tolist()}

    steps, params, chain_error = {}, {}, {}
    rbf: dict[str, dict] = {}
    for dof, n in RBF_PER_SIDE.items():
        name = f"RBF-{dof}"
        steps[name] = rbf_step(case.curves(), n)
        params[name] = rbf_parameterization(case, steps[name])
        jacobians[name] = np.asarray(params[name].jacobian(params[name].zeros()))
        if sweep:  # the sweep's cheap Jacobians, checked against Parameterization's
            chain = rbf_jacobian_by_chain_rule(case, steps[name], J_all)
            chain_error[name] = float(np.abs(chain - jacobians[name]).max())
        rbf[name] = {"handles": np.asarray(steps[name].handles).round(5).tolist(),
                     "fixed_handles": np.asarray(steps[name].fixed).tolist()}

    pe = {name: effectiveness(J, g, lengths) for name, J in jacobians.items()}
    masked = {}
    for cut in LE_CUTOFFS:
        g_cut = g * (case.nodes[:, 0] >= cut)[:, None]
        masked[str(cut)] = {name: effectiveness(J, g_cut, lengths) for name, J in jacobians.items()}

    subsets = {}
    for dof, chosen in SUBSETS_OF_10.items():
        cols = [k - 1 for k in chosen]
        J = J_interior[:, :, cols + [8 + k for k in cols]]
        subsets[f"NURBS-{dof}"] = {"moving_indices_per_side": chosen, **effectiveness(J, g, lengths),
                                   "range_over_subsets_lengths": _subset_range(J_interior, g, lengths,
                                                                               len(chosen))}

    rbf_sweep = []
    if sweep:
        for spacing in SPACINGS:
            for sigma in SWEEP_SIGMAS:
                row = {"spacing": spacing, "sigma": sigma}
                for dof, n in RBF_PER_SIDE.items():
                    J = rbf_jacobian_by_chain_rule(case, rbf_step(case.curves(), n, spacing, sigma), J_all)
                    row[f"RBF-{dof}"] = effectiveness(J, g, lengths)
                rbf_sweep.append(row)

    s = np.einsum("nd,nd->n", g, case.normals)
    near_le = case.nodes[:, 0] < LE_CUTOFFS[1]
    fit_report = {}
    for n, (up, lo) in case.fits.items():
        grid = case.grids[n]
        fit_report[str(n)] = {
            "airfoil_points_max_distance": max(up.max_error, lo.max_error),
            "airfoil_points_rms_distance": float(np.sqrt(np.mean(np.concatenate([up.errors, lo.errors])**2))),
            "mesh_nodes_max_distance": float(grid.residual.max() * grid.diagonal),
        }
    masked_lengths = {k: v["lengths"] for k, v in masked[str(LE_CUTOFFS[1])].items()}
    plot(out / "effectiveness.png", case, pe, masked_lengths, steps, params, jacobians)
    elapsed = time.perf_counter() - t0
    report = {
        "description": "parametric effectiveness on the RAE 2822, SU2 continuous-adjoint drag gradient",
        "pe": {name: {"n_dof": int(jacobians[name].shape[-1]),
                      "weights_boundary_lengths": v["lengths"], "weights_none": v["none"],
                      "paper": PAPER.get(name)} for name, v in pe.items()},
        "ratio_rbf8_to_nurbs16": {
            "weights_boundary_lengths": pe["RBF-8"]["lengths"] / pe["NURBS-16"]["lengths"],
            "weights_none": pe["RBF-8"]["none"] / pe["NURBS-16"]["none"],
            "paper": PAPER["RBF-8"] / PAPER["NURBS-16"]},
        "weights": {"boundary_lengths": "jaxmorph.io.wall_normals areas: half of each node's two wall edges",
                    "total_length": float(lengths.sum()), "min": float(lengths.min()),
                    "max": float(lengths.max()), "none": "all nodes weighted equally"},
        "nurbs": {"construction": "fit with 8/9/10 control points per side, every interior point moves in y",
                  **nurbs},
        "nurbs_subsets_of_10_point_fit": {
            "rule": "16: points 1-8; 14: drop point 8 (nearest the TE); 12: also drop point 7",
            **subsets},
        "rbf": {"kernel": "inverse_multiquadric", "sigma": SIGMA, "spacing": SPACING,
                "stations": "x_k = ((k + 1/2) / n)^2", "offset_from_surface": OFFSET,
                "direction": "y", **rbf,
                "chain_rule_check_max_abs": chain_error},
        "rbf_sweep": rbf_sweep,
        "gradient": {
            "field": "Surface_Sensitivity (SU2 6 restart: a density) * the node's dual length * unit normal "
                     "out of the flow domain (read_su2_sensitivity with the run's config keys)",
            "normal_component_range": [float(s.min()), float(s.max())],
            f"share_of_g2_at_x_below_{LE_CUTOFFS[1]}": float((s[near_le] ** 2).sum() / (s ** 2).sum()),
            f"share_of_g2_over_lengths_at_x_below_{LE_CUTOFFS[1]}":
                float((s[near_le] ** 2 / lengths[near_le]).sum() / (s ** 2 / lengths).sum()),
        },
        "le_masked_diagnostic": {"note": "g set to zero at x/c < cutoff; chosen after seeing the data",
                                 **masked},
        "fit_error_chord_units": fit_report,
        "sources": {key: {"path": str((DATA / f).relative_to(ROOT)), "origin": origin,
                          "sha256": _sha256(DATA / f)} for key, (f, origin) in FILES.items()},
        "differences_from_paper": [
            "gradient: SU2 continuous adjoint (RANS-SA, frozen viscosity, the SU2 test case's conditions), "
            "not the paper's adjoint at M 0.725, 2.92 deg, Re 6.5e6; it oscillates node to node near "
            "the leading edge",
            "free-node reference: it can follow that oscillation, the smooth parameterizations cannot",
            "fits of rae2822.dat and handle placement / sigma are ours (the paper's figures are not "
            "available to us)",
            "norm weights: the paper does not state them; both boundary lengths and equal weights are given",
        ],
        "run_time_s": round(elapsed, 2),
        "run_time_note": "main() from start to report, without the Python / JAX imports",
    }
    _atomic(out / "report.json", lambda tmp: Path(tmp).write_text(json.dumps(report, indent=2) + "\n"))

    print(f"{'parameterization':<17}{'DoF':>4}{'PE (lengths)':>14}{'PE (none)':>11}{'paper':>7}"
          f"{'x/c>=' + str(LE_CUTOFFS[1]):>11}")
    for name, v in pe.items():
        paper = f"{PAPER[name]:.2f}" if name in PAPER else "-"
        print(f"{name:<17}{jacobians[name].shape[-1]:>4}{v['lengths']:>14.3f}{v['none']:>11.3f}{paper:>7}"
              f"{masked[str(LE_CUTOFFS[1])][name]['lengths']:>11.3f}")
    for name, v in subsets.items():
        r = v["range_over_subsets_lengths"]
        print(f"{name + ' (of 10)':<17}{2 * len(v['moving_indices_per_side']):>4}{v['lengths']:>14.3f}"
              f"{v['none']:>11.3f}   (lengths, any subset: {r['min']:.3f}-{r['max']:.3f})")
    ratio = report["ratio_rbf8_to_nurbs16"]
    print(f"RBF-8 / NURBS-16: {ratio['weights_boundary_lengths']:.2f} (lengths), {ratio['weights_none']:.2f} "
          f"(none); paper {ratio['paper']:.2f}")
    share = report["gradient"][f"share_of_g2_at_x_below_{LE_CUTOFFS[1]}"]
    print(f"x/c < {LE_CUTOFFS[1]} holds {share:.0%} of |g|^2 (SU2's continuous adjoint oscillates there); "
          "the last column ignores it -- a diagnostic, see the module docstring")
    print(f"wrote {out / 'report.json'} and {out / 'effectiveness.png'} ({elapsed:.1f} s)")
    return Results(report, jacobians, case, params)


if __name__ == "__main__":
    main()
