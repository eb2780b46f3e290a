"""Checks of a written STEP file with OpenCASCADE: validity, counts, tolerances, volume."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from OCP.BRep import BRep_Tool
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepGProp import BRepGProp
from OCP.GProp import GProp_GProps
from OCP.IFSelect import IFSelect_ReturnStatus
from OCP.STEPControl import STEPControl_Reader
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID, TopAbs_VERTEX
from OCP.TopExp import TopExp
from OCP.TopoDS import TopoDS
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape

__all__ = ["StepCheck", "check_step"]


@dataclass(frozen=True)
class StepCheck:
    """What OpenCASCADE sees in a STEP file.

    Attributes:
        valid: ``BRepCheck_Analyzer`` verdict.
        counts: numbers of solids, shells, faces, edges, vertices.
        max_edge_tolerance: the largest edge tolerance (OCC raises edge
            tolerances to absorb gaps, so this exposes defects that
            ``valid`` hides), in OCC's units (mm).
        volume: total volume of the solids (0 without solids), mm^3.
        free_edges: edges that bound only one face (seams and degenerate
            edges are not counted): 0 for a closed model that sews.
    """

    valid: bool
    counts: dict
    max_edge_tolerance: float
    volume: float
    free_edges: int = 0


def _count(shape, kind) -> int:
    m = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, kind, m)
    return m.Size()


def check_step(path) -> StepCheck:
    """Read ``path`` with OCC (lengths in mm) and report validity, counts, tolerances, volume."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    reader = STEPControl_Reader()
    if reader.ReadFile(str(path)) != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise ValueError(f"{path}: OpenCASCADE could not read this file as STEP")
    reader.TransferRoots()
    shape = reader.OneShape()
    counts = {
        "solids": _count(shape, TopAbs_SOLID),
        "shells": _count(shape, TopAbs_SHELL),
        "faces": _count(shape, TopAbs_FACE),
        "edges": _count(shape, TopAbs_EDGE),
        "vertices": _count(shape, TopAbs_VERTEX),
    }
    edges = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_EDGE, edges)
    tol = max((BRep_Tool.Tolerance_s(TopoDS.Edge_s(edges.FindKey(i)))
               for i in range(1, edges.Size() + 1)), default=0.0)
    volume = 0.0
    if counts["solids"]:
        props = GProp_GProps()
        BRepGProp.VolumeProperties_s(shape, props)
        volume = float(props.Mass())
    return StepCheck(bool(BRepCheck_Analyzer(shape).IsValid()), counts, float(tol), volume,
                     _free_edges(shape))


def _free_edges(shape) -> int:
    """Edges used by exactly one face, once (a seam is used twice by its face)."""
    faces_of = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, faces_of)
    free = 0
    for i in range(1, faces_of.Extent() + 1):
        edge = TopoDS.Edge_s(faces_of.FindKey(i))
        if BRep_Tool.Degenerated_s(edge):
            continue
        faces = list(faces_of.FindFromIndex(i))
        one_face = all(f.IsSame(faces[0]) for f in faces)
        if one_face and not BRep_Tool.IsClosed_s(edge, TopoDS.Face_s(faces[0])):
            free += 1
    return free
