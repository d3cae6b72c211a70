"""4-PoSy position field: a square lattice of spacing ``h`` in every tangent plane.

Each point ``i`` stores a lattice origin ``O_i`` in its tangent plane; the
lattice is ``O_i + h (a q_i + b t_i)`` for integers a, b, with ``q_i`` the
orientation field and ``t_i = n_i x q_i``. Smoothing moves every origin
towards the lattice points of its neighbours (matched through the integer
translation that brings them closest near the two points' common middle) and
rounds it back to the lattice point nearest the point itself (Instant Meshes,
Section 4). Coarse to fine on the hierarchy.
"""

from __future__ import annotations

import numpy as np

from knitfab.geometry import rowdot
from knitfab.remesh.hierarchy import Level


def middle_point(p0, n0, p1, n1):
    """Point between ``p0`` and ``p1`` closest to both tangent planes (Instant Meshes' choice)."""
    n0p0 = rowdot(n0, p0)
    n0p1 = rowdot(n0, p1)
    n1p0 = rowdot(n1, p0)
    n1p1 = rowdot(n1, p1)
    n0n1 = rowdot(n0, n1)
    denom = 1.0 / (1.0 - n0n1 * n0n1 + 1e-4)
    lam0 = 2.0 * (n0p1 - n0p0 - n0n1 * (n1p0 - n1p1)) * denom
    lam1 = 2.0 * (n1p0 - n1p1 - n0n1 * (n0p1 - n0p0)) * denom
    return 0.5 * (p0 + p1) - 0.25 * (n0 * lam0[:, None] + n1 * lam1[:, None])


def round_to_lattice(origin, q, t, target, h):
    """Lattice point of ``origin + h Z q + h Z t`` nearest ``target`` (rows)."""
    d = target - origin
    a = np.rint(rowdot(q, d) / h)
    b = np.rint(rowdot(t, d) / h)
    return origin + h * (q * a[:, None] + t * b[:, None])


def matched_pair(level: Level, q, origins, h, i, j):
    """Lattice points of i and of j closest to each other near the two points' middle."""
    p, n = level.positions, level.normals
    t = np.cross(n, q)
    mid = middle_point(p[i], n[i], p[j], n[j])
    r0 = round_to_lattice(origins[i], q[i], t[i], mid, h)
    r1 = round_to_lattice(origins[j], q[j], t[j], r0, h)
    return r0, r1


class _EdgeFrames:
    """Per directed edge i -> j, the constants of the lattice matching in 2D.

    Lattice origins are kept as tangent coordinates ``(x, y)`` along ``(q, t)``
    of each point; these constants carry points between the two frames.
    """

    def __init__(self, lv: Level, q: np.ndarray, h: float):
        # forward edges i < j first; the reverse half follows by symmetry
        half = len(lv.edge_i) // 2
        i, j = lv.edge_i[:half], lv.edge_j[:half]
        p, n = lv.positions, lv.normals
        t = np.cross(n, q)
        self.q, self.t = q, t
        qi, ti, qj, tj = q[i], t[i], q[j], t[j]
        mid = middle_point(p[i], n[i], p[j], n[j])
        mi, mj = mid - p[i], mid - p[j]
        self.mq = np.r_[rowdot(qi, mi), rowdot(qj, mj)]
        self.mt = np.r_[rowdot(ti, mi), rowdot(tj, mj)]
        dij = p[i] - p[j]
        # i-coordinates -> j-coordinates: offset + M @ (alpha, beta); the inverse uses M^T
        ox, oy = rowdot(dij, qj), rowdot(dij, tj)
        bx, by = -rowdot(dij, qi), -rowdot(dij, ti)
        self.ox, self.oy = np.r_[ox, bx], np.r_[oy, by]
        self.bx, self.by = np.r_[bx, ox], np.r_[by, oy]
        m00, m01, m10, m11 = rowdot(qi, qj), rowdot(ti, qj), rowdot(qi, tj), rowdot(ti, tj)
        self.m00, self.m11 = np.r_[m00, m00], np.r_[m11, m11]
        self.m01, self.m10 = np.r_[m01, m10], np.r_[m10, m01]

    def deltas(self, x, y, i, j, h):
        """Move of i's lattice point towards j's matched lattice point, in i-coordinates."""
        xi, yi = x[i], y[i]
        alpha = xi + h * np.rint((self.mq - xi) / h)
        beta = yi + h * np.rint((self.mt - yi) / h)
        X = self.ox + self.m00 * alpha + self.m01 * beta
        Y = self.oy + self.m10 * alpha + self.m11 * beta
        xj, yj = x[j], y[j]
        X1 = xj + h * np.rint((X - xj) / h)
        Y1 = yj + h * np.rint((Y - yj) / h)
        a1 = self.bx + self.m00 * X1 + self.m10 * Y1
        b1 = self.by + self.m01 * X1 + self.m11 * Y1
        return a1 - alpha, b1 - beta


def smooth_positions(levels: list[Level], orientations: list[np.ndarray], h: float, *,
                     iterations: int, align_boundaries: bool, rng: np.random.Generator,
                     damping: float = 0.5, finest_iterations: int | None = None) -> list[np.ndarray]:
    """Smooth the lattice origins on every level, coarsest first.

    Returns
    -------
    list of (n, 3) float64
        Per level (finest first), the lattice origin of every point.
    """
    coarsest = len(levels) - 1
    lv = levels[coarsest]
    x, y = (rng.uniform(-0.5, 0.5, (2, lv.n)) * h)
    out = [None] * len(levels)
    for li in range(coarsest, -1, -1):
        lv = levels[li]
        q = orientations[li]
        t = np.cross(lv.normals, q)
        if li < coarsest:
            rel = out[li + 1][lv.parent] - lv.positions
            x, y = rowdot(rel, q), rowdot(rel, t)
        sweeps = iterations if li or finest_iterations is None else finest_iterations
        x, y = _smooth_level(lv, q, x, y, h, sweeps, align_boundaries, damping)
        out[li] = lv.positions + q * x[:, None] + t * y[:, None]
    return out


def _wrap(c, h):
    return c - h * np.rint(c / h)


def _smooth_level(lv: Level, q, x, y, h, iterations, align_boundaries, damping):
    i, j, w = lv.edge_i, lv.edge_j, lv.edge_w
    frames = _EdgeFrames(lv, q, h)
    wsum = np.maximum(np.bincount(i, weights=w, minlength=lv.n), 1e-300)
    scale = damping * w
    bmask = lv.boundary_mask if align_boundaries else np.zeros(lv.n, dtype=bool)
    if bmask.any():
        bd = lv.boundary_dir[bmask]
        q_along = np.abs(rowdot(frames.q[bmask], bd)) > np.abs(rowdot(frames.t[bmask], bd))
        bidx = np.flatnonzero(bmask)
        fix_y, fix_x = bidx[q_along], bidx[~q_along]
    x, y = _wrap(x, h), _wrap(y, h)
    for _ in range(iterations):
        dx, dy = frames.deltas(x, y, i, j, h)
        x = x + np.bincount(i, weights=dx * scale, minlength=lv.n) / wsum
        y = y + np.bincount(i, weights=dy * scale, minlength=lv.n) / wsum
        if bmask.any():
            y[fix_y] = 0.0
            x[fix_x] = 0.0
        x, y = _wrap(x, h), _wrap(y, h)
    return x, y
