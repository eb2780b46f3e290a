"""Design variables (directions, scales, bounds) and the map b -> handle displacements."""

from ._space import Cylindrical as Cylindrical
from ._space import DesignSpace as DesignSpace
from ._space import Dof as Dof

__all__ = ["Cylindrical", "DesignSpace", "Dof"]
