"""Checks of a yarn model: clearance between yarn parts, and knit topology.

:func:`min_separation` measures the smallest distance between two yarn parts
that are not neighbours along the same yarn, on the curves themselves (the
uniform Catmull-Rom curve through the control points, refined into short
segments, with exact segment-segment distances for every pair a k-d tree
finds within reach). :func:`check_topology` verifies that the yarns knit:
every loop a stitch receives from below is caught by the stitch's own yarn,
and every yarn visits the faces the stitch mesh lists.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from knitfab.knitmesh import Stitch
from knitfab.yarn.curves import catmull_rom


@dataclass(frozen=True)
class Separation:
    """Result of :func:`min_separation`.

    Attributes
    ----------
    distance : float
        Smallest centreline distance between non-neighbouring yarn parts, mm
        (``inf`` when no pair is within reach).
    ratio : float
        ``distance`` / yarn diameter.
    where : tuple or None
        ((curve, point), (curve, point)) of the closest pair: the two points, mm.
    pairs_checked : int
    fraction_below : float
        Share of the yarn length (of its segments) that comes closer than
        ``threshold`` diameters to a non-neighbouring part.
    """

    distance: float
    ratio: float
    where: tuple | None
    pairs_checked: int
    fraction_below: float = 0.0


def _curve_segments(curves, closed, samples: int):
    """(points, :class:`knitfab.kernels.contact.Segments`) of the uniform Catmull-Rom curves through
    ``curves``, sampled ``samples`` times per control interval."""
    from knitfab.kernels.contact import Segments

    return Segments.of([catmull_rom(np.asarray(c, dtype=np.float64), bool(cl), samples=samples)
                        for c, cl in zip(curves, closed)], closed)


def segment_distances(p0, p1, q0, q1):
    """Closest distances and points between segments p0-p1 and q0-q1 (rows), vectorised."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    denom = a * e - b * b
    tiny = 1e-300
    s = np.where(denom > 1e-12 * np.maximum(a * e, tiny), np.clip((b * f - c * e) / np.maximum(denom, tiny), 0, 1), 0.0)
    t = (b * s + f) / np.maximum(e, tiny)
    # clamp t and recompute s
    s = np.where(t < 0, np.clip(-c / np.maximum(a, tiny), 0, 1), np.where(t > 1, np.clip((b - c) / np.maximum(a, tiny), 0, 1), s))
    t = np.clip(t, 0, 1)
    cp = p0 + s[:, None] * d1
    cq = q0 + t[:, None] * d2
    return np.linalg.norm(cp - cq, axis=1), cp, cq


def min_separation(curves, closed, diameter: float, *, exclude: float = 2.0, samples: int = 2,
                   reach: float | None = None, threshold: float = 0.9, device: str = "cpu") -> Separation:
    """Smallest distance between yarn parts that are not neighbours along one yarn.

    Parameters
    ----------
    curves : list of (k, 3)
        Control points (uniform Catmull-Rom).
    closed : sequence of bool
    diameter : float
        Yarn diameter, mm.
    exclude : float
        Two parts of the same yarn closer than ``exclude`` diameters along
        it are neighbours and not compared.
    samples : int
        Segments per control-point interval.
    reach : float, optional
        Pairs farther apart than this are not examined (default: one
        diameter); the result is exact whenever it is below ``reach``.
    threshold : float
        For ``fraction_below``, in diameters.
    device : str
        warp device of the pair search (:mod:`knitfab.kernels.contact`).

    Returns
    -------
    Separation
    """
    from knitfab.kernels.contact import ContactSolver

    reach = diameter if reach is None else reach
    if not curves:
        return Separation(float("inf"), float("inf"), None, 0)
    X, S = _curve_segments(curves, closed, samples)
    # exact segment distances for every non-neighbouring pair within reach (or within the threshold,
    # for the share of yarn under it)
    radius = max(reach, threshold * diameter)
    i, j, dist = ContactSolver(S, device).close_pairs(X, radius, exclude * diameter)
    if len(i) == 0:
        return Separation(float("inf"), float("inf"), None, 0)
    seg_len = np.linalg.norm(X[S.seg_b] - X[S.seg_a], axis=1)
    close = dist < threshold * diameter
    flagged = np.zeros(len(seg_len), dtype=bool)
    flagged[i[close]] = True
    flagged[j[close]] = True
    fraction = float(seg_len[flagged].sum() / max(seg_len.sum(), 1e-300))
    k = int(np.argmin(dist))
    if dist[k] > reach:
        return Separation(float("inf"), float("inf"), None, int(len(i)), fraction)
    a0, a1, b0, b1 = (X[S.seg_a[i[k]]], X[S.seg_b[i[k]]], X[S.seg_a[j[k]]], X[S.seg_b[j[k]]])
    d, cp, cq = segment_distances(a0[None], a1[None], b0[None], b1[None])
    where = ((int(S.seg_curve[i[k]]), cp[0].tolist()), (int(S.seg_curve[j[k]]), cq[0].tolist()))
    return Separation(float(d[0]), float(d[0] / diameter), where, int(len(i)), fraction)


