"""OpenMDAO components and the MPhys geometry builder over a `jaxmorph.Parameterization`.

Optional: ``pip install "jaxmorph[openmdao]"`` (OpenMDAO, MPhys).  ``import
jaxmorph`` does not import this package (nor OpenMDAO).
"""

from ._component import GeometryComponent as GeometryComponent
from ._mphys import GeometryBuilder as GeometryBuilder
from ._mphys import MPhysGeometry as MPhysGeometry
from ._mphys import discipline_names as discipline_names

__all__ = ["GeometryBuilder", "GeometryComponent", "MPhysGeometry", "discipline_names"]
