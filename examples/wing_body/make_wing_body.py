"""Build a wing-body model: a lofted wing fused to an axisymmetric fuselage, written as STEP.

The wing is lofted with cadquery through three NACA 4-digit sections (the
formula's open trailing edge closed by a narrow ruled strip); its root
section lies at ``y = 0``, on the fuselage's axis, so the untrimmed wing
surface runs well inside the fuselage.  The fuselage is a spline profile
``r(x)`` revolved about the x axis.  After the union the fuselage face has
an inner loop where the wing enters it, and the wing's skin and
trailing-edge strip keep their original (untrimmed) loft surfaces, trimmed
at the junction: the configuration ``jaxmorph.Retrim`` needs to morph the
wing while the fuselage keeps its surface (the modelling rule: the
deformable surface extends past the fixed one).

The geometry is the one of ``wing_body()`` in the test suite's models.

    python examples/wing_body/make_wing_body.py [OUTPUT]

writes ``wing_body.step`` next to this script (or to OUTPUT).  Lengths are
model units (root chord 1; the STEP file says millimetres).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import cadquery as cq
import numpy as np

#: (NACA code, chord, span station y, leading-edge x, leading-edge z, twist in degrees)
WING_SECTIONS = (
    ("2412", 1.0, 0.0, 0.0, 0.0, 0.0),
    ("2412", 0.7, 1.5, 0.25, 0.05, 1.0),
    ("0012", 0.4, 3.0, 0.55, 0.12, 2.5),
)


def naca4(code: str, n: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower surface points ``(n, 2)`` of a NACA 4-digit airfoil, LE to TE (unit chord)."""
    m, p, t = int(code[0]) / 100, int(code[1]) / 10, int(code[2:]) / 100
    x = 0.5 * (1.0 - np.cos(np.linspace(0.0, math.pi, n)))
    yt = 5 * t * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3 - 0.1015 * x**4)
    if m == 0:
        yc = slope = np.zeros_like(x)
    else:
        front = x < p
        yc = np.where(front, m / p**2 * (2 * p * x - x**2), m / (1 - p) ** 2 * (1 - 2 * p + 2 * p * x - x**2))
        slope = np.where(front, 2 * m / p**2 * (p - x), 2 * m / (1 - p) ** 2 * (p - x))
    theta = np.arctan(slope)
    upper = np.stack([x - yt * np.sin(theta), yc + yt * np.cos(theta)], axis=1)
    lower = np.stack([x + yt * np.sin(theta), yc - yt * np.cos(theta)], axis=1)
    return upper, lower


def section(code: str, chord: float, y: float, x_le: float, z_le: float, twist_deg: float) -> cq.Wire:
    """A closed section in the plane ``Y = y``: spline TE(upper) -> LE -> TE(lower) and a TE segment."""
    upper, lower = naca4(code)
    pts = np.concatenate([upper[::-1], lower[1:]]) * chord
    c, s = math.cos(math.radians(twist_deg)), math.sin(math.radians(twist_deg))
    xz = np.stack([c * pts[:, 0] + s * pts[:, 1], -s * pts[:, 0] + c * pts[:, 1]], axis=1)
    vecs = [cq.Vector(x_le + px, y, z_le + pz) for px, pz in xz]
    return cq.Wire.assembleEdges([cq.Edge.makeSpline(vecs), cq.Edge.makeLine(vecs[-1], vecs[0])])


def wing(sections=WING_SECTIONS) -> cq.Solid:
    """The lofted wing: skin, trailing-edge strip, root face and tip cap."""
    solid = cq.Solid.makeLoft([section(*s) for s in sections], False)
    if not solid.isValid():
        raise RuntimeError("wing: the loft is not valid")
    return solid


def fuselage(length: float = 4.5, radius: float = 0.35, x_nose: float = -1.5, n: int = 15) -> cq.Solid:
    """A closed body of revolution about the x axis (profile in the XZ plane, seam along the top)."""
    s = np.linspace(0.0, 1.0, n)
    pts = [(float(x), float(r)) for x, r in zip(x_nose + length * s, radius * np.sin(math.pi * s) ** 0.7)]
    profile = cq.Workplane("XZ").moveTo(*pts[0]).spline(pts[1:], includeCurrent=True).close()
    return profile.revolve(360.0, (0, 0, 0), (1, 0, 0)).val()


def wing_body() -> cq.Solid:
    """The wing (root inside the fuselage) fused with the fuselage: one solid."""
    fused = fuselage().fuse(wing()).clean()
    solids = fused.Solids()
    if len(solids) != 1 or not solids[0].isValid():
        raise RuntimeError("wing_body: the union is not one valid solid")
    return solids[0]


def main(argv: list[str]) -> int:
    out = Path(argv[1]) if len(argv) > 1 else Path(__file__).with_name("wing_body.step")
    cq.exporters.export(cq.Workplane().add(wing_body()), str(out))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
