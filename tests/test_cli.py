"""The jaxmorph command line: info, demo, and the case-file commands morph, project, gradient, check.

The case-file commands run on a small case (the bundled lofted wing, 4 faces, a gmsh grid of
about 175 nodes, G0 repair, root held by a fixed-plane rule) built once for the module; the
commands share one `Parameterization` (and its compiled functions) within the process.  The
full demo (the wing-body) runs in CI (``.ci/run``), not here: its pieces run here on the small
case (`run_demo(case_file=...)`), and its case file is loaded and checked.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxmorph.cli import main

DATA = Path(__file__).parent / "data"


def test_info_on_real_files(capsys):
    # continuity on the wing's two seams (it runs op by op: the U-bend's 12 edges took 7 s more;
    # test_step checks continuity() on the U-bend itself)
    assert main(["info", str(DATA / "simple_wing.stp")]) == 0
    out = capsys.readouterr().out
    assert "unit: ft" in out
    assert "continuity over 2 shared edges: max G0 gap" in out
    assert main(["info", str(DATA / "ubend2.stp"), "--no-continuity"]) == 0
    out = capsys.readouterr().out
    assert "faces: 4   edges: 12   vertices: 8" in out
    assert "unit: mm" in out
    assert "8x3" in out  # degree 8 x 3 B-spline faces
    assert "max G0 gap" not in out


def test_info_errors_name_the_file(tmp_path, capsys):
    missing = tmp_path / "nope.step"
    assert main(["info", str(missing)]) == 2
    assert "nope.step" in capsys.readouterr().err
    text = tmp_path / "notes.step"
    text.write_text("this is not a STEP file\n")
    assert main(["info", str(text)]) == 2
    assert "notes.step" in capsys.readouterr().err


def test_demo_into_an_existing_file_is_a_clear_error(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("x")
    assert main(["demo", "--out", str(target), "--quiet"]) == 2
    assert "taken" in capsys.readouterr().err
    assert target.read_text() == "x"


def test_no_command_prints_help(capsys):
    assert main([]) == 2
    assert "demo" in capsys.readouterr().out


def test_console_script_is_installed():
    exe = shutil.which("jaxmorph")
    cmd = [exe] if exe else [sys.executable, "-m", "jaxmorph.cli"]
    out = subprocess.run(cmd + ["--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "info" in out.stdout and "demo" in out.stdout


# -- case files ------------------------------------------------------------------------------------

SMALL_CASE = """\
# a small case: the bundled wing, root held, tip moved; no repair (cheap to compile), so the
# planar tip cap does not follow the tip section: a G0 gap there
[model]
step = "wing.step"
deformable = "all"
repair = "none"

[[steps]]
kernel = "inverse_multiquadric"
sigma = 2.4
handles = [[0.5, 2.4, 0.3],
           [0.5, 2.4, -0.3]]
fixed = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.0, 0.08], [0.3, 0.0, -0.05], [0.7, 0.0, 0.04],
         [0.7, 0.0, -0.02]]

[[dofs]]
name = "tip_z"
step = 0
handles = [0, 1]
direction = "z"
scale = 0.05

[[dofs]]
name = "tip_x"
step = 0
handles = [0]
direction = [1, 0, 0]
scale = 0.05
lower = -2
upper = 2

[design]
b = [1.0, -0.5]

[grid]
surface = "surface.vtu"

[outputs]
dir = "out"

[check]
tolerance = 1e-5
g0_tolerance = 1e-3
"""


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A folder with the small case: case.toml, wing.step (the bundled wing), surface.vtu (gmsh)."""
    import grid_cases

    from jaxmorph.cli._demo import bundled_model
    from jaxmorph.io import Mesh, write_mesh

    folder = tmp_path_factory.mktemp("case")
    shutil.copy(bundled_model(), folder / "wing.step")
    mesh = grid_cases.gmsh_surface_mesh(folder / "wing.step", 0.2)
    write_mesh(Mesh(mesh.nodes, {"triangle": mesh.triangles}), folder / "surface.vtu")
    np.save(folder / "inside_a_face.npy", mesh.dim == 2)
    (folder / "case.toml").write_text(SMALL_CASE)
    return folder


def _line_of(text: str, start: str) -> int:
    """1-based number of the first line of ``text`` that starts with ``start`` (found independently)."""
    return next(i for i, line in enumerate(text.splitlines(), 1) if line.startswith(start))


