r"""Build the double-elbow duct: one untrimmed bicubic B-spline surface, a circle swept along a path.

The path (the duct's centreline) is, from the inlet:

* a straight inlet leg along +x, of length ``LEG``;
* elbow 1: a quarter circle of centreline radius ``BEND`` turning the duct
  from +x to +y (in the plane z = 0);
* a straight middle leg along +y;
* elbow 2: a quarter circle turning from +y to +z, out of the first elbow's
  plane;
* a straight outlet leg along +z.

The cross-section is a circle of radius ``RADIUS`` (diameter 1: lengths are
in inlet diameters), carried along the path by the rotation-minimising frame
(for straight legs and planar arcs: constant, resp. a rotation about the
arc's axis).

The surface is made directly as a tensor-product control net with
`jaxmorph.nurbs` (no CAD sweep):

* around (v), clockwise seen along the path (so that ``S_u x S_v`` points
  out of the duct): the circle as a uniform periodic cubic B-spline of
  ``N_AROUND`` distinct control points, scaled so that its mean radius is
  ``RADIUS``, then clamped at the seam (`NurbsCurve.clamped`): ``N_AROUND + 3``
  control points, the first equal to the last (a closed surface with a seam);
* along (u): every v-control point swept along the path gives a space
  curve; all of them are least-squares fitted with the same clamped cubic
  knots, uniform in arc length, on ``n_along`` control points (SciPy's
  B-spline design matrix), the first two and last two rows set exactly
  (the inlet and outlet sections and the wall's tangent there).

With the defaults that is 76 x 28 = 2,128 control points, the count of the
paper's duct.  The surface is non-rational, degree 3 x 3, untrimmed (its
face is bounded by the inlet circle, the seam, the outlet circle and the
seam again).  It becomes a `jaxmorph.BRep` through OpenCASCADE
(``jaxmorph.io.surface_to_occ`` and one ``BRepBuilderAPI_MakeFace``), and is
written with `jaxmorph.write_step`.

    python examples/double_elbow_duct/make_duct.py [OUTPUT] [--along N]

writes ``double_elbow_duct.step`` next to this script (or to OUTPUT) and
prints the counts, the roundness of the section and the fit error.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.interpolate import BSpline

import jaxmorph as jm
from jaxmorph.nurbs import NurbsCurve, NurbsSurface

RADIUS = 0.5  # section radius (inlet diameter 1)
BEND = 1.5  # centreline radius of both elbows
LEG = 2.0  # length of each straight leg
N_AROUND = 25  # distinct control points of the periodic section circle
N_ALONG = 76  # control points along the path
DEGREE = 3

# (kind, length or angle, turning axis in the local frame (t, n1, n2)) of the path's pieces
_PIECES = (("line", LEG), ("arc", math.pi / 2, (0.0, 0.0, 1.0)), ("line", LEG),
           ("arc", math.pi / 2, (0.0, -1.0, 0.0)), ("line", LEG))


class Duct(NamedTuple):
    """The built surface and what it was built from."""

    surface: NurbsSurface  # (n_along, N_AROUND + 3) control points, u along the path, v around
    length: float  # centreline length
    roundness: float  # max |radius - RADIUS| / RADIUS of the section curve
    fit_error: float  # max distance of the surface to the exact sweep at the fit samples / RADIUS


def _rotation(axis, angle: float) -> np.ndarray:
    """Rotation matrix about a unit ``axis`` by ``angle`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx


def path_length() -> float:
    """Length of the centreline."""
    return sum(p[1] if p[0] == "line" else BEND * p[1] for p in _PIECES)


def centreline(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(n, 3)`` and frames ``(n, 3, 3)`` (columns: tangent, n1, n2) at arc lengths ``s``."""
    s = np.asarray(s, dtype=np.float64)
    points = np.zeros(s.shape + (3,))
    frames = np.zeros(s.shape + (3, 3))
    start, frame, s0 = np.zeros(3), np.eye(3), 0.0
    for k, piece in enumerate(_PIECES):
        length = piece[1] if piece[0] == "line" else BEND * piece[1]
        last = k == len(_PIECES) - 1
        sel = (s >= s0) & ((s <= s0 + length) if last else (s < s0 + length))
        d = s[sel] - s0
        if piece[0] == "line":
            points[sel] = start + d[:, None] * frame[:, 0]
            frames[sel] = frame
            end, end_frame = start + length * frame[:, 0], frame
        else:
            axis_world = frame @ np.asarray(piece[2])  # turning axis: t x (direction of the turn)
            towards = np.cross(axis_world, frame[:, 0])  # from the centreline to the arc's centre
            centre = start + BEND * towards
            for i, di in zip(np.flatnonzero(sel), d):
                rot = _rotation(axis_world, di / BEND)
                points[i] = centre + rot @ (start - centre)
                frames[i] = rot @ frame
            rot = _rotation(axis_world, piece[1])
            end, end_frame = centre + rot @ (start - centre), rot @ frame
        start, frame, s0 = end, end_frame, s0 + length
    return points, frames


def section_circle() -> tuple[NurbsCurve, float]:
    """The clamped cubic section (2-D, in the frame's (n1, n2) plane) and its roundness error."""
    m, p = N_AROUND, DEGREE
    # clockwise in (n1, n2): with u along the path, S_u x S_v points out of the duct
    angles = -2.0 * math.pi * (np.arange(m) + 0.5 * (p - 1)) / m
    unit = np.column_stack([np.cos(angles), np.sin(angles)])
    wrapped = np.vstack([unit, unit[:p]])  # periodic: the first p points repeated
    knots = np.arange(m + 2 * p + 1, dtype=np.float64)
    periodic = NurbsCurve(wrapped, knots, p)
    t = np.linspace(*periodic.domain, 4001)
    radius = np.linalg.norm(np.asarray(periodic.evaluate(t)), axis=1)
    scale = RADIUS / (0.5 * (radius.max() + radius.min()))  # best max-norm radius
    clamped = NurbsCurve(wrapped * scale, knots, p).clamped()
    points = np.array(clamped.control_points)
    points[-1] = points[0]  # exactly closed
    lo, hi = clamped.domain
    normalised = (np.asarray(clamped.knots) - lo) / (hi - lo)
    curve = NurbsCurve(points, normalised, p)
    r = np.linalg.norm(np.asarray(curve.evaluate(np.linspace(0.0, 1.0, 4001))), axis=1)
    return curve, float(np.max(np.abs(r - RADIUS)) / RADIUS)


def _clamped_uniform(n: int, p: int) -> np.ndarray:
    inner = np.linspace(0.0, 1.0, n - p + 1)
    return np.concatenate([np.zeros(p), inner, np.ones(p)])


def build_duct(n_along: int = N_ALONG, samples: int = 3000) -> Duct:
    """The duct's control net (u: along the path, ``n_along`` points; v: around)."""
    if n_along < 2 * DEGREE + 2:
        raise ValueError(f"n_along must be at least {2 * DEGREE + 2}, got {n_along}")
    section, roundness = section_circle()
    ring = np.asarray(section.control_points)  # (nv, 2)
    length = path_length()
    s = np.linspace(0.0, length, samples)
    points, frames = centreline(s)
    # every section control point swept along the path: (samples, nv, 3)
    swept = points[:, None, :] + np.einsum("sij,vj->svi", frames[:, :, 1:], ring)
    knots_u = _clamped_uniform(n_along, DEGREE)
    # the two first and last rows exact (the straight legs' ends: section and tangent plane),
    # the others by least squares
    h = knots_u[DEGREE + 1] / DEGREE  # P1 = P0 + (u_{p+1} - u_p) / p * dX/du at u = 0
    ends = np.zeros((4,) + swept.shape[1:])
    ends[0], ends[3] = swept[0], swept[-1]
    ends[1] = swept[0] + h * length * frames[0, :, 0]
    ends[2] = swept[-1] - h * length * frames[-1, :, 0]
    basis = BSpline.design_matrix(s / length, knots_u, DEGREE).toarray()
    fixed = [0, 1, n_along - 2, n_along - 1]
    free = np.setdiff1d(np.arange(n_along), fixed)
    rhs = swept.reshape(samples, -1) - basis[:, fixed] @ ends.reshape(4, -1)
    inner = np.linalg.lstsq(basis[:, free], rhs, rcond=None)[0]
    net = np.zeros((n_along,) + swept.shape[1:])
    net[fixed] = ends
    net[free] = inner.reshape((free.size,) + swept.shape[1:])
    net[:, -1] = net[:, 0]  # the seam: first and last columns equal
    surface = NurbsSurface(net, knots_u, section.knots, DEGREE, DEGREE)
    # distance to the exact swept circles at the samples (v on a fine grid)
    v = np.linspace(0.0, 1.0, 97)
    circle = np.asarray(section.evaluate(v))
    exact = points[::10, None, :] + RADIUS * np.einsum(
        "sij,vj->svi", frames[::10, :, 1:], circle / np.linalg.norm(circle, axis=1, keepdims=True))
    uu, vv = np.meshgrid(s[::10] / length, v, indexing="ij")
    got = np.asarray(surface.evaluate(uu, vv))
    error = float(np.max(np.linalg.norm(got - exact, axis=-1)) / RADIUS)
    return Duct(surface, length, roundness, error)


def duct_brep(surface: NurbsSurface, name: str = "double_elbow_duct") -> jm.BRep:
    """The surface as a one-face `BRep` in a shell (OpenCASCADE makes its seam and boundary edges)."""
    from OCP.BRep import BRep_Builder
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.TopoDS import TopoDS_Shell

    from jaxmorph.io import brep_from_occ, surface_to_occ

    maker = BRepBuilderAPI_MakeFace(surface_to_occ(surface), 1e-9)
    if not maker.IsDone():
        raise RuntimeError(f"{name}: OpenCASCADE could not make a face of the surface")
    shell, builder = TopoDS_Shell(), BRep_Builder()
    builder.MakeShell(shell)
    builder.Add(shell, maker.Face())  # a shell, as a STEP file gives it back
    return brep_from_occ(shell, unit="mm", name=name)


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("output", nargs="?", default=str(Path(__file__).with_name("double_elbow_duct.step")))
    ap.add_argument("--along", type=int, default=N_ALONG, help="control points along the path")
    args = ap.parse_args(argv)
    duct = build_duct(args.along)
    brep = duct_brep(duct.surface)
    path = jm.write_step(brep, args.output)
    back = jm.read_step(path)
    print(f"{path}: {brep.counts} -> re-read {back.counts}; "
          f"{brep.n_control_points()} control points, centreline {duct.length:.4f}, "
          f"section roundness {duct.roundness:.1e}, sweep fit error {duct.fit_error:.1e} (of the radius)")
    return path


if __name__ == "__main__":
    main()
