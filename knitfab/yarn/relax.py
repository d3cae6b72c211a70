"""Mesh-based relaxation of a stitch mesh (paper, Section 8; Yuksel et al. 2012).

The stitch mesh comes out of the subdivision with stitches of uneven size
and shape: the topological operations of the labelling stretch faces near
singularities. Before the yarns are laid out, every vertex moves so that
every face comes closer to the shape of its stitch type at the common stitch
size, while staying on the input surface:

- each face's *target shape* (a unit square for knit and row-end quads; a
  trapezoid with one unit bottom and two unit tops for an increase, the
  reverse for a decrease) is scaled to the mean edge length and fitted to
  the face's corners by the best rotation and translation (Kabsch, batched);
- each vertex moves part of the way towards the mean of the positions its
  faces' fitted shapes give it (a shape-matching, or projective-dynamics,
  step); optional springs along every edge towards the mean length pull up
  the short half edges the subdivision leaves in increases and decreases;
- it is then projected back onto the surface, exactly (open3d's
  ``RaycastingScene``, a BVH; the walking projector of the remesher only
  searches next to the nearest vertex, which misses on coarse CAD meshes
  with long triangles), open-boundary vertices onto the boundary.

A step that would fold a face (turn its normal against the surface's) is
taken back for the vertices of that face.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from knitfab.geometry import SurfaceProjector, rowdot
from knitfab.knitmesh import Stitch, StitchMesh
from knitfab.mesh import TriMesh
from knitfab.topology import edge_topology

#: how far (in mean edge lengths) the relaxation's first projection looks along a vertex's side for the
#: sheet of the model that faces that way
PROJECTION_REACH = 2.0


def _targets() -> dict:
    """Each stitch type's target shape: the reference polygon the yarn layout uses for it, corners in
    canonical role order (knitfab.yarn.generate)."""
    from knitfab.yarn.generate import _CANONICAL, _ROW_END_SQUARE

    out = {kind: poly for kind, (_, poly) in _CANONICAL.items()}
    out[int(Stitch.ROW_END)] = _ROW_END_SQUARE
    return out


@dataclass(frozen=True)
class RelaxOptions:
    """Options of :func:`relax_stitch_mesh`.

    Attributes
    ----------
    iterations : int
        Shape-matching steps (0: no relaxation).
    step : float
        Fraction of the way each vertex moves towards its goal per step.
    edge_weight : float
        Weight of a spring along every edge towards the mean edge length,
        against 1 for each face's shape. Off by default: at 2 the CV drops
        further (bunny 0.139 -> 0.120), but over the 23 benchmark models 16
        instead of 18 pass the topology check and more yarn comes under 0.9
        diameters.
    """

    iterations: int = 30
    step: float = 0.5
    edge_weight: float = 0.0


def edge_length_stats(sm: StitchMesh, bins: int = 20) -> dict:
    """Edge lengths of a stitch mesh: :func:`knitfab.metrics.edge_length_stats` (under ``edges`` the
    count) and a histogram of ``bins`` bins over [0, 2] x the mean length (longer edges fall in the
    last bin)."""
    from knitfab.metrics import edge_length_stats as lengths_of

    poly = sm.mesh()
    stats = lengths_of(poly)
    edges = edge_topology(poly).edges
    length = np.linalg.norm(poly.vertices[edges[:, 1]] - poly.vertices[edges[:, 0]], axis=1)
    counts, _ = np.histogram(np.minimum(length / stats["mean"], 2.0 - 1e-9), bins=bins, range=(0.0, 2.0))
    return {**stats, "edges": stats["n_edges"],
            "histogram": {"bin_edges_over_mean": np.linspace(0, 2, bins + 1).round(3).tolist(),
                          "counts": counts.tolist()}}


def _canonical_corners(sm: StitchMesh) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Per stitch type: (type, faces (k,), corner vertex ids (k, n) in canonical role order)."""
    from knitfab.yarn.generate import canonical_corners

    _, canon = canonical_corners(sm)
    sizes = np.diff(sm.face_offsets)
    out = []
    for kind in sorted(set(sm.stitch.tolist())):
        faces = np.flatnonzero(sm.stitch == kind)
        n = int(sizes[faces[0]])
        out.append((kind, faces, canon[faces, :n]))
    return out


