"""The remesh stage: orientation field -> position field -> extraction."""

from __future__ import annotations

import logging
import time

import numpy as np

from knitfab.errors import InvalidInputError
from knitfab.geometry import SurfaceProjector, normalize, pairs_within, rowdot, vertex_normals_and_areas
from knitfab.mesh import PolyMesh, TriMesh
from knitfab.remesh.decimate import decimate_for_remesh
from knitfab.remesh.extract import (cluster_vertices, collapse_edges, collapse_quad_diagonals, collapse_short_edges,
                                    improve_valence, merge_diagonal_pairs, pair_triangles_along_paths, remove_doublets,
                                    merge_triangles_through_quads, output_triangles, pair_triangles_along_rows,
                                    pair_leftover_triangles, project_clusters, smooth_on_surface, untangle_folds)
from knitfab.remesh.hierarchy import build_hierarchy, make_level
from knitfab.remesh.options import RemeshOptions, RemeshResult
from knitfab.remesh.orientation import smooth_orientation
from knitfab.remesh.position import matched_pair, smooth_positions
from knitfab.remesh.subdivide import split_long_edges
from knitfab.topology import edge_topology

log = logging.getLogger(__name__)

#: input edges longer than this fraction of the target edge are split first
SUBDIVISION_RATIO = 0.7
#: smoothing sweeps on the finest level (the coarse levels settle the fields)
FINEST_ITERATIONS = 4
#: output edges shorter than this fraction of the target edge are collapsed where safe
SHORT_EDGE_RATIO = 0.4
#: leftover triangles are paired into quads whose corners deviate from 90 degrees
#: by at most these angles, best shapes first
PAIRING_ANGLE_STEPS = (30.0, 45.0, 60.0)
#: output edges shorter than this fraction of the target edge count as collapsed onto one point
COINCIDENT_RATIO = 1e-4
#: rest length of the smoothing springs, in target edges (None: plain Laplacian)
SPRING_LENGTH = 1.0
#: smoothing moves no vertex farther than this (target edges) from where extraction put it
MAX_SMOOTHING_SHIFT = 0.25
#: longest strip of quads between two triangles that are joined across it
ROW_PAIRING_QUADS = 8
#: the quads of a re-cut strip keep their corners within this many degrees of 90
ROW_PAIRING_ANGLE = 70.0
#: clean-up moves make no edge longer than this many target edges
MAX_NEW_EDGE_RATIO = 1.6
#: a doublet is dissolved only when its vertex lies this close (target edges) to the face left
DOUBLET_DISTANCE_RATIO = 0.2
#: longest path of quads (it may turn) between two triangles that are joined along it
PATH_PAIRING_QUADS = 5
#: the quads made along such a path keep their corners within this many degrees of 90
PATH_PAIRING_ANGLE = 60.0
#: an input vertex farther than this (target edges) from every output vertex is a tip
#: that the vertex of its cluster moves onto
TIP_RATIO = 0.9
#: alternations of row pairing and edge rotation (rotations move triangles into new rows)
CLEANUP_ROUNDS = 1
#: output edges shorter than this times the target collapse after the clean-up (extract.collapse_short_edges)
FINAL_SHORT_EDGE_RATIO = 0.15
#: farthest a vertex moves (target edges) to unfold the faces around it (extract.untangle_folds)
MAX_UNFOLD_SHIFT = 0.5


def _cluster_means(points, label, n_clusters):
    count = np.maximum(np.bincount(label, minlength=n_clusters), 1).astype(np.float64)
    return np.stack([np.bincount(label, weights=points[:, k], minlength=n_clusters) for k in range(3)],
                    axis=1) / count[:, None]


def _separate_coincident(out: PolyMesh, label, used, remap, fine: TriMesh, on_boundary, boundary_vertices,
                         h: float) -> PolyMesh:
    """Give output vertices that landed on the same surface point an input vertex of their own.

    Projection can send two output vertices to one point (the apex of a sharp
    convex corner is the closest point of a whole cone of space). Such vertices
    move to the input vertex of their cluster nearest to them (a boundary one
    for boundary clusters); clusters are disjoint, so these are distinct.
    """
    pos = out.vertices.copy()
    he = out.halfedges().astype(np.int64)
    # output vertex of each input vertex (-1 where its cluster is not in the output)
    owner = np.where(used[label], remap[label], -1)
    candidate = owner >= 0
    boundary_out = on_boundary[used]
    input_boundary = np.zeros(fine.n_vertices, dtype=bool)
    input_boundary[boundary_vertices] = True
    candidate &= ~boundary_out[np.maximum(owner, 0)] | input_boundary
    for _ in range(8):
        length = np.linalg.norm(pos[he[:, 0]] - pos[he[:, 1]], axis=1)
        short = length < COINCIDENT_RATIO * h
        if not short.any():
            break
        bad = np.zeros(len(pos), dtype=bool)
        bad[he[short].ravel()] = True
        members = np.flatnonzero(candidate & bad[np.maximum(owner, 0)])
        if len(members) == 0:
            break
        d = np.linalg.norm(fine.vertices[members] - pos[owner[members]], axis=1)
        order = np.lexsort((d, owner[members]))
        first = np.r_[True, owner[members][order][1:] != owner[members][order][:-1]]
        chosen = members[order][first]
        before = pos.copy()
        pos[owner[chosen]] = fine.vertices[chosen]
        if np.array_equal(before, pos):
            break
    return PolyMesh(pos, out.face_offsets, out.face_vertices)


