"""Edge labels from half-edge labels, and the post-processing (paper, 5.2-5.3).

After :mod:`knitfab.label.halfedge` some interior edges still have two
different half-edge labels. Topological operations settle each one without
creating another:

- between two quads: the edge becomes course and the quad holding the wale
  half-edge is split into two triangles (paper, Fig. 7);
- between a quad and a triangle: the quad is split, the edge keeps the
  triangle's label;
- between two triangles: the edge is rotated and the new edge is course
  (paper, Fig. 8); where the rotated edge exists already or would fold the
  surface, the edge is split at its midpoint instead.

A split quad takes the labels of its neighbours and picks the diagonal (and
its label) that leaves both triangles valid; one always exists.

Then the rows are closed at open boundaries (a wale edge on the boundary
would leave a row open): such a half-edge is relabelled course, splitting its
quad where needed. Finally the post-processing of Section 5.3: merge triangle
pairs into validly labelled quads, flip course edges between triangles where
that lets them merge (Fig. 10), and turn a wale edge between two triangles
with two wale edges each into a course edge, so every increase/decrease
triangle has quads beside it for the subdivision (Section 7).
"""

from __future__ import annotations

import logging
import os
import sys
import time

import numpy as np

from knitfab.errors import StageError
from knitfab.knitmesh import Label, LabelledMesh
from knitfab.label.direction import (SEAM_MIN_EDGES, cancel_first_short_seam, cancel_seam, repair_directions,
                                     seam_walks, token_corner, undo_wale_fans)

log = logging.getLogger(__name__)

WALE, COURSE = int(Label.WALE), int(Label.COURSE)

#: rounds of separating two-wale triangles and repairing what that made odd
DIRECTION_ROUNDS = 3
#: work (HiGHS interrupt checks, about 1 s) the knitting directions may do each time the seams are
#: counted, with seconds as a safety net; seams tried at most, and seconds past which the seam flows
#: start no new seam (a safety net: the counts of work and tries make the pass the same on every run;
#: block at 4,000 faces takes 45-60 s with two processes on two cores, and 60 stopped it)
SEAM_ORIENT_WORK = 100
SEAM_ORIENT_TIME_LIMIT = 30.0
#: the counts' handle walk only where its cover graph is at most this large (genus 1-3 at 4,000 faces,
#: up to 4 at 1,000): without it the count on a surface whose wale direction the repairs left turned
#: over round a handle is a poor estimate (kitten 4K: 174, where the walk gives 97 and the seam flows
#: then 13); with it on genus 4 at 4,000 faces each count would take several seconds
SEAM_WALK_MAX_NODES = 300_000
SEAM_TRIES = 10
SEAM_BUDGET = 180.0
#: where the direction passes leave more mismatches than this share of the course edges, they run again
#: with the wale fans' other rule (:attr:`_Editor.fans_may_stay`) and the labels with fewer are kept
RETRY_MISMATCH_SHARE = 0.01
#: run the other fan rule's passes in a forked process beside the first rule's (on Linux, where two
#: CPUs are ours and this is not a daemonic worker); its labels are used only where the
#: first rule leaves more than RETRY_MISMATCH_SHARE, else it is stopped: the same labels as one after
#: the other, in the longer of the two times instead of their sum
OTHER_RULE_BESIDE = True