@dataclass(frozen=True)
class Crossings:
    """Where two yarn parts cross, and on which side of each other they pass.

    Attributes
    ----------
    i, j : (k,) int
        The two segments of each crossing (segments of the curves sampled
        ``samples`` times per control interval, numbered over all curves).
    sign : (k,) int8
        +1 or -1: the side, sign((p_i - p_j) . n) for the closest points p
        of the two segments and n = t_i x t_j of their directions t.
    normal : (k, 3) float
        n, unit: the direction across the crossing, kept for comparing the
        same parts later (:func:`crossing_changes`).
    distance : (k,) float
        Between the two segments, mm.
    samples : int
    diameter, reach, exclude, angle, over : float
        The yarn diameter (mm), the search's reach and exclusion along a
        yarn (diameters) and the geometry thresholds they were found with
        (:func:`crossings`); :func:`crossing_changes` looks for the same
        parts' crossings afterwards with the same thresholds.
    """

    i: np.ndarray
    j: np.ndarray
    sign: np.ndarray
    normal: np.ndarray
    distance: np.ndarray
    samples: int = 2
    diameter: float = 1.0
    reach: float = 1.5
    exclude: float = 2.0
    angle: float = 0.5
    over: float = 0.5

    def __len__(self) -> int:
        return len(self.i)


def _crossing_geometry(X, S, i, j, normal=None, angle: float = 0.5, over: float = 0.5):
    """(sign, crossing-like mask, normal) of segment pairs: crossing-like where the closest points lie
    inside both segments, the gap between them is mostly along ``normal`` (one passes over the other,
    not beside it) and (without a given ``normal``) the segments are more than 30 degrees from
    parallel; the sign of the gap along ``normal``, by default the unit t_i x t_j."""
    p0, p1, q0, q1 = X[S.seg_a[i]], X[S.seg_b[i]], X[S.seg_a[j]], X[S.seg_b[j]]
    _, cp, cq = segment_distances(p0, p1, q0, q1)
    tp, tq = p1 - p0, q1 - q0
    lp, lq = np.linalg.norm(tp, axis=1), np.linalg.norm(tq, axis=1)
    s = np.einsum("ij,ij->i", cp - p0, tp) / np.maximum(lp * lp, 1e-300)
    t = np.einsum("ij,ij->i", cq - q0, tq) / np.maximum(lq * lq, 1e-300)
    like = (s > 0.0) & (s < 1.0) & (t > 0.0) & (t < 1.0)
    if normal is None:
        across = np.cross(tp, tq)
        size = np.linalg.norm(across, axis=1)
        like &= size / np.maximum(lp * lq, 1e-300) > angle
        normal = across / np.maximum(size, 1e-300)[:, None]
    gap = cp - cq
    along = np.einsum("ij,ij->i", gap, normal)
    # still one over the other: the gap between them mostly across (not beside each other)
    like &= np.abs(along) > over * np.linalg.norm(gap, axis=1)
    return np.sign(along).astype(np.int8), like, normal


