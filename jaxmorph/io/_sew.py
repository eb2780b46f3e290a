"""Sewing of unsewn models (bare patches) on import: `SewReport` and the helpers behind ``sew=``.

IGES files, and STEP files of bare patches, often hold faces that share no
edge: each patch has its own boundary curves, coincident with its
neighbours' only to within the exporting system's tolerance.  To jaxmorph
such a model has no shared edges, so continuity measures, G0 repair and
re-trimming have nothing to hold together.  ``BRepBuilderAPI_Sewing``
merges boundary edges that lie within a tolerance of each other into shared
edges and groups the faces into shells.

The tolerance is taken from the file (IGES: the global section's
"minimum user-intended resolution"; STEP: the length uncertainty of the
representation context), else from the largest tolerance OCC gave the
translated shape, and never below ``1e-7`` of the model's diagonal.

What sewing did is measured, not assumed: the number of edges it joined,
the largest distance between two edges it joined (sampled at 9 points of
each, projected onto the other's curve), the edges still used by one face
only and the faces that share no edge with any other face.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from OCP.Bnd import Bnd_Box
from OCP.BRep import BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex, BRepBuilderAPI_Sewing
from OCP.BRepExtrema import BRepExtrema_DistShapeShape
from OCP.BRepGProp import BRepGProp
from OCP.GeomAPI import GeomAPI_ProjectPointOnCurve
from OCP.GProp import GProp_GProps
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_VERTEX
from OCP.TopExp import TopExp
from OCP.TopoDS import TopoDS
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape

__all__ = ["SewReport"]

_MIN_RELATIVE = 1e-7  # smallest sewing tolerance, relative to the model's diagonal


class SewReport(NamedTuple):
    """What sewing did to a model (lengths in the model's unit).

    Attributes:
        tolerance: the sewing tolerance used.
        source: where it came from (``"file"``, ``"shape"``, ``"argument"``,
            ``"diagonal"``).
        faces: faces sewn.
        edges_joined: shared edges made by sewing (pairs of free edges merged).
        largest_gap: the largest distance between two edges that were joined.
        free_edges: edges used by one face only after sewing (an open
            shell's boundary, or gaps wider than the tolerance).
        free_faces: faces that share no edge with any other face after sewing
            (collapsed faces, of area below tolerance x diagonal, not counted).
        shells: shells after sewing; ``closed_shells`` of them closed.
        shared_before: edges shared by two faces before sewing.
        dropped_faces: faces sewing removed as degenerate (collapsed to
            a point or a line within the tolerance).
    """

    tolerance: float
    source: str
    faces: int
    edges_joined: int
    largest_gap: float
    free_edges: int
    free_faces: int
    shells: int
    closed_shells: int
    shared_before: int
    dropped_faces: int = 0

    def __str__(self) -> str:
        return (f"sewn at tolerance {self.tolerance:.3g} ({self.source}): "
                f"{self.edges_joined} edge(s) joined, "
                f"largest gap closed {self.largest_gap:.3g}, {self.free_edges} free edge(s), "
                f"{self.free_faces} of {self.faces} face(s) left free, {self.shells} shell(s) "
                f"({self.closed_shells} closed)")


def _area(face) -> float:
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props)
    return abs(props.Mass())


def edge_usage(shape, min_area: float = 0.0) -> tuple[int, int, int]:
    """(faces, edges shared by two or more faces, faces sharing no edge) of an OCC shape.

    Degenerated edges and seams (an edge used twice by one face) do not count as shared;
    faces of area ``min_area`` or less (collapsed patches) are not counted as sharing no edge.
    """
    m = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, m)
    faces = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_FACE, faces)
    linked = set()
    shared = 0
    for i in range(1, m.Extent() + 1):
        if BRep_Tool.Degenerated_s(TopoDS.Edge_s(m.FindKey(i))):
            continue
        users = {faces.FindIndex(f) for f in m.FindFromIndex(i)}
        if len(users) > 1:
            shared += 1
            linked |= users
    lonely = [i for i in range(1, faces.Extent() + 1) if i not in linked]
    if min_area > 0:
        lonely = [i for i in lonely if _area(faces(i)) > min_area]
    return faces.Extent(), shared, len(lonely)


def looks_unsewn(shape) -> bool:
    """True when the shape has several faces and no edge shared by two of them."""
    n, shared, _ = edge_usage(shape)
    return n > 1 and shared == 0


def diagonal(shape) -> float:
    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box)
    if box.IsVoid():
        return 0.0
    x0, y0, z0, x1, y1, z1 = box.Get()
    return float(np.linalg.norm([x1 - x0, y1 - y0, z1 - z0]))


def shape_tolerance(shape) -> float:
    """The largest vertex / edge tolerance OCC gave the shape (0 if none)."""
    largest = 0.0
    for kind, cast in ((TopAbs_VERTEX, TopoDS.Vertex_s), (TopAbs_EDGE, TopoDS.Edge_s)):
        items = TopTools_IndexedMapOfShape()
        TopExp.MapShapes_s(shape, kind, items)
        for i in range(1, items.Extent() + 1):
            largest = max(largest, BRep_Tool.Tolerance_s(cast(items(i))))
    return largest


def sewing_tolerance(shape, from_file: float | None, given=None) -> tuple[float, str]:
    """(tolerance, where it came from) for sewing ``shape``; see the module notes."""
    floor = _MIN_RELATIVE * diagonal(shape)
    if given is not None:
        return float(given), "argument"
    if from_file is not None and from_file > 0:
        return max(float(from_file), floor), "file" if from_file >= floor else "diagonal"
    tol = shape_tolerance(shape)
    return (tol, "shape") if tol > floor else (floor, "diagonal")


def _samples(edge, n: int = 9) -> list:
    curve = BRepAdaptor_Curve(edge)
    a, b = curve.FirstParameter(), curve.LastParameter()
    return [curve.Value(t) for t in np.linspace(a, b, n)]


def _distance_to_edge(points, edge) -> float:
    """Largest distance from ``points`` to the edge (its curve within its range, ends included)."""
    curve, first, last = BRep_Tool.Curve_s(edge, 0.0, 0.0), *BRep_Tool.Range_s(edge)
    if curve is None:  # an edge with p-curves only: OCC's shape distance
        return max(BRepExtrema_DistShapeShape(BRepBuilderAPI_MakeVertex(p).Vertex(), edge).Value()
                   for p in points)
    loc = edge.Location()
    ends = [p.Transformed(loc.Transformation()) if not loc.IsIdentity() else p
            for p in (curve.Value(first), curve.Value(last))]
    worst = 0.0
    for p in points:
        q = p.Transformed(loc.Transformation().Inverted()) if not loc.IsIdentity() else p
        best = min(p.Distance(e) for e in ends)
        projector = GeomAPI_ProjectPointOnCurve(q, curve, first, last)
        if projector.NbPoints():
            best = min(best, projector.LowerDistance())
        worst = max(worst, best)
    return worst


def _check_dropped(shape, sewn, sewing, tolerance: float) -> None:
    """Sewing removes faces it finds degenerate; accept that only for faces of (near) zero area."""
    before, after = TopTools_IndexedMapOfShape(), TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_FACE, before)
    TopExp.MapShapes_s(sewn, TopAbs_FACE, after)
    for i in range(1, before.Extent() + 1):
        face = before(i)
        if after.Contains(_image(sewing, face)) or sewing.IsDegenerated(face):
            continue
        if _area(face) > tolerance * tolerance:
            raise ValueError(f"sewing at tolerance {tolerance:.3g} removed face {i - 1} of area "
                             f"{_area(face):.3g}; pass a smaller tolerance")


def sew(shape, tolerance: float, source: str):
    """Sew ``shape`` at ``tolerance``: (sewn shape, `SewReport`, ``modified(face) -> face``).

    ``modified`` maps a face of the input to its face in the sewn shape.
    Raises ValueError when OCC's sewing fails or returns nothing.
    """
    faces_before, shared_before, _ = edge_usage(shape)
    sewing = BRepBuilderAPI_Sewing(tolerance)
    sewing.Add(shape)
    try:
        sewing.Perform()
    except Exception as exc:  # OCP's Standard_Failure derives from Exception only
        raise ValueError(f"sewing at tolerance {tolerance:.3g} failed: {type(exc).__name__}: {exc}") from exc
    sewn = sewing.SewedShape()
    if sewn is None or sewn.IsNull():
        raise ValueError(f"sewing at tolerance {tolerance:.3g} returned no shape")
    gap = 0.0
    for i in range(1, sewing.NbContigousEdges() + 1):
        sections = [TopoDS.Edge_s(e) for e in sewing.ContigousEdgeCouple(i)]
        for a in sections:
            pts = _samples(a)
            for b in sections:
                if not a.IsSame(b):
                    gap = max(gap, _distance_to_edge(pts, b))
    n_faces, _, free_faces = edge_usage(sewn, min_area=tolerance * diagonal(sewn))
    m = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(sewn, TopAbs_EDGE, TopAbs_FACE, m)
    free_edges = 0
    for i in range(1, m.Extent() + 1):
        e = TopoDS.Edge_s(m.FindKey(i))
        users = list(m.FindFromIndex(i))
        if BRep_Tool.Degenerated_s(e) or len(users) != 1:
            continue
        if not BRep_Tool.IsClosed_s(e, TopoDS.Face_s(users[0])):
            free_edges += 1
    shells = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(sewn, TopAbs_SHELL, shells)
    closed = sum(bool(BRep_Tool.IsClosed_s(shells(i))) for i in range(1, shells.Extent() + 1))
    report = SewReport(tolerance=float(tolerance), source=source, faces=n_faces,
                       edges_joined=int(sewing.NbContigousEdges()), largest_gap=float(gap),
                       free_edges=free_edges, free_faces=free_faces, shells=shells.Extent(),
                       closed_shells=closed, shared_before=shared_before,
                       dropped_faces=faces_before - n_faces)
    if n_faces != faces_before:
        _check_dropped(shape, sewn, sewing, tolerance)

    return sewn, report, lambda face: _image(sewing, face)


def _image(sewing, face):
    return sewing.ModifiedSubShape(face) if sewing.IsModifiedSubShape(face) else face
