"""G0 repair: gaps closed where a face can follow its edges, zero morph, derivatives, export."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from models import filleted_box, lofted_wing, wing_body
from occ_reference import occ_curve_d0, occ_surface_d0

import jaxmorph as jm
from jaxmorph.io import brep_from_occ, check_step, curve_to_occ, surface_to_occ


@pytest.fixture(scope="module")
def wing():
    return brep_from_occ(lofted_wing().wrapped, name="lofted wing")


@pytest.fixture(scope="module")
def wing_repair(wing):
    # skin and trailing-edge strip: faces whose boundary rows can follow their edges exactly
    return jm.G0Repair(wing, deformable=[0, 1], refine=False)


def _dense(brep):
    return jm.continuity(brep, per_span=40, n_arc=240)


def _perturbed(brep, faces, size, seed=0):
    """Non-affine random moves of the control points of ``faces`` (edges stay put)."""
    rng = np.random.default_rng(seed)
    out = brep
    for f in faces:
        pts = out.faces[f].surface.control_points
        out = eqx.tree_at(lambda b, f=f: b.faces[f].surface.control_points, out,
                          pts + rng.normal(size=pts.shape) * size)
    return out


def test_gaps_close_to_round_off_and_the_export_is_valid(wing, wing_repair, tmp_path):
    diag = float(wing.diagonal())
    moved = _perturbed(wing_repair.reference, [0, 1], 1e-3 * diag)
    before = _dense(moved)
    assert before.max_g0_relative >= 1e-3
    repaired = eqx.filter_jit(lambda r, m: r(m))(wing_repair, moved)
    after = _dense(repaired)
    assert after.max_g0_relative <= 1e-7, after.summary()
    # faces not deformable are untouched, and so are knots and weights
    for f in (2, 3):
        assert repaired.faces[f].surface is not None
        np.testing.assert_array_equal(repaired.faces[f].surface.control_points,
                                      moved.faces[f].surface.control_points)
    path = jm.write_step(repaired, tmp_path / "repaired.step")
    check = check_step(path)
    assert check.valid and check.free_edges == 0
    assert check.max_edge_tolerance <= 1e-7 * diag


def test_zero_morph_changes_nothing(wing, wing_repair):
    ref = wing_repair.reference
    lo, hi = (np.asarray(a) for a in ref.bounding_box())
    morph = jm.MultiStepMorph([jm.MorphStep(np.stack([lo, hi]), "inverse_multiquadric", 2.0)])
    space = jm.DesignSpace(morph, [jm.Dof(0, 0, "z"), jm.Dof(0, 1, "y")])
    moved = jm.morph_brep(ref, morph, space.displacements(jnp.zeros(2)))
    out = wing_repair(moved)
    for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(out)):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_jacobian_matches_central_differences(wing, wing_repair):
    ref = wing_repair.reference
    lo, hi = (np.asarray(a) for a in ref.bounding_box())
    handles = np.array([lo, hi, 0.5 * (lo + hi) + [0.0, 0.0, 0.2]])
    morph = jm.MultiStepMorph([jm.MorphStep(handles, "inverse_multiquadric", 1.0),
                               jm.MorphStep(handles[2:] + 0.1, "wendland_c2", 2.5)])
    space = jm.DesignSpace(morph, [jm.Dof(0, 0, "z", 0.05), jm.Dof(0, 1, "y", 0.05),
                                   jm.Dof(0, 2, "x", 0.05), jm.Dof(1, 0, "z", 0.05)])
    rng = np.random.default_rng(3)
    noise = rng.normal(size=ref.faces[0].surface.control_points.shape) * 1e-3

    def points(b):
        moved = jm.morph_brep(ref, morph, space.displacements(b), deformable=[0, 1])
        # a design-dependent, non-affine extra move of the skin opens gaps to repair
        moved = eqx.tree_at(lambda m: m.faces[0].surface.control_points, moved,
                            moved.faces[0].surface.control_points + noise * (1.0 + b[0]))
        out = wing_repair(moved)
        return jnp.concatenate([out.faces[0].surface.control_points.reshape(-1),
                                out.faces[1].surface.control_points.reshape(-1)])

    b0 = jnp.array([0.3, -0.2, 0.5, 0.4])
    jac = np.asarray(jax.jit(jax.jacfwd(points))(b0))
    f = jax.jit(points)
    h = 1e-6
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        fd = (np.asarray(f(b0 + e)) - np.asarray(f(b0 - e))) / (2 * h)
        np.testing.assert_allclose(jac[:, k], fd, atol=1e-7)
    assert np.abs(jac).max() > 1e-3


@pytest.fixture(scope="module")
def box_repair():
    box = brep_from_occ(filleted_box().wrapped, name="filleted box")
    return box, jm.G0Repair(box, deformable=[1], max_rounds=1)


def test_refinement_keeps_the_reference_geometry(box_repair):
    box, repair = box_repair
    (rep,) = repair.report
    assert rep.face == 1 and rep.refined
    assert rep.degrees == ((1, 1), (3, 3))
    assert rep.geometry_change <= 1e-13 * float(box.diagonal())
    assert jm.continuity(repair.reference).max_g0_relative <= 1e-13
    # the morphed original (unrefined) model is refused with a clear message
    with pytest.raises(ValueError, match="morph G0Repair.reference"):
        repair(box)


def test_repair_reduces_the_gaps_of_a_refined_trimmed_face(box_repair):
    # one refinement round only: the gaps shrink (about 50x) but do not reach 1e-7 (issue 5 open)
    _, repair = box_repair
    ref = repair.reference
    diag = float(ref.diagonal())
    moved = _perturbed(ref, [1], 1e-3 * diag, seed=4)
    before = jm.continuity(moved).max_g0_relative
    after = jm.continuity(repair(moved)).max_g0_relative
    assert after <= 5e-2 * before


def _side_gaps(brep, n: int = 401) -> dict[tuple[int, int], float]:
    """Per (edge, face) of every shared edge: the largest ``|S(p(t)) - C(t)|``, evaluated by OCC."""
    out = {}
    for i in brep.shared_edges():
        e = brep.edges[i]
        t = np.linspace(*e.range, n)
        x = occ_curve_d0(curve_to_occ(e.curve), t)
        for ref in e.coedges:
            uv = occ_curve_d0(curve_to_occ(brep.coedge(ref).pcurve), t)
            on = occ_surface_d0(surface_to_occ(brep.faces[ref.face].surface), uv[:, 0], uv[:, 1])
            out[i, ref.face] = max(out.get((i, ref.face), 0.0), float(np.linalg.norm(on - x, axis=1).max()))
    return out


_call = eqx.filter_jit(lambda repair, brep: repair(brep))  # one compilation for the seeds


@pytest.fixture(scope="module")
def wing_body_repair():
    brep = brep_from_occ(wing_body().wrapped, name="wing-body")
    wing = [i for i, f in enumerate(brep.faces) if np.asarray(f.surface.control_points)[..., 1].min() > -1e-9]
    # the cap refined to degree 4 (as in test_retrim); the skin kept at its size (its probe
    # refinement would give it ~2,000 control points and this test ~1 minute)
    return brep, wing, jm.G0Repair(brep, deformable=wing, min_degree=4, max_control_points=300)


@pytest.mark.parametrize("seed", [0, 1])
def test_whole_wing_of_a_wing_body(wing_body_repair, seed):
    """The whole wing deformable, no re-trimming: the junction is an ordinary shared edge.

    A morph from mid span outwards (Wendland handles, no displacement inboard of y ~ 0.7) keeps the
    junction where it is, on the fixed body; the skin, one span across its span, must still meet
    it while its outer rows move, and the planar tip cap must meet the bent tip section.
    """
    brep, wing, repair = wing_body_repair
    assert len(wing) == 3 and repair.faces == tuple(wing) and not repair.junction_edges
    diag = float(brep.diagonal())
    handles = np.array([[0.3, 2.2, 0.1], [0.9, 2.2, 0.1], [0.55, 3.4, 0.12], [0.95, 3.4, 0.12]])
    morph = jm.MultiStepMorph([jm.MorphStep(handles, "wendland_c2", 1.5)])
    d = np.random.default_rng(seed).uniform(-1.0, 1.0, size=handles.shape) * 0.05  # chord 1
    moved = jm.morph_brep(repair.reference, morph, [d], deformable=wing)
    repaired = _call(repair, moved)
    ref, before, after = (_side_gaps(b) for b in (repair.reference, moved, repaired))
    body = [f for f in range(len(brep.faces)) if f not in wing]
    junction = [k for k in ref if k[1] in wing and set(brep.edges[k[0]].faces) & set(body)]
    opened = {k: before[k] - ref[k] for k in ref}
    left = {k: after[k] - ref[k] for k in ref}  # the repair keeps the reference's own gaps
    correction = max(float(np.abs(repaired.faces[f].surface.control_points
                                  - moved.faces[f].surface.control_points).max()) for f in wing)
    print(f"\nwing-body, whole wing deformable, seed {seed}: largest gap opened "
          f"{max(opened.values()) / diag:.2e} (at the junction, on the wing: "
          f"{max(opened[k] for k in junction) / diag:.2e}), left "
          f"{max(left.values()) / diag:.2e} of the diagonal (reference's own gaps up to "
          f"{max(ref.values()) / diag:.2e}); largest correction {correction:.2e}")
    assert max(opened[k] for k in junction) >= 1e-6 * diag and max(opened.values()) >= 1e-4 * diag
    assert max(left.values()) <= 1e-7 * diag, {k: v / diag for k, v in left.items()}
    assert correction <= 0.05  # no blow-up through near-singular directions at the root
    for f in body:
        assert np.array_equal(np.asarray(repaired.faces[f].surface.control_points),
                              np.asarray(brep.faces[f].surface.control_points))
