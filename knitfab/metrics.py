"""Quality measures of remeshed surfaces: edge lengths, valences, face sizes,
distances between surfaces.

All functions are pure and vectorised; they take the mesh types of
:mod:`knitfab.mesh` and return numbers or plain dicts (JSON-serialisable), so
that benchmarks and tests can compare a remesh with its input.

Notes
-----
The quality targets these measure are those of the remeshing stage of Stitch
Meshing (Wu et al. 2018, Section 4): an isotropic quad-dominant mesh with edges
of the target length, few irregular vertices, close to the input surface and
with the input's topology.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from knitfab.mesh import PolyMesh, TriMesh, as_poly
from knitfab.topology import edge_topology, summarize

# Pairs (point, triangle) the exact distance kernel takes at once: its
# temporaries then stay in cache (measured fastest among powers of 2).
_KERNEL_CHUNK = 1 << 16
# Most (point, sample) pairs one ball query of point_to_surface_distance may
# return (bounds memory for points far from the surface).
_BALL_BATCH = 1 << 20
# Below this squared sine of a triangle's corner angle the triangle is treated
# as a segment (the exact distance is the smallest distance to its edges).
_DEGENERATE_SIN2 = 1e-14
# Most samples per triangle the sample tree of point_to_surface_distance holds.
_MAX_SAMPLES_PER_TRIANGLE = 8
# Fewest samples in the tree of point_to_surface_distance (when there are as
# many query points): splits coarse surfaces so that a query stays local.
_MIN_SAMPLES = 1 << 14
# Nearest samples point_to_surface_distance takes for each point before it
# falls back to a ball query.
_NEAREST = 12


def edge_length_stats(mesh: PolyMesh) -> dict:
    """Statistics of the lengths of the unique (undirected) edges.

    Parameters
    ----------
    mesh : PolyMesh or TriMesh
        Any polygon mesh.

    Returns
    -------
    dict
        ``n_edges`` (int) and ``mean``, ``std``, ``cv`` (``std / mean``),
        ``min``, ``max`` (float, mm; ``cv`` dimensionless). All lengths are 0
        for a mesh without edges.
    """
    mesh = as_poly(mesh)
    edges = edge_topology(mesh).edges
    if len(edges) == 0:
        return {"n_edges": 0, "mean": 0.0, "std": 0.0, "cv": 0.0, "min": 0.0, "max": 0.0}
    lengths = np.linalg.norm(mesh.vertices[edges[:, 1]] - mesh.vertices[edges[:, 0]], axis=1)
    mean = float(lengths.mean())
    std = float(lengths.std())
    return {
        "n_edges": int(len(edges)),
        "mean": mean,
        "std": std,
        "cv": std / mean if mean > 0 else 0.0,
        "min": float(lengths.min()),
        "max": float(lengths.max()),
    }


def irregular_vertices(mesh: PolyMesh) -> int:
    """Number of interior vertices whose valence is not 4.

    Parameters
    ----------
    mesh : PolyMesh or TriMesh
        Any polygon mesh.

    Returns
    -------
    int
        Vertices used by a face, not on a boundary edge (an edge with one face),
        with a number of incident unique edges other than 4.
    """
    mesh = as_poly(mesh)
    topo = edge_topology(mesh)
    valence = np.bincount(topo.edges.ravel(), minlength=mesh.n_vertices)
    interior = np.zeros(mesh.n_vertices, dtype=bool)
    interior[mesh.face_vertices] = True
    interior[topo.edges[topo.edge_count == 1].ravel()] = False
    return int(np.count_nonzero(interior & (valence != 4)))


def face_size_counts(mesh: PolyMesh) -> dict:
    """Numbers of triangles, quads and other faces.

    Parameters
    ----------
    mesh : PolyMesh or TriMesh
        Any polygon mesh.

    Returns
    -------
    dict
        ``faces``, ``triangles``, ``quads``, ``other`` (int: faces with fewer
        than 3 or more than 4 corners) and ``quad_fraction`` (float,
        ``quads / faces``; 0 without faces).
    """
    mesh = as_poly(mesh)
    sizes = mesh.face_sizes()
    n = int(len(sizes))
    triangles = int(np.count_nonzero(sizes == 3))
    quads = int(np.count_nonzero(sizes == 4))
    return {
        "faces": n,
        "triangles": triangles,
        "quads": quads,
        "other": n - triangles - quads,
        "quad_fraction": quads / n if n else 0.0,
    }


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", u, v)


def _segment_distance2(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) squared distances from points p to segments ab, all (n, 3)."""
    ab = b - a
    length2 = _dot(ab, ab)
    t = np.clip(_dot(p - a, ab) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    d = p - (a + t[:, None] * ab)
    return _dot(d, d)


class _Triangles(NamedTuple):
    """Per-triangle terms of the closest-point test, computed once per surface."""

    a: np.ndarray  # (m, 3) first corner
    ab: np.ndarray  # (m, 3) b - a
    ac: np.ndarray  # (m, 3) c - a
    ab2: np.ndarray  # (m,) |ab|^2
    ac2: np.ndarray  # (m,) |ac|^2
    abac: np.ndarray  # (m,) ab . ac
    degenerate: np.ndarray  # (m,) bool


def _triangles(corners: np.ndarray) -> _Triangles:
    """Closest-point terms of triangles given as (m, 3, 3) corner positions."""
    a = corners[:, 0]
    ab = corners[:, 1] - a
    ac = corners[:, 2] - a
    ab2, ac2, abac = _dot(ab, ab), _dot(ac, ac), _dot(ab, ac)
    degenerate = ab2 * ac2 - abac ** 2 <= _DEGENERATE_SIN2 * ab2 * ac2
    return _Triangles(a, ab, ac, ab2, ac2, abac, degenerate)


def _triangle_distance2(p: np.ndarray, tris: _Triangles, t: np.ndarray) -> np.ndarray:
    """Squared distances from points to triangles.

    Parameters
    ----------
    p : (n, 3) float64
        Points.
    tris : _Triangles
        The triangles of a surface.
    t : (n,) int
        The triangle each point is measured to.

    Returns
    -------
    (n,) float64

    Notes
    -----
    The Voronoi-region closest-point test of Ericson, *Real-Time Collision
    Detection* (2005), Section 5.1.5, evaluated for all pairs at once; its six
    dot products follow from ``ap . ab``, ``ap . ac`` and per-triangle terms.
    Near-degenerate triangles (a corner angle's squared sine below
    ``_DEGENERATE_SIN2``) are measured as the nearest of their three edges,
    which is exact for a segment-shaped triangle.
    """
    ab, ac = tris.ab[t], tris.ac[t]
    ab2, ac2, abac = tris.ab2[t], tris.ac2[t], tris.abac[t]
    ap = p - tris.a[t]
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = d1 - ab2, d2 - abac  # ab . bp, ac . bp
    d5, d6 = d1 - abac, d2 - ac2  # ab . cp, ac . cp
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    area2 = ab2 * ac2 - abac ** 2  # |ab x ac|^2 = va + vb + vc
    bc2 = ab2 + ac2 - 2.0 * abac

    def ratio(num, den):
        return num / np.where(den > 0, den, 1.0)

    # Barycentric (v along ab, w along ac) of the closest point, region by
    # region, from the face inwards to the corners: a later region takes
    # precedence, as an earlier exit does in Ericson's code.
    v, w = ratio(vb, area2), ratio(vc, area2)
    m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)  # edge bc
    t_bc = ratio(d4 - d3, bc2)
    v, w = np.where(m, 1.0 - t_bc, v), np.where(m, t_bc, w)
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)  # edge ac
    v, w = np.where(m, 0.0, v), np.where(m, ratio(d2, ac2), w)
    m = (d6 >= 0) & (d5 <= d6)  # corner c
    v, w = np.where(m, 0.0, v), np.where(m, 1.0, w)
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)  # edge ab
    v, w = np.where(m, ratio(d1, ab2), v), np.where(m, 0.0, w)
    m = (d3 >= 0) & (d4 <= d3)  # corner b
    v, w = np.where(m, 1.0, v), np.where(m, 0.0, w)
    m = (d1 <= 0) & (d2 <= 0)  # corner a
    v, w = np.where(m, 0.0, v), np.where(m, 0.0, w)
    diff = ap - v[:, None] * ab - w[:, None] * ac
    dist2 = _dot(diff, diff)
    k = np.flatnonzero(tris.degenerate[t])
    if len(k):
        # corners and point relative to corner a
        pk, o, bk, ck = ap[k], np.zeros((len(k), 3)), ab[k], ac[k]
        dist2[k] = np.minimum(np.minimum(_segment_distance2(pk, o, bk), _segment_distance2(pk, bk, ck)),
                              _segment_distance2(pk, ck, o))
    return dist2


