"""warp kernels (knitfab.kernels): contact pairs, disk piercing, and the separation pass built on them."""

import numpy as np
import pytest

from knitfab.yarn.check import segment_distances


def _brute_pairs(X, S, radius, exclude):
    i, j = np.triu_indices(len(S.seg_a), k=1)
    same = S.seg_curve[i] == S.seg_curve[j]
    along = np.abs(S.seg_s[i].astype(np.float64) - S.seg_s[j])
    loop = S.loop_length[S.seg_curve[i]].astype(np.float64)
    along = np.where(loop > 0, np.minimum(along, loop - along), along)
    keep = ~(same & (along <= exclude))
    i, j = i[keep], j[keep]
    d, _, _ = segment_distances(X[S.seg_a[i]], X[S.seg_b[i]], X[S.seg_a[j]], X[S.seg_b[j]])
    near = d < radius
    return set(zip(i[near].tolist(), j[near].tolist())), d[near]


def test_close_pairs_match_brute_force():
    from knitfab.kernels.contact import ContactSolver, Segments

    rng = np.random.default_rng(3)
    # random walks, one closed, two open: pairs both between and along curves
    curves = [np.cumsum(rng.normal(scale=0.3, size=(n, 3)), axis=0) for n in (60, 45, 30)]
    X, S = Segments.of(curves, [True, False, False])
    assert len(S.seg_a) == 60 + 44 + 29
    found_i, found_j, found_d = ContactSolver(S).close_pairs(X, 0.5, 1.0)
    found = {(min(a, b), max(a, b)) for a, b in zip(found_i.tolist(), found_j.tolist())}
    assert len(found) == len(found_i)                   # each pair once
    expected, d = _brute_pairs(X, S, 0.5, 1.0)
    assert found == expected and len(expected) > 20
    np.testing.assert_allclose(np.sort(found_d), np.sort(d), atol=1e-5)
    # only pairs touching an active segment
    active = np.zeros(len(S.seg_a), bool)
    active[:10] = True
    ai, aj, _ = ContactSolver(S).close_pairs(X, 0.5, 1.0, active)
    got = {(min(a, b), max(a, b)) for a, b in zip(ai.tolist(), aj.tolist())}
    assert got == {p for p in expected if p[0] < 10 or p[1] < 10}


def test_pierce_counts_ring_and_lines():
    from knitfab.kernels.contact import pierce_counts

    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.c_[np.cos(t), np.sin(t), np.zeros_like(t)]
    through = np.array([[0.2, 0.1, -1.0], [0.2, 0.1, 1.0]])
    beside = np.array([[2.0, 0.0, -1.0], [2.0, 0.0, 1.0]])
    back_again = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [0.5, 0.0, -1.0]])
    rims = np.concatenate([ring, ring, ring])
    paths = np.concatenate([through, beside, back_again])
    hits = pierce_counts(rims, [0, 24, 48, 72], paths, [0, 2, 4, 8])
    assert hits.tolist() == [1, 0, 2]


def test_separation_pushes_parallel_yarns_apart_and_keeps_what_is_clear():
    from knitfab.yarn.check import min_separation
    from knitfab.yarn.separate import separate_yarns

    d = 1.0
    x = np.linspace(0, 20, 41)
    close = np.c_[x, np.zeros_like(x), np.zeros_like(x)]
    bumped = close + [0, 0.3, 0]
    bumped[:, 1] += np.where(np.abs(x - 10) < 3, 0.0, 1.5)      # only the middle is too close
    far = close + [0, 10, 0]
    curves = [close, bumped, far]
    out, stats = separate_yarns(curves, [False] * 3, d)
    assert [len(c) for c in out] == [len(c) for c in curves]
    # measured on the curves, where they overshoot the step from 0.3 to 1.8 apart
    assert stats["closest_before"] == pytest.approx(min_separation(curves, [False] * 3, d).ratio, abs=1e-3)
    assert stats["closest_before"] < 0.3
    sep = min_separation(out, [False] * 3, d, reach=2 * d)
    assert sep.ratio > 0.9
    np.testing.assert_array_equal(out[2], far)                   # nothing near it: untouched
    # far from the contact, the yarns keep their exact coordinates
    assert np.array_equal(out[0][:5], close[:5]) and np.array_equal(out[1][-5:], bumped[-5:])


