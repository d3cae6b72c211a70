"""Gap checks between yarn parts, two independent ways.

* :func:`centreline_gaps`: on the yarns' curves (sampled as the
  relaxation samples them, :func:`check_polyline`), the exact distance
  between every pair of segments that are not neighbours along one yarn,
  minus the yarn diameter (``wp.HashGrid`` pair search,
  :mod:`knitfab.kernels.contact`).
* :func:`mesh_gaps`: on the triangles of the yarn solids, the exact
  triangle-triangle distance for every pair of triangles from different yarn
  parts (``wp.Mesh`` BVH, :mod:`knitfab.kernels.meshgap`), and manifold3d's
  ``min_gap`` between every two yarn solids whose bounding boxes come within
  reach.

Both decide "neighbours along one yarn" the same way, and the way the
relaxation does: closer along the yarn than ``EXCLUDE_CONTACT`` (2) contact
distances (diameter + gap), with :data:`ALONG_TOLERANCE` slack
(:func:`thresholds`). Every place closer than the
printer's minimum gap is a :class:`Violation`; violating pairs about a
diameter from each other (in chains) are one place (listed at the closest of
them), so a long contact is one violation, not hundreds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from printprep.solids import combine_meshes
from printprep.sweep import Sweep

#: violating pairs within this many diameters of each other (in chains) are the same place
PLACE_DIAMETERS = 1.0
#: at most this many places are listed (the count of places is always complete)
MAX_LISTED = 200


#: two parts of one yarn are neighbours (not compared) when closer along it than the relaxation's
#: ``EXCLUDE_CONTACT`` contact distances and this share more: the checks measure along the yarn on a
#: finer polyline than the relaxation, so a pair at its boundary may come out a little farther apart
ALONG_TOLERANCE = 0.05


@dataclass(frozen=True)
class Thresholds:
    """What the gap checks of a printer require, mm.

    Attributes
    ----------
    required : float
        The printer's gap.
    centreline : float
        Gaps on the centrelines under this are violations: ``required`` less the relaxation's
        tolerance (``CONTACT_TOLERANCE`` of the contact distance).
    mesh : float
        Gaps on the meshes under this are violations: ``centreline`` less the chord error.
    exclude : float
        Parts of one yarn closer than this along it are neighbours.
    """

    required: float
    centreline: float
    mesh: float
    exclude: float


def thresholds(diameter: float, gap: float, chord_error: float) -> Thresholds:
    """The :class:`Thresholds` of a yarn ``diameter`` and ``gap`` swept at ``chord_error`` (mm)."""
    from knitfab.yarn.simulate import CONTACT_TOLERANCE, EXCLUDE_CONTACT

    contact = diameter + gap
    centreline = gap - CONTACT_TOLERANCE * contact
    return Thresholds(gap, centreline, centreline - chord_error,
                      (1.0 + ALONG_TOLERANCE) * EXCLUDE_CONTACT * contact)


@dataclass(frozen=True)
class Violation:
    """A place where two yarn parts come closer than the required gap.

    Attributes
    ----------
    position : (3,) float
        Midpoint between the two closest points, mm.
    yarns : (int, int)
        The two yarns (0-based; the same one twice for two parts of one yarn).
    gap : float
        Measured clear distance, mm (0 where the solids touch or overlap).
    """

    position: tuple
    yarns: tuple
    gap: float

    def as_dict(self) -> dict:
        return {"position_mm": [round(float(x), 4) for x in self.position],
                "yarns": [int(self.yarns[0]) + 1, int(self.yarns[1]) + 1], "gap_mm": round(float(self.gap), 4)}


@dataclass(frozen=True)
class GapCheck:
    """Result of one gap measure.

    Attributes
    ----------
    method : str
        ``"centreline"`` or ``"mesh"``.
    min_gap : float
        Smallest clear distance found between non-neighbouring yarn parts,
        mm; ``inf`` when none comes within ``search``.
    where : tuple or None
        Its position (mm).
    yarns : tuple or None
        Its two yarns (0-based).
    required : float
        The gap the printer needs, mm.
    search : float
        Gaps up to this are measured exactly.
    violations : list of Violation
        Places closer than ``required`` (the closest first, at most
        :data:`MAX_LISTED`).
    n_places : int
        All such places.
    gaps : (k,) float
        For the histogram: each segment's (or triangle's) nearest gap, where
        within ``search``.
    per_yarn : (n,) float
        Each yarn's smallest gap to any other yarn part.
    extra : dict
        Method-specific figures.
    """

    method: str
    min_gap: float
    where: tuple | None
    yarns: tuple | None
    required: float
    search: float
    violations: list
    n_places: int
    gaps: np.ndarray
    per_yarn: np.ndarray
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.n_places == 0


def places(points: np.ndarray, gaps: np.ndarray, yarn_a: np.ndarray, yarn_b: np.ndarray,
           radius: float) -> tuple[list, int]:
    """Merge violating pairs into places: pairs in the same or touching cells of a grid of ``radius``
    cubes (in chains) are one place, listed at its closest pair. Returns (the first :data:`MAX_LISTED`
    places, closest first; the number of places). Memory and time grow with the pairs, not with how
    densely they crowd (a badly overlapping print has millions)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(gaps)
    if n == 0:
        return [], 0
    cell = np.floor((points - points.min(axis=0)) / radius).astype(np.int64)
    cells, of_pair = np.unique(cell, axis=0, return_inverse=True)
    of_pair = of_pair.reshape(-1)
    dims = cells.max(axis=0) + 3
    key = ((cells[:, 0] + 1) * dims[1] + cells[:, 1] + 1) * dims[2] + cells[:, 2] + 1
    order = np.argsort(key)
    rows, cols = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                if (dx, dy, dz) <= (0, 0, 0):
                    continue
                other = ((cells[:, 0] + 1 + dx) * dims[1] + cells[:, 1] + 1 + dy) * dims[2] + cells[:, 2] + 1 + dz
                at = np.searchsorted(key[order], other)
                hit = (at < len(key)) & (key[order][np.minimum(at, len(key) - 1)] == other)
                rows.append(np.flatnonzero(hit))
                cols.append(order[at[hit]])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(len(cells), len(cells)))
    count, label_of_cell = connected_components(graph, directed=False)
    label = label_of_cell[of_pair]
    first_order = np.lexsort((gaps, label))              # by place, closest first within each
    first = first_order[np.r_[True, label[first_order][1:] != label[first_order][:-1]]]
    first = first[np.argsort(gaps[first], kind="stable")][:MAX_LISTED]
    listed = [Violation(tuple(points[i].tolist()), (int(yarn_a[i]), int(yarn_b[i])), float(gaps[i])) for i in first]
    return listed, int(count)


