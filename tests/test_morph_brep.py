"""morph_brep: deformable faces and their edges move, fixed faces and p-curves do not."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import models
import numpy as np
import pytest

import jaxmorph as jm
from jaxmorph.cli._demo import bundled_model
from jaxmorph.io import read_step


@pytest.fixture(scope="module")
def wing():
    return read_step(bundled_model())


@pytest.fixture(scope="module")
def morph(wing):
    return models.three_handle_morph(wing)


def _largest_face(brep):
    return max(range(len(brep.faces)), key=lambda i: brep.faces[i].surface.control_points.size)


def test_all_faces_move_with_the_same_map(wing, morph):
    d = [np.array([[0, 0, 0.1], [0.0, 0.05, 0], [0, 0, 0.02]])]
    moved = jm.morph_brep(wing, morph, d)
    # the map is pointwise: one call on every face and edge control point and vertex
    # (a call per array compiled a morph per shape)
    blocks = ([np.asarray(f.surface.control_points).reshape(-1, 3) for f in wing.faces]
              + [np.asarray(e.curve.control_points) for e in wing.edges] + [np.asarray(wing.vertices)])
    mapped = np.asarray(morph(np.concatenate(blocks), d).points)
    mapped = np.split(mapped, np.cumsum([len(b) for b in blocks])[:-1])
    n_faces, n_edges = len(wing.faces), len(wing.edges)
    for f0, f1, expected in zip(wing.faces, moved.faces, mapped[:n_faces]):
        np.testing.assert_allclose(f1.surface.control_points.reshape(-1, 3), expected, atol=1e-14)
        assert f1.surface.knots_u == f0.surface.knots_u and f1.surface.knots_v == f0.surface.knots_v
        if f0.surface.weights is not None:
            np.testing.assert_array_equal(f1.surface.weights, f0.surface.weights)
        for l0, l1 in zip(f0.loops, f1.loops):
            for c0, c1 in zip(l0.coedges, l1.coedges):  # p-curves are unchanged
                np.testing.assert_array_equal(c1.pcurve.control_points, c0.pcurve.control_points)
    for e1, expected in zip(moved.edges, mapped[n_faces:n_faces + n_edges]):
        np.testing.assert_allclose(e1.curve.control_points, expected, atol=1e-14)
    np.testing.assert_allclose(moved.vertices, mapped[-1], atol=1e-14)
    # faces whose control points coincide along their shared edge stay watertight
    assert moved.counts == wing.counts


def test_fixed_faces_are_untouched(wing, morph):
    d = [np.array([[0, 0, 0.1], [0.0, 0.05, 0], [0, 0, 0.02]])]
    main = _largest_face(wing)
    moved = jm.morph_brep(wing, morph, d, deformable=[main])
    for i, (f0, f1) in enumerate(zip(wing.faces, moved.faces)):
        same = np.array_equal(np.asarray(f0.surface.control_points),
                              np.asarray(f1.surface.control_points))
        assert same == (i != main)
    used = {co.edge for loop in wing.faces[main].loops for co in loop.coedges}
    for i, (e0, e1) in enumerate(zip(wing.edges, moved.edges)):
        same = np.array_equal(np.asarray(e0.curve.control_points), np.asarray(e1.curve.control_points))
        assert same == (i not in used)
    # a predicate selects the same face
    by_predicate = jm.morph_brep(wing, morph, d, deformable=lambda i, f: i == main)
    np.testing.assert_array_equal(by_predicate.faces[main].surface.control_points,
                                  moved.faces[main].surface.control_points)


def test_zero_design_is_the_reference_bit_for_bit(wing, morph):
    space = jm.DesignSpace(morph, [jm.Dof(0, 0, "z"), jm.Dof(0, [1, 2], "y")])
    moved = jm.morph_brep(wing, morph, space.displacements(jnp.zeros(2)))
    for a, b in zip(jax.tree_util.tree_leaves(wing), jax.tree_util.tree_leaves(moved)):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_jacobian_of_control_points_matches_finite_differences(wing, morph):
    space = jm.DesignSpace(morph, [jm.Dof(0, 0, "z", 0.1), jm.Dof(0, [1, 2], "y", 0.1),
                                   jm.Dof(0, 2, "x", 0.1)])
    main = _largest_face(wing)

    def points(b):
        return jm.morph_brep(wing, morph, space.displacements(b)).faces[main].surface.control_points

    b0 = jnp.array([0.3, -0.2, 0.5])
    # compiled: eagerly the jacobian and each finite difference ran the morph op by op
    jac = np.asarray(jax.jit(jax.jacfwd(points))(b0))
    fj = jax.jit(points)
    np.testing.assert_allclose(np.asarray(fj(b0)), np.asarray(points(b0)), rtol=0, atol=1e-14)
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (np.asarray(fj(b0 + e)) - np.asarray(fj(b0 - e))) / (2 * h)
        np.testing.assert_allclose(jac[..., k], fd, atol=1e-8)


def test_face_selection_errors(wing, morph):
    d = [np.zeros((3, 3))]
    with pytest.raises(ValueError, match="face 99 out of range"):
        jm.morph_brep(wing, morph, d, deformable=[99])
    with pytest.raises(ValueError, match="no face named 'nose'"):
        jm.morph_brep(wing, morph, d, deformable=["nose"])
    two_d = jm.MultiStepMorph([jm.MorphStep(np.zeros((1, 2)))])
    with pytest.raises(ValueError, match="needs 3-D handles"):
        jm.morph_brep(wing, two_d, [np.zeros((1, 2))])
