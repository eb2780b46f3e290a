r"""The paper's RAE 2822 case in one script: fit, two-step morph, PE, SU2 mesh, NeuralFoil SLSQP.

Parts (``--parts``, comma separated; all by default):

``fit``
    ``tests/data/rae2822.dat`` fitted by two cubic NURBS curves (upper and
    lower side, leading edge to trailing edge, common vertical tangent at the
    leading edge) with 8, 9 and 10 control points per side; the 192 wall
    nodes of the SU2 mesh's ``AIRFOIL`` marker projected onto the 10-point
    fit.  Distances of the data points and of the mesh nodes to the fit.
``two_step``
    The paper's two-step morph (its figure 4) on the 10-point fit: step 1,
    two global inverse-multiquadric handles off the airfoil; step 2, four
    local Wendland-C2 handles on the surface, carried by step 1 (passive)
    before they act.  A picture with the handles of both steps at their
    initial, passive and final positions and the curves after each step.
``pe``
    The parametric-effectiveness table with SU2's drag adjoint, computed by
    ``examples/rae2822_effectiveness/rae2822_effectiveness.py`` (imported and
    run into ``OUT/effectiveness/``; skipped with ``--quick``).
``mesh``
    The two-step morph carried to the whole SU2 RANS mesh
    (``tests/data/mesh_RAE2822_turb.su2``): ``Parameterization(...,
    volume=VolumeDeformer(...))``, written as ``rae2822_morphed.su2``, read
    back (markers and element counts compared) and its cell quality measured
    against the input mesh.
``slsqp``
    Drag minimization with NeuralFoil: SciPy's SLSQP minimizes C_d subject to
    C_L >= C_L0, C_m >= C_m0, area >= A0 (and NeuralFoil's analysis confidence
    >= 0.9, to stay where its network was trained), for NURBS control-point
    parameterizations (12, 14, 16 DoF) and RBF-handle parameterizations (4,
    6, 8 DoF), as the paper's figure 14.  Needs ``pip install neuralfoil``
    (the ``examples`` extra).

The flow conditions, how the gradients are obtained and what NeuralFoil is
and is not valid for are in this folder's README.md.  In short: NeuralFoil
0.3.3 is a network trained on XFoil (incompressible panel method + boundary
layer); it has no Mach input.  We run it at Re 6.5e6 and alpha 2.31 deg (the
SU2 case's) with M = 0: a low-speed profile-drag problem, not the paper's
transonic one.

The morphed curves are written as STEP (one edge per curve, z = 0) and
their control points as JSON; ``report.json`` collects every figure.
``--quick`` runs a reduced version (no PE, two of the six parameterizations)
for the tests.

    python examples/rae2822/rae2822_case.py [--out rae2822-case] [--quick] [--parts fit,two_step,...]
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

import jaxmorph as jm
from jaxmorph.design import Parameterization, area
from jaxmorph.grid import project_curve_grid
from jaxmorph.io import atomic_output, read_mesh, read_surface_grid, write_mesh
from jaxmorph.nurbs import NurbsCurve, fit_curve
from jaxmorph.volume import VolumeDeformer, quality

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
EFFECTIVENESS = ROOT / "examples" / "rae2822_effectiveness" / "rae2822_effectiveness.py"
MESH = "mesh_RAE2822_turb.su2"
MARKER, FARFIELD = "AIRFOIL", "FARFIELD"
PARTS = ("fit", "two_step", "pe", "mesh", "slsqp")

# -- the two-step morph (the paper's figure 4) ---------------------------------------------------
STEP1_HANDLES = [[0.5, 0.3], [0.5, -0.3]]  # global: off the airfoil
STEP1_SIGMA = 1.0
STEP2_STATIONS = (0.25, 0.65)  # local: on the surface, upper and lower side
STEP2_SIGMA = 0.35
ENDS = [[0.0, 0.0], [1.0, 0.0]]  # leading and trailing edge: fixed handles in both steps
SCALE = 0.01  # chord per unit of b
TWO_STEP_B = [4.0, 1.5, 2.0, -1.5, -1.5, 1.5]  # step 1 (2 DoF), then step 2 (4 DoF)

# -- the NeuralFoil study ----------------------------------------------------------------------
FLOW = {"alpha_deg": 2.31, "Re": 6.5e6, "mach_used": 0.0, "n_crit": 9.0, "xtr_upper": 1.0,
        "xtr_lower": 1.0, "model_size": "xlarge"}
SU2_CASE = {"mach": 0.729, "alpha_deg": 2.31, "Re": 6.5e6}
SAMPLES_PER_SIDE = 100  # curve points per side given to NeuralFoil (cosine spacing in t)
KULFAN_STEP = 1e-5  # central-difference step on the Kulfan parameters (weights are O(0.1))
CONFIDENCE_MIN = 0.9
BOUND = 2.0  # |b| <= 2: 0.02 chord of control-point / handle travel
NURBS_POINTS = {12: 8, 14: 9, 16: 10}
RBF_PER_SIDE = {4: 2, 6: 3, 8: 4}
CONSTRAINTS = ("C_L", "C_m", "area", "confidence")


def _atomic(path: Path, write) -> None:
    with atomic_output(Path(path)) as tmp:
        write(tmp)


def _write_json(path: Path, data) -> None:
    _atomic(path, lambda tmp: Path(tmp).write_text(json.dumps(data, indent=2) + "\n"))


@functools.lru_cache(maxsize=1)
def _effectiveness_module():
    spec = importlib.util.spec_from_file_location("rae2822_effectiveness", EFFECTIVENESS)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# -- geometry ----------------------------------------------------------------------------------


class Airfoil(NamedTuple):
    fits: dict  # control points per side -> (upper CurveFit, lower CurveFit)
    data: np.ndarray  # rae2822.dat, TE -> upper -> LE -> lower
    grid: object  # ProjectedCurveGrid of the mesh's wall nodes on the 10-point fit
    marker_nodes: np.ndarray  # (192, 2) wall nodes, grid order
    marker_ids: np.ndarray  # their node numbers in the mesh

    def curves(self, n: int = 10) -> tuple[NurbsCurve, NurbsCurve]:
        return self.fits[n][0].curve, self.fits[n][1].curve


def load_airfoil(sizes=(8, 9, 10)) -> Airfoil:
    data = np.loadtxt(DATA / "rae2822.dat", skiprows=1)
    le = int(np.argmin(data[:, 0]))
    fits = {n: (fit_curve(data[: le + 1][::-1], n, 3, start_tangent=(0.0, 1.0)),
                fit_curve(data[le:], n, 3, start_tangent=(0.0, -1.0))) for n in sizes}
    marker = read_surface_grid(DATA / MESH, marker=MARKER)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the mesh's wall lies up to 1.7e-3 chord off the fit: reported
        grid = project_curve_grid([fits[10][0].curve, fits[10][1].curve], marker.points, on_error="warn")
    return Airfoil(fits, data, grid, np.asarray(marker.points), np.asarray(marker.node_ids))


def fit_report(airfoil: Airfoil) -> dict:
    out = {}
    for n, (up, lo) in airfoil.fits.items():
        errors = np.concatenate([up.errors, lo.errors])
        out[f"{n}_control_points_per_side"] = {
            "dat_points_max_distance": float(errors.max()),
            "dat_points_rms_distance": float(np.sqrt(np.mean(errors**2))),
            "control_points_upper": np.asarray(up.curve.control_points).tolist(),
            "control_points_lower": np.asarray(lo.curve.control_points).tolist(),
        }
    g = airfoil.grid
    out["mesh_wall_nodes"] = {"count": int(g.n_nodes), "on_10_point_fit_max_distance":
                              float(g.residual.max() * g.diagonal),
                              "note": "the SU2 mesh's airfoil is not exactly rae2822.dat's shape"}
    return out


def write_curves_step(curves, path: Path) -> Path:
    """The curves as STEP edges (lifted to z = 0), through OCC; atomic."""
    from OCP.BRep import BRep_Builder
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.Message import Message
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer
    from OCP.TopoDS import TopoDS_Compound

    from jaxmorph.io import curve_to_occ

    compound = TopoDS_Compound()
    builder = BRep_Builder()
    builder.MakeCompound(compound)
    for c in curves:
        p = np.asarray(c.control_points)
        lifted = NurbsCurve(np.column_stack([p, np.zeros(len(p))]), c.knots, c.degree, c.weights)
        builder.Add(compound, BRepBuilderAPI_MakeEdge(curve_to_occ(lifted)).Edge())

    def write(tmp):
        messenger = Message.DefaultMessenger_s()  # OCC's transfer statistics off, as jaxmorph.io does
        printers = list(messenger.Printers())
        for p in printers:
            messenger.RemovePrinter(p)
        try:
            writer = STEPControl_Writer()
            writer.Transfer(compound, STEPControl_AsIs)
            status = writer.Write(tmp)
        finally:
            for p in printers:
                messenger.AddPrinter(p)
        if status != IFSelect_RetDone:
            raise RuntimeError(f"{path}: OCC could not write the STEP file")

    _atomic(path, write)
    return path


def curves_json(curves) -> dict:
    return {name: {"degree": int(c.degree), "knots": [float(k) for k in c.knots],
                   "control_points": np.asarray(c.control_points).tolist()}
            for name, c in zip(("upper", "lower"), curves)}


# -- the two-step morph ------------------------------------------------------------------------


def two_step_design(curves) -> jm.DesignSpace:
    """Step 1: 2 global IMQ handles; step 2: 4 Wendland-C2 handles on the surface; y moves."""
    on_surface = []
    for c in curves:
        p = np.asarray(c.evaluate(jnp.linspace(0.0, 1.0, 2001)))
        on_surface += [[x, float(np.interp(x, p[:, 0], p[:, 1]))] for x in STEP2_STATIONS]
    step1 = jm.MorphStep(STEP1_HANDLES, "inverse_multiquadric", STEP1_SIGMA, fixed=ENDS)
    step2 = jm.MorphStep(on_surface, "wendland_c2", STEP2_SIGMA, fixed=ENDS)
    dofs = [jm.Dof(0, k, "y", SCALE) for k in range(len(STEP1_HANDLES))]
    dofs += [jm.Dof(1, k, "y", SCALE) for k in range(len(on_surface))]
    return jm.DesignSpace([step1, step2], dofs)


def two_step_morph(curves, design: jm.DesignSpace, b) -> dict:
    """Curves after step 1 and after both steps, and every handle's positions."""
    points = jnp.concatenate([c.control_points for c in curves])
    d = design.displacements(jnp.asarray(b, dtype=jnp.float64))
    after1 = design.morph.steps[0:1]
    one = jm.MultiStepMorph(after1)(points, d[:1]).points
    both = design.morph(points, d)
    sizes = np.cumsum([0] + [int(c.control_points.shape[0]) for c in curves])

    def split(p):
        return tuple(NurbsCurve(p[a:z], c.knots, c.degree, c.weights)
                     for c, a, z in zip(curves, sizes[:-1], sizes[1:]))

    return {"after_step1": split(one), "final": split(both.points), "handles": both.handles,
            "displacements": [np.asarray(x) for x in d]}


