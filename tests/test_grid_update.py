"""Surface-grid update after a morph (issue 7): identity, jacfwd, and parametric adaptation.

References: the surfaces evaluated at the stored parameters (identity),
central finite differences (``jax.jacfwd``), OpenCASCADE's projection of the
updated nodes onto the morphed faces, an exact re-trimmed morph built by
hand (`grid_cases.rotated_wing`: the wing turned about the body's axis,
which moves the junction along the body of revolution) whose wing nodes
must simply turn with it, and a wing morphed at its root and re-trimmed on
the fixed body by `jaxmorph.Retrim`.
"""

from __future__ import annotations

import grid_cases
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
from OCP.gp import gp_Pnt

import jaxmorph as jm
from jaxmorph.grid import ProjectedGrid, project_surface_grid
from jaxmorph.grid._trim import edge_proximity, face_polygon, inside
from jaxmorph.io import surface_to_occ

ANGLE = 3.0  # degrees the wing turns about the body's axis


@pytest.fixture(scope="module")
def case():
    return grid_cases.wing_body_case()


@pytest.fixture(scope="module")
def grid(case):
    return grid_cases.wing_body_grid()  # project_surface_grid(brep, mesh.nodes), as test_grid_project


@pytest.fixture(scope="module")
def rotated(case):
    brep, _ = case
    return grid_cases.rotated_wing(brep, ANGLE)


def _occ_distance(brep, faces, x) -> np.ndarray:
    """Distance of each point to its face (OCC, perpendicular feet; boundary points: to the edges)."""
    occ = {}
    out = np.empty(x.shape[0])
    for i, (f, p) in enumerate(zip(faces, x)):
        if f not in occ:
            s = surface_to_occ(brep.faces[f].surface)
            proj = GeomAPI_ProjectPointOnSurf()
            proj.Init(s, *s.Bounds())
            occ[f] = proj
        occ[f].Perform(gp_Pnt(*p))
        out[i] = occ[f].LowerDistance() if occ[f].NbPoints() else np.inf
    return out


def test_identity_on_the_reference(case, grid):
    """On the reference model the update gives the input nodes back (issue 21: to 1e-12 of the
    grid's size, joint nodes included), and the nodes' feet S(u, v) are within their residual."""
    brep, mesh = case
    x = np.asarray(grid.update(brep))
    assert np.linalg.norm(x - mesh.nodes, axis=1).max() <= 1e-12 * grid.size
    single = grid.n_faces == 1
    for f, face in enumerate(brep.faces):
        sel = single & (grid.face == f)
        foot = np.asarray(face.surface.evaluate(grid.u[sel], grid.v[sel]))
        gap = np.linalg.norm(foot - mesh.nodes[sel], axis=1)
        assert np.all(gap <= grid.residual[sel] * grid.size * (1 + 1e-9) + 1e-15 * grid.size)
    assert grid.changed_faces(brep) == ()


def test_jacfwd_through_morph_brep_matches_finite_differences(case, grid):
    brep, _ = case
    morph = grid_cases.models.three_handle_morph(brep)

    def f(b):
        return grid.update(jm.morph_brep(brep, morph, [jnp.reshape(b, (3, 3))]))

    b = jnp.asarray(np.random.default_rng(0).normal(size=9) * 0.05)
    x = f(b)
    # one compiled program for the nodes and their jacfwd (eager jacfwd ran op by op, 3x slower);
    # its nodes match the eager ones, and the central differences, every column, evaluate it
    run = jax.jit(jax.jacfwd(lambda b: (f(b),) * 2, has_aux=True))
    jac, jitted = run(b)
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(x), rtol=0, atol=1e-14)
    jac = np.asarray(jac)
    h = 1e-6
    fd = np.stack([(np.asarray(run(b + h * e)[1]) - np.asarray(run(b - h * e)[1])) / (2 * h)
                   for e in jnp.eye(9)], axis=-1)
    assert np.abs(jac).max() > 0.1
    np.testing.assert_allclose(jac, fd, atol=1e-8)
    # the morphed nodes lie on the morphed faces (OCC)
    morphed = jm.morph_brep(brep, morph, [jnp.reshape(b, (3, 3))])
    single = np.flatnonzero(grid.n_faces == 1)
    d = _occ_distance(morphed, grid.face[single], np.asarray(x)[single])
    assert d.max() <= 1e-9 * float(morphed.diagonal)