def crossings(curves, closed, diameter: float, *, reach: float = 1.5, exclude: float = 2.0, samples: int = 2,
              angle: float = 0.5, over: float = 0.5, device: str = "cpu") -> Crossings:
    """The crossings of a yarn model: pairs of non-neighbouring parts within ``reach`` diameters whose
    closest points lie inside both segments, at an angle whose sine is over ``angle`` (0.5: 30
    degrees), the line between them making a cosine over ``over`` with the normal of the two."""
    from knitfab.kernels.contact import ContactSolver

    if not len(curves):
        z = np.zeros(0, np.int64)
        return Crossings(z, z, np.zeros(0, np.int8), np.zeros((0, 3)), np.zeros(0), samples, diameter, reach, exclude, angle, over)
    X, S = _curve_segments(curves, closed, samples)
    i, j, dist = ContactSolver(S, device).close_pairs(X, reach * diameter, exclude * diameter)
    i, j = i.astype(np.int64), j.astype(np.int64)
    sign, like, normal = _crossing_geometry(X, S, i, j, angle=angle, over=over)
    keep = like & (sign != 0)
    return Crossings(i[keep], j[keep], sign[keep], normal[keep], dist[keep].astype(np.float64), samples,
                     diameter, reach, exclude, angle, over)


def crossing_changes(curves, closed, before: Crossings, *, touching: float | None = None,
                     window: int = 6, device: str = "cpu") -> dict:
    """Compare the crossings of a model before (``before``, from :func:`crossings`) with the same
    parts in ``curves`` (the same curves and point counts, moved).

    The two parts of a crossing may slide along each other: a crossing before is matched with the
    crossing of the moved model (within ``before.reach`` + 0.5 diameters, with the same angle and
    over thresholds as ``before``) between the segments nearest to its own (at most ``window``
    samples along either part away), and their sides compared: the sign of the gap between the two
    parts along the cross product of their directions, the crossing sign of a knot diagram. That
    sign turns over in two ways, told apart by the gap along the normal of the crossing *before*
    (the line between the parts then, within 37 degrees of it by the thresholds):

    - the parts passed through each other, or one went round the side of the other: the gap
      now points the other way along that normal (``changed``);
    - one part turned through parallel to the other while staying on its side (the gap still
      points the same way): the knot diagram changes by a crossing, the knit does not, as no
      yarn moved through another (``rolled``).

    Returns
    -------
    dict
        ``crossings`` (how many before), ``kept`` (still crossing, on the same side), ``changed``
        (still crossing, with one part now on the other side of the other), ``rolled`` (still
        crossing with the other sign, the parts on the sides they had), ``parted`` (no longer one
        over the other: they slid apart, or turned parallel), ``changed_touching`` (of the changed,
        those whose parts were closer than ``touching`` mm before, where the side was not decided
        yet), ``first_changed`` ((curve, control point) of the first part of the first changed
        crossing that did not touch, or None).
    """
    out = {"crossings": len(before), "kept": 0, "changed": 0, "rolled": 0, "parted": 0, "changed_touching": 0,
           "first_changed": None}
    if not len(before):
        return out
    after = crossings(curves, closed, before.diameter, reach=before.reach + 0.5, exclude=before.exclude,
                      samples=before.samples, angle=before.angle, over=before.over, device=device)
    X, S = _curve_segments(curves, closed, before.samples)
    n_seg = np.int64(len(S.seg_a))
    # both orders of each crossing after, keyed by (i, j)
    key = np.concatenate([after.i * n_seg + after.j, after.j * n_seg + after.i])
    sign_after = np.concatenate([after.sign, after.sign])
    order = np.argsort(key)
    key, sign_after = key[order], sign_after[order]
    found = np.zeros(len(before), dtype=np.int8)
    best = np.full(len(before), np.iinfo(np.int64).max)
    found_i, found_j = before.i.copy(), before.j.copy()
    offsets = np.arange(-window, window + 1)
    for oi in offsets:
        i = S.along(before.i, np.array([oi]))[:, 0]
        for oj in offsets:
            j = S.along(before.j, np.array([oj]))[:, 0]
            k = i * n_seg + j
            at = np.minimum(np.searchsorted(key, k), max(len(key) - 1, 0))
            hit = (key[at] == k) if len(key) else np.zeros(len(k), bool)
            # (the sign does not depend on the order of the two parts)
            cost = abs(int(oi)) + abs(int(oj))
            take = hit & (cost < best)
            found[take] = sign_after[at[take]]
            best[take] = cost
            found_i[take], found_j[take] = i[take], j[take]
    like = found != 0
    turned = like & (found != before.sign)
    # which side of the other each part is on now, along the crossing's normal before
    t = np.flatnonzero(turned)
    _, cp, cq = segment_distances(X[S.seg_a[found_i[t]]], X[S.seg_b[found_i[t]]],
                                  X[S.seg_a[found_j[t]]], X[S.seg_b[found_j[t]]])
    side = np.einsum("ij,ij->i", cp - cq, before.normal[t])
    rolled = np.zeros(len(before), dtype=bool)
    rolled[t] = np.sign(side) == before.sign[t]
    changed = turned & ~rolled
    touched = changed & (before.distance < (0.0 if touching is None else touching))
    out.update(kept=int(np.sum(like & ~turned)), changed=int(changed.sum()), rolled=int(rolled.sum()),
               parted=int(np.sum(~like)), changed_touching=int(touched.sum()))
    real = changed & ~touched
    if real.any():
        seg = int(before.i[np.flatnonzero(real)[0]])
        curve = int(S.seg_curve[seg])
        out["first_changed"] = (curve, int((S.seg_a[seg] - S.starts[curve]) // before.samples))
    return out


@dataclass(frozen=True)
class Topology:
    """Result of :func:`check_topology`.

    Attributes
    ----------
    ok : bool
    loops : int
        Loops received by a stitch through a bottom edge (row-end quads, which
        pass their loop on, excluded).
    caught : int
        Of those, the ones the receiving stitch's own yarn passes through.
    not_caught : list of int
        Faces (stitches) with a loop that nothing passes through.
    faces_without_yarn : int
        Faces the yarns do not visit.
    ends_inside : int
        Ends of open yarns that are not on the boundary.
    one_leg : list of int
        Knits and increases whose loop is caught by one of their legs only
        (the other passes beside it): they hold, but are not well formed.
    """

    ok: bool
    loops: int
    caught: int
    not_caught: list
    faces_without_yarn: int
    ends_inside: int
    one_leg: list = field(default_factory=list)

    def summary(self) -> str:
        if self.ok:
            return f"yarn topology: all {self.loops} loops are caught by the stitch above them"
        parts = []
        if self.caught < self.loops:
            parts.append(f"{self.loops - self.caught} of {self.loops} loops are not caught (first at stitch "
                         f"{self.not_caught[0]})")
        if self.faces_without_yarn:
            parts.append(f"{self.faces_without_yarn} stitches have no yarn")
        if self.ends_inside:
            parts.append(f"{self.ends_inside} yarn ends lie inside the surface")
        return "yarn topology: " + "; ".join(parts)


def _refined(curves, closed, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(points, starts): every curve's uniform Catmull-Rom curve at ``samples`` points per control-point
    interval (a closed curve repeats its first point at the end), concatenated."""
    parts = []
    for c, cl in zip(curves, closed):
        p = catmull_rom(np.asarray(c, dtype=np.float64), bool(cl), samples=samples)
        parts.append(np.concatenate([p, p[:1]]) if cl else p)
    starts = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
    return (np.concatenate(parts) if parts else np.zeros((0, 3))), starts


def _pieces(points: np.ndarray, starts: np.ndarray, spans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points, offsets) of the pieces of the refined curves between fractional sample indices: spans
    rows (curve, first, last); each piece is its inner samples with its two ends interpolated."""
    curve = spans[:, 0].astype(np.int64)
    fa, fb = spans[:, 1], spans[:, 2]
    size = starts[curve + 1] - starts[curve]
    fa = np.clip(fa, 0, size - 1)
    fb = np.clip(fb, 0, size - 1)
    first = np.floor(fa).astype(np.int64) + 1            # inner samples: fa < j < fb
    last = np.ceil(fb).astype(np.int64) - 1
    inner = np.maximum(last - first + 1, 0)
    count = inner + 2
    off = np.concatenate([[0], np.cumsum(count)]).astype(np.int64)
    out = np.empty((int(off[-1]), 3))

    def at(f):
        i = np.minimum(np.floor(f).astype(np.int64), size - 2)
        i = np.maximum(i, 0)
        w = (f - i)[:, None]
        base = starts[curve]
        return (1 - w) * points[base + i] + w * points[base + np.minimum(i + 1, size - 1)]

    out[off[:-1]] = at(fa)
    out[off[1:] - 1] = at(fb)
    k = np.repeat(np.arange(len(spans)), inner)
    j = np.arange(int(inner.sum())) - np.repeat(np.cumsum(inner) - inner, inner)
    out[np.repeat(off[:-1] + 1, inner) + j] = points[starts[curve][k] + first[k] + j]
    return out, off


def check_topology(model) -> Topology:
    """Check that a generated yarn model knits.

    Every loop a stitch receives through a bottom edge (the head of the
    stitch below, from where it crosses that edge going up to where it
    crosses it coming back, closed by the straight segment between the two)
    must be passed through by a leg of the receiving stitch's own yarn, so
    that the old loop is caught and cannot unravel. The own yarn is split
    into its two legs at the middle of its length (the crown of its head, in
    the face above); a leg passes through the loop when it crosses the
    loop's disk an odd number of times: a leg that dips into the disk and out
    again on the same side does not. A knit or an increase should pass both
    legs through its loop (a decrease passes one through each of its two);
    those that pass only one are caught, and counted apart (``one_leg``).
    Every face must be visited by its yarn, and open yarns must end on the
    boundary.

    Parameters
    ----------
    model : YarnModel
        With ``provenance`` (as :func:`knitfab.yarn.generate_yarns` returns it).

    Returns
    -------
    Topology
    """
    prov = model.provenance
    if prov is None:
        raise ValueError("the topology check needs the yarn model's provenance (a generated model)")
    from knitfab.kernels.contact import pierce_counts

    samples = 2
    loops = prov.loops[prov.stitch[prov.loops[:, 3].astype(np.int64)] != Stitch.ROW_END] if len(prov.loops) \
        else prov.loops
    face = loops[:, 3].astype(np.int64)
    own = prov.own[face]
    has = ~np.isnan(own[:, 0])
    missing = face[~has].tolist()
    loops, face, own = loops[has], face[has], own[has]
    # arc length -> fractional sample index of the refined curve: s / spacing * samples
    per = samples / prov.spacing
    head_spans = np.stack([loops[:, 0], loops[:, 1] * per[loops[:, 0].astype(np.int64)],
                           loops[:, 2] * per[loops[:, 0].astype(np.int64)]], axis=1)
    # the two legs: the own yarn's first and second half, split at the crown of its head
    scale = per[own[:, 0].astype(np.int64)]
    middle = 0.5 * (own[:, 1] + own[:, 2])
    points, starts = _refined(model.curves, model.closed, samples)
    rims, rim_off = _pieces(points, starts, head_spans)
    legs = [np.stack([own[:, 0], a * scale, b * scale], axis=1)
            for a, b in ((own[:, 1], middle), (middle, own[:, 2]))]
    odd = [pierce_counts(rims, rim_off, *_pieces(points, starts, leg)) % 2 == 1 for leg in legs]
    through = odd[0] | odd[1]
    one_leg = face[through & (odd[0] != odd[1]) & (prov.stitch[face] != Stitch.DECREASE)].tolist()
    caught = int(np.sum(through))
    n_loops = len(missing) + len(face)          # those without a yarn of their own, and the others
    missing += face[~through].tolist()
    no_yarn = int(np.isnan(prov.own[:, 0]).sum())
    ends_inside = int(model.stats.get("ends_inside", 0))
    ok = caught == n_loops and no_yarn == 0 and ends_inside == 0
    return Topology(ok, n_loops, caught, missing, no_yarn, ends_inside, one_leg)
