"""Issue 21: tolerances from the model, coincident nodes, dense control nets.

* A wing inside a farfield box (a CFD domain model): the grid's size is the
  wing's, not the box's, and the reference model gives the grid back to
  1e-12 of the wing's size (nodes a mesher's 3e-10 off the CAD, nodes on
  edges and corners included), also through `morph_brep` at b = 0.
* A structured multi-block grid whose block-interface nodes are stored once
  per block (duplicated inside faces and across the trailing edges):
  coincident nodes are found, share one (face, u, v) choice, move
  identically after a morph (also on a re-trimmed, adapted face: no
  singular factorization), and the update differentiates (against central
  differences).
* The default tolerance: nodes 2e-7 of the diagonal off a wing with OCC's
  1e-7 tolerance are accepted with one warning; a node 1e-4 off raises a
  `ProjectionError` naming the node, its residual and the ``tolerance``
  argument.  On a wing with 510 control points along the span and a grid of
  5e4 nodes (slow), and on a 60-section wing (default run).
"""

from __future__ import annotations

import re
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import wing_cases

import jaxmorph as jm
from jaxmorph.grid import ProjectionError, ProjectionWarning, project_surface_grid
from jaxmorph.nurbs import surface_derivatives_numpy


def _cap_nodes(brep, skin: int, v: float, count: int = 12) -> np.ndarray:
    """Points on a planar cap: between the skin's upper and lower points at the same u fraction."""
    s = brep.faces[skin].surface
    (u0, u1), _ = s.domain
    t = np.linspace(0.05, 0.45, count)
    from jaxmorph.grid._rows import surface_points_numpy

    up = surface_points_numpy(s, u0 + t * (u1 - u0), np.full(count, v))
    lo = surface_points_numpy(s, u1 - t * (u1 - u0), np.full(count, v))
    w = np.linspace(0.2, 0.8, 5)
    return (up[:, None] * w[None, :, None] + lo[:, None] * (1 - w[None, :, None])).reshape(-1, 3)


def _normals(surface, u, v) -> np.ndarray:
    d = surface_derivatives_numpy(surface, u, v, 1)
    n = np.cross(d[:, 1, 0], d[:, 0, 1])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# -- a wing inside a farfield box ------------------------------------------------------------


@pytest.fixture(scope="module")
def domain():
    brep, wing = wing_cases.domain_model()
    sizes = [brep.faces[f].surface.control_points.shape[0] * brep.faces[f].surface.control_points.shape[1]
             for f in wing]
    skin = wing[int(np.argmax(sizes))]
    untrimmed = [f for f in wing if not brep.faces[f].is_trimmed]
    nodes = wing_cases.wing_faces(brep, untrimmed, per_face=40)
    s = brep.faces[skin].surface
    caps = np.concatenate([_cap_nodes(brep, skin, s.domain[1][0]), _cap_nodes(brep, skin, s.domain[1][1])])
    nodes = np.concatenate([nodes, caps])
    # a mesher's rounding: nodes 3e-10 of the wing's size off the CAD, in random directions
    rng = np.random.default_rng(0)
    wing_size = float(np.linalg.norm(np.ptp(nodes, axis=0)))
    nodes = nodes + 3e-10 * wing_size * rng.normal(size=nodes.shape) / np.sqrt(3)
    return brep, wing, nodes


