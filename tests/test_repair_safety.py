"""G0 repair on models built the way users build them: exact derivatives, bounded corrections, and a
word where a gap cannot close (issue 19's cases that are fixed so far).

References: central finite differences for the Jacobian; for the bounds, the morph's own largest move
measured on the control points (no repair code involved).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import cadquery as cq
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmorph as jm
from jaxmorph.io import brep_from_occ

sys.path.insert(0, str(Path(__file__).parent))
from models import lofted_wing  # noqa: E402


def half_body_with_nose(radius: float = 0.5, length: float = 4.0) -> cq.Solid:
    """A hemisphere-cylinder revolved 180 deg about the X axis: the nose's pole lies on the axis (its
    control points collapse there) and the body meets the symmetry plane z = 0 (two planar faces)."""
    c, s = math.cos(math.radians(45.0)), math.sin(math.radians(45.0))
    profile = (cq.Workplane("XY").moveTo(0.0, 0.0)
               .threePointArc((radius * (1 - c), radius * s), (radius, radius))
               .lineTo(length, radius).lineTo(length, 0.0).close())
    return profile.revolve(180.0, (0, 0, 0), (1, 0, 0)).val()


def test_spreading_forward_rule_is_stable_where_control_points_nearly_coincide():
    """The Wendland-C0 spreading's tangent where points coincide up to round-off (a collapsed pole
    after refinement: 8e-31 apart on the UGAWG hemisphere-cylinder's nose).  Translating the points
    and the centres together changes no distance, so central differences give 0; the tangent written
    as C w x - C (w c) cancelled to about C |x| eps (C ~ 1 / r) instead."""
    from jaxmorph.repair._g0_kernels import _kernel_sum

    rng = np.random.default_rng(0)
    c = rng.uniform(-1.0, 1.0, (6, 3))
    x = np.concatenate([c[:3] + 1e-17 * rng.standard_normal((3, 3)), rng.uniform(-1.0, 1.0, (4, 3))])
    w, sigma = rng.standard_normal((6, 3)), jnp.asarray(1.7)
    d = np.array([0.3, -0.2, 0.5])
    fx = lambda t: _kernel_sum(jnp.asarray(x) + t * d, jnp.asarray(c) + t * d, jnp.asarray(w), sigma)  # noqa: E731
    h = 1e-6
    fd = (fx(h) - fx(-h)) / (2 * h)
    _, tangent = jax.jvp(fx, (0.0,), (1.0,))
    assert float(jnp.max(jnp.abs(fd))) < 1e-9
    assert float(jnp.max(jnp.abs(tangent - fd))) < 1e-9


@pytest.fixture(scope="module")
def half_body():
    brep = brep_from_occ(half_body_with_nose().wrapped)
    lo, hi = (np.asarray(a) for a in brep.bounding_box())
    body = [i for i, f in enumerate(brep.faces)
            if np.ptp(np.asarray(f.surface.control_points).reshape(-1, 3)[:, 0]) > 0.1
            and np.ptp(np.asarray(f.surface.control_points).reshape(-1, 3)[:, 2]) > 0.1]
    return brep, body, (lo, hi)


def test_collapsed_pole_gives_exact_derivatives_and_a_warning_for_the_symmetry_plane(half_body):
    """The nose's control points meet at the pole: the Wendland spreading's forward rule cancelled
    there (AD 1e5 times FD on the UGAWG hemisphere-cylinder); now the Jacobian is central differences."""
    brep, body, _ = half_body
    assert len(body) == 2  # the spherical nose and the cylinder
    step = jm.MorphStep(handles=np.array([[1.5, 0.35, 0.35], [3.0, 0.0, 0.5]]),
                        kernel="inverse_multiquadric", sigma=2.0)
    radial = jm.Cylindrical("radial", (0, 0, 0), (1, 0, 0))
    design = jm.DesignSpace([step], [jm.Dof(0, 0, radial, scale=0.02), jm.Dof(0, 1, radial, scale=0.02)])
    with pytest.warns(UserWarning, match=r"G0Repair: edges .* keep their surface and are not re-trimmed.*"
                                         r"retrim=\[.*\]"):
        param = jm.Parameterization(brep, design, deformable=body, repair="g0")
    assert param.g0.open_edges  # the body's edges on the symmetry plane and on the end disk
    check = jm.check_gradient(param, np.array([1.0, 0.5]), output="control_points", step=1e-5)
    assert check.max_relative_error <= 1e-6, check.table()


@pytest.fixture(scope="module")
def wing():
    return brep_from_occ(lofted_wing().wrapped)


def _tip_morph():
    step = jm.MorphStep(handles=np.array([[0.75, 3.0, 0.11], [0.3, 1.5, 0.05]]), kernel="wendland_c2",
                        sigma=1.0)
    return jm.DesignSpace([step], [jm.Dof(0, 0, "z", scale=0.05), jm.Dof(0, 1, "z", scale=0.05)])


@pytest.fixture(scope="module")
def forced(wing):
    """gamma="weighted" without a singular-value cutoff (rcond=0): the tip cap's problem is ill-posed."""
    options = {"gamma": "weighted", "rcond": 0.0, "max_rounds": 3}
    return jm.Parameterization(wing, _tip_morph(), repair="g0", g0_options=options)


