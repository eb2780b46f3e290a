"""jaxmorph.openmdao: `GeometryComponent` and the MPhys geometry, checked by OpenMDAO itself.

Two small B-Rep models (few DoFs, coarse gmsh grids, so that they compile
quickly):

* ``wing``: the bundled demo wing, whose planar tip cap the morph opens:
  G0 repair; constraints: the enclosed volume and a point of the skin;
* ``wing_body``: the wing fused to a fixed body of revolution: G0 repair
  and re-trimming of the junction (the body's grid nodes follow the new
  trimming); constraint: a point of the wing skin near the root.

References: OpenMDAO's ``check_partials`` and ``check_totals`` with central
differences (step 1e-4 in b, which is O(1)), in both derivative modes.
The error measure is the largest difference over the largest finite-
difference entry of each sub-Jacobian (OpenMDAO's own "rel error" is taken
entry by entry, at the worst entry, which for entries of ~1e-9 measures the
differences' noise, not the derivative).
"""

from __future__ import annotations

import os

import grid_cases
import jax.numpy as jnp
import numpy as np
import pytest

om = pytest.importorskip("openmdao.api")

import jaxmorph as jm  # noqa: E402
from jaxmorph.design import Parameterization, point_offset, volume, volume_breakpoints  # noqa: E402
from jaxmorph.openmdao import GeometryBuilder, GeometryComponent, MPhysGeometry, discipline_names  # noqa: E402

FD = {"method": "fd", "form": "central", "step": 1e-4}
TOL = 1e-6


class Case:
    def __init__(self, name, param, constraints, b):
        self.name, self.param, self.constraints, self.b = name, param, constraints, np.asarray(b, float)


def _wing():
    from jaxmorph.cli._demo import bundled_model

    brep = jm.read_step(bundled_model())
    mesh = grid_cases.gmsh_surface_mesh(bundled_model(), 0.4)
    handles = [[-0.5, 1.3, -0.5], [1.5, 1.3, -0.5], [0.5, 2.6, 0.0]]
    root = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.0, 0.08], [0.3, 0.0, -0.05]]
    step = jm.MorphStep(handles, "inverse_multiquadric", 2.4, fixed=root)
    dofs = [jm.Dof(0, k, "z", 0.05, lower=-2.0, upper=2.0) for k in range(3)] + [jm.Dof(0, 2, "x", 0.05)]
    param = Parameterization(brep, jm.DesignSpace([step], dofs), repair="g0", surface_grid=mesh.nodes)
    breaks = volume_breakpoints(param.reference)
    # the skin is the read model's largest face (G0's refinement makes the tip cap larger than it)
    skin = int(np.argmax([f.surface.control_points.size for f in brep.faces]))
    tip = jnp.array([[0.5, 0.9]])
    constraints = {"volume": lambda m: volume(m, breaks=breaks),
                   "tip": lambda m: point_offset(m.faces[skin].surface, tip, jnp.zeros(3))}
    return Case("wing", param, constraints, [0.3, -0.2, 0.5, 1.0])


def _wing_body():
    brep, mesh = grid_cases.wing_body_case(0.4)
    wing = [i for i, f in enumerate(brep.faces)
            if np.asarray(f.surface.control_points).reshape(-1, 3)[:, 1].min() > -1e-9]
    body = [i for i in range(len(brep.faces)) if i not in wing]
    handles = [[0.0, 0.35, 0.0], [1.0, 0.35, 0.0], [0.5, 0.0, 0.0], [0.6, 1.0, 0.03]]
    step = jm.MorphStep(handles, "wendland_c2", 1.8)
    dofs = [jm.Dof(0, 0, "z", 0.02), jm.Dof(0, 1, "z", 0.02), jm.Dof(0, 3, "x", 0.02)]
    param = Parameterization(brep, jm.DesignSpace([step], dofs), retrim=body, repair="g0",
                             surface_grid=mesh.nodes)
    skin = max(param.deformable, key=lambda i: param.reference.faces[i].surface.control_points.size)
    constraints = {"root": lambda m: point_offset(m.faces[skin].surface, jnp.array([[0.3, 0.2]]),
                                                  jnp.zeros(3))}
    return Case("wing_body", param, constraints, [0.3, -0.2, 0.5])


@pytest.fixture(scope="module", autouse=True)
def _workdir(tmp_path_factory):
    """OpenMDAO's output folders (``<problem>_out``) go to a temporary folder, not the current one."""
    old = os.environ.get("OPENMDAO_WORKDIR")
    os.environ["OPENMDAO_WORKDIR"] = str(tmp_path_factory.mktemp("openmdao"))
    yield
    if old is None:
        os.environ.pop("OPENMDAO_WORKDIR", None)
    else:
        os.environ["OPENMDAO_WORKDIR"] = old


_BUILDERS = {"wing": _wing, "wing_body": _wing_body}
_CASES: dict[str, Case] = {}


def _case(name: str) -> Case:
    if name not in _CASES:
        _CASES[name] = _BUILDERS[name]()
    return _CASES[name]


