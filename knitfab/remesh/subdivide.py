"""Split long edges so that the fields are sampled finely enough."""

from __future__ import annotations

import numpy as np

from knitfab.mesh import TriMesh
from knitfab.topology import edge_topology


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
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    for _ in range(max_passes):
        n = len(vertices)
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