def _keep_tips(positions, label, points, on_boundary, reach: float):
    """Move a cluster's vertex onto a member input vertex that no output vertex comes near.

    A cluster that runs up a spike thinner than the target edge puts its
    vertex near the spike's middle, and the surface between the output
    vertices then cuts the tip off. Where a member input vertex is farther
    than ``reach`` from every output vertex, the cluster's vertex moves onto
    the member farthest from all of them (interior clusters only; the
    boundary keeps its own projection).

    Returns
    -------
    positions : (c, 3) float64
    moved : int
    """
    d = np.linalg.norm(points - positions[label], axis=1)
    far = np.flatnonzero(d > reach)
    far = far[~on_boundary[label[far]]]
    if len(far) == 0:
        return positions, 0
    # the members with no output vertex within reach (a grid search), then how far they are
    covered = np.bincount(pairs_within(points[far], positions, reach)[0], minlength=len(far)) > 0
    far = far[~covered]
    if len(far) == 0:
        return positions, 0
    gap = np.empty(len(far))
    for s in range(0, len(far), 256):
        block = points[far[s:s + 256]]
        gap[s:s + 256] = np.sqrt(((block[:, None, :] - positions[None, :, :]) ** 2).sum(axis=2).min(axis=1))
    far, gap = far[gap > reach], gap[gap > reach]
    if len(far) == 0:
        return positions, 0
    # per cluster, its member farthest from every output vertex; the farthest tips first
    order = np.lexsort((-gap, label[far]))
    far, gap = far[order], gap[order]
    first = np.r_[True, label[far][1:] != label[far][:-1]]
    far, gap = far[first], gap[first]
    positions = positions.copy()
    moved = 0
    for v in far[np.argsort(-gap, kind="stable")].tolist():
        if np.min(np.linalg.norm(positions - points[v], axis=1)) > reach:
            positions[label[v]] = points[v]
            moved += 1
    return positions, moved