def test_separation_never_passes_a_yarn_through_another():
    from knitfab.yarn.separate import separate_yarns

    # two yarns crossing at a quarter diameter, one above the other: they part, in the same order
    t = np.linspace(-5, 5, 21)
    low = np.c_[t, np.zeros_like(t), np.zeros_like(t)]
    high = np.c_[np.zeros_like(t), t, np.full_like(t, 0.25)]
    out, _ = separate_yarns([low, high], [False, False], 1.0)
    gap = out[1][10, 2] - out[0][10, 2]
    assert gap > 0.9


def test_separation_never_pushes_a_yarn_through_a_held_one():
    from knitfab.yarn.separate import SeparationOptions, separate_yarns

    # a held yarn crosses 0.2 diameters above another, which a bundle of three yarns 0.2 below pushes
    # up: the averaged pushes carry the middle yarn up, and steps of 0.08 diameters carried it through
    # the held one (to 1.0 above it); steps limited by each pair's distance cannot
    t = np.linspace(-6, 6, 25)
    zero = np.zeros_like(t)
    middle = np.c_[t, zero, zero]
    held = np.c_[zero + 0.1, t + 0.1, np.full_like(t, 0.2)]      # crossing between samples of both
    bundle = [np.c_[t, zero + dy, np.full_like(t, -0.2)] for dy in (-0.1, 0.0, 0.1)]
    curves = [middle, held, *bundle]
    fixed = np.zeros(sum(len(c) for c in curves), bool)
    fixed[len(middle):2 * len(middle)] = True
    out, stats = separate_yarns(curves, [False] * 5, 1.0, fixed=fixed)
    np.testing.assert_array_equal(out[1], held)
    assert stats["moved_points"] > 0
    # the middle yarn stays under the held one where they cross, and the watch saw nothing pass
    assert out[0][12, 2] < held[12, 2] and stats["passed_through"] == 0, stats
    # without the limit by pair distances (steps of 0.08 diameters only) it goes through, and the
    # watch sees it
    out, stats = separate_yarns(curves, [False] * 5, 1.0, SeparationOptions(share=1e9), fixed=fixed)
    assert out[0][12, 2] > held[12, 2] and stats["passed_through"] >= 1


def test_separation_parts_yarns_that_touch_in_the_layout():
    from knitfab.yarn.check import min_separation
    from knitfab.yarn.separate import separate_yarns

    # 0.01 diameters apart: their side is not decided, and a step held to a share of that distance
    # would barely move them
    t = np.linspace(-5, 5, 21)
    low = np.c_[t, np.zeros_like(t), np.zeros_like(t)]
    high = np.c_[np.zeros_like(t), t, np.full_like(t, 0.01)]
    out, stats = separate_yarns([low, high], [False, False], 1.0)
    assert stats["closest_before"] < 0.02
    assert min_separation(out, [False, False], 1.0, reach=2.0).ratio > 0.9


def test_separation_holds_what_the_guard_names():
    from knitfab.yarn.separate import separate_yarns

    x = np.linspace(0, 10, 21)
    a = np.c_[x, np.zeros_like(x), np.zeros_like(x)]
    b = a + [0, 0.5, 0]
    calls = []

    def guard(points):
        calls.append(len(points))
        return np.ones(len(points), bool)                       # everything slipped: put it all back

    out, stats = separate_yarns([a, b], [False, False], 1.0, guard=guard)
    assert calls and stats["held_back"] > 0
    np.testing.assert_allclose(out[0], a, atol=1e-6)
    np.testing.assert_allclose(out[1], b, atol=1e-6)
    # a fixed point never moves
    fixed = np.zeros(42, bool)
    fixed[10] = True
    out, _ = separate_yarns([a, b], [False, False], 1.0, fixed=fixed)
    np.testing.assert_array_equal(out[0][10], a[10])
    assert not np.array_equal(out[0][9], a[9])


