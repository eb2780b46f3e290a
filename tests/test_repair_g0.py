"""G0 repair: gaps closed where a face can follow its edges, zero morph, derivatives, export.

Models of issue 5: the lofted wing (blunt trailing-edge strip, planar root face and tip cap), the
filleted box, the real U-bend ``ubend2.stp`` and the wing fused to a body of revolution.
"""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax_checks import batched_lapack_calls
from models import filleted_box, lofted_wing, wing_body
from occ_reference import occ_curve_d0, occ_edge_deviations, occ_surface_d0

import jaxmorph as jm
from jaxmorph.io import brep_from_occ, check_step, curve_to_occ, surface_to_occ
from jaxmorph.nurbs import curve_derivatives_numpy

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def wing():
    return brep_from_occ(lofted_wing().wrapped, name="lofted wing")


@pytest.fixture(scope="module")
def wing_repair(wing):
    # skin and trailing-edge strip: faces whose boundary rows can follow their edges exactly
    return jm.G0Repair(wing, deformable=[0, 1], refine=False)


@pytest.fixture(scope="module")
def wing_repair_weighted(wing):
    return jm.G0Repair(wing, deformable=[0, 1], refine=False, gamma="weighted")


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
    diag = float(wing.diagonal)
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


def _check_jacfwd(points, b0, atol, h: float = 1e-6):
    """``jax.jacfwd(points)`` at ``b0`` against central differences (step ``h``), column by
    column within ``atol(fd_column)``; the Jacobian must not vanish."""
    jac = np.asarray(jax.jit(jax.jacfwd(points))(b0))
    f = jax.jit(points)
    for k in range(b0.size):
        e = np.zeros(b0.size)
        e[k] = h
        fd = (np.asarray(f(b0 + e)) - np.asarray(f(b0 - e))) / (2 * h)
        np.testing.assert_allclose(jac[:, k], fd, atol=atol(fd))
    assert np.abs(jac).max() > 1e-3


def test_zero_morph_changes_nothing(wing, wing_repair):
    ref = wing_repair.reference
    lo, hi = (np.asarray(a) for a in ref.bounding_box())
    morph = jm.MultiStepMorph([jm.MorphStep(np.stack([lo, hi]), "inverse_multiquadric", 2.0)])
    space = jm.DesignSpace(morph, [jm.Dof(0, 0, "z"), jm.Dof(0, 1, "y")])
    moved = jm.morph_brep(ref, morph, space.displacements(jnp.zeros(2)))
    out = wing_repair(moved)
    for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(out)):
        assert np.array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("gamma", ["mean", "weighted"])
def test_jacobian_matches_central_differences(request, gamma):
    wing_repair = request.getfixturevalue("wing_repair" if gamma == "mean" else "wing_repair_weighted")
    assert wing_repair.gamma == gamma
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

    _check_jacfwd(points, jnp.array([0.3, -0.2, 0.5, 0.4]), lambda fd: 1e-7)


@pytest.fixture(scope="module")
def box_repair():
    box = brep_from_occ(filleted_box().wrapped, name="filleted box")
    return box, jm.G0Repair(box, deformable=[1], max_rounds=1)


def test_refinement_keeps_the_reference_geometry(box_repair):
    box, repair = box_repair
    (rep,) = repair.report
    assert rep.face == 1 and rep.refined
    assert rep.degrees == ((1, 1), (3, 3))
    assert rep.geometry_change <= 1e-13 * float(box.diagonal)
    assert jm.continuity(repair.reference).max_g0_relative <= 1e-13
    # the morphed original (unrefined) model is refused with a clear message
    with pytest.raises(ValueError, match="morph G0Repair.reference"):
        repair(box)


def test_repair_reduces_the_gaps_of_a_refined_trimmed_face(box_repair):
    # one refinement round only: the gaps shrink (about 50x) but do not reach 1e-7 (issue 5 open)
    _, repair = box_repair
    ref = repair.reference
    diag = float(ref.diagonal)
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
    diag = float(brep.diagonal)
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


def _export_checks(brep, path, diag):
    """OCC on the written STEP: valid, closed, and every edge within ``1e-7 diag`` of its
    p-curves (10x the 23 points of ``CheckSameParameter``) with its tolerance no larger."""
    jm.write_step(brep, path)
    check = check_step(path)
    deviations = occ_edge_deviations(path)
    worst = max(d for d, _ in deviations)
    print(f"  exported: valid {check.valid}, free edges {check.free_edges}, largest OCC edge "
          f"deviation {worst / diag:.1e} and tolerance {check.max_edge_tolerance / diag:.1e} of the "
          f"diagonal")
    assert check.valid
    assert worst <= 1e-7 * diag
    assert check.max_edge_tolerance <= 1e-7 * diag
    return check


