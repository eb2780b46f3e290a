r"""Double-elbow duct: two-step handle parameterization, geometric sensitivities and an SQP run.

The paper's duct case (its section 5.2) with everything but the flow
solver: one untrimmed B-spline surface (built by ``make_duct.py``: a circle
swept along a double-elbow path, 76 x 28 = 2,128 control points) morphed by
two RBF steps, its surface grid following through (u, v), the geometric
sensitivity of one handle's z-displacement as normal components (the
paper's figure 17), and SciPy's SLSQP with the 12 -> 102 DoF continuation.
``--model ubend2`` runs the same on the real U-bend duct
``tests/data/ubend2.stp`` (4 untrimmed faces sharing edges; G0 repair on).

Design space (`jaxmorph.DesignSpace`, two `jaxmorph.MorphStep`)
----------------------------------------------------------------
* step 1, global: 4 inverse-multiquadric handles off the surface (wall
  points pushed out along the wall normal by 0.6 section widths), sigma =
  one section width (the kernel's 1/r tail still reaches the whole duct; a
  flatter kernel, sigma = the diagonal, made the solve with the closely
  spaced fixed handles so ill-conditioned that they moved by 5e-8 of a
  width instead of 1e-13); 3 DoF each (x, y, z);
* step 2, local: 30 Wendland-C2 handles on the surface, in rings along the
  duct, support radius 1.5 section widths; 3 DoF each.  Step 1 carries them
  along (the paper's passive handles);
* both steps have fixed handles at the control points of the first two
  and last two rows of control points across the duct (u = const) of every
  face: the inlet and outlet sections and their tangent planes do not move.

12 + 90 = 102 DoF.  A step-1 unit of b moves a handle by 0.1 section widths
(bounds +-5), a step-2 unit by 0.05 (bounds +-2).

Problem (geometric: there is no CFD here)
-----------------------------------------
The paper minimises the total-pressure loss of the duct with an adjoint
flow solver.  This example stands in a smooth, differentiable geometric
objective that rewards what lowers such losses (gentler bends, no dents,
wider sections), the wall's total squared curvature, relative to the
reference:

$$F(b) = \frac{W(b)}{W(0)}, \qquad
  W = \iint_{\text{wall}} (\kappa_1^2 + \kappa_2^2)\, dA
    = \iint (4H^2 - 2K)\, |S_u \times S_v|\, du\, dv,$$

with H and K the mean and Gaussian curvature from the first and second
fundamental forms, integrated by Gauss-Legendre quadrature (ceil(3p/2)
points per knot span along a direction of degree p: 5 x 5 on the bicubic
duct) on every face.  W falls when the elbows straighten and
when the section grows (for a tube of radius r it is about 2 pi L / r plus
the centreline's bending energy weighted by pi r), so the enclosed volume V
is bounded (SLSQP ``ineq``, c >= 0):

* ``volume_growth``:  0.10 - (V / V0 - 1) >= 0  (at most 10 % larger);
* ``volume_kept``:    V / V0 - 1 >= 0            (never smaller);
* ``seam_g1``: 1 - J / (0.1 deg)^2 >= 0, J the mean square of the angle
  between the wall's normals on the two sides of the duct's seam (the
  face's boundary v = 0 / v = 1, where the curvature integral does not
  look): the morph acts on control points and does not keep the three
  poles across the seam collinear by itself (random step-2 designs creased
  it by 1.7 deg; `jaxmorph.G1Repair` removes that, to 0.001 deg, but made
  one evaluation of the quick duct 70x slower, 0.5 s against 7 ms).  The
  U-bend has no seam: its faces meet at corners, so there J = 0.

V is the divergence-theorem flux through the wall, (1/3) of the integral
of (S - o) . n dA with o the inlet's centre, by Gauss quadrature over each
face's whole parameter rectangle (the faces are untrimmed; ceil(3p/2)
points per span and direction of degree p, exact for these polynomial
faces; the same points as W), plus the constant fluxes through the two
fixed sections (fans of triangles to their centres).  The full run checks
it against `jaxmorph.design.volume` (Green's theorem on the trimming
loops, ``check_closed=False``) at the start and at the optimum; that one
is the general tool, but its reverse-mode pass took 0.14 s on the quick
duct against 0.025 s for all three measures here (the two agreed to
1e-15).  All three measures (W, V, J above) are one JAX function of the morphed B-Rep: its
value is ``param.evaluate(b, output=measures)`` and its gradient rows
``param.gradient(b, unit rows, output=measures)`` (``jax.vjp``).

Continuation: phase 1 optimises the 12 step-1 DoF (the others 0), phase 2
all 102 from the phase-1 optimum; one `Parameterization` serves both (each
function compiled once).

Grids
-----
The surface grid is a structured (u, v) grid of every face, given to the
`Parameterization` as nodes and projected once onto the reference; it is
written as quads (VTU, `jaxmorph.write_mesh`) before and after.

Outputs (``--out DIR``), each written atomically:

* ``reference.step`` (the built duct; not for ``ubend2``, whose reference is
  the file in ``tests/data``) and ``morphed.step`` (the optimum), both
  re-read and counted in the report;
* ``grid_reference.vtu``, ``grid_morphed.vtu``;
* ``sensitivity.png``: normal component n . dx/db_k of one handle's
  z-displacement on the reference (red: the wall moves outwards);
* ``convergence.png``: F and V / V0 per SLSQP iteration, both phases;
* ``report.json``: model, design space, the Jacobian check of the
  sensitivity DoF against central differences, the timing of the 102-DoF
  Jacobian against 204 evaluations, the SQP history per phase, final
  constraints, inlet/outlet movement, continuity, run time.

    python examples/double_elbow_duct/duct_case.py [--quick] [--model duct|ubend2] [--out DIR]

``--quick``: a coarser duct (24 control points along the path), coarser
grid and 4 SLSQP iterations per phase (a test runs it).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

import jaxmorph as jm
from jaxmorph.design import Parameterization, volume, volume_breakpoints
from jaxmorph.io import Mesh, atomic_output, check_step

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))

import make_duct  # noqa: E402

MODELS = ("duct", "ubend2")
GAUSS = 3  # Gauss points per knot span along a seam
GROWTH = 0.10  # V / V0 - 1 <= GROWTH
STEP1_SCALE, STEP1_BOUND = 0.1, 5.0  # section widths per unit of b, bound on b
STEP2_SCALE, STEP2_BOUND = 0.05, 2.0
STEP1_SIGMA = 1.0  # inverse-multiquadric shape parameter, in section widths (see the notes)
STEP2_SUPPORT = 1.5  # Wendland-C2 support radius, in section widths
OFFSET = 0.6  # global handles: distance off the wall, in section widths
SENSITIVITY_HANDLE = 20  # the step-2 handle whose z-displacement is plotted
SEAM_RMS_DEG = 0.1  # root-mean-square normal jump allowed across a seam, degrees
CONSTRAINT_NAMES = ("volume_growth", "volume_kept", "seam_g1")
ACTIVE_TOL = 1e-6


class Problem:
    """F(b), the constraints c(b) >= 0 and their gradients, from one set of measures.

    ``measures(model) = (W, V_wall, J_seam)`` is a JAX function of the
    morphed `BRep`; its value (``param.evaluate``) and the rows of its
    Jacobian (``param.gradient`` with the unit cotangents: one ``jax.vjp``
    pull-back of one compiled function per row) are computed once per
    design and cached, since SLSQP asks for the objective and the
    constraints separately.
    """

    def __init__(self, param: Parameterization, measures, w0: float, v0: float, cap: float,
                 library_volume):
        self.param, self.measures, self.library_volume = param, measures, library_volume
        self.w0, self.v0, self.cap = w0, v0, cap
        self._key: bytes | None = None
        self._value = self._grad = None

    def _at(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = np.asarray(b, dtype=np.float64)
        if self._key != b.tobytes():
            self._value = np.asarray(self.param.evaluate(b, self.measures))
            self._grad = np.asarray(self.param.gradient(b, np.eye(3), output=self.measures))
            self._key = b.tobytes()
        return self._value, self._grad

    def volume_ratio(self, b) -> float:
        return float((self._at(b)[0][1] + self.cap) / self.v0)

    def objective(self, b) -> tuple[float, np.ndarray]:
        """F = W / W0 and dF/db."""
        (w, _, _), g = self._at(b)
        return float(w / self.w0), g[0] / self.w0

    def constraints(self, b) -> tuple[np.ndarray, np.ndarray]:
        """c = (GROWTH - (V / V0 - 1), V / V0 - 1, 1 - J_seam / theta^2) >= 0 and dc/db, (3, n_dof)."""
        (_, v, seam), g = self._at(b)
        ratio = (v + self.cap) / self.v0 - 1.0
        dv = g[1] / self.v0
        theta2 = math.radians(SEAM_RMS_DEG) ** 2
        return (np.array([GROWTH - ratio, ratio, 1.0 - seam / theta2]),
                np.stack([-dv, dv, -g[2] / theta2]))

    def seam_rms_deg(self, b) -> float:
        """Root-mean-square angle between the normals on both sides of the seams, degrees."""
        return math.degrees(math.sqrt(max(float(self._at(b)[0][2]), 0.0)))


class Case(NamedTuple):
    """One model's parameterization and problem (everything built once)."""

    name: str
    brep: jm.BRep  # the reference as read / built (before any G0 refinement)
    param: Parameterization
    n1: int  # step-1 DoFs (the first n1 entries of b)
    width: float  # section width (model units)
    grid: Mesh  # structured quads on the reference
    ends: np.ndarray  # grid node indices on the inlet and outlet sections
    problem: Problem
    sensitivity_dof: int
    handles: tuple[np.ndarray, np.ndarray]  # step-1, step-2 handle positions
    info: dict


