"""jaxmorph: differentiable RBF morphing of B-Rep (NURBS) CAD models.

Importing jaxmorph turns on JAX's 64-bit mode (``jax_enable_x64``): every
array jaxmorph makes is float64, and so is every other JAX array created in
the same process afterwards.  Geometry tolerances of 1e-12 relative to a
model's size need it.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._compile_cache import enable_compilation_cache as enable_compilation_cache  # noqa: E402
from .brep import BRep as BRep  # noqa: E402
from .brep import ContinuityReport as ContinuityReport  # noqa: E402
from .brep import continuity as continuity  # noqa: E402
from .design import Cylindrical as Cylindrical  # noqa: E402
from .design import DesignSpace as DesignSpace  # noqa: E402
from .design import Dof as Dof  # noqa: E402
from .design import Parameterization as Parameterization  # noqa: E402
from .design import check_gradient as check_gradient  # noqa: E402
from .grid import ProjectedGrid as ProjectedGrid  # noqa: E402
from .grid import StaleCacheError as StaleCacheError  # noqa: E402
from .grid import project_surface_grid as project_surface_grid  # noqa: E402
from .morph import MorphStep as MorphStep  # noqa: E402
from .morph import MultiStepMorph as MultiStepMorph  # noqa: E402
from .morph import morph_brep as morph_brep  # noqa: E402
from .nurbs import NurbsCurve as NurbsCurve  # noqa: E402
from .nurbs import NurbsSurface as NurbsSurface  # noqa: E402
from .rbf import RBFInterpolator as RBFInterpolator  # noqa: E402
from .repair import G0Repair as G0Repair  # noqa: E402
from .repair import G1Repair as G1Repair  # noqa: E402
from .repair import RepairError as RepairError  # noqa: E402
from .repair import Retrim as Retrim  # noqa: E402
from .volume import VolumeDeformer as VolumeDeformer  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "BRep",
    "ContinuityReport",
    "Cylindrical",
    "DesignSpace",
    "Dof",
    "G0Repair",
    "RepairError",
    "G1Repair",
    "MorphStep",
    "MultiStepMorph",
    "NurbsCurve",
    "NurbsSurface",
    "Parameterization",
    "ProjectedGrid",
    "RBFInterpolator",
    "Retrim",
    "StaleCacheError",
    "VolumeDeformer",
    "__version__",
    "check_gradient",
    "continuity",
    "enable_compilation_cache",
    "morph_brep",
    "project_surface_grid",
    "read_iges",
    "read_mesh",
    "read_sensitivity",
    "read_step",
    "read_su2_sensitivity",
    "read_surface_grid",
    "write_mesh",
    "write_step",
]

# STEP/IGES exchange needs OpenCASCADE (OCP), slow to import and allowed only
# in jaxmorph.io (as is meshio, for read_mesh / write_mesh): these names
# import it on first use.
_LAZY_IO = ("read_iges", "read_step", "write_step", "read_mesh", "write_mesh", "read_surface_grid",
            "read_su2_sensitivity", "read_sensitivity")


def __getattr__(name: str):
    if name in _LAZY_IO:
        from . import io

        return getattr(io, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY_IO))