def plot_two_step(path: Path, curves, morph: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h1, h2 = morph["handles"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.0), sharey=True)
    t = jnp.linspace(0.0, 1.0, 400)
    for ax, title, before, after in ((axes[0], "step 1: global IMQ handles active", curves,
                                      morph["after_step1"]),
                                     (axes[1], "step 2: local Wendland-C2 handles active",
                                      morph["after_step1"], morph["final"])):
        for k, c in enumerate(before):
            p = np.asarray(c.evaluate(t))
            ax.plot(p[:, 0], p[:, 1], color="0.55", lw=1.2, label="shape before the step" if k == 0 else None)
        for k, c in enumerate(after):
            p = np.asarray(c.evaluate(t))
            ax.plot(p[:, 0], p[:, 1], color="k", lw=1.5, label="shape after the step" if k == 0 else None)
        ax.plot(*np.asarray(ENDS).T, "ks", ms=5, mfc="w", label="fixed handles (LE, TE)")
        ax.set_aspect("equal")
        ax.set_xlim(-0.05, 1.05)
        ax.set_ylim(-0.36, 0.36)
        ax.set_xlabel("x / c")
        ax.set_title(title, fontsize=10)
    ax = axes[0]
    a0, a1 = np.asarray(h1.passive), np.asarray(h1.final)
    ax.plot(*a0.T, "o", color="C3", ms=7, mfc="w", label="active, initial")
    ax.plot(*a1.T, "o", color="C3", ms=7, label="active, final")
    for p, q in zip(a0, a1):
        ax.annotate("", q, p, arrowprops={"arrowstyle": "->", "color": "C3"})
    p0, p1 = np.asarray(h2.initial), np.asarray(h2.passive)
    ax.plot(*p0.T, "^", color="C2", ms=7, mfc="w", label="passive, initial")
    ax.plot(*p1.T, "^", color="C2", ms=7, label="passive, carried by step 1")
    ax.set_ylabel("y / c")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3)
    ax = axes[1]
    b0, b1 = np.asarray(h2.passive), np.asarray(h2.final)
    ax.plot(*p0.T, "^", color="C2", ms=6, mfc="w", alpha=0.5, label="step-2 handles, reference")
    ax.plot(*b0.T, "o", color="C2", ms=7, mfc="w", label="active, initial (= passive after step 1)")
    ax.plot(*b1.T, "o", color="C2", ms=7, label="active, final")
    for p, q in zip(b0, b1):
        ax.annotate("", q, p, arrowprops={"arrowstyle": "->", "color": "C2"})
    ax.plot(*np.asarray(h1.final).T, "o", color="C3", ms=5, alpha=0.4, label="step-1 handles (done)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3)
    fig.tight_layout()
    _atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=80))
    plt.close(fig)


