"""Walking an OpenCASCADE shape: indexed maps, forward faces and edges, wires and their edges in order.

Shared by the import (`_brep_occ.py`) and the export (`_brep_to_occ.py`):
both number faces, edges and vertices by these maps and walk loops the same way.
"""

from __future__ import annotations

from OCP.BRepTools import BRepTools, BRepTools_WireExplorer
from OCP.TopAbs import (
    TopAbs_EDGE,
    TopAbs_FACE,
    TopAbs_FORWARD,
    TopAbs_SHELL,
    TopAbs_SOLID,
    TopAbs_VERTEX,
    TopAbs_WIRE,
)
from OCP.TopExp import TopExp
from OCP.TopoDS import (
    TopoDS,
    TopoDS_Edge,
    TopoDS_Face,
    TopoDS_Iterator,
    TopoDS_Wire,
)
from OCP.TopTools import TopTools_IndexedMapOfShape

__all__ = ["CONFUSION", "children", "face_wires", "forward_edge", "forward_face", "index_map", "shape_maps",
           "wire_edges"]

# OCC's Precision::Confusion(): the smallest tolerance a shape carries.
CONFUSION = 1e-7

def index_map(shape, kind) -> TopTools_IndexedMapOfShape:
    m = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, kind, m)
    return m


def shape_maps(shape):
    return {
        "faces": index_map(shape, TopAbs_FACE),
        "edges": index_map(shape, TopAbs_EDGE),
        "vertices": index_map(shape, TopAbs_VERTEX),
        "shells": index_map(shape, TopAbs_SHELL),
        "solids": index_map(shape, TopAbs_SOLID),
    }


def forward_face(shape) -> TopoDS_Face:
    return TopoDS.Face_s(shape.Oriented(TopAbs_FORWARD))


def forward_edge(shape) -> TopoDS_Edge:
    return TopoDS.Edge_s(shape.Oriented(TopAbs_FORWARD))


def children(shape):
    it = TopoDS_Iterator(shape)
    while it.More():
        yield it.Value()
        it.Next()


def face_wires(face: TopoDS_Face) -> list[TopoDS_Wire]:
    """Wires of a (FORWARD) face: the outer wire first, then the others in order."""
    wires = [TopoDS.Wire_s(w) for w in children(face) if w.ShapeType() == TopAbs_WIRE]
    if len(wires) > 1:
        outer = BRepTools.OuterWire_s(face)
        if not outer.IsNull():
            wires = [outer] + [w for w in wires if not w.IsSame(outer)]
    return wires


def wire_edges(wire: TopoDS_Wire, face: TopoDS_Face) -> list[TopoDS_Edge]:
    """Edges of a wire in connection order, oriented as used by the face.

    ``BRepTools_WireExplorer`` gives the connection order but skips edges of
    wires it cannot chain (e.g. with INTERNAL edges); the stored order is
    used then, so import and export always walk a wire the same way.
    """
    stored = [TopoDS.Edge_s(e) for e in children(wire) if e.ShapeType() == TopAbs_EDGE]
    explored = []
    exp = BRepTools_WireExplorer(wire, face)
    while exp.More():
        explored.append(TopoDS.Edge_s(exp.Current()))
        exp.Next()
    return explored if len(explored) == len(stored) else stored

