"""Build a compressor-stator-like model: one blade between a hub and a shroud, written as STEP.

The hub and the shroud are rings of revolution about the x axis (their
flow-path surfaces are revolved splines ``r(x)``); the blade is lofted with
cadquery through three cambered, staggered NACA 4-digit sections stacked
radially along +z, and its untrimmed surface runs into the hub and into the
shroud (root section inside the hub, tip section inside the shroud).  The
union is one solid: the hub's and the shroud's flow-path faces get an inner
loop where the blade meets them, and the blade keeps its skin and its
trailing-edge strip.  This is the configuration ``jaxmorph.Retrim`` needs to
morph the blade while hub and shroud stay surfaces of revolution (the
modelling rule: the deformable blade surface extends past the fixed ones).

    python examples/compressor_stator/make_stator.py [OUTPUT] [--scale S]

writes ``stator.step`` next to this script (or to OUTPUT).  Lengths are
model units: by default the blade's chord is 0.3 and the hub radius 0.5
(the STEP file says millimetres, so it reads as a tiny model).  ``scale``
(``stator(scale=S)``, ``--scale S``) multiplies every length: ``1000``
reads the model units as metres and builds it in millimetres (chord
300 mm, hub radius 500 mm, span about 400 mm), the size at which the
fixture holes of ``stator_case.py`` (5 mm radius, 60 mm apart) fit inside
the blade.  The default ``1`` is what the re-trimming tests use.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import cadquery as cq
import numpy as np

#: (NACA code, chord, radial station z, leading-edge x, stagger in degrees)
BLADE_SECTIONS = (
    ("6510", 0.30, 0.38, 0.00, 30.0),
    ("6510", 0.29, 0.70, 0.01, 25.0),
    ("4510", 0.28, 1.02, 0.02, 20.0),
)
#: hub and shroud flow-path radii r(x) at these axial stations
HUB_X = (-0.4, 0.0, 0.3, 0.7)
HUB_R = (0.50, 0.505, 0.52, 0.53)
SHROUD_R = (0.92, 0.915, 0.905, 0.90)


def naca4(code: str, n: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower surface points ``(n, 2)`` of a NACA 4-digit airfoil, LE to TE (unit chord)."""
    m, p, t = int(code[0]) / 100, int(code[1]) / 10, int(code[2:]) / 100
    x = 0.5 * (1.0 - np.cos(np.linspace(0.0, math.pi, n)))
    yt = 5 * t * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3 - 0.1015 * x**4)
    front = x < p
    yc = np.where(front, m / p**2 * (2 * p * x - x**2), m / (1 - p) ** 2 * (1 - 2 * p + 2 * p * x - x**2))
    slope = np.where(front, 2 * m / p**2 * (p - x), 2 * m / (1 - p) ** 2 * (p - x))
    theta = np.arctan(slope)
    upper = np.stack([x - yt * np.sin(theta), yc + yt * np.cos(theta)], axis=1)
    lower = np.stack([x + yt * np.sin(theta), yc - yt * np.cos(theta)], axis=1)
    return upper, lower


def blade_section(code: str, chord: float, z: float, x_le: float, stagger_deg: float,
                  scale: float = 1.0) -> cq.Wire:
    """A closed section in the plane ``Z = z``: spline TE(upper) -> LE -> TE(lower) and a TE segment.

    The airfoil's chord lies in the (x, y) plane, turned by the stagger
    angle about the leading edge; the camber bows towards +y.  ``scale``
    multiplies the chord, z and x_le.
    """
    upper, lower = naca4(code)
    chord, z, x_le = chord * scale, z * scale, x_le * scale
    pts = np.concatenate([upper[::-1], lower[1:]]) * chord
    c, s = math.cos(math.radians(stagger_deg)), math.sin(math.radians(stagger_deg))
    xy = np.stack([c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1]], axis=1)
    xy[:, 1] -= 0.5 * chord * s  # centre the blade about y = 0
    vecs = [cq.Vector(x_le + px, py, z) for px, py in xy]
    return cq.Wire.assembleEdges([cq.Edge.makeSpline(vecs), cq.Edge.makeLine(vecs[-1], vecs[0])])


def blade(sections=BLADE_SECTIONS, scale: float = 1.0) -> cq.Solid:
    """The lofted blade: skin, trailing-edge strip, root and tip caps (lengths times ``scale``)."""
    solid = cq.Solid.makeLoft([blade_section(*s, scale=scale) for s in sections], False)
    if not solid.isValid():
        raise RuntimeError("blade: the loft is not valid")
    return solid


def ring(x, r_flow, r_wall: float) -> cq.Solid:
    """A ring about the x axis between the flow-path spline ``r_flow(x)`` and the radius ``r_wall``.

    The profile is drawn in the XY plane (y > 0), so the seam of the
    revolved faces runs along +y, away from the blade (which stands along +z).
    """
    pts = [(float(a), float(b)) for a, b in zip(x, r_flow)]
    profile = (cq.Workplane("XY").moveTo(*pts[0]).spline(pts[1:], includeCurrent=True)
               .lineTo(pts[-1][0], r_wall).lineTo(pts[0][0], r_wall).close())
    return profile.revolve(360.0, (0, 0, 0), (1, 0, 0)).val()


def _checked_scale(scale) -> float:
    try:
        value = float(scale)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scale must be a positive number, got {scale!r}") from exc
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"scale must be a positive number, got {scale!r}")
    return value


def stator(scale: float = 1.0) -> cq.Solid:
    """Hub ring, blade and shroud ring fused into one solid; every length times ``scale``."""
    k = _checked_scale(scale)
    x = [k * a for a in HUB_X]
    hub = ring(x, [k * r for r in HUB_R], k * 0.3)
    shroud = ring(x, [k * r for r in SHROUD_R], k * 1.1)
    fused = hub.fuse(blade(scale=k)).fuse(shroud).clean()
    solids = fused.Solids()
    if len(solids) != 1 or not solids[0].isValid():
        raise RuntimeError("stator: the union is not one valid solid")
    return solids[0]


def main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("output", nargs="?", default=str(Path(__file__).with_name("stator.step")))
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every length (1000: millimetres)")
    args = ap.parse_args(argv[1:])
    out = Path(args.output)
    cq.exporters.export(cq.Workplane().add(stator(args.scale)), str(out))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
