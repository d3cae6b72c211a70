"""Multi-resolution hierarchy for coarse-to-fine field smoothing.

Each level is a graph over points with normals and areas; a coarser level is
made by a heavy-edge matching of the finer one (neighbouring pairs with similar
normals merge), roughly halving the number of points, as in Instant Meshes
(Jakob et al. 2015, Section 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from knitfab.geometry import normalize, rowdot


@dataclass(eq=False)
class Level:
    """One level of the hierarchy.

    Attributes
    ----------
    positions : (n, 3) float64
    normals : (n, 3) float64
        Unit normals.
    areas : (n,) float64
        Dual areas (sums of the finer areas).
    edge_i, edge_j : (2e,) int64
        Directed edges: the e undirected edges with ``edge_i < edge_j`` first,
        then the same edges reversed (entry ``k + e`` is the reverse of ``k``).
    edge_w : (2e,) float64
        Edge weights.
    boundary_dir : (n, 3) float64
        Unit tangent of the open boundary at boundary points, zero elsewhere.
    parent : (n,) int64 or None
        Index of each point in the next coarser level (None on the coarsest).
    """

    positions: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    edge_i: np.ndarray
    edge_j: np.ndarray
    edge_w: np.ndarray
    boundary_dir: np.ndarray
    parent: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.positions)

    @property
    def boundary_mask(self) -> np.ndarray:
        return np.einsum("ij,ij->i", self.boundary_dir, self.boundary_dir) > 0.25


def _directed(i: np.ndarray, j: np.ndarray, w: np.ndarray):
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    return np.r_[lo, hi], np.r_[hi, lo], np.r_[w, w]


def make_level(positions, normals, areas, edges, boundary_dir) -> Level:
    """Finest level from undirected ``edges`` (k, 2) with unit weights."""
    ei, ej, ew = _directed(edges[:, 0].astype(np.int64), edges[:, 1].astype(np.int64),
                           np.ones(len(edges)))
    return Level(positions, normals, areas, ei, ej, ew, boundary_dir)


def coarsen(level: Level, rounds: int = 8) -> Level:
    """Merge matched pairs of neighbouring points into one coarser point."""
    n = level.n
    half = len(level.edge_i) // 2
    ui, uj = level.edge_i[:half], level.edge_j[:half]
    dot = rowdot(level.normals[ui], level.normals[uj])
    score = dot / (level.areas[ui] + level.areas[uj] + 1e-300)
    # boundary points only merge along the boundary, interior with interior
    bmask = level.boundary_mask
    allowed = (bmask[ui] == bmask[uj]) & (dot > 0.0)
    partner = np.full(n, -1, dtype=np.int64)
    ci, cj, cs = ui[allowed], uj[allowed], score[allowed]
    # both directions
    di = np.r_[ci, cj]
    dj = np.r_[cj, ci]
    ds = np.r_[cs, cs]
    rng = np.random.default_rng(12345)  # fixed: the hierarchy depends on the mesh only
    for _ in range(rounds):
        free = (partner[di] < 0) & (partner[dj] < 0)
        if not free.any():
            break
        di, dj, ds = di[free], dj[free], ds[free]
        # each free point is a proposer or a receiver this round (coin flip); a
        # proposer asks its best receiver neighbour, a receiver takes its best proposal
        receiver = rng.random(n) < 0.5
        ask = ~receiver[di] & receiver[dj]
        pi_, pj_, ps_ = di[ask], dj[ask], ds[ask]
        order = np.lexsort((-ps_, pi_))
        first = np.r_[True, pi_[order][1:] != pi_[order][:-1]] if len(order) else np.zeros(0, bool)
        prop_i, prop_j, prop_s = pi_[order][first], pj_[order][first], ps_[order][first]
        order = np.lexsort((-prop_s, prop_j))
        first = np.r_[True, prop_j[order][1:] != prop_j[order][:-1]] if len(order) else np.zeros(0, bool)
        acc_i, acc_j = prop_i[order][first], prop_j[order][first]
        partner[acc_i] = acc_j
        partner[acc_j] = acc_i
    # coarse ids: each pair once, singletons alone
    leader = np.where((partner >= 0) & (partner < np.arange(n)), partner, np.arange(n))
    uniq, parent = np.unique(leader, return_inverse=True)
    m = len(uniq)
    areas = np.bincount(parent, weights=level.areas, minlength=m)
    positions = np.zeros((m, 3))
    normals = np.zeros((m, 3))
    for k in range(3):
        positions[:, k] = np.bincount(parent, weights=level.positions[:, k] * level.areas, minlength=m)
        normals[:, k] = np.bincount(parent, weights=level.normals[:, k] * level.areas, minlength=m)
    positions /= np.maximum(areas, 1e-300)[:, None]
    normals = normalize(normals)
    # boundary directions: align each child's line with its leader's before summing
    bd = level.boundary_dir
    ref = bd[uniq][parent]
    sign = np.where(rowdot(bd, ref) < 0, -1.0, 1.0)
    boundary = np.zeros((m, 3))
    for k in range(3):
        boundary[:, k] = np.bincount(parent, weights=bd[:, k] * sign, minlength=m)
    boundary = normalize(boundary)
    # coarse edges
    pi, pj = parent[ui], parent[uj]
    keep = pi != pj
    key = np.minimum(pi, pj)[keep] * m + np.maximum(pi, pj)[keep]
    ukey, inv = np.unique(key, return_inverse=True)
    w = np.bincount(inv, weights=level.edge_w[:half][keep])
    level.parent = parent
    return Level(positions, normals, areas, *_directed(ukey // m, ukey % m, w), boundary)


def build_hierarchy(finest: Level, min_points: int = 8, max_levels: int = 24) -> list[Level]:
    """Levels from finest (index 0) to coarsest."""
    levels = [finest]
    while levels[-1].n > min_points and len(levels) < max_levels:
        coarse = coarsen(levels[-1])
        if coarse.n > 0.9 * levels[-1].n:
            levels[-1].parent = None
            break
        levels.append(coarse)
    return levels
