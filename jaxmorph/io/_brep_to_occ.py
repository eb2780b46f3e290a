"""The jaxmorph `BRep` pytree -> an OpenCASCADE shape (:func:`brep_to_occ`); the import is `_brep_occ.py`.

Export (:func:`brep_to_occ`)
----------------------------
Route 1, when the BRep came from OCC (``brep.source`` is set): on a copy of
the source shape (``BRepBuilderAPI_Copy``, topology kept exactly; its
indexed maps come in the source's order, which is checked loop by loop)
the old p-curves are removed, every face gets its new surface, and the
p-curves, 3-D curves and vertices are replaced by those built from the
current arrays.  Removing the old p-curves first matters: tolerances
computed from stale ones grew to 6e-2 for a pure scaling.

Route 2, for a BRep built in code (``source`` is None): vertices, edges,
wires, faces, shells and solids are built directly from the tables with
``BRep_Builder``, so the shared topology is exactly the BRep's, without
sewing; closed solids are oriented with ``BRepLib.OrientClosedSolid_s``.

Both routes then measure the tolerances (:func:`fit_tolerances`) instead
of calling ``BRepLib.SameParameter_s``, which re-fits p-curves: the shape
holds exactly the BRep's curves.  :func:`prepare_for_step` works around a
defect of OCC's STEP writer for closed faces with holes.
"""

from __future__ import annotations

import numpy as np
from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepBuilderAPI import BRepBuilderAPI_Copy
from OCP.BRepLib import BRepLib
from OCP.gp import gp_Pnt
from OCP.ShapeFix import ShapeFix_ShapeTolerance
from OCP.TopAbs import (
    TopAbs_EDGE,
    TopAbs_FACE,
    TopAbs_FORWARD,
    TopAbs_REVERSED,
    TopAbs_VERTEX,
)
from OCP.TopExp import TopExp
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import (
    TopoDS,
    TopoDS_Compound,
    TopoDS_Edge,
    TopoDS_Face,
    TopoDS_Shell,
    TopoDS_Solid,
    TopoDS_Vertex,
    TopoDS_Wire,
)
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape

from ..brep import BRep, Coedge, Edge, Face
from ..nurbs import NurbsCurve
from ._occ_nurbs import curve_to_occ, surface_to_occ
from ._occ_topology import (
    CONFUSION,
    face_wires,
    forward_edge,
    forward_face,
    index_map,
    shape_maps,
    wire_edges,
)

__all__ = ["brep_to_occ", "fit_tolerances", "prepare_for_step"]



def brep_to_occ(brep: BRep):
    """An OCC shape with the topology of ``brep`` and the geometry of its arrays.

    Route 1 (``brep.source`` set) updates a copy of the source shape in
    place; route 2 builds the shape from the tables.  Edge and vertex
    tolerances are then measured (:func:`fit_tolerances`): they tell how
    well the new curves fit the new surfaces, and nothing is re-fitted.

    Raises ``ValueError`` naming the entity for geometry OCC refuses (e.g.
    non-finite control points), curves that do not cover their edge's
    range, and (route 1) a topology that no longer matches the source.
    """
    return _brep_to_occ(brep)[0]


def _brep_to_occ(brep: BRep):
    """As `brep_to_occ`: (shape, its faces as ``TopoDS_Face``, one per ``brep.faces``, in order)."""
    _check_ranges(brep)
    if brep.source is not None:
        shape, faces = _update_copy(brep)
    else:
        shape, faces = _build(brep)
    fit_tolerances(shape)
    return shape, faces


def _check_ranges(brep: BRep) -> None:
    """Every edge curve and p-curve must cover its edge's (static) range.

    OCC evaluates the curves over ``Edge.range``; a curve whose domain is
    elsewhere (e.g. re-parameterized by hand) would be extrapolated silently.
    """
    name = brep.name or "brep"

    def check(curve, first, last, what):
        lo, hi = curve.domain
        slack = 1e-8 * max(1.0, abs(first), abs(last))  # Segment snaps ends by up to 1e-9
        if lo > first + slack or hi < last - slack:
            raise ValueError(
                f"{name}: {what}: domain [{lo}, {hi}] does not cover the edge range [{first}, {last}]"
            )

    for i, edge in enumerate(brep.edges):
        if edge.curve is not None:
            check(edge.curve, *edge.range, f"edge {i} curve")
        for ref in edge.coedges:
            check(brep.coedge(ref).pcurve, *edge.range, f"face {ref.face} loop {ref.loop} coedge {ref.index} "
                                                          f"(edge {i}) p-curve")


