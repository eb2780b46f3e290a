"""Property tests (hypothesis): partition of unity, affine invariance, end interpolation.

Run with JIT disabled: every drawn knot vector would otherwise compile its own
kernel; op-by-op execution checks the same arithmetic.
"""

from __future__ import annotations

import jax
import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jaxmorph import NurbsCurve, NurbsSurface
from jaxmorph.nurbs import basis_functions

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True)


@st.composite
def knot_vectors(draw, max_degree=5):
    degree = draw(st.integers(1, max_degree))
    n = draw(st.integers(degree + 1, degree + 6))
    lo = draw(st.floats(-5, 5))
    width = draw(st.floats(0.1, 10))
    n_inner = n - degree - 1
    # interior knots on a coarse grid so that repeats (multiplicity) happen
    slots = draw(st.lists(st.integers(1, 9), min_size=n_inner, max_size=n_inner))
    slots = sorted(slots)
    # interior multiplicities may not exceed the degree
    assume(all(slots.count(value) <= degree for value in set(slots)))
    inner = [lo + width * s / 10 for s in slots]
    knots = [lo] * (degree + 1) + inner + [lo + width] * (degree + 1)
    return degree, n, knots


@st.composite
def curves(draw, dim=3):
    degree, n, knots = draw(knot_vectors())
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n, dim)) * 3
    weights = rng.uniform(0.2, 5.0, size=n) if draw(st.booleans()) else None
    return NurbsCurve(points, knots, degree, weights), rng


@SETTINGS
@given(knot_vectors(max_degree=9), st.integers(0, 2**31 - 1))
def test_partition_of_unity_and_nonnegativity(kv, seed):
    degree, n, knots = kv
    rng = np.random.default_rng(seed)
    u = np.concatenate([rng.uniform(knots[0], knots[-1], 50), [knots[0], knots[-1]]])
    with jax.disable_jit():
        b = np.asarray(basis_functions(u, knots, degree))
    assert b.shape == (u.size, n)
    np.testing.assert_allclose(b.sum(-1), 1.0, atol=1e-13)
    assert b.min() >= -1e-15
    # at most degree + 1 functions are non-zero at any parameter
    assert (np.abs(b) > 0).sum(-1).max() <= degree + 1


@SETTINGS
@given(curves())
def test_affine_invariance(data):
    curve, rng = data
    A = rng.normal(size=(3, 3))
    t = rng.normal(size=3)
    u = rng.uniform(*curve.domain, size=40)
    moved = NurbsCurve(curve.control_points @ A.T + t, curve.knots, curve.degree, curve.weights)
    with jax.disable_jit():
        lhs = np.asarray(moved.evaluate(u))
        rhs = np.asarray(curve.evaluate(u)) @ A.T + t
    scale = 1.0 + np.abs(rhs).max()
    np.testing.assert_allclose(lhs, rhs, atol=1e-12 * scale, rtol=0)


@SETTINGS
@given(curves(dim=2))
def test_clamped_curves_interpolate_their_end_poles(data):
    curve, _ = data
    lo, hi = curve.domain
    with jax.disable_jit():
        ends = np.asarray(curve.evaluate(np.array([lo, hi])))
    P = np.asarray(curve.control_points)
    scale = 1.0 + np.abs(P).max()
    np.testing.assert_allclose(ends[0], P[0], atol=1e-13 * scale, rtol=0)
    np.testing.assert_allclose(ends[1], P[-1], atol=1e-13 * scale, rtol=0)


@SETTINGS
@given(knot_vectors(max_degree=4), knot_vectors(max_degree=4), st.integers(0, 2**31 - 1))
def test_surface_affine_invariance_and_corner_interpolation(kvu, kvv, seed):
    (p, nu, ku), (q, nv, kv) = kvu, kvv
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(nu, nv, 3))
    W = rng.uniform(0.2, 5.0, size=(nu, nv))
    A, t = rng.normal(size=(3, 3)), rng.normal(size=3)
    s = NurbsSurface(P, ku, kv, p, q, W)
    moved = NurbsSurface(P @ A.T + t, ku, kv, p, q, W)
    u = rng.uniform(ku[0], ku[-1], 30)
    v = rng.uniform(kv[0], kv[-1], 30)
    with jax.disable_jit():
        lhs = np.asarray(moved.evaluate(u, v))
        # the two corners in the same call (op by op, a call costs its op count, not its size)
        on_s = np.asarray(s.evaluate(np.r_[u, ku[0], ku[-1]], np.r_[v, kv[0], kv[-1]]))
    rhs, corners = on_s[:-2] @ A.T + t, on_s[-2:]
    np.testing.assert_allclose(lhs, rhs, atol=1e-12 * (1 + np.abs(rhs).max()), rtol=0)
    np.testing.assert_allclose(corners, [P[0, 0], P[-1, -1]], atol=1e-13 * (1 + np.abs(P).max()))