def _covering_samples(corners: np.ndarray, min_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample points that cover every triangle to within a common radius.

    Triangles larger than the radius are split uniformly into ``k * k``
    similar sub-triangles whose centroids are the samples.

    Parameters
    ----------
    corners : (m, 3, 3) float64
        Triangle corner positions.
    min_samples : int
        Split more finely when there would be fewer samples than this (a
        coarse surface queried by many points).

    Returns
    -------
    samples : (s, 3) float64
        Sample positions.
    sample_triangle : (s,) int64
        The triangle each sample lies on.
    sample_reach : (s,) float64
        Every point of a triangle is within the reach of one of its samples.
    """
    centroid = corners.mean(axis=1)
    reach = np.linalg.norm(corners - centroid[:, None, :], axis=2).max(axis=1)
    m = len(corners)
    # A query ball of radius ~h holds ~(samples / area) * h^2 samples: take the
    # h (among a few quantiles of the triangle reach) that minimises that.
    candidates = np.quantile(reach, [0.5, 0.75, 0.9, 0.97, 1.0])
    candidates = candidates[candidates > 0]
    if len(candidates) == 0:
        return centroid, np.arange(m), reach
    n_samples = np.array([np.sum(np.ceil(reach / h) ** 2) for h in candidates])
    cost = np.where(n_samples <= _MAX_SAMPLES_PER_TRIANGLE * m, n_samples * candidates ** 2, np.inf)
    best = int(np.argmin(cost))
    radius = float(candidates[best])
    if n_samples[best] < min_samples:
        # about min_samples samples: ceil(reach / h)^2 ~ (reach / h)^2
        radius = min(radius, float(np.sqrt(np.sum(reach ** 2) / min_samples)))
    level = np.maximum(np.ceil(reach / radius), 1).astype(np.int64)
    samples = [centroid[level == 1]]
    sample_triangle = [np.flatnonzero(level == 1)]
    for k in np.unique(level[level > 1]):
        tris = np.flatnonzero(level == k)
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        up = i + j <= k - 1
        down = i + j <= k - 2
        # barycentric weights of corners 1 and 2 of the sub-triangle centroids
        w1 = np.r_[(3 * i[up] + 1), (3 * i[down] + 2)] / (3.0 * k)
        w2 = np.r_[(3 * j[up] + 1), (3 * j[down] + 2)] / (3.0 * k)
        c = corners[tris]
        pts = (c[:, None, 0] + w1[None, :, None] * (c[:, None, 1] - c[:, None, 0])
               + w2[None, :, None] * (c[:, None, 2] - c[:, None, 0]))
        samples.append(pts.reshape(-1, 3))
        sample_triangle.append(np.repeat(tris, len(w1)))
    sample_triangle = np.concatenate(sample_triangle)
    # sub-triangles are similar to their triangle, shrunk by the level
    return np.concatenate(samples), sample_triangle, (reach / level)[sample_triangle]


def point_to_surface_distance(points: np.ndarray, surface: TriMesh) -> np.ndarray:
    """Exact distance from each point to the closest point of a triangle surface.

    Parameters
    ----------
    points : (k, 3) float64
        Query points, mm.
    surface : TriMesh
        The surface (at least one triangle).

    Returns
    -------
    (k,) float64
        Euclidean distance from each point to the nearest triangle, mm.

    Raises
    ------
    ValueError
        If the surface has no triangles.

    Notes
    -----
    A k-d tree holds samples that cover each triangle to within the sample's
    reach ``r`` (triangle centroids; large triangles are split into similar
    sub-triangles). For a point, let ``d`` be its exact distance to the
    triangle of its nearest sample: the closest point of the surface is within
    ``r`` of a sample of its triangle, so that sample is within ``d + r`` and
    only triangles with such a sample are measured exactly (Ericson's
    closest-point regions). The candidates come from the point's few nearest
    samples, or from a ball query where those might not hold them all. The
    result is exact up to floating-point rounding; points far from a curved
    surface (near its medial axis) cost the most.
    """
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if surface.n_faces == 0:
        raise ValueError("point_to_surface_distance: the surface has no triangles")
    if len(points) == 0:
        return np.zeros(0)
    corners = surface.vertices[surface.faces]
    samples, sample_triangle, sample_reach = _covering_samples(corners, min(len(points), _MIN_SAMPLES))
    tree = cKDTree(samples)
    tris = _triangles(corners)

    def exact(point_index: np.ndarray, triangle: np.ndarray) -> np.ndarray:
        out = np.empty(len(point_index))
        for s in range(0, len(point_index), _KERNEL_CHUNK):
            chunk = slice(s, s + _KERNEL_CHUNK)
            out[chunk] = _triangle_distance2(points[point_index[chunk]], tris, triangle[chunk])
        return out

    # Candidates of each point: samples s with |p - s| <= upper + reach(s),
    # where upper is the exact distance to the nearest sample's triangle. The
    # k nearest samples hold them all unless the k-th is nearer than
    # upper + max reach; those points ask the tree for a ball.
    k = min(_NEAREST, len(samples))
    near_distance, near = tree.query(points, k=k, workers=-1)
    near_distance, near = near_distance.reshape(len(points), k), near.reshape(len(points), k)
    upper = np.sqrt(exact(np.arange(len(points)), sample_triangle[near[:, 0]]))
    scale = float(np.ptp(samples, axis=0).max()) + 1.0
    slack = 1e-9 * upper + 1e-12 * scale
    best = upper ** 2
    in_reach = near_distance <= (upper + slack)[:, None] + sample_reach[near]
    in_reach[:, 0] = False  # measured already
    complete = (k == len(samples)) | (near_distance[:, -1] > upper + sample_reach.max() + slack)
    in_reach[~complete] = False
    point_index, sample = np.nonzero(in_reach)
    batches = [(point_index, near[point_index, sample])]
    batches += _ball_pairs(tree, points, np.flatnonzero(~complete), upper + sample_reach.max() + slack)
    for point_index, sample in batches:
        # a split triangle found through several samples is measured several
        # times: cheaper than removing the repeats
        dist2 = exact(point_index, sample_triangle[sample])
        if len(dist2):
            # pairs come grouped by point
            first = np.flatnonzero(np.r_[True, point_index[1:] != point_index[:-1]])
            owner = point_index[first]
            best[owner] = np.minimum(best[owner], np.minimum.reduceat(dist2, first))
    return np.sqrt(best)


def _ball_pairs(tree: cKDTree, points: np.ndarray, which: np.ndarray, radius: np.ndarray) -> list:
    """(point index, sample index) pairs of the samples within ``radius`` of
    ``points[which]``, in batches of about ``_BALL_BATCH`` pairs, grouped by point."""
    if len(which) == 0:
        return []
    counts = tree.query_ball_point(points[which], radius[which], workers=-1, return_length=True)
    batch = np.cumsum(counts) // _BALL_BATCH
    pairs = []
    for b in np.unique(batch):
        chosen = which[batch == b]
        neighbours = tree.query_ball_point(points[chosen], radius[chosen], workers=-1, return_sorted=False)
        lengths = np.fromiter(map(len, neighbours), dtype=np.int64, count=len(chosen))
        flat = np.fromiter(itertools.chain.from_iterable(neighbours), dtype=np.int64, count=int(lengths.sum()))
        pairs.append((np.repeat(chosen, lengths), flat))
    return pairs


def sample_surface(mesh: TriMesh, n_samples: int, *, seed: int = 0) -> np.ndarray:
    """Points drawn uniformly by area on a triangle surface.

    Parameters
    ----------
    mesh : TriMesh
        The surface.
    n_samples : int
        Number of points.
    seed : int
        Seed of the random generator (same seed, same points).

    Returns
    -------
    (n_samples, 3) float64
        Points on the surface, mm.
    """
    rng = np.random.default_rng(seed)
    areas = mesh.face_areas()
    total = areas.sum()
    if n_samples <= 0 or mesh.n_faces == 0 or total <= 0:
        return np.zeros((0, 3))
    cumulative = np.cumsum(areas)
    face = np.searchsorted(cumulative, rng.random(n_samples) * cumulative[-1], side="right")
    face = np.minimum(face, mesh.n_faces - 1)
    r1 = np.sqrt(rng.random(n_samples))
    r2 = rng.random(n_samples)
    c = mesh.vertices[mesh.faces[face]]
    return ((1.0 - r1)[:, None] * c[:, 0] + (r1 * (1.0 - r2))[:, None] * c[:, 1]
            + (r1 * r2)[:, None] * c[:, 2])


def _surface_points(mesh: TriMesh, n_samples: int, seed: int) -> tuple[np.ndarray, int]:
    """(k, 3) float64: the used vertices of a surface, then area-weighted samples;
    and the number of vertices at the front."""
    vertices = mesh.vertices[np.unique(mesh.faces)]
    return np.concatenate([vertices, sample_surface(mesh, n_samples, seed=seed)]), len(vertices)


def _sample_count(mesh: TriMesh, n_samples: int | None, samples_per_area: float | None) -> int:
    if samples_per_area is not None:
        return max(int(np.ceil(samples_per_area * mesh.area())), 1000)
    return 100_000 if n_samples is None else int(n_samples)


def hausdorff_distance(a: TriMesh, b: TriMesh, *, n_samples: int | None = None,
                       samples_per_area: float | None = None, seed: int = 0) -> tuple[float, float]:
    """Two-sided Hausdorff distance between two triangle surfaces, by sampling.

    Parameters
    ----------
    a, b : TriMesh
        The two surfaces (each at least one triangle).
    n_samples : int, optional
        Points sampled on each surface (default 100,000 when neither this nor
        ``samples_per_area`` is given).
    samples_per_area : float, optional
        Points per mm^2 of each surface instead (at least 1,000 points).
    seed : int
        Seed of the sampling (``a`` uses ``seed``, ``b`` uses ``seed + 1``).

    Returns
    -------
    a_to_b : float
        Largest distance from a point of ``a`` to the surface ``b``, mm.
    b_to_a : float
        Largest distance from a point of ``b`` to the surface ``a``, mm.

    Raises
    ------
    ValueError
        If either surface has no triangles.

    Notes
    -----
    Each side takes its surface's vertices plus area-weighted samples and
    measures their exact distances to the other surface
    (:func:`point_to_surface_distance`). The result is a lower bound of the
    true Hausdorff distance that converges to it as the samples get denser:
    with samples every ``s`` mm it is short by at most about ``s`` (the
    distance to a surface changes by at most the distance moved).
    """
    pa, _ = _surface_points(a, _sample_count(a, n_samples, samples_per_area), seed)
    pb, _ = _surface_points(b, _sample_count(b, n_samples, samples_per_area), seed + 1)
    return float(point_to_surface_distance(pa, b).max()), float(point_to_surface_distance(pb, a).max())


def remesh_quality(output: PolyMesh, input: TriMesh, target_edge: float, *,
                   n_samples: int = 100_000, seed: int = 0) -> dict:
    """Everything a remesh benchmark reports about one output mesh.

    Parameters
    ----------
    output : PolyMesh
        The remeshed surface (any polygons; fan-triangulated for distances).
    input : TriMesh
        The surface it was made from.
    target_edge : float
        Edge length the distances are measured in, mm (> 0).
    n_samples : int
        Points sampled on each surface for the Hausdorff distance.
    seed : int
        Seed of that sampling (the same points as :func:`hausdorff_distance`).

    Returns
    -------
    dict
        JSON-serialisable:

        - ``target_edge`` (mm);
        - ``faces``, ``triangles``, ``quads``, ``other``, ``quad_fraction``
          (see :func:`face_size_counts`) and ``tri_quad_only`` (bool);
        - ``edge_mean``, ``edge_std``, ``edge_min``, ``edge_max`` as fractions of
          ``target_edge``, and ``edge_cv``;
        - ``irregular_vertices`` (interior, valence not 4);
        - ``vertex_distance_max``, ``vertex_distance_mean``: distance of the
          output's vertices from the input surface / ``target_edge``;
        - ``hausdorff_out_to_in``, ``hausdorff_in_to_out``, ``hausdorff``
          (their maximum) / ``target_edge``;
        - ``genus_in``, ``genus_out``, ``boundary_loops_in``,
          ``boundary_loops_out``, ``components_in``, ``components_out``.

    Raises
    ------
    ValueError
        If ``target_edge`` is not positive or either mesh has no faces.
    """
    if not target_edge > 0:
        raise ValueError(f"remesh_quality: target_edge must be > 0, got {target_edge}")
    if output.n_faces == 0 or input.n_faces == 0:
        raise ValueError(f"remesh_quality: empty mesh (output {output.n_faces} faces, input {input.n_faces})")
    target_edge = float(target_edge)
    faces = face_size_counts(output)
    edges = edge_length_stats(output)
    out_tri = output.triangulate()
    # as hausdorff_distance(out_tri, input), keeping the vertices' distances
    out_points, n_out_vertices = _surface_points(out_tri, n_samples, seed)
    out_distance = point_to_surface_distance(out_points, input)
    vertex_distance = out_distance[:n_out_vertices]
    out_to_in = float(out_distance.max())
    in_to_out = float(point_to_surface_distance(_surface_points(input, n_samples, seed + 1)[0], out_tri).max())
    topo_in, topo_out = summarize(input), summarize(output)
    return {
        "target_edge": float(target_edge),
        **faces,
        "tri_quad_only": faces["other"] == 0,
        "edge_mean": edges["mean"] / target_edge,
        "edge_std": edges["std"] / target_edge,
        "edge_min": edges["min"] / target_edge,
        "edge_max": edges["max"] / target_edge,
        "edge_cv": edges["cv"],
        "irregular_vertices": irregular_vertices(output),
        "vertex_distance_max": float(vertex_distance.max()) / target_edge,
        "vertex_distance_mean": float(vertex_distance.mean()) / target_edge,
        "hausdorff_out_to_in": out_to_in / target_edge,
        "hausdorff_in_to_out": in_to_out / target_edge,
        "hausdorff": max(out_to_in, in_to_out) / target_edge,
        "genus_in": topo_in.genus,
        "genus_out": topo_out.genus,
        "boundary_loops_in": topo_in.n_boundary_loops,
        "boundary_loops_out": topo_out.n_boundary_loops,
        "components_in": topo_in.n_components,
        "components_out": topo_out.n_components,
    }