# BRepCheck samples 23 equidistant parameters per curve; a multiple of its
# spacing includes those points and looks between them.
_N_SAMPLES = 22 * 4 + 1
# A tolerance set exactly to the measured gap failed BRepCheck by rounding.
_TOL_MARGIN = 1.001


def fit_tolerances(shape) -> None:
    """Set every edge and vertex tolerance to the measured gap (in place).

    Edge tolerance: the largest distance between the 3-D curve (a
    degenerate edge: its vertex) and each p-curve mapped through its
    face's surface, at 89 parameters over the edge range (BRepCheck's 23
    among them), plus 0.1%, at least Precision::Confusion (1e-7).
    Vertex tolerance: enough to cover its edges' tolerances and the ends of
    their curves and p-curves.  The edges are then flagged same-parameter
    and same-range.

    Unlike ``BRepLib.SameParameter_s``, nothing is re-approximated: the
    p-curves written are exactly the BRep's (SameParameter moved the
    volume of a wing-body by 3e-9 by re-fitting its intersection p-curves).
    """
    builder = BRep_Builder()
    setter = ShapeFix_ShapeTolerance()
    emap = index_map(shape, TopAbs_EDGE)
    faces_of = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, faces_of)
    vertex_tol: dict[int, float] = {}
    vmap = index_map(shape, TopAbs_VERTEX)
    p, q = gp_Pnt(), gp_Pnt()
    for i in range(1, emap.Extent() + 1):
        e = forward_edge(emap(i))
        first, last = BRep_Tool.Range_s(e)
        ts = np.linspace(first, last, _N_SAMPLES).tolist()
        v_first, v_last = TopExp.FirstVertex_s(e, True), TopExp.LastVertex_s(e, True)
        if BRep_Tool.Degenerated_s(e):
            pts = [BRep_Tool.Pnt_s(v_first).Coord()] * len(ts)
        else:
            curve = BRep_Tool.Curve_s(e, 0.0, 0.0)
            pts = []
            for t in ts:
                curve.D0(t, p)
                pts.append(p.Coord())
        pts = np.array(pts)
        dev = 0.0
        ends = [pts[0], pts[-1]]
        seen = TopTools_IndexedMapOfShape()
        for f in faces_of.FindFromKey(e):
            if seen.Contains(f):
                continue
            seen.Add(f)
            fwd = forward_face(f)
            surface = BRep_Tool.Surface_s(fwd)
            uses = [e, TopoDS.Edge_s(e.Reversed())] if BRep_Tool.IsClosed_s(e, fwd) else [e]
            for use in uses:
                pc = BRep_Tool.CurveOnSurface_s(use, fwd, 0.0, 0.0)
                if pc is None:
                    continue
                on = []
                for t in ts:
                    uv = pc.Value(t)
                    surface.D0(uv.X(), uv.Y(), q)
                    on.append(q.Coord())
                on = np.array(on)
                dev = max(dev, float(np.linalg.norm(on - pts, axis=1).max()))
                ends += [on[0], on[-1]]
        tol = max(CONFUSION, dev * _TOL_MARGIN)
        setter.SetTolerance(e, tol, TopAbs_EDGE)
        builder.SameParameter(e, True)
        builder.SameRange(e, True)
        for v, end_points in ((v_first, ends[0::2]), (v_last, ends[1::2])):
            k = vmap.FindIndex(v)
            at = np.array(BRep_Tool.Pnt_s(v).Coord())
            gap = float(np.linalg.norm(np.array(end_points) - at, axis=1).max()) * _TOL_MARGIN
            vertex_tol[k] = max(vertex_tol.get(k, CONFUSION), tol, gap)
    for k, tol in vertex_tol.items():
        setter.SetTolerance(vmap(k), tol, TopAbs_VERTEX)


def _occ_pcurve(co: Coedge, where: str):
    try:
        return curve_to_occ(co.pcurve)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: p-curve: {exc}") from exc


def _occ_curve(edge: Edge, where: str):
    try:
        return curve_to_occ(edge.curve)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: curve: {exc}") from exc


def _occ_surface(face: Face, where: str):
    try:
        return surface_to_occ(face.surface)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: surface: {exc}") from exc


def _vertex_points(brep: BRep) -> np.ndarray:
    pts = np.asarray(brep.vertices, dtype=np.float64)
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{brep.name or 'brep'}: vertices must be finite")
    return pts


def _check_counts(brep: BRep, maps) -> None:
    counts = {k: maps[k].Extent() for k in ("faces", "edges", "vertices", "shells", "solids")}
    if counts != {k: brep.counts[k] for k in counts}:
        raise ValueError(
            f"{brep.name or 'brep'}: the topology no longer matches its source shape "
            f"(source {counts}, BRep {brep.counts}); topology changes need a BRep without a source"
        )


