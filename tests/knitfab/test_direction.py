"""Direction-aware repair of the labels (knitfab.label.direction).

The repair rests on one local fact: round an interior vertex with ``k`` face
corners, ``T`` of them triangle token corners (between a triangle's two equal
labels), the mismatched wale directions met number ``(k - T) / 2`` modulo 2.
It is checked here against the direction stage's own count of odd vertices,
computed from its row walk (an independent code path), before and after the
repair; then that the repair lowers the count and the mismatches without
breaking any labelling rule.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from knitfab.knitmesh import Label, LabelledMesh
from knitfab.label import label
from knitfab.label.direction import token_corner, triangle_labels
from knitfab.label.edges import _Editor, _keeps_direction_parity, _settle_disagreements
from knitfab.mesh import PolyMesh
from knitfab.orient import assign_directions
from knitfab.topology import edge_topology
from test_label import check_labelled, remeshed

W, C = int(Label.WALE), int(Label.COURSE)


def predicted_odd(lm: LabelledMesh) -> np.ndarray:
    """(n,) bool: interior vertices with (k - T) / 2 odd (the module's rule, recomputed here)."""
    n = len(lm.vertices)
    off = lm.face_offsets
    sizes = np.diff(off)
    face = np.repeat(np.arange(len(sizes)), sizes)
    local = np.arange(len(lm.face_vertices)) - off[face]
    prev = off[face] + (local - 1) % sizes[face]
    token = (sizes[face] == 3) & (lm.halfedge_label[prev] == lm.halfedge_label)
    k = np.bincount(lm.face_vertices, minlength=n)
    T = np.bincount(lm.face_vertices, weights=token, minlength=n).astype(np.int64)
    topo = edge_topology(PolyMesh(lm.vertices, lm.face_offsets, lm.face_vertices))
    boundary = np.zeros(n, dtype=bool)
    boundary[topo.edges[topo.edge_count == 1].ravel()] = True
    assert np.all((k - T)[~boundary] % 2 == 0), "an interior vertex breaks the labelling parity"
    return ~boundary & ((k - T) // 2 % 2 == 1)


def test_token_corner_and_triangle_labels_round_trip():
    for labels in itertools.product((W, C), repeat=3):
        if not 1 <= sum(1 for x in labels if x == C) <= 2:
            with pytest.raises(ValueError):
                token_corner(labels)
            continue
        c = token_corner(labels)
        assert labels[c - 1] == labels[c]
        for k in range(3):
            assert triangle_labels(k, labels[k], c) == list(labels)


@pytest.mark.parametrize("name", ["sphere", "torus", "cylinder"])
@pytest.mark.parametrize("repair", [False, True])
def test_local_rule_matches_the_direction_stage(name, repair):
    res = label(remeshed(name), direction_repair=repair)
    directed = assign_directions(res.mesh)
    assert int(predicted_odd(res.mesh).sum()) == directed.stats["odd_vertices"]


@pytest.mark.parametrize("name,seed", [("sphere", 0), ("sphere", 1), ("torus", 0), ("cylinder", 0)])
def test_repair_lowers_odd_vertices_and_mismatches(name, seed):
    mesh = remeshed(name, seed)
    plain = label(mesh, direction_repair=False)
    fixed = label(mesh, direction_repair=True)
    check_labelled(fixed.mesh, mesh)
    assert fixed.halfedges.stats["disagreements"] == plain.halfedges.stats["disagreements"]
    a, b = assign_directions(plain.mesh).stats, assign_directions(fixed.mesh).stats
    # the seam flows trade a long seam for a few neighbouring odd vertices, so only the mismatches
    # must go down (the odd vertices nearly always do too)
    assert b["mismatches"] <= a["mismatches"]
    if a["mismatches"]:
        assert b["mismatches"] < a["mismatches"]
    repair = fixed.stats["edges"]["direction_repair"]
    assert repair["rounds"] >= 1 and repair["odd_vertices"][0][0] >= repair["odd_vertices"][0][1]
    assert "direction_repair" not in plain.stats["edges"] or plain.stats["edges"]["direction_repair"]["rounds"] == 0


def test_repaired_spheres_have_few_mismatches():
    # a closed genus-0 surface needs no mismatch; what the repair leaves is mostly pairs of neighbouring
    # odd vertices, one mismatch each (separated increase/decrease fans that no token circulation could
    # undo). Over six 300-face remeshes: 42 mismatches of 1,945 course edges, 0-24 odd vertices each
    # (unrepaired 20-30 odd vertices, 15 % of the course edges mismatched)
    mismatches, course = 0, 0
    for seed in range(6):
        res = label(remeshed("sphere", seed), direction_repair=True)
        stats = assign_directions(res.mesh).stats
        mismatches += stats["mismatches"]
        course += stats["course_edges"]
    assert mismatches <= 0.03 * course, (mismatches, course)


def test_repair_keeps_the_surface():
    mesh = remeshed("torus")
    res = label(mesh, direction_repair=True)
    area_in = mesh.triangulate().face_areas().sum()
    area_out = res.mesh.mesh().triangulate().face_areas().sum()
    assert abs(area_out - area_in) < 0.02 * area_in
    assert len(res.mesh.vertices) == mesh.n_vertices   # the repair adds no vertex


def test_repair_is_deterministic():
    mesh = remeshed("sphere", 1)
    a, b = label(mesh, direction_repair=True), label(mesh, direction_repair=True)
    for name in ("face_offsets", "face_vertices", "halfedge_label"):
        assert np.array_equal(getattr(a.mesh, name), getattr(b.mesh, name)), name


def test_course_flip_parity_check():
    # two triangles on the course edge a-b: f = (a, b, p) and g = (b, a, q); the flip makes a-b wale
    a, b, p, q = 0, 1, 2, 3
    f, g = [a, b, p], [b, a, q]
    lf, nf = [C, W, C], [W, W, C]            # f's token moves a -> b
    assert (f[token_corner(lf)], f[token_corner(nf)]) == (a, b)
    lg, ng = [C, W, C], [W, W, C]            # g's token moves b -> a: the counts cancel
    assert (g[token_corner(lg)], g[token_corner(ng)]) == (b, a)
    assert _keeps_direction_parity(f, lf, nf, g, lg, ng)
    lg, ng = [C, C, W], [W, C, W]            # g's token moves a -> b too: a loses two, b gains two
    assert (g[token_corner(lg)], g[token_corner(ng)]) == (a, b)
    assert not _keeps_direction_parity(f, lf, nf, g, lg, ng)


def test_repair_on_an_editor_leaves_it_consistent():
    from knitfab.label.direction import repair_directions
    from knitfab.label import label_halfedges

    mesh = remeshed("sphere")
    half = label_halfedges(mesh)
    off = half.mesh.face_offsets.tolist()
    lab = half.halfedge_label.tolist()
    faces = half.mesh.faces()
    ed = _Editor(half.mesh.vertices, faces, [lab[off[f]:off[f + 1]] for f in range(half.mesh.n_faces)])
    assert half.stats["disagreements"] == 0
    stats = repair_directions(ed)
    assert stats["odd_after"] < stats["odd_before"]
    for key, sides in ed.edge_map().items():
        if len(sides) == 2:
            (f, k), (g, j) = sides
            assert ed.labels[f][k] == ed.labels[g][j], key
    assert all(1 <= sum(1 for x in ed.labels[f] if x == C) <= 2 if len(ed.faces[f]) == 3 else True
               for f in range(len(ed.faces)) if ed.alive[f])


def _sphere_work():
    from knitfab.label import label_halfedges
    from knitfab.label.direction import _Work

    mesh = remeshed("sphere", 3)
    half = label_halfedges(mesh)
    assert half.stats["disagreements"] == 0     # the repair starts from agreeing edges
    off = half.mesh.face_offsets.tolist()
    lab = half.halfedge_label.tolist()
    ed = _Editor(half.mesh.vertices, half.mesh.faces(), [lab[off[f]:off[f + 1]] for f in range(half.mesh.n_faces)])
    return ed, _Work(ed)


def test_token_flow_moves_two_tokens_between_far_odd_vertices_and_changes_no_other_count():
    from knitfab.label.direction import _long_pairs, _token_flow, _window

    ed, work = _sphere_work()
    paths = [p for p in _long_pairs(work, 60) if len(p) > 4 and not work.boundary[p[0]]]
    assert paths, "the sphere's labelling should leave odd vertices several edges apart"
    flows = 0
    for path in paths:
        u, w = path[-1], path[0]
        for way, src in (((-2, 2), u), ((2, -2), w)):
            if work.T[src] < 2:
                continue
            new_token = _token_flow(work, _window(work, path, 1), u, w, way, beta=1.0)
            if new_token is None:
                continue
            flows += 1
            change = np.zeros(work.n_v, dtype=np.int64)
            for t, b in new_token.items():
                assert b in work.tris[t] and b != work.token[t]     # a move to another corner of t
                change[work.token[t]] -= 1
                change[b] += 1
            expected = np.zeros(work.n_v, dtype=np.int64)
            expected[u], expected[w] = way
            assert np.array_equal(change, expected)
    assert flows


def test_flow_corridor_cancels_both_ends_and_keeps_every_edge_agreeing():
    from knitfab.label.direction import _flow_corridor, _long_pairs

    ed, work = _sphere_work()
    odd_before = work.odd().copy()
    done = 0
    for path in _long_pairs(work, 60):
        if len(path) <= 4 or not (work.odd()[path[0]] and work.odd()[path[-1]]):
            continue
        keep = work.odd().copy()
        keep[[path[0], path[-1]]] = False
        if _flow_corridor(work, path, beta=1.0):
            done += 1
            odd = work.odd()
            assert not odd[path[0]] and not odd[path[-1]]
            assert np.array_equal(odd & keep, keep) and not (odd & ~keep).any()   # no other vertex changed
    assert done
    assert work.odd().sum() == odd_before.sum() - 2 * done
    for t in range(len(work.tris)):    # every edge agrees, every triangle's token sits where its labels say
        for k in range(3):
            nb = work.neighbour(t, k)
            assert nb is None or work.labels[nb[0]][nb[1]] == work.labels[t][k]
        assert work.tris[t][token_corner(work.labels[t])] == work.token[t]


@pytest.mark.models
def test_bunny_at_four_thousand_faces_has_at_most_two_percent_mismatches(models_dir):
    # the flows that join far odd vertices and the separation of the labelling's own increase/decrease
    # fans before the repair: 228 mismatches (5.7 % of the course edges) before them, 59 (1.4 %) after
    stats = _model_directions(models_dir, "bunny.obj", 4000)
    assert stats["mismatches"] <= 0.02 * stats["course_edges"], stats


def _model_directions(models_dir, name: str, faces: int) -> dict:
    """The knitting directions' stats of a model remeshed to about ``faces`` faces and labelled."""
    from knitfab.remesh import RemeshOptions, remesh
    from pipeline.loading import load_mesh

    mesh = load_mesh(models_dir / name).mesh
    quad = remesh(mesh, RemeshOptions(target_edge=float(np.sqrt(mesh.area() / faces))), seed=0).mesh
    return assign_directions(label(quad, direction_repair=True).mesh).stats


def test_seam_walks_order_paths_and_cycles_and_leave_branches_out():
    from knitfab.label.direction import seam_walks

    path = [(3, 2), (0, 1), (2, 1)]
    cycle = [(10, 11), (12, 13), (11, 12), (13, 10)]
    branch = [(20, 21), (21, 22), (21, 23)]
    walks = seam_walks(np.array(path + cycle + branch))
    assert len(walks) == 2
    (p, p_closed), (c, c_closed) = sorted(walks, key=lambda wc: wc[1])
    assert not p_closed and p in ([0, 1, 2, 3], [3, 2, 1, 0])
    assert c_closed and sorted(c) == [10, 11, 12, 13]
    assert all({c[i], c[(i + 1) % 4]} in [set(e) for e in cycle] for i in range(4))


@pytest.mark.parametrize("name", ["sphere", "torus"])
def test_mismatched_edges_meet_exactly_the_odd_vertices(name):
    res = label(remeshed(name), direction_repair=False)
    directed = assign_directions(res.mesh)
    edges = directed.mismatched_edges
    assert len(edges) == directed.stats["mismatches"] > 0
    degree = np.bincount(edges.ravel(), minlength=len(res.mesh.vertices))
    assert np.array_equal(degree % 2 == 1, predicted_odd(res.mesh))


def _repaired_editor(name, seed):
    from knitfab.label import label_halfedges
    from knitfab.label.direction import repair_directions

    half = label_halfedges(remeshed(name, seed))
    off = half.mesh.face_offsets.tolist()
    lab = half.halfedge_label.tolist()
    ed = _Editor(half.mesh.vertices, half.mesh.faces(), [lab[off[f]:off[f + 1]] for f in range(half.mesh.n_faces)])
    _settle_disagreements(ed)  # sphere seed 1 has one (the matching's labels)
    repair_directions(ed)      # its corridors leave wale fans
    return ed


def _check_editor(ed):
    for key, sides in ed.edge_map().items():
        if len(sides) == 2:
            (f, k), (g, j) = sides
            assert ed.labels[f][k] == ed.labels[g][j], key
    for f in range(len(ed.faces)):
        if ed.alive[f] and len(ed.faces[f]) == 3:
            assert 1 <= ed.labels[f].count(C) <= 2, f


def test_work_links_every_triangle_to_its_neighbours_in_order():
    from knitfab.label.direction import _Work

    def _key(a, b):
        return (a, b) if a < b else (b, a)

    ed = _repaired_editor("torus", 1)
    work = _Work(ed)
    edges: dict = {}
    for t, tri in enumerate(work.tris):
        for k in range(3):
            edges.setdefault(_key(tri[k], tri[(k + 1) % 3]), []).append((t, k))
    for t, tri in enumerate(work.tris):
        for k in range(3):
            sides = edges[_key(tri[k], tri[(k + 1) % 3])]
            assert work.sides[t][k] == len(sides)
            assert work.neighbour(t, k) == next((s for s in sides if s[0] != t), None)
    adjacent = [[] for _ in range(work.n_v)]
    for a, b in edges:                   # neighbours in the order their edges first appear
        adjacent[a].append(b)
        adjacent[b].append(a)
    assert work.adjacent == adjacent
    assert work.vertex_tris == [[t for t, tri in enumerate(work.tris) if v in tri] for v in range(work.n_v)]
    for i, (t1, t2) in enumerate(work.pairs):
        a, b, c = work.diagonal(i)
        assert [a, b, c] in [work.tris[t1][r:] + work.tris[t1][:r] for r in range(3)]
        assert set(work.tris[t2]) >= {a, c} and b not in work.tris[t2]


@pytest.mark.parametrize("others_may_stay", [False, True])
@pytest.mark.parametrize("name,seed", [("sphere", 1), ("torus", 1)])
def test_undoing_wale_fans_keeps_every_vertex_parity(name, seed, others_may_stay):
    from knitfab.label.direction import _real_fans, _Work, undo_wale_fans

    ed = _repaired_editor(name, seed)
    work = _Work(ed)
    fans = {frozenset(f[:2]) for f in _real_fans(work, range(len(work.tris)))}
    odd = work.odd().copy()
    undone = undo_wale_fans(ed, others_may_stay=others_may_stay)
    assert undone > 0
    _check_editor(ed)
    after = _Work(ed)
    assert np.array_equal(after.odd(), odd)      # a circulation changes no vertex's token count
    left = {frozenset(f[:2]) for f in _real_fans(after, range(len(after.tris)))}
    assert len(left) <= len(fans) - undone


@pytest.mark.parametrize("name,seed", [("sphere", 1), ("torus", 1)])
def test_the_fan_check_on_the_editor_sees_every_fan_of_a_fresh_triangle_set(name, seed):
    from knitfab.label.direction import _may_have_fans, _real_fans, _Work, undo_wale_fans
    from knitfab.label.edges import _separate_two_wale_triangles

    ed = _repaired_editor(name, seed)
    work = _Work(ed)
    assert _real_fans(work, range(len(work.tris)))
    assert _may_have_fans(ed)
    undo_wale_fans(ed)
    _separate_two_wale_triangles(ed)             # no fan left at all
    work = _Work(ed)
    assert not _real_fans(work, range(len(work.tris)))
    assert not _may_have_fans(ed)
    saved = ed.snapshot()
    assert undo_wale_fans(ed) == 0
    assert ed.labels == saved[1] and ed.faces == saved[0]


def test_the_editor_keeps_its_point_caches_with_its_points():
    ed = _Editor(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]), [[0, 1, 3, 2]], [[C, W, C, W]])
    saved = ed.snapshot()
    assert ed.normal((0, 1, 2)) == (0.0, 0.0, 1.0)
    assert ed.point_array().shape == (4, 3)
    m = ed.add_point([0.5, 0.5, 1.0])
    assert m == 4 and ed.point_array()[4].tolist() == [0.5, 0.5, 1.0]
    assert ed.normal((0, 1, 4)) == (0.0, -1.0, 0.5)
    ed.restore(saved)
    assert ed.point_array().shape == (4, 3)
    m = ed.add_point([0.5, 0.5, -2.0])               # the same index, another point
    assert ed.normal((0, 1, m)) == (0.0, 2.0, 0.5)