def test_device_names():
    from knitfab.kernels import device

    assert device() == "cpu" and device("cpu") == "cpu"
    with pytest.raises(ValueError, match="no warp device"):
        device("tpu:7")


def test_crossings_keep_their_side_unless_a_yarn_passes_through():
    from knitfab.yarn.check import crossing_changes, crossings
    from knitfab.yarn.separate import separate_yarns

    t = np.linspace(-5, 5, 40)          # no sample at the crossing itself
    low = np.c_[t, np.zeros_like(t), np.zeros_like(t)]
    high = np.c_[np.zeros_like(t), t, np.full_like(t, 0.6)]
    cr = crossings([low, high], [False, False], 1.0)
    assert len(cr) >= 1 and len(set(cr.sign.tolist())) == 1
    # pushed apart: the same side
    out, _ = separate_yarns([low, high], [False, False], 1.0)
    kept = crossing_changes(out, [False, False], cr)
    assert kept["changed"] == 0 and kept["kept"] >= 1
    # the upper yarn moved through the lower one: every crossing turned over
    through = crossing_changes([low, high - [0, 0, 1.2]], [False, False], cr)
    assert through["changed"] == len(cr) and through["first_changed"] is not None
    # slid aside: no longer one over the other
    aside = crossing_changes([low, high + [8, 0, 0]], [False, False], cr)
    assert aside["parted"] == len(cr) and aside["changed"] == 0
    # turned through parallel, still above: the crossing sign turns over, the side does not
    rolled = crossing_changes([low, np.c_[t, -t, np.full_like(t, 0.6)] / np.sqrt([2, 2, 1])],
                              [False, False], crossings([low, np.c_[t, t, np.full_like(t, 0.6)] / np.sqrt([2, 2, 1])],
                                                        [False, False], 1.0))
    assert rolled["rolled"] >= 1 and rolled["changed"] == 0


def _moved_random_walks(goal_of, reach_of):
    """Random walks, their close pairs with goals, each pair's distance and reach, then the walks moved
    (one a lot, one a little, one not at all) and how far each segment moved: for the kernels that skip
    the pairs surely as far as their reach."""
    from knitfab.kernels import warp
    from knitfab.kernels.contact import ContactSolver, Segments, _pair_distances, _segments_moved

    wp = warp()
    rng = np.random.default_rng(7)
    curves = [np.cumsum(rng.normal(scale=0.3, size=(n, 3)), axis=0) for n in (80, 60, 40)]
    X0, S = Segments.of(curves, [True, False, False])
    solver = ContactSolver(S)
    pi, pj, _ = solver.close_pairs(X0, 1.6, 1.0)
    m = len(pi)
    goal = goal_of(m).astype(np.float32)
    reach = (reach_of(goal) + 1e-3).astype(np.float32)

    def w(a, dtype):
        return wp.array(a, dtype=dtype, device="cpu")

    then = wp.empty(m, dtype=float, device="cpu")
    X_then = w(X0.astype(np.float32), wp.vec3)
    wp.launch(_pair_distances, dim=m, device="cpu",
              inputs=[X_then, solver.seg_a, solver.seg_b, w(pi, wp.int32), w(pj, wp.int32), w(goal, float), 1.0, then,
                      wp.full(1, 1e30, dtype=float, device="cpu")])
    X1 = X0.copy()
    k = len(curves[0])
    X1[:k] += rng.normal(scale=0.15, size=(k, 3))
    X1[k:k + 60] += rng.normal(scale=0.01, size=(60, 3))
    X_now = w(X1.astype(np.float32), wp.vec3)
    moved = wp.zeros(len(S.seg_a), dtype=float, device="cpu")
    wp.launch(_segments_moved, dim=len(S.seg_a), device="cpu", inputs=[X_now, X_then, solver.seg_a, solver.seg_b, moved])
    d_now, _, _ = segment_distances(X1[S.seg_a[pi]], X1[S.seg_b[pi]], X1[S.seg_a[pj]], X1[S.seg_b[pj]])
    skipped = then.numpy() - moved.numpy()[pi] - moved.numpy()[pj] >= reach
    assert 0.2 * m < skipped.sum() < 0.9 * m            # both kinds are there
    assert np.all(d_now[skipped] >= reach[skipped] - 1e-5)    # a skipped pair is as far as its reach
    arrays = dict(X=X_now, seg_a=solver.seg_a, seg_b=solver.seg_b, a=w(pi, wp.int32), b=w(pj, wp.int32),
                  goal=w(goal, float), then=then, reach=w(reach, float), moved=moved)
    return wp, len(X1), m, arrays


