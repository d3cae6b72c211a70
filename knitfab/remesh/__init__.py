"""Field-aligned isotropic quad-dominant remeshing (paper, Section 4).

Three calls, as in Instant Meshes / Robust Instant Meshes (Jakob et al. 2015,
Gao et al. 2017): an orientation field (2-RoSy), a position field (4-PoSy),
then extraction of a mesh of triangles and quads whose edges have the target
length. :func:`remesh` chains them.
"""

from knitfab.remesh.options import RemeshOptions, RemeshResult  # noqa: F401
from knitfab.remesh.driver import remesh  # noqa: F401
