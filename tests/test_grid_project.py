"""Surface-grid projection onto a B-Rep (issue 7): residuals, joints, trimming, OCC, cache.

The grid is a gmsh surface mesh of the cadquery wing-body (about 3,000
nodes; gmsh also says which entity -- surface, curve or vertex -- every node
lies on, an independent reference for the joints).  Feet are checked against
OpenCASCADE's ``GeomAPI_ProjectPointOnSurf`` and, on the domain boundary,
against the optimality (KKT) conditions and a scipy L-BFGS-B reference.
"""

from __future__ import annotations

import grid_cases
import numpy as np
import pytest
from occ_reference import occ_curve_d0, occ_surface_d0
from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
from OCP.gp import gp_Pnt
from scipy.optimize import minimize

import jaxmorph as jm
from jaxmorph.brep import BRep, Face
from jaxmorph.grid import ProjectedGrid, ProjectionError, brep_hash, project_surface_grid
from jaxmorph.grid._trim import face_polygon, inside
from jaxmorph.io import curve_to_occ, surface_to_occ

TOL = 1e-9  # relative to the bounding-box diagonal


@pytest.fixture(scope="module")
def case():
    return grid_cases.wing_body_case()


@pytest.fixture(scope="module")
def grid(case):
    return grid_cases.wing_body_grid()  # project_surface_grid(brep, mesh.nodes), as test_grid_update


def test_interior_nodes_on_the_brep(case, grid):
    """Every node inside a face: residual <= 1e-9 of the diagonal, one face, gmsh's face."""
    brep, mesh = case
    inner = mesh.dim == 2
    print(f"\n{grid}; interior residual max {grid.residual[inner].max():.2e}, "
          f"joint residual max {grid.residual[grid.joint].max():.2e}")
    assert grid.residual[inner].max() <= TOL
    assert np.all(grid.n_faces[inner] == 1)
    assert grid.failed_nodes().size == 0
    # each gmsh surface is one B-Rep face
    for e in np.unique(mesh.entity[inner]):
        assert np.unique(grid.face[inner & (mesh.entity == e)]).size == 1


def test_nodes_on_edges_and_corners_get_all_their_faces(case, grid):
    brep, mesh = case
    on_curve = np.flatnonzero(mesh.dim == 1)
    seam = next(i for i, e in enumerate(brep.edges) if e.is_seam)
    vertices = np.asarray(brep.vertices)
    # 2001 points on each edge curve, sampled once by OCC (not once per node, and no kernel to
    # compile per edge)
    samples = [None if e.curve is None else occ_curve_d0(curve_to_occ(e.curve), np.linspace(*e.range, 2001))
               for e in brep.edges]
    for i in on_curve:
        faces = {f for f, _, _ in grid.pairs(i)}
        # the faces of the nearest edge, found independently from the edge curves
        d = [np.inf if c is None else np.min(np.linalg.norm(c - mesh.nodes[i], axis=1)) for c in samples]
        edge = int(np.argmin(d))
        assert faces == set(brep.edges[edge].faces), (i, edge, faces)
        assert (grid.n_faces[i] == 1) == (edge == seam)
    for v, x in enumerate(vertices):
        i = int(np.argmin(np.linalg.norm(mesh.nodes - x, axis=1)))
        expect = {f for e in brep.edges if v in e.vertices for f in e.faces}
        assert {f for f, _, _ in grid.pairs(i)} == expect


