"""Volume-grid deformation (jaxmorph.volume): exactness, references (scipy, dense numpy,
finite differences), decay, symmetry, sharding, cell quality, and the RAE 2822 mesh."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator as ScipyRBF
from scipy.spatial import ConvexHull

import jaxmorph  # noqa: F401
from jaxmorph.volume import (
    VolumeDeformer,
    cell_measures,
    corner_jacobians,
    deform_mesh,
    quality,
)

DATA = Path(__file__).parent / "data"


# --------------------------------------------------------------------------- cases


def ogrid_2d(n_theta=48, n_r=16, axes=(1.0, 0.25), far=8.0, first=0.01):
    """Structured 2-D O-grid of quads around an ellipse: nodes, quads, wall, far-field indices."""
    theta = np.linspace(0.0, 2 * np.pi, n_theta, endpoint=False)
    q = 1.25
    r = 1.0 + first * np.concatenate([[0.0], np.cumsum(q ** np.arange(n_r - 1))])
    r = 1.0 + (r - 1.0) * (far - 1.0) / (r[-1] - 1.0)
    wall = np.column_stack([axes[0] * np.cos(theta), axes[1] * np.sin(theta)])
    circle = np.column_stack([np.cos(theta), np.sin(theta)]) * axes[0]
    w = ((r - 1.0) / (far - 1.0))[:, None, None]
    nodes = ((wall[None] * (1 - w) + circle[None] * w) * r[:, None, None]).reshape(-1, 2)
    i = np.arange(n_theta)
    j = (i + 1) % n_theta
    quads = np.concatenate([np.column_stack([l * n_theta + i, (l + 1) * n_theta + i, (l + 1) * n_theta + j,
                                             l * n_theta + j]) for l in range(n_r - 1)])  # counter-clockwise
    return nodes, quads, np.arange(n_theta), np.arange((n_r - 1) * n_theta, n_r * n_theta)


def bump_2d(wall, amplitude=0.03):
    """A smooth wall morph: a bump on the upper side and a camber-like shift."""
    x = wall[:, 0]
    dy = amplitude * np.exp(-((x - 0.2) / 0.3) ** 2) * (wall[:, 1] > 0) + 0.5 * amplitude * (1 - x**2)
    return np.column_stack([0.2 * amplitude * np.sin(np.pi * x), dy])


@pytest.fixture(scope="module")
def case2d():
    nodes, quads, wall, far = ogrid_2d()
    d = bump_2d(nodes[wall])
    deformer = VolumeDeformer(nodes, wall, far, reference_displacements=d, tolerance=1e-3)
    return nodes, quads, wall, far, d, deformer


# --------------------------------------------------------------------------- deformation


def test_wall_exact_far_field_unchanged_and_reduced(case2d):
    nodes, quads, wall, far, d, deformer = case2d
    x = np.asarray(deformer(d))
    assert np.abs(x[wall] - (nodes[wall] + d)).max() <= 1e-12
    assert np.array_equal(x[far], nodes[far])
    # greedy reduced the sources, and the correction step did real work
    assert deformer.n_sources < wall.size
    n, error = deformer.history[-1]
    assert n == deformer.n_sources and error <= 1e-3 * np.linalg.norm(d, axis=1).max()
    assert float(deformer.wall_error(d)) > 1e-8
    report = quality(x, {"quad": quads}, reference=nodes)
    assert report.n_inverted == 0 and 0.5 < report.min_ratio < 1.0


def test_zero_displacement_is_identity_and_map_is_linear(case2d):
    nodes, _, wall, _, d, deformer = case2d
    assert np.array_equal(np.asarray(deformer(np.zeros_like(d))), nodes)
    rng = np.random.default_rng(1)
    d2 = 0.01 * rng.normal(size=d.shape)
    u1, u2 = np.asarray(deformer.displacements(d)), np.asarray(deformer.displacements(d2))
    u12 = np.asarray(deformer.displacements(2.0 * d - 3.0 * d2))
    np.testing.assert_allclose(u12, 2.0 * u1 - 3.0 * u2, atol=1e-13)


def test_jit_and_vmap(case2d):
    nodes, _, wall, _, d, deformer = case2d
    eager = np.asarray(deformer(d))
    jitted = eqx.filter_jit(lambda f, w: f(w))(deformer, d)
    np.testing.assert_array_equal(np.asarray(jitted), eager)
    batch = np.stack([d, 0.5 * d, -d])
    out = jax.vmap(deformer)(batch)
    np.testing.assert_allclose(np.asarray(out[1]) - nodes, 0.5 * (eager - nodes), atol=1e-14)
    np.testing.assert_allclose(np.asarray(out[0]), eager, atol=1e-14)


def test_vjp_is_the_mesh_adjoint_finite_differences(case2d):
    nodes, _, wall, _, d, deformer = case2d
    rng = np.random.default_rng(2)
    cotangent = rng.normal(size=nodes.shape)  # dF/d(volume nodes) from an "adjoint solver"
    x, pullback = jax.vjp(deformer, d)
    (grad_wall,) = pullback(cotangent)  # dF/d(wall nodes)
    for _ in range(3):
        v = rng.normal(size=d.shape)
        h = 1e-3
        fd = (np.sum(cotangent * np.asarray(deformer(d + h * v)))
              - np.sum(cotangent * np.asarray(deformer(d - h * v)))) / (2 * h)
        assert abs(np.sum(np.asarray(grad_wall) * v) - fd) <= 1e-8 * max(1.0, abs(fd))
    # forward mode agrees with reverse mode
    v = rng.normal(size=d.shape)
    _, tangent = jax.jvp(deformer, (d,), (v,))
    assert abs(np.sum(cotangent * np.asarray(tangent)) - np.sum(np.asarray(grad_wall) * v)) <= 1e-9


@pytest.mark.parametrize("kernel,sigma", [("inverse_multiquadric", 0.7), ("gaussian", 0.6)])
def test_all_sources_equals_scipy_interpolation(kernel, sigma):
    """No fixed nodes, no decay, every wall node a source: the map is the plain RBF interpolant."""
    nodes, _, wall, _ = ogrid_2d(n_theta=24, n_r=6, far=3.0)
    d = bump_2d(nodes[wall])
    deformer = VolumeDeformer(nodes, wall, kernel=kernel, sigma=sigma, max_sources=wall.size)
    assert deformer.n_sources == wall.size
    ref = ScipyRBF(nodes[wall], d, kernel=kernel, epsilon=1.0 / sigma, degree=-1)(nodes)
    np.testing.assert_allclose(np.asarray(deformer.displacements(d)), ref, atol=1e-10)


def test_reduced_interpolant_matches_scipy_on_its_sources(case2d):
    nodes, _, wall, _, d, _ = case2d
    deformer = VolumeDeformer(nodes, wall, reference_displacements=d, kernel="inverse_multiquadric",
                              sigma=0.8, tolerance=1e-3)
    src = np.asarray(deformer.source_indices)
    points = np.random.default_rng(3).uniform(-2, 2, (300, 2))
    ref = ScipyRBF(nodes[wall][src], d[src], kernel="inverse_multiquadric", epsilon=1 / 0.8, degree=-1)
    ref = ref(points)
    np.testing.assert_allclose(np.asarray(deformer.interpolant(d, points)), ref, atol=1e-10)


def _wendland_c2(r, sigma):
    q = r / sigma
    return np.where(q < 1, (1 - q) ** 4 * (1 + 4 * q), 0.0)


def test_wendland_interpolant_matches_dense_numpy(case2d):
    nodes, _, wall, _, d, deformer = case2d
    src = np.asarray(deformer.source_indices)
    c = nodes[wall][src]
    sigma = float(deformer.sigma)
    weights = np.linalg.solve(_wendland_c2(np.linalg.norm(c[:, None] - c[None], axis=-1), sigma), d[src])
    points = nodes[::7]
    ref = _wendland_c2(np.linalg.norm(points[:, None] - c[None], axis=-1), sigma) @ weights
    np.testing.assert_allclose(np.asarray(deformer.interpolant(d, points)), ref, atol=1e-11)


def test_decay_distance_holds_nodes_beyond_it():
    nodes, _, wall, _ = ogrid_2d(n_theta=32, n_r=10)
    d = bump_2d(nodes[wall])
    deformer = VolumeDeformer(nodes, wall, reference_displacements=d, kernel="inverse_multiquadric",
                              decay_distance=1.5)
    x = np.asarray(deformer(d))
    src = nodes[wall][np.asarray(deformer.source_indices)]
    d_src = np.linalg.norm(nodes[:, None] - src[None], axis=-1).min(axis=1)
    far = d_src >= 1.5
    assert far.any() and np.array_equal(x[far], nodes[far])
    assert np.abs(x[wall] - nodes[wall] - d).max() <= 1e-12
    moved = np.linalg.norm(x - nodes, axis=1)
    assert moved[(d_src < 0.5) & (d_src > 0.2)].min() > 0


def test_symmetry_plane_keeps_nodes_on_it_and_matches_mirrored_problem():
    """Half model with the plane y = 0: the image-source interpolant equals the full mirrored one."""
    rng = np.random.default_rng(4)
    u, v = np.meshgrid(np.linspace(0, np.pi, 9), np.linspace(0.6, np.pi - 0.6, 6), indexing="ij")
    wall = np.column_stack([np.cos(v).ravel(), 0.4 * (np.sin(v) * np.sin(u)).ravel(),
                            0.3 * (np.sin(v) * np.cos(u)).ravel()])
    wall[:, 1] = np.where(np.abs(wall[:, 1]) < 1e-12, 0.0, wall[:, 1])
    wall = np.unique(np.round(wall, 12), axis=0)
    volume = rng.uniform([-2, 0, -2], [2, 2, 2], (400, 3))
    volume = volume[np.linalg.norm(volume / [1, 0.4, 0.3], axis=1) > 1.3]
    plane = volume[:30].copy()
    plane[:, 1] = 0.0
    nodes = np.concatenate([wall, volume, plane])
    iw = np.arange(len(wall))
    x, y, z = wall.T
    d = np.column_stack([0.02 * x, 0.05 * y * (1 + x), 0.03 * np.exp(-x**2)])  # d_y = 0 on y = 0
    deformer = VolumeDeformer(nodes, iw, kernel="inverse_multiquadric", sigma=0.3,
                              symmetry_planes=[(1, 0.0)], max_sources=len(wall))
    out = np.asarray(deformer(d))
    on_plane = np.flatnonzero(nodes[:, 1] == 0.0)
    on_plane = on_plane[on_plane >= len(wall)]
    assert on_plane.size == 30 and np.array_equal(out[on_plane, 1], nodes[on_plane, 1])
    assert np.abs(out[iw] - wall - d).max() <= 1e-12
    # independent reference: scipy on the sources and their mirror images (plane nodes once)
    off = wall[:, 1] != 0
    mirror = wall[off] * [1, -1, 1]
    ref = ScipyRBF(np.concatenate([wall, mirror]), np.concatenate([d, d[off] * [1, -1, 1]]),
                   kernel="inverse_multiquadric", epsilon=1 / 0.3, degree=-1)
    probe = np.concatenate([volume[:50], plane[:10]])
    s = np.asarray(deformer.interpolant(d, probe))
    np.testing.assert_allclose(s, ref(probe), atol=1e-9)
    assert np.abs(s[50:, 1]).max() <= 1e-13  # the normal component vanishes on the plane


def test_sharded_over_two_cpu_devices_gives_identical_results():
    code = textwrap.dedent("""
        import numpy as np, jax, jaxmorph
        from jaxmorph.volume import VolumeDeformer
        assert len(jax.devices()) == 2
        th = np.linspace(0, 2 * np.pi, 60, endpoint=False)
        wall = np.c_[np.cos(th), 0.3 * np.sin(th)]
        rng = np.random.default_rng(0)
        vol = rng.uniform(-3, 3, (2500, 2))
        vol = vol[np.hypot(vol[:, 0], vol[:, 1] / 0.3) > 1.1]
        nodes = np.r_[wall, vol, [[3.5, 3.5], [-3.5, 3.5]]]
        fixed = np.arange(len(nodes) - 2, len(nodes))
        d = np.c_[0.01 * np.cos(th), 0.05 * np.sin(th) * np.cos(th)]
        kw = dict(reference_displacements=d, chunk_size=256)
        one = VolumeDeformer(nodes, np.arange(60), fixed, **kw)
        two = VolumeDeformer(nodes, np.arange(60), fixed, devices=jax.devices(), **kw)
        assert len(two.block_points.sharding.device_set) == 2
        a, b = np.asarray(one(d)), np.asarray(two(d))
        g = np.random.default_rng(1).normal(size=nodes.shape)
        ga = np.asarray(jax.vjp(one, d)[1](g)[0])
        gb = np.asarray(jax.vjp(two, d)[1](g)[0])
        print(np.abs(a - b).max(), np.abs(ga - gb).max() / np.abs(ga).max())
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    position, gradient = map(float, out.stdout.split())
    assert position == 0.0  # same blocks, same arithmetic: bit-for-bit
    assert gradient <= 1e-12  # the vjp sums over devices in another order