def test_a_seam_round_the_handle_is_cancelled_by_a_token_circulation(monkeypatch):
    import knitfab.label.edges as E
    from knitfab.label.direction import cancel_seam, seam_walks

    monkeypatch.setattr(E, "_cancel_seams", lambda ed, deadline: {"mismatches": [E._mismatches(ed)[0]] * 2})
    monkeypatch.setattr(E, "RETRY_MISMATCH_SHARE", 1.0)
    res = label(remeshed("torus"), direction_repair=True)
    faces, labels = res.mesh.to_lists()
    ed = _Editor(res.mesh.vertices, faces, labels)
    count, edges = E._mismatches(ed)
    walk, closed = max(seam_walks(edges), key=lambda wc: len(wc[0]))
    assert closed and len(walk) >= 8      # the wale direction turns over round the tube
    assert cancel_seam(ed, walk, closed)
    E._separate_fans(ed, True)
    _check_editor(ed)
    after, _ = E._mismatches(ed)
    assert after < count - len(walk) // 2, (count, after)


@pytest.mark.models
def test_kitten_at_a_thousand_faces_has_at_most_two_percent_mismatches(models_dir):
    # genus 1: the repair's shortest-path pairings left the wale direction turned over round the
    # handle, a 69-edge seam; the seam flows and the fans' circulations: 95 mismatches (9.1 %) -> 9
    stats = _model_directions(models_dir, "kitten.obj", 1000)
    assert stats["mismatches"] <= 0.02 * stats["course_edges"], stats