# -- the SU2 mesh ------------------------------------------------------------------------------


def mesh_part(airfoil: Airfoil, design: jm.DesignSpace, b, out: Path) -> tuple[dict, Parameterization]:
    mesh = read_mesh(DATA / MESH)
    wall, far = mesh.marker_nodes(MARKER), mesh.marker_nodes(FARFIELD)
    if not np.array_equal(wall, airfoil.marker_ids):
        raise RuntimeError(f"{MESH}: marker {MARKER} nodes differ from the surface grid's")
    curves = list(airfoil.curves())
    surface_only = Parameterization(curves, design, surface_grid=airfoil.grid)
    # the deformer's sources are chosen on the snap onto the fit plus the DoF modes
    modes = np.moveaxis(np.asarray(surface_only.jacobian(surface_only.zeros())), -1, 0) * 2.0
    snap = np.asarray(airfoil.grid.update(curves)) - mesh.points[wall]
    volume = VolumeDeformer(mesh.points, wall, far, reference_displacements=snap[None] + modes)
    param = Parameterization(curves, design, surface_grid=airfoil.grid, volume=volume)
    points = np.asarray(param.volume_nodes(jnp.asarray(b)))
    path = write_mesh(mesh.with_points(points), out / "rae2822_morphed.su2")
    again = read_mesh(path)
    q = quality(again, reference=mesh)
    wall_now = np.asarray(param.surface_nodes(jnp.asarray(b)))
    report = {
        "file": path.name,
        "nodes": int(points.shape[0]),
        "element_counts": again.element_counts(),
        "marker_counts": again.marker_counts(),
        "reread_same_element_counts": again.element_counts() == mesh.element_counts(),
        "reread_same_markers": again.marker_counts() == mesh.marker_counts(),
        "reread_points_equal": bool(np.array_equal(again.points, points)),
        "wall_error_vs_surface_grid": float(np.abs(points[wall] - wall_now).max()),
        "farfield_moved": float(np.abs(points[far] - mesh.points[far]).max()),
        "largest_wall_move": float(np.linalg.norm(points[wall] - mesh.points[wall], axis=1).max()),
        "snap_onto_fit_max": float(np.linalg.norm(snap, axis=1).max()),
        "quality": {"cells": q.n_cells, "inverted": q.n_inverted, "min_area_ratio": q.min_ratio,
                    "min_area": q.min_measure, "worst": list(q.worst) if q.worst else None,
                    "summary": q.summary()},
        "volume_sources": int(np.asarray(volume.source_indices).shape[0]),
    }
    return report, param


