"""OpenCASCADE shapes <-> the jaxmorph `BRep` pytree.

Import (:func:`brep_from_occ`)
------------------------------
The whole shape goes through ``BRepBuilderAPI_NurbsConvert`` first, so that
every face carries a ``Geom_BSplineSurface``, every edge a
``Geom_BSplineCurve`` and every p-curve a ``Geom2d_BSplineCurve`` (planes,
quadrics, tori, surfaces of revolution and extrusion are converted exactly).
Faces whose surface is collapsed to a single point are dropped (with a
warning; OCC's STEP writer drops them anyway).  The converted shape is what
the `BRep` describes and what it keeps in ``BRep.source`` for export.
Several bodies (compounds), open and closed shells and bare patches are
all described the same way; faces in no shell are ``BRep.free_faces``.

Numbering: faces, edges and vertices are numbered by
``TopExp.MapShapes_s`` indexed maps of the converted shape, from 0.
Face names and colours given by the caller for the input's faces (STEP
import) are carried to the converted faces through the converter's
``ModifiedShape``; they do not change the numbering.

Orientation conventions (all relative to the FORWARD face, i.e. to the
surface's own parameterization):

* loops: the outer wire (``BRepTools.OuterWire_s``) first, then the inner
  wires in the face's order; coedges in connection order
  (``BRepTools_WireExplorer(wire, face)``);
* ``Coedge.reversed``: the edge is used against its curve's direction in the
  loop (OCC orientation REVERSED);
* ``Face.reversed``: the face is REVERSED in its shell (outward normal
  ``-S_u x S_v``);
* ``Edge.vertices``: (vertex at the start, vertex at the end) of the edge's
  own parameter range;
* a seam edge has two coedges in one face: the FORWARD one carries the
  p-curve OCC stores first, the REVERSED one the other.

Every p-curve's parameter is its edge's parameter (OCC's same-range /
same-parameter property is checked, and restored with ``BRepLib`` when the
input lacks it), so all curves of an edge share ``Edge.range``.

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

import warnings

import numpy as np
from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepBuilderAPI import BRepBuilderAPI_Copy, BRepBuilderAPI_NurbsConvert
from OCP.BRepClass3d import BRepClass3d
from OCP.BRepLib import BRepLib
from OCP.BRepTools import BRepTools, BRepTools_ReShape, BRepTools_WireExplorer
from OCP.Geom import (
    Geom_BezierCurve,
    Geom_BSplineCurve,
    Geom_BSplineSurface,
    Geom_Line,
    Geom_RectangularTrimmedSurface,
    Geom_TrimmedCurve,
)
from OCP.Geom2d import (
    Geom2d_BezierCurve,
    Geom2d_BSplineCurve,
    Geom2d_Line,
    Geom2d_TrimmedCurve,
)
from OCP.Geom2dConvert import Geom2dConvert
from OCP.GeomConvert import GeomConvert
from OCP.gp import gp_Pnt
from OCP.ShapeFix import ShapeFix_ShapeTolerance
from OCP.TopAbs import (
    TopAbs_EDGE,
    TopAbs_FACE,
    TopAbs_FORWARD,
    TopAbs_REVERSED,
    TopAbs_SHELL,
    TopAbs_SOLID,
    TopAbs_VERTEX,
    TopAbs_WIRE,
)
from OCP.TopExp import TopExp
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import (
    TopoDS,
    TopoDS_Compound,
    TopoDS_Edge,
    TopoDS_Face,
    TopoDS_Iterator,
    TopoDS_Shell,
    TopoDS_Solid,
    TopoDS_Vertex,
    TopoDS_Wire,
)
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape

from ..brep import BRep, Coedge, CoedgeRef, Edge, Face, Loop, Shell, Solid, SourceShape
from ..nurbs import NurbsCurve
from ._occ_nurbs import curve_from_occ, curve_to_occ, surface_from_occ, surface_to_occ

__all__ = ["brep_from_occ", "brep_to_occ", "fit_tolerances", "prepare_for_step"]

# OCC's Precision::Confusion(): the smallest tolerance a shape carries.
CONFUSION = 1e-7
# Relative slack when comparing parameter values read from OCC.
_PARAM_EPS = 1e-9


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------


def _index_map(shape, kind) -> TopTools_IndexedMapOfShape:
    m = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, kind, m)
    return m


def _maps(shape):
    return {
        "faces": _index_map(shape, TopAbs_FACE),
        "edges": _index_map(shape, TopAbs_EDGE),
        "vertices": _index_map(shape, TopAbs_VERTEX),
        "shells": _index_map(shape, TopAbs_SHELL),
        "solids": _index_map(shape, TopAbs_SOLID),
    }


def _forward_face(shape) -> TopoDS_Face:
    return TopoDS.Face_s(shape.Oriented(TopAbs_FORWARD))


def _forward_edge(shape) -> TopoDS_Edge:
    return TopoDS.Edge_s(shape.Oriented(TopAbs_FORWARD))


def _children(shape):
    it = TopoDS_Iterator(shape)
    while it.More():
        yield it.Value()
        it.Next()


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= _PARAM_EPS * max(1.0, abs(a), abs(b))


def face_wires(face: TopoDS_Face) -> list[TopoDS_Wire]:
    """Wires of a (FORWARD) face: the outer wire first, then the others in order."""
    wires = [TopoDS.Wire_s(w) for w in _children(face) if w.ShapeType() == TopAbs_WIRE]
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
    stored = [TopoDS.Edge_s(e) for e in _children(wire) if e.ShapeType() == TopAbs_EDGE]
    explored = []
    exp = BRepTools_WireExplorer(wire, face)
    while exp.More():
        explored.append(TopoDS.Edge_s(exp.Current()))
        exp.Next()
    return explored if len(explored) == len(stored) else stored


# ---------------------------------------------------------------------------
# geometry conversion (OCC -> jaxmorph)
# ---------------------------------------------------------------------------


def _bspline_curve(curve, first: float, last: float, what: str):
    """The B-spline behind an OCC 3-D or 2-D curve, keeping its parameterization.

    After ``NurbsConvert`` curves are B-splines already; lines and Bezier
    curves (whose conversion keeps the parameter) are accepted too, anything
    else (circles, offsets, ...) would change the parameter and is refused.
    """
    while isinstance(curve, (Geom_TrimmedCurve, Geom2d_TrimmedCurve)):
        curve = curve.BasisCurve()
    if isinstance(curve, (Geom_BSplineCurve, Geom2d_BSplineCurve)):
        return curve
    if isinstance(curve, (Geom_Line, Geom_BezierCurve)):
        return GeomConvert.CurveToBSplineCurve_s(Geom_TrimmedCurve(curve, first, last))
    if isinstance(curve, (Geom2d_Line, Geom2d_BezierCurve)):
        return Geom2dConvert.CurveToBSplineCurve_s(Geom2d_TrimmedCurve(curve, first, last))
    raise ValueError(f"{what}: cannot convert a {type(curve).__name__} to a B-spline curve")


def _face_surface(face: TopoDS_Face, what: str):
    """The face's B-spline surface in world coordinates, as a clamped NurbsSurface.

    A periodic surface whose p-curves lie outside its base period (e.g. in
    [-pi, pi] on a [0, 2 pi] surface) is cut to the period they use, so
    that jaxmorph, which clamps parameters to the domain, evaluates it where
    the face is.
    """
    surf = BRep_Tool.Surface_s(face)  # a transformed copy when the face has a location
    if isinstance(surf, Geom_RectangularTrimmedSurface):
        surf = surf.BasisSurface()
    if not isinstance(surf, Geom_BSplineSurface):
        raise ValueError(f"{what}: cannot convert a {type(surf).__name__} to a B-spline surface")
    u_range = v_range = None
    if surf.IsUPeriodic() or surf.IsVPeriodic():
        ulo, uhi, vlo, vhi = surf.Bounds()
        umin, umax, vmin, vmax = BRepTools.UVBounds_s(face)
        if surf.IsUPeriodic():
            u_range = _period_range(ulo, uhi, umin, umax, surf.UPeriod(), what + " (u)")
        if surf.IsVPeriodic():
            v_range = _period_range(vlo, vhi, vmin, vmax, surf.VPeriod(), what + " (v)")
    try:
        return surface_from_occ(surf, u_range, v_range)
    except (ValueError, RuntimeError) as exc:
        raise ValueError(f"{what}: {exc}") from exc


def _period_range(lo, hi, umin, umax, period, what):
    eps = _PARAM_EPS * max(1.0, abs(lo), abs(hi))
    if umin >= lo - eps and umax <= hi + eps:
        return None  # the face lies in the base period
    if umax - umin > period + eps:
        raise ValueError(f"{what}: the face spans [{umin}, {umax}], more than one period {period}")
    return (umin, umin + period)


def retagged(tags_of, shape, modified):
    """``tags_of`` for the faces of a modified copy of ``shape``: each looked up by its origin.

    ``modified(face)`` maps a face of ``shape`` to its face in the copy.
    """
    faces = _index_map(shape, TopAbs_FACE)
    keys, origins = TopTools_IndexedMapOfShape(), []
    for i in range(1, faces.Extent() + 1):
        keys.Add(modified(faces(i)))
        origins.append(faces(i))

    def tagged(face):
        k = keys.FindIndex(face)
        return tags_of(origins[k - 1]) if k else None

    return tagged


def _has_triangulation(shape) -> bool:
    faces = _index_map(shape, TopAbs_FACE)
    location = TopLoc_Location()
    return any(BRep_Tool.Triangulation_s(TopoDS.Face_s(faces(i)), location) is not None
               for i in range(1, faces.Extent() + 1))


def _nurbs_convert(shape, what: str):
    """(converted shape, the converter: ``ModifiedShape`` maps input sub-shapes to converted ones)."""
    try:
        converter = BRepBuilderAPI_NurbsConvert(shape, True)
        converted = converter.Shape()
    except Exception as exc:  # OCP's Standard_Failure derives from Exception only
        raise ValueError(
            f"{what}: OpenCASCADE could not convert the shape to NURBS: {type(exc).__name__}: {exc}"
        ) from exc
    if converted.IsNull():
        raise ValueError(f"{what}: OpenCASCADE could not convert the shape to NURBS")
    return converted, converter


def _converted_tags(shape, converter, tags_of) -> tuple[TopTools_IndexedMapOfShape, list]:
    """The tags of the input's faces, keyed by the corresponding faces of the converted shape.

    ``tags_of(face)`` gives an input face's ``(name, colour)`` or None.
    """
    fmap = _index_map(shape, TopAbs_FACE)
    keys, tags = TopTools_IndexedMapOfShape(), []
    for i in range(1, fmap.Extent() + 1):
        tag = tags_of(fmap(i))
        if tag is not None:
            keys.Add(converter.ModifiedShape(fmap(i)))
            tags.append(tag)
    return keys, tags


def _drop_point_faces(shape, what: str, stacklevel: int):
    """Remove faces whose surface is collapsed to one point (no area, no use).

    Such faces occur in exports of bare patches (e.g. OpenVSP tip patches);
    OCC's STEP writer drops them, so keeping them would break round trips.
    """
    fmap = _index_map(shape, TopAbs_FACE)
    reshape, dropped = BRepTools_ReShape(), []
    for i in range(1, fmap.Extent() + 1):
        face = TopoDS.Face_s(fmap(i))
        surf = BRep_Tool.Surface_s(face)
        if isinstance(surf, Geom_BSplineSurface):
            poles = np.array(
                [surf.Pole(a, b).Coord() for a in range(1, surf.NbUPoles() + 1)
                 for b in range(1, surf.NbVPoles() + 1)],
                dtype=np.float64,
            )
            if np.ptp(poles, axis=0).max() <= BRep_Tool.Tolerance_s(face):
                reshape.Remove(face)
                dropped.append(i - 1)
    if not dropped:
        return shape
    warnings.warn(
        f"{what}: dropped {len(dropped)} face(s) collapsed to a point (input faces {dropped})",
        stacklevel=stacklevel,
    )
    return reshape.Apply(shape)


def _ensure_same_parameter(edges: TopTools_IndexedMapOfShape, what: str) -> None:
    """Give every edge a 3-D curve and same-range, same-parameter p-curves."""
    for i in range(1, edges.Extent() + 1):
        e = _forward_edge(edges(i))
        tol = BRep_Tool.Tolerance_s(e)
        if not BRep_Tool.Degenerated_s(e) and BRep_Tool.Curve_s(e, 0.0, 0.0) is None:
            if not BRepLib.BuildCurve3d_s(e, max(tol, CONFUSION)):
                raise ValueError(f"{what}: edge {i - 1} has no 3-D curve and none could be built")
        if not (BRep_Tool.SameRange_s(e) and BRep_Tool.SameParameter_s(e)):
            BRepLib.SameParameter_s(e, max(tol, CONFUSION))


# ---------------------------------------------------------------------------
# import
# ---------------------------------------------------------------------------


def brep_from_occ(shape, unit: str = "mm", name: str = "") -> BRep:
    """Describe an OCC shape (``TopoDS_Shape`` or a cadquery shape) as a `BRep`.

    Args:
        shape: any shape holding faces: a solid, shell, face, compound of
            several bodies, or a cadquery ``Shape`` (its ``.wrapped``).
        unit: the length unit the shape's coordinates are in (only recorded).
        name: where the shape came from, used in messages and kept in
            ``BRep.name``.

    The shape is converted to NURBS on a copy (the input is not modified);
    the converted shape is kept in ``BRep.source`` for :func:`brep_to_occ`.
    Each face's and edge's OCC tolerance (``BRep_Tool.Tolerance``; from a
    STEP or IGES file, what the reader set from the file) is kept in
    ``Face.tolerance`` / ``Edge.tolerance``.
    Raises ``ValueError`` naming ``name`` for a shape without faces and for
    geometry that cannot be converted.
    """
    return _brep_from_occ(shape, unit, name, stacklevel=3)


def _brep_from_occ(shape, unit: str, name: str, stacklevel: int, tags_of=None) -> BRep:
    """As `brep_from_occ`; ``tags_of(face) -> (name, colour) | None`` labels the input's faces."""
    shape = getattr(shape, "wrapped", shape)
    what = name or "shape"
    if shape is None or shape.IsNull():
        raise ValueError(f"{what}: the shape is empty")
    if _has_triangulation(shape):
        # NurbsConvert of a meshed face that is already a B-spline gave a face with no
        # surface at all (only the mesh; OCC 7.9); a copy without the mesh converts cleanly
        copier = BRepBuilderAPI_Copy(shape, True, False)
        if tags_of is not None:
            tags_of = retagged(tags_of, shape, copier.ModifiedShape)
        shape = copier.Shape()
    converted, converter = _nurbs_convert(shape, what)
    tag_keys, tags = _converted_tags(shape, converter, tags_of) if tags_of is not None else (None, [])
    converted = _drop_point_faces(converted, what, stacklevel + 1)
    maps = _maps(converted)
    fmap, emap, vmap = maps["faces"], maps["edges"], maps["vertices"]
    if fmap.Extent() == 0:
        raise ValueError(f"{what}: the model has no surfaces (no faces to convert)")
    _ensure_same_parameter(emap, what)

    vertices = np.array(
        [BRep_Tool.Pnt_s(TopoDS.Vertex_s(vmap(i))).Coord() for i in range(1, vmap.Extent() + 1)],
        dtype=np.float64,
    ).reshape(-1, 3)

    # edges: curve, range, vertices (coedges filled in while walking the faces)
    edge_data = []
    for i in range(1, emap.Extent() + 1):
        e = _forward_edge(emap(i))
        ewhat = f"{what}: edge {i - 1}"
        first, last = BRep_Tool.Range_s(e)
        v_first, v_last = TopExp.FirstVertex_s(e, True), TopExp.LastVertex_s(e, True)
        if v_first.IsNull() or v_last.IsNull():
            raise ValueError(f"{ewhat} is infinite or open (it lacks an end vertex)")
        degenerate = bool(BRep_Tool.Degenerated_s(e))
        curve = None
        if not degenerate:
            occ_curve = BRep_Tool.Curve_s(e, 0.0, 0.0)
            curve = _convert_curve(occ_curve, first, last, ewhat)
        edge_data.append(
            dict(curve=curve, range=(first, last), degenerate=degenerate,
                 vertices=(vmap.FindIndex(v_first) - 1, vmap.FindIndex(v_last) - 1),
                 tolerance=float(BRep_Tool.Tolerance_s(e)))
        )
    users: list[list[CoedgeRef]] = [[] for _ in edge_data]

    faces = []
    for i in range(1, fmap.Extent() + 1):
        f = fmap(i)
        fwd = _forward_face(f)
        fwhat = f"{what}: face {i - 1}"
        surface = _face_surface(fwd, fwhat)
        loops = []
        for j, wire in enumerate(face_wires(fwd)):
            coedges = []
            for k, e in enumerate(wire_edges(wire, fwd)):
                idx = emap.FindIndex(e) - 1
                cwhat = f"{fwhat} loop {j} coedge {k} (edge {idx})"
                pc = BRep_Tool.CurveOnSurface_s(e, fwd, 0.0, 0.0)
                if pc is None:
                    raise ValueError(f"{cwhat}: the edge has no p-curve on the face")
                first, last = BRep_Tool.Range_s(e, fwd)
                e_first, e_last = edge_data[idx]["range"]
                if not (_close(first, e_first) and _close(last, e_last)):
                    raise ValueError(
                        f"{cwhat}: p-curve range [{first}, {last}] differs from the edge range "
                        f"[{e_first}, {e_last}] (not same-parameter)"
                    )
                pcurve = _convert_curve(pc, e_first, e_last, cwhat)
                coedges.append(Coedge(pcurve, idx, reversed=e.Orientation() == TopAbs_REVERSED))
                users[idx].append(CoedgeRef(i - 1, j, k))
            loops.append(Loop(tuple(coedges), outer=j == 0))
        k = tag_keys.FindIndex(f) if tags else 0
        face_name, colour = tags[k - 1] if k else ("", None)
        faces.append(Face(surface, tuple(loops), reversed=f.Orientation() == TopAbs_REVERSED,
                          name=face_name, colour=colour, tolerance=float(BRep_Tool.Tolerance_s(fwd))))

    edges = tuple(
        Edge(d["curve"], d["range"], d["vertices"], tuple(users[i]), d["degenerate"], d["tolerance"])
        for i, d in enumerate(edge_data)
    )
    shells, in_shell = [], set()
    smap = maps["shells"]
    for s in range(1, smap.Extent() + 1):
        sh = smap(s)
        idx = tuple(fmap.FindIndex(f) - 1 for f in _children(sh) if f.ShapeType() == TopAbs_FACE)
        in_shell.update(idx)
        shells.append(Shell(idx, bool(BRep_Tool.IsClosed_s(sh))))
    solids = []
    somap = maps["solids"]
    for s in range(1, somap.Extent() + 1):
        so = TopoDS.Solid_s(somap(s))
        idx = [smap.FindIndex(sh) - 1 for sh in _children(so) if sh.ShapeType() == TopAbs_SHELL]
        outer = BRepClass3d.OuterShell_s(so)
        if not outer.IsNull() and smap.FindIndex(outer) - 1 in idx:
            o = smap.FindIndex(outer) - 1
            idx = [o] + [k for k in idx if k != o]
        solids.append(Solid(tuple(idx)))
    free = tuple(k for k in range(len(faces)) if k not in in_shell)
    return BRep(
        faces=tuple(faces),
        edges=edges,
        vertices=vertices,
        shells=tuple(shells),
        solids=tuple(solids),
        free_faces=free,
        unit=unit,
        name=name,
        source=SourceShape(converted),
    )