@pytest.mark.models
def test_block_at_a_thousand_faces_has_at_most_two_percent_mismatches(models_dir):
    # the one-edge seams of separated wale fans, cancelled all at once, were dropped all at once: one of
    # them raised the count from 22 to 32; one at a time (within 1-3 rings) 22 mismatches (2.03 %) -> 12
    stats = _model_directions(models_dir, "block.obj", 1000)
    assert stats["mismatches"] <= 0.02 * stats["course_edges"], stats


def test_short_seams_are_cancelled_by_free_flows_that_turn_their_ends_even():
    import knitfab.label.edges as E
    from knitfab.label.direction import SEAM_MIN_EDGES, _Work, cancel_short_seams, seam_walks

    ed = _repaired_editor("sphere", 3)
    E._separate_fans(ed, True)          # each separation leaves a seam of one edge
    count, edges = E._mismatches(ed)
    short = [(w, c) for w, c in seam_walks(edges) if not c and len(w) - 1 < SEAM_MIN_EDGES]
    odd = int(_Work(ed).odd().sum())
    done = cancel_short_seams(ed, short)
    assert done >= 2
    _check_editor(ed)
    # both ends of each cancelled seam turn even, and no even vertex turns odd
    assert int(_Work(ed).odd().sum()) <= odd - 2 * done
    E._separate_fans(ed, True)
    assert E._mismatches(ed)[0] < count


