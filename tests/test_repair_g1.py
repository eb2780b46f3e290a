"""G1 repair: tangent planes restored on edges smooth in the reference, G0 kept, the two backends
agree, derivatives match finite differences, zero morph, models without G1 edges, export.

The filleted box: the side planes and fillet cylinders are deformable (their shared edges are
straight, untrimmed boundaries); the top and bottom planes are not (their trimmed corner arcs are
still being worked on in G0Repair), and the morph -- one Wendland-C2 handle at mid-height of a
fillet, support 0.22 < half the height -- leaves them and every vertex where they meet the others
untouched.  The faces are refined (cubic, two interior knots per direction) so that each has
control points inside its boundary rows to turn its tangent plane with.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from models import filleted_box, lofted_wing

import jaxmorph as jm
from jaxmorph.io import brep_from_occ, check_step
from jaxmorph.nurbs import KnotVector, elevated_knot_vector, refine_surface
from jaxmorph.repair._g1 import basis_with_derivatives, surface_derivative_rows

DATA = Path(__file__).parent / "data"
# the jaxopt backend is tested on purpose; its import-time notice is known (see _g1_jaxopt)
pytestmark = pytest.mark.filterwarnings("ignore:JAXopt is no longer maintained:DeprecationWarning")
SIDES_AND_FILLETS = (0, 2, 3, 5, 6, 7, 8, 9)  # faces 1 and 4: top and bottom
FILLET_EDGES = (1, 2, 12, 14, 20, 21, 22, 23)  # the 8 G1 edges of the box


def _refined(brep, faces, degree=3, fractions=(1 / 3, 2 / 3)):
    """The same model with ``faces`` elevated to ``degree`` and knots inserted (exact refinement)."""
    surfaces = [f.surface for f in brep.faces]
    for f in faces:
        s = surfaces[f].clamped()
        kvs = []
        for kv in (s.knot_vector_u, s.knot_vector_v):
            kv = elevated_knot_vector(kv, max(0, degree - kv.degree))
            lo, hi = kv.domain
            knots = tuple(sorted(kv.knots + tuple(lo + (hi - lo) * x for x in fractions)))
            kvs.append(KnotVector(knots, kv.degree, kv.n + len(fractions)))
        surfaces[f] = refine_surface(s, *kvs)
    return brep.with_surfaces(surfaces)


@pytest.fixture(scope="module")
def box():
    return _refined(brep_from_occ(filleted_box().wrapped, name="filleted box"), SIDES_AND_FILLETS)


@pytest.fixture(scope="module")
def space():
    # the fillet at (+x, +y): axis at (0.8, 0.3), radius 0.2; the handle on it at mid-height
    handle = np.array([[0.8 + 0.2 / np.sqrt(2), 0.3 + 0.2 / np.sqrt(2), 0.0]])
    morph = jm.MultiStepMorph([jm.MorphStep(handle, "wendland_c2", 0.22)])
    return jm.DesignSpace(morph, [jm.Dof(0, 0, "x", 0.03), jm.Dof(0, 0, "y", 0.03)])


@pytest.fixture(scope="module")
def g0(box):
    return jm.G0Repair(box, deformable=SIDES_AND_FILLETS, refine=False)


@pytest.fixture(scope="module")
def g1(box):
    return {b: jm.G1Repair(box, deformable=SIDES_AND_FILLETS, backend=b) for b in ("nullspace", "jaxopt")}


@eqx.filter_jit
def _morph(b, box, space):
    return jm.morph_brep(box, space.morph, space.displacements(b), deformable=SIDES_AND_FILLETS)


@eqx.filter_jit
def _repair(brep, *repairs):
    for r in repairs:
        brep = r(brep)
    return brep


def _dense(brep):
    return jm.continuity(brep, per_span=40, n_arc=240)


B0 = jnp.array([1.0, 0.5])


@pytest.fixture(scope="module")
def morphed(box, space, g0):
    moved = _morph(B0, box, space)
    return moved, _repair(moved, g0)


def test_the_fillet_edges_are_selected(box, g1):
    r = g1["nullspace"]
    assert r.edges == FILLET_EDGES
    assert r.faces == SIDES_AND_FILLETS
    assert max(r.reference_angles) <= 1e-6
    # per edge and face: the 4 interior points of the next row inward, moving along the normal
    assert r.n_free == 2 * 4 * len(FILLET_EDGES)


def test_g1_restored_with_g0_kept_and_the_export_valid(box, g1, morphed, tmp_path):
    moved, after_g0 = morphed
    diag = float(box.diagonal)
    before = jm.continuity(after_g0, per_span=10, n_arc=60)
    angle_before = max(before[e].g1_degrees for e in FILLET_EDGES)
    assert angle_before >= 1.0  # the morph broke G1 (G0Repair does not restore it)
    repaired = _repair(after_g0, g1["nullspace"])
    after = _dense(repaired)
    angle_after = max(after[e].g1_degrees for e in FILLET_EDGES)
    print(f"\nG0Repair then G1Repair: G1 angle {angle_before:.3f} -> {angle_after:.2e} deg, "
          f"G0 {after.max_g0_relative:.1e} of the diagonal")
    assert angle_after <= 0.1, after.summary()
    assert after.max_g0_relative <= 1e-7, after.summary()  # every edge: top/bottom were not moved
    # G1Repair carries its own G0 constraints: applied to the morphed model directly
    alone = _dense(_repair(moved, g1["nullspace"]))
    angle_alone = max(alone[e].g1_degrees for e in FILLET_EDGES)
    print(f"G1Repair alone: G1 angle {angle_alone:.2e} deg, G0 {jm.continuity(moved).max_g0_relative:.1e}"
          f" -> {alone.max_g0_relative:.1e} of the diagonal")
    assert angle_alone <= 0.1, alone.summary()
    assert alone.max_g0_relative <= 1e-7, alone.summary()
    # faces that are not deformable are untouched
    for f in (1, 4):
        np.testing.assert_array_equal(repaired.faces[f].surface.control_points,
                                      box.faces[f].surface.control_points)
    path = jm.write_step(repaired, tmp_path / "g1.step")
    check = check_step(path)
    print(f"STEP: valid {check.valid}, largest edge tolerance {check.max_edge_tolerance / diag:.1e} of diag")
    assert check.valid
    assert check.max_edge_tolerance <= 1e-7 * diag


def test_backends_agree(box, g1, morphed):
    _, after_g0 = morphed
    x = {b: np.asarray(eqx.filter_jit(lambda r, m: r.corrections(m))(r, after_g0)) for b, r in g1.items()}
    scale = np.abs(x["nullspace"]).max()
    difference = np.abs(x["jaxopt"] - x["nullspace"]).max() / scale
    print(f"\nbackends: corrections up to {scale:.2e}, relative difference {difference:.1e}")
    assert scale > 1e-4
    assert difference <= 1e-8


@pytest.mark.parametrize("backend", ["nullspace", "jaxopt"])
def test_jacfwd_through_morph_g0_g1_matches_central_differences(box, space, g0, g1, backend):
    repair = g1[backend]

    def points(b, box, g0, g1):
        out = g1(g0(jm.morph_brep(box, space.morph, space.displacements(b), deformable=SIDES_AND_FILLETS)))
        return jnp.concatenate([out.faces[f].surface.control_points.reshape(-1) for f in (6, 8, 9)])

    jac = np.asarray(eqx.filter_jit(jax.jacfwd(points))(B0, box, g0, repair))
    f = eqx.filter_jit(points)
    h = 1e-4
    fd = np.stack([(np.asarray(f(B0 + h * e, box, g0, repair)) - np.asarray(f(B0 - h * e, box, g0, repair)))
                   / (2 * h) for e in np.eye(2)], 1)
    scale = np.abs(jac).max()
    error = np.abs(jac - fd).max() / scale
    print(f"\n{backend}: max |jacfwd - central FD| {error:.1e} of max |J| {scale:.2e}")
    assert scale > 1e-3
    np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-6 * scale)
    if backend == "jaxopt":  # reverse mode goes through the transposed KKT rule
        w = np.random.default_rng(0).normal(size=jac.shape[0])
        grad = eqx.filter_jit(jax.grad(lambda b, *a: points(b, *a) @ w))(B0, box, g0, repair)
        bound = 1e-8 * (np.abs(w) @ np.abs(jac)).max()  # forward and reverse round-off differ
        np.testing.assert_allclose(np.asarray(grad), w @ jac, rtol=0, atol=bound)


def test_zero_morph_changes_nothing(box, g1, space):
    moved = _morph(jnp.zeros(2), box, space)
    for repair in g1.values():
        out = _repair(moved, repair)
        for a, b in zip(jax.tree_util.tree_leaves(box), jax.tree_util.tree_leaves(out)):
            assert np.array_equal(np.asarray(a), np.asarray(b))


def test_models_without_g1_edges_are_left_alone():
    # the wing's and the U-bend's shared edges are all creases (80-100 degrees): nothing to repair
    wing = brep_from_occ(lofted_wing().wrapped, name="lofted wing")
    ubend = jm.read_step(DATA / "ubend2.stp")
    for model in (wing, ubend):
        assert jm.continuity(model).max_g1_degrees > 45
        repair = jm.G1Repair(model)
        assert repair.edges == () and repair.faces == ()
        assert repair(model) is model


def test_derivative_rows_match_the_surface(box):
    for f in (0, 8):  # a polynomial plane and a rational cylinder, at knots and domain ends too
        s = box.faces[f].surface
        (u0, u1), (v0, v1) = s.domain
        u = np.concatenate([np.linspace(u0, u1, 7), np.random.default_rng(1).uniform(u0, u1, 9)])
        v = np.concatenate([np.linspace(v1, v0, 7), np.random.default_rng(2).uniform(v0, v1, 9)])
        idx, R, Ru, Rv = surface_derivative_rows(s, u, v)
        P = np.asarray(s.control_points).reshape(-1, 3)
        d = np.asarray(s.derivatives(u, v, 1))
        for rows, k, l in ((R, 0, 0), (Ru, 1, 0), (Rv, 0, 1)):
            np.testing.assert_allclose(np.einsum("nk,nkj->nj", rows, P[idx]), d[:, k, l], atol=1e-13)
    # the B-spline derivatives against the library's dense ones
    kv = box.faces[8].surface.knot_vector_u
    t = np.linspace(*kv.domain, 11)
    span, _, der = basis_with_derivatives(t, kv.knots, kv.degree)
    dense = np.asarray(jm.nurbs.basis_derivatives(t, kv.knots, kv.degree, 1))[:, 1]
    cols = span[:, None] - kv.degree + np.arange(kv.degree + 1)
    np.testing.assert_allclose(np.take_along_axis(dense, cols, 1), der, atol=1e-12)


def test_jaxopt_stays_in_its_module_and_out_of_import():
    root = Path(jm.__file__).parent
    users = []
    for module in root.rglob("*.py"):
        for node in ast.walk(ast.parse(module.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n.split(".")[0] == "jaxopt" for n in names):
                users.append(module.relative_to(root).as_posix())
    assert sorted(set(users)) == ["repair/_g1_jaxopt.py"]
    code = "import sys, jaxmorph; print('jaxopt' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_argument_errors(box):
    with pytest.raises(ValueError, match="backend"):
        jm.G1Repair(box, backend="scipy")
    with pytest.raises(ValueError, match="target"):
        jm.G1Repair(box, target="flat")
    with pytest.raises(ValueError, match="angle_threshold_degrees"):
        jm.G1Repair(box, angle_threshold_degrees=90)
    with pytest.raises(ValueError, match="reference must be a BRep"):
        jm.G1Repair("box.step")
    with pytest.raises(ValueError, match="deformable"):
        jm.G1Repair(box, deformable=[12])