def test_feet_match_occ(case, grid):
    """OCC's projection, initialised once per face, on interior nodes: same distance and foot."""
    brep, mesh = case
    diag = float(brep.diagonal)
    rng = np.random.default_rng(0)
    nodes = rng.choice(np.flatnonzero(mesh.dim == 2), 300, replace=False)
    occ, surfaces = [], []
    for face in brep.faces:
        s = surface_to_occ(face.surface)
        proj = GeomAPI_ProjectPointOnSurf()
        proj.Init(s, *s.Bounds())
        occ.append(proj)
        surfaces.append(s)
    occ_uv = np.empty((nodes.size, 2))
    for k, i in enumerate(nodes):
        proj = occ[int(grid.face[i])]
        proj.Perform(gp_Pnt(*mesh.nodes[i]))
        assert proj.NbPoints() > 0
        occ_uv[k] = proj.LowerDistanceParameters()
        assert abs(grid.residual[i] * diag - proj.LowerDistance()) <= 1e-12 * diag
    # the two feet, evaluated on the face by OCC
    for f, s in enumerate(surfaces):
        on = grid.face[nodes] == f
        ours = occ_surface_d0(s, grid.u[nodes[on]], grid.v[nodes[on]])
        theirs = occ_surface_d0(s, occ_uv[on, 0], occ_uv[on, 1])
        assert np.all(np.linalg.norm(ours - theirs, axis=1) <= 1e-9 * diag), f


def _patch_brep(seed: int = 3) -> BRep:
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 6), indexing="ij")
    cp = np.stack([u, v, 0.3 * rng.normal(size=u.shape)], axis=-1)
    knots_u = [0, 0, 0, 0, 0.5, 1, 1, 1, 1]
    knots_v = [0, 0, 0, 0, 0.3, 0.6, 1, 1, 1, 1]
    surface = jm.NurbsSurface(cp, knots_u, knots_v, 3, 3, weights=rng.uniform(0.7, 1.3, u.shape))
    return BRep(faces=(Face(surface, ()),), edges=(), vertices=np.zeros((0, 3)), shells=(), solids=(),
                free_faces=(0,))


def test_boundary_feet_are_exact():
    """Points beyond a patch: the foot on the boundary satisfies the KKT conditions exactly.

    An active set, not clipping: the parameter on the bound is exactly the
    bound, the free one makes the residual orthogonal to its tangent, and
    the residual points outwards; scipy's bounded L-BFGS-B (many starts)
    finds no nearer point.
    """
    brep = _patch_brep()
    s = brep.faces[0].surface
    rng = np.random.default_rng(4)
    targets = np.concatenate([rng.uniform([-0.6, -0.6, -0.5], [1.6, 1.6, 0.5], (150, 3)),
                              np.asarray(s.evaluate(rng.uniform(0, 1, 50), rng.uniform(0, 1, 50)))])
    with pytest.warns(UserWarning, match="not on the B-Rep"):
        g = project_surface_grid(brep, targets, on_error="warn")
    d = np.asarray(s.derivatives(g.u, g.v, 1))
    r = d[:, 0, 0] - targets
    su, sv = d[:, 1, 0], d[:, 0, 1]
    gu, gv = np.sum(r * su, axis=1), np.sum(r * sv, axis=1)
    dist = np.linalg.norm(r, axis=1)
    # relative 1e-12, and rounding for the targets on the patch (evaluated there to ~1e-15)
    scale_u = (1e-12 * dist + 1e-14) * np.linalg.norm(su, axis=1)
    scale_v = (1e-12 * dist + 1e-14) * np.linalg.norm(sv, axis=1)
    on_u = (g.u == 0) | (g.u == 1)
    on_v = (g.v == 0) | (g.v == 1)
    assert on_u.sum() > 20 and on_v.sum() > 20 and (~on_u & ~on_v).sum() > 50
    # free directions: stationary; bound directions: the gradient pushes outwards
    assert np.all(np.abs(gu[~on_u]) <= scale_u[~on_u])
    assert np.all(np.abs(gv[~on_v]) <= scale_v[~on_v])
    assert np.all(np.where(g.u[on_u] == 0, gu[on_u] >= 0, gu[on_u] <= 0))
    assert np.all(np.where(g.v[on_v] == 0, gv[on_v] >= 0, gv[on_v] <= 0))
    # no nearer point on the patch (scipy, bounded, 9 starts each) for a sample of the targets;
    # the distance evaluated by OCC (independent of jaxmorph, and no JAX dispatch per call)
    occ = surface_to_occ(s)
    for k in range(0, 150, 10):
        x = gp_Pnt(*targets[k])

        def f(p, x=x):
            return occ.Value(float(p[0]), float(p[1])).SquareDistance(x)

        best = min(minimize(f, [a, b], method="L-BFGS-B", bounds=[(0, 1), (0, 1)],
                            options=dict(ftol=1e-15, gtol=1e-12)).fun
                   for a in (0.1, 0.5, 0.9) for b in (0.1, 0.5, 0.9))
        assert dist[k] <= np.sqrt(best) + 1e-12