class _Editor:
    """Faces and labels as lists, with an edge map rebuilt on demand."""

    def __init__(self, vertices, faces, labels):
        self.points = [np.asarray(p, dtype=np.float64) for p in vertices]
        # the points as plain float tuples (for :meth:`normal`) and as one array, beside ``points``:
        # points are only appended (:meth:`add_point`) or put back (:meth:`restore`)
        self._xyz = [tuple(p) for p in np.asarray(self.points, dtype=np.float64).reshape(-1, 3).tolist()]
        self._array = None
        self.faces = [list(f) for f in faces]
        self.labels = [list(lab) for lab in labels]
        self.alive = [True] * len(self.faces)
        self.stats = {"quad_splits": 0, "quad_fans": 0, "rotations": 0, "edge_splits": 0,
                      "boundary_relabels": 0, "boundary_splits": 0, "merges": 0, "course_flips": 0,
                      "wale_to_course": 0}
        self._map = None
        #: the wale fans' circulations may leave other fans where they were
        #: (:func:`knitfab.label.direction.undo_wale_fans`)
        self.fans_may_stay = False

    # ------------------------------------------------------------ topology
    def edge_map(self) -> dict:
        if self._map is None:
            m = {}
            for f, face in enumerate(self.faces):
                if not self.alive[f]:
                    continue
                n = len(face)
                for k in range(n):
                    a, b = face[k], face[(k + 1) % n]
                    m.setdefault((min(a, b), max(a, b)), []).append((f, k))
            self._map = m
        return self._map

    def _unlink(self, f: int):
        face = self.faces[f]
        n = len(face)
        m = self.edge_map()
        for k in range(n):
            a, b = face[k], face[(k + 1) % n]
            key = (min(a, b), max(a, b))
            sides = m.get(key)
            if sides is not None:
                sides[:] = [s for s in sides if s[0] != f]
                if not sides:
                    del m[key]

    def _link(self, f: int):
        face = self.faces[f]
        n = len(face)
        m = self.edge_map()
        for k in range(n):
            a, b = face[k], face[(k + 1) % n]
            m.setdefault((min(a, b), max(a, b)), []).append((f, k))

    def other_side(self, f: int, k: int):
        face = self.faces[f]
        a, b = face[k], face[(k + 1) % len(face)]
        for g, j in self.edge_map().get((min(a, b), max(a, b)), ()):
            if g != f:
                return g, j
        return None

    def snapshot(self):
        """What :meth:`restore` needs to put faces, labels, points and stats back as they are now."""
        return list(self.faces), [list(lab) for lab in self.labels], list(self.alive), list(self.points), \
            dict(self.stats), list(self._xyz)

    def restore(self, saved) -> None:
        faces, labels, alive, points, stats, xyz = saved
        self.faces, self.labels, self.alive = list(faces), [list(lab) for lab in labels], list(alive)
        self.points, self.stats, self._xyz = list(points), dict(stats), list(xyz)
        self._map = self._array = None

    def add_point(self, p) -> int:
        """Append a point; returns its index."""
        p = np.asarray(p, dtype=np.float64)
        self.points.append(p)
        self._xyz.append(tuple(p.tolist()))
        self._array = None
        return len(self.points) - 1

    def point_array(self) -> np.ndarray:
        """The points as one (n, 3) array (cached until a point is added or put back; do not edit)."""
        if self._array is None:
            self._array = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        return self._array

    def alive_lists(self) -> tuple[list, list]:
        """The faces alive now and their labels."""
        keep = [f for f in range(len(self.faces)) if self.alive[f]]
        return [self.faces[f] for f in keep], [self.labels[f] for f in keep]

    def has_edge(self, a: int, b: int) -> bool:
        return (min(a, b), max(a, b)) in self.edge_map()

    def add_face(self, face, labels) -> int:
        self.edge_map()
        self.faces.append(list(face))
        self.labels.append(list(labels))
        self.alive.append(True)
        f = len(self.faces) - 1
        self._link(f)
        return f

    def kill(self, f: int):
        self._unlink(f)
        self.alive[f] = False

    def normal(self, face) -> tuple[float, float, float]:
        """Area vector of a polygon (twice its area along its normal), in plain floats: called
        for every candidate merge, where numpy's per-call overhead dominated."""
        xyz = self._xyz
        p = [xyz[v] for v in face]
        nx = ny = nz = 0.0
        for i in range(len(p)):
            (ax, ay, az), (bx, by, bz) = p[i], p[(i + 1) % len(p)]
            nx += ay * bz - az * by
            ny += az * bx - ax * bz
            nz += ax * by - ay * bx
        return nx, ny, nz

    # ------------------------------------------------------------ face splits
    def split_quad(self, f: int, labels) -> None:
        """Replace quad f by two triangles with the given edge labels (4 values)."""
        q = self.faces[f]
        best = None
        for r in (0, 1):
            a, b, c, d = q[r], q[r + 1], q[(r + 2) % 4], q[(r + 3) % 4]
            la, lb, lc, ld = labels[r], labels[r + 1], labels[(r + 2) % 4], labels[(r + 3) % 4]
            for diag in (WALE, COURSE):
                if _valid_triangle((la, lb, diag)) and _valid_triangle((lc, ld, diag)):
                    exists = self.has_edge(a, c)
                    length = float(np.linalg.norm(self.points[a] - self.points[c]))
                    key = (exists, length)
                    if best is None or key < best[0]:
                        best = (key, (a, b, c, d), (la, lb, lc, ld), diag)
                    break
        if best is None or best[0][0]:
            self._fan_quad(f, labels)
            return
        _, (a, b, c, d), (la, lb, lc, ld), diag = best
        self.kill(f)
        self.add_face((a, b, c), (la, lb, diag))
        self.add_face((c, d, a), (lc, ld, diag))
        self.stats["quad_splits"] += 1

    def _fan_quad(self, f: int, labels) -> None:
        """Split quad f into four triangles around a new centre vertex (spokes alternate)."""
        q = self.faces[f]
        centre = self.add_point(np.mean([self.points[v] for v in q], axis=0))
        self.kill(f)
        spoke = [WALE, COURSE, WALE, COURSE]  # spoke k runs from the centre to corner k
        for k in range(4):
            self.add_face((q[k], q[(k + 1) % 4], centre), (labels[k], spoke[(k + 1) % 4], spoke[k]))
        self.stats["quad_fans"] += 1

    # ------------------------------------------------------------ triangle pairs
    def rotate_or_split(self, f: int, k: int, g: int, j: int) -> None:
        """Settle a disagreement between triangles f and g (edge k of f, edge j of g)."""
        t1, l1 = _rotated(self.faces[f], self.labels[f], k)     # t1 = [u, v, p], edge u->v first
        t2, l2 = _rotated(self.faces[g], self.labels[g], j)     # t2 = [v, u, q]
        u, v, p = t1
        q = t2[2]
        # rotation: the edge u-v becomes p-q; the new triangles keep the outer labels
        new1, lab1 = (p, u, q), (l1[2], l2[1], COURSE)
        new2, lab2 = (q, v, p), (l2[2], l1[1], COURSE)
        n_old = np.add(self.normal(t1), self.normal(t2))
        ok = (p != q and not self.has_edge(p, q) and _valid_triangle(lab1) and _valid_triangle(lab2)
              and float(np.dot(self.normal(new1), n_old)) > 0 and float(np.dot(self.normal(new2), n_old)) > 0)
        self.kill(f)
        self.kill(g)
        if ok:
            self.add_face(new1, lab1)
            self.add_face(new2, lab2)
            self.stats["rotations"] += 1
            return
        # split the edge u-v at its midpoint: four triangles, spokes chosen so each is valid
        m = self.add_point(0.5 * (self.points[u] + self.points[v]))
        s1, s2, half = _edge_split_labels(l1, l2)
        self.add_face((u, m, p), (half, s1, l1[2]))
        self.add_face((m, v, p), (half, l1[1], s1))
        self.add_face((v, m, q), (half, s2, l2[2]))
        self.add_face((m, u, q), (half, l2[1], s2))
        self.stats["edge_splits"] += 1


