"""`Parameterization`: the whole pipeline b -> shape -> grids, and its derivatives.

Five models, each through a different part of the pipeline:

* ``rae2822``: the RAE 2822 airfoil as two NURBS curves (fit of
  tests/data/rae2822.dat, 10 control points per side), inverse-multiquadric
  handles with the leading and trailing edges held, the AIRFOIL marker
  nodes of the real SU2 mesh as the surface grid and the whole mesh as the
  volume grid (`VolumeDeformer`);
* ``wing``: the bundled demo wing (STEP), whose planar tip cap the morph
  opens: G0 repair, a gmsh surface grid;
* ``wing_body``: a wing fused to a fixed body of revolution: G0 repair
  (which leaves the junction to re-trimming), re-trimming of the junction,
  a gmsh surface grid whose body nodes follow the new trimming;
* ``wing_wall``: the same wing through a fixed planar wall block (a
  wind-tunnel half model): G0 repair, re-trimming against the plane, a gmsh
  surface grid of wing and wall;
* ``stator``: a compressor-stator blade between a hub and a shroud of
  revolution (examples/compressor_stator/make_stator.py), both fixed and
  re-trimmed (four junction edges): G0 repair, a gmsh grid of the whole model.

``wing_body``, ``wing_wall`` and ``stator`` run every stage (morph, G0 repair,
re-trimming, surface-grid update with adaptation).

References: central finite differences of the outputs (computed here, not
by `check_gradient`), the explicit products J^T g and J db, and the
reference model itself at b = 0.
"""

from __future__ import annotations

import sys
from pathlib import Path

import grid_cases
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmorph as jm
from jaxmorph.design import Parameterization, check_gradient
from jaxmorph.io import read_mesh
from jaxmorph.volume import VolumeDeformer

DATA = Path(__file__).parent / "data"
STEP = 1e-4  # central-difference step in b (the design variables are O(1))


class Model:
    def __init__(self, name, param, b):
        self.name, self.param, self.b = name, param, jnp.asarray(b)
        self._fd = {}

    def fd(self, output="surface_nodes"):
        """Central differences of the output, one column per DoF (shape output + (n_dof,))."""
        if output not in self._fd:
            cols = []
            for e in np.eye(self.param.size):
                plus = np.asarray(self.param.evaluate(self.b + STEP * e, output))
                minus = np.asarray(self.param.evaluate(self.b - STEP * e, output))
                cols.append((plus - minus) / (2 * STEP))
            self._fd[output] = np.stack(cols, axis=-1)
        return self._fd[output]


def _rae2822():
    upper, lower, grid = grid_cases.rae2822_airfoil()
    handles = [[0.25, 0.15], [0.75, 0.12], [0.25, -0.15], [0.75, -0.12]]
    step = jm.MorphStep(handles, "inverse_multiquadric", 1.0, fixed=[[0.0, 0.0], [1.0, 0.0]])
    design = jm.DesignSpace([step], [jm.Dof(0, k, "y", 0.01) for k in range(4)])
    surface_only = Parameterization([upper, lower], design, surface_grid=grid)
    mesh = read_mesh(DATA / "mesh_RAE2822_turb.su2")
    wall, far = mesh.marker_nodes("AIRFOIL"), mesh.marker_nodes("FARFIELD")
    # the deformer's wall nodes are the grid's (same order); its sources are chosen on the DoF modes
    modes = np.moveaxis(np.asarray(surface_only.jacobian(surface_only.zeros())), -1, 0) * 2.0
    snap = np.asarray(grid.update([upper, lower])) - mesh.points[wall]
    volume = VolumeDeformer(mesh.points, wall, far, reference_displacements=snap[None] + modes)
    param = Parameterization([upper, lower], design, surface_grid=grid, volume=volume)
    return Model("rae2822", param, [1.5, -1.0, 2.0, 0.5])