def test_validation_errors(case2d):
    nodes, _, wall, far, d, deformer = case2d
    with pytest.raises(ValueError, match="nodes must have shape"):
        VolumeDeformer(nodes[:, :1], wall)
    with pytest.raises(ValueError, match="share"):
        VolumeDeformer(nodes, wall, np.r_[far, wall[:2]])
    with pytest.raises(ValueError, match="wall_indices has indices outside"):
        VolumeDeformer(nodes, np.r_[wall, len(nodes)])
    with pytest.raises(ValueError, match="repeated"):
        VolumeDeformer(nodes, np.r_[wall, wall[0]])
    with pytest.raises(ValueError, match="positive definite"):
        VolumeDeformer(nodes, wall, kernel="thin_plate_spline")
    with pytest.raises(ValueError, match="kernel must be one of"):
        VolumeDeformer(nodes, wall, kernel="nope")
    with pytest.raises(ValueError, match="one plane per axis"):
        VolumeDeformer(nodes, wall, symmetry_planes=[(1, 0.0), (1, 1.0)])
    with pytest.raises(ValueError, match="both sides"):
        VolumeDeformer(nodes, wall, symmetry_planes=[(1, 0.0)])
    with pytest.raises(ValueError, match="reference_displacements must have shape"):
        VolumeDeformer(nodes, wall, reference_displacements=d[:-1])
    with pytest.raises(ValueError, match="wall_displacements must have shape"):
        deformer(d[:-1])


