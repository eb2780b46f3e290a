"""G0 repair on models with the features of issue 19's real cases, built as users build them.

* ``m6_like``: a wing cut out of a half farfield box, its root on the box's symmetry plane and its
  trailing edge cut off by a plane (a *planar trimmed* TE face), as in the UGAWG ONERA M6 domain
  STEP, where the repair moved such a face by 933 mm for a morph of 0.055 mm.
* corpus (a): a wing lofted through closed NACA sections fused to a body of revolution (three
  faces); the repair made the skin's wire self-intersect (OCC: ``BRepCheck_SelfIntersectingWire``).
* corpus (f): five separately lofted patches sewn into a solid; the default stalled at 2.6e-6 of the
  diagonal where ``gamma="weighted"`` reached 7.6e-8.

References: central finite differences for the Jacobian (`jaxmorph.check_gradient`), OCC's
``BRepCheck_Analyzer`` and counts on the written STEP, the morph's own largest move for the bounds,
and the reference model's own G0 gaps (measured by `jaxmorph.continuity` before any morph) for what
the repair left open.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cadquery as cq
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmorph as jm
from jaxmorph.io import brep_from_occ, check_step

sys.path.insert(0, str(Path(__file__).parent))
import models  # noqa: E402
import topology_corpus  # noqa: E402


def m6_like(box: float = 40.0) -> cq.Solid:
    """A straight-TE wing whose aft 4 % of chord is cut off by a plane, cut out of a half box
    (y >= 0: the symmetry plane holds the root section as an inner loop).  Nine faces: six planar
    box faces, the planar trimmed TE face, the skin and the tip cap."""
    wing = models.lofted_wing(models.WING_SECTIONS[:1] + (("2412", 0.55, 3.0, 0.5, 0.1, 0.0),))
    a, b = np.array([0.96, 0.0]), np.array([0.5 + 0.96 * 0.55, 3.0])
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([d[1], -d[0]])
    cutter = (cq.Workplane("XY").box(4.0, 8.0, 4.0).val()
              .rotate((0, 0, 0), (0, 0, 1), float(np.degrees(np.arctan2(d[1], d[0]))) - 90.0)
              .translate((a[0] + 2.0 * n[0], a[1] + 2.0 * n[1], 0.0)))
    wing = wing.cut(cutter).Solids()[0]
    domain = cq.Workplane("XY").box(box, box / 2, box).translate((0.5, box / 4, 0.0)).val().cut(wing)
    if not domain.isValid():
        raise RuntimeError("m6_like: the domain is not valid")
    return domain


def _small(brep) -> list[int]:
    """The faces inside the wing's box (not the farfield)."""
    return [i for i, f in enumerate(brep.faces)
            if np.ptp(np.asarray(f.surface.control_points).reshape(-1, 3), axis=0).max() < 5.0]


def _two_step(lo, hi, local_sigma, local_scale, span):
    """The issue's morph: a global inverse-multiquadric step (handles beyond the model, fixed points
    on the root) and 12 Wendland-C2 handles on the wing (about 1 % of the span)."""
    rng = np.random.default_rng(19)
    root = np.array([[x, 0.0, z] for x in (0.0, 1.0) for z in (-0.1, 0.1)])
    far = np.array([[lo[0] - 1.0, span, lo[2] - 1.0], [hi[0] + 1.0, span, hi[2] + 1.0]])
    glob = jm.MorphStep(np.concatenate([far, root]), "inverse_multiquadric", 1.0)
    handles = np.stack([rng.uniform(0.0, 1.0, 12), rng.uniform(0.3, span, 12),
                        rng.uniform(-0.05, 0.15, 12)], axis=1)
    local = jm.MorphStep(handles, "wendland_c2", local_sigma)
    dofs = [jm.Dof(0, 0, "z", scale=0.01 * span), jm.Dof(0, 1, "x", scale=0.01 * span)]
    dofs += [jm.Dof(1, k, axis, scale=local_scale) for k, axis in ((0, "z"), (3, "y"), (7, "z"), (11, "x"))]
    return jm.DesignSpace([glob, local], dofs)


