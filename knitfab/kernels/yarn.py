"""Yarn-level relaxation kernels: forces of the yarn model, a conservative step, a limited projection.

The yarn model (in the spirit of Kaldor, James and Marschner 2008) acts on
the control points ``X`` of every yarn, flattened into one array:

- stretching, per segment between consecutive points:
  ``E = k_s / 2 (l - L)^2 / L`` with rest length ``L``;
- bending, per point with two neighbours along its yarn:
  ``E = w / 2 |x_prev - 2 x + x_next|^2`` with ``w = k_b / L^3`` (the
  discrete ``k_b / 2 * integral of curvature^2``);
- contact, per pair of segments that are not neighbours along one yarn,
  at centreline distance ``r`` under the contact distance ``D``:
  ``E = k_c (1 / q^2 - 2 + q^2)``, ``q = r / D``, which is 0 with zero
  slope at ``D`` and grows without bound as the centrelines meet (Kaldor et
  al.'s contact energy);
- anchoring, per point: ``E = k_a / 2 (|x - x0| - rho)^2`` beyond ``rho``
  of its starting point ``x0``;
- an obstacle (a closed surface the yarn lies on, such as the hand a glove
  is knitted for), per point at signed distance ``s`` from it under the
  clearance ``c``: ``E = k_o / 2 (c - s)^2``.

Each kernel adds its forces to ``F``, an estimate of the diagonal of the
energy's Hessian to ``H`` (a Jacobi preconditioner) and its energy to
``energy[0]``. The contact kernel also records, per point, the distance of
the closest pair it belongs to (``near``), from which :func:`_step` limits
each point's displacement so that no pair can close more than a fixed
share of its distance in one step: every segment-segment distance changes
by at most the sum of its two segments' largest end-point displacements,
so a pair at distance ``r`` whose points move at most ``c r`` each stays at
least ``(1 - 2 c) r`` apart all along the step (the motion is linear), and
two yarns never pass through each other.
"""

from __future__ import annotations

from knitfab.kernels import warp
from knitfab.kernels.contact import pair_normal, segment_closest

wp = warp()


@wp.kernel
def _stretch(X: wp.array(dtype=wp.vec3), seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
             rest: wp.array(dtype=float), k: float, F: wp.array(dtype=wp.vec3), H: wp.array(dtype=float),
             energy: wp.array(dtype=float)):
    s = wp.tid()
    a = seg_a[s]
    b = seg_b[s]
    e = X[b] - X[a]
    length = wp.length(e)
    L = rest[s]
    if length <= 0.0 or L <= 0.0:
        return
    strain = (length - L) / L
    f = (k * strain / length) * e
    wp.atomic_add(F, a, f)
    wp.atomic_add(F, b, -f)
    wp.atomic_add(H, a, k / L)
    wp.atomic_add(H, b, k / L)
    wp.atomic_add(energy, 0, 0.5 * k * strain * strain * L)


@wp.kernel
def _bend(X: wp.array(dtype=wp.vec3), prev: wp.array(dtype=wp.int32), next: wp.array(dtype=wp.int32),
          w: wp.array(dtype=float), F: wp.array(dtype=wp.vec3), H: wp.array(dtype=float),
          energy: wp.array(dtype=float)):
    i = wp.tid()
    p = prev[i]
    n = next[i]
    if p == i or n == i:
        return
    c = w[i]
    u = X[p] - 2.0 * X[i] + X[n]
    wp.atomic_add(F, p, -c * u)
    wp.atomic_add(F, i, 2.0 * c * u)
    wp.atomic_add(F, n, -c * u)
    wp.atomic_add(H, p, c)
    wp.atomic_add(H, i, 4.0 * c)
    wp.atomic_add(H, n, c)
    wp.atomic_add(energy, 0, 0.5 * c * wp.dot(u, u))


@wp.func
def contact_pair(X: wp.array(dtype=wp.vec3), seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
                 i: int, j: int, D: float, ref: float, k: float, near_reach: float, F: wp.array(dtype=wp.vec3),
                 H: wp.array(dtype=float), energy: wp.array(dtype=float), near: wp.array(dtype=float),
                 closest: wp.array(dtype=float)):
    """One pair's share of :func:`_contact`."""
    a0 = seg_a[i]
    a1 = seg_b[i]
    b0 = seg_a[j]
    b1 = seg_b[j]
    p0 = X[a0]
    p1 = X[a1]
    q0 = X[b0]
    q1 = X[b1]
    # the midpoints' distance less the half lengths is at most the segments' distance
    reach = wp.max(D, near_reach)
    apart = wp.length(0.5 * (p0 + p1) - 0.5 * (q0 + q1)) - 0.5 * wp.length(p1 - p0) - 0.5 * wp.length(q1 - q0)
    if apart < reach:
        st = segment_closest(p0, p1, q0, q1)
        s = st[0]
        t = st[1]
        delta = (p0 + s * (p1 - p0)) - (q0 + t * (q1 - q0))
        r = wp.length(delta)
        if r < near_reach:
            wp.atomic_min(near, a0, r)
            wp.atomic_min(near, a1, r)
            wp.atomic_min(near, b0, r)
            wp.atomic_min(near, b1, r)
        if r < D:
            wp.atomic_min(closest, 0, r * ref / D)
            n = pair_normal(delta, r, D, p1 - p0, q1 - q0)
            q = wp.max(r / D, 1.0e-3)
            q2 = q * q
            # E = k (1/q^2 - 2 + q^2): -dE/dr and d2E/dr2
            push = k * (2.0 / (q2 * q) - 2.0 * q) / D
            stiff = k * (6.0 / (q2 * q2) + 2.0) / (D * D)
            g = push * n
            wp.atomic_add(F, a0, (1.0 - s) * g)
            wp.atomic_add(F, a1, s * g)
            wp.atomic_add(F, b0, -(1.0 - t) * g)
            wp.atomic_add(F, b1, -t * g)
            wp.atomic_add(H, a0, (1.0 - s) * stiff)
            wp.atomic_add(H, a1, s * stiff)
            wp.atomic_add(H, b0, (1.0 - t) * stiff)
            wp.atomic_add(H, b1, t * stiff)
            wp.atomic_add(energy, 0, k * (1.0 / q2 - 2.0 + q2))


