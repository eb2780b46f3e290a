"""Bad input gets a clear ValueError naming the argument."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmorph  # noqa: F401  (enables float64)
from jaxmorph import NurbsCurve, NurbsSurface

KNOTS = (0.0, 0.0, 0.0, 0.5, 1.0, 1.0, 1.0)  # 4 poles, degree 2


def test_float64_is_enabled_on_import():
    assert jax.config.jax_enable_x64
    assert jnp.ones(3).dtype == jnp.float64
    c = NurbsCurve(np.zeros((4, 3), dtype=np.float32), KNOTS, 2)
    assert c.control_points.dtype == jnp.float64
    assert c.evaluate(np.float32(0.3)).dtype == jnp.float64


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(control_points=np.zeros((4,))), r"control_points must have shape \(n, 2\) or \(n, 3\)"),
        (dict(control_points=np.zeros((4, 4))), r"control_points must have shape"),
        (dict(knots=KNOTS[:-1]), r"knots must have n \+ degree \+ 1 = 4 \+ 2 \+ 1 = 7 entries, got 6"),
        (dict(knots=(0, 0, 0, 0.7, 0.5, 1, 1)), r"knots must be non-decreasing; entry 4"),
        (dict(knots=(0, 0, 0, np.nan, 1, 1, 1)), r"knots contains non-finite values"),
        (dict(knots=(0, 0, 0, 0, 0, 0, 0)), r"knots gives an empty domain"),
        (dict(degree=0), r"degree for knots must be >= 1"),
        (dict(degree=2.0), r"degree for knots must be an int"),
        (dict(degree=4), r"degree 4 needs at least 5 control points, got 4"),
        (dict(weights=np.ones(3)), r"weights must have shape \(4,\), got \(3,\)"),
        (dict(weights=np.array([1.0, -1.0, 1.0, 1.0])), r"weights must be positive and finite; entry \(1,\)"),
    ],
)
def test_curve_rejects_bad_input(kwargs, match):
    args = dict(control_points=np.zeros((4, 3)), knots=KNOTS, degree=2, weights=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        NurbsCurve(**args)


def test_interior_multiplicity_above_degree_is_rejected():
    with pytest.raises(ValueError, match="knot 0.5 has multiplicity 3, more than 2 allowed"):
        NurbsCurve(np.zeros((6, 2)), (0, 0, 0, 0.5, 0.5, 0.5, 1, 1, 1), 2)


def test_surface_rejects_bad_input():
    P = np.zeros((4, 5, 3))
    ku = KNOTS
    kv = (0.0, 0.0, 0.2, 0.4, 0.6, 1.0, 1.0)  # 5 poles, degree 1
    NurbsSurface(P, ku, kv, 2, 1)  # valid
    with pytest.raises(ValueError, match=r"control_points must have shape \(nu, nv, 3\)"):
        NurbsSurface(np.zeros((4, 5, 2)), ku, kv, 2, 1)
    with pytest.raises(ValueError, match=r"knots_v must have n \+ degree \+ 1"):
        NurbsSurface(P, ku, kv[:-1], 2, 1)
    with pytest.raises(ValueError, match=r"knots_u must have"):
        NurbsSurface(P, ku + (1.0,), kv, 2, 1)
    with pytest.raises(ValueError, match=r"weights must have shape \(4, 5\)"):
        NurbsSurface(P, ku, kv, 2, 1, np.ones((5, 4)))
    s = NurbsSurface(P, ku, kv, 2, 1)
    with pytest.raises(ValueError, match="order must be a non-negative int"):
        s.derivatives(0.5, 0.5, -1)


def test_weights_check_is_skipped_for_tracers_but_shape_is_not():
    # constructing inside jit works (no concrete values to check) ...
    out = jax.jit(lambda w: NurbsCurve(np.eye(4, 3), KNOTS, 2, w).evaluate(0.5))(jnp.ones(4))
    assert out.shape == (3,)
    # ... and shapes are still checked at trace time
    with pytest.raises(ValueError, match="weights must have shape"):
        jax.jit(lambda w: NurbsCurve(np.eye(4, 3), KNOTS, 2, w).evaluate(0.5))(jnp.ones(5))
