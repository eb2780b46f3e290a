"""Exchange with OpenCASCADE / cadquery.

``jaxmorph.io`` is the only jaxmorph package that imports OCP or cadquery;
the rest of the library (in particular :mod:`jaxmorph.nurbs`) stays free of
them.  It is also the only package that imports meshio and VTK: CFD meshes
(SU2, VTU, Gmsh, CGNS) are read and written here (:func:`read_mesh`,
:func:`write_mesh`, :class:`Mesh`, :class:`Zone`), and CFD surface grids (SU2
markers, CGNS, meshio formats, plot3d) by :func:`read_surface_grid`.
"""

from ._brep_occ import brep_from_occ as brep_from_occ
from ._brep_to_occ import brep_to_occ as brep_to_occ
from ._check import StepCheck as StepCheck
from ._check import check_step as check_step
from ._files import atomic_output as atomic_output
from ._mesh import Mesh as Mesh
from ._mesh import Zone as Zone
from ._mesh import read_mesh as read_mesh
from ._mesh import write_mesh as write_mesh
from ._occ_nurbs import curve_from_occ as curve_from_occ
from ._occ_nurbs import curve_to_occ as curve_to_occ
from ._occ_nurbs import surface_from_occ as surface_from_occ
from ._occ_nurbs import surface_to_occ as surface_to_occ
from ._sample import curve_points as curve_points
from ._sample import surface_points as surface_points
from ._sensitivity import read_sensitivity as read_sensitivity
from ._sensitivity import read_su2_sensitivity as read_su2_sensitivity
from ._sensitivity import write_sensitivity as write_sensitivity
from ._sew import SewReport as SewReport
from ._step import LENGTH_UNITS as LENGTH_UNITS
from ._step import read_iges as read_iges
from ._step import read_step as read_step
from ._step import write_step as write_step
from ._su2_convention import SU2Convention as SU2Convention
from ._su2_convention import read_su2_config as read_su2_config
from ._su2_convention import su2_convention as su2_convention
from ._surface_grid import SurfaceGrid as SurfaceGrid
from ._surface_grid import read_plot3d as read_plot3d
from ._surface_grid import read_su2_markers as read_su2_markers
from ._surface_grid import read_surface_grid as read_surface_grid
from ._surface_grid import write_surface_grid as write_surface_grid
from ._wall_normals import wall_normals as wall_normals

__all__ = [
    "LENGTH_UNITS", "Mesh", "SU2Convention", "SewReport", "StepCheck", "SurfaceGrid", "Zone",
    "atomic_output", "brep_from_occ", "brep_to_occ", "check_step", "curve_from_occ", "curve_points",
    "curve_to_occ", "read_iges", "read_mesh", "read_plot3d", "read_sensitivity", "read_step",
    "read_su2_config", "read_su2_markers", "read_su2_sensitivity", "read_surface_grid",
    "su2_convention", "surface_from_occ", "surface_points", "surface_to_occ", "wall_normals",
    "write_mesh", "write_sensitivity", "write_step", "write_surface_grid",
]
