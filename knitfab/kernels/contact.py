"""Yarn contact kernels: close segment pairs with a hash grid, exact distances, projection apart.

A yarn model here is a set of polylines (the control points, or a refined
sampling of the Catmull-Rom curves), flattened into one point array with
per-segment tables (:class:`Segments`). Two segments are *neighbours* when
they lie on the same yarn less than ``exclude`` apart along it (around a
closed yarn, the shorter way); only non-neighbouring pairs are contacts.

:func:`close_pairs` finds every non-neighbouring pair of segments closer
than a radius, exactly (segment-segment distance), with ``wp.HashGrid`` over
the segment midpoints. :func:`push_apart` accumulates, for the pairs closer
than a target, the displacements that would separate them (each side half
the shortfall, shared by the segment's ends by where its closest point
lies), for a Jacobi step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from knitfab.kernels import warp

wp = warp()


@wp.func
def segment_closest(p0: wp.vec3, p1: wp.vec3, q0: wp.vec3, q1: wp.vec3) -> wp.vec2:
    """Parameters (s, t) of the closest points p0 + s (p1 - p0) and q0 + t (q1 - q0)."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    c = wp.dot(d1, r)
    b = wp.dot(d1, d2)
    denom = a * e - b * b
    s = float(0.0)
    if denom > 1.0e-12 * a * e and denom > 0.0:
        s = wp.clamp((b * f - c * e) / denom, 0.0, 1.0)
    t = float(0.0)
    if e > 0.0:
        t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        if a > 0.0:
            s = wp.clamp(-c / a, 0.0, 1.0)
    elif t > 1.0:
        t = 1.0
        if a > 0.0:
            s = wp.clamp((b - c) / a, 0.0, 1.0)
    return wp.vec2(s, t)


@wp.func
def segment_distance(p0: wp.vec3, p1: wp.vec3, q0: wp.vec3, q1: wp.vec3) -> float:
    """The distance between the segments p0-p1 and q0-q1."""
    st = segment_closest(p0, p1, q0, q1)
    return wp.length((p0 + st[0] * (p1 - p0)) - (q0 + st[1] * (q1 - q0)))


@wp.func
def pair_normal(delta: wp.vec3, r: float, scale: float, d1: wp.vec3, d2: wp.vec3) -> wp.vec3:
    """Unit direction from the second segment's closest point to the first's (``delta``, of length
    ``r``); for segments touching (under 1e-9 ``scale``), across both (directions d1, d2)."""
    if r > 1.0e-9 * scale:
        return delta / r
    across = wp.cross(d1, d2)
    if wp.length(across) > 0.0:
        return wp.normalize(across)
    return wp.vec3(0.0, 0.0, 1.0)


@wp.func
def inner_along(si: float, li: float, sj: float, lj: float, loop_length: float) -> float:
    """How far apart along their yarn the nearest ends of two segments of it are (starts ``si``,
    ``sj``, lengths ``li``, ``lj``; around a closed yarn, the shorter way)."""
    a = si
    la = li
    b = sj
    lb = lj
    if a > b:
        a = sj
        la = lj
        b = si
        lb = li
    along = b - a - la
    if loop_length > 0.0:
        along = wp.min(along, a + loop_length - b - lb)
    return along


@wp.func
def neighbours_along(ci: int, cj: int, si: float, sj: float, loop_length: float, exclude: float) -> bool:
    if ci != cj:
        return False
    along = wp.abs(si - sj)
    if loop_length > 0.0:
        along = wp.min(along, loop_length - along)
    return along <= exclude