def _valid_triangle(labels) -> bool:
    return 1 <= sum(1 for x in labels if x == COURSE) <= 2


def _valid_quad(labels) -> bool:
    return labels[0] == labels[2] and labels[1] == labels[3] and labels[0] != labels[1]


def _valid(labels) -> bool:
    return _valid_triangle(labels) if len(labels) == 3 else _valid_quad(labels)


def _rotated(face, labels, k):
    n = len(face)
    return [face[(k + i) % n] for i in range(n)], [labels[(k + i) % n] for i in range(n)]


def _edge_split_labels(l1, l2):
    """Spoke and half-edge labels for splitting the edge between two triangles at its midpoint.

    The halves are (u, m, p), (m, v, p), (v, m, q), (m, u, q); returns (s1, s2, half)
    making all four valid (course spokes and halves where there is a choice).
    """
    for half in (COURSE, WALE):
        for s1 in (COURSE, WALE):
            if not (_valid_triangle((half, s1, l1[2])) and _valid_triangle((half, l1[1], s1))):
                continue
            for s2 in (COURSE, WALE):
                if _valid_triangle((half, s2, l2[2])) and _valid_triangle((half, l2[1], s2)):
                    return s1, s2, half
    raise StageError("stitchmesh", "no valid labelling for an edge split (this is a bug)")


# ---------------------------------------------------------------- 5.2

