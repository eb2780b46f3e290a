"""RAE 2822 end to end: NURBS fit -> morph of the control points -> wall nodes -> volume mesh.

The real SU2 RANS mesh (tests/data/mesh_RAE2822_turb.su2) and the airfoil
coordinates (tests/data/rae2822.dat).  The airfoil is fitted by two cubic
NURBS curves (10 control points per side), the AIRFOIL marker nodes are
projected onto them once, the curves' control points are morphed (camber
and thickness changes of +-5% of chord, vanishing at the leading and
trailing edges), the marker nodes follow through ``ProjectedCurveGrid.update``
and `VolumeDeformer` moves the volume mesh.

Note: the mesh's wall nodes lie up to 1.7e-3 of the chord off the fit of
rae2822.dat (the mesh's airfoil is not exactly that file's shape), so the
wall displacement includes that snap onto the NURBS.
"""

from __future__ import annotations

from pathlib import Path

import grid_cases
import numpy as np
import pytest

from jaxmorph.io import read_mesh, read_surface_grid, write_mesh
from jaxmorph.nurbs import NurbsCurve
from jaxmorph.volume import VolumeDeformer, deform_mesh

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def case():
    upper, lower, grid = grid_cases.rae2822_airfoil()  # the mesh's nodes are 1.7e-3 chord off the fit
    marker = read_surface_grid(DATA / "mesh_RAE2822_turb.su2", marker="AIRFOIL")
    mesh = read_mesh(DATA / "mesh_RAE2822_turb.su2")
    wall, far = mesh.marker_nodes("AIRFOIL"), mesh.marker_nodes("FARFIELD")
    assert np.array_equal(wall, marker.node_ids)
    return upper, lower, grid, mesh, wall, far


def _morphed(curve: NurbsCurve, side: float, thick: float, camber: float) -> NurbsCurve:
    """Control points moved in y: camber +-0.05 sin(pi x), thickness +-0.025 sin(pi x) per side."""
    p = np.asarray(curve.control_points)
    bump = np.sin(np.pi * np.clip(p[:, 0], 0.0, 1.0))
    dy = camber * 0.05 * bump + side * thick * 0.025 * bump
    return NurbsCurve(np.column_stack([p[:, 0], p[:, 1] + dy]), curve.knots, curve.degree, curve.weights)


@pytest.mark.parametrize("thick,camber", [(1, 1), (-1, -1)])
def test_morphed_airfoil_moves_the_volume_mesh(case, tmp_path, thick, camber, capsys):
    upper, lower, grid, mesh, wall, far = case
    new_wall = np.asarray(grid.update([_morphed(upper, 1.0, thick, camber),
                                       _morphed(lower, -1.0, thick, camber)]))
    d = new_wall - mesh.points[wall]
    assert np.abs(d).max() >= 0.02  # a real change of shape
    deformer = VolumeDeformer(mesh.points, wall, far, reference_displacements=d[None])
    points, report = deform_mesh(deformer, mesh, d)
    wall_error = float(np.abs(points[wall] - new_wall).max())
    assert wall_error <= 1e-12
    assert np.array_equal(points[far], mesh.points[far])
    assert report.n_inverted == 0 and report.min_ratio > 0
    with capsys.disabled():
        print(f"\nRAE 2822 NURBS morph thickness {thick:+d} camber {camber:+d}: largest wall move "
              f"{np.abs(d).max():.3f} c, wall error {wall_error:.1e}, {report.summary()}")
    again = read_mesh(write_mesh(mesh.with_points(points), tmp_path / "morphed.su2"))
    assert again.element_counts() == mesh.element_counts()
    assert again.marker_counts() == mesh.marker_counts()
    assert np.array_equal(again.points, points)