# --------------------------------------------------------------------------- quality

CUBE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                 [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
PRISM = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)


def _one(points, cell_type):
    return cell_measures(points, [np.arange(len(points))], cell_type)[0]


def test_hand_computable_measures():
    # unit cube hexahedron in VTK order: volume 1, every corner Jacobian 1
    assert cell_measures(CUBE, np.arange(8)[None], "hexahedron")[0] == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(corner_jacobians(CUBE, np.arange(8)[None], "hexahedron"), 1.0)
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    assert cell_measures(tet, [[0, 1, 2, 3]], "tetra")[0] == pytest.approx(1 / 6)
    assert cell_measures(tet, [[0, 2, 1, 3]], "tetra")[0] == pytest.approx(-1 / 6)  # inverted
    wedge = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
    assert cell_measures(wedge, [np.arange(6)], "wedge")[0] == pytest.approx(0.5)
    pyramid = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]], float)
    assert cell_measures(pyramid, [np.arange(5)], "pyramid")[0] == pytest.approx(1 / 3)
    tri = np.array([[0, 0], [2, 0], [0, 1]], float)
    assert cell_measures(tri, [[0, 1, 2]], "triangle")[0] == pytest.approx(1.0)
    assert cell_measures(tri, [[0, 2, 1]], "triangle")[0] == pytest.approx(-1.0)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert cell_measures(square, [[0, 1, 2, 3]], "quad")[0] == pytest.approx(1.0)