def _settle_disagreements(ed: _Editor) -> None:
    for _ in range(8):
        changed = False
        # a triangle whose half-edge is free to agree simply agrees
        for f in range(len(ed.faces)):
            if not ed.alive[f] or len(ed.faces[f]) != 3:
                continue
            for k in range(3):
                other = ed.other_side(f, k)
                if other is None:
                    continue
                g, j = other
                want = ed.labels[g][j]
                if ed.labels[f][k] != want:
                    trial = list(ed.labels[f])
                    trial[k] = want
                    if _valid_triangle(trial):
                        ed.labels[f] = trial
        pending = []
        for key, sides in ed.edge_map().items():
            if len(sides) != 2:
                continue
            (f, k), (g, j) = sides
            if ed.labels[f][k] != ed.labels[g][j]:
                pending.append(((f, k), (g, j)))
        for (f, k), (g, j) in pending:
            if not (ed.alive[f] and ed.alive[g]):
                continue
            other = ed.other_side(f, k)
            if other is None or other[0] != g or ed.labels[f][k] == ed.labels[g][other[1]]:
                continue
            j = other[1]
            nf, ng = len(ed.faces[f]), len(ed.faces[g])
            if nf == 3 and ng == 3:
                ed.rotate_or_split(f, k, g, j)
            elif nf == 4 and ng == 4:
                # course wins; split the quad holding the wale half-edge
                if ed.labels[f][k] == WALE:
                    _split_to(ed, f, k, COURSE)
                else:
                    _split_to(ed, g, j, COURSE)
            elif nf == 4:
                _split_to(ed, f, k, ed.labels[g][j])
            else:
                _split_to(ed, g, j, ed.labels[f][k])
            changed = True
        if not changed:
            return
    raise StageError("stitchmesh", "edge labelling did not settle every disagreement (this is a bug; "
                                   "please report it with the output of --debug)")


def _split_to(ed: _Editor, f: int, k: int, value: int) -> None:
    """Split quad f with edge k relabelled ``value`` and every other edge agreeing with its neighbour."""
    labels = list(ed.labels[f])
    labels[k] = value
    for i in range(4):
        if i == k:
            continue
        other = ed.other_side(f, i)
        if other is None:
            continue
        g, j = other
        if ed.labels[g][j] != labels[i]:
            # the final label of that edge by the same rules as _settle_disagreements
            if len(ed.faces[g]) == 3:
                labels[i] = ed.labels[g][j]
            else:
                labels[i] = COURSE
    ed.split_quad(f, labels)


# ---------------------------------------------------------------- boundary rows

def _close_boundary_rows(ed: _Editor) -> None:
    """Relabel wale half-edges on open boundaries as course (splitting quads), so rows close."""
    for f in range(len(ed.faces)):
        if not ed.alive[f]:
            continue
        face = ed.faces[f]
        boundary = [k for k in range(len(face)) if ed.labels[f][k] == WALE and ed.other_side(f, k) is None]
        if not boundary:
            continue
        trial = list(ed.labels[f])
        if len(face) == 4:
            for k in boundary:
                trial[k] = COURSE
            ed.split_quad(f, trial)
            ed.stats["boundary_splits"] += 1
            continue
        for k in boundary:
            t = list(trial)
            t[k] = COURSE
            if _valid_triangle(t):
                trial = t
                ed.stats["boundary_relabels"] += 1
        ed.labels[f] = trial


# ---------------------------------------------------------------- 5.3

def _merged(ed: _Editor, f: int, k: int):
    """The quad and labels from merging triangle f with its neighbour across edge k, or None."""
    other = ed.other_side(f, k)
    if other is None:
        return None
    g, j = other
    if len(ed.faces[f]) != 3 or len(ed.faces[g]) != 3 or g == f:
        return None
    tf, lf, tg, lg = ed.faces[f], ed.labels[f], ed.faces[g], ed.labels[g]
    u, v, p = tf[k], tf[(k + 1) % 3], tf[(k + 2) % 3]      # g's edge j runs v -> u, then q
    q = tg[(j + 2) % 3]
    if p == q:
        return None
    return g, (v, p, u, q), (lf[(k + 1) % 3], lf[(k + 2) % 3], lg[(j + 1) % 3], lg[(j + 2) % 3])


def _good_quad(ed: _Editor, quad) -> bool:
    """Both triangulations of the quad face the same way (it is not folded or reflex)."""
    v, p, u, q = quad
    n = ed.normal(quad)
    return all(a * n[0] + b * n[1] + c * n[2] > 0 for a, b, c in
               (ed.normal(t) for t in ((v, p, u), (u, q, v), (p, u, q), (q, v, p))))