def _acceptance(label, moved, repaired, diag):
    """Issue 5's G0 acceptance on ``repaired``: the morph opened >= 1e-3 of the diagonal, every
    shared edge is within 1e-7 at 10x the test points and by OCC evaluation, and no correction
    is more than 5x the largest gap (no blow-up outside the trimming loops)."""
    before, after, dense = _side_gaps(moved), _side_gaps(repaired), _dense(repaired)
    correction = max(float(np.abs(np.asarray(r.surface.control_points)
                                  - np.asarray(m.surface.control_points)).max())
                     for r, m in zip(repaired.faces, moved.faces))
    print(f"\n{label}: gap {max(before.values()) / diag:.2e} -> {dense.max_g0_relative:.2e} (10x "
          f"test points; OCC evaluation {max(after.values()) / diag:.2e}) of the diagonal; "
          f"largest correction {correction / max(before.values()):.2f} x the largest gap")
    assert max(before.values()) >= 1e-3 * diag
    assert dense.max_g0_relative <= 1e-7, dense.summary()
    assert max(after.values()) <= 1e-7 * diag
    assert correction <= 5.0 * max(before.values())


def test_planar_caps_and_strip_follow_a_morphed_skin(tmp_path):
    """Every face of the lofted wing deformable; the morph moves only the skin and the strip, so
    the planar root face and tip cap (trimmed by the section curves, refined by the policy) must
    follow gaps of several 1e-3 of the diagonal."""
    brep = brep_from_occ(lofted_wing().wrapped, name="lofted wing")
    repair = jm.G0Repair(brep, gamma="weighted")
    assert repair.faces == (0, 1, 2, 3) and repair.gamma == "weighted"
    caps = {r.face: r for r in repair.report if r.face in (2, 3)}
    assert set(caps) == {2, 3}
    assert all(r.refined and r.geometry_change <= 1e-13 for r in caps.values())
    ref = repair.reference
    diag = float(ref.diagonal)
    lo, hi = (np.asarray(a) for a in ref.bounding_box())
    rng = np.random.default_rng(0)
    handles = lo + (hi - lo) * rng.uniform(size=(6, 3))
    morph = jm.MultiStepMorph([jm.MorphStep(handles, "wendland_c2", 0.6 * diag)])
    d = rng.uniform(-1.0, 1.0, size=handles.shape) * 0.005 * diag
    moved = jm.morph_brep(ref, morph, [jnp.asarray(d)], deformable=[0, 1])
    repaired = _call(repair, moved)
    _acceptance(f"lofted wing, skin morphed, caps {[(f, r.control_points[1]) for f, r in caps.items()]} "
                "control points", moved, repaired, diag)
    check = _export_checks(repaired, tmp_path / "wing.step", diag)
    assert check.free_edges == 0


def test_ubend_faces_follow_their_edges(tmp_path):
    """The real U-bend (4 untrimmed degree-8 x 3 faces, an open shell): random moves of every
    face's control points open gaps of 1e-3 of the diagonal along its 4 shared edges; the repair
    closes them to round-off."""
    ubend = jm.read_step(DATA / "ubend2.stp")
    repair = jm.G0Repair(ubend)
    assert len(repair.faces) == 4 and not any(r.refined for r in repair.report)
    diag = float(ubend.diagonal)
    moved = _perturbed(repair.reference, range(4), 1e-3 * diag, seed=5)
    # the inlet and outlet rows bound one face each (free edges, not repaired): keep them
    shared = set(ubend.shared_edges())
    for f, face in enumerate(ubend.faces):
        (u0, u1), (v0, v1) = face.surface.domain
        pts = np.array(moved.faces[f].surface.control_points)
        ref_pts = np.asarray(ubend.faces[f].surface.control_points)
        for co in (c for loop in face.loops for c in loop.coedges if c.edge not in shared):
            u, v = curve_derivatives_numpy(co.pcurve, np.array([np.mean(ubend.edges[co.edge].range)]))[0, 0]
            rows = {0: np.isclose(u, u0), -1: np.isclose(u, u1)}
            cols = {0: np.isclose(v, v0), -1: np.isclose(v, v1)}
            assert sum(rows.values()) + sum(cols.values()) == 1
            for k, on in rows.items():
                if on:
                    pts[k] = ref_pts[k]
            for k, on in cols.items():
                if on:
                    pts[:, k] = ref_pts[:, k]
        moved = eqx.tree_at(lambda b, f=f: b.faces[f].surface.control_points, moved, jnp.asarray(pts))
    before = _dense(moved).max_g0_relative
    repaired = _call(repair, moved)
    after = _dense(repaired)
    print(f"\nU-bend: gap {before:.2e} -> {after.max_g0_relative:.2e} of the diagonal")
    assert before >= 1e-3
    assert after.max_g0_relative <= 1e-12, after.summary()
    _export_checks(repaired, tmp_path / "ubend.step", diag)


@pytest.fixture(scope="module")
def box_lead_repair():
    """The default (``gamma="auto"``, ``lead="auto"``): without lead faces neither Gamma mode closes
    the trial morph (1.7e-4 and 4.2e-5 of the diagonal), so it tries the faces `auto_lead` finds."""
    return jm.G0Repair(brep_from_occ(filleted_box().wrapped, name="filleted box"))