def test_measures_of_general_cells_against_convex_hulls():
    rng = np.random.default_rng(5)
    for _ in range(5):
        a = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
        a *= np.sign(np.linalg.det(a))
        b = rng.normal(size=3)
        hexa = CUBE @ a.T + b  # affine image: volume det(a)
        assert _one(hexa, "hexahedron") == pytest.approx(np.linalg.det(a), rel=1e-12)
        # frustum-like hexahedron and pyramid with planar faces: convex hull volume
        top = rng.uniform(0.3, 0.9)
        frustum = CUBE.copy()
        frustum[4:, :2] = 0.5 + (frustum[4:, :2] - 0.5) * top
        frustum = frustum @ a.T + b
        hull = ConvexHull(frustum).volume
        assert _one(frustum, "hexahedron") == pytest.approx(hull, rel=1e-12)
        apex = rng.uniform([0, 0, 0.5], [1, 1, 1.5])
        pyr = np.concatenate([CUBE[:4], apex[None]]) @ a.T
        assert _one(pyr, "pyramid") == pytest.approx(ConvexHull(pyr).volume, rel=1e-12)
        assert _one(PRISM @ a.T + b, "wedge") == pytest.approx(np.linalg.det(a) / 2, rel=1e-12)


def _trilinear_subdivision(hexa, m):
    """Nodes of the m^3 sub-hexahedra of a trilinear hexahedron, and their connectivity."""
    s = np.linspace(0, 1, m + 1)
    u, v, w = np.meshgrid(s, s, s, indexing="ij")
    shape = [(1 - u) * (1 - v) * (1 - w), u * (1 - v) * (1 - w), u * v * (1 - w), (1 - u) * v * (1 - w),
             (1 - u) * (1 - v) * w, u * (1 - v) * w, u * v * w, (1 - u) * v * w]
    grid = sum(n[..., None] * hexa[i] for i, n in enumerate(shape)).reshape(-1, 3)
    idx = np.arange((m + 1) ** 3).reshape(m + 1, m + 1, m + 1)
    lo, hi = slice(None, -1), slice(1, None)
    corners = [(lo, lo, lo), (hi, lo, lo), (hi, hi, lo), (lo, hi, lo),
               (lo, lo, hi), (hi, lo, hi), (hi, hi, hi), (lo, hi, hi)]
    sub = np.stack([idx[c] for c in corners], -1).reshape(-1, 8)
    return grid, sub