def _merge_at(ed: _Editor, f: int) -> bool:
    """Merge triangle f with the first neighbouring triangle that makes a valid, unfolded quad."""
    if not ed.alive[f] or len(ed.faces[f]) != 3:
        return False
    for k in range(3):
        m = _merged(ed, f, k)
        if m is None:
            continue
        g, quad, labels = m
        if _valid_quad(labels) and _good_quad(ed, quad):
            ed.kill(f)
            ed.kill(g)
            ed.add_face(quad, labels)
            ed.stats["merges"] += 1
            return True
    return False


def _merge_pass(ed: _Editor) -> int:
    # the triangles alive now, in order: a merge only adds a quad and kills two triangles
    faces, alive = ed.faces, ed.alive
    return sum(_merge_at(ed, f) for f in range(len(faces)) if alive[f] and len(faces[f]) == 3)


def _triangle_neighbours(ed: _Editor, f: int, label: int):
    """(k, g, j) for each edge k of face f labelled ``label`` whose other side is edge j of a triangle g."""
    for k in range(len(ed.faces[f])):
        if ed.labels[f][k] != label:
            continue
        other = ed.other_side(f, k)
        if other is not None and len(ed.faces[other[0]]) == 3:
            yield k, other[0], other[1]


def _mergeable_count(ed: _Editor, f: int) -> int:
    return sum(1 for k in range(3) if (m := _merged(ed, f, k)) is not None and _valid_quad(m[2])
               and _good_quad(ed, m[1]))


def _course_flip_pass(ed: _Editor, keep_parity: bool = False) -> None:
    """Flip a course edge between two triangles to wale where that lets them merge with others (Fig. 10).

    With ``keep_parity`` only flips that leave every vertex's token count modulo 4 are made, so
    the flips make no vertex odd (:mod:`knitfab.label.direction`).
    """
    for f in range(len(ed.faces)):
        if not ed.alive[f] or len(ed.faces[f]) != 3:
            continue
        for k, g, j in _triangle_neighbours(ed, f, COURSE):
            before = _mergeable_count(ed, f) + _mergeable_count(ed, g)
            lf, lg = list(ed.labels[f]), list(ed.labels[g])
            nf, ng = list(lf), list(lg)
            nf[k], ng[j] = WALE, WALE
            if not (_valid_triangle(nf) and _valid_triangle(ng)):
                continue
            if keep_parity and not _keeps_direction_parity(ed.faces[f], lf, nf, ed.faces[g], lg, ng):
                continue
            ed.labels[f], ed.labels[g] = nf, ng
            after = _mergeable_count(ed, f) + _mergeable_count(ed, g)
            if after > before:  # the flip changed what f and g can merge with, nothing else
                ed.stats["course_flips"] += 1
                _merge_at(ed, f)
                _merge_at(ed, g)
                break
            ed.labels[f], ed.labels[g] = lf, lg


def _keeps_direction_parity(f_face, f_before, f_after, g_face, g_before, g_after) -> bool:
    """True when relabelling triangles f and g leaves every vertex's token count as it was, modulo 4.

    Only then does the relabelling leave every vertex's mismatch parity as it
    was (:mod:`knitfab.label.direction`).
    """
    change: dict = {}
    for face, before, after in ((f_face, f_before, f_after), (g_face, g_before, g_after)):
        a, b = face[token_corner(before)], face[token_corner(after)]
        change[a] = change.get(a, 0) - 1
        change[b] = change.get(b, 0) + 1
    return all(c % 4 == 0 for c in change.values())


def _two_wale(labels) -> bool:
    return len(labels) == 3 and sum(1 for x in labels if x == WALE) == 2


def _separate_fans(ed: _Editor, undo: bool) -> int:
    """Merge, separate the wale fans (:func:`_separate_two_wale_triangles`), merge again; first
    undoing the fans that token circulations can (``undo``:
    :func:`knitfab.label.direction.undo_wale_fans`, no vertex turns odd). Returns the edges turned
    course."""
    _merge_pass(ed)
    if undo and undo_wale_fans(ed, others_may_stay=ed.fans_may_stay):
        _merge_pass(ed)
    turned = _separate_two_wale_triangles(ed)
    _merge_pass(ed)
    return turned


def _separate_two_wale_triangles(ed: _Editor) -> int:
    """A wale edge between two triangles with two wale edges each becomes course (paper, 5.3).

    Returns the number of edges turned.
    """
    turned = 0
    for f in range(len(ed.faces)):
        if not ed.alive[f] or not _two_wale(ed.labels[f]):
            continue
        for k, g, j in _triangle_neighbours(ed, f, WALE):
            if not _two_wale(ed.labels[g]):
                continue
            ed.labels[f][k] = COURSE
            ed.labels[g][j] = COURSE
            ed.stats["wale_to_course"] += 1
            turned += 1
            break
    return turned


