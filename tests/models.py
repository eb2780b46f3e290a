"""CAD models built with cadquery for the tests (and benchmarks).

Plain helper module (not a test file).  Every builder returns a valid
cadquery ``Solid`` (``.wrapped`` is the OCC shape) with lengths in model
units (think metres); all are deterministic.

* :func:`filleted_box` -- a box with its vertical edges rounded: planar and
  cylindrical faces meeting tangentially (G1 edges).
* :func:`lofted_wing` -- a tapered, swept wing lofted through NACA 4-digit
  sections (the formula's open trailing edge is closed by a narrow ruled
  strip), a planar root face and a planar tip cap.
* :func:`wing_body` -- that wing fused to an axisymmetric body of revolution:
  trimmed faces, and the body's face gets an inner loop where the wing
  enters it.
* :func:`plate_with_holes` -- a plate with a grid of round holes (about 100
  faces for 10 x 10 holes), a larger model for benchmarks.
"""

from __future__ import annotations

import math

import cadquery as cq
import numpy as np

__all__ = [
    "WING_SECTIONS",
    "filleted_box",
    "lofted_wing",
    "naca4",
    "naca4_wire",
    "plate_with_holes",
    "three_handle_morph",
    "wing_body",
]


def naca4(code: str, n: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower surface points ``(n, 2)`` of a NACA 4-digit airfoil, LE to TE.

    Unit chord, cosine spacing; the classic thickness formula (last
    coefficient -0.1015) leaves a trailing edge of thickness ~0.0025 t/0.12.
    """
    if len(code) != 4 or not code.isdigit():
        raise ValueError(f"code must be 4 digits, got {code!r}")
    m, p, t = int(code[0]) / 100, int(code[1]) / 10, int(code[2:]) / 100
    x = 0.5 * (1.0 - np.cos(np.linspace(0.0, math.pi, n)))
    yt = 5 * t * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3 - 0.1015 * x**4)
    if m == 0:
        yc = np.zeros_like(x)
        slope = np.zeros_like(x)
    else:
        front = x < p
        yc = np.where(front, m / p**2 * (2 * p * x - x**2), m / (1 - p) ** 2 * (1 - 2 * p + 2 * p * x - x**2))
        slope = np.where(front, 2 * m / p**2 * (p - x), 2 * m / (1 - p) ** 2 * (p - x))
    theta = np.arctan(slope)
    upper = np.stack([x - yt * np.sin(theta), yc + yt * np.cos(theta)], axis=1)
    lower = np.stack([x + yt * np.sin(theta), yc - yt * np.cos(theta)], axis=1)
    return upper, lower


def naca4_wire(code: str, chord: float, y: float, x_le: float = 0.0, z_le: float = 0.0,
               twist_deg: float = 0.0) -> cq.Wire:
    """A closed section wire in the plane ``Y = y``: one spline TE(upper) -> LE -> TE(lower),
    closed by a straight trailing-edge segment.  Twist is about the leading edge (nose down > 0)."""
    upper, lower = naca4(code)
    pts = np.concatenate([upper[::-1], lower[1:]]) * chord
    c, s = math.cos(math.radians(twist_deg)), math.sin(math.radians(twist_deg))
    xz = np.stack([c * pts[:, 0] + s * pts[:, 1], -s * pts[:, 0] + c * pts[:, 1]], axis=1)
    vecs = [cq.Vector(x_le + px, y, z_le + pz) for px, pz in xz]
    spline = cq.Edge.makeSpline(vecs)
    trailing_edge = cq.Edge.makeLine(vecs[-1], vecs[0])
    return cq.Wire.assembleEdges([spline, trailing_edge])


# (code, chord, span station y, leading-edge x, leading-edge z, twist in degrees)
WING_SECTIONS = (
    ("2412", 1.0, 0.0, 0.0, 0.0, 0.0),
    ("2412", 0.7, 1.5, 0.25, 0.05, 1.0),
    ("0012", 0.4, 3.0, 0.55, 0.12, 2.5),
)


def lofted_wing(sections=WING_SECTIONS) -> cq.Solid:
    """A smooth loft through 3+ sections: skin, TE strip, root face and tip cap (4 faces)."""
    wires = [naca4_wire(*sec) for sec in sections]
    wing = cq.Solid.makeLoft(wires, False)
    if not wing.isValid():
        raise RuntimeError("lofted_wing: the loft is not valid")
    return wing


def body_of_revolution(length: float = 4.5, radius: float = 0.35, x_nose: float = -1.5,
                       n: int = 15) -> cq.Solid:
    """A closed axisymmetric body about the X axis: a spline profile ``r(x)`` revolved 360 deg.

    The profile lies in the XZ plane (z > 0), so the seam runs along the top.
    """
    s = np.linspace(0.0, 1.0, n)
    xs = x_nose + length * s
    rs = radius * np.sin(math.pi * s) ** 0.7
    pts = [(float(x), float(r)) for x, r in zip(xs, rs)]
    profile = cq.Workplane("XZ").moveTo(*pts[0]).spline(pts[1:], includeCurrent=True).close()
    return profile.revolve(360.0, (0, 0, 0), (1, 0, 0)).val()


def wing_body() -> cq.Solid:
    """The lofted wing (root at y = 0, inside the body) fused with the body of revolution."""
    fused = body_of_revolution().fuse(lofted_wing()).clean()
    solids = fused.Solids()
    if len(solids) != 1 or not solids[0].isValid():
        raise RuntimeError("wing_body: the union is not one valid solid")
    return solids[0]


def wing_on_wall() -> cq.Solid:
    """The lofted wing (root at y = 0) through a rectangular wall block (y in [-0.3, 0.1]): a
    wind-tunnel half model.  The wall's face y = 0.1 gets an inner loop where the wing leaves it."""
    wall = cq.Workplane().box(3.0, 0.4, 1.6).translate((0.5, -0.1, 0.0)).val()
    solids = wall.fuse(lofted_wing()).clean().Solids()
    if len(solids) != 1 or not solids[0].isValid():
        raise RuntimeError("wing_on_wall: the union is not one valid solid")
    return solids[0]


def filleted_box(length: float = 2.0, width: float = 1.0, height: float = 0.5,
                 radius: float = 0.2) -> cq.Solid:
    """A box whose four vertical edges are filleted (10 faces, 8 G1 edges)."""
    return cq.Workplane().box(length, width, height).edges("|Z").fillet(radius).val()


def plate_with_holes(n: int = 10, pitch: float = 1.0, radius: float = 0.3,
                     thickness: float = 0.2) -> cq.Solid:
    """An ``n x n`` grid of through holes in a square plate (``n**2 + 6`` faces)."""
    size = n * pitch
    pts = [((i + 0.5) * pitch - size / 2, (j + 0.5) * pitch - size / 2) for i in range(n) for j in range(n)]
    return cq.Workplane().box(size, size, thickness).faces(">Z").workplane().pushPoints(pts).hole(
        2 * radius).val()


def three_handle_morph(brep):
    """A one-step inverse-multiquadric morph with three handles around a model (for tests)."""
    import jaxmorph as jm

    lo, hi = (np.asarray(a) for a in brep.bounding_box())
    handles = np.array([[lo[0] - 1, hi[1] + 0.5, lo[2] - 1], [hi[0] + 1, hi[1] + 0.5, hi[2] + 1],
                        [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2] + 0.3]])
    return jm.MultiStepMorph([jm.MorphStep(handles, "inverse_multiquadric", 2.0)])
