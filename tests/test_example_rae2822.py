"""The RAE 2822 case example (``examples/rae2822/rae2822_case.py --quick``) against independent references.

* the morphed SU2 mesh read back by meshio (not jaxmorph's reader): the same
  cells, boundary lines and marker tags as the input file, the example's
  volume nodes; its wall nodes on the morphed curves by OpenCASCADE's point
  projection;
* the curves' STEP files read back by OpenCASCADE and evaluated there,
  against SciPy B-splines of the control points written next to them;
* the two-step morph rebuilt with `scipy.interpolate.RBFInterpolator`: the
  passive step-2 handles are step 1's displacement field at the reference
  step-2 handles, and the final control points follow step 2 trained there;
* NeuralFoil: the example's Kulfan route (its own least-squares matrix)
  against a closed-TE fit built from AeroSandbox's ``KulfanAirfoil`` shape
  functions fed to NeuralFoil's ``get_aero_from_kulfan_parameters`` (and
  against ``get_aero_from_coordinates`` where AeroSandbox's fit closes the
  TE itself); the chained gradients against central differences of that
  whole chain b -> coordinates -> Kulfan fit -> NeuralFoil; the constraints
  at the optimum, with the area from dense SciPy samples.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from example_loader import load_example
from scipy.interpolate import BSpline, RBFInterpolator

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples/rae2822/rae2822_case.py"
MESH = ROOT / "tests/data/mesh_RAE2822_turb.su2"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    module = load_example(EXAMPLE)
    out = tmp_path_factory.mktemp("rae2822-case")
    parts = ["fit", "two_step", "mesh"]
    if importlib.util.find_spec("neuralfoil") is not None:
        parts.append("slsqp")
    results = module.main(["--out", str(out), "--quick", "--parts", ",".join(parts)])
    return module, results, out


def _bspline(c: dict) -> BSpline:
    return BSpline(np.asarray(c["knots"]), np.asarray(c["control_points"]), c["degree"])


def test_writes_its_files(run):
    _, results, out = run
    report = json.loads((out / "report.json").read_text())
    assert report == json.loads(json.dumps(results.report))
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.startswith(".")]  # no temporary files left
    assert sorted(report["files"] + ["report.json"]) == names
    for name in names:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fit = report["fit"]
    assert fit["10_control_points_per_side"]["dat_points_max_distance"] < 2e-3
    assert fit["mesh_wall_nodes"]["count"] == 192


def test_curve_step_files_match_their_control_points(run):
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_Reader
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    _, _, out = run
    for stem in ("rae2822_reference", "rae2822_two_step"):
        reader = STEPControl_Reader()
        assert reader.ReadFile(str(out / f"{stem}.step")) == IFSelect_RetDone
        reader.TransferRoots()
        explorer = TopExp_Explorer(reader.OneShape(), TopAbs_EDGE)
        edges = []
        while explorer.More():
            edges.append(TopoDS.Edge_s(explorer.Current()))
            explorer.Next()
        curves = json.loads((out / f"{stem}_curves.json").read_text())
        assert len(edges) == 2
        for edge, side in zip(edges, ("upper", "lower")):
            curve = BRepAdaptor_Curve(edge)
            first, last = curve.FirstParameter(), curve.LastParameter()
            t = np.linspace(first, last, 101)
            occ = np.array([[curve.Value(x).X(), curve.Value(x).Y(), curve.Value(x).Z()] for x in t])
            ref = _bspline(curves[side])(np.linspace(0.0, 1.0, 101))
            assert (first, last) == (0.0, 1.0)
            np.testing.assert_allclose(occ[:, :2], ref, atol=1e-7)  # STEP's default write precision
            assert np.abs(occ[:, 2]).max() == 0.0


def test_passive_handles_are_step_one_field_at_the_step_two_handles(run):
    module, results, _ = run
    design, morph = results.design, results.two_step
    step1, step2 = design.morph.steps
    d1, d2 = morph["displacements"]
    h1, h2 = morph["handles"]
    fixed = np.asarray(module.ENDS)

    assert step1.kernel == "inverse_multiquadric" and step2.kernel == "wendland_c2"
    first = RBFInterpolator(np.vstack([np.asarray(step1.handles), fixed]),
                            np.vstack([d1, np.zeros_like(fixed)]), kernel="inverse_multiquadric",
                            epsilon=1.0 / float(step1.sigma), degree=-1)
    reference = np.asarray(step2.handles)
    np.testing.assert_allclose(np.asarray(h2.passive), reference + first(reference), atol=1e-12)
    np.testing.assert_allclose(np.asarray(h2.final), np.asarray(h2.passive) + d2, atol=1e-15)
    assert np.abs(first(fixed)).max() < 1e-12  # LE and TE stay
    # step 2 (Wendland C2, compact) by hand, trained at the passive positions, on the step-1 points
    moved = np.concatenate([np.asarray(c.control_points) for c in morph["after_step1"]])
    original = np.concatenate([np.asarray(c.control_points) for c in results.airfoil.curves()])
    np.testing.assert_allclose(moved, original + first(original), atol=1e-12)
    centres = np.vstack([np.asarray(h2.passive), fixed])
    values = np.vstack([d2, np.zeros_like(fixed)])
    r = np.linalg.norm(centres[:, None] - centres[None], axis=-1) / float(step2.sigma)
    phi = np.clip(1 - r, 0, None) ** 4 * (1 + 4 * r)
    weights = np.linalg.solve(phi, values)
    r = np.linalg.norm(moved[:, None] - centres[None], axis=-1) / float(step2.sigma)
    second = (np.clip(1 - r, 0, None) ** 4 * (1 + 4 * r)) @ weights
    final = np.concatenate([np.asarray(c.control_points) for c in morph["final"]])
    np.testing.assert_allclose(final, moved + second, atol=1e-12)
    assert np.abs(second).max() > 5e-3 and np.abs(first(original)).max() > 5e-3  # both steps act


def test_morphed_su2_mesh_read_by_meshio(run):
    import meshio
    from OCP.Geom2dAPI import Geom2dAPI_ProjectPointOnCurve
    from OCP.gp import gp_Pnt2d

    from jaxmorph.io import curve_to_occ, read_surface_grid

    module, results, out = run
    report = results.report["mesh"]
    reference = meshio.read(MESH)
    morphed = meshio.read(out / "rae2822_morphed.su2")
    types = ["triangle", "quad", "line"]
    assert [c.type for c in morphed.cells] == [c.type for c in reference.cells] == types
    for a, b in zip(morphed.cells, reference.cells):
        assert np.array_equal(a.data, b.data)
    for a, b in zip(morphed.cell_data["su2:tag"], reference.cell_data["su2:tag"]):
        assert np.array_equal(a, b)
    b = np.asarray(module.TWO_STEP_B)
    points = np.asarray(results.mesh_param.volume_nodes(b))
    np.testing.assert_allclose(morphed.points, points, rtol=0, atol=1e-14)
    assert report["quality"]["inverted"] == 0 and report["quality"]["min_area_ratio"] > 0.5
    # the AIRFOIL nodes (ids from the input file) lie on the morphed curves: OCC's projection
    ids = read_surface_grid(MESH, marker="AIRFOIL").node_ids
    lines = reference.cells[2].data[reference.cell_data["su2:tag"][2] == 1]
    assert np.array_equal(np.unique(lines), np.sort(ids))
    curves = [curve_to_occ(c) for c in results.mesh_param.curves(b)]
    moved = morphed.points[ids]
    distance = []
    for p in moved:
        d = []
        for c in curves:
            projection = Geom2dAPI_ProjectPointOnCurve(gp_Pnt2d(*p), c)
            d.append(projection.LowerDistance() if projection.NbPoints() else np.inf)
        ends = [np.linalg.norm(p - e) for e in module.ENDS]  # projections at the curve ends
        distance.append(min(d + ends))
    assert max(distance) < 1e-10
    assert np.linalg.norm(moved - reference.points[ids], axis=1).max() > 0.01  # a real morph


# -- NeuralFoil -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def neuralfoil(run):
    nf = pytest.importorskip("neuralfoil")
    return nf


_KULFAN: dict = {}


def _kulfan_reference(xy: np.ndarray) -> np.ndarray:
    """Closed-TE Kulfan fit of Selig-ordered points: least squares on AeroSandbox's own shape functions.

    Column j is the y of `aerosandbox.KulfanAirfoil` with parameter j set to 1 (lower weights,
    upper weights, LE weight; TE thickness 0) at the points' x: the CST shape is linear in its
    parameters, so this is the fit, built without the example's matrix.
    """
    import aerosandbox as asb

    x = xy[:, 0]
    key = x.tobytes()
    if key not in _KULFAN:
        le = int(np.argmin(x))
        columns = []
        for e in np.eye(17):
            af = asb.KulfanAirfoil(lower_weights=e[:8], upper_weights=e[8:16], leading_edge_weight=e[16],
                                   TE_thickness=0.0)
            columns.append(np.concatenate([af.upper_coordinates(x[:le + 1])[:, 1],
                                           af.lower_coordinates(x[le + 1:])[:, 1]]))
        _KULFAN[key] = np.linalg.pinv(np.column_stack(columns))
    return _KULFAN[key] @ xy[:, 1]


def _aero(nf, f, xy):
    """C_L, C_d, C_m, confidence from NeuralFoil's public Kulfan entry point, on the reference fit."""
    k = _kulfan_reference(np.asarray(xy))
    r = nf.get_aero_from_kulfan_parameters(
        {"lower_weights": k[:8], "upper_weights": k[8:16], "leading_edge_weight": k[16], "TE_thickness": 0.0},
        alpha=f["alpha_deg"], Re=f["Re"], n_crit=f["n_crit"], xtr_upper=f["xtr_upper"],
        xtr_lower=f["xtr_lower"], model_size=f["model_size"])
    return np.array([r["CL"][0], r["CD"][0], r["CM"][0], r["analysis_confidence"][0]])


