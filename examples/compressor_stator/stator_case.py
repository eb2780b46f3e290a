r"""Compressor stator: azimuthal two-step morph, fixed re-trimmed hub and shroud, fixture holes, SLSQP.

The set-up of the paper's stator case (section 5.4) on the model of
``make_stator.py``, built in millimetres (``scale=1000``: chord 300 mm),
with a geometric objective instead of CFD.

Model and parameterization
--------------------------
* One blade (skin + trailing-edge strip, deformable) between a hub and a
  shroud ring (every other face; fixed).  ``jaxmorph.Parameterization(...,
  repair="g0", retrim=<hub and shroud faces>)``: the blade is morphed, G0
  is repaired between its faces, and its junctions with the hub and shroud
  flow-path surfaces are recomputed (`jaxmorph.Retrim`); hub and shroud
  keep their surfaces of revolution, only their trimming changes.
* Step 1: 6 inverse-multiquadric handles (sigma 400 mm) on the camber
  surface, at 10 %, 50 % and 90 % of the axial chord near hub and shroud.
  Step 2: 24 Wendland-C2 handles (support 200 mm) on the blade surface: 4
  axial stations x 2 sides x 3 radii.  Every handle moves azimuthally
  about the machine axis (x): ``jm.Cylindrical("azimuthal", measure="arc")``,
  one DoF each (b in mm of arc at the handle's radius), so the axial chord
  cannot change.
* The CFD surface grid: a gmsh triangulation of the reference STEP
  (graded from the blade), cropped to one blade passage (15 blades: +-12
  degrees) on the hub and shroud flow-path faces, plus the blade; it
  follows the morph by (face, u, v) and is written before and after.

Fixture holes (the constraint)
------------------------------
Two cylinders of material, radius 5 mm and depth 20 mm, starting on the
hub surface and pointing radially outwards into the blade, centred between
the two blade sides at 10 mm above the hub, at 25 % and 62 % of the axial
chord (about 110 mm apart; at least 60 mm is required and checked).  They
are fixed in space; the blade moves around them.  Constraint per hole:

$$c_k(b) = d\big(\mathrm{cylinder}_k,\ \mathrm{blade}(b)\big) - m \ge 0, \qquad m = 1\ \mathrm{mm},$$

with d `jaxmorph.design.min_distance` from the solid cylinder to the blade's
skin and trailing-edge surfaces (their untrimmed NURBS, which run on into
the hub: a wall point below the hub only makes the constraint stricter).
d is differentiable in the control points (envelope theorem at the foot
point); dc/db is the chain ``(dd/dP)(dP/db)`` with ``dP/db`` the
``jax.jacfwd`` of the morph + G0 part of the pipeline (re-trimming changes
trimming curves only, never the blade's control points: checked at run
time).

Objective (no CFD)
------------------
A target blade with more turning: every point of the blade skin is turned
about the axis by the arc $\delta(x) = A\,s^2$, $s = (x - x_0)/c_x$
clipped to [0, 1], $x_0 = 0$, $c_x = 262$ mm (the axial chord),
$A = 24$ mm: the leading edge stays, the trailing edge swings towards the
axial direction (the camber line's exit slope changes by $2A/c_x$, about
10 degrees of exit metal angle).  F is the mean squared distance of
material points of the skin (fixed (u, v), inside the flow path) to their
targets, in mm^2.  The rear hole lies where the target moves the blade by
~9 mm, more than its clearance: the hole constraint becomes active and
the optimum is a compromise.  This is an inverse-design stand-in for the
paper's exit-angle objective, not an aerodynamic result.

SLSQP (scipy) with the paper's continuation: the 6 step-1 DoFs first, then
all 30 from the step-1 optimum.  Bounds: +-30 mm (step 1), +-10 mm (step 2).

Outputs (``--out DIR``, each written atomically)
------------------------------------------------
``reference.step`` and ``morphed.step`` (checked by
`jaxmorph.io.check_step`: valid, 0 free edges), ``grid_reference.vtu`` and
``grid_morphed.vtu``, ``stator.png`` (blade sections at three radii with
the holes, handles initial/final, objective history) and ``report.json``
(holes, constraint values, objective history per phase, junction gaps from
`jaxmorph.continuity`, the STEP check, run time).

    python examples/compressor_stator/stator_case.py [--out DIR] [--quick]

``--quick``: coarse grid and 3 SLSQP iterations per phase (for the test).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import time
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

import jaxmorph as jm
from jaxmorph.design import Cylinder, min_distance
from jaxmorph.io import atomic_output, brep_from_occ, check_step, write_surface_grid
from jaxmorph.nurbs import surface_derivatives_numpy

HERE = Path(__file__).resolve().parent
SCALE = 1000.0  # make_stator model units -> mm
AXIS = (1.0, 0.0, 0.0)  # the machine axis (x)
X0, CX = 0.0, 262.0  # leading-edge x and axial chord (mm) used by the target and the stations
TURN_ARC = 24.0  # A: target azimuthal arc of the trailing edge (mm)
HOLE_STATIONS = (0.25, 0.62)  # axial-chord fractions of the hole centres
HOLE_RADIUS, HOLE_DEPTH, HOLE_SPACING = 5.0, 20.0, 60.0  # mm
HOLE_MID = 10.0  # the hole centre line is placed midway between the sides at this height above the hub
MARGIN = 1.0  # mm of clearance required between each hole and the blade wall
GLOBAL_RADII, GLOBAL_STATIONS, GLOBAL_SIGMA = (540.0, 880.0), (0.1, 0.5, 0.9), 400.0
LOCAL_RADII, LOCAL_STATIONS, LOCAL_SIGMA = (540.0, 710.0, 880.0), (0.15, 0.4, 0.65, 0.9), 200.0
BOUNDS = (30.0, 10.0)  # |b| bounds of step-1 and step-2 DoFs (mm of arc)
PITCH_DEG = 24.0  # 15 blades
FLOW_R = ((495.0, 535.0), (895.0, 925.0))  # radius ranges of the hub and shroud flow-path faces
SECTION_RADII = (515.0, 710.0, 880.0)
ACTIVE_TOL = 1e-3  # mm


def _make_stator():
    spec = importlib.util.spec_from_file_location("make_stator", HERE / "make_stator.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def azimuth(p: np.ndarray) -> np.ndarray:
    """Angle about +x, growing in the sense of a positive `jm.Cylindrical` azimuthal move."""
    return np.arctan2(-p[..., 1], p[..., 2])


def radius(p: np.ndarray) -> np.ndarray:
    return np.hypot(p[..., 1], p[..., 2])


def at(x, phi, r) -> np.ndarray:
    """The point at axial x, azimuth phi and radius r."""
    x, phi, r = np.broadcast_arrays(x, phi, r)
    return np.stack([x, -r * np.sin(phi), r * np.cos(phi)], axis=-1)


def rotate(points: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Turn points about the x axis by ``angle`` (the `jm.Cylindrical` azimuthal sense)."""
    return at(points[..., 0], azimuth(points) + angle, radius(points))