#: control intervals are measured in this many segments, as the relaxation and ``knitfab check`` measure them
#: (more where an interval is longer than half a diameter: see :func:`check_polyline`)
CHECK_SAMPLES = 2


def check_polyline(points, closed: bool, diameter: float) -> tuple[np.ndarray, np.ndarray]:
    """(samples, params) of a yarn's curve as the gap checks measure it: :data:`CHECK_SAMPLES` segments
    per control interval, more where they would be longer than a diameter (a yarn file with sparse
    control points); for the relaxation's yarns, whose control points are about half a diameter apart,
    exactly its own check's sampling."""
    from printprep.sweep import MAX_SEGMENT_DIAMETERS, sample_curve

    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n_int = len(P) if closed else len(P) - 1
    h = np.linalg.norm((np.roll(P, -1, axis=0) - P)[:max(n_int, 0)], axis=1)
    counts = np.maximum(CHECK_SAMPLES, np.ceil(h / (MAX_SEGMENT_DIAMETERS * diameter))).astype(np.int64)
    return sample_curve(P, closed, counts)


def centreline_gaps(curves, closed, diameter: float, required: float, exclude: float, *,
                    search: float | None = None, device: str = "cpu") -> GapCheck:
    """Gaps between the tubes measured on the centrelines: segment distance minus the diameter.

    The centrelines are the yarns' Catmull-Rom curves in :data:`CHECK_SAMPLES` segments per control
    interval (:func:`check_polyline`), and "along the yarn" is measured on them: the same as the
    relaxation's own check.

    Parameters
    ----------
    curves : list of (k, 3) float
        Control points of the yarns.
    closed : (n,) bool
    diameter : float
        Yarn diameter, mm.
    required : float
        Gaps under this are violations, mm.
    exclude : float
        Parts of one yarn closer than this along it are neighbours, mm.
    search : float, optional
        Gaps up to this are measured (default: twice ``required``).
    device : str

    Returns
    -------
    GapCheck
    """
    from knitfab.kernels.contact import ContactSolver, Segments
    from knitfab.yarn.check import segment_distances

    D = diameter
    search = 2.0 * required if search is None else search
    lines = [check_polyline(c, bool(cl), D)[0] for c, cl in zip(curves, closed)]
    X, S = Segments.of(lines, closed)
    i, j, dist = ContactSolver(S, device).close_pairs(X, D + search, exclude)
    gap = dist.astype(np.float64) - D
    nearest = np.full(len(S.seg_a), np.inf)
    np.minimum.at(nearest, i, gap)
    np.minimum.at(nearest, j, gap)
    per_yarn = np.full(len(lines), np.inf)
    np.minimum.at(per_yarn, S.seg_curve, nearest)
    bad = gap < required
    _, cp, cq = segment_distances(X[S.seg_a[i[bad]]], X[S.seg_b[i[bad]]], X[S.seg_a[j[bad]]], X[S.seg_b[j[bad]]])
    listed, n_places = places(0.5 * (cp + cq), gap[bad], S.seg_curve[i[bad]], S.seg_curve[j[bad]], PLACE_DIAMETERS * D)
    if len(gap):
        k = int(np.argmin(gap))
        _, p, q = segment_distances(X[S.seg_a[i[k]]][None], X[S.seg_b[i[k]]][None], X[S.seg_a[j[k]]][None],
                                    X[S.seg_b[j[k]]][None])
        where, yarns, low = tuple((0.5 * (p[0] + q[0])).tolist()), (int(S.seg_curve[i[k]]), int(S.seg_curve[j[k]])), \
            float(gap[k])
    else:
        where, yarns, low = None, None, float("inf")
    return GapCheck("centreline", low, where, yarns, float(required), float(search), listed, n_places,
                    nearest[np.isfinite(nearest)], per_yarn, {"segments": int(len(S.seg_a)),
                                                              "pairs": int(len(i))})


