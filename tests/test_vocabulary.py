"""One vocabulary (issue 23, finding 5): writers take (obj, path) and are atomic, diagonals are
properties, iteration limits are max_steps; the old spellings keep working with a DeprecationWarning."""

from __future__ import annotations

import numpy as np
import pytest

import jaxmorph as jm
from jaxmorph.cli import bundled_model
from jaxmorph.io import read_surface_grid, surface_points, write_sensitivity, write_surface_grid


@pytest.fixture(scope="module")
def brep():
    return jm.read_step(bundled_model())


def test_brep_diagonal_is_a_property_and_the_call_still_works(brep):
    lo, hi = (np.asarray(a) for a in brep.bounding_box())
    assert brep.diagonal == pytest.approx(np.linalg.norm(hi - lo), rel=1e-15)
    assert isinstance(brep.diagonal, float)
    with pytest.warns(DeprecationWarning, match="brep.diagonal, not brep.diagonal()"):
        old = brep.diagonal()
    assert old == brep.diagonal and type(old) is float


def _triangle_grid():
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]])
    return pts, {"triangle": np.array([[0, 1, 2], [1, 3, 2]])}


def test_write_surface_grid_takes_grid_then_path(tmp_path):
    pts, cells = _triangle_grid()
    new = write_surface_grid((pts, cells), tmp_path / "new.vtu", point_data={"r": np.arange(4.0)})
    back = read_surface_grid(new)
    np.testing.assert_array_equal(back.points, pts)
    again = write_surface_grid(back, tmp_path / "again.vtu")  # a SurfaceGrid as it is
    np.testing.assert_array_equal(read_surface_grid(again).points, pts)
    with pytest.warns(DeprecationWarning, match=r"write_surface_grid\(path, \.\.\.\) is deprecated"):
        old = write_surface_grid(tmp_path / "old.vtu", pts, cells, {"r": np.arange(4.0)})
    assert old.read_bytes() == new.read_bytes()
    with pytest.raises(TypeError, match="grid must be a SurfaceGrid"):
        write_surface_grid(pts, tmp_path / "x.vtu")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.vtu", "new.vtu", "old.vtu"]


def test_a_failed_write_leaves_nothing(tmp_path):
    pts, cells = _triangle_grid()
    with pytest.raises(Exception):  # noqa: B017 - meshio's own error for a node index out of range
        write_surface_grid((pts, {"triangle": np.array([[0, 1, 7]])}), tmp_path / "bad.vtu",
                           point_data={"r": np.arange(3.0)})
    with pytest.raises(ValueError, match="dFdx must have the shape of points"):
        write_sensitivity((pts, np.zeros((3, 3))), tmp_path / "bad.npz")
    assert list(tmp_path.iterdir()) == []


def test_write_sensitivity_takes_pair_then_path(tmp_path):
    pts = np.random.default_rng(0).normal(size=(5, 3))
    g = np.random.default_rng(1).normal(size=(5, 3))
    new = write_sensitivity((pts, g), tmp_path / "new.npz", indices=np.arange(5))
    with pytest.warns(DeprecationWarning, match=r"write_sensitivity\(path, \.\.\.\) is deprecated"):
        old = write_sensitivity(tmp_path / "old.npz", pts, g, indices=np.arange(5))
    with np.load(new) as a, np.load(old) as b:
        for key in ("points", "dFdx", "indices"):
            np.testing.assert_array_equal(a[key], b[key])


def test_project_surface_grid_max_steps_and_its_old_name(brep):
    face = brep.faces[0].surface
    (u0, u1), (v0, v1) = face.domain
    u, v = np.meshgrid(np.linspace(u0, u1, 5)[1:-1], np.linspace(v0, v1, 5)[1:-1])
    nodes = surface_points(face, u.ravel(), v.ravel())
    grid = jm.project_surface_grid(brep, nodes, max_steps=30)
    with pytest.warns(DeprecationWarning, match="max_iterations is now called max_steps"):
        old = jm.project_surface_grid(brep, nodes, max_iterations=30)
    np.testing.assert_array_equal(old.pair_u, grid.pair_u)
    np.testing.assert_array_equal(old.pair_face, grid.pair_face)


def test_volume_names_sigma_and_on_error():
    """`VolumeDeformer(sigma=)` (was ``support_radius=``) and `quality(on_error=)` (was
    ``raise_on_inverted=``): the same results, the old names warn."""
    from jaxmorph.volume import VolumeDeformer, quality

    g = np.linspace(0.0, 1.0, 5)
    nodes = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    wall = np.flatnonzero(nodes[:, 1] == 0.0)
    new = VolumeDeformer(nodes, wall, sigma=0.7)
    with pytest.warns(DeprecationWarning, match="support_radius"):
        old = VolumeDeformer(nodes, wall, support_radius=0.7)
    assert float(new.sigma) == float(old.sigma) == 0.7
    with pytest.raises(ValueError, match="not both"), pytest.warns(DeprecationWarning):
        VolumeDeformer(nodes, wall, sigma=0.7, support_radius=0.7)
    quads = np.array([[i * 5 + j, (i + 1) * 5 + j, (i + 1) * 5 + j + 1, i * 5 + j + 1]
                      for i in range(4) for j in range(4)])
    flipped = nodes.copy()
    flipped[12] = [0.9, 0.9]  # folds the cells around the centre node
    cells = {"quad": quads}
    assert quality(flipped, cells).n_inverted > 0  # default: counted, nothing raised
    with pytest.raises(ValueError, match="inverted cell"):
        quality(flipped, cells, on_error="raise")
    with pytest.warns(UserWarning, match="inverted cell"):
        quality(flipped, cells, on_error="warn")
    with pytest.raises(ValueError, match="inverted cell"), pytest.warns(DeprecationWarning):
        quality(flipped, cells, raise_on_inverted=True)
    with pytest.raises(ValueError, match="on_error must be"):
        quality(flipped, cells, on_error="ignore")