# -- geometry helpers --------------------------------------------------------------------------


def _gauss_points(surface) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flattened (u, v, weight) of a Gauss rule on every knot span of ``surface``.

    ceil(3p / 2) points along a direction of degree p: exact for the volume
    integrand of a non-rational face (degree 3p - 1 in that direction).
    """
    def rule(knots, degree):
        x, w = np.polynomial.legendre.leggauss(math.ceil(3 * degree / 2))
        k = np.unique(np.asarray(knots)[degree:len(knots) - degree])
        a, b = k[:-1, None], k[1:, None]
        return (0.5 * (a + b) + 0.5 * (b - a) * x).ravel(), (0.5 * (b - a) * w).ravel()

    u, wu = rule(surface.knots_u, surface.degree_u)
    v, wv = rule(surface.knots_v, surface.degree_v)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    return uu.ravel(), vv.ravel(), np.outer(wu, wv).ravel()


def wall_measures(brep, rules, origin) -> jnp.ndarray:
    r"""(W, V_wall) of untrimmed faces by Gauss quadrature over their whole parameter rectangles.

    $W = \iint (\kappa_1^2 + \kappa_2^2)\,dA = \iint (4H^2 - 2K)\,|S_u \times S_v|\,du\,dv$
    (H, K from the first and second fundamental forms) and
    $V_{wall} = \frac13 \iint (S - o) \cdot (\pm S_u \times S_v)\,du\,dv$ (minus on reversed
    faces), the wall's part of the divergence-theorem volume.
    """
    w_total, v_total = jnp.zeros(()), jnp.zeros(())
    for face, (u, v, w) in zip(brep.faces, rules):
        d = face.surface.derivatives(jnp.asarray(u), jnp.asarray(v), 2)
        x, su, sv = d[:, 0, 0], d[:, 1, 0], d[:, 0, 1]
        suu, suv, svv = d[:, 2, 0], d[:, 1, 1], d[:, 0, 2]
        e, f, g = (jnp.sum(a * b, axis=-1) for a, b in ((su, su), (su, sv), (sv, sv)))
        cross = jnp.cross(su, sv)
        j2 = jnp.sum(cross * cross, axis=-1)
        jac = jnp.sqrt(j2)
        n = cross / jac[:, None]
        ll, mm, nn = (jnp.sum(a * n, axis=-1) for a in (suu, suv, svv))
        gauss = (ll * nn - mm * mm) / j2
        mean = (e * nn - 2.0 * f * mm + g * ll) / (2.0 * j2)
        weights = jnp.asarray(w)
        w_total = w_total + jnp.sum(weights * (4.0 * mean**2 - 2.0 * gauss) * jac)
        flux = jnp.sum(weights * jnp.sum((x - jnp.asarray(origin)) * cross, axis=-1)) / 3.0
        v_total = v_total + (-flux if face.reversed else flux)
    return jnp.stack([w_total, v_total])


def _gauss_line(surface, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, weight) of an n-point Gauss rule on every u knot span, weights summing to 1."""
    x, w = np.polynomial.legendre.leggauss(n)
    k = np.unique(np.asarray(surface.knots_u)[surface.degree_u:len(surface.knots_u) - surface.degree_u])
    a, b = k[:-1, None], k[1:, None]
    u, wu = (0.5 * (a + b) + 0.5 * (b - a) * x).ravel(), (0.5 * (b - a) * w).ravel()
    return u, wu / wu.sum()


