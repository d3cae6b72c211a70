"""Small vectorised geometry kernels shared by the stages.

Every function works on stacked arrays: ``(n, 3)`` float64 points or vectors.
"""

from __future__ import annotations

import itertools

import numpy as np

from knitfab.mesh import TriMesh


def normalize(v: np.ndarray, eps: float = 1e-300) -> np.ndarray:
    """Rows of ``v`` scaled to unit length (zero rows stay zero)."""
    length = np.sqrt(np.einsum("ij,ij->i", v, v))
    return v / np.maximum(length, eps)[:, None]


def loop_length(ring: np.ndarray) -> float:
    """Length in mm of the closed polygon through the (k, 3) points ``ring`` (last back to first)."""
    return float(np.linalg.norm(ring - np.roll(ring, -1, axis=0), axis=1).sum())


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) row-wise dot products of two (n, 3) arrays."""
    return np.einsum("ij,ij->i", a, b)


def vertex_normals_and_areas(mesh: TriMesh) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted vertex normals and barycentric dual areas.

    Returns
    -------
    normals : (n, 3) float64
        Unit normals (area-weighted average of incident face normals).
    areas : (n,) float64
        A third of the area of the incident triangles, mm^2.
    """
    fn = mesh.face_normals(normalized=False)  # 2 x area x unit normal
    n = mesh.n_vertices
    normals = np.zeros((n, 3))
    for k in range(3):
        np.add.at(normals, mesh.faces[:, k], fn)
    face_area = 0.5 * np.linalg.norm(fn, axis=1)
    areas = np.bincount(mesh.faces.ravel(), weights=np.repeat(face_area / 3.0, 3), minlength=n)
    bad = np.linalg.norm(normals, axis=1) < 1e-30
    if bad.any():
        normals[bad] = [0.0, 0.0, 1.0]
    return normalize(normals), areas


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An arbitrary orthonormal tangent basis (t1, t2) for each unit normal."""
    axis = np.zeros_like(normals)
    idx = np.argmin(np.abs(normals), axis=1)
    axis[np.arange(len(normals)), idx] = 1.0
    t1 = normalize(np.cross(normals, axis))
    t2 = np.cross(normals, t1)
    return t1, t2


def rotate_between(v: np.ndarray, n_from: np.ndarray, n_to: np.ndarray) -> np.ndarray:
    """Apply to each ``v`` the minimal rotation taking unit ``n_from`` to unit ``n_to``.

    Rodrigues' formula without normalising the axis; nearly opposite normals are
    handled by clamping (the rotation is then ill-defined anyway).
    """
    c = rowdot(n_from, n_to)
    a = np.cross(n_from, n_to)
    scale = 1.0 / np.maximum(1.0 + c, 1e-6)
    return (c[:, None] * v + np.cross(a, v) + a * (rowdot(a, v) * scale)[:, None])


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point to each ``p`` on triangle ``(a, b, c)`` (all (k, 3)).

    Notes
    -----
    The Voronoi-region method of Ericson, Real-Time Collision Detection, 5.1.5,
    evaluated for all regions at once and selected with masks.
    """
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = rowdot(ab, ap)
    d2 = rowdot(ac, ap)
    bp = p - b
    d3 = rowdot(ab, bp)
    d4 = rowdot(ac, bp)
    cp = p - c
    d5 = rowdot(ab, cp)
    d6 = rowdot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    denom = np.where(np.abs(denom) < 1e-300, 1e-300, denom)
    v = vb / denom
    w = vc / denom
    out = a + ab * v[:, None] + ac * w[:, None]
    # edge regions (later assignments take precedence over earlier ones in reverse order of Ericson's tests)
    with np.errstate(divide="ignore", invalid="ignore"):
        # edge BC
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        if m.any():
            t = (d4 - d3)[m] / ((d4 - d3)[m] + (d5 - d6)[m])
            out[m] = b[m] + (c[m] - b[m]) * np.nan_to_num(t)[:, None]
        # edge AC
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        if m.any():
            t = d2[m] / (d2[m] - d6[m])
            out[m] = a[m] + ac[m] * np.nan_to_num(t)[:, None]
        # vertex C, then edge AB (Ericson's tests run A, B, AB, C, AC, BC: assign in reverse)
        m = (d6 >= 0) & (d5 <= d6)
        out[m] = c[m]
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        if m.any():
            t = d1[m] / (d1[m] - d3[m])
            out[m] = a[m] + ab[m] * np.nan_to_num(t)[:, None]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    return out


