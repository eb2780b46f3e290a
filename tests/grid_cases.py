"""Surface-grid test cases: the wing-body STEP, gmsh surface meshes, a re-trimmed morph.

Plain helper module (not a test file), used by ``tests/test_grid*.py``,
``benchmarks/bench_grid.py`` and ``examples/grid_wing_body``.

* :func:`wing_body_step` -- the cadquery wing-body of ``tests/models.py``
  written with ``jaxmorph.write_step`` (cadquery's own STEP export drops the
  body's seam and pole edges, and the body face then becomes the small
  patch inside the wing junction: OCC's periodic-spline problem).
* :func:`gmsh_surface_mesh` -- a triangular surface mesh of a STEP file made
  with gmsh (PyPI ``gmsh``), with the gmsh entity each node lies on.
* :func:`wing_body_grid` -- the projection of the wing-body mesh nodes onto
  its B-Rep, computed once per test session.
* :func:`rotated_wing` -- a morph whose trimming changes, built by hand
  with an exact answer (independent of ``jaxmorph.Retrim``): the wing is
  turned about the body's axis, and the body's p-curves at the junction are
  recomputed by OCC point inversion of the turned junction edges and fitted
  with the same knots (scipy's B-spline basis; OCC evaluates the curves).
  The body of revolution is symmetric about that axis, so the turned wing
  meets it along the turned junction curve: the result is an exact
  re-trimming (up to the p-curve fit), and the wing's grid nodes must
  simply turn with the wing.
"""

from __future__ import annotations

import atexit
import functools
import math
import shutil
import tempfile
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import models
import numpy as np

__all__ = ["SurfaceMesh", "gmsh_surface_mesh", "rae2822_airfoil", "rotated_wing", "wing_body_case",
           "wing_body_grid", "wing_body_step"]

_TMP = None


def _tmp() -> Path:
    global _TMP
    if _TMP is None:
        _TMP = Path(tempfile.mkdtemp(prefix="jaxmorph-grid-"))
        atexit.register(shutil.rmtree, _TMP, ignore_errors=True)
    return _TMP


@functools.lru_cache(maxsize=4)
def wing_body_case(size: float = 0.07):
    """``(brep, mesh)``: the wing-body read back from its STEP file and its gmsh surface mesh.

    Cached for the test session (the tests of several files share it).
    """
    import jaxmorph as jm

    step = wing_body_step(_tmp() / "wing_body.step")
    return jm.read_step(step), gmsh_surface_mesh(step, size)


@functools.lru_cache(maxsize=1)
def wing_body_grid():
    """``project_surface_grid`` of :func:`wing_body_case`'s mesh nodes (default settings).

    Cached for the test session like the case itself: ``test_grid_project``
    and ``test_grid_update`` check the same projection.  A test that needs a
    grid whose set-up has not run yet must build its own.
    """
    from jaxmorph.grid import project_surface_grid

    brep, mesh = wing_body_case()
    return project_surface_grid(brep, mesh.nodes)


def wing_body_step(path) -> Path:
    """Write the wing-body model (``tests/models.wing_body``) to ``path`` with jaxmorph."""
    import jaxmorph as jm
    from jaxmorph.io import brep_from_occ

    path = Path(path)
    if not path.exists():
        brep = brep_from_occ(models.wing_body().wrapped, unit="mm", name="wing_body")
        jm.write_step(brep, path)
    return path


class SurfaceMesh(NamedTuple):
    """Nodes ``(N, 3)``, triangles ``(T, 3)`` (0-based) and, per node, the gmsh entity it lies on."""

    nodes: np.ndarray
    triangles: np.ndarray
    dim: np.ndarray  # 0: a vertex, 1: on a curve, 2: inside a surface
    entity: np.ndarray  # gmsh tag of that entity