def test_domain_model_returns_the_grid_at_b0(domain):
    brep, wing, nodes = domain
    grid = project_surface_grid(brep, nodes)
    assert set(np.unique(grid.face)) <= set(wing)
    box = float(brep.diagonal)
    assert grid.size < 0.02 * box  # the wing's size, not the farfield's
    assert grid.joint.sum() > 100  # nodes on the wing's edges (skin, strip, caps)
    x = np.asarray(grid.update(brep))
    err = np.linalg.norm(x - nodes, axis=1).max() / grid.size
    print(f"\nwing in a box of {box / grid.size:.0f} wing sizes: b = 0 error {err:.1e} of the wing's size "
          f"({int(grid.joint.sum())} joint nodes)")
    assert err <= 1e-12
    # through the morph at b = 0 (the pipeline's path)
    morph = jm.MultiStepMorph([jm.MorphStep(np.array([[0.0, 0.0, 0.0], [1.0, 3.0, 0.1], [0.5, 1.5, 0.0]]),
                                            "wendland_c2", 4.0)])
    at_zero = jax.jit(lambda d: grid.update(jm.morph_brep(brep, morph, [d], deformable=wing)))
    x0 = np.asarray(at_zero(jnp.zeros((3, 3))))
    assert np.linalg.norm(x0 - nodes, axis=1).max() <= 1e-12 * grid.size
    # and through a Parameterization (the path of issue 21's report), the grid passed as nodes
    step = jm.MorphStep(np.array([[0.0, 0.0, 0.0], [1.0, 3.0, 0.1], [0.5, 1.5, 0.0]]), "wendland_c2", 4.0)
    param = jm.Parameterization(brep, jm.DesignSpace([step], [jm.Dof(0, 1, "z", 0.05)]), deformable=wing,
                                surface_grid=nodes)
    x0 = np.asarray(param.surface_nodes(np.zeros(1)))
    assert np.linalg.norm(x0 - nodes, axis=1).max() <= 1e-12 * grid.size


# -- coincident nodes ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_wing():
    brep, skin, strip = wing_cases.dense_wing(60)
    nodes, starts = wing_cases.multiblock_grid(brep, skin, strip, chord_nodes=41, span_nodes=31)
    s = brep.faces[skin].surface
    nodes = np.concatenate([nodes, _cap_nodes(brep, skin, s.domain[1][0], 6)])
    return brep, skin, strip, nodes


@pytest.fixture(scope="module")
def small_grid(small_wing):
    brep, _, _, nodes = small_wing
    return project_surface_grid(brep, nodes)


def _morph(brep):
    handles = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.6, 3.0, 0.1], [1.1, 3.0, 0.1], [0.5, 1.5, 0.0]])
    return jm.MultiStepMorph([jm.MorphStep(handles, "wendland_c2", 4.0)]), handles.shape[0]