# -- points on a surface by (x, r) or (x, azimuth) ---------------------------------------------


def _solve_uv(surface, kind: str, targets: np.ndarray, mask=None, iterations: int = 30) -> np.ndarray:
    """(u, v) with ``(x, r)`` (kind "xr") or ``(x, azimuth)`` ("xphi") of S(u, v) at the targets.

    Starts: the nearest of a dense parameter grid (only where ``mask(u, v)``),
    then Newton's method on the 2 x 2 system, kept inside the domain.
    """
    (u0, u1), (v0, v1) = surface.domain
    uu, vv = np.meshgrid(np.linspace(u0, u1, 301), np.linspace(v0, v1, 61), indexing="ij")
    uu, vv = uu.ravel(), vv.ravel()
    if mask is not None:
        keep = mask(uu, vv)
        uu, vv = uu[keep], vv[keep]

    def values(u, v, order):
        d = surface_derivatives_numpy(surface, u, v, order)
        p = d[:, 0, 0]
        second = radius(p) if kind == "xr" else azimuth(p)
        val = np.stack([p[:, 0], second], axis=1)
        if order == 0:
            return val, None
        jac = np.empty((p.shape[0], 2, 2))
        for k, dp in enumerate((d[:, 1, 0], d[:, 0, 1])):
            jac[:, 0, k] = dp[:, 0]
            if kind == "xr":
                jac[:, 1, k] = (p[:, 1] * dp[:, 1] + p[:, 2] * dp[:, 2]) / radius(p)
            else:  # d/dp of atan2(-y, z)
                jac[:, 1, k] = (-p[:, 2] * dp[:, 1] + p[:, 1] * dp[:, 2]) / radius(p) ** 2
        return val, jac

    grid, _ = values(uu, vv, 0)
    scale = np.array([1.0, 1.0 if kind == "xr" else 500.0])
    start = np.argmin(np.sum(((grid[None] - targets[:, None]) * scale) ** 2, axis=-1), axis=1)
    uv = np.stack([uu[start], vv[start]], axis=1)
    for _ in range(iterations):
        val, jac = values(uv[:, 0], uv[:, 1], 1)
        step = np.linalg.solve(jac, (targets - val)[..., None])[..., 0]
        uv = np.clip(uv + step, [u0, v0], [u1, v1])
        if np.abs(step).max() < 1e-13:
            break
    val, _ = values(uv[:, 0], uv[:, 1], 0)
    err = np.abs((val - targets) * scale).max()
    if err > 1e-6:
        raise RuntimeError(f"_solve_uv: no surface point found for some targets (residual {err:.2e})")
    return uv