def sample_arc_lengths(curves, closed, sweep: Sweep) -> tuple[np.ndarray, np.ndarray]:
    """(s, loop_length): arc length along its yarn at every sweep sample (p,), measured as
    :func:`centreline_gaps` measures it, and each closed yarn's length (n,), 0 for open ones."""
    s = np.zeros(len(sweep.points))
    loop = np.zeros(sweep.n_yarns)
    for k, (c, cl) in enumerate(zip(curves, closed)):
        a, b = int(sweep.curve_offsets[k]), int(sweep.curve_offsets[k + 1])
        line, u = check_polyline(c, bool(cl), sweep.diameter)
        if cl:
            line, u = np.vstack([line, line[:1]]), np.r_[u, float(len(np.asarray(c).reshape(-1, 3)))]
        step = np.linalg.norm(np.diff(line, axis=0), axis=1)
        cum = np.r_[0.0, np.cumsum(step)]
        s[a:b] = np.interp(sweep.params[a:b], u, cum)
        if cl:
            loop[k] = cum[-1]
    return s, loop


def mesh_gaps(solids: list, sweep: Sweep, curves, required: float, exclude: float, *,
              search: float | None = None, manifolds: list | None = None, device: str = "cpu") -> GapCheck:
    """Gaps between the yarn solids measured on their triangles.

    Parameters
    ----------
    solids : list of YarnSolid
        With each triangle's centreline sample (``samples``).
    sweep : Sweep
    curves : list of (k, 3) float
        The yarns' control points (to measure along them as :func:`centreline_gaps` does).
    required : float
        Gaps under this are violations, mm.
    exclude : float
        Parts of one yarn closer than this along it are neighbours, mm.
    search : float, optional
        Gaps up to this are measured (default: 1.5 x ``required``).
    manifolds : list, optional
        The solids as manifold3d objects: then ``min_gap`` is also measured between every two yarns
        whose bounding boxes come within ``search`` (``extra["manifold_min_gap"]``, and
        ``extra["manifold_differs_mm"]``, the largest difference between the two measures per pair).
    device : str

    Returns
    -------
    GapCheck
    """
    search = 1.5 * required if search is None else search
    s, loop = sample_arc_lengths(curves, sweep.closed, sweep)
    V, F, owner = combine_meshes((x.vertices, x.triangles) for x in solids)
    tri_yarn = np.array([x.yarn for x in solids], dtype=np.int64)[owner] if solids else owner
    tri_sample = np.concatenate([x.samples for x in solids]) if solids else np.zeros(0, int)
    tri_s = _triangle_arcs(V, F, tri_sample, tri_yarn, sweep, s, loop)
    check, yarn_pairs = triangle_check(V, F, tri_yarn, tri_s, loop, required=required, exclude=exclude,
                                       search=search, place_radius=PLACE_DIAMETERS * sweep.diameter, device=device)
    if manifolds is not None:
        check.extra.update(manifold_min_gaps([x.bounds for x in solids], manifolds, search, yarn_pairs))
    return check