def _broken(small, tmp_path, old: str, new: str) -> tuple[Path, str]:
    assert old in SMALL_CASE
    text = SMALL_CASE.replace(old, new, 1)
    for name in ("wing.step", "surface.vtu"):
        (tmp_path / name).symlink_to(small / name)
    path = tmp_path / "case.toml"
    path.write_text(text)
    return path, text


@pytest.mark.parametrize("old, new, key, line_start, words", [
    # a missing key: the line of its table
    ('kernel = "inverse_multiquadric"\n', "", "steps[0].kernel", "[[steps]]", "missing"),
    # wrong types
    ("sigma = 2.4", 'sigma = "wide"', "steps[0].sigma", "sigma =", "finite number"),
    ("scale = 0.05\nlower", "scale = [0.05]\nlower", "dofs[1].scale", "scale = [0.05]", "number"),
    ("[0.5, 2.4, -0.3]]", "[0.5, 2.4]]", "steps[0].handles[1]", "           [0.5, 2.4]]", "3 numbers"),
    # a face that is not in the model
    ('deformable = "all"', "deformable = [0, 7]", "model.deformable[1]", "deformable =", "out of range"),
    # an unknown kernel, an unknown key, a handle and a direction out of range
    ('"inverse_multiquadric"', '"gaussian_bump"', "steps[0].kernel", "kernel =", "gaussian_bump"),
    ("sigma = 2.4", "sigma = 2.4\nsigmas = 3", "steps[0].sigmas", "sigmas =", "unknown key"),
    ("handles = [0]\n", "handles = [0, 2]\n", "dofs[1].handles", "handles = [0, 2]", "out of range"),
    ('direction = "z"', 'direction = "up"', "dofs[0].direction", 'direction = "up"', "must be one of"),
    ('deformable = "all"', 'deformable = "all"\ng0_gamma = "all"', "model.g0_gamma", "g0_gamma =",
     "must be one of"),
    ('repair = "none"', 'repair = "none"\ng0_lead = [1]', "model.g0_lead", "g0_lead =", "need a repair"),
    ('deformable = "all"\nrepair = "none"', 'deformable = [0, 1]\nrepair = "g0"\ng0_lead = [1, 2]',
     "model.g0_lead", "g0_lead =", "faces [2] are not deformable"),
    ('repair = "none"', 'repair = "g0"\ng0_lead = [1, 99]', "model.g0_lead[1]", "g0_lead =", "out of range"),
    # a design vector of the wrong length, and one outside its bounds
    ("b = [1.0, -0.5]", "b = [1.0]", "design.b", "b =", "2 design variables"),
    ("b = [1.0, -0.5]", "b = [1.0, -5.0]", "design.b", "b =", "outside"),
    # a cache or an output on top of an input
    ('surface = "surface.vtu"', 'surface = "surface.vtu"\ncache = "wing.step"', "grid.cache", "cache =",
     "not an input"),
    ('dir = "out"', 'dir = "."\nstep = "wing.step"  # over the input', "outputs.step",
     'step = "wing.step"  #', "input"),
])
def test_case_errors_name_the_key_and_its_line(small, tmp_path, capsys, old, new, key, line_start, words):
    from jaxmorph.cli._case import CaseError, load_case

    path, text = _broken(small, tmp_path, old, new)
    with pytest.raises(CaseError) as info:
        load_case(path)
    message = str(info.value)
    assert message.startswith(f"{path}:{_line_of(text, line_start)}: {key}: "), message
    assert words in message
    # the command line: exit status 2 and the same message
    assert main(["morph", str(path), "--quiet"]) == 2
    assert f"{path}:{_line_of(text, line_start)}: {key}:" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_case_syntax_and_file_errors(small, tmp_path):
    from jaxmorph.cli._case import CaseError, load_case

    path, text = _broken(small, tmp_path, "sigma = 2.4", "sigma = = 2.4")
    with pytest.raises(CaseError) as info:
        load_case(path)
    assert str(info.value).startswith(f"{path}:{_line_of(text, 'sigma = = 2.4')}: not valid TOML: ")
    path.write_text(SMALL_CASE.replace('"wing.step"', '"missing.step"'))
    with pytest.raises(CaseError) as info:
        load_case(path)
    assert str(info.value).startswith(f"{path}:{_line_of(SMALL_CASE, 'step =')}: model.step: no such file: ")
    with pytest.raises(FileNotFoundError, match="nothere.toml"):
        load_case(tmp_path / "nothere.toml")


