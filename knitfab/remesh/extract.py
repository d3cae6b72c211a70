"""Mesh extraction from the position field (Robust Instant Meshes style).

Every input edge is classified from the integer lattice step between the
lattice points of its two ends: no step (collapse), one unit step (an output
edge), a diagonal step (a quad diagonal) or longer. Collapsing the collapse
edges clusters input vertices into output vertices; the input triangles then
map to output triangles. Topology guards: a cluster, and the union of the
clusters of every output edge and triangle, must be contractible in the input
(Euler characteristic 1, Quillen's fibre lemma then makes the collapse a
homotopy equivalence) and the result must be a manifold; clusters that break
this are split again. Finally triangle pairs across diagonals become quads.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from knitfab.graph import connected_components
from knitfab.mesh import PolyMesh, TriMesh
from knitfab.topology import non_manifold_vertices


def _group_count(keys: np.ndarray, query: np.ndarray) -> np.ndarray:
    """How often each ``query`` key occurs in ``keys``."""
    if len(keys) == 0:
        return np.zeros(len(query), dtype=np.int64)
    uniq, counts = np.unique(keys, return_counts=True)
    pos = np.searchsorted(uniq, query)
    pos = np.minimum(pos, len(uniq) - 1)
    return np.where(uniq[pos] == query, counts[pos], 0)


class ClusterComplex:
    """The image of the input triangle mesh under a vertex clustering.

    Holds, per output vertex, edge and triangle, the counts of input vertices,
    edges and triangles whose image it is, so that the Euler characteristic of
    the input part that collapses onto each output simplex follows.
    """

    def __init__(self, faces: np.ndarray, edges: np.ndarray, label: np.ndarray):
        n_c = int(label.max()) + 1
        self.n_clusters = n_c
        c = self.n_c = np.int64(n_c)
        fl = label[faces]
        el = label[edges]
        # inside each cluster
        self.vcount = np.bincount(label, minlength=n_c)
        e_in = el[:, 0] == el[:, 1]
        self.ecount = np.bincount(el[e_in, 0], minlength=n_c)
        f_in = (fl[:, 0] == fl[:, 1]) & (fl[:, 1] == fl[:, 2])
        self.fcount = np.bincount(fl[f_in, 0], minlength=n_c)
        # input edges between two clusters, per output edge (sorted keys lo * c + hi)
        lo = np.minimum(el[:, 0], el[:, 1])
        hi = np.maximum(el[:, 0], el[:, 1])
        cross = lo != hi
        self.out_edges_key, self.edge_between = np.unique(lo[cross] * c + hi[cross], return_counts=True)
        # input triangles spanning exactly two clusters, and exactly three
        s = np.sort(fl, axis=1)
        two = ((s[:, 0] == s[:, 1]) ^ (s[:, 1] == s[:, 2])) & ~f_in
        pair_hi = np.where(s[two, 0] == s[two, 1], s[two, 2], s[two, 1])
        self.face_two_key = s[two, 0] * c + pair_hi
        three = (s[:, 0] != s[:, 1]) & (s[:, 1] != s[:, 2])
        self.tri_sorted = s[three]

    def _between(self, key):
        """Input edges between the two clusters of each output edge key (0 if none)."""
        ek = self.out_edges_key
        pos = np.minimum(np.searchsorted(ek, key), len(ek) - 1)
        return np.where(ek[pos] == key, self.edge_between[pos], 0)

    def bad_clusters(self) -> np.ndarray:
        """Clusters whose collapse would change the topology or break manifoldness."""
        c = self.n_c
        vc, ec, fc = self.vcount, self.ecount, self.fcount
        bad = (vc - ec + fc) != 1
        # output edges: the two clusters and what lies between them
        ek = self.out_edges_key
        ea, eb = ek // c, ek % c
        chi_e = (vc[ea] + vc[eb]) - (ec[ea] + ec[eb] + self.edge_between) \
            + (fc[ea] + fc[eb] + _group_count(self.face_two_key, ek))
        bad_e = chi_e != 1
        # output triangles (unique)
        s = self.tri_sorted
        tkey = (s[:, 0] * c + s[:, 1]) * c + s[:, 2]
        utri, first = np.unique(tkey, return_index=True)
        a, b, d = s[first].T
        pairs = [(a, b), (b, d), (a, d)]
        v = vc[a] + vc[b] + vc[d]
        e = ec[a] + ec[b] + ec[d]
        f = fc[a] + fc[b] + fc[d] + _group_count(tkey, utri)
        for x, y in pairs:
            key = np.minimum(x, y) * c + np.maximum(x, y)
            e = e + self._between(key)
            f = f + _group_count(self.face_two_key, key)
        bad_t = (v - e + f) != 1
        # manifold: an output edge in more than two output triangles, and every
        # output edge in one at least (a bare edge would bridge a hole)
        tri_edges = np.concatenate([np.minimum(x, y) * c + np.maximum(x, y) for x, y in pairs])
        ecount_t = _group_count(tri_edges, ek)
        bad_e |= (ecount_t > 2) | (ecount_t == 0)
        bad[ea[bad_e]] = True
        bad[eb[bad_e]] = True
        for x in (a, b, d):
            bad[x[bad_t]] = True
        return bad


def cluster_vertices(mesh: TriMesh, edges: np.ndarray, collapse: np.ndarray, max_rounds: int = 64):
    """Cluster vertices along collapse edges under the topology guards.

    Returns
    -------
    label : (n,) int64
        Output vertex of each input vertex.
    n_split : int
        Clusters that had to be split.
    """
    n = mesh.n_vertices
    faces = mesh.faces.astype(np.int64)
    edges = edges.astype(np.int64)
    active = collapse.copy()
    n_split = 0
    for _ in range(max_rounds):
        ce = edges[active]
        _, label = connected_components(n, ce[:, 0], ce[:, 1])
        cx = ClusterComplex(faces, edges, label)
        bad = cx.bad_clusters()
        if not bad.any():
            # output vertices whose faces do not form a single fan
            tri, _ = output_triangles(faces, label)
            pinched = non_manifold_vertices(PolyMesh(np.zeros((int(label.max()) + 1, 3)),
                                                     np.arange(0, 3 * len(tri) + 1, 3), tri.ravel()))
            bad[pinched] = True
        if not bad.any():
            return label, n_split
        n_split += int(bad.sum())
        # dissolve the bad clusters: their collapse edges no longer count
        active &= ~bad[label[edges[:, 0]]]
    from knitfab.errors import StageError
    raise StageError("remesh", f"mesh extraction did not converge after {max_rounds} rounds of topology repair "
                               "(is the input a manifold surface?)")


def output_triangles(faces: np.ndarray, label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique output triangles with the majority orientation of their input triangles.

    Returns
    -------
    triangles : (t, 3) int64
    source_face : (t,) int64
        One input triangle of each output triangle.
    """
    fl = label[faces]
    keep = (fl[:, 0] != fl[:, 1]) & (fl[:, 1] != fl[:, 2]) & (fl[:, 0] != fl[:, 2])
    fl = fl[keep]
    src = np.flatnonzero(keep)
    # canonical rotation: smallest label first; parity tells the orientation
    r = np.argmin(fl, axis=1)
    idx = (np.arange(3)[None, :] + r[:, None]) % 3
    rot = np.take_along_axis(fl, idx, axis=1)
    forward = rot[:, 1] < rot[:, 2]
    s = np.sort(rot, axis=1)
    c = np.int64(label.max() + 1)
    key = (s[:, 0] * c + s[:, 1]) * c + s[:, 2]
    uniq, first, inv = np.unique(key, return_index=True, return_inverse=True)
    votes = np.bincount(inv, weights=np.where(forward, 1.0, -1.0))
    tri = s[first]
    flip = votes < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return tri, src[first]


