"""Host-side sampling of a model's surfaces, for pictures and exported previews (no JAX compiles)."""

from __future__ import annotations

import numpy as np

from ..nurbs import curve_derivatives_numpy, surface_derivatives_numpy

__all__ = ["curve_points", "surface_points"]


def surface_points(surface, u, v) -> np.ndarray:
    """Points ``(m, 3)`` of a `NurbsSurface` at the parameters ``(u, v)`` (equal sizes), in NumPy."""
    return surface_derivatives_numpy(surface, u, v, order=0)[:, 0, 0]


def curve_points(curve, t) -> np.ndarray:
    """Points ``(m, dim)`` of a `NurbsCurve` (a 3-D edge curve or a 2-D p-curve) at ``t``, in NumPy."""
    return curve_derivatives_numpy(curve, t, 0)[:, 0, :]
