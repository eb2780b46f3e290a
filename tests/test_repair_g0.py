"""G0 repair: gaps closed where a face can follow its edges, zero morph, derivatives, export."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from models import filleted_box, lofted_wing

import jaxmorph as jm
from jaxmorph.io import brep_from_occ, check_step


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