# ---------------------------------------------------------------- seams

def _mismatches(ed: _Editor):
    """The knitting directions' mismatched edges on the editor's mesh now, as (count, edges)."""
    from knitfab.orient import OrientOptions, assign_directions

    faces, labels = ed.alive_lists()
    options = OrientOptions(time_limit=SEAM_ORIENT_TIME_LIMIT, walk_max_nodes=SEAM_WALK_MAX_NODES,
                            work_limit=SEAM_ORIENT_WORK, warn=False)
    edges = assign_directions(LabelledMesh.from_lists(ed.point_array(), faces, labels), options).mismatched_edges
    return len(edges), edges


def _keep_if_fewer(ed: _Editor, saved, count: int):
    """Separate what an edit made and count the mismatches: ``(count, edges)`` if fewer than
    ``count``, else None with ``ed`` restored to ``saved``."""
    _separate_fans(ed, True)
    new_count, edges = _mismatches(ed)
    if new_count < count:
        return new_count, edges
    ed.restore(saved)
    return None


def _cancel_seams(ed: _Editor, deadline: float) -> dict:
    """Cancel the longest seams of mismatches one by one by token flows along them; keep each that
    lowers the count of mismatches (:func:`knitfab.label.direction.cancel_seam`).

    The repairs pair odd vertices by shortest paths, which on a surface with
    handles can leave the wale direction turned over round a handle: the
    knitting directions then need a seam right round it. A seam also joins
    odd vertices the repairs could not pair. At most ``SEAM_TRIES`` seams
    are tried; then the short ones (under ``SEAM_MIN_EDGES`` edges, mostly
    left by separated wale fans), one at a time, each kept likewise
    (:func:`knitfab.label.direction.cancel_first_short_seam`). Returns ``tried``,
    ``kept``, ``short`` (short seams, cancelled ones kept), ``mismatches``
    (before, after),
    ``budget_reached`` (the safety deadline stopped it), ``seconds``.
    """
    t0 = time.perf_counter()
    count, edges = _mismatches(ed)
    before, tried, kept, late = count, 0, 0, False
    failed: set = set()
    while tried < SEAM_TRIES:
        if time.perf_counter() > deadline:
            late = True
            break
        walks = [(walk, closed) for walk, closed in seam_walks(edges)
                 if len(walk) - (not closed) >= SEAM_MIN_EDGES and frozenset(walk) not in failed]
        if not walks:
            break
        walk, closed = max(walks, key=lambda wc: len(wc[0]))
        failed.add(frozenset(walk))
        tried += 1
        saved = ed.snapshot()
        if cancel_seam(ed, walk, closed) and (better := _keep_if_fewer(ed, saved, count)):
            (count, edges), kept = better, kept + 1
    short = [(walk, closed) for walk, closed in seam_walks(edges)
             if not closed and len(walk) - 1 < SEAM_MIN_EDGES]
    short_kept, start = 0, 0
    while start < len(short):
        # one at a time, each kept only where the count goes down: one that makes the count go up
        # elsewhere does not take the others with it (block 1K: one of its one-edge seams cancelled
        # took the count from 22 to 32)
        if time.perf_counter() > deadline:
            late = True
            break
        saved = ed.snapshot()
        i = cancel_first_short_seam(ed, short[start:])
        if i is None:
            break
        start += i + 1
        if better := _keep_if_fewer(ed, saved, count):
            (count, edges), kept, short_kept = better, kept + 1, short_kept + 1
    if kept:
        # the flows' wale fans were separated into neighbouring odd vertices: pair what windows can
        saved = ed.snapshot()
        repair_directions(ed, corridors=False)
        if better := _keep_if_fewer(ed, saved, count):
            count = better[0]
    return {"tried": tried, "kept": kept, "short": [len(short), short_kept], "mismatches": [before, count],
            "budget_reached": late,
            "seconds": round(time.perf_counter() - t0, 3)}


# ---------------------------------------------------------------- driver

def _course_edges(ed: _Editor) -> int:
    """The course edges of the editor's mesh now (an edge counts once, whichever side says so)."""
    return sum(1 for sides in ed.edge_map().values() if any(ed.labels[f][k] == COURSE for f, k in sides))