def triangle_check(V: np.ndarray, F: np.ndarray, tri_yarn: np.ndarray, tri_s: np.ndarray, loop: np.ndarray, *,
                   required: float, exclude: float, search: float, place_radius: float,
                   device: str = "cpu") -> tuple[GapCheck, np.ndarray]:
    """The triangle search of :mod:`knitfab.kernels.meshgap` as a :class:`GapCheck` (method ``"mesh"``),
    and its smallest distance between each two yarns ((n, n), upper triangle, ``inf`` beyond ``search``).

    Parameters
    ----------
    V, F : the triangles of all yarns (one mesh); tri_yarn (t,) their yarns
    tri_s : (t,) float
        Where each triangle lies along its yarn, mm (zeros with ``exclude`` infinite: no centrelines,
        every two triangles of one yarn are neighbours).
    loop : (n,) float
        Each closed yarn's length (0 for open ones).
    required, exclude, search : float
        Violations under ``required``; neighbours along a yarn within ``exclude``; gaps measured up to
        ``search`` (mm).
    place_radius : float
        Violating triangles this close (in chains) are one place.
    """
    from knitfab.kernels.meshgap import mesh_gaps as triangle_gaps

    nearest, ta, tb, td, yarn_pairs = triangle_gaps(V, F, tri_yarn, tri_s, loop, exclude=exclude, search=search,
                                                    report=required, device=device)
    nearest = nearest.astype(np.float64)
    per_yarn = np.full(len(loop), np.inf)
    np.minimum.at(per_yarn, tri_yarn, nearest)

    def centroid(t):
        return (V[F[t, 0]] + V[F[t, 1]] + V[F[t, 2]]) / 3.0

    mid = 0.5 * (centroid(ta) + centroid(tb)) if len(ta) else np.zeros((0, 3))
    listed, n_places = places(mid, td.astype(np.float64), tri_yarn[ta], tri_yarn[tb], place_radius)
    finite = np.isfinite(nearest)
    if finite.any():
        t = int(np.argmin(np.where(finite, nearest, np.inf)))
        low = float(nearest[t])
        where = tuple(centroid(np.array([t]))[0].tolist())
        yarns = (int(tri_yarn[t]), int(tri_yarn[t]))
        if len(ta) and float(td.min()) <= low:
            k = int(np.argmin(td))
            where, yarns = tuple(mid[k].tolist()), (int(tri_yarn[ta[k]]), int(tri_yarn[tb[k]]))
    else:
        low, where, yarns = float("inf"), None, None
    check = GapCheck("mesh", low, where, yarns, float(required), float(search), listed, n_places,
                     nearest[finite], per_yarn, {"triangles": int(len(F))})
    return check, yarn_pairs


def _triangle_arcs(V: np.ndarray, F: np.ndarray, tri_sample: np.ndarray, tri_yarn: np.ndarray, sweep: Sweep,
                   s: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """Arc length along its yarn at each triangle: its centroid projected onto the centreline segment
    from the sample it was swept from to the next."""
    if len(F) == 0:
        return np.zeros(0)
    start = sweep.curve_offsets[tri_yarn]
    end = sweep.curve_offsets[tri_yarn + 1]
    last = tri_sample + 1 >= end
    wraps = last & sweep.closed[tri_yarn]
    nxt = np.where(last, np.where(wraps, start, tri_sample), tri_sample + 1)
    a, b = sweep.points[tri_sample], sweep.points[nxt]
    d = b - a
    length2 = np.einsum("ij,ij->i", d, d)
    c = (V[F[:, 0]] + V[F[:, 1]] + V[F[:, 2]]) / 3.0
    t = np.clip(np.einsum("ij,ij->i", c - a, d) / np.maximum(length2, 1e-300), 0.0, 1.0)
    s_next = np.where(wraps, loop[tri_yarn], s[nxt])
    return s[tri_sample] + t * (s_next - s[tri_sample])


def manifold_min_gaps(bounds: list, manifolds: list, search: float, yarn_pairs: np.ndarray | None = None) -> dict:
    """manifold3d ``min_gap`` between every two yarn solids whose bounding boxes ((2, 3) each) come within
    ``search`` (found without the triangle search, so that the two stay independent), and, with the
    triangle search's ``yarn_pairs``, the largest difference between the two measures over those pairs
    (a gap beyond ``search`` counts as ``search``)."""
    if len(manifolds) < 2:
        return {"manifold_pairs": 0, "manifold_min_gap": float("inf"), "manifold_yarns": None,
                "manifold_differs_mm": 0.0}
    B = np.array(bounds)
    lo, hi = B[:, 0] - 0.5 * search, B[:, 1] + 0.5 * search
    near = np.all((lo[:, None, :] <= hi[None, :, :]) & (lo[None, :, :] <= hi[:, None, :]), axis=2)
    ia, ib = np.triu_indices(len(manifolds), 1)
    keep = near[ia, ib]
    ia, ib = ia[keep], ib[keep]
    best, pair, worst = float("inf"), None, 0.0
    for a, b in zip(ia.tolist(), ib.tolist()):
        g = float(manifolds[a].min_gap(manifolds[b], search))
        if yarn_pairs is not None:
            worst = max(worst, abs(min(g, search) - min(float(yarn_pairs[a, b]), search)))
        if g < search and g < best:
            best, pair = g, (a, b)
    return {"manifold_pairs": int(len(ia)), "manifold_min_gap": best, "manifold_yarns": pair,
            "manifold_differs_mm": round(worst, 6)}