def _wing():
    from jaxmorph.cli._demo import bundled_model

    brep = jm.read_step(bundled_model())
    mesh = grid_cases.gmsh_surface_mesh(bundled_model(), 0.1)
    # four handles around mid span and one beyond the tip; the root section held by six handles
    handles = [[-0.5, 1.3, -0.5], [1.5, 1.3, -0.5], [-0.5, 1.3, 0.6], [1.5, 1.3, 0.6], [0.5, 2.6, 0.0]]
    root = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.0, 0.08], [0.3, 0.0, -0.05], [0.7, 0.0, 0.04],
            [0.7, 0.0, -0.02]]
    step = jm.MorphStep(handles, "inverse_multiquadric", 2.4, fixed=root)
    dofs = [jm.Dof(0, k, "z", 0.05) for k in range(5)] + [jm.Dof(0, 4, "x", 0.05)]
    param = Parameterization(brep, jm.DesignSpace([step], dofs), repair="g0", surface_grid=mesh.nodes)
    return Model("wing", param, [0.3, -0.2, 0.5, 0.1, 1.0, -0.5])


def _wing_body():
    brep, mesh = grid_cases.wing_body_case(0.15)
    wing = [i for i, f in enumerate(brep.faces)
            if np.asarray(f.surface.control_points).reshape(-1, 3)[:, 1].min() > -1e-9]
    body = [i for i in range(len(brep.faces)) if i not in wing]
    return _root_morph("wing_body", brep, body, mesh.nodes, root_y=0.35)


def _root_morph(name, brep, fixed, nodes, root_y):
    """Wendland handles around the wing root (support 1.8): the junction with the fixed faces
    moves, the tip stays; G0 repair, re-trimming against ``fixed``, the grid ``nodes``."""
    handles = [[0.0, root_y, 0.0], [1.0, root_y, 0.0], [0.5, root_y - 0.35, 0.0], [0.25, 1.0, 0.03],
               [0.95, 1.0, 0.03]]
    step = jm.MorphStep(handles, "wendland_c2", 1.8)
    dofs = [jm.Dof(0, k, "z", 0.02) for k in range(5)] + [jm.Dof(0, 3, "x", 0.02)]
    param = Parameterization(brep, jm.DesignSpace([step], dofs), retrim=fixed, repair="g0",
                             surface_grid=nodes)
    return Model(name, param, [0.3, -0.2, 0.5, 0.1, -0.4, 0.2])


def _wing_wall():
    import models

    from jaxmorph.io import brep_from_occ

    path = grid_cases._tmp() / "wing_wall.step"
    if not path.exists():
        jm.write_step(brep_from_occ(models.wing_on_wall().wrapped, unit="mm", name="wing_wall"), path)
    brep = jm.read_step(path)
    mesh = grid_cases.gmsh_surface_mesh(path, 0.15)
    wing = [i for i, f in enumerate(brep.faces)  # the faces reaching out of the wall (y > 0.1)
            if np.asarray(f.surface.control_points).reshape(-1, 3)[:, 1].max() > 0.5]
    wall = [i for i in range(len(brep.faces)) if i not in wing]
    assert len(wing) == 3 and len(wall) == 6  # skin, trailing-edge strip, tip cap; the block
    return _root_morph("wing_wall", brep, wall, mesh.nodes, root_y=0.45)  # the wall face is y = 0.1