def test_coincident_nodes_share_their_pairs(small_wing, small_grid):
    brep, skin, strip, nodes = small_wing
    grid = small_grid
    rep = grid.coincident
    dup = np.flatnonzero(rep != np.arange(grid.n_nodes))
    assert dup.size > 100 and grid.coincident_groups > 50
    assert f"{grid.coincident_groups} coincident groups" in repr(grid)
    assert np.linalg.norm(nodes[dup] - nodes[rep[dup]], axis=1).max() <= 1e-14 * grid.size
    for i in dup[:: max(1, dup.size // 40)]:
        assert grid.pairs(int(i)) == grid.pairs(int(rep[i]))
    # duplicates across faces: interface nodes on the trailing edges (skin and strip)
    assert np.any(grid.n_faces[dup] >= 2)


def test_coincident_nodes_move_identically_and_differentiate(small_wing, small_grid):
    brep, skin, strip, nodes = small_wing
    grid = small_grid
    morph, k = _morph(brep)
    rng = np.random.default_rng(1)
    d = jnp.asarray(0.05 * rng.normal(size=(k, 3)))
    fn = jax.jit(lambda d: grid.update(jm.morph_brep(brep, morph, [d])))
    x = np.asarray(fn(d))
    rep = grid.coincident
    moved = x - nodes
    assert np.abs(moved - moved[rep]).max() <= 1e-14 * grid.size  # the same displacement
    assert np.linalg.norm(moved, axis=1).max() > 1e-3  # it moved
    # jacfwd against central differences, a few directions
    J = np.asarray(jax.jacfwd(fn)(d))  # (N, 3, k, 3)
    assert np.abs(J - J[rep]).max() <= 1e-14
    h = 1e-6
    for a, c in ((0, 2), (2, 1), (4, 0)):
        e = jnp.zeros((k, 3)).at[a, c].set(h)
        fd = (np.asarray(fn(d + e)) - np.asarray(fn(d - e))) / (2 * h)
        assert np.abs(fd - J[:, :, a, c]).max() <= 1e-7 * max(1.0, np.abs(fd).max())


def test_coincident_nodes_on_an_adapted_face(small_wing, small_grid):
    """Adapting a trimmed face with duplicated boundary nodes factorizes without a singular matrix."""
    brep, skin, strip, nodes = small_wing
    grid = small_grid
    trimmed = [f for f in range(len(brep.faces)) if brep.faces[f].loops and np.any(grid.face == f)]
    assert trimmed
    x = np.asarray(grid.update(brep, adapt=tuple(trimmed)))
    assert np.linalg.norm(x - nodes, axis=1).max() <= 1e-12 * grid.size
    moved = x - nodes
    assert np.abs(moved - moved[grid.coincident]).max() <= 1e-14 * grid.size


# -- the default tolerance ----------------------------------------------------------------


def _moved(brep, grid, nodes, picks, distance):
    """Nodes ``picks`` moved ``distance`` along their face's normal."""
    out = nodes.copy()
    for f in np.unique(grid.face[picks]):
        sel = picks[grid.face[picks] == f]
        out[sel] += distance * _normals(brep.faces[f].surface, grid.u[sel], grid.v[sel])
    return out


def _check_tolerance_behaviour(brep, grid, nodes):
    single = np.flatnonzero((grid.n_faces == 1) & (grid.coincident == np.arange(grid.n_nodes)))
    assert np.all(grid.limit == pytest.approx(max(1e-9, 1e-7 / grid.size)))
    picks = single[np.linspace(0, single.size - 1, 5).round().astype(int)]
    off = _moved(brep, grid, nodes, picks, 2e-7 * grid.size)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        moved = project_surface_grid(brep, off)
    ours = [w for w in caught if issubclass(w.category, ProjectionWarning)]
    assert len(ours) == 1, [str(w.message) for w in caught]
    msg = str(ours[0].message)
    print(f"\nwarning: {msg}")
    assert "5 of" in msg and "largest residual 2e-07" in msg and "tolerance=" in msg
    assert set(moved.warned_nodes()) == set(picks)
    assert np.asarray(moved.update(brep)) == pytest.approx(off, abs=1e-12 * grid.size)
    far = _moved(brep, grid, nodes, picks[2:3], 1e-4 * grid.size)
    with pytest.raises(ProjectionError) as info:
        project_surface_grid(brep, far)
    msg = str(info.value)
    print(f"error: {msg}")
    node = int(picks[2])
    assert re.search(rf"\b{node} \(residual 0?\.?0*1e-04", msg) or f"{node} (residual 0.0001" in msg
    assert "tolerance=" in msg
    assert list(info.value.nodes) == [node]
    needed = float(re.search(r"tolerance=([0-9.e+-]+) would accept them with a warning", msg).group(1))
    with pytest.warns(ProjectionWarning):
        project_surface_grid(brep, far, tolerance=needed)


def test_default_tolerance_warning_and_error(small_wing, small_grid):
    brep, _, _, nodes = small_wing
    _check_tolerance_behaviour(brep, small_grid, nodes)


@pytest.mark.slow
def test_dense_wing_5e4_nodes():
    """510 control points along the span, a 5e4-node 4+2-block grid (issue 21's production sizes)."""
    brep, skin, strip = wing_cases.dense_wing(510)
    assert brep.faces[skin].surface.control_points.shape[1] == 510
    nodes, _ = wing_cases.multiblock_grid(brep, skin, strip)
    assert nodes.shape[0] >= 50_000
    grid = project_surface_grid(brep, nodes)
    assert grid.coincident_groups > 500
    assert grid.residual.max() <= 1e-12
    assert np.linalg.norm(np.asarray(grid.update(brep)) - nodes, axis=1).max() <= 1e-12 * grid.size
    _check_tolerance_behaviour(brep, grid, nodes)
