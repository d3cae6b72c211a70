"""Yarn-level relaxation (paper, Section 8, second half): the generated yarns settle into a
contact-free knit that keeps its topology.

:func:`relax_yarns` minimises the energy of the yarn model of
:mod:`knitfab.kernels.yarn` (stretching, bending, contact at the contact
distance ``D = diameter + gap``, anchoring to the start) over the control
points, with warp kernels (CPU by default):

- contacts are pairs of segments of the control polygon (within a small
  fraction of a diameter of the Catmull-Rom curves through it, at
  half-diameter spacing) at a contact distance 5% over ``D``;
- pairs come from a hash-grid search within that plus a skin (a Verlet
  list), searched again once some point may have moved half the skin; an
  iteration measures only the listed pairs that may have come within their
  contact distance (or the distance that limits a step) since the search:
  each pair's distance then, less how far its two segments have moved;
- every iteration is a Jacobi-preconditioned gradient step with momentum
  (heavy ball), each point's step limited to ``max_step`` and to a share of
  the distance of the closest pair it belongs to, so that no two polygons
  can pass through each other within a step (conservative advancement;
  :mod:`knitfab.kernels.yarn` gives the bound);
- a ``guard`` (the knit topology check) is asked every 25 steps; a stitch
  that lost its loop sends the state back to the last one that passed and
  is held there;
- it stops at equilibrium (the largest step and the largest preconditioned
  force both under ``tolerance`` diameters), when the energy has settled,
  after ``yarn_iterations`` steps, or when ``time_budget`` runs out (then
  with the lowest-energy state seen);
- a final projection pushes the pairs of the curves themselves (two
  samples per control interval, as :func:`knitfab.yarn.check.min_separation`
  measures them) still closer than ``D`` apart, under the same kind of step
  limit. Its steps too measure only the listed pairs that may have come
  within their reach, and its searches after the first search again only
  the yarns with a point that moved: the pairs between two still yarns are
  as they were listed.

Positions keep their order: point i of a curve is the same material point
before and after (the BCC files of the stage rely on it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class RelaxYarnOptions:
    """Options of the yarn-level relaxation (the ``relax`` stage).

    Attributes
    ----------
    yarn_iterations : int
        Most relaxation steps.
    time_budget : float
        Seconds the relaxation may take before it stops with the best state
        so far (0: no limit); the final projection comes on top.
    tolerance : float
        Equilibrium: the largest step and the largest preconditioned force
        under this many yarn diameters.
    shrink : float
        Rest length of the yarn as a share shorter than laid out (0.03
        tightens the loops by 3%).
    bending : float
        Bending stiffness / (stretching stiffness x diameter^2).
    contact : float
        Contact stiffness / (stretching stiffness x diameter).
    anchor_radius : float
        A point moves freely within this many contact distances of where it
        started; beyond, a spring pulls it back (keeps the shape).
    diameter : float
        Yarn diameter in mm (from the printer profile).
    gap : float
        Clear gap between yarn surfaces in mm (from the printer profile):
        the contact distance is diameter + gap.
    device : str
        warp device of the yarn kernels.
    obstacle : Obstacle, optional
        A closed surface the yarn must keep its clearance from (the glove's
        hand, or the mesh of ``--obstacle``, which the run loads); no flag
        of its own.
    """

    yarn_iterations: int = 2000
    time_budget: float = 0.0
    tolerance: float = 1e-3
    shrink: float = 0.0
    bending: float = 0.02
    contact: float = 0.05
    anchor_radius: float = 0.4
    diameter: float = 0.0
    gap: float = 0.0
    device: str = "cpu"
    obstacle: "Obstacle | None" = field(default=None, metadata={"flag": False})


class Obstacle:
    """A closed triangle surface the relaxed yarn's centrelines keep ``clearance`` mm outside of.

    The glove workflow passes the hand, with the ease plus the yarn's radius:
    the knit then relaxes onto the hand as a worn glove does, instead of
    pulling inwards through it. A penalty ``k_o / 2 (clearance - s)^2`` on
    each point at signed distance ``s`` (warp's closest point with its sign
    by the angle-weighted normal) in the dynamics, to the clearance plus the
    contact margin; in the final projection a point that a step would take
    under the clearance goes on out to it, within the same step limit as
    every move (so nothing passes through), and slides along the obstacle
    while its pairs part by the moves of their other side. The stats give
    how far under the clearance the most deeply pressed point is after the
    dynamics and at the end.
    """

    def __init__(self, vertices, triangles, clearance: float, name: str = "obstacle"):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1, 3)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int32).reshape(-1, 3)
        self.clearance = float(clearance)
        self.name = name

    def describe(self) -> dict:
        """What run.json records of it."""
        return {"name": self.name, "clearance_mm": self.clearance, "triangles": int(len(self.triangles))}

    def __deepcopy__(self, memo):
        return self     # immutable in use: dataclasses.asdict copies the options


#: fixed parameters of the solver (see relax_yarns)
#: times the projection halves its step where a step brought a pair closer, with no step taken at
#: the halved size in between, before it stops
PROJECTION_HALVINGS = 6
#: guard checks that may fail in a row before the state goes back to the last one that passed (a
#: loop that the pushes carry out of its stitch's bottom edge region for a while and back is not
#: lost; holding it there at once left the jam it was in). Measured runs of failing checks: 1 on
#: block and joint, 5 on the 16K bunny (its first five checks), then a loop out for good on block
#: (45 checks, to the end), which the grace must not carry far from the last state that passed
GUARD_GRACE = 6
#: while the closest pair gains nothing, the projection goes on for 50 steps at a time as long as the
#: shortfall summed over every pair under the target falls by at least this share in them (None: it
#: stops then; the glove of hand_smpl_lowres stopped at 0.986 of the contact distance, and goes on to 1.001)
PROJECTION_SHORTFALL_GAIN = 0.02
#: steps taken at a halved size before the projection doubles it again (up to the dynamics' step)
PROJECTION_REGROW = 10
#: the projection's searches after its first search again only the yarns with a point that moved
#: (False: every yarn; the same pairs, for the tests to compare)
PROJECTION_SEARCH_MOVED = True

_SOLVER = dict(
    margin=0.05,        # the dynamics' contact distance is D (1 + margin)
    skin=0.4,           # Verlet skin, contact distances
    max_step=0.02,      # most a point moves in one step, contact distances
    polygon_share=0.3,  # and at most this share of its closest pair's distance
    share=0.3 / 1.25,   # the same on the curve samples (a sample moves at most 1.25 x its points' most)
    rate=0.5,           # step = rate x preconditioned force (+ momentum)
    momentum=0.9,
    anchor=0.2,         # anchoring stiffness / (stretching stiffness / diameter)
    obstacle=5.0,       # obstacle stiffness / (stretching stiffness / diameter)
    final_target=1.003,  # the projection's target, contact distances
    final_steps=1000,
    final_reach=0.5,    # the projection moves no point farther than this, contact distances
    settle=3e-3,        # the energy has settled: it fell by less than this share over settle_window steps
    settle_window=100,
    still_share=1e-3,   # and at most this share of the points moves more than the tolerance
)


def relax_yarns(curves, closed, diameter: float, gap: float, options: RelaxYarnOptions | None = None,
                progress=None, fixed: np.ndarray | None = None, guard=None, guard_every: int = 25):
    """Relax yarn curves into a contact-free equilibrium.

    Parameters
    ----------
    curves : list of (k, 3)
        Control points, mm.
    closed : sequence of bool
    diameter, gap : float
        Yarn diameter and printer gap, mm; the contact distance is their sum.
    options : RelaxYarnOptions, optional
    progress : callable, optional
        ``progress(fraction, message)``: iteration, energy and closest pair.
    fixed : (n_points,) bool, optional
        Points that must not move.
    guard : callable, optional
        ``guard(points) -> mask or None``: given the flat (p, 3) points, the
        points whose part of the knit broke (the stage passes the knit
        topology check: the yarn of a stitch that lost its loop). Asked every
        ``guard_every`` steps and at the end; when it names points at
        more than ``GUARD_GRACE`` checks in a row (or at the end), the whole
        state goes back to the last one it passed, and the points it named
        stay there from then on.

    Returns
    -------
    curves : list of (k, 3) float64
        Same counts; point i is the same material point.
    stats : dict
        ``iterations``, ``converged``, ``stopped`` (why), ``searches``,
        ``energy`` (first / last), ``closest_before`` / ``closest_after``
        (closest pair on the curves / contact distance, after the dynamics and
        after the projection), ``projection_steps``, ``moved_max`` (largest
        displacement, contact distances), ``length_change_percent``,
        ``seconds``.
    """
    from knitfab.kernels import warp
    from knitfab.kernels import yarn as K
    from knitfab.kernels.contact import (ContactSolver, Refinement, Segments, _gather, _pair_distances, _push,
                                         _push_within, _segments_moved, max_moved)

    o = options or RelaxYarnOptions()
    c = _SOLVER
    t0 = time.perf_counter()
    if not curves:
        return [], {"iterations": 0, "seconds": 0.0}
    wp = warp()
    dev = o.device
    D = float(diameter + gap)
    Dd = D * (1.0 + c["margin"])
    X0, P = Segments.of(curves, closed)
    R = Refinement.of(curves, closed)
    _, S = Segments.of(np.split(R.apply(X0), np.cumsum(R.sizes)[:-1]), closed)
    samples = ContactSolver(S, dev, refinement=R, points=P)
    polygon = ContactSolver(P, dev)
    n, n_r = len(X0), len(R.idx)
    exclude = EXCLUDE_CONTACT * D
    # folds: parts of one yarn closer along it than `exclude` but over FOLD_FROM diameters apart keep
    # what a bend of the tube's radius and a little more would leave between them (_fold_distances)
    fold_from = FOLD_FROM * diameter
    skin = c["skin"] * D
    max_step = c["max_step"] * D
    # a pair limits a point's step only when share x its distance is under max_step
    near_reach = max_step / c["polygon_share"]

    rest = np.linalg.norm(X0[P.seg_b] - X0[P.seg_a], axis=1) * (1.0 - o.shrink)
    k_s = 1.0
    k_b = o.bending * k_s * diameter**2
    k_c = o.contact * k_s * diameter
    k_a = c["anchor"] * k_s / diameter
    ob = o.obstacle
    k_o = c["obstacle"] * k_s / diameter
    # per point: bending weight k_b / L^3 with L the mean rest length of its two segments
    seg_len = np.zeros(n)
    np.add.at(seg_len, P.seg_a, 0.5 * rest)
    np.add.at(seg_len, P.seg_b, 0.5 * rest)
    ends = (P.prev == np.arange(n)) | (P.next == np.arange(n))
    bend_w = np.where(ends, 0.0, k_b / np.maximum(seg_len, 1e-12) ** 3)

    def arr(a, dtype):
        return wp.array(a, dtype=dtype, device=dev)

    X = arr(X0.astype(np.float32), wp.vec3)
    X_start = arr(X0.astype(np.float32), wp.vec3)
    X_build = wp.clone(X)
    V = wp.zeros(n, dtype=wp.vec3, device=dev)
    F = wp.zeros(n, dtype=wp.vec3, device=dev)
    H = wp.zeros(n, dtype=float, device=dev)
    near = wp.zeros(n, dtype=float, device=dev)
    F_r = wp.zeros(n_r, dtype=wp.vec3, device=dev)
    H_r = wp.zeros(n_r, dtype=float, device=dev)
    near_r = wp.zeros(n_r, dtype=float, device=dev)
    energy = wp.zeros(1, dtype=float, device=dev)
    closest = wp.zeros(1, dtype=float, device=dev)
    closest_f = wp.zeros(1, dtype=float, device=dev)
    moved = wp.zeros(1, dtype=float, device=dev)
    residual = wp.zeros(1, dtype=float, device=dev)
    moving = wp.zeros(1, dtype=wp.int32, device=dev)
    seg_a, seg_b = arr(P.seg_a, wp.int32), arr(P.seg_b, wp.int32)
    rest_w = arr(rest.astype(np.float32), float)
    prev_w, next_w = arr(P.prev.astype(np.int32), wp.int32), arr(P.next.astype(np.int32), wp.int32)
    bend_ww = arr(bend_w.astype(np.float32), float)
    pinned = np.zeros(n, dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool).copy()
    user_fixed = pinned.copy()
    ob_mesh = None
    ob_under = wp.zeros(1, dtype=float, device=dev)
    if ob is not None and len(ob.triangles):
        ob_mesh = wp.Mesh(points=arr(ob.vertices, wp.vec3), indices=arr(ob.triangles.ravel(), wp.int32))
    ob_reach = 1.0e6

    def obstacle_under() -> float:
        """The most a point is under the obstacle's clearance now, mm (0 without one)."""
        if ob_mesh is None:
            return 0.0
        ob_under.zero_()
        wp.launch(K._obstacle_under, dim=n, device=dev, inputs=[X, ob_mesh.id, ob.clearance, ob_reach, ob_under])
        return float(ob_under.numpy()[0])
    free = arr((~pinned).astype(np.int32), wp.int32)
    big = 1.0e30

    def listed(solver, Xs, scale: float, fold_gap: float, active=None):
        """The pairs and the folds within ``scale`` times their distance (D, or the fold's) + skin: two
        (i, j, goal) of warp arrays, the goals times ``scale``; with ``active`` (a mask of segments),
        only those with an active segment."""
        i, j, dist, along = solver.pairs_and_folds(Xs, scale * D + skin, exclude, fold_from, active)
        fold = along >= 0
        goal = np.full(len(i), D)
        goal[fold] = _fold_distances(along[fold], 0.5 * (diameter + fold_gap * gap), exclude, D)
        keep = dist < scale * goal + skin
        return tuple((arr(i[m], wp.int32), arr(j[m], wp.int32), arr((scale * goal[m]).astype(np.float32), float))
                     for m in (keep & ~fold, keep & fold))

    def search():
        """Pairs and folds of the control polygon, within Dd + skin at most (the dynamics)."""
        return listed(polygon, X, 1.0 + c["margin"], FOLD_GAP)

    point_curve = np.repeat(np.arange(len(curves)), [len(k) for k in curves])
    searched = []   # per search of the samples, the share of their segments searched

    def search_samples(previous=None, since=None):
        """Pairs and folds of the curve samples, within D + skin at most (the projection). With
        ``previous`` (pairs listed when the points stood at ``since``, warp), only the yarns with a
        point that moved since are searched again: the pairs between two other yarns are as they were
        listed (the same points, the same lengths along their yarns)."""
        Xs = samples.samples(X)
        if previous is None or not PROJECTION_SEARCH_MOVED:
            searched.append(1.0)
            return listed(samples, Xs, 1.0, FOLD_GAP_PROJECTION)
        moved = np.any(X.numpy() != since.numpy(), axis=1)
        active = np.isin(S.seg_curve, np.unique(point_curve[moved]))
        searched.append(float(active.mean()) if len(active) else 0.0)
        found = listed(samples, Xs, 1.0, FOLD_GAP_PROJECTION, active.astype(np.int32))
        merged = []
        for old, new in zip(previous, found):
            a, b = old[0].numpy(), old[1].numpy()
            stay = ~(active[a] | active[b])
            merged.append(tuple(arr(np.concatenate([o.numpy()[stay], n.numpy()]), dtype)
                                for o, n, dtype in zip(old, new, (wp.int32, wp.int32, float))))
        return tuple(merged)

    def measure(pairs, scale: float = 0.0, within=None) -> tuple[float, float]:
        """(closest listed pair, closest listed fold as a share of its distance times D) on the curves
        (the listed pairs hold every pair within the skin); with ``scale``, the pushes to ``scale``
        times their distances are summed into F_r, H_r on the way. With ``within`` (of
        :func:`bounds`, for this ``scale``), only the pairs that may have come within their reach since
        the bounds were taken are measured: the others are as far as that, so they neither push, nor
        limit a step, nor are the closest under the target."""
        near_r.fill_(big)
        Xs = samples.samples(X)
        if within is not None:
            wp.launch(_segments_moved, dim=len(S.seg_a), device=dev,
                      inputs=[Xs, within["at"], samples.seg_a, samples.seg_b, within["moved"]])
        out = []
        for g, ((a, b, goal), dist) in enumerate(zip(pairs, (closest, closest_f))):
            dist.fill_(big)
            if len(a) and within is None:
                wp.launch(_push, dim=len(a), device=dev,
                          inputs=[Xs, samples.seg_a, samples.seg_b, a, b, goal, scale, D, F_r, H_r, near_r, dist,
                                  goal, 0, 0.0])
            elif len(a):
                then, reach = within["then"][g], within["reach"][g]
                wp.launch(_push_within, dim=len(a), device=dev,
                          inputs=[Xs, samples.seg_a, samples.seg_b, a, b, goal, scale, D, F_r, H_r, near_r, dist,
                                  then, reach, within["moved"]])
            out.append(float(dist.numpy()[0]))
        return out[0], out[1]

    def bounds_on(Xs, sa, sb, pairs, reach_of) -> tuple[dict, float]:
        """For ``within`` in :func:`measure` and the dynamics: each pair's distance on the points ``Xs``
        (segments ``sa``, ``sb``) now, and its reach, ``reach_of(goal)`` and a rounding margin: a pair
        counts in a step only while it may be within that. And the closest pair or fold now, as a share
        of its own distance times D."""
        then, reach = [], []
        nearest = big
        for a, b, goal in pairs:
            r = wp.empty(len(a), dtype=float, device=dev)
            if len(a):
                closest.fill_(big)
                wp.launch(_pair_distances, dim=len(a), device=dev, inputs=[Xs, sa, sb, a, b, goal, D, r, closest])
                nearest = min(nearest, float(closest.numpy()[0]))
            then.append(r)
            reach.append(arr((reach_of(goal.numpy()) + 1e-3 * D).astype(np.float32), float))
        return {"at": wp.clone(Xs), "then": then, "reach": reach,
                "moved": wp.zeros(len(sa), dtype=float, device=dev)}, nearest

    def bounds(pairs, scale: float, step: float, share: float) -> tuple[dict, float]:
        """:func:`bounds_on` the curve samples for a projection step to ``scale`` times each pair's
        distance with steps of at most ``step`` and ``share`` times the closest pair: the reach is that
        target, or the distance at which ``share`` of it is ``step``, whichever is farther."""
        return bounds_on(samples.samples(X), samples.seg_a, samples.seg_b, pairs,
                         lambda goal: np.maximum(scale * goal, step / share))

    def search_dynamics():
        """:func:`search` and its bounds on the control polygon: a pair counts in an iteration only
        while it may be within its contact distance or ``near_reach``, whichever is farther (beyond
        both, :func:`knitfab.kernels.yarn._contact` adds nothing)."""
        found = search()
        return found, bounds_on(X, seg_a, seg_b, found, lambda goal: np.maximum(goal, near_reach))[0]

    first, first_fold = measure(search_samples())
    searches = 1
    # the guard: every guard_every steps the state is checked; when it names points (a stitch that
    # lost its loop) GUARD_GRACE + 1 checks in a row, or at the end, the whole state goes back to the
    # last state that passed, where those points then stay (a state reached by conservative steps:
    # going back to it cannot pass one yarn through another, as moving only some points back could).
    # A loop caught again within the grace was only carried out of the region the check looks at
    good = wp.clone(X)
    held = 0
    reverts = 0
    failed = 0                        # checks failed in a row since the last that passed
    named = np.zeros(n, dtype=bool)   # the points they named

    def checked(final: bool = False) -> bool:
        """Ask the guard about the state now; False when it went back (the pairs are then stale)."""
        nonlocal held, reverts, free, failed
        if guard is None:
            return True
        bad = guard(X.numpy().astype(np.float64))
        if bad is None or not np.any(bad & ~pinned):
            wp.copy(good, X)
            failed = 0
            named[:] = False
            return True
        failed += 1
        named[:] |= bad
        if not final and failed <= GUARD_GRACE:
            return True
        bad = named.copy()
        failed = 0
        named[:] = False
        wp.copy(X, good)
        V.zero_()
        held += int(np.sum(bad & ~pinned))
        pinned[bad] = True
        free = arr((~pinned).astype(np.int32), wp.int32)
        reverts += 1
        return False

    last_revert = [-1]

    def calm_guard() -> bool:
        return last_revert[0] < len(energies) - c["settle_window"] and failed == 0

    energies = []
    best_energy, best_X = np.inf, None   # the lowest-energy state seen (for the time budget)
    stopped = "iterations"
    converged = False
    iterations = 0
    calm = 0
    step_max = force_max = 0.0
    closest_ever = big
    pairs, since_listed = search_dynamics()
    searches += 1
    for it in range(o.yarn_iterations):
        if o.time_budget > 0 and time.perf_counter() - t0 > o.time_budget:
            stopped = "time budget"
            break
        if it and it % guard_every == 0 and not checked():
            last_revert[0] = len(energies)
            pairs, since_listed = search_dynamics()
            wp.copy(X_build, X)
            searches += 1
            calm = 0
        F.zero_()
        H.zero_()
        energy.zero_()
        near.fill_(big)
        closest.fill_(big)
        closest_f.fill_(big)
        moved.zero_()
        residual.zero_()
        moving.zero_()
        wp.launch(K._stretch, dim=len(P.seg_a), device=dev, inputs=[X, seg_a, seg_b, rest_w, k_s, F, H, energy])
        wp.launch(K._bend, dim=n, device=dev, inputs=[X, prev_w, next_w, bend_ww, F, H, energy])
        # contacts (closest: their distance), then folds (closest_f: as a share of theirs, times Dd)
        # (only the pairs that may have come within their reach since they were listed)
        wp.launch(_segments_moved, dim=len(P.seg_a), device=dev, inputs=[X, since_listed["at"], seg_a, seg_b,
                                                                     since_listed["moved"]])
        for g, ((a, b, goal), dist) in enumerate(zip(pairs, (closest, closest_f))):
            if len(a):
                wp.launch(K._contact_within, dim=len(a), device=dev,
                          inputs=[X, seg_a, seg_b, a, b, goal, Dd, k_c, near_reach, F, H, energy, near, dist,
                                  since_listed["then"][g], since_listed["reach"][g], since_listed["moved"]])
        wp.launch(K._anchor, dim=n, device=dev, inputs=[X, X_start, o.anchor_radius * D, k_a, F, H, energy])
        if ob_mesh is not None:
            wp.launch(K._obstacle, dim=n, device=dev,
                      inputs=[X, ob_mesh.id, ob.clearance + c["margin"] * D, ob_reach, k_o, F, H, energy])
        wp.launch(K._step, dim=n, device=dev,
                  inputs=[X, V, F, H, near, free, c["rate"], c["momentum"], max_step, c["polygon_share"],
                          o.tolerance * diameter, moved, residual, moving])
        iterations = it + 1
        e = float(energy.numpy()[0])
        energies.append(e)
        closest_ever = min(closest_ever, float(closest.numpy()[0]))
        if it % 10 == 0 and e < best_energy:
            best_energy = e
            if best_X is None:
                best_X = wp.clone(X)
            else:
                wp.copy(best_X, X)
        step_max = float(moved.numpy()[0])
        force_max = float(residual.numpy()[0])
        if progress is not None and it % 50 == 0:
            progress(min(0.9, 0.9 * it / max(o.yarn_iterations, 1)),
                     f"iteration {it}: energy {e:.4g}, closest pair {min(float(closest.numpy()[0]), Dd) / D:.3f} x "
                     f"the contact distance")
        if step_max < o.tolerance * diameter and force_max < o.tolerance * diameter:
            calm += 1
            if calm >= 5:
                converged = True
                stopped = "equilibrium"
                break
        else:
            calm = 0
        # or: the energy has settled and all but a few points are still (those few creep, or push
        # against held stitches that must stay where they are)
        window = c["settle_window"]
        still = int(moving.numpy()[0]) <= c["still_share"] * n
        if it >= window and still and energies[-window - 1] - e < c["settle"] * abs(energies[-window - 1]) \
                and calm_guard():
            converged = True
            stopped = "energy settled"
            break
        # a pair outside the list was farther than Dd + skin at the search; it stays beyond Dd while
        # no point has moved skin / 2
        if max_moved(X, X_build, dev) > 0.5 * skin - max_step:
            pairs, since_listed = search_dynamics()
            wp.copy(X_build, X)
            searches += 1
    if stopped == "time budget" and best_X is not None:
        wp.copy(X, best_X)
        V.zero_()
    checked(final=True)

    # the projection: every pair closer than D apart, with the same step limit (on the curve samples).
    # Held stitches may move again: the projection's small moves may part their close pairs without
    # losing the loop; the guard holds them again where they do not
    held_in_dynamics = int(np.sum(pinned & ~user_fixed))
    # how far the curves strayed from their polygons in the dynamics (at its start and end), for the
    # bound of its steps; the projection's steps are bounded on the curve samples themselves
    off = max(_off_polygon(X0, R, P), _off_polygon(X.numpy().astype(np.float64), R, P))
    pinned[:] = user_fixed
    free = arr((~pinned).astype(np.int32), wp.int32)
    target = c["final_target"] * D
    disp = wp.zeros(n, dtype=wp.vec3, device=dev)
    weight = wp.zeros(n, dtype=float, device=dev)
    under_after_dynamics = obstacle_under()
    if progress is not None:
        progress(0.9, "projecting every pair to the contact distance")
    pairs = search_samples()
    searches += 1
    after_dynamics, fold_after_dynamics = measure(pairs)
    wp.copy(X_build, X)
    within, _ = bounds(pairs, c["final_target"], max_step, c["share"])
    projection_steps = 0
    worst = min(after_dynamics, fold_after_dynamics)
    X_prev = wp.clone(X)
    X_projected_from = wp.clone(X)
    stalled = None
    last_gain = 0
    step_limit = max_step
    halvings = 0
    strikes = 0     # halvings since the last step taken
    steady = 0      # steps taken since the step size last changed
    listed_at = 0   # projection steps taken when the pairs were last listed
    frozen = 0      # points the projection stopped at its reach
    shortfall_then = None   # the summed shortfall when the closest pair last stalled
    best_now, X_best = -big, wp.clone(X)   # the state whose closest listed pair was the farthest

    def relist():
        """The pairs of the samples listed again from here, and the closest of them now."""
        nonlocal searches, listed_at, within
        found = search_samples(pairs, X_build)
        wp.copy(X_build, X)
        searches += 1
        listed_at = projection_steps
        within, nearest = bounds(found, c["final_target"], max_step, c["share"])
        return found, nearest

    for step in range(c["final_steps"]):
        if len(pairs[0][0]) == 0 and len(pairs[1][0]) == 0:
            worst = big
            break
        if step and step % guard_every == 0 and not checked():
            pairs, worst = relist()
        F_r.zero_()
        H_r.zero_()
        # folds count by their own distance: as a share of it, times D
        now = min(measure(pairs, c["final_target"], within))
        if step and now < min(worst, target) * 0.999:
            # the averaged pushes brought some pair closer: take the step back, and go on with half
            # the step (a few times), where the pushes of neighbouring pairs no longer overshoot
            wp.copy(X, X_prev)
            halvings += 1
            strikes += 1
            if strikes > PROJECTION_HALVINGS:
                stalled = "a step brought a pair closer"
                break
            step_limit *= 0.5
            steady = 0
            continue
        strikes = 0
        if now > best_now:
            best_now = now
            wp.copy(X_best, X)
        steady += 1
        if step_limit < max_step and steady >= PROJECTION_REGROW:
            # a few steps went well at the halved size: the jam that overshot has eased, and the
            # smallest steps would not reach the target in the steps left
            step_limit = min(max_step, 2.0 * step_limit)
            steady = 0
        if now > worst * 1.0001 or step == 0:
            last_gain = step
        elif step - last_gain > 50:
            # the closest pair has not gained in 50 steps: it may be jammed while the other pairs under
            # the target still part. Go on while the shortfall summed over every pair (the pushes of
            # this step's measure) falls
            shortfall = float(np.linalg.norm(F_r.numpy(), axis=1).sum())
            # not while points are held (by the guard, or frozen at the projection's reach): the guard
            # does not look at them, and the moves round them can slip a held loop (wingnut, stitch 3248)
            if PROJECTION_SHORTFALL_GAIN is None or np.any(pinned & ~user_fixed) or (
                    shortfall_then is not None and shortfall > (1.0 - PROJECTION_SHORTFALL_GAIN) * shortfall_then):
                stalled = "no progress in 50 steps"
                break
            shortfall_then = shortfall
            last_gain = step
        worst = now
        if worst >= D:
            if listed_at == projection_steps:
                break
            # the pairs were listed some steps ago, with the neighbours along a yarn by its arc length
            # then: list them again (a pair the moves stretched apart along its yarn is one now)
            pairs, worst = relist()
            last_gain = step
            if worst >= D:
                break
            continue
        wp.copy(X_prev, X)
        disp.zero_()
        weight.zero_()
        near.fill_(big)
        moved.zero_()
        wp.launch(_gather, dim=n_r, device=dev,
                  inputs=[F_r, H_r, near_r, samples.ref_owner, samples.ref_idx, samples.ref_w, disp, weight, near])
        if ob_mesh is None:
            wp.launch(K._apply_limited, dim=n, device=dev,
                      inputs=[X, disp, weight, near, free, step_limit, c["share"], moved])
        else:
            wp.launch(K._apply_limited_obstacle, dim=n, device=dev,
                      inputs=[X, disp, weight, near, free, step_limit, c["share"], ob_mesh.id, ob.clearance,
                              ob_reach, moved])
        projection_steps += 1
        if max_moved(X, X_projected_from, dev) > c["final_reach"] * D:
            # the projection is to finish what the forces did, not to carry yarn away from its shape:
            # the points that would go farther stay where they were, and the others go on
            Xn, Xp = X.numpy(), X_prev.numpy()
            over = np.linalg.norm(Xn - X_projected_from.numpy(), axis=1) > c["final_reach"] * D
            Xn[over] = Xp[over]
            X.assign(Xn)
            pinned[over] = True
            free = arr((~pinned).astype(np.int32), wp.int32)
            frozen += int(over.sum())
        if max_moved(X, X_build, dev) > 0.5 * skin - 1.25 * max_step:
            pairs, worst = relist()
            last_gain = step
    if shortfall_then is not None and min(measure(search_samples())) < best_now:
        # the steps taken past the closest pair's stall (for the others) cost it more than they gained:
        # back to the state where it was farthest, so going on is never worse for it than stopping
        wp.copy(X, X_best)
    checked(final=True)
    last, last_fold = measure(search_samples())
    Xn = X.numpy().astype(np.float64)
    still = ~np.any(Xn != X0.astype(np.float32), axis=1)
    Xn[still] = X0[still]
    length0 = float(np.linalg.norm(X0[P.seg_b] - X0[P.seg_a], axis=1).sum())
    length1 = float(np.linalg.norm(Xn[P.seg_b] - Xn[P.seg_a], axis=1).sum())
    stats = {
        "iterations": iterations, "converged": converged, "stopped": stopped, "searches": searches,
        "energy": {"first": energies[0] if energies else None, "last": energies[-1] if energies else None},
        "closest_before": _ratio(first, D), "closest_after_dynamics": _ratio(after_dynamics, D),
        "closest_after": _ratio(last, D),
        "fold_closest_before": _ratio(first_fold, D), "fold_closest_after": _ratio(last_fold, D),
        "fold_bend_radius_mm": round(0.5 * (diameter + FOLD_GAP * gap), 6), "projection_steps": projection_steps,
        # the searches after the projection's first (the first before the dynamics, the last after all)
        "projection_searches": len(searched) - 3,
        "projection_searched_share": round(float(np.mean(searched[2:-1])), 4) if len(searched) > 3 else None,
        "projection_halvings": halvings,
        "projection_stopped": stalled, "projection_frozen": frozen,
        "held_points": held, "held_in_dynamics": held_in_dynamics, "held_at_end": int(np.sum(pinned & ~user_fixed)),
        "reverts": reverts,
        "closest_polygon_ever": _ratio(min(closest_ever, Dd), D),
        "curve_off_polygon": round(off / D, 4),
        # within a step a polygon pair keeps (1 - 2 share) of its distance; a curve lies within `off`
        # of its polygon: while the first bound exceeds twice the second, no two curves touched
        "no_pass_through": bool((1 - 2 * c["polygon_share"]) * min(closest_ever, Dd) > 2 * off),
        "last_step": round(step_max / diameter, 6), "last_force": round(force_max / diameter, 6),
        "moved_max": round(float(np.linalg.norm(Xn - X0, axis=1).max()) / D, 4),
        "length_change_percent": round(100.0 * (length1 - length0) / max(length0, 1e-300), 3),
        "contact_distance_mm": D,
        "obstacle": None if ob_mesh is None else {
            **ob.describe(), "under_after_dynamics_mm": round(under_after_dynamics, 6),
            "under_after_mm": round(obstacle_under(), 6)},
        "seconds": round(time.perf_counter() - t0, 3),
    }
    return P.split(Xn), stats