def test_bundled_demo_case_loads():
    from jaxmorph.cli._case import load_case
    from jaxmorph.cli._demo import bundled_case

    case = load_case(bundled_case(), out_dir="somewhere")
    assert case.fixed == (0,) and case.deformable == (1, 2, 3)
    assert [s.n_handles for s in case.steps] == [1, 4]
    assert case.dof_names[:2] == ["tip_x", "tip_z"]
    assert case.surface.is_file() and case.surface.stat().st_size < 1_000_000
    assert case.model_step.stat().st_size < 1_000_000
    assert case.outputs["dir"].name == "somewhere"


def test_g0_gamma_reaches_the_repair(small, tmp_path):
    from jaxmorph.cli._case import load_case
    from jaxmorph.cli._run import _build

    assert load_case(small / "case.toml").g0_gamma == "auto"  # G0Repair's default (issue 19)
    path, _ = _broken(small, tmp_path, 'repair = "none"', 'repair = "g0"\ng0_gamma = "Weighted"')
    case = load_case(path)
    assert case.g0_gamma == "weighted"
    assert _build(case, None, cache=False).g0.gamma == "weighted"


def test_g0_lead_reaches_the_repair(tmp_path):
    """``model.g0_lead`` becomes `G0Repair`'s ``lead`` (the filleted box's trimmed top and bottom)."""
    from models import filleted_box

    from jaxmorph.cli._case import load_case
    from jaxmorph.cli._run import _build
    from jaxmorph.io import brep_from_occ, write_step

    write_step(brep_from_occ(filleted_box().wrapped, name="filleted box"), tmp_path / "box.step")
    grid = SMALL_CASE.index("[grid]")
    text = SMALL_CASE[:grid] + SMALL_CASE[SMALL_CASE.index("[outputs]"):]
    text = text.replace('step = "wing.step"', 'step = "box.step"')
    text = text.replace('repair = "none"', 'repair = "g0"\ng0_lead = [1, 4]')
    (tmp_path / "case.toml").write_text(text)
    case = load_case(tmp_path / "case.toml")
    assert case.g0_lead == (1, 4)
    assert _build(case, None, cache=False).g0.lead.faces == (1, 4)


def test_fixed_plane_holds_the_control_points_on_it(small, tmp_path):
    from jaxmorph.cli._case import load_case
    from jaxmorph.io import read_step

    path, _ = _broken(small, tmp_path, "fixed = [[0.0, 0.0, 0.0]",
                      "fixed_plane = { point = [0, 0, 0], normal = [0, 2, 0] }\nfixed_old = [[0.0, 0.0, 0.0]")
    old = ("fixed_old = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.0, 0.08], [0.3, 0.0, -0.05], "
           "[0.7, 0.0, 0.04],\n         [0.7, 0.0, -0.02]]\n")
    assert old in path.read_text()
    path.write_text(path.read_text().replace(old, ""))
    fixed = np.asarray(load_case(path).steps[0].fixed)
    brep = read_step(small / "wing.step")  # every face and edge control point with y = 0
    pts = np.concatenate([np.asarray(f.surface.control_points).reshape(-1, 3) for f in brep.faces]
                         + [np.asarray(e.curve.control_points) for e in brep.edges if e.curve is not None])
    expected = np.unique(pts[np.abs(pts[:, 1]) <= 1e-9 * np.linalg.norm(np.ptp(pts, axis=0))], axis=0)
    assert fixed.shape == expected.shape and fixed.shape[0] > 20
    np.testing.assert_array_equal(np.unique(fixed, axis=0), expected)


def _occ_distances(step_path: Path, points: np.ndarray) -> np.ndarray:
    """Distance of each point to the shape in a STEP file, by OCC (BRepExtrema)."""
    from occ_reference import occ_read_step
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
    from OCP.BRepExtrema import BRepExtrema_DistShapeShape
    from OCP.gp import gp_Pnt

    shape = occ_read_step(step_path)
    out = np.empty(len(points))
    for i, p in enumerate(points):
        ds = BRepExtrema_DistShapeShape(BRepBuilderAPI_MakeVertex(gp_Pnt(*map(float, p))).Vertex(), shape)
        out[i] = ds.Value()
    return out