def test_lead_faces_close_the_filleted_box_at_its_tangent_corners(box_lead_repair, tmp_path):
    """The top and bottom of the filleted box (trimming loops with tangent corners, where no face
    correction reaches 1e-7) lead the edges they share with the untrimmed sides and fillets."""
    repair = box_lead_repair
    assert repair.lead.faces == (1, 4) and len(repair.lead.edges) == 16  # 8 lines, 8 arcs
    assert repair.report.lead == (1, 4) and "lead [1, 4]" in repair.report.reason
    assert [t[0] for t in repair.report.trials][:2] == ["mean", "weighted"]
    ref = repair.reference
    diag = float(ref.diagonal)
    assert jm.continuity(ref).max_g0_relative <= 1e-13  # the refinement is exact
    lo, hi = (np.asarray(a) for a in ref.bounding_box())
    rng = np.random.default_rng(0)
    handles = lo + (hi - lo) * rng.uniform(size=(6, 3))
    morph = jm.MultiStepMorph([jm.MorphStep(handles, "wendland_c2", 0.6 * diag)])
    space = jm.DesignSpace(morph, [jm.Dof(0, k, "z", 0.06 * diag) for k in (0, 1)])
    d = rng.uniform(-1.0, 1.0, size=handles.shape) * 0.06 * diag

    @eqx.filter_jit
    def run(repair, b):
        disp = [jnp.asarray(d) + space.displacements(b)[0]]
        moved = jm.morph_brep(repair.reference, morph, disp)
        return moved, repair(moved)

    moved, repaired = run(repair, jnp.zeros(2))
    _acceptance("filleted box, top and bottom leading", moved, repaired, diag)
    for f in (1, 4):  # the lead faces keep their morphed surfaces, up to the edge fits' errors
        assert np.abs(np.asarray(repaired.faces[f].surface.control_points)
                      - np.asarray(moved.faces[f].surface.control_points)).max() <= 1e-7 * diag
    # a zero morph changes nothing; the repaired points are differentiable
    out = eqx.filter_jit(lambda r, m: r(m))(repair, ref)
    for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(out)):
        assert np.array_equal(np.asarray(a), np.asarray(b))

    def points(b):
        moved = jm.morph_brep(ref, morph, [jnp.asarray(d) + space.displacements(b)[0]])
        return jnp.concatenate([f.surface.control_points.reshape(-1) for f in repair(moved).faces])

    _check_jacfwd(points, jnp.array([0.3, -0.4]), lambda fd: 1e-7 * np.abs(fd).max())
    check = _export_checks(repaired, tmp_path / "box.step", diag)
    assert check.free_edges == 0


def test_lead_argument_errors():
    box = brep_from_occ(filleted_box().wrapped, name="filleted box")
    with pytest.raises(ValueError, match=r"lead: faces \[1\] are not deformable"):
        jm.G0Repair(box, deformable=[0, 2], lead=[1])
    # a side plane shares its top edge with the trimmed top: the top cannot follow a refit edge
    with pytest.raises(ValueError, match="lead: edge .* of lead face 0 is not an affine iso-line"):
        jm.G0Repair(box, lead=[0])


def test_auto_lead_finds_the_trimmed_faces_with_tangent_corners():
    """`lead="auto"`'s candidates: the filleted box's top and bottom (each loop: four lines and four
    arcs meeting tangentially, untrimmed deformable neighbours); none on a wing, none when the
    neighbours may not move."""
    from jaxmorph.repair._lead import auto_lead, tangent_corners

    box = brep_from_occ(filleted_box().wrapped, name="filleted box")
    shared = set(box.shared_edges())
    assert [tangent_corners(box, f) for f in range(len(box.faces))] == [0, 8, 0, 0, 8, 0, 0, 0, 0, 0]
    assert auto_lead(box, range(len(box.faces)), shared, set()) == (1, 4)
    assert auto_lead(box, (1, 4), shared, set()) == ()  # the sides and fillets could not follow
    wing = brep_from_occ(lofted_wing().wrapped, name="wing")
    assert auto_lead(wing, range(len(wing.faces)), set(wing.shared_edges()), set()) == ()


@pytest.mark.parametrize("model", ["box_lead_repair", "wing_repair", "wing_repair_weighted"])
def test_the_repair_makes_no_batched_lapack_call(request, model):
    """Batched LAPACK kernels on the CPU can wait for each other forever (`jax_checks`): before the
    spreading solved one face at a time, the box's two face groups hung 3 runs out of 3."""
    repair = request.getfixturevalue(model)
    text = eqx.filter_jit(lambda r, m: r(m)).lower(repair, repair.reference).as_text()
    assert "lapack_dgetrf_ffi" in text  # the spreading's factorization is there, one face at a time
    assert batched_lapack_calls(text) == []