def _fold_distances(along: np.ndarray, radius: float, exclude: float, far: float) -> np.ndarray:
    """The distance each fold (two parts of one yarn ``along`` apart along it between their nearest
    ends, at most ``exclude``) must keep: as far as a bend of ``radius`` would put them (the chord of
    the circle over ``along``, up to half a turn: then the diameter ``2 radius``), rising to ``far`` at
    0.8 ``exclude`` (float64). A curve that bends nowhere tighter than ``radius`` keeps them all
    (Schur's comparison theorem)."""
    along = np.maximum(np.asarray(along, dtype=np.float64), 0.0)
    half = np.pi * radius
    chord = 2.0 * radius * np.sin(np.minimum(along, half) / (2.0 * radius))
    end = max(0.8 * exclude, half + 1e-9)
    t = np.clip((along - half) / (end - half), 0.0, 1.0)
    return np.where(along < half, chord, 2.0 * radius + t * (far - 2.0 * radius))


def _off_polygon(X: np.ndarray, R, P) -> float:
    """The farthest the curves stray from their control polygon: the largest distance of a curve sample
    halfway between two control points from the midpoint of the segment between them."""
    samples = R.apply(X)
    mid = R.owner[:, 0] != R.owner[:, 1]
    halfway = 0.5 * (X[R.owner[mid, 0]] + X[R.owner[mid, 1]])
    return float(np.linalg.norm(samples[mid] - halfway, axis=1).max(initial=0.0))