# -- NeuralFoil --------------------------------------------------------------------------------


def sample_coordinates(curves, t):
    """Selig order (upper TE -> LE -> lower TE) of the curves at parameters t; the LE once."""
    upper, lower = curves
    return jnp.concatenate([upper.evaluate(t)[::-1], lower.evaluate(t)[1:]])


class NeuralFoil:
    """C_L, C_d, C_m and NeuralFoil's confidence of an airfoil given as coordinates, with gradients.

    The coordinates are the two curves sampled at fixed parameters (Selig
    order: upper TE -> LE -> lower TE).  NeuralFoil's network takes a Kulfan
    (CST) description: 8 + 8 weights, a leading-edge weight and a TE
    thickness.  Its coordinate route fits them by linear least squares on the
    points' x (AeroSandbox's ``get_kulfan_parameters``); here the same
    least squares is set up with the TE thickness held at zero, because
    these airfoils have a closed trailing edge by construction (both curves
    end at the fixed TE handle).  AeroSandbox fits the TE thickness freely
    and drops it only when it comes out negative, a switch that made the
    8-point fit's reference airfoil 1e-4 chord thick at the TE and moved
    its C_L by 2 %; a closed fit has no such switch.

    k = A(x)^+ y, so dC/dy = (dC/dk) A^+, with dC/dk by central differences
    of the network (its NumPy code has no derivatives).  A depends on x only;
    the design variables move y only, and at fixed curve parameters the
    sample x then never changes (checked on every call), so dC/dx is not
    needed.
    """

    def __init__(self, t, x, flow: dict = FLOW):
        import neuralfoil

        self.nf = neuralfoil
        self.flow = dict(flow)
        self.t = jnp.asarray(t)
        self.x0 = np.asarray(x, dtype=np.float64)
        self.A = self.kulfan_matrix(self.x0)
        self.pinv = np.linalg.pinv(self.A)

    @classmethod
    def on(cls, curves, samples: int = SAMPLES_PER_SIDE, flow: dict = FLOW) -> NeuralFoil:
        """Samples at ``samples`` cosine-spaced parameters per side of (upper, lower)."""
        t0, t1 = curves[0].domain
        t = jnp.asarray(t0 + (t1 - t0) * 0.5 * (1.0 - np.cos(np.linspace(0.0, np.pi, samples))))
        return cls(t, np.asarray(sample_coordinates(curves, t))[:, 0], flow)

    def coordinates(self, curves):
        """(2 samples - 1, 2) Selig-ordered points of (upper, lower); a JAX function of the curves."""
        return sample_coordinates(curves, self.t)

    @staticmethod
    def kulfan_matrix(x: np.ndarray, n: int = 8) -> np.ndarray:
        """AeroSandbox's least-squares rows: lower weights, upper weights, LE weight (TE closed)."""
        from math import comb

        x = np.asarray(x, dtype=np.float64)
        is_upper = np.arange(x.size) <= int(np.argmin(x))
        c = np.sqrt(x) * (1.0 - x)  # class function, N1 = 0.5, N2 = 1
        k = np.arange(n)
        bernstein = np.array([comb(n - 1, i) for i in k])[None, :] * x[:, None] ** k \
            * (1.0 - x[:, None]) ** (n - 1 - k)
        cs = c[:, None] * bernstein
        le = x * np.maximum(1.0 - x, 0.0) ** (n + 0.5)
        up = is_upper[:, None]
        return np.column_stack([np.where(up, 0.0, cs), np.where(up, cs, 0.0), le])

    def kulfan(self, coordinates) -> np.ndarray:
        xy = np.asarray(coordinates)
        if np.abs(xy[:, 0] - self.x0).max() > 1e-12:
            raise ValueError("coordinates: the sample x moved; the gradient here assumes y-only moves")
        return self.pinv @ xy[:, 1]

    def _run(self, k: np.ndarray) -> dict:
        """The network on one or more Kulfan vectors (rows of k, 17 columns)."""
        k = np.atleast_2d(k)
        f = self.flow
        out = self.nf.get_aero_from_kulfan_parameters(
            {"lower_weights": k[:, :8].T, "upper_weights": k[:, 8:16].T, "leading_edge_weight": k[:, 16],
             "TE_thickness": np.zeros(k.shape[0])},
            alpha=f["alpha_deg"], Re=f["Re"], n_crit=f["n_crit"], xtr_upper=f["xtr_upper"],
            xtr_lower=f["xtr_lower"], model_size=f["model_size"])
        return np.column_stack([out["CL"], out["CD"], out["CM"], out["analysis_confidence"]])

    def transition(self, coordinates) -> dict:
        """NeuralFoil's transition locations x/c (upper, lower) for the coordinates."""
        k = np.atleast_2d(self.kulfan(coordinates))
        f = self.flow
        out = self.nf.get_aero_from_kulfan_parameters(
            {"lower_weights": k[:, :8].T, "upper_weights": k[:, 8:16].T, "leading_edge_weight": k[:, 16],
             "TE_thickness": np.zeros(1)}, alpha=f["alpha_deg"], Re=f["Re"], n_crit=f["n_crit"],
            xtr_upper=f["xtr_upper"], xtr_lower=f["xtr_lower"], model_size=f["model_size"])
        return {"upper": float(out["Top_Xtr"][0]), "lower": float(out["Bot_Xtr"][0])}

    def __call__(self, coordinates, gradient: bool = True):
        """(values (4,) = C_L, C_d, C_m, confidence; dvalues/dcoordinates (4, M, 2) or None)."""
        k = self.kulfan(coordinates)
        if not gradient:
            return self._run(k)[0], None
        h = KULFAN_STEP
        cases = np.vstack([k, k + h * np.eye(k.size), k - h * np.eye(k.size)])
        y = self._run(cases)
        dk = (y[1:1 + k.size] - y[1 + k.size:]).T / (2 * h)  # (4, 17)
        dy = dk @ self.pinv  # (4, M)
        d = np.zeros((4,) + np.asarray(coordinates).shape)
        d[:, :, 1] = dy
        return y[0], d


