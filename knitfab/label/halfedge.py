"""Half-edge labelling as a parity program (paper, Section 5.1).

The paper labels every half-edge wale or course with an integer program whose
objective counts the interior edges whose two half-edges disagree. Posed
naively (a binary per half-edge and per edge) free solvers do not scale, so
the same problem is posed here through its parity structure:

- Walking around a vertex, the label flips at every quad corner, and at
  exactly two of the three corners of a valid triangle (the third corner, the
  one between its two equal edges, is its *non-flip* corner). Crossing an
  edge, it flips exactly when the edge disagrees. A walk must come back to the
  label it started with, so around every vertex
  ``#disagreeing edges + #non-flip triangle corners = #face corners (mod 2)``.
- The same must hold along every closed walk over the faces, not only those
  around a vertex. Those around vertices span all of them except ``2g`` per
  handle and one per boundary loop beyond the first; one constraint per such
  generator (found by a tree-cotree decomposition) closes the gap.
- Open boundaries are glued to one extra node whose half-edges are all
  course; a boundary edge "disagrees" when its half-edge is wale. Those get a
  small weight, so among labellings with fewest disagreements the solver
  picks the one with most course edges along the boundary: cuffs and rims
  become course rows.

Variables: a binary per edge (disagreement), three per triangle (which corner
is non-flip, exactly one), an integer slack per vertex and per generator.
Given a solution, the labels follow by propagation over a spanning tree of the
faces, and every edge is checked against it.
"""

from __future__ import annotations

import itertools
import logging
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from knitfab.errors import StageError
from knitfab.graph import connected_components, cycle_closing_edges
from knitfab.highs import solve_integer_program
from knitfab.knitmesh import Label
from knitfab.mesh import PolyMesh
from knitfab.topology import edge_topology, halfedge_twins

log = logging.getLogger(__name__)

WALE, COURSE = int(Label.WALE), int(Label.COURSE)


@dataclass(frozen=True)
class HalfedgeOptions:
    """Options of :func:`label_halfedges`.

    Attributes
    ----------
    time_limit : float
        About the seconds the whole-program solver (CP-SAT, on surfaces
        whose relaxed optimum is in the wrong homology class) may take,
        counted in its deterministic time (``CPSAT_WORK_PER_SECOND`` of it
        per second), so the same input gives the same labels under any load;
        past it the best labelling found is used and the result says so.
    boundary_course : bool
        Prefer course half-edges on open boundaries (a secondary objective:
        never at the cost of an interior disagreement).
    triangulate_odd : bool
        Split the quads around interior vertices of odd valence into two
        triangles each before solving (paper, Fig. 5): it frees the labels
        around those singularities; the pairs merge back afterwards.
    """

    time_limit: float = 30.0
    boundary_course: bool = True
    triangulate_odd: bool = True


@dataclass(frozen=True, eq=False)
class HalfedgeLabelling:
    """Result of :func:`label_halfedges`.

    Attributes
    ----------
    mesh : PolyMesh
        The mesh that was labelled (the input, with the quads around odd
        singularities split).
    halfedge_label : (c,) int8
        :class:`~knitfab.knitmesh.Label` per corner of ``mesh``.
    stats : dict
        ``odd_vertices``, ``split_quads``, ``generators``, ``variables``,
        ``constraints``, ``status``, ``optimal``, ``disagreements``,
        ``bound`` (a lower bound on the disagreements), ``boundary_wale``,
        ``greedy_disagreements``, ``seconds``.
    """

    mesh: PolyMesh
    halfedge_label: np.ndarray
    stats: dict = field(default_factory=dict)


# ---------------------------------------------------------------- mesh helpers

@dataclass(frozen=True, eq=False)
class _Halfedges:
    """Flat corner tables of a triangle/quad mesh."""

    mesh: PolyMesh
    face: np.ndarray        # (c,) face of each corner
    local: np.ndarray       # (c,) index of the corner inside its face
    size: np.ndarray        # (c,) size of its face
    edge: np.ndarray        # (c,) undirected edge of the half-edge
    twin: np.ndarray        # (c,) the other half-edge of its edge, -1 on the boundary
    edges: np.ndarray       # (e, 2)
    edge_count: np.ndarray  # (e,)

    @classmethod
    def of(cls, mesh: PolyMesh) -> "_Halfedges":
        topo = edge_topology(mesh)
        if np.any(topo.edge_count > 2):
            raise StageError("stitchmesh", f"{int(np.sum(topo.edge_count > 2))} edges are shared by more than "
                                           f"two faces: the labelling needs a manifold mesh")
        sizes = mesh.face_sizes()
        face = mesh.corner_face()
        local = np.arange(len(face), dtype=np.int32) - mesh.face_offsets[face]
        return cls(mesh, face, local, sizes[face], topo.halfedge_edge, halfedge_twins(topo), topo.edges,
                   topo.edge_count)


def boundary_vertex_mask(mesh: PolyMesh, topo=None) -> np.ndarray:
    """(n,) bool: vertices on an open boundary."""
    topo = topo if topo is not None else edge_topology(mesh)
    mask = np.zeros(mesh.n_vertices, dtype=bool)
    mask[topo.edges[topo.edge_count == 1].ravel()] = True
    return mask


def triangulate_odd_singularities(mesh: PolyMesh) -> tuple[PolyMesh, int, int]:
    """Split every quad that touches an interior vertex of odd valence.

    Parameters
    ----------
    mesh : PolyMesh
        Triangles and quads.

    Returns
    -------
    mesh : PolyMesh
        The mesh with those quads split along their shorter diagonal.
    odd_vertices : int
        Interior vertices of odd valence.
    split_quads : int
        Quads split.

    Notes
    -----
    Paper, Section 5.1 and Fig. 5: around an odd vertex surrounded by quads a
    disagreement is unavoidable; triangles give the labels room.
    """
    valence = np.bincount(mesh.face_vertices, minlength=mesh.n_vertices)
    topo = edge_topology(mesh)
    odd = (valence % 2 == 1) & ~boundary_vertex_mask(mesh, topo)
    sizes = mesh.face_sizes()
    quads = np.flatnonzero(sizes == 4)
    corners = mesh.face_vertices[mesh.face_offsets[quads][:, None] + np.arange(4)]
    split = odd[corners].any(axis=1)
    n_odd = int(odd.sum())
    if not split.any():
        return mesh, n_odd, 0
    p = mesh.vertices
    n = mesh.n_vertices
    existing = set((topo.edges[:, 0].astype(np.int64) * n + topo.edges[:, 1]).tolist())
    faces = mesh.faces()
    keep = np.ones(mesh.n_faces, dtype=bool)
    tris = []
    for f, q in zip(quads[split].tolist(), corners[split].tolist()):
        d02 = np.linalg.norm(p[q[0]] - p[q[2]])
        d13 = np.linalg.norm(p[q[1]] - p[q[3]])
        for r in ((0, 1) if d02 <= d13 else (1, 0)):
            a, b = q[r], q[r + 2]
            key = min(a, b) * n + max(a, b)
            if key in existing:  # the diagonal is an edge already: splitting would make it non-manifold
                continue
            existing.add(key)
            keep[f] = False
            tris += [[q[r], q[r + 1], q[r + 2]], [q[r + 2], q[(r + 3) % 4], q[r]]]
            break
    out = PolyMesh.from_faces(mesh.vertices, [faces[f] for f in np.flatnonzero(keep)] + tris)
    return out, n_odd, len(tris) // 2


# ---------------------------------------------------------------- the program