def _fit(points: np.ndarray, target: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Best rotation + translation of the planar ``target`` (n, 2) onto each row of points (k, n, 3),
    the target kept in the plane through the points' centre across ``normal`` (k, 3), counter-clockwise
    around it: a face folded against the surface is fitted unfolded, so relaxing unfolds it."""
    centre = points.mean(axis=1, keepdims=True)
    x = points - centre
    helper = np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normal, u)
    xu, xv = np.einsum("knj,kj->kn", x, u), np.einsum("knj,kj->kn", x, v)
    t = target - target.mean(axis=0)
    # the rotation angle maximising sum t_rotated . x (2D Procrustes without reflection)
    dot = xu @ t[:, 0] + xv @ t[:, 1]
    cross = xv @ t[:, 0] - xu @ t[:, 1]
    angle = np.arctan2(cross, dot)
    c, s_ = np.cos(angle)[:, None], np.sin(angle)[:, None]
    ru = c * t[None, :, 0] - s_ * t[None, :, 1]
    rv = s_ * t[None, :, 0] + c * t[None, :, 1]
    return centre + ru[:, :, None] * u[:, None, :] + rv[:, :, None] * v[:, None, :]


def surface_normals(points: np.ndarray, surface: TriMesh, *, closest: "_Closest | None" = None) -> np.ndarray:
    """Unit normals of ``surface`` at the points closest to ``points``: its vertex normals, interpolated
    over the closest triangle (smooth across edges). ``closest``: a ``_Closest`` of ``surface`` to reuse."""
    closest = closest or _Closest(surface)
    hit = closest.query(points)
    tri = surface.faces[hit["primitive_ids"].numpy().astype(np.int64)]
    uv = hit["primitive_uvs"].numpy().astype(np.float64)
    vn = closest.vertex_normals()
    n = (1 - uv[:, :1] - uv[:, 1:]) * vn[tri[:, 0]] + uv[:, :1] * vn[tri[:, 1]] + uv[:, 1:] * vn[tri[:, 2]]
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


class _Closest:
    """Exact closest points on a triangle surface (open3d's BVH)."""

    def __init__(self, surface: TriMesh):
        import open3d as o3d

        self._o3d = o3d
        self.surface = surface
        self._vertex_normals = None
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(surface.vertices, dtype=np.float32)),
                                 o3d.core.Tensor(np.ascontiguousarray(surface.faces, dtype=np.uint32)))

    def query(self, points: np.ndarray) -> dict:
        q = self._o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
        return self.scene.compute_closest_points(q)

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance to the first hit, inf where none; the hit triangle's normal) of each ray."""
        rays = np.hstack([origins, directions]).astype(np.float32)
        hit = self.scene.cast_rays(self._o3d.core.Tensor(rays))
        return hit["t_hit"].numpy().astype(np.float64), hit["primitive_normals"].numpy().astype(np.float64)

    def vertex_normals(self) -> np.ndarray:
        """The surface's vertex normals (:func:`knitfab.geometry.vertex_normals_and_areas`), computed once."""
        if self._vertex_normals is None:
            from knitfab.geometry import vertex_normals_and_areas

            self._vertex_normals = vertex_normals_and_areas(self.surface)[0]
        return self._vertex_normals

    def project(self, points: np.ndarray) -> np.ndarray:
        return self.query(points)["points"].numpy().astype(np.float64)

    def normals(self, points: np.ndarray) -> np.ndarray:
        """Normals of the closest triangles."""
        return self.query(points)["primitive_normals"].numpy().astype(np.float64)

    def thickness(self, points: np.ndarray) -> np.ndarray:
        """How thick the model is at the surface points closest to ``points``: the distance from each
        into the model, against its normal, to the next sheet (infinite where the line leaves the
        model without meeting one, as from an open sheet)."""
        hit = self.query(points)
        q = hit["points"].numpy().astype(np.float64)
        n = hit["primitive_normals"].numpy().astype(np.float64)
        return self.cast_rays(q - _nudge(q) * n, -n)[0]

    def project_on_side(self, points: np.ndarray, sides: np.ndarray, fallback: np.ndarray,
                        reach: float = np.inf, crossings: int = 3) -> np.ndarray:
        """Closest points on the sheet of the surface that faces along ``sides`` (unit, per point).
        Where the closest point lies on a sheet facing the other way (the far side of a part thinner
        than the move, or a fold), the point is carried along the line through it in the direction
        of its side instead, to the nearest of its first ``crossings`` crossings each way (within
        ``reach``) with a sheet that faces that way; with none, it stays at ``fallback``."""
        hit = self.query(points)
        out = hit["points"].numpy().astype(np.float64)
        facing = hit["primitive_normals"].numpy().astype(np.float64)
        wrong = np.flatnonzero(np.einsum("ij,ij->i", facing, sides) <= 0)
        if len(wrong) == 0:
            return out
        p, side = points[wrong], sides[wrong]
        best = np.full(len(wrong), np.inf)
        where = fallback[wrong].copy()
        for sign in (1.0, -1.0):
            travelled = np.zeros(len(wrong))
            going = np.arange(len(wrong))
            for _ in range(crossings):
                origin = p[going] + sign * travelled[going, None] * side[going]
                t_hit, n = self.cast_rays(origin, sign * side[going])
                t = travelled[going] + t_hit
                ahead = np.isfinite(t) & (t < np.minimum(best[going], reach))
                ok = ahead & (np.einsum("ij,ij->i", n, side[going]) > 0)
                best[going[ok]] = t[ok]
                where[going[ok]] = p[going[ok]] + sign * t[ok, None] * side[going[ok]]
                # past a sheet facing the other way, look for the next one
                on = ahead & ~ok
                travelled[going[on]] = t[on] + _nudge(p)
                going = going[on]
                if len(going) == 0:
                    break
        out[wrong] = where
        return out


