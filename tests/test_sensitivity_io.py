"""Adjoint-sensitivity readers (jaxmorph.io.read_su2_sensitivity, read_sensitivity, wall_normals).

The references are independent of the reader: the SU2 files' own columns
(parsed here with plain numpy), SU2's vertex-normal construction and its
SU2_DOT projection formula rebuilt from the wall contour, SU2's regression
values of Sens_Geo for the NACA 0012 and the RAE 2822 cases, and SU2's
finite-difference drag gradients for its 38 Hicks-Henne bumps on both.  The
two restarts store ``Surface_Sensitivity`` differently (integrated / density;
``jaxmorph/io/_su2_convention.py``), which these tests prove.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from jaxmorph.io import (
    Mesh,
    read_mesh,
    read_sensitivity,
    read_su2_sensitivity,
    wall_normals,
    write_sensitivity,
)

DATA = Path(__file__).parent / "data"
NACA_MESH = DATA / "mesh_NACA0012_inv.su2"
NACA_ADJ = DATA / "solution_adj_cd_naca0012.csv"
RAE_MESH = DATA / "mesh_RAE2822_turb.su2"
RAE_ADJ = DATA / "solution_adj_cd_rae2822.csv"
NACA_CFG = DATA / "inv_NACA0012_basic.cfg"  # SU2 7+ keys (SOLVER= EULER)
RAE_CFG = DATA / "contadj_rans_rae2822_keys.cfg"  # SU2 6 keys (PHYSICAL_PROBLEM= RANS)

# SU2's finite-difference drag gradients for the 38 Hicks-Henne bumps (flow solver re-run per bump;
# bumps 0-18 on the lower side at x = 0.05 ... 0.95, 19-37 on the upper side): NACA 0012 Euler
# (M 0.8, AoA 1.25 deg, step 1e-3) and RAE 2822 RANS-SA (step 1e-4), the "DRAG" column of
# su2code/TestCases cont_adj_euler/naca0012/of_grad_findiff_1E-3.plt and
# cont_adj_rans/rae2822/of_grad_findiff_1E-4.plt (LGPL-2.1).
NACA_FD = DATA / "of_grad_findiff_1E-3_naca0012.plt"
RAE_FD = DATA / "of_grad_findiff_1E-4_rae2822.plt"
# SU2's regression values of Sens_Geo (TestCases/parallel_regression.py, third of the last four
# test_vals), where SU2 sums Sens_Geo -= CSensitivity over the wall vertices: "contadj_naca0012"
# (SU2 8.1 and later) and "contadj_rans_rae2822" (SU2 5.0 and later).
SU2_SENS_GEO = -0.726250
SU2_SENS_GEO_RAE = -0.212470


# ---------------------------------------------------------------- independent references


def _su2_columns(path: Path) -> dict[str, np.ndarray]:
    """An SU2 CSV's columns by name (quoted header, rows that may end in a comma)."""
    with open(path) as f:
        names = [n.strip().strip('"') for n in f.readline().split(",")]
    names = [n for n in names if n]
    table = np.loadtxt(path, delimiter=",", skiprows=1, usecols=range(len(names)))
    return {n: table[:, i] for i, n in enumerate(names)}


def _contour(mesh: Mesh, marker: str) -> np.ndarray:
    """The wall nodes of a closed 2-D marker in walking order."""
    nxt = {int(a): int(b) for a, b in mesh.markers[marker]["line"]}
    loop = [next(iter(nxt))]
    while nxt[loop[-1]] != loop[0]:
        loop.append(nxt[loop[-1]])
    return np.array(loop)


def _su2_vertex_normals(mesh: Mesh, marker: str) -> dict[int, np.ndarray]:
    """SU2's vertex normal of a closed airfoil contour: |N| = half the two edges, pointing into the flow.

    The sum of the two half-edge normals at a node is the rotated chord between
    its neighbours; the contour's signed area (shoelace) says which rotation
    points away from the body.
    """
    loop = _contour(mesh, marker)
    x = mesh.points[loop]
    chord = 0.5 * (np.roll(x, -1, axis=0) - np.roll(x, 1, axis=0))
    area = 0.5 * np.sum(x[:, 0] * np.roll(x[:, 1], -1) - np.roll(x[:, 0], -1) * x[:, 1])
    out_of_body = np.column_stack([chord[:, 1], -chord[:, 0]]) * np.sign(area)
    return {int(i): n for i, n in zip(loop, out_of_body)}


def _su2_fd_drag(path: Path) -> np.ndarray:
    """The DRAG column of an SU2 of_grad_findiff .plt file (one header line, comma separated)."""
    with open(path) as f:
        names = [n.strip().strip('"') for n in f.readline().split("=", 1)[1].split(",")]
    return np.loadtxt(path, delimiter=",", skiprows=1)[:, names.index("DRAG")]


