"""The RAE 2822 parametric-effectiveness example: it runs, writes its files, and its numbers check out.

References that do not go through the example's code path:

* the Jacobians, rebuilt with SciPy: `scipy.interpolate.RBFInterpolator`
  (inverse multiquadric, ``epsilon = 1 / sigma``, no polynomial) for the
  control-point moves of RBF-4 and `scipy.interpolate.BSpline.design_matrix`
  for the wall nodes at their projected curve parameters (RBF-4 and NURBS-16);
* PE of RBF-4 by its definition: no random db at the same weighted RMS wall
  move improves F (to first order) by more than PE times what free node
  movement reaches, and the least-squares optimum db reaches it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from example_loader import load_example
from scipy.interpolate import BSpline, RBFInterpolator

EXAMPLE = Path(__file__).resolve().parents[1] / "examples/rae2822_effectiveness/rae2822_effectiveness.py"
NAMES = ["NURBS-12", "NURBS-14", "NURBS-16", "RBF-4", "RBF-6", "RBF-8"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    module = load_example(EXAMPLE)
    out = tmp_path_factory.mktemp("rae2822-effectiveness")
    results = module.main(["--out", str(out), "--no-sweep"])
    return module, results, out


def test_writes_report_and_figure(run):
    _, results, out = run
    assert sorted(p.name for p in out.iterdir()) == ["effectiveness.png", "report.json"]  # no temp files left
    assert (out / "effectiveness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = json.loads((out / "report.json").read_text())
    assert list(report["pe"]) == NAMES
    for name in NAMES:
        entry = report["pe"][name]
        assert entry["n_dof"] == int(name.split("-")[1])
        for key in ("weights_boundary_lengths", "weights_none"):
            assert 0.0 <= entry[key] <= 1.0, (name, key, entry[key])
    assert report["pe"]["NURBS-16"]["paper"] == 0.65 and report["pe"]["RBF-8"]["paper"] == 0.55
    assert report == results.report
    # the leading edge stays: no parameterization moves the wall node at (0, 0)
    le = int(np.argmin(np.linalg.norm(results.case.nodes, axis=1)))
    assert np.linalg.norm(results.case.nodes[le]) < 1e-12
    for name in NAMES:
        assert np.abs(results.jacobians[name][le]).max() < 1e-12, name


def _basis_rows(grid, curves):
    """(N, n_curves * n_points) B-spline basis rows of each node at its projected parameter(s), averaged."""
    n_points = [np.asarray(c.control_points).shape[0] for c in curves]
    rows = np.zeros((grid.n_nodes, sum(n_points)))
    offset = np.cumsum([0] + n_points)
    for node, k, t in zip(grid.pair_node, grid.pair_curve, grid.pair_t):
        c = curves[k]
        assert c.weights is None  # the fits are non-rational
        basis = BSpline.design_matrix(np.array([t]), np.asarray(c.knots), c.degree).toarray()[0]
        rows[node, offset[k]:offset[k + 1]] += basis
    return rows / np.bincount(grid.pair_node, minlength=grid.n_nodes)[:, None]


def test_jacobians_against_scipy(run):
    module, results, _ = run
    case = results.case
    curves = case.curves(10)
    rows = _basis_rows(case.grids[10], curves)
    # NURBS-16: d(node y)/d(control-point y) is the basis function; x never moves
    J = results.jacobians["NURBS-16"]
    interior = [k for c in range(2) for k in range(10 * c + 1, 10 * c + 9)]
    np.testing.assert_allclose(J[:, 1], rows[:, interior], atol=1e-12)
    assert np.abs(J[:, 0]).max() == 0.0
    # RBF-4: scipy interpolates each unit handle move to the control points
    step = results.parameterizations["RBF-4"].design.steps[0]
    handles, fixed = np.asarray(step.handles), np.asarray(step.fixed)
    points = np.concatenate([np.asarray(c.control_points) for c in curves])
    centers = np.concatenate([handles, fixed])
    values = np.vstack([np.eye(len(handles)), np.zeros((len(fixed), len(handles)))])
    rbf = RBFInterpolator(centers, values, kernel="inverse_multiquadric", epsilon=1.0 / float(step.sigma),
                          degree=-1)
    reference = rows @ rbf(points)  # (N, 4): y of each node per unit handle move
    J = results.jacobians["RBF-4"]
    np.testing.assert_allclose(J[:, 1], reference, atol=1e-10)
    assert np.abs(J[:, 0]).max() < 1e-14


@pytest.mark.parametrize("weighting", ["weights_boundary_lengths", "weights_none"])
def test_rbf4_effectiveness_by_brute_force(run, weighting):
    _, results, _ = run
    pe = results.report["pe"]["RBF-4"][weighting]
    J = results.jacobians["RBF-4"].reshape(-1, 4)
    g = results.case.g.reshape(-1)
    w = np.repeat(results.case.lengths, 2) if weighting == "weights_boundary_lengths" else np.ones(g.size)
    eps = 1e-3  # weighted RMS wall move, sqrt(sum w dx^2 / sum w)

    def scaled(dx):  # rows of dx scaled to the RMS move eps
        return dx * (eps / np.sqrt((dx**2 * w).sum(axis=-1, keepdims=True) / w.sum()))

    free = -g / w  # free node movement: the steepest descent in the w-norm
    best_free = -(scaled(free[None])[0] @ g)
    assert best_free == pytest.approx(eps * np.sqrt(w.sum() * np.sum(g**2 / w)), rel=1e-12)
    rng = np.random.default_rng(0)
    db = rng.standard_normal((20_000, 4))
    gains = np.abs(scaled(db @ J.T) @ g)  # +db and -db are both allowed
    assert gains.max() <= pe * best_free * (1 + 1e-12)
    assert gains.max() >= 0.99 * pe * best_free  # random search gets close: the bound is attained
    sw = np.sqrt(w)
    optimum = np.linalg.lstsq(J * sw[:, None], -g / sw, rcond=None)[0]
    gain = -(scaled((J @ optimum)[None])[0] @ g)
    assert gain == pytest.approx(pe * best_free, rel=1e-10)
    # and free movement in random full directions never beats its own optimum
    random_free = np.abs(scaled(rng.standard_normal((500, g.size))) @ g)
    assert random_free.max() <= best_free
