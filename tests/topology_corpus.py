"""A corpus of B-Rep topologies built with cadquery / OCC, as users build them (issue 20).

Plain helper module (not a test file), in the style of :mod:`models`: every
builder is deterministic, takes no arguments and returns an OCC-valid
cadquery shape (``.wrapped`` is the OCC shape) in model units.  None of these
models is one the older tests use; (c) is the control case that ``Retrim``
handled before (a junction split into several edges by a blunt trailing-edge
strip).

==== ============================ ===== ===== ============================================
name builder                      faces edges what it exercises
==== ============================ ===== ===== ============================================
a    closed_junction_wing_body    3     6     wing-body junction is ONE closed edge
b    sharp_te_wing_body           3     6     same, sharp TE: skin's C0 seam on the junction
c    split_junction_wing_body     4     9     junction split by a blunt-TE strip (control)
d    filleted_wing_body           8     19    fillet faces between wing and fuselage
e    strut_braced_wing            9     18    strut between wing and pod: 2 junctions, 1 on a seam
f    five_patch_wing              5     9     five separately built patches sewn to a solid
g    blade_hub_shroud             6     18    blade junctions cross the hub's and shroud's seams
h    four_patch_shell             4     12    open shell (no solid), 8 free boundary edges
i    unsewn_patch_wing            5     18    the wing of (f) as five free faces (for IGES)
==== ============================ ===== ===== ============================================

Counts are OCC's (unique ``TopoDS`` faces and edges, degenerated edges
included) and are checked by ``tests/test_topology_corpus.py``.  ``CORPUS``
maps each name to a :class:`CorpusModel`: the builder, predicates that pick
the deformable and the fixed faces of a `jaxmorph.BRep` read from the model
(usable as ``deformable=`` / ``retrim=`` selectors), and the expected counts.

``Retrim`` status (fixed faces as in ``CORPUS``): (a), (b) (a closed
junction edge, its vertex on the skin's seam) and (c) are re-trimmed; (d)
is refused (the fillet's edges at the junction vertices have curved
p-curves), and (e), (g) are refused (the junction crosses the fixed face's
seam, so a seam edge of the fixed face ends at a junction vertex: the
vertex would have to stay on that seam, a condition on the fixed face's
parameters that the intersection solver does not take yet).
``benchmarks/bench_corpus.py`` runs every model through the pipeline (the README's table).

A caution found while building (f): ``models.lofted_wing`` (a loft of closed
two-edge section wires) is valid to ``BRepCheck_Analyzer`` while OCC's mass
properties of it disagree with its own tessellation (volume 0.1017 against
0.1282, root cap area 0.0891 against 0.0823).  The corpus checks volumes
against the tessellation for that reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cadquery as cq
import numpy as np
from models import body_of_revolution, lofted_wing, naca4
from OCP.BRep import BRep_Tool
from OCP.BRepBuilderAPI import (
    BRepBuilderAPI_Copy,
    BRepBuilderAPI_MakeFace,
    BRepBuilderAPI_MakeSolid,
    BRepBuilderAPI_Sewing,
)
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepFill import BRepFill
from OCP.BRepGProp import BRepGProp
from OCP.BRepOffsetAPI import BRepOffsetAPI_ThruSections
from OCP.GeomAPI import GeomAPI_PointsToBSplineSurface
from OCP.gp import gp_Pnt
from OCP.GProp import GProp_GProps
from OCP.ShapeFix import ShapeFix_Solid
from OCP.TColgp import TColgp_Array2OfPnt
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TopoDS import TopoDS
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape

__all__ = [
    "CORPUS",
    "CorpusModel",
    "blade_hub_shroud",
    "closed_junction_wing_body",
    "filleted_wing_body",
    "five_patch_wing",
    "four_patch_shell",
    "occ_topology",
    "sew_faces",
    "sharp_te_wing_body",
    "split_junction_wing_body",
    "strut_braced_wing",
    "tessellated_volume",
    "unsewn_patch_wing",
    "write_iges_unsewn",
]

# (code, chord, span station y, leading-edge x, leading-edge z, twist in degrees)
SECTIONS = (
    ("2412", 1.0, 0.0, 0.0, 0.0, 0.0),
    ("2412", 0.7, 1.5, 0.25, 0.05, 1.0),
    ("0012", 0.4, 3.0, 0.55, 0.12, 2.5),
)


# ---------------------------------------------------------------- OCC helpers


def occ_topology(shape) -> dict:
    """Counts and flags of an OCC shape (cadquery shape or ``TopoDS_Shape``).

    Returns a dict: ``valid`` (``BRepCheck_Analyzer``), ``faces``, ``edges``
    (unique, degenerated included), ``free_edges`` (non-degenerated edges used
    by one face), ``closed_edges`` (edges starting and ending at one vertex,
    not degenerated), ``seam_edges`` (edges closed on a face: used twice by it)
    and ``degenerated`` (edge counts).
    """
    w = getattr(shape, "wrapped", shape)
    m = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(w, TopAbs_EDGE, TopAbs_FACE, m)
    free = closed = seam = degenerated = 0
    for i in range(1, m.Extent() + 1):
        e = TopoDS.Edge_s(m.FindKey(i))
        if BRep_Tool.Degenerated_s(e):
            degenerated += 1
            continue
        faces = [TopoDS.Face_s(f) for f in m.FindFromIndex(i)]
        unique = []
        for f in faces:
            if not any(f.IsSame(g) for g in unique):
                unique.append(f)
        if len(unique) == 1 and not BRep_Tool.IsClosed_s(e, unique[0]):
            free += 1
        if any(BRep_Tool.IsClosed_s(e, f) for f in unique):
            seam += 1
        if TopExp.FirstVertex_s(e).IsSame(TopExp.LastVertex_s(e)):
            closed += 1
    n_faces = 0
    explorer = TopExp_Explorer(w, TopAbs_FACE)
    seen = []
    while explorer.More():
        f = explorer.Current()
        if not any(f.IsSame(g) for g in seen):
            seen.append(f)
        explorer.Next()
    n_faces = len(seen)
    return {"valid": bool(BRepCheck_Analyzer(w).IsValid()), "faces": n_faces, "edges": m.Extent(),
            "free_edges": free, "closed_edges": closed, "seam_edges": seam, "degenerated": degenerated}


def occ_volume(shape) -> float:
    """OCC's volume (``BRepGProp.VolumeProperties_s``)."""
    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(getattr(shape, "wrapped", shape), props)
    return props.Mass()