def _hicks_henne(mesh: Mesh, marker: str, indices: np.ndarray, dFdx: np.ndarray) -> np.ndarray:
    """dF/db for SU2's 38 HICKS_HENNE bumps (CSurfaceMovement::SetHicksHenne), scale 1.

    dy = sin(pi x^(ln 0.5 / ln x_k))^3 on the upper side (SU2: the vertex normal,
    which points into the flow, has Normal[1] > 0), minus that on the lower side.
    """
    x = mesh.points[indices]
    normal = _su2_vertex_normals(mesh, marker)
    upper = np.array([normal[i][1] > 0 for i in indices])
    locations = np.r_[np.arange(1, 20), np.arange(1, 20)] * 0.05
    out = []
    for k, xk in enumerate(locations):
        bump = np.sin(np.pi * np.clip(x[:, 0], 0.0, 1.0) ** (np.log(0.5) / np.log(xk))) ** 3
        dy = np.where(upper, bump, 0.0) if k >= 19 else np.where(~upper, -bump, 0.0)
        out.append(np.sum(dFdx[:, 1] * dy))
    return np.array(out)


def _against(G: np.ndarray, fd: np.ndarray) -> tuple[float, float, float]:
    """(slope, correlation, relative L2 error): slope = least-squares scale taking G to fd."""
    return (G @ fd) / (G @ G), np.corrcoef(G, fd)[0, 1], np.linalg.norm(G - fd) / np.linalg.norm(fd)


def _inside(loop_points: np.ndarray, points: np.ndarray) -> np.ndarray:
    from matplotlib.path import Path as Polygon

    return Polygon(loop_points).contains_points(points)


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def naca():
    return read_mesh(NACA_MESH)


@pytest.fixture(scope="module")
def rae():
    return read_mesh(RAE_MESH)


@pytest.fixture(scope="module")
def naca_sens(naca):
    return read_su2_sensitivity(NACA_ADJ, naca, "airfoil", config=NACA_CFG)


def _file_reference(path: Path, mesh: Mesh, marker: str) -> tuple[np.ndarray, np.ndarray]:
    """s_i by wall node and SU2's vertex normal N_i (into the flow, |N_i| its dual length), from the
    files alone."""
    columns = _su2_columns(path)
    s = dict(zip(columns["PointID"].astype(int), columns["Surface_Sensitivity"]))
    normals = _su2_vertex_normals(mesh, marker)
    nodes = mesh.marker_nodes(marker)
    return np.array([s[i] for i in nodes]), np.array([normals[i] for i in nodes])


@pytest.fixture(scope="module")
def naca_reference(naca):
    return _file_reference(NACA_ADJ, naca, "airfoil")


# ---------------------------------------------------------------- NACA 0012: the convention


def test_naca0012_normal_sensitivity_becomes_s_times_unit_normal_out_of_the_flow(naca, naca_sens,
                                                                                  naca_reference):
    indices, dFdx = naca_sens
    s, N = naca_reference
    np.testing.assert_array_equal(indices, naca.marker_nodes("airfoil"))
    assert dFdx.shape == (200, 2) and dFdx.dtype == np.float64
    # the file's Sensitivity_x/y are all zero (continuous adjoint): the normal column is used
    assert not np.any(_su2_columns(NACA_ADJ)["Sensitivity_x"])
    n_out = -N / np.linalg.norm(N, axis=1, keepdims=True)
    np.testing.assert_allclose(dFdx, s[:, None] * n_out, rtol=0, atol=1e-12 * np.abs(s).max())
    # no length factor: |dF/dx_i| = |s_i|
    np.testing.assert_allclose(np.linalg.norm(dFdx, axis=1), np.abs(s), rtol=1e-13)
    # "out of the flow" is into the airfoil: a small step along it lands inside the contour
    loop = _contour(naca, "airfoil")
    _, normals, _ = wall_normals(naca, "airfoil")
    h = 1e-7
    assert _inside(naca.points[loop], naca.points[indices] + h * normals).all()
    assert not _inside(naca.points[loop], naca.points[indices] - h * normals).any()
    # the column is SU2's CSensitivity as SU2 sums it: Sens_Geo = -sum(s)
    assert np.sum(np.einsum("ij,ij->i", dFdx, normals)) == pytest.approx(-SU2_SENS_GEO, abs=5e-7)


def test_first_order_change_is_su2s_own_projection_and_flips_with_the_normal(naca, naca_sens,
                                                                             naca_reference):
    """sum dF/dx . dx equals SU2_DOT's sum s_i * dalpha_i, dalpha_i = -(N_i . dx_i) / |N_i|."""
    indices, dFdx = naca_sens
    s, N = naca_reference
    x = naca.points[indices]
    unit = N / np.linalg.norm(N, axis=1, keepdims=True)
    eps = 1e-4
    phi = 1.0 + np.sin(3.0 * x[:, 0]) + 0.5 * np.cos(5.0 * x[:, 1])  # > 0 everywhere
    rng = np.random.default_rng(3)
    fields = {
        "into the body": -eps * phi[:, None] * unit,
        "into the flow": eps * phi[:, None] * unit,
        "random": eps * rng.standard_normal(x.shape),
    }
    predicted = {}
    for name, dx in fields.items():
        dalpha = -np.einsum("ij,ij->i", N, dx) / np.linalg.norm(N, axis=1)
        su2 = np.sum(s * dalpha)
        predicted[name] = np.sum(dFdx * dx)
        assert predicted[name] == pytest.approx(su2, rel=1e-12, abs=1e-18), name
    assert predicted["into the body"] == pytest.approx(eps * np.sum(s * phi), rel=1e-12)
    assert predicted["into the flow"] == pytest.approx(-predicted["into the body"], rel=1e-12)
    assert np.sign(predicted["into the body"]) == np.sign(np.sum(s * phi)) != 0


