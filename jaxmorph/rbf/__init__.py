"""Radial basis functions: kernels with safe gradients and `RBFInterpolator`."""

from ._interpolator import RBFInterpolator as RBFInterpolator
from ._interpolator import coincident_pairs as coincident_pairs
from ._interpolator import kernel_matrix as kernel_matrix
from ._interpolator import polynomial_matrix as polynomial_matrix
from ._kernels import COMPACT_KERNELS as COMPACT_KERNELS
from ._kernels import KERNELS as KERNELS
from ._kernels import kernel_function as kernel_function
from ._kernels import min_degree as min_degree
from ._kernels import needs_sigma as needs_sigma

__all__ = [
    "COMPACT_KERNELS",
    "KERNELS",
    "RBFInterpolator",
    "coincident_pairs",
    "kernel_function",
    "kernel_matrix",
    "min_degree",
    "needs_sigma",
    "polynomial_matrix",
]
