"""Split long edges so that the fields are sampled finely enough."""

from __future__ import annotations

import numpy as np

from knitfab.mesh import TriMesh
from knitfab.topology import edge_topology

#: two triangles count as coplanar when their unit normals' dot product is at least this
COPLANAR_COS = 1.0 - 1e-10
#: rounds of coplanar flips before each bisection pass (later passes go on with what is left)
FLIP_ROUNDS = 1
#: only pairs with a needle are flipped: a triangle whose longest edge squared is more
#: than this many times twice its area (3.5 for the triangles bisection makes of an
#: equilateral one; flipping those too changes organic meshes for the worse downstream)
NEEDLE_ASPECT = 6.0


def split_long_edges(mesh: TriMesh, max_length: float, max_passes: int = 40) -> TriMesh:
    """Split every edge longer than ``max_length`` at its midpoint.

    Each pass bisects, in parallel, the edges that are longer than
    ``max_length`` and the longest edge of a triangle next to them (longest-edge
    bisection with red-green completion of the triangles that get several
    split edges).

    Parameters
    ----------
    mesh : TriMesh
        Manifold triangle mesh.
    max_length : float
        Longest edge allowed in the result, mm.
    max_passes : int
        Caps the number of passes (each bisects the current longest edges).

    Returns
    -------
    TriMesh
        A refinement of ``mesh`` (same surface, same orientation).

    Notes
    -----
    Bisection alone turns a needle (a long triangle with one short side, as
    CAD tessellations and cylinder strips have) into three needles of half
    the length every two passes, about ``1.5 ** k`` times the points a strip
    needs after ``k`` halvings. So before every pass, coplanar pairs with a
    needle (``NEEDLE_ASPECT``) are flipped towards Delaunay
    (:func:`flip_coplanar`), which changes no point of the surface and turns
    the needles' children into a strip. Well-shaped inputs are refined as by
    bisection alone.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    for _ in range(max_passes):
        n = len(vertices)
        faces = _flip_needles(vertices, faces)
        topo = edge_topology(TriMesh(vertices, faces))
        edges, face_edge = topo.edges.astype(np.int64), topo.halfedge_edge.reshape(-1, 3)
        length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
        # split only edges that are the longest of a triangle they bound: a
        # sliver then gets bisected along its length instead of quartered
        longest = np.zeros(len(edges), dtype=bool)
        longest[face_edge[np.arange(len(faces)), np.argmax(length[face_edge], axis=1)]] = True
        long_mask = (length > max_length) & longest
        if not long_mask.any():
            break
        mid_index = np.full(len(edges), -1, dtype=np.int64)
        mid_index[long_mask] = n + np.arange(long_mask.sum())
        mids = 0.5 * (vertices[edges[long_mask, 0]] + vertices[edges[long_mask, 1]])
        vertices = np.vstack([vertices, mids])

        split = long_mask[face_edge]  # (m, 3): edge k of face split?
        count = split.sum(axis=1)
        out = [faces[count == 0]]

        # rotate each face so that a canonical edge comes first
        def rotated(sel, shift):
            idx = (np.arange(3)[None, :] + shift[:, None]) % 3
            f = np.take_along_axis(faces[sel], idx, axis=1)
            e = np.take_along_axis(face_edge[sel], idx, axis=1)
            return f, mid_index[e]

        sel = count == 1
        if sel.any():
            shift = np.argmax(split[sel], axis=1)  # split edge first
            f, m = rotated(sel, shift)
            out.append(np.stack([f[:, 0], m[:, 0], f[:, 2]], axis=1))
            out.append(np.stack([m[:, 0], f[:, 1], f[:, 2]], axis=1))
        sel = count == 2
        if sel.any():
            shift = (np.argmin(split[sel], axis=1) + 1) % 3  # unsplit edge last
            f, m = rotated(sel, shift)
            v0, v1, v2, m0, m1 = f[:, 0], f[:, 1], f[:, 2], m[:, 0], m[:, 1]
            out.append(np.stack([m0, v1, m1], axis=1))
            # quad v0 m0 m1 v2: cut along its shorter diagonal
            d_a = np.linalg.norm(vertices[v0] - vertices[m1], axis=1)
            d_b = np.linalg.norm(vertices[m0] - vertices[v2], axis=1)
            use_a = d_a <= d_b
            out.append(np.where(use_a[:, None], np.stack([v0, m0, m1], axis=1), np.stack([v0, m0, v2], axis=1)))
            out.append(np.where(use_a[:, None], np.stack([v0, m1, v2], axis=1), np.stack([m0, m1, v2], axis=1)))
        sel = count == 3
        if sel.any():
            f, m = rotated(sel, np.zeros(sel.sum(), dtype=np.int64))
            out.append(np.stack([f[:, 0], m[:, 0], m[:, 2]], axis=1))
            out.append(np.stack([m[:, 0], f[:, 1], m[:, 1]], axis=1))
            out.append(np.stack([m[:, 2], m[:, 1], f[:, 2]], axis=1))
            out.append(np.stack([m[:, 0], m[:, 1], m[:, 2]], axis=1))
        faces = np.vstack(out)
    return TriMesh(vertices, faces)


def _shape(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normals, twice the areas, and longest edge squared over twice the area, per triangle.

    Column by column (np.cross and np.linalg.norm on (m, 3) arrays cost four
    times as much; this runs before every refinement pass).
    """
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    ux, uy, uz = (b - a).T
    vx, vy, vz = (c - a).T
    wx, wy, wz = (c - b).T
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    area2 = np.sqrt(nx * nx + ny * ny + nz * nz)
    normal = np.stack([nx, ny, nz], axis=1) / np.maximum(area2, 1e-300)[:, None]
    longest = np.maximum(np.maximum(ux * ux + uy * uy + uz * uz, wx * wx + wy * wy + wz * wz),
                         vx * vx + vy * vy + vz * vz)
    return normal, area2, longest / np.maximum(area2, 1e-300)


