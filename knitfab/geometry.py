"""Small vectorised geometry kernels shared by the stages.

Every function works on stacked arrays: ``(n, 3)`` float64 points or vectors.
"""

from __future__ import annotations

import numpy as np

from knitfab.mesh import TriMesh


def normalize(v: np.ndarray, eps: float = 1e-300) -> np.ndarray:
    """Rows of ``v`` scaled to unit length (zero rows stay zero)."""
    length = np.sqrt(np.einsum("ij,ij->i", v, v))
    return v / np.maximum(length, eps)[:, None]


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
    """Moves points onto a triangle surface (and its open boundary).

    The candidates for a point are the triangles around its nearest surface
    vertex (and that vertex's neighbours), so a projected point always lies
    on the surface; it is the exact closest point whenever the closest point
    lies in that neighbourhood, which holds for points near the surface
    relative to its edge length.

    Parameters
    ----------
    mesh : TriMesh
    rings : int
        Neighbourhood of the nearest vertex searched (1: its triangles; 2: also
        the triangles of its neighbours).
    """

    def __init__(self, mesh: TriMesh, rings: int = 1):
        from scipy.spatial import cKDTree
        import scipy.sparse as sp

        self.mesh = mesh
        v, f = mesh.vertices, mesh.faces.astype(np.int64)
        n, m = len(v), len(f)
        self._tree = cKDTree(v)
        vf = sp.csr_matrix((np.ones(3 * m, dtype=np.int8), (f.ravel(), np.repeat(np.arange(m), 3))), shape=(n, m))
        if rings >= 2:
            vv = (vf @ vf.T).astype(bool).astype(np.int8)
            vf = (vv @ vf).astype(bool).tocsr()
        self._vf = vf.tocsr()
        self._vf.sort_indices()
        # open boundary
        a = f.ravel()
        b = np.roll(f, -1, axis=1).ravel()
        key = np.minimum(a, b) * n + np.maximum(a, b)
        uniq, counts = np.unique(key, return_counts=True)
        bkey = uniq[counts == 1]
        self.boundary_edges = np.stack([bkey // n, bkey % n], axis=1)
        if len(self.boundary_edges):
            bv = np.unique(self.boundary_edges)
            self._btree = cKDTree(v[bv])
            self._bverts = bv
            nb = len(self.boundary_edges)
            ve = sp.csr_matrix((np.ones(2 * nb, dtype=np.int8),
                                (self.boundary_edges.ravel(), np.repeat(np.arange(nb), 2))), shape=(n, nb))
            vv = (ve @ ve.T).astype(bool).astype(np.int8)
            self._ve = (vv @ ve).astype(bool).tocsr()
            self._ve.sort_indices()

    def _candidates(self, near, incidence):
        start = incidence.indptr[near]
        count = incidence.indptr[near + 1] - start
        owner = np.repeat(np.arange(len(near)), count)
        offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        return owner, incidence.indices[np.repeat(start, count) + offset]

    def project(self, points: np.ndarray) -> np.ndarray:
        """(k, 3) points -> (k, 3) closest points on the surface."""
        _, near = self._tree.query(points)
        owner, face = self._candidates(near, self._vf)
        v, f = self.mesh.vertices, self.mesh.faces
        q = closest_point_on_triangles(points[owner], v[f[face, 0]], v[f[face, 1]], v[f[face, 2]])
        return _closest_per_owner(points, owner, q)

    def project_boundary(self, points: np.ndarray) -> np.ndarray:
        """(k, 3) points -> (k, 3) closest points on the open boundary (points unchanged if none)."""
        if len(self.boundary_edges) == 0:
            return points.copy()
        _, near = self._btree.query(points)
        owner, edge = self._candidates(self._bverts[near], self._ve)
        v, e = self.mesh.vertices, self.boundary_edges
        q = closest_point_on_segments(points[owner], v[e[edge, 0]], v[e[edge, 1]])
        return _closest_per_owner(points, owner, q)


def _closest_per_owner(points, owner, q):
    """For ``owner`` grouped in ascending runs, the candidate ``q`` nearest each point."""
    d = np.einsum("ij,ij->i", q - points[owner], q - points[owner])
    out = points.copy()
    if len(owner) == 0:
        return out
    starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    best = np.minimum.reduceat(d, starts)
    hit = np.flatnonzero(d <= best[np.searchsorted(starts, np.arange(len(d)), side="right") - 1])
    first = hit[np.r_[True, owner[hit][1:] != owner[hit][:-1]]]
    out[owner[first]] = q[first]
    return out