def _ratio(distance: float, D: float):
    return None if not np.isfinite(distance) or distance > 1e29 else round(distance / D, 4)


def relax_model(model, options: RelaxYarnOptions, *, progress=None, crossings: bool = True):
    """The ``relax`` stage's work on a yarn model: relax it, then check it.

    With the model's provenance (a model the yarn stage generated in the same run), the knit
    topology check guards the relaxation (a stitch whose loop would slip is held where it last
    caught it) and is run on the result; without it (a yarn file read on its own), only the
    clearance and the crossing order are checked.

    Parameters
    ----------
    model : YarnModel
        ``curves`` and ``closed``; ``provenance`` when known.
    options : RelaxYarnOptions
        ``diameter`` must be positive.
    progress : callable, optional
    crossings : bool
        Compare the over / under side of every tight crossing before and after
        (:func:`knitfab.yarn.check.crossing_changes`; a few seconds).

    Returns
    -------
    (YarnModel, dict)
        The relaxed model (same curves, same point counts) and its stats: ``solver`` (of
        :func:`relax_yarns`), ``separation`` (closest non-neighbouring parts / contact distance on
        the curves, pairs closer than 99% of it), ``topology``, ``crossings``, ``seconds``.
    """
    from dataclasses import replace

    from knitfab.errors import StageError
    from knitfab.yarn.check import check_topology, crossing_changes, min_separation
    from knitfab.yarn.check import crossings as find_crossings
    from knitfab.yarn.stage import _split, stitch_points

    d, gap = options.diameter, options.gap
    if not d > 0:
        raise StageError("relax", f"the yarn diameter must be positive, got {d}")
    if not gap >= 0:
        raise StageError("relax", f"the gap must be 0 or more, got {gap}")
    problem = option_problem(options)
    if problem:
        raise StageError("relax", problem)
    D = d + gap
    t0 = time.perf_counter()

    def guard(points):
        top = check_topology(replace(model, curves=_split(points, model.curves)))
        return None if top.ok else stitch_points(model, top.not_caught)
    before = None
    if crossings:
        before = find_crossings(model.curves, model.closed, d, reach=TIGHT_REACH, angle=TIGHT_ANGLE,
                                over=TIGHT_OVER, device=options.device)
    t1 = time.perf_counter()
    curves, solver = relax_yarns(model.curves, model.closed, d, gap, options, progress=progress,
                                 guard=guard if model.provenance is not None else None)
    t2 = time.perf_counter()
    relaxed = replace(model, curves=curves)
    if progress is not None:
        progress(0.95, "checking clearance, topology and crossings")
    exclude = EXCLUDE_CONTACT * D / d
    sep = min_separation(curves, model.closed, d, exclude=exclude, reach=D, threshold=(1 - CONTACT_TOLERANCE) * D / d,
                         device=options.device)
    top = check_topology(relaxed) if model.provenance is not None else None
    violating = _pairs_closer(curves, model.closed, (1 - CONTACT_TOLERANCE) * D, exclude * d, options.device)
    changes = crossing_changes(curves, model.closed, before, touching=0.1 * d, window=TIGHT_WINDOW,
                               device=options.device) if before is not None else None
    t3 = time.perf_counter()
    stats = {
        "contact_distance_mm": D,
        "solver": solver,
        "separation": {"min_mm": None if sep.where is None else sep.distance,
                       "min_over_contact": None if sep.where is None else round(sep.distance / D, 4),
                       "at_least_contact": sep.where is None,
                       "fraction_under_0.99_contact": sep.fraction_below, "where": sep.where,
                       "ok": sep.where is None or sep.distance >= (1 - CONTACT_TOLERANCE) * D,
                       "violating_pairs": violating},
        "topology": None if top is None else {"ok": top.ok, "loops": top.loops, "caught": top.caught,
                                              "not_caught": top.not_caught[:20], "one_leg": len(top.one_leg)},
        "crossings": changes,
        "seconds": {"crossings_before": round(t1 - t0, 3), "relaxation": round(t2 - t1, 3),
                    "checks": round(t3 - t2, 3)},
    }
    return relaxed, stats


