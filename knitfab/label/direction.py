"""Labels that admit one knitting direction: local repairs of the triangle corners.

The knitting-direction stage (:mod:`knitfab.orient`) picks, per row, which
side is the bottom; a course edge whose two sides both read bottom (or both
top) is a wale-direction mismatch. Where mismatches must appear is already
fixed by the labels, and locally:

- give every half-edge of a face a *role* in Z4 (0 top, 1 left wale, 2
  bottom, 3 right wale). Going counter-clockwise round a face the role steps
  by +1 at every quad corner and at two corners of a triangle, and by +2 at
  the third (its *token* corner, between its two equal labels). Across an
  agreeing edge the roles differ by 2, plus 2 more where the edge is a
  mismatch;
- so walking round an interior vertex with ``k`` face corners, ``T`` of them
  token corners, the mismatches met number ``(k - T) / 2`` modulo 2. Where
  that is odd (the course line field turns by half a turn round the vertex),
  a mismatch must start, and it runs along course edges, between two rows,
  to another such vertex: often a long way.

The half-edge program only counts disagreements, and among its many optimal
labellings it picks one with dozens of these *odd vertices*. This module
moves the token corners so that the odd vertices cancel, without touching
any disagreement or the mesh outside small windows:

1. every quad is split into its two triangles with the tokens at the ends of
   the diagonal (the *merged* state: it is the quad again, same labels);
   adjacent triangles are paired the same way;
2. each odd vertex is paired with the nearest other odd vertex (or the open
   boundary, where no condition holds). A neighbouring pair is first tried
   with two short chains of token moves (:func:`_quick_pair`); otherwise a
   small integer program re-chooses the tokens of the triangles along the
   path, at ``alpha`` per odd vertex plus ``beta`` per pair left out of the
   merged state, keeping the parity at every vertex (so every edge still
   agrees);
3. the odd vertices left, mostly the orientation field's own half-turn
   singularities, are joined in pairs, closest first, along corridors of
   triangles (short rows instead of a seam of mismatches);
4. the labels follow from the new tokens by propagation from the window's
   border, swapping course and wale in any region the moves enclose; a
   window is kept only where every edge agrees and the boundary stays course.

Two increase/decrease triangles on one wale edge with both tokens on one of
its ends must be separated later (paper 5.3), which makes both ends odd; the
programs forbid creating such *wale fans* (lazily: a solution that makes one
is solved again without it).

Pairs in the merged state become quads again; the rest stay triangles (row
ends, increases and decreases).
"""

from __future__ import annotations

import itertools
import time
from collections import deque

import numpy as np
from scipy.sparse import coo_matrix

from knitfab.highs import solve_integer_program
from knitfab.knitmesh import Label

WALE, COURSE = int(Label.WALE), int(Label.COURSE)

#: cost of one odd vertex, against one triangle pair left unmerged
ODD_VERTEX_COST = 5.0
UNMERGED_PAIR_COST = 1.0
#: how far (in edges) an odd vertex looks for a partner
SEARCH_RADIUS = 10
#: work per window program, in HiGHS interrupt checks (one every 1-15 ms): a bound that stops at the
#: same point on every run and machine, where the time limits of before made the labelling differ
#: between runs; 20 stops as few windows as 0.05 s did. The seconds are a safety net only
WINDOW_WORK = 20
WINDOW_TIME_LIMIT = 5.0
#: sweeps over the odd vertices (stopping early when one changes nothing)
SWEEPS = 3
#: seconds one repair may spend starting new windows: a safety net (the longest repair of the benchmark
#: takes 14 s on an idle machine), so that a loaded machine does not end the repair elsewhere
REPAIR_BUDGET = 60.0
#: odd vertices left after the local windows are paired along corridors up to this many edges long,
#: each worth this much (a seam of mismatches from a lone odd vertex grows with the resolution)
CORRIDOR_LENGTH = 60
CORRIDOR_ODD_COST = 100.0
#: work per corridor program (0.1-1 s; 30, about what 0.3 s gave, left boot 4K at 247 mismatches and
#: cube_no_bottom 1K at 29, 60 gives 61 and 2), and seconds as a safety net (3 s stopped dragon 1K's
#: corridors with three processes on two cores, and its labels then differed)
CORRIDOR_WORK = 60
CORRIDOR_TIME_LIMIT = 15.0
#: a corridor's token flow: the cost of a move that breaks or completes no pair (short chains first), and
#: the seconds its LP may take
FLOW_MOVE_COST = 0.01
FLOW_TIME_LIMIT = 5.0
#: a corridor widened by a ring only up to this many triangles (wider programs rarely finish in time)
CORRIDOR_MAX_TRIANGLES = 200
#: a seam of mismatches is cancelled by a token flow along a band of this many rings round it, in which a
#: token moves between places along the seam at most this far apart (so the flow follows the seam);
#: seams shorter than this many edges are left
SEAM_RINGS = (1, 2)
SEAM_STEP = 12
SEAM_MIN_EDGES = 4
#: solves per seam band, each forbidding the wale fans the previous one made
SEAM_LAZY_ROUNDS = 4
#: the cost of turning another odd vertex of a seam's band even, where the seam's own ends cannot
#: balance the flow (:func:`_seam_flow`'s helpers)
HELPER_COST = 1.0
#: where an open seam's flow along it has no solution and its ends are closer on the mesh than along the
#: seam, the flow is tried in the triangles within this many rings of the shortest path between them
SEAM_SHORTCUT_RINGS = (2, 4)
#: a seam shorter than SEAM_MIN_EDGES is cancelled by a free flow within this many rings of it
SHORT_SEAM_RINGS = (1, 2, 3)
#: and its fans forbidden up to this many times (most tries that fail after four rounds have one or
#: two fans left)
SHORT_SEAM_LAZY_ROUNDS = 8
#: work per seam flow program (up to 2-3 s; 60 kept two of fertility 4K's seams instead of three: 53
#: mismatches, not 35), and seconds as a safety net
SEAM_WORK = 200
SEAM_TIME_LIMIT = 30.0
#: a wale fan is undone by a token circulation within this many rings of its vertex
FAN_RINGS = (1, 2)
#: cheapest quick pairings tried before a window program
QUICK_TRIES = 12
#: triangles beyond the window a relabelling may flood, and seeds tried
FLOOD_LIMIT = 400
FLOOD_SEEDS = 2
#: solves per window, each forbidding the wale fans the previous one made (the second: every fan on
#: an edge inside the window)
LAZY_ROUNDS = 2


def token_corner(labels) -> int:
    """The token corner of a valid triangle: the corner c with ``labels[c - 1] == labels[c]``."""
    a, b, c = labels
    if a == b == c:
        raise ValueError(f"not a valid triangle labelling: {list(labels)}")
    return 1 if a == b else 2 if b == c else 0


def triangle_labels(known_k: int, known_label: int, token: int) -> list[int]:
    """Labels of a triangle given one edge's label and its token corner."""
    odd_edge = (token + 1) % 3     # the edge opposite the token corner differs from the other two
    s = known_label ^ 1 if known_k == odd_edge else known_label
    return [s ^ 1 if k == odd_edge else s for k in range(3)]