def test_retrimmed_face_is_adapted(case, grid, rotated):
    """The body's trimming changes: nodes stay inside its new domain, on the B-Rep, no flips."""
    brep, mesh = case
    morphed, rot, fit_error = rotated
    diag = float(brep.diagonal)
    print(f"\nhand-made re-trimming: p-curve fit {fit_error:.1e} from the turned edges")
    assert fit_error < 1e-5
    assert grid.changed_faces(morphed) == (0,)
    uv = np.asarray(grid.parameters(morphed))
    x = np.asarray(grid.update(morphed))
    # every node of the body inside the new domain (polygon), or exactly on its new boundary
    body = grid.pair_face == 0
    poly = face_polygon(morphed.faces[0])
    ok = inside(poly, uv[body])
    on_boundary = grid.pair_coedge[body] >= 0
    assert np.all(ok | on_boundary)
    snapped = np.flatnonzero(on_boundary & ~ok)
    if snapped.size:  # those are on the new p-curves: within 1e-12 of the polygon's samples' curves
        hits = edge_proximity(morphed, x[grid.pair_node[body][snapped]], 1e-6 * diag)
        assert set(hits.node) == set(range(snapped.size))
    # the wing turned rigidly: its nodes turn with it (joint nodes up to the averaging)
    wing_only = np.array([all(f != 0 for f, _, _ in grid.pairs(i)) for i in range(grid.n_nodes)])
    inner = wing_only & ~grid.joint
    np.testing.assert_allclose(x[inner], mesh.nodes[inner] @ rot.T, rtol=0, atol=1e-12 * diag)
    # the body's nodes moved along the body (the hole moved by about 3 degrees of its radius)
    body_nodes = grid.face == 0
    assert np.linalg.norm(x[body_nodes] - mesh.nodes[body_nodes], axis=1).max() > 1e-3
    # all nodes on the morphed B-Rep: interior nodes on their face within 1e-9 (OCC)
    single = np.flatnonzero(grid.n_faces == 1)
    d = _occ_distance(morphed, grid.face[single], x[single])
    print(f"interior nodes to the morphed faces (OCC): max {d.max() / diag:.1e} of the diagonal")
    assert d.max() <= 1e-9 * diag
    # joint nodes: within the model's gap of every face they join
    again = project_surface_grid(morphed, x, joint_tolerance=1e-5)
    joint_gap = again.residual[grid.joint].max()
    print(f"joint nodes to the morphed B-Rep: max {joint_gap:.1e} of the diagonal")
    assert joint_gap <= 1e-6
    # no triangle flips its normal
    tri = mesh.triangles

    def normals(p):
        n = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    cos = np.sum(normals(mesh.nodes) * normals(x), axis=1)
    print(f"smallest cosine between a triangle's normals before and after: {cos.min():.4f}")
    assert cos.min() > 0.9


# -- a real re-trimming: jaxmorph.Retrim (issue 6) ---------------------------------------------

WING = (1, 2, 3)  # skin, trailing-edge strip, tip cap; the body (face 0) keeps its surface
ROOT_HANDLES = np.array([[0.0, 0.35, 0.0], [1.0, 0.35, 0.0], [0.5, 0.0, 0.0], [0.25, 1.0, 0.03],
                         [0.95, 1.0, 0.03]])


