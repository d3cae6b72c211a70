"""Decimate an input far finer than the remesh needs, before the fields are built on it.

The fields of the remesh live on the input's vertices: a scan of millions of
triangles costs the hierarchy and every smoothing sweep in proportion,
though the output has a few hundred faces. Quadric edge collapse
(fast-simplification, the Fast Quadric Mesh Simplification algorithm) brings
such an input down to about :data:`FACES_PER_REMESH_FACE` triangles per
output face, edges of an eighth of the target edge, which keeps its shape
far below the stitch. The result must keep the input's topology (Euler
characteristic, boundary loops, one component, manifold and oriented);
when it does not, the input is remeshed as it is.
"""

from __future__ import annotations

import logging

import numpy as np

from knitfab import topology
from knitfab.mesh import TriMesh

log = logging.getLogger(__name__)

#: triangles kept per output face of edge h (input edges of about h / 8)
FACES_PER_REMESH_FACE = 150
#: decimate only an input with more than this many times the triangles it needs
DECIMATE_OVER = 4.0
#: the decimation's aggressiveness, tried in turn until one keeps the topology (lower: slower, gentler)
AGGRESSIVENESS = (7, 3)


def needed_faces(mesh: TriMesh, target_edge: float) -> int:
    """Triangles the remesh needs of ``mesh`` for output edges of ``target_edge`` mm."""
    return int(np.ceil(FACES_PER_REMESH_FACE * mesh.area() / target_edge**2)) + 1000


def decimate_for_remesh(mesh: TriMesh, target_edge: float) -> tuple[TriMesh, dict | None]:
    """``mesh`` decimated to what a remesh of edge ``target_edge`` needs, when it is far finer.

    Parameters
    ----------
    mesh : TriMesh
        One connected, manifold, oriented component, mm.
    target_edge : float
        Edge length of the remesh, mm.

    Returns
    -------
    mesh : TriMesh
        The decimated mesh, or ``mesh`` itself when it is fine enough
        already, the decimation is not available, or it would change the
        topology.
    info : dict or None
        None when nothing was tried; else ``faces_before``, ``faces_after``,
        ``max_deviation_mm`` (of the kept vertices from the input's, an
        upper bound of the vertex drift) and ``kept`` (False: the result
        changed the topology and was not used, with ``reason``).
    """
    need = needed_faces(mesh, target_edge)
    if mesh.n_faces <= DECIMATE_OVER * need:
        return mesh, None
    try:
        import fast_simplification
    except ImportError:  # an optional speed-up: the remesh works without it
        log.info("remesh: %d input triangles, %d would do; install fast-simplification to decimate first",
                 mesh.n_faces, need)
        return mesh, None
    from scipy.spatial import cKDTree

    info = {"faces_before": mesh.n_faces, "kept": False}
    for aggressiveness in AGGRESSIVENESS:
        vertices, faces = fast_simplification.simplify(np.array(mesh.vertices, dtype=np.float64, order="C"),
                                                       np.array(mesh.faces, dtype=np.int32, order="C"),
                                                       target_reduction=1.0 - need / mesh.n_faces,
                                                       agg=aggressiveness)
        coarse = TriMesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int32))
        # a collapse can pinch two sheets into one vertex: give each its own copy again
        split_vertices, split_faces, pinched = topology.split_non_manifold_vertices(coarse)
        if len(pinched):
            coarse = TriMesh(split_vertices, split_faces)
        problem = _topology_problem(mesh, coarse)
        info.update(faces_after=coarse.n_faces, aggressiveness=aggressiveness, pinches_split=int(len(pinched)))
        if problem is None:
            break
        info["reason"] = problem
    else:
        return mesh, info
    info.pop("reason", None)
    deviation, _ = cKDTree(mesh.vertices).query(coarse.vertices)
    info.update(kept=True, max_deviation_mm=float(deviation.max()))
    return coarse, info


def _topology_problem(mesh: TriMesh, coarse: TriMesh) -> str | None:
    """Why ``coarse`` cannot stand in for ``mesh`` (by its faces' indices), or None."""
    from knitfab.validate import _repeated_vertex

    if coarse.n_faces == 0 or not np.isfinite(coarse.vertices).all():
        return "the decimation returned no usable faces"
    if _repeated_vertex(coarse.faces).any():
        return "the decimation returned degenerate faces"
    topo = topology.edge_topology(coarse)
    if len(topology.non_manifold_edges(coarse, topo)) or len(topology.non_manifold_vertices(coarse, topo)):
        return "the decimation made the surface non-manifold"
    if len(topology.orientation_conflicts(coarse, topo)):
        return "the decimation flipped faces"
    before, after = topology.summarize(mesh), topology.summarize(coarse)
    if (before.n_components, before.n_boundary_loops, before.genus) != \
            (after.n_components, after.n_boundary_loops, after.genus):
        return (f"the decimation changed the topology ({before.n_components} -> {after.n_components} components, "
                f"{before.n_boundary_loops} -> {after.n_boundary_loops} boundary loops, genus {before.genus:g} -> "
                f"{after.genus:g})")
    return None