def _update_copy(brep: BRep):
    """Route 1: the source's topology, updated in place on a copy."""
    copy = BRepBuilderAPI_Copy(brep.source.shape, True, False).Shape()
    maps = shape_maps(copy)
    _check_counts(brep, maps)
    fmap, emap, vmap = maps["faces"], maps["edges"], maps["vertices"]
    builder = BRep_Builder()
    name = brep.name or "brep"

    # walk the copy as the import walked the source, and check the numbering
    uses = []  # per face: (FORWARD face, [(edge index, oriented edge, coedge)])
    for i, face in enumerate(brep.faces):
        fwd = forward_face(fmap(i + 1))
        wires = face_wires(fwd)
        found = []
        if len(wires) == len(face.loops):
            for wire, loop in zip(wires, face.loops):
                edges = wire_edges(wire, fwd)
                if len(edges) != len(loop.coedges):
                    break
                found += [(emap.FindIndex(e) - 1, e, co) for e, co in zip(edges, loop.coedges)]
        if len(found) != sum(len(lp.coedges) for lp in face.loops) or any(
            idx != co.edge or (e.Orientation() == TopAbs_REVERSED) != co.reversed for idx, e, co in found
        ):
            raise ValueError(f"{name}: face {i}: the loops no longer match the source shape's")
        uses.append((fwd, found))

    # 1. remove the old p-curves (tolerances from stale ones would explode)
    for fwd, found in uses:
        for idx in {idx for idx, _, _ in found}:
            e = forward_edge(emap(idx + 1))
            tol = BRep_Tool.Tolerance_s(e)
            if BRep_Tool.IsClosed_s(e, fwd):
                builder.UpdateEdge(e, None, None, fwd, tol)
            else:
                builder.UpdateEdge(e, None, fwd, tol)
    # 2. new surfaces, 3. new p-curves
    for i, (fwd, found) in enumerate(uses):
        where = f"{name}: face {i}"
        builder.UpdateFace(fwd, _occ_surface(brep.faces[i], where), TopLoc_Location(),
                           BRep_Tool.Tolerance_s(fwd))
        _attach_pcurves(builder, fwd, found, brep, lambda k: emap(k + 1), where)
    # 4. 3-D curves and ranges
    for i, edge in enumerate(brep.edges):
        e = forward_edge(emap(i + 1))
        tol = BRep_Tool.Tolerance_s(e)
        if not edge.degenerate:
            builder.UpdateEdge(e, _occ_curve(edge, f"{name}: edge {i}"), TopLoc_Location(), tol)
        builder.Range(e, edge.range[0], edge.range[1])
        builder.SameRange(e, True)
        builder.SameParameter(e, False)
    # 5. vertices
    for i, p in enumerate(_vertex_points(brep)):
        v = TopoDS.Vertex_s(vmap(i + 1))
        builder.UpdateVertex(v, gp_Pnt(*p.tolist()), BRep_Tool.Tolerance_s(v))
    return copy, [TopoDS.Face_s(fmap(i + 1)) for i in range(len(brep.faces))]


def _attach_pcurves(builder, fwd, found, brep, edge_of, where) -> None:
    """Put the coedges' p-curves on the (FORWARD) face; seams get both at once."""
    by_edge: dict[int, list] = {}
    for idx, _e, co in found:
        by_edge.setdefault(idx, []).append(co)
    for idx, cos in by_edge.items():
        e = forward_edge(edge_of(idx))
        tol = max(BRep_Tool.Tolerance_s(e), CONFUSION)
        fwd_cos = [c for c in cos if not c.reversed]
        rev_cos = [c for c in cos if c.reversed]
        if len(fwd_cos) == 1 and len(rev_cos) == 1:  # seam: FORWARD p-curve first
            builder.UpdateEdge(e, _occ_pcurve(fwd_cos[0], where), _occ_pcurve(rev_cos[0], where), fwd, tol)
        elif len(cos) == 1:
            builder.UpdateEdge(e, _occ_pcurve(cos[0], where), fwd, tol)
        else:
            raise ValueError(f"{where}: edge {idx} is used {len(cos)} times with the same orientation")
        first, last = brep.edges[idx].range
        builder.Range(e, fwd, first, last)