def gmsh_surface_mesh(step_path, size: float) -> SurfaceMesh:
    """A uniform triangular surface mesh (element size ``size``) of every face of a STEP file."""
    import gmsh

    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.importShapes(str(step_path))
        gmsh.model.occ.synchronize()
        for name in ("Mesh.MeshSizeExtendFromBoundary", "Mesh.MeshSizeFromPoints",
                     "Mesh.MeshSizeFromCurvature"):
            gmsh.option.setNumber(name, 0)
        # Delaunay: the default frontal algorithm took 100 s instead of 1 s at some sizes
        gmsh.option.setNumber("Mesh.Algorithm", 5)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.MeshSizeMin", size)
        gmsh.model.mesh.generate(2)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        index = np.full(int(tags.max()) + 1, -1)
        index[tags] = np.arange(tags.size)
        dim = np.full(tags.size, -1)
        entity = np.full(tags.size, -1)
        for d, e in gmsh.model.getEntities():
            t, _, _ = gmsh.model.mesh.getNodes(d, e)
            dim[index[t]] = d
            entity[index[t]] = e
        tri = []
        for _, e in gmsh.model.getEntities(2):
            types, _, conn = gmsh.model.mesh.getElements(2, e)
            for ty, c in zip(types, conn):
                if ty == 2:  # 3-node triangles
                    tri.append(index[np.asarray(c, dtype=np.int64)].reshape(-1, 3))
        return SurfaceMesh(xyz.reshape(-1, 3), np.concatenate(tri), dim, entity)
    finally:
        gmsh.finalize()


