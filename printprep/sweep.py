"""Tube sweeping: a circular cross-section of the yarn diameter along every yarn.

:func:`sweep` samples each yarn's centreline (the uniform Catmull-Rom curve
through its control points) finely enough for the printer's resolution,
carries a rotation-minimising frame along it (closed yarns close without a
twist seam, :mod:`knitfab.kernels.frames`) and cuts it into *pieces* that
cannot overlap themselves, so that each piece's swept mesh is a valid solid
and the union of the pieces is the yarn's solid (:mod:`printprep.solids`).

The resolution is a chord error bound ``e`` (mm): the gap between two tube
meshes may differ from the gap between the exact tubes by at most ``e``. The
cross-section is a regular polygon inscribed in the yarn's circle, with the
fewest sides that keep it within ``e / 2`` of the circle; the centreline is
sampled so that its chords stay within ``e / 2`` of the curve. The printed
surface is thus never outside the exact tube, and gaps measured on the mesh
differ from those on the curves by at most ``e``.

Two parts of a piece must never come closer than the tube's diameter (plus a
margin) unless they are neighbours along the curve (closer than half a turn
of the tube's own radius), and no ring may fold into the next on the inside
of a bend; a piece ends before either would happen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from knitfab.errors import InvalidInputError


#: pieces are cut so that parts of one piece that are not neighbours along it keep
#: (1 + SELF_MARGIN) x diameter apart
SELF_MARGIN = 0.05
MIN_SIDES, MAX_SIDES = 6, 64
#: consecutive pieces reach this many diameters into each other
OVERLAP_DIAMETERS = 0.02
#: a joint's hull is this share of the radius inside the rings it joins
JOINT_INSET = 0.01
#: kinds of piece: a tube swept along samples a..b; one straight segment a..a+1 (ends perpendicular to
#: it); the convex hull of the rings that meet at sample a
TUBE, SEGMENT, JOINT = 0, 1, 2


@dataclass(frozen=True)
class SweepOptions:
    """How the tubes are swept.

    Attributes
    ----------
    diameter : float
        Tube diameter in mm (the printer's yarn diameter).
    chord_error : float
        The printer's resolution in mm: the swept mesh stays within half of
        it inside the exact tube.
    device : str
        warp device for the frames.
    """

    diameter: float
    chord_error: float
    device: str = "cpu"


def sides_for(diameter: float, chord_error: float) -> int:
    """Fewest sides of a regular polygon inscribed in a circle of ``diameter`` whose edges stay within
    ``chord_error / 2`` of the circle (at least 6, at most 64)."""
    r = 0.5 * diameter
    sagitta = min(0.5 * chord_error, r)
    n = math.ceil(math.pi / math.acos(1.0 - sagitta / r)) if sagitta < r else MIN_SIDES
    return int(min(max(n, MIN_SIDES), MAX_SIDES))


#: no centreline segment longer than this many yarn diameters (the gap checks tell neighbours along a
#: yarn apart by where its segments lie, so segments must be short next to that distance; the
#: relaxation's yarns have control points half a diameter apart and never need more)
MAX_SEGMENT_DIAMETERS = 1.0


def interval_samples(points: np.ndarray, closed: bool, chord_error: float,
                     max_segment: float = np.inf) -> np.ndarray:
    """Samples per control interval of a uniform Catmull-Rom curve so that its chords stay within
    ``chord_error / 2`` of the curve (a chord of length h whose curve turns by angle a deviates about
    h a / 8 from it, and k samples divide that by k squared) and none is longer than ``max_segment``.

    Returns
    -------
    (k,) int64 for a closed curve of k control points, (k - 1,) for an open one; at least 1 each.
    """
    P = np.asarray(points, dtype=np.float64)
    n_int = len(P) if closed else len(P) - 1
    if n_int <= 0:
        return np.zeros(0, dtype=np.int64)
    h = np.linalg.norm((np.roll(P, -1, axis=0) - P)[:n_int], axis=1)
    by_length = np.ceil(h / max_segment) if np.isfinite(max_segment) else np.ones(n_int)
    if len(P) < 3:
        return np.maximum(by_length, 1).astype(np.int64)
    Q = np.vstack([P[-1:], P, P[:2]]) if closed else np.vstack([P[:1], P, P[-1:]])
    u, w = Q[1:-1] - Q[:-2], Q[2:] - Q[1:-1]          # into and out of each control point
    nu, nw = np.linalg.norm(u, axis=1), np.linalg.norm(w, axis=1)
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", u, w) / np.maximum(nu * nw, 1e-300), -1.0, 1.0))
    turn[(nu == 0) | (nw == 0)] = 0.0
    # interval i runs from control point i to i + 1: its turning is about the mean of its two ends'
    ends = turn[:len(P)]
    across = 0.5 * (ends + np.roll(ends, -1))[:n_int]
    deviation = h * across / 8.0
    k = np.clip(np.ceil(np.sqrt(deviation / max(0.5 * chord_error, 1e-12))), 1, 8)
    return np.maximum(k, by_length).astype(np.int64)


def sample_curve(points: np.ndarray, closed: bool, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the uniform Catmull-Rom curve through ``points`` (k, 3), ``counts[i]`` in control interval
    i, without repeats (consecutive samples that coincide are one).

    Returns
    -------
    samples : (m, 3) float64
        A closed curve's first sample is not repeated at its end; an open curve's last control point is
        its last sample.
    params : (m,) float64
        Each sample's curve parameter (control point i at i).
    """
    P = np.asarray(points, dtype=np.float64)
    if len(P) < 2:
        return P.copy(), np.arange(len(P), dtype=np.float64)
    k = np.asarray(counts, dtype=np.int64)
    n_int = len(k)
    Q = np.vstack([P[-1:], P, P[:2]]) if closed else np.vstack([2 * P[:1] - P[1:2], P, 2 * P[-1:] - P[-2:-1]])
    p0, p1, p2, p3 = Q[:n_int], Q[1:n_int + 1], Q[2:n_int + 2], Q[3:n_int + 3]
    owner = np.repeat(np.arange(n_int), k)
    first = np.concatenate([[0], np.cumsum(k)[:-1]])
    t = ((np.arange(len(owner)) - first[owner]) / k[owner])[:, None]
    m1, m2 = 0.5 * (p2 - p0)[owner], 0.5 * (p3 - p1)[owner]
    out = ((2 * t**3 - 3 * t**2 + 1) * p1[owner] + (t**3 - 2 * t**2 + t) * m1
           + (-2 * t**3 + 3 * t**2) * p2[owner] + (t**3 - t**2) * m2)
    param = owner + t[:, 0]
    if not closed:
        out, param = np.vstack([out, P[-1:]]), np.r_[param, float(len(P) - 1)]
    # coincident consecutive samples (repeated control points) would give a segment without a direction
    scale = max(float(np.ptp(P, axis=0).max()), 1e-300)
    step = np.linalg.norm(np.diff(out, axis=0), axis=1)
    keep = np.r_[True, step > 1e-9 * scale]
    if closed and keep.sum() > 1 and np.linalg.norm(out[keep][-1] - out[0]) <= 1e-9 * scale:
        keep[np.flatnonzero(keep)[-1]] = False
    return out[keep], param[keep]


def centreline(points: np.ndarray, closed: bool, chord_error: float,
               max_segment: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sample_curve` with as many samples per interval as :func:`interval_samples` says."""
    P = np.asarray(points, dtype=np.float64)
    return sample_curve(P, closed, interval_samples(P, closed, chord_error, max_segment))


@dataclass(frozen=True)
class Sweep:
    """Swept centrelines, their frames and their pieces.

    Attributes
    ----------
    points : (p, 3) float64
        Centreline samples of all yarns, one yarn after another (a closed
        yarn's first sample is not repeated at its end).
    params : (p,) float64
        Each sample's parameter on its yarn's curve (control point i at i).
    tangents, normals : (p, 3) float64
        Unit tangent and rotation-minimising normal per sample.
    curve_offsets : (n + 1,) int64
        Yarn k's samples are ``points[curve_offsets[k]:curve_offsets[k + 1]]``.
    closed : (n,) bool
    piece_yarn : (q,) int32
        The yarn of each piece.
    piece_range : (q, 2) int64
        First and last sample of each piece along its yarn, as indices into
        the yarn's samples; for closed yarns the last may reach ``len``
        (the first sample again). A piece covering a whole closed yarn is
        ``(0, len)`` and is swept as a ring without caps.
    piece_kind : (q,) int8
        :data:`TUBE`, :data:`SEGMENT` or :data:`JOINT` (then both ends of
        the range are the joint's sample).
    sides : int
        Sides of the cross-section.
    diameter : float
    chord_error : float
    samples : int
        Most samples in one control interval of the Catmull-Rom curves
        (:func:`interval_samples`).
    """

    points: np.ndarray
    params: np.ndarray
    tangents: np.ndarray
    normals: np.ndarray
    curve_offsets: np.ndarray
    closed: np.ndarray
    piece_yarn: np.ndarray
    piece_range: np.ndarray
    piece_kind: np.ndarray
    sides: int
    diameter: float
    chord_error: float
    samples: int

    @property
    def n_yarns(self) -> int:
        return len(self.curve_offsets) - 1

    @property
    def n_pieces(self) -> int:
        return len(self.piece_yarn)

    def centreline(self, k: int) -> np.ndarray:
        """(m, 3) samples of yarn k."""
        return self.points[self.curve_offsets[k]:self.curve_offsets[k + 1]]

    def piece_mesh(self, q: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices (v, 3) float64, triangles (t, 3) int64, samples (t,) int64) of piece q: a closed,
        outward-facing triangle mesh (a capped tube, a ring for a whole closed yarn, or a joint's
        convex hull), and for each triangle the sample (index into ``points``) it starts at."""
        k = int(self.piece_yarn[q])
        a, b = (int(x) for x in self.piece_range[q])
        kind = int(self.piece_kind[q])
        o = int(self.curve_offsets[k])
        m = int(self.curve_offsets[k + 1]) - o
        r = 0.5 * self.diameter
        overlap = OVERLAP_DIAMETERS * self.diameter
        if kind == TUBE:
            ring_whole = bool(self.closed[k]) and a == 0 and b == m
            idx = o + (np.arange(a, b if ring_whole else b + 1) % m)
            P, T, N = self.points[idx], self.tangents[idx], self.normals[idx]
            if not ring_whole:
                # each end reaches a little into the next piece, so that the union overlaps a volume there
                # rather than meeting face to face (which manifold3d may leave as two bodies)
                P = np.vstack([P[:1] - overlap * T[:1], P, P[-1:] + overlap * T[-1:]])
                T, N = np.vstack([T[:1], T, T[-1:]]), np.vstack([N[:1], N, N[-1:]])
                idx = np.r_[idx[0], idx, idx[-1]]
            v, t, ring = tube_mesh(P, T, N, r, self.sides, ring=ring_whole)
            return v, t, idx[ring]
        if kind == SEGMENT:
            idx = o + np.array([a, a + 1]) % m
            T, N = segment_frame(self.points, self.tangents, self.normals, idx[0], idx[1])
            P = self.points[idx] + np.array([[-overlap], [overlap]]) * T
            v, t, ring = tube_mesh(P, np.stack([T, T]), np.stack([N, N]), r, self.sides)
            return v, t, idx[ring]
        j = o + a % m
        # a little inside the rings of the pieces it joins, so that no corner of it coincides with
        # one of theirs (manifold3d's unions go wrong on nearly, but not exactly, coincident corners)
        inner = (1.0 - JOINT_INSET) * r
        v, t = convex_hull_mesh(np.concatenate([ring_points(self.points[j], T, N, inner, self.sides)
                                                for T, N in self.joint_frames(q)]))
        return v, t, np.full(len(t), j, dtype=np.int64)

    def joint_frames(self, q: int) -> list:
        """(tangent, normal) of each ring that can meet at joint q: the sample's own, and those of the
        straight segments before and after it."""
        k = int(self.piece_yarn[q])
        o, e = int(self.curve_offsets[k]), int(self.curve_offsets[k + 1])
        return joint_frames(self.points[o:e], self.tangents[o:e], self.normals[o:e], bool(self.closed[k]),
                            int(self.piece_range[q, 0]))


def segment_frame(P: np.ndarray, T: np.ndarray, N: np.ndarray | None, i: int, j: int) -> tuple:
    """Unit direction of the segment from sample i to sample j of one centreline, and sample i's normal
    made perpendicular to it (None without normals)."""
    d = P[j] - P[i]
    d = d / max(np.linalg.norm(d), 1e-300)
    if N is None:
        return d, None
    n = N[i] - np.dot(N[i], d) * d
    length = np.linalg.norm(n)
    if length < 1e-9:
        n = np.cross(d, T[i])
        length = np.linalg.norm(n)
    return d, n / max(length, 1e-300)


def joint_frames(P: np.ndarray, T: np.ndarray, N: np.ndarray | None, closed: bool, a: int) -> list:
    """(tangent, normal) of each ring that can meet at sample a of one centreline: the sample's own,
    and those of the straight segments before and after it (normals None without ``N``)."""
    m = len(P)
    j = a % m
    frames = [(T[j], None if N is None else N[j])]
    for i0, i1 in ((a - 1, a), (a, a + 1)):
        if closed or (0 <= i0 and i1 < m):
            frames.append(segment_frame(P, T, N, i0 % m, i1 % m))
    return frames


def convex_hull_mesh(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, triangles) of the convex hull of ``points`` (m, 3), counter-clockwise from outside."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points, qhull_options="Qt QJ")
    tri = hull.simplices.astype(np.int64)
    P = hull.points
    n = np.cross(P[tri[:, 1]] - P[tri[:, 0]], P[tri[:, 2]] - P[tri[:, 0]])
    flip = np.einsum("ij,ij->i", n, hull.equations[:, :3]) < 0
    tri[flip] = tri[flip][:, ::-1]
    used = np.unique(tri)
    remap = np.full(len(P), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return P[used].astype(np.float64), remap[tri]


def ring_points(centre: np.ndarray, tangent: np.ndarray, normal: np.ndarray, radius: float,
                sides: int) -> np.ndarray:
    """Corners of the cross-section at ``centre`` in the frame (tangent, normal): (sides, 3) for one
    centre (3,), (m, sides, 3) for m centres (m, 3) with their frames."""
    theta = 2.0 * np.pi * np.arange(sides) / sides
    centre, tangent, normal = (np.asarray(x, dtype=np.float64)[..., None, :] for x in (centre, tangent, normal))
    binormal = np.cross(tangent, normal)
    return centre + radius * (np.cos(theta)[:, None] * normal + np.sin(theta)[:, None] * binormal)


def tube_mesh(points: np.ndarray, tangents: np.ndarray, normals: np.ndarray, radius: float, sides: int,
              *, ring: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A regular ``sides``-gon of circumradius ``radius`` swept along ``points``.

    Parameters
    ----------
    points, tangents, normals : (m, 3) float
        Centreline samples with unit tangents and normals (frames).
    radius : float
    sides : int
    ring : bool
        Join the last ring to the first (a closed tube, no caps); otherwise
        both ends are capped by a fan around the end point.

    Returns
    -------
    vertices : (v, 3) float64
    triangles : (t, 3) int64
        Counter-clockwise seen from outside.
    rings : (t,) int64
        The sample each triangle starts at (a cap: its end's sample).
    """
    m = len(points)
    vertices = ring_points(points, tangents, normals, radius, sides).reshape(-1, 3)
    rings = m if ring else m - 1
    j = np.arange(rings)[:, None]
    k = np.arange(sides)[None, :]
    v00 = j * sides + k
    v01 = j * sides + (k + 1) % sides
    v10 = ((j + 1) % m) * sides + k
    v11 = ((j + 1) % m) * sides + (k + 1) % sides
    tris = [np.stack([v00, v11, v10], -1).reshape(-1, 3), np.stack([v00, v01, v11], -1).reshape(-1, 3)]
    owner = [np.repeat(np.arange(rings), sides)] * 2
    if not ring:
        c0, c1 = m * sides, m * sides + 1
        vertices = np.vstack([vertices, points[0], points[-1]])
        kk = np.arange(sides)
        tris.append(np.stack([np.full(sides, c0), (kk + 1) % sides, kk], -1))
        tris.append(np.stack([np.full(sides, c1), (m - 1) * sides + kk, (m - 1) * sides + (kk + 1) % sides], -1))
        owner += [np.zeros(sides, np.int64), np.full(sides, m - 1)]
    return vertices, np.concatenate(tris).astype(np.int64), np.concatenate(owner).astype(np.int64)


def _tangents(P: np.ndarray, closed: bool) -> np.ndarray:
    if closed:
        d = np.roll(P, -1, axis=0) - np.roll(P, 1, axis=0)
    else:
        d = np.empty_like(P)
        d[1:-1] = P[2:] - P[:-2]
        d[0] = P[1] - P[0]
        d[-1] = P[-1] - P[-2]
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.maximum(n, 1e-300)


def far_pairs(P: np.ndarray, closed: bool, distance: float, along: float) -> np.ndarray:
    """(k, 2) sample pairs (i < j) of one centreline closer than ``distance`` in space though more than
    ``along`` apart along it (around a closed curve, the shorter way)."""
    pairs = cKDTree(P).query_pairs(distance, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = np.sort(pairs, axis=1)
    step = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(step)]
    apart = s[pairs[:, 1]] - s[pairs[:, 0]]
    if closed:
        apart = np.minimum(apart, s[-1] + np.linalg.norm(P[0] - P[-1]) - apart)
    return pairs[apart > along]


def _cuts(P: np.ndarray, T: np.ndarray, closed: bool, radius: float) -> list[tuple[int, int, int]]:
    """(a, b, kind) of the pieces of one centreline (b may be len(P) on a closed curve)."""
    m = len(P)
    end = m if closed else m - 1
    seg = np.linalg.norm((np.roll(P, -1, axis=0) - P) if closed else np.diff(P, axis=0), axis=1)
    # pairs that must not share a piece: closer than the diameter (with margin) though more than half
    # a turn of the tube radius apart along the curve
    latest = np.full(end + 1, -1, dtype=np.int64)   # for each sample, the latest sample before it it clashes with
    clash = far_pairs(P, closed, 2.0 * radius * (1.0 + SELF_MARGIN), math.pi * radius)
    if len(clash):
        i, j = clash[:, 0], clash[:, 1]
        np.maximum.at(latest, j, i)
        if closed:   # sample 0 is also sample m, the end of the unrolled loop
            zero = i == 0
            np.maximum.at(latest, np.full(int(zero.sum()), m), j[zero])
    # a segment whose end rings would fold into each other on the inside of a bend sharper than the
    # radius: swept on its own as a straight cylinder, with the convex hull of the two rings at each of
    # its ends filling the wedge to the next piece
    nxt = np.arange(end) + 1
    v = (P[nxt % m] - P[:end]) / np.maximum(seg[:end, None], 1e-300)
    tan_a = np.tan(np.arccos(np.clip(np.einsum("ij,ij->i", T[:end], v), -1, 1)))
    tan_b = np.tan(np.arccos(np.clip(np.einsum("ij,ij->i", T[nxt % m], v), -1, 1)))
    folds = radius * (tan_a + tan_b) >= seg[:end]
    if closed and not folds.any() and latest[1:].max(initial=-1) < 0:
        return [(0, m, TUBE)]
    pieces = []
    fold_at = np.flatnonzero(folds)
    a = 0
    while a < end:
        ahead = latest[a + 1:end + 1] >= a
        stop = a + 1 + int(np.argmax(ahead)) if ahead.any() else end + 1   # first sample that clashes
        b = min(stop - 1, end)
        k = np.searchsorted(fold_at, a)
        if k < len(fold_at) and fold_at[k] < b:   # a fold before b: the tube ends where the folding segment starts
            b = int(fold_at[k])
        if b == a and k < len(fold_at) and fold_at[k] == a:
            # the folding segment on its own, a straight cylinder; joints where its ends meet the next pieces
            pieces.append((a, a, JOINT))
            pieces.append((a, a + 1, SEGMENT))
            pieces.append((a + 1, a + 1, JOINT))
            a += 1
            continue
        b = max(b, a + 1)   # two consecutive samples never clash (they are within half a turn)
        pieces.append((a, b, TUBE))
        a = b
    return _needed_joints(pieces, P, T, closed)


def _needed_joints(pieces: list, P: np.ndarray, T: np.ndarray, closed: bool) -> list:
    """The pieces without the joints that fill no wedge: a second joint at the same sample (two folding
    segments in a row), and one whose rings all lie in one plane."""
    out = []
    for piece in pieces:
        if piece[2] == JOINT:
            if out and out[-1][2] == JOINT and out[-1][0] == piece[0]:
                continue
            tangents = [t for t, _ in joint_frames(P, T, None, closed, piece[0])]
            if np.abs(np.array(tangents) @ tangents[0]).min() >= 1.0 - 1e-9:
                continue
        out.append(piece)
    return out


def sweep(curves, closed, options: SweepOptions) -> Sweep:
    """Sample, frame and cut the yarns ``curves`` (control points of uniform Catmull-Rom curves, mm).

    Parameters
    ----------
    curves : list of (k, 3) float
    closed : (n,) bool
    options : SweepOptions

    Returns
    -------
    Sweep

    Raises
    ------
    InvalidInputError
        A yarn with too few distinct points to sweep.
    """
    from knitfab.kernels.frames import rotation_minimising_frames

    closed = np.asarray(closed, dtype=bool)
    radius = 0.5 * options.diameter
    samples = 1
    lines, tangents, params = [], [], []
    longest = MAX_SEGMENT_DIAMETERS * options.diameter
    for k, (c, cl) in enumerate(zip(curves, closed)):
        c = np.asarray(c, dtype=np.float64).reshape(-1, 3)
        counts = interval_samples(c, bool(cl), options.chord_error, longest)
        P, u = sample_curve(c, bool(cl), counts)
        if len(P) < 2 or (cl and len(P) < 3):
            raise InvalidInputError(f"yarn {k + 1} has {len(P)} distinct point{'s' if len(P) != 1 else ''}: an "
                                    f"{'closed' if cl else 'open'} yarn needs at least {3 if cl else 2}")
        params.append(u)
        samples = max(samples, int(counts.max(initial=1)))
        lines.append(P)
        tangents.append(_tangents(P, bool(cl)))
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in lines])]).astype(np.int64)
    points = np.concatenate(lines) if lines else np.zeros((0, 3))
    T = np.concatenate(tangents) if tangents else np.zeros((0, 3))
    N = rotation_minimising_frames(points, T, offsets, closed, device=options.device)
    piece_yarn, piece_range, piece_kind = [], [], []
    for k, (P, Tk) in enumerate(zip(lines, tangents)):
        for a, b, kind in _cuts(P, Tk, bool(closed[k]), radius):
            piece_yarn.append(k)
            piece_range.append((a, b))
            piece_kind.append(kind)
    return Sweep(points, np.concatenate(params) if params else np.zeros(0), T, N, offsets, closed,
                 np.asarray(piece_yarn, dtype=np.int32),
                 np.asarray(piece_range, dtype=np.int64).reshape(-1, 2), np.asarray(piece_kind, dtype=np.int8),
                 sides_for(options.diameter, options.chord_error), float(options.diameter),
                 float(options.chord_error), samples)
