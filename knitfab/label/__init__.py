"""Course/wale labelling of a quad-dominant mesh (paper, Section 5).

``label(mesh)`` runs the three steps: half-edge labels by an exact parity
program (:mod:`knitfab.label.halfedge`), topological operations that settle
every disagreeing edge, and the post-processing (:mod:`knitfab.label.edges`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from knitfab.collector import fewer_collections
from knitfab.knitmesh import Label, LabelledMesh
from knitfab.label.edges import label_edges
from knitfab.label.halfedge import HalfedgeLabelling, HalfedgeOptions, label_halfedges
from knitfab.mesh import PolyMesh
from knitfab.topology import edge_topology, face_components

__all__ = ["HalfedgeOptions", "HalfedgeLabelling", "LabelResult", "label", "label_halfedges", "label_edges"]


@dataclass(frozen=True, eq=False)
class LabelResult:
    """Result of :func:`label`.

    Attributes
    ----------
    mesh : LabelledMesh
        Triangles and quads, every interior edge wale or course from both sides.
    halfedges : HalfedgeLabelling
        The half-edge labelling before the topological operations.
    stats : dict
        ``halfedge`` (solver figures), ``edges`` (operation counts), ``seconds``.
    """

    mesh: LabelledMesh
    halfedges: HalfedgeLabelling
    stats: dict = field(default_factory=dict)


def label(mesh: PolyMesh, options: HalfedgeOptions | None = None, *, direction_repair: bool = True,
          progress=None) -> LabelResult:
    """Label every edge of a triangle/quad mesh wale or course.

    Parameters
    ----------
    mesh : PolyMesh
        The remesh stage's output: triangles and quads, an oriented manifold.
    options : HalfedgeOptions, optional
    direction_repair : bool
        After settling the disagreements, move triangle corners so that fewer
        vertices force a wale-direction mismatch (:mod:`knitfab.label.direction`).
    progress : callable, optional
        ``progress(fraction, message)`` as the labelling goes on (the
        direction repair can take minutes on large or intricate models).

    Returns
    -------
    LabelResult

    Notes
    -----
    Paper, Section 5. Course and wale are symmetric in the program; on each
    closed component the labels are swapped if that makes course edges run
    across the component's longest axis (rows around a limb, wales along it).
    On components with a boundary the boundary term fixes the choice.
    """
    t0 = time.perf_counter()
    if progress is not None:
        progress(0.0, "labelling half-edges")
    halfedges = label_halfedges(mesh, options)
    labels = _orient_closed_components(halfedges.mesh, halfedges.halfedge_label.copy())
    t1 = time.perf_counter()
    faces = halfedges.mesh.faces()
    off = halfedges.mesh.face_offsets.tolist()
    flat = labels.tolist()
    per_face = [flat[off[f]:off[f + 1]] for f in range(halfedges.mesh.n_faces)]
    with fewer_collections():
        labelled, edge_stats = label_edges(halfedges.mesh.vertices, faces, per_face,
                                           direction_repair=direction_repair,
                                           progress=None if progress is None else
                                           (lambda f, message: progress(0.1 + 0.9 * f, message)))
    edge_stats["seconds"] = round(time.perf_counter() - t1, 3)
    stats = {"halfedge": halfedges.stats, "edges": edge_stats, "seconds": round(time.perf_counter() - t0, 3)}
    return LabelResult(labelled, halfedges, stats)


def _orient_closed_components(mesh: PolyMesh, labels: np.ndarray) -> np.ndarray:
    """Swap course and wale on closed components whose course edges run along the long axis."""
    topo = edge_topology(mesh)
    n, component = face_components(mesh, topo)
    corner_component = component[mesh.corner_face()]
    boundary_edge = topo.edge_count == 1
    has_boundary = np.zeros(n, dtype=bool)
    has_boundary[np.unique(corner_component[boundary_edge[topo.halfedge_edge]])] = True
    he = mesh.halfedges()
    direction = mesh.vertices[he[:, 1]] - mesh.vertices[he[:, 0]]
    length = np.linalg.norm(direction, axis=1)
    direction = direction / np.where(length > 0, length, 1.0)[:, None]
    for c in range(n):
        if has_boundary[c]:
            continue
        corners = np.flatnonzero(corner_component == c)
        points = mesh.vertices[np.unique(mesh.face_vertices[corners])]
        centred = points - points.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        axis = vt[0]
        along = (direction[corners] @ axis) ** 2
        course = labels[corners] == int(Label.COURSE)
        # course edges should be across the axis: smaller mean alignment than the wale edges
        if course.any() and (~course).any() and along[course].mean() > along[~course].mean():
            labels[corners] ^= 1
    return labels