class Blade(NamedTuple):
    """The blade's skin surface and which side of its u range is which."""

    skin: object  # NurbsSurface
    u_le: float  # u of the leading edge (min x) at mid span

    def side(self, upper: bool):
        return (lambda u, v: u <= self.u_le) if upper else (lambda u, v: u >= self.u_le)

    def points(self, x, r, upper: bool) -> np.ndarray:
        """Points of the skin at axial x and radius r on one side: ``(n, 3)``."""
        targets = np.stack(np.broadcast_arrays(np.asarray(x, float), np.asarray(r, float)), axis=-1)
        uv = _solve_uv(self.skin, "xr", targets.reshape(-1, 2), self.side(upper))
        return surface_derivatives_numpy(self.skin, uv[:, 0], uv[:, 1], 0)[:, 0, 0]

    def camber(self, x, r) -> np.ndarray:
        """Points midway (in azimuth) between the two sides at (x, r)."""
        up, lo = self.points(x, r, True), self.points(x, r, False)
        return at(up[:, 0], 0.5 * (azimuth(up) + azimuth(lo)), radius(up))


def _blade(surface) -> Blade:
    (u0, u1), (v0, v1) = surface.domain
    u = np.linspace(u0, u1, 2001)
    p = surface_derivatives_numpy(surface, u, np.full_like(u, 0.5 * (v0 + v1)), 0)[:, 0, 0]
    return Blade(surface, float(u[np.argmin(p[:, 0])]))


def _station(s) -> np.ndarray:
    return X0 + CX * np.asarray(s, dtype=float)


# -- the case ----------------------------------------------------------------------------------


class Case(NamedTuple):
    brep: object  # the reference BRep (from cadquery, in mm)
    param: jm.Parameterization
    blade: tuple[int, ...]  # face numbers of the blade (trailing-edge strip, skin)
    skin: int
    holes: tuple[Cylinder, ...]
    uv: np.ndarray  # (n, 2) material points of the skin for the objective
    target: np.ndarray  # (n, 3) their targets
    n1: int  # step-1 DoFs (the first n1 of b)
    mesh_triangles: np.ndarray


