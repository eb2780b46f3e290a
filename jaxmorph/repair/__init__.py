"""Continuity repair of morphed B-Reps: G0 by least squares, with a knot-insertion policy."""

from ._g0 import G0Repair as G0Repair
from ._setup import FaceRefinement as FaceRefinement

__all__ = ["FaceRefinement", "G0Repair"]
