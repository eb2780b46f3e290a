"""The SQP airfoil example: it runs, writes its files, improves in both phases, and its numbers check out.

References that do not go through the example's code path:

* the objective, rewritten here from its definition (mean squared distance
  of the wall nodes to the target) and differentiated by central finite
  differences, against the example's jaxmorph gradient at the final design;
* the constraints, re-measured on densely sampled curves (shoelace area,
  linearly interpolated thickness), not with `jaxmorph.design`.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from example_loader import load_example

EXAMPLE = Path(__file__).resolve().parents[1] / "examples/sqp_airfoil/sqp_airfoil.py"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    module = load_example(EXAMPLE)
    out = tmp_path_factory.mktemp("sqp-airfoil")
    return module, module.main(out, verbose=False), out


def test_writes_plot_and_report(run):
    _, results, out = run
    assert sorted(p.name for p in out.iterdir()) == ["convergence.png", "report.json"]  # no temp files left
    assert (out / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = json.loads((out / "report.json").read_text())
    assert report == results.report
    assert [p["n_dof"] for p in report["phases"]] == [4, 12]
    for phase in report["phases"]:
        assert phase["success"], phase["message"]
        assert phase["iterations"] >= 1
        assert len(phase["history"]["objective"]) == len(phase["history"]["constraints"]) >= 2
    check = report["gradient_check"]
    assert check["objective_max_relative_error"] <= 1e-6
    assert check["constraints_max_relative_error"] <= 1e-6


def test_objective_decreases_in_both_phases(run):
    _, results, _ = run
    one, two = results.report["phases"]
    assert one["objective_start"] == pytest.approx(results.report["objective_reference"], rel=1e-12)
    assert one["objective"] < 0.5 * one["objective_start"]
    assert two["objective_start"] == pytest.approx(one["objective"], rel=1e-12)  # continuation
    assert two["objective"] <= one["objective"]
    # phase 1 moved the step-1 handles only; the design stays inside its bounds
    n1 = results.problem.n1
    assert np.all(results.b1[n1:] == 0.0) and np.any(results.b1[:n1] != 0.0)
    lower, upper = (np.asarray(v) for v in results.problem.param.bounds)
    assert np.all(results.b >= lower - 1e-12) and np.all(results.b <= upper + 1e-12)


def _sampled(curve, n=20001):
    t = np.linspace(*curve.domain, n)
    return np.asarray(curve.evaluate(jnp.asarray(t)))


def _margins(problem, b):
    """(area, thickness at x/c) of the morphed curves from dense samples: shoelace, linear interpolation."""
    upper, lower = (_sampled(c) for c in problem.param.curves(b))
    loop = np.vstack([upper, lower[::-1]])  # LE -> TE on the upper side, back on the lower side
    x, y = loop[:, 0], loop[:, 1]
    area = 0.5 * abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    x_t = 0.3
    t = np.interp(x_t, upper[:, 0], upper[:, 1]) - np.interp(x_t, lower[:, 0], lower[:, 1])
    return area, t


def test_constraints_hold_at_the_end(run):
    module, results, _ = run
    problem = results.problem
    assert module.X_THICKNESS == 0.3
    final = results.report["phases"][-1]["constraints"]
    assert min(final.values()) >= -1e-6
    a0, t0 = _margins(problem, np.zeros(problem.param.size))
    a, t = _margins(problem, results.b)
    assert a0 == pytest.approx(problem.area0, rel=1e-6) and t0 == pytest.approx(problem.thickness0, rel=1e-6)
    assert a / a0 - 1.0 >= -1e-6 and t / t0 - 1.0 >= -1e-6
    # and they are active: the target is thinner than the reference
    assert abs(a / a0 - 1.0) <= 1e-5 and abs(t / t0 - 1.0) <= 1e-5


def test_final_gradient_matches_finite_differences_of_the_objective(run):
    module, results, _ = run
    problem, b = results.problem, results.b

    def objective(x):  # the documented objective, written out here
        nodes = np.asarray(problem.param.surface_nodes(x))
        return np.sum((nodes - problem.target) ** 2) / (nodes.shape[0] * module.UNIT**2)

    f, g = problem.objective_and_gradient(b)
    assert f == pytest.approx(objective(b), rel=1e-12)
    assert f == pytest.approx(results.report["phases"][-1]["objective"], rel=1e-12)
    h = 1e-5
    fd = np.array([(objective(b + h * e) - objective(b - h * e)) / (2 * h) for e in np.eye(b.size)])
    assert np.abs(g - fd).max() <= 1e-6 * np.abs(fd).max()