def closest_point_on_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closest point to each ``p`` on segment ``(a, b)`` (all (k, 3))."""
    ab = b - a
    t = rowdot(p - a, ab) / np.maximum(rowdot(ab, ab), 1e-300)
    return a + ab * np.clip(t, 0.0, 1.0)[:, None]


class SurfaceProjector:
    """Moves points onto a triangle surface (and onto its open boundary).

    For each point the nearest surface vertex is found (by walking the vertex
    graph from a hint, or with a k-d tree when no hint is given), and the point
    goes to the closest point of the triangles around that vertex (its
    ``rings``-ring). A projected point therefore always lies on the surface;
    it is the exact closest point whenever that lies in the searched
    neighbourhood, as it does for points near the surface relative to its
    edge length.

    Parameters
    ----------
    mesh : TriMesh
    rings : int
        1: the triangles at the nearest vertex; 2: also those at its neighbours.
    """

    def __init__(self, mesh: TriMesh, rings: int = 1):
        from knitfab.graph import csr

        self.mesh = mesh
        self.rings = rings
        v, f = mesh.vertices, mesh.faces.astype(np.int64)
        n, m = len(v), len(f)
        self._vf = csr(n, f.ravel(), np.repeat(np.arange(m), 3))[:2]
        a = f.ravel()
        b = np.roll(f, -1, axis=1).ravel()
        self._vv = csr(n, np.r_[a, b], np.r_[b, a])[:2]
        key = np.minimum(a, b) * n + np.maximum(a, b)
        uniq, counts = np.unique(key, return_counts=True)
        bkey = uniq[counts == 1]
        self.boundary_edges = np.stack([bkey // n, bkey % n], axis=1)
        self.boundary_vertex = np.zeros(n, dtype=bool)
        self.boundary_vertex[self.boundary_edges.ravel()] = True
        nb = len(self.boundary_edges)
        be = self.boundary_edges
        self._ve = csr(n, be.ravel(), np.repeat(np.arange(nb), 2))[:2]
        self._bvv = csr(n, np.r_[be[:, 0], be[:, 1]], np.r_[be[:, 1], be[:, 0]])[:2]
        self._tree = None

    def nearest_vertex(self, points: np.ndarray, hint: np.ndarray | None = None, *, boundary: bool = False):
        """(k,) index of the surface (or boundary) vertex nearest each point.

        With ``hint`` (a vertex near each point; a boundary vertex when
        ``boundary``) the vertex graph is walked downhill from it, which finds
        the nearest vertex of the connected neighbourhood; without it a k-d
        tree is used.
        """
        v = self.mesh.vertices
        if hint is None:
            if boundary:
                from scipy.spatial import cKDTree

                bv = np.flatnonzero(self.boundary_vertex)
                return bv[cKDTree(v[bv]).query(points)[1]]
            if self._tree is None:
                from scipy.spatial import cKDTree

                self._tree = cKDTree(v)
            return self._tree.query(points)[1]
        from knitfab.graph import gather_rows

        indptr, indices = self._bvv if boundary else self._vv
        current = np.asarray(hint, dtype=np.int64).copy()
        active = np.arange(len(points))  # points whose walk may still go on
        for _ in range(64):
            at, pts = current[active], points[active]
            owner, nb, _ = gather_rows(indptr, indices, at)
            d_nb = np.einsum("ij,ij->i", v[nb] - pts[owner], v[nb] - pts[owner])
            d_cur = np.einsum("ij,ij->i", v[at] - pts, v[at] - pts)
            best = _argmin_groups(owner, d_nb, len(active))
            better = best >= 0
            better[better] = d_nb[best[better]] < d_cur[better]
            if not better.any():
                break
            current[active[better]] = nb[best[better]]
            active = active[better]
        return current

    def _around(self, near, incidence):
        from knitfab.graph import gather_rows

        if self.rings >= 2:
            owner, nb, _ = gather_rows(*self._vv, near)
            owners = np.r_[np.arange(len(near)), owner]
            verts = np.r_[near, nb]
            o2, item, _ = gather_rows(*incidence, verts)
            order = np.argsort(owners[o2], kind="stable")
            return owners[o2][order], item[order]
        owner, item, _ = gather_rows(*incidence, near)
        return owner, item

    def project(self, points: np.ndarray, hint: np.ndarray | None = None):
        """Closest points on the surface.

        Returns
        -------
        projected : (k, 3) float64
        nearest : (k,) int64
            The nearest vertex of each point (a good hint for the next call).
        """
        near = self.nearest_vertex(points, hint)
        owner, face = self._around(near, self._vf)
        v, f = self.mesh.vertices, self.mesh.faces
        q = closest_point_on_triangles(points[owner], v[f[face, 0]], v[f[face, 1]], v[f[face, 2]])
        return closest_per_owner(points, owner, q), near

    def project_boundary(self, points: np.ndarray, hint: np.ndarray | None = None):
        """Closest points on the open boundary (points unchanged if there is none).

        Returns
        -------
        projected : (k, 3) float64
        nearest : (k,) int64
            The nearest boundary vertex of each point.
        """
        if len(self.boundary_edges) == 0:
            return points.copy(), np.zeros(len(points), dtype=np.int64)
        near = self.nearest_vertex(points, hint, boundary=True)
        from knitfab.graph import gather_rows

        owner, edge, _ = gather_rows(*self._ve, near)
        v, e = self.mesh.vertices, self.boundary_edges
        q = closest_point_on_segments(points[owner], v[e[edge, 0]], v[e[edge, 1]])
        return closest_per_owner(points, owner, q), near


def _argmin_groups(owner, value, n):
    """Per group of ascending ``owner`` runs, the index of the smallest value (-1 for empty groups)."""
    out = np.full(n, -1, dtype=np.int64)
    if len(owner) == 0:
        return out
    starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    run = np.cumsum(np.r_[False, owner[1:] != owner[:-1]])
    best = np.minimum.reduceat(value, starts)
    hit = np.flatnonzero(value <= best[run])
    first = hit[np.r_[True, run[hit][1:] != run[hit][:-1]]]
    out[owner[first]] = first
    return out


def pairs_within(a: np.ndarray, b: np.ndarray, r: float):
    """Every pair of points of ``a`` and ``b`` at most ``r`` apart.

    A uniform grid of cells at least ``r`` wide over ``b``, searched in the 27
    cells around each point of ``a``; plain numpy, so a stage that needs a
    few neighbour queries does not pay scipy.spatial's import (about 0.3 s).

    Parameters
    ----------
    a : (k, 3) float64
    b : (m, 3) float64
    r : float
        Largest distance, > 0.

    Returns
    -------
    ia, ib : (p,) int64
        The pairs, in ascending ``ia``.
    d2 : (p,) float64
        Their squared distances.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    empty = np.zeros(0, dtype=np.int64)
    if not len(a) or not len(b):
        return empty, empty.copy(), np.zeros(0)
    lo = np.minimum(a.min(axis=0), b.min(axis=0))
    extent = float(np.max(np.maximum(a.max(axis=0), b.max(axis=0)) - lo))
    cell = max(float(r), extent / 2**20)  # at most 2^20 cells a side: the keys fit in int64
    ca = np.floor((a - lo) / cell).astype(np.int64) + 1
    cb = np.floor((b - lo) / cell).astype(np.int64) + 1
    dims = np.maximum(ca.max(axis=0), cb.max(axis=0)) + 2

    def key(c):
        return (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]

    kb = key(cb)
    order = np.argsort(kb, kind="stable")
    sorted_keys = kb[order]
    ia, ib = [], []
    for offset in itertools.product((-1, 0, 1), repeat=3):
        k = key(ca + np.asarray(offset))
        first = np.searchsorted(sorted_keys, k, side="left")
        count = np.searchsorted(sorted_keys, k, side="right") - first
        total = int(count.sum())
        if not total:
            continue
        owner = np.repeat(np.arange(len(a)), count)
        at = np.arange(total) - np.repeat(np.cumsum(count) - count - first, count)
        ia.append(owner)
        ib.append(order[at])
    if not ia:
        return empty, empty.copy(), np.zeros(0)
    ia, ib = np.concatenate(ia), np.concatenate(ib)
    d = a[ia] - b[ib]
    d2 = np.einsum("ij,ij->i", d, d)
    keep = d2 <= float(r) * float(r)
    ia, ib, d2 = ia[keep], ib[keep], d2[keep]
    by_a = np.argsort(ia, kind="stable")
    return ia[by_a], ib[by_a], d2[by_a]