def test_the_first_short_seam_cancelled_is_the_one_trying_them_in_turn_cancels(monkeypatch):
    import knitfab.label.direction as D
    import knitfab.label.edges as E
    from knitfab.label.direction import SEAM_MIN_EDGES, cancel_first_short_seam, cancel_short_seams, seam_walks

    # flows in the seams' own triangles only, where some have no solution at all
    monkeypatch.setattr(D, "SHORT_SEAM_RINGS", (0,))
    ed = _repaired_editor("sphere", 2)
    E._separate_fans(ed, True)
    _, edges = E._mismatches(ed)
    short = [(w, c) for w, c in seam_walks(edges) if not c and len(w) - 1 < SEAM_MIN_EDGES]
    saved = ed.snapshot()
    results = []
    for walk in short:
        # each on its own, on a fresh triangle set
        ed.restore(saved)
        results.append(ed.alive_lists() if cancel_short_seams(ed, [walk]) else None)
    failing = [w for w, r in zip(short, results) if r is None]
    assert failing and len(failing) < len(short)
    # the ones that fail first: the set they were tried on serves the next
    walks = failing + [w for w, r in zip(short, results) if r is not None]
    ed.restore(saved)
    assert cancel_first_short_seam(ed, walks) == len(failing)
    assert ed.alive_lists() == next(r for r in results if r is not None)
    _check_editor(ed)
    ed.restore(saved)
    before = ed.alive_lists()
    assert cancel_first_short_seam(ed, failing) is None and ed.alive_lists() == before