def test_trilinear_hexahedron_volume_against_fine_tet_subdivision():
    """Non-planar faces: the trilinear volume is the limit of a conforming tetrahedral subdivision
    (Kuhn: 6 tetrahedra around each sub-cell's diagonal, error O(h^2), so Richardson-extrapolated)."""
    rng = np.random.default_rng(6)
    hexa = CUBE + 0.15 * rng.normal(size=(8, 3))
    kuhn = ([0, 1, 2, 6], [0, 5, 1, 6], [0, 2, 3, 6], [0, 3, 7, 6], [0, 4, 5, 6], [0, 7, 4, 6])
    fine = {}
    for m in (8, 16):
        grid, sub = _trilinear_subdivision(hexa, m)
        tets = np.concatenate([sub[:, t] for t in kuhn])
        fine[m] = cell_measures(grid, tets, "tetra").sum()
        # additivity: the sub-cells of a trilinear cell are trilinear and fill it
        assert cell_measures(grid, sub, "hexahedron").sum() == pytest.approx(
            cell_measures(hexa, [np.arange(8)], "hexahedron")[0], rel=1e-13)
    extrapolated = (4 * fine[16] - fine[8]) / 3
    exact = cell_measures(hexa, [np.arange(8)], "hexahedron")[0]
    assert abs(exact - fine[16]) > 1e-5  # the faces really are non-planar
    assert exact == pytest.approx(extrapolated, rel=1e-6)


def test_inverted_cells_are_named_and_counted():
    nodes, quads, wall, far = ogrid_2d(n_theta=16, n_r=5)
    bad = nodes.copy()
    bad[wall[3]] = nodes[wall[3]] + 3.0 * (nodes[wall[3] + 16] - nodes[wall[3]])  # through the first layer
    report = quality(bad, {"quad": quads}, reference=nodes)
    assert report.n_inverted >= 1
    message = rf"{report.n_inverted} inverted cell\(s\) of {len(quads)}; worst: quad"
    with pytest.raises(ValueError, match=message):
        report.check()
    t, i, figure = report.worst
    assert t == "quad" and wall[3] in quads[i] and figure <= 0
    ok = quality(nodes, {"quad": quads}, reference=nodes)
    assert ok.n_inverted == 0 and ok.min_ratio == pytest.approx(1.0)
    assert quality(nodes, {"quad": quads}).n_inverted == 0 and quality(nodes, {"quad": quads}).min_measure > 0
    # orientation comes from the reference: a clockwise mesh is fine against itself
    clockwise = quads[:, ::-1]
    assert quality(nodes, {"quad": clockwise}, reference=nodes).n_inverted == 0
    assert quality(nodes, {"quad": clockwise}).n_inverted == len(quads)
    with pytest.raises(ValueError, match="cell type must be one of"):
        quality(nodes, {"line": quads[:, :2]})


def test_deform_mesh_refuses_an_inverting_deformation(case2d):
    nodes, quads, wall, far, d, deformer = case2d

    class Mesh:
        points = nodes
        cells = {"quad": quads}

    points, report = deform_mesh(deformer, Mesh, d)
    assert report.n_inverted == 0 and np.array_equal(points, np.asarray(deformer(d)))
    huge = np.zeros_like(d)
    huge[5] = [0.0, -0.6]  # one wall node pushed far into the body: neighbouring cells fold
    with pytest.raises(ValueError, match=r"inverted cell\(s\)"):
        deform_mesh(deformer, Mesh, huge)