@dataclass
class _Program:
    """The parity program in coordinate form."""

    n_x: int                 # disagreement binaries, one per edge
    tri_faces: np.ndarray    # (t,) faces that are triangles
    n_vertex_rows: int
    rows: list
    cols: list
    vals: list
    rhs: list
    slack_bounds: list       # (lo, hi) per slack
    x_cost: np.ndarray
    generators: int = 0
    matrices: dict = field(default_factory=dict, repr=False)     # _matrix's, by with_slacks

    @property
    def n_y(self) -> int:
        return 3 * len(self.tri_faces)


def _build_program(he: _Halfedges, boundary_weight: float, generator_cycles: list) -> _Program:
    mesh = he.mesh
    n_e = len(he.edges)
    sizes = mesh.face_sizes()
    tri_faces = np.flatnonzero(sizes == 3)
    tri_index = np.full(mesh.n_faces, -1, dtype=np.int64)
    tri_index[tri_faces] = np.arange(len(tri_faces))
    n_x = n_e
    y0 = n_x
    x_cost = np.where(he.edge_count == 2, 1.0, boundary_weight)

    # vertex rows: sum of x over incident edges + y over incident triangle corners = #corners (mod 2)
    n_v = mesh.n_vertices
    rows_x = np.concatenate([he.edges[:, 0], he.edges[:, 1]])
    cols_x = np.concatenate([np.arange(n_e), np.arange(n_e)])
    tri_corner = np.flatnonzero(tri_index[he.face] >= 0)
    rows_y = mesh.face_vertices[tri_corner]
    cols_y = y0 + 3 * tri_index[he.face[tri_corner]] + he.local[tri_corner]
    corners_per_vertex = np.bincount(mesh.face_vertices, minlength=n_v)
    terms = np.bincount(rows_x, minlength=n_v) + np.bincount(rows_y, minlength=n_v)
    rows = [rows_x, rows_y]
    cols = [cols_x, cols_y]
    vals = [np.ones(len(rows_x)), np.ones(len(rows_y))]
    rhs = [(corners_per_vertex % 2).astype(np.float64)]
    slack_bounds = [(np.zeros(n_v), np.floor(terms / 2.0))]
    prog = _Program(n_x, tri_faces, n_v, rows, cols, vals, rhs, slack_bounds, x_cost)

    # generator rows: sum of x on the cycle + flips inside the faces it passes = 0 (mod 2)
    for g, cycle in enumerate(generator_cycles):
        row = n_v + g
        xs, ys, const = [], [], 0
        for edge, face, k_in, k_out in cycle:
            if edge >= 0:
                xs.append(edge)
            if face < 0:
                continue
            if sizes[face] == 4:
                const += (k_in - k_out) % 2
            else:  # triangle: flips unless the corner between the two edges is its non-flip corner
                corner = k_out if (k_in + 1) % 3 == k_out else k_in
                const += 1
                ys.append(y0 + 3 * tri_index[face] + corner)
        n_terms = len(xs) + len(ys)
        rows += [np.full(len(xs), row), np.full(len(ys), row)]
        cols += [np.asarray(xs, dtype=np.int64), np.asarray(ys, dtype=np.int64)]
        vals += [np.ones(len(xs)), -np.ones(len(ys))]
        # sum x - sum y + const = 2 k  ->  sum x - sum y - 2 k = -const
        rhs.append(np.array([-float(const)]))
        slack_bounds.append((np.array([-np.ceil((n_terms + const) / 2.0)]),
                             np.array([np.ceil((n_terms + const) / 2.0)])))
    prog.generators = len(generator_cycles)
    return prog


def _dual_spanning_tree(he: _Halfedges):
    """BFS over faces (and the boundary node), then the cotree generators.

    Returns
    -------
    order : list of int
        Dual nodes in discovery order (faces, and ``n_faces`` for the boundary node).
    parent_halfedge : (F + 1,) int64
        Half-edge (inside the child face) through which each node was reached;
        -1 at roots, ``-2 - corner`` for a face reached from the boundary node
        through boundary corner ``corner``.
    cycles : list
        One generator per leftover edge: a list of ``(edge, face, k_in, k_out)``
        passages (``face`` -1 for the boundary node).
    """
    mesh = he.mesh
    n_f = mesh.n_faces
    boundary_node = n_f
    off = mesh.face_offsets
    twin = he.twin
    face_of = he.face
    is_boundary_corner = twin < 0
    has_boundary = bool(is_boundary_corner.any())
    boundary_corners = np.flatnonzero(is_boundary_corner)

    parent = np.full(n_f + 1, -1, dtype=np.int64)     # parent node
    via = np.full(n_f + 1, -1, dtype=np.int64)        # corner in the child on the tree edge (-1 root)
    depth = np.zeros(n_f + 1, dtype=np.int64)
    seen = np.zeros(n_f + 1, dtype=bool)
    tree_edge = np.zeros(len(he.edges), dtype=bool)
    order = []
    off_list = off.tolist()
    twin_list = twin.tolist()
    face_list = face_of.tolist()
    edge_list = he.edge.tolist()
    roots = ([boundary_node] if has_boundary else []) + list(range(n_f))
    for root in roots:
        if seen[root]:
            continue
        seen[root] = True
        order.append(root)
        queue = deque([root])
        while queue:
            node = queue.popleft()
            if node == boundary_node:
                out = [(int(c), int(c)) for c in boundary_corners]   # (corner in child, corner in child)
                for c, _ in out:
                    child = face_list[c]
                    if not seen[child]:
                        seen[child] = True
                        parent[child], via[child], depth[child] = node, c, depth[node] + 1
                        tree_edge[edge_list[c]] = True
                        order.append(child)
                        queue.append(child)
                continue
            for c in range(off_list[node], off_list[node + 1]):
                t = twin_list[c]
                child = boundary_node if t < 0 else face_list[t]
                if t < 0 and not has_boundary:
                    continue
                if seen[child]:
                    continue
                seen[child] = True
                parent[child] = node
                via[child] = c if t < 0 else t
                depth[child] = depth[node] + 1
                tree_edge[edge_list[c]] = True
                order.append(child)
                queue.append(child)

    # primal spanning forest over vertices on the edges the dual tree leaves
    free = np.flatnonzero(~tree_edge)
    leftover = free[cycle_closing_edges(mesh.n_vertices, he.edges[free, 0], he.edges[free, 1])].tolist()

    cycles = []
    for e in leftover:
        cs = np.flatnonzero(he.edge == e)   # the corners on edge e (one on the boundary)
        c0 = int(cs[0])
        c1 = int(cs[1]) if len(cs) > 1 else -1
        a = face_list[c0]
        b = face_list[c1] if c1 >= 0 else boundary_node
        cycles.append(_fundamental_cycle(e, a, c0, b, c1, parent, via, depth, twin_list, edge_list,
                                         off_list, boundary_node))
    return order, parent, via, cycles


