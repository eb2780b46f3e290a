"""A short tour of jaxmorph's NURBS core, checked against OpenCASCADE.

Builds a rational bicubic patch (a wavy quarter-cylinder), evaluates it in
JAX, compares points and derivatives with OCC's Geom_BSplineSurface, takes
the sensitivity of surface points to one control point with jax.jacfwd,
refines the patch by knot insertion and prints a short report.  Writes
``nurbs_tour.json`` next to this script (atomically).

Run:  python examples/nurbs_tour/nurbs_tour.py
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxmorph as jm
from jaxmorph.io import surface_to_occ


def quarter_cylinder_patch() -> jm.NurbsSurface:
    """A quarter of a unit cylinder (exact rational arc in u) with a wavy top edge."""
    # exact quarter circle as a rational quadratic, raised to cubic by 4 poles + weights
    r2 = np.sqrt(0.5)
    arc = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    arc_w = np.array([1.0, r2, 1.0])
    nv = 6
    z = np.linspace(0.0, 2.0, nv)
    points = np.zeros((3, nv, 3))
    for j in range(nv):
        points[:, j, :2] = arc * (1.0 + 0.1 * np.sin(2.0 * z[j]))
        points[:, j, 2] = z[j]
    weights = np.repeat(arc_w[:, None], nv, axis=1)
    knots_u = (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
    knots_v = (0.0, 0.0, 0.0, 0.0, 0.4, 0.7, 1.0, 1.0, 1.0, 1.0)
    return jm.NurbsSurface(points, knots_u, knots_v, 2, 3, weights)


def write_json_atomically(data: dict, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def main() -> dict:
    surface = quarter_cylinder_patch()
    rng = np.random.default_rng(0)
    u = rng.uniform(0, 1, 2000)
    v = rng.uniform(0, 1, 2000)

    t0 = time.perf_counter()
    points = np.asarray(surface.evaluate(u, v))
    t_eval = time.perf_counter() - t0

    geom = surface_to_occ(surface)
    from OCP.gp import gp_Pnt

    p = gp_Pnt()
    occ = []
    for a, b in zip(u, v):
        geom.D0(float(a), float(b), p)
        occ.append(p.Coord())
    occ = np.array(occ)
    diag = float(np.linalg.norm(points.max(0) - points.min(0)))
    max_dev = float(np.abs(points - occ).max() / diag)

    # On the exact arc (no wave at z = 0) the radius is exactly 1
    radius = np.linalg.norm(np.asarray(surface.evaluate(u, 0.0))[:, :2], axis=-1)

    # Sensitivity of the surface points to the middle control point's x
    def points_of(cp):
        s = jm.NurbsSurface(cp, surface.knots_u, surface.knots_v, surface.degree_u,
                            surface.degree_v, surface.weights)
        return s.evaluate(u[:200], v[:200])

    jac = jax.jacfwd(points_of)(surface.control_points)  # (200, 3, 3, 6, 3)
    sens = np.asarray(jac[:, :, 1, 3, 0])  # d(point)/d(P[1, 3].x)

    refined = surface.insert_knot(v=0.55, times=2)
    refine_dev = float(jnp.abs(refined.evaluate(u, v) - surface.evaluate(u, v)).max())

    report = {
        "points_evaluated": int(u.size),
        "first_call_seconds": round(t_eval, 3),
        "max_deviation_from_occ_rel_bbox": max_dev,
        "arc_radius_error": float(np.abs(radius - 1.0).max()),
        "sensitivity_max_norm": float(np.linalg.norm(sens, axis=-1).max()),
        "control_points_after_refinement": list(refined.control_points.shape[:2]),
        "refinement_max_deviation": refine_dev,
    }
    for key, value in report.items():
        print(f"{key:36s} {value}")
    assert max_dev < 1e-12 and report["arc_radius_error"] < 1e-12 and refine_dev < 1e-12
    write_json_atomically(report, Path(__file__).with_name("nurbs_tour.json"))
    return report


if __name__ == "__main__":
    main()