class Study(NamedTuple):
    """A parameterization and its one output: the NeuralFoil samples (M rows), then [area, 0].

    One callable, so `Parameterization` compiles one value and one vjp per parameterization.
    """

    name: str
    param: Parameterization
    outputs: object  # callable of the morphed curves -> (M + 1, 2)

    def evaluate(self, b) -> tuple[np.ndarray, float]:
        """(coordinates (M, 2), area) at b."""
        v = np.asarray(self.param.evaluate(jnp.asarray(b, dtype=jnp.float64), self.outputs))
        return v[:-1], float(v[-1, 0])


def nurbs_parameterization(curves, n_dof: int) -> Parameterization:
    """Every interior control point moves in y: a one-step morph whose handles are the control points.

    The handles sit on the interior control points and the LE and TE points
    are fixed handles, so every control point is an interpolation centre;
    with a Wendland-C2 support below the smallest distance between them the
    interpolation matrix is the identity and each control point moves by
    exactly its own DoF -- the paper's NURBS control-point parameterization.
    """
    moving = np.concatenate([np.asarray(c.control_points)[1:-1] for c in curves])
    if moving.shape[0] != n_dof:
        raise ValueError(f"n_dof: {n_dof} DoF but {moving.shape[0]} interior control points")
    fixed = np.asarray(ENDS)
    centres = np.vstack([moving, fixed])
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    sigma = 0.9 * d[d > 0].min()
    step = jm.MorphStep(moving, "wendland_c2", sigma, fixed=fixed)
    dofs = [jm.Dof(0, k, "y", SCALE, -BOUND, BOUND) for k in range(n_dof)]
    return Parameterization(list(curves), jm.DesignSpace([step], dofs))


def rbf_parameterization(curves, n_per_side: int) -> Parameterization:
    """The PE example's RBF handles (IMQ, sigma 0.25 c, 0.05 c off the surface), y moves, LE/TE fixed."""
    step = _effectiveness_module().rbf_step(curves, n_per_side)
    dofs = [jm.Dof(0, k, "y", SCALE, -BOUND, BOUND) for k in range(step.n_handles)]
    return Parameterization(list(curves), jm.DesignSpace([step], dofs))


def make_studies(airfoil: Airfoil, names, flow: dict = FLOW) -> tuple[list[Study], NeuralFoil]:
    nf = NeuralFoil.on(airfoil.curves(10), flow=flow)
    studies = []
    for name in names:
        kind, dof = name.split("-")
        dof = int(dof)
        if kind == "NURBS":
            curves = airfoil.curves(NURBS_POINTS[dof])
            param = nurbs_parameterization(curves, dof)
        else:
            curves = airfoil.curves(10)
            param = rbf_parameterization(curves, RBF_PER_SIDE[dof])

        def outputs(model, _t=nf.t):  # the same curve parameters for every parameterization
            a = area(list(model), [False, True])
            return jnp.concatenate([sample_coordinates(model, _t), jnp.stack([a, 0.0 * a])[None]])

        studies.append(Study(name, param, outputs))
    return studies, nf