@wp.kernel
def _find_pairs(grid: wp.uint64, mid: wp.array(dtype=wp.vec3), X: wp.array(dtype=wp.vec3),
                seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
                seg_curve: wp.array(dtype=wp.int32), seg_s: wp.array(dtype=float),
                loop_length: wp.array(dtype=float), active: wp.array(dtype=wp.int32),
                query_radius: float, radius: float, exclude: float, fold_from: float, capacity: int,
                count: wp.array(dtype=wp.int32), out_i: wp.array(dtype=wp.int32),
                out_j: wp.array(dtype=wp.int32), out_d: wp.array(dtype=float), out_s: wp.array(dtype=float)):
    """The non-neighbouring pairs closer than ``radius`` (``out_s`` -1) and, with ``fold_from`` >= 0,
    the neighbours whose nearest ends are more than ``fold_from`` apart along their yarn (the two sides
    of a fold; ``out_s`` that distance)."""
    i = wp.tid()
    if active[i] == 0:
        return
    p0 = X[seg_a[i]]
    p1 = X[seg_b[i]]
    ci = seg_curve[i]
    query = wp.hash_grid_query(grid, mid[i], query_radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        # each pair once: by the lower index when both are active, else by the active one
        if j == i or (j < i and active[j] != 0):
            continue
        # the grid returns whole cells: midpoints farther apart than the reach cannot be a pair
        if wp.length(mid[j] - mid[i]) > query_radius:
            continue
        q0 = X[seg_a[j]]
        q1 = X[seg_b[j]]
        fold = float(-1.0)
        if neighbours_along(ci, seg_curve[j], seg_s[i], seg_s[j], loop_length[ci], exclude):
            if fold_from < 0.0:
                continue
            fold = inner_along(seg_s[i], wp.length(p1 - p0), seg_s[j], wp.length(q1 - q0), loop_length[ci])
            if fold <= fold_from:
                continue
        dist = segment_distance(p0, p1, q0, q1)
        if dist < radius:
            slot = wp.atomic_add(count, 0, 1)
            if slot < capacity:
                out_i[slot] = i
                out_j[slot] = j
                out_d[slot] = dist
                out_s[slot] = fold


@wp.func
def push_pair(X: wp.array(dtype=wp.vec3), seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
              i: int, j: int, goal: float, scale: float, ref: float, disp: wp.array(dtype=wp.vec3),
              weight: wp.array(dtype=float), near: wp.array(dtype=float), closest: wp.array(dtype=float),
              floor: float, use_floor: int, emphasis: float):
    """One pair's share of :func:`_push`."""
    a0 = seg_a[i]
    a1 = seg_b[i]
    b0 = seg_a[j]
    b1 = seg_b[j]
    p0 = X[a0]
    p1 = X[a1]
    q0 = X[b0]
    q1 = X[b1]
    st = segment_closest(p0, p1, q0, q1)
    s = st[0]
    t = st[1]
    delta = (p0 + s * (p1 - p0)) - (q0 + t * (q1 - q0))
    r = wp.length(delta)
    rn = r
    if use_floor != 0:
        rn = wp.max(r, floor)
    wp.atomic_min(near, a0, rn)
    wp.atomic_min(near, a1, rn)
    wp.atomic_min(near, b0, rn)
    wp.atomic_min(near, b1, rn)
    wp.atomic_min(closest, 0, r * ref / goal)
    target = scale * goal
    if r < target:
        n = pair_normal(delta, r, target, p1 - p0, q1 - q0)
        c = float(1.0)
        if emphasis > 0.0:
            c = 1.0 / wp.max(r / target, emphasis)
        push = 0.5 * c * (target - r) * n
        wp.atomic_add(disp, a0, (1.0 - s) * push)
        wp.atomic_add(disp, a1, s * push)
        wp.atomic_add(disp, b0, -(1.0 - t) * push)
        wp.atomic_add(disp, b1, -t * push)
        wp.atomic_add(weight, a0, c * (1.0 - s))
        wp.atomic_add(weight, a1, c * s)
        wp.atomic_add(weight, b0, c * (1.0 - t))
        wp.atomic_add(weight, b1, c * t)


@wp.kernel
def _push(X: wp.array(dtype=wp.vec3), seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
          pair_i: wp.array(dtype=wp.int32), pair_j: wp.array(dtype=wp.int32), goal: wp.array(dtype=float),
          scale: float, ref: float, disp: wp.array(dtype=wp.vec3), weight: wp.array(dtype=float),
          near: wp.array(dtype=float), closest: wp.array(dtype=float), floor: wp.array(dtype=float),
          use_floor: int, emphasis: float):
    """Jacobi sums that push the pairs closer than their target (``scale`` times their ``goal``; 0
    measures only) apart (each side half the shortfall, shared by a segment's ends by where its closest
    point lies); per point the distance of the closest pair it belongs to, and in ``closest`` the
    smallest distance as a share of its goal, times ``ref``. With ``use_floor``, a pair counts in
    ``near`` as at least ``floor`` (per pair) apart. With ``emphasis`` > 0 a pair counts in the means
    by the inverse of its distance as a share of its target (at most 1 / ``emphasis``): the closest
    pairs set the direction a point moves in."""
    m = wp.tid()
    push_pair(X, seg_a, seg_b, pair_i[m], pair_j[m], goal[m], scale, ref, disp, weight, near, closest,
              floor[m], use_floor, emphasis)


@wp.kernel
def _push_within(X: wp.array(dtype=wp.vec3), seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
                 pair_i: wp.array(dtype=wp.int32), pair_j: wp.array(dtype=wp.int32), goal: wp.array(dtype=float),
                 scale: float, ref: float, disp: wp.array(dtype=wp.vec3), weight: wp.array(dtype=float),
                 near: wp.array(dtype=float), closest: wp.array(dtype=float), then: wp.array(dtype=float),
                 reach: wp.array(dtype=float), moved: wp.array(dtype=float)):
    """:func:`_push` (no floor, no emphasis) over the pairs that may now be closer than their
    ``reach``: a pair ``then`` apart when the segments last stood where ``moved`` (per segment) is
    measured from is now at least ``then`` less both segments' moves apart; the pairs that are surely
    as far as their reach are skipped."""
    m = wp.tid()
    i = pair_i[m]
    j = pair_j[m]
    if then[m] - moved[i] - moved[j] >= reach[m]:
        return
    push_pair(X, seg_a, seg_b, i, j, goal[m], scale, ref, disp, weight, near, closest, 0.0, 0, 0.0)


@wp.kernel
def _pair_distances(X: wp.array(dtype=wp.vec3), seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
                    pair_i: wp.array(dtype=wp.int32), pair_j: wp.array(dtype=wp.int32), goal: wp.array(dtype=float),
                    ref: float, out: wp.array(dtype=float), closest: wp.array(dtype=float)):
    """The distance of each listed segment pair, and in ``closest`` the smallest as a share of its
    ``goal``, times ``ref`` (as :func:`_push` measures it)."""
    m = wp.tid()
    i = pair_i[m]
    j = pair_j[m]
    r = segment_distance(X[seg_a[i]], X[seg_b[i]], X[seg_a[j]], X[seg_b[j]])
    out[m] = r
    wp.atomic_min(closest, 0, r * ref / goal[m])


@wp.kernel
def _segments_moved(X: wp.array(dtype=wp.vec3), ref: wp.array(dtype=wp.vec3), seg_a: wp.array(dtype=wp.int32),
                    seg_b: wp.array(dtype=wp.int32), out: wp.array(dtype=float)):
    """How far each segment has moved from ``ref``: the farther of its two ends."""
    k = wp.tid()
    a = seg_a[k]
    b = seg_b[k]
    out[k] = wp.max(wp.length(X[a] - ref[a]), wp.length(X[b] - ref[b]))


@wp.func
def limited(m: wp.vec3, near: float, max_step: float, share: float) -> wp.vec3:
    """Step ``m`` shortened to at most ``max_step`` and ``share`` times ``near``."""
    length = wp.length(m)
    limit = wp.min(max_step, share * near)
    if length > limit:
        return m * (limit / length)
    return m


@wp.kernel
def _apply(X: wp.array(dtype=wp.vec3), disp: wp.array(dtype=wp.vec3), weight: wp.array(dtype=float),
           free: wp.array(dtype=wp.int32), touched: wp.array(dtype=wp.int32), near: wp.array(dtype=float),
           max_step: float, share: float):
    """Move each free point by its mean push, at most ``max_step`` and ``share`` times the distance of
    the closest listed pair it belongs to (``near``)."""
    p = wp.tid()
    w = weight[p]
    if w <= 0.0:
        return
    touched[p] = 1
    if free[p] == 0:
        return
    X[p] = X[p] + limited(disp[p] / w, near[p], max_step, share)


@wp.kernel
def _smooth(X: wp.array(dtype=wp.vec3), X0: wp.array(dtype=wp.vec3), prev: wp.array(dtype=wp.int32),
            next: wp.array(dtype=wp.int32), free: wp.array(dtype=wp.int32), amount: float,
            out: wp.array(dtype=wp.vec3)):
    """out = X0 + the displacement X - X0 moved ``amount`` of the way to its mean along the curve."""
    p = wp.tid()
    D = X[p] - X0[p]
    if free[p] == 0:
        out[p] = X[p]
        return
    a = prev[p]
    b = next[p]
    mean = 0.5 * ((X[a] - X0[a]) + (X[b] - X0[b]))
    out[p] = X0[p] + D + amount * (mean - D)


@wp.kernel
def _limit_step(X: wp.array(dtype=wp.vec3), X_prev: wp.array(dtype=wp.vec3), near: wp.array(dtype=float),
                max_step: float, share: float):
    """Shorten each point's step from ``X_prev`` to at most ``max_step`` and ``share`` times ``near``."""
    p = wp.tid()
    X[p] = X_prev[p] + limited(X[p] - X_prev[p], near[p], max_step, share)


@wp.kernel
def _passed_through(before: wp.array(dtype=wp.vec3), after: wp.array(dtype=wp.vec3),
                    seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
                    pair_i: wp.array(dtype=wp.int32), pair_j: wp.array(dtype=wp.int32),
                    floor: wp.array(dtype=float), reach: float, count: wp.array(dtype=wp.int32)):
    """Count the pairs (``floor`` 0: their side decided) that passed through each other between
    ``before`` and ``after``: within ``reach``, their closest points inside both segments at both
    ends of the motion, the normal of the two (the cross product of their directions) the same way,
    and the gap between the closest points along it turned over."""
    m = wp.tid()
    if floor[m] > 0.0:
        return
    i = pair_i[m]
    j = pair_j[m]
    p0 = before[seg_a[i]]
    p1 = before[seg_b[i]]
    q0 = before[seg_a[j]]
    q1 = before[seg_b[j]]
    u0 = after[seg_a[i]]
    u1 = after[seg_b[i]]
    w0 = after[seg_a[j]]
    w1 = after[seg_b[j]]
    st = segment_closest(p0, p1, q0, q1)
    uv = segment_closest(u0, u1, w0, w1)
    # closest points inside both segments at both ends (not clamped to an end, past which the
    # segments can slide without meeting)
    if st[0] <= 0.0 or st[0] >= 1.0 or st[1] <= 0.0 or st[1] >= 1.0:
        return
    if uv[0] <= 0.0 or uv[0] >= 1.0 or uv[1] <= 0.0 or uv[1] >= 1.0:
        return
    g0 = (p0 + st[0] * (p1 - p0)) - (q0 + st[1] * (q1 - q0))
    g1 = (u0 + uv[0] * (u1 - u0)) - (w0 + uv[1] * (w1 - w0))
    if wp.min(wp.length(g0), wp.length(g1)) > reach:
        return
    n0 = wp.cross(p1 - p0, q1 - q0)
    n1 = wp.cross(u1 - u0, w1 - w0)
    # the same normal (not turned through parallel), the gap along it turned over
    if wp.dot(n0, n1) > 0.0 and wp.dot(g0, n0) * wp.dot(g1, n1) < 0.0:
        wp.atomic_add(count, 0, 1)


@wp.kernel
def _pierce_counts(rim: wp.array(dtype=wp.vec3), rim_off: wp.array(dtype=wp.int32),
                   path: wp.array(dtype=wp.vec3), path_off: wp.array(dtype=wp.int32),
                   out: wp.array(dtype=wp.int32)):
    """Per k: crossings of polyline path k through the disk spanned, as a fan from its centroid, by
    closed rim k (segment-triangle tests, half-open along the segment)."""
    k = wp.tid()
    r0 = rim_off[k]
    r1 = rim_off[k + 1]
    c = wp.vec3(0.0, 0.0, 0.0)
    lo = rim[r0]
    hi = rim[r0]
    for t in range(r0, r1):
        c = c + rim[t]
        lo = wp.min(lo, rim[t])
        hi = wp.max(hi, rim[t])
    c = c / float(r1 - r0)
    count = int(0)
    for s in range(path_off[k], path_off[k + 1] - 1):
        p = path[s]
        q = path[s + 1]
        s_lo = wp.min(p, q)
        s_hi = wp.max(p, q)
        if s_hi[0] < lo[0] or s_hi[1] < lo[1] or s_hi[2] < lo[2]:
            continue
        if s_lo[0] > hi[0] or s_lo[1] > hi[1] or s_lo[2] > hi[2]:
            continue
        d = q - p
        for t in range(r0, r1):
            a = rim[t]
            b = rim[r0]
            if t + 1 < r1:
                b = rim[t + 1]
            e1 = a - c
            e2 = b - c
            h = wp.cross(d, e2)
            det = wp.dot(e1, h)
            if wp.abs(det) <= 1.0e-18:
                continue
            inv = 1.0 / det
            sv = p - c
            u = wp.dot(sv, h) * inv
            qv = wp.cross(sv, e1)
            v = wp.dot(d, qv) * inv
            tt = wp.dot(e2, qv) * inv
            if u >= 0.0 and v >= 0.0 and u + v <= 1.0 and tt >= 0.0 and tt < 1.0:
                count += 1
    out[k] = count


def pierce_counts(rims: np.ndarray, rim_off: np.ndarray, paths: np.ndarray, path_off: np.ndarray,
                  device: str = "cpu") -> np.ndarray:
    """Per k: crossings of path k (points paths[path_off[k]:path_off[k + 1]]) through the disk of rim k
    (rims[rim_off[k]:rim_off[k + 1]], closed), spanned as a fan from the rim's centroid."""
    n = len(rim_off) - 1
    if n <= 0:
        return np.zeros(0, np.int64)
    out = wp.zeros(n, dtype=wp.int32, device=device)
    wp.launch(_pierce_counts, dim=n, device=device,
              inputs=[wp.array(np.asarray(rims, np.float32), dtype=wp.vec3, device=device),
                      wp.array(np.asarray(rim_off, np.int32), dtype=wp.int32, device=device),
                      wp.array(np.asarray(paths, np.float32), dtype=wp.vec3, device=device),
                      wp.array(np.asarray(path_off, np.int32), dtype=wp.int32, device=device), out])
    return out.numpy().astype(np.int64)


@wp.kernel
def _refine(X: wp.array(dtype=wp.vec3), idx: wp.array2d(dtype=wp.int32), w: wp.array2d(dtype=float),
            out: wp.array(dtype=wp.vec3)):
    r = wp.tid()
    out[r] = w[r, 0] * X[idx[r, 0]] + w[r, 1] * X[idx[r, 1]] + w[r, 2] * X[idx[r, 2]] + w[r, 3] * X[idx[r, 3]]


@wp.kernel
def _gather(disp_r: wp.array(dtype=wp.vec3), weight_r: wp.array(dtype=float), near_r: wp.array(dtype=float),
            owner: wp.array2d(dtype=wp.int32), idx: wp.array2d(dtype=wp.int32), w: wp.array2d(dtype=float),
            disp: wp.array(dtype=wp.vec3), weight: wp.array(dtype=float), near: wp.array(dtype=float)):
    """Curve samples to control points: a sample's push goes to the points that own it; its closest
    pair distance limits every control point it depends on."""
    r = wp.tid()
    for k in range(4):
        if w[r, k] != 0.0:
            wp.atomic_min(near, idx[r, k], near_r[r])
    ws = weight_r[r]
    if ws <= 0.0:
        return
    a = owner[r, 0]
    b = owner[r, 1]
    wp.atomic_add(disp, a, disp_r[r])
    wp.atomic_add(weight, a, ws)
    if b != a:
        wp.atomic_add(disp, b, disp_r[r])
        wp.atomic_add(weight, b, ws)


@wp.kernel
def _max_moved(X: wp.array(dtype=wp.vec3), ref: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
    p = wp.tid()
    wp.atomic_max(out, 0, wp.length(X[p] - ref[p]))


def max_moved(X, ref, device: str = "cpu") -> float:
    """The largest distance between two warp point arrays, point by point."""
    out = wp.zeros(1, dtype=float, device=device)
    if X.shape[0]:
        wp.launch(_max_moved, dim=X.shape[0], device=device, inputs=[X, ref, out])
    return float(out.numpy()[0])


@dataclass
class Refinement:
    """The uniform Catmull-Rom curves through control points, sampled twice per interval (at each
    control point and halfway to the next), as fixed linear combinations of the control points.

    Attributes
    ----------
    idx, w : (r, 4) int32, float32
        Each sample is sum_k w[r, k] X[idx[r, k]].
    owner : (r, 2) int32
        The control points a sample's push moves: itself (twice) at a control point, the two around
        it halfway.
    sizes : list of int
        Samples per curve.
    """

    idx: np.ndarray
    w: np.ndarray
    owner: np.ndarray
    sizes: list

    @classmethod
    def of(cls, curves, closed) -> "Refinement":
        idx, w, owner, sizes = [], [], [], []
        base = 0
        mid = np.array([-1.0, 9.0, 9.0, -1.0]) / 16
        for c, cl in zip(curves, closed):
            n = len(c)
            k = np.arange(n)
            if cl:
                quad = np.stack([(k - 1) % n, k, (k + 1) % n, (k + 2) % n], axis=1)
                wq = np.tile(mid, (n, 1))
            else:
                # open ends reflect the end points (knitfab.yarn.curves): P[-1] = 2 P[0] - P[1]
                k = k[:-1]
                quad = np.stack([np.maximum(k - 1, 0), k, k + 1, np.minimum(k + 2, n - 1)], axis=1)
                wq = np.tile(mid, (len(k), 1))
                first = k == 0
                wq[first] = [0.0, 7 / 16, 10 / 16, -1 / 16]     # -(2 P0 - P1) + 9 P0 + 9 P1 - P2
                last = k == n - 2
                wq[last] = [-1 / 16, 10 / 16, 7 / 16, 0.0] if n > 2 else [0.0, 0.5, 0.5, 0.0]
                if n == 2:
                    wq[:] = [0.0, 0.5, 0.5, 0.0]
            m = len(k)
            at = np.stack([k, k, k, k], axis=1)
            at_w = np.tile([0.0, 1.0, 0.0, 0.0], (m, 1))
            rows_i = np.empty((2 * m, 4), np.int64)
            rows_w = np.empty((2 * m, 4))
            rows_i[0::2], rows_w[0::2] = at, at_w
            rows_i[1::2], rows_w[1::2] = quad, wq
            own = np.empty((2 * m, 2), np.int64)
            own[0::2] = np.stack([k, k], axis=1)
            own[1::2] = np.stack([k, (k + 1) % n], axis=1)
            if not cl:
                rows_i = np.vstack([rows_i, [[n - 1] * 4]])
                rows_w = np.vstack([rows_w, [[0.0, 1.0, 0.0, 0.0]]])
                own = np.vstack([own, [[n - 1, n - 1]]])
            idx.append(rows_i + base)
            w.append(rows_w)
            owner.append(own + base)
            sizes.append(len(rows_i))
            base += n
        cat = np.concatenate
        return cls(cat(idx).astype(np.int32), cat(w).astype(np.float32), cat(owner).astype(np.int32), sizes)

    def apply(self, X: np.ndarray) -> np.ndarray:
        return np.einsum("rk,rkj->rj", self.w.astype(np.float64), X[self.idx])


@dataclass
class Segments:
    """Polylines as one point array with per-segment tables.

    Attributes
    ----------
    starts : (n + 1,) int64
        First point of each curve in the flat array.
    seg_a, seg_b : (s,) int32
        The two points of each segment.
    seg_curve : (s,) int32
    seg_s : (s,) float32
        Arc length along its curve at the segment's start (at construction).
    loop_length : (n,) float32
        Length of each closed curve; 0 for open ones.
    prev, next : (p,) int64
        The neighbouring points along the curve (a point itself at an open end).
    closed : (n,) bool
    """

    starts: np.ndarray
    seg_a: np.ndarray
    seg_b: np.ndarray
    seg_curve: np.ndarray
    seg_s: np.ndarray
    loop_length: np.ndarray
    prev: np.ndarray
    next: np.ndarray
    closed: np.ndarray | None = None

    @classmethod
    def of(cls, curves, closed) -> tuple[np.ndarray, "Segments"]:
        """(points (p, 3) float64, segments) of polylines ``curves`` (closed where ``closed``)."""
        X = np.concatenate([np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in curves]) \
            if len(curves) else np.zeros((0, 3))
        sizes = np.array([len(c) for c in curves], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        closed = np.asarray(closed, dtype=bool)
        idx = np.arange(len(X), dtype=np.int64)
        curve_of = np.repeat(np.arange(len(curves)), sizes)
        first, last = starts[:-1][curve_of], starts[1:][curve_of] - 1
        nxt = np.where(idx == last, np.where(closed[curve_of], first, idx), idx + 1)
        prv = np.where(idx == first, np.where(closed[curve_of], last, idx), idx - 1)
        # segments: from every point to the next, except from the last point of an open curve
        has_seg = nxt != idx
        seg_a = idx[has_seg]
        seg_b = nxt[has_seg]
        seg_curve = curve_of[has_seg]
        out = cls(starts, seg_a.astype(np.int32), seg_b.astype(np.int32), seg_curve.astype(np.int32),
                  np.zeros(len(seg_a), np.float32), np.zeros(len(curves), np.float32), prv, nxt, closed)
        out.seg_s, out.loop_length = out.arc_lengths(X)
        return X, out

    def arc_lengths(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(seg_s, loop_length) of points X: arc length at each segment's start along its curve, and
        each closed curve's length (0 for open ones), float32."""
        n = len(self.starts) - 1
        step = np.linalg.norm(X[self.seg_b].astype(np.float64) - X[self.seg_a], axis=1)
        cum = np.cumsum(step)
        seg_first = np.searchsorted(self.seg_curve, np.arange(n))
        base = np.where(seg_first > 0, cum[np.maximum(seg_first - 1, 0)], 0.0)
        seg_s = cum - step - base[self.seg_curve]
        length = np.bincount(self.seg_curve, weights=step, minlength=n)
        return seg_s.astype(np.float32), np.where(self.closed, length, 0.0).astype(np.float32)

    def split(self, X: np.ndarray) -> list:
        return [X[a:b].copy() for a, b in zip(self.starts[:-1].tolist(), self.starts[1:].tolist())]

    def along(self, seg: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """(m, k) segment indices ``offsets`` steps along their curves from segments ``seg`` (around a
        closed curve; held at the ends of an open one)."""
        curve = self.seg_curve[seg].astype(np.int64)
        first = np.searchsorted(self.seg_curve, np.arange(len(self.starts) - 1))
        count = np.bincount(self.seg_curve, minlength=len(self.starts) - 1)
        base, size = first[curve][:, None], count[curve][:, None]
        at = seg.astype(np.int64)[:, None] - base + offsets[None, :]
        at = np.where(self.closed[curve][:, None], at % size, np.clip(at, 0, size - 1))
        return at + base


class ContactSolver:
    """warp arrays of one yarn model, for pair searches and Jacobi separation steps.

    Parameters
    ----------
    segments : Segments
        The polylines the contacts are measured on: the control points
        themselves, or the samples of a ``refinement``.
    device : str
        warp device ("cpu", "cuda:0").
    refinement : Refinement, optional
        Samples of the curves through the control points; pushes on the
        samples move the control points that own them.
    points : Segments, optional
        With a refinement: the control points' own tables (for the smoothing
        along the yarn).
    """

    def __init__(self, segments: Segments, device: str = "cpu", refinement: "Refinement | None" = None,
                 points: "Segments | None" = None):
        self.S = segments
        self.device = device
        d = device
        self.seg_a = wp.array(segments.seg_a, dtype=wp.int32, device=d)
        self.seg_b = wp.array(segments.seg_b, dtype=wp.int32, device=d)
        self.seg_curve = wp.array(segments.seg_curve, dtype=wp.int32, device=d)
        self.seg_s = wp.array(segments.seg_s, dtype=float, device=d)
        self.loop_length = wp.array(segments.loop_length, dtype=float, device=d)
        along = points if points is not None else segments
        self.prev = wp.array(along.prev.astype(np.int32), dtype=wp.int32, device=d)
        self.next = wp.array(along.next.astype(np.int32), dtype=wp.int32, device=d)
        self.refinement = refinement
        if refinement is not None:
            self.ref_idx = wp.array(refinement.idx, dtype=wp.int32, device=d)
            self.ref_w = wp.array(refinement.w, dtype=float, device=d)
            self.ref_owner = wp.array(refinement.owner, dtype=wp.int32, device=d)
            self._samples = wp.empty(len(refinement.idx), dtype=wp.vec3, device=d)
        self.n_seg = len(segments.seg_a)
        self._capacity = max(1024, 16 * self.n_seg)
        self._goal, self._goal_value = None, None   # push_apart's per-pair targets, all one value
        self._before = None                          # step's points before the push, when it smooths

    def samples(self, X):
        """The positions contacts are measured at: the refinement's samples of control points X (warp),
        or X itself."""
        if self.refinement is None:
            return X
        wp.launch(_refine, dim=len(self.refinement.idx), device=self.device,
                  inputs=[X, self.ref_idx, self.ref_w, self._samples])
        return self._samples

    def points(self, X: np.ndarray):
        return wp.array(np.asarray(X, dtype=np.float32), dtype=wp.vec3, device=self.device)

    def close_pairs(self, X, radius: float, exclude: float,
                    active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(i, j, distance) of the non-neighbouring segment pairs closer than ``radius``; with
        ``active`` (a mask of segments), only pairs with at least one active segment. ``X``: points,
        (p, 3) numpy or a warp vec3 array."""
        return self._search(X, radius, exclude, active, -1.0)[:3]

    def pairs_and_folds(self, X, radius: float, exclude: float, fold_from: float,
                        active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(i, j, distance, along) of the segment pairs closer than ``radius``: the non-neighbouring ones
        (``along`` -1), and the neighbours (``exclude`` or less apart along one yarn) whose nearest ends
        are more than ``fold_from`` apart along it, the two sides of a fold (``along`` that distance).
        With ``active`` (a mask of segments), only pairs with at least one active segment."""
        return self._search(X, radius, exclude, active, float(fold_from))

    def _search(self, X, radius: float, exclude: float, active, fold_from: float):
        if self.n_seg == 0:
            z = np.zeros(0, np.int32)
            return z, z, np.zeros(0, np.float32), np.zeros(0, np.float32)
        d = self.device
        Xw = X if isinstance(X, wp.array) else self.points(X)
        Xn = Xw.numpy()
        a, b = Xn[self.S.seg_a], Xn[self.S.seg_b]
        mid_np = 0.5 * (a + b)
        # neighbours along a yarn by its arc length now (as a check of the finished curves measures it)
        seg_s, loop_length = self.S.arc_lengths(Xn)
        self.seg_s = wp.array(seg_s, dtype=float, device=d)
        self.loop_length = wp.array(loop_length, dtype=float, device=d)
        longest = float(np.linalg.norm(b - a, axis=1).max(initial=0.0))
        query = radius + longest
        mid = wp.array(mid_np, dtype=wp.vec3, device=d)
        extent = np.ptp(mid_np, axis=0) if len(mid_np) else np.ones(3)
        dims = [int(max(1, min(128, np.ceil(e / max(query, 1e-12))))) for e in extent]
        grid = wp.HashGrid(*dims, device=d)
        grid.build(points=mid, radius=query)
        act = np.ones(self.n_seg, np.int32) if active is None else np.asarray(active, dtype=np.int32)
        act_w = wp.array(act, dtype=wp.int32, device=d)
        while True:
            count = wp.zeros(1, dtype=wp.int32, device=d)
            out_i = wp.empty(self._capacity, dtype=wp.int32, device=d)
            out_j = wp.empty(self._capacity, dtype=wp.int32, device=d)
            out_d = wp.empty(self._capacity, dtype=float, device=d)
            out_s = wp.empty(self._capacity, dtype=float, device=d)
            wp.launch(_find_pairs, dim=self.n_seg, device=d,
                      inputs=[grid.id, mid, Xw, self.seg_a, self.seg_b, self.seg_curve, self.seg_s,
                              self.loop_length, act_w, float(query), float(radius), float(exclude),
                              fold_from, int(self._capacity), count, out_i, out_j, out_d, out_s])
            n = int(count.numpy()[0])
            if n <= self._capacity:
                break
            self._capacity = int(1.5 * n) + 1024
        return out_i.numpy()[:n].copy(), out_j.numpy()[:n].copy(), out_d.numpy()[:n].copy(), out_s.numpy()[:n].copy()

    def push_apart(self, X, pair_i, pair_j, target: float, floor=None, emphasis: float = 0.0):
        """(displacement sums, weights, smallest pair distance): the Jacobi sums that separate the pairs
        closer than ``target``, as warp arrays (the distance as a float). ``floor`` (per pair, warp):
        the least distance a pair counts as in the per-point distances of the closest pair."""
        d = self.device
        n_pts = X.shape[0]
        disp = wp.zeros(n_pts, dtype=wp.vec3, device=d)
        weight = wp.zeros(n_pts, dtype=float, device=d)
        self._near = wp.empty(n_pts, dtype=float, device=d)
        self._near.fill_(1.0e30)
        worst = wp.array(np.array([np.inf], np.float32), dtype=float, device=d)
        if len(pair_i):
            pi = pair_i if isinstance(pair_i, wp.array) else wp.array(pair_i, dtype=wp.int32, device=d)
            pj = pair_j if isinstance(pair_j, wp.array) else wp.array(pair_j, dtype=wp.int32, device=d)
            Xw = X if isinstance(X, wp.array) else self.points(X)
            if self._goal is None or len(self._goal) != len(pi) or self._goal_value != float(target):
                self._goal, self._goal_value = wp.full(len(pi), float(target), dtype=float, device=d), float(target)
            goal = self._goal
            wp.launch(_push, dim=len(pi), device=d,
                      inputs=[Xw, self.seg_a, self.seg_b, pi, pj, goal, 1.0, float(target), disp, weight,
                              self._near, worst, goal if floor is None else floor, int(floor is not None),
                              float(emphasis)])
        return disp, weight, float(worst.numpy()[0])

    def step(self, X, X0, pair_i, pair_j, target: float, max_step: float, free, touched,
             smoothing: float, scratch, share: float, floor=None, emphasis: float = 0.0) -> float:
        """One Jacobi step in place on warp arrays: push the close pairs apart (each point by its mean
        push, where ``free``), mark ``touched`` points, then smooth the displacement along the yarns by
        ``smoothing``. No point's step, the smoothing's included, is longer than ``max_step`` or
        ``share`` times the distance of the closest listed pair it belongs to (on the curve samples
        with a refinement; a pair counts as at least its ``floor`` apart, where given), so that a pair
        of segments at distance r whose samples move at most ``c r`` each keeps at least
        ``(1 - 2 c) r`` all along the (linear) step: no two yarns pass through each other. Returns
        the smallest pair distance before the step."""
        disp, weight, worst = self.push_apart(self.samples(X), pair_i, pair_j, target, floor, emphasis)
        n = X.shape[0]
        near = self._near
        if self.refinement is not None:
            disp_r, weight_r = disp, weight
            disp = wp.zeros(n, dtype=wp.vec3, device=self.device)
            weight = wp.zeros(n, dtype=float, device=self.device)
            near = wp.empty(n, dtype=float, device=self.device)
            near.fill_(1.0e30)
            wp.launch(_gather, dim=len(self.refinement.idx), device=self.device,
                      inputs=[disp_r, weight_r, self._near, self.ref_owner, self.ref_idx, self.ref_w, disp, weight,
                              near])
        if smoothing > 0:
            if self._before is None or self._before.shape != X.shape:
                self._before = wp.empty_like(X)
            before = self._before
            wp.copy(before, X)
        wp.launch(_apply, dim=n, device=self.device,
                  inputs=[X, disp, weight, free, touched, near, float(max_step), float(share)])
        if smoothing > 0:
            wp.launch(_smooth, dim=n, device=self.device,
                      inputs=[X, X0, self.prev, self.next, free, float(smoothing), scratch])
            wp.launch(_limit_step, dim=n, device=self.device,
                      inputs=[scratch, before, near, float(max_step), float(share)])
            wp.copy(X, scratch)
        return worst

    def passed_through(self, before, after, pair_i, pair_j, floor, reach: float) -> int:
        """How many of the listed pairs whose side is decided (``floor`` 0) passed through each other
        between sample positions ``before`` and ``after`` (warp arrays): see :func:`_passed_through`.
        A watch over each step's motion, not a proof: a pair that passes through where its closest
        point lies on a segment's end is not counted."""
        if not len(pair_i):
            return 0
        count = wp.zeros(1, dtype=wp.int32, device=self.device)
        wp.launch(_passed_through, dim=len(pair_i), device=self.device,
                  inputs=[before, after, self.seg_a, self.seg_b, pair_i, pair_j, floor, float(reach), count])
        return int(count.numpy()[0])