def _convert_curve(occ_curve, first: float, last: float, what: str):
    if occ_curve is None:
        raise ValueError(f"{what}: missing curve")
    bspline = _bspline_curve(occ_curve, first, last, what)
    try:
        return curve_from_occ(bspline, first, last)
    except (ValueError, RuntimeError) as exc:
        raise ValueError(f"{what}: {exc}") from exc


# ---------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------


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
    emap = _index_map(shape, TopAbs_EDGE)
    faces_of = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, faces_of)
    vertex_tol: dict[int, float] = {}
    vmap = _index_map(shape, TopAbs_VERTEX)
    p, q = gp_Pnt(), gp_Pnt()
    for i in range(1, emap.Extent() + 1):
        e = _forward_edge(emap(i))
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
            fwd = _forward_face(f)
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
    maps = _maps(copy)
    _check_counts(brep, maps)
    fmap, emap, vmap = maps["faces"], maps["edges"], maps["vertices"]
    builder = BRep_Builder()
    name = brep.name or "brep"

    # walk the copy as the import walked the source, and check the numbering
    uses = []  # per face: (FORWARD face, [(edge index, oriented edge, coedge)])
    for i, face in enumerate(brep.faces):
        fwd = _forward_face(fmap(i + 1))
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
            e = _forward_edge(emap(idx + 1))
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
        e = _forward_edge(emap(i + 1))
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
        e = _forward_edge(edge_of(idx))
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
    fmap = _index_map(shape, TopAbs_FACE)
    for i in range(1, fmap.Extent() + 1):
        face = _forward_face(fmap(i))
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
                    _collapse_to_vertex(builder, _forward_edge(e))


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