@pytest.fixture(scope="module")
def retrimmed(case):
    """The wing morphed around its root, the junction re-trimmed on the fixed body."""
    brep, mesh = case
    retrim = jm.Retrim(brep, [0])
    reference = retrim.reference  # the model with its junction curves in Retrim's form
    grid = project_surface_grid(reference, mesh.nodes)
    morph = jm.MultiStepMorph([jm.MorphStep(ROOT_HANDLES, "wendland_c2", 1.8)])
    d = np.random.default_rng(0).uniform(-1.0, 1.0, ROOT_HANDLES.shape) * 0.05

    def morphed(s):
        m = jm.morph_brep(reference, morph, [s * jnp.asarray(d)], deformable=WING)
        return retrim(m)

    def nodes(s):
        m = morphed(s)
        x = grid.update(m)
        return x, (m, x)

    # one compiled program gives the morphed B-Rep, its grid nodes and d nodes / d s (compiling
    # the morph, the update and the derivative separately took three times as long)
    run = jax.jit(jax.jacfwd(nodes, has_aux=True))
    jac, (out, x) = run(jnp.asarray(1.0))
    return retrim, grid, run, out, x, jac


def test_retrim_morph_moves_the_grid_into_the_new_domains(case, retrimmed):
    """Acceptance (3-D): inside the new domains, on the morphed B-Rep within 1e-9, no flips."""
    brep, mesh = case
    _, grid, _, out, x, _ = retrimmed  # x: grid.update(out), compiled with the morph
    x = np.asarray(x)
    diag = float(out.diagonal)
    assert grid.changed_faces(out) == (0, 1, 2)  # the body's hole, the skin's and strip's roots
    uv = np.asarray(grid.parameters(out))
    assert np.linalg.norm(x - mesh.nodes, axis=1).max() > 0.01
    for f in range(len(out.faces)):
        sel = grid.pair_face == f
        ok = inside(face_polygon(out.faces[f]), uv[sel])
        # a node outside the new polygon can only be a boundary node, put on the new p-curve
        assert np.all(ok | (grid.pair_coedge[sel] >= 0)), f
    boundary_nodes = np.unique(grid.pair_node[grid.pair_coedge >= 0])
    hits = edge_proximity(out, x[boundary_nodes], 1e-8 * diag)
    assert set(hits.node) == set(range(boundary_nodes.size))
    single = np.flatnonzero(grid.n_faces == 1)
    d = _occ_distance(out, grid.face[single], x[single])
    print(f"\nRetrim morph: interior nodes to the morphed faces (OCC) max {d.max() / diag:.1e}", end="")
    assert d.max() <= 1e-9 * diag
    again = project_surface_grid(out, x)  # every node within 1e-9 (interior) / the joint tolerance
    print(f"; all nodes to the morphed B-Rep max {again.residual.max():.1e} of the diagonal", end="")
    assert again.residual.max() <= 1e-9
    tri = mesh.triangles

    def normals(p):
        n = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    cos = np.sum(normals(mesh.nodes) * normals(x), axis=1)
    print(f"; smallest normal cosine {cos.min():.4f}")
    assert cos.min() > 0.9


@pytest.mark.slow
def test_jacfwd_through_retrim_matches_finite_differences(retrimmed):
    _, _, run, _, _, jac = retrimmed  # jac: jacfwd of grid.update(morphed(s)) at s = 1

    def f(s):  # the nodes, from the primal part of the same compiled program
        return np.asarray(run(jnp.asarray(s))[1][1])

    jac = np.asarray(jac)
    h = 1e-5
    fd = (f(1.0 + h) - f(1.0 - h)) / (2 * h)
    assert np.abs(fd).max() > 1e-2
    np.testing.assert_allclose(jac, fd, atol=2e-9)


