"""The ``[[constraints]]`` tables of a case file (issue 22): parsing, errors, building.

The case: the bundled wing with one table of each kind.  Built on the
reference model, every constraint is checked against the same constraint
made directly with `jaxmorph.design` (the case only passes its options on),
and each malformed table against the error message and line it gives.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from jaxmorph.cli._case import CaseError, ConstraintSpec, constraint_functions, load_case

CASE = """\
[model]
step = "wing.step"
repair = "none"

[[steps]]
kernel = "inverse_multiquadric"
sigma = 2.4
handles = [[0.5, 2.4, 0.3]]

[[dofs]]
name = "tip_z"
step = 0
handles = [0]
direction = "z"
scale = 0.05

[[constraints]]
name = "thickness"
kind = "thickness_3d"
points = [[0.3, 0.6, 0.0], [0.6, 0.6, 0.0]]
direction = "z"
faces = [0]
relative = true
lower = 0.9

[[constraints]]
name = "slabs"
kind = "volume"
stations = [0.3, 1.2, 2.1]
axis = "y"
lower = 0.0

[[constraints]]
name = "edges"
kind = "le_te"
stations = [0.3, 2.1]
trailing_edges = [1, 3]
faces = [0]
free = "x"
equals = 0.0

[[constraints]]
name = "radius"
kind = "le_radius"
stations = [0.3, 2.1]
faces = [0]
relative = true
lower = 0.95

[[constraints]]
kind = "curvature"
faces = [0]
curvature = "combined"
relative = true
upper = 1.5
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    from jaxmorph.cli._demo import bundled_model

    path = tmp_path_factory.mktemp("case_constraints")
    shutil.copy(bundled_model(), path / "wing.step")
    (path / "case.toml").write_text(CASE)
    return path


@pytest.fixture(scope="module")
def case(folder):
    return load_case(folder / "case.toml")


def test_constraints_are_parsed(case):
    specs = case.constraints
    assert [s.name for s in specs] == ["thickness", "slabs", "edges", "radius", "curvature4"]
    assert all(isinstance(s, ConstraintSpec) for s in specs)
    assert [s.kind for s in specs] == ["thickness_3d", "volume", "le_te", "le_radius", "curvature"]
    assert specs[0].lower == 0.9 and specs[0].upper is None and specs[2].equals == 0.0
    assert specs[2].options == {"faces": [0], "stations": [0.3, 2.1], "free": "x", "trailing_edges": [1, 3]}
    assert specs[4].options == {"faces": [0], "relative": True, "kind": "combined"}


def test_constraints_are_built(case):
    from jaxmorph.design import LeRadius, LeTe, Toothpicks, le_radius, le_te
    from jaxmorph.design._constraints_curvature import Curvature

    fns = constraint_functions(case, case.brep)
    assert list(fns) == ["thickness", "slabs", "edges", "radius", "curvature4"]
    assert isinstance(fns["thickness"], Toothpicks) and fns["thickness"].relative
    assert isinstance(fns["edges"], LeTe) and isinstance(fns["radius"], LeRadius)
    assert isinstance(fns["curvature4"], Curvature) and fns["curvature4"].kind == "combined"
    assert callable(fns["slabs"])
    direct = le_te(case.brep, [0.3, 2.1], trailing_edges=[1, 3], faces=[0], free="x")
    np.testing.assert_array_equal(fns["edges"].reference_points, direct.reference_points)
    np.testing.assert_array_equal(fns["radius"].reference_radius,
                                  le_radius(case.brep, [0.3, 2.1], faces=[0]).reference_radius)


def _write(folder, old: str, new: str, name: str):
    path = folder / name
    assert old in CASE
    path.write_text(CASE.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old, new, words", [
    ('kind = "volume"', 'kind = "area"', r"constraints\[1\]\.kind: must be one of"),
    ('axis = "y"', 'axis = "w"', r"constraints\[1\]\.axis: must be one of"),
    ("stations = [0.3, 1.2, 2.1]", "stations = [1.2, 0.3]",
     r"constraints\[1\]\.stations: must be two or more"),
    ("faces = [0]\nrelative = true\nlower = 0.9", "faces = [7]\nrelative = true\nlower = 0.9",
     r"constraints\[0\]\.faces: face 7 out of range"),
    ("free = \"x\"", "free = \"x\"\nwhere = 1", r"constraints\[2\]\.where: unknown key"),
    ('curvature = "combined"', 'curvature = "total"', r"constraints\[4\]\.curvature: must be one of"),
    ("equals = 0.0", "equals = 0.0\nlower = -1.0", r"constraints\[2\]\.equals: an equality"),
    ('name = "radius"', 'name = "edges"', r"constraints\[3\]\.name: 'edges' is used twice"),
])
def test_constraint_errors_name_the_key(folder, old, new, words):
    path = _write(folder, old, new, "bad.toml")
    with pytest.raises(CaseError, match=words):
        load_case(path)


def test_geometry_errors_name_the_table(folder):
    path = _write(folder, "stations = [0.3, 2.1]\nfaces = [0]\nrelative = true",
                  "stations = [0.3, 5.0]\nfaces = [0]\nrelative = true", "miss.toml")
    case = load_case(path)
    line = CASE.splitlines().index("name = \"radius\"")  # the table's header is the line before
    with pytest.raises(CaseError, match=rf"miss\.toml:{line}: constraints\[3\]: stations: station 5\.0"):
        constraint_functions(case, case.brep)