def _fundamental_cycle(edge, a, corner_a, b, corner_b, parent, via, depth, twin, edge_list,
                       off_list, boundary_node):
    """Passages of the cycle: edge (a -> b), then the tree path b -> a."""
    # node path b -> lca -> a, with the corner (inside each child) of every tree edge used
    up_b, up_a = [b], [a]
    x, y = b, a
    while depth[x] > depth[y]:
        x = parent[x]
        up_b.append(x)
    while depth[y] > depth[x]:
        y = parent[y]
        up_a.append(y)
    while x != y:
        x, y = parent[x], parent[y]
        up_b.append(x)
        up_a.append(y)
    path = up_b + up_a[-2::-1]      # b ... lca ... a
    # the corner through which we enter/leave each node along b -> a, then a -> b through `edge`
    passages = []
    n = len(path)

    def local(node, corner):
        return -1 if node == boundary_node or corner < 0 else corner - off_list[node]

    def tree_corners(child, par):
        """(corner in child, corner in parent, -1 for the boundary node) of the tree edge child - par."""
        c_child = int(via[child])
        return c_child, (-1 if par == boundary_node else int(twin[c_child]))

    # entering corner per node along the path, leaving corner per node
    enter = {}
    leave = {}
    # cycle orientation: ... -> a --edge--> b -> ... -> a
    enter[path[0]] = corner_b if b != boundary_node else -1
    leave[path[-1]] = corner_a
    for i in range(n - 1):
        u, v = path[i], path[i + 1]
        if parent[u] == v:
            c_u, c_v = tree_corners(u, v)
        else:
            c_v, c_u = tree_corners(v, u)
        leave[u] = c_u
        enter[v] = c_v
    for i, node in enumerate(path):
        if i + 1 < n:
            u, v = path[i], path[i + 1]
            crossing = edge_list[leave[u]] if leave[u] >= 0 else edge_list[enter[v]]
        else:
            crossing = edge
        passages.append((crossing, -1 if node == boundary_node else node,
                         local(node, enter[node]), local(node, leave[node])))
    return passages


# ---------------------------------------------------------------- labels <-> variables

def _face_labels(size: int, known_k: int, known_label: int, nonflip: int) -> list[int]:
    """Labels of a face's edges given one of them (quads alternate; triangles: see module doc)."""
    if size == 4:
        return [known_label ^ ((k - known_k) % 2) for k in range(4)]
    # triangle with non-flip corner c: edges c-1 and c equal, edge c+1 differs
    odd_edge = (nonflip + 1) % 3
    s = known_label ^ 1 if known_k == odd_edge else known_label
    return [s ^ 1 if k == odd_edge else s for k in range(3)]


def _labels_from_solution(he: _Halfedges, x: np.ndarray, nonflip: np.ndarray, order, parent, via) -> np.ndarray:
    """Propagate labels over the dual spanning tree; the boundary node is all course."""
    mesh = he.mesh
    n_f = mesh.n_faces
    off = mesh.face_offsets.tolist()
    label = np.full(len(he.face), -1, dtype=np.int64)
    edge_list = he.edge.tolist()
    twin = he.twin.tolist()
    x = x.tolist()
    for node in order:
        if node == n_f:
            continue
        start, size = off[node], off[node + 1] - off[node]
        p = int(parent[node])
        if p < 0:            # root face (a closed component): course on its first edge
            k, value = 0, COURSE
        else:
            c = int(via[node])
            k = c - start
            if p == n_f:
                value = COURSE ^ int(x[edge_list[c]])
            else:
                value = int(label[twin[c]]) ^ int(x[edge_list[c]])
        label[start:start + size] = _face_labels(size, k, value, int(nonflip[node]))
    return label.astype(np.int8)


def _check_labels(he: _Halfedges, label: np.ndarray, x: np.ndarray) -> int:
    """Number of edges whose labels contradict the disagreement variables ``x``."""
    return int(np.sum(_disagreement_vector(he, label) != x))


def _valid_faces(he: _Halfedges, label: np.ndarray) -> np.ndarray:
    """(F,) bool: quads alternate, triangles have one or two wale edges."""
    mesh = he.mesh
    sizes = mesh.face_sizes()
    ok = np.ones(mesh.n_faces, dtype=bool)
    off = mesh.face_offsets
    quads = np.flatnonzero(sizes == 4)
    ql = label[off[quads][:, None] + np.arange(4)]
    ok[quads] = (ql[:, 0] == ql[:, 2]) & (ql[:, 1] == ql[:, 3]) & (ql[:, 0] != ql[:, 1])
    tris = np.flatnonzero(sizes == 3)
    tl = label[off[tris][:, None] + np.arange(3)].sum(axis=1)
    ok[tris] = (tl >= 1) & (tl <= 2)
    return ok


def _patterns() -> dict:
    """The valid labellings of each face size: 2 for a quad, 6 for a triangle."""
    return {4: [[0, 1, 0, 1], [1, 0, 1, 0]],
            3: [_face_labels(3, 0, s, c) for s in (0, 1) for c in range(3)]}


def _best_pattern(candidates, want, current=None):
    """The candidate agreeing with most wanted labels (-1: no wish); ``current`` wins ties."""
    def score(cand):
        return sum(1 for u, w in zip(cand, want) if w >= 0 and u == w)

    best, best_score = current, (score(current) if current is not None else -1)
    for cand in candidates:
        sc = score(cand)
        if sc > best_score:
            best, best_score = cand, sc
    return best


def _wanted(lab, twin, start, end, boundary_course):
    """What the neighbours across each edge of a face say its labels should be."""
    return [lab[twin[c]] if twin[c] >= 0 else (COURSE if boundary_course else -1) for c in range(start, end)]


def greedy_labels(he: _Halfedges, boundary_course: bool) -> np.ndarray:
    """A valid labelling grown face by face, each agreeing with most labelled neighbours.

    Returns
    -------
    (c,) int8 labels per corner.
    """
    mesh = he.mesh
    off = mesh.face_offsets.tolist()
    twin = he.twin.tolist()
    face_of = he.face.tolist()
    label = [-1] * len(face_of)
    options = _patterns()
    done = [False] * mesh.n_faces
    for root in range(mesh.n_faces):
        if done[root]:
            continue
        queue = deque([root])
        done[root] = True
        while queue:
            f = queue.popleft()
            start, end = off[f], off[f + 1]
            label[start:end] = _best_pattern(options[end - start], _wanted(label, twin, start, end, boundary_course))
            for c in range(start, end):
                t = twin[c]
                if t >= 0 and not done[face_of[t]]:
                    done[face_of[t]] = True
                    queue.append(face_of[t])
    return np.asarray(label, dtype=np.int8)


def _variables_from_labels(he: _Halfedges, prog: _Program, label: np.ndarray) -> np.ndarray:
    """The program's variable vector for a valid labelling (a warm start)."""
    x = _disagreement_vector(he, label).astype(np.float64)
    mesh = he.mesh
    off = mesh.face_offsets
    y = np.zeros(prog.n_y)
    tl = label[off[prog.tri_faces][:, None] + np.arange(3)]
    # non-flip corner c: edges c-1 and c equal
    for c in range(3):
        y[c::3] = (tl[:, (c - 1) % 3] == tl[:, c]).astype(np.float64)
    values = np.concatenate([x, y])
    # slacks from the row sums
    A, rhs, _, _ = _matrix(prog, with_slacks=False)
    row_sum = A @ values
    slacks = (row_sum - rhs) / 2.0
    return np.concatenate([values, slacks])


def _matrix(prog: _Program, with_slacks: bool = True):
    """(A, rhs, slack lo, slack hi) of the complete program; built once per program and kept.

    The callers (row checks, walks, solvers) only read them.
    """
    if with_slacks not in prog.matrices:
        prog.matrices[with_slacks] = _build_matrix(prog, with_slacks)
    return prog.matrices[with_slacks]


def _build_matrix(prog: _Program, with_slacks: bool):
    from scipy.sparse import coo_matrix

    rows = np.concatenate(prog.rows)
    cols = np.concatenate(prog.cols)
    vals = np.concatenate(prog.vals)
    rhs = np.concatenate(prog.rhs)
    n_rows = len(rhs)
    n_base = prog.n_x + prog.n_y
    lo = np.concatenate([b[0] for b in prog.slack_bounds])
    hi = np.concatenate([b[1] for b in prog.slack_bounds])
    if with_slacks:
        rows = np.concatenate([rows, np.arange(n_rows)])
        cols = np.concatenate([cols, n_base + np.arange(n_rows)])
        vals = np.concatenate([vals, np.full(n_rows, -2.0)])
        shape = (n_rows, n_base + n_rows)
    else:
        shape = (n_rows, n_base)
    A = coo_matrix((vals, (rows, cols)), shape=shape).tocsr()
    return A, rhs, lo, hi