def seam_jump(brep, seams) -> jnp.ndarray:
    r"""$J = \int_0^1 |n(u, v_0) - n(u, v_1)|^2\,du$ summed over the seams (faces closed in v).

    For small angles $|n_0 - n_1| \approx \theta$: J is the mean square of
    the crease angle (radians) between the two sides of the seam; 0 when the
    wall is tangent-continuous across it.  The curvature energy cannot see a
    crease (it lies on the face's boundary), so this is constrained apart.
    """
    total = jnp.zeros(())
    for f, (u, w) in seams:
        s = brep.faces[f].surface
        (_, _), (v0, v1) = s.domain
        n0 = s.normal(jnp.asarray(u), jnp.full(u.shape, v0))
        n1 = s.normal(jnp.asarray(u), jnp.full(u.shape, v1))
        total = total + jnp.sum(jnp.asarray(w) * jnp.sum((n0 - n1) ** 2, axis=-1))
    return total


def _fan_flux(ring: np.ndarray, origin: np.ndarray, away_from: np.ndarray) -> float:
    r"""$\frac13 \int_{\text{cap}} (x - o) \cdot n\, dA$ over the fan from a closed ring to its mean point.

    The ring's orientation is chosen so that the cap's normal points away
    from ``away_from`` (a point inside the duct's wall, e.g. its centroid).
    """
    m = ring.mean(axis=0)
    a = 0.5 * np.sum(np.cross(ring - m, np.roll(ring, -1, axis=0) - m), axis=0)  # vector area
    if np.dot(a, m - away_from) < 0:
        a = -a
    return float(np.dot(m - origin, a) / 3.0)


