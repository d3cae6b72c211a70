"""Combinatorial topology of polygon meshes: edges, boundaries, components,
manifoldness, orientation, genus.

All functions take a :class:`~knitfab.mesh.PolyMesh` (a :class:`TriMesh` is
converted) and are vectorised over the mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from knitfab.graph import bfs_forest, connected_components, csr
from knitfab.mesh import as_poly


@dataclass(frozen=True, eq=False)
class EdgeTopology:
    """Undirected edges of a polygon mesh and how half-edges map onto them.

    Attributes
    ----------
    edges : (e, 2) int32
        Unique undirected edges, smaller vertex first.
    halfedge_edge : (c,) int32
        The edge of each half-edge (corner k goes from its vertex to the next corner's).
    halfedge_forward : (c,) bool
        True where the half-edge runs from ``edges[:, 0]`` to ``edges[:, 1]``.
    edge_count : (e,) int32
        Number of half-edges on each edge (1 boundary, 2 interior, more non-manifold).
    """

    edges: np.ndarray
    halfedge_edge: np.ndarray
    halfedge_forward: np.ndarray
    edge_count: np.ndarray


def edge_topology(mesh) -> EdgeTopology:
    mesh = as_poly(mesh)
    he = mesh.halfedges()
    forward = he[:, 0] < he[:, 1]
    lo = np.where(forward, he[:, 0], he[:, 1]).astype(np.int64)
    hi = np.where(forward, he[:, 1], he[:, 0]).astype(np.int64)
    key = lo * max(mesh.n_vertices, 1) + hi
    uniq, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    n = max(mesh.n_vertices, 1)
    edges = np.stack([uniq // n, uniq % n], axis=1).astype(np.int32)
    return EdgeTopology(edges, inverse.astype(np.int32), forward, counts.astype(np.int32))


def interior_halfedge_pairs(topo: EdgeTopology) -> tuple[np.ndarray, np.ndarray]:
    """The two half-edges of every edge that has exactly two.

    Returns
    -------
    a, b : (k,) int64
        Half-edge (corner) indices; ``a[i]`` and ``b[i]`` lie on the same edge.
    """
    order = np.argsort(topo.halfedge_edge, kind="stable")
    he_sorted = topo.halfedge_edge[order]
    starts = np.flatnonzero(np.r_[True, he_sorted[1:] != he_sorted[:-1]])
    counts = np.diff(np.r_[starts, len(order)])
    pair = starts[counts == 2]
    return order[pair], order[pair + 1]


def halfedge_twins(topo: EdgeTopology) -> np.ndarray:
    """(c,) int64: the other half-edge of every half-edge's edge; -1 on boundary (and non-manifold) edges."""
    a, b = interior_halfedge_pairs(topo)
    twin = np.full(len(topo.halfedge_edge), -1, dtype=np.int64)
    twin[a] = b
    twin[b] = a
    return twin


def non_manifold_edges(mesh, topo: EdgeTopology | None = None) -> np.ndarray:
    """Indices into ``topo.edges`` of edges shared by more than two faces."""
    topo = topo or edge_topology(mesh)
    return np.flatnonzero(topo.edge_count > 2)


def non_manifold_vertices(mesh, topo: EdgeTopology | None = None) -> np.ndarray:
    """(k,) int32: vertices whose incident faces do not form one fan.

    Corners at a vertex are joined when their faces share an edge at that
    vertex; a manifold vertex has all its corners in one group. Vertices on a
    non-manifold edge are not repeated here.
    """
    return _fans(as_poly(mesh), topo or edge_topology(mesh))[1]


def _fans(mesh, topo: EdgeTopology) -> tuple[np.ndarray, np.ndarray]:
    """The fan label of every corner (:func:`_corner_fans`) and the non-manifold vertices."""
    if len(mesh.face_vertices) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int32)
    labels = _corner_fans(mesh, topo)
    n_labels = int(labels.max()) + 1
    # one key per (vertex, fan) pair; a 1-D unique is much faster than unique(axis=0)
    fan_keys = np.unique(mesh.face_vertices.astype(np.int64) * n_labels + labels)
    fan_count = np.bincount(fan_keys // n_labels, minlength=mesh.n_vertices)
    bad = np.flatnonzero(fan_count > 1)
    on_bad_edge = np.zeros(mesh.n_vertices, dtype=bool)
    on_bad_edge[topo.edges[topo.edge_count > 2].ravel()] = True
    return labels, bad[~on_bad_edge[bad]].astype(np.int32)


def split_non_manifold_vertices(mesh, topo: EdgeTopology | None = None):
    """Give each fan of a non-manifold vertex its own copy of the vertex.

    A vertex where parts of the surface touch only at a point (its corners
    form several fans) becomes one vertex per fan, at the same position: the
    local, unambiguous repair. Vertices on a non-manifold edge are left as
    they are (:func:`non_manifold_vertices`).

    Parameters
    ----------
    mesh : TriMesh
    topo : EdgeTopology, optional

    Returns
    -------
    vertices : (n + k, 3) float
        The vertices, then the k copies.
    faces : (m, 3) int
        The faces, their corners in the fans after the first at each split
        vertex moved to its copies.
    split : (s,) int32
        The vertices that were split.
    """
    poly = as_poly(mesh)
    labels, bad = _fans(poly, topo or edge_topology(mesh))
    faces = np.array(mesh.faces, copy=True)
    if len(bad) == 0:
        return np.asarray(mesh.vertices), faces, bad
    n_labels = int(labels.max()) + 1
    vertex = poly.face_vertices.astype(np.int64)
    corners = np.flatnonzero(np.isin(vertex, bad))
    # the fans at each bad vertex in order of their first corner; the first keeps the vertex
    keys = vertex[corners] * n_labels + labels[corners]
    unique_keys, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    fan_vertex = unique_keys // n_labels
    order = np.lexsort((first, fan_vertex))
    is_first = np.r_[True, fan_vertex[order][1:] != fan_vertex[order][:-1]]
    new_index = np.full(len(unique_keys), -1, dtype=np.int64)
    copies = order[~is_first]
    new_index[copies] = mesh.n_vertices + np.arange(len(copies))
    moved = new_index[inverse] >= 0
    flat = faces.reshape(-1)
    flat[corners[moved]] = new_index[inverse][moved]
    vertices = np.concatenate([np.asarray(mesh.vertices), np.asarray(mesh.vertices)[fan_vertex[copies]]])
    return vertices, flat.reshape(faces.shape), bad


def _corner_fans(mesh, topo: EdgeTopology) -> np.ndarray:
    """(c,) int: a label per corner; corners at a vertex share one when their faces share an edge there."""
    c = len(mesh.face_vertices)
    nxt = mesh.corner_next()
    # half-edge k goes from corner k to corner nxt[k]; for an interior edge with
    # half-edges a, b (opposite faces) the corners at each end are joined.
    a, b = interior_halfedge_pairs(topo)
    va = mesh.face_vertices[a]
    vb = mesh.face_vertices[b]
    # corner of b at the vertex where a starts
    b_at_va = np.where(vb == va, b, nxt[b])
    b_at_vna = np.where(vb == va, nxt[b], b)
    rows = np.r_[a, nxt[a]]
    cols = np.r_[b_at_va, b_at_vna]
    _, labels = connected_components(c, rows, cols)
    return labels


def face_components(mesh, topo: EdgeTopology | None = None) -> tuple[int, np.ndarray]:
    """Connected components of faces joined through shared vertices.

    Returns
    -------
    n : int
        Number of components.
    face_label : (m,) int32
        Component of each face.
    """
    mesh = as_poly(mesh)
    if mesh.n_faces == 0:
        return 0, np.zeros(0, dtype=np.int32)
    cf = mesh.corner_face()
    m, n = mesh.n_faces, mesh.n_vertices
    _, labels = connected_components(m + n, cf, mesh.face_vertices.astype(np.int64) + m)
    face_labels = labels[:m]
    uniq, face_label = np.unique(face_labels, return_inverse=True)
    return len(uniq), face_label.astype(np.int32)


def boundary_loops(mesh, topo: EdgeTopology | None = None) -> list[np.ndarray]:
    """Boundary loops as ordered vertex arrays, following the faces' orientation.

    Assumes a manifold mesh (each boundary vertex on exactly two boundary edges);
    otherwise loops are traced as far as they go.
    """
    mesh = as_poly(mesh)
    topo = topo or edge_topology(mesh)
    he = mesh.halfedges()
    bmask = topo.edge_count[topo.halfedge_edge] == 1
    bhe = he[bmask]
    if len(bhe) == 0:
        return []
    nxt_of = {int(a): int(b) for a, b in bhe}
    loops = []
    seen: set[int] = set()
    for start in nxt_of:
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        v = nxt_of[start]
        while v != start and v not in seen and v in nxt_of:
            loop.append(v)
            seen.add(v)
            v = nxt_of[v]
        loops.append(np.asarray(loop, dtype=np.int32))
    return loops


def count_boundary_loops(mesh, topo: EdgeTopology | None = None) -> int:
    """Number of boundary loops (components of the boundary-edge graph)."""
    mesh = as_poly(mesh)
    topo = topo or edge_topology(mesh)
    be = topo.edges[topo.edge_count == 1]
    if len(be) == 0:
        return 0
    verts, inv = np.unique(be.ravel(), return_inverse=True)
    inv = inv.reshape(-1, 2)
    n, _ = connected_components(len(verts), inv[:, 0], inv[:, 1])
    return int(n)


def orientation_conflicts(mesh, topo: EdgeTopology | None = None) -> np.ndarray:
    """Indices of manifold edges whose two half-edges run the same way."""
    topo = topo or edge_topology(mesh)
    fwd = np.bincount(topo.halfedge_edge, weights=topo.halfedge_forward, minlength=len(topo.edges))
    return np.flatnonzero((topo.edge_count == 2) & (fwd != 1))


def orient_faces(mesh) -> tuple[np.ndarray, bool]:
    """Find per-face flips that make a manifold mesh consistently oriented.

    Returns
    -------
    flip : (m,) bool
        Faces to reverse.
    orientable : bool
        False when no consistent orientation exists (a Moebius strip); ``flip``
        is then a best effort.
    """
    mesh = as_poly(mesh)
    topo = edge_topology(mesh)
    m = mesh.n_faces
    cf = mesh.corner_face()
    a, b = interior_halfedge_pairs(topo)
    fa, fb = cf[a], cf[b]
    same = (topo.halfedge_forward[a] == topo.halfedge_forward[b]).astype(np.int8)
    if not same.any():  # already consistent (the usual case): nothing to propagate
        return np.zeros(m, dtype=bool), True
    # parity graph: flip[fa] xor flip[fb] == same. A breadth-first forest fixes
    # the flips; pointer jumping accumulates the parity from each face to its root.
    indptr, indices, (parity,) = csr(m, np.r_[fa, fb], np.r_[fb, fa], np.r_[same, same].astype(bool))
    parent, entry = bfs_forest(m, indptr, indices)
    acc = np.where(entry >= 0, parity[np.maximum(entry, 0)], False)
    anc = parent.copy()
    while not np.array_equal(anc[anc], anc):
        acc = acc ^ acc[anc]
        anc = anc[anc]
    flip = acc
    # verify
    ok = bool(np.all((flip[fa] ^ flip[fb]) == same.astype(bool)))
    return flip, ok


def euler_characteristic(mesh) -> int:
    mesh = as_poly(mesh)
    topo = edge_topology(mesh)
    used = np.unique(mesh.face_vertices)
    return int(len(used) - len(topo.edges) + mesh.n_faces)


@dataclass(frozen=True)
class TopologySummary:
    """Counts that identify a surface up to homeomorphism (for orientable manifolds)."""

    n_components: int
    n_boundary_loops: int
    genus: float
    euler_characteristic: int


def summarize(mesh) -> TopologySummary:
    """Components, boundary loops and total genus (sum over components)."""
    mesh = as_poly(mesh)
    topo = edge_topology(mesh)
    n_comp, _ = face_components(mesh, topo)
    loops = count_boundary_loops(mesh, topo)
    chi = euler_characteristic(mesh)
    genus = (2 * n_comp - chi - loops) / 2.0
    return TopologySummary(n_comp, loops, genus, chi)