def _rotation(angle_deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _per_span(knots, degree: int, per: int) -> np.ndarray:
    """``per`` parameters in every non-empty knot span (a fit then sees each span)."""
    k = np.unique(np.asarray(knots)[degree:len(knots) - degree])
    return np.concatenate([np.linspace(a, b, per, endpoint=False) for a, b in zip(k[:-1], k[1:])]
                          + [k[-1:]])


def _invert_on_surface(surface, points: np.ndarray) -> np.ndarray:
    """(u, v) of points on a surface, by OCC's projection."""
    from OCP.Extrema import Extrema_ExtAlgo
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt

    from jaxmorph.io import surface_to_occ

    occ = surface_to_occ(surface)
    u0, u1, v0, v1 = occ.Bounds()
    proj = GeomAPI_ProjectPointOnSurf()
    proj.Init(occ, u0, u1, v0, v1, Extrema_ExtAlgo.Extrema_ExtAlgo_Grad)
    out = np.empty((points.shape[0], 2))
    for i, p in enumerate(points):
        proj.Perform(gp_Pnt(*p))
        if proj.NbPoints() == 0:
            raise RuntimeError(f"OCC found no projection of {p}")
        out[i] = proj.LowerDistanceParameters()
    return out


def rotated_wing(brep, angle_deg: float, body: int = 0):
    """The wing-body with its wing turned by ``angle_deg`` about the X axis, re-trimmed by hand.

    Wing faces, their edges and vertices turn rigidly (their p-curves keep:
    the wing's own parameterization turns with it); the body's surface
    stays, and the body's p-curves of the junction edges are replaced by
    least-squares fits (same knots and degree) of the OCC inversions of the
    turned edges.  Returns ``(morphed, rotation, fit_error)``, the last the
    largest 3-D distance between a new p-curve on the body and its turned
    edge at 10 parameters per knot span.
    """
    from occ_reference import occ_curve_d0, occ_surface_d0
    from scipy.interpolate import BSpline

    import jaxmorph as jm
    from jaxmorph.io import curve_to_occ, surface_to_occ
    from jaxmorph.nurbs import NurbsCurve, NurbsSurface

    rot = _rotation(angle_deg)
    rj = jnp.asarray(rot)
    wing = [f for f in range(len(brep.faces)) if f != body]
    faces = list(brep.faces)
    for f in wing:
        s = faces[f].surface
        surf = NurbsSurface(s.control_points @ rj.T, s.knots_u, s.knots_v, s.degree_u, s.degree_v,
                            s.weights)
        faces[f] = eqx.tree_at(lambda fc: fc.surface, faces[f], surf)
    edges = list(brep.edges)
    wing_edges = sorted({co.edge for f in wing for lp in brep.faces[f].loops for co in lp.coedges})
    moved_vertices = sorted({v for e in wing_edges for v in brep.edges[e].vertices})
    for e in wing_edges:
        c = edges[e].curve
        if c is not None:
            edges[e] = eqx.tree_at(lambda ed: ed.curve, edges[e],
                                   NurbsCurve(c.control_points @ rj.T, c.knots, c.degree, c.weights))
    vertices = np.asarray(brep.vertices).copy()
    vertices[moved_vertices] = vertices[moved_vertices] @ rot.T
    # the body's coedges on junction edges (edges shared with a wing face)
    body_face = brep.faces[body]
    body_occ = surface_to_occ(body_face.surface)
    loops = list(body_face.loops)
    fit_error = 0.0
    for li, loop in enumerate(body_face.loops):
        coedges = list(loop.coedges)
        for ci, co in enumerate(loop.coedges):
            if co.edge not in wing_edges:
                continue
            edge = brep.edges[co.edge]
            edge_occ = curve_to_occ(edge.curve)
            pc = co.pcurve
            t = _per_span(pc.knots, pc.degree, 3 * (pc.degree + 1))
            target = occ_curve_d0(edge_occ, t) @ rot.T
            uv = _invert_on_surface(body_face.surface, target)
            # the fit and its check evaluated by scipy and OCC (not by jaxmorph, and no compiling)
            basis = BSpline.design_matrix(t, np.asarray(pc.knots), pc.degree).toarray()
            cp, *_ = np.linalg.lstsq(basis, uv, rcond=None)
            new = NurbsCurve(cp, pc.knots, pc.degree, None)
            tt = _per_span(pc.knots, pc.degree, 10)
            on_body = occ_surface_d0(body_occ, *occ_curve_d0(curve_to_occ(new), tt).T)
            err = np.linalg.norm(on_body - occ_curve_d0(edge_occ, tt) @ rot.T, axis=1).max()
            fit_error = max(fit_error, float(err))
            coedges[ci] = eqx.tree_at(lambda c: c.pcurve, co, new)
        loops[li] = eqx.tree_at(lambda lp: lp.coedges, loop, tuple(coedges))
    faces[body] = eqx.tree_at(lambda fc: fc.loops, body_face, tuple(loops))
    morphed = eqx.tree_at(lambda b: (b.faces, b.edges, b.vertices), brep,
                          (tuple(faces), tuple(edges), jnp.asarray(vertices)))
    assert isinstance(morphed, jm.BRep)
    return morphed, rot, fit_error


@functools.lru_cache(maxsize=1)
def rae2822_airfoil():
    """``(upper, lower, grid)``: tests/data/rae2822.dat fitted by two cubic NURBS curves (10 control
    points per side, vertical tangent at the leading edge) and the AIRFOIL marker nodes of the SU2
    RANS mesh projected onto them (a `ProjectedCurveGrid`; the mesh's airfoil lies up to 1.7e-3
    chord off the fit, so the projection warns instead of failing)."""
    import warnings

    from jaxmorph.grid import project_curve_grid
    from jaxmorph.io import read_surface_grid
    from jaxmorph.nurbs import fit_curve

    data = Path(__file__).parent / "data"
    d = np.loadtxt(data / "rae2822.dat", skiprows=1)
    le = int(np.argmin(d[:, 0]))
    upper = fit_curve(d[:le + 1][::-1], 10, 3, start_tangent=(0.0, 1.0)).curve
    lower = fit_curve(d[le:], 10, 3, start_tangent=(0.0, -1.0)).curve
    marker = read_surface_grid(data / "mesh_RAE2822_turb.su2", marker="AIRFOIL")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        grid = project_curve_grid([upper, lower], marker.points, on_error="warn")
    return upper, lower, grid