def _face_sides(poly, corner_face: np.ndarray, vertex_normal: np.ndarray) -> np.ndarray:
    """Each face's side of the surface: the sum of the surface normals at its corners."""
    side = np.zeros((poly.n_faces, 3))
    np.add.at(side, corner_face, vertex_normal[poly.face_vertices])
    return side


def _folded(poly, corner_face: np.ndarray, V: np.ndarray, closest: "_Closest") -> int:
    """How many faces, at the positions V, turn against the surface at their corners."""
    side = _face_sides(poly, corner_face, closest.normals(V))
    return int(np.sum(rowdot(poly.area_vectors(V), side) <= 0))


def folded_faces(sm: StitchMesh, surface: TriMesh | None = None) -> int:
    """How many faces of ``sm`` turn against ``surface`` (default: the stitch mesh itself) at their
    corners."""
    poly = sm.mesh()
    closest = _Closest(surface if surface is not None else poly.triangulate())
    return _folded(poly, poly.corner_face(), sm.vertices, closest)


def _nudge(points: np.ndarray) -> float:
    """A step that takes a ray's start off the sheet it lies on, at the coordinates' scale (the scene
    is float32)."""
    return 1e-6 * max(1.0, float(np.abs(points).max(initial=0.0)))


def relax_stitch_mesh(sm: StitchMesh, surface: TriMesh | None = None, options: RelaxOptions | None = None):
    """Even out stitch sizes and shapes on the surface.

    Parameters
    ----------
    sm : StitchMesh
    surface : TriMesh, optional
        The surface to stay on (the model); default the stitch mesh itself,
        triangulated, as it is before relaxation.
    options : RelaxOptions, optional

    Returns
    -------
    relaxed : StitchMesh
        The same faces, roles and yarns; new vertex positions.
    stats : dict
        ``before`` and ``after`` (:func:`edge_length_stats`), ``iterations``,
        ``reverted`` (vertex moves taken back to avoid a fold), ``folded`` (``before``, in the stitch
        mesh as given, and ``after``: faces turned against the surface at their corners), ``seconds``.
    """
    options = options or RelaxOptions()
    t0 = time.perf_counter()
    before = edge_length_stats(sm)
    on_model = surface is not None
    if surface is None:
        surface = sm.mesh().triangulate()
    projector = SurfaceProjector(surface)
    closest = _Closest(surface)
    V = sm.vertices.copy()
    groups = _canonical_corners(sm)
    length = before["mean"]
    n = len(V)
    poly = sm.mesh()
    topo = edge_topology(poly)
    fv = poly.face_vertices.astype(np.int64)
    corner_face = poly.corner_face()
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[topo.edges[topo.edge_count == 1].ravel()] = True
    inner = np.flatnonzero(~on_boundary)
    rim = np.flatnonzero(on_boundary)
    folded_before = _folded(poly, corner_face, V, closest)
    if on_model:
        # onto the sheet that faces the stitch mesh's own side: the subdivision's edge midpoints and
        # face centres lie off the surface, and across a thin part or a sharp bend the closest point
        # can lie on the far side, folding the faces round it (over the 23 benchmark models at about
        # 4,000 stitches, 427 faces then faced against the surface, 217 so)
        V[inner] = closest.project_on_side(V[inner], poly.vertex_normals()[inner], closest.project(V[inner]),
                                           reach=PROJECTION_REACH * before["mean"])
    else:
        V[inner] = closest.project(V[inner])
    edges = topo.edges.astype(np.int64)
    targets = _targets()
    rim_hint = None
    reverted = 0
    for _ in range(options.iterations):
        goal = np.zeros_like(V)
        weight = np.zeros(n)
        # each face's side. On the model: its surface normals at the face's corners, which lie on the
        # surface (the point closest to the face's centre can lie on another sheet where the model is
        # thinner than a face or bends by more than one: the shape was then fitted mirrored, and the
        # face crushed). On the stitch mesh itself: the normal at the point closest to its centre, which
        # lies on the face itself (its own plane)
        vertex_normal = closest.normals(V) if on_model else None
        for kind, _faces, corners in groups:
            if on_model:
                normal = vertex_normal[corners].sum(axis=1)
                size = np.linalg.norm(normal, axis=1)
                # corners whose normals (nearly) cancel out, a face round the edge of a thin part: the
                # normal at its centre
                normal /= np.maximum(size, 1e-300)[:, None]
                split = size < 0.25 * corners.shape[1]
                if split.any():
                    normal[split] = closest.normals(V[corners[split]].mean(axis=1))
            else:
                normal = closest.normals(V[corners].mean(axis=1))
            fitted = _fit(V[corners], targets[kind] * length, normal)
            np.add.at(goal, corners.ravel(), fitted.reshape(-1, 3))
            np.add.at(weight, corners.ravel(), 1.0)
        if options.edge_weight > 0:
            # springs along every edge towards the mean length: they pull up edges the face shapes
            # alone leave short (the half edges of increases and decreases)
            ea, eb = edges[:, 0], edges[:, 1]
            d = V[ea] - V[eb]
            n_d = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
            mid = 0.5 * (V[ea] + V[eb])
            half = 0.5 * length * d / n_d
            np.add.at(goal, ea, options.edge_weight * (mid + half))
            np.add.at(goal, eb, options.edge_weight * (mid - half))
            np.add.at(weight, ea, options.edge_weight)
            np.add.at(weight, eb, options.edge_weight)
        moved = V + options.step * (goal / np.maximum(weight, 1)[:, None] - V)
        new = V.copy()
        if on_model:
            new[inner] = closest.project_on_side(moved[inner], vertex_normal[inner], V[inner], reach=length)
        else:
            new[inner] = closest.project(moved[inner])
        if len(rim):
            new[rim], rim_hint = projector.project_boundary(moved[rim], rim_hint)
        # take back the moves around faces that would fold (turn against the surface, where they
        # did not before; a face the subdivision left folded may unfold)
        side = _face_sides(poly, corner_face, vertex_normal if on_model else closest.normals(V))
        normal_old = poly.area_vectors(V)
        normal_new = poly.area_vectors(new)
        was, now = rowdot(normal_old, side), rowdot(normal_new, side)
        folded = (now <= 0) & (was > 0)
        if folded.any():
            back = np.unique(fv[np.isin(corner_face, np.flatnonzero(folded))])
            new[back] = V[back]
            reverted += len(back)
        V = new
    relaxed = replace(sm, vertices=V)
    stats = {"before": before, "after": edge_length_stats(relaxed), "iterations": options.iterations,
             "reverted": reverted,
             "folded": {"before": folded_before, "after": _folded(poly, corner_face, V, closest)},
             "seconds": round(time.perf_counter() - t0, 3)}
    return relaxed, stats


