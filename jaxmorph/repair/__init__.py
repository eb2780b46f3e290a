"""Continuity repair of morphed B-Reps: G0 by least squares, with a knot-insertion policy; G1 by
constrained least squares; re-trimming where deformable faces meet fixed ones."""

from ._g0 import G0Corrections as G0Corrections
from ._g0 import G0Repair as G0Repair
from ._g0 import G0Report as G0Report
from ._g0 import RepairError as RepairError
from ._g1 import G1Repair as G1Repair
from ._retrim import JunctionPoints as JunctionPoints
from ._retrim import Retrim as Retrim
from ._setup import FaceRefinement as FaceRefinement

__all__ = ["FaceRefinement", "G0Corrections", "G0Repair", "G0Report", "G1Repair", "JunctionPoints",
           "RepairError", "Retrim"]
