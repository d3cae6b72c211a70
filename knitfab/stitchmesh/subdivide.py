"""Stitch mesh generation by subdivision (paper, Section 7).

Every face of the directed labelled mesh is cut at its edge midpoints and its
centroid: a quad into four quads, a triangle into three. The new edges take
the opposite label of the edge they start from (from the midpoint of a wale
edge to the centre: course; from a course edge: wale), and the new course
edges separate the face's lower sub-row from its upper one, so each is top
in the sub-quad next to the face's bottom edge and bottom in the one next to
its top edge. The corner sub-quads come out as:

- between a wale and a course edge: a knit quad (wale, bottom, wale, top);
- between two course edges (row-end triangle): a row-end quad (wale, wale,
  top, bottom), where the row turns from its lower sub-row into its upper one;
- between two wale edges (a triangle with two wale edges): a quad with two
  bottom (or two top) course edges, which is not a stitch. It is cut along
  its wale diagonal (triangle corner to centre) and each half merged into the
  knit quad across its wale edge: a decrease pentagon (wale, bottom, bottom,
  wale, top) for two bottoms, an increase (wale, bottom, wale, top, top) for
  two tops.

The yarns are the rows of the stitch mesh (faces joined through wale edges),
walked so that the first face of each yarn is crossed with its bottom edge on
the right (left to right seen from outside, wale direction up). On a closed
surface every yarn is closed; a yarn that reaches a wale edge on the boundary
is open, with both ends on the boundary.
"""

from __future__ import annotations

import numpy as np

from knitfab.errors import StageError
from knitfab.knitmesh import Label, Role, Stitch, StitchMesh
from knitfab.mesh import PolyMesh
from knitfab.orient import OrientResult, wale_corners, walk_rows
from knitfab.topology import edge_topology, halfedge_twins

_W, _B, _T = int(Role.WALE), int(Role.BOTTOM), int(Role.TOP)


def _twins(mesh: PolyMesh) -> tuple[np.ndarray, np.ndarray]:
    """(halfedge_edge, twin): the edge of every half-edge and its opposite half-edge (-1 on the boundary)."""
    topo = edge_topology(mesh)
    return topo.halfedge_edge.astype(np.int64), halfedge_twins(topo)