def _stator():
    from example_loader import load_example

    from jaxmorph.io import brep_from_occ

    path = grid_cases._tmp() / "stator.step"
    if not path.exists():
        module = load_example("compressor_stator/make_stator.py")
        jm.write_step(brep_from_occ(module.stator().wrapped, unit="mm", name="stator"), path)
    brep = jm.read_step(path)
    mesh = grid_cases.gmsh_surface_mesh(path, 0.12)
    blade = [i for i, f in enumerate(brep.faces)  # hub and shroud rings are wider than the blade
             if np.abs(np.asarray(f.surface.control_points).reshape(-1, 3)[:, 1]).max() < 0.2]
    rings = [i for i in range(len(brep.faces)) if i not in blade]
    assert len(blade) == 2  # skin and trailing-edge strip
    # inverse-multiquadric handles at the leading and trailing edges of three radial stations
    handles = [[0.0, 0.0, z] for z in (0.5, 0.7, 0.9)] + [[0.26, 0.07, z] for z in (0.5, 0.7, 0.9)]
    step = jm.MorphStep(handles, "inverse_multiquadric", 0.5)
    dofs = [jm.Dof(0, k, "y", 0.005) for k in range(6)]
    param = Parameterization(brep, jm.DesignSpace([step], dofs), retrim=rings, repair="g0",
                             surface_grid=mesh.nodes)
    return Model("stator", param, [0.3, -0.2, 0.5, 0.1, -0.4, 0.2])


_BUILDERS = {"rae2822": _rae2822, "wing": _wing, "wing_body": _wing_body, "wing_wall": _wing_wall,
             "stator": _stator}
_MODELS: dict[str, Model] = {}


@pytest.fixture(scope="module", params=list(_BUILDERS))
def model(request):
    if request.param not in _MODELS:
        _MODELS[request.param] = _BUILDERS[request.param]()
    return _MODELS[request.param]


@pytest.fixture(scope="module")
def rae2822():
    if "rae2822" not in _MODELS:
        _MODELS["rae2822"] = _rae2822()
    return _MODELS["rae2822"]


def _relative(a, b):
    """Largest |a - b| per DoF over the largest |b| of that DoF."""
    n = a.shape[-1]
    a, b = a.reshape(-1, n), b.reshape(-1, n)
    return np.abs(a - b).max(axis=0) / np.abs(b).max(axis=0)


# -- derivatives ------------------------------------------------------------------------------


def test_jacobian_matches_central_differences(model, capsys):
    J = np.asarray(model.param.jacobian(model.b))
    fd = model.fd()
    assert J.shape == fd.shape == model.param.surface_grid.nodes.shape + (model.param.size,)
    assert np.all(np.abs(fd).reshape(-1, fd.shape[-1]).max(axis=0) > 1e-4)  # every DoF moves the grid
    rel = _relative(J, fd)
    with capsys.disabled():
        print(f"\n{model.name}: {model.param}, jacobian vs central differences, worst DoF {rel.max():.2e}")
    assert rel.max() <= 1e-6


def test_gradient_is_the_transposed_jacobian_product(model):
    J = np.asarray(model.param.jacobian(model.b))
    rng = np.random.default_rng(1)
    g = rng.normal(size=J.shape[:-1])
    expected = np.einsum("nd,ndk->k", g, J)
    got = np.asarray(model.param.gradient(model.b, g))
    assert got.shape == (model.param.size,)
    # reverse and forward mode take different round-off paths (the transposed solves of the G0
    # repair and the re-trimming's implicit derivatives): measured against the magnitude of the
    # summed terms, as for the volume nodes below (wing_body: 7.6e-14 absolute, 1.4e-12 of the
    # largest entry of J^T g; the wing, whose default G0 repair is now gamma="weighted" (auto's pick),
    # 2.2e-12 of the summed terms: its pseudo-inverse keeps smaller singular values)
    scale = np.einsum("nd,ndk->k", np.abs(g), np.abs(J)).max()
    assert np.abs(got - expected).max() <= 1e-11 * scale
    # several functions at once
    many = np.asarray(model.param.gradient(model.b, np.stack([g, -2.0 * g])))
    assert many.shape == (2, model.param.size)
    assert np.allclose(many[0], got, rtol=0, atol=1e-12 * np.abs(got).max())
    assert np.allclose(many[1], -2.0 * got, rtol=0, atol=1e-12 * np.abs(got).max())