@pytest.mark.models
def test_sword_at_four_thousand_faces_has_at_most_one_percent_mismatches(models_dir):
    # two odd vertices on one wale edge, each holding one token: the flow along their 66-edge seam has
    # no solution (both ends must take two tokens); a free flow between them from a vertex holding
    # four does it: 80 mismatches (2.1 %) -> 16
    stats = _model_directions(models_dir, "sword.obj", 4000)
    assert stats["mismatches"] <= 0.01 * stats["course_edges"], stats


@pytest.mark.parametrize("share,retried", [(-1.0, True), (1.0, False)])
def test_direction_passes_run_again_with_the_other_fan_rule_and_keep_the_fewer_mismatches(
        monkeypatch, share, retried):
    import knitfab.label.edges as E

    monkeypatch.setattr(E, "RETRY_MISMATCH_SHARE", share)
    mesh = remeshed("torus", 1)
    res = label(mesh, direction_repair=True)
    check_labelled(res.mesh, mesh)
    seams = res.stats["edges"]["seams"]
    retry = seams["retry"]
    assert ("kept" in retry) == retried
    if retried:
        first, second = retry["mismatches"]
        assert retry["kept"] == ("first" if second >= first else "second")
    # the labels kept are those the seam pass counted last, whichever run made them
    assert assign_directions(res.mesh).stats["mismatches"] == seams["mismatches"][1] == min(retry["mismatches"])