def option_problem(options: RelaxYarnOptions) -> str | None:
    """What is wrong with the relaxation's own options (flag, range, value), or None."""
    checks = [("--yarn-iterations", options.yarn_iterations >= 0, "0 or more"),
              ("--time-budget", options.time_budget >= 0, "0 (none) or more seconds"),
              ("--tolerance", options.tolerance > 0, "positive"),
              ("--shrink", 0 <= options.shrink < 0.5, "from 0 to under 0.5"),
              ("--bending", options.bending >= 0, "0 or more"),
              ("--contact", options.contact > 0, "positive"),
              ("--anchor-radius", options.anchor_radius >= 0, "0 or more")]
    for flag, ok, what in checks:
        if not ok:
            value = getattr(options, flag[2:].replace("-", "_"))
            return f"{flag} must be {what}, got {value:g}"
    return None


def _pairs_closer(curves, closed, distance: float, exclude: float, device: str) -> int:
    """How many pairs of non-neighbouring curve segments (two samples per control interval) are closer
    than ``distance``."""
    from knitfab.kernels.contact import ContactSolver
    from knitfab.yarn.check import _curve_segments

    X, S = _curve_segments(curves, closed, 2)
    i, _, _ = ContactSolver(S, device).close_pairs(X, distance, exclude)
    return int(len(i))