def test_jvp_is_the_jacobian_product(rae2822):
    model = rae2822  # each output's jvp is compiled on its own: checked on the fast model only
    J = np.asarray(model.param.jacobian(model.b))
    db = np.linspace(-1.0, 1.0, model.param.size)
    got = np.asarray(model.param.jvp(model.b, db))
    expected = J @ db
    # a different order of the same operations: rounding (the G0 solve amplifies it to ~1e-12)
    assert np.abs(got - expected).max() <= 1e-11 * np.abs(expected).max()


def test_zero_design_gives_the_reference(model):
    p = model.param
    x0 = np.asarray(p.surface_nodes(p.zeros()))
    grid = p.surface_grid
    on_reference = np.asarray(grid.update(p.reference) if p.is_curves
                              else grid.update(p.reference, adapt=()))
    # re-trimming recomputes the junction even at b = 0: the fixed face's p-curves come back within
    # the accuracy of their fit (Retrim's tolerance, 1e-9 of the diagonal between its sample points),
    # and its grid nodes, moved in (u, v) by the thin-plate-spline adaptation, with them (measured:
    # wing_body 1.2e-9; wing_wall 2.4e-8, nodes on the wall plane just ahead of the leading edge,
    # where the junction turns sharply: they stay on the plane to 1e-17 and move along it)
    tol = 5e-8 if p.retrim is not None else 1e-12
    assert np.abs(x0 - on_reference).max() <= tol * float(np.linalg.norm(np.ptp(grid.nodes, axis=0)))
    if p.is_curves:
        ref_cp = np.concatenate([np.asarray(c.control_points) for c in p.reference])
    else:
        ref_cp = np.concatenate([np.asarray(f.surface.control_points).reshape(-1, 3)
                                 for f in p.reference.faces])
    assert np.abs(np.asarray(p.control_points(p.zeros())) - ref_cp).max() <= 1e-12


def test_check_gradient_table(rae2822):
    model = rae2822
    p = model.param
    report = check_gradient(p, model.b, step=STEP)
    assert np.allclose(report.fd, model.fd(), rtol=0, atol=1e-14 * np.abs(model.fd()).max() + 1e-300)
    assert report.max_relative_error == pytest.approx(_relative(np.asarray(p.jacobian(model.b)),
                                                                model.fd()).max(), rel=1e-6)
    assert report.max_relative_error <= 1e-6
    text = report.table()
    assert len(text.splitlines()) == p.size + 3 and "central" in text
    # the adjoint form: F = sum(g . x)
    g = np.random.default_rng(2).normal(size=p.surface_grid.nodes.shape)
    adj = check_gradient(p, model.b, dFdx=g, step=STEP)
    expected = np.einsum("nd,ndk->k", g, model.fd())
    # the two differ by round-off only: each F(b +- h) = sum(g . x) is rounded at the scale of
    # sum(|g| |x|) before the difference is divided by 2h
    noise = 8 * np.finfo(float).eps * np.sum(np.abs(g) * np.abs(np.asarray(p.surface_nodes(model.b)))) / STEP
    assert np.allclose(adj.fd, expected, rtol=0, atol=1e-10 * np.abs(expected).max() + noise)
    assert adj.max_relative_error <= 1e-6
    # the five-point stencil: -f(b+2h) + 8 f(b+h) - 8 f(b-h) + f(b-2h), over 12 h
    k = p.size - 1
    four = check_gradient(p, model.b, step=STEP, scheme="central4", dofs=[k])
    e = np.zeros(p.size)
    e[k] = STEP
    f = [np.asarray(p.surface_nodes(np.asarray(model.b) + c * e)) for c in (2, 1, -1, -2)]
    expected = (-f[0] + 8 * f[1] - 8 * f[2] + f[3]) / (12 * STEP)
    noise = 32 * np.finfo(float).eps * max(np.abs(x).max() for x in f) / STEP  # the orders of the sums
    assert np.allclose(four.fd[..., k], expected, rtol=0, atol=noise)
    assert four.max_relative_error <= 1e-6 and "central4" in four.table()
    with pytest.raises(ValueError, match="scheme must be one of"):
        check_gradient(p, model.b, scheme="central6")