@wp.kernel
def _contact(X: wp.array(dtype=wp.vec3), seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
             pair_i: wp.array(dtype=wp.int32), pair_j: wp.array(dtype=wp.int32), goal: wp.array(dtype=float),
             ref: float, k: float, near_reach: float, F: wp.array(dtype=wp.vec3), H: wp.array(dtype=float),
             energy: wp.array(dtype=float), near: wp.array(dtype=float), closest: wp.array(dtype=float)):
    """Contact forces of the listed pairs closer than their contact distance ``goal``; ``near`` (per
    point) gets the distances under ``near_reach`` (only those can limit a step), ``closest`` the
    smallest distance under the goal as a share of it, times ``ref``."""
    m = wp.tid()
    contact_pair(X, seg_a, seg_b, pair_i[m], pair_j[m], goal[m], ref, k, near_reach, F, H, energy, near, closest)


@wp.kernel
def _contact_within(X: wp.array(dtype=wp.vec3), seg_a: wp.array(dtype=wp.int32), seg_b: wp.array(dtype=wp.int32),
                    pair_i: wp.array(dtype=wp.int32), pair_j: wp.array(dtype=wp.int32),
                    goal: wp.array(dtype=float), ref: float, k: float, near_reach: float,
                    F: wp.array(dtype=wp.vec3), H: wp.array(dtype=float), energy: wp.array(dtype=float),
                    near: wp.array(dtype=float), closest: wp.array(dtype=float), then: wp.array(dtype=float),
                    reach: wp.array(dtype=float), moved: wp.array(dtype=float)):
    """:func:`_contact` over the pairs that may now be closer than their ``reach`` (their goal or
    ``near_reach``, whichever is farther): a pair ``then`` apart when the segments last stood where
    ``moved`` (per segment) is measured from is now at least ``then`` less both segments' moves apart,
    and a pair as far as its reach adds nothing."""
    m = wp.tid()
    i = pair_i[m]
    j = pair_j[m]
    if then[m] - moved[i] - moved[j] >= reach[m]:
        return
    contact_pair(X, seg_a, seg_b, i, j, goal[m], ref, k, near_reach, F, H, energy, near, closest)


@wp.kernel
def _anchor(X: wp.array(dtype=wp.vec3), X0: wp.array(dtype=wp.vec3), rho: float, k: float,
            F: wp.array(dtype=wp.vec3), H: wp.array(dtype=float), energy: wp.array(dtype=float)):
    i = wp.tid()
    u = X[i] - X0[i]
    length = wp.length(u)
    wp.atomic_add(H, i, k)
    if length <= rho:
        return
    over = length - rho
    wp.atomic_add(F, i, (-k * over / length) * u)
    wp.atomic_add(energy, 0, 0.5 * k * over * over)


@wp.func
def _obstacle_out(mesh: wp.uint64, x: wp.vec3, clearance: float, reach: float):
    """(how far under the clearance, outward direction) of x against the obstacle; 0 where it is not."""
    q = wp.mesh_query_point_sign_normal(mesh, x, reach)
    out = wp.vec3(0.0, 0.0, 0.0)
    if not q.result:
        return 0.0, out
    u = x - wp.mesh_eval_position(mesh, q.face, q.u, q.v)
    length = wp.length(u)
    sign = 1.0
    if q.sign < 0.0:
        sign = -1.0
    if sign * length >= clearance:
        return 0.0, out
    if length > 1.0e-9:
        out = u * (sign / length)
    else:
        out = wp.mesh_eval_face_normal(mesh, q.face)
    return clearance - sign * length, out


@wp.kernel
def _obstacle(X: wp.array(dtype=wp.vec3), mesh: wp.uint64, clearance: float, reach: float, k: float,
              F: wp.array(dtype=wp.vec3), H: wp.array(dtype=float), energy: wp.array(dtype=float)):
    i = wp.tid()
    over, out = _obstacle_out(mesh, X[i], clearance, reach)
    if over <= 0.0:
        return
    wp.atomic_add(F, i, (k * over) * out)
    wp.atomic_add(H, i, k)
    wp.atomic_add(energy, 0, 0.5 * k * over * over)


