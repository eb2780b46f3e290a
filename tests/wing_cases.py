"""Wing models for the surface-grid tests of issue 21 (plain helper module, not a test file).

* :func:`dense_wing` -- a wing whose skin is a cubic B-spline surface
  through ``n_sections`` sections (the section spline's poles, scaled,
  twisted and moved per station, are the rows of the control net: about
  ``n_sections`` control points along the span), a ruled trailing-edge strip
  (2 x ``n_sections`` poles) and planar root and tip caps, sewn into a
  solid with OCC.  ``dense_wing(510)`` has the control-net sizes of the
  production wing of issue 21 (510 x 2 ... 510 x 51).
* :func:`multiblock_grid` -- a structured multi-block surface grid on the
  skin and the strip: blocks split along the chord and the span, every
  block storing its own interface nodes (duplicated on block interfaces
  and across the trailing edges, as a CGNS multi-block grid does).
* :func:`domain_model` -- `models.lofted_wing` cut out of a large
  farfield box (a CFD domain: diagonal about 100 x the wing's).

All lengths in model units; everything is deterministic.
"""

from __future__ import annotations

import functools
import math

import cadquery as cq
import models
import numpy as np

__all__ = ["dense_wing", "domain_model", "multiblock_grid", "wing_faces"]


def _section_spline():
    """Poles ``(n, 2)`` (x, z), knots and degree of the unit-chord NACA 2412 section spline
    (TE upper -> LE -> TE lower)."""
    from OCP.BRep import BRep_Tool

    from jaxmorph.io import curve_from_occ

    upper, lower = models.naca4("2412", 41)
    pts = np.concatenate([upper[::-1], lower[1:]])
    edge = cq.Edge.makeSpline([cq.Vector(float(x), 0.0, float(z)) for x, z in pts])
    first, last = BRep_Tool.Range_s(edge.wrapped)
    curve = curve_from_occ(BRep_Tool.Curve_s(edge.wrapped, 0.0, 0.0), first, last)
    poles = np.asarray(curve.control_points)[:, [0, 2]]
    return poles, curve.knots, curve.degree


def _uniform_knots(n: int, degree: int) -> tuple[float, ...]:
    inner = np.linspace(0.0, 1.0, n - degree + 1)
    return tuple([0.0] * degree + inner.tolist() + [1.0] * degree)


@functools.lru_cache(maxsize=4)
def dense_wing(n_sections: int = 510):
    """``(brep, skin, strip)``: the sewn wing solid as a `BRep` and the face numbers of skin and strip."""
    from OCP.BRepBuilderAPI import (
        BRepBuilderAPI_MakeEdge,
        BRepBuilderAPI_MakeFace,
        BRepBuilderAPI_MakeSolid,
        BRepBuilderAPI_MakeWire,
        BRepBuilderAPI_Sewing,
    )
    from OCP.ShapeFix import ShapeFix_Solid
    from OCP.TopAbs import TopAbs_SHELL
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    from jaxmorph.io import brep_from_occ, surface_to_occ
    from jaxmorph.nurbs import NurbsSurface

    poles, knots_u, degree_u = _section_spline()
    s = np.linspace(0.0, 1.0, n_sections)
    chord = 1.0 - 0.6 * s + 0.05 * np.sin(3 * math.pi * s)
    twist = np.radians(2.5 * s)
    x_le, z_le, y = 0.55 * s ** 1.2, 0.12 * s ** 2, 3.0 * s
    c, sn = np.cos(twist), np.sin(twist)
    px = chord[None, :] * poles[:, :1]
    pz = chord[None, :] * poles[:, 1:]
    net = np.stack([x_le[None] + c[None] * px + sn[None] * pz,
                    np.broadcast_to(y[None], px.shape),
                    z_le[None] - sn[None] * px + c[None] * pz], axis=-1)  # (n_u, n_sections, 3)
    knots_v = _uniform_knots(n_sections, 3)
    skin = NurbsSurface(net, knots_u, knots_v, degree_u, 3)
    strip = NurbsSurface(np.stack([net[-1], net[0]]), (0.0, 0.0, 1.0, 1.0), knots_v, 1, 3)
    occ_skin, occ_strip = surface_to_occ(skin), surface_to_occ(strip)
    faces = [BRepBuilderAPI_MakeFace(occ_skin, 1e-7).Face(), BRepBuilderAPI_MakeFace(occ_strip, 1e-7).Face()]
    for v in (0.0, 1.0):
        wire = BRepBuilderAPI_MakeWire(BRepBuilderAPI_MakeEdge(occ_skin.VIso(v)).Edge(),
                                       BRepBuilderAPI_MakeEdge(occ_strip.VIso(v)).Edge()).Wire()
        faces.append(BRepBuilderAPI_MakeFace(wire, True).Face())
    sew = BRepBuilderAPI_Sewing(1e-6)
    for f in faces:
        sew.Add(f)
    sew.Perform()
    ex = TopExp_Explorer(sew.SewedShape(), TopAbs_SHELL)
    solid = BRepBuilderAPI_MakeSolid(TopoDS.Shell_s(ex.Current())).Solid()
    fix = ShapeFix_Solid(solid)
    fix.Perform()
    shape = fix.Solid()
    if not cq.Solid(shape).isValid():
        raise RuntimeError("dense_wing: the sewn solid is not valid")
    brep = brep_from_occ(shape, name=f"dense_wing({n_sections})")
    sizes = [f.surface.control_points.shape[:2] for f in brep.faces]
    skin_face = int(np.argmax([a * b for a, b in sizes]))
    strip_face = next(i for i, (a, b) in enumerate(sizes) if min(a, b) == 2 and max(a, b) == n_sections)
    return brep, skin_face, strip_face


