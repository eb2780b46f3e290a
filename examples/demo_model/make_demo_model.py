"""Build the model bundled with ``jaxmorph demo``: a small tapered wing, written as STEP.

A solid lofted with cadquery through three NACA 4-digit sections (the
formula's open trailing edge closed by a narrow ruled strip), with a planar
root face and tip cap.  Lengths are model units (the chord is 1; the STEP
file declares millimetres, cadquery's default).  The result is committed as
``jaxmorph/cli/data/demo_wing.step``; run this script to regenerate it:

    python examples/demo_model/make_demo_model.py [OUTPUT]
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from pathlib import Path

import cadquery as cq
import numpy as np

SECTIONS = (  # (NACA code, chord, span station y, leading-edge x, leading-edge z)
    ("2412", 1.0, 0.0, 0.0, 0.0),
    ("2412", 0.75, 1.2, 0.2, 0.03),
    ("0012", 0.45, 2.4, 0.45, 0.08),
)


def naca4(code: str, n: int = 21) -> np.ndarray:
    """Closed-loop points TE(upper) -> LE -> TE(lower) of a NACA 4-digit airfoil, unit chord."""
    m, p, t = int(code[0]) / 100, int(code[1]) / 10, int(code[2:]) / 100
    x = 0.5 * (1.0 - np.cos(np.linspace(0.0, math.pi, n)))
    yt = 5 * t * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3 - 0.1015 * x**4)
    if m == 0:
        yc = dy = np.zeros_like(x)
    else:
        front = x < p
        yc = np.where(front, m / p**2 * (2 * p * x - x**2),
                      m / (1 - p) ** 2 * (1 - 2 * p + 2 * p * x - x**2))
        dy = np.where(front, 2 * m / p**2 * (p - x), 2 * m / (1 - p) ** 2 * (p - x))
    th = np.arctan(dy)
    upper = np.stack([x - yt * np.sin(th), yc + yt * np.cos(th)], 1)
    lower = np.stack([x + yt * np.sin(th), yc - yt * np.cos(th)], 1)
    return np.concatenate([upper[::-1], lower[1:]])


def section_wire(code, chord, y, x_le, z_le) -> cq.Wire:
    pts = naca4(code) * chord
    vecs = [cq.Vector(x_le + px, y, z_le + pz) for px, pz in pts]
    return cq.Wire.assembleEdges([cq.Edge.makeSpline(vecs), cq.Edge.makeLine(vecs[-1], vecs[0])])


def demo_wing() -> cq.Solid:
    wires = [section_wire(*s) for s in SECTIONS]
    solid = cq.Solid.makeLoft(wires, ruled=False)
    if not solid.isValid():
        raise RuntimeError("the lofted demo wing is not a valid solid")
    return solid


def main(argv=None) -> Path:
    argv = sys.argv[1:] if argv is None else argv
    default = Path(__file__).resolve().parents[2] / "jaxmorph" / "cli" / "data" / "demo_wing.step"
    out = Path(argv[0]) if argv else default
    solid = demo_wing()
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".step.tmp")
    os.close(fd)
    try:
        cq.exporters.export(cq.Workplane().add(solid), tmp, exportType="STEP")
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    print(f"wrote {out} ({len(solid.Faces())} faces, volume {solid.Volume():.6f})")
    return out


if __name__ == "__main__":
    main()