def merge_diagonal_pairs(tri: np.ndarray, edge_key: np.ndarray, edge_is_diagonal: np.ndarray, n_c: int):
    """Join triangle pairs across output edges that are lattice diagonals into quads.

    Parameters
    ----------
    tri : (t, 3) int64
        Output triangles.
    edge_key : (e,) int64
        Sorted keys ``lo * n_c + hi`` of the output edges.
    edge_is_diagonal : (e,) bool
    n_c : int
        Number of output vertices.

    Returns
    -------
    quads : (q, 4) int64
    rest : (r, 3) int64
        Triangles left unpaired.
    """
    c = np.int64(n_c)
    a = tri
    b = np.roll(tri, -1, axis=1)
    key = np.minimum(a, b) * c + np.maximum(a, b)  # (t, 3): edge k from corner k to k+1
    pos = np.clip(np.searchsorted(edge_key, key), 0, len(edge_key) - 1)
    diag = np.where(edge_key[pos] == key, edge_is_diagonal[pos], False)
    half_quad = diag.sum(axis=1) == 1
    k_diag = np.argmax(diag, axis=1)
    cand = np.flatnonzero(half_quad)
    ckey = key[cand, k_diag[cand]]
    order = np.argsort(ckey, kind="stable")
    sk = ckey[order]
    same = np.flatnonzero(sk[1:] == sk[:-1])
    # exactly two half-quads on the edge
    ok = np.ones(len(same), dtype=bool)
    if len(same) > 1:
        ok &= np.r_[True, same[1:] != same[:-1] + 1] & np.r_[same[:-1] + 1 != same[1:], True]
    same = same[ok]
    t1 = cand[order[same]]
    t2 = cand[order[same + 1]]
    # rotate t1 so its diagonal is x -> y, then z; t2's apex w is the corner not on the diagonal
    r1 = k_diag[t1]
    idx1 = (np.arange(3)[None, :] + r1[:, None]) % 3
    x, y, z = np.take_along_axis(tri[t1], idx1, axis=1).T
    r2 = (k_diag[t2] + 2) % 3
    w = tri[t2, r2]
    quads = np.stack([x, w, y, z], axis=1)
    used = np.zeros(len(tri), dtype=bool)
    used[t1] = True
    used[t2] = True
    return quads, tri[~used]