def analysis_for(study: Study, nf: NeuralFoil) -> NeuralFoil:
    """NeuralFoil on this study's sample x (the fits with 8, 9, 10 points differ slightly)."""
    x = study.evaluate(study.param.zeros())[0][:, 0]
    if np.array_equal(x, nf.x0):
        return nf
    return NeuralFoil(nf.t, x, nf.flow)


class Problem:
    """One parameterization's SLSQP problem; values and gradients cached per b."""

    def __init__(self, study: Study, nf: NeuralFoil):
        self.study, self.param = study, study.param
        self.nf = analysis_for(study, nf)
        self._cache: dict = {}
        v0, _ = self.values(self.param.zeros())
        self.reference = v0  # C_L, C_d, C_m, confidence, area at b = 0

    def values(self, b):
        """(C_L, C_d, C_m, confidence, area) and their gradients (5, n_dof) at b."""
        b = np.asarray(b, dtype=np.float64)
        key = b.tobytes()
        if key not in self._cache:
            p, s = self.param, self.study
            xy, a = s.evaluate(b)
            aero, d = self.nf(xy)
            cotangents = np.zeros((5,) + (xy.shape[0] + 1, 2))
            cotangents[:4, :-1] = d
            cotangents[4, -1, 0] = 1.0  # the area
            grads = np.asarray(p.gradient(b, cotangents, s.outputs))  # five vjps, one per function
            self._cache = {key: (np.append(aero, a), grads)}
        return self._cache[key]

    def objective(self, b):
        v, g = self.values(b)
        return v[1] / self.reference[1], g[1] / self.reference[1]

    def constraints(self, b):
        v, _ = self.values(b)
        r = self.reference
        return np.array([v[0] / r[0] - 1.0, (v[2] - r[2]) / abs(r[2]), v[4] / r[4] - 1.0,
                         v[3] - CONFIDENCE_MIN])

    def constraint_jacobian(self, b):
        _, g = self.values(b)
        r = self.reference
        return np.stack([g[0] / r[0], g[2] / abs(r[2]), g[4] / r[4], g[3]])


def run_slsqp(problem: Problem, maxiter: int) -> dict:
    param = problem.param
    lower, upper = (np.asarray(v) for v in param.bounds)
    history = []

    def record(b):
        v, _ = problem.values(b)
        history.append({"cd_ratio": float(v[1] / problem.reference[1]),
                        "constraints": problem.constraints(b).tolist()})

    b0 = np.zeros(param.size)
    record(b0)
    t0 = time.perf_counter()
    res = minimize(problem.objective, b0, jac=True, method="SLSQP", bounds=list(zip(lower, upper)),
                   constraints=[{"type": "ineq", "fun": problem.constraints,
                                 "jac": problem.constraint_jacobian}],
                   callback=lambda b: record(np.asarray(b)), options={"maxiter": maxiter, "ftol": 1e-9})
    seconds = time.perf_counter() - t0
    b = np.asarray(res.x)
    v, _ = problem.values(b)
    c = problem.constraints(b)
    r = problem.reference
    return {
        "n_dof": int(param.size), "iterations": int(res.nit), "function_evaluations": int(res.nfev),
        "success": bool(res.success), "message": str(res.message), "seconds": round(seconds, 2),
        "reference": {"C_L": r[0], "C_d": r[1], "C_m": r[2], "confidence": r[3], "area": r[4]},
        "optimum": {"C_L": v[0], "C_d": v[1], "C_m": v[2], "confidence": v[3], "area": v[4]},
        "cd_ratio": float(v[1] / r[1]), "cd_reduction_percent": float(100 * (1 - v[1] / r[1])),
        "constraints": dict(zip(CONSTRAINTS, c.tolist())),
        "active": [n for n, x in zip(CONSTRAINTS, c) if abs(x) <= 1e-5],
        "bounds_active": int(np.sum((b <= lower + 1e-9) | (b >= upper - 1e-9))),
        "transition_x_reference": problem.nf.transition(problem.study.evaluate(b0)[0]),
        "transition_x_optimum": problem.nf.transition(problem.study.evaluate(b)[0]),
        "b": b.tolist(), "history": history,
    }


def transonic_check(coordinates: np.ndarray, flow: dict = FLOW) -> dict:
    """AeroSandbox's empirical compressible wrapper of NeuralFoil at the SU2 case's Mach (diagnostic)."""
    import aerosandbox as asb
    from aerosandbox.geometry.airfoil.airfoil_families import get_kulfan_parameters

    k = get_kulfan_parameters(np.asarray(coordinates), normalize_coordinates=False)
    af = asb.KulfanAirfoil(lower_weights=k["lower_weights"], upper_weights=k["upper_weights"],
                           leading_edge_weight=k["leading_edge_weight"], TE_thickness=k["TE_thickness"])
    r = af.get_aero_from_neuralfoil(SU2_CASE["alpha_deg"], SU2_CASE["Re"], mach=SU2_CASE["mach"],
                                    model_size=flow["model_size"])
    return {key: float(np.squeeze(r[key])) for key in ("CL", "CD", "CM", "mach_crit", "mach_dd", "Cpmin_0")}