def untangle(sm: StitchMesh, surface: TriMesh | None, faces, *, iterations: int = 5,
             closest: "_Closest | None" = None) -> StitchMesh:
    """Smooth the stitch mesh locally around ``faces``: their vertices and the vertices next to them
    move halfway to the mean of their neighbours, ``iterations`` times, back onto the surface each
    time (boundary vertices stay). Undoes folded and crushed faces that the shape matching leaves
    where the surface bends sharply, at the price of the faces' shapes there.

    Parameters
    ----------
    sm : StitchMesh
    surface : TriMesh, optional
        Default: the stitch mesh itself, triangulated.
    faces : iterable of int
    iterations : int
    closest : optional
        A ``_Closest`` of ``surface`` to reuse.

    Returns
    -------
    StitchMesh
        New vertex positions; faces, roles and yarns unchanged.
    """
    from scipy.sparse import coo_matrix

    faces = np.unique(np.asarray(list(faces), dtype=np.int64))
    if len(faces) == 0 or iterations <= 0:
        return sm
    if surface is None:
        surface = sm.mesh().triangulate()
    closest = closest or _Closest(surface)
    poly = sm.mesh()
    topo = edge_topology(poly)
    edges = topo.edges.astype(np.int64)
    n = len(sm.vertices)
    adj = coo_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                     shape=(n, n)).tocsr()
    degree = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[edges[topo.edge_count == 1].ravel()] = True
    off = sm.face_offsets.astype(np.int64)
    chosen = np.zeros(n, dtype=bool)
    for f in faces.tolist():
        chosen[sm.face_vertices[off[f]:off[f + 1]]] = True
    ring = chosen | (adj @ chosen.astype(np.float64) > 0)
    move = np.flatnonzero(ring & ~on_boundary)
    V = sm.vertices.copy()
    for _ in range(iterations):
        mean = (adj @ V) / degree[:, None]
        V[move] = closest.project(0.5 * (V[move] + mean[move]))
    return replace(sm, vertices=V)