def _surface_grid(step: Path, size_near: float, size_far: float):
    """Nodes and triangles of a gmsh mesh of the STEP file: blade + one passage of hub and shroud."""
    import gmsh

    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.importShapes(str(step))
        gmsh.model.occ.synchronize()
        surfaces = [tag for _, tag in gmsh.model.getEntities(2)]
        blade = [t for t in surfaces if np.ptp(np.asarray(gmsh.model.getBoundingBox(2, t))[[1, 4]]) < 300]
        for name in ("Mesh.MeshSizeExtendFromBoundary", "Mesh.MeshSizeFromPoints",
                     "Mesh.MeshSizeFromCurvature"):
            gmsh.option.setNumber(name, 0)
        field = gmsh.model.mesh.field
        field.add("Distance", 1)
        field.setNumbers(1, "SurfacesList", blade)
        field.setNumber(1, "Sampling", 40)
        field.add("Threshold", 2)
        field.setNumber(2, "InField", 1)
        for key, value in (("SizeMin", size_near), ("SizeMax", size_far), ("DistMin", 5.0),
                           ("DistMax", 300.0)):
            field.setNumber(2, key, value)
        field.setAsBackgroundMesh(2)
        gmsh.option.setNumber("Mesh.Algorithm", 5)  # Delaunay
        gmsh.model.mesh.generate(2)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        xyz = xyz.reshape(-1, 3)
        index = np.full(int(tags.max()) + 1, -1)
        index[tags] = np.arange(tags.size)
        keep = []
        for tag in surfaces:
            types, _, conn = gmsh.model.mesh.getElements(2, tag)
            tri = np.concatenate([index[np.asarray(c, dtype=np.int64)].reshape(-1, 3)
                                  for ty, c in zip(types, conn) if ty == 2])
            r = radius(xyz[np.unique(tri)])
            if tag in blade:
                keep.append(tri)
            elif any(lo <= r.min() and r.max() <= hi for lo, hi in FLOW_R):  # hub or shroud flow path
                inside = np.abs(np.degrees(azimuth(xyz[tri]))) <= 0.5 * PITCH_DEG
                keep.append(tri[inside.all(axis=1)])
    finally:
        gmsh.finalize()
    tri = np.concatenate(keep)
    used = np.unique(tri)
    renumber = np.full(xyz.shape[0], -1)
    renumber[used] = np.arange(used.size)
    return xyz[used], renumber[tri]


def build(out: Path, quick: bool) -> Case:
    """The reference model, its parameterization, grid, holes and the objective's target."""
    brep = brep_from_occ(_make_stator().stator(SCALE).wrapped, name="stator", unit="mm")
    blade = tuple(i for i, f in enumerate(brep.faces)
                  if np.abs(np.asarray(f.surface.control_points)[..., 1]).max() < 200.0)
    fixed = [i for i in range(len(brep.faces)) if i not in blade]
    skin = max(blade, key=lambda i: brep.faces[i].surface.control_points.size)
    b_ref = _blade(brep.faces[skin].surface)

    # handles: step 1 on the camber surface, step 2 on both sides of the blade
    g = [b_ref.camber(_station(s), r)[0] for r in GLOBAL_RADII for s in GLOBAL_STATIONS]
    loc = [b_ref.points(_station(s), r, upper)[0] for r in LOCAL_RADII for s in LOCAL_STATIONS
           for upper in (True, False)]
    step1 = jm.MorphStep(np.asarray(g), "inverse_multiquadric", GLOBAL_SIGMA)
    step2 = jm.MorphStep(np.asarray(loc), "wendland_c2", LOCAL_SIGMA)
    direction = jm.Cylindrical("azimuthal", axis_direction=AXIS, measure="arc")
    dofs = [jm.Dof(0, k, direction, 1.0, -BOUNDS[0], BOUNDS[0]) for k in range(len(g))]
    dofs += [jm.Dof(1, k, direction, 1.0, -BOUNDS[1], BOUNDS[1]) for k in range(len(loc))]
    design = jm.DesignSpace([step1, step2], dofs)

    # the surface grid, meshed by gmsh on the reference STEP
    step = jm.write_step(brep, out / "reference.step")
    nodes, triangles = _surface_grid(step, *((25.0, 150.0) if quick else (7.0, 60.0)))
    param = jm.Parameterization(brep, design, deformable=list(blade), repair="g0", retrim=fixed,
                                surface_grid=nodes)

    # the fixture holes: radial cylinders from the hub, centred between the sides
    flow_path = sorted({j.face_b for j in param.retrim.junctions})  # hub and shroud
    hub = min(flow_path, key=lambda i: _mid_radius(brep.faces[i].surface))
    holes = []
    for s in HOLE_STATIONS:
        x = float(_station(s))
        r_hub = _hub_radius(brep.faces[hub].surface, x)
        centre = b_ref.camber(x, r_hub + HOLE_MID)[0]
        phi = float(azimuth(centre))
        base = at(x, phi, _hub_radius(brep.faces[hub].surface, x, phi))
        holes.append(Cylinder(base, at(0.0, phi, 1.0), HOLE_RADIUS, HOLE_DEPTH))
    spacing = float(np.linalg.norm(np.asarray(holes[0].point) - np.asarray(holes[1].point)))
    if spacing < HOLE_SPACING:
        raise ValueError(f"HOLE_STATIONS: the holes are {spacing:.1f} mm apart, less than {HOLE_SPACING} mm")

    # material points of the skin inside the flow path, and their targets
    n_u, n_v = (40, 10) if quick else (120, 30)
    (u0, u1), (v0, v1) = param.reference.faces[skin].surface.domain
    uu, vv = np.meshgrid(np.linspace(u0, u1, n_u), np.linspace(v0, v1, n_v), indexing="ij")
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    p = surface_derivatives_numpy(param.reference.faces[skin].surface, uv[:, 0], uv[:, 1], 0)[:, 0, 0]
    inside = (radius(p) > FLOW_R[0][1] + 5.0) & (radius(p) < FLOW_R[1][0] - 5.0)
    uv, p = uv[inside], p[inside]
    s = np.clip((p[:, 0] - X0) / CX, 0.0, 1.0)
    target = rotate(p, TURN_ARC * s**2 / radius(p))
    return Case(brep, param, blade, skin, tuple(holes), uv, target, len(g), triangles)


