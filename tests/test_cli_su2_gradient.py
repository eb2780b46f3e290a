"""``jaxmorph gradient`` with an SU2 restart: the convention options, and the same dF/db as the library.

The model is the RAE 2822 wall of SU2's RANS mesh extruded along z: one ruled
B-spline face through the mesh's 192 AIRFOIL nodes at z = -0.5 and z = 0.5,
built here with cadquery as a user would.  The mesh's wall (2-D) is the case's
surface grid at z = 0.  The sensitivity is SU2's continuous-adjoint drag
restart, written by SU2 6, which stores ``Surface_Sensitivity`` as a density
per unit length (`jaxmorph/io/_su2_convention.py`).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from jaxmorph.cli import main

DATA = Path(__file__).parent / "data"
MESH = DATA / "mesh_RAE2822_turb.su2"
ADJOINT = DATA / "solution_adj_cd_rae2822.csv"
CONFIG = DATA / "contadj_rans_rae2822_keys.cfg"

CASE = """\
[model]
step = "skin.step"
repair = "none"

[[steps]]
kernel = "inverse_multiquadric"
sigma = 0.25
handles = [[0.1, 0.08, 0.0], [0.5, 0.1, 0.0], [0.1, -0.08, 0.0], [0.5, -0.08, 0.0]]
fixed = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]

[[dofs]]
name = "upper_le"
step = 0
handles = [0]
direction = "y"
scale = 0.01

[[dofs]]
name = "upper_mid"
step = 0
handles = [1]
direction = "y"
scale = 0.01

[[dofs]]
name = "lower_le"
step = 0
handles = [2]
direction = "y"
scale = 0.01

[[dofs]]
name = "lower_mid"
step = 0
handles = [3]
direction = "y"
scale = 0.01

[design]
b = [0.5, -0.3, 0.2, 0.4]

[grid]
surface = "mesh_RAE2822_turb.su2"
marker = "AIRFOIL"
"""


def _wall_loop(mesh) -> np.ndarray:
    wall = mesh.marker_nodes("AIRFOIL")
    nxt = {int(a): int(b) for a, b in mesh.markers["AIRFOIL"]["line"]}
    loop = [int(wall[np.argmax(mesh.points[wall, 0])])]  # from the trailing edge
    while nxt[loop[-1]] != loop[0]:
        loop.append(nxt[loop[-1]])
    return np.array(loop)


@pytest.fixture(scope="module")
def case_dir(tmp_path_factory):
    import cadquery as cq

    from jaxmorph.io import read_mesh

    folder = tmp_path_factory.mktemp("rae2822_case")
    mesh = read_mesh(MESH)
    p = mesh.points[_wall_loop(mesh)]

    def section(z):
        return cq.Edge.makeSpline([cq.Vector(x, y, z) for x, y in p] + [cq.Vector(p[0, 0], p[0, 1], z)])

    skin = cq.Shell.makeShell([cq.Face.makeRuledSurface(section(-0.5), section(0.5))])
    cq.exporters.export(cq.Workplane().add(skin), str(folder / "skin.step"))
    shutil.copy(MESH, folder)
    (folder / "case.toml").write_text(CASE)
    return folder


def _gradient(case: Path, out: Path, *options: str) -> np.ndarray:
    """dF/db written by ``jaxmorph gradient`` on the RAE 2822 restart."""
    from jaxmorph.cli._run import read_gradient

    assert main(["gradient", str(case), "--sensitivity", str(ADJOINT), "--out", str(out), "--quiet",
                 *options]) == 0
    return read_gradient(out)[1]


def test_cli_gradient_with_the_su2_config_equals_the_library_chain(case_dir, capsys):
    import jaxmorph as jm
    from jaxmorph.io import read_mesh, read_su2_sensitivity, read_surface_grid

    g_cli = _gradient(case_dir / "case.toml", case_dir / "gradient.csv", "--su2-config", str(CONFIG))
    printed = capsys.readouterr().out
    assert "Surface_Sensitivity read as density" in printed and "Conservative_1" in printed

    # the same chain through the public API, with the corrected dF/dx
    model = jm.read_step(case_dir / "skin.step")
    step = jm.MorphStep(handles=np.array([[0.1, 0.08, 0.0], [0.5, 0.1, 0.0], [0.1, -0.08, 0.0],
                                          [0.5, -0.08, 0.0]]), kernel="inverse_multiquadric", sigma=0.25,
                        fixed=np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    dofs = [jm.Dof(step=0, handles=[k], direction="y", scale=0.01) for k in range(4)]
    grid = read_surface_grid(MESH, marker="AIRFOIL")
    nodes = np.column_stack([grid.points, np.zeros(len(grid.points))])
    param = jm.Parameterization(model, jm.DesignSpace([step], dofs), surface_grid=nodes)
    indices, dFdx = read_su2_sensitivity(ADJOINT, read_mesh(MESH), "AIRFOIL", normal="density")
    order = np.argsort(grid.node_ids)
    rows = order[np.searchsorted(grid.node_ids[order], indices)]
    g3 = np.zeros_like(nodes)
    g3[rows, :2] = dFdx
    b = np.array([0.5, -0.3, 0.2, 0.4])
    g_lib = np.asarray(param.gradient(b, g3))
    np.testing.assert_allclose(g_cli, g_lib, rtol=1e-12, atol=1e-12 * np.abs(g_lib).max())

    # --normal density says the same; --normal integrated is the old, wrong reading (over 10x larger here)
    case = case_dir / "case.toml"
    np.testing.assert_array_equal(_gradient(case, case_dir / "density.csv", "--normal", "density"), g_cli)
    g_old = _gradient(case, case_dir / "integrated.csv", "--normal", "integrated")
    assert 10 < np.linalg.norm(g_old) / np.linalg.norm(g_cli) < 300


def test_cli_gradient_without_a_convention_is_a_clear_error(case_dir, capsys):
    out = case_dir / "refused.csv"
    assert main(["gradient", str(case_dir / "case.toml"), "--sensitivity", str(ADJOINT), "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "config=" in err and "normal='density'" in err and str(ADJOINT) in err
    assert not out.exists()


def test_case_file_gradient_keys(case_dir, capsys):
    from jaxmorph.cli._case import CaseError, load_case

    keyed = case_dir / "keyed.toml"
    keyed.write_text(CASE + f'\n[gradient]\nsu2_config = "{CONFIG.as_posix()}"\n')
    case = load_case(keyed)
    assert case.su2_config == CONFIG.resolve() and case.normal is None
    g_keyed = _gradient(keyed, case_dir / "keyed.csv")
    g_cli = _gradient(case_dir / "case.toml", case_dir / "keyed_cli.csv", "--su2-config", str(CONFIG))
    np.testing.assert_array_equal(g_keyed, g_cli)
    bad = case_dir / "bad.toml"
    bad.write_text(CASE + '\n[gradient]\nnormal = "area"\n')
    with pytest.raises(CaseError, match=r"gradient\.normal: must be one of \['density', 'integrated'\]"):
        load_case(bad)
    missing = case_dir / "missing.toml"
    missing.write_text(CASE + '\n[gradient]\nsu2_config = "nowhere.cfg"\n')
    with pytest.raises(CaseError, match=r"gradient\.su2_config: no such file"):
        load_case(missing)
    with pytest.raises(SystemExit) as exit_info:
        main(["gradient", str(case_dir / "case.toml"), "--sensitivity", str(ADJOINT), "--normal", "area"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'area'" in capsys.readouterr().err