# -- the RAE 2822: volume grid, curves, normals, pyGeo names ------------------------------------


def test_volume_nodes_and_their_jacobian(rae2822):
    p, b = rae2822.param, rae2822.b
    x = np.asarray(p.volume_nodes(b))
    wall = np.asarray(p.volume.wall_indices)
    far = np.asarray(p.volume.fixed_indices)
    assert np.abs(x[wall] - np.asarray(p.surface_nodes(b))).max() <= 1e-12
    assert np.array_equal(x[far], np.asarray(p.volume.nodes)[far])
    J = np.asarray(p.jacobian(b, "volume_nodes"))
    rel = _relative(J, rae2822.fd("volume_nodes"))
    assert rel.max() <= 1e-6
    g = np.random.default_rng(3).normal(size=x.shape)
    expected = np.einsum("nd,ndk->k", g, J)
    # a sum over 41,811 products: relative to the sum of their magnitudes (measured: 1.3e-12 of
    # the largest entry, 2e-14 of this scale)
    scale = np.einsum("nd,ndk->k", np.abs(g), np.abs(J)).max()
    assert np.abs(np.asarray(p.gradient(b, g, "volume_nodes")) - expected).max() <= 1e-12 * scale


def test_curves_and_callable_outputs(rae2822):
    p, b = rae2822.param, rae2822.b
    curves = p.curves(b)
    assert [c.control_points.shape for c in curves] == [(10, 2), (10, 2)]
    # the leading- and trailing-edge control points are held by the fixed handles
    for c, ref in zip(curves, p.reference):
        for k in (0, -1):
            assert np.abs(np.asarray(c.control_points[k]) - np.asarray(ref.control_points[k])).max() <= 1e-9
    traced = []

    def upper_y(model):
        traced.append(1)
        return model[0].control_points[:, 1]

    J = np.asarray(p.jacobian(b, upper_y))
    cols = [(np.asarray(p.curves(b + STEP * e)[0].control_points[:, 1])
             - np.asarray(p.curves(b - STEP * e)[0].control_points[:, 1])) / (2 * STEP)
            for e in np.eye(p.size)]
    assert _relative(J, np.stack(cols, -1)).max() <= 1e-7
    n = len(traced)
    p.evaluate(b, upper_y)
    p.evaluate(b + 0.1, upper_y)
    assert len(traced) == n + 1  # compiled once, reused for a new b
    with pytest.raises(ValueError, match="brep"):
        p.brep(b)


def test_normals_are_perpendicular_to_the_airfoil(rae2822):
    p = rae2822.param
    n = p.normals()
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    x = np.asarray(p.surface_nodes(p.zeros()))
    grid = p.surface_grid
    for k, curve in enumerate(p.reference):
        sel = np.flatnonzero((grid.curve == k) & (grid.n_curves == 1))
        t = grid.t[sel]
        h = 1e-6
        tangent = (np.asarray(curve.evaluate(jnp.asarray(t + h)))
                   - np.asarray(curve.evaluate(jnp.asarray(t - h))))
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        assert np.abs(np.sum(n[sel] * tangent, axis=1)).max() <= 1e-8
        # outward: away from the chord line (upper curve up, lower curve down) away from the edges
        mid = (x[sel, 0] > 0.05) & (x[sel, 0] < 0.95)
        assert np.all(np.sign(n[sel][mid, 1]) == (1.0 if k == 0 else -1.0))
    N = np.asarray(p.normal_jacobian(rae2822.b))
    J = np.asarray(p.jacobian(rae2822.b))
    assert np.allclose(N, np.einsum("nd,ndk->nk", n, J), rtol=0, atol=1e-13 * np.abs(J).max())
    assert x.shape == n.shape