def _mid_radius(surface) -> float:
    (u0, u1), (v0, v1) = surface.domain
    p = surface_derivatives_numpy(surface, np.array([0.5 * (u0 + u1)]), np.array([0.5 * (v0 + v1)]), 0)
    return float(radius(p[:, 0, 0])[0])


def _hub_radius(surface, x: float, phi: float = 0.0) -> float:
    p = surface_derivatives_numpy(surface, *_solve_uv(surface, "xphi", np.array([[x, phi]])).T, 0)
    return float(radius(p[:, 0, 0])[0])


# -- the differentiable functions of the blade's control points --------------------------------


class Functions:
    """F and the hole constraints as functions of b, with their exact gradients (compiled once)."""

    def __init__(self, case: Case):
        self.case = case
        param = case.param
        ref = param.reference
        self.surfaces = [ref.faces[i].surface for i in case.blade]
        k = case.blade.index(case.skin)

        def control_points(g0, b):
            # the pipeline up to the G0 repair: Retrim changes trimming only, not these arrays
            morphed = jm.morph_brep(ref, param.design.morph, param.design.displacements(b),
                                    deformable=param.deformable)
            morphed = g0(morphed)
            return tuple(morphed.faces[i].surface.control_points for i in case.blade)

        self._cp = eqx.filter_jit(control_points)
        self._jac = eqx.filter_jit(lambda g0, b: jax.jacfwd(lambda x: control_points(g0, x))(b))
        uv, target = jnp.asarray(case.uv), jnp.asarray(case.target)

        def objective(cps):
            skin = eqx.tree_at(lambda s: s.control_points, self.surfaces[k], cps[k])
            x = skin.evaluate(uv[:, 0], uv[:, 1])
            return jnp.mean(jnp.sum((x - target) ** 2, axis=-1))

        def constraints(cps):
            surfs = [eqx.tree_at(lambda s: s.control_points, s0, c) for s0, c in zip(self.surfaces, cps)]
            return jnp.stack([min_distance(surfs, hole) for hole in case.holes]) - MARGIN

        self._f = eqx.filter_jit(jax.value_and_grad(objective))
        self._c = eqx.filter_jit(lambda cps: (constraints(cps), jax.jacrev(constraints)(cps)))
        self._cache: dict = {}

    def _at(self, b):
        b = np.asarray(b, dtype=np.float64)
        key = b.tobytes()
        if key not in self._cache:
            g0 = self.case.param.g0
            cps = self._cp(g0, jnp.asarray(b))
            jac = self._jac(g0, jnp.asarray(b))
            f, gf = self._f(cps)
            c, gc = self._c(cps)
            n = b.size  # chain rule: dF/db = sum over control points of dF/dP dP/db
            df = sum(np.asarray(a).reshape(-1) @ np.asarray(j).reshape(-1, n) for a, j in zip(gf, jac))
            dc = sum(np.asarray(a).reshape(len(self.case.holes), -1) @ np.asarray(j).reshape(-1, n)
                     for a, j in zip(gc, jac))
            self._cache = {key: (float(f), df, np.asarray(c), dc)}  # keep the latest only
        return self._cache[key]

    def objective(self, b) -> tuple[float, np.ndarray]:
        f, df, _, _ = self._at(b)
        return f, df

    def constraints(self, b) -> np.ndarray:
        return self._at(b)[2]

    def constraint_jacobian(self, b) -> np.ndarray:
        return self._at(b)[3]

    def control_points(self, b):
        return self._cp(self.case.param.g0, jnp.asarray(b, dtype=jnp.float64))