def plot_slsqp(path: Path, results: dict, shapes: dict, flow: dict = FLOW) -> None:
    """Convergence, C_d reached per DoF count, and the optimal shapes' y change (name -> (xy0, xy))."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    axes = axes.ravel()
    colours = {name: f"C{k}" for k, name in enumerate(results)}
    ax = axes[0]
    for name, r in results.items():
        f = [h["cd_ratio"] for h in r["history"]]
        ax.plot(range(len(f)), f, "-" if name.startswith("NURBS") else "--", color=colours[name], label=name)
    ax.set_xlabel("SLSQP iteration")
    ax.set_ylabel("$C_d / C_{d,0}$")
    ax.set_title("convergence", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax = axes[1]
    for kind, marker in (("NURBS", "s-"), ("RBF", "o-")):
        rows = sorted((r["n_dof"], r["cd_ratio"]) for n, r in results.items() if n.startswith(kind))
        if rows:
            what = "control points" if kind == "NURBS" else "handles"
            ax.plot(*zip(*rows), marker, label=f"{kind} ({what})")
    ax.set_xlabel("number of DoF")
    ax.set_ylabel("$C_d / C_{d,0}$ at the optimum")
    ax.set_title("drag reached vs DoF (as the paper's fig. 14)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    for ax, side in ((axes[2], "upper"), (axes[3], "lower")):
        for name, (xy0, xy) in shapes.items():
            m = SAMPLES_PER_SIDE
            rows = slice(0, m) if side == "upper" else slice(m - 1, None)
            ax.plot(xy0[rows, 0], xy[rows, 1] - xy0[rows, 1], "-" if name.startswith("NURBS") else "--",
                    color=colours[name], lw=1.0, label=name)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("x / c")
        ax.set_ylabel("y - y (b = 0)   [chord]")
        ax.set_title(f"optimal shapes, {side} side", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    trip = "free transition (e^9)" if flow["xtr_upper"] >= 1.0 else f"tripped at x/c {flow['xtr_upper']}"
    fig.suptitle(f"min C_d s.t. C_L, C_m, area >= reference: NeuralFoil ({flow['model_size']}), M = 0, "
                 f"Re {flow['Re']:.2g}, alpha {flow['alpha_deg']} deg, {trip}", fontsize=10)
    fig.tight_layout()
    _atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=72))
    plt.close(fig)


# -- main --------------------------------------------------------------------------------------


class Results(NamedTuple):
    report: dict
    airfoil: Airfoil
    design: jm.DesignSpace | None
    two_step: dict | None
    mesh_param: Parameterization | None
    problems: dict  # name -> Problem


def main(argv=None) -> Results:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="rae2822-case", help="output folder")
    ap.add_argument("--quick", action="store_true",
                    help="reduced run: no PE, NURBS-12 and RBF-4 only")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated subset of {', '.join(PARTS)}")
    ap.add_argument("--trip", type=float, default=None,
                    help="NeuralFoil: forced transition at this x/c on both sides (default: free, e^9)")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise ValueError(f"--parts: unknown part(s) {unknown}; choose from {list(PARTS)}")
    flow = dict(FLOW)
    if args.trip is not None:
        if not 0.0 < args.trip <= 1.0:
            raise ValueError(f"--trip must be in (0, 1], got {args.trip}")
        flow["xtr_upper"] = flow["xtr_lower"] = float(args.trip)
    if args.quick and "pe" in parts:
        parts.remove("pe")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    report: dict = {"case": "RAE 2822 (the paper's section 5.1)", "quick": bool(args.quick), "parts": parts,
                    "files": []}
    timings = {}

    t = time.perf_counter()
    airfoil = load_airfoil((8, 10) if args.quick else (8, 9, 10))
    curves = airfoil.curves(10)
    if "fit" in parts:
        report["fit"] = fit_report(airfoil)
        write_curves_step(curves, out / "rae2822_reference.step")
        _write_json(out / "rae2822_reference_curves.json", curves_json(curves))
        report["files"] += ["rae2822_reference.step", "rae2822_reference_curves.json"]
    timings["fit"] = time.perf_counter() - t

    design = morph = mesh_param = None
    b_two = np.asarray(TWO_STEP_B)
    if "two_step" in parts or "mesh" in parts:
        t = time.perf_counter()
        design = two_step_design(curves)
        morph = two_step_morph(curves, design, b_two)
        h1, h2 = morph["handles"]
        report["two_step"] = {
            "step1": {"kernel": "inverse_multiquadric", "sigma": STEP1_SIGMA,
                      "handles": np.asarray(h1.initial).tolist(), "final": np.asarray(h1.final).tolist()},
            "step2": {"kernel": "wendland_c2", "sigma": STEP2_SIGMA,
                      "handles_reference": np.asarray(h2.initial).tolist(),
                      "handles_passive_after_step1": np.asarray(h2.passive).tolist(),
                      "final": np.asarray(h2.final).tolist()},
            "fixed_handles": ENDS, "b": b_two.tolist(), "dof_scale_chord": SCALE,
            "largest_control_point_move": float(np.abs(
                np.concatenate([np.asarray(c.control_points) for c in morph["final"]])
                - np.concatenate([np.asarray(c.control_points) for c in curves])).max()),
        }
        if "two_step" in parts:
            plot_two_step(out / "two_step.png", curves, morph)
            write_curves_step(morph["final"], out / "rae2822_two_step.step")
            _write_json(out / "rae2822_two_step_curves.json", curves_json(morph["final"]))
            report["files"] += ["two_step.png", "rae2822_two_step.step", "rae2822_two_step_curves.json"]
        timings["two_step"] = time.perf_counter() - t

    if "pe" in parts:
        t = time.perf_counter()
        pe = _effectiveness_module().main(["--out", str(out / "effectiveness"), "--no-sweep"])
        keys = ("n_dof", "weights_boundary_lengths", "weights_none", "paper")
        report["pe"] = {name: {k: v[k] for k in keys} for name, v in pe.report["pe"].items()}
        report["pe_note"] = ("SU2 continuous-adjoint drag gradient; see effectiveness/report.json and the "
                             "rae2822_effectiveness example for what differs from the paper")
        report["files"] += ["effectiveness/report.json", "effectiveness/effectiveness.png"]
        timings["pe"] = time.perf_counter() - t

    if "mesh" in parts:
        t = time.perf_counter()
        report["mesh"], mesh_param = mesh_part(airfoil, design, b_two, out)
        report["files"].append("rae2822_morphed.su2")
        timings["mesh"] = time.perf_counter() - t

    problems: dict = {}
    if "slsqp" in parts:
        t = time.perf_counter()
        names = ["NURBS-12", "RBF-4"] if args.quick else [f"NURBS-{d}" for d in NURBS_POINTS] + [
            f"RBF-{d}" for d in RBF_PER_SIDE]
        maxiter = 300
        studies, nf = make_studies(airfoil, names, flow)
        results, shapes = {}, {}
        for study in studies:
            problems[study.name] = Problem(study, nf)
            results[study.name] = run_slsqp(problems[study.name], maxiter)
            b = np.asarray(results[study.name]["b"])
            shapes[study.name] = (study.evaluate(study.param.zeros())[0], study.evaluate(b)[0])
            optimum = study.param.curves(b)
            write_curves_step(optimum, out / f"optimum_{study.name}.step")
            _write_json(out / f"optimum_{study.name}_curves.json", curves_json(optimum))
            report["files"] += [f"optimum_{study.name}.step", f"optimum_{study.name}_curves.json"]
        reference_xy = np.asarray(nf.coordinates(curves))
        plot_slsqp(out / "slsqp.png", results, shapes, flow)
        report["files"].append("slsqp.png")
        import neuralfoil

        table = [{"parameterization": n, "n_dof": r["n_dof"], "cd_ratio": round(r["cd_ratio"], 5),
                  "cd_reduction_percent": round(r["cd_reduction_percent"], 2), "iterations": r["iterations"],
                  "success": r["success"], "active": r["active"]} for n, r in results.items()]
        report["slsqp"] = {
            "tool": f"NeuralFoil {neuralfoil.__version__} (get_aero_from_kulfan_parameters)",
            "flow": flow,
            "su2_case_conditions_not_used": SU2_CASE,
            "problem": "min C_d  s.t.  C_L >= C_L0, C_m >= C_m0, area >= A0, confidence >= "
                       f"{CONFIDENCE_MIN}; |b| <= {BOUND} ({BOUND * SCALE} chord); LE and TE fixed",
            "gradient": "dC/db = Parameterization.gradient(b, dC/dy, output=samples): dC/dy = "
                        "(dC/dkulfan) A^+, dC/dkulfan by central differences of the network, step "
                        f"{KULFAN_STEP}",
            "samples_per_side": SAMPLES_PER_SIDE,
            "table": table, "runs": results,
            "transonic_diagnostic": {
                "what": "AeroSandbox's empirical compressible wrapper "
                        f"(KulfanAirfoil.get_aero_from_neuralfoil) at M {SU2_CASE['mach']}: not optimized",
                "reference": transonic_check(reference_xy, flow),
            },
        }
        timings["slsqp"] = time.perf_counter() - t

    report["run_time_s"] = {k: round(v, 2) for k, v in timings.items()}
    report["run_time_s"]["total"] = round(time.perf_counter() - t_start, 2)
    _write_json(out / "report.json", report)
    if "slsqp" in report:
        print(f"{'parameterization':<12}{'DoF':>4}{'Cd/Cd0':>9}{'iter':>6}  active")
        for row in report["slsqp"]["table"]:
            print(f"{row['parameterization']:<12}{row['n_dof']:>4}{row['cd_ratio']:>9.4f}"
                  f"{row['iterations']:>6}  {', '.join(row['active'])}")
    if "mesh" in report:
        print(f"mesh: {report['mesh']['quality']['summary']}")
    print(f"wrote {out / 'report.json'} ({report['run_time_s']['total']:.1f} s)")
    return Results(report, airfoil, design, morph, mesh_param, problems)


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main()