def test_pygeo_style_names(rae2822):
    p, b = rae2822.param, rae2822.b
    g = np.random.default_rng(4).normal(size=p.surface_grid.nodes.shape)
    p.setDesignVars(b)
    try:
        assert np.array_equal(p.getValues(), np.asarray(b))
        assert np.array_equal(p.totalSensitivity(g, "surface_nodes"), np.asarray(p.gradient(b, g)))
        assert np.array_equal(p.totalSensitivityTransProd(g), np.asarray(p.gradient(b, g)))
        db = np.ones(p.size)
        assert np.array_equal(p.totalSensitivityProd(db), np.asarray(p.jvp(b, db)))
    finally:
        p.setDesignVars(p.zeros())


# -- the B-Rep models --------------------------------------------------------------------------


def test_repair_and_retrim_are_applied():
    wing = _MODELS.get("wing") or _BUILDERS["wing"]()
    _MODELS["wing"] = wing
    p = wing.param
    assert p.g0 is not None and p.retrim is None and not p.g0.junction_edges
    morphed = jm.morph_brep(p.reference, p.design.morph, p.design.displacements(wing.b))
    # the morph opens the tip cap (4.9e-6 of the diagonal: "weighted", the default's pick here, refines
    # the cap to 4 x 264 control points, which follow the morph closer before any repair)
    assert jm.continuity(morphed).max_g0_relative > 1e-6
    assert jm.continuity(p.brep(wing.b)).max_g0_relative <= 1e-7
    wb = _MODELS.get("wing_body") or _BUILDERS["wing_body"]()
    _MODELS["wing_body"] = wb
    q = wb.param
    assert q.g0 is not None and q.retrim is not None
    assert set(q.g0.junction_edges) == {j.edge for j in q.retrim.junctions}
    out = q.brep(wb.b)
    assert jm.continuity(out).max_g0_relative <= 1e-7  # the junction p-curves follow the wing
    for f in q.retrim.fixed:  # the body keeps its surface bit for bit
        assert np.array_equal(np.asarray(out.faces[f].surface.control_points),
                              np.asarray(q.reference.faces[f].surface.control_points))


# -- errors --------------------------------------------------------------------------------------


def test_clear_errors(rae2822):
    p, b = rae2822.param, rae2822.b
    with pytest.raises(ValueError, match=r"b must have shape \(4,\)"):
        p.surface_nodes(np.zeros(3))
    with pytest.raises(ValueError, match="output must be one of"):
        p.evaluate(b, "nodes")
    with pytest.raises(ValueError, match="dFdx must have shape"):
        p.gradient(b, np.zeros((5, 2)))
    with pytest.raises(ValueError, match="db must have shape"):
        p.jvp(b, np.zeros(2))
    design = p.design
    with pytest.raises(ValueError, match="design must be a DesignSpace"):
        Parameterization(p.reference, "design")
    with pytest.raises(ValueError, match="model must be a BRep or a sequence of NurbsCurve"):
        Parameterization(np.zeros((3, 2)), design)
    with pytest.raises(ValueError, match="repair must be None, 'g0' or 'g1'"):
        Parameterization(p.reference, design, repair="g2")
    with pytest.raises(ValueError, match="repair and retrim apply to B-Rep models"):
        Parameterization(p.reference, design, repair="g0")
    with pytest.raises(ValueError, match="curve 5 out of range"):
        Parameterization(p.reference, design, deformable=[5])
    bare = Parameterization(p.reference, design)
    with pytest.raises(ValueError, match="needs a surface grid"):
        bare.surface_nodes(b)
    with pytest.raises(ValueError, match="give surface_grid too"):
        Parameterization(p.reference, design, volume=p.volume)
    with pytest.raises(ValueError, match="needs a volume deformer"):
        Parameterization(p.reference, design, surface_grid=p.surface_grid).volume_nodes(b)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q", "-s"]))
