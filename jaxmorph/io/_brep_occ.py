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

The export is in `_brep_to_occ.py`; both walk shapes with `_occ_topology.py`.
"""

from __future__ import annotations

import warnings

import numpy as np
from OCP.BRep import BRep_Tool
from OCP.BRepBuilderAPI import BRepBuilderAPI_Copy, BRepBuilderAPI_NurbsConvert
from OCP.BRepClass3d import BRepClass3d
from OCP.BRepLib import BRepLib
from OCP.BRepTools import BRepTools, BRepTools_ReShape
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
from OCP.TopAbs import (
    TopAbs_FACE,
    TopAbs_REVERSED,
    TopAbs_SHELL,
)
from OCP.TopExp import TopExp
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import (
    TopoDS,
    TopoDS_Face,
)
from OCP.TopTools import TopTools_IndexedMapOfShape

from ..brep import BRep, Coedge, CoedgeRef, Edge, Face, Loop, Shell, Solid, SourceShape
from ._occ_nurbs import curve_from_occ, surface_from_occ
from ._occ_topology import (
    CONFUSION,
    children,
    face_wires,
    forward_edge,
    forward_face,
    index_map,
    shape_maps,
    wire_edges,
)

__all__ = ["brep_from_occ"]

# Relative slack when comparing parameter values read from OCC.
_PARAM_EPS = 1e-9


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= _PARAM_EPS * max(1.0, abs(a), abs(b))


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
    faces = index_map(shape, TopAbs_FACE)
    keys, origins = TopTools_IndexedMapOfShape(), []
    for i in range(1, faces.Extent() + 1):
        keys.Add(modified(faces(i)))
        origins.append(faces(i))

    def tagged(face):
        k = keys.FindIndex(face)
        return tags_of(origins[k - 1]) if k else None

    return tagged


def _has_triangulation(shape) -> bool:
    faces = index_map(shape, TopAbs_FACE)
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
    fmap = index_map(shape, TopAbs_FACE)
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
    fmap = index_map(shape, TopAbs_FACE)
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
        e = forward_edge(edges(i))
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
    maps = shape_maps(converted)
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
        e = forward_edge(emap(i))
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
        fwd = forward_face(f)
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
        idx = tuple(fmap.FindIndex(f) - 1 for f in children(sh) if f.ShapeType() == TopAbs_FACE)
        in_shell.update(idx)
        shells.append(Shell(idx, bool(BRep_Tool.IsClosed_s(sh))))
    solids = []
    somap = maps["solids"]
    for s in range(1, somap.Extent() + 1):
        so = TopoDS.Solid_s(somap(s))
        idx = [smap.FindIndex(sh) - 1 for sh in children(so) if sh.ShapeType() == TopAbs_SHELL]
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