def test_hicks_henne_gradient_matches_su2_finite_differences(naca, naca_sens):
    """NACA 0012 (integrated storage) through SU2's bumps against SU2's finite differences."""
    indices, dFdx = naca_sens
    fd = _su2_fd_drag(NACA_FD)
    G = _hicks_henne(naca, "airfoil", indices, dFdx)
    slope, corr, rel = _against(G, fd)
    # as good as the data allow: this coarse-grid Euler adjoint is least accurate at the leading edge
    assert corr > 0.97 and 0.95 < slope < 1.08 and rel < 0.25, (slope, corr, rel)
    aft = np.r_[np.arange(1, 20), np.arange(1, 20)] * 0.05 >= 0.25
    assert np.linalg.norm(G[aft] - fd[aft]) / np.linalg.norm(fd[aft]) < 0.12
    # the other readings fail: opposite normal, or the density reading (a second length factor)
    assert _against(-G, fd)[1] < -0.97
    density = read_su2_sensitivity(NACA_ADJ, naca, "airfoil", normal="density")[1]
    assert _against(_hicks_henne(naca, "airfoil", indices, density), fd)[0] > 30


# ---------------------------------------------------------------- RAE 2822: a density (SU2 6 restart)


@pytest.fixture(scope="module")
def rae_reference(rae):
    return _file_reference(RAE_ADJ, rae, "AIRFOIL")


def test_rae2822_sens_geo_is_minus_the_dual_length_weighted_sum(rae_reference):
    """SU2 6 wrote CSensitivity / |N_i|: the plain sum is not Sens_Geo, the |N_i|-weighted one is."""
    s, N = rae_reference
    assert np.sum(s) == pytest.approx(-23.9307, abs=1e-4)
    assert np.sum(s * np.linalg.norm(N, axis=1)) == pytest.approx(-SU2_SENS_GEO_RAE, abs=2e-6)


