"""Multi-step morphing and design variables: properties and an independent NumPy reference."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmorph as jm
from jaxmorph import Cylindrical, DesignSpace, Dof, MorphStep, MultiStepMorph


def _phi_numpy(kernel, r, sigma):
    q = r / sigma
    if kernel == "inverse_multiquadric":
        return 1.0 / np.sqrt(q**2 + 1.0)
    if kernel == "wendland_c2":
        return np.where(q < 1, (1 - q) ** 4 * (1 + 4 * q), 0.0)
    raise NotImplementedError(kernel)


def _paper_two_step_numpy(points, steps, deltas):
    """The paper's section 3.1 written directly with NumPy (no polynomial terms).

    Step s is trained on H'_s = H_s + (d_{s-1} o ... o d_1)(H_s) with the
    user displacements; d_M = d_S o ... o d_1 acts on positions.
    """
    x = np.array(points, dtype=float)
    later = [np.array(np.concatenate([s["handles"], s["fixed"]]), dtype=float) for s in steps]
    for s, (step, delta) in enumerate(zip(steps, deltas)):
        centers = later[s]
        values = np.concatenate([delta, np.zeros((len(step["fixed"]), 3))])
        A = _phi_numpy(step["kernel"], np.linalg.norm(centers[:, None] - centers[None], axis=-1),
                       step["sigma"])
        coef = np.linalg.solve(A, values)

        def d(y, centers=centers, coef=coef, step=step):
            K = _phi_numpy(step["kernel"], np.linalg.norm(y[:, None] - centers[None], axis=-1),
                           step["sigma"])
            return K @ coef

        x = x + d(x)
        for t in range(s + 1, len(steps)):
            later[t] = later[t] + d(later[t])
    return x


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(0)
    steps = [
        dict(handles=rng.uniform(-1.0, 2.0, (4, 3)), fixed=np.zeros((0, 3)),
             kernel="inverse_multiquadric", sigma=1.5),
        dict(handles=rng.uniform(0.0, 1.0, (12, 3)), fixed=rng.uniform(0.0, 1.0, (5, 3)),
             kernel="wendland_c2", sigma=0.6),
    ]
    morph = MultiStepMorph([MorphStep(s["handles"], s["kernel"], s["sigma"], fixed=s["fixed"])
                            for s in steps])
    points = rng.uniform(0.0, 1.0, (300, 3))
    deltas = [rng.normal(size=(4, 3)) * 0.1, rng.normal(size=(12, 3)) * 0.05]
    return steps, morph, points, deltas


def test_two_step_morph_equals_numpy_paper_equations(setup):
    steps, morph, points, deltas = setup
    ours = np.asarray(morph(points, deltas).points)
    ref = _paper_two_step_numpy(points, steps, deltas)
    np.testing.assert_allclose(ours, ref, atol=1e-12, rtol=0)


def test_handles_are_interpolated_exactly_and_positions_returned(setup):
    steps, morph, points, deltas = setup
    result = morph(points, deltas)
    h1, h2 = result.handles
    np.testing.assert_array_equal(h1.initial, steps[0]["handles"])
    np.testing.assert_array_equal(h1.passive, steps[0]["handles"])  # first step: no earlier move
    # step 2's passive positions are where step 1 carried them
    one_step = MultiStepMorph([morph.steps[0]])
    carried = one_step(steps[1]["handles"], deltas[:1]).points
    np.testing.assert_allclose(h2.passive, carried, atol=1e-14)
    np.testing.assert_allclose(h2.final, np.asarray(carried) + deltas[1], atol=1e-14)
    # the composed morph, evaluated at step 2's passive handles after step 1, gives the finals:
    moved = morph(np.concatenate([steps[1]["handles"], steps[1]["fixed"]]), deltas).points
    np.testing.assert_allclose(moved[:12], h2.final, atol=1e-12)
    # fixed handles stay where step 1 put them
    fixed_after_1 = one_step(steps[1]["fixed"], deltas[:1]).points
    np.testing.assert_allclose(moved[12:], fixed_after_1, atol=1e-12)


def test_zero_displacement_is_the_identity_bit_for_bit(setup):
    _, morph, points, deltas = setup
    zero = [np.zeros_like(d) for d in deltas]
    out = np.asarray(morph(points, zero).points)
    assert np.array_equal(out, points)


def test_coincident_points_stay_coincident(setup):
    _, morph, points, deltas = setup
    doubled = np.concatenate([points[:50], points[:50] + 0.0, points[:50]])
    out = np.asarray(morph(doubled, deltas).points)
    assert np.abs(out[:50] - out[50:100]).max() <= 1e-14
    assert np.abs(out[:50] - out[100:]).max() <= 1e-14


def test_compact_kernel_leaves_far_points_untouched():
    rng = np.random.default_rng(1)
    handles = rng.uniform(0, 1, (6, 3))
    morph = MultiStepMorph([MorphStep(handles, "wendland_c2", 0.3)])
    far = rng.uniform(3, 4, (100, 3))
    near = handles + 0.05
    d = [rng.normal(size=(6, 3))]
    out = morph(np.concatenate([far, near]), d).points
    assert np.array_equal(np.asarray(out[:100]), far)
    assert np.abs(np.asarray(out[100:]) - near).max() > 1e-3


def test_fixed_handles_stay_fixed():
    rng = np.random.default_rng(2)
    handles, fixed = rng.uniform(0, 1, (5, 3)), rng.uniform(0, 1, (8, 3))
    morph = MultiStepMorph([MorphStep(handles, "inverse_multiquadric", 1.0, fixed=fixed),
                            MorphStep(handles + 0.01, "wendland_c2", 0.5, fixed=fixed)])
    d = [rng.normal(size=(5, 3)), rng.normal(size=(5, 3))]
    np.testing.assert_allclose(morph(fixed, d).points, fixed, atol=1e-12)


def test_design_space_jacobian_matches_finite_differences(setup):
    steps, morph, points, _ = setup
    dofs = [Dof(0, k, "xyz"[k % 3], scale=0.1) for k in range(4)]
    dofs += [Dof(1, [0, 1], "z", scale=0.05)]  # linked handles
    dofs += [Dof(1, 2, [0.0, 1.0, 1.0], scale=0.05)]
    dofs += [Dof(1, 3, Cylindrical("azimuthal", (0.5, 0.5, 0.0), (0, 0, 1)), scale=0.2)]
    dofs += [Dof(1, 4, Cylindrical("radial", (0.5, 0.5, 0.0), (0, 0, 1)), scale=0.05)]
    space = DesignSpace(morph, dofs)

    def f(b):
        return morph(points, space.displacements(b)).points

    b0 = jnp.asarray(np.random.default_rng(3).normal(size=space.size) * 0.3)
    jac = np.asarray(jax.jacfwd(f)(b0))  # (300, 3, n_dof)
    h = 1e-6
    for k in range(space.size):
        e = np.zeros(space.size)
        e[k] = h
        fd = (np.asarray(f(b0 + e)) - np.asarray(f(b0 - e))) / (2 * h)
        assert np.abs(fd - jac[..., k]).max() <= 1e-8 * max(1.0, np.abs(fd).max()), k
    # b = 0 is the reference geometry bit for bit
    assert np.array_equal(np.asarray(f(jnp.zeros(space.size))), points)


def test_cylindrical_directions():
    handles = np.array([[2.0, 0.0, 1.0], [0.0, 3.0, -1.0]])
    step = MorphStep(handles, "inverse_multiquadric", 1.0)
    axis = Cylindrical("azimuthal", (0, 0, 0), (0, 0, 2.0))
    space = DesignSpace([step], [
        Dof(0, 0, axis),
        Dof(0, 1, Cylindrical("azimuthal", (0, 0, 0), (0, 0, 1), measure="arc")),
        Dof(0, 0, Cylindrical("radial", (0, 0, 0), (0, 0, 1))),
        Dof(0, 1, Cylindrical("axial", (0, 0, 5), (0, 0, 1))),
    ])
    d = np.asarray(space.displacements(np.array([np.pi / 2, 3.0 * np.pi / 2, 0.0, 0.0]))[0])
    np.testing.assert_allclose(handles[0] + d[0], [0.0, 2.0, 1.0], atol=1e-14)  # quarter turn
    np.testing.assert_allclose(handles[1] + d[1], [-3.0, 0.0, -1.0], atol=1e-14)  # arc = r * pi/2
    d = np.asarray(space.displacements(np.array([0.0, 0.0, 0.5, 0.25]))[0])
    np.testing.assert_allclose(d, [[0.5, 0.0, 0.0], [0.0, 0.0, 0.25]], atol=1e-15)


def test_design_space_errors_and_bounds():
    step = MorphStep(np.eye(3), "inverse_multiquadric", 1.0)
    space = DesignSpace([step], [Dof(0, 0, "x", lower=-1, upper=2), Dof(0, [1, 2], "y")])
    lo, hi = space.bounds
    np.testing.assert_array_equal(lo, [-1, -np.inf])
    np.testing.assert_array_equal(hi, [2, np.inf])
    assert space.size == 2
    with pytest.raises(ValueError, match=r"dofs\[0\]: handle 3 out of range"):
        DesignSpace([step], [Dof(0, 3, "x")])
    with pytest.raises(ValueError, match=r"dofs\[0\]: step 1 out of range"):
        DesignSpace([step], [Dof(1, 0, "x")])
    with pytest.raises(ValueError, match="direction must be one of"):
        DesignSpace([step], [Dof(0, 0, "w")])
    with pytest.raises(ValueError, match="lies on the axis"):
        DesignSpace([MorphStep(np.zeros((1, 3)))], [Dof(0, 0, Cylindrical("radial"))])
    with pytest.raises(ValueError, match=r"b must have shape \(2,\)"):
        space.displacements(np.zeros(3))
    morph = space.morph
    with pytest.raises(ValueError, match=r"displacements\[0\] must have shape \(3, 3\)"):
        morph(np.zeros((2, 3)), [np.zeros((2, 3))])
    with pytest.raises(ValueError, match="expected one array per step"):
        morph(np.zeros((2, 3)), [])
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\)"):
        morph(np.zeros((2, 2)), [np.zeros((3, 3))])


def test_two_dimensional_morph_for_airfoil_curves():
    rng = np.random.default_rng(5)
    handles = np.array([[0.3, 0.1], [0.6, -0.05]])
    morph = MultiStepMorph([MorphStep(handles, "inverse_multiquadric", 0.5,
                                      fixed=np.array([[0.0, 0.0], [1.0, 0.0]]))])
    space = DesignSpace(morph, [Dof(0, 0, "y", 0.02), Dof(0, 1, "y", 0.02)])
    pts = np.stack([np.linspace(0, 1, 40), 0.05 * np.sin(np.pi * np.linspace(0, 1, 40))], -1)
    out = np.asarray(morph(pts, space.displacements(jnp.array([1.0, -1.0]))).points)
    assert out.shape == (40, 2)
    np.testing.assert_allclose(out[[0, -1]], pts[[0, -1]], atol=1e-12)  # the fixed LE and TE
    curve = jm.NurbsCurve(out[:10], (0,) * 4 + tuple(np.linspace(0, 1, 8)[1:-1]) + (1,) * 4, 3)
    assert curve.evaluate(0.5).shape == (2,)
    del rng


def test_symmetric_dof_gives_a_mirror_symmetric_morph():
    """Handles mirrored about y = 0 with mirrored directions (one Dof) keep the shape symmetric."""
    rng = np.random.default_rng(7)
    half = rng.uniform([0.0, 0.2, -0.3], [1.0, 1.0, 0.3], (3, 3))
    mirror = half * np.array([1.0, -1.0, 1.0])
    handles = np.concatenate([half, mirror])
    morph = MultiStepMorph([MorphStep(handles, "inverse_multiquadric", 1.0)])
    up_and_out = np.array([0.0, 0.6, 0.8])
    mirrored_dir = up_and_out * np.array([1.0, -1.0, 1.0])
    dofs = [Dof(0, [k, k + 3], [up_and_out, mirrored_dir], scale=0.1) for k in range(3)]
    space = DesignSpace(morph, dofs)
    pts = rng.uniform([0, 0, -0.2], [1, 1, 0.2], (50, 3))
    both = np.concatenate([pts, pts * np.array([1.0, -1.0, 1.0])])
    out = np.asarray(morph(both, space.displacements(jnp.array([1.0, -0.5, 2.0]))).points)
    np.testing.assert_allclose(out[50:], out[:50] * np.array([1.0, -1.0, 1.0]), atol=1e-12)


def test_bad_steps_are_refused_when_built():
    H = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    with pytest.raises(ValueError, match=r"coincident handles: handles\[2\] and fixed\[0\]"):
        MorphStep(H, "wendland_c2", 0.5, fixed=H[2:3])
    with pytest.raises(ValueError, match=r"coincident handles: handles\[0\] and handles\[1\]"):
        MorphStep(np.array([[0.0, 0, 0], [0, 0, 0]]), "inverse_multiquadric", 1.0)
    for sigma in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="sigma must be a positive number"):
            MorphStep(H, "wendland_c2", sigma)
    with pytest.raises(ValueError, match="degree must be None, -1, 0 or 1"):
        MorphStep(H, degree=5)
    MorphStep(H, "thin_plate_spline", sigma=0.0)  # the thin-plate spline takes no sigma


def test_bad_dofs_are_refused():
    step = MorphStep(np.eye(3), "inverse_multiquadric", 1.0)
    for handles, match in ((1.7, "handle indices must be ints"), (True, "handle indices must be ints"),
                           ([1, 1], "handle listed twice")):
        with pytest.raises(ValueError, match=match):
            DesignSpace([step], [Dof(0, handles, "x")])
    with pytest.raises(ValueError, match="scale must be finite"):
        DesignSpace([step], [Dof(0, 0, "x", scale=np.nan)])
    assert DesignSpace([step], [Dof(0, np.int64(2), "x")]).size == 1
    assert DesignSpace([step], [Dof(0, np.array(2), "x")]).size == 1