def closest_per_owner(points: np.ndarray, owner: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Per point, the nearest of its candidate points.

    Parameters
    ----------
    points : (k, 3) float64
    owner : (c,) int
        The point each candidate belongs to, in ascending runs.
    q : (c, 3) float64
        Candidates.

    Returns
    -------
    (k, 3) float64
        The nearest candidate of each point (the point itself if it has none).
    """
    d = np.einsum("ij,ij->i", q - points[owner], q - points[owner])
    out = points.copy()
    best = _argmin_groups(owner, d, len(points))
    has = best >= 0
    out[has] = q[best[has]]
    return out


class SectionGirth:
    """How far round a closed surface is at a point: the shortest loop of the surface's sections by
    planes through the point that contain its normal (a tube's circumference, where the point lies on
    a tube; a post's perimeter; far more on a broad part).

    Parameters
    ----------
    mesh : TriMesh
        A manifold triangle surface.
    """

    def __init__(self, mesh: TriMesh):
        from knitfab.topology import edge_topology

        self.vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self.faces = np.asarray(mesh.faces, dtype=np.int64)
        topo = edge_topology(mesh)
        self.face_edges = topo.halfedge_edge.reshape(-1, 3).astype(np.int64)
        self.edges = topo.edges.astype(np.int64)
        # the (up to) two faces of each edge, -1 for none
        order = np.argsort(topo.halfedge_edge, kind="stable")
        edge = topo.halfedge_edge[order]
        first = np.r_[True, edge[1:] != edge[:-1]]
        self.edge_faces = np.full((len(self.edges), 2), -1, dtype=np.int64)
        self.edge_faces[edge[first], 0] = order[first] // 3
        self.edge_faces[edge[~first], 1] = order[~first] // 3
        corners = self.vertices[self.faces]
        self._centres = corners.mean(axis=1)
        self._radii = np.linalg.norm(corners - self._centres[:, None], axis=2).max(axis=1)

    def around(self, points: np.ndarray, normals: np.ndarray, reach: float, planes: int = 12) -> np.ndarray:
        """(k,) The girth at each surface point, mm: the shortest closed section loop through it among
        ``planes`` planes that contain its normal, counting only loops that stay within ``reach`` of
        the point (inf where none does; a loop of length L lies within L / 2 of any of its points)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        normals = normalize(np.asarray(normals, dtype=np.float64).reshape(-1, 3))
        t1, t2 = tangent_frames(normals)
        out = np.full(len(points), np.inf)
        angles = np.linspace(0.0, np.pi, planes, endpoint=False)
        slot = np.full(len(self.faces), -1, dtype=np.int64)
        for k, p in enumerate(points):
            # the faces that come within reach (a face may be far larger than the reach)
            crop = np.flatnonzero(np.linalg.norm(self._centres - p, axis=1) <= reach + self._radii)
            tri = self.vertices[self.faces[crop]]
            q = closest_point_on_triangles(np.broadcast_to(p, (len(crop), 3)), tri[:, 0], tri[:, 1], tri[:, 2])
            crop = crop[np.einsum("ij,ij->i", q - p, q - p) <= reach * reach]
            if not len(crop):
                continue
            used, local = np.unique(self.face_edges[crop], return_inverse=True)
            cedges = local.reshape(-1, 3)            # the crop's faces' edges, numbered within the crop
            ends = self.vertices[self.edges[used]]   # (e, 2, 3)
            # the crop's faces on each side of its edges (-1: none, or outside the crop)
            slot[crop] = np.arange(len(crop))
            sides = self.edge_faces[used]
            sides = np.where(sides >= 0, slot[np.maximum(sides, 0)], -1)
            slot[crop] = -1
            side_ = sides.tolist()
            for angle in angles:
                d = np.cos(angle) * t1[k] + np.sin(angle) * t2[k]
                s = (ends - p) @ d
                s[s == 0.0] = 1e-12
                cut = (s[:, 0] > 0) != (s[:, 1] > 0)
                w = s[:, 0] / np.where(cut, s[:, 0] - s[:, 1], 1.0)
                point = ends[:, 0] + w[:, None] * (ends[:, 1] - ends[:, 0])
                crossed = cut[cedges]
                two = np.flatnonzero(crossed.sum(axis=1) == 2)
                if not len(two):
                    continue
                fe = cedges[two][crossed[two]].reshape(-1, 2)
                q = closest_point_on_segments(np.broadcast_to(p, (len(two), 3)), point[fe[:, 0]], point[fe[:, 1]])
                start = int(np.argmin(np.einsum("ij,ij->i", q - p, q - p)))
                seg = np.linalg.norm(point[fe[:, 0]] - point[fe[:, 1]], axis=1).tolist()
                at_ = dict(zip(two.tolist(), range(len(two))))
                fe_ = fe.tolist()
                first = int(two[start])
                length, face, edge, closed = seg[start], first, int(fe[start, 1]), False
                for _ in range(len(two)):
                    f0, f1 = side_[edge]
                    nxt = f1 if f0 == face else f0
                    if nxt not in at_:
                        break   # the loop leaves the reach (or meets the surface's boundary)
                    if nxt == first:
                        closed = True
                        break
                    i = at_[nxt]
                    e0, e1 = fe_[i]
                    edge = e1 if e0 == edge else e0
                    length += seg[i]
                    face = nxt
                    if length >= out[k]:
                        break
                if closed:
                    out[k] = min(out[k], length)
        return out
