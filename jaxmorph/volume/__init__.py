"""Volume-grid deformation: RBF from wall displacements (reduced, exact at the wall), cell quality.

:class:`VolumeDeformer` is built once from the grid nodes and the wall (and
optionally far-field) node indices; calling it with wall displacements gives
all node coordinates, as an affine, differentiable JAX function
(``jax.vjp`` through it is the mesh adjoint).  :func:`quality` reports signed
cell areas / volumes and ratios against the undeformed grid and names inverted
cells.  Meshes are plain ``points`` + ``cells`` by type (e.g.
:class:`jaxmorph.io.Mesh`, read with :func:`jaxmorph.io.read_mesh`); this
package does not import meshio.
"""

from ._deformer import VolumeDeformer as VolumeDeformer
from ._pipeline import deform_mesh as deform_mesh
from ._quality import CELL_TYPES as CELL_TYPES
from ._quality import QualityReport as QualityReport
from ._quality import cell_measures as cell_measures
from ._quality import corner_jacobians as corner_jacobians
from ._quality import quality as quality

__all__ = [
    "CELL_TYPES",
    "QualityReport",
    "VolumeDeformer",
    "cell_measures",
    "corner_jacobians",
    "deform_mesh",
    "quality",
]
