"""CFD surface grids on a B-Rep: projection to (face, u, v), cache, parametric adaptation, update."""

from ._cache import brep_hash as brep_hash
from ._cache import curves_hash as curves_hash
from ._cache import nodes_hash as nodes_hash
from ._curves2d import ProjectedCurveGrid as ProjectedCurveGrid
from ._curves2d import project_curve_grid as project_curve_grid
from ._errors import ProjectionError as ProjectionError
from ._errors import ProjectionWarning as ProjectionWarning
from ._errors import StaleCacheError as StaleCacheError
from ._project import project_surface_grid as project_surface_grid
from ._projected import ProjectedGrid as ProjectedGrid

__all__ = [
    "ProjectedCurveGrid",
    "ProjectedGrid",
    "ProjectionError",
    "ProjectionWarning",
    "StaleCacheError",
    "brep_hash",
    "curves_hash",
    "nodes_hash",
    "project_curve_grid",
    "project_surface_grid",
]