@pytest.fixture(scope="module", params=list(_BUILDERS))
def case(request):
    return _case(request.param)


@pytest.fixture(scope="module")
def wing():
    return _case("wing")


def _groups(case: Case) -> dict:
    n = case.param.size
    return {"shape": list(range(n - 1)), "sweep": [n - 1]}


def _problem(case: Case, mode: str, derivatives: str, *, constraints=True, objective=True):
    prob = om.Problem(reports=False)
    comp = GeometryComponent(case.param, constraints=case.constraints if constraints else None,
                             groups=_groups(case), derivatives=derivatives)
    prob.model.add_subsystem("geo", comp)
    n = 3 * case.param.surface_grid.n_nodes
    if objective:
        prob.model.add_subsystem("obj", om.ExecComp("f = sum(x**2)", x=np.zeros(n)))
        prob.model.connect("geo.x_aero0", "obj.x")
        prob.model.add_objective("obj.f")
    comp.add_design_vars(prob.model, "geo.")
    if constraints:
        for name in case.constraints:
            prob.model.add_constraint("geo." + name, upper=10.0)
    prob.setup(mode=mode)
    for group, idx in comp.groups.items():
        prob.set_val("geo." + group, case.b[idx])
    prob.run_model()
    return prob, comp


def _errors(data) -> dict:
    """``{(of, wrt, kind): max |J - J_fd| / max |J_fd|}`` of check_partials / check_totals data."""
    out = {}
    for key, info in data.items():
        fd = np.asarray(info["J_fd"])
        fd = fd[0] if fd.ndim == 3 else fd
        scale = np.abs(fd).max()
        for kind in ("J_fwd", "J_rev"):
            if info.get(kind) is not None:
                out[(*key, kind)] = np.abs(np.asarray(info[kind]) - fd).max() / scale if scale else \
                    np.abs(np.asarray(info[kind])).max()
    return out


@pytest.mark.parametrize("derivatives", ["dense", "matrix_free"])
def test_check_partials(case, derivatives, capsys):
    prob, comp = _problem(case, "rev", derivatives, objective=False)
    data = prob.check_partials(out_stream=None, **FD)["geo"]
    errors = _errors(data)
    kinds = {k[2] for k in errors}
    assert kinds == ({"J_fwd"} if derivatives == "dense" else {"J_fwd", "J_rev"})
    assert {k[0] for k in errors} == {"x_aero0", *case.constraints}
    assert {k[1] for k in errors} == set(comp.groups)
    worst = max(errors, key=errors.get)
    with capsys.disabled():
        print(f"\n{case.name} ({case.param}), {derivatives}: check_partials worst "
              f"{errors[worst]:.2e} at {worst}")
    assert errors[worst] <= TOL


@pytest.mark.parametrize("mode", ["fwd", "rev"])
def test_check_totals(case, mode, capsys):
    derivatives = "matrix_free" if mode == "rev" else "dense"
    prob, comp = _problem(case, mode, derivatives)
    data = prob.check_totals(out_stream=None, **FD)
    errors = _errors(data)
    assert len(errors) == (1 + len(case.constraints)) * len(comp.groups)
    worst = max(errors, key=errors.get)
    with capsys.disabled():
        print(f"\n{case.name}, {mode} mode ({derivatives}): check_totals worst "
              f"{errors[worst]:.2e} at {worst}")
    assert errors[worst] <= TOL


def test_reverse_mode_with_constraint_seeds_skips_the_surface(wing):
    """Totals of the constraints only, in reverse mode: the grid update is never pulled back."""
    prob, comp = _problem(wing, "rev", "matrix_free", objective=False)
    totals = prob.compute_totals()
    assert comp.counts["vjp"] > 0
    assert set(comp.pulled) == set(wing.constraints)  # x_aero0 never linearized nor pulled back
    # the same totals from the dense component
    ref, _ = _problem(wing, "rev", "dense", objective=False)
    expected = ref.compute_totals()
    for key, value in expected.items():
        assert np.allclose(totals[key], value, rtol=1e-10, atol=1e-14 * np.abs(value).max())


def test_outputs_and_design_variables(wing):
    p = wing.param
    comp = GeometryComponent(p, outputs={"x_surface": "surface_nodes", "cp": "control_points"},
                             constraints=wing.constraints, groups={"a": [0, 1], "c": slice(3, 4)})
    prob = om.Problem(reports=False)
    prob.model.add_subsystem("geo", comp)
    prob.setup()
    prob.set_val("geo.a", wing.b[:2])
    prob.set_val("geo.c", wing.b[3:])
    prob.run_model()
    b = wing.b.copy()
    b[2] = 0.0  # in no group: held at zero
    x = np.asarray(p.surface_nodes(b)).ravel()
    assert np.allclose(prob.get_val("geo.x_surface"), x, rtol=0, atol=1e-14)
    assert np.allclose(prob.get_val("geo.cp"), np.asarray(p.control_points(b)).ravel(), rtol=0, atol=1e-14)
    assert comp.constraint_names == tuple(wing.constraints)
    options = comp.design_var_options("a")
    assert np.array_equal(options["lower"], [-2.0, -2.0]) and np.array_equal(options["upper"], [2.0, 2.0])
    assert comp.design_var_options("c") == {"lower": None, "upper": None}
    assert np.array_equal(comp.dof_scales("a"), [0.05, 0.05])
    with pytest.raises(ValueError, match="more than one place"):
        GeometryComponent(p, groups={"a": [0, 1], "b": [1]})
    with pytest.raises(ValueError, match="out of range"):
        GeometryComponent(p, groups={"a": [7]})
    with pytest.raises(ValueError, match="derivatives"):
        GeometryComponent(p, derivatives="exact")
    with pytest.raises(ValueError, match="outputs"):
        GeometryComponent(p, outputs={"x": "nodes"})


