"""The yarn-level relaxation (knitfab.yarn.simulate): contact distance reached, nothing passes through."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from knitfab.yarn.check import crossing_changes, crossings, min_separation
from knitfab.yarn.simulate import RelaxYarnOptions, relax_yarns


def ring(centre, axis_a, axis_b, radius=3.0, n=48):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)[:, None]
    return np.asarray(centre) + radius * (np.cos(t) * np.asarray(axis_a) + np.sin(t) * np.asarray(axis_b))


def linked_rings(offset=0.6):
    """Two rings of radius 3 through each other (a Hopf link), in perpendicular planes, each passing
    0.6 from the other: half the contact distance of a 1.0 yarn with a 0.2 gap."""
    a = ring([0, 0, 0], [1, 0, 0], [0, 1, 0])
    b = ring([offset, 0, 0], [1, 0, 0], [0, 0, 1])
    return [a, b], [True, True]


def linking_number(a, b) -> float:
    """Gauss linking integral of two closed polylines (midpoint rule)."""
    da, db = np.roll(a, -1, axis=0) - a, np.roll(b, -1, axis=0) - b
    ma, mb = a + 0.5 * da, b + 0.5 * db
    r = ma[:, None, :] - mb[None, :, :]
    cross = np.cross(da[:, None, :], db[None, :, :])
    return float(np.sum(np.einsum("ijk,ijk->ij", cross, r) / np.linalg.norm(r, axis=2) ** 3) / (4 * np.pi))


def test_linked_rings_reach_the_contact_distance_and_stay_linked():
    curves, closed = linked_rings()
    d, gap = 1.0, 0.2
    start = min_separation(curves, closed, d, exclude=2.4, reach=1.2)
    assert start.distance < 0.6 * 1.2          # they start well inside the contact distance
    out, stats = relax_yarns(curves, closed, d, gap, RelaxYarnOptions(yarn_iterations=1500))
    assert [len(c) for c in out] == [len(c) for c in curves]
    sep = min_separation(out, closed, d, exclude=2.4, reach=1.2)
    assert sep.where is None or sep.distance >= 0.99 * 1.2, sep
    assert abs(abs(linking_number(*out)) - 1.0) < 0.05
    assert stats["closest_after"] >= 0.99 and stats["no_pass_through"]
    # the shape is kept: no point went far from where it started
    assert max(np.linalg.norm(o - c, axis=1).max() for o, c in zip(out, curves)) < 2.0


def test_crossing_parts_nearly_touching_separate_on_their_own_sides():
    t = np.linspace(-6, 6, 48)          # no sample at the crossing itself
    low = np.c_[t, np.zeros_like(t), np.zeros_like(t)]
    high = np.c_[np.zeros_like(t), t, np.full_like(t, 0.05)]     # 0.05 above: barely apart
    before = crossings([low, high], [False, False], 1.0, reach=1.3, angle=0.7, over=0.8)
    assert len(before) >= 1
    out, stats = relax_yarns([low, high], [False, False], 1.0, 0.2)
    changes = crossing_changes(out, [False, False], before, window=2)
    assert changes["changed"] == 0 and changes["kept"] == len(before)
    assert out[1][:, 2].max() > out[0][:, 2].max()                # the upper yarn is still the upper one
    assert min_separation(out, [False, False], 1.0, exclude=2.4, reach=1.2).where is None or \
        stats["closest_after"] >= 0.99


def test_far_apart_yarns_settle_at_once_and_do_not_move():
    t = np.linspace(0, 20, 41)
    a = np.c_[t, np.zeros_like(t), np.zeros_like(t)]
    b = a + [0, 5.0, 0]
    out, stats = relax_yarns([a, b], [False, False], 1.0, 0.2)
    assert stats["converged"] and stats["stopped"] == "equilibrium"
    assert np.allclose(out[0], a) and np.allclose(out[1], b)


def test_a_guard_sends_the_state_back_and_holds_what_it_names():
    curves, closed = linked_rings()
    flat0 = np.concatenate(curves)
    calls = []

    def guard(points):
        # refuse any state in which the first ring's first point has moved
        calls.append(points.copy())
        moved = np.linalg.norm(points[0] - flat0[0]) > 1e-6
        if not moved:
            return None
        mask = np.zeros(len(points), dtype=bool)
        mask[:3] = True
        return mask

    out, stats = relax_yarns(curves, closed, 1.0, 0.2, RelaxYarnOptions(yarn_iterations=300), guard=guard,
                             guard_every=25)
    assert calls and stats["reverts"] >= 1 and stats["held_points"] >= 1
    assert np.allclose(out[0][0], curves[0][0], atol=1e-5)


def _guard_failing_at(fails, calls):
    """A guard that records the points of each call in ``calls`` and names the first ring's first
    three points at the calls (counted from 1) for which ``fails(k)`` holds, passing the others."""
    def guard(points):
        calls.append(points.copy())
        if not fails(len(calls)):
            return None
        mask = np.zeros(len(points), dtype=bool)
        mask[:3] = True
        return mask
    return guard


def test_a_guard_that_fails_for_less_than_its_grace_sends_nothing_back():
    from knitfab.yarn.simulate import GUARD_GRACE

    curves, closed = linked_rings()
    calls = []
    # the 2nd check fails (and the ones after it, up to the grace), then they pass again
    guard = _guard_failing_at(lambda k: 2 <= k < 2 + GUARD_GRACE, calls)
    out, stats = relax_yarns(curves, closed, 1.0, 0.2, RelaxYarnOptions(yarn_iterations=300), guard=guard,
                             guard_every=5)
    assert len(calls) > 2 + GUARD_GRACE
    assert stats["reverts"] == 0 and stats["held_points"] == 0
    assert not np.allclose(out[0][0], calls[0][0], atol=1e-5)      # the named points went on moving


def test_a_guard_that_fails_past_its_grace_sends_the_state_back_to_where_it_last_passed():
    from knitfab.yarn.simulate import GUARD_GRACE

    curves, closed = linked_rings()
    calls = []
    # the 1st check passes, every later one names the three points (until they are held)
    guard = _guard_failing_at(lambda k: k >= 2, calls)
    out, stats = relax_yarns(curves, closed, 1.0, 0.2, RelaxYarnOptions(yarn_iterations=300), guard=guard,
                             guard_every=5)
    assert stats["iterations"] > 5 * (3 + GUARD_GRACE)     # the dynamics went on after going back
    # once in the dynamics, and again at the end, after the projection let the held points move
    assert stats["reverts"] == 2 and stats["held_points"] == 6
    # back to the state of the 1st check, the named points held there; the others moved on from it
    assert np.allclose(out[0][:3], calls[0][:3], atol=1e-5)
    assert not np.allclose(out[0][3:], calls[0][3:len(curves[0])], atol=1e-5)
    assert len(calls) > 2 + GUARD_GRACE


def test_a_guard_that_fails_at_the_end_sends_the_state_back_though_within_its_grace():
    curves, closed = linked_rings()
    calls = []
    counted = []
    # first a run to count the checks, then the same run failing at the last one only
    relax_yarns(curves, closed, 1.0, 0.2, RelaxYarnOptions(yarn_iterations=300),
                guard=_guard_failing_at(lambda k: False, counted), guard_every=25)
    last = len(counted)
    out, stats = relax_yarns(curves, closed, 1.0, 0.2, RelaxYarnOptions(yarn_iterations=300),
                             guard=_guard_failing_at(lambda k: k == last, calls), guard_every=25)
    assert len(calls) == last and stats["reverts"] == 1 and stats["held_points"] == 3
    assert np.allclose(out[0][:3], calls[-2][:3], atol=1e-5)


def test_time_budget_stops_with_a_state_that_keeps_its_point_counts():
    curves, closed = linked_rings()
    out, stats = relax_yarns(curves, closed, 1.0, 0.2, RelaxYarnOptions(yarn_iterations=100000, time_budget=1e-3))
    assert stats["stopped"] == "time budget" and not stats["converged"]
    assert [len(c) for c in out] == [len(c) for c in curves]
    assert stats["seconds"] < 30


@pytest.mark.parametrize("bad", [dict(diameter=0.0, gap=0.2), dict(diameter=1.0, gap=-0.1),
                                 dict(diameter=1.0, gap=0.2, shrink=0.7), dict(diameter=1.0, gap=0.2, contact=0.0),
                                 dict(diameter=1.0, gap=0.2, yarn_iterations=-1)])
def test_relax_model_refuses_a_bad_diameter_gap_or_option(bad):
    from knitfab.errors import StageError
    from knitfab.yarn.generate import YarnModel
    from knitfab.yarn.simulate import relax_model

    curves, closed = linked_rings()
    with pytest.raises(StageError, match="diameter|gap|--shrink|--contact|--yarn-iterations"):
        relax_model(YarnModel(curves, np.array(closed), 1.0), RelaxYarnOptions(**bad))


def pierces(rim, path) -> int:
    from knitfab.kernels.contact import pierce_counts

    return int(pierce_counts(rim, np.array([0, len(rim)]), path, np.array([0, len(path)]))[0])


@pytest.mark.parametrize("limited", [True, False])
def test_a_tightening_loop_never_slips_through_the_yarn_it_holds(limited, monkeypatch):
    """A ring whose rest length is 40% of its length tightens around a straight yarn through it. Its
    pull is far stronger than anything else: without the step limit of the conservative advancement
    it jumps through the yarn; with it, it closes round the yarn at the contact distance."""
    import knitfab.yarn.simulate as sim

    monkeypatch.setitem(sim._SOLVER, "anchor", 0.0)     # nothing but the ring's pull and the contact
    if not limited:
        monkeypatch.setitem(sim._SOLVER, "max_step", 5.0)
        monkeypatch.setitem(sim._SOLVER, "polygon_share", 50.0)
        monkeypatch.setitem(sim._SOLVER, "share", 50.0)
        monkeypatch.setitem(sim._SOLVER, "rate", 1.0)
        monkeypatch.setitem(sim._SOLVER, "momentum", 0.0)
        monkeypatch.setattr(sim, "FOLD_FROM", np.inf)     # and no folds: the ring crumples freely
    loop = ring([0, 0, 0], [1, 0, 0], [0, 1, 0])
    z = np.linspace(-8, 8, 65)
    line = np.c_[np.full_like(z, 2.2), np.zeros_like(z), z]
    assert pierces(loop, line) == 1
    (loop2, line2), stats = relax_yarns([loop, line], [True, False], 1.0, 0.2,
                                        RelaxYarnOptions(shrink=0.6, anchor_radius=100.0, yarn_iterations=3000))
    if limited:
        assert pierces(loop2, line2) == 1
        assert stats["closest_polygon_ever"] > 0.3 and stats["closest_after"] >= 0.99 and stats["no_pass_through"]
        assert np.linalg.norm(loop2 - loop2.mean(axis=0), axis=1).mean() < 1.5    # it did tighten
    else:   # the check above can fail: unlimited steps pass one yarn through the other
        assert pierces(loop2, line2) == 0


def hairpin(width: float, legs: float = 6.0, spacing: float = 0.5) -> np.ndarray:
    """An open yarn turning back on itself: two straight legs ``width`` apart (centre to centre) joined
    by a half circle, sampled every ``spacing``."""
    r = 0.5 * width
    leg = np.arange(-legs, 0.0, spacing)
    turn = np.linspace(np.pi, 0.0, max(3, int(np.ceil(np.pi * r / spacing)) + 1))[1:-1]
    return np.concatenate([np.c_[np.full_like(leg, -r), leg, np.zeros_like(leg)],
                           np.c_[r * np.cos(turn), r * np.sin(turn), np.zeros_like(turn)],
                           np.c_[np.full_like(leg, r), leg[::-1], np.zeros_like(leg)]])


def tube_touches_itself(curve, diameter: float) -> int:
    """Sample pairs of the swept centreline closer than the diameter though more than half a turn of the
    tube's radius apart along it (what the print's self-contact check counts)."""
    from printprep.sweep import centreline, far_pairs

    P = centreline(np.asarray(curve), False, 0.01 * diameter)[0]
    return len(far_pairs(P, False, diameter, 0.5 * np.pi * diameter))


def test_a_fold_tighter_than_the_yarn_opens_until_its_tube_clears_itself():
    """The legs of a hairpin 0.6 diameters apart are neighbours along the yarn (no contact between
    them), yet its tube cuts into itself; the relaxation opens the fold to a bend of about the tube's
    own radius, and the yarn stays one smooth curve with its point count."""
    d, gap = 1.0, 0.2
    pin = hairpin(0.6 * d)
    assert tube_touches_itself(pin, d) > 0
    (out,), stats = relax_yarns([pin], [False], d, gap)
    assert out.shape == pin.shape
    assert tube_touches_itself(out, d) == 0
    assert stats["fold_closest_after"] >= 0.99 and stats["fold_closest_before"] < 0.7
    legs = out[:12]
    assert np.linalg.norm(legs[:, 0] - out[-12:][::-1, 0], axis=0) / np.sqrt(12) >= d   # the legs parted


def test_fold_distances_are_the_chords_of_the_tightest_bend():
    """On a circle of the bend radius every fold keeps its distance exactly (up to the sampling), so a
    yarn that bends no tighter is never pushed; past half a turn the diameter is asked, rising to D."""
    from knitfab.kernels.contact import ContactSolver, Segments
    from knitfab.yarn.simulate import _fold_distances

    rho = 1.1
    t = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    X, S = Segments.of([np.c_[rho * np.cos(t), rho * np.sin(t), 0 * t]], [True])
    # every pair is a fold here (the circle is shorter than twice the 4.8 of neighbours along it)
    _, _, dist, along = ContactSolver(S).pairs_and_folds(X, 10.0, 4.8, 0.0)
    assert len(along) and np.all(along > 0)
    goal = _fold_distances(along, rho, 4.8, 2.4)
    short = goal < 2 * rho - 1e-9
    assert short.any() and np.all(dist[short] >= goal[short] - 1e-3 * rho)
    # along a straight yarn: the chord, then the bend's diameter, rising to D at 0.8 x exclude
    z = np.arange(0.0, 8.0, 0.25)
    i, j = np.triu_indices(len(z) - 1, 2)
    along = 0.25 * (j - i - 1)
    goal = _fold_distances(along, rho, 4.8, 2.4)
    order = np.argsort(along)
    assert np.all(np.diff(goal[order]) >= -1e-12)
    assert np.allclose(goal[along >= 0.8 * 4.8], 2.4) and np.allclose(goal[np.isclose(along, 3.5)], 2 * rho, atol=0.03)
    assert np.all(goal <= along + 1e-9)      # a straight yarn keeps every fold


def test_the_projection_searching_only_moved_yarns_lists_what_searching_all_would(monkeypatch):
    import knitfab.yarn.simulate as sim

    curves, closed = linked_rings()
    t = np.linspace(0, 20, 41)
    # two held yarns closer than the contact distance (a pair the projection cannot part: it must stay
    # listed while other yarns move), and a free one near them that is clear
    straight = [np.c_[t, np.full_like(t, y), np.zeros_like(t)] for y in (10.0, 11.0, 12.4)]
    curves, closed = curves + straight, closed + [False] * 3
    fixed = np.zeros(sum(len(c) for c in curves), bool)
    fixed[96:96 + 82] = True
    runs = []
    for moved_only in (True, False):
        monkeypatch.setattr(sim, "PROJECTION_SEARCH_MOVED", moved_only)
        out, stats = relax_yarns(curves, closed, 1.0, 0.2, RelaxYarnOptions(yarn_iterations=0), fixed=fixed)
        runs.append((out, stats))
    (out, stats), (out_all, stats_all) = runs
    assert stats["projection_searches"] >= 1 and stats["projection_searched_share"] < 1.0
    assert stats_all["projection_searched_share"] == 1.0
    for a, b in zip(out, out_all):
        np.testing.assert_array_equal(a, b)
    for key in ("projection_steps", "projection_stopped", "searches", "closest_after", "closest_after_dynamics"):
        assert stats[key] == stats_all[key], key
    assert stats["projection_stopped"] == "no progress in 50 steps"      # the held pair stays listed


def test_an_obstacle_holds_a_tightening_ring_at_its_clearance():
    """A ring of yarn round a rod, laid out longer than it wants to be (shrink): it pulls in onto the
    rod, and with the rod as an obstacle it stops at the clearance instead of passing into it."""
    import trimesh

    from knitfab.yarn.simulate import Obstacle

    d, rod, start = 0.1, 1.0, 1.25
    a = np.linspace(0, 2 * np.pi, 160, endpoint=False)
    ring = [np.stack([start * np.cos(a), start * np.sin(a), np.zeros_like(a)], axis=1)]
    cylinder = trimesh.creation.cylinder(radius=rod, height=2.0, sections=256)
    clearance = 0.1 + 0.5 * d
    hand = Obstacle(cylinder.vertices, cylinder.faces, clearance, name="rod")
    base = RelaxYarnOptions(shrink=0.2, anchor_radius=3.0, yarn_iterations=600, diameter=d)

    def radius(curves):
        return np.hypot(curves[0][:, 0], curves[0][:, 1])

    free, _ = relax_yarns(ring, [True], d, 0.0, base)
    held, stats = relax_yarns(ring, [True], d, 0.0, replace(base, obstacle=hand))
    inscribed = rod * np.cos(np.pi / 256)
    assert radius(free).min() < inscribed + clearance - 0.02       # without it the ring goes deeper
    assert radius(held).min() > rod + clearance - 0.005
    assert radius(held).max() < start                              # and it did pull in
    assert stats["obstacle"]["name"] == "rod" and stats["obstacle"]["under_after_mm"] < 0.005


def test_an_obstacle_is_recorded_by_what_it_is_and_has_no_flag():
    import argparse
    import json

    from knitfab.yarn.simulate import Obstacle
    from pipeline.config import add_option_flags
    from pipeline.runner import _plain

    hand = Obstacle(np.eye(3), [[0, 1, 2]], 2.5, name="hand")
    plain = _plain(RelaxYarnOptions(obstacle=hand))
    assert plain["obstacle"] == {"name": "hand", "clearance_mm": 2.5, "triangles": 1}
    json.dumps(plain)
    parser = argparse.ArgumentParser()
    add_option_flags(parser, RelaxYarnOptions, dest_prefix="relax_")
    assert "--obstacle" not in parser.format_help()


def test_the_projection_goes_on_while_the_pairs_part_though_the_closest_pair_gains_nothing(monkeypatch):
    # a knit laid out for a yarn 1.4 times thinner than the one relaxed, projection only: the closest pair
    # soon stalls in a jam, while the pairs round it still part. Stopping then (the rule before
    # PROJECTION_SHORTFALL_GAIN) leaves the closest at about 0.71 of the contact distance; going on while
    # the summed shortfall falls, at about 0.82, and never below where stopping would have left it
    import sys
    from pathlib import Path

    import knitfab.yarn.simulate as simulate
    from knitfab.yarn import generate_yarns

    sys.path.insert(0, str(Path(__file__).parent))
    from test_yarn import knit_grid

    d0 = 0.208
    y = generate_yarns(knit_grid(10, 8, size=1.0), d0)
    options = RelaxYarnOptions(yarn_iterations=0)
    gone_on = relax_yarns(y.curves, y.closed, 1.4 * d0, 0.2 * d0, options)[1]
    monkeypatch.setattr(simulate, "PROJECTION_SHORTFALL_GAIN", None)
    stopped = relax_yarns(y.curves, y.closed, 1.4 * d0, 0.2 * d0, options)[1]
    assert stopped["projection_steps"] < 100 and stopped["projection_stopped"] == "no progress in 50 steps"
    assert gone_on["projection_steps"] > 2 * stopped["projection_steps"]
    assert gone_on["closest_after"] > stopped["closest_after"] + 0.05, (gone_on, stopped)