def test_rae2822_density_reading_trailing_commas_and_config(rae, rae_reference):
    indices, dFdx = read_su2_sensitivity(RAE_ADJ, RAE_MESH, "AIRFOIL", config=RAE_CFG)  # the mesh by path
    np.testing.assert_array_equal(indices, rae.marker_nodes("AIRFOIL"))
    s, N = rae_reference
    # dF/dx_i = s_i |N_i| n_i, n_i = -N_i / |N_i| out of the flow
    np.testing.assert_allclose(dFdx, -s[:, None] * N, rtol=0, atol=1e-13 * np.abs(s).max())
    for explicit in (read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", normal="density"),
                     read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", config=NACA_CFG, normal="density")):
        np.testing.assert_array_equal(explicit[1], dFdx)  # normal= wins over config
    *_, convention = read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", config=RAE_CFG, return_convention=True)
    assert (convention.normal, convention.writer) == ("density", "SU2 <= 6 restart / solution file")
    assert "Conservative_1" in convention.reason and "PHYSICAL_PROBLEM= RANS" in convention.reason


def test_rae2822_hicks_henne_gradient_matches_su2_finite_differences(rae):
    """RAE 2822 RANS drag: the density reading against SU2's own finite differences (step 1e-4)."""
    indices, dFdx = read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", config=RAE_CFG)
    fd = _su2_fd_drag(RAE_FD)
    slope, corr, rel = _against(_hicks_henne(rae, "AIRFOIL", indices, dFdx), fd)
    assert 0.95 <= slope <= 1.10 and corr >= 0.99, (slope, corr, rel)
    # the integrated reading (the reader's old one) is about 100 times too large and correlates poorly
    old = read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", normal="integrated")[1]
    slope_old, corr_old, _ = _against(_hicks_henne(rae, "AIRFOIL", indices, old), fd)
    assert slope_old < 0.02 and corr_old < 0.8, (slope_old, corr_old)


# ---------------------------------------------------------------- which storage: config, normal, errors


def _config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "adjoint.cfg"
    path.write_text(text)
    return path


def test_a_normal_sensitivity_without_config_or_normal_is_refused(rae, naca):
    for path, mesh, marker, hint in ((RAE_ADJ, rae, "AIRFOIL", "density"), (NACA_ADJ, naca, "airfoil",
                                                                           "integrated")):
        with pytest.raises(ValueError, match=r"config=.*normal='integrated' / normal='density'") as info:
            read_su2_sensitivity(path, mesh, marker)
        message = str(info.value)
        assert str(path) in message and "the file alone cannot prove which" in message
        assert f"its header suggests normal='{hint}'" in message


def test_the_config_era_decides_when_the_header_does_not(rae, rae_reference, tmp_path):
    """A trimmed restart (PointID, x, y, Surface_Sensitivity): SU2 6 restart = density, SU2 7 = integrated."""
    s, N = rae_reference
    nodes = rae.marker_nodes("AIRFOIL")
    value = dict(zip(nodes, s))
    trimmed = tmp_path / "trimmed.csv"
    trimmed.write_text("PointID,x,y,Surface_Sensitivity\n" + "".join(
        f"{i},{p[0]:.17g},{p[1]:.17g},{value.get(i, 0.0):.17g}\n" for i, p in enumerate(rae.points)))
    v6 = _config(tmp_path, "PHYSICAL_PROBLEM= RANS  % SU2 6\nMATH_PROBLEM= CONTINUOUS_ADJOINT\n")
    np.testing.assert_allclose(read_su2_sensitivity(trimmed, rae, "AIRFOIL", config=v6)[1], -s[:, None] * N,
                               rtol=0, atol=1e-13 * np.abs(s).max())
    v7 = tmp_path / "v7.cfg"
    v7.write_text("SOLVER= RANS\nMATH_PROBLEM= CONTINUOUS_ADJOINT\n")
    unit = N / np.linalg.norm(N, axis=1, keepdims=True)
    np.testing.assert_allclose(read_su2_sensitivity(trimmed, rae, "AIRFOIL", config=v7)[1],
                               -s[:, None] * unit, rtol=0, atol=1e-13 * np.abs(s).max())
    # SU2 6 with wall rows only: its surface_adjoint.csv, which stores the integrated value
    wall_only = tmp_path / "wall_only.csv"
    wall_only.write_text("PointID,x,y,Surface_Sensitivity\n" + "".join(
        f"{i},{rae.points[i, 0]:.17g},{rae.points[i, 1]:.17g},{value[i]:.17g}\n" for i in nodes))
    np.testing.assert_allclose(read_su2_sensitivity(wall_only, rae, "AIRFOIL", config=v6)[1],
                               -s[:, None] * unit, rtol=0, atol=1e-13 * np.abs(s).max())


def test_a_config_of_the_other_era_warns_and_the_header_decides(rae):
    v7 = DATA / "inv_NACA0012_basic.cfg"  # SOLVER= (SU2 7+), the RAE file's header is SU2 6's
    expected = r"Conservative_1.*SU2 >= 7 configuration \(SOLVER= EULER\).*density"
    with pytest.warns(UserWarning, match=expected):
        got = read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", config=v7)[1]
    np.testing.assert_array_equal(got, read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", normal="density")[1])


def test_config_and_normal_errors(naca, tmp_path):
    with pytest.raises(FileNotFoundError, match="no such SU2 configuration file"):
        read_su2_sensitivity(NACA_ADJ, naca, "airfoil", config=tmp_path / "missing.cfg")
    empty = _config(tmp_path, "% only a comment\n")
    with pytest.raises(ValueError, match="not an SU2 configuration file"):
        read_su2_sensitivity(NACA_ADJ, naca, "airfoil", config=empty)
    unsolved = tmp_path / "unsolved.cfg"
    unsolved.write_text("MATH_PROBLEM= CONTINUOUS_ADJOINT\n")
    with pytest.raises(ValueError, match=r"neither SOLVER= .* nor PHYSICAL_PROBLEM= .*normal='integrated'"):
        read_su2_sensitivity(NACA_ADJ, naca, "airfoil", config=unsolved)
    with pytest.raises(ValueError, match=r"normal must be one of \['integrated', 'density'\], got 'area'"):
        read_su2_sensitivity(NACA_ADJ, naca, "airfoil", normal="area")


def test_point_id_and_coordinate_matching_agree_and_ignore_row_order(rae, naca, naca_sens, tmp_path):
    by_id = read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", config=RAE_CFG, match="point_id")
    # near-wall RANS nodes
    by_xy = read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", config=RAE_CFG, match="coordinates")
    np.testing.assert_array_equal(by_id[0], by_xy[0])
    np.testing.assert_array_equal(by_id[1], by_xy[1])
    lines = NACA_ADJ.read_text().splitlines()
    rows = np.random.default_rng(0).permutation(len(lines) - 1) + 1
    shuffled = tmp_path / "shuffled.csv"
    shuffled.write_text("\n".join([lines[0], *(lines[r] for r in rows)]) + "\n")
    for match in ("auto", "coordinates"):
        indices, dFdx = read_su2_sensitivity(shuffled, naca, "airfoil", config=NACA_CFG, match=match)
        np.testing.assert_array_equal(indices, naca_sens[0])
        np.testing.assert_array_equal(dFdx, naca_sens[1])


# ---------------------------------------------------------------- other SU2 layouts


def _wall_rows(mesh, path, marker):
    columns = _su2_columns(path)
    nodes = mesh.marker_nodes(marker)
    where = {int(p): k for k, p in enumerate(columns["PointID"])}
    return nodes, {n: c[[where[i] for i in nodes]] for n, c in columns.items()}


def test_surface_files_v7_legacy_and_dat(naca, naca_sens, naca_reference, tmp_path):
    nodes, c = _wall_rows(naca, NACA_ADJ, "airfoil")
    s, N = naca_reference
    n_out = -N / np.linalg.norm(N, axis=1, keepdims=True)
    order = np.random.default_rng(1).permutation(len(nodes))
    # v7 surface_adjoint.csv: wall rows only, unquoted header
    v7 = tmp_path / "surface_adjoint.csv"
    v7.write_text("PointID,x,y,Surface_Sensitivity\n" + "".join(
        f"{nodes[k]},{c['x'][k]:.16e},{c['y'][k]:.16e},{c['Surface_Sensitivity'][k]:.16e}\n" for k in order))
    np.testing.assert_array_equal(read_su2_sensitivity(v7, naca, "airfoil", config=NACA_CFG)[1], naca_sens[1])
    # legacy (v4-v6) surface CSV: a SENS_AOA line, "Point"/"Sensitivity"/"x_coord"
    legacy = tmp_path / "surface_adjoint_legacy.csv"
    legacy.write_text('SENS_AOA=0.0123\n"Point","Sensitivity","PsiRho","Phi_x","Phi_y","PsiE","x_coord","y_coord"\n'
                      + "".join(f"{nodes[k]},{c['Surface_Sensitivity'][k]:.16e},0,0,0,0,{c['x'][k]:.16e},"
                                f"{c['y'][k]:.16e}\n" for k in order))
    np.testing.assert_array_equal(read_su2_sensitivity(legacy, naca, "airfoil", config=NACA_CFG)[1],
                                  naca_sens[1])
    # SU2_DOT surface_sensitivity.dat: x y dJ/dx dJ/dy, tab separated with a trailing tab, no header
    vector = s[:, None] * n_out
    dat = tmp_path / "surface_sensitivity.dat"
    dat.write_text("".join(f"{c['x'][k]:.15e}\t{c['y'][k]:.15e}\t{vector[k, 0]:.15e}\t{vector[k, 1]:.15e}\t\n"
                           for k in order))
    indices, dFdx = read_su2_sensitivity(dat, naca, "airfoil", config=NACA_CFG)
    np.testing.assert_array_equal(indices, nodes)
    np.testing.assert_allclose(dFdx, naca_sens[1], rtol=1e-13, atol=1e-14)
    # ... and with a Tecplot header, z = 0 and dJ/dz = 0
    tec = tmp_path / "surface_sensitivity_tec.dat"
    tec.write_text('TITLE = "sens"\nVARIABLES = "x","y","z","dJ/dx","dJ/dy","dJ/dz"\nZONE T="w", N=200\n'
                   + "".join(f"{c['x'][k]:.15e} {c['y'][k]:.15e} 0 {vector[k, 0]:.15e} "
                             f"{vector[k, 1]:.15e} 0\n" for k in order))
    np.testing.assert_allclose(read_su2_sensitivity(tec, naca, "airfoil", config=NACA_CFG)[1], naca_sens[1],
                               rtol=1e-13, atol=1e-14)


def test_discrete_adjoint_file_prefers_the_vector_columns(naca, naca_reference, tmp_path):
    """SU2's discrete adjoint writes dJ/dx and Surface_Sensitivity = -(N . dJ/dx)/|N|."""
    nodes, c = _wall_rows(naca, NACA_ADJ, "airfoil")
    _, N = naca_reference
    rng = np.random.default_rng(2)
    V = rng.standard_normal((len(nodes), 2))
    s = -np.einsum("ij,ij->i", N, V) / np.linalg.norm(N, axis=1)
    path = tmp_path / "restart_disc.csv"
    path.write_text('"PointID","x","y","Sensitivity_x","Sensitivity_y","Surface_Sensitivity"\n' + "".join(
        f"{nodes[k]}, {c['x'][k]:.16e}, {c['y'][k]:.16e}, {V[k, 0]:.16e}, {V[k, 1]:.16e}, {s[k]:.16e},\n"
        for k in range(len(nodes))))
    np.testing.assert_array_equal(read_su2_sensitivity(path, naca, "airfoil", config=NACA_CFG)[1], V)
    np.testing.assert_array_equal(
        read_su2_sensitivity(path, naca, "airfoil", config=NACA_CFG, field="vector")[1], V)
    # the normal column recovers the normal part of the vector
    normal_part = read_su2_sensitivity(path, naca, "airfoil", config=NACA_CFG, field="normal")[1]
    unit = N / np.linalg.norm(N, axis=1, keepdims=True)
    np.testing.assert_allclose(normal_part, np.einsum("ij,ij->i", V, unit)[:, None] * unit, atol=1e-12)


# ---------------------------------------------------------------- 3-D wall normals


def _box_in_box(tets: bool) -> Mesh:
    """Hexahedra (or their Kuhn split into tetrahedra) filling [-2, 2]^3 outside the wall [-1, 1]^3."""
    h, n = 0.5, 9
    g = np.linspace(-2.0, 2.0, n)
    points = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)

    def node(i, j, k):
        return (i * n + j) * n + k

    corners = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    hexes, tetra = [], []
    paths = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]
    for i in range(n - 1):
        for j in range(n - 1):
            for k in range(n - 1):
                centre = np.array([g[i], g[j], g[k]]) + h / 2
                if np.all(np.abs(centre) < 1):
                    continue
                v = {c: node(i + c[0], j + c[1], k + c[2]) for c in corners}
                hexes.append([v[(0, 0, 0)], v[(1, 0, 0)], v[(1, 1, 0)], v[(0, 1, 0)],
                              v[(0, 0, 1)], v[(1, 0, 1)], v[(1, 1, 1)], v[(0, 1, 1)]])
                for path in paths:
                    step = [0, 0, 0]
                    tet = [v[(0, 0, 0)]]
                    for axis in path:
                        step[axis] = 1
                        tet.append(v[tuple(step)])
                    tetra.append(tet)
    quads, tris = [], []
    inner = np.flatnonzero(np.abs(g) <= 1)  # grid lines 2..6
    for axis in range(3):
        for side in (inner[0], inner[-1]):
            for a in inner[:-1]:
                for b in inner[:-1]:
                    def at(da, db, axis=axis, side=side, a=a, b=b):
                        index = [0, 0, 0]
                        index[axis] = side
                        others = [d for d in range(3) if d != axis]
                        index[others[0]], index[others[1]] = a + da, b + db
                        return node(*index)
                    q = [at(0, 0), at(1, 0), at(1, 1), at(0, 1)]
                    quads.append(q if (axis + a + b) % 2 else q[::-1])  # orientation must not matter
                    tris += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]  # the Kuhn split's face diagonal
    if tets:
        return Mesh(points, {"tetra": np.array(tetra)}, {"wall": {"triangle": np.array(tris)}})
    return Mesh(points, {"hexahedron": np.array(hexes)}, {"wall": {"quad": np.array(quads)}})