def _phase(fns: Functions, b_start, free, maxiter: int) -> tuple[np.ndarray, dict]:
    """SLSQP over b[free], the other entries kept at b_start."""
    lower, upper = (np.asarray(v) for v in fns.case.param.bounds)

    def full(z):
        b = np.array(b_start, dtype=np.float64)
        b[free] = z
        return b

    history = {"objective": [], "constraints": []}

    def record(z):
        f, _ = fns.objective(full(z))
        history["objective"].append(f)
        history["constraints"].append(fns.constraints(full(z)).tolist())

    z0 = np.asarray(b_start)[free]
    record(z0)
    res = minimize(lambda z: (lambda f: (f[0], f[1][free]))(fns.objective(full(z))), z0, jac=True,
                   method="SLSQP", bounds=list(zip(lower[free], upper[free])),
                   constraints=[{"type": "ineq", "fun": lambda z: fns.constraints(full(z)),
                                 "jac": lambda z: fns.constraint_jacobian(full(z))[:, free]}],
                   callback=lambda z: record(np.asarray(z)), options={"maxiter": maxiter, "ftol": 1e-9})
    b = full(res.x)
    c = fns.constraints(b)
    return b, {
        "n_dof": int(np.count_nonzero(free)), "iterations": int(res.nit),
        "function_evaluations": int(res.nfev), "success": bool(res.success), "message": str(res.message),
        "objective_start": history["objective"][0], "objective": fns.objective(b)[0],
        "hole_constraints_mm": c.tolist(),
        "active_holes": [k for k, v in enumerate(c) if v <= ACTIVE_TOL],
        "b": b.tolist(), "history": history,
    }


# -- outputs -----------------------------------------------------------------------------------


def _junction_gaps(case: Case, brep) -> dict:
    report = jm.continuity(brep)
    junctions = {j.edge for j in case.param.retrim.junctions}
    return {
        "junction_edges": {str(e.edge): e.g0 for e in report.edges if e.edge in junctions},
        "max_junction_gap_mm": max(e.g0 for e in report.edges if e.edge in junctions),
        "max_gap_mm": report.max_g0,
        "max_gap_relative": report.max_g0_relative,
    }


def _sections(case: Case, surfaces, r: float, n: int = 60):
    """(x, arc) of the skin's two sides at radius r (arc = r * azimuth, mm)."""
    blade = _blade(surfaces[case.blade.index(case.skin)])
    x = np.linspace(_station(0.08), _station(0.97), n)
    out = []
    for upper in (True, False):
        p = blade.points(x, np.full_like(x, r), upper)
        out.append((p[:, 0], r * azimuth(p)))
    return out