def _check_case(param, reference, b, deformable, tmp_path, name, gap_limit=1e-7):
    """Bounds, G0 beyond the reference's own gaps, validity and counts of the written STEP."""
    g0 = param.g0
    own = {e.edge: e.g0 for e in jm.continuity(g0.reference).edges}
    morphed = jm.morph_brep(g0.reference, param.design.morph, param.design.displacements(jnp.asarray(b)),
                            deformable)
    repaired, corrections = g0.repair(morphed)
    assert not g0.check(corrections)  # within max_correction
    assert float(np.max(np.asarray(corrections.correction))) <= 10.0 * float(corrections.morph)
    diagonal = float(reference.diagonal)
    between = set(g0.edges) - set(g0.open_edges)
    opened = {e.edge: (e.g0 - own[e.edge]) / diagonal for e in jm.continuity(repaired).edges
              if e.edge in between}
    assert max(opened.values()) <= gap_limit, opened
    path = tmp_path / f"{name}.step"
    jm.write_step(param.brep(b), path)  # write_step's own re-read checks (area, volume, validity)
    written, before = check_step(path), check_step(tmp_path / f"{name}_reference.step")
    assert written.valid
    assert written.counts["faces"] == before.counts["faces"]
    assert written.counts["edges"] == before.counts["edges"]
    return opened


# ---------------------------------------------------------------- the M6-like domain


@pytest.fixture(scope="module")
def m6(tmp_path_factory):
    shape = m6_like()
    brep = brep_from_occ(shape.wrapped, name="m6-like domain")
    wing = _small(brep)
    lo, hi = (np.asarray(a) for a in brep.bounding_box())
    design = _two_step(np.array([0.0, 0.0, -0.1]), np.array([1.0, 3.0, 0.2]), 0.3, 0.01, 3.0)
    with pytest.warns(UserWarning, match=r"G0Repair: edges .* not re-trimmed"):  # the root on the plane
        param = jm.Parameterization(brep, design, deformable=wing, repair="g0")
    folder = tmp_path_factory.mktemp("m6")
    jm.write_step(brep, folder / "m6_reference.step")
    return brep, wing, param, folder


def test_m6_like_domain_keeps_its_trimmed_te_face(m6):
    brep, wing, param, folder = m6
    assert len(brep.faces) == 9 and len(wing) == 3
    assert param.g0.open_edges  # the root's edges on the symmetry plane: reported, not closable
    b = np.array([1.0, -1.0, 0.7, 0.5, -0.8, 0.3])
    _check_case(param, brep, b, wing, folder, "m6")


def test_m6_like_domain_jacobian_is_central_differences(m6):
    _, _, param, _ = m6
    check = jm.check_gradient(param, np.array([0.5, -0.3, 0.2, 0.4, -0.1, 0.6]), output="control_points")
    assert check.max_relative_error <= 1e-6, check.table()


# ---------------------------------------------------------------- corpus (a) and (f)


def _corpus_case(tmp_path_factory, key, name, local_scale, span=None):
    """``(brep, parameterization with the default G0 repair, folder with the reference STEP)``."""
    brep = brep_from_occ(topology_corpus.CORPUS[key].build().wrapped, name=name)
    lo, hi = (np.asarray(a) for a in brep.bounding_box())
    design = _two_step(lo, hi, 0.8, local_scale, float(hi[1]) if span is None else span)
    param = jm.Parameterization(brep, design, repair="g0")
    folder = tmp_path_factory.mktemp(name.split()[0])
    jm.write_step(brep, folder / f"{name.split()[0]}_reference.step")
    return brep, param, folder


@pytest.fixture(scope="module")
def fused(tmp_path_factory):
    return _corpus_case(tmp_path_factory, "a", "fused wing-body", 0.03, span=3.0)