def _direction_passes(ed: _Editor, budget: float, say=lambda fraction, message: None) -> tuple[list, dict]:
    """Separate the wale fans, repair the odd vertices, flip and merge, a few rounds, then cancel the
    seams, telling ``say(fraction, message)`` how far it is. Returns the repairs' statistics and the
    seams'."""
    repairs = []
    deadline = time.perf_counter() + budget

    def repair():
        say(0.6 * len(repairs) / DIRECTION_ROUNDS, f"repairing wale directions (round {len(repairs) + 1})")
        repairs.append(repair_directions(ed, budget=max(0.0, deadline - time.perf_counter())))

    # wale fans left by the labelling would be separated after the repair, each making two odd
    # vertices: separate them first, so the repair sees those vertices
    _separate_fans(ed, True)
    repair()
    _merge_pass(ed)
    _course_flip_pass(ed, keep_parity=True)
    turned = _separate_fans(ed, True)
    for _ in range(DIRECTION_ROUNDS - 1):
        if not turned:
            break
        # a separation puts both tokens on one end of the edge it turns, making both ends odd: repair
        # them, separate what that made, and so on a few rounds (the last separations stay, one
        # mismatch each)
        repair()
        turned = _separate_fans(ed, True)
    say(0.6, "cancelling mismatch seams")
    return repairs, _cancel_seams(ed, time.perf_counter() + SEAM_BUDGET)


def _cpus() -> int:
    """The CPUs this run may use: those it may run on, at most ``KNITFAB_PROCESSES`` (a batch running
    several models at once sets it to 1)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    limit = os.environ.get("KNITFAB_PROCESSES", "").strip()
    return min(cpus, int(limit)) if limit.isdigit() else cpus


def _may_fork() -> bool:
    import multiprocessing as mp

    # Linux only: elsewhere a forked process may inherit system frameworks in a state they cannot use
    # (macOS), and nothing kills it with its parent
    return (OTHER_RULE_BESIDE and sys.platform.startswith("linux") and not mp.current_process().daemon
            and _cpus() >= 2)


def _die_with(parent: int) -> None:
    """Have this (forked) process killed when ``parent`` ends (Linux), or end now if it has: a
    batch that stops a model's run over its time limit must not wait for its output pipes to close."""
    try:
        import ctypes
        import signal

        ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))     # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        log.debug("no prctl: the other fan rule's process may outlive a killed run")
    if os.getppid() != parent:
        os._exit(1)


def _other_rule_passes(ed: _Editor, settled, budget: float, say) -> tuple[list, dict]:
    """The direction passes from ``settled`` with the wale fans' other rule (:attr:`_Editor.fans_may_stay`)."""
    ed.restore(settled)
    ed.fans_may_stay = True
    return _direction_passes(ed, budget, say)


def _other_rule(ed: _Editor, settled, budget: float, conn, parent: int) -> None:
    """In the forked process: :func:`_other_rule_passes`, their progress and result sent on ``conn``."""
    _die_with(parent)
    try:
        repairs, seams = _other_rule_passes(ed, settled, budget,
                                            lambda f, message: conn.send(("progress", f, message)))
        conn.send(("done", ed.snapshot(), repairs, seams))
    except BaseException as exc:    # the parent runs the passes itself
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


class _OtherRuleBeside:
    """The other fan rule's direction passes in a forked process, started before the first rule's.

    ``result(say)`` waits for them, passing their progress to ``say``, and
    returns ``(snapshot, repairs, seams)``, or None where the process failed
    (the caller then runs them itself); ``stop()`` ends the process unused.
    """

    def __init__(self, ed: _Editor, settled, budget: float):
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe(duplex=False)
        sys.stdout.flush()      # a forked copy of unwritten output would be written twice
        sys.stderr.flush()
        self._process = ctx.Process(target=_other_rule, args=(ed, settled, budget, child, os.getpid()),
                                    daemon=True)
        self._process.start()
        child.close()

    def result(self, say):
        try:
            while True:
                message = self._conn.recv()
                if message[0] == "progress":
                    say(*message[1:])
                elif message[0] == "done":
                    return message[1:]
                else:
                    log.warning("the other fan rule's process failed (%s); running it here", message[1])
                    return None
        except (EOFError, OSError) as exc:
            log.warning("the other fan rule's process ended without a result (%s); running it here",
                        exc or "no message")
            return None
        finally:
            self._conn.close()
            self._process.join()

    def stop(self) -> None:
        self._process.terminate()
        self._process.join()
        self._conn.close()


