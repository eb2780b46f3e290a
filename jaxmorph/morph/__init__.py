"""Multi-step RBF morphing: steps, their composition, and applying it to a B-Rep."""

from ._apply import morph_brep as morph_brep
from ._apply import select_faces as select_faces
from ._multistep import HandlePositions as HandlePositions
from ._multistep import MorphResult as MorphResult
from ._multistep import MorphStep as MorphStep
from ._multistep import MultiStepMorph as MultiStepMorph

__all__ = [
    "HandlePositions",
    "MorphResult",
    "MorphStep",
    "MultiStepMorph",
    "morph_brep",
    "select_faces",
]