def test_fused_wing_body_stays_valid_after_the_repair(fused):
    brep, param, folder = fused
    assert len(brep.faces) == 3
    b = np.array([0.8, -0.6, 1.0, -1.0, 0.9, 0.7])
    # every edge within 1e-7 beyond the reference's own gaps (measured: the closed junction 3.6e-9
    # beyond its own 2.2e-5, the tip 2.2e-8; 'auto' chose 'weighted')
    _check_case(param, brep, b, None, folder, "fused")


def test_fused_wing_body_jacobian_is_central_differences(fused):
    """Per DoF within 1e-6 at step 1e-3 (measured 6.8e-7; the five-point stencil at 3e-4: 7.0e-7).
    Smaller steps are worse (1.8e-6 at 1e-4, 4.2e-5 at 1e-5): round-off of the evaluation
    (singular values kept down to 1e-6 of the largest) over the step, not a wrong derivative rule;
    before coincident Gamma points became one spreading centre it was 0.32 at every step."""
    _, param, _ = fused
    b = np.array([0.3, 0.5, -0.4, 0.2, 0.6, -0.7])
    coarse = jm.check_gradient(param, b, output="control_points", step=1e-3)
    fine = jm.check_gradient(param, b, output="control_points", step=1e-5)
    assert coarse.max_relative_error <= 1e-6, coarse.table()
    assert coarse.max_relative_error < fine.max_relative_error  # the FD side's round-off dominates


@pytest.fixture(scope="module")
def five_patch(tmp_path_factory):
    return _corpus_case(tmp_path_factory, "f", "five-patch wing", 0.02)


def test_five_patch_wing_default_closes_to_the_tolerance(five_patch):
    brep, param, folder = five_patch
    report = param.g0.report
    assert report.gamma in ("mean", "weighted") and "gamma='auto' chose" in report.reason
    assert [t[0] for t in report.trials][0] == "mean"
    b = np.array([1.0, 0.5, -0.8, 1.0, 0.6, -0.9])
    _check_case(param, brep, b, None, folder, "five-patch")


def test_five_patch_wing_jacobian_is_central_differences(five_patch):
    """Measured against the Jacobian's largest entry (as OpenMDAO's checks do): every DoF's absolute
    difference is about 3e-9 (1.8e-7 of the largest entry); per DoF it reaches 3.4e-6 only for the DoF
    whose own derivatives are 20x smaller."""
    _, param, _ = five_patch
    check = jm.check_gradient(param, np.array([-0.4, 0.7, 0.3, -0.6, 0.2, 0.5]), output="control_points",
                              step=1e-4)
    assert float(np.max(check.abs_error)) <= 1e-6 * float(np.max(np.abs(check.ad))), check.table()
    assert float(np.median(check.rel_error)) <= 1e-6, check.table()


# ---------------------------------------------------------------- random designs

#: ``(step, scheme)`` of the central differences per model: the M6-like and five-patch repairs
#: round off little; the fused wing-body's (singular values kept down to 1e-6 of the largest) rounds
#: off near 1e-10, so its two-point differences reach 1e-6 of the largest entry at no step (1.0e-6
#: at 1e-3 on this design): the five-point stencil at 3e-4.
RANDOM_STEP = {"m6": (1e-4, "central"), "fused": (3e-4, "central4"), "five_patch": (1e-4, "central")}


@pytest.mark.parametrize("model", list(RANDOM_STEP))
def test_jacobian_at_a_random_design(request, model):
    """The Jacobian of the repaired control points against central differences at a seeded random
    design in [-1, 1]^n (the fixed designs above are hand-picked), measured against the Jacobian's
    largest entry, as OpenMDAO's checks do."""
    fixture = request.getfixturevalue(model)
    param = fixture[2] if model == "m6" else fixture[1]
    b = np.random.default_rng(list(RANDOM_STEP).index(model) + 190).uniform(-1.0, 1.0, param.size)
    step, scheme = RANDOM_STEP[model]
    check = jm.check_gradient(param, b, output="control_points", step=step, scheme=scheme)
    assert float(np.max(check.abs_error)) <= 1e-6 * float(np.max(np.abs(check.ad))), check.table()