def test_a_forced_huge_correction_raises_repair_error(wing, forced):
    """gamma="weighted" without a singular-value cutoff (rcond=0) corrects the wing's planar tip cap
    by hundreds of times the morph: refused by default, a warning on request, never silent."""
    design, param = forced.design, forced
    g0 = param.g0
    morphed = jm.morph_brep(g0.reference, design.morph, design.displacements(jnp.ones(2)), None)
    moved = max(float(jnp.max(jnp.abs(morphed.faces[f].surface.control_points
                                      - g0.reference.faces[f].surface.control_points)))
                for f in range(len(wing.faces)))
    _, corrections = g0.repair(morphed)
    assert float(corrections.morph) == pytest.approx(moved, rel=1e-12)
    worst = int(np.argmax(np.asarray(corrections.correction)))
    assert float(corrections.correction[worst]) > 100 * moved
    face = g0.faces[worst]
    with pytest.raises(jm.RepairError, match=rf"face {face} would be corrected by .* times the "
                                             r"morph's largest move .* beyond max_correction=10"):
        g0(morphed)
    with pytest.warns(UserWarning, match=rf"face {face} would be corrected"):
        assert len(g0.check(corrections, on_error="warn")) == 1
    # through the pipeline: the value and the derivatives refuse it; b = 0 is fine
    assert np.all(np.isfinite(np.asarray(param.control_points(np.zeros(2)))))
    with pytest.raises(jm.RepairError, match="beyond max_correction"):
        param.control_points(np.ones(2))
    with pytest.raises(jm.RepairError, match="beyond max_correction"):
        param.jacobian(0.5 * np.ones(2), output="control_points")


def test_output_sets_check_the_repair_too(forced):
    """`OutputSet` (behind the OpenMDAO component) runs the same bounds check as `Parameterization`."""
    from jaxmorph.design import OutputSet

    outputs = OutputSet(forced, {"cp": "control_points"})
    with pytest.raises(jm.RepairError, match="beyond max_correction"):
        outputs.values(0.8 * np.ones(2))
    with pytest.raises(jm.RepairError, match="beyond max_correction"):
        outputs.linearize(0.7 * np.ones(2))
    assert np.all(np.isfinite(np.asarray(outputs.values(np.zeros(2))["cp"])))


def test_repair_arguments_are_checked(wing):
    with pytest.raises(ValueError, match="on_error must be one of \\['raise', 'warn'\\], got 'ignore'"):
        jm.G0Repair(wing, on_error="ignore")
    with pytest.raises(ValueError, match="max_correction must be positive, got 0"):
        jm.G0Repair(wing, max_correction=0)


# ---------------------------------------------------------------- inputs checked early, in Python


def test_non_finite_design_variables_and_displacements_are_named(wing):
    design = _tip_morph()
    param = jm.Parameterization(wing, design)
    named = r"b\[1\] is nan \(DoF 1: step 0, handles 1, direction 'z'\).*finite"
    with pytest.raises(ValueError, match=named):
        param.control_points(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match=r"b\[0\] is inf .*2 entries are not finite"):
        param.jacobian(np.array([np.inf, -np.inf]), output="control_points")
    bad = [np.array([[0.0, 0.0, 0.1], [0.0, np.nan, 0.0]])]
    named = r"displacements\[0\]\[1\] \(step 0, handle 1\) is \[0.0, nan, 0.0\]"
    with pytest.raises(ValueError, match=named):
        jm.morph_brep(wing, design.morph, bad)


def test_a_compact_step_that_reaches_no_control_point_is_a_warning(wing):
    far = jm.MorphStep(handles=np.array([[50.0, 50.0, 50.0]]), kernel="wendland_c2", sigma=0.3)
    design = jm.DesignSpace([far], [jm.Dof(0, 0, "z")])
    with pytest.warns(UserWarning, match=r"steps\[0\] \(wendland_c2, sigma 0.3\) reaches no control point of "
                                         r"the deformable faces: the nearest is 8\d\.\d+ from its handles"):
        jm.Parameterization(wing, design)


