"""NURBS curves and surfaces in JAX: evaluation, derivatives, knot insertion.

Degrees and knot vectors are static; control points and weights are arrays,
so everything here works under ``jit``, ``vmap``, ``grad`` and ``jacfwd``.
"""

from ._curve import NurbsCurve as NurbsCurve
from ._elevate import elevate_curve as elevate_curve
from ._elevate import elevate_surface as elevate_surface
from ._elevate import elevated_knot_vector as elevated_knot_vector
from ._elevate import refine_curve as refine_curve
from ._elevate import refine_surface as refine_surface
from ._elevate import refinement_matrix as refinement_matrix
from ._fit import CurveFit as CurveFit
from ._fit import fit_curve as fit_curve
from ._host import basis_derivatives_numpy as basis_derivatives_numpy
from ._host import curve_derivatives_numpy as curve_derivatives_numpy
from ._host import surface_derivatives_numpy as surface_derivatives_numpy
from ._knots import KnotVector as KnotVector
from ._knots import basis_derivatives as basis_derivatives
from ._knots import basis_functions as basis_functions
from ._knots import find_span as find_span
from ._knots import local_basis_derivatives_numpy as local_basis_derivatives_numpy
from ._knots import local_basis_numpy as local_basis_numpy
from ._surface import NurbsSurface as NurbsSurface

__all__ = [
    "CurveFit",
    "NurbsCurve",
    "NurbsSurface",
    "KnotVector",
    "basis_derivatives",
    "basis_derivatives_numpy",
    "curve_derivatives_numpy",
    "basis_functions",
    "elevate_curve",
    "elevate_surface",
    "elevated_knot_vector",
    "find_span",
    "fit_curve",
    "local_basis_derivatives_numpy",
    "local_basis_numpy",
    "refine_curve",
    "refine_surface",
    "refinement_matrix",
    "surface_derivatives_numpy",
]
