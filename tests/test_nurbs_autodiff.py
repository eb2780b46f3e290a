"""Derivatives by JAX autodiff, finite differences, jit, vmap and retracing."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from nurbs_cases import random_curve, random_surface

import jaxmorph as jm
from jaxmorph import NurbsCurve, NurbsSurface


@pytest.fixture(scope="module")
def curve3():
    return random_curve(np.random.default_rng(21), 3, dim=3, rational=True, n=8)


@pytest.fixture(scope="module")
def curve2():
    return random_curve(np.random.default_rng(22), 2, dim=2, rational=False, n=6)


@pytest.fixture(scope="module")
def surface():
    return random_surface(np.random.default_rng(23), 3, 2, rational=True, nu=6, nv=5)


# Sample counts shared by the tests: jaxmorph's kernels (and their jacfwd/vmap transforms) are
# compiled per input shape, so tests that use the same count on the same curve or surface reuse
# the compiled code instead of compiling it again.
N_CURVE = 25
N_SURFACE = 20


def _interior(lo, hi, count, rng):
    return np.sort(rng.uniform(lo + 0.02 * (hi - lo), hi - 0.02 * (hi - lo), count))


def _central(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


# ---------------------------------------------------------------------------
# parameter derivatives: jacfwd == analytic derivatives == finite differences
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["curve3", "curve2"])
def test_curve_parameter_derivative(which, request):
    curve = request.getfixturevalue(which)
    rng = np.random.default_rng(1)
    lo, hi = curve.domain
    u = _interior(lo, hi, N_CURVE, rng)
    analytic = np.asarray(curve.derivatives(u, 1)[:, 1])
    # jacfwd of a scalar-parameter evaluation, vmapped over the samples
    auto = np.asarray(jax.vmap(jax.jacfwd(curve.evaluate))(jnp.asarray(u)))
    fd = np.asarray(_central(lambda x: np.asarray(curve.evaluate(x)), u, 1e-6 * (hi - lo)))
    scale = np.abs(analytic).max()
    assert np.abs(auto - analytic).max() <= 1e-12 * scale
    assert np.abs(fd - analytic).max() <= 1e-7 * scale
    # second derivative: jacfwd of jacfwd
    second = np.asarray(jax.vmap(jax.jacfwd(jax.jacfwd(curve.evaluate)))(jnp.asarray(u)))
    ref2 = np.asarray(curve.derivatives(u, 2)[:, 2])
    assert np.abs(second - ref2).max() <= 1e-10 * np.abs(ref2).max()


def test_surface_parameter_derivatives(surface):
    rng = np.random.default_rng(2)
    (u0, u1), (v0, v1) = surface.domain
    u, v = _interior(u0, u1, N_SURFACE, rng), _interior(v0, v1, N_SURFACE, rng)
    d = np.asarray(surface.derivatives(u, v, 1))
    ju = np.asarray(jax.vmap(jax.jacfwd(surface.evaluate, argnums=0))(u, v))
    jv = np.asarray(jax.vmap(jax.jacfwd(surface.evaluate, argnums=1))(u, v))
    scale = max(np.abs(d[:, 1, 0]).max(), np.abs(d[:, 0, 1]).max())
    assert np.abs(ju - d[:, 1, 0]).max() <= 1e-12 * scale
    assert np.abs(jv - d[:, 0, 1]).max() <= 1e-12 * scale
    hu, hv = 1e-6 * (u1 - u0), 1e-6 * (v1 - v0)
    fdu = (np.asarray(surface.evaluate(u + hu, v)) - np.asarray(surface.evaluate(u - hu, v))) / (2 * hu)
    fdv = (np.asarray(surface.evaluate(u, v + hv)) - np.asarray(surface.evaluate(u, v - hv))) / (2 * hv)
    assert np.abs(fdu - d[:, 1, 0]).max() <= 1e-7 * scale
    assert np.abs(fdv - d[:, 0, 1]).max() <= 1e-7 * scale
    # mixed derivative from autodiff
    juv = np.asarray(jax.vmap(jax.jacfwd(jax.jacfwd(surface.evaluate, 0), 1))(u, v))
    assert np.abs(juv - d[:, 1, 1]).max() <= 1e-10 * np.abs(d[:, 1, 1]).max()


def test_normal_is_unit_and_orthogonal(surface):
    rng = np.random.default_rng(3)
    (u0, u1), (v0, v1) = surface.domain
    u, v = _interior(u0, u1, N_SURFACE, rng), _interior(v0, v1, N_SURFACE, rng)
    n = np.asarray(surface.normal(u, v))
    d = np.asarray(surface.derivatives(u, v, 1))
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-13)
    assert np.abs(np.sum(n * d[:, 1, 0], -1)).max() <= 1e-12 * np.abs(d).max()
    assert np.abs(np.sum(n * d[:, 0, 1], -1)).max() <= 1e-12 * np.abs(d).max()


# ---------------------------------------------------------------------------
# derivatives with respect to control points and weights
# ---------------------------------------------------------------------------


def test_control_point_jacobian_is_the_basis(curve2):
    u = np.linspace(*curve2.domain, 17)
    jac = jax.jacfwd(lambda p: NurbsCurve(p, curve2.knots, curve2.degree).evaluate(u))(
        curve2.control_points
    )  # (N, d, n, d)
    basis = np.asarray(jm.nurbs.basis_functions(u, curve2.knots, curve2.degree))
    expected = np.einsum("ni,ab->naib", basis, np.eye(2))
    np.testing.assert_allclose(jac, expected, atol=1e-14)


def test_rational_surface_gradients_match_finite_differences(surface):
    rng = np.random.default_rng(4)
    (u0, u1), (v0, v1) = surface.domain
    u, v = _interior(u0, u1, N_SURFACE, rng), _interior(v0, v1, N_SURFACE, rng)
    P, W = surface.control_points, surface.weights
    args = (surface.knots_u, surface.knots_v, surface.degree_u, surface.degree_v)

    def f(points, weights):
        return jnp.sum(NurbsSurface(points, *args, weights).evaluate(u, v) ** 2)

    gP, gW = jax.grad(f, argnums=(0, 1))(P, W)
    h = 1e-6
    for idx in [(0, 0, 0), (2, 3, 1), (5, 4, 2), (3, 1, 0)]:
        dP = np.zeros(P.shape)
        dP[idx] = h
        fd = (f(P + dP, W) - f(P - dP, W)) / (2 * h)
        assert abs(fd - gP[idx]) <= 1e-7 * max(1.0, abs(fd))
    for idx in [(0, 0), (2, 3), (5, 4)]:
        dW = np.zeros(W.shape)
        dW[idx] = h
        fd = (f(P, W + dW) - f(P, W - dW)) / (2 * h)
        assert abs(fd - gW[idx]) <= 1e-7 * max(1.0, abs(fd))


def test_jacfwd_through_curve_weights(curve3):
    u = np.linspace(*curve3.domain, N_CURVE)

    def f(w):
        return NurbsCurve(curve3.control_points, curve3.knots, curve3.degree, w).evaluate(u)

    jac = np.asarray(jax.jacfwd(f)(curve3.weights))  # (N, 3, n)
    h = 1e-6
    for i in range(curve3.weights.shape[0]):
        e = np.zeros(curve3.weights.shape[0])
        e[i] = h
        fd = (np.asarray(f(curve3.weights + e)) - np.asarray(f(curve3.weights - e))) / (2 * h)
        assert np.abs(fd - jac[..., i]).max() <= 1e-7 * max(1.0, np.abs(fd).max())


# ---------------------------------------------------------------------------
# eager == jit == vmap for every public function
# ---------------------------------------------------------------------------


def test_curve_methods_eager_jit_vmap(curve3):
    u = np.linspace(*curve3.domain, N_CURVE)
    eager = curve3.evaluate(u)
    jitted = jax.jit(lambda c, t: c.evaluate(t))(curve3, u)
    mapped = jax.vmap(curve3.evaluate)(jnp.asarray(u))
    np.testing.assert_array_equal(np.asarray(jitted), np.asarray(eager))
    np.testing.assert_allclose(mapped, eager, atol=1e-15)

    d_eager = curve3.derivatives(u, 2)
    d_jit = jax.jit(lambda c, t: c.derivatives(t, 2))(curve3, u)
    d_map = jax.vmap(lambda t: curve3.derivatives(t, 2))(jnp.asarray(u))
    np.testing.assert_allclose(d_jit, d_eager, atol=1e-13)
    np.testing.assert_allclose(d_map, d_eager, atol=1e-13)

    k = float(np.mean(curve3.domain)) + 1e-3
    ins = curve3.insert_knot(k)
    ins_jit = jax.jit(lambda c: c.insert_knot(k))(curve3)
    np.testing.assert_allclose(ins_jit.control_points, ins.control_points, atol=1e-15)
    assert ins_jit.knots == ins.knots
    batch = jnp.stack([curve3.control_points, 2.0 * curve3.control_points])
    ins_map = jax.vmap(
        lambda p: NurbsCurve(p, curve3.knots, curve3.degree, curve3.weights).insert_knot(k)
        .control_points
    )(batch)
    np.testing.assert_allclose(ins_map[1], 2.0 * ins.control_points, atol=1e-13)


def test_surface_methods_eager_jit_vmap(surface):
    rng = np.random.default_rng(5)
    (u0, u1), (v0, v1) = surface.domain
    u, v = _interior(u0, u1, N_SURFACE, rng), _interior(v0, v1, N_SURFACE, rng)
    eager = surface.evaluate(u, v)
    np.testing.assert_array_equal(jax.jit(lambda s, a, b: s.evaluate(a, b))(surface, u, v), eager)
    np.testing.assert_allclose(jax.vmap(surface.evaluate)(u, v), eager, atol=1e-15)
    d = surface.derivatives(u, v, 1)
    np.testing.assert_allclose(jax.jit(lambda s: s.derivatives(u, v, 1))(surface), d, atol=1e-13)
    np.testing.assert_allclose(jax.vmap(lambda a, b: surface.derivatives(a, b, 1))(u, v), d,
                               atol=1e-13)
    n = surface.normal(u, v)
    np.testing.assert_allclose(jax.jit(lambda s: s.normal(u, v))(surface), n, atol=1e-14)
    np.testing.assert_allclose(jax.vmap(surface.normal)(u, v), n, atol=1e-14)

    batch = jnp.stack([surface.control_points, surface.control_points + 1.0])
    args = (surface.knots_u, surface.knots_v, surface.degree_u, surface.degree_v, surface.weights)
    out = jax.vmap(lambda p: NurbsSurface(p, *args).evaluate(u, v))(batch)
    np.testing.assert_allclose(out[1], np.asarray(eager) + 1.0, atol=1e-13)

    ins = surface.insert_knot(v=0.5 * (v0 + v1) + 1e-3)
    ins_jit = jax.jit(lambda s: s.insert_knot(v=0.5 * (v0 + v1) + 1e-3))(surface)
    np.testing.assert_allclose(ins_jit.control_points, ins.control_points, atol=1e-15)


def test_basis_helpers_eager_jit_vmap(curve2):
    u = np.linspace(*curve2.domain, 9)
    kn, p = curve2.knots, curve2.degree
    b = jm.nurbs.basis_functions(u, kn, p)
    np.testing.assert_allclose(jax.jit(lambda t: jm.nurbs.basis_functions(t, kn, p))(u), b)
    np.testing.assert_allclose(jax.vmap(lambda t: jm.nurbs.basis_functions(t, kn, p))(u), b)
    d = jm.nurbs.basis_derivatives(u, kn, p, 2)
    np.testing.assert_allclose(jax.vmap(lambda t: jm.nurbs.basis_derivatives(t, kn, p, 2))(u), d)
    s = jm.nurbs.find_span(u, kn, p)
    np.testing.assert_array_equal(jax.jit(lambda t: jm.nurbs.find_span(t, kn, p))(u), s)
    np.testing.assert_array_equal(jax.vmap(lambda t: jm.nurbs.find_span(t, kn, p))(u), s)
    # the span really holds u: knots[s] <= u < knots[s + 1] (last span closed)
    k = np.asarray(kn)
    assert np.all(k[np.asarray(s)] <= u) and np.all(u <= k[np.asarray(s) + 1])
    # derivative rows of the dense helper: finite differences of the values
    h = 1e-6
    fd = (np.asarray(jm.nurbs.basis_functions(u[1:-1] + h, kn, p))
          - np.asarray(jm.nurbs.basis_functions(u[1:-1] - h, kn, p))) / (2 * h)
    np.testing.assert_allclose(np.asarray(d)[1:-1, 1], fd, atol=1e-6)


def test_changing_control_points_never_retraces(surface):
    traces = []

    @jax.jit
    def f(s, u, v):
        traces.append(1)
        return s.evaluate(u, v)

    u = jnp.linspace(*surface.domain[0], 5)
    v = jnp.linspace(*surface.domain[1], 5)
    f(surface, u, v)
    for k in range(3):
        moved = NurbsSurface(surface.control_points * (1.0 + k), surface.knots_u,
                             surface.knots_v, surface.degree_u, surface.degree_v,
                             surface.weights * (2.0 + k))
        f(moved, u, v)
    assert len(traces) == 1


# ---------------------------------------------------------------------------
# outside the domain: clamped
# ---------------------------------------------------------------------------


def test_parameters_outside_domain_are_clamped(curve3, surface):
    lo, hi = curve3.domain
    np.testing.assert_array_equal(curve3.evaluate(lo - 0.7), curve3.evaluate(lo))
    np.testing.assert_array_equal(curve3.evaluate(hi + 3.0), curve3.evaluate(hi))
    assert np.all(np.asarray(jax.jacfwd(curve3.evaluate)(jnp.asarray(hi + 1.0))) == 0.0)
    (u0, u1), (v0, v1) = surface.domain
    np.testing.assert_array_equal(surface.evaluate(u0 - 1.0, v1 + 1.0), surface.evaluate(u0, v1))


def test_clamped_eager_jit_vmap():
    from nurbs_cases import random_knots

    rng = np.random.default_rng(12)
    curve = NurbsCurve(rng.normal(size=(7, 3)), random_knots(rng, 7, 3, clamped=False), 3,
                       rng.uniform(0.5, 2.0, 7))
    eager = curve.clamped()
    jitted = jax.jit(lambda c: c.clamped())(curve)
    assert jitted.knots == eager.knots
    np.testing.assert_allclose(jitted.control_points, eager.control_points, atol=1e-14)
    batch = jnp.stack([curve.control_points, curve.control_points + 1.0])
    mapped = jax.vmap(lambda p: NurbsCurve(p, curve.knots, 3, curve.weights).clamped()
                      .control_points)(batch)
    np.testing.assert_allclose(mapped[1], np.asarray(eager.control_points) + 1.0, atol=1e-13)
    surf = NurbsSurface(rng.normal(size=(6, 5, 3)), random_knots(rng, 6, 2, clamped=False),
                        random_knots(rng, 5, 3, clamped=False), 2, 3)
    s_eager = surf.clamped()
    s_jit = jax.jit(lambda s: s.clamped())(surf)
    np.testing.assert_allclose(s_jit.control_points, s_eager.control_points, atol=1e-14)
    t = np.linspace(*surf.domain[0], 7)
    w = np.linspace(*surf.domain[1], 7)
    np.testing.assert_allclose(s_eager.evaluate(t, w), surf.evaluate(t, w), atol=1e-13)


def test_parameter_derivative_at_domain_ends_and_knots(curve3, surface):
    """jacfwd/jacrev at the domain ends and at knots equal the analytic (one-sided) derivative."""
    lo, hi = curve3.domain
    knots = [k for k in sorted(set(curve3.knots)) if lo <= k <= hi]
    # every knot (ends included), then span interiors up to the shared sample count
    u = jnp.asarray(knots + list(np.linspace(lo, hi, N_CURVE - len(knots) + 2)[1:-1]))
    analytic = np.asarray(curve3.derivatives(u, 1)[:, 1])
    fwd = np.asarray(jax.vmap(jax.jacfwd(curve3.evaluate))(u))
    rev = np.asarray(jax.vmap(jax.jacrev(curve3.evaluate))(u))
    scale = np.abs(analytic[:len(knots)]).max()  # the scale of the knots alone, as without the fill
    assert np.abs(fwd - analytic).max() <= 1e-12 * scale
    assert np.abs(rev - analytic).max() <= 1e-12 * scale
    (u0, u1), (v0, v1) = surface.domain
    # the four corners and four points on each side of the domain (N_SURFACE in all)
    s = np.linspace(0.2, 0.8, (N_SURFACE - 4) // 4)
    su, sv = u0 + s * (u1 - u0), v0 + s * (v1 - v0)
    a = jnp.asarray(np.concatenate([[u0, u1, u0, u1], su, su, np.full_like(sv, u0), np.full_like(sv, u1)]))
    b = jnp.asarray(np.concatenate([[v0, v0, v1, v1], np.full_like(su, v0), np.full_like(su, v1), sv, sv]))
    d = np.asarray(surface.derivatives(a, b, 1))
    ju = np.asarray(jax.vmap(jax.jacfwd(surface.evaluate, 0))(a, b))
    jv = np.asarray(jax.vmap(jax.jacfwd(surface.evaluate, 1))(a, b))
    # scales of the corners alone, as before the sides were added
    assert np.abs(ju - d[:, 1, 0]).max() <= 1e-12 * np.abs(d[:4, 1, 0]).max()
    assert np.abs(jv - d[:, 0, 1]).max() <= 1e-12 * np.abs(d[:4, 0, 1]).max()


# Last in the file: it clears the compiled surface kernels (the kernel is chosen at trace time),
# which the tests above share.
def test_both_surface_kernels_agree_under_autodiff(surface, monkeypatch):
    """The power-form kernel (large batches) and Cox-de Boor (small ones) agree,
    also in jacfwd with respect to parameters, control points and weights."""
    from jaxmorph.nurbs import _eval

    rng = np.random.default_rng(6)
    (u0, u1), (v0, v1) = surface.domain
    u, v = _interior(u0, u1, 16, rng), _interior(v0, v1, 16, rng)
    args = (surface.knots_u, surface.knots_v, surface.degree_u, surface.degree_v)

    def f(points, weights, a, b):
        return NurbsSurface(points, *args, weights).derivatives(a, b, 2)

    results = []
    for forced in (False, True):
        monkeypatch.setattr(_eval, "POWER_FORM", forced)
        _eval.surface_derivatives.clear_cache()
        value = f(surface.control_points, surface.weights, u, v)
        jacs = jax.jacfwd(lambda p, w, a, b: f(p, w, a, b)[:, :2, :2], argnums=(0, 1, 2, 3))(
            surface.control_points, surface.weights, jnp.asarray(u), jnp.asarray(v))
        results.append((value, jacs))
    _eval.surface_derivatives.clear_cache()
    (v0_, j0), (v1_, j1) = results
    scale = np.abs(np.asarray(v0_)).max()
    np.testing.assert_allclose(v1_, v0_, atol=1e-12 * scale)
    for a, b in zip(j0, j1):
        np.testing.assert_allclose(b, a, atol=1e-11 * max(1.0, np.abs(np.asarray(a)).max()))