def plot(path: Path, case: Case, fns: Functions, designs: dict, phases: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    ref_surfaces = fns.surfaces
    styles = {"reference": ("k", "-"), "phase 1 (6 DoF)": ("C0", "--"), "final (30 DoF)": ("C3", "-")}
    panels = list(axes[0]) + [axes[1, 2]]  # three sections and a close-up of the rear hole
    for k_panel, (ax, r) in enumerate(zip(panels, SECTION_RADII + SECTION_RADII[:1])):
        for name, b in designs.items():
            cps = fns.control_points(b)
            surfs = [eqx.tree_at(lambda s: s.control_points, s0, np.asarray(c))
                     for s0, c in zip(ref_surfaces, cps)]
            colour, style = styles[name]
            for k, (x, arc) in enumerate(_sections(case, surfs, r)):
                ax.plot(x, arc, style, color=colour, lw=1.2, label=name if k == 0 else None)
        # target section: the reference section turned as the objective asks
        for k, (x, arc) in enumerate(_sections(case, ref_surfaces, r)):
            s = np.clip((x - X0) / CX, 0.0, 1.0)
            ax.plot(x, arc + TURN_ARC * s**2, ":", color="0.4", lw=1.0, label="target" if k == 0 else None)
        if r == SECTION_RADII[0]:
            for hole in case.holes:
                c = np.asarray(hole.point) + (HOLE_MID * np.asarray(hole.direction))
                ax.add_patch(plt.Circle((c[0], r * float(azimuth(c))), HOLE_RADIUS, fill=False, color="C2",
                                        lw=1.5))
            ax.plot([], [], "o", mfc="none", color="C2", label="fixture holes (r 5 mm)")
        ax.set_title(f"blade section at r = {r:.0f} mm" + (" (rear hole)" if k_panel == 3 else ""))
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("r * azimuth (mm)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        if k_panel == 3:
            c = np.asarray(case.holes[1].point) + HOLE_MID * np.asarray(case.holes[1].direction)
            ax.set_xlim(c[0] - 25, c[0] + 25)
            ax.set_ylim(r * float(azimuth(c)) - 20, r * float(azimuth(c)) + 20)
        else:
            ax.legend(fontsize=7)
    # handles, initial and final, in the unrolled (x, r * azimuth) plane
    ax = axes[1, 0]
    b = designs["final (30 DoF)"]
    result = case.param.design.morph(jnp.zeros((1, 3)), case.param.design.displacements(jnp.asarray(b)))
    for k, (h, size) in enumerate(zip(result.handles, (70, 20))):
        init, final = np.asarray(h.initial), np.asarray(h.final)
        ax.scatter(init[:, 0], radius(init) * azimuth(init), s=size, facecolors="none", edgecolors="k",
                   label=f"step {k + 1} handles, initial")
        ax.scatter(final[:, 0], radius(final) * azimuth(final), s=size, color="C3",
                   label=f"step {k + 1} handles, final")
    ax.set_title("handles (sizes: step 1 large, step 2 small)")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("r * azimuth (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax = axes[1, 1]
    start = 0
    for k, (phase, colour) in enumerate(zip(phases, ("C0", "C3"))):
        f = np.asarray(phase["history"]["objective"])
        ax.semilogy(start + np.arange(f.size), f, "o-", color=colour, ms=3,
                    label=f"phase {k + 1} ({phase['n_dof']} DoF)")
        start += f.size - 1
    ax.set_xlabel("SLSQP iteration")
    ax.set_ylabel("F (mm$^2$)")
    ax.set_title("objective")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_output(Path(path), suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=70)
    plt.close(fig)


def _write_grid(path: Path, nodes, triangles, point_data) -> None:
    with atomic_output(Path(path), suffix=".vtu") as tmp:
        write_surface_grid((nodes, {"triangle": triangles}), tmp, point_data=point_data)


def main(out_dir: str | os.PathLike = "stator-case", *, quick: bool = False, verbose: bool = True):
    """Build the case, run both SLSQP phases, write every output; returns (report, case, functions, b)."""
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    case = build(out, quick)
    stages = {"build (model, gmsh, Parameterization)": time.perf_counter() - t_start}
    param = case.param
    fns = Functions(case)
    n = param.size
    b0 = np.zeros(n)
    # re-trimming leaves the blade's control points alone (the loop uses morph + G0 only)
    probe = np.linspace(-1.0, 1.0, n)
    morphed = param.brep(probe)
    cp_gap = max(float(np.abs(np.asarray(morphed.faces[i].surface.control_points) - np.asarray(c)).max())
                 for i, c in zip(case.blade, fns.control_points(probe)))
    if cp_gap != 0.0:
        raise RuntimeError(f"blade control points: the pipeline and its G0 part differ by {cp_gap}")

    stages["first pipeline call (compile)"] = time.perf_counter() - t_start - sum(stages.values())
    maxiter = (3, 3) if quick else (40, 60)
    b1, phase1 = _phase(fns, b0, np.arange(n) < case.n1, maxiter[0])
    b2, phase2 = _phase(fns, b1, np.ones(n, dtype=bool), maxiter[1])
    if verbose:
        for k, p in enumerate((phase1, phase2)):
            print(f"phase {k + 1}: {p['n_dof']} DoF, {p['iterations']} iterations, F "
                  f"{p['objective_start']:.4g} -> {p['objective']:.4g} mm^2, holes "
                  f"{np.round(p['hole_constraints_mm'], 4).tolist()} mm, {p['message']}")

    stages["SLSQP (compiling the loop's functions)"] = time.perf_counter() - t_start - sum(stages.values())
    final = param.brep(b2)
    nodes0 = np.asarray(param.surface_nodes(b0))
    nodes = np.asarray(param.surface_nodes(b2))
    step = jm.write_step(final, out / "morphed.step")
    check = check_step(step)
    _write_grid(out / "grid_reference.vtu", nodes0, case.mesh_triangles,
                {"projection_residual": np.asarray(param.surface_grid.residual)})
    _write_grid(out / "grid_morphed.vtu", nodes, case.mesh_triangles,
                {"displacement": np.linalg.norm(nodes - nodes0, axis=1)})
    plot(out / "stator.png", case, fns, {"reference": b0, "phase 1 (6 DoF)": b1, "final (30 DoF)": b2},
         [phase1, phase2])
    stages["outputs (STEP, check, grids, plot)"] = time.perf_counter() - t_start - sum(stages.values())
    hub_shroud = sorted({j.face_b for j in param.retrim.junctions})
    report = {
        "units": "mm",
        "model": {"scale": SCALE, "faces": len(case.brep.faces), "blade_faces": list(case.blade),
                  "hub_shroud_faces": hub_shroud},
        "design": {"n_dof": {"step1": case.n1, "step2": n - case.n1},
                   "direction": "azimuthal about x, b in mm of arc", "bounds_mm": list(BOUNDS)},
        "objective": {"definition": "mean squared distance (mm^2) of skin material points to the target "
                                    "turned by A s^2 (s axial-chord fraction)",
                      "A_mm": TURN_ARC, "x0_mm": X0, "axial_chord_mm": CX, "points": int(case.uv.shape[0]),
                      "reference": fns.objective(b0)[0]},
        "holes": {"radius_mm": HOLE_RADIUS, "depth_mm": HOLE_DEPTH, "margin_mm": MARGIN,
                  "stations": list(HOLE_STATIONS),
                  "points": [np.asarray(h.point).tolist() for h in case.holes],
                  "directions": [np.asarray(h.direction).tolist() for h in case.holes],
                  "spacing_mm": float(np.linalg.norm(np.asarray(case.holes[0].point)
                                                     - np.asarray(case.holes[1].point))),
                  "min_spacing_mm": HOLE_SPACING,
                  "constraint_reference_mm": fns.constraints(b0).tolist(),
                  "constraint_final_mm": fns.constraints(b2).tolist()},
        "phases": [phase1, phase2],
        "grid": {"nodes": int(nodes.shape[0]), "triangles": int(case.mesh_triangles.shape[0]),
                 "max_displacement_mm": float(np.linalg.norm(nodes - nodes0, axis=1).max())},
        "continuity_reference": _junction_gaps(case, param.brep(b0)),
        "continuity_final": _junction_gaps(case, final),
        "step_check": {"valid": check.valid, "free_edges": check.free_edges, "counts": check.counts,
                       "max_edge_tolerance_mm": check.max_edge_tolerance, "volume_mm3": check.volume},
        "quick": quick,
        "seconds": time.perf_counter() - t_start,
        "seconds_by_stage": stages,
    }
    text = json.dumps(report, indent=1)
    with atomic_output(out / "report.json") as tmp:
        Path(tmp).write_text(text)
    if verbose:
        print(f"STEP valid {check.valid}, free edges {check.free_edges}; junction gap "
              f"{report['continuity_final']['max_junction_gap_mm']:.2e} mm; {report['seconds']:.1f} s")
    return report, case, fns, b2


def _cli(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="stator-case", help="output folder (default: ./stator-case/)")
    ap.add_argument("--quick", action="store_true", help="coarse grid, 3 SLSQP iterations per phase")
    args = ap.parse_args(argv)
    main(args.out, quick=args.quick)


if __name__ == "__main__":
    _cli()