# ---------------------------------------------------------------- solve

def label_halfedges(mesh: PolyMesh, options: HalfedgeOptions | None = None) -> HalfedgeLabelling:
    """Label every half-edge wale or course with fewest disagreeing edges.

    Parameters
    ----------
    mesh : PolyMesh
        Triangles and quads, an oriented manifold (several components and open
        boundaries are fine).
    options : HalfedgeOptions, optional

    Returns
    -------
    HalfedgeLabelling

    Raises
    ------
    StageError
        The mesh has faces other than triangles and quads, or is not manifold.

    Notes
    -----
    Paper, Section 5.1, solved exactly through the parity program of the
    module docstring: its vertex rows, whose optimum a minimum-weight T-join
    proves and HiGHS then reaches from :func:`greedy_labels`
    (:func:`_solve_relaxation`), and, when that optimum breaks a generator
    row, the whole program with CP-SAT, warm-started and bounded by it.
    """
    options = options or HalfedgeOptions()
    t0 = time.perf_counter()
    sizes = mesh.face_sizes()
    if np.any((sizes != 3) & (sizes != 4)):
        raise StageError("stitchmesh", "the labelling takes triangles and quads only")
    n_odd, n_split = 0, 0
    if options.triangulate_odd:
        mesh, n_odd, n_split = triangulate_odd_singularities(mesh)
    he = _Halfedges.of(mesh)
    order, parent, via, cycles = _dual_spanning_tree(he)
    n_boundary = int(np.sum(he.edge_count == 1))
    boundary_weight = 1.0 / (n_boundary + 1) if options.boundary_course and n_boundary else 0.0
    prog = _build_program(he, boundary_weight, cycles)
    greedy = greedy_labels(he, options.boundary_course)
    if not _valid_faces(he, greedy).all():
        raise AssertionError("greedy labelling produced an invalid face")
    start = _variables_from_labels(he, prog, greedy)
    def labels_of(candidate):
        """The candidate's labels when they keep every row and make every face valid, else None."""
        if candidate is None:
            return None
        labels = _solution_labels(he, prog, candidate, order, parent, via)
        if _check_labels(he, labels, _rounded_x(prog, candidate)) or not _valid_faces(he, labels).all():
            return None
        return labels

    phases: list = []
    for work in (RELAXATION_LABELS_WORK, RELAXATION_LABELS_RETRY_WORK):
        # phase 1: local parity only (a lower bound, and often already the answer)
        solution, info = _solve_relaxation(he, prog, start, options.time_limit, work)
        bound = _disagreement_bound(info["bound"], boundary_weight)
        label = _solution_labels(he, prog, solution, order, parent, via)
        phases.append(info)
        homology = bool(prog.generators) and bool(_check_labels(he, label, _rounded_x(prog, solution)))
        if homology:
            # the relaxed optimum breaks rows that only relate boundary loops' rims: complement whole rims
            t_loops = time.perf_counter()
            looped = _homology_by_boundary_loops(he, prog, solution)
            looped_label = labels_of(looped)
            if looped_label is not None:
                solution, label, homology = looped, looped_label, False
                phases.append({"status": "Optimal (boundary loops complemented)", "optimal": True,
                               "bound": info["bound"], "seconds": time.perf_counter() - t_loops})
        if homology:
            # the relaxed optimum is in the wrong homology class: walk it round the handles
            t_moves = time.perf_counter()
            moved = _homology_by_token_moves(he, prog, solution)
            if moved is None:
                moved = _homology_by_row_groups(he, prog, solution)
            moved_label = labels_of(moved)
            if moved_label is not None:
                label = moved_label     # in the right class: the optimum, or phase 2's start
                if info["optimal"] and float(prog.x_cost @ moved[:prog.n_x]) <= info["bound"] + 1e-6:
                    solution, homology = moved, False
                    phases.append({"status": "Optimal (moves round the handles)", "optimal": True,
                                   "bound": info["bound"], "seconds": time.perf_counter() - t_moves})
        if not homology or info.get("labels") != "matching":
            break
        # CP-SAT comes next, and from the matching's labels it does worse than from HiGHS's (fertility at
        # 4,000 faces: not proven in 30 s, against 10 s): give HiGHS more work to find its labels first
    if homology:
        # no walk reaches the bound: solve the whole program
        label = improve_labels(he, label, options.boundary_course)
        start = _variables_from_labels(he, prog, label)
        solution, info2 = _solve_cpsat(prog, start, options.time_limit,
                                       lower_bound=info["bound"] if info["optimal"] else None)
        phases.append(info2)
        label = _solution_labels(he, prog, solution, order, parent, via)
        bound2 = _disagreement_bound(info2["bound"], boundary_weight)
        bound = max(b for b in (bound, bound2) if b is not None) if bound2 is not None else bound
        if _check_labels(he, label, _rounded_x(prog, solution)):
            raise StageError("stitchmesh", "the labelling solution breaks a homology constraint (this is a bug; "
                                           "please report it with the output of --debug)")
    if not _valid_faces(he, label).all():
        raise StageError("stitchmesh", "the labelling solution has an invalid face (this is a bug; "
                                       "please report it with the output of --debug)")
    info = {"status": phases[-1]["status"], "seconds": sum(p["seconds"] for p in phases)}
    x = _disagreement_vector(he, label)
    interior = he.edge_count == 2
    disagreements = int(x[interior].sum())
    greedy_x = _disagreement_vector(he, greedy)
    optimal = bound is not None and disagreements <= bound
    stats = {
        "odd_vertices": n_odd, "split_quads": n_split, "generators": prog.generators,
        "variables": int(prog.n_x + prog.n_y + len(np.concatenate(prog.rhs))),
        "constraints": int(len(np.concatenate(prog.rhs)) + len(prog.tri_faces)),
        "status": info["status"], "optimal": optimal, "phases": len(phases),
        "disagreements": disagreements,
        "bound": bound,
        "boundary_wale": int(x[~interior].sum()),
        "greedy_disagreements": int(greedy_x[interior].sum()),
        "solver_seconds": round(info["seconds"], 3),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    if not optimal:
        log.warning("half-edge labelling: %s after %.1f s; using the best labelling found (%d disagreements, "
                    "bound %s)", info["status"], info["seconds"], disagreements, stats["bound"])
    return HalfedgeLabelling(mesh, label, stats)


def _rounded_x(prog: _Program, solution: np.ndarray) -> np.ndarray:
    return np.rint(solution[:prog.n_x]).astype(np.int64)


def _solution_labels(he, prog, solution, order, parent, via) -> np.ndarray:
    x = _rounded_x(prog, solution)
    y = np.rint(solution[prog.n_x:prog.n_x + prog.n_y]).reshape(-1, 3)
    nonflip = np.zeros(he.mesh.n_faces, dtype=np.int64)
    nonflip[prog.tri_faces] = np.argmax(y, axis=1)
    return _labels_from_solution(he, x, nonflip, order, parent, via)


def _disagreement_vector(he: _Halfedges, label: np.ndarray) -> np.ndarray:
    """(e,) int64: 1 where an interior edge's half-edges differ or a boundary half-edge is wale."""
    x = np.zeros(len(he.edges), dtype=np.int64)
    interior = he.twin >= 0
    x[he.edge[interior]] = label[interior] ^ label[he.twin[interior]]
    x[he.edge[~interior]] = label[~interior] ^ COURSE
    return x


def improve_labels(he: _Halfedges, label: np.ndarray, boundary_course: bool, max_passes: int = 20) -> np.ndarray:
    """Local descent: give each face the valid labelling that agrees most with its neighbours.

    Parameters
    ----------
    he : _Halfedges
    label : (c,) int8
        A valid labelling.

    Returns
    -------
    (c,) int8, valid, with no more disagreements than ``label``.
    """
    mesh = he.mesh
    off = mesh.face_offsets.tolist()
    twin = he.twin.tolist()
    lab = label.astype(np.int64).tolist()
    options = _patterns()
    for _ in range(max_passes):
        changed = False
        for f in range(mesh.n_faces):
            a, b = off[f], off[f + 1]
            current = lab[a:b]
            best = _best_pattern(options[b - a], _wanted(lab, twin, a, b, boundary_course), current)
            if best is not current:
                lab[a:b] = best
                changed = True
        if not changed:
            break
    return np.asarray(lab, dtype=np.int8)


def _solve_cpsat(prog: _Program, start: np.ndarray, time_limit: float, lower_bound: float | None = None):
    """Solve the whole program (generators included) with OR-Tools CP-SAT.

    The parity rows become XOR constraints, which CP-SAT propagates natively;
    HiGHS's linear relaxation cannot see them. ``lower_bound`` (the
    relaxation's optimum) is added as a constraint on the objective, so a
    solution that reaches it is proven optimal at once.
    """
    from ortools.sat.python import cp_model

    A, rhs, _, _ = _matrix(prog, with_slacks=False)
    n = prog.n_x + prog.n_y
    scale = int(round(1.0 / min(prog.x_cost[prog.x_cost > 0].min(), 1.0))) if np.any(prog.x_cost > 0) else 1
    weights = np.rint(prog.x_cost * scale).astype(np.int64)
    model = cp_model.CpModel()
    v = [model.NewBoolVar("") for _ in range(n)]
    true = model.NewConstant(1)
    for r in range(A.shape[0]):
        cols = A.indices[A.indptr[r]:A.indptr[r + 1]]
        lits = [v[c] for c in cols]
        if int(round(rhs[r])) % 2 == 1:
            model.AddBoolXOr(lits)
        else:
            model.AddBoolXOr(lits + [true])
    for t in range(len(prog.tri_faces)):
        model.AddExactlyOne(v[prog.n_x + 3 * t:prog.n_x + 3 * t + 3])
    objective = sum(int(w) * v[i] for i, w in enumerate(weights) if w)
    if lower_bound is not None:
        model.Add(objective >= int(np.ceil(lower_bound * scale - 1e-6)))
    model.Minimize(objective)
    for i in range(n):
        model.AddHint(v[i], int(round(start[i])))
    solver = cp_model.CpSolver()
    # bounded by CP-SAT's deterministic time (its measure of work), so the same input gives the same
    # labelling under any load; the seconds are a safety net only
    solver.parameters.max_deterministic_time = CPSAT_WORK_PER_SECOND * float(time_limit)
    solver.parameters.max_time_in_seconds = CPSAT_SAFETY_FACTOR * float(time_limit)
    solver.parameters.num_workers = 1  # one worker: the same input gives the same labelling
    solver.parameters.random_seed = 0
    t0 = time.perf_counter()
    status = solver.Solve(model)
    seconds = time.perf_counter() - t0
    if status in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        values = np.array([solver.Value(x) for x in v], dtype=np.float64)
        bound = solver.BestObjectiveBound() / scale
    else:
        values, bound = start[:n], lower_bound
    # slacks are not needed by the caller beyond the base variables
    values = np.concatenate([values, start[n:]])
    return values, {"status": f"CP-SAT {solver.StatusName(status)}", "optimal": status == cp_model.OPTIMAL,
                    "bound": bound, "seconds": seconds, "deterministic_time": round(solver.deterministic_time, 3)}


def _disagreement_bound(bound, boundary_weight: float):
    """A lower bound on the disagreements from the solver's bound on the weighted objective.

    The boundary terms weigh less than one in total, so the disagreements are
    more than ``bound - 1`` (and at least ``bound`` without them).
    """
    if bound is None:
        return None
    return int(np.floor(bound + 1e-7)) if boundary_weight > 0 else int(np.ceil(bound - 1e-7))


def _odd_rows(prog: _Program, values: np.ndarray, vertex_rows_only: bool = False) -> np.ndarray:
    """(r,) int64: 1 where a parity row (all, or the vertex rows only) does not hold for ``values``."""
    A, rhs, _, _ = _matrix(prog, with_slacks=False)
    if vertex_rows_only:
        A, rhs = A[:prog.n_vertex_rows], rhs[:prog.n_vertex_rows]
    return np.rint(A @ np.rint(values[:prog.n_x + prog.n_y]) - rhs).astype(np.int64) % 2


def _triangle_corners(he: _Halfedges, prog: _Program) -> np.ndarray:
    """(t, 3) int64: the corner indices (into the mesh's flat corners) of each triangle of the program."""
    return he.mesh.face_offsets[prog.tri_faces][:, None] + np.arange(3)


#: PyMatching's largest integer edge weight kept exactly (2**24 - 1)
MATCHING_MAX_WEIGHT = (1 << 24) - 1


def _solve_matching(he: _Halfedges, prog: _Program, start: np.ndarray):
    """The vertex rows only (the relaxation of phase 1), exactly, as a minimum-weight T-join.

    The program without generator rows is a parity problem on a graph: the
    mesh's edges, whose weights are their costs, and one node per triangle
    joined to its three corners by edges of weight 1/2. Choose a set of those
    edges (disagreeing edges, and the triangles' non-flip corners) such that
    every vertex with an odd number of face corners, and every triangle node,
    meets an odd number of them: a T-join, which a minimum-weight perfect
    matching finds (PyMatching's sparse blossom). A triangle node may meet all
    three of its edges; the two to corners ``b`` and ``c`` then weigh as much
    as the triangle's edge ``bc`` (1), and one is traded for the other
    (toggling ``bc``) without raising the cost. So the T-join's optimum, less
    ``1/2`` per triangle, is the relaxation's optimum, and the traded solution
    reaches it.

    Returns ``(values, info)`` as :func:`_solve`, or None when PyMatching
    cannot solve it (it then goes to HiGHS).
    """
    import pymatching
    from scipy.sparse import csc_matrix

    t0 = time.perf_counter()
    mesh = he.mesh
    n_v, n_e = mesh.n_vertices, prog.n_x
    tris = prog.tri_faces
    n_t = len(tris)
    # integer weights, so PyMatching does not rescale them: 2BK per unit of cost, BK per star edge, and
    # one more on the star edges the warm start does not use: among the optima, the one nearest the
    # start's non-flip corners (K > 3/2 triangles, so those extra units never outweigh a boundary edge)
    boundary = he.edge_count == 1
    b_cost = float(prog.x_cost[boundary].max()) if boundary.any() else 0.0
    b_units = int(round(1.0 / b_cost)) if b_cost > 0 else 1
    tie = 3 * n_t // 2 + 1
    if 2 * b_units * tie > MATCHING_MAX_WEIGHT:
        tie = 0
    scale = 2 * b_units * max(tie, 1)
    weights_x = np.rint(prog.x_cost * scale)
    if not np.allclose(weights_x, prog.x_cost * scale) or scale > MATCHING_MAX_WEIGHT:
        return None
    preferred = np.rint(start[prog.n_x:prog.n_x + prog.n_y]) == 1
    corners = _triangle_corners(he, prog)
    corner_vertex = mesh.face_vertices[corners]   # (t, 3)
    rows = np.concatenate([he.edges[:, 0], he.edges[:, 1], corner_vertex.ravel(), n_v + np.repeat(np.arange(n_t), 3)])
    cols = np.concatenate([np.arange(n_e), np.arange(n_e), n_e + np.arange(3 * n_t), n_e + np.arange(3 * n_t)])
    H = csc_matrix((np.ones(len(rows), dtype=np.uint8), (rows, cols)), shape=(n_v + n_t, n_e + 3 * n_t))
    weights = np.concatenate([weights_x, scale // 2 + np.where(preferred | (tie == 0), 0, 1)])
    syndrome = np.concatenate([prog.rhs[0].astype(np.uint8), np.ones(n_t, dtype=np.uint8)])
    try:
        matching = pymatching.Matching.from_check_matrix(H, weights=weights)
        chosen, weight = matching.decode(syndrome, return_weight=True)
    except ValueError:   # no T-join (a component with an odd number of odd nodes): not a valid input here
        return None
    chosen = np.asarray(chosen, dtype=np.int64) & 1
    x = chosen[:n_e].copy()
    y = chosen[n_e:].reshape(-1, 3).copy()
    # triangles whose node met all three corners: keep one corner, toggle the edge opposite it (the
    # edge of the half-edge that starts at the next corner)
    opposite = he.edge[np.roll(corners, -1, axis=1)]   # (t, 3)
    for t in np.flatnonzero(y.sum(axis=1) == 3).tolist():
        # the cheapest trade: an edge already chosen is dropped
        c = int(np.argmax(weights_x[opposite[t]] * np.where(x[opposite[t]], 1, -1)))
        y[t] = 0
        y[t, c] = 1
        x[opposite[t, c]] ^= 1
    if not np.all(y.sum(axis=1) == 1):
        return None
    values = np.concatenate([x, y.ravel()]).astype(np.float64)
    if _odd_rows(prog, values, vertex_rows_only=True).any():
        return None
    A, rhs, _, _ = _matrix(prog, with_slacks=False)
    row_sum = A[:prog.n_vertex_rows] @ values
    objective = float(prog.x_cost @ x)
    # the traded solution is the matching's weight less the triangles' half-units (and the tie-break), or less
    if objective * scale + n_t * (scale // 2) > float(weight) + 0.5:
        return None
    slacks = np.zeros(len(start) - len(values))
    slacks[:prog.n_vertex_rows] = (row_sum - rhs[:prog.n_vertex_rows]) / 2.0
    slacks[prog.n_vertex_rows:] = start[len(values) + prog.n_vertex_rows:]
    return np.concatenate([values, slacks]), {"status": "Optimal (T-join)", "optimal": True, "bound": objective,
                                              "seconds": time.perf_counter() - t0}


def _bits(flags: np.ndarray) -> int:
    """A 0/1 vector as an integer, bit i for entry i."""
    return sum(1 << int(i) for i in np.flatnonzero(flags))


#: null-space combinations of complemented boundary loops compared by their boundary cost, at most
BOUNDARY_LOOP_MAX_CHOICES = 4096


def _homology_by_boundary_loops(he: _Halfedges, prog: _Program, solution: np.ndarray):
    """The relaxation's optimum put right by complementing whole boundary loops, or None.

    Every boundary half-edge is glued to one extra node whose half-edges are
    all course, so a generator row may run from one boundary loop through
    that node to another: it says that both loops' rims are course, or both
    wale, relative to each other. The vertex rows alone (the relaxation)
    leave that free. Complementing the boundary variables of a whole loop
    (wale rim <-> course rim) keeps every vertex row (each boundary vertex
    has two boundary edges of its loop) and changes no interior
    disagreement; it flips the generator rows that cross that loop an odd
    number of times. So when the broken generator rows are a sum of such
    loop effects (always, on a surface of genus 0), the labelling reaches
    the relaxation's interior optimum, which is then proven; among the loop
    sets that do it, the one with fewest wale boundary half-edges is taken.
    None when no generator row is broken or the broken ones need a handle
    walk (:func:`_homology_by_token_moves`).
    """
    m = prog.generators
    boundary = np.flatnonzero(he.edge_count == 1)
    if not m or not len(boundary):
        return None
    A, rhs, _, _ = _matrix(prog, with_slacks=False)
    n_base = prog.n_x + prog.n_y
    base = np.rint(solution[:n_base])
    wrong = _odd_rows(prog, base)[prog.n_vertex_rows:]
    if not wrong.any():
        return None
    _, comp = connected_components(he.mesh.n_vertices, he.edges[boundary, 0], he.edges[boundary, 1])
    loops, loop_of = np.unique(comp[he.edges[boundary, 0]], return_inverse=True)
    gen = (np.abs(A[prog.n_vertex_rows:][:, boundary].toarray()).astype(np.int64) % 2)     # (m, nb)
    effect = np.zeros((m, len(loops)), dtype=np.int64)
    np.add.at(effect.T, loop_of, gen.T)
    n_loops = len(loops)
    # Gaussian elimination over GF(2), vectors as integers: basis[pivot] = (vector, loops combined)
    basis: dict = {}
    null = []
    for L in range(n_loops):
        v, comb = _bits(effect[:, L] % 2), 1 << L
        while v:
            p = v.bit_length() - 1
            if p not in basis:
                basis[p] = (v, comb)
                break
            v, comb = v ^ basis[p][0], comb ^ basis[p][1]
        if not v:
            null.append(comb)
    target, chosen = _bits(wrong), 0
    while target:
        p = target.bit_length() - 1
        if p not in basis:
            return None
        target, chosen = target ^ basis[p][0], chosen ^ basis[p][1]
    # every loop set that puts the rows right: the one found plus any sum of null-space vectors; the
    # cheapest by the boundary edges' weights, signed by whether they disagree now
    x = base[boundary]
    delta = np.bincount(loop_of, weights=prog.x_cost[boundary] * (1.0 - 2.0 * x), minlength=n_loops)

    def mask(c: int) -> np.ndarray:
        return (c >> np.arange(n_loops)) & 1
    null = np.array([mask(c) for c in null[:int(np.log2(BOUNDARY_LOOP_MAX_CHOICES))]]).reshape(-1, n_loops)
    sums = np.array(list(itertools.product((0, 1), repeat=len(null))), dtype=np.int64).reshape(-1, len(null))
    sets = (sums @ null + mask(chosen)) % 2
    flip = sets[int(np.argmin(sets @ delta))][loop_of]
    best = base.copy()
    best[boundary] = np.abs(x - flip)
    if _odd_rows(prog, best).any():
        return None
    full = solution.copy()
    full[:n_base] = best
    full[n_base:] = np.rint(A @ best - rhs) / 2.0     # slacks from the row sums, as a warm start has them
    return full


#: cover graphs (2**m copies of the mesh's vertices, m generators) of at most this many nodes: the
#: search takes about 1.1 s at 256K nodes (fertility at 1,000 faces, genus 4) and 6.3 s at 1M (4,000 faces)
TOKEN_MOVE_MAX_NODES = 1_200_000
#: vertices a closed walk is searched from
TOKEN_MOVE_SOURCES = 12
#: searches for walks that do not move one triangle's token to two corners
TOKEN_MOVE_ATTEMPTS = 3


def _homology_by_token_moves(he: _Halfedges, prog: _Program, solution: np.ndarray, rows=None):
    """The relaxation's optimum moved into the right homology class as cheaply as found, or None.

    A triangle's non-flip corner (its token) moved from corner ``a`` to
    corner ``b`` changes the parity of ``a`` and ``b`` and nothing else, at
    no cost; toggling an edge's disagreement changes the parity of its two
    ends, at its cost (or saves it, for an edge that disagrees now). A closed
    walk of such steps keeps every vertex row and changes the generator rows
    by the cycles it winds round. The cheapest walk from ``(a, 0)`` to
    ``(a, wrong)`` in the cover graph of the generator rows' parities
    (``2**m`` copies of the vertices; Dijkstra, an edge that disagrees now
    counted free) fixes every broken generator row; it is searched from a
    few vertices on the generators' paths, and the cheapest valid result is
    returned. When it adds nothing, the solution reaches the relaxation's
    bound and is optimal; else it is a start for the whole program. None
    when no walk is found or the cover graph is too large
    (``TOKEN_MOVE_MAX_NODES``).

    ``rows`` (generator row indices) tracks only those rows: the walk puts
    them right and may break the others (see :func:`_homology_by_row_groups`).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    rows = np.arange(prog.generators) if rows is None else np.asarray(rows, dtype=np.int64)
    m = len(rows)
    if not m or he.mesh.n_vertices << m > TOKEN_MOVE_MAX_NODES:
        return None
    A, rhs, _, _ = _matrix(prog, with_slacks=False)
    gen = A[prog.n_vertex_rows + rows]
    n_base = prog.n_x + prog.n_y
    base = np.rint(solution[:n_base])
    wrong = _bits(_odd_rows(prog, base)[prog.n_vertex_rows + rows])
    if wrong == 0:
        return None
    mesh = he.mesh
    tris = prog.tri_faces
    n_t, n_v, n_e = len(tris), mesh.n_vertices, prog.n_x
    token = np.argmax(base[prog.n_x:].reshape(-1, 3), axis=1)
    corner_vertex = mesh.face_vertices[_triangle_corners(he, prog)]
    coef = np.abs(gen.toarray()).astype(np.int64) % 2                               # (m, n_base)
    bits = np.sum(coef << np.arange(m)[:, None], axis=0)                            # class bits per column
    y_bits = bits[prog.n_x:].reshape(-1, 3)
    # steps: a token moved (two per triangle), or an edge toggled
    hop_t = np.repeat(np.arange(n_t), 2)
    other = np.stack([(token + 1) % 3, (token + 2) % 3], axis=1).ravel()
    step_u = np.r_[corner_vertex[hop_t, np.repeat(token, 2)], he.edges[:, 0]]
    step_v = np.r_[corner_vertex[hop_t, other], he.edges[:, 1]]
    step_bits = np.r_[y_bits[hop_t, np.repeat(token, 2)] ^ y_bits[hop_t, other], bits[:n_e]]
    x_now = base[:n_e] > 0.5
    step_cost = np.r_[np.full(len(hop_t), 1e-6), np.where(x_now, 1e-6, prog.x_cost + 1e-6)]
    if m < prog.generators:
        # a step that crosses a loop of a row not tracked breaks that row: among walks of equal cost
        # (free token moves), take the one that crosses fewest
        untracked = np.setdiff1d(np.arange(prog.generators), rows)
        crossed = np.abs(A[prog.n_vertex_rows + untracked].toarray()).astype(np.int64) % 2
        y_crossed = crossed[:, prog.n_x:].reshape(len(untracked), -1, 3)
        step_cost = step_cost + UNTRACKED_ROW_STEP_COST * np.r_[
            np.sum(y_crossed[:, hop_t, np.repeat(token, 2)] ^ y_crossed[:, hop_t, other], axis=0),
            crossed[:, :n_e].sum(axis=0)]

    # the cover graph's steps (their weights change between attempts, not their ends)
    layers = 1 << m
    s = np.arange(layers)
    src = (step_u[:, None] * layers + s[None, :]).ravel()
    dst = (step_v[:, None] * layers + (s[None, :] ^ step_bits[:, None])).ravel()
    n_nodes = n_v * layers
    # sources: vertices of the edges and triangles the generators pass
    sources = np.unique(he.edges[np.flatnonzero(bits[:n_e])].ravel())[:TOKEN_MOVE_SOURCES]
    if not len(sources):
        return None

    def closed_walks(step_cost):
        """The steps (toggled) of the cheapest closed walks whose classes add up to the wrong one, or None."""
        w = np.repeat(step_cost, layers)
        # parallel steps (a token move and the edge between the same corners) keep the cheapest: a sparse
        # matrix would add their weights
        a_, b_, w_ = np.r_[src, dst], np.r_[dst, src], np.r_[w, w]
        order = np.lexsort((w_, b_, a_))
        a_, b_, w_ = a_[order], b_[order], w_[order]
        first = np.r_[True, (a_[1:] != a_[:-1]) | (b_[1:] != b_[:-1])]
        graph = coo_matrix((w_[first], (a_[first], b_[first])), shape=(n_nodes, n_nodes)).tocsr()
        dist, pred = dijkstra(graph, directed=False, indices=sources * layers, return_predecessors=True)
        # a step between two nodes of the cover -> which step (the cheapest of parallel ones)
        step_of = {}
        for k in np.argsort(-step_cost, kind="stable").tolist():
            u, v = int(step_u[k]), int(step_v[k])
            step_of[(min(u, v), max(u, v), int(step_bits[k]))] = k

        def step_between(prev: int, node: int) -> int:
            u, v = prev // layers, node // layers
            return step_of[(min(u, v), max(u, v), (prev % layers) ^ (node % layers))]
        # the cheapest closed walk of each class (over the sources), then the cheapest set of them whose
        # classes add up to the wrong one (walks round different handles need not meet)
        closed = dist[:, sources[:, None] * layers + s[None, :]][np.arange(len(sources)), np.arange(len(sources))]
        single = closed.min(axis=0)                     # (layers,)
        single_from = closed.argmin(axis=0)
        single[0] = np.inf
        f = np.full(layers, np.inf)
        f[0] = 0.0
        choice = [[] for _ in range(layers)]
        for _ in range(m):
            g = f.copy()
            for c in np.flatnonzero(np.isfinite(single)).tolist():
                cand = f + single[c]
                idx = s ^ c
                better = cand < g[idx]
                for k in np.flatnonzero(better).tolist():
                    g[k ^ c] = cand[k]
                    choice[k ^ c] = choice[k] + [c]
            f = g
        if not np.isfinite(f[wrong]):
            return None
        toggled = np.zeros(len(step_cost), dtype=np.int64)
        for c in choice[wrong]:
            i = int(single_from[c])
            a = int(sources[i])
            node = a * layers + c
            while node != a * layers:
                prev = int(pred[i, node])
                if prev < 0:
                    return None
                toggled[step_between(prev, node)] ^= 1
                node = prev
        return toggled

    for _ in range(TOKEN_MOVE_ATTEMPTS):
        toggled = closed_walks(step_cost)
        if toggled is None:
            return None
        # a walk through a triangle's token corner from one of its other corners to the other would move
        # the token to both: make its second move dear and search again
        both = np.flatnonzero(toggled[0:len(hop_t):2] & toggled[1:len(hop_t):2])
        if not len(both):
            break
        step_cost = step_cost.copy()
        step_cost[2 * both + 1] += 1.0
    else:
        return None
    # each step toggles two columns: a triangle's corners (its token's and the other), or one edge
    moves = np.flatnonzero(toggled[:len(hop_t)])
    flip = np.zeros(n_base, dtype=np.int64)
    np.add.at(flip, prog.n_x + 3 * hop_t[moves] + token[hop_t[moves]], 1)
    np.add.at(flip, prog.n_x + 3 * hop_t[moves] + other[moves], 1)
    flip[:n_e] += toggled[len(hop_t):]
    best = np.abs(base - flip % 2)
    odd = _odd_rows(prog, best)
    if not np.all(best[prog.n_x:].reshape(-1, 3).sum(axis=1) == 1) or odd[:prog.n_vertex_rows].any() \
            or odd[prog.n_vertex_rows + rows].any():
        return None
    full = solution.copy()
    full[:n_base] = best
    full[n_base:] = np.rint(A @ best - rhs) / 2.0     # slacks from the row sums, as a warm start has them
    return full


#: generator rows one walk of :func:`_homology_by_row_groups` tracks, at most, and its passes over them
ROW_GROUP_SIZE = 4
ROW_GROUP_ROUNDS = 4
#: what a walk pays per untracked generator loop a step crosses (a free token move costs 1e-6, an
#: edge's disagreement 1, a boundary edge's at least 1 / boundary edges)
UNTRACKED_ROW_STEP_COST = 1e-4


def _homology_by_row_groups(he: _Halfedges, prog: _Program, solution: np.ndarray):
    """Broken generator rows put right a few at a time, where all at once is too large a cover graph.

    On a surface of many handles (boot, genus 12: 24 generator rows, 2**24
    copies of the vertices) the walk of :func:`_homology_by_token_moves`
    cannot track every row. Here it tracks up to ``ROW_GROUP_SIZE`` broken
    rows at a time (topped up with rows broken before); a walk may break
    rows it does not track (it crosses their loops), which a later group
    puts right, for up to
    ``ROW_GROUP_ROUNDS`` passes over the rows. Returns a solution that keeps
    every row, or None. Not the cheapest walk in general: it is proven
    optimal only where it adds nothing to the relaxation's optimum.
    """
    m = prog.generators
    current = solution
    before: list = []          # rows broken before, most recent first
    for _ in range(ROW_GROUP_ROUNDS * -(-m // ROW_GROUP_SIZE)):
        broken = np.flatnonzero(_odd_rows(prog, current)[prog.n_vertex_rows:]).tolist()
        if not broken:
            return current
        # a short group also keeps the rows the last walks broke: a handle's two loops cross, and a
        # walk that puts one right alone breaks the other
        before = broken + [r for r in before if r not in broken]
        current = _homology_by_token_moves(he, prog, current, rows=before[:ROW_GROUP_SIZE])
        if current is None:
            return None
    return None


#: work HiGHS may spend finding labels that reach the matching's optimum, in its interrupt checks (a
#: bound that stops at the same point on every run, where the 12 s limit of before made armadillo, block
#: and boot at 4,000 faces get different labels under load). Most of the benchmark's remeshes get them at
#: the second check (0.05-0.5 s) or not by the tenth; 30 found more (a 300-face sphere needs 21, fertility
#: at 4,000 faces 26), but labelled the 46 remeshes in 792 s instead of 673 with 1,073 mismatches instead of
#: 1,015. Where CP-SAT must follow (the homology walks fail) and the matching's labels were used, HiGHS gets
#: RELAXATION_LABELS_RETRY_WORK more first: from the matching's labels CP-SAT did not prove fertility 4K in
#: 30 s, from HiGHS's in 17 s. The seconds are a safety net only
RELAXATION_LABELS_WORK = 10
RELAXATION_LABELS_RETRY_WORK = 100
RELAXATION_LABELS_TIME_LIMIT = 120.0
#: CP-SAT stops at this much of its deterministic time per second of the labelling's time limit (its
#: deterministic second took 1.6-2.6 s here: a torus remesh's program, 0.5 and 5 of them, under load),
#: with this many times those seconds of wall-clock time as a safety net
CPSAT_WORK_PER_SECOND = 0.5
CPSAT_SAFETY_FACTOR = 4.0


def _solve_relaxation(he: _Halfedges, prog: _Program, start: np.ndarray, time_limit: float,
                      work: int = RELAXATION_LABELS_WORK):
    """Phase 1, the vertex rows only: their optimum by matching, a labelling that reaches it by HiGHS.

    The matching (:func:`_solve_matching`) proves the optimum in a tenth of a
    second. HiGHS, warm-started from the greedy labelling and told the
    optimum (a row ``cost @ x >= optimum``, so its bound is there at once),
    then only has to find a solution that reaches it: 0.3 s instead of 2.7 s
    on the bunny at 4,000 faces. Its solution is kept rather than the
    matching's because the direction repair (knitfab.label.direction) does
    better from it: on that bunny, 68-108 mismatches against 294 (the two
    are equally good labellings; the repair's windows and corridors are
    local). Where HiGHS does not reach the optimum within
    ``RELAXATION_LABELS_WORK`` (a work bound, so the same input always gets
    the same labels), the matching's solution is used; where PyMatching
    refuses the graph, HiGHS solves the rows alone.
    """
    matched = _solve_matching(he, prog, start)
    if matched is None:
        return _solve(prog, start, time_limit, with_generators=False)
    optimum = matched[1]["bound"]
    t0 = time.perf_counter()
    values, info = _solve(prog, start, RELAXATION_LABELS_TIME_LIMIT, with_generators=False,
                          objective_floor=optimum, work_limit=work)
    y = values[prog.n_x:prog.n_x + prog.n_y].reshape(-1, 3)
    reached = (info["optimal"] and abs(float(prog.x_cost @ values[:prog.n_x]) - optimum) < 1e-6
               and not _odd_rows(prog, values, vertex_rows_only=True).any()
               and np.all(np.rint(y).sum(axis=1) == 1))
    seconds = matched[1]["seconds"] + time.perf_counter() - t0
    if not reached:
        values, info = matched
    return values, {"status": f"Optimal (T-join; labels by {'HiGHS' if reached else 'the matching'})",
                    "optimal": True, "bound": optimum, "seconds": seconds,
                    "labels": "HiGHS" if reached else "matching"}


def _solve(prog: _Program, start: np.ndarray, time_limit: float, with_generators: bool = True,
           objective_floor: float | None = None, work_limit: int | None = None):
    """Solve the program with HiGHS; returns (solution, info).

    Without generators only the vertex rows are kept (a relaxation); the
    returned vector still has the full program's length. ``objective_floor``
    (a known lower bound on the objective) is added as a row.
    """
    A, rhs, lo, hi = _matrix(prog)
    n_base = prog.n_x + prog.n_y
    n_full = A.shape[1]
    full_start = start
    if not with_generators:
        keep = n_base + prog.n_vertex_rows
        A, rhs, lo, hi = A[:prog.n_vertex_rows, :keep], rhs[:prog.n_vertex_rows], lo[:prog.n_vertex_rows], \
            hi[:prog.n_vertex_rows]
        start = start[:keep]
    n = A.shape[1]
    n_s = n - n_base
    # triangle rows: the three corner binaries sum to one
    from scipy.sparse import csr_matrix, vstack

    n_t = len(prog.tri_faces)
    T = csr_matrix((np.ones(3 * n_t), (np.repeat(np.arange(n_t), 3), prog.n_x + np.arange(3 * n_t))),
                   shape=(n_t, n))
    cost = np.concatenate([prog.x_cost, np.zeros(prog.n_y), np.zeros(n_s)])
    M = vstack([A, T]).tocsc()
    row_lo = np.concatenate([rhs, np.ones(n_t)])
    row_hi = row_lo.copy()
    if objective_floor is not None:
        M = vstack([M, csr_matrix(cost.reshape(1, -1))]).tocsc()
        row_lo = np.r_[row_lo, objective_floor - 1e-6]
        row_hi = np.r_[row_hi, np.inf]
    col_lo = np.concatenate([np.zeros(n_base), lo])
    col_hi = np.concatenate([np.ones(n_base), hi])

    abs_gap = 0.5 * min(1.0, float(np.min(prog.x_cost[prog.x_cost > 0])) if np.any(prog.x_cost > 0) else 1.0)
    values, info = solve_integer_program(cost, M, row_lo, row_hi, col_lo, col_hi, start=start,
                                         time_limit=time_limit, abs_gap=abs_gap, work_limit=work_limit)
    if len(values) < n_full:
        values = np.concatenate([values, full_start[len(values):]])
    return values, info