class _Work:
    """The editor's faces as triangles (quads split in the merged state), with tokens and pairs.

    ``tris`` and ``pairs`` are fixed once built (only tokens and labels
    change), so each triangle's neighbours across its three edges
    (``nbr``), the vertex adjacency and the pairs' diagonals are computed
    once.
    """

    def __init__(self, ed):
        self.ed = ed
        self.tris: list[list[int]] = []
        self.labels: list[list[int]] = []
        self.source: list[tuple] = []        # ("quad", f, r) or ("tri", f)
        self.pairs: list[tuple[int, int]] = []
        fixed_corners = {}
        edge_map = ed.edge_map()
        existing = set(edge_map)
        points = ed.point_array()
        alive = [f for f in range(len(ed.faces)) if ed.alive[f]]
        quads = [f for f in alive if len(ed.faces[f]) == 4]
        short = {}                            # quad -> whether its 0-2 diagonal is the shorter
        if quads:
            q = np.asarray([ed.faces[f] for f in quads], dtype=np.int64)
            d02 = ((points[q[:, 0]] - points[q[:, 2]]) ** 2).sum(axis=1)
            d13 = ((points[q[:, 1]] - points[q[:, 3]]) ** 2).sum(axis=1)
            short = dict(zip(quads, (d02 <= d13).tolist()))
        tris, labels, source, pairs = self.tris, self.labels, self.source, self.pairs
        #: (triangle, editor triangle) and (editor quad, triangle, triangle), in triangle order
        self.from_triangles: list[tuple[int, int]] = []
        self.from_quads: list[tuple[int, int, int]] = []
        for f in alive:
            face, lab = ed.faces[f], ed.labels[f]
            if len(face) == 3:
                self.from_triangles.append((len(tris), f))
                source.append(("tri", f))
                tris.append(list(face))
                labels.append(list(lab))
                continue
            for r in ((0, 1) if short[f] else (1, 0)):
                a, b, c, d = face[r], face[r + 1], face[(r + 2) % 4], face[(r + 3) % 4]
                diagonal = (a, c) if a < c else (c, a)
                if diagonal in existing:
                    continue
                existing.add(diagonal)
                lab_ab, lab_bc, lab_cd, lab_da = lab[r], lab[(r + 1) % 4], lab[(r + 2) % 4], lab[(r + 3) % 4]
                t = len(tris)
                # diagonal labelled like a-b: tokens at a (first) and c (second)
                tris += [[a, b, c], [c, d, a]]
                labels += [[lab_ab, lab_bc, lab_ab], [lab_cd, lab_da, lab_ab]]
                source += [("quad", f, r), ("quad", f, r)]
                pairs.append((t, t + 1))
                self.from_quads.append((f, t, t + 1))
                break
            else:   # both diagonals exist already: the quad stays as it is
                for v in face:
                    fixed_corners[v] = fixed_corners.get(v, 0) + 1
        n_v = len(points)
        self.n_v = n_v
        self._link_triangles()
        self._pair_triangles()
        self.token = _tokens(tris, labels)
        corners = np.asarray(tris, dtype=np.int64).reshape(-1)
        self.k = np.bincount(corners, minlength=n_v).astype(np.int64)
        self.T = np.bincount(np.asarray(self.token, dtype=np.int64), minlength=n_v).astype(np.int64)
        for v, c in fixed_corners.items():
            self.k[v] += c
        self.boundary = np.zeros(n_v, dtype=bool)
        rim = [key for key, sides in edge_map.items() if len(sides) == 1]
        if rim:
            self.boundary[np.asarray(rim, dtype=np.int64).ravel()] = True
        self.pair_of = [-1] * len(tris)
        for i, (t1, t2) in enumerate(pairs):
            self.pair_of[t1] = self.pair_of[t2] = i
        self._diagonal: list = [None] * len(pairs)
        # each vertex's triangles in order, and its neighbours in the order their edges first appear
        order = np.argsort(corners, kind="stable")
        self.vertex_tris = _split_sorted(corners[order], order // 3, n_v)
        ends = np.concatenate([self._edge_ends, self._edge_ends[:, ::-1]], axis=1).reshape(-1, 2)
        order = np.argsort(ends[:, 0], kind="stable")
        self.adjacent = _split_sorted(ends[order, 0], ends[order, 1], n_v)

    def _link_triangles(self) -> None:
        """``nbr[t][k]``: the first other (triangle, edge) on triangle t's edge k, in triangle order
        (None on the rim); ``sides[t][k]``: how many triangle edges that edge has; ``_edge_ends``:
        the edges, (a, b) with a < b, in the order they first appear."""
        n_t, n_v = len(self.tris), max(self.n_v, 1)
        if not n_t:
            self.nbr, self.sides, self._edge_ends = [], [], np.zeros((0, 2), dtype=np.int64)
            return
        tri = np.asarray(self.tris, dtype=np.int64).reshape(n_t, 3)
        a, b = tri, np.roll(tri, -1, axis=1)
        key = (np.minimum(a, b) * n_v + np.maximum(a, b)).reshape(-1)
        order = np.argsort(key, kind="stable")         # half-edges grouped by edge, each in order
        sorted_key = key[order]
        first = np.r_[True, sorted_key[1:] != sorted_key[:-1]]
        group = np.cumsum(first) - 1
        starts = np.flatnonzero(first)
        count = np.diff(np.r_[starts, len(order)])
        head = order[starts]
        other = head[group]                            # the first side, for every later side
        other[starts] = np.where(count > 1, order[np.minimum(starts + 1, len(order) - 1)], -1)
        nbr = np.empty(3 * n_t, dtype=np.int64)
        nbr[order] = other
        sides = np.empty(3 * n_t, dtype=np.int64)
        sides[order] = count[group]
        cells = list(zip((nbr // 3).tolist(), (nbr % 3).tolist()))
        for x in np.flatnonzero(nbr < 0).tolist():
            cells[x] = None
        self.nbr = [cells[i:i + 3] for i in range(0, 3 * n_t, 3)]
        self.sides = sides.reshape(n_t, 3).tolist()
        edge_keys = sorted_key[starts][np.argsort(head, kind="stable")]
        self._edge_ends = np.stack([edge_keys // n_v, edge_keys % n_v], axis=1)

    def _pair_triangles(self) -> None:
        """Pair each editor triangle with an adjacent one whose union is an unfolded quad (greedy)."""
        from knitfab.label.edges import _good_quad

        paired = set()
        for t, src in enumerate(self.source):
            if src[0] != "tri" or t in paired:
                continue
            tri = self.tris[t]
            for k in range(3):
                if self.sides[t][k] != 2:
                    continue
                g, j = self.nbr[t][k]
                if self.source[g][0] != "tri" or g in paired:
                    continue
                u, v = tri[k], tri[(k + 1) % 3]
                p, q = tri[(k + 2) % 3], self.tris[g][(j + 2) % 3]
                if p == q or not _good_quad(self.ed, (v, p, u, q)):
                    continue
                self.pairs.append((t, g))
                paired.update((t, g))
                break

    def odd(self) -> np.ndarray:
        return ~self.boundary & ((self.k - self.T) % 4 == 2)

    def merged(self, i: int) -> bool:
        t1, t2 = self.pairs[i]
        a, _, c = self.diagonal(i)
        return {self.token[t1], self.token[t2]} == {a, c}

    def diagonal(self, i: int):
        """(a, b, c) of pair i's first triangle, whose edge c-a is the shared diagonal."""
        d = self._diagonal[i]
        if d is None:
            t1, t2 = self.pairs[i]
            tri = self.tris[t1]
            for k in range(3):
                if (nb := self.nbr[t1][(k + 2) % 3]) is not None and nb[0] == t2:
                    d = self._diagonal[i] = (tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3])
                    break
            else:
                raise AssertionError("pair without a shared edge")
        return d

    def neighbour(self, t: int, k: int):
        return self.nbr[t][k]


def _tokens(tris, labels) -> list[int]:
    """Every triangle's token vertex (:func:`token_corner`), at once."""
    lab = np.asarray(labels, dtype=np.int64).reshape(-1, 3)
    flat = np.flatnonzero((lab[:, 0] == lab[:, 1]) & (lab[:, 1] == lab[:, 2]))
    if len(flat):
        token_corner(labels[int(flat[0])])     # raises, naming the labels
    corner = np.where(lab[:, 0] == lab[:, 1], 1, np.where(lab[:, 1] == lab[:, 2], 2, 0))
    tri = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    return tri[np.arange(len(tri)), corner].tolist()


def _split_sorted(keys: np.ndarray, values: np.ndarray, n: int) -> list[list[int]]:
    """``values`` (sorted by ``keys``, integers below n) as n lists: the values of each key in order."""
    bounds = np.searchsorted(keys, np.arange(n + 1)).tolist()
    flat = values.tolist()
    return [flat[a:b] for a, b in zip(bounds, bounds[1:])]


def repair_directions(ed, *, budget: float = REPAIR_BUDGET, alpha: float = ODD_VERTEX_COST,
                      beta: float = UNMERGED_PAIR_COST, radius: int = SEARCH_RADIUS,
                      corridors: bool = True) -> dict:
    """Move token corners so fewer interior vertices force a wale-direction mismatch.

    Parameters
    ----------
    ed : knitfab.label.edges._Editor
        Faces and labels, every interior edge agreeing and every boundary
        half-edge course. Edited in place: quads whose pair leaves the merged
        state are split, labels in the windows change; no other edit.
    budget : float
        Seconds; past it no new window is tried (what was done is kept).
    alpha, beta : float
        Cost of an odd vertex and of a triangle pair left unmerged.
    radius : int
        Edges an odd vertex looks for a partner within, in the local sweeps.
    corridors : bool
        Whether odd vertices left far apart are joined along corridors
        (which may make wale fans), or left.

    Returns
    -------
    dict
        ``odd_before``, ``odd_after`` (interior vertices where a mismatch must
        start), ``windows`` (local programs and quick pairings tried),
        ``improved``, ``quick`` (pairs cancelled without a program),
        ``corridors`` (far pairs joined), ``split_quads``, ``budget_reached``,
        ``seconds``.
    """
    t0 = time.perf_counter()
    deadline = t0 + budget
    work = _Work(ed)
    stats = {"odd_before": int(work.odd().sum()), "windows": 0, "improved": 0, "quick": 0, "corridors": 0,
             "flow_corridors": 0, "budget_reached": False}
    failed: set = set()    # odd vertices whose window program found nothing: not retried
    for _ in range(SWEEPS):
        improved = 0
        for s in np.flatnonzero(work.odd()).tolist():
            if time.perf_counter() > deadline:
                stats["budget_reached"] = True
                break
            if not work.odd()[s]:
                continue
            path = _path_to_partner(work, s, radius)
            if path is None:
                continue
            stats["windows"] += 1
            if len(path) <= 3 and work.odd()[path[0]] and _quick_pair(work, s, path[0], alpha, beta):
                stats["quick"] += 1
                improved += 1
            elif s not in failed:
                if _improve_window(work, _window(work, path), alpha, beta, WINDOW_WORK, WINDOW_TIME_LIMIT):
                    improved += 1
                else:
                    failed.add(s)
        stats["improved"] += improved
        if not improved or stats["budget_reached"]:
            break
    # what is left are mostly the field's own half-turn singularities, far apart: join them in pairs
    # (or to the boundary) along corridors of triangles; that costs short rows but saves a seam of
    # mismatches as long as the corridor, or longer
    for path in _long_pairs(work, CORRIDOR_LENGTH) if corridors else ():
        if time.perf_counter() > deadline:
            stats["budget_reached"] = True
            break
        if _flow_corridor(work, path, beta):
            stats["corridors"] += 1
            stats["flow_corridors"] += 1
            continue
        for ring in (0, 1):   # the triangles along the path; failing that, one ring wider
            window = _window(work, path, ring)
            if ring and len(window) > CORRIDOR_MAX_TRIANGLES:
                break
            _improve_window(work, window, CORRIDOR_ODD_COST, beta, CORRIDOR_WORK, CORRIDOR_TIME_LIMIT,
                            forbid_fans=False)
            odd = work.odd()
            if not (odd[path[0]] or odd[path[-1]]):
                stats["corridors"] += 1
                break
    stats["odd_after"] = int(work.odd().sum())
    stats["split_quads"] = _write_back(work)
    stats["seconds"] = round(time.perf_counter() - t0, 3)
    return stats


def _flow_corridor(work: _Work, path: list[int], beta: float, rings=(1, 2)) -> bool:
    """Cancel the odd ends of ``path`` by two chains of token moves, found as a network flow.

    A triangle's token moving from its corner a to its corner b carries one
    unit of flow from a to b, and each triangle moves at most once. Two units
    go from the end that holds two tokens to the other (or to the boundary),
    so both ends change their count by 2, which flips their parity, and every
    vertex between keeps its count. Where neither end holds two tokens the
    corridor programs try instead. A move costs ``beta`` where it breaks a
    merged pair, earns ``beta`` where it completes one, and a little
    otherwise (short chains). Wale fans are allowed, as in the corridor
    programs: their separation leaves two neighbouring odd vertices, one
    mismatch, where the seam was as long as the corridor.
    """
    u, w = path[-1], path[0]
    if work.boundary[w]:
        ways = [(-2, 2)]
    else:   # two tokens leave the end that has them (if neither has two, the corridor programs try)
        ways = [way for way, src in (((-2, 2), u), ((2, -2), w)) if work.T[src] >= 2]
    for ring in rings:
        window = _window(work, path, ring)
        for way in ways:
            new_token = _token_flow(work, window, u, w, way, beta)
            if new_token is not None and _try(work, window, new_token, CORRIDOR_ODD_COST, beta,
                                              forbid_fans=False):
                odd = work.odd()
                if not (odd[u] or odd[w]):
                    return True
    return False


def _token_flow(work: _Work, window: list[int], u: int, w: int, way: tuple[int, int], beta: float):
    """New tokens for the window's triangles that change the token counts of u and w by ``way`` and
    no other vertex's, or None."""
    cols_t, cols_dst, cost = _moves(work, window, beta)
    if not cols_t:
        return None
    matrix, n_w, vi = _flow_matrix(work, window, cols_t, cols_dst)
    demand = np.zeros(n_w)
    demand[vi[u]], demand[vi[w]] = way
    lo = np.concatenate([demand, np.zeros(len(window))])
    hi = np.concatenate([demand, np.ones(len(window))])
    free = np.flatnonzero(work.boundary[sorted(vi)])
    lo[free], hi[free] = -np.inf, np.inf
    # a network matrix (a triangle's two moves share its token): the LP optimum is integral
    n_m = len(cols_t)
    values, info = solve_integer_program(np.asarray(cost), matrix, lo, hi, np.zeros(n_m), np.ones(n_m),
                                         time_limit=FLOW_TIME_LIMIT, integer=np.zeros(n_m, dtype=bool))
    if values is None or not info["optimal"] or np.abs(values - np.rint(values)).max() > 1e-6:
        return None
    moved = np.flatnonzero(values > 0.5).tolist()
    return {cols_t[k]: cols_dst[k] for k in moved} or None


def _seam_flow(work: _Work, window: list[int], walk: list[int], closed: bool, beta: float, forbid: list,
               follow: bool = True):
    """New tokens for the window's triangles: two units of token flow along the seam ``walk``, or None.

    Every window vertex gets a place along the walk (that of its nearest walk
    vertex) and a token moves only between places a few apart, so the flow
    follows the seam. The places are cyclic; a move from the last places to
    the first crosses the seam's start. An open seam's two ends change their
    token count by 2 or -2 each and the flow crosses the start 0 times net (so
    where the ends are close it still goes the long way, along the seam); a
    closed seam's flow crosses it twice, either way. Every other vertex
    keeps its count (or gives four, which keeps its parity). Each
    ``(t1, t2, v)`` of ``forbid`` keeps triangles t1 and t2 from both having
    their token on v. Without ``follow`` the flow may take any way in the
    window, and the other odd vertices there may also give or take two tokens
    (each then turns even), for seams whose ends hold one token each and no
    vertex between holds four: the ends must both take two, and two odd
    vertices nearby can give them.
    """
    from scipy.sparse import csc_matrix, hstack, vstack

    place = _places(work, window, walk)
    period = len(walk)
    reach = max(3, min(SEAM_STEP, period // 3))
    cross = {}

    def along(tok, b):
        if not follow:
            cross[(tok, b)] = 0
            return True
        if tok not in place or b not in place:
            return False
        step = place[b] - place[tok]
        wrap = 0
        if abs(step) > period // 2:
            wrap = 1 if step < 0 else -1
            step += wrap * period
        cross[(tok, b)] = wrap
        return abs(step) <= reach

    cols_t, cols_dst, cost = _moves(work, window, beta, along)
    if not cols_t:
        return None
    matrix, n_w, vi = _flow_matrix(work, window, cols_t, cols_dst)
    n_m, n_t = len(cols_t), len(window)
    verts = sorted(vi)
    ends = set() if closed else {walk[0], walk[-1]}
    # one binary b per vertex: balance = 2 - 4 b at an open seam's ends (2 or -2), and where neither
    # end holds two tokens to give (both then take two), -4 b at a vertex between that holds four (its
    # parity stays); 0 at every other. Four tokens into or out of any vertex would keep its parity too,
    # but such binaries everywhere weaken the relaxation: HiGHS ran out of time on 200-row programs.
    # The crossing row likewise: 2 - 4 q (2 or -2) round a closed seam, 0 along an open one
    end = np.array([v in ends for v in verts])
    free = work.boundary[verts]
    tokens = work.T[verts]
    source = ~end & ~free & (tokens >= 4) & (len(ends) == 2 and not (end & (tokens >= 2)).any())
    rhs = np.where(end & ~free, 2.0, 0.0)
    crossing = np.array([cross[(work.token[t], d)] for t, d in zip(cols_t, cols_dst)], dtype=np.float64)
    rows_hi: list = []
    forbid_rows = _forbid_rows(work, forbid, cols_t, cols_dst, rows_hi)
    b_block = csc_matrix((np.full(n_w, 4.0), (np.arange(n_w), np.arange(n_w))), shape=(n_w + n_t, n_w))
    # a free flow's helpers: a give (+2) and a take (-2) column per other odd vertex of the window
    h_rows = np.flatnonzero(~end & ~free & work.odd()[verts]) if not follow else np.zeros(0, dtype=np.int64)
    n_h = 2 * len(h_rows)
    h_block = csc_matrix((np.r_[np.full(len(h_rows), 2.0), np.full(len(h_rows), -2.0)],
                          (np.r_[h_rows, h_rows], np.arange(n_h))), shape=(n_w + n_t, n_h))
    parts = [hstack([matrix, b_block, csc_matrix((n_w + n_t, 1)), h_block]),
             csc_matrix(np.r_[crossing, np.zeros(n_w), 4.0, np.zeros(n_h)][None, :])]
    if forbid_rows:
        parts.append(csc_matrix(np.hstack([np.vstack(forbid_rows), np.zeros((len(forbid_rows), n_w + 1 + n_h))])))
    full = vstack(parts).tocsc()
    target = 2.0 if closed else 0.0
    lo = np.r_[rhs, np.zeros(n_t), target, np.full(len(forbid_rows), -np.inf)]
    hi = np.r_[rhs, np.ones(n_t), target, rows_hi]
    lo[np.flatnonzero(free)], hi[np.flatnonzero(free)] = -np.inf, np.inf
    col_lo = np.zeros(n_m + n_w + 1 + n_h)
    col_hi = np.r_[np.ones(n_m), np.where((end & ~free) | source, 1.0, 0.0), 1.0 if closed else 0.0, np.ones(n_h)]
    c = np.r_[cost, np.where(source, 4 * FLOW_MOVE_COST, 0.0), 0.0, np.full(n_h, HELPER_COST)]
    values, info = solve_integer_program(c, full, lo, hi, col_lo, col_hi, work_limit=SEAM_WORK,
                                         time_limit=SEAM_TIME_LIMIT, abs_gap=FLOW_MOVE_COST / 2)
    if values is None or not info["optimal"]:
        return None
    moved = np.flatnonzero(values[:n_m] > 0.5).tolist()
    return {cols_t[k]: cols_dst[k] for k in moved} or None


def _moves(work: _Work, window: list[int], beta: float, allowed=None):
    """Every token move of the window's triangles, ``allowed(from, to)`` where given, as (triangles,
    destinations, costs): ``FLOW_MOVE_COST``, plus ``beta`` where it breaks a merged pair, less
    ``beta`` where it completes one."""
    cols_t, cols_dst, cost = [], [], []
    for t in window:
        tok = work.token[t]
        i = work.pair_of[t]
        breaks = _move_cost(work, t, tok, beta)      # beta where the pair is merged now
        for b in work.tris[t]:
            if b == tok or (allowed is not None and not allowed(tok, b)):
                continue
            c = FLOW_MOVE_COST + breaks
            if i >= 0 and not breaks:
                t1, t2 = work.pairs[i]
                a, _, cc = work.diagonal(i)
                if {b, work.token[t2 if t == t1 else t1]} == {a, cc}:
                    c -= beta                          # the move completes the pair
            cols_t.append(t)
            cols_dst.append(b)
            cost.append(c)
    return cols_t, cols_dst, cost


def _flow_matrix(work: _Work, window: list[int], cols_t: list[int], cols_dst: list[int]):
    """Rows: each window vertex's balance (tokens in - out), then each triangle's one move at most.
    Returns (matrix, number of vertices, vertex -> row)."""
    from scipy.sparse import csc_matrix

    verts = sorted({v for t in window for v in work.tris[t]})
    vi = {v: i for i, v in enumerate(verts)}
    index = {t: k for k, t in enumerate(window)}
    n_m, n_w = len(cols_t), len(verts)
    rows = np.concatenate([[vi[d] for d in cols_dst], [vi[work.token[t]] for t in cols_t],
                           [n_w + index[t] for t in cols_t]])
    vals = np.concatenate([np.ones(n_m), -np.ones(n_m), np.ones(n_m)])
    matrix = csc_matrix((vals, (rows, np.tile(np.arange(n_m), 3))), shape=(n_w + len(window), n_m))
    return matrix, n_w, vi


def _forbid_rows(work: _Work, forbid: list, cols_t: list[int], cols_dst: list[int], hi: list) -> list:
    """Dense rows over the moves, one per ``(t1, t2, v)``: not both tokens on v; their upper bounds
    are appended to ``hi``."""
    moves: dict = {}
    for k, t in enumerate(cols_t):
        moves.setdefault(t, []).append(k)
    out = []
    for t1, t2, v in forbid:
        row = np.zeros(len(cols_t))
        bound = 1.0
        for x in (t1, t2):
            if work.token[x] == v:      # stays there unless it moves
                bound -= 1.0
                row[moves.get(x, [])] -= 1.0
            else:
                row[[k for k in moves.get(x, []) if cols_dst[k] == v]] += 1.0
        out.append(row)
        hi.append(bound)
    return out


def _move_cost(work: _Work, t: int, dst: int, beta: float) -> float:
    i = work.pair_of[t]
    if i < 0 or not work.merged(i):
        return 0.0
    return beta


def _try(work: _Work, window: list[int], new_token: dict, alpha: float, beta: float,
         forbid_fans: bool = True) -> bool:
    """Apply new tokens in the window if that lowers the score and leaves every edge agreeing."""
    pairs = sorted({work.pair_of[t] for t in window if work.pair_of[t] >= 0})
    for i in pairs:
        window = sorted(set(window) | set(work.pairs[i]))
    for t in window:
        new_token.setdefault(t, work.token[t])
    verts = sorted({v for t in window for v in work.tris[t]})
    if _score(work, window, pairs, verts, work.token, alpha, beta) <= \
            _score(work, window, pairs, verts, new_token, alpha, beta) + 1e-9:
        return False
    saved = {t: (work.token[t], list(work.labels[t])) for t in window}
    changed = _apply(work, window, new_token)
    if changed is None:
        return False
    if forbid_fans and _wale_fans(work, changed):
        _restore(work, window, saved, changed)
        return False
    return True


def _chains(work: _Work, u: int, w: int, away: bool) -> list[list[tuple]]:
    """Chains of at most two token moves carrying one token from u to w (``away``) or from w to u.

    A move is (triangle, from, to); the token of the triangle must sit on ``from``.
    """
    src, dst = (u, w) if away else (w, u)
    out = []
    for t in work.vertex_tris[src]:
        if work.token[t] != src:
            continue
        tri = work.tris[t]
        if dst in tri:
            out.append([(t, src, dst)])
        for p in tri:
            if p in (src, dst):
                continue
            for t2 in work.vertex_tris[p]:
                if t2 != t and work.token[t2] == p and dst in work.tris[t2]:
                    out.append([(t, src, p), (t2, p, dst)])
    return out


def seam_walks(edges) -> list[tuple[list[int], bool]]:
    """The simple seams among mismatched edges: ``(vertices in order, closed)`` per connected group
    of edges in which no vertex has more than two (groups that branch are left out)."""
    adjacent: dict = {}
    for a, b in edges:
        adjacent.setdefault(int(a), []).append(int(b))
        adjacent.setdefault(int(b), []).append(int(a))
    seen: set = set()
    walks = []
    for s in sorted(adjacent, key=lambda v: (len(adjacent[v]) != 1, v)):   # path ends first
        if s in seen:
            continue
        group, stack = {s}, [s]
        while stack:
            for w in adjacent[stack.pop()]:
                if w not in group:
                    group.add(w)
                    stack.append(w)
        seen |= group
        if any(len(adjacent[v]) > 2 for v in group):
            continue
        walk, prev = [s], None
        while True:
            nxt = [w for w in adjacent[walk[-1]] if w != prev]
            if not nxt or nxt[0] == s:
                break
            prev = walk[-1]
            walk.append(nxt[0])
        walks.append((walk, len(adjacent[s]) == 2))
    return walks


def cancel_seam(ed, walk: list[int], closed: bool, beta: float = UNMERGED_PAIR_COST) -> bool:
    """Move token corners along a band round one seam of mismatches so the seam's cause moves away.

    A seam runs between two odd vertices, or round a handle, where the wale
    direction turns over: two units of token flow from one end to the other
    (or round the handle) along the seam flip both ends' parity and the
    direction's turn across the seam, which is what the seam was there for.
    The flow follows the seam (:func:`_seam_flow`) and
    costs ``beta`` per triangle pair it takes out of the merged state (two
    more row-end, increase or decrease triangles instead of a quad). Where
    no flow along an open seam exists at all and its ends are closer on the
    mesh (both ends hold one token and no vertex between holds four), a
    free flow round the shortest mesh path between them is tried
    (``SEAM_SHORTCUT_RINGS``, other odd vertices there helping). Wale fans
    are allowed. ``ed`` is edited only on success (labels, split quads).

    Returns whether the tokens moved.
    """
    work = _Work(ed)
    if not closed and work.boundary[walk[0]] and work.boundary[walk[-1]]:
        return False
    fewest = None     # (fans, window, tokens) of the try with fewest wale fans

    def flow_in(path, rings, follow: bool) -> bool:
        nonlocal fewest
        for ring in rings:
            window = _window(work, path, ring)
            changed, least = _apply_forbidding_fans(
                work, window, lambda forbid: _seam_flow(work, window, walk, closed, beta, forbid, follow),
                _wale_fans)
            if changed is not None:
                _write_back(work)
                return True
            if least is not None and (fewest is None or least[0] < fewest[0]):
                fewest = (least[0], window, least[1])
        return False

    if flow_in(walk, SEAM_RINGS, True):
        return True
    if fewest is None and not closed:
        # no flow along the seam at all: where its ends are closer on the mesh, a free flow between them
        shortcut = _shortest_path(work, walk[0], walk[-1], len(walk) - 2)
        if shortcut is not None and flow_in(shortcut, SEAM_SHORTCUT_RINGS, False):
            return True
    if fewest is not None and _apply(work, fewest[1], fewest[2]) is not None:
        _write_back(work)     # the fans' separations cost a mismatch each; the caller counts them
        return True
    return False


def cancel_short_seams(ed, walks, beta: float = UNMERGED_PAIR_COST) -> int:
    """Cancel short open seams (a separated wale fan leaves one of one edge) each by a token flow in
    the triangles round it that turns both its ends even, without making a wale fan.

    The flow is free to take any way in ``SHORT_SEAM_RINGS`` rings round the
    seam; a vertex holding four tokens may give them, and other odd vertices
    there may give or take two (so they turn even too). Where every flow
    makes wale fans, the one with fewest is taken (the caller counts what
    their separations cost). Returns the seams cancelled; ``ed`` is edited
    only where one was.
    """
    work = _Work(ed)
    done = sum(_cancel_short_seam(work, walk, closed, beta) for walk, closed in walks)
    if done:
        _write_back(work)
    return done


def cancel_first_short_seam(ed, walks, beta: float = UNMERGED_PAIR_COST) -> int | None:
    """Cancel the first of ``walks`` that :func:`cancel_short_seams` can; returns its index (``ed``
    edited), or None (``ed`` unchanged).

    The same as trying them one by one, each on a fresh triangle set: a try
    that fails leaves the set as it was, so it is built once for the seams
    up to the first that is cancelled.
    """
    work = _Work(ed)
    for i, (walk, closed) in enumerate(walks):
        if _cancel_short_seam(work, walk, closed, beta):
            _write_back(work)
            return i
    return None


def _cancel_short_seam(work: _Work, walk: list[int], closed: bool, beta: float) -> bool:
    ends = [walk[0], walk[-1]]
    if closed or work.boundary[ends].any() or not work.odd()[ends].all():
        return False
    fewest = None
    for ring in SHORT_SEAM_RINGS:
        window = _window(work, walk, ring)
        changed, least = _apply_forbidding_fans(
            work, window, lambda forbid: _seam_flow(work, window, walk, False, beta, forbid, follow=False),
            _wale_fans, SHORT_SEAM_LAZY_ROUNDS)
        if changed is not None:
            return True
        if least is not None and (fewest is None or least[0] < fewest[0]):
            fewest = (least[0], window, least[1])
    # no flow without wale fans: the try with fewest, whose fans are then separated (a one-edge seam
    # each); the caller keeps it only if the count goes down (dragon 1K: 67 -> 54 mismatches)
    return fewest is not None and _apply(work, fewest[1], fewest[2]) is not None


def undo_wale_fans(ed, beta: float = UNMERGED_PAIR_COST, others_may_stay: bool = False) -> int:
    """Take wale fans apart by small circulations of tokens, so no vertex changes parity.

    A wale fan (two increase/decrease triangles on one wale edge with both
    tokens on one end v) is separated by turning the edge course (paper,
    5.3), which moves both tokens to its other end and so makes both ends odd:
    a mismatch. Here both triangles move their tokens away from v instead and
    two other tokens come in round a small loop (a network flow in the
    triangles within ``FAN_RINGS`` rings of v: every vertex keeps its count,
    each triangle moves at most once, ``beta`` per merged pair broken), and
    the result is kept only where the triangles it relabels hold no fan
    (``others_may_stay``: no fan that was not there before; the other fans
    then get their own circulations). Returns the fans undone; ``ed`` is
    edited only where one was.
    """
    if not _may_have_fans(ed):
        return 0        # most calls after the first rounds: no triangle set to build
    work = _Work(ed)
    undone = 0
    fans = _real_fans(work, range(len(work.tris)))
    existing = {_fan_key(f) for f in fans} if others_may_stay else None
    done: set = set()
    for fan in fans:
        t1, t2, v = fan
        # still a fan: an earlier circulation may have moved its tokens (or, ``existing`` kept, its labels)
        if t1 in done or t2 in done or work.token[t1] != v or work.token[t2] != v \
                or (existing is not None and _fan_key(fan) not in existing):
            continue
        for ring in FAN_RINGS:
            window = _window(work, [v], ring)
            changed = _circulate(work, window, (t1, t2), beta, existing)
            if changed is not None:
                done.update((t1, t2))
                undone += 1
                if existing is not None:
                    # the fans where labels, tokens or a pair's state changed, as they are now
                    touched = set(changed)
                    touched.update(p for t in changed if work.pair_of[t] >= 0 for p in work.pairs[work.pair_of[t]])
                    existing = {f for f in existing if touched.isdisjoint(f[:2])}
                    existing.update(_fan_key(f) for f in _real_fans(work, sorted(touched)))
                break
    if undone:
        _write_back(work)
    return undone


def _may_have_fans(ed) -> bool:
    """Whether two of the editor's triangles share a wale edge with both tokens on one of its ends.

    Every fan that :func:`_real_fans` finds in a fresh :class:`_Work` is
    such a pair: the triangles of split quads start in merged pairs.
    """
    from knitfab.label.edges import _triangle_neighbours

    faces, labels = ed.faces, ed.labels
    for f, face in enumerate(faces):
        if not ed.alive[f] or len(face) != 3:
            continue
        tok = face[token_corner(labels[f])]
        for k, g, _ in _triangle_neighbours(ed, f, WALE):
            if tok in (face[k], face[(k + 1) % 3]) and faces[g][token_corner(labels[g])] == tok:
                return True
    return False


def _apply_forbidding_fans(work: _Work, window: list[int], solve, find_fans, rounds: int | None = None):
    """Apply ``solve(forbid)``'s new tokens (a dict, or None) to the window; where that makes wale
    fans (``find_fans(work, changed)``), undo it and solve again with them forbidden, up to
    ``rounds`` (by default ``SEAM_LAZY_ROUNDS``) times.

    Returns ``(changed, None)`` on a try without fans, else ``(None, least)``
    with ``least`` = (fans, tokens) of the try with fewest fans (None if no
    try applied).
    """
    forbid: list = []
    least = None
    for _ in range(SEAM_LAZY_ROUNDS if rounds is None else rounds):
        new_token = solve(forbid)
        if new_token is None:
            break
        for t in window:
            new_token.setdefault(t, work.token[t])
        saved = {t: (work.token[t], list(work.labels[t])) for t in window}
        changed = _apply(work, window, new_token)
        if changed is None:
            break
        fans = find_fans(work, changed)
        if not fans:
            return changed, None
        _restore(work, window, saved, changed)
        if least is None or len(fans) < least[0]:
            least = (len(fans), new_token)
        fans = [f for f in fans if f[0] in saved and f[1] in saved]
        if not fans:
            break
        forbid += fans
    return None, least


def _fan_key(fan) -> tuple[int, int, int]:
    t1, t2, v = fan
    return (t1, t2, v) if t1 < t2 else (t2, t1, v)


def _circulate(work: _Work, window: list[int], must_move, beta: float, existing: set | None = None):
    """Move the tokens of ``must_move`` by a token circulation inside the window that leaves no wale
    fan in the triangles it relabels, or (``existing``: the fans there are now, by :func:`_fan_key`)
    none that was not there (lazily forbidden); returns the triangles whose labels changed, or None
    (nothing changed).

    Every vertex keeps its count (a network flow, a MIP once fans are
    forbidden). Letting a vertex take or give four tokens as well (which keeps
    its parity) undid a few more fans but, as a MIP for every fan the flow
    cannot undo, took the 46 benchmark runs' labelling from 575 to 975 s for
    no fewer mismatches (1,365 against 1,339).
    """
    from scipy.sparse import csc_matrix, vstack

    cols_t, cols_dst, cost = _moves(work, window, beta)
    if not cols_t:
        return None
    matrix, n_w, vi = _flow_matrix(work, window, cols_t, cols_dst)
    n_m, n_t = len(cols_t), len(window)
    index = {t: k for k, t in enumerate(window)}
    free = np.flatnonzero(work.boundary[sorted(vi)])

    def solve(forbid):
        lo = np.zeros(n_w + n_t)
        hi = np.r_[np.zeros(n_w), np.ones(n_t)]
        lo[[n_w + index[t] for t in must_move]] = 1.0
        lo[free], hi[free] = -np.inf, np.inf
        rows_hi: list = []
        rows = _forbid_rows(work, forbid, cols_t, cols_dst, rows_hi)
        full = vstack([matrix, csc_matrix(np.vstack(rows))]).tocsc() if rows else matrix
        lo, hi = np.r_[lo, np.full(len(rows), -np.inf)], np.r_[hi, rows_hi]
        values, info = solve_integer_program(np.asarray(cost), full, lo, hi, np.zeros(n_m), np.ones(n_m),
                                             time_limit=FLOW_TIME_LIMIT, abs_gap=FLOW_MOVE_COST / 2,
                                             integer=np.full(n_m, bool(rows)), feasibility_jump=False)
        if values is None or not info["optimal"] or np.abs(values - np.rint(values)).max() > 1e-6:
            return None
        return {cols_t[k]: cols_dst[k] for k in np.flatnonzero(values > 0.5).tolist()}

    def new_fans(work, changed):
        return [f for f in _real_fans(work, changed) if _fan_key(f) not in existing]

    return _apply_forbidding_fans(work, window, solve, _real_fans if existing is None else new_fans)[0]


def _shortest_path(work: _Work, u: int, w: int, max_length: int) -> list[int] | None:
    """The vertices of a shortest path from u to w over the mesh's edges, if one has at most
    ``max_length`` edges."""
    prev: dict = {}
    for v, _ in _breadth_first(work, u, max_length, prev):
        if v == w:
            return _walk_back(prev, w)[::-1]
    return None


def _places(work: _Work, window: list[int], walk: list[int]) -> dict:
    """Every window vertex's place along the walk: that of the nearest walk vertex (breadth first)."""
    inside = {v for t in window for v in work.tris[t]}
    place = {v: i for i, v in enumerate(walk)}
    queue = deque(walk)
    while queue:
        v = queue.popleft()
        for x in work.adjacent[v]:
            if x in inside and x not in place:
                place[x] = place[v]
                queue.append(x)
    return place


def _quick_pair(work: _Work, u: int, w: int, alpha: float, beta: float) -> bool:
    """Cancel neighbouring odd vertices u and w with two short token chains, cheapest first."""
    options = []
    for away in (True, False):
        chains = _chains(work, u, w, away)
        for i in range(len(chains)):
            used = {t for t, _, _ in chains[i]}
            for j in range(i + 1, len(chains)):
                if used.isdisjoint(t for t, _, _ in chains[j]):
                    moves = chains[i] + chains[j]
                    options.append((sum(_move_cost(work, t, d, beta) for t, _, d in moves), len(moves), moves))
    options.sort(key=lambda o: (o[0], o[1]))
    for _, _, moves in options[:QUICK_TRIES]:
        window = sorted({t for t, _, _ in moves})
        new_token = {t: work.token[t] for t in window}
        for t, _, d in moves:
            new_token[t] = d
        if _try(work, window, new_token, alpha, beta):
            return True
    return False


def _long_pairs(work: _Work, max_length: int) -> list[list[int]]:
    """Shortest paths pairing the odd vertices greedily, closest pairs first (a boundary vertex is a
    partner for anyone).

    One breadth-first search per odd vertex over the whole vertex graph, in C
    (scipy's ``breadth_first_order`` visits the neighbours in the order of
    ``work.adjacent``, as :func:`_breadth_first` does, so the trees and the
    paths are the same), cut at ``max_length`` edges.
    """
    from scipy.sparse.csgraph import breadth_first_order, shortest_path

    odd = work.odd()
    graph = _adjacency_matrix(work)
    candidates = []
    trees = {}
    for u in np.flatnonzero(odd).tolist():
        order, pred = breadth_first_order(graph, u, directed=True, return_predecessors=True)
        depth = shortest_path(graph, method="D", unweighted=True, indices=u)
        order = order[1:][depth[order[1:]] <= max_length]
        d = depth[order].astype(np.int64)
        hit = odd[order] & (order > u)
        candidates += list(zip(d[hit].tolist(), [u] * int(hit.sum()), order[hit].tolist()))
        at_boundary = np.flatnonzero(work.boundary[order])
        if len(at_boundary):
            b = int(at_boundary[0])
            candidates.append((int(d[b]), u, -1 - int(order[b])))
        pred = pred.tolist()
        pred[u] = -1    # scipy marks the root -9999; _walk_back stops at -1
        trees[u] = pred
    candidates.sort()
    matched = set()
    paths = []
    for _, u, w in candidates:
        if u in matched or (w >= 0 and w in matched):
            continue
        paths.append(_walk_back(trees[u], w if w >= 0 else -1 - w))
        matched.add(u)
        if w >= 0:
            matched.add(w)
    return paths


def _adjacency_matrix(work: _Work):
    """``work.adjacent`` as a CSR matrix whose rows keep the lists' order."""
    from scipy.sparse import csr_matrix

    lengths = np.fromiter((len(a) for a in work.adjacent), dtype=np.int64, count=work.n_v)
    indptr = np.r_[0, np.cumsum(lengths)]
    indices = np.fromiter(itertools.chain.from_iterable(work.adjacent), dtype=np.int32, count=int(indptr[-1]))
    return csr_matrix((np.ones(len(indices)), indices, indptr), shape=(work.n_v, work.n_v))


def _path_to_partner(work: _Work, s: int, radius: int):
    """Shortest path from odd vertex s to the nearest other odd or boundary vertex, or None."""
    odd = work.odd()
    prev: dict = {}
    for u, _ in _breadth_first(work, s, radius, prev):
        if odd[u] or work.boundary[u]:
            return _walk_back(prev, u)
    return None


def _breadth_first(work: _Work, s: int, radius: int, prev: dict):
    """Vertices other than s within ``radius`` edges, nearest first, as (vertex, distance); ``prev``
    is filled with the search tree as it goes."""
    prev[s] = -1
    queue = deque([(s, 0)])
    while queue:
        u, d = queue.popleft()
        if u != s:
            yield u, d
        if d >= radius:
            continue
        for w in work.adjacent[u]:
            if w not in prev:
                prev[w] = u
                queue.append((w, d + 1))


def _walk_back(prev, v: int) -> list[int]:
    """The path from ``v`` back to the root of a search tree (``prev``: dict or list, -1 at the root)."""
    path = []
    while v != -1:
        path.append(v)
        v = prev[v]
    return path


def _window(work: _Work, path, ring: int = 0) -> list[int]:
    """Triangles touching the path (and ``ring`` rings of vertices round it), with whole pairs."""
    verts = set(path)
    for _ in range(ring):
        verts.update([w for u in list(verts) for w in work.adjacent[u]])
    tris = {t for v in verts for t in work.vertex_tris[v]}
    for t in list(tris):
        i = work.pair_of[t]
        if i >= 0:
            tris.update(work.pairs[i])
    return sorted(tris)


def _improve_window(work: _Work, window: list[int], alpha: float, beta: float, work_limit: int,
                    time_limit: float, forbid_fans: bool = True) -> bool:
    """Re-choose the tokens of the window's triangles; keep the result if it is better and consistent."""
    index = {t: i for i, t in enumerate(window)}
    saved = {t: (work.token[t], list(work.labels[t])) for t in window}
    verts = sorted({v for t in window for v in work.tris[t]})
    vi = {v: i for i, v in enumerate(verts)}
    n_t, n_w = len(window), len(verts)
    k = work.k[verts].astype(np.float64)
    t_out = work.T[verts].astype(np.float64)
    for t in window:
        t_out[vi[work.token[t]]] -= 1
    z4 = ~work.boundary[verts]
    pairs = sorted({work.pair_of[t] for t in window if work.pair_of[t] >= 0})
    n_y = 3 * n_t
    # each vertex's token count, in unary: one binary per count the parity allows (a tight relaxation;
    # posed as T + 2 odd = k + 4 w the solver branched for up to half a second per window)
    count = np.bincount([vi[v] for t in window for v in work.tris[t]], minlength=n_w)
    choices = []          # (vertex row, extra tokens j, cost)
    for i in range(n_w):
        for j in range(int(count[i]) + 1):
            total = t_out[i] + j - k[i]
            if total % 2 == 0:
                choices.append((i, j, alpha if (z4[i] and total % 4 == 2) else 0.0))
    c_u = n_y
    c_mu = c_u + len(choices)
    n_col = c_mu + len(pairs)
    rows, cols, vals, lo, hi = [], [], [], [], []
    for t in window:
        for c, v in enumerate(work.tris[t]):
            rows.append(vi[v])
            cols.append(3 * index[t] + c)
            vals.append(1.0)
    for m, (i, j, _) in enumerate(choices):
        rows += [i, n_w + i]
        cols += [c_u + m, c_u + m]
        vals += [-float(j), 1.0]
    lo += [0.0] * n_w + [1.0] * n_w
    hi += [0.0] * n_w + [1.0] * n_w
    r = 2 * n_w
    for t in window:
        rows += [r] * 3
        cols += [3 * index[t] + c for c in range(3)]
        vals += [1.0] * 3
        lo.append(1.0)
        hi.append(1.0)
        r += 1
    for j, i in enumerate(pairs):
        t1, t2 = work.pairs[i]
        a, b, c = work.diagonal(i)
        y1 = {v: 3 * index[t1] + m for m, v in enumerate(work.tris[t1])}
        y2 = {v: 3 * index[t2] + m for m, v in enumerate(work.tris[t2])}
        d = next(v for v in work.tris[t2] if v not in (a, c))
        # merged (mu = 1) only with the tokens at a and c, one each
        for terms, bound in (([y1[b]], 1.0), ([y2[d]], 1.0), ([y1[a], y2[a]], 2.0), ([y1[c], y2[c]], 2.0)):
            rows += [r] * (len(terms) + 1)
            cols += terms + [c_mu + j]
            vals += [1.0] * (len(terms) + 1)
            lo.append(-np.inf)
            hi.append(bound)
            r += 1
    if forbid_fans:
        # no two triangles on a wale edge with both tokens on one of its ends, unless they are so now
        r = _forbid_fans(work, window, index, rows, cols, vals, lo, hi, r, any_label=False)
    col_lo = np.zeros(n_col)
    col_hi = np.ones(n_col)
    cost = np.concatenate([np.zeros(n_y), [ch[2] for ch in choices], np.full(len(pairs), -beta)])
    current = _score(work, window, pairs, verts, work.token, alpha, beta)
    # the current tokens as the first incumbent
    start = np.zeros(n_col)
    tokens_at = np.zeros(n_w, dtype=np.int64)
    for t in window:
        start[3 * index[t] + work.tris[t].index(work.token[t])] = 1.0
        tokens_at[vi[work.token[t]]] += 1
    for m, (i, j, _) in enumerate(choices):
        start[c_u + m] = float(j == tokens_at[i])
    for j, i in enumerate(pairs):
        start[c_mu + j] = float(work.merged(i))
    strict = False
    for _ in range(LAZY_ROUNDS):
        matrix = coo_matrix((vals, (rows, cols)), shape=(r, n_col)).tocsc()
        values, info = solve_integer_program(cost, matrix, np.asarray(lo), np.asarray(hi), col_lo, col_hi,
                                             start=start, work_limit=work_limit, time_limit=time_limit,
                                             abs_gap=0.5 * min(alpha, beta),
                                             feasibility_jump=False)
        if values is None:
            return False
        y = np.rint(values[:n_y]).reshape(-1, 3)
        if not np.all(y.sum(axis=1) == 1):
            return False
        new_token = {t: work.tris[t][int(np.argmax(y[index[t]]))] for t in window}
        if current <= _score(work, window, pairs, verts, new_token, alpha, beta) + 1e-9:
            return False
        changed = _apply(work, window, new_token)
        if changed is None:
            return False
        fans = _wale_fans(work, changed) if forbid_fans else []
        if not fans:
            return True
        # two increase/decrease triangles on one wale edge with their tokens on one vertex: the
        # separation of Section 5.3 would make that edge's ends odd again. Undo, forbid, solve again.
        _restore(work, window, saved, changed)
        if not strict:
            # the first solve's moves relabelled edges into new fans: the next one forbids two tokens on
            # one end of any edge inside the window (course or wale; unless they are there now)
            strict = True
            r = _forbid_fans(work, window, index, rows, cols, vals, lo, hi, r, any_label=True)
        for t1, t2, v in fans:
            terms = [3 * index[t] + work.tris[t].index(v) for t in (t1, t2) if t in index]
            rows += [r] * len(terms)
            cols += terms
            vals += [1.0] * len(terms)
            lo.append(-np.inf)
            hi.append(float(len(terms) - 1))
            r += 1
    return False


def _forbid_fans(work: _Work, window, index: dict, rows, cols, vals, lo, hi, r: int, any_label: bool) -> int:
    """Rows (appended in place) that keep two window triangles on one edge from putting both tokens at one end.

    Only on wale edges unless ``any_label``; pairs that are so now stay
    allowed. Returns the next row index.
    """
    for t in window:
        tri = work.tris[t]
        for kk in range(3):
            nb = work.neighbour(t, kk)
            if (not any_label and work.labels[t][kk] != WALE) or nb is None or nb[0] not in index or nb[0] < t:
                continue
            g = nb[0]
            for v in (tri[kk], tri[(kk + 1) % 3]):
                if work.token[t] == v and work.token[g] == v:
                    continue
                rows += [r, r]
                cols += [3 * index[t] + tri.index(v), 3 * index[g] + work.tris[g].index(v)]
                vals += [1.0, 1.0]
                lo.append(-np.inf)
                hi.append(1.0)
                r += 1
    return r


def _wale_fans(work: _Work, window) -> list:
    """(t1, t2, v) where triangles t1, t2 share a wale edge and both have their token at its end v."""
    fans = []
    for t in window:
        tri, lab = work.tris[t], work.labels[t]
        tok = work.token[t]
        for kk in range(3):
            if lab[kk] != WALE or tok not in (tri[kk], tri[(kk + 1) % 3]):
                continue
            nb = work.neighbour(t, kk)
            if nb is None or nb[0] < t and nb[0] in window:
                continue
            if work.token[nb[0]] == tok:
                fans.append((t, nb[0], tok))
    return fans


def _real_fans(work: _Work, tris) -> list:
    """:func:`_wale_fans` between triangles that stay triangles (in no merged pair)."""
    def single(t):
        i = work.pair_of[t]
        return i < 0 or not work.merged(i)
    return [f for f in _wale_fans(work, tris) if single(f[0]) and single(f[1])]


def _restore(work: _Work, window, saved, changed) -> None:
    """Undo a window: tokens and labels of the window, labels of the flooded triangles."""
    for g in changed:
        if g not in saved:
            work.labels[g] = [x ^ 1 for x in work.labels[g]]
    for t in window:
        work.T[work.token[t]] -= 1
        work.token[t], work.labels[t] = saved[t][0], list(saved[t][1])
        work.T[work.token[t]] += 1


def _score(work: _Work, window, pairs, verts, token, alpha: float, beta: float) -> float:
    T = {v: int(work.T[v]) for v in verts}
    for t in window:
        T[work.token[t]] -= 1
        T[token[t] if isinstance(token, dict) else token[t]] += 1
    odd = sum(1 for v in verts if not work.boundary[v] and (int(work.k[v]) - T[v]) % 4 == 2)
    unmerged = 0
    for i in pairs:
        t1, t2 = work.pairs[i]
        a, _, c = work.diagonal(i)
        tok = (token[t1], token[t2])
        unmerged += set(tok) != {a, c}
    return alpha * odd + beta * unmerged


def _apply(work: _Work, window: list[int], new_token: dict) -> list[int] | None:
    """Set the tokens and relabel outwards from one fixed neighbour; undo if that fails.

    The window's labels follow from one triangle outside it. A triangle beyond
    the window that then disagrees lies in a region the moves enclose: its
    labels swap (course and wale), which keeps it valid, and the flood goes on
    from there. Fails (and undoes everything) where the flood would relabel a
    boundary edge wale or grow past ``FLOOD_LIMIT`` triangles from every seed.

    Returns the triangles whose labels changed, or None.
    """
    inside = set(window)
    old_tokens = {t: work.token[t] for t in window}
    seeds = []
    for t in window:
        for kk in range(3):
            nb = work.neighbour(t, kk)
            if nb is not None and nb[0] not in inside and nb[0] not in seeds:
                seeds.append(nb[0])
    for t in window:
        work.T[work.token[t]] -= 1
        work.token[t] = new_token[t]
        work.T[new_token[t]] += 1
    for seed in seeds[:FLOOD_SEEDS]:
        changed = _flood(work, inside, seed)
        if changed is not None:
            return changed
    for t, tok in old_tokens.items():
        work.T[work.token[t]] -= 1
        work.token[t] = tok
        work.T[tok] += 1
    return None


def _flood(work: _Work, inside: set, seed: int) -> list[int] | None:
    saved = {}
    queue = deque()
    nbr, labels, tris, token = work.nbr, work.labels, work.tris, work.token
    limit = FLOOD_LIMIT + len(inside)
    # window triangles take their labels from the seed's side first
    fixed = {seed}
    queue.append(seed)
    ok = True
    while queue and ok:
        t = queue.popleft()
        for kk, nb in enumerate(nbr[t]):
            if nb is None:
                continue
            g, j = nb
            if g in fixed:
                if labels[g][j] != labels[t][kk]:
                    ok = False
                    break
                continue
            want = labels[t][kk]
            if g in inside:
                saved.setdefault(g, list(labels[g]))
                labels[g] = triangle_labels(j, want, tris[g].index(token[g]))
            elif labels[g][j] != want:
                saved.setdefault(g, list(labels[g]))
                labels[g] = [x ^ 1 for x in labels[g]]
            else:
                continue
            fixed.add(g)
            queue.append(g)
            if len(saved) > limit:
                ok = False
                break
    if ok:
        for g in saved:
            lab = labels[g]
            for kk, nb in enumerate(nbr[g]):
                if nb is None:
                    if lab[kk] != COURSE:
                        ok = False
                elif labels[nb[0]][nb[1]] != lab[kk]:
                    ok = False
        ok = ok and all(t in saved or t == -1 for t in inside if not _agrees(work, t))
    if not ok:
        for g, lab in saved.items():
            labels[g] = lab
        return None
    return sorted(saved)


def _agrees(work: _Work, t: int) -> bool:
    labels = work.labels
    lab = labels[t]
    for kk, nb in enumerate(work.nbr[t]):
        if nb is None:
            if lab[kk] != COURSE:
                return False
        elif labels[nb[0]][nb[1]] != lab[kk]:
            return False
    return work.tris[t][token_corner(lab)] == work.token[t]


def _write_back(work: _Work) -> int:
    """Quads whose pair left the merged state become two triangles; every label is copied back."""
    ed = work.ed
    labels = work.labels
    for t, f in work.from_triangles:
        ed.labels[f] = list(labels[t])
    split = 0
    for f, t1, t2 in work.from_quads:
        i = work.pair_of[t1]
        if work.merged(i):
            r = work.source[t1][2]
            l1, l2 = work.labels[t1], work.labels[t2]
            lab = [0] * 4
            lab[r], lab[(r + 1) % 4], lab[(r + 2) % 4], lab[(r + 3) % 4] = l1[0], l1[1], l2[0], l2[1]
            ed.labels[f] = lab
        else:
            ed.kill(f)
            ed.add_face(work.tris[t1], work.labels[t1])
            ed.add_face(work.tris[t2], work.labels[t2])
            split += 1
    return split
