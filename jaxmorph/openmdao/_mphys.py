r"""MPhys geometry: a builder and a component that morph the solvers' coordinates.

MPhys (2.x) runs a geometry subsystem between each discipline's mesh and its
solver: for discipline ``aero`` it takes the mesh coordinates as
``x_aero0_geometry_input`` and returns the morphed jig shape as
``x_aero0_geometry_output`` (``mphys.MPhysVariables``: ``...Geometry.
COORDINATES_INPUT`` / ``COORDINATES_OUTPUT``; ``struct`` and ``thermal``
likewise).  `MPhysGeometry` is that subsystem for a `jaxmorph.Parameterization`,
in the way of pyGeo's ``OM_DVGEOCOMP``: one component per model, one point
set per discipline, added with `MPhysGeometry.nom_add_discipline_coords`
(usually from the enclosing group's ``configure``); `GeometryBuilder` is the
`mphys.Builder` whose ``get_mesh_coordinate_subsystem`` returns it.

Each point set is fixed when it is added: its points are projected once onto
the reference model (``follow="surface"``: nodes of a surface mesh) or kept
as they are (``follow="morph"``: points off the surface, e.g. structural
nodes inside a wing, moved by the RBF morph itself).  The output is

$$x_{out} = x_{in} + \bigl(X(b) - X(0)\bigr),$$

the input coordinates plus the displacement of the point set, so that
$x_{out} = x_{in}$ at b = 0 exactly and $\partial x_{out}/\partial x_{in} = I$
(declared, or added in the matrix-vector products).  Derivatives in the
design variables are those of `GeometryComponent`, in both modes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from ._component import GeometryComponent

try:  # MPhys is optional: without it the builder is a plain class with the same methods
    from mphys import Builder as _Builder
except ImportError:  # pragma: no cover - exercised only without mphys
    _Builder = object

__all__ = ["GeometryBuilder", "MPhysGeometry", "discipline_names"]

_FOLLOW = ("surface", "morph")


def discipline_names(discipline) -> tuple[str, str]:
    """``(input name, output name)`` of a discipline's geometry coordinates.

    ``discipline`` is a short name (``"aero"`` -> ``("x_aero0_geometry_input",
    "x_aero0_geometry_output")``, MPhys's convention) or an object with
    ``COORDINATES_INPUT`` and ``COORDINATES_OUTPUT`` attributes such as
    ``mphys.MPhysVariables.Aerodynamics.Surface.Geometry``.
    """
    if isinstance(discipline, str):
        if not discipline.isidentifier():
            raise ValueError(f"discipline must be a name such as 'aero', got {discipline!r}")
        return f"x_{discipline}0_geometry_input", f"x_{discipline}0_geometry_output"
    try:
        return str(discipline.COORDINATES_INPUT), str(discipline.COORDINATES_OUTPUT)
    except AttributeError:
        raise ValueError("discipline must be a name or have COORDINATES_INPUT and COORDINATES_OUTPUT "
                         f"(mphys.MPhysVariables...Geometry), got {discipline!r}") from None


class MPhysGeometry(GeometryComponent):
    """The MPhys geometry component: named point sets in, morphed point sets out.

    Args:
        parameterization: the `jaxmorph.Parameterization`.
        constraints, groups, derivatives: as for `GeometryComponent`.
        outputs: grid outputs of the parameterization itself (default: none;
            the point sets are the outputs).
        grid_options: keyword arguments for the projection of
            ``follow="surface"`` point sets (`jaxmorph.project_surface_grid`).
    """

    def __init__(self, parameterization, *, constraints: Mapping[str, Callable] | None = None,
                 groups=None, derivatives: str = "dense", outputs=None, grid_options: dict | None = None,
                 **kwargs):
        super().__init__(parameterization, outputs=outputs or {}, constraints=constraints, groups=groups,
                         derivatives=derivatives, **kwargs)
        self.grid_options = dict(grid_options or {})
        self._point_sets: dict[str, dict] = {}  # output name -> {"input", "points", "base"}
        self._added: set[str] = set()
        self._set_up = False

    def nom_add_discipline_coords(self, discipline, points=None, *, follow: str = "surface") -> str:
        """Add the coordinates of one discipline (``"aero"``, ``"struct"``, ...) as a point set.

        Args:
            discipline: a name or an ``mphys.MPhysVariables`` geometry class
                (see `discipline_names`).
            points: the discipline's reference coordinates, (N, 3) or flat
                (3 N); they are projected here, once.
            follow: ``"surface"`` (projected onto the reference model) or
                ``"morph"`` (moved by the RBF morph: points off the surface).

        Returns:
            The output name.  Called after ``setup`` (from a group's
            ``configure``) it adds the input and the output at once.
        """
        if points is None:
            raise ValueError("points: the discipline's reference coordinates are needed to project them "
                             "(MPhys meshes give them, e.g. from the solver's get_surface_coordinates)")
        if follow not in _FOLLOW:
            raise ValueError(f"follow must be one of {_FOLLOW}, got {follow!r}")
        input_name, output_name = discipline_names(discipline)
        return self.nom_add_point_set(points, output_name, input_name, follow=follow)

    def nom_add_point_set(self, points, output_name: str, input_name: str, *, follow: str = "surface") -> str:
        """Add a point set under explicit names (`nom_add_discipline_coords` uses MPhys's)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if output_name in self.groups or input_name in self.groups or output_name in self._constraints:
            raise ValueError(f"point set {output_name!r}: the name is already in use")
        options = self.grid_options if follow == "surface" else None
        self.output_set.add_point_set(output_name, points, follow=follow, grid_options=options)
        base = np.asarray(self.output_set.values(self.parameterization.zeros(), output_name)[output_name])
        self._point_sets[output_name] = {"input": input_name, "points": points, "base": base.reshape(-1)}
        if self._set_up and output_name not in self._added:
            self._add_point_set_variables(output_name)
        return output_name

    @property
    def point_sets(self) -> tuple[str, ...]:
        return tuple(self._point_sets)

    # -- OpenMDAO set-up ---------------------------------------------------------------

    def setup(self):
        self._added = set()
        self.matrix_free = self.options["derivatives"] == "matrix_free"
        for name, idx in self.groups.items():
            self.add_input(name, val=np.zeros(idx.size), desc=f"design variables (DoFs {idx.tolist()})")
        for name in self.output_set.names:
            if name in self._point_sets:
                self._add_point_set_variables(name)
            else:
                self._add_output(name)
        self._set_up = True

    def _add_point_set_variables(self, name: str):
        ps = self._point_sets[name]
        flat = ps["points"].reshape(-1)
        self.add_input(ps["input"], val=flat, tags=["mphys_coordinates"])
        self.add_output(name, val=flat, tags=["mphys_coordinates"])
        self._added.add(name)

    def setup_partials(self):
        if self.options["derivatives"] != "dense":
            return
        for name in self.output_set.names:
            if name not in self._added and name in self._point_sets:
                continue  # added after set-up: not an output of this component
            self.declare_partials(name, list(self.groups))
            if name in self._point_sets:
                rows = np.arange(self._point_sets[name]["points"].size)
                self.declare_partials(name, self._point_sets[name]["input"], rows=rows, cols=rows, val=1.0)

    # -- evaluation ----------------------------------------------------------------------

    def _active(self) -> tuple[str, ...]:
        return tuple(n for n in self.output_set.names if n not in self._point_sets or n in self._added)

    def compute(self, inputs, outputs):
        self.counts["compute"] += 1
        for name, value in self._values(self._design(inputs)).items():
            value = np.asarray(value).reshape(-1)
            ps = self._point_sets.get(name)
            outputs[name] = value if ps is None else inputs[ps["input"]] + (value - ps["base"])

    def compute_jacvec_product(self, inputs, d_inputs, d_outputs, mode):
        super().compute_jacvec_product(inputs, d_inputs, d_outputs, mode)
        for name, ps in self._point_sets.items():  # d x_out / d x_in = I
            if name in d_outputs and ps["input"] in d_inputs:
                if mode == "fwd":
                    d_outputs[name] += d_inputs[ps["input"]]
                else:
                    d_inputs[ps["input"]] += d_outputs[name]


class GeometryBuilder(_Builder):
    """The MPhys builder of a `MPhysGeometry` (``get_mesh_coordinate_subsystem``).

    Args:
        parameterization: the `jaxmorph.Parameterization`.
        **options: `MPhysGeometry` keywords (``constraints``, ``groups``,
            ``derivatives``, ``grid_options``).

    The component is made once (on the first call) and returned for every
    scenario: a geometry is shared by all of them.  MPhys's geometry
    subsystem has no coupling, pre- or post-coupling part.
    """

    def __init__(self, parameterization, **options):
        self.parameterization = parameterization
        self.options = options
        self._component = None

    def initialize(self, comm):
        pass

    def get_mesh_coordinate_subsystem(self, scenario_name=None) -> MPhysGeometry:
        if self._component is None:
            self._component = MPhysGeometry(self.parameterization, **self.options)
        return self._component

    def get_coupling_group_subsystem(self, scenario_name=None):
        return None

    def get_pre_coupling_subsystem(self, scenario_name=None):
        return None

    def get_post_coupling_subsystem(self, scenario_name=None):
        return None

    def get_number_of_nodes(self) -> int:
        comp = self._component
        if comp is None:
            return 0
        return sum(int(ps["points"].shape[0]) for ps in comp._point_sets.values())

    def get_ndof(self) -> int:
        return 3