#: the clearance holds when no pair is closer than the contact distance less this share
CONTACT_TOLERANCE = 0.01
#: neighbours along a yarn: parts closer than this many contact distances along it (a yarn turning
#: back on itself at the tightest radius that keeps its own gap, half the contact distance, comes
#: back to the contact distance after pi / 2 of them)
EXCLUDE_CONTACT = 2.0
#: folds: two parts of one yarn closer along it than that (between their nearest ends), but more than
#: this many diameters, keep the distance a bend of radius (diameter + FOLD_GAP gap) / 2 would give them
#: (the chord over their distance along the yarn; past half a turn, the bend's diameter, rising to the
#: contact distance towards EXCLUDE_CONTACT). A tube bent tighter than its radius cuts into itself, and
#: the two sides of a fold are one yarn: the full gap is not asked. The dynamics ask a share of the gap,
#: the projection only what keeps the tube clear of itself.
FOLD_FROM = 0.5
FOLD_GAP = 0.5
FOLD_GAP_PROJECTION = 0.1
#: the crossings whose side the stage compares: parts within 1.3 diameters of each other, more than
#: 45 degrees apart, one over the other (the line between them within 37 degrees of the normal),
#: followed for 2 samples (half a diameter) along either part
TIGHT_REACH, TIGHT_ANGLE, TIGHT_OVER, TIGHT_WINDOW = 1.3, 0.7, 0.8, 2