def test_one_face_selector_everywhere(wing):
    """`jaxmorph.brep.select_faces` (numbers, names, colours, predicates) behind every face argument."""
    from jaxmorph.brep import select_faces

    assert select_faces(wing, lambda i, f: i % 2 == 0) == (0, 2)
    for build in (lambda: jm.G0Repair(wing, deformable="wing"), lambda: jm.G1Repair(wing, deformable="wing"),
                  lambda: jm.Parameterization(wing, _tip_morph(), deformable="wing")):
        with pytest.raises(ValueError, match=r"deformable: no face named 'wing' \(face names: none\)"):
            build()
    with pytest.raises(ValueError, match=r"fixed: face 7 out of range \(the model has 4 faces\)"):
        jm.Retrim(wing, fixed=[7])
    with pytest.raises(ValueError, match=r"lead: no face has the colour \(0.5, 0.5, 0.5\)"):
        jm.G0Repair(wing, lead=(0.5, 0.5, 0.5))


def test_one_finite_difference_step_default(tmp_path):
    import inspect

    from jaxmorph.cli._case import load_case
    from jaxmorph.cli._demo import bundled_case

    default = inspect.signature(jm.check_gradient).parameters["step"].default
    assert default == 1e-5
    bundled = bundled_case()
    text = bundled.read_text().replace("\nstep = 1e-6", "\n")  # the [check] step of the bundled case
    for name in ("wing_body.step", "wing_body_surface.vtu"):
        text = text.replace(f'"{name}"', f'"{(bundled.parent / name).as_posix()}"')
    case = tmp_path / "case.toml"
    case.write_text(text)
    assert load_case(case).check["step"] == default


# ---------------------------------------------------------------- write_step refuses broken models


def test_write_step_refuses_a_blown_up_face_and_writes_nothing(wing, tmp_path):
    from jaxmorph.io import check_step, write_step

    cap = 3  # the planar tip cap
    surface = wing.faces[cap].surface
    centre = jnp.mean(surface.control_points.reshape(-1, 3), axis=0)
    surfaces = [f.surface for f in wing.faces]
    surfaces[cap] = jm.NurbsSurface(centre + 20.0 * (surface.control_points - centre), surface.knots_u,
                                    surface.knots_v, surface.degree_u, surface.degree_v, surface.weights)
    blown = wing.with_surfaces(surfaces)
    target = tmp_path / "blown.step"
    refused = r"blown\.step: not written: .*face 3's area went from .* \(more than a factor 10, AREA_FACTOR\)"
    with pytest.raises(ValueError, match=refused + r".*check=False"):
        write_step(blown, target)
    assert not target.exists() and not list(tmp_path.iterdir())  # no temporary file left either
    write_step(wing, tmp_path / "wing.step")  # the unmorphed model passes its own checks
    assert check_step(tmp_path / "wing.step").valid
    write_step(blown, target, check=False)
    assert target.exists()


def test_a_face_that_folds_over_is_refused(forced):
    """The fold check: a face whose normal reverses along its edges (here the tip cap's net
    mirrored in u, the surface turned inside out) is a warning naming it by default, a
    `RepairError` with on_fold="raise", even when the corrections are within bounds; the reference
    passes."""
    g0 = forced.g0
    _, corrections = g0.repair(g0.reference)  # zero morph: zero corrections
    assert g0.check(corrections, brep=g0.reference) == []
    cap = 3
    s = g0.reference.faces[cap].surface
    surfaces = [f.surface for f in g0.reference.faces]
    surfaces[cap] = jm.NurbsSurface(s.control_points[::-1], s.knots_u, s.knots_v, s.degree_u, s.degree_v,
                                    s.weights)
    folded = g0.reference.with_surfaces(surfaces)
    with pytest.raises(jm.RepairError, match=rf"face {cap} folds over: its normal reverses at \d+ of \d+ "
                                             r"points along its edges"):
        g0.check(corrections, brep=folded, on_fold="raise")
    with pytest.warns(UserWarning, match=rf"face {cap} folds over"):
        assert len(g0.check(corrections, brep=folded)) == 1


def test_auto_choice_rule():
    """`gamma="auto"`'s rule on trial figures ``(setting, gap, correction)``: within max_correction
    first; of those the least correction among the ones reaching the tolerance, else the least gap;
    when every setting over-corrects, the least correction (the real ONERA M6 domain's trial: "mean"
    67x, "weighted" 380x: the smaller gap would have picked the one that then corrected a real morph
    by 170x and raised)."""
    from jaxmorph.repair._g0_choice import _best

    assert _best([("mean", 5e-8, 2.0), ("weighted", 1e-8, 3.0)], 1e-7, 10.0)[0] == "mean"
    assert _best([("mean", 5e-7, 2.0), ("weighted", 1e-8, 3.0)], 1e-7, 10.0)[0] == "weighted"
    assert _best([("mean", 5e-7, 2.0), ("weighted", 1e-7 / 2, 30.0)], 1e-7, 10.0)[0] == "mean"
    assert _best([("mean", 2.5e-6, 67.0), ("weighted", 2.4e-6, 380.0)], 1e-7, 10.0)[0] == "mean"