def _block_nodes(surface, u, v):
    from jaxmorph.grid._rows import surface_points_numpy

    uu, vv = np.meshgrid(u, v, indexing="ij")
    return surface_points_numpy(surface, uu.ravel(), vv.ravel())


def multiblock_grid(brep, skin: int, strip: int, chord_nodes: int = 200, span_nodes: int = 250,
                    chord_blocks: int = 2, span_blocks: int = 2, strip_nodes: int = 3):
    """Nodes ``(N, 3)`` of a structured multi-block grid on the skin and the trailing-edge strip.

    The skin gets ``chord_blocks x span_blocks`` blocks (``chord_nodes x
    span_nodes`` nodes in all directions together, interfaces stored once
    per block), the strip ``span_blocks`` blocks of ``strip_nodes`` across.
    Returns ``(nodes, blocks)`` with ``blocks`` the start of every block.
    """
    out, starts = [], []

    def split(lo, hi, total, pieces):
        t = np.linspace(lo, hi, total)
        cuts = np.linspace(0, total - 1, pieces + 1).round().astype(int)
        return [t[a:b + 1] for a, b in zip(cuts[:-1], cuts[1:])]

    for f, nu, bu in ((skin, chord_nodes, chord_blocks), (strip, strip_nodes, 1)):
        surface = brep.faces[f].surface
        (u0, u1), (v0, v1) = surface.domain
        # clustering towards the leading edge along the chord (u mid-range), as a mesher does
        for us in split(u0, u1, nu, bu):
            for vs in split(v0, v1, span_nodes, span_blocks):
                starts.append(sum(a.shape[0] for a in out))
                out.append(_block_nodes(surface, us, vs))
    return np.concatenate(out), np.asarray(starts)


def domain_model(box: float = 300.0):
    """``(brep, wing)``: `models.lofted_wing` cut out of a box of side ``box``; the wing's faces."""
    from jaxmorph.io import brep_from_occ

    wing = models.lofted_wing()
    domain = cq.Workplane().box(box, box, box).translate((0.5, 0.0, 0.0)).val().cut(wing)
    brep = brep_from_occ(domain.wrapped, name="wing in a farfield box")
    lo, hi = np.array([-0.5, -0.5, -0.5]), np.array([1.5, 3.5, 0.8])
    faces = []
    for i, f in enumerate(brep.faces):
        pts = np.asarray(f.surface.control_points).reshape(-1, 3)
        if np.all((pts >= lo) & (pts <= hi)):
            faces.append(i)
    return brep, tuple(faces)


def wing_faces(brep, faces, per_face: int = 60):
    """Nodes on untrimmed faces: a structured ``per_face x per_face`` block each (edges included)."""
    out = []
    for f in faces:
        surface = brep.faces[f].surface
        (u0, u1), (v0, v1) = surface.domain
        out.append(_block_nodes(surface, np.linspace(u0, u1, per_face), np.linspace(v0, v1, per_face)))
    return np.concatenate(out)