def test_adaptation_is_identity_when_trimming_is_unchanged(case, grid):
    brep, _ = case
    exact = np.asarray(grid.update(brep))
    np.testing.assert_array_equal(np.asarray(grid.update(brep, adapt=())), exact)
    forced = np.asarray(grid.parameters(brep, adapt=[0]))
    ref = np.stack([grid.pair_u, grid.pair_v], axis=1)
    # forced on face 0: the TPS of zero displacements is zero, so only the boundary nodes move
    # (exactly onto their p-curves, which the B-Rep has within 1e-6 of its edges) and the
    # neighbours their Wendland-C0 correction reaches
    start = int(np.searchsorted(grid.pair_face, 0))
    reached = np.zeros(grid.pair_face.size, bool)
    reached[start + grid._face_plan(0).spread.rows] = True
    untouched = (grid.pair_coedge < 0) & ~reached
    assert untouched.sum() > 1000
    np.testing.assert_array_equal(forced[untouched], ref[untouched])
    assert np.abs(forced - ref).max() < 1e-5


def test_jacfwd_through_the_adaptation(case, grid, rotated):
    """d nodes / d s for p-curves moving from the reference (s = 0) to the re-trimmed ones (s = 1)."""
    brep, _ = case
    morphed, _, _ = rotated
    old = [co.pcurve.control_points for lp in brep.faces[0].loops for co in lp.coedges]
    new = [co.pcurve.control_points for lp in morphed.faces[0].loops for co in lp.coedges]

    def blend(s):
        import equinox as eqx

        loops = []
        k = 0
        for lp in morphed.faces[0].loops:
            coedges = []
            for co in lp.coedges:
                p = old[k] + s * (new[k] - old[k])
                coedges.append(eqx.tree_at(lambda c: c.pcurve.control_points, co, p))
                k += 1
            loops.append(eqx.tree_at(lambda q: q.coedges, lp, tuple(coedges)))
        face = eqx.tree_at(lambda fc: fc.loops, morphed.faces[0], tuple(loops))
        return eqx.tree_at(lambda b: b.faces, morphed, (face,) + morphed.faces[1:])

    def f(s):
        return grid.update(blend(s), adapt=[0])[grid.face == 0]

    # one compiled program for the nodes and their jacfwd; the differences evaluate its nodes
    run = jax.jit(jax.jacfwd(lambda s: (f(s),) * 2, has_aux=True))
    s = jnp.asarray(0.6)
    jac = np.asarray(run(s)[0])
    h = 1e-5
    fd = (np.asarray(run(s + h)[1]) - np.asarray(run(s - h)[1])) / (2 * h)
    assert np.abs(jac).max() > 1e-3
    np.testing.assert_allclose(jac, fd, atol=1e-7)


def test_first_use_under_jit(case, grid, rotated):
    """The reference-only set-up may first run while the caller's function is traced."""
    brep, _ = case
    morphed, _, _ = rotated
    fresh = ProjectedGrid(brep, grid.nodes, **{k: getattr(grid, k) for k in (
        "pair_node", "pair_face", "pair_u", "pair_v", "pair_distance", "pair_coedge", "pair_t",
        "pair_edge_distance", "residual", "outside", "tolerance", "joint_tolerance")})
    x = jax.jit(lambda m: fresh.update(m, adapt=(0,)))(morphed)
    np.testing.assert_allclose(np.asarray(x), np.asarray(grid.update(morphed)), rtol=0, atol=1e-14)


def test_update_checks_the_structure(case, grid):
    brep, _ = case
    with pytest.raises(ValueError, match="morphed must be a BRep"):
        grid.update(np.zeros(3))
    import equinox as eqx

    fewer = eqx.tree_at(lambda b: b.faces, brep, brep.faces[:3])
    with pytest.raises(ValueError, match="morphed has 3 faces, the reference 4"):
        grid.update(fewer)
    with pytest.raises(ValueError, match="adapt: face 7 out of range"):
        grid.update(brep, adapt=[7])
    with pytest.raises(ValueError, match="correspondence"):
        grid.update(brep, correspondence="nearest")