def test_kulfan_route_is_neuralfoils(run, neuralfoil):
    from aerosandbox.geometry.airfoil.airfoil_families import get_kulfan_parameters

    _, results, _ = run
    f = results.report["slsqp"]["flow"]
    for name, problem in results.problems.items():
        for b in (np.zeros(problem.param.size), np.asarray(results.report["slsqp"]["runs"][name]["b"])):
            xy, _ = problem.study.evaluate(b)
            ours, _ = problem.nf(xy, gradient=False)
            np.testing.assert_allclose(ours, _aero(neuralfoil, f, xy), rtol=1e-10, atol=1e-12)
            # where AeroSandbox's own fit closes the TE too, NeuralFoil's coordinate route agrees
            if get_kulfan_parameters(xy, normalize_coordinates=False)["TE_thickness"] == 0:
                r = neuralfoil.get_aero_from_coordinates(xy, alpha=f["alpha_deg"], Re=f["Re"],
                                                         n_crit=f["n_crit"], model_size=f["model_size"])
                np.testing.assert_allclose(ours[:3], [r["CL"][0], r["CD"][0], r["CM"][0]], rtol=1e-10)


def test_chained_gradients_match_central_differences_of_the_whole_chain(run, neuralfoil):
    _, results, _ = run
    f = results.report["slsqp"]["flow"]
    for name, problem in results.problems.items():
        b = np.asarray(results.report["slsqp"]["runs"][name]["b"])
        _, grads = problem.values(b)
        h = 1e-4  # 1e-6 chord of control-point / handle travel
        fd = []
        for e in np.eye(b.size):
            plus = _aero(neuralfoil, f, problem.study.evaluate(b + h * e)[0])
            minus = _aero(neuralfoil, f, problem.study.evaluate(b - h * e)[0])
            fd.append((plus - minus) / (2 * h))
        fd = np.array(fd).T  # (4, n_dof): C_L, C_d, C_m, confidence
        for k, what in enumerate(("C_L", "C_d", "C_m", "confidence")):
            scale = np.abs(fd[k]).max()
            assert scale > 0, (name, what)
            assert np.abs(grads[k] - fd[k]).max() <= 1e-5 * scale, (name, what, grads[k], fd[k])
        # and the objective SLSQP saw is C_d / C_d0 with that gradient
        _, g = problem.objective(b)
        assert g == pytest.approx(fd[1] / problem.reference[1], rel=1e-5, abs=1e-5 * np.abs(g).max())


