"""Gaps between the triangles of swept yarn meshes, with a BVH (``wp.Mesh``).

:func:`mesh_gaps` measures, for every triangle, the distance to the nearest
triangle that belongs to another yarn part: another yarn, or the same yarn
farther than ``exclude`` along it (the neighbours along a yarn always touch,
so they are not contacts). Each triangle knows its yarn and where it lies
along the yarn's centreline (arc length), so that exclusion is decided pair
by pair, as the centreline check decides it. The distance between two
triangles is exact: the smallest of the six vertex-triangle and nine
edge-edge distances, or 0 when the triangles intersect.
"""

from __future__ import annotations

import numpy as np

from knitfab.kernels import warp
from knitfab.kernels.contact import neighbours_along, segment_closest

wp = warp()


@wp.func
def point_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> float:
    """Distance from p to the triangle abc (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return wp.length(ap)
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return wp.length(bp)
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return wp.length(p - (a + v * ab))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return wp.length(cp)
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return wp.length(p - (a + w * ac))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return wp.length(p - (b + w * (c - b)))
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return wp.length(p - (a + ab * v + ac * w))


@wp.func
def edge_edge(p0: wp.vec3, p1: wp.vec3, q0: wp.vec3, q1: wp.vec3) -> float:
    st = segment_closest(p0, p1, q0, q1)
    return wp.length((p0 + st[0] * (p1 - p0)) - (q0 + st[1] * (q1 - q0)))


@wp.func
def triangle_triangle(a0: wp.vec3, a1: wp.vec3, a2: wp.vec3, b0: wp.vec3, b1: wp.vec3, b2: wp.vec3) -> float:
    if wp.intersect_tri_tri(a0, a1, a2, b0, b1, b2) != 0:
        return 0.0
    d = point_triangle(a0, b0, b1, b2)
    d = wp.min(d, point_triangle(a1, b0, b1, b2))
    d = wp.min(d, point_triangle(a2, b0, b1, b2))
    d = wp.min(d, point_triangle(b0, a0, a1, a2))
    d = wp.min(d, point_triangle(b1, a0, a1, a2))
    d = wp.min(d, point_triangle(b2, a0, a1, a2))
    d = wp.min(d, edge_edge(a0, a1, b0, b1))
    d = wp.min(d, edge_edge(a0, a1, b1, b2))
    d = wp.min(d, edge_edge(a0, a1, b2, b0))
    d = wp.min(d, edge_edge(a1, a2, b0, b1))
    d = wp.min(d, edge_edge(a1, a2, b1, b2))
    d = wp.min(d, edge_edge(a1, a2, b2, b0))
    d = wp.min(d, edge_edge(a2, a0, b0, b1))
    d = wp.min(d, edge_edge(a2, a0, b1, b2))
    d = wp.min(d, edge_edge(a2, a0, b2, b0))
    return d


@wp.kernel
def _bounds(V: wp.array(dtype=wp.vec3), F: wp.array(dtype=wp.int32), centre: wp.array(dtype=wp.vec3),
            radius: wp.array(dtype=float)):
    t = wp.tid()
    a = V[F[3 * t]]
    b = V[F[3 * t + 1]]
    c = V[F[3 * t + 2]]
    m = (a + b + c) / 3.0
    centre[t] = m
    radius[t] = wp.max(wp.max(wp.length(a - m), wp.length(b - m)), wp.length(c - m))


@wp.func
def _close(t: int, u: int, V: wp.array(dtype=wp.vec3), F: wp.array(dtype=wp.int32),
           centre: wp.array(dtype=wp.vec3), radius: wp.array(dtype=float), tri_yarn: wp.array(dtype=wp.int32),
           tri_s: wp.array(dtype=float), loop_length: wp.array(dtype=float), exclude: float, search: float) -> float:
    """Distance between triangles t and u when they are different yarn parts and may be within ``search``;
    otherwise a value of at least ``search``."""
    yt = tri_yarn[t]
    yu = tri_yarn[u]
    if yu == yt and neighbours_along(yt, yu, tri_s[t], tri_s[u], loop_length[yt], exclude):
        return search
    # bounding spheres first: most triangles the box finds are farther than the search
    if wp.length(centre[u] - centre[t]) - radius[u] - radius[t] >= search:
        return search
    return triangle_triangle(V[F[3 * t]], V[F[3 * t + 1]], V[F[3 * t + 2]], V[F[3 * u]], V[F[3 * u + 1]],
                             V[F[3 * u + 2]])


@wp.func
def _box(t: int, V: wp.array(dtype=wp.vec3), F: wp.array(dtype=wp.int32), search: float, mesh: wp.uint64):
    a0 = V[F[3 * t]]
    a1 = V[F[3 * t + 1]]
    a2 = V[F[3 * t + 2]]
    lo = wp.min(wp.min(a0, a1), a2) - wp.vec3(search, search, search)
    hi = wp.max(wp.max(a0, a1), a2) + wp.vec3(search, search, search)
    return wp.mesh_query_aabb(mesh, lo, hi)


@wp.kernel
def _gaps(mesh: wp.uint64, V: wp.array(dtype=wp.vec3), F: wp.array(dtype=wp.int32),
          centre: wp.array(dtype=wp.vec3), radius: wp.array(dtype=float),
          tri_yarn: wp.array(dtype=wp.int32), tri_s: wp.array(dtype=float), loop_length: wp.array(dtype=float),
          exclude: float, search: float, first: int, stride: int, n_yarns: int,
          nearest: wp.array(dtype=float), yarn_pair: wp.array(dtype=float)):
    t = first + stride * wp.tid()
    yt = tri_yarn[t]
    query = _box(t, V, F, search, mesh)
    u = int(0)
    while wp.mesh_query_aabb_next(query, u):
        if u <= t:
            continue
        d = _close(t, u, V, F, centre, radius, tri_yarn, tri_s, loop_length, exclude, search)
        if d < search:
            yu = tri_yarn[u]
            wp.atomic_min(nearest, t, d)
            wp.atomic_min(nearest, u, d)
            wp.atomic_min(yarn_pair, wp.min(yt, yu) * n_yarns + wp.max(yt, yu), d)


@wp.kernel
def _partners(mesh: wp.uint64, V: wp.array(dtype=wp.vec3), F: wp.array(dtype=wp.int32),
              centre: wp.array(dtype=wp.vec3), radius: wp.array(dtype=float),
              tri_yarn: wp.array(dtype=wp.int32), tri_s: wp.array(dtype=float), loop_length: wp.array(dtype=float),
              exclude: float, search: float, nearest: wp.array(dtype=float), which: wp.array(dtype=wp.int32),
              partner: wp.array(dtype=wp.int32)):
    i = wp.tid()
    t = which[i]
    query = _box(t, V, F, search, mesh)
    u = int(0)
    while wp.mesh_query_aabb_next(query, u):
        if u == t:
            continue
        d = _close(t, u, V, F, centre, radius, tri_yarn, tri_s, loop_length, exclude, search)
        if d <= nearest[t]:
            partner[i] = u
            break
def mesh_gaps(vertices: np.ndarray, triangles: np.ndarray, tri_yarn: np.ndarray, tri_s: np.ndarray,
              loop_length: np.ndarray, *, exclude: float, search: float, report: float,
              device: str = "cpu", threads: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                              np.ndarray]:
    """Triangle gaps of a set of yarn meshes.

    Parameters
    ----------
    vertices : (v, 3) float
        All yarns' vertices (mm).
    triangles : (t, 3) int
    tri_yarn : (t,) int
        The yarn of each triangle.
    tri_s : (t,) float
        Arc length along its yarn's centreline where each triangle lies.
    loop_length : (n,) float
        Length of each closed yarn (0 for open ones), to measure along it the shorter way round.
    exclude : float
        Triangles of one yarn closer than this along it are neighbours, not compared.
    search : float
        Pairs farther apart than this are not measured.
    report : float
        Each triangle closer than this to another yarn part is returned with its nearest partner.
    device : str
    threads : int
        On the CPU, launches run in this many threads at once (each launch uses one core).

    Returns
    -------
    nearest : (t,) float32
        Each triangle's distance to the nearest non-neighbouring triangle, ``inf`` beyond ``search``.
    pair_a, pair_b : (k,) int32
        Every triangle closer than ``report`` to another yarn part, and that part's nearest triangle.
    pair_distance : (k,) float32
    yarn_pairs : (n, n) float32
        Smallest distance between each two yarns (a, b), a <= b (``inf`` beyond ``search``; the
        diagonal: between parts of one yarn).
    """
    d = device
    n_tri = len(triangles)
    n_yarns = len(loop_length)
    nearest = wp.full(n_tri, float("inf"), dtype=float, device=d)
    yarn_pair = wp.full(n_yarns * n_yarns, float("inf"), dtype=float, device=d)
    if n_tri == 0:
        z = np.zeros(0, np.int32)
        return nearest.numpy(), z, z, np.zeros(0, np.float32), yarn_pair.numpy().reshape(n_yarns, n_yarns)
    V = wp.array(np.asarray(vertices, dtype=np.float32), dtype=wp.vec3, device=d)
    F = wp.array(np.asarray(triangles, dtype=np.int32).reshape(-1), dtype=wp.int32, device=d)
    mesh = wp.Mesh(points=V, indices=F)
    centre = wp.empty(n_tri, dtype=wp.vec3, device=d)
    radius = wp.empty(n_tri, dtype=float, device=d)
    wp.launch(_bounds, dim=n_tri, device=d, inputs=[V, F, centre, radius])
    ty = wp.array(np.asarray(tri_yarn, dtype=np.int32), dtype=wp.int32, device=d)
    ts = wp.array(np.asarray(tri_s, dtype=np.float32), dtype=float, device=d)
    ll = wp.array(np.asarray(loop_length, dtype=np.float32), dtype=float, device=d)
    parts = max(1, int(threads)) if str(d).startswith("cpu") else 1

    def launch(first):
        # triangles first, first + parts, ...: interleaved, so that each thread gets as much work
        wp.launch(_gaps, dim=(n_tri - first + parts - 1) // parts, device=d,
                  inputs=[mesh.id, V, F, centre, radius, ty, ts, ll, float(exclude), float(search), int(first),
                          int(parts), int(n_yarns), nearest, yarn_pair])

    if parts == 1:
        launch(0)
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=parts) as pool:
            list(pool.map(launch, range(parts)))
    near = nearest.numpy()
    which = np.flatnonzero(near < report).astype(np.int32)
    partner = np.full(len(which), -1, dtype=np.int32)
    if len(which):
        which_w = wp.array(which, dtype=wp.int32, device=d)
        partner_w = wp.array(partner, dtype=wp.int32, device=d)
        wp.launch(_partners, dim=len(which), device=d,
                  inputs=[mesh.id, V, F, centre, radius, ty, ts, ll, float(exclude), float(search), nearest, which_w,
                          partner_w])
        partner = partner_w.numpy()
    found = partner >= 0
    return near, which[found], partner[found], near[which[found]].astype(np.float32), \
        yarn_pair.numpy().reshape(n_yarns, n_yarns)