@pytest.mark.parametrize("tets", [False, True])
def test_3d_wall_normals_and_areas(tets, tmp_path):
    mesh = _box_in_box(tets)
    indices, normals, areas = wall_normals(mesh, "wall")
    x = mesh.points[indices]
    assert len(indices) == 6 * 25 - 12 * 5 + 8  # 98 nodes on the cube surface
    assert areas.sum() == pytest.approx(24.0, rel=1e-14)  # six faces of side 2
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-14)
    assert np.all(np.einsum("ij,ij->i", normals, x) < 0)  # out of the flow = into the inner cube
    face_interior = np.sum(np.isclose(np.abs(x), 1.0), axis=1) == 1
    expected = -np.where(np.isclose(np.abs(x), 1.0), np.sign(x), 0.0)
    np.testing.assert_allclose(normals[face_interior], expected[face_interior], atol=1e-14)
    np.testing.assert_allclose(areas[face_interior], 0.25, rtol=1e-13)  # h^2
    if not tets:  # quads: edge nodes h^2 / 2 + h^2 / 2, corners 3 h^2 / 4, normals along the diagonals
        ridge = np.sum(np.isclose(np.abs(x), 1.0), axis=1)
        np.testing.assert_allclose(areas[ridge == 2], 0.25, rtol=1e-13)
        np.testing.assert_allclose(areas[ridge == 3], 0.1875, rtol=1e-13)
        np.testing.assert_allclose(normals, expected / np.linalg.norm(expected, axis=1, keepdims=True),
                                   atol=1e-14)
    # a 3-D surface file with PointID and Surface_Sensitivity, rows reversed
    s = 1.0 + x[:, 0] - 0.5 * x[:, 2]
    path = tmp_path / "surface_adjoint.csv"
    path.write_text('"PointID","x","y","z","Surface_Sensitivity"\n' + "".join(
        f"{indices[k]},{x[k, 0]:.17g},{x[k, 1]:.17g},{x[k, 2]:.17g},{s[k]:.17g}\n"
        for k in range(len(s))[::-1]))
    got, dFdx = read_su2_sensitivity(path, mesh, "wall", normal="integrated")
    np.testing.assert_array_equal(got, indices)
    np.testing.assert_allclose(dFdx, s[:, None] * normals, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(read_su2_sensitivity(path, mesh, "wall", normal="integrated",
                                                    match="coordinates")[1], dFdx, rtol=0, atol=0)
    # a density per unit area: times the vertex area, h^2 inside a face of the wall
    density = read_su2_sensitivity(path, mesh, "wall", normal="density")[1]
    np.testing.assert_allclose(density[face_interior], 0.25 * dFdx[face_interior], rtol=1e-14, atol=1e-15)


# ---------------------------------------------------------------- plain arrays


@pytest.mark.parametrize("suffix", [".npz", ".npy", ".csv"])
def test_plain_arrays_round_trip(naca, naca_sens, suffix, tmp_path):
    indices, dFdx = naca_sens
    order = np.random.default_rng(4).permutation(len(indices))
    points = naca.points[indices][order]
    path = write_sensitivity((points, dFdx[order]), tmp_path / f"g{suffix}")
    got, values = read_sensitivity(path, naca, "airfoil")
    np.testing.assert_array_equal(got, indices)
    np.testing.assert_array_equal(values, dFdx)
    if suffix == ".npz":  # by node numbers only, and by both (checked against each other)
        with np.load(path) as z:
            np.savez(tmp_path / "ids.npz", dFdx=z["dFdx"], indices=indices[order])
        np.testing.assert_array_equal(read_sensitivity(tmp_path / "ids.npz", naca, "airfoil")[1], dFdx)
        write_sensitivity((points, dFdx[order]), tmp_path / "both.npz", indices=indices[order])
        np.testing.assert_array_equal(read_sensitivity(tmp_path / "both.npz", naca, "airfoil")[1], dFdx)
    if suffix == ".csv":  # three columns each on a 2-D mesh, z = 0
        z = np.zeros((len(points), 1))
        np.savetxt(tmp_path / "xyz.txt", np.hstack([points, z, dFdx[order], z]), fmt="%.17g")
        np.testing.assert_array_equal(read_sensitivity(tmp_path / "xyz.txt", naca, "airfoil")[1], dFdx)


# ---------------------------------------------------------------- errors


@pytest.fixture()
def wall_csv(naca, tmp_path):
    """A small SU2 surface CSV of the NACA wall rows, and a function writing edited copies."""
    lines = NACA_ADJ.read_text().splitlines()
    wall = set(naca.marker_nodes("airfoil").tolist())
    rows = [line for line in lines[1:] if int(line.split(",")[0]) in wall]

    def write(header=lines[0], body=rows, name="edited.csv"):
        path = tmp_path / name
        path.write_text("\n".join([header, *body]) + "\n")
        return path

    return write, lines[0], rows


def test_bad_files_name_file_line_and_column(naca, rae, wall_csv):
    write, header, rows = wall_csv
    read_su2_sensitivity(write(), naca, "airfoil", config=NACA_CFG)  # the unedited wall rows read fine
    missing = r"edited\.csv: 1 of the 200 wall nodes have no row \(e\.g\. node 17 at \["
    with pytest.raises(ValueError, match=missing):
        read_su2_sensitivity(write(body=rows[:17] + rows[18:]), naca, "airfoil", config=NACA_CFG)
    with pytest.raises(ValueError, match=r"lines 6 and 202 are both wall node 4 \(PointID\); duplicate"):
        read_su2_sensitivity(write(body=rows + [rows[4]]), naca, "airfoil", config=NACA_CFG)
    with pytest.raises(ValueError, match=r"lines 6 and 202 are both wall node 4 \(nearest node\)"):
        read_su2_sensitivity(write(body=rows + [rows[4]]), naca, "airfoil", config=NACA_CFG,
                             match="coordinates")
    nan = rows[:9] + [rows[9].rsplit(",", 1)[0] + ", nan"] + rows[10:]
    with pytest.raises(ValueError, match=r"line 11, column 'Surface_Sensitivity' is nan"):
        read_su2_sensitivity(write(body=nan), naca, "airfoil", config=NACA_CFG)
    junk = rows[:9] + [rows[9].replace(",", ", abc,", 1)] + rows[10:]
    with pytest.raises(ValueError, match=r"line 11, column 'x': 'abc' is not a number"):
        read_su2_sensitivity(write(body=junk), naca, "airfoil", config=NACA_CFG)
    short = rows[:9] + [rows[9].split(",", 3)[0]] + rows[10:]
    with pytest.raises(ValueError, match=r"line 11 has 1 values, too few for column 'x'"):
        read_su2_sensitivity(write(body=short), naca, "airfoil", config=NACA_CFG)
    renamed = write(header='"PointID","x","y","A","B","C","D","Sens_x","Sens_y","Surface_Sens"')
    with pytest.raises(ValueError, match=r"no sensitivity columns: expected Sensitivity_x/y or Surface_Sens.*"
                                         r"the file has \['PointID', 'x'"):
        read_su2_sensitivity(renamed, naca, "airfoil", config=NACA_CFG)
    with pytest.raises(ValueError, match=r"no 'PointID' column \(match='point_id'\)"):
        read_su2_sensitivity(write(header=header.replace("PointID", "Id")), naca, "airfoil", config=NACA_CFG,
                             match="point_id")
    moved = rows[:3] + [rows[3].replace(rows[3].split(",")[1], " 0.5", 1)] + rows[4:]
    with pytest.raises(ValueError, match=r"line 5: PointID 3 is at \[0\.5, .*from that mesh node"):
        read_su2_sensitivity(write(body=moved), naca, "airfoil", config=NACA_CFG)
    with pytest.raises(ValueError, match=r"line 5: the point \[0\.5, .* from the nearest mesh node"):
        read_su2_sensitivity(write(body=moved), naca, "airfoil", config=NACA_CFG, match="coordinates")
    with pytest.raises(ValueError, match=r"rae2822\.csv: line 5235: PointID 5233 is not a node of this"):
        read_su2_sensitivity(RAE_ADJ, naca, "airfoil", config=NACA_CFG)  # the wrong mesh
    with pytest.raises(ValueError, match=r"vector sensitivity columns are all zero on the wall but "
                                         r"'Surface_Sensitivity' is not"):
        read_su2_sensitivity(NACA_ADJ, naca, "airfoil", config=NACA_CFG, field="vector")
    with pytest.raises(ValueError, match=r"no 'Sensitivity_x' column \(field='vector'\)"):
        read_su2_sensitivity(RAE_ADJ, rae, "AIRFOIL", config=RAE_CFG, field="vector")


def test_bad_dat_and_array_files(naca, naca_sens, tmp_path):
    indices, dFdx = naca_sens
    x = naca.points[indices]
    dat = tmp_path / "surface_sensitivity.dat"
    dat.write_text("".join(f"{a} {b} 0 {u} {v} 1.5\n" for (a, b), (u, v) in zip(x, dFdx)))
    with pytest.raises(ValueError, match=r"line 1: dJ/dz is 1.5 but the mesh is 2-D"):
        read_su2_sensitivity(dat, naca, "airfoil", config=NACA_CFG)
    dat.write_text("".join(f"{a} {b} {u}\n" for (a, b), (u, _) in zip(x, dFdx)))
    with pytest.raises(ValueError, match=r"has 4 \(x y dJ/dx dJ/dy\) or 6 \(with z\) values, line 1 has 3"):
        read_su2_sensitivity(dat, naca, "airfoil", config=NACA_CFG)
    with pytest.raises(ValueError, match="match='point_id' but the file has no PointID column"):
        read_su2_sensitivity(dat, naca, "airfoil", config=NACA_CFG, match="point_id")
    np.save(tmp_path / "bad.npy", np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"bad\.npy: expected an \(n, 4\) array"):
        read_sensitivity(tmp_path / "bad.npy", naca, "airfoil")
    np.savez(tmp_path / "bad.npz", gradient=dFdx)
    with pytest.raises(ValueError, match=r"needs 'dFdx' and 'indices' and/or 'points', has \['gradient'\]"):
        read_sensitivity(tmp_path / "bad.npz", naca, "airfoil")
    nan = dFdx.copy()
    nan[7, 1] = np.nan
    np.savez(tmp_path / "nan.npz", dFdx=nan, points=x)
    with pytest.raises(ValueError, match=r"row 8 of 'dFdx' \(component 1\) is nan"):
        read_sensitivity(tmp_path / "nan.npz", naca, "airfoil")
    np.savez(tmp_path / "few.npz", dFdx=dFdx[1:], indices=indices[1:])
    with pytest.raises(ValueError, match=r"few\.npz: 1 of the 200 wall nodes have no row \(e\.g\. node 0 "):
        read_sensitivity(tmp_path / "few.npz", naca, "airfoil")
    twins = Mesh(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
                 {"triangle": np.array([[0, 1, 3]])}, {"w": {"line": np.array([[0, 1]])}})
    np.save(tmp_path / "twins.npy", np.array([[0.0, 0.0, 1.0, 1.0], [1.0, 0.0, 1.0, 1.0]]))
    ambiguous = r"line 2: .* about as close to node [12] .* as to node [12] .*match by PointID"
    with pytest.raises(ValueError, match=ambiguous):
        read_sensitivity(tmp_path / "twins.npy", twins, "w")


def test_argument_errors(naca, tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_su2_sensitivity(tmp_path / "none.csv", naca, "airfoil", config=NACA_CFG)
    with pytest.raises(ValueError, match=r"marker must be one of \['airfoil', 'farfield'\], got 'wall'"):
        read_su2_sensitivity(NACA_ADJ, naca, "wall")
    with pytest.raises(ValueError, match="marker must be a marker name or a non-empty list"):
        read_su2_sensitivity(NACA_ADJ, naca, [])
    with pytest.raises(ValueError, match=r"field must be one of \['auto', 'vector', 'normal'\]"):
        read_su2_sensitivity(NACA_ADJ, naca, "airfoil", config=NACA_CFG, field="normals")
    with pytest.raises(ValueError, match=r"match must be one of"):
        read_su2_sensitivity(NACA_ADJ, naca, "airfoil", config=NACA_CFG, match="id")
    with pytest.raises(ValueError, match="tolerance must be a finite distance"):
        read_su2_sensitivity(NACA_ADJ, naca, "airfoil", config=NACA_CFG, tolerance=-1.0)
    with pytest.raises(TypeError, match="mesh must be a jaxmorph.io.Mesh or the path"):
        read_su2_sensitivity(NACA_ADJ, naca.points, "airfoil")
    with pytest.raises(ValueError, match="dFdx must have the shape of points"):
        write_sensitivity((np.zeros((3, 2)), np.zeros((3, 3))), tmp_path / "g.npz")
    with pytest.raises(ValueError, match="writes .npz, .npy or .csv"):
        write_sensitivity((np.zeros((3, 2)), np.zeros((3, 2))), tmp_path / "g.vtk")
    surface_only = Mesh(naca.points, {}, {"airfoil": naca.markers["airfoil"]})
    with pytest.raises(ValueError, match="no domain cell touches it, so the wall normals cannot be oriented"):
        wall_normals(surface_only, "airfoil")
    with pytest.raises(ValueError, match=r"wall normals need line elements in 2-D, got 'triangle'"):
        wall_normals(Mesh(naca.points, naca.cells, {"bad": {"triangle": naca.cells["triangle"][:2]}}), "bad")