@pytest.fixture(scope="module")
def demo_run(small):
    """The demo's machinery (morph + picture + report) on the small case, once."""
    from jaxmorph.cli._demo import run_demo

    out = small / "out"
    return out, run_demo(out, progress=False, case_file=small / "case.toml")


def test_demo_pieces_on_the_small_case(small, demo_run):
    from jaxmorph.io import check_step, read_mesh

    out, report = demo_run
    step = out / "morphed.step"
    check = check_step(step)
    assert check.valid and check.free_edges == 0 and check.counts == report["step_check"]["reference_counts"]
    assert report["step_check"]["valid"] is True
    c = {k: v["max_g0_relative"] for k, v in report["continuity"].items()}
    assert c["reference"] <= 1e-9 and c["morphed_before_repair"] > 1e-5  # the open tip cap
    assert c["repaired"] == c["morphed_before_repair"]  # repair = "none"
    # the updated grid: the same cells, its nodes on the morphed STEP model (OCC's distance)
    reference, moved = read_mesh(small / "surface.vtu"), read_mesh(out / "surface.vtu")
    np.testing.assert_array_equal(moved.cells["triangle"], reference.cells["triangle"])
    assert np.abs(moved.points - reference.points).max() > 1e-3  # it moved ...
    # ... and stays on the model; nodes on edges (gmsh's classification) lie between the faces
    # there, which the morph (without repair) opened by up to the G0 gap
    distance = _occ_distances(step, moved.points)
    diagonal = float(np.linalg.norm(np.ptp(reference.points, axis=0)))
    inside = np.load(small / "inside_a_face.npy")
    assert inside.sum() > 50 and distance[inside].max() <= 1e-9 * diagonal
    assert distance.max() <= report["continuity"]["repaired"]["max_g0"]
    # the displacement as point fields for ParaView, equal to the nodes' motion
    fields = moved.point_data
    assert {"displacement", "displacement_magnitude"} <= set(fields)
    np.testing.assert_array_equal(fields["displacement"], moved.points - reference.points)
    np.testing.assert_array_equal(fields["displacement_magnitude"],
                                  np.linalg.norm(moved.points - reference.points, axis=1))
    assert (out / "before_after.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "report.json").read_text())["outputs"]["picture"].endswith("before_after.png")
    assert (out / "surface_projection.npz").is_file() and report["grid"]["cache_reused"] is False
    assert set(report["timings_s"]) >= {"setup_s", "morph_s", "continuity_s"}
    assert not list(out.glob("*.tmp")) and not list(out.glob(".*"))


def test_profile_splits_trace_and_compile_by_stage():
    """`Stages(profile=True)` (jaxmorph demo --profile): JAX's trace and compile land in their stage."""
    import jax
    import jax.numpy as jnp

    from jaxmorph.cli._run import Stages

    fn = jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0)
    with Stages("test", 2, enabled=False, profile=True) as stage:
        with stage("first_s", "first call"):
            fn(jnp.arange(7.0)).block_until_ready()
        with stage("again_s", "second call, same shape"):
            fn(jnp.arange(7.0)).block_until_ready()
    rows = stage.clock.by_stage(stage.timings)
    assert rows["first_s"]["trace_n"] >= 1 and rows["first_s"]["compile_n"] >= 1
    assert rows["again_s"]["trace_n"] == rows["again_s"]["compile_n"] == 0
    assert rows["first_s"]["run_s"] >= 0
    text = stage.clock.table(stage.timings)
    assert "first_s" in text and "costliest compiles" in text
    before = len(stage.clock.records)
    fn(jnp.arange(8.0)).block_until_ready()  # after the block: the listeners are gone
    assert len(stage.clock.records) == before


def test_node_fields_with_a_sensitivity():
    """dF/dx and its normal component beside the displacement (NumPy only, nothing compiled)."""
    from jaxmorph.cli._run import Grids, node_fields, node_normals

    # two triangles of the plane z = 0, wound counter-clockwise seen from +z
    reference = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]])
    cells = {"triangle": np.array([[0, 1, 2], [0, 2, 3]])}
    grids = Grids(reference, cells, None, None, "wall")
    moved = reference + [0.0, 0.0, 0.25]
    normals = node_normals(moved, cells)
    np.testing.assert_allclose(normals[:4], np.tile([0.0, 0, 1], (4, 1)))
    assert not normals[4].any()  # in no cell
    dfdx = np.arange(15, dtype=float).reshape(5, 3)
    f = node_fields(grids, moved, dfdx)
    np.testing.assert_array_equal(f["displacement"], moved - reference)
    np.testing.assert_array_equal(f["dFdx"], dfdx)
    np.testing.assert_allclose(f["dFdx_normal"], np.r_[dfdx[:4, 2], 0.0])
    with pytest.raises(ValueError, match="dfdx"):
        node_fields(grids, moved, dfdx[:3])


