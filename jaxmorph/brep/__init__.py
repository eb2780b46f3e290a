"""The B-Rep pytree (faces, edges, p-curves, static topology) and continuity measures."""

from ._continuity import ContinuityReport as ContinuityReport
from ._continuity import EdgeContinuity as EdgeContinuity
from ._continuity import continuity as continuity
from ._continuity import edge_test_parameters as edge_test_parameters
from ._select import select_faces as select_faces
from ._topology import BRep as BRep
from ._topology import Coedge as Coedge
from ._topology import CoedgeRef as CoedgeRef
from ._topology import Edge as Edge
from ._topology import Face as Face
from ._topology import Loop as Loop
from ._topology import Shell as Shell
from ._topology import Solid as Solid
from ._topology import SourceShape as SourceShape

__all__ = [
    "BRep",
    "Coedge",
    "CoedgeRef",
    "ContinuityReport",
    "Edge",
    "EdgeContinuity",
    "Face",
    "Loop",
    "Shell",
    "Solid",
    "SourceShape",
    "continuity",
    "edge_test_parameters",
    "select_faces",
]