def _labels_of(res) -> tuple:
    m = res.mesh
    return m.face_offsets.tolist(), m.face_vertices.tolist(), m.halfedge_label.tolist()


@pytest.mark.skipif(not __import__("knitfab.label.edges", fromlist=["_may_fork"])._may_fork(),
                    reason="needs fork and two CPUs")
def test_the_other_fan_rule_beside_gives_the_labels_it_gives_after_the_first(monkeypatch):
    import multiprocessing as mp

    import knitfab.label.edges as E

    monkeypatch.setattr(E, "RETRY_MISMATCH_SHARE", -1.0)
    mesh = remeshed("torus", 1)
    beside = label(mesh, direction_repair=True)
    assert beside.stats["edges"]["seams"]["retry"]["beside"] is True
    monkeypatch.setattr(E, "OTHER_RULE_BESIDE", False)
    after = label(mesh, direction_repair=True)
    assert after.stats["edges"]["seams"]["retry"]["beside"] is False
    assert _labels_of(beside) == _labels_of(after)
    assert not mp.active_children()

    # a process that fails: the passes run here instead, with the same labels
    monkeypatch.setattr(E, "OTHER_RULE_BESIDE", True)
    parent, passes = __import__("os").getpid(), E._direction_passes

    def failing(ed, *a, **k):
        if __import__("os").getpid() != parent:
            raise RuntimeError("no")
        return passes(ed, *a, **k)

    monkeypatch.setattr(E, "_direction_passes", failing)
    fallback = label(mesh, direction_repair=True)
    assert fallback.stats["edges"]["seams"]["retry"]["beside"] is False
    assert _labels_of(fallback) == _labels_of(after)

    # no retry: the process is stopped, nothing left running
    monkeypatch.setattr(E, "RETRY_MISMATCH_SHARE", 1.0)
    label(mesh, direction_repair=True)
    assert not mp.active_children()