def _structured_grid(brep, n_u: int, n_v: int, closed_v: bool) -> tuple[np.ndarray, np.ndarray, list]:
    """Nodes (N, 3), quads (Q, 4) and the node rows u = start, u = end of a (u, v) grid on every face."""
    nodes, quads, ends = [], [], []
    offset = 0
    for face in brep.faces:
        s = face.surface
        (u0, u1), (v0, v1) = s.domain
        u = np.linspace(u0, u1, n_u)
        v = np.linspace(v0, v1, n_v + 1)[:-1] if closed_v else np.linspace(v0, v1, n_v)
        uu, vv = np.meshgrid(u, v, indexing="ij")
        nodes.append(np.asarray(s.evaluate(uu, vv)).reshape(-1, 3))
        idx = offset + np.arange(n_u * v.size).reshape(n_u, v.size)
        right = np.roll(idx, -1, axis=1) if closed_v else idx[:, 1:]
        left = idx if closed_v else idx[:, :-1]
        quads.append(np.stack([left[:-1], left[1:], right[1:], right[:-1]], axis=-1).reshape(-1, 4))
        ends += [idx[0], idx[-1]]
        offset += n_u * v.size
    return np.concatenate(nodes), np.concatenate(quads), ends


def _end_rows(brep) -> np.ndarray:
    """Unique control points of the first two and last two u-rows of every face (fixed handles)."""
    rows = [np.asarray(f.surface.control_points)[[0, 1, -2, -1]].reshape(-1, 3) for f in brep.faces]
    return np.unique(np.round(np.concatenate(rows), 9), axis=0)


def _wall_points(brep, where) -> tuple[np.ndarray, np.ndarray]:
    """Points and unit outward normals at ``where``: (face, u, v) with u, v relative to the domain."""
    where = np.asarray(where, dtype=np.float64)
    pts, normals = np.zeros((len(where), 3)), np.zeros((len(where), 3))
    for f in np.unique(where[:, 0]).astype(int):
        sel = where[:, 0] == f
        face = brep.faces[f]
        (u0, u1), (v0, v1) = face.surface.domain
        u, v = u0 + where[sel, 1] * (u1 - u0), v0 + where[sel, 2] * (v1 - v0)
        pts[sel] = np.asarray(face.surface.evaluate(u, v))
        n = np.asarray(face.surface.normal(u, v))
        normals[sel] = -n if face.reversed else n
    return pts, normals


# -- the two models ----------------------------------------------------------------------------


def _duct_model(quick: bool, out: Path | None):
    duct = make_duct.build_duct(24 if quick else make_duct.N_ALONG)
    brep = make_duct.duct_brep(duct.surface)
    info = {"built": {"centreline_length": duct.length, "section_roundness": duct.roundness,
                      "sweep_fit_error_of_radius": duct.fit_error,
                      "tube_volume_pi_r2_L": math.pi * make_duct.RADIUS**2 * duct.length}}
    if out is not None:
        path = jm.write_step(brep, out / "reference.step")
        info["reference_step"] = {"file": path.name, "counts": brep.counts,
                                  "re_read_counts": jm.read_step(path).counts,
                                  "occ_valid": check_step(path).valid}
    stations = np.linspace(0.15, 0.85, 10)
    local = [(0, a, (k / 3.0 + (i % 2) / 6.0) % 1.0) for i, a in enumerate(stations) for k in range(3)]
    global_ = [(0, 0.3, 0.0), (0, 0.42, 0.5), (0, 0.58, 0.25), (0, 0.7, 0.75)]
    width = 2.0 * make_duct.RADIUS
    grid_size = (41, 16) if quick else (161, 48)
    return brep, width, global_, local, grid_size, True, None, info


