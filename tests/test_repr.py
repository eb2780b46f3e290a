"""`print(obj)` of the big user objects is one line (issue 23, finding 8): counts, not arrays."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import jaxmorph as jm
from jaxmorph.cli import bundled_model
from jaxmorph.io import Mesh, SurfaceGrid


@pytest.fixture(scope="module")
def brep():
    return jm.read_step(bundled_model())


def _one_line(obj, head: str) -> str:
    text = repr(obj)
    assert str(obj) == text
    assert "\n" not in text and len(text) < 300, text
    assert text.startswith(head + "("), text
    return text


def test_brep_prints_one_line_like_jaxmorph_info(brep):
    c = brep.counts
    text = _one_line(brep, "BRep")
    for part in (f"{c['faces']} faces", f"{c['edges']} edges", f"{c['vertices']} vertices",
                 f"unit {brep.unit}", f"diagonal {brep.diagonal:.4g}", "demo_wing.step"):
        assert part in text, (part, text)
    assert repr(brep.faces[0]).startswith("Face(degree ")


def test_brep_prints_under_jit(brep):
    seen = []

    @jax.jit
    def f(b):
        seen.append(repr(b))  # traced: no diagonal, and no error
        return b.vertices

    f(brep)
    assert seen and "faces" in seen[0] and "diagonal" not in seen[0]


def test_morph_and_grid_objects_print_one_line():
    step = jm.MorphStep(np.eye(3), "wendland_c2", 2.0, fixed=np.full((1, 3), 5.0))
    assert _one_line(step, "MorphStep") == "MorphStep(3 handles in 3-D, wendland_c2, sigma 2, 1 fixed)"
    assert "2 steps" in _one_line(jm.MultiStepMorph([step, step]), "MultiStepMorph")
    tri = {"triangle": np.array([[0, 1, 2]])}
    mesh = Mesh(np.zeros((3, 3)), tri, {"wall": tri})
    assert _one_line(mesh, "Mesh") == "Mesh(3 nodes in 3-D, 1 triangle, markers ['wall'])"
    grid = SurfaceGrid(np.zeros((3, 3)), tri, np.arange(3), {})
    assert _one_line(grid, "SurfaceGrid") == "SurfaceGrid(3 nodes in 3-D, 1 triangle, markers [])"
