"""`deform_mesh`: deform a mesh's nodes and refuse the result if any cell is inverted."""

from __future__ import annotations

import numpy as np

from ._deformer import VolumeDeformer
from ._quality import QualityReport, quality

__all__ = ["deform_mesh"]


def deform_mesh(deformer: VolumeDeformer, mesh, wall_displacements) -> tuple[np.ndarray, QualityReport]:
    """New node coordinates of ``mesh`` (anything with ``points`` and ``cells``) and their quality.

    The deformer must have been built on ``mesh.points``.  Raises ValueError,
    naming the number of inverted cells and the worst one, before returning
    anything when the deformation inverts a cell; so a caller that writes
    the returned points (``write_mesh(mesh.with_points(points), path)``) never
    writes an inverted mesh.
    """
    reference = np.asarray(mesh.points, dtype=np.float64)
    if reference.shape != tuple(deformer.nodes.shape):
        raise ValueError(
            f"mesh.points has shape {reference.shape} but the deformer was built on "
            f"{tuple(deformer.nodes.shape)}"
        )
    points = np.asarray(deformer(wall_displacements))
    report = quality(points, mesh.cells, reference=reference, on_error="raise")
    return points, report
