"""Design variables, the differentiable pipeline b -> shape -> grids, and its derivative checks."""

from ._check import FD_STEP as FD_STEP
from ._check import GradientCheck as GradientCheck
from ._check import check_gradient as check_gradient
from ._constraints import Cylinder as Cylinder
from ._constraints import area as area
from ._constraints import min_distance as min_distance
from ._constraints import point_offset as point_offset
from ._constraints import thickness as thickness
from ._constraints import volume_breakpoints as volume_breakpoints
from ._constraints_3d import Toothpicks as Toothpicks
from ._constraints_3d import thickness_3d as thickness_3d
from ._constraints_curvature import Curvature as Curvature
from ._constraints_curvature import curvature as curvature
from ._constraints_sections import LeadingEdge as LeadingEdge
from ._constraints_sections import LeRadius as LeRadius
from ._constraints_sections import LeTe as LeTe
from ._constraints_sections import le_radius as le_radius
from ._constraints_sections import le_te as le_te
from ._constraints_slab import volume as volume
from ._effectiveness import parametric_effectiveness as parametric_effectiveness
from ._output_set import Linearization as Linearization
from ._output_set import OutputSet as OutputSet
from ._parameterization import OUTPUTS as OUTPUTS
from ._parameterization import Parameterization as Parameterization
from ._space import Cylindrical as Cylindrical
from ._space import DesignSpace as DesignSpace
from ._space import Dof as Dof

__all__ = [
    "FD_STEP",
    "OUTPUTS",
    "Curvature",
    "Cylinder",
    "Cylindrical",
    "DesignSpace",
    "Dof",
    "GradientCheck",
    "LeRadius",
    "LeTe",
    "LeadingEdge",
    "Linearization",
    "OutputSet",
    "Parameterization",
    "Toothpicks",
    "check_gradient",
    "area",
    "curvature",
    "le_radius",
    "le_te",
    "min_distance",
    "parametric_effectiveness",
    "point_offset",
    "thickness",
    "thickness_3d",
    "volume",
    "volume_breakpoints",
]