def project_clusters(points: np.ndarray, label: np.ndarray, mesh: TriMesh, boundary_edges: np.ndarray) -> np.ndarray:
    """Closest points on the input surface near each cluster's members.

    Clusters holding boundary vertices are projected onto the boundary edges
    at those vertices, so that the output boundary lies on the input boundary.

    Parameters
    ----------
    points : (c, 3) float64
        One point per cluster.
    label : (n,) int64
        Cluster of each input vertex.
    mesh : TriMesh
    boundary_edges : (b, 2) int64
        Boundary edges of ``mesh``.
    """
    from knitfab.geometry import closest_per_owner, closest_point_on_segments, closest_point_on_triangles

    faces = mesh.faces.astype(np.int64)
    v = mesh.vertices
    nc = len(points)
    # (cluster, face) candidates: faces touching the cluster
    m = np.int64(len(faces))
    pair_key = np.unique(label[faces].ravel() * m + np.repeat(np.arange(m), 3))
    pc = np.stack([pair_key // m, pair_key % m], axis=1)
    q = closest_point_on_triangles(points[pc[:, 0]], v[faces[pc[:, 1], 0]], v[faces[pc[:, 1], 1]],
                                   v[faces[pc[:, 1], 2]])
    out = closest_per_owner(points, pc[:, 0], q)  # pair keys are sorted, so clusters come in runs
    if len(boundary_edges):
        nb = np.int64(len(boundary_edges))
        pair_key = np.unique(label[boundary_edges].ravel() * nb + np.repeat(np.arange(nb), 2))
        pb = np.stack([pair_key // nb, pair_key % nb], axis=1)
        qb = closest_point_on_segments(points[pb[:, 0]], v[boundary_edges[pb[:, 1], 0]],
                                       v[boundary_edges[pb[:, 1], 1]])
        has = np.zeros(nc, dtype=bool)
        has[pb[:, 0]] = True
        ob = closest_per_owner(points, pb[:, 0], qb)
        out[has] = ob[has]
    return out


def pair_leftover_triangles(vertices: np.ndarray, tri: np.ndarray, max_angle_deviation: float = 40.0,
                            rounds: int = 4):
    """Join neighbouring leftover triangles into quads where the quad is well shaped.

    A quad is accepted when it is convex in its own plane and each corner angle
    lies within ``max_angle_deviation`` degrees of 90. Pairs are chosen by a few
    rounds of mutual best matching on that angle deviation.

    Returns
    -------
    quads : (q, 4) int64
    rest : (r, 3) int64
    """
    t = len(tri)
    if t < 2:
        return np.zeros((0, 4), dtype=np.int64), tri
    c = np.int64(vertices.shape[0])
    a = tri
    b = np.roll(tri, -1, axis=1)
    key = (np.minimum(a, b) * c + np.maximum(a, b)).ravel()
    owner = np.repeat(np.arange(t), 3)
    corner = np.tile(np.arange(3), t)
    order = np.argsort(key, kind="stable")
    sk = key[order]
    same = np.flatnonzero(sk[1:] == sk[:-1])
    t1, k1 = owner[order[same]], corner[order[same]]
    t2, k2 = owner[order[same + 1]], corner[order[same + 1]]
    ok = t1 != t2
    t1, k1, t2, k2 = t1[ok], k1[ok], t2[ok], k2[ok]
    # quad (x, w, y, z) with x -> y the shared edge in t1 and w the apex of t2
    idx1 = (np.arange(3)[None, :] + k1[:, None]) % 3
    x, y, z = np.take_along_axis(tri[t1], idx1, axis=1).T
    w = tri[t2, (k2 + 2) % 3]
    quad = np.stack([x, w, y, z], axis=1)
    score = _corner_angle_deviation(vertices[quad])
    good = (score <= max_angle_deviation) & (w != z)
    t1, t2, quad, score = t1[good], t2[good], quad[good], score[good]
    taken = np.zeros(t, dtype=bool)
    chosen = []
    for _ in range(rounds):
        free = ~taken[t1] & ~taken[t2]
        if not free.any():
            break
        ft1, ft2, fs = t1[free], t2[free], score[free]
        cand = np.flatnonzero(free)
        # best candidate per triangle, on either side
        tri_ids = np.r_[ft1, ft2]
        cand2 = np.r_[cand, cand]
        s2 = np.r_[fs, fs]
        order = np.lexsort((s2, tri_ids))
        first = np.r_[True, tri_ids[order][1:] != tri_ids[order][:-1]]
        best = np.full(t, -1, dtype=np.int64)
        best[tri_ids[order][first]] = cand2[order][first]
        mutual = cand[(best[t1[cand]] == cand) & (best[t2[cand]] == cand)]
        if len(mutual) == 0:
            break
        taken[t1[mutual]] = True
        taken[t2[mutual]] = True
        chosen.append(quad[mutual])
    quads = np.vstack(chosen) if chosen else np.zeros((0, 4), dtype=np.int64)
    return quads, tri[~taken]


def collapse_edges(tri: np.ndarray, n_vertices: int, candidates: np.ndarray, boundary: np.ndarray):
    """Collapse the given edges of a manifold triangle mesh, one by one, where safe.

    An edge ``(a, b)`` collapses (``b`` into ``a``) only when the link condition
    holds (the common neighbours of a and b are the apexes of the triangles on
    ab), so the topology is kept, and when it does not join two boundary
    points through the interior. Used to re-merge the few vertices whose
    clusters the topology guards split.

    Parameters
    ----------
    tri : (t, 3) int64
        Oriented triangles.
    n_vertices : int
    candidates : (k, 2) int64
        Edges to try, in order.
    boundary : (n_vertices,) bool
        Vertices on the open boundary.

    Returns
    -------
    tri : (t', 3) int64
        The remaining triangles (same vertex ids; merged vertices unused).
    merged_into : (n_vertices,) int64
        Representative of each vertex after the collapses.
    """
    if len(candidates) == 0:
        return tri, np.arange(n_vertices)
    rows = tri.tolist()
    alive = np.ones(len(tri), dtype=bool)
    vt: dict[int, set[int]] = {}  # incident triangles of each vertex
    for f, (a, b, c) in enumerate(rows):
        for v in (a, b, c):
            vt.setdefault(v, set()).add(f)
    parent = list(range(n_vertices))
    boundary = boundary.tolist()

    def find(v):
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    def neighbours(v):
        out = set()
        for f in vt.get(v, ()):
            out.update(rows[f])
        out.discard(v)
        return out

    for a, b in candidates.tolist():
        a, b = find(a), find(b)
        if a == b:
            continue
        fa, fb = vt.get(a, set()), vt.get(b, set())
        shared = fa & fb
        if not shared or len(shared) > 2:
            continue
        apex = set()
        for f in shared:
            apex.update(rows[f])
        apex -= {a, b}
        common = neighbours(a) & neighbours(b)
        if common != apex:
            continue
        edge_on_boundary = len(shared) == 1
        if boundary[a] and boundary[b] and not edge_on_boundary:
            continue
        if len(fa) + len(fb) - 2 * len(shared) < 1:
            continue
        # collapse b into a
        for f in shared:
            alive[f] = False
            for v in rows[f]:
                vt[v].discard(f)
        for f in list(vb for vb in vt.get(b, ())):
            rows[f] = [a if v == b else v for v in rows[f]]
            vt[a].add(f)
        vt[b] = set()
        parent[b] = a
        boundary[a] = boundary[a] or boundary[b]
    merged = np.array([find(v) for v in range(n_vertices)])
    return np.array(rows, dtype=np.int64).reshape(-1, 3)[alive], merged


def _corner_angle_deviation(p: np.ndarray) -> np.ndarray:
    """(..., k, 3) polygons -> (...,) largest |corner angle - 90| in degrees, inf where not convex."""
    prev = np.roll(p, 1, axis=-2) - p
    nxt = np.roll(p, -1, axis=-2) - p
    cosang = np.einsum("...kj,...kj->...k", prev, nxt) / np.maximum(
        np.linalg.norm(prev, axis=-1) * np.linalg.norm(nxt, axis=-1), 1e-300)
    angle = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    corner_n = np.cross(nxt, prev)
    avg_n = corner_n.sum(axis=-2)
    convex = (np.einsum("...kj,...j->...k", corner_n, avg_n) > 0).all(axis=-1)
    return np.where(convex, np.abs(angle - 90.0).max(axis=-1), np.inf)


def _polygon_deviation(points) -> float:
    """Largest |corner angle - 90| in degrees of one small polygon, inf when not convex.

    Pure Python (``points`` a (k, 3) array or k triples): for the sequential
    clean-up, where numpy's per-call cost dominates. At a corner whose sides
    meet at cosine ``c``, ``|acos(c) - 90| = asin(|c|)``: one ``asin`` for the
    polygon.
    """
    pts = points.tolist() if isinstance(points, np.ndarray) else points
    k = len(pts)
    edges = []
    for i in range(k):
        x0, y0, z0 = pts[i - 1]
        x1, y1, z1 = pts[i]
        dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length == 0.0:
            return math.inf
        edges.append((dx, dy, dz, length))
    worst = 0.0
    normals = []
    ax, ay, az, la = edges[-1]
    for bx, by, bz, lb in edges:  # the corner between edge a (in) and edge b (out)
        c = abs(ax * bx + ay * by + az * bz) / (la * lb)
        if c > worst:
            worst = c
        normals.append((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx))
        ax, ay, az, la = bx, by, bz, lb
    sx = sum(n[0] for n in normals)
    sy = sum(n[1] for n in normals)
    sz = sum(n[2] for n in normals)
    if any(n[0] * sx + n[1] * sy + n[2] * sz <= 0.0 for n in normals):
        return math.inf
    return math.degrees(math.asin(min(1.0, worst)))


def merge_triangles_through_quads(vertices: np.ndarray, quads: np.ndarray, tri: np.ndarray,
                                  max_angle_deviation: float = 45.0, max_length: float = np.inf):
    """Turn two triangles that touch the same quad into two quads.

    The two triangles and the quad bound a hexagon; of its three splits into
    two quads the best shaped one is taken when every corner stays within
    ``max_angle_deviation`` of 90 degrees and the new edge is at most
    ``max_length`` long (the "merge triangles" move of Stitch Meshing,
    Section 5.2, applied to the remesh). Around a thin part a hexagon can be
    long, and its long diagonal would span the part instead of lying on it.

    Returns
    -------
    quads : (q', 4) int64
    tri : (t', 3) int64
    """
    if len(tri) < 2 or len(quads) == 0:
        return quads, tri
    c = np.int64(len(vertices))
    qa, qb = quads, np.roll(quads, -1, axis=1)
    qkey = np.minimum(qa, qb) * c + np.maximum(qa, qb)
    ta, tb = tri, np.roll(tri, -1, axis=1)
    tkey = np.minimum(ta, tb) * c + np.maximum(ta, tb)
    order = np.argsort(qkey.ravel())
    sk = qkey.ravel()[order]
    pos = np.clip(np.searchsorted(sk, tkey.ravel()), 0, len(sk) - 1)
    hit = sk[pos] == tkey.ravel()
    tri_id = np.repeat(np.arange(len(tri)), 3)[hit]
    tri_corner = np.tile(np.arange(3), len(tri))[hit]
    quad_id = order[pos[hit]] // 4
    quad_corner = order[pos[hit]] % 4
    if len(quad_id) < 2:
        return quads, tri
    by_quad = np.argsort(quad_id, kind="stable")
    used_q = np.zeros(len(quads), dtype=bool)
    used_t = np.zeros(len(tri), dtype=bool)
    new_quads = []
    existing = set()
    for face in (quads, tri):
        nxt = np.roll(face, -1, axis=1)
        existing.update(zip(np.minimum(face, nxt).ravel().tolist(), np.maximum(face, nxt).ravel().tolist()))
    qid_sorted = quad_id[by_quad]
    starts = np.flatnonzero(np.r_[True, qid_sorted[1:] != qid_sorted[:-1]])
    ends = np.r_[starts[1:], len(by_quad)]
    # every hexagon (a quad and two of its triangles) first, so that their splits are scored
    # in one numpy call; the choice below then only checks the new diagonals
    qlist, tlist = quads.tolist(), tri.tolist()
    tri_id_l, tri_corner_l, quad_corner_l = tri_id.tolist(), tri_corner.tolist(), quad_corner.tolist()
    rings, pairs = [], {}
    for s, e in zip(starts.tolist(), ends.tolist()):
        members = by_quad[s:e].tolist()
        qi = int(qid_sorted[s])
        for x in range(len(members)):
            for y in range(x + 1, len(members)):
                m1, m2 = members[x], members[y]
                t1, t2 = tri_id_l[m1], tri_id_l[m2]
                if t1 == t2:
                    continue
                ring = _hexagon(qlist[qi], quad_corner_l[m1], tlist[t1], tri_corner_l[m1],
                                quad_corner_l[m2], tlist[t2], tri_corner_l[m2])
                if ring is not None:
                    pairs.setdefault(qi, []).append((t1, t2, len(rings)))
                    rings.append(ring)
    if not rings:
        return quads, tri
    ring_arr = np.array(rings, dtype=np.int64)
    split_index = np.array([[(k + i) % 6 for i in range(4)] + [(k + i) % 6 for i in (3, 4, 5, 0)]
                            for k in range(3)]).reshape(3, 2, 4)
    all_splits = ring_arr[:, split_index]  # (r, 3, 2, 4)
    all_scores = _corner_angle_deviation(vertices[all_splits]).max(axis=2).tolist()
    diagonal = np.linalg.norm(vertices[ring_arr[:, :3]] - vertices[ring_arr[:, 3:]], axis=2)
    too_long = (diagonal > max_length).tolist()
    for qi, options in pairs.items():   # the quads in the same order as before
        best = None
        for t1, t2, r in options:
            if used_t[t1] or used_t[t2]:
                continue
            ring = rings[r]
            score = list(all_scores[r])
            for k in range(3):  # the new diagonal must not duplicate an edge, nor be long
                a, b = ring[k], ring[k + 3]
                if (min(a, b), max(a, b)) in existing or too_long[r][k]:
                    score[k] = math.inf
            k = min(range(3), key=score.__getitem__)
            if score[k] <= max_angle_deviation and (best is None or score[k] < best[0]):
                best = (score[k], t1, t2, all_splits[r, k])
        if best is not None and not used_q[qi]:
            _, t1, t2, pair = best
            used_q[qi] = True
            used_t[t1] = used_t[t2] = True
            new_quads.append(pair)
            existing.add((int(min(pair[0][0], pair[0][3])), int(max(pair[0][0], pair[0][3]))))
    if not new_quads:
        return quads, tri
    return np.vstack([quads[~used_q], np.vstack(new_quads)]), tri[~used_t]


def _hexagon(quad, qc1, t1, tc1, qc2, t2, tc2):
    """Boundary of quad + two triangles glued on quad edges qc1 and qc2, or None."""
    if qc1 == qc2:
        return None
    apex1 = int(t1[(tc1 + 2) % 3])
    apex2 = int(t2[(tc2 + 2) % 3])
    if apex1 == apex2 or apex1 in quad or apex2 in quad:
        return None
    ring = []
    for k in range(4):
        ring.append(int(quad[k]))
        if k == qc1:
            ring.append(apex1)
        elif k == qc2:
            ring.append(apex2)
    return ring


def _neighbour_mean(he: np.ndarray, p: np.ndarray, deg: np.ndarray) -> np.ndarray:
    """(n, 3) The mean of each vertex's edge neighbours over the half-edges ``he`` (both ends
    counted), ``deg`` the number of them per vertex."""
    n = len(p)
    acc = np.stack([np.bincount(he[:, 0], weights=p[he[:, 1], k], minlength=n)
                    + np.bincount(he[:, 1], weights=p[he[:, 0], k], minlength=n) for k in range(3)], axis=1)
    return acc / deg[:, None]


def _within(moved: np.ndarray, start: np.ndarray, max_shift: float) -> np.ndarray:
    """``moved`` pulled back to within ``max_shift`` of ``start``, row by row."""
    off = moved - start
    norm = np.sqrt(np.einsum("ij,ij->i", off, off))
    return start + off * np.minimum(1.0, max_shift / np.maximum(norm, 1e-300))[:, None]


def smooth_on_surface(mesh, projector, boundary: np.ndarray, hint: np.ndarray, boundary_hint: np.ndarray,
                      iterations: int = 3, step: float = 0.5, feature_angle: float = 30.0,
                      target_length: float | None = None, max_shift: float | None = None):
    """Tangential smoothing of a polygon mesh, kept on the input surface.

    Each sweep moves every vertex part of the way towards the mean of its edge
    neighbours, or with ``target_length`` towards where springs of that rest
    length along its edges would put it, within its tangent plane (along the
    boundary for boundary vertices), then projects it back onto the input
    surface (or boundary).
    The step fades out where a face around the vertex turns more than
    ``feature_angle`` degrees from the vertex normal, so tips and ridges are
    not smoothed away.

    Parameters
    ----------
    mesh : PolyMesh
    projector : knitfab.geometry.SurfaceProjector
    boundary : (n,) bool
        Vertices on the open boundary.
    hint : (n,) int
        An input vertex near each vertex (for the nearest-vertex walk).
    boundary_hint : (n,) int
        An input boundary vertex near each boundary vertex (others ignored).
    max_shift : float, optional
        Largest distance a vertex may move from where it started, mm.

    Returns
    -------
    (n, 3) float64
        New vertex positions.
    """
    from knitfab.geometry import normalize, rowdot

    he = mesh.halfedges().astype(np.int64)
    n = mesh.n_vertices
    p = mesh.vertices.copy()
    deg = np.bincount(he[:, 0], minlength=n) + np.bincount(he[:, 1], minlength=n)
    deg = np.maximum(deg, 1).astype(np.float64)
    tri = mesh.triangulate().faces.astype(np.int64)
    # boundary neighbours only, for boundary vertices
    bh = he[boundary[he[:, 0]] & boundary[he[:, 1]]]
    bdeg = np.maximum(np.bincount(bh[:, 0], minlength=n) + np.bincount(bh[:, 1], minlength=n), 1).astype(np.float64)
    feature_cos = np.cos(np.radians(feature_angle))
    start = p.copy()
    hint = np.asarray(hint, dtype=np.int64).copy()
    bidx = np.flatnonzero(boundary)
    bhint = np.asarray(boundary_hint, dtype=np.int64)[bidx]
    # normals, and where the surface bends sharply (tips, ridges: moving those
    # vertices would cut the feature off), from the extracted positions
    fn = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    vn = normalize(np.stack([np.bincount(tri.ravel(), weights=np.repeat(fn[:, k], 3), minlength=n)
                             for k in range(3)], axis=1))
    fn = normalize(fn)
    bend = np.full(n, 1.0)
    np.minimum.at(bend, tri.ravel(), np.einsum("ij,ij->i", np.repeat(fn, 3, axis=0), vn[tri.ravel()]))
    weight = np.clip((bend - feature_cos) / (1.0 - feature_cos), 0.0, 1.0)
    for _ in range(iterations):
        if target_length is None:
            target = _neighbour_mean(he, p, deg)
        else:
            # springs of rest length target_length along the edges
            e = p[he[:, 1]] - p[he[:, 0]]
            length = np.sqrt(np.einsum("ij,ij->i", e, e))
            f = e * (1.0 - target_length / np.maximum(length, 1e-300))[:, None]
            acc = np.stack([np.bincount(he[:, 0], weights=f[:, k], minlength=n)
                            - np.bincount(he[:, 1], weights=f[:, k], minlength=n) for k in range(3)], axis=1)
            target = p + acc / deg[:, None]
        if len(bidx):
            bacc = np.stack([np.bincount(bh[:, 0], weights=p[bh[:, 1], k], minlength=n)
                             + np.bincount(bh[:, 1], weights=p[bh[:, 0], k], minlength=n) for k in range(3)], axis=1)
            target[bidx] = (bacc / bdeg[:, None])[bidx]
        d = target - p
        d -= vn * rowdot(vn, d)[:, None]
        moved = p + (step * weight)[:, None] * d
        if max_shift is not None:
            # stay near the extracted position: a vertex that drifts far can uncover a thin feature
            moved = _within(moved, start, max_shift)
        out, hint = projector.project(moved, hint)
        if len(bidx):
            out[bidx], bhint = projector.project_boundary(moved[bidx], bhint)
        if max_shift is not None:
            # a projection that jumps (onto the other side of a thin part) is not taken
            off = out - start
            jumped = np.einsum("ij,ij->i", off, off) > (2.0 * max_shift) ** 2
            out[jumped] = p[jumped]
        p = out
    return p


def untangle_folds(mesh: PolyMesh, projector, boundary: np.ndarray, hint: np.ndarray, surface_normals: np.ndarray,
                   max_sweeps: int = 12, max_shift: float | None = None, cover: tuple | None = None):
    """Unfold the faces that face away from the surface, moving their corners onto their neighbours' mean.

    A vertex projected outside the polygon its neighbours make folds its faces
    over their neighbours (a valence-3 vertex beyond one of its edges turns a
    triangle upside down). The smoothing cannot undo it: it fades out where
    the faces turn from the vertex normal, to keep tips and ridges, and a
    fold turns them by up to 180 degrees. Here a face is folded when its
    normal and the surface's (the sum of ``surface_normals`` at the input
    vertices nearest its corners; only where each of those lies within 60
    degrees of their mean, not on a tip, a sharp edge or across a part
    thinner than a face) point apart. Each sweep moves the interior corners
    of the folded faces to the mean of their edge neighbours, within the
    surface's tangent plane, then onto the surface; a sweep is kept only if
    fewer faces are folded after it, else the next one also moves the
    vertices one ring farther out (up to two rings).

    Parameters
    ----------
    mesh : PolyMesh
    projector : knitfab.geometry.SurfaceProjector
    boundary : (n,) bool
        Vertices on the open boundary (never moved).
    hint : (n,) int
        An input vertex near each vertex.
    surface_normals : (N,) x 3 float64
        Unit normals of the projector's surface at its vertices.
    max_shift : float, optional
        Largest distance a vertex may move, mm.
    cover : (points, reach), optional
        Input points ((N, 3) float64) that must keep an output vertex within
        ``reach`` mm if they have one now: a vertex whose move would leave
        such a point farther from every output vertex stays where it is (the
        dragon at 1,000 faces: moving a vertex 0.48 target edges onto its
        neighbours' mean, to unfold a face, left a ridge 1.13 target edges
        from the output surface).

    Returns
    -------
    positions : (n, 3) float64
    folded : (before, after)
        Folded faces before and after.
    """
    from knitfab.geometry import normalize, rowdot

    he = mesh.halfedges().astype(np.int64)
    n = mesh.n_vertices
    corner_face = mesh.corner_face()
    fv = mesh.face_vertices.astype(np.int64)
    deg = np.maximum(np.bincount(he[:, 0], minlength=n) + np.bincount(he[:, 1], minlength=n), 1).astype(np.float64)
    start = mesh.vertices.copy()
    p = start.copy()
    near = projector.nearest_vertex(p, np.asarray(hint, dtype=np.int64))

    def folded(p, near):
        at = surface_normals[near[fv]]
        around = np.zeros((mesh.n_faces, 3))
        np.add.at(around, corner_face, at)
        # smooth ground only: every corner's normal within 60 degrees of their mean (not a tip, a
        # sharp edge or a part thinner than a face, where a face may rightly turn from some of them)
        agree = np.ones(mesh.n_faces)
        np.minimum.at(agree, corner_face, rowdot(at, normalize(around)[corner_face]))
        return (agree > 0.5) & (rowdot(mesh.area_vectors(p), around) < 0.0)

    bad = folded(p, near)
    before = int(bad.sum())
    rings = 0
    for _ in range(max_sweeps):
        if not bad.any():
            break
        move = np.zeros(n, dtype=bool)
        move[fv[bad[corner_face]]] = True
        for _ in range(rings):
            move[he[move[he[:, 0]], 1]] = True
            move[he[move[he[:, 1]], 0]] = True
        move &= ~boundary
        if not move.any():
            break
        idx = np.flatnonzero(move)
        d = _neighbour_mean(he, p, deg)[idx] - p[idx]
        normal = normalize(surface_normals[near[idx]])
        d -= normal * rowdot(normal, d)[:, None]
        moved = p[idx] + d
        if max_shift is not None:
            moved = _within(moved, start[idx], max_shift)
        trial, trial_near = p.copy(), near.copy()
        trial[idx], trial_near[idx] = projector.project(moved, near[idx])
        if cover is not None:
            trial[idx], trial_near[idx] = _keep_cover(p, near, trial, trial_near, idx, *cover)
        trial_bad = folded(trial, trial_near)
        if trial_bad.sum() < bad.sum():
            p, near, bad = trial, trial_near, trial_bad
        elif rings < 2:
            rings += 1
        else:
            break
    return p, (before, int(bad.sum()))


def _keep_cover(p, near, trial, trial_near, idx, points, reach: float):
    """Positions of the moved vertices ``idx``, less the moves that uncover an input point.

    A point of ``points`` within ``reach`` of some vertex of ``p`` must stay
    within ``reach`` of some vertex of ``trial``; where it does not, the moved
    vertex that was nearest it goes back, until none is left uncovered. Only
    the points within ``reach`` of a moved vertex's old place can lose their
    cover (the others keep the unmoved vertex that covers them), so only
    those are checked.
    """
    from knitfab.geometry import _argmin_groups, pairs_within

    moved, moved_near = trial[idx].copy(), trial_near[idx].copy()
    local = points[np.unique(pairs_within(p[idx], points, reach)[1])]
    if not len(local):
        return moved, moved_near
    kept = np.ones(len(idx), dtype=bool)
    for _ in range(len(idx)):
        now = trial.copy()
        now[idx[kept]], now[idx[~kept]] = moved[kept], p[idx[~kept]]
        lost = np.bincount(pairs_within(local, now, reach)[0], minlength=len(local)) == 0
        if not lost.any() or not kept.any():
            break
        # the moved vertices nearest the uncovered points, as they were, go back (every such
        # point had one within reach: an unmoved vertex would still cover it)
        ia, ib, d2 = pairs_within(local[lost], p[idx[kept]], reach)
        best = _argmin_groups(ia, d2, int(lost.sum()))
        back = np.unique(ib[best[best >= 0]])
        if not len(back):
            break
        kept[np.flatnonzero(kept)[back]] = False
    moved[~kept], moved_near[~kept] = p[idx[~kept]], near[idx[~kept]]
    return moved, moved_near


def improve_valence(vertices: np.ndarray, quads: np.ndarray, tri: np.ndarray, boundary: np.ndarray,
                    max_angle_deviation: float = 60.0, max_steps: int = 100000):
    """Rotate edges to make interior valences closer to 4 (quads) without new triangles.

    For an interior edge between two faces, the two faces form a pentagon
    (quad + triangle) or a hexagon (two quads); every other diagonal of that
    polygon splits it into faces of the same sizes. A rotation is applied when
    it lowers the sum of ``|valence - 4|`` over the interior vertices involved
    and the new faces are convex with corners within ``max_angle_deviation``
    of 90 degrees (the edge-rotation move of quad-mesh clean-up, Tarini et al.
    2010; also Stitch Meshing, Section 5.2, "rotate edges"). A work list
    revisits only the edges around vertices whose valence changed.

    Parameters
    ----------
    vertices : (n, 3) float64
    quads : (q, 4) int64
    tri : (t, 3) int64
    boundary : (n,) bool
        Vertices on the open boundary (their valence is not scored).

    Returns
    -------
    quads : (q, 4) int64
    tri : (t, 3) int64
    n_rotations : int
    """
    from collections import deque

    faces = [list(f) for f in quads.tolist()] + [list(f) for f in tri.tolist()]
    alive = [True] * len(faces)
    edge_faces: dict[tuple[int, int], list[int]] = {}
    vf: dict[int, set[int]] = {}
    for fi, f in enumerate(faces):
        for k in range(len(f)):
            a, b = f[k], f[(k + 1) % len(f)]
            edge_faces.setdefault((min(a, b), max(a, b)), []).append(fi)
            vf.setdefault(a, set()).add(fi)
    valence = [0] * len(vertices)
    for a, b in edge_faces:
        valence[a] += 1
        valence[b] += 1
    interior = (~boundary).tolist()

    def cost(v, val):
        return _valence_cost(interior, v, val)

    def promising(e):
        # removing the edge costs its ends a valence each, which only pays off
        # when one of them is above 4 (or on the boundary, where valence is free)
        x, y = e
        fl = edge_faces.get(e)
        if fl is None or len(fl) != 2:
            return False
        if interior[x] and interior[y] and valence[x] <= 4 and valence[y] <= 4:
            return False
        return (interior[x] and valence[x] != 4) or (interior[y] and valence[y] != 4)

    def ring_of(f1, f2, a, b):
        """Boundary of f1 + f2 glued along a-b, starting after the glued edge in f1."""
        p = faces[f1]
        q = faces[f2]
        i = p.index(a)
        if p[(i + 1) % len(p)] != b:  # orient: f1 traverses a -> b
            a, b = b, a
            i = p.index(a)
        ring = [p[(i + 1 + k) % len(p)] for k in range(len(p))]  # b ... a
        j = q.index(a)
        ring += [q[(j + 1 + k) % len(q)] for k in range(len(q) - 2)]
        return ring, a, b

    queue = deque(sorted(e for e in edge_faces if promising(e)))
    queued = set(queue)
    n_rot = 0
    steps = 0
    while queue and steps < max_steps:
        steps += 1
        e = queue.popleft()
        queued.discard(e)
        if not promising(e):
            continue
        f1, f2 = edge_faces[e]
        s1, s2 = len(faces[f1]), len(faces[f2])
        if s1 + s2 not in (7, 8):
            continue
        ring, a, b = ring_of(f1, f2, e[0], e[1])
        m = len(ring)
        if len(set(ring)) != m:
            continue
        # the new diagonal must end at a vertex that wants another edge (valence
        # under 4, or on the boundary), else the rotation cannot pay off
        if not any(not interior[v] or valence[v] < 4 for v in ring if v != a and v != b):
            continue
        best = None
        for i in range(m):
            for size in ((4,) if m == 6 else (3, 4)):
                j = (i + size - 1) % m
                u, w = ring[i], ring[j]
                if {u, w} == {a, b}:
                    continue
                change = {a: -1, b: -1}
                change[u] = change.get(u, 0) + 1
                change[w] = change.get(w, 0) + 1
                delta = 0
                for v, dv in change.items():
                    if dv:
                        delta += cost(v, valence[v] + dv) - cost(v, valence[v])
                if delta >= 0 or (best is not None and delta > best[0][0]):
                    continue
                if (min(u, w), max(u, w)) in edge_faces:
                    continue
                face_a = [ring[(i + k) % m] for k in range(size)]
                face_b = [ring[(j + k) % m] for k in range(m - size + 2)]
                if len(face_b) not in (3, 4):
                    continue
                dev = max(_polygon_deviation(vertices[face_a]), _polygon_deviation(vertices[face_b]))
                if dev > max_angle_deviation:
                    continue
                if best is None or (delta, dev) < best[0]:
                    best = ((delta, dev), face_a, face_b, u, w)
        if best is None:
            continue
        _, face_a, face_b, u, w = best
        for fi in (f1, f2):
            f = faces[fi]
            for k in range(len(f)):
                x, y = f[k], f[(k + 1) % len(f)]
                lst = edge_faces[(min(x, y), max(x, y))]
                lst.remove(fi)
                if not lst:
                    del edge_faces[(min(x, y), max(x, y))]
                vf[x].discard(fi)
            alive[fi] = False
        for f in (face_a, face_b):
            fi = len(faces)
            faces.append(f)
            alive.append(True)
            for k in range(len(f)):
                x, y = f[k], f[(k + 1) % len(f)]
                edge_faces.setdefault((min(x, y), max(x, y)), []).append(fi)
                vf.setdefault(x, set()).add(fi)
        valence[a] -= 1
        valence[b] -= 1
        valence[u] += 1
        valence[w] += 1
        n_rot += 1
        for v in {a, b, u, w}:
            for fi in vf[v]:
                f = faces[fi]
                k = f.index(v)
                for x, y in ((f[k - 1], v), (v, f[(k + 1) % len(f)])):
                    key = (min(x, y), max(x, y))
                    if key not in queued:
                        queue.append(key)
                        queued.add(key)
    live = [f for f, ok in zip(faces, alive) if ok]
    q = np.array([f for f in live if len(f) == 4], dtype=np.int64).reshape(-1, 4)
    t = np.array([f for f in live if len(f) == 3], dtype=np.int64).reshape(-1, 3)
    return q, t, n_rot


def _valence_cost(interior, v: int, val: int) -> int:
    """Deviation of an interior vertex's valence from 4 (boundary valences are free)."""
    return abs(val - 4) if interior[v] else 0


def _editable(quads: np.ndarray, tri: np.ndarray, boundary: np.ndarray):
    """A :class:`_FaceSet` of the faces, the valences, and which vertices are interior (lists)."""
    fs = _FaceSet(quads, tri)
    return fs, fs.valences(len(boundary)), (~boundary).tolist()


class _FaceSet:
    """A small mutable polygon mesh for sequential local edits (lists and dicts)."""

    def __init__(self, quads: np.ndarray, tri: np.ndarray):
        quads = np.asarray(quads, dtype=np.int64).reshape(-1, 4)
        tri = np.asarray(tri, dtype=np.int64).reshape(-1, 3)
        self.faces = quads.tolist() + tri.tolist()
        self.alive = [True] * len(self.faces)
        # directed edge (a, b) -> face, built in one go (the same insertion order as face by face)
        a = np.r_[quads.ravel(), tri.ravel()]
        b = np.r_[np.roll(quads, -1, axis=1).ravel(), np.roll(tri, -1, axis=1).ravel()]
        face = np.r_[np.repeat(np.arange(len(quads)), 4), np.repeat(np.arange(len(tri)) + len(quads), 3)]
        self.half = dict(zip(zip(a.tolist(), b.tolist()), face.tolist()))

    def _link(self, fi, f):
        for k in range(len(f)):
            self.half[(f[k], f[(k + 1) % len(f)])] = fi

    def remove(self, fi):
        f = self.faces[fi]
        for k in range(len(f)):
            del self.half[(f[k], f[(k + 1) % len(f)])]
        self.alive[fi] = False

    def add(self, f):
        fi = len(self.faces)
        self.faces.append(list(f))
        self.alive.append(True)
        self._link(fi, f)
        return fi

    def has_edge(self, a, b):
        return (a, b) in self.half or (b, a) in self.half

    def edge_towards(self, polygon, g):
        """Index k of the first edge ``polygon[k] -> polygon[k + 1]`` whose other side is face g, or None."""
        for k in range(len(polygon)):
            if self.half.get((polygon[(k + 1) % len(polygon)], polygon[k])) == g:
                return k
        return None

    def vertex_faces(self) -> dict[int, set[int]]:
        """The faces around each vertex (of the live faces)."""
        vf: dict[int, set[int]] = {}
        for fi, f in enumerate(self.faces):
            if self.alive[fi]:
                for v in f:
                    if v in vf:
                        vf[v].add(fi)
                    else:
                        vf[v] = {fi}
        return vf

    def neighbours(self, v, vf: dict[int, set[int]]) -> set[int]:
        """The vertices joined to ``v`` by an edge, from ``vf`` (:meth:`vertex_faces`, kept current)."""
        out = set()
        for fi in vf.get(v, ()):
            f = self.faces[fi]
            i = f.index(v)
            out.add(f[(i + 1) % len(f)])
            out.add(f[i - 1])
        return out

    def valences(self, n: int) -> list[int]:
        """Edges at each of ``n`` vertices (every undirected edge counted once)."""
        if not self.half:
            return [0] * n
        ends = np.fromiter(itertools.chain.from_iterable(self.half), dtype=np.int64, count=2 * len(self.half))
        a, b = ends[0::2], ends[1::2]
        key = np.unique(np.minimum(a, b) * n + np.maximum(a, b))
        return np.bincount(np.r_[key // n, key % n], minlength=n).tolist()

    def arrays(self):
        live = [f for f, ok in zip(self.faces, self.alive) if ok]
        q = np.array([f for f in live if len(f) == 4], dtype=np.int64).reshape(-1, 4)
        t = np.array([f for f in live if len(f) == 3], dtype=np.int64).reshape(-1, 3)
        return q, t


def pair_triangles_along_rows(vertices: np.ndarray, quads: np.ndarray, tri: np.ndarray,
                              max_quads: int = 4, max_angle_deviation: float = 60.0,
                              boundary: np.ndarray | None = None):
    """Join two triangles that face each other across a row of quads.

    From each triangle the walk crosses quads through opposite edges (along a
    row of the quad mesh); when it meets another triangle after ``k`` quads,
    the strip of ``k`` quads and two triangles is re-cut into ``k + 1`` quads
    by shifting its rungs by one, if every new quad is convex with corners
    within ``max_angle_deviation`` of 90 degrees. The shift takes an edge from
    two corners at the ends of the strip; it is made only when that does not
    raise the sum of ``|valence - 4|`` over interior vertices (``boundary``
    marks the vertices whose valence is free).

    Returns
    -------
    quads : (q', 4) int64
    tri : (t', 3) int64
    n_pairs : int
    """
    fs = _FaceSet(quads, tri)
    n_tri0 = len(quads)
    n_pairs = 0
    valence = fs.valences(len(vertices))
    interior = ([True] * len(vertices)) if boundary is None else (~boundary).tolist()

    def cost(v, val):
        return _valence_cost(interior, v, val)

    for t1 in range(n_tri0, len(fs.faces)):
        if not fs.alive[t1] or len(fs.faces[t1]) != 3:
            continue
        best = None
        for k in range(3):
            f = fs.faces[t1]
            u, v, a = f[k], f[(k + 1) % 3], f[(k + 2) % 3]
            left, right, strip = [u], [v], []
            cur = fs.half.get((v, u))
            end = None
            for _ in range(max_quads + 1):
                if cur is None or cur == t1:
                    break
                g = fs.faces[cur]
                if len(g) == 3:
                    if strip:
                        i = g.index(right[-1])
                        if g[(i + 1) % 3] == left[-1]:
                            end = (cur, g[(i + 2) % 3])
                    break
                # quad entered through right[-1] -> left[-1]; leave through the opposite edge
                i = g.index(right[-1])
                if g[(i + 1) % 4] != left[-1]:
                    break
                p, q = g[(i + 2) % 4], g[(i + 3) % 4]
                strip.append(cur)
                left.append(p)
                right.append(q)
                cur = fs.half.get((q, p))
            if end is None:
                continue
            t2, b = end
            kq = len(strip)
            ring = [a] + left + [b] + right[::-1]
            if len(set(ring)) != len(ring):
                continue
            L, R = left, right
            options = [
                [[a, L[0], L[1], R[0]]] + [[R[i - 2], L[i - 1], L[i], R[i - 1]] for i in range(2, kq + 1)]
                + [[R[kq - 1], L[kq], b, R[kq]]],
                [[a, L[0], R[1], R[0]]] + [[L[i - 2], L[i - 1], R[i], R[i - 1]] for i in range(2, kq + 1)]
                + [[L[kq - 1], L[kq], b, R[kq]]],
            ]
            chords = [[(L[i], R[i - 1]) for i in range(1, kq + 1)], [(L[i - 1], R[i]) for i in range(1, kq + 1)]]
            # the rungs shift by one: the two end corners that lose their rung lose an edge
            losers = [(L[0], R[kq]), (R[0], L[kq])]
            for new, cut, lose in zip(options, chords, losers):
                if any(fs.has_edge(x, y) for x, y in cut):
                    continue
                gain = sum(cost(v, valence[v] - 1) - cost(v, valence[v]) for v in lose)
                if gain > 0:  # fewer triangles, but more irregular vertices: not worth it
                    continue
                dev = 0.0
                for g in new:  # stop at the first quad that is out of shape
                    dev = max(dev, _polygon_deviation(vertices[g]))
                    if dev > max_angle_deviation:
                        break
                if dev <= max_angle_deviation and (best is None or (gain, kq, dev) < best[0]):
                    best = ((gain, kq, dev), strip, t2, new, lose)
        if best is None:
            continue
        _, strip, t2, new, lose = best
        for fi in strip + [t1, t2]:
            fs.remove(fi)
        for f in new:
            fs.add(f)
        for v in lose:
            valence[v] -= 1
        n_pairs += 1
    q, t = fs.arrays()
    return q, t, n_pairs


def _flat_around(vertices, faces, cos_limit) -> bool:
    """True when the (Newell) normals of ``faces`` all lie within the angle of their mean."""
    normals = []
    for f in faces:
        p = vertices[f]
        n = np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
        length = float(np.linalg.norm(n))
        if length == 0.0:
            return False
        normals.append(n / length)
    normals = np.array(normals)
    mean = normals.sum(axis=0)
    mean /= max(float(np.linalg.norm(mean)), 1e-300)
    return bool((normals @ mean >= cos_limit).all())


def collapse_quad_diagonals(vertices: np.ndarray, quads: np.ndarray, tri: np.ndarray, boundary: np.ndarray,
                            max_angle_deviation: float = 60.0, feature_angle: float = 30.0):
    """Collapse quads across a diagonal where that makes valences closer to 4.

    A quad ``(a, b, c, d)`` whose opposite corners a and c are both
    irregular (typically valence 3) is removed by merging c into a at their
    midpoint: a gets valence ``val(a) + val(c) - 2``, b and d lose one edge
    each (the diagonal collapse of quad-mesh clean-up, Tarini et al. 2010).
    Applied when it lowers the sum of ``|valence - 4|`` over the interior
    vertices involved, the link condition holds (a and c share no neighbour
    but b and d) and the faces around the merged vertex stay convex with
    corners within ``max_angle_deviation`` of 90 degrees. Nothing is merged
    where the faces around a and c turn more than ``feature_angle`` degrees
    from each other (a tip or a ridge would be cut off).

    Returns
    -------
    vertices : (n, 3) float64
        Positions (merged vertices at their midpoints; the removed ones unused).
    quads : (q', 4) int64
    tri : (t', 3) int64
    merged : (k, 2) int64
        ``(kept, removed)`` vertex pairs.
    """
    fs, valence, interior = _editable(quads, tri, boundary)
    vertices = vertices.copy()
    vf = fs.vertex_faces()

    def cost(v, val):
        return _valence_cost(interior, v, val)

    feature_cos = math.cos(math.radians(feature_angle))
    merged = []
    for qi in range(len(quads)):
        if not fs.alive[qi]:
            continue
        f = fs.faces[qi]
        for k in range(2):
            a, b, c, d = f[k], f[k + 1], f[(k + 2) % 4], f[(k + 3) % 4]
            if not (interior[a] and interior[c]) or valence[a] == 4 or valence[c] == 4:
                continue
            before = cost(a, valence[a]) + cost(c, valence[c]) + cost(b, valence[b]) + cost(d, valence[d])
            after = cost(a, valence[a] + valence[c] - 2) + cost(b, valence[b] - 1) + cost(d, valence[d] - 1)
            if after >= before or valence[b] <= 2 or valence[d] <= 2:
                continue
            if fs.neighbours(a, vf) & fs.neighbours(c, vf) != {b, d}:
                continue
            mid = 0.5 * (vertices[a] + vertices[c])
            around = (vf[a] | vf[c]) - {qi}
            # only on flat enough ground: merging across a tip or ridge would cut it off
            if not _flat_around(vertices, [fs.faces[fi] for fi in around] + [f], feature_cos):
                continue
            new_faces = [[a if v == c else v for v in fs.faces[fi]] for fi in around]
            saved = vertices[a].copy()
            vertices[a] = mid
            ok = all(len(set(g)) == len(g) for g in new_faces) and all(
                _polygon_deviation(vertices[g]) <= max_angle_deviation for g in new_faces)
            if not ok:
                vertices[a] = saved
                continue
            fs.remove(qi)
            for fi in around:
                fs.remove(fi)
            vf[a] = set()
            vf[c] = set()
            for v in (b, d):
                vf[v].discard(qi)
            for fi, g in zip(around, new_faces):
                for v in fs.faces[fi]:
                    vf[v].discard(fi)
                nf = fs.add(g)
                for v in g:
                    vf.setdefault(v, set()).add(nf)
            valence[a] = valence[a] + valence[c] - 2
            valence[c] = 0
            valence[b] -= 1
            valence[d] -= 1
            merged.append((a, c))
            break
    q, t = fs.arrays()
    return vertices, q, t, np.array(merged, dtype=np.int64).reshape(-1, 2)


def collapse_short_edges(vertices: np.ndarray, quads: np.ndarray, tri: np.ndarray, boundary: np.ndarray,
                         min_length: float, min_cos: float = 0.5):
    """Collapse the edges shorter than ``min_length``, shortest first, where that keeps a manifold.

    The extraction collapses short edges between cluster centres, where the
    link condition allows; projecting the clusters onto the surface can still
    leave one much shorter than the target (a cluster of a single input
    vertex next to another: on the torus at 410 mm and 4,000 stitches, a
    1.4 mm edge of a 16 mm target, between a sliver triangle and a quad with a
    doublet, which crushed the stitches laid over it). Collapsing edge ab
    merges b into a, at their midpoint (onto the boundary vertex when one of
    them is on the boundary; never two boundary vertices): a triangle on ab
    disappears, a quad on ab becomes a triangle. Applied where the link
    condition holds (a and b share no neighbour but the apexes of their
    triangles), no face would repeat a vertex, and no face around the merged
    vertex turns by more than ``arccos(min_cos)`` or degenerates.

    Returns
    -------
    vertices : (n, 3) float64
        Positions (merged vertices moved; the removed ones unused).
    quads : (q', 4) int64
    tri : (t', 3) int64
    merged : (k, 2) int64
        ``(kept, removed)`` vertex pairs.
    """
    fs, _, interior = _editable(quads, tri, boundary)
    vertices = vertices.copy()
    vf = fs.vertex_faces()
    keys = {(min(a, b), max(a, b)) for a, b in fs.half}
    edges = np.array(sorted(keys), dtype=np.int64).reshape(-1, 2)
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    short = np.flatnonzero(length < min_length)
    order = short[np.argsort(length[short], kind="stable")]

    def normal(points):
        n = np.cross(points, np.roll(points, -1, axis=0)).sum(axis=0)
        return n, float(np.linalg.norm(n))

    merged = []
    for a, b in edges[order].tolist():
        if not fs.has_edge(a, b) or float(np.linalg.norm(vertices[a] - vertices[b])) >= min_length:
            continue
        if not interior[a] and not interior[b]:
            continue
        if not interior[a] or interior[b]:
            keep, gone = a, b
        else:
            keep, gone = b, a
        on_edge = vf[a] & vf[b]
        # a quad with a and b as opposite corners (its diagonal is the edge too: a fold) is pinched
        # away with them, its other two corners joined to the merged vertex as a triangle's apex is
        pinched = {fi for fi in on_edge if len(fs.faces[fi]) == 4 and not _consecutive(fs.faces[fi], a, b)}
        apexes = {v for fi in on_edge if len(fs.faces[fi]) == 3 or fi in pinched for v in fs.faces[fi]} - {a, b}
        if fs.neighbours(a, vf) & fs.neighbours(b, vf) != apexes:
            continue
        spot = 0.5 * (vertices[a] + vertices[b]) if interior[a] and interior[b] else vertices[keep].copy()
        around = sorted(vf[a] | vf[b])
        new_faces, ok = [], True
        for fi in around:
            g = [keep if v == gone else v for v in fs.faces[fi]]
            g = [v for k, v in enumerate(g) if v != g[k - 1]]   # the collapsed edge's two ends are one
            if len(g) < 3 or fi in pinched:
                new_faces.append(None)                          # a triangle on ab, a pinched quad: gone
                continue
            if len(set(g)) != len(g):
                ok = False
                break
            new_faces.append(g)
        if not ok or (pinched and not _manifold_fan(keep, [g for g in new_faces if g is not None],
                                                    interior[keep])):
            continue
        saved = vertices[keep].copy()
        for fi, g in zip(around, new_faces):
            if g is None:
                continue
            n0, l0 = normal(vertices[fs.faces[fi]])
            vertices[keep] = spot
            n1, l1 = normal(vertices[g])
            vertices[keep] = saved
            if l1 <= 1e-12 * max(l0, 1e-300) or float(n0 @ n1) < min_cos * l0 * l1:
                ok = False
                break
        if not ok:
            continue
        vertices[keep] = spot
        for fi in around:
            for v in fs.faces[fi]:
                vf[v].discard(fi)
            fs.remove(fi)
        for g in new_faces:
            if g is not None:
                nf = fs.add(g)
                for v in g:
                    vf.setdefault(v, set()).add(nf)
        vf[gone] = set()
        merged.append((keep, gone))
    q, t = fs.arrays()
    return vertices, q, t, np.array(merged, dtype=np.int64).reshape(-1, 2)


def _consecutive(face, a, b) -> bool:
    """Whether a and b are neighbouring corners of the polygon."""
    i, j = face.index(a), face.index(b)
    return (i - j) % len(face) in (1, len(face) - 1)


def _manifold_fan(v, faces, interior: bool) -> bool:
    """Whether the polygons around v make one fan: one polygon on each side of every edge at v (one only
    at the two ends of a boundary vertex's fan), all in a single cycle around v (a single strip at a
    boundary vertex). With no polygon left at v there is nothing to check."""
    step, ends = {}, set()      # per polygon at v: the corner before v -> the corner after it
    for f in faces:
        i = f.index(v)
        before, after = f[i - 1], f[(i + 1) % len(f)]
        if before in step or after in ends:
            return False
        step[before] = after
        ends.add(after)
    if not step:
        return True
    starts = [u for u in step if u not in ends]
    if len(starts) != (0 if interior else 1):
        return False
    first = u = starts[0] if starts else next(iter(step))
    count = 0
    while u in step and count <= len(step):
        u, count = step[u], count + 1
        if u == first:
            break
    return count == len(step)


def remove_doublets(vertices: np.ndarray, quads: np.ndarray, tri: np.ndarray, boundary: np.ndarray,
                    max_angle_deviation: float = 60.0, max_distance: float = np.inf):
    """Dissolve interior vertices of valence 2 (doublets) into the face their two faces make.

    A doublet ``v`` between faces ``(v, a, x, b)`` and ``(v, b, y, a)``
    leaves the quad ``(a, x, b, y)`` (a triangle when one of the two faces
    is one); ``a`` and ``b`` lose an edge each. Applied where that does not
    raise the number of irregular interior vertices (the doublet collapse of
    quad-mesh clean-up, Tarini et al. 2010), the face left is convex with
    corners within ``max_angle_deviation`` of 90 degrees (any convex
    triangle), and ``v`` stands within ``max_distance`` of its plane (a
    doublet on a tip holds the tip up; one beside the face, in its plane,
    folds the two faces over each other).

    Returns
    -------
    quads : (q', 4) int64
    tri : (t', 3) int64
    n_removed : int
    """
    fs, valence, interior = _editable(quads, tri, boundary)
    vf = fs.vertex_faces()

    def irregular(v, val):
        return int(interior[v] and val != 4)

    work = [v for v in range(len(vertices)) if interior[v] and valence[v] == 2]
    removed = 0
    while work:
        v = work.pop()
        around = sorted(fi for fi in vf.get(v, ()) if fs.alive[fi])
        if valence[v] != 2 or len(around) != 2:
            continue
        f1, f2 = (fs.faces[fi] for fi in around)
        if len(f1) + len(f2) < 7:
            continue
        i = f1.index(v)
        f1 = f1[i:] + f1[:i]
        j = f2.index(v)
        f2 = f2[j:] + f2[:j]
        a, b = f1[1], f1[-1]
        if f2[1] != b or f2[-1] != a:
            f1, f2 = f2, f1
            a, b = f1[1], f1[-1]
            if f2[1] != b or f2[-1] != a:
                continue
        face = f1[1:] + f2[2:-1]
        if len(set(face)) != len(face):
            continue
        change = irregular(a, valence[a] - 1) + irregular(b, valence[b] - 1) \
            - irregular(a, valence[a]) - irregular(b, valence[b]) - 1
        if change > 0:
            continue
        if len(face) == 4 and _polygon_deviation(vertices[face]) > max_angle_deviation:
            continue
        # how far v stands off the face: its height over the face's plane (a doublet beside the
        # face, in its plane, is a fold of the two faces over each other, to be undone as well)
        corners = vertices[face]
        normal = np.cross(corners, np.roll(corners, -1, axis=0)).sum(axis=0)
        size = float(np.linalg.norm(normal))
        if size == 0.0 or abs(float((vertices[v] - corners.mean(axis=0)) @ normal)) > max_distance * size:
            continue
        for fi in around:
            fs.remove(fi)
        nf = fs.add(face)
        for x in face:
            vf[x].add(nf)
        valence[a] -= 1
        valence[b] -= 1
        valence[v] = 0
        removed += 1
        work.extend(x for x in (a, b) if interior[x] and valence[x] == 2)
    q, t = fs.arrays()
    return q, t, removed


#: triangles tried as partners of one triangle, nearest first
PATH_TRIES = 6


def pair_triangles_along_paths(vertices: np.ndarray, quads: np.ndarray, tri: np.ndarray, boundary: np.ndarray,
                               max_quads: int = 5, max_angle_deviation: float = 60.0,
                               max_length: float = np.inf):
    """Join two triangles through a path of quads that may turn.

    A triangle next to a quad makes a pentagon, which splits into a triangle
    and a quad in five ways; re-splitting it so that the triangle lies on
    the pentagon's far side walks the triangle one face along a path (the
    T-junction walk of quad-mesh clean-up). From each triangle a breadth-first
    search over quads finds the nearest other triangles within ``max_quads``
    quads; the first triangle is walked along the path to the second (each
    step has two choices: the triangle on the left or the right end of the
    exit edge) and the two become a quad. A path is taken when every new
    face is convex with corners within ``max_angle_deviation`` of 90
    degrees, no new edge is longer than ``max_length`` or duplicates one,
    and neither the sum of ``|valence - 4|`` nor the number of irregular
    interior vertices goes up (``boundary`` vertices are free).

    Returns
    -------
    quads : (q', 4) int64
    tri : (t', 3) int64
    n_pairs : int
    """
    from collections import deque

    fs, valence, interior = _editable(quads, tri, boundary)

    def across(f, a, b):
        """The face on the other side of edge a -> b of face f."""
        return fs.half.get((b, a))

    def walk(path):
        """Best re-cut of path [t, q1, .., qk, t2]: (score, new faces, valence changes) or None."""
        best = None

        def step(k, current, made, change, added):
            nonlocal best
            if k == len(path) - 1:
                # merge the walked triangle with the last one
                g = path[-1]
                i = fs.edge_towards(current, g)
                if i is None:
                    return
                x0, x1, x2 = current[i], current[(i + 1) % 3], current[(i + 2) % 3]
                t2 = fs.faces[g]
                y = [v for v in t2 if v != x0 and v != x1][0]
                quad = [x1, x2, x0, y]
                if len(set(quad)) != 4:
                    return
                dev = _polygon_deviation(vertices[quad])
                if dev > max_angle_deviation:
                    return
                ch = dict(change)
                ch[x0] = ch.get(x0, 0) - 1
                ch[x1] = ch.get(x1, 0) - 1
                d_cost = d_irr = 0
                for v, dv in ch.items():
                    if dv and interior[v]:
                        d_cost += abs(valence[v] + dv - 4) - abs(valence[v] - 4)
                        d_irr += int(valence[v] + dv != 4) - int(valence[v] != 4)
                if d_cost > 0 or d_irr > 0:
                    return
                worst = max([dev] + [m[1] for m in made])
                key = (d_irr, d_cost, worst)
                if best is None or key < best[0]:
                    best = (key, [m[0] for m in made] + [quad], ch)
                return
            q = path[k]
            i = fs.edge_towards(current, q)
            if i is None:
                return
            x0, x1, x2 = current[i], current[(i + 1) % 3], current[(i + 2) % 3]
            qf = fs.faces[q]
            j = qf.index(x1)
            if qf[(j + 1) % 4] != x0:
                return
            ring = [x1, x2, x0, qf[(j + 2) % 4], qf[(j + 3) % 4]]
            if len(set(ring)) != 5:
                return
            out = fs.edge_towards(qf, path[k + 1])
            if out is None:
                return
            e = ring.index(qf[out])
            if ring[(e + 1) % 5] != qf[(out + 1) % 4]:
                return
            for s in ((e - 1) % 5, e):
                triangle = [ring[s], ring[(s + 1) % 5], ring[(s + 2) % 5]]
                quad = [ring[(s + 2) % 5], ring[(s + 3) % 5], ring[(s + 4) % 5], ring[s]]
                u, w = ring[s], ring[(s + 2) % 5]
                key = (min(u, w), max(u, w))
                if {u, w} == {x0, x1} or fs.has_edge(u, w) or key in added:
                    continue
                if math.dist(vertices[u], vertices[w]) > max_length:
                    continue
                dev = _polygon_deviation(vertices[quad])
                if dev > max_angle_deviation:
                    continue
                ch = dict(change)
                for v, dv in ((x0, -1), (x1, -1), (u, 1), (w, 1)):
                    ch[v] = ch.get(v, 0) + dv
                step(k + 1, triangle, made + [(quad, dev)], ch, added | {key})

        step(1, fs.faces[path[0]], [], {}, frozenset())
        return best

    n_pairs = 0
    for t in range(len(quads), len(fs.faces)):
        if not fs.alive[t] or len(fs.faces[t]) != 3:
            continue
        # breadth-first over quads; each triangle met is tried as soon as it is found
        parent = {t: None}
        depth = {t: 0}
        queue = deque([t])
        tries = 0
        done = False
        while queue and not done and tries < PATH_TRIES:
            f = queue.popleft()
            p = fs.faces[f]
            for k in range(len(p)):
                g = across(f, p[k], p[(k + 1) % len(p)])
                if g is None or g in parent:
                    continue
                parent[g] = f
                depth[g] = depth[f] + 1
                if len(fs.faces[g]) != 3:
                    if depth[g] <= max_quads:
                        queue.append(g)
                    continue
                if depth[g] < 2:
                    continue
                tries += 1
                path = [g]
                while path[-1] != t:
                    path.append(parent[path[-1]])
                path = path[::-1]
                found = walk(path)
                if found is None:
                    if tries >= PATH_TRIES:
                        break
                    continue
                for face in path:
                    fs.remove(face)
                for face in found[1]:
                    fs.add(face)
                for v, dv in found[2].items():
                    valence[v] += dv
                n_pairs += 1
                done = True
                break
    q, t = fs.arrays()
    return q, t, n_pairs