def _mphys_problem(case: Case, derivatives: str):
    from mphys import MPhysVariables

    p = case.param
    aero = p.surface_grid.nodes[::2]  # a coarser aero surface mesh: projected once
    lo, hi = p.reference.bounding_box()
    rng = np.random.default_rng(0)
    struct = np.asarray(lo) + (np.asarray(hi) - np.asarray(lo)) * rng.uniform(0.2, 0.8, size=(7, 3))

    class Mesh(om.IndepVarComp):
        def setup(self):
            self.add_output("x_aero0_mesh", val=aero.ravel())
            self.add_output("x_struct0_mesh", val=struct.ravel())

    builder = GeometryBuilder(p, constraints=case.constraints, groups=_groups(case), derivatives=derivatives)

    class Model(om.Group):
        def setup(self):
            self.add_subsystem("mesh", Mesh())
            self.add_subsystem("geometry", builder.get_mesh_coordinate_subsystem())

        def configure(self):
            geo = self.geometry
            geo.nom_add_discipline_coords(MPhysVariables.Aerodynamics.Surface.Geometry, aero)
            geo.nom_add_discipline_coords("struct", struct, follow="morph")
            self.connect("mesh.x_aero0_mesh", "geometry.x_aero0_geometry_input")
            self.connect("mesh.x_struct0_mesh", "geometry.x_struct0_geometry_input")

    prob = om.Problem(Model(), reports=False)
    prob.setup(mode="rev")
    return prob, builder, aero, struct


@pytest.mark.parametrize("derivatives", ["dense", "matrix_free"])
def test_mphys_geometry_point_sets(wing, derivatives, capsys):
    prob, builder, aero, struct = _mphys_problem(wing, derivatives)
    geo = builder.get_mesh_coordinate_subsystem()
    assert isinstance(geo, MPhysGeometry) and builder.get_mesh_coordinate_subsystem("cruise") is geo
    assert geo.point_sets == ("x_aero0_geometry_output", "x_struct0_geometry_output")
    assert builder.get_number_of_nodes() == aero.shape[0] + struct.shape[0]
    prob.run_model()  # b = 0: the coordinates come back exactly
    assert np.array_equal(prob.get_val("geometry.x_aero0_geometry_output"), aero.ravel())
    assert np.array_equal(prob.get_val("geometry.x_struct0_geometry_output"), struct.ravel())
    for group, idx in geo.groups.items():
        prob.set_val("geometry." + group, wing.b[idx])
    prob.run_model()
    p = wing.param
    b = jnp.asarray(wing.b)
    moved_aero = prob.get_val("geometry.x_aero0_geometry_output").reshape(-1, 3)
    grid = jm.project_surface_grid(p.reference, aero)  # the same projection, evaluated on its own
    expected = aero + np.asarray(grid.update(p.brep(b), adapt=())) - np.asarray(grid.update(p.reference))
    assert np.abs(moved_aero - expected).max() <= 1e-12
    moved = np.asarray(p.design.morph(jnp.asarray(struct), p.design.displacements(b)).points)
    assert np.abs(prob.get_val("geometry.x_struct0_geometry_output").reshape(-1, 3) - moved).max() <= 1e-14
    data = prob.check_partials(out_stream=None, **FD)["geometry"]
    errors = _errors(data)
    assert {k[1] for k in errors} == set(geo.groups) | {"x_aero0_geometry_input", "x_struct0_geometry_input"}
    worst = max(errors, key=errors.get)
    with capsys.disabled():
        print(f"\nMPhys geometry, {derivatives}: check_partials worst {errors[worst]:.2e} at {worst}")
    assert errors[worst] <= TOL


def test_discipline_names():
    from mphys import MPhysVariables

    assert discipline_names("aero") == (MPhysVariables.Aerodynamics.Surface.Geometry.COORDINATES_INPUT,
                                        MPhysVariables.Aerodynamics.Surface.Geometry.COORDINATES_OUTPUT)
    assert discipline_names(MPhysVariables.Structures.Geometry) == ("x_struct0_geometry_input",
                                                                   "x_struct0_geometry_output")
    with pytest.raises(ValueError, match="discipline"):
        discipline_names(3)