def test_trimmed_away_part_is_refused(case):
    """Points on the body surface inside the wing (its trimmed-away hole) belong to no face."""
    brep, _ = case
    body = brep.faces[0]
    poly = face_polygon(body)
    hole = [k for k, (li, _) in enumerate(poly.coedges) if not body.loops[li].outer]
    uv = poly.sample_uv[np.isin(poly.sample_coedge, hole)]
    centre = uv.mean(0)
    pts = centre + 0.3 * (uv[::200] - centre)  # well inside the hole
    assert not inside(poly, pts).any()
    x = np.asarray(body.surface.evaluate(pts[:, 0], pts[:, 1]))
    with pytest.raises(ProjectionError, match="not on the B-Rep") as info:
        project_surface_grid(brep, x)
    np.testing.assert_array_equal(info.value.nodes, np.arange(x.shape[0]))
    with pytest.warns(UserWarning, match="not on the B-Rep"):
        g = project_surface_grid(brep, x, on_error="warn")
    assert np.all((g.face != 0) | g.outside)
    assert g.residual.min() > 1e-3


def test_cache_round_trip_and_refusals(case, grid, tmp_path):
    brep, mesh = case
    path = tmp_path / "wing_body.npz"
    first = project_surface_grid(brep, mesh.nodes, cache=path)
    assert path.exists() and list(tmp_path.iterdir()) == [path]  # atomic: no temporary left
    again = project_surface_grid(brep, mesh.nodes, cache=path)
    for name in ("pair_node", "pair_face", "pair_u", "pair_v", "pair_coedge", "pair_t", "residual"):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
        np.testing.assert_array_equal(getattr(first, name), getattr(grid, name))
    loaded = ProjectedGrid.load(path, brep, mesh.nodes)
    np.testing.assert_array_equal(loaded.u, grid.u)
    with pytest.raises(ValueError, match=r"wing_body.npz is stale or foreign: it was written for other nod"):
        project_surface_grid(brep, mesh.nodes[:-1], cache=path)
    moved = jm.morph_brep(brep, grid_cases.models.three_handle_morph(brep), [np.full((3, 3), 0.01)])
    assert brep_hash(moved) != brep_hash(brep)
    with pytest.raises(ValueError, match="written for another B-Rep"):
        ProjectedGrid.load(path, moved, mesh.nodes)
    with pytest.raises(ValueError, match="settings differ: joint_tolerance"):
        project_surface_grid(brep, mesh.nodes, cache=path, joint_tolerance=2e-5)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, a=np.zeros(3))
    with pytest.raises(ValueError, match="foreign.npz: not a jaxmorph projection cache"):
        ProjectedGrid.load(foreign, brep, mesh.nodes)
    with pytest.raises(ValueError, match="must end in .npz"):
        grid.save(tmp_path / "grid.cache")


def test_progress_and_argument_checks(case):
    brep, mesh = case
    calls = []
    project_surface_grid(brep, mesh.nodes[:50],
                         progress=lambda done, total, stage: calls.append((done, total)))
    assert calls and calls[-1][0] == calls[-1][1]
    with pytest.raises(ValueError, match=r"nodes must have shape \(N, 3\)"):
        project_surface_grid(brep, mesh.nodes[:, :2])
    with pytest.raises(ValueError, match="nodes must be finite; node 1"):
        project_surface_grid(brep, np.array([[0.0, 0, 0], [np.nan, 0, 0]]))
    with pytest.raises(ValueError, match="on_error"):
        project_surface_grid(brep, mesh.nodes[:5], on_error="ignore")