def tessellated_volume(shape, tolerance: float = 1e-4) -> float:
    """Volume by the divergence theorem over OCC's triangulation (an independent check).

    Meshes a copy: OCC keeps a triangulation on the faces it meshes.
    """
    total = 0.0
    copy = BRepBuilderAPI_Copy(getattr(shape, "wrapped", shape), True, False).Shape()
    for face in cq.Shape.cast(copy).Faces():
        verts, tris = face.tessellate(tolerance, 0.1)
        v = np.array([p.toTuple() for p in verts])
        t = np.array(tris)
        if len(t):
            total += np.einsum("ij,ij->i", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum() / 6.0
    return float(total)


def sew_faces(faces, tolerance: float = 1e-6, solid: bool = True):
    """Sew faces (``BRepBuilderAPI_Sewing``) into a shell, and into a solid if ``solid``.

    The solid is made by ``BRepBuilderAPI_MakeSolid`` and oriented by
    ``ShapeFix_Solid``.  Raises RuntimeError if the sewn result is not one
    shell, if a solid was asked for and free edges remain, or if the result is
    not valid.
    """
    sewing = BRepBuilderAPI_Sewing(tolerance)
    for f in faces:
        sewing.Add(getattr(f, "wrapped", f))
    sewing.Perform()
    sewn = sewing.SewedShape()
    if sewn.ShapeType() != TopAbs_SHELL:
        shells = []
        explorer = TopExp_Explorer(sewn, TopAbs_SHELL)
        while explorer.More():
            shells.append(explorer.Current())
            explorer.Next()
        if len(shells) != 1:
            raise RuntimeError(f"sew_faces: sewing gave {len(shells)} shells, not one")
        sewn = shells[0]
    shell = TopoDS.Shell_s(sewn)
    if not solid:
        result = cq.Shell(shell)
    else:
        if sewing.NbFreeEdges():
            raise RuntimeError(f"sew_faces: {sewing.NbFreeEdges()} free edges after sewing; not closed")
        fix = ShapeFix_Solid(BRepBuilderAPI_MakeSolid(shell).Solid())
        fix.Perform()
        fixed = fix.Solid()
        if fixed.ShapeType() != TopAbs_SOLID:
            raise RuntimeError("sew_faces: ShapeFix_Solid did not return a solid")
        result = cq.Solid(TopoDS.Solid_s(fixed))
    if not BRepCheck_Analyzer(result.wrapped).IsValid():
        raise RuntimeError("sew_faces: the sewn shape is not valid")
    return result


def _one_solid(shape, who: str) -> cq.Solid:
    solids = shape.Solids()
    if len(solids) != 1 or not solids[0].isValid():
        raise RuntimeError(f"{who}: the union is not one valid solid")
    return solids[0]


def _section_points(code: str, chord: float, y: float, x_le: float = 0.0, z_le: float = 0.0,
                    twist_deg: float = 0.0, sharp: bool = False) -> list[cq.Vector]:
    """Points TE(upper) -> LE -> TE(lower) of a NACA section in the plane Y = y.

    ``sharp``: the two trailing-edge points are moved to their midpoint (a closed, sharp TE)."""
    upper, lower = naca4(code)
    pts = np.concatenate([upper[::-1], lower[1:]]) * chord
    if sharp:
        pts[0] = pts[-1] = 0.5 * (pts[0] + pts[-1])
    c, s = math.cos(math.radians(twist_deg)), math.sin(math.radians(twist_deg))
    return [cq.Vector(x_le + c * px + s * pz, y, z_le - s * px + c * pz) for px, pz in pts]


def _loft(wires, solid: bool = True):
    """``BRepOffsetAPI_ThruSections`` (smooth, not ruled) through OCC wires."""
    thru = BRepOffsetAPI_ThruSections(solid, False, 1e-6)
    for w in wires:
        thru.AddWire(getattr(w, "wrapped", w))
    thru.Build()
    if not thru.IsDone():
        raise RuntimeError("loft failed")
    return cq.Shape.cast(thru.Shape())


# ---------------------------------------------------------------- the corpus


def closed_junction_wing_body() -> cq.Solid:
    """(a) A wing lofted through closed periodic NACA sections, fused to a body of revolution.

    Each section is ONE periodic spline (the formula's thin trailing-edge gap
    is bridged smoothly by the spline), so the wing skin is one face with a
    smooth seam near the trailing edge.  After the union: 3 faces (body,
    skin, tip cap), 6 edges (2 of them the body's degenerated poles); the
    wing-body junction is one closed edge (one vertex, where the skin's seam
    meets the body), the tip edge is closed too, and there are 2 seam edges
    (the skin's and the body's, along its top).  OCC volume 1.0645 (its
    tessellation gives 1.0881: see the module note).  The case of issue 20
    that ``Retrim`` refused.
    """
    wires = [cq.Wire.assembleEdges([cq.Edge.makeSpline(_section_points(*sec), periodic=True)])
             for sec in SECTIONS]
    wing = cq.Solid.makeLoft(wires, False)
    return _one_solid(body_of_revolution().fuse(wing).clean(), "closed_junction_wing_body")


def sharp_te_wing_body() -> cq.Solid:
    """(b) As (a), with a sharp trailing edge: each section is one open spline TE -> LE -> TE.

    The skin is one face closed in its section direction; its seam is the
    sharp (C0) trailing edge, and it lies on the junction: the closed junction
    edge starts and ends at the trailing-edge vertex.  3 faces, 6 edges (2
    closed, 2 seams, 2 degenerated poles).  OCC volume 1.0641.
    """
    wires = [cq.Wire.assembleEdges([cq.Edge.makeSpline(_section_points(*sec, sharp=True))])
             for sec in SECTIONS]
    wing = cq.Solid.makeLoft(wires, False)
    return _one_solid(body_of_revolution().fuse(wing).clean(), "sharp_te_wing_body")


def split_junction_wing_body() -> cq.Solid:
    """(c) The control: a two-section wing with a blunt-TE strip, fused to a shorter, wider body.

    4 faces (body, skin, TE strip, tip cap), 9 edges (2 degenerated poles):
    the junction is two open edges (skin and strip), split at the
    trailing-edge vertices; only the body's seam is a seam edge.  OCC volume
    1.2242.
    """
    wing = lofted_wing((("2412", 1.1, 0.0, 0.0, 0.0, 0.0), ("0012", 0.5, 2.5, 0.5, 0.1, 2.0)))
    body = body_of_revolution(length=4.0, radius=0.4, x_nose=-1.2)
    return _one_solid(body.fuse(wing).clean(), "split_junction_wing_body")


def filleted_wing_body(radius: float = 0.03) -> cq.Solid:
    """(d) Model (c) with its wing-body junction edges filleted (radius 0.03).

    8 faces: body, wing skin, TE strip, tip cap and 4 fillet faces (one along
    the skin, three small patches where the fillet turns round the blunt
    trailing edge); 19 edges (2 degenerated), one seam (the body's).  The
    fillet faces are the deformable ones of the issue, the body fixed.
    Largest edge tolerance 1e-4.  With radius 0.05 OCC also returned a
    "valid" solid (7 faces) whose fillet edge curve lay 0.036 off its face,
    hidden by an edge tolerance of 0.038: not used.
    """
    base = split_junction_wing_body()
    body = next(f for f in base.Faces() if f.geomType() == "REVOLUTION")
    wing_faces = [f for f in base.Faces() if f.geomType() == "BSPLINE"]
    junction = [e for e in body.Edges() if any(e.isSame(g) for f in wing_faces for g in f.Edges())]
    if len(junction) != 2:
        raise RuntimeError(f"filleted_wing_body: expected 2 junction edges, found {len(junction)}")
    return _one_solid(base.fillet(radius, junction), "filleted_wing_body")


def _horizontal_section(code: str, chord: float, z: float, x_le: float, y_centre: float) -> cq.Wire:
    upper, lower = naca4(code)
    pts = np.concatenate([upper[::-1], lower[1:]]) * chord
    vecs = [cq.Vector(x_le + px, y_centre + py, z) for px, py in pts]
    return cq.Wire.assembleEdges([cq.Edge.makeSpline(vecs), cq.Edge.makeLine(vecs[-1], vecs[0])])


def strut_braced_wing() -> cq.Solid:
    """(e) A strut fused between a wing (root plane y = 0) and a cylindrical pod below it.

    Wing: two sections at z ~ 0.6, blunt TE.  Pod: cylinder r = 0.2 along x
    at y = 1.2, z = 0.  Strut: NACA 0012 sections in planes z = 0 (the pod's
    axis) and z = 0.64 (inside the wing), blunt TE.  9 faces (wing skin,
    strip, root, tip; pod cylinder and its 2 end discs; strut skin and
    strip), 18 edges; two junctions, strut-wing and strut-pod, each two open
    edges (skin and strip).  The pod's cylinder has its seam on top (z =
    0.2), where the strut meets it, so the strut-pod junction crosses that
    seam and splits it into 2 seam edges; the 2 closed edges are the pod's
    end circles.
    """
    wing = lofted_wing((("2412", 1.0, 0.0, 0.0, 0.6, 0.0), ("2412", 0.6, 2.5, 0.3, 0.65, 0.0)))
    pod = cq.Solid.makeCylinder(0.2, 2.0, cq.Vector(-0.5, 1.2, 0.0), cq.Vector(1, 0, 0))
    strut = cq.Solid.makeLoft([_horizontal_section("0012", 0.5, 0.0, 0.2, 1.2),
                               _horizontal_section("0012", 0.4, 0.64, 0.25, 1.2)], False)
    return _one_solid(wing.fuse(pod).fuse(strut).clean(), "strut_braced_wing")


def _blade_section(code: str, chord: float, z: float, x_le: float) -> cq.Wire:
    upper, lower = naca4(code)
    pts = np.concatenate([upper[::-1], lower[1:]]) * chord
    vecs = [cq.Vector(x_le + px, py, z) for px, py in pts]
    return cq.Wire.assembleEdges([cq.Edge.makeSpline(vecs, periodic=True)])


def blade_hub_shroud() -> cq.Solid:
    """(g) A radial blade (along +z) fused between a hub and a shroud, both of revolution about x.

    Hub: the spline body of revolution (length 3, radius 0.5); shroud: a
    ring 1.0 <= r <= 1.1, -0.3 <= x <= 1.3.  Both are revolved from the XZ
    plane (z > 0), so their seams lie in the plane y = 0 on top, where the
    blade (periodic NACA sections at z = 0.2, 0.7, 1.05, centred on y = 0)
    crosses them.  6 faces (hub, blade skin, shroud inner and outer
    cylinders, 2 end rings), 18 edges (2 degenerated hub poles).  Each
    junction crosses a seam (the hub's, the inner cylinder's), so it is split
    at the seam's vertex into open edges and that seam into 2 seam edges: 6
    seam edges in all (hub 2, inner cylinder 2, outer cylinder 1, blade 1).
    The 4 closed edges are the shroud's end circles.
    """
    hub = body_of_revolution(length=3.0, radius=0.5, x_nose=-1.0)
    shroud = (cq.Workplane("XZ").moveTo(-0.3, 1.0).lineTo(1.3, 1.0).lineTo(1.3, 1.1).lineTo(-0.3, 1.1)
              .close().revolve(360.0, (0, 0, 0), (1, 0, 0)).val())
    blade = cq.Solid.makeLoft([_blade_section("0012", 0.6, 0.2, 0.2), _blade_section("0010", 0.5, 0.7, 0.25),
                               _blade_section("0010", 0.45, 1.05, 0.3)], False)
    return _one_solid(hub.fuse(shroud).fuse(blade).clean(), "blade_hub_shroud")


def _patch_faces() -> list[cq.Face]:
    """The five patches of the wing of (f)/(i), built separately (edges not shared)."""
    ups, los = [], []
    for code, chord, y, x_le, z_le, twist in SECTIONS:
        up, _ = naca4(code, 25)
        _, lo = naca4(code, 13)  # a different section net below
        c, s = math.cos(math.radians(twist)), math.sin(math.radians(twist))

        for half, wires in ((up, ups), (lo, los)):
            pts = [cq.Vector(x_le + chord * (c * px + s * pz), y, z_le + chord * (-s * px + c * pz))
                   for px, pz in half]
            wires.append(cq.Wire.assembleEdges([cq.Edge.makeSpline(pts)]))
    upper = _loft(ups, solid=False).Faces()[0]
    lower = _loft(los, solid=False).Faces()[0]

    def trailing(face):
        return max(face.Edges(), key=lambda e: e.Center().x)

    strip = cq.Face(BRepFill.Face_s(trailing(upper).wrapped, trailing(lower).wrapped))

    def cap(y):
        edges = []
        for f in (upper, lower, strip):
            edges.append(next(e for e in f.Edges()
                              if abs(e.startPoint().y - y) < 1e-9 and abs(e.endPoint().y - y) < 1e-9))
        return cq.Face.makeFromWires(cq.Wire.assembleEdges(edges))

    return [upper, lower, strip, cap(SECTIONS[0][2]), cap(SECTIONS[-1][2])]


def five_patch_wing() -> cq.Solid:
    """(f) A wing of five separately built patches, sewn (``BRepBuilderAPI_Sewing``) into a solid.

    Upper skin (loft through 25-point upper-surface splines) and lower skin
    (13-point splines: a different control net), a ruled blunt-TE strip
    between their trailing edges, planar root and tip caps.  Sewn at 1e-6,
    made a solid by ``BRepBuilderAPI_MakeSolid`` + ``ShapeFix_Solid``: 5 faces,
    9 edges, all shared by two faces (0 free edges), none closed, no seams;
    6 vertices.  The leading edge is the one edge joining two independent
    lofts: their edge curves differ by ~4.5e-7, and OCC gives the sewn edge
    a tolerance of ~2.4e-6.  Volume 0.12885 (OCC and tessellation agree).
    """
    return sew_faces(_patch_faces(), 1e-6, solid=True)


def four_patch_shell() -> cq.Shell:
    """(h) An open shell of four B-spline patches (2 x 2) of one cambered panel, sewn, no solid.

    The panel z = 0.15 sin(pi x) (1 - 0.3 y) over [0, 2] x [0, 2] is
    interpolated once and split into four patches at x = 1, y = 1 (so the
    patches meet exactly).  4 faces, 12 edges: 4 interior edges shared by two
    faces, 8 free boundary edges; 9 vertices.
    """
    n = 9
    grid = TColgp_Array2OfPnt(1, n, 1, n)
    for i, x in enumerate(np.linspace(0.0, 2.0, n)):
        for j, y in enumerate(np.linspace(0.0, 2.0, n)):
            grid.SetValue(i + 1, j + 1, gp_Pnt(x, y, 0.15 * math.sin(math.pi * x / 2.0) * (1 - 0.15 * y)))
    surface = GeomAPI_PointsToBSplineSurface()
    surface.Interpolate(grid)
    base = surface.Surface()
    u0, u1, v0, v1 = base.Bounds()
    um, vm = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
    faces = []
    for ua, ub in ((u0, um), (um, u1)):
        for va, vb in ((v0, vm), (vm, v1)):
            patch = base.Copy()
            patch.Segment(ua, ub, va, vb)
            faces.append(BRepBuilderAPI_MakeFace(patch, 1e-7).Face())
    return sew_faces(faces, 1e-7, solid=False)


def unsewn_patch_wing() -> cq.Compound:
    """(i) The five patches of (f) as a compound of free faces (nothing shared).

    Each face is copied on its own, so no edge is shared: 5 faces, 18 edges
    (4 on each skin and on the strip, 3 on each cap), all free.
    Write it with :func:`write_iges_unsewn` and read it back with ``sew=``.
    """
    faces = [cq.Face(TopoDS.Face_s(BRepBuilderAPI_Copy(f.wrapped, True, False).Shape()))
             for f in _patch_faces()]
    return cq.Compound.makeCompound(faces)


def write_iges_unsewn(shape, path) -> Path:
    """Write ``shape`` to IGES as trimmed surfaces (entity 144, OCC's default 'faces' mode).

    IGES written this way holds no topology: a reader gets free faces, as
    from most CAD exports.  Returns the path.
    """
    from OCP.IGESControl import IGESControl_Controller, IGESControl_Writer

    IGESControl_Controller.Init_s()
    writer = IGESControl_Writer("MM", 0)
    writer.AddShape(getattr(shape, "wrapped", shape))
    writer.ComputeModel()
    path = Path(path)
    if not writer.Write(str(path)):
        raise RuntimeError(f"{path}: IGES write failed")
    return path


# ---------------------------------------------------------------- the registry


def _box(face) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(face.surface.control_points).reshape(-1, 3)
    return pts.min(0), pts.max(0)


def _longer_in_x_than(length: float) -> Callable:
    """Face predicate: control points span more than ``length`` in x (a fuselage / hub / pod)."""
    def pick(index, face):
        lo, hi = _box(face)
        return bool(hi[0] - lo[0] > length)

    return pick


def _below(z: float) -> Callable:
    """Face predicate: every control point below ``z`` (the pod of (e))."""
    return lambda index, face: bool(_box(face)[1][2] < z)


def _not(pred: Callable) -> Callable:
    return lambda index, face: not pred(index, face)


def _all(index, face) -> bool:
    return True


def _of_revolution(index, face) -> bool:
    """A face whose control points surround the x axis (both signs of y and z)."""
    lo, hi = _box(face)
    return bool(lo[1] < -0.1 and hi[1] > 0.1 and lo[2] < -0.1 and hi[2] > 0.1)


@dataclass(frozen=True)
class CorpusModel:
    """One corpus entry.

    ``deformable`` and ``fixed`` are predicates ``(index, face) -> bool`` on
    the faces of a `jaxmorph.BRep` of the model (as accepted by
    ``jaxmorph.brep.select_faces``); ``fixed`` is None for models with no
    fixed face.  ``faces`` / ``edges`` / ``free_edges`` / ``closed_edges`` /
    ``seam_edges`` are OCC's counts (see :func:`occ_topology`); ``kind`` is
    ``"solid"``, ``"shell"`` or ``"faces"`` (unsewn).
    """

    name: str
    build: Callable
    deformable: Callable
    fixed: Callable | None
    kind: str
    faces: int
    edges: int
    free_edges: int
    closed_edges: int
    seam_edges: int
    volume: float | None = None
    notes: str = field(default="", compare=False)


CORPUS: dict[str, CorpusModel] = {m.name: m for m in (
    CorpusModel("a", closed_junction_wing_body, _not(_longer_in_x_than(3.0)), _longer_in_x_than(3.0),
                "solid", 3, 6, 0, 2, 2, 1.0645, "closed junction edge"),
    CorpusModel("b", sharp_te_wing_body, _not(_longer_in_x_than(3.0)), _longer_in_x_than(3.0),
                "solid", 3, 6, 0, 2, 2, 1.0641, "sharp TE: skin seam on the junction"),
    CorpusModel("c", split_junction_wing_body, _not(_longer_in_x_than(3.0)), _longer_in_x_than(3.0),
                "solid", 4, 9, 0, 0, 1, 1.2242, "junction split by a blunt-TE strip (control)"),
    CorpusModel("d", filleted_wing_body, _not(_longer_in_x_than(3.0)), _longer_in_x_than(3.0),
                "solid", 8, 19, 0, 0, 1, 1.2172, "filleted junction"),
    CorpusModel("e", strut_braced_wing, _not(_below(0.25)), _below(0.25),
                "solid", 9, 18, 0, 2, 2, 0.37125, "strut between wing and pod: two junctions, one on a seam"),
    CorpusModel("f", five_patch_wing, _all, None, "solid", 5, 9, 0, 0, 0, 0.12885,
                "five separately lofted patches sewn into a solid"),
    CorpusModel("g", blade_hub_shroud, _not(_of_revolution), _of_revolution,
                "solid", 6, 18, 0, 4, 6, 2.40505, "blade between hub and shroud, junctions across seams"),
    CorpusModel("h", four_patch_shell, _all, None, "shell", 4, 12, 8, 0, 0, None,
                "open shell of four patches"),
    CorpusModel("i", unsewn_patch_wing, _all, None, "faces", 5, 18, 18, 0, 0, None,
                "five free faces, for IGES without sewing"),
)}
