"""NURBS curves and surfaces in JAX: evaluation, derivatives, knot insertion.

Degrees and knot vectors are static; control points and weights are arrays,
so everything here works under ``jit``, ``vmap``, ``grad`` and ``jacfwd``.
"""

from ._curve import NurbsCurve as NurbsCurve
from ._knots import basis_derivatives as basis_derivatives
from ._knots import basis_functions as basis_functions
from ._knots import find_span as find_span
from ._surface import NurbsSurface as NurbsSurface

__all__ = [
    "NurbsCurve",
    "NurbsSurface",
    "basis_derivatives",
    "basis_functions",
    "find_span",
]