def prepare_for_step(shape) -> None:
    """Work around OCC's STEP writer for closed faces with holes (in place).

    The writer never writes degenerate edges, and writes a wire made of a
    seam and degenerate edges only (the natural boundary of a sphere-like
    face: closed in u, poles at both ends of v) as a VERTEX_LOOP.  The
    reader rebuilds natural bounds from a vertex loop only when it is the
    face's single bound; with an inner loop as well (a body of revolution
    with a wing through it) it read back a face bounded by the hole alone,
    still "valid", with a solid volume ten times too small.

    Here the degenerate edges of such wires get a 3-D curve collapsed to
    their vertex and lose the degenerate flag, so the writer keeps the
    whole loop as an EDGE_LOOP; the reader turns the zero-length edges back
    into degenerate ones.  Only faces with more than one wire are touched.
    """
    builder = BRep_Builder()
    fmap = index_map(shape, TopAbs_FACE)
    for i in range(1, fmap.Extent() + 1):
        face = forward_face(fmap(i))
        wires = face_wires(face)
        if len(wires) < 2:
            continue
        for wire in wires:
            edges = wire_edges(wire, face)
            solid_edges = [e for e in edges if not BRep_Tool.Degenerated_s(e)]
            if len(solid_edges) == len(edges) or not all(BRep_Tool.IsClosed_s(e, face) for e in solid_edges):
                continue
            for e in edges:
                if BRep_Tool.Degenerated_s(e):
                    _collapse_to_vertex(builder, forward_edge(e))


def _collapse_to_vertex(builder, edge) -> None:
    first, last = BRep_Tool.Range_s(edge)
    p = BRep_Tool.Pnt_s(TopExp.FirstVertex_s(edge)).Coord()
    line = NurbsCurve(np.array([p, p]), (first, first, last, last), 1)
    builder.UpdateEdge(edge, curve_to_occ(line), TopLoc_Location(), BRep_Tool.Tolerance_s(edge))
    builder.Degenerated(edge, False)


def _build(brep: BRep):
    """Route 2: a new shape made from the tables (no source shape)."""
    builder = BRep_Builder()
    name = brep.name or "brep"
    vertices = []
    for p in _vertex_points(brep):
        v = TopoDS_Vertex()
        builder.MakeVertex(v, gp_Pnt(*p.tolist()), CONFUSION)
        vertices.append(v)
    edges = []
    for i, edge in enumerate(brep.edges):
        e = TopoDS_Edge()
        if edge.degenerate:
            builder.MakeEdge(e)
            builder.Degenerated(e, True)
        else:
            builder.MakeEdge(e, _occ_curve(edge, f"{name}: edge {i}"), CONFUSION)
        v0, v1 = edge.vertices
        builder.Add(e, vertices[v0].Oriented(TopAbs_FORWARD))
        builder.Add(e, vertices[v1].Oriented(TopAbs_REVERSED))
        builder.Range(e, edge.range[0], edge.range[1])
        edges.append(e)
    faces = []
    for i, face in enumerate(brep.faces):
        where = f"{name}: face {i}"
        f = TopoDS_Face()
        builder.MakeFace(f, _occ_surface(face, where), CONFUSION)
        found = []
        for loop in face.loops:
            w = TopoDS_Wire()
            builder.MakeWire(w)
            for co in loop.coedges:
                e = TopoDS.Edge_s(edges[co.edge].Oriented(TopAbs_REVERSED if co.reversed else TopAbs_FORWARD))
                builder.Add(w, e)
                found.append((co.edge, e, co))
            w.Closed(BRep_Tool.IsClosed_s(w))
            builder.Add(f, w)
        _attach_pcurves(builder, f, found, brep, edges.__getitem__, where)
        faces.append(f.Reversed() if face.reversed else f)
    for i, edge in enumerate(brep.edges):
        if edge.degenerate:
            builder.Range(edges[i], edge.range[0], edge.range[1])
    shells = []
    for sh in brep.shells:
        s = TopoDS_Shell()
        builder.MakeShell(s)
        for k in sh.faces:
            builder.Add(s, faces[k])
        s.Closed(BRep_Tool.IsClosed_s(s))
        shells.append(s)
    in_solid = set()
    top = []
    for so in brep.solids:
        s = TopoDS_Solid()
        builder.MakeSolid(s)
        for k in so.shells:
            builder.Add(s, shells[k])
            in_solid.add(k)
        if all(brep.shells[k].closed for k in so.shells):
            BRepLib.OrientClosedSolid_s(s)  # matter inside, whatever the faces' flags say
        top.append(s)
    top += [s for k, s in enumerate(shells) if k not in in_solid]
    top += [faces[k] for k in brep.free_faces]
    if len(top) == 1:
        return top[0], faces
    comp = TopoDS_Compound()
    builder.MakeCompound(comp)
    for s in top:
        builder.Add(comp, s)
    return comp, faces