def _goals(m):
    return np.where(np.arange(m) % 3 == 0, 0.6, 1.0)     # some pairs with their own goal


def test_push_within_measures_every_pair_that_may_have_come_within_its_reach():
    from knitfab.kernels.contact import _push, _push_within

    scale, step, share = 1.003, 0.02, 0.24
    wp, n, m, A = _moved_random_walks(_goals, lambda goal: np.maximum(scale * goal, step / share))

    def run(kernel, extra):
        disp, weight = wp.zeros(n, dtype=wp.vec3, device="cpu"), wp.zeros(n, dtype=float, device="cpu")
        near, low = wp.full(n, 1e30, dtype=float, device="cpu"), wp.full(1, 1e30, dtype=float, device="cpu")
        wp.launch(kernel, dim=m, device="cpu",
                  inputs=[A["X"], A["seg_a"], A["seg_b"], A["a"], A["b"], A["goal"], scale, 1.0, disp, weight, near,
                          low] + extra)
        return disp.numpy(), weight.numpy(), near.numpy(), float(low.numpy()[0])

    full = run(_push, [A["goal"], 0, 0.0])
    within = run(_push_within, [A["then"], A["reach"], A["moved"]])
    assert full[1].sum() > 0                                  # some pairs push
    np.testing.assert_array_equal(within[0], full[0])
    np.testing.assert_array_equal(within[1], full[1])
    assert within[3] == full[3] < scale
    # a point's closest pair limits its step only under step / share: the same there
    limits = full[2] < step / share
    assert limits.any()
    np.testing.assert_array_equal(within[2][limits], full[2][limits])
    assert np.all(within[2][~limits] >= step / share)


def test_contact_within_adds_what_contact_adds():
    from knitfab.kernels.yarn import _contact, _contact_within

    near_reach = 0.3
    wp, n, m, A = _moved_random_walks(lambda m: 1.05 * _goals(m), lambda goal: np.maximum(goal, near_reach))

    def run(kernel, extra):
        F, H = wp.zeros(n, dtype=wp.vec3, device="cpu"), wp.zeros(n, dtype=float, device="cpu")
        energy = wp.zeros(1, dtype=float, device="cpu")
        near, low = wp.full(n, 1e30, dtype=float, device="cpu"), wp.full(1, 1e30, dtype=float, device="cpu")
        wp.launch(kernel, dim=m, device="cpu",
                  inputs=[A["X"], A["seg_a"], A["seg_b"], A["a"], A["b"], A["goal"], 1.0, 0.5, near_reach, F, H, energy,
                          near, low] + extra)
        return F.numpy(), H.numpy(), float(energy.numpy()[0]), near.numpy(), float(low.numpy()[0])

    full = run(_contact, [])
    within = run(_contact_within, [A["then"], A["reach"], A["moved"]])
    assert full[2] > 0 and (full[3] < near_reach).any()      # some pairs push, some limit a step
    for got, want in zip(within, full):
        np.testing.assert_array_equal(got, want)