def boundary_directions(mesh: TriMesh, topo) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents of the open boundary at its vertices and the boundary edges.

    Returns
    -------
    directions : (n, 3) float64
        Zero at interior vertices.
    boundary_edges : (b, 2) int64
        Boundary edges, oriented as their face traverses them.
    """
    poly = mesh.as_poly()
    he = poly.halfedges().astype(np.int64)
    bmask = topo.edge_count[topo.halfedge_edge] == 1
    be = he[bmask]
    d = normalize(mesh.vertices[be[:, 1]] - mesh.vertices[be[:, 0]])
    out = np.zeros((mesh.n_vertices, 3))
    for k in range(3):
        out[:, k] = np.bincount(be[:, 0], weights=d[:, k], minlength=mesh.n_vertices) \
            + np.bincount(be[:, 1], weights=d[:, k], minlength=mesh.n_vertices)
    return normalize(out), be


def remesh(mesh: TriMesh, options: RemeshOptions | None = None, *, seed: int = 0, progress=None) -> RemeshResult:
    """Remesh one connected component into an isotropic quad-dominant mesh.

    Parameters
    ----------
    mesh : TriMesh
        A connected, manifold, consistently oriented triangle mesh, mm.
    options : RemeshOptions
        ``target_edge`` is required.
    seed : int
        Seeds the random initial fields; the same seed gives the same mesh.
    progress : callable, optional
        ``progress(fraction, message)``.

    Returns
    -------
    RemeshResult
        Triangles and quads only, vertices on the input surface.

    Raises
    ------
    InvalidInputError
        When ``target_edge`` is not a positive number.

    Notes
    -----
    Paper, Section 4: a 2-RoSy orientation field and a 4-PoSy position field
    as in Instant Meshes, extracted in the manner of Robust Instant Meshes.
    """
    options = options or RemeshOptions()
    h = float(options.target_edge)
    if not np.isfinite(h) or h <= 0:
        raise InvalidInputError(f"remesh: target edge must be a positive length in mm, got {h}")
    report = progress or (lambda fraction, message: None)
    stats: dict = {"target_edge": h}
    clock = time.perf_counter()

    def lap(name):
        nonlocal clock
        now = time.perf_counter()
        stats[f"seconds_{name}"] = round(now - clock, 4)
        clock = now

    coarse, decimated = decimate_for_remesh(mesh, h)
    if decimated is not None:
        stats["decimated"] = decimated
        if decimated["kept"]:
            log.info("remesh: decimated the input from %d to %d triangles first (vertices moved at most %.3g mm)",
                     decimated["faces_before"], decimated["faces_after"], decimated["max_deviation_mm"])
            mesh = coarse
        else:
            log.info("remesh: kept all %d input triangles: %s", decimated["faces_before"], decimated["reason"])
        lap("decimate")
    report(0.0, "refining input")
    fine = split_long_edges(mesh, SUBDIVISION_RATIO * h)
    topo = edge_topology(fine)
    normals, areas = vertex_normals_and_areas(fine)
    bdir, boundary_edges = boundary_directions(fine, topo)
    stats["refined_vertices"] = fine.n_vertices
    level0 = make_level(fine.vertices, normals, areas, topo.edges, bdir)
    levels = build_hierarchy(level0)
    stats["hierarchy_levels"] = len(levels)
    lap("hierarchy")

    rng = np.random.default_rng(seed)
    report(0.15, "orientation field")
    orient = smooth_orientation(levels, iterations=options.orientation_iterations,
                                extrinsic=options.extrinsic, align_boundaries=options.align_boundaries,
                                rng=rng, finest_iterations=FINEST_ITERATIONS)
    lap("orientation")
    report(0.35, "position field")
    origins = smooth_positions(levels, orient, h, iterations=options.position_iterations,
                               align_boundaries=options.align_boundaries, rng=rng,
                               finest_iterations=FINEST_ITERATIONS)
    lap("position")

    report(0.6, "extracting mesh")
    q, o = orient[0], origins[0]
    edges = topo.edges.astype(np.int64)
    i, j = edges[:, 0], edges[:, 1]
    r0, r1 = matched_pair(level0, q, o, h, i, j)
    t = np.cross(normals, q)
    d = (r0 - o[i]) - (r1 - o[j])
    step = np.stack([np.rint(rowdot(q[i], d) / h), np.rint(rowdot(t[i], d) / h)], axis=1).astype(np.int64)
    l1 = np.abs(step).sum(axis=1)
    collapse = l1 == 0
    diagonal = (np.abs(step[:, 0]) == 1) & (np.abs(step[:, 1]) == 1)
    label, n_split = cluster_vertices(fine, edges, collapse)
    stats["split_clusters"] = n_split
    faces = fine.faces.astype(np.int64)
    tri, _ = output_triangles(faces, label)
    n_c = int(label.max()) + 1
    el = label[edges]
    # re-merge what the guards split, then any output edge much shorter than the
    # target, where the link condition allows
    redo = collapse & (el[:, 0] != el[:, 1])
    mismatch = np.linalg.norm(r0 - r1, axis=1)[redo]
    cand = el[redo][np.argsort(mismatch, kind="stable")]
    centre = _cluster_means(o, label, n_c)
    te = np.unique(np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1), axis=0)
    te_len = np.linalg.norm(centre[te[:, 0]] - centre[te[:, 1]], axis=1)
    short = te_len < SHORT_EDGE_RATIO * h
    cand = np.vstack([cand, te[short][np.argsort(te_len[short], kind="stable")]])
    if len(cand):
        on_boundary = np.zeros(n_c, dtype=bool)
        on_boundary[label[boundary_edges.ravel()]] = True
        tri, merged = collapse_edges(tri, n_c, cand, on_boundary)
        stats["remerged_clusters"] = int(n_c - len(np.unique(merged)))
        keep_ids = np.unique(merged[label])
        label = np.searchsorted(keep_ids, merged[label])
        tri = np.searchsorted(keep_ids, merged[tri])
        n_c = int(label.max()) + 1
        el = label[edges]
    c = np.int64(n_c)
    # output edge classes by vote of the input edges mapping onto them
    cross = el[:, 0] != el[:, 1]
    ekey = np.minimum(el[cross, 0], el[cross, 1]) * c + np.maximum(el[cross, 0], el[cross, 1])
    ukey, inv = np.unique(ekey, return_inverse=True)
    votes = np.bincount(inv, weights=np.where(diagonal[cross], 1.0, -1.0))
    quads, rest = merge_diagonal_pairs(tri, ukey, votes > 0, n_c)
    lap("extract")

    report(0.85, "projecting onto the surface")
    centre = _cluster_means(o, label, n_c)
    positions = project_clusters(centre, label, fine, boundary_edges)
    bverts = boundary_edges.ravel()
    on_boundary = np.zeros(n_c, dtype=bool)
    on_boundary[label[bverts]] = True
    positions, stats["tips_kept"] = _keep_tips(positions, label, fine.vertices, on_boundary, TIP_RATIO * h)
    for deviation in PAIRING_ANGLE_STEPS:
        more_quads, rest = pair_leftover_triangles(positions, rest, max_angle_deviation=deviation)
        quads = np.vstack([quads, more_quads])
        quads, rest = merge_triangles_through_quads(positions, quads, rest, max_angle_deviation=deviation,
                                                    max_length=MAX_NEW_EDGE_RATIO * h)
    stats["row_pairings"] = stats["edge_rotations"] = stats["doublets"] = 0
    merged_vertices = []
    for _ in range(CLEANUP_ROUNDS):
        quads, rest, n_pairs = pair_triangles_along_rows(positions, quads, rest, max_quads=ROW_PAIRING_QUADS,
                                                         max_angle_deviation=ROW_PAIRING_ANGLE,
                                                         boundary=on_boundary)
        quads, rest, n_paths = pair_triangles_along_paths(positions, quads, rest, on_boundary,
                                                          max_quads=PATH_PAIRING_QUADS,
                                                          max_angle_deviation=PATH_PAIRING_ANGLE,
                                                          max_length=MAX_NEW_EDGE_RATIO * h)
        n_pairs += n_paths
        quads, rest, n_rot = improve_valence(positions, quads, rest, on_boundary)
        positions, quads, rest, merged = collapse_quad_diagonals(positions, quads, rest, on_boundary)
        positions, quads, rest, shortened = collapse_short_edges(positions, quads, rest, on_boundary,
                                                                 min_length=FINAL_SHORT_EDGE_RATIO * h)
        stats["short_edge_collapses"] = stats.get("short_edge_collapses", 0) + len(shortened)
        merged = np.vstack([merged, shortened])
        quads, rest, n_doublets = remove_doublets(positions, quads, rest, on_boundary,
                                                  max_distance=DOUBLET_DISTANCE_RATIO * h)
        merged_vertices.append(merged)
        stats["row_pairings"] += n_pairs
        stats["edge_rotations"] += n_rot
        stats["doublets"] += n_doublets
        if not (n_pairs or len(merged) or n_doublets):
            break
    merged = np.vstack(merged_vertices)
    stats["diagonal_collapses"] = len(merged)
    lap("cleanup")
    # compact: drop clusters that ended up in no face
    used = np.zeros(n_c, dtype=bool)
    used[quads.ravel()] = True
    used[rest.ravel()] = True
    remap = np.cumsum(used) - 1
    sizes = np.r_[np.full(len(quads), 4), np.full(len(rest), 3)]
    flat = np.r_[remap[quads].ravel(), remap[rest].ravel()]
    offsets = np.r_[0, np.cumsum(sizes)]
    out = PolyMesh(positions[used], offsets, flat)
    # a member of each cluster (a boundary member for boundary clusters) starts the projection walks
    member = np.zeros(n_c, dtype=np.int64)
    member[label] = np.arange(len(label))
    bmember = np.zeros(n_c, dtype=np.int64)
    bmember[label[bverts]] = bverts
    projector = SurfaceProjector(fine)
    if options.smoothing_iterations > 0:
        smoothed = smooth_on_surface(out, projector, on_boundary[used], member[used], bmember[used],
                                     options.smoothing_iterations,
                                     target_length=None if SPRING_LENGTH is None else SPRING_LENGTH * h,
                                     max_shift=MAX_SMOOTHING_SHIFT * h)
        out = PolyMesh(smoothed, offsets, flat)
    elif len(merged):
        # diagonal collapses left their vertices at midpoints: back onto the surface (all interior)
        moved = remap[merged[:, 0]]
        pos = out.vertices.copy()
        pos[moved], _ = projector.project(pos[moved], member[merged[:, 0]])
        out = PolyMesh(pos, offsets, flat)
    positions, (stats["folded_faces"], stats["folded_faces_left"]) = untangle_folds(
        out, projector, on_boundary[used], member[used], normals, max_shift=MAX_UNFOLD_SHIFT * h,
        cover=(fine.vertices, TIP_RATIO * h))
    out = PolyMesh(positions, offsets, flat)
    out = _separate_coincident(out, label, used, remap, fine, on_boundary, bverts, h)
    lap("project")
    stats.update(n_faces=out.n_faces, n_quads=int(len(quads)), n_triangles=int(len(rest)),
                 n_vertices=out.n_vertices)
    report(1.0, "remeshed")
    return RemeshResult(out, stats)
