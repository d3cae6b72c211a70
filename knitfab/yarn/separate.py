"""Pushing apart yarn parts that the layout put too close together.

The stitch layouts keep crossing yarn parts on opposite sides of the
surface, but on a curved, uneven stitch mesh parts of neighbouring stitches
still come close, or even touch: the loops of a decrease whose bottom edges
are short, the legs of an increase in a narrow pentagon, a knit in a folded
face. :func:`separate_yarns` moves the control points, a little at a time,
until every pair of yarn parts that are not neighbours along one yarn is
``target`` diameters apart (warp kernels, :mod:`knitfab.kernels.contact`):

- every step projects each close pair of segments apart along the line
  between their closest points (each side half the shortfall, shared by the
  segment's two ends by where the closest point lies), averaged over the
  pairs that move a point (Jacobi), the closer pairs counting more;
- in the first steps the displacement from the start is then smoothed along
  the yarn, so a push spreads over a stretch of yarn instead of kinking it;
  the last ``final`` steps project without smoothing;
- no point moves more than ``max_step`` diameters in one step, nor more than
  ``share`` times the distance of the closest pair it belongs to (the
  smoothing's share of the step included), so that every pair keeps part of
  its distance all along each step and no two yarns pass through each other
  (conservative advancement, as in the yarn-level relaxation,
  :mod:`knitfab.yarn.simulate`). Pairs that touch in the layout (closer
  than ``undecided`` diameters) are the exception: their side is not
  decided, and held to their tiny distance they would never come apart;
- only the yarn within ``spread`` points of a close pair moves; the rest
  keeps its exact coordinates;
- the pairs come from a hash-grid search within ``target + margin``, done
  again only once some point may have moved ``margin / 2`` since the last
  one, and only for the segments that have moved (a Verlet list);
- a ``guard`` (the stage passes the knit topology check) is asked every
  ``guard_every`` steps which points must go back: all the yarn returns to
  where it was at the last check, and the yarn of a stitch whose loop
  slipped stays there.

Pairs are the segments between consecutive control points (the uniform
Catmull-Rom curve through them lies within a small fraction of a diameter of
that polyline at half-diameter spacing); the result is measured on the
curves themselves by :func:`knitfab.yarn.check.min_separation`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np



@dataclass(frozen=True)
class SeparationOptions:
    """Options of :func:`separate_yarns`.

    Attributes
    ----------
    target : float
        Distance to reach between non-neighbouring parts, in diameters.
    exclude : float
        Parts closer than this along one yarn, in diameters, are neighbours.
    iterations : int
        Most projection steps.
    max_step : float
        Most a point moves in one step, in diameters.
    share : float
        Most a point moves in one step, as a share of the distance of the
        closest pair it belongs to (on the curve samples, which move at
        most 1.25 times their control points' most: 0.3 / 1.25 keeps every
        pair at 40 % of its distance or more through a step).
    undecided : float
        Pairs closer than this (diameters) in the layout touch: which side
        each part is on is not decided yet, and they do not limit the step.
    around : int
        ... nor do the pairs of the segments up to this many curve samples
        along either part from a touching pair (the rest of that stretch of
        contact).
    emphasis : float
        A pair counts in a point's mean push by the inverse of its distance
        as a share of the target, at most 1 / ``emphasis``: the closest pair
        sets the direction, and a part jammed between others moves away from
        the nearest (0: every pair counts alike).
    smoothing : float
        Weight of the displacement smoothing along the yarn (0: none).
    final : int
        Last steps, with ``final_smoothing`` instead of ``smoothing``.
    final_smoothing : float
        Smoothing weight of the last steps.
    margin : float
        Pairs are searched within ``target + margin`` diameters, again once
        the points may have moved ``margin`` closer.
    spread : int
        Points either side of a close pair that move with it (the rest of
        the yarn stays where the layout put it).
    """

    target: float = 1.0
    exclude: float = 2.0
    iterations: int = 150
    max_step: float = 0.08
    share: float = 0.3 / 1.25
    undecided: float = 0.1
    around: int = 4
    emphasis: float = 0.05
    smoothing: float = 0.25
    final: int = 120
    final_smoothing: float = 0.0
    margin: float = 0.3
    spread: int = 8


def separate_yarns(curves, closed, diameter: float, options: SeparationOptions | None = None,
                   fixed: np.ndarray | None = None, device: str = "cpu", guard=None, guard_every: int = 5):
    """Move yarn control points until non-neighbouring parts are ``target`` diameters apart.

    Parameters
    ----------
    curves : list of (k, 3)
        Control points.
    closed : sequence of bool
    diameter : float
        Yarn diameter, mm.
    options : SeparationOptions, optional
    fixed : (n_points,) bool, optional
        Points that must not move (the ends of open yarns on the boundary).
    device : str
        warp device.
    guard : callable, optional
        ``guard(points) -> mask``: given the flat (p, 3) points, the points
        to put back (a boolean mask, or None when all is well), e.g. the
        yarn of stitches whose loop is no longer caught. Called every
        ``guard_every`` steps and at the end; where it names points, every
        point goes back to where it was at its last call, and the named ones
        stay there.

    Returns
    -------
    curves : list of (k, 3) float64
        The moved control points (same counts: point i is the same point).
    stats : dict
        ``steps``, ``searches`` (pair searches), ``closest_before`` /
        ``closest_after`` (closest non-neighbouring pair on the curves, in
        diameters, at most ``target``), ``moved_points``, ``held_back``
        (points the guard put back), ``moved_max`` (largest displacement, in
        diameters), ``passed_through`` (pairs whose side was decided seen
        passing through each other within a step:
        :meth:`knitfab.kernels.contact.ContactSolver.passed_through`),
        ``seconds``.
    """
    from knitfab.kernels import warp as solver_wp
    from knitfab.kernels.contact import ContactSolver, Refinement, Segments, max_moved

    o = options or SeparationOptions()
    t0 = time.perf_counter()
    if not curves:
        return [], {"steps": 0, "seconds": 0.0}
    # contacts are measured on the curves (two samples per control interval), moved at the control points
    X0, P = Segments.of(curves, closed)
    R = Refinement.of(curves, closed)
    _, S = Segments.of(np.split(R.apply(X0), np.cumsum(R.sizes)[:-1]), closed)
    solver = ContactSolver(S, device, refinement=R, points=P)

    def segments_of(points):
        """Curve segments with a sample that depends on one of the control points in the mask."""
        m = points[R.idx].any(axis=1)
        return m[S.seg_a] | m[S.seg_b]
    target = o.target * diameter
    max_step = o.max_step * diameter
    exclude = o.exclude * diameter
    margin = o.margin * diameter
    pinned = np.zeros(len(X0), dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    # only the yarn near close pairs moves: a stretch of ``spread`` points either side of them
    movable = np.zeros(len(X0), dtype=bool)
    spread = max(1, int(round(o.spread)))
    wp = solver_wp()
    X0f = X0.astype(np.float32)
    X = solver.points(X0)
    X0w = solver.points(X0)
    scratch = wp.empty_like(X)
    touched = wp.zeros(len(X0), dtype=wp.int32, device=solver.device)
    free = wp.zeros(len(X0), dtype=wp.int32, device=solver.device)
    found = solver.close_pairs(solver.samples(X), target + margin, exclude)
    before = float(found[2].min()) if len(found[2]) else None
    worst = np.inf
    steps = searches = 0
    n_seg = np.int64(len(S.seg_a))

    def keys(i, j):
        i, j = i.astype(np.int64), j.astype(np.int64)
        return np.minimum(i, j) * n_seg + np.maximum(i, j)

    # the pairs that touch in the layout, whose side is not decided, with the pairs of the segments
    # up to ``around`` along either part from them (one stretch of contact: a pair just over the
    # threshold between exempt ones was squeezed into contact by them and held there, as on the
    # torus, 0.96 -> 0.010 diameters); for the whole pass (held to the limit once apart, such a pair
    # was pushed back into contact by its neighbours, as on the kitten, 0.96 -> 0.007 diameters)
    close = found[2] < o.undecided * diameter
    around = np.arange(-o.around, o.around + 1)
    ti, tj = S.along(found[0][close], around), S.along(found[1][close], around)
    # every (i + a, j + b): each row of ti against each row of tj
    touching = np.unique(keys(np.repeat(ti, len(around), axis=1).ravel(), np.tile(tj, (1, len(around))).ravel()))
    free_side = 2.0 * max_step / max(o.share, 1e-9)      # a distance at which no step is limited

    def on_device(found):
        """The pairs the steps work on: those that can move (a sample owned by a movable point) or are
        too close; a pair of parts that stay where they are and are far enough apart stays so. With
        each, the least distance it counts as in the step limits (touching pairs: none)."""
        i, j, d = found
        seg = segments_of(movable)
        keep = seg[i] | seg[j] | (d < target)
        i, j = i[keep], j[keep]
        floor = np.where(np.isin(keys(i, j), touching), free_side, 0.0).astype(np.float32)
        return (wp.array(i, dtype=wp.int32, device=solver.device),
                wp.array(j, dtype=wp.int32, device=solver.device),
                wp.array(floor, dtype=float, device=solver.device))

    pair_i, pair_j, pair_floor = on_device(found)
    # the host looks every ``check`` steps: it widens the moving region around newly touched points,
    # and searches again once a point may have moved margin / 2 since the last search (a pair farther
    # than target + margin then is still farther than the target); only the segments that can move
    # are searched (the others keep their distances to each other)
    check = max(1, int(0.25 * o.margin / max(o.max_step, 1e-9)))
    good = X0f.copy()
    held = 0

    def free_points():
        return wp.array((movable & ~pinned).astype(np.int32), dtype=wp.int32, device=solver.device)

    def put_back(now):
        """Ask the guard; where it names points, go back to the state of its last call and hold
        them there. Every state since was reached by limited steps, and going back to one passes no
        yarn through another (putting back only the named points could: their neighbours have moved
        on since)."""
        nonlocal good, held, free
        bad = guard(now.astype(np.float64))
        # newly named, or named again after moving since
        bad = None if bad is None else bad & ~pinned | bad & np.any(now != good, axis=1)
        if bad is not None and np.any(bad):
            now = good.copy()
            pinned[bad] = True
            held += int(np.sum(bad))
        wp.copy(X, solver.points(now))
        free = free_points()
        good = now.copy()

    at_search = solver.points(X0)
    stale = False              # the moving region grew since the pairs were last put on the device
    widened = False            # ... and holds segments the last search did not look at
    passed = 0                 # pairs seen passing through each other in a step (a watch)
    before_step = wp.empty_like(solver.samples(X))      # the samples at each step's start, for the watch
    for step in range(o.iterations):
        if len(found[0]) == 0:
            break
        if guard is not None and step > 0 and step % guard_every == 0:
            put_back(X.numpy().copy())
        if step % check == 0:
            # newly touched points widen the moving region
            hit = touched.numpy().astype(bool)
            grow = hit & ~movable
            if grow.any():
                for _ in range(spread):
                    grow = grow | grow[P.prev] | grow[P.next]
                movable |= grow
                free = free_points()
                stale = True
                # a search since the first one listed only the pairs of segments that could move
                # then: those of the segments that now can are searched again before they move
                widened = searches > 0
        if step > 0 and step % check == 0 and \
                (widened or max_moved(X, at_search, solver.device) > 0.5 * margin - check * max_step):
            moved = np.any(X.numpy() != X0f, axis=1)
            found = solver.close_pairs(solver.samples(X), target + margin, exclude,
                                       segments_of(moved | movable))
            wp.copy(at_search, X)
            searches += 1
            stale = True
            widened = False
        if stale:
            pair_i, pair_j, pair_floor = on_device(found)
            stale = False
        smooth = o.smoothing if step < o.iterations - o.final else o.final_smoothing
        wp.copy(before_step, solver.samples(X))
        worst = solver.step(X, X0w, pair_i, pair_j, target, max_step, free, touched, smooth, scratch, o.share,
                            pair_floor, o.emphasis)
        passed += solver.passed_through(before_step, solver.samples(X), pair_i, pair_j, pair_floor,
                                        0.3 * diameter)
        steps += 1
        if worst >= target:
            break
    if guard is not None and steps:
        put_back(X.numpy().copy())
    Xn = X.numpy().astype(np.float64)
    moved = np.any(Xn != X0f, axis=1)
    if steps:
        # the closest pair of the result, over all pairs (parts held back may not have moved)
        _, _, dist = solver.close_pairs(solver.samples(X), target + margin, exclude)
        worst = float(dist.min()) if len(dist) else np.inf
    # the points that did not move keep their exact input coordinates
    Xn[~moved] = X0[~moved]
    X = Xn
    stats = {"steps": steps, "searches": searches + 1,
             "closest_before": None if before is None else round(min(before, target) / diameter, 4),
             "closest_after": None if not np.isfinite(worst) else round(min(worst, target) / diameter, 4),
             "moved_points": int(moved.sum()), "held_back": held,
             "moved_max": round(float(np.linalg.norm(X - X0, axis=1).max()) / diameter, 4),
             "passed_through": passed,
             "seconds": round(time.perf_counter() - t0, 3)}
    return P.split(X), stats
