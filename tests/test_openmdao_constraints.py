"""Wing-grade constraints (`jaxmorph.design.thickness_3d` and the others) as component outputs.

The model: the bundled demo wing (STEP), morphed without repair (the
constraint only needs the skin; a morph-only pipeline compiles quickly), a
3 x 4 lattice of toothpicks along z between 10 % and 85 % chord at three
span stations.

References: OCC's curve-surface intersection (``GeomAPI_IntCS`` of the line
with the skin, reference and morphed), central differences of the
constraint in b, J^T w against ``jax.vjp``, and OpenMDAO's ``check_partials``
of a `GeometryComponent` whose only outputs are constraints (thickness,
volume between stations, le_te, le_radius, curvature; their own references
are in test_constraints_wing.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from OCP.Geom import Geom_Line
from OCP.GeomAPI import GeomAPI_IntCS
from OCP.gp import gp_Dir, gp_Pnt

import jaxmorph as jm
from jaxmorph.design import (
    Parameterization,
    Toothpicks,
    curvature,
    le_radius,
    le_te,
    thickness_3d,
    volume,
    volume_breakpoints,
)
from jaxmorph.io import surface_to_occ

CHORD = 1.0  # the demo wing's root chord
STEP = 1e-4


@pytest.fixture(scope="module")
def wing():
    from jaxmorph.cli._demo import bundled_model

    brep = jm.read_step(bundled_model())
    skin = int(np.argmax([f.surface.control_points.size for f in brep.faces]))
    ys = np.array([0.3, 1.2, 2.1])
    le, te = 0.45 * ys / 2.4, 1.0 - 0.1 * ys / 2.4  # leading and trailing edges of the demo wing
    fr = np.array([0.1, 0.3, 0.6, 0.85])
    lattice = np.stack([np.stack([le[i] + fr * (te[i] - le[i]), np.full(fr.size, ys[i]), np.zeros(fr.size)],
                                 axis=-1) for i in range(ys.size)])
    step = jm.MorphStep([[0.5, 1.2, 0.3], [0.5, 2.6, 0.0]], "inverse_multiquadric", 2.0)
    dofs = [jm.Dof(0, 0, "z", 0.05), jm.Dof(0, 1, "x", 0.05), jm.Dof(0, 0, "y", 0.05)]
    design = jm.DesignSpace([step], dofs)
    return brep, skin, lattice, design


def _occ_thickness(surface, lattice, direction=(0.0, 0.0, 1.0)) -> np.ndarray:
    occ = surface_to_occ(surface)
    d = np.asarray(direction) / np.linalg.norm(direction)
    out = np.zeros(lattice.shape[:-1])
    for idx in np.ndindex(out.shape):
        p = lattice[idx]
        inter = GeomAPI_IntCS(Geom_Line(gp_Pnt(*p), gp_Dir(*d)), occ)
        t = [d @ (np.array(inter.Point(k).Coord()) - p) for k in range(1, inter.NbPoints() + 1)]
        assert len(t) == 2
        out[idx] = max(t) - min(t)
    return out


def _morphed(brep, design, b):
    return jm.morph_brep(brep, design.morph, design.displacements(jnp.asarray(b)))


def test_thickness_matches_occ_intersections(wing):
    brep, skin, lattice, design = wing
    tp = thickness_3d(brep, lattice, faces=[skin])
    assert isinstance(tp, Toothpicks) and tp.reference_thickness.shape == (3, 4)
    ref = _occ_thickness(brep.faces[skin].surface, lattice)
    assert np.abs(tp.reference_thickness - ref).max() <= 1e-9 * CHORD
    # on a morphed wing, eagerly and under jit
    b = np.array([0.5, -0.3, 0.2])
    morphed = _morphed(brep, design, b)
    occ = _occ_thickness(morphed.faces[skin].surface, lattice)
    assert np.abs(np.asarray(tp(morphed)) - occ).max() <= 1e-9 * CHORD
    assert np.abs(np.asarray(jax.jit(tp)(morphed)) - occ).max() <= 1e-9 * CHORD
    assert np.abs(occ - ref).max() > 1e-3  # the morph changes the thickness
    # relative to the reference
    rel = thickness_3d(brep, lattice, faces=[skin], relative=True)
    assert np.allclose(np.asarray(rel(brep)), 1.0, rtol=0, atol=1e-14)
    up, low = tp.piercing_points(morphed)
    assert up.shape == low.shape == lattice.shape
    assert np.abs(np.asarray(up - low)[..., :2]).max() <= 1e-12  # along z, through the lattice points


def test_thickness_derivatives_match_central_differences(wing):
    brep, skin, lattice, design = wing
    tp = thickness_3d(brep, lattice, faces=[skin], relative=True)

    def f(b):
        return tp(_morphed(brep, design, b))

    b = jnp.array([0.5, -0.3, 0.2])
    J = np.asarray(jax.jit(jax.jacfwd(f))(b))
    value = jax.jit(f)
    fd = np.stack([(np.asarray(value(b + STEP * e)) - np.asarray(value(b - STEP * e))) / (2 * STEP)
                   for e in np.eye(3)], axis=-1)
    assert np.all(np.abs(fd).reshape(-1, 3).max(axis=0) > 1e-4)  # every DoF changes the thickness
    assert np.abs(J - fd).max() <= 1e-6 * np.abs(fd).max()
    w = np.random.default_rng(0).normal(size=(3, 4))
    g = np.asarray(jax.jit(lambda b, w: jax.vjp(f, b)[1](w)[0])(b, jnp.asarray(w)))
    assert np.abs(g - np.einsum("ij,ijk->k", w, J)).max() <= 1e-12 * np.abs(w).sum() * np.abs(J).max()


def test_thickness_errors(wing):
    brep, skin, lattice, _ = wing
    with pytest.raises(ValueError, match="pierces the faces 0 time"):
        thickness_3d(brep, [[5.0, 1.0, 0.0]], faces=[skin])
    with pytest.raises(ValueError, match="direction"):
        thickness_3d(brep, lattice, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="out of range"):
        thickness_3d(brep, lattice, faces=[9])
    with pytest.raises(ValueError, match="points"):
        thickness_3d(brep, np.zeros((3, 2)))


@pytest.mark.parametrize("derivatives", ["dense", "matrix_free"])
def test_constraints_as_component_outputs(wing, derivatives, tmp_path, monkeypatch, capsys):
    om = pytest.importorskip("openmdao.api")
    from jaxmorph.openmdao import GeometryComponent

    brep, skin, lattice, design = wing
    param = Parameterization(brep, design)  # no surface grid: the outputs are the constraints
    ref = param.reference
    stations = [0.3, 1.2, 2.1]
    breaks = volume_breakpoints(ref)
    constraints = {
        "thickness": thickness_3d(ref, lattice, faces=[skin], relative=True),
        "volume": lambda m: volume(m, stations=stations, breaks=breaks),
        "le_te": le_te(ref, stations, trailing_edges=[1, 3], faces=[skin], free="x"),
        "le_radius": le_radius(ref, stations, faces=[skin], relative=True),
        "curvature": curvature(ref, [skin], relative=True),
    }
    if derivatives == "dense":  # fewer compiles: the matrix-free run checks both modes of every one
        constraints = {k: constraints[k] for k in ("thickness", "volume")}
    monkeypatch.setenv("OPENMDAO_WORKDIR", str(tmp_path))  # its output folders: not the current one
    prob = om.Problem(reports=False)
    comp = GeometryComponent(param, constraints=constraints, derivatives=derivatives)
    prob.model.add_subsystem("geo", comp)
    prob.setup(mode="rev")
    prob.set_val("geo.b", [0.5, -0.3, 0.2])
    prob.run_model()
    assert comp.output_names == tuple(constraints)
    varying = jax.tree_util.tree_leaves(comp.output_set._model.varying())
    assert 0 < sum(varying) < len(varying)  # no re-trimming: the p-curves are held constant
    data = prob.check_partials(out_stream=None, method="fd", form="central", step=STEP)["geo"]
    for name in constraints:
        info = data[name, "b"]
        fd = np.asarray(info["J_fd"])
        fd = fd[0] if fd.ndim == 3 else fd
        assert np.abs(fd).max() > 1e-5
        for kind in ("J_fwd", "J_rev"):
            if info.get(kind) is not None:
                err = np.abs(np.asarray(info[kind]) - fd).max() / np.abs(fd).max()
                with capsys.disabled():
                    print(f"\n{name}, {derivatives} {kind}: check_partials {err:.2e}")
                assert err <= 1e-6
