"""Knitting direction assignment (paper, Section 6).

The labelling stage marks every edge wale or course. Faces joined through
wale edges form *rows*: each face has at most two wale edges, so a row is a
path (ending at a triangle with a single wale edge, or at a wale edge on the
boundary) or a closed loop. Walking a row, each of its course half-edges lies
on the row's right or left side. The wale direction is fixed per row by one
binary: which side is *bottom* (the loops below come through it) and which is
*top*.

Across an interior course edge the two rows should disagree (bottom on one
side, top on the other). Where the shape forbids that everywhere, the number
of course edges that are bottom/bottom or top/top (wale-direction mismatches)
is minimised. The paper poses this over the *meta-graph* (Fig. 11: one node
per row, one weighted edge per pair of row sides sharing course edges);
that program is kept as the tests' reference (tests/knitfab/meta_graph.py). The stage
solves the same problem as a minimum T-join over the course edges of the
mesh (:func:`course_row_flips`): the vertices where an odd number of
mismatches must meet are fixed by the labelling, and the best choice of
flips is the shortest set of course edges pairing them up. Posed as a
parity program, HiGHS proves it optimal several times faster than the
meta-graph program (bunny, 4K faces: 0.35 s against 2.0 s), and its bound
is strong. Cycle rows for handles and boundary loops are added lazily.

Conventions: a row's sides are seen from outside while walking it; *right*
is the side of the half-edges that follow the entry wale half-edge in
counter-clockwise order, up to the exit wale half-edge. Where nothing forces
it (the first row of each meta-graph component, rows without course
neighbours) the right side is the bottom one, so such rows run left to right
seen from outside with their wale direction pointing up.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from knitfab.errors import InvalidInputError
from knitfab.graph import bfs_forest, connected_components, csr, cycle_closing_edges
from knitfab.highs import solve_integer_program
from knitfab.knitmesh import Label, LabelledMesh, Role
from knitfab.topology import edge_topology, halfedge_twins, interior_halfedge_pairs

log = logging.getLogger(__name__)

_W, _C = int(Label.WALE), int(Label.COURSE)


#: the handle step of the knitting directions runs where the cover graph (vertices x 2**generators) has at
#: most this many nodes, from at most this many start vertices
HOMOLOGY_MAX_NODES = 1_200_000
HOMOLOGY_MAX_STARTS = 48
#: the walk's price of a step along an edge that is mismatched already (the step removes it)
HOMOLOGY_MISMATCH_STEP = 0.01


@dataclass(frozen=True)
class OrientOptions:
    """Options of :func:`assign_directions`.

    Attributes
    ----------
    time_limit : float
        Seconds the integer program may run (only meta-graph components that
        cannot be 2-coloured without a mismatch reach it); past it, the best
        solution found is used and the stats say so. Default 10.
    handle_walk : bool
        On a closed surface with handles, first put a matching that breaks a
        handle's condition right by the shortest closed walk of the right
        class (:func:`_handle_fix`); it needs up to ~20 s on genus 4 at
        4,000 faces. Without it only the integer program tries.
    walk_max_nodes : int
        The handle walk runs only where its cover graph (vertices x
        2**generators) has at most this many nodes.
    work_limit : int or None
        Work the integer programs may do together, in HiGHS's interrupt
        checks (a few milliseconds each): unlike the time limit it stops at
        the same point on every run, so a caller that compares counts (the
        labelling's seam pass) decides the same way each time. None: only the
        time limit.
    warn : bool
        Log a warning when the program stops short of a proven optimum (the
        direction stage's result); off for callers that only want a bounded
        estimate (the seam pass's counts), which log it at debug level.
    """

    time_limit: float = 10.0
    handle_walk: bool = True
    walk_max_nodes: int = HOMOLOGY_MAX_NODES
    work_limit: int | None = None
    warn: bool = True


@dataclass(frozen=True, eq=False)
class OrientResult:
    """Output of :func:`assign_directions`.

    Attributes
    ----------
    mesh : LabelledMesh
        The input mesh.
    halfedge_role : (c,) int8
        :class:`~knitfab.knitmesh.Role` of every half-edge (aligned with the
        corners): ``WALE`` on wale half-edges, ``BOTTOM`` or ``TOP`` on course ones.
    row_offsets : (r + 1,) int32
        Row i has faces ``row_faces[row_offsets[i]:row_offsets[i + 1]]``.
    row_faces : (m,) int32
        Faces in row order (each face once).
    row_entry : (m,) int32
        Aligned with ``row_faces``: the wale half-edge (corner) through which
        the row enters the face; -1 at the first face of an open row when that
        face is a row-end triangle left through its only wale edge. A row's
        first face on the boundary is entered through its boundary wale
        half-edge.
    row_closed : (r,) bool
        True for rows that are closed loops.
    face_row : (m,) int32
        Row of each face.
    stats : dict
        JSON-serialisable counts: ``rows``, ``closed_rows``, ``meta_nodes``,
        ``meta_edges`` (pairs of row sides sharing course edges, a side facing
        its own row included), ``components`` (of the meta-graph),
        ``solved_components`` (those given to the solver), ``course_edges``
        (interior), ``mismatches``, ``forced_mismatches`` (a row side facing
        itself), ``mismatch_percent`` (of interior course edges),
        ``odd_vertices`` (where an odd number of mismatches must meet, fixed
        by the labelling), ``solver`` (see :func:`course_row_flips`; status
        ``"none"`` when no component needed it), ``seconds``.
    mismatched_edges : (k, 2) int64
        The two mesh vertices of every mismatched interior course edge (each
        edge once, in the direction of its lower half-edge).
    """

    mesh: LabelledMesh
    halfedge_role: np.ndarray
    row_offsets: np.ndarray
    row_faces: np.ndarray
    row_entry: np.ndarray
    row_closed: np.ndarray
    face_row: np.ndarray
    stats: dict = field(default_factory=dict)
    mismatched_edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))

    @property
    def n_rows(self) -> int:
        return len(self.row_offsets) - 1

    def rows(self) -> list[list[int]]:
        """Faces of each row, in row order."""
        off = self.row_offsets.tolist()
        faces = self.row_faces.tolist()
        return [faces[off[i]:off[i + 1]] for i in range(self.n_rows)]


@dataclass(frozen=True, eq=False)
class _Halfedges:
    """Adjacency of a labelled mesh, checked against the labelling contract."""

    label: np.ndarray        # (c,) int8
    corner_face: np.ndarray  # (c,) int64
    local: np.ndarray        # (c,) int64: position of the corner in its face
    size: np.ndarray         # (m,) int64: corners per face
    twin: np.ndarray         # (c,) int64: opposite half-edge, -1 on the boundary
    wale2: np.ndarray        # (m, 2) int64: the face's wale corners in corner order, -1 padded


def _halfedges(mesh: LabelledMesh) -> _Halfedges:
    """Twins and wale corners of ``mesh``; raises on a broken labelling contract."""
    poly = mesh.mesh()
    size = poly.face_sizes().astype(np.int64)
    label = mesh.halfedge_label
    m = mesh.n_faces
    bad = np.flatnonzero((size != 3) & (size != 4))
    if len(bad):
        raise InvalidInputError(f"stitchmesh: labelled mesh: {len(bad)} faces are not triangles or quads "
                                f"(face {bad[0]} has {size[bad[0]]} corners)")
    if np.any((label != _W) & (label != _C)):
        raise InvalidInputError("stitchmesh: labelled mesh: a half-edge label is neither wale nor course")
    corner_face = poly.corner_face().astype(np.int64)
    local = np.arange(len(label), dtype=np.int64) - poly.face_offsets[:-1].astype(np.int64)[corner_face]
    is_wale = label == _W
    n_wale = np.bincount(corner_face, weights=is_wale, minlength=m).astype(np.int64)
    off = poly.face_offsets[:-1].astype(np.int64)
    quad = size == 4
    q = off[quad]
    alternating = (label[q] == label[q + 2]) & (label[q + 1] == label[q + 3]) & (label[q] != label[q + 1])
    bad = np.r_[np.flatnonzero(quad)[~alternating], np.flatnonzero(~quad & ((n_wale < 1) | (n_wale > 2)))]
    if len(bad):
        bad.sort()
        raise InvalidInputError(f"stitchmesh: labelled mesh: {len(bad)} faces break the labelling rules "
                                f"(quads wale, course, wale, course; triangles one or two wale edges); "
                                f"first: face {bad[0]}")

    topo = edge_topology(poly)
    if np.any(topo.edge_count > 2):
        e = int(np.flatnonzero(topo.edge_count > 2)[0])
        raise InvalidInputError(f"stitchmesh: labelled mesh: {int(np.sum(topo.edge_count > 2))} edges are "
                                f"shared by more than two faces (edge {tuple(topo.edges[e].tolist())})")
    a, b = interior_halfedge_pairs(topo)
    a, b = a.astype(np.int64), b.astype(np.int64)
    if np.any(topo.halfedge_forward[a] == topo.halfedge_forward[b]):
        i = int(np.flatnonzero(topo.halfedge_forward[a] == topo.halfedge_forward[b])[0])
        raise InvalidInputError(f"stitchmesh: labelled mesh: faces {corner_face[a[i]]} and {corner_face[b[i]]} "
                                f"run their shared edge the same way (the mesh is not oriented)")
    differ = label[a] != label[b]
    if np.any(differ):
        i = int(np.flatnonzero(differ)[0])
        e = topo.edges[topo.halfedge_edge[a[i]]].tolist()
        raise InvalidInputError(f"stitchmesh: labelled mesh: {int(differ.sum())} interior edges are wale on "
                                f"one side and course on the other (edge {tuple(e)})")
    return _Halfedges(label, corner_face, local, size, halfedge_twins(topo), wale_corners(corner_face, is_wale, m))


def wale_corners(corner_face: np.ndarray, is_wale: np.ndarray, n_faces: int) -> np.ndarray:
    """The wale corners of every face, for faces with one or two of them.

    Parameters
    ----------
    corner_face : (c,) int
        Face of every corner (corners grouped by face, in face order).
    is_wale : (c,) bool
        True at wale half-edges.
    n_faces : int

    Returns
    -------
    (n_faces, 2) int64
        The first and second wale corner of each face in corner order; the
        second is -1 on faces with a single wale half-edge.
    """
    idx = np.flatnonzero(is_wale)
    f = corner_face[idx]
    start = np.searchsorted(f, np.arange(n_faces))
    count = np.bincount(f, minlength=n_faces)
    out = np.full((n_faces, 2), -1, dtype=np.int64)
    has = count > 0
    out[has, 0] = idx[start[has]]
    two = count > 1
    out[two, 1] = idx[start[two] + 1]
    return out


def walk_rows(wale2: np.ndarray, twin: np.ndarray, corner_face: np.ndarray, path_starts, cycle_entry: np.ndarray):
    """Chains of faces joined through wale half-edges, in walking order.

    Parameters
    ----------
    wale2 : (m, 2) int
        Wale corners of each face (second -1 where a face has one).
    twin : (c,) int
        Opposite half-edge of every corner, -1 on the boundary.
    corner_face : (c,) int
        Face of every corner.
    path_starts : iterable of (face, entry)
        Candidate first faces of open rows, in order of preference, with the
        wale corner the walk enters through (-1: none, the face's only wale
        corner is the exit). Must list at least one end of every open row.
    cycle_entry : (m,) int
        Entry corner used when a closed row starts at that face; closed rows
        start at their smallest face.

    Returns
    -------
    offsets : (r + 1,) int32
    faces : (m,) int32
    entry : (m,) int32
        Entry corner of each face in ``faces``.
    closed : (r,) bool

    Notes
    -----
    A plain walk: every face is visited once, O(m) with Python ints.
    """
    w0 = wale2[:, 0].tolist()
    w1 = wale2[:, 1].tolist()
    tw = twin.tolist()
    cf = corner_face.tolist()
    m = len(w0)
    visited = bytearray(m)
    faces: list[int] = []
    entries: list[int] = []
    offsets = [0]
    closed: list[bool] = []

    def walk(start: int, entry: int) -> bool:
        cur, ent = start, entry
        while True:
            visited[cur] = 1
            faces.append(cur)
            entries.append(ent)
            ex = w1[cur] if ent == w0[cur] else w0[cur]
            if ex < 0 or tw[ex] < 0:
                return False
            ent = tw[ex]
            cur = cf[ent]
            if visited[cur]:
                return cur == start

    for f, e in path_starts:
        if not visited[f]:
            closed.append(walk(int(f), int(e)))
            offsets.append(len(faces))
    entry_list = cycle_entry.tolist()
    for f in range(m):
        if not visited[f]:
            closed.append(walk(f, entry_list[f]))
            offsets.append(len(faces))
    return (np.asarray(offsets, dtype=np.int32), np.asarray(faces, dtype=np.int32),
            np.asarray(entries, dtype=np.int32), np.asarray(closed, dtype=bool))


def _sides(he: _Halfedges, row_faces: np.ndarray, row_entry: np.ndarray) -> np.ndarray:
    """(c,) int8: 0 where a half-edge lies on the right of its row's walk, 1 on the left."""
    m = len(he.size)
    entry = np.full(m, -1, dtype=np.int64)
    entry[row_faces] = row_entry
    w0, w1 = he.wale2[:, 0], he.wale2[:, 1]
    exit_ = np.where(entry == w0, w1, w0)
    f = he.corner_face
    n = he.size[f]
    has_entry = entry[f] >= 0
    anchor = np.where(has_entry, entry[f], exit_[f])
    rel = (he.local - he.local[anchor]) % n
    # position of the exit counted from the entry; a row-end triangle entered
    # through its only wale edge has a virtual exit at its far corner
    rel_exit = np.where(exit_[f] >= 0, (he.local[np.maximum(exit_[f], 0)] - he.local[anchor]) % n, 2)
    right = np.where(has_entry, (rel > 0) & (rel < rel_exit), rel == 2)
    return np.where(right, 0, 1).astype(np.int8)


def _colour(n: int, a: np.ndarray, b: np.ndarray, parity: np.ndarray, tree: bool = False):
    """Breadth-first 2-colouring of the meta-graph.

    Returns (x, root): x (n,) int64 with ``x[a] ^ x[b] == parity`` along a
    spanning forest, and the root (smallest row) of each row's component.
    With ``tree``, also (parent, parent_edge): each node's parent in the
    forest and the index into ``a`` of the edge to it (-1 at roots).
    """
    k = len(a)
    indptr, indices, (par, eid) = csr(n, np.r_[a, b], np.r_[b, a], np.r_[parity, parity],
                                      np.r_[np.arange(k), np.arange(k)])
    parent, parent_entry = bfs_forest(n, indptr, indices)
    x = np.zeros(n, dtype=np.int64)
    child = parent_entry >= 0
    x[child] = par[parent_entry[child]]
    anc = parent.copy()
    while True:
        up = anc[anc]
        if np.array_equal(up, anc):
            break
        x = x ^ x[anc]
        anc = up
    if not tree:
        return x, anc
    parent_edge = np.where(child, eid[np.maximum(parent_entry, 0)], -1)
    return x, anc, parent, parent_edge


def _tree_cycle(e: int, a: np.ndarray, b: np.ndarray, parent: np.ndarray, parent_edge: np.ndarray,
                depth: np.ndarray) -> list[int]:
    """Edges of the cycle that edge ``e`` closes in the spanning forest (``e`` included)."""
    u, v = int(a[e]), int(b[e])
    edges = [e]
    while depth[u] > depth[v]:
        edges.append(int(parent_edge[u]))
        u = int(parent[u])
    while depth[v] > depth[u]:
        edges.append(int(parent_edge[v]))
        v = int(parent[v])
    while u != v:
        edges += [int(parent_edge[u]), int(parent_edge[v])]
        u, v = int(parent[u]), int(parent[v])
    return edges


def _depths(parent: np.ndarray) -> np.ndarray:
    """Depth of every node in a forest given by its parents (roots are their own parent)."""
    root = parent == np.arange(len(parent))
    depth = np.zeros(len(parent), dtype=np.int64)
    while True:
        nxt = np.where(root, 0, depth[parent] + 1)
        if np.array_equal(nxt, depth):
            return depth
        depth = nxt


def homology_crossings(he: _Halfedges, faces_of_corner: np.ndarray, next_corner: np.ndarray,
                       course_corners: np.ndarray) -> list[np.ndarray] | None:
    """Which course edges each generator loop of a closed surface crosses (tree-cotree), or None.

    Parameters
    ----------
    he : _Halfedges
    faces_of_corner : (c,) int
        The vertex each corner starts at.
    next_corner : (c,) int
        The next corner round its face.
    course_corners : (k,) int
        One corner per interior course edge (the meta-graph's edges, in order).

    Returns
    -------
    list of (j,) int64 arrays, or None
        One per generator (2 per handle): the indices into ``course_corners``
        of the course edges the loop crosses an odd number of times. None on
        a surface with a boundary (the generators would need the relative
        cycles between boundary loops too).

    Notes
    -----
    A spanning forest of the faces (dual), then one of the vertices over the
    edges it left; each edge neither forest took closes a loop of faces in
    the dual forest, and those loops generate the surface's cycles. A set of
    course edges that meets every vertex an even number of times changes the
    row 2-colouring's condition round loop i by how often it crosses it.
    """
    twin = he.twin
    if np.any(twin < 0):
        return None
    n_c = len(twin)
    face = he.corner_face
    n_f = len(he.size)
    first = np.flatnonzero(np.arange(n_c) < twin)            # one corner per edge
    edge_of = np.empty(n_c, dtype=np.int64)
    edge_of[first] = np.arange(len(first))
    edge_of[twin[first]] = edge_of[first]
    fa, fb = face[first], face[twin[first]]
    n_e = len(first)
    indptr, indices, (eid,) = csr(n_f, np.r_[fa, fb], np.r_[fb, fa], np.r_[np.arange(n_e), np.arange(n_e)])
    parent, parent_entry = bfs_forest(n_f, indptr, indices)
    up_edge = np.where(parent_entry >= 0, eid[np.maximum(parent_entry, 0)], -1)
    in_dual = np.zeros(n_e, dtype=bool)
    in_dual[up_edge[up_edge >= 0]] = True
    # vertex forest over the edges the dual forest left; each edge it leaves closes a generator loop
    left = np.flatnonzero(~in_dual)
    leftover = left[cycle_closing_edges(int(faces_of_corner.max()) + 1, faces_of_corner[first[left]],
                                        faces_of_corner[next_corner[first[left]]])].tolist()
    if not leftover:
        return []
    depth = _depths(parent)
    course_index = np.full(n_e, -1, dtype=np.int64)
    course_index[edge_of[course_corners]] = np.arange(len(course_corners))
    out = []
    for e in leftover:
        crossed = _tree_cycle(e, fa, fb, parent, up_edge, depth)
        idx = course_index[np.asarray(crossed, dtype=np.int64)]
        idx, times = np.unique(idx[idx >= 0], return_counts=True)
        out.append(idx[times % 2 == 1])
    return out


def _handle_cover(z: np.ndarray, ep: np.ndarray, eu: np.ndarray, ev: np.ndarray, crossed: list[np.ndarray],
                  n_v: int, max_nodes: int = HOMOLOGY_MAX_NODES):
    """The graph :func:`_handle_fix` walks, as ``(graph, copies, want, bits, starts)``, or None where
    every loop's condition holds or the graph would be too large.

    Node ``v * copies + p`` is vertex v in class p (``copies = 2**generators``); a course edge joins
    (u, p) and (v, p ^ its bits), the bits of the loops that cross it. ``want`` is the class a walk
    must have, ``starts`` the vertices it may start from.
    """
    from scipy.sparse import csr_matrix

    m = len(crossed)
    if not m or n_v << m > max_nodes:
        return None
    bits = np.zeros(len(z), dtype=np.int64)
    want = 0
    for i, idx in enumerate(crossed):
        bits[idx] |= 1 << i
        if int(np.sum(ep[idx] ^ z[idx])) % 2:
            want |= 1 << i
    if not want:
        return None
    copies = 1 << m
    p = np.arange(copies, dtype=np.int64)
    src = (eu[:, None] * copies + p[None, :]).ravel()
    dst = (ev[:, None] * copies + (p[None, :] ^ bits[:, None])).ravel()
    n = n_v * copies
    # an edge already mismatched leaves the set when the walk takes it (it saves one): nearly free
    w = np.repeat(np.where(z > 0, HOMOLOGY_MISMATCH_STEP, 1.0), copies)
    graph = csr_matrix((np.r_[w, w], (np.r_[src, dst], np.r_[dst, src])), shape=(n, n))
    # a walk whose class has bit i crosses loop i: it passes an end of one of the edges loop i crosses
    i = min((i for i in range(m) if want >> i & 1), key=lambda i: len(crossed[i]))
    starts = np.unique(np.r_[eu[crossed[i]], ev[crossed[i]]])[:HOMOLOGY_MAX_STARTS]
    return graph, copies, want, bits, starts


def _handle_fix(z: np.ndarray, ep: np.ndarray, eu: np.ndarray, ev: np.ndarray, crossed: list[np.ndarray],
                n_v: int, max_nodes: int = HOMOLOGY_MAX_NODES) -> np.ndarray | None:
    """Mismatches ``z`` plus the shortest closed walk of course edges that puts every generator loop's
    condition right, or None (nothing to fix, too large, or no such walk).

    ``z``, ``ep``, ``eu``, ``ev``: per course edge, its mismatch, parity and ends; ``crossed``: per
    generator, the indices of the course edges its loop crosses. Loop i's condition holds when the
    crossed edges' ``ep ^ z`` sum to 0 (mod 2); a closed walk changes it by how often it crosses
    the loop, and meets every vertex an even number of times, so the vertex conditions stay.
    """
    from scipy.sparse.csgraph import dijkstra

    cover = _handle_cover(z, ep, eu, ev, crossed, n_v, max_nodes)
    if cover is None:
        return None
    graph, copies, want, bits, starts = cover
    # one start at a time, each search cut at the shortest walk found so far: only a shorter one
    # replaces it, so the first of the shortest is kept, as from all the searches in full (fertility,
    # 1,000 faces: 963 points x 256 copies, 13 walks in 6.0 s -> 0.6 s, the same walks)
    best = None
    for s in starts.tolist():
        dist, pred = dijkstra(graph, indices=s * copies, return_predecessors=True,
                              limit=np.inf if best is None else best[0])
        reach = dist[s * copies + want]
        if np.isfinite(reach) and (best is None or reach < best[0]):
            best = (reach, s, pred)
    if best is None:
        return None
    _, s, pred = best
    edge_at = {}
    for e, (a, b) in enumerate(zip(eu.tolist(), ev.tolist())):
        edge_at[(min(a, b), max(a, b), int(bits[e]))] = e
    fixed = z.copy()
    node = s * copies + want
    while node != s * copies:
        prev = int(pred[node])
        a, b = node // copies, prev // copies
        fixed[edge_at[(min(a, b), max(a, b), (node ^ prev) % copies)]] ^= 1
        node = prev
    return fixed


def _t_join_by_matching(vertex: np.ndarray, group: np.ndarray, count: np.ndarray, weight: np.ndarray,
                        odd: np.ndarray):
    """The first round of :func:`course_row_flips` (vertex rows only): a minimum T-join, by matching.

    ``vertex``, ``group``, ``count``: how many ends of each chain of course
    edges meet each kept vertex; ``weight``: the chains' lengths (integers,
    so PyMatching keeps them exactly); ``odd``: the kept vertices' parity. A
    chain with one odd end runs to an open boundary (a boundary edge of the
    matching graph), one with none can only add weight. Of parallel chains
    PyMatching keeps the lightest. Returns ``(values, info)`` as
    :func:`knitfab.highs.solve_integer_program` does for the chains (no
    slacks), or None when PyMatching cannot solve it.
    """
    import pymatching
    from scipy.sparse import csc_matrix

    t0 = time.perf_counter()
    n_g = len(weight)
    sel = count % 2 == 1
    ends = np.bincount(group[sel], minlength=n_g)
    used = np.flatnonzero(ends > 0)
    if not len(used) or ends.max() > 2 or not np.all(weight == np.rint(weight)):
        return None
    column = np.full(n_g, -1, dtype=np.int64)
    column[used] = np.arange(len(used))
    H = csc_matrix((np.ones(int(sel.sum()), dtype=np.uint8), (vertex[sel], column[group[sel]])),
                   shape=(len(odd), len(used)))
    try:
        matching = pymatching.Matching.from_check_matrix(H, weights=weight[used])
        chosen = np.asarray(matching.decode(np.asarray(odd, dtype=np.uint8)), dtype=np.int64) & 1
    except ValueError:
        return None
    values = np.zeros(n_g)
    values[used] = chosen
    objective = float(weight @ values)
    return values, {"status": "Optimal (T-join)", "optimal": True, "bound": objective,
                    "seconds": time.perf_counter() - t0}


def course_row_flips(n_rows: int, a: np.ndarray, b: np.ndarray, parity: np.ndarray, u: np.ndarray,
                     v: np.ndarray, free: np.ndarray, time_limit: float = 10.0, max_cuts_per_round: int = 32,
                     crossings=None, work_limit: int | None = None, walk_max_nodes: int = HOMOLOGY_MAX_NODES,
                     warn: bool = True):
    """One binary per row minimising mismatched course edges, as a T-join on the mesh.

    Parameters
    ----------
    n_rows : int
    a, b : (k,) int
        Rows on the two sides of each interior course edge (``a == b`` allowed).
    parity : (k,) int
        Edge i is matched (bottom on one side, top on the other) when
        ``x[a[i]] ^ x[b[i]] == parity[i]``.
    u, v : (k,) int
        The edge's two mesh vertices.
    free : (n_vertices,) bool
        Vertices on an open boundary.
    time_limit : float
        Seconds for all the integer programs together.
    work_limit : int, optional
        HiGHS work (interrupt checks) for all of them together
        (:func:`knitfab.highs.solve_integer_program`); past it the best
        solution so far is used.
    walk_max_nodes : int
        Largest cover graph of the handle walk.
    warn : bool
        Log a stop short of a proven optimum as a warning (else at debug level).
    max_cuts_per_round : int
        Cycle rows added per round at most.
    crossings : list of (j,) int arrays, or a function returning it, optional
        Per generator loop of a closed surface, the edges (indices into
        ``a``) it crosses (:func:`homology_crossings`); a function is called
        only when needed. With them, a matching that breaks a loop's
        condition is first put right by the shortest closed walk of course
        edges of the right class (:func:`_handle_fix`), and the integer
        program starts from that.

    Returns
    -------
    x : (n_rows,) int64
        0 or 1 per row; the smallest row of each meta-graph component has 0.
    info : dict
        ``components``, ``solved_components``, ``mismatches``, ``forced``
        (edges between a row side and itself that cannot match),
        ``odd_vertices`` (where an odd number of mismatches must meet),
        ``solver``: ``status`` (``"none"`` when a 2-colouring matches every
        edge, else the last program's status), ``objective``, ``bound``,
        ``rounds`` and ``cuts`` (cycle rows added), ``first_round``
        (``"matching"``, or ``"highs"`` where PyMatching refused the vertex
        rows), ``seconds``.

    Notes
    -----
    The mismatched edges M of any choice of row flips meet every interior
    vertex an even or odd number of times, the same for every choice: a row
    flip changes the status of all course edges on one side of that row, and
    those meet each vertex twice or not at all. Two choices differ by a cut
    of the meta-graph, i.e. by the boundary of a set of whole rows, which is
    a cycle of course edges; on a sphere every such cycle is one. So the best
    choice is a minimum T-join over the course edges (T the odd vertices),
    found exactly by a minimum-weight perfect matching (PyMatching, on the
    chains of course edges between vertices of more than two, weighted by
    their lengths: :func:`_t_join_by_matching`). Rows then follow by
    propagation.

    On a surface with handles or several boundary loops some cycles of
    course edges bound no set of rows; a T-join made of such a cycle cannot
    be propagated. Then the propagation fails along an edge, that edge and
    the spanning-forest path between its rows form a cycle of the meta-graph
    whose mismatches must have the parity of its edges' ``parity``, and that
    row is added to the program (a lazy constraint) until the propagation
    succeeds: an integer program now (one binary per chain and an integer
    slack per vertex and per cycle row), which HiGHS solves, warm-started
    from the best so far. Every row added is valid, so the program's bound
    stays a bound.
    """
    t0 = time.perf_counter()
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    parity = np.asarray(parity, dtype=np.int64)
    u = np.asarray(u, dtype=np.int64)
    v = np.asarray(v, dtype=np.int64)
    loop = a == b
    forced = int(np.sum(loop & (parity == 1)))
    x, root = _colour(n_rows, a[~loop], b[~loop], parity[~loop])
    mis = ((x[a] ^ x[b]) != parity).astype(np.int64)
    n_components = len(np.unique(root)) if n_rows else 0
    solver = {"status": "none", "objective": None, "bound": None, "rounds": 0, "cuts": 0, "seconds": 0.0}
    bad_roots = np.unique(root[a[mis.astype(bool)]])
    n_odd = 0
    if len(bad_roots):
        from scipy.sparse import coo_matrix

        sel = np.flatnonzero(np.isin(root[a], bad_roots))
        ea, eb, ep, eu, ev = a[sel], b[sel], parity[sel], u[sel], v[sel]
        k = len(sel)
        ends = np.r_[eu, ev]
        end_edge = np.r_[np.arange(k), np.arange(k)]
        n_v = len(free)
        odd = np.bincount(ends, weights=np.r_[mis[sel], mis[sel]], minlength=n_v).astype(np.int64) % 2
        n_odd = int(odd[~free].sum())
        handle_walk = None
        # chains: through an even interior vertex with two course edges both edges are in M or neither
        degree = np.bincount(ends, minlength=n_v)
        through = (degree == 2) & (odd == 0) & ~free
        order = np.argsort(ends, kind="stable")
        pos = np.searchsorted(ends[order], np.flatnonzero(through))
        _, group = connected_components(k, end_edge[order[pos]], end_edge[order[pos + 1]])
        n_g = int(group.max()) + 1 if k else 0
        weight = np.bincount(group, minlength=n_g).astype(np.float64)
        keep_v = ~through[ends] & ~free[ends]
        verts, v_rows = np.unique(ends[keep_v], return_inverse=True)
        vg = np.unique(v_rows.astype(np.int64) * n_g + group[end_edge[keep_v]], return_counts=True)
        cuts: list[np.ndarray] = []
        cut_rhs: list[int] = []
        best = mis[sel].copy()
        best_x = x.copy()
        bound = None
        rounds = 0
        work_done = 0
        first_round = None
        while True:
            rounds += 1
            n_r = len(verts) + len(cuts)
            keys, counts = vg
            c_keys = [np.unique(group[c], return_counts=True) for c in cuts]
            rows = np.r_[keys // n_g, *[np.full(len(g), len(verts) + i) for i, (g, _) in enumerate(c_keys)]]
            gs = np.r_[keys % n_g, *[g for g, _ in c_keys]].astype(np.int64)
            vals = np.r_[counts, *[c for _, c in c_keys]].astype(np.float64)
            rhs = np.r_[odd[verts], cut_rhs].astype(np.float64)
            rows = rows.astype(np.int64)
            span = np.bincount(rows, weights=vals, minlength=n_r)
            matrix = coo_matrix((np.r_[vals, -2.0 * np.ones(n_r)], (np.r_[rows, np.arange(n_r)],
                                 np.r_[gs, n_g + np.arange(n_r)])), shape=(n_r, n_g + n_r)).tocsr()
            start = np.zeros(n_g)
            start[group] = best
            start_slack = (matrix[:, :n_g] @ start - rhs) / 2.0
            solved = None if cuts else _t_join_by_matching(keys // n_g, keys % n_g, counts, weight, odd[verts])
            if solved is not None:
                values, info = solved
                first_round = "matching"
            else:
                first_round = first_round or "highs"
                values, info = solve_integer_program(
                    np.r_[weight, np.zeros(n_r)], matrix, rhs, rhs, np.zeros(n_g + n_r),
                    np.r_[np.ones(n_g), np.floor((span - rhs) / 2.0)], start=np.r_[start, start_slack],
                    time_limit=max(0.05, time_limit - (time.perf_counter() - t0)), abs_gap=0.5,
                    work_limit=None if work_limit is None else max(1, work_limit - work_done))
                work_done += info["work"]
            status = info["status"]
            if info["bound"] is not None:
                bound = int(np.ceil(info["bound"] - 1e-6))
            z = best if values is None else np.rint(values[:n_g]).astype(np.int64)[group]
            target = ep ^ z
            xs, _, parent, parent_edge = _colour(n_rows, ea, eb, target, tree=True)
            wrong = np.flatnonzero((xs[ea] ^ xs[eb]) != target)
            got = ((xs[ea] ^ xs[eb]) != ep).astype(np.int64)   # what the propagated flips really give
            if got.sum() < best.sum() or not len(wrong):
                best, best_x = got, xs
            loops = None
            if len(wrong) and rounds == 1 and crossings is not None and not free[ends].any():
                loops = crossings() if callable(crossings) else crossings
            if loops:
                position = np.full(len(a), -1, dtype=np.int64)
                position[sel] = np.arange(k)
                fixed = _handle_fix(z, ep, eu, ev, [position[c][position[c] >= 0] for c in loops], n_v,
                                    walk_max_nodes)
                if fixed is not None:
                    xh = _colour(n_rows, ea, eb, ep ^ fixed)[0]
                    if np.all((xh[ea] ^ xh[eb]) == (ep ^ fixed)):
                        handle_walk = int(fixed.sum())
                        if fixed.sum() < best.sum():
                            best, best_x = fixed, xh
            if (not len(wrong) or not info["optimal"] or time.perf_counter() - t0 > time_limit
                    or (work_limit is not None and work_done >= work_limit)):
                break
            depth = _depths(parent)
            for e in sorted(wrong.tolist(), key=lambda e: depth[ea[e]] + depth[eb[e]])[:max_cuts_per_round]:
                cycle = np.asarray(_tree_cycle(e, ea, eb, parent, parent_edge, depth), dtype=np.int64)
                cuts.append(cycle)
                cut_rhs.append(int(ep[cycle].sum() % 2))
        objective = int(best.sum())
        optimal = bool(info["optimal"] and bound is not None and objective <= bound)
        if not optimal:
            report = log.warning if warn else log.debug
            report("knitting directions: %s after %.1f s; using the best solution found (%d mismatches, "
                   "bound %s)", status, time.perf_counter() - t0, objective, bound)
        comp = np.isin(root, bad_roots)
        x[comp] = best_x[comp]
        solver = {"status": "optimal" if optimal else status, "objective": objective, "bound": bound,
                  "rounds": rounds, "cuts": len(cuts), "first_round": first_round, "handle_walk": handle_walk,
                  "seconds": round(time.perf_counter() - t0, 4)}
    x = x ^ x[root]
    mismatches = int(np.sum((x[a] ^ x[b]) != parity))
    return x, {"components": n_components, "solved_components": len(bad_roots), "mismatches": mismatches,
               "forced": forced, "odd_vertices": n_odd, "solver": solver}


def assign_directions(mesh: LabelledMesh, options: OrientOptions | None = None) -> OrientResult:
    """Give every row of a labelled mesh a wale direction (bottom and top sides).

    Parameters
    ----------
    mesh : LabelledMesh
        Triangles and quads, oriented manifold (boundary and several
        components allowed); quads labelled wale, course, wale, course;
        triangles with one or two wale edges; every interior edge labelled
        the same from both sides.
    options : OrientOptions, optional

    Returns
    -------
    OrientResult
        Roles of all half-edges, the rows and the counts.

    Raises
    ------
    InvalidInputError
        The mesh breaks the contract above (the message names the face or edge).

    Notes
    -----
    Paper, Section 6: rows, and the fewest mismatched wale directions,
    solved exactly as a T-join (:func:`course_row_flips`) only on the
    meta-graph components a 2-colouring cannot satisfy.
    """
    options = options or OrientOptions()
    t0 = time.perf_counter()
    he = _halfedges(mesh)
    w0, w1 = he.wale2[:, 0], he.wale2[:, 1]
    tw0 = he.twin[w0]
    tw1 = np.where(w1 >= 0, he.twin[np.maximum(w1, 0)], 0)
    end = (w1 < 0) | (tw0 < 0) | (tw1 < 0)
    end_faces = np.flatnonzero(end)
    boundary_entry = np.where(tw0[end_faces] < 0, w0[end_faces],
                              np.where((w1[end_faces] >= 0) & (tw1[end_faces] < 0), w1[end_faces], -1))
    row_offsets, row_faces, row_entry, row_closed = walk_rows(
        he.wale2, he.twin, he.corner_face, zip(end_faces.tolist(), boundary_entry.tolist()), w0)
    n_rows = len(row_closed)
    face_row = np.empty(mesh.n_faces, dtype=np.int32)
    face_row[row_faces] = np.repeat(np.arange(n_rows, dtype=np.int32), np.diff(row_offsets))
    side = _sides(he, row_faces, row_entry)

    # meta-graph: one edge per interior course edge, between (row, side) halves
    course = he.label == _C
    ca = np.flatnonzero(course & (he.twin >= 0))
    ca = ca[ca < he.twin[ca]]
    cb = he.twin[ca]
    ra, rb = face_row[he.corner_face[ca]].astype(np.int64), face_row[he.corner_face[cb]].astype(np.int64)
    sa, sb = side[ca].astype(np.int64), side[cb].astype(np.int64)
    swap = ra > rb
    ra, rb = np.where(swap, rb, ra), np.where(swap, ra, rb)
    sa, sb = np.where(swap, sb, sa), np.where(swap, sa, sb)
    same = ra == rb
    sa, sb = np.where(same, np.minimum(sa, sb), sa), np.where(same, np.maximum(sa, sb), sb)
    n = max(n_rows, 1)
    half_keys = np.unique(((ra * 2 + sa) * (2 * n)) + rb * 2 + sb)
    parity = 1 ^ sa ^ sb
    faces = mesh.face_vertices.astype(np.int64)
    off = mesh.face_offsets.astype(np.int64)
    nxt = off[he.corner_face] + (he.local + 1) % he.size[he.corner_face]
    free = np.zeros(len(mesh.vertices), dtype=bool)
    open_ = np.flatnonzero(he.twin < 0)
    free[faces[open_]] = True
    free[faces[nxt[open_]]] = True
    crossings = (lambda: homology_crossings(he, faces, nxt, ca)) if options.handle_walk else None
    x, info = course_row_flips(n_rows, ra, rb, parity, faces[ca], faces[nxt[ca]], free, options.time_limit,
                               crossings=crossings, work_limit=options.work_limit,
                               walk_max_nodes=options.walk_max_nodes, warn=options.warn)
    bad = ca[(x[ra] ^ x[rb]) != parity]
    mismatched = np.stack([faces[bad], faces[nxt[bad]]], axis=1)

    role = np.full(len(he.label), int(Role.WALE), dtype=np.int8)
    top = (side.astype(np.int64) ^ x[face_row[he.corner_face]]) == 1
    role[course] = np.where(top[course], int(Role.TOP), int(Role.BOTTOM))
    n_course = len(ca)
    stats = {
        "rows": n_rows, "closed_rows": int(row_closed.sum()),
        "meta_nodes": n_rows, "meta_edges": len(half_keys),
        "components": info["components"], "solved_components": info["solved_components"],
        "course_edges": n_course, "mismatches": info["mismatches"], "forced_mismatches": info["forced"],
        "odd_vertices": info["odd_vertices"],
        "mismatch_percent": round(100.0 * info["mismatches"] / n_course, 3) if n_course else 0.0,
        "solver": info["solver"], "seconds": round(time.perf_counter() - t0, 4),
    }
    return OrientResult(mesh, role, row_offsets, row_faces, row_entry, row_closed, face_row, stats, mismatched)