_KILLED_PARENT = """
import os, sys, time
sys.path[:0] = {paths!r}
import knitfab.label.edges as E
from knitfab.label import label
from test_label import remeshed

parent, passes, start = os.getpid(), E._direction_passes, E._OtherRuleBeside.__init__

def slow(ed, *a, **k):
    if os.getpid() == parent:
        time.sleep(600)             # the first rule's passes: killed in here
    else:
        time.sleep(120)             # the other's: must not outlive the parent
    return passes(ed, *a, **k)

def started(self, *a, **k):
    start(self, *a, **k)
    print(self._process.pid, flush=True)

E._direction_passes, E._OtherRuleBeside.__init__ = slow, started
label(remeshed("sphere", 1), direction_repair=True)
"""


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(")")[-1].split()[0] in ("Z", "X")   # a zombie nobody reaps is gone too
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not __import__("knitfab.label.edges", fromlist=["_may_fork"])._may_fork()
                    or not __import__("os").path.isdir("/proc"), reason="needs fork, two CPUs and /proc")
def test_the_other_fan_rule_process_ends_with_a_killed_run():
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    here = Path(__file__).resolve().parent
    paths = [str(here), str(here.parent), str(here.parent.parent)]
    run = subprocess.Popen([sys.executable, "-c", _KILLED_PARENT.format(paths=paths)], stdout=subprocess.PIPE,
                           text=True)
    try:
        child = int(run.stdout.readline())
    finally:
        run.send_signal(signal.SIGKILL)
        run.wait()
    for _ in range(100):
        if _gone(child):
            break
        time.sleep(0.1)
    assert _gone(child)


@pytest.mark.parametrize("share", [-1.0, 1.0])
def test_labelling_reports_its_progress_in_order(monkeypatch, share):
    import knitfab.label.edges as E
    from knitfab.stitchmesh.stage import stitch_mesh

    monkeypatch.setattr(E, "RETRY_MISMATCH_SHARE", share)
    said = []
    stitch_mesh(remeshed("torus", 1), progress=lambda fraction, message: said.append((fraction, message)))
    fractions = [f for f, _ in said]
    assert fractions == sorted(fractions) and 0.0 <= fractions[0] and fractions[-1] == 1.0
    messages = [m for _, m in said]
    assert messages[0] == "labelling half-edges" and "settling disagreeing edges" in messages
    assert any(m == "repairing wale directions (round 1)" for m in messages)
    assert any(m == "cancelling mismatch seams" for m in messages)
    # the second run of the passes says so (share -1: always), and stays below the knitting directions
    retried = [f for f, m in said if m.startswith("again with the other fan rule: ")]
    assert bool(retried) == (share < 0) and all(f < 0.7 for f in retried)