# --------------------------------------------------------------------------- RAE 2822 (real data)


def _airfoil_sides(points, lines, wall):
    """Upper and lower surface node paths from the leading edge (min x) to the trailing edge (max x)."""
    adjacent = {int(i): [] for i in wall}
    for a, b in lines:
        adjacent[int(a)].append(int(b))
        adjacent[int(b)].append(int(a))
    le, te = int(wall[np.argmin(points[wall, 0])]), int(wall[np.argmax(points[wall, 0])])
    paths = []
    for first in adjacent[le]:
        path = [le, first]
        while path[-1] != te:
            a, b = adjacent[path[-1]]
            path.append(a if a != path[-2] else b)
        paths.append(np.array(path))
    mid = [points[p[len(p) // 2], 1] for p in paths]
    return (paths[0], paths[1]) if mid[0] > mid[1] else (paths[1], paths[0])


@pytest.fixture(scope="module")
def rae():
    from jaxmorph.io import read_mesh

    mesh = read_mesh(DATA / "mesh_RAE2822_turb.su2")
    wall, far = mesh.marker_nodes("AIRFOIL"), mesh.marker_nodes("FARFIELD")
    p = mesh.points
    upper, lower = _airfoil_sides(p, mesh.markers["AIRFOIL"]["line"], wall)
    xw, yw = p[wall, 0], p[wall, 1]
    yu = np.interp(xw, p[upper, 0], p[upper, 1])
    yl = np.interp(xw, p[lower, 0], p[lower, 1])
    camber_line = 0.5 * (yu + yl)
    xs = np.linspace(0, 1, 2001)
    thickness = np.interp(xs, p[upper, 0], p[upper, 1]) - np.interp(xs, p[lower, 0], p[lower, 1])
    beta = 0.05 / (thickness * np.sin(np.pi * xs)).max()  # the thickness change peaks at 5% of chord

    def morph(thick: float, camber: float) -> np.ndarray:
        bump = np.sin(np.pi * xw)
        dy = thick * beta * bump * (yw - camber_line) + camber * 0.05 * bump
        return np.column_stack([np.zeros_like(xw), dy])

    refs = np.stack([morph(s, c) for s in (1, -1) for c in (1, -1)])
    deformer = VolumeDeformer(p, wall, far, reference_displacements=refs)
    return mesh, wall, far, morph, deformer


@pytest.mark.parametrize("thick,camber", [(1, 1), (-1, -1), (1, -1), (-1, 1)])
def test_rae2822_thickness_and_camber(rae, tmp_path, thick, camber, capsys):
    """RAE 2822 RANS mesh (SU2 test case), airfoil morphed directly (no NURBS pipeline yet).

    Wall displacements of the AIRFOIL marker nodes, chord c = 1:
    thickness  dy = +-beta sin(pi x) (y - y_c(x)), about the camber line y_c
               (half the sum of the upper and lower surfaces at x); beta makes
               the largest thickness change exactly 5% of chord;
    camber     dy = +-0.05 sin(pi x).
    Both vanish at the leading and trailing edges.  Checks: wall nodes at
    their prescribed positions to 1e-12, FARFIELD nodes bit-for-bit unchanged,
    no inverted cell (min area ratio printed), and the written .su2 re-reads
    with the same markers and element counts.
    """
    from jaxmorph.io import read_mesh, write_mesh

    mesh, wall, far, morph, deformer = rae
    d = morph(thick, camber)
    points, report = deform_mesh(deformer, mesh, d)
    wall_error = np.abs(points[wall] - (mesh.points[wall] + d)).max()
    assert wall_error <= 1e-12
    assert np.array_equal(points[far], mesh.points[far])
    assert report.n_inverted == 0 and report.min_ratio > 0
    with capsys.disabled():
        print(f"\nRAE 2822 thickness {thick:+d}x5%c camber {camber:+d}x5%c: wall error {wall_error:.1e}, "
              f"{deformer.n_sources} sources, {report.summary()}")
    out = write_mesh(mesh.with_points(points), tmp_path / "rae_morphed.su2")
    again = read_mesh(out)
    assert again.points.shape == mesh.points.shape and np.array_equal(again.points, points)
    assert again.element_counts() == {"triangle": 18042, "quad": 4800} == mesh.element_counts()
    assert again.marker_counts() == {"AIRFOIL": 192, "FARFIELD": 40} == mesh.marker_counts()
    assert np.array_equal(again.marker_nodes("AIRFOIL"), wall)