def _flip_needles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """:func:`flip_coplanar` on the needles and the faces that share a vertex with one.

    Any edge a flip could duplicate has a needle's vertex at one end, so its
    faces are among these.
    """
    needle = _shape(vertices, faces)[2] > NEEDLE_ASPECT
    if not needle.any():
        return faces
    marked = np.zeros(len(vertices), dtype=bool)
    marked[faces[needle].ravel()] = True
    near = np.flatnonzero(marked[faces].any(axis=1))
    flipped, n_flips = flip_coplanar(vertices, faces[near], max_rounds=FLIP_ROUNDS, min_aspect=NEEDLE_ASPECT)
    if n_flips:
        faces = faces.copy()
        faces[near] = flipped
    return faces


def flip_coplanar(vertices: np.ndarray, faces: np.ndarray, max_rounds: int = 50,
                  min_aspect: float = 0.0) -> tuple[np.ndarray, int]:
    """Flip edges between coplanar triangles that are not locally Delaunay.

    Only pairs whose normals agree to ``COPLANAR_COS`` are flipped, so the
    surface does not change; each round flips an independent set (no two
    flips share a triangle), most violating first, until no edge violates.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
        Manifold, consistently oriented triangles.
    max_rounds : int
    min_aspect : float
        Only pairs with a triangle whose longest edge squared is more than
        this many times twice its area (a needle) are flipped.

    Returns
    -------
    faces : (m, 3) int64
        The same triangles where nothing was flipped (a new array otherwise).
    n_flips : int
    """
    faces = np.asarray(faces, dtype=np.int64)
    n = np.int64(max(len(vertices), 1))
    n_flips = 0
    normal, area2, aspect = _shape(vertices, faces)
    for _ in range(max_rounds):
        # one half-edge (a -> b in f1) per interior edge; f2 holds b -> a
        corner_a = faces.ravel()
        corner_b = faces[:, [1, 2, 0]].ravel()
        lo, hi = np.minimum(corner_a, corner_b), np.maximum(corner_a, corner_b)
        key = lo * n + hi
        order = np.argsort(key, kind="stable")
        ks = key[order]
        pair = np.flatnonzero(ks[1:] == ks[:-1])
        h1, h2 = order[pair], order[pair + 1]
        f1, f2 = h1 // 3, h2 // 3
        coplanar = np.einsum("ij,ij->i", normal[f1], normal[f2]) >= COPLANAR_COS
        if min_aspect > 0.0:
            coplanar &= np.maximum(aspect[f1], aspect[f2]) > min_aspect
        if not coplanar.any():
            break
        h1, h2, f1, f2 = h1[coplanar], h2[coplanar], f1[coplanar], f2[coplanar]
        k1, k2 = h1 % 3, h2 % 3
        a, b = faces[f1, k1], faces[f1, (k1 + 1) % 3]
        c, d = faces[f1, (k1 + 2) % 3], faces[f2, (k2 + 2) % 3]
        pa, pb, pc, pd = vertices[a], vertices[b], vertices[c], vertices[d]
        # not locally Delaunay: the angles at c and d sum to more than pi, that is
        # cot(c) + cot(d) < 0, with |cross| = twice the (shared-plane) areas
        cot_c = np.einsum("ij,ij->i", pa - pc, pb - pc) / np.maximum(area2[f1], 1e-300)
        cot_d = np.einsum("ij,ij->i", pa - pd, pb - pd) / np.maximum(area2[f2], 1e-300)
        excess = -(cot_c + cot_d)
        bad = np.flatnonzero(excess > 1e-9)
        if len(bad) == 0:
            break
        h1, h2, f1, f2, a, b, c, d, excess = (x[bad] for x in (h1, h2, f1, f2, a, b, c, d, excess))
        pa, pb, pc, pd = vertices[a], vertices[b], vertices[c], vertices[d]
        # the flipped pair must keep the orientation (a convex quad)
        n_new1 = np.cross(pd - pa, pc - pa)
        n_new2 = np.cross(pb - pd, pc - pd)
        convex = (np.einsum("ij,ij->i", n_new1, normal[f1]) > 0) & (np.einsum("ij,ij->i", n_new2, normal[f1]) > 0)
        new_key = np.minimum(c, d) * n + np.maximum(c, d)
        at = np.minimum(np.searchsorted(ks, new_key), len(ks) - 1)
        ok = convex & (c != d) & (ks[at] != new_key)
        cand = np.flatnonzero(ok)
        if len(cand) == 0:
            break
        cand = cand[np.argsort(-excess[cand], kind="stable")]
        rank = np.arange(len(cand))
        claim = np.full(len(faces), len(cand), dtype=np.int64)
        np.minimum.at(claim, f1[cand], rank)
        np.minimum.at(claim, f2[cand], rank)
        chosen = cand[(claim[f1[cand]] == rank) & (claim[f2[cand]] == rank)]
        # two flips may not make the same new edge
        _, first = np.unique(new_key[chosen], return_index=True)
        chosen = chosen[np.sort(first)]
        faces = faces.copy()
        faces[f1[chosen]] = np.stack([a[chosen], d[chosen], c[chosen]], axis=1)
        faces[f2[chosen]] = np.stack([d[chosen], b[chosen], c[chosen]], axis=1)
        normal[f2[chosen]] = normal[f1[chosen]]
        area2[f1[chosen]] = np.linalg.norm(np.cross(vertices[d[chosen]] - vertices[a[chosen]],
                                                    vertices[c[chosen]] - vertices[a[chosen]]), axis=1)
        area2[f2[chosen]] = np.linalg.norm(np.cross(vertices[b[chosen]] - vertices[d[chosen]],
                                                    vertices[c[chosen]] - vertices[d[chosen]]), axis=1)
        n_flips += len(chosen)
    return faces, n_flips