def _ubend_model(quick: bool, out: Path | None):
    brep = jm.read_step(ROOT / "tests" / "data" / "ubend2.stp")
    stations = np.linspace(0.15, 0.85, 8)
    local = [(k % 4, stations[k // 4], 0.5) for k in range(30)]
    global_ = [(0, 0.3, 0.5), (1, 0.5, 0.5), (2, 0.7, 0.5), (3, 0.5, 0.5)]
    inlet = np.asarray(brep.faces[0].surface.control_points)[0]
    width = float(np.ptp(inlet, axis=0).max())  # the inlet section's side
    grid_size = (25, 7) if quick else (81, 17)
    info = {"file": "tests/data/ubend2.stp", "counts": brep.counts}
    return brep, width, global_, local, grid_size, False, "g0", info


def build_case(model: str = "duct", quick: bool = False, out: Path | None = None) -> Case:
    """The model, its design space, grid, objective and constraints."""
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    make = _duct_model if model == "duct" else _ubend_model
    brep, width, global_at, local_at, (n_u, n_v), closed_v, repair, info = make(quick, out)
    diagonal = float(brep.diagonal)
    fixed = _end_rows(brep)
    pts, normals = _wall_points(brep, global_at)
    global_h = pts + OFFSET * width * normals
    local_h, _ = _wall_points(brep, local_at)
    steps = [jm.MorphStep(global_h, "inverse_multiquadric", sigma=STEP1_SIGMA * width, fixed=fixed),
             jm.MorphStep(local_h, "wendland_c2", sigma=STEP2_SUPPORT * width, fixed=fixed)]
    dofs = [jm.Dof(0, k, d, STEP1_SCALE * width, -STEP1_BOUND, STEP1_BOUND)
            for k in range(len(global_h)) for d in "xyz"]
    dofs += [jm.Dof(1, k, d, STEP2_SCALE * width, -STEP2_BOUND, STEP2_BOUND)
             for k in range(len(local_h)) for d in "xyz"]
    design = jm.DesignSpace(steps, dofs)
    nodes, quads, rows = _structured_grid(brep, n_u, n_v, closed_v)
    ends = np.concatenate(rows)
    param = Parameterization(brep, design, repair=repair, surface_grid=nodes)
    reference = param.reference  # refined by G0Repair where it is on (same geometry)

    trimmed = [i for i, f in enumerate(reference.faces) if f.is_trimmed]
    if trimmed or any(f.surface.is_rational for f in reference.faces):
        raise ValueError(f"{model}: the quadrature needs untrimmed non-rational faces (trimmed: {trimmed})")
    rules = [_gauss_points(f.surface) for f in reference.faces]
    # origin: the inlet section's centre; both sections are fixed, their fluxes constants
    rings = _section_rings(brep)
    origin = rings[0].mean(axis=0)
    centroid = nodes.mean(axis=0)
    cap = _fan_flux(rings[1], origin, centroid) + _fan_flux(rings[0], origin, centroid)

    seams = [(f, _gauss_line(reference.faces[f].surface, GAUSS)) for f in range(len(reference.faces))
             if closed_v]

    def measures(b_rep):
        """(W, V - cap, J_seam): curvature energy, the wall's part of the volume, the seam's jump."""
        return jnp.concatenate([wall_measures(b_rep, rules, origin), seam_jump(b_rep, seams)[None]])

    def library_volume(b_rep):
        """The wall's part of V by `jaxmorph.design.volume` (Green's theorem on the trimming loops)."""
        return volume(b_rep, breaks=breaks, origin=origin, check_closed=False)

    w0, v_wall0, _ = (float(x) for x in param.evaluate(param.zeros(), measures))
    breaks = volume_breakpoints(reference)
    problem = Problem(param, measures, w0, v_wall0 + cap, cap, library_volume)
    info.update({"faces": len(brep.faces), "control_points": brep.n_control_points(),
                 "diagonal": diagonal, "section_width": width, "volume0": problem.v0,
                 "curvature_energy0": w0, "outlet_inlet_flux": cap, "fixed_handles": int(fixed.shape[0]),
                 "surface_grid": {"nodes": int(nodes.shape[0]), "quads": int(quads.shape[0])},
                 "repair": repair})
    sens = 12 + 3 * SENSITIVITY_HANDLE + 2  # the z-DoF of that step-2 handle
    return Case(model, brep, param, 12, width, Mesh(nodes, {"quad": quads}), ends, problem, sens,
                (global_h, local_h), info)


def _section_rings(brep, samples: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    """The inlet and outlet sections as closed rings of points, ordered around.

    Every face is sampled densely along its u = start and u = end boundaries;
    each such row goes to the section nearest to the first face's u = start row.
    """
    rows = []
    for face in brep.faces:
        s = face.surface
        (u0, u1), (v0, v1) = s.domain
        v = np.linspace(v0, v1, samples)
        rows += [np.asarray(s.evaluate(np.full_like(v, u), v)) for u in (u0, u1)]
    first = rows[0].mean(axis=0)
    second = max((r.mean(axis=0) for r in rows), key=lambda m: np.linalg.norm(m - first))
    near, other = [], []
    for r in rows:
        m = r.mean(axis=0)
        (near if np.linalg.norm(m - first) <= np.linalg.norm(m - second) else other).append(r)
    rings = [np.unique(np.round(np.concatenate(g), 9), axis=0) for g in (near, other)]  # corners once
    return _ordered_ring(rings[0]), _ordered_ring(rings[1])


def _ordered_ring(points: np.ndarray) -> np.ndarray:
    """Points of a closed section ordered by angle about their mean (in their best-fit plane)."""
    m = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - m, full_matrices=False)
    a = np.arctan2((points - m) @ vt[1], (points - m) @ vt[0])
    return points[np.argsort(a)]


# -- the SQP run -------------------------------------------------------------------------------


def _phase(case: Case, b_start: np.ndarray, free: np.ndarray, maxiter: int, ftol: float):
    """SLSQP over b[free] (the other entries stay at b_start); the full b and a record."""
    param, problem = case.param, case.problem
    lower, upper = (np.asarray(v) for v in param.bounds)

    def full(z):
        b = np.array(b_start, dtype=np.float64)
        b[free] = z
        return b

    def fun(z):
        f, g = problem.objective(full(z))
        return f, g[free]

    def con(z):
        return problem.constraints(full(z))[0]

    def con_jac(z):
        return problem.constraints(full(z))[1][:, free]

    history = {"objective": [], "volume_ratio": []}

    def record(z):
        b = full(z)
        history["objective"].append(problem.objective(b)[0])
        history["volume_ratio"].append(problem.volume_ratio(b))

    z0 = np.asarray(b_start)[free]
    record(z0)
    t = time.perf_counter()
    res = minimize(fun, z0, jac=True, method="SLSQP", bounds=list(zip(lower[free], upper[free])),
                   constraints=[{"type": "ineq", "fun": con, "jac": con_jac}],
                   callback=lambda z: record(np.asarray(z)), options={"maxiter": maxiter, "ftol": ftol})
    seconds = time.perf_counter() - t
    b = full(res.x)
    c = con(res.x)
    return b, {
        "n_dof": int(np.count_nonzero(free)),
        "iterations": int(res.nit),
        "function_evaluations": int(res.nfev),
        "gradient_evaluations": int(res.njev),
        "success": bool(res.success),
        "message": str(res.message),
        "objective_start": history["objective"][0],
        "objective": problem.objective(b)[0],
        "constraints": dict(zip(CONSTRAINT_NAMES, c.tolist())),
        "active_constraints": [n for n, v in zip(CONSTRAINT_NAMES, c) if v <= ACTIVE_TOL],
        "bounds_active": int(np.sum((res.x <= lower[free] + 1e-9) | (res.x >= upper[free] - 1e-9))),
        "seconds": seconds,
        "b": b.tolist(),
        "history": history,
    }


def _jacobian_check(case: Case, J: np.ndarray, k: int, h: float = 1e-5) -> dict:
    """Column k of dx/db (jacfwd) against central differences of the surface nodes."""
    param = case.param
    e = np.zeros(param.size)
    e[k] = h
    b = np.zeros(param.size)
    fd = (np.asarray(param.surface_nodes(b + e)) - np.asarray(param.surface_nodes(b - e))) / (2 * h)
    err = float(np.abs(J[..., k] - fd).max() / np.abs(fd).max())
    return {"dof": k, "step": h, "max_abs_column": float(np.abs(fd).max()), "relative_error": err}


def _volume_check(case: Case, b: np.ndarray) -> dict:
    """V by the example's quadrature against `jaxmorph.design.volume`, at b = 0 and at ``b``."""
    problem = case.problem
    out = {}
    for name, x in (("reference", np.zeros(case.param.size)), ("final", b)):
        ours = problem.volume_ratio(x) * problem.v0
        library = float(case.param.evaluate(x, problem.library_volume)) + problem.cap
        out[name] = {"quadrature": ours, "jaxmorph_design_volume": library,
                     "relative_difference": abs(ours - library) / library}
    return out


def _timing(case: Case, repeats: int = 3) -> dict:
    """Steady-state time of jacobian(b) (102 DoF) against 2 * n_dof timed evaluations."""
    param = case.param
    b = np.zeros(param.size)
    param.jacobian(b).block_until_ready()

    def best(fn):
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return min(times)

    t_jac = best(lambda: param.jacobian(b).block_until_ready())
    t_eval = best(lambda: param.surface_nodes(b).block_until_ready())
    return {"jacobian_s": t_jac, "evaluation_s": t_eval, "central_fd_s": 2 * param.size * t_eval,
            "jacobian_over_fd": t_jac / (2 * param.size * t_eval), "clock": "wall, best of 3"}


# -- pictures ----------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_sensitivity(path: Path, case: Case, normal_sens: np.ndarray, title: str) -> None:
    """The wall coloured by n . dx/db_k (red: outwards), the handle as a marker."""
    plt = _plt()
    from matplotlib import cm, colors

    nodes, quads = case.grid.points, case.grid.cells["quad"]
    lim = float(np.abs(normal_sens).max()) or 1.0
    norm = colors.Normalize(-lim, lim)
    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(projection="3d")
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    face_values = normal_sens[quads].mean(axis=1)
    poly = Poly3DCollection(nodes[quads], facecolors=cm.coolwarm(norm(face_values)), edgecolor="none",
                            linewidth=0.0, antialiased=False)
    ax.add_collection3d(poly)
    handle = case.handles[1][SENSITIVITY_HANDLE]
    ax.scatter(*handle, s=60, c="k", depthshade=False)
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    c, r = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.view_init(elev=22, azim=-58)
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap="coolwarm"), ax=ax, shrink=0.6,
                 label="n . dx/db (outward normal component)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    plt.close(fig)


def plot_convergence(path: Path, phases: list[dict]) -> None:
    """F and V / V0 per SLSQP iteration (phase 2 continues from the phase-1 optimum)."""
    plt = _plt()
    fig, (ax_f, ax_v) = plt.subplots(2, 1, figsize=(6.4, 5.6), sharex=True)
    start = 0
    for k, (phase, colour) in enumerate(zip(phases, ("C0", "C3"))):
        f = np.asarray(phase["history"]["objective"])
        v = np.asarray(phase["history"]["volume_ratio"])
        it = start + np.arange(f.size)
        label = f"phase {k + 1} ({phase['n_dof']} DoF)"
        ax_f.plot(it, f, "o-", color=colour, ms=3, label=label)
        ax_v.plot(it, v, "o-", color=colour, ms=3, label=label)
        start = it[-1]
    for ax in (ax_f, ax_v):
        ax.axvline(len(phases[0]["history"]["objective"]) - 1, color="0.6", lw=0.8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax_f.set_ylabel("F = W / W0 (wall curvature energy)")
    ax_v.axhline(1.0 + GROWTH, color="k", lw=0.8, ls="--")
    ax_v.axhline(1.0, color="k", lw=0.8, ls=":")
    ax_v.set_ylabel("V / V0")
    ax_v.set_xlabel("SLSQP iteration")
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


# -- main --------------------------------------------------------------------------------------


class Results(NamedTuple):
    report: dict
    case: Case
    b: np.ndarray  # final design (phase 2)
    b1: np.ndarray  # phase-1 optimum
    jacobian: np.ndarray  # dx/db at b = 0, (N, 3, n_dof)
    normal_sensitivity: np.ndarray  # n . dx/db of the sensitivity DoF at b = 0, (N,)


def main(out_dir="double-elbow-duct", *, model: str = "duct", quick: bool = False,
         maxiter: int | None = None, ftol: float = 1e-9, verbose: bool = True) -> Results:
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    case = build_case(model, quick, out)
    param = case.param
    n = param.size
    maxiter = maxiter if maxiter is not None else (4 if quick else 200)
    t_setup = time.perf_counter() - t_start
    if verbose:
        print(f"{model}: {param}; set-up {t_setup:.1f} s", flush=True)

    b0 = np.zeros(n)
    jm.write_mesh(case.grid.with_points(np.asarray(param.surface_nodes(b0))), out / "grid_reference.vtu")
    J = np.asarray(param.jacobian(b0))
    normal_all = np.asarray(param.normal_jacobian(b0))
    k = case.sensitivity_dof
    normal_sens = normal_all[:, k]
    check = _jacobian_check(case, J, k)
    plot_sensitivity(out / "sensitivity.png", case, normal_sens,
                     f"{model}: normal sensitivity of step-2 handle {SENSITIVITY_HANDLE}, z (DoF {k})")
    timing = None if quick else _timing(case)
    if verbose:
        print(f"jacobian column {k} vs central differences: {check['relative_error']:.2e}", flush=True)
        if timing:
            print(f"jacobian {timing['jacobian_s'] * 1e3:.1f} ms, {2 * n} evaluations "
                  f"{timing['central_fd_s'] * 1e3:.1f} ms: ratio {timing['jacobian_over_fd']:.3f}",
                  flush=True)

    step1 = np.arange(n) < case.n1
    b1, phase1 = _phase(case, b0, step1, maxiter, ftol)
    if verbose:
        print(f"phase 1: F {phase1['objective_start']:.4f} -> {phase1['objective']:.4f} "
              f"({phase1['iterations']} it, {phase1['seconds']:.1f} s)", flush=True)
    b2, phase2 = _phase(case, b1, np.ones(n, dtype=bool), maxiter, ftol)
    if verbose:
        print(f"phase 2: F {phase2['objective_start']:.4f} -> {phase2['objective']:.4f} "
              f"({phase2['iterations']} it, {phase2['seconds']:.1f} s)", flush=True)

    morphed = param.brep(b2)
    x2 = np.asarray(param.surface_nodes(b2))
    x0 = case.grid.points
    jm.write_mesh(case.grid.with_points(x2), out / "grid_morphed.vtu")
    step_path = jm.write_step(morphed, out / "morphed.step")
    back = jm.read_step(step_path)
    cont_ref, cont_new = jm.continuity(param.reference), jm.continuity(morphed)
    plot_convergence(out / "convergence.png", [phase1, phase2])
    report = {
        "model": model,
        "quick": quick,
        "geometry": case.info,
        "design": {"n_dof": {"step1": case.n1, "step2": n - case.n1},
                   "step1": {"kernel": "inverse_multiquadric", "handles": case.handles[0].tolist(),
                             "sigma": STEP1_SIGMA * case.width, "scale": STEP1_SCALE * case.width,
                             "bounds": [-STEP1_BOUND, STEP1_BOUND]},
                   "step2": {"kernel": "wendland_c2", "handles": len(case.handles[1]),
                             "sigma": STEP2_SUPPORT * case.width, "scale": STEP2_SCALE * case.width,
                             "bounds": [-STEP2_BOUND, STEP2_BOUND]}},
        "problem": {"objective": "F = W / W0, W = integral over the wall of (kappa1^2 + kappa2^2) dA",
                    "constraints": {CONSTRAINT_NAMES[0]: f"{GROWTH} - (V / V0 - 1) >= 0",
                                    CONSTRAINT_NAMES[1]: "V / V0 - 1 >= 0",
                                    CONSTRAINT_NAMES[2]: f"1 - J_seam / ({SEAM_RMS_DEG} deg)^2 >= 0"},
                    "volume0": case.problem.v0, "curvature_energy0": case.problem.w0},
        "sensitivity": {"dof": k, "handle": SENSITIVITY_HANDLE, "direction": "z",
                        "normal_component_range": [float(normal_sens.min()), float(normal_sens.max())],
                        "jacobian_check": check},
        "timing": timing,
        "volume_check": None if quick else _volume_check(case, b2),
        "phases": [phase1, phase2],
        "final": {"objective": phase2["objective"],
                  "objective_reduction": 1.0 - phase2["objective"] / phase1["objective_start"],
                  "volume_ratio": case.problem.volume_ratio(b2),
                  "seam_rms_deg": case.problem.seam_rms_deg(b2),
                  "constraints": phase2["constraints"],
                  "inlet_outlet_max_displacement": float(np.abs(x2[case.ends] - x0[case.ends]).max()),
                  "max_displacement": float(np.linalg.norm(x2 - x0, axis=1).max()),
                  "continuity_reference": {"max_g0_relative": float(cont_ref.max_g0_relative),
                                           "max_g1_deg": float(cont_ref.max_g1_degrees)},
                  "continuity_morphed": {"max_g0_relative": float(cont_new.max_g0_relative),
                                         "max_g1_deg": float(cont_new.max_g1_degrees)},
                  "morphed_step": {"file": step_path.name, "counts": morphed.counts,
                                   "re_read_counts": back.counts,
                                   "occ_valid": check_step(step_path).valid}},
        "seconds": time.perf_counter() - t_start,
    }
    text = json.dumps(report, indent=1)
    with atomic_output(out / "report.json") as tmp:
        Path(tmp).write_text(text)
    if verbose:
        f = report["final"]
        print(f"F {phase1['objective_start']:.4f} -> {f['objective']:.4f}, V/V0 {f['volume_ratio']:.4f}, "
              f"ends moved {f['inlet_outlet_max_displacement']:.1e}; {report['seconds']:.1f} s")
    return Results(report, case, b2, b1, J, normal_sens)


def _cli(argv=None) -> Results:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="double-elbow-duct",
                    help="output folder (default: ./double-elbow-duct/)")
    ap.add_argument("--model", default="duct", choices=MODELS,
                    help="the built duct or tests/data/ubend2.stp")
    ap.add_argument("--quick", action="store_true",
                    help="coarse model and grid, 4 SLSQP iterations per phase")
    ap.add_argument("--maxiter", type=int, default=None, help="SLSQP iterations per phase")
    args = ap.parse_args(argv)
    return main(args.out, model=args.model, quick=args.quick, maxiter=args.maxiter)


if __name__ == "__main__":
    _cli()