def _dense_area(curves) -> float:
    s = np.linspace(0.0, 1.0, 20001)
    upper, lower = (BSpline(np.asarray(c.knots), np.asarray(c.control_points), c.degree)(s) for c in curves)
    loop = np.vstack([upper, lower[::-1]])
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_constraints_hold_at_the_optimum(run, neuralfoil):
    module, results, _ = run
    f = results.report["slsqp"]["flow"]
    table = results.report["slsqp"]["table"]
    assert [r["parameterization"] for r in table] == ["NURBS-12", "RBF-4"]
    for name, problem in results.problems.items():
        run_ = results.report["slsqp"]["runs"][name]
        assert run_["success"], (name, run_["message"])
        b0, b = np.zeros(problem.param.size), np.asarray(run_["b"])
        lower, upper = problem.param.bounds
        assert np.all(b >= np.asarray(lower) - 1e-12) and np.all(b <= np.asarray(upper) + 1e-12)
        c0 = _aero(neuralfoil, f, problem.study.evaluate(b0)[0])
        c = _aero(neuralfoil, f, problem.study.evaluate(b)[0])
        assert c[0] >= c0[0] * (1 - 1e-6), name  # C_L >= C_L0
        assert c[2] >= c0[2] - 1e-6 * abs(c0[2]), name  # C_m >= C_m0
        assert c[3] >= module.CONFIDENCE_MIN - 1e-6, name
        a0, a = _dense_area(problem.param.curves(b0)), _dense_area(problem.param.curves(b))
        assert a >= a0 * (1 - 1e-6), name
        assert a0 == pytest.approx(problem.reference[4], rel=1e-6)
        assert c[1] < 0.95 * c0[1], name  # the drag went down
        assert run_["cd_ratio"] == pytest.approx(c[1] / c0[1], rel=1e-9)