def label_edges(mesh_vertices, faces, labels, direction_repair: bool = True,
                direction_budget: float = 120.0, progress=None) -> tuple[LabelledMesh, dict]:
    """Settle disagreements, close boundary rows and post-process.

    Parameters
    ----------
    mesh_vertices : (n, 3) float64
    faces, labels : list of lists
        Triangles and quads with a half-edge label per edge (valid faces).
    direction_repair : bool
        Move triangle token corners so fewer vertices force a wale-direction
        mismatch (:func:`knitfab.label.direction.repair_directions`), and
        let the course flips keep every vertex's token count modulo 4.
    direction_budget : float
        Seconds the repairs may spend together: a safety net far above what
        they take (their programs are bounded by work, so the same input gives
        the same labels; a budget that ends them would not).
    progress : callable, optional
        ``progress(fraction, message)`` as the passes go on.

    Returns
    -------
    mesh : LabelledMesh
        Every interior edge labelled the same from both sides.
    stats : dict
        Counts of each operation, triangles before and after.

    Notes
    -----
    Paper, Sections 5.2 and 5.3.
    """
    def say(fraction, message):
        if progress is not None:
            progress(fraction, message)

    say(0.0, "settling disagreeing edges")
    ed = _Editor(mesh_vertices, faces, labels)
    triangles_before = sum(1 for f in faces if len(f) == 3)
    _settle_disagreements(ed)
    _close_boundary_rows(ed)
    _settle_disagreements(ed)
    triangles_settled = sum(1 for f, a in zip(ed.faces, ed.alive) if a and len(f) == 3)
    if direction_repair:
        settled = ed.snapshot()
        beside = _OtherRuleBeside(ed, settled, direction_budget) if _may_fork() else None
        try:
            repairs, seams = _direction_passes(ed, direction_budget,
                                               lambda f, message: say(0.05 + 0.5 * f, message))
        except BaseException:
            if beside is not None:
                beside.stop()
            raise
        first = seams["mismatches"][1]
        retry = first > RETRY_MISMATCH_SHARE * _course_edges(ed)
        if not retry and beside is not None:
            beside.stop()
        if retry:
            # the passes are a chain of local choices, and where they leave many mismatches the
            # other rule for the wale fans often leaves far fewer: keep whichever leaves fewer
            kept = ed.snapshot(), repairs, seams

            def again(f, message):
                say(0.55 + 0.45 * f, f"again with the other fan rule: {message}")

            other = None if beside is None else beside.result(again)
            if other is not None:
                saved, repairs, seams = other
                ed.restore(saved)
                ed.fans_may_stay = True
            else:
                repairs, seams = _other_rule_passes(ed, settled, direction_budget, again)
            second = seams["mismatches"][1]
            if second >= first:
                saved, repairs, seams = kept
                ed.restore(saved)
            seams["retry"] = {"mismatches": [first, second], "kept": "first" if second >= first else "second",
                              "beside": other is not None}
        else:
            seams["retry"] = {"mismatches": [first]}
    else:
        repairs, seams = [], {}
        _merge_pass(ed)
        _course_flip_pass(ed, keep_parity=False)
        _separate_fans(ed, False)
    out_faces, out_labels = ed.alive_lists()
    bad = [f for f, lab in enumerate(out_labels) if not _valid(lab)]
    if bad:
        raise StageError("stitchmesh", f"{len(bad)} faces are labelled invalidly after the edge labelling "
                                       f"(this is a bug; please report it with the output of --debug)")
    result = LabelledMesh.from_lists(ed.point_array().copy(), out_faces, out_labels)
    stats = dict(ed.stats)
    stats.update({"triangles_before": triangles_before, "triangles_after_settling": triangles_settled,
                  "triangles_after": sum(1 for f in out_faces if len(f) == 3),
                  "faces": len(out_faces),
                  "direction_repair": {
                      "rounds": len(repairs),
                      "odd_vertices": [[r["odd_before"], r["odd_after"]] for r in repairs],
                      "windows": sum(r["windows"] for r in repairs),
                      "corridors": sum(r["corridors"] for r in repairs),
                      "split_quads": sum(r["split_quads"] for r in repairs),
                      "budget_reached": any(r["budget_reached"] for r in repairs),
                      "seconds": round(sum(r["seconds"] for r in repairs), 3)},
                  "seams": seams})
    return result, stats
