"""Design variables, the differentiable pipeline b -> shape -> grids, and its derivative checks."""

from ._check import GradientCheck as GradientCheck
from ._check import check_gradient as check_gradient
from ._effectiveness import parametric_effectiveness as parametric_effectiveness
from ._parameterization import OUTPUTS as OUTPUTS
from ._parameterization import Parameterization as Parameterization
from ._space import Cylindrical as Cylindrical
from ._space import DesignSpace as DesignSpace
from ._space import Dof as Dof

__all__ = [
    "OUTPUTS",
    "Cylindrical",
    "DesignSpace",
    "Dof",
    "GradientCheck",
    "Parameterization",
    "check_gradient",
    "parametric_effectiveness",
]