def build_stitch_mesh(directed: OrientResult) -> StitchMesh:
    """Subdivide a directed labelled mesh into a stitch mesh with its yarns.

    Parameters
    ----------
    directed : OrientResult
        The labelled mesh and the roles (wale, bottom, top) of its half-edges,
        from :func:`knitfab.orient.assign_directions`. Only ``mesh`` and
        ``halfedge_role`` are read.

    Returns
    -------
    StitchMesh
        Vertices: the input vertices, then one per input edge (its
        midpoint, in the order of :func:`knitfab.topology.edge_topology`),
        then one per input face (its centroid). Faces: the corner sub-faces
        in input corner order (4 per quad, 3 per triangle, one fewer for each
        triangle with two wale edges), counter-clockwise like the input;
        knit quads, increase/decrease pentagons and row-end quads. Yarns:
        the rows of the stitch mesh in walking order, open rows first.

    Raises
    ------
    StageError
        A triangle with two wale edges has no knit sub-quad to merge with
        across one of them (a boundary wale edge, or another triangle with
        two wale edges); the labelling stage rules this out (paper, 5.3).

    Notes
    -----
    Paper, Section 7 (Fig. 12, 13). Subdivision, roles and pentagon merges
    are vectorised; the yarn walk is one pass over the faces.
    """
    mesh = directed.mesh
    poly = mesh.mesh()
    label = mesh.halfedge_label.astype(np.int64)
    role = np.asarray(directed.halfedge_role, dtype=np.int64)
    if len(role) != len(label):
        raise StageError("stitchmesh", "the roles do not match the labelled mesh (one role per half-edge)")
    fv = poly.face_vertices.astype(np.int64)
    off = poly.face_offsets.astype(np.int64)
    size = np.diff(off)
    n_v, m = poly.n_vertices, poly.n_faces
    corner_face = poly.corner_face().astype(np.int64)
    nxt = poly.corner_next().astype(np.int64)
    prv = np.empty_like(nxt)
    prv[nxt] = np.arange(len(nxt))
    he_edge, twin = _twins(poly)
    n_e = int(he_edge.max()) + 1 if len(he_edge) else 0

    # vertices: input, edge midpoints, face centroids
    v = poly.vertices
    edges = np.empty((n_e, 2), dtype=np.int64)
    edges[he_edge, 0] = fv
    edges[he_edge, 1] = fv[nxt]
    centroid = np.add.reduceat(v[fv], off[:-1], axis=0) / size[:, None] if m else np.zeros((0, 3))
    vertices = np.concatenate([v, 0.5 * (v[edges[:, 0]] + v[edges[:, 1]]), centroid])
    mid = n_v + he_edge
    cent = n_v + n_e + corner_face

    # one sub-quad per corner c: (corner, midpoint of edge c, centre, midpoint of edge prv c)
    p = prv
    lc, lp = label, label[p]
    opposite = 3 - role  # bottom <-> top (only read on course half-edges)
    special = (lc == int(Label.WALE)) & (lp == int(Label.WALE))
    course_of_special = role[nxt]  # a triangle with two wale edges: the role of its course edge
    r1 = np.where(lc == int(Label.WALE), np.where(special, course_of_special, opposite[p]), _W)
    r2 = np.where(lp == int(Label.WALE), np.where(special, course_of_special, opposite), _W)
    sub = np.full((len(fv), 5), -1, dtype=np.int64)
    sub[:, :4] = np.stack([fv, mid, cent, mid[p]], axis=1)
    sub_role = np.full((len(fv), 5), -1, dtype=np.int64)
    sub_role[:, :4] = np.stack([role, r1, r2, role[p]], axis=1)
    n_corners = np.full(len(fv), 4, dtype=np.int64)
    stitch = np.where(lc != lp, int(Stitch.KNIT), int(Stitch.ROW_END))

    # special quads: split along the wale diagonal, halves merged into the knit quads beside them
    s = np.flatnonzero(special)
    if len(s):
        t_q, t_r = twin[s], twin[p[s]]
        q = np.where(t_q >= 0, nxt[np.maximum(t_q, 0)], -1)  # knit sub-quad across edge s, at the same corner
        r = t_r                                              # knit sub-quad across edge prv s
        ok = (q >= 0) & (r >= 0)
        ok[ok] = (label[q[ok]] == int(Label.COURSE)) & (label[p[r[ok]]] == int(Label.COURSE))
        if not ok.all():
            bad = s[~ok]
            f = int(corner_face[bad[0]])
            raise StageError("stitchmesh", f"{len(bad)} triangles with two wale edges have no knit stitch to merge "
                                           f"with across a wale edge (a boundary wale edge or another such "
                                           f"triangle); first: labelled face {f} (paper 5.3 rules this out)")
        c_f = n_v + n_e + corner_face[s]
        kind = np.where(course_of_special[s] == _B, int(Stitch.DECREASE), int(Stitch.INCREASE))
        # q's sub-quad (v_s, A, centre_g, m_s) gains the centre of s: (v_s, A, centre_g, m_s, centre_f)
        sub[q, 4] = c_f
        sub_role[q, 3] = r1[s]
        sub_role[q, 4] = _W
        # r's sub-quad (v_s, m_p, centre_h, B) gains it after v_s: (v_s, centre_f, m_p, centre_h, B)
        sub[r, 1:] = np.stack([c_f, sub[r, 1], sub[r, 2], sub[r, 3]], axis=1)
        sub_role[r, 1:] = np.stack([r2[s], sub_role[r, 1], sub_role[r, 2], sub_role[r, 3]], axis=1)
        sub_role[r, 0] = _W
        n_corners[q] = 5
        n_corners[r] = 5
        stitch[q] = kind
        stitch[r] = kind
    keep = ~special
    n_corners = n_corners[keep]
    valid = np.arange(5)[None, :] < n_corners[:, None]
    face_vertices = sub[keep][valid]
    halfedge_role = sub_role[keep][valid]
    face_offsets = np.zeros(len(n_corners) + 1, dtype=np.int64)
    np.cumsum(n_corners, out=face_offsets[1:])
    stitch = stitch[keep]
    yarn_offsets, yarn_faces = _yarns(PolyMesh(vertices, face_offsets, face_vertices), halfedge_role)
    return StitchMesh(vertices, face_offsets, face_vertices, halfedge_role, stitch, yarn_offsets, yarn_faces)


def _yarns(mesh: PolyMesh, role: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of a stitch mesh through its wale edges, as (yarn_offsets, yarn_faces)."""
    m = mesh.n_faces
    corner_face = mesh.corner_face().astype(np.int64)
    nxt = mesh.corner_next().astype(np.int64)
    _, twin = _twins(mesh)
    is_wale = role == _W
    wale2 = wale_corners(corner_face, is_wale, m)
    n_wale = np.bincount(corner_face[is_wale], minlength=m)
    if np.any(n_wale != 2):
        f = int(np.flatnonzero(n_wale != 2)[0])
        raise StageError("stitchmesh", f"stitch face {f} has {n_wale[f]} wale edges, not 2 (this is a bug)")
    w0, w1 = wale2[:, 0], wale2[:, 1]
    # the preferred entry: the wale half-edge followed (counter-clockwise) by a bottom one
    canonical = np.where(role[nxt[w0]] == _B, w0, np.where(role[nxt[w1]] == _B, w1, w0))
    starts = []
    for w in (w0, w1):
        on_boundary = np.flatnonzero(twin[w] < 0)
        starts.append(np.stack([on_boundary, w[on_boundary], w[on_boundary] != canonical[on_boundary]], axis=1))
    starts = np.concatenate(starts)
    starts = starts[np.lexsort((starts[:, 0], starts[:, 2]))]
    offsets, faces, _, _ = walk_rows(wale2, twin, corner_face, starts[:, :2].tolist(), canonical)
    return offsets, faces