@wp.kernel
def _obstacle_under(X: wp.array(dtype=wp.vec3), mesh: wp.uint64, clearance: float, reach: float,
                    under: wp.array(dtype=float)):
    """``under[0]``: the most a point is under the obstacle's clearance."""
    i = wp.tid()
    over, out = _obstacle_out(mesh, X[i], clearance, reach)
    if over > 0.0:
        wp.atomic_max(under, 0, over)


@wp.func
def _move_within(X: wp.array(dtype=wp.vec3), moved: wp.array(dtype=float), p: int, m: wp.vec3, limit: float):
    """Move point p by m, shortened to ``limit`` where longer; ``moved[0]``: the longest move."""
    length = wp.length(m)
    if length <= 0.0:
        return
    if length > limit:
        m = m * (limit / length)
    X[p] = X[p] + m
    wp.atomic_max(moved, 0, wp.length(m))


@wp.kernel
def _apply_limited_obstacle(X: wp.array(dtype=wp.vec3), disp: wp.array(dtype=wp.vec3),
                            weight: wp.array(dtype=float), near: wp.array(dtype=float),
                            free: wp.array(dtype=wp.int32), max_step: float, share: float,
                            mesh: wp.uint64, clearance: float, reach: float, moved: wp.array(dtype=float)):
    """:func:`_apply_limited` with an obstacle: where the averaged push would take a point under the
    obstacle's clearance (or it is under already), the push goes on out to it, so a yarn part pressed
    against the obstacle slides along it and its pairs part by the moves of their other side; the
    whole move is limited as in :func:`_apply_limited` (no pass-through)."""
    p = wp.tid()
    if free[p] == 0:
        return
    wgt = weight[p]
    m = wp.vec3(0.0, 0.0, 0.0)
    if wgt > 0.0:
        m = disp[p] / wgt
    over, out = _obstacle_out(mesh, X[p] + m, clearance, reach)
    if over > 0.0:
        m = m + over * out
    _move_within(X, moved, p, m, wp.min(max_step, share * near[p]))


@wp.kernel
def _step(X: wp.array(dtype=wp.vec3), V: wp.array(dtype=wp.vec3), F: wp.array(dtype=wp.vec3),
          H: wp.array(dtype=float), near: wp.array(dtype=float), free: wp.array(dtype=wp.int32),
          rate: float, momentum: float, max_step: float, share: float, tolerance: float,
          moved: wp.array(dtype=float), residual: wp.array(dtype=float), moving: wp.array(dtype=wp.int32)):
    """Preconditioned gradient step with momentum, limited to ``min(max_step, share * near)``; counts
    the points that move more than ``tolerance``."""
    i = wp.tid()
    if free[i] == 0:
        V[i] = wp.vec3(0.0, 0.0, 0.0)
        return
    h = H[i]
    if h <= 0.0:
        return
    g = F[i] / h
    wp.atomic_max(residual, 0, wp.length(g))
    v = momentum * V[i] + rate * g
    limit = wp.min(max_step, share * near[i])
    length = wp.length(v)
    if length > limit:
        v = v * (limit / length)
    V[i] = v
    X[i] = X[i] + v
    step = wp.length(v)
    wp.atomic_max(moved, 0, step)
    if step > tolerance:
        wp.atomic_add(moving, 0, 1)


@wp.kernel
def _apply_limited(X: wp.array(dtype=wp.vec3), disp: wp.array(dtype=wp.vec3), weight: wp.array(dtype=float),
                   near: wp.array(dtype=float), free: wp.array(dtype=wp.int32), max_step: float, share: float,
                   moved: wp.array(dtype=float)):
    p = wp.tid()
    wgt = weight[p]
    if wgt <= 0.0 or free[p] == 0:
        return
    _move_within(X, moved, p, disp[p] / wgt, wp.min(max_step, share * near[p]))


@wp.kernel
def _surface_distance(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), reach: float,
                      out: wp.array(dtype=float)):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_no_sign(mesh, p, reach)
    if q.result:
        out[i] = wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
    else:
        out[i] = reach


def surface_distances(points, vertices, triangles, reach: float, device: str = "cpu"):
    """Distance of each point to the triangle surface (vertices, triangles), at most ``reach``."""
    import numpy as np

    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if not len(points):
        return np.zeros(0)
    mesh = wp.Mesh(points=wp.array(np.asarray(vertices, np.float32), dtype=wp.vec3, device=device),
                   indices=wp.array(np.asarray(triangles, np.int32).ravel(), dtype=wp.int32, device=device))
    out = wp.zeros(len(points), dtype=float, device=device)
    wp.launch(_surface_distance, dim=len(points), device=device,
              inputs=[mesh.id, wp.array(points, dtype=wp.vec3, device=device), float(reach), out])
    return out.numpy().astype(np.float64)