def test_morph_writes_outputs_and_reuses_the_cache(small, demo_run, capsys):
    from jaxmorph.io import check_step

    out = demo_run[0]  # the case's own output folder: the demo ran there
    before = (out / "surface_projection.npz").stat().st_mtime_ns
    step_before = (small / "wing.step").read_bytes()
    assert main(["morph", str(small / "case.toml"), "--quiet"]) == 0
    assert "projection cache reused" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert report["grid"]["cache_reused"] is True
    assert (out / "surface_projection.npz").stat().st_mtime_ns == before
    assert check_step(out / "morphed.step").valid
    assert (small / "wing.step").read_bytes() == step_before  # the input is untouched
    # an output folder that is a file is refused
    (small / "taken").write_text("x")
    assert main(["morph", str(small / "case.toml"), "--out-dir", str(small / "taken"), "--quiet"]) == 2
    assert (small / "taken").read_text() == "x"


def test_check_exit_codes(small, demo_run, capsys):
    case = str(small / "case.toml")
    assert main(["check", case, "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "largest relative error" in out and "tip_x" in out and "continuity" in out
    # the same check with a tolerance no finite difference meets
    assert main(["check", case, "--quiet", "--tolerance", "1e-15", "--dofs", "0"]) == 1
    assert "FAILED" in capsys.readouterr().out
    # a continuity tolerance the repaired model does not meet
    assert main(["check", case, "--quiet", "--g0-tolerance", "1e-6", "--dofs", "1"]) == 1
    text = capsys.readouterr().out
    assert "continuity: largest G0 gap" in text and "FAILED" in text
    assert main(["check", case, "--quiet", "--dofs", "5"]) == 2


def test_gradient_is_the_transposed_jacobian_product(small, demo_run, tmp_path, capsys):
    from jaxmorph.cli._case import load_case
    from jaxmorph.cli._run import build, read_gradient
    from jaxmorph.io import read_mesh, write_sensitivity

    nodes = read_mesh(small / "surface.vtu").points
    g = np.random.default_rng(3).normal(size=nodes.shape)
    sens = tmp_path / "dFdx.csv"
    write_sensitivity((nodes, g), sens)
    out = tmp_path / "dFdb.csv"
    assert main(["gradient", str(small / "case.toml"), "--sensitivity", str(sens), "--out", str(out),
                 "--quiet"]) == 0
    assert "tip_z" in capsys.readouterr().out
    names, dFdb = read_gradient(out)
    assert names == ["tip_z", "tip_x"]
    case = load_case(small / "case.toml")
    param = build(case)
    J = np.asarray(param.jacobian(case.b))  # (N, 3, n_dof), jax.jacfwd
    np.testing.assert_allclose(dFdb, np.einsum("nd,ndk->k", g, J), rtol=1e-12, atol=0)
    np.testing.assert_allclose(dFdb, np.asarray(param.gradient(case.b, g)), rtol=1e-12, atol=0)
    # and by central differences of F(b) = sum(g * x(b))
    h = 1e-5
    fd = [(np.sum(g * np.asarray(param.surface_nodes(case.b + h * e)))
           - np.sum(g * np.asarray(param.surface_nodes(case.b - h * e)))) / (2 * h) for e in np.eye(2)]
    np.testing.assert_allclose(dFdb, fd, rtol=1e-6)
    # JSON output; a .npz sensitivity with node indices; never over an input
    out_json = tmp_path / "dFdb.json"
    write_sensitivity((nodes, g), tmp_path / "dFdx.npz", indices=np.arange(len(nodes)))
    assert main(["gradient", str(small / "case.toml"), "--sensitivity", str(tmp_path / "dFdx.npz"),
                 "--out", str(out_json), "--quiet"]) == 0
    np.testing.assert_allclose(read_gradient(out_json)[1], dFdb, rtol=1e-13)
    # an SU2 surface_adjoint.csv (PointID = the node's number in the grid file, shuffled rows)
    su2 = tmp_path / "surface_adjoint.csv"
    rows = np.random.default_rng(4).permutation(len(nodes))
    su2.write_text('"PointID","x","y","z","Sensitivity_x","Sensitivity_y","Sensitivity_z"\n' + "".join(
        f"{i}," + ",".join(f"{v:.17g}" for v in (*nodes[i], *g[i])) + "\n" for i in rows))
    assert main(["gradient", str(small / "case.toml"), "--sensitivity", str(su2), "--out",
                 str(tmp_path / "su2.csv"), "--quiet"]) == 0
    np.testing.assert_allclose(read_gradient(tmp_path / "su2.csv")[1], dFdb, rtol=1e-13)
    before = sens.read_bytes()
    assert main(["gradient", str(small / "case.toml"), "--sensitivity", str(sens), "--out", str(sens),
                 "--quiet"]) == 2
    assert "input" in capsys.readouterr().err and sens.read_bytes() == before


def test_project_reuses_a_valid_cache_and_refuses_a_stale_one(small, demo_run, tmp_path, capsys):
    from jaxmorph.io import Mesh, read_mesh, write_mesh

    # a case whose grid differs from the small case's by 1e-9 of the nodes, with that case's cache
    (tmp_path / "wing.step").symlink_to(small / "wing.step")
    mesh = read_mesh(small / "surface.vtu")
    write_mesh(Mesh(mesh.points * (1 + 1e-12), mesh.cells), tmp_path / "surface.vtu")
    (tmp_path / "case.toml").write_text(SMALL_CASE)
    (tmp_path / "out").mkdir()
    cache = tmp_path / "out" / "surface_projection.npz"
    shutil.copy(demo_run[0] / "surface_projection.npz", cache)
    stale = cache.read_bytes()
    assert main(["morph", str(tmp_path / "case.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "stale" in err and "other nodes" in err and "jaxmorph project" in err
    assert main(["project", str(tmp_path / "case.toml"), "--quiet"]) == 2
    assert cache.read_bytes() == stale and not (tmp_path / "out" / "morphed.step").exists()
    assert main(["project", str(tmp_path / "case.toml"), "--quiet", "--force"]) == 0
    assert "written" in capsys.readouterr().out and cache.read_bytes() != stale
    written = cache.stat().st_mtime_ns
    assert main(["project", str(tmp_path / "case.toml"), "--quiet"]) == 0
    assert "valid, reused" in capsys.readouterr().out and cache.stat().st_mtime_ns == written


def test_volume_grid_follows_the_wall(small, tmp_path):
    from scipy.spatial import Delaunay

    from jaxmorph.io import Mesh, read_mesh, write_mesh

    # a volume "grid": the surface nodes first (the wall marker's triangles), then points around
    surface = read_mesh(small / "surface.vtu")
    n = len(surface.points)
    rng = np.random.default_rng(0)
    lo, hi = surface.points.min(0) - 0.5, surface.points.max(0) + 0.5
    points = np.concatenate([surface.points, lo + (hi - lo) * rng.random((100, 3))])
    write_mesh(Mesh(points, {"tetra": Delaunay(points).simplices.astype(np.int64)},
                    {"wall": {"triangle": surface.cells["triangle"]}}), tmp_path / "volume.vtu")
    (tmp_path / "wing.step").symlink_to(small / "wing.step")
    text = SMALL_CASE.replace('surface = "surface.vtu"', 'volume = "volume.vtu"\nvolume_marker = "wall"')
    (tmp_path / "case.toml").write_text(text)
    before = (tmp_path / "volume.vtu").read_bytes()
    assert main(["morph", str(tmp_path / "case.toml"), "--quiet"]) == 0
    volume, wall = read_mesh(tmp_path / "out" / "volume.vtu"), read_mesh(tmp_path / "out" / "surface.vtu")
    np.testing.assert_allclose(volume.points[:n], wall.points, rtol=0, atol=1e-13)
    moved = np.linalg.norm(volume.points - points, axis=1)
    assert moved[:n].max() > 1e-2 and 0 < moved[n:].max() < moved[:n].max()
    np.testing.assert_array_equal(volume.markers["wall"]["triangle"], surface.cells["triangle"])
    assert (tmp_path / "volume.vtu").read_bytes() == before
