"""The extraction pieces of the remesh stage on small hand-made meshes."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import sphere, torus
from knitfab import topology
from knitfab.mesh import PolyMesh, TriMesh
from knitfab.remesh import RemeshOptions, remesh
from knitfab.remesh.extract import (cluster_vertices, collapse_quad_diagonals, collapse_short_edges, improve_valence,
                                    output_triangles, pair_triangles_along_rows, remove_doublets, untangle_folds)


def _poly(vertices, quads, tri) -> PolyMesh:
    faces = [list(f) for f in np.asarray(quads).tolist()] + [list(f) for f in np.asarray(tri).tolist()]
    return PolyMesh.from_faces(vertices, faces)


def _deviation_sum(mesh: PolyMesh) -> int:
    topo = topology.edge_topology(mesh)
    valence = np.bincount(topo.edges.ravel(), minlength=mesh.n_vertices)
    interior = np.ones(mesh.n_vertices, dtype=bool)
    interior[topo.edges[topo.edge_count == 1].ravel()] = False
    used = np.zeros(mesh.n_vertices, dtype=bool)
    used[mesh.face_vertices] = True
    return int(np.abs(valence - 4)[interior & used].sum())


def _valid(mesh: PolyMesh):
    topo = topology.edge_topology(mesh)
    assert len(topology.non_manifold_edges(mesh, topo)) == 0
    assert len(topology.non_manifold_vertices(mesh, topo)) == 0
    assert len(topology.orientation_conflicts(mesh, topo)) == 0


def test_guards_keep_the_topology_even_when_everything_would_collapse():
    # every edge marked "collapse": a naive union would crush the torus to a point
    mesh = TriMesh(*torus(24, 12))
    edges = topology.edge_topology(mesh).edges.astype(np.int64)
    label, n_split = cluster_vertices(mesh, edges, np.ones(len(edges), dtype=bool))
    assert n_split > 0
    tri, _ = output_triangles(mesh.faces.astype(np.int64), label)
    out = PolyMesh(np.zeros((label.max() + 1, 3)), np.arange(0, 3 * len(tri) + 1, 3), tri.ravel())
    _valid(out)
    assert topology.summarize(out) == topology.summarize(mesh.as_poly())


def test_clusters_collapse_where_the_guards_allow():
    # collapsing pairs of neighbours on a fine sphere keeps a sphere with fewer vertices
    mesh = TriMesh(*sphere(3))
    edges = topology.edge_topology(mesh).edges.astype(np.int64)
    collapse = np.zeros(len(edges), dtype=bool)
    taken = np.zeros(mesh.n_vertices, dtype=bool)
    for k, (a, b) in enumerate(edges.tolist()):
        if not taken[a] and not taken[b]:
            collapse[k] = taken[a] = taken[b] = True
    label, _ = cluster_vertices(mesh, edges, collapse)
    assert label.max() + 1 < 0.7 * mesh.n_vertices
    tri, _ = output_triangles(mesh.faces.astype(np.int64), label)
    out = PolyMesh(np.zeros((label.max() + 1, 3)), np.arange(0, 3 * len(tri) + 1, 3), tri.ravel())
    _valid(out)
    assert topology.summarize(out).genus == 0


def _strip(k: int):
    """A row of k unit quads between two triangles, in the plane: rails L (y=0), R (y=1)."""
    left = [(i, 0.0, 0.0) for i in range(k + 1)]
    right = [(i, 1.0, 0.0) for i in range(k + 1)]
    vertices = np.array(left + right + [(-0.8, 0.5, 0.0), (k + 0.8, 0.5, 0.0)])
    L = list(range(k + 1))
    R = [k + 1 + i for i in range(k + 1)]
    a, b = 2 * k + 2, 2 * k + 3
    quads = [[L[i], L[i + 1], R[i + 1], R[i]] for i in range(k)]
    tri = [[L[0], R[0], a], [L[k], b, R[k]]]
    return vertices, np.array(quads), np.array(tri)


def test_row_pairing_recuts_a_strip_into_quads():
    for k in (1, 3, 6):
        vertices, quads, tri = _strip(k)
        before = _poly(vertices, quads, tri)
        q, t, n = pair_triangles_along_rows(vertices, quads, tri, max_quads=8, max_angle_deviation=70.0,
                                            boundary=np.ones(len(vertices), dtype=bool))
        assert n == 1 and len(t) == 0 and len(q) == k + 1
        after = _poly(vertices, q, t)
        _valid(after)
        assert topology.summarize(after) == topology.summarize(before)
        assert abs(after.area() - before.area()) < 1e-9


def test_row_pairing_respects_the_strip_length_and_angles():
    vertices, quads, tri = _strip(5)
    q, t, n = pair_triangles_along_rows(vertices, quads, tri, max_quads=4,
                                        boundary=np.ones(len(vertices), dtype=bool))
    assert n == 0 and len(t) == 2
    q, t, n = pair_triangles_along_rows(vertices, quads, tri, max_quads=8, max_angle_deviation=5.0,
                                        boundary=np.ones(len(vertices), dtype=bool))
    assert n == 0 and len(t) == 2


def _remeshed_sphere():
    mesh = TriMesh(*sphere(4, radius=20.0))
    h = np.sqrt(mesh.area() / 500)
    out = remesh(mesh, RemeshOptions(target_edge=h, smoothing_iterations=0)).mesh
    sizes = out.face_sizes()
    faces = out.faces()
    quads = np.array([f for f, s in zip(faces, sizes) if s == 4])
    tri = np.array([f for f, s in zip(faces, sizes) if s == 3])
    return out, quads, tri


def test_edge_rotation_and_diagonal_collapse_never_raise_the_valence_deviation():
    out, quads, tri = _remeshed_sphere()
    boundary = np.zeros(out.n_vertices, dtype=bool)
    before = _poly(out.vertices, quads, tri)
    q, t, _ = improve_valence(out.vertices, quads, tri, boundary)
    rotated = _poly(out.vertices, q, t)
    _valid(rotated)
    assert rotated.n_faces == before.n_faces and len(t) == len(tri)
    assert _deviation_sum(rotated) <= _deviation_sum(before)
    v, q2, t2, merged = collapse_quad_diagonals(out.vertices, q, t, boundary)
    collapsed = _poly(v, q2, t2)
    _valid(collapsed)
    assert collapsed.n_faces == rotated.n_faces - len(merged)
    assert _deviation_sum(collapsed) <= _deviation_sum(rotated)
    assert topology.summarize(collapsed).genus == 0


def _grid(n: int):
    """An n x n grid of unit quads in the plane z = 0."""
    xy = np.array([(i, j, 0.0) for j in range(n + 1) for i in range(n + 1)], dtype=np.float64)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.array([[idx[j, i], idx[j, i + 1], idx[j + 1, i + 1], idx[j + 1, i]]
                      for j in range(n) for i in range(n)])
    return xy, quads


def _with_doublet(lift: float):
    """A 4 x 4 grid whose middle-left quad holds a valence-2 vertex joined to two opposite corners."""
    vertices, quads = _grid(4)
    target = 5  # quad (i=1, j=1): corners 6, 7, 12, 11
    a, x, b, y = quads[target]
    v = len(vertices)
    vertices = np.vstack([vertices, vertices[[a, b]].mean(axis=0) + [0.0, 0.0, lift]])
    quads = np.vstack([np.delete(quads, target, axis=0), [[v, a, x, b], [v, b, y, a]]])
    return vertices, quads


def test_doublets_dissolve_into_the_quad_they_split():
    from knitfab.remesh.extract import remove_doublets

    vertices, quads = _with_doublet(0.0)
    boundary = np.zeros(len(vertices), dtype=bool)
    boundary[[i for i in range(25) if i % 5 in (0, 4) or i // 5 in (0, 4)]] = True
    before = _poly(vertices, quads, np.zeros((0, 3), dtype=np.int64))
    q, t, n = remove_doublets(vertices, quads, np.zeros((0, 3), dtype=np.int64), boundary, max_distance=0.2)
    after = _poly(vertices, q, t)
    _valid(after)
    assert n == 1 and len(q) == 16 and len(t) == 0
    assert len(vertices) - 1 not in set(q.ravel().tolist())
    assert _deviation_sum(after) < _deviation_sum(before)
    assert abs(after.area() - 16.0) < 1e-9


def test_a_doublet_holding_up_a_tip_stays():
    from knitfab.remesh.extract import remove_doublets

    vertices, quads = _with_doublet(1.0)
    boundary = np.zeros(len(vertices), dtype=bool)
    boundary[[i for i in range(25) if i % 5 in (0, 4) or i // 5 in (0, 4)]] = True
    q, t, n = remove_doublets(vertices, quads, np.zeros((0, 3), dtype=np.int64), boundary, max_distance=0.2)
    assert n == 0 and len(q) == len(quads)


def _grid_boundary():
    boundary = np.zeros(25, dtype=bool)
    boundary[[i for i in range(25) if i % 5 in (0, 4) or i // 5 in (0, 4)]] = True
    return boundary


def _with_doublet_beside_a_triangle(v_at):
    """The 4 x 4 grid with its quad (6, 7, 12, 11) cut along 6-12 into a triangle and, where the
    other triangle was, a triangle (6, 12, v) and a quad (v, 12, 11, 6) around a valence-2 vertex v."""
    vertices, quads = _grid(4)
    v = len(vertices)
    vertices = np.vstack([vertices, v_at])
    quads = np.vstack([np.delete(quads, 5, axis=0), [[v, 12, 11, 6]]])
    return vertices, quads, np.array([[6, 7, 12], [6, 12, v]])


def test_a_doublet_beside_a_triangle_dissolves_when_it_lies_on_the_face_or_folds_over_it():
    for v_at, gone in (([1.4, 1.6, 0.05], True),     # inside, just off the plane
                       ([1.6, 1.4, 0.0], True),      # across the diagonal: the two faces fold over each other
                       ([1.4, 1.6, 1.0], False)):    # standing up: a tip
        vertices, quads, tri = _with_doublet_beside_a_triangle(v_at)
        boundary = np.r_[_grid_boundary(), False]
        q, t, n = remove_doublets(vertices, quads, tri, boundary, max_distance=0.2)
        assert (n == 1) == gone, v_at
        if gone:
            after = _poly(vertices, q, t)
            _valid(after)
            assert len(q) == 15 and sorted(map(sorted, t.tolist())) == [[6, 7, 12], [6, 11, 12]]
            assert abs(after.area() - 16.0) < 1e-9


def test_short_edges_collapse_keeping_a_manifold():
    vertices, quads = _grid(4)
    vertices[12] = [2.95, 2.0, 0.0]      # the middle vertex next to its right neighbour (13)
    vertices[7] = [2.0, 0.1, 0.0]        # an interior vertex next to the boundary (2)
    vertices[1] = [1.9, 0.0, 0.0]        # two boundary vertices: they stay
    no_tri = np.zeros((0, 3), dtype=np.int64)
    moved, q, t, merged = collapse_short_edges(vertices, quads, no_tri, _grid_boundary(), min_length=0.25)
    assert sorted(map(tuple, merged.tolist())) == [(2, 7), (12, 13)]
    after = _poly(moved, q, t)
    _valid(after)
    # each collapse turns the two quads on its edge into triangles
    assert (len(q), len(t)) == (12, 4)
    assert np.allclose(moved[12], [2.975, 2.0, 0.0]) and np.allclose(moved[2], [2.0, 0.0, 0.0])
    assert abs(after.area() - 16.0) < 1e-9
    used = set(q.ravel().tolist()) | set(t.ravel().tolist())
    assert 13 not in used and 7 not in used and {1, 2} <= used
    # nothing shorter: nothing changes
    same, q2, t2, none = collapse_short_edges(vertices, quads, no_tri, _grid_boundary(), min_length=0.04)
    assert len(none) == 0 and len(q2) == 16 and np.array_equal(same, vertices)


def test_a_short_edge_that_is_also_a_quad_diagonal_collapses_with_the_quad_pinched_away():
    # the elephant at 1,000 faces (in target edges, around the short edge): b lies 0.019 from a, and
    # ab is an edge of two triangles and the diagonal of the quad (p, b, d, a): a fold that the
    # subdivision made into stitches a fifth of a stitch across
    a, b, d, p, q, r = range(6)
    vertices = np.array([[0.0, 0.0, 0.0], [0.011, 0.014, -0.006], [-0.127, -0.165, 0.076],
                         [0.023, 0.458, -0.376], [1.142, -0.504, 0.056], [0.997, 0.341, -0.202]])
    quads = np.array([[p, b, d, a], [r, q, b, p]])
    tri = np.array([[p, a, q], [d, b, a], [a, b, q]])
    _valid(_poly(vertices, quads, tri))
    boundary = np.array([False, False, False, True, True, True])
    moved, q2, t2, merged = collapse_short_edges(vertices, quads, tri, boundary, min_length=0.15)
    assert len(merged) == 1 and set(merged[0].tolist()) == {a, b}
    keep = int(merged[0, 0])
    after = _poly(moved, q2, t2)
    _valid(after)
    # the pinched quad and the two triangles on ab are gone, d with them; what is left is the quad
    # (r, q, keep, p) and the triangle (p, keep, q) that closes the tip
    assert sorted(map(sorted, q2.tolist())) == [sorted([r, q, keep, p])]
    assert sorted(map(sorted, t2.tolist())) == [sorted([p, keep, q])]
    assert np.allclose(moved[keep], 0.5 * (vertices[a] + vertices[b]))


def test_a_short_edge_whose_ends_share_another_neighbour_stays():
    # a and b, 0.1 apart, both joined to c across the triangle (a, b, c) that d splits in three:
    # collapsing ab would lay (b, c, d) onto (c, a, d)
    a, b, d, c, p0, p1, p2, p3 = range(8)
    vertices = np.array([[0, 0, 0], [0.1, 0, 0], [0.05, 0.3, 0], [0.05, 1, 0],
                         [-1, -1, 0], [1.1, -1, 0], [1.1, 2, 0], [-1, 2, 0]], dtype=np.float64)
    tri = np.array([[a, b, d], [b, c, d], [c, a, d], [p0, p1, b], [p0, b, a], [p1, p2, c], [p1, c, b],
                    [p2, p3, c], [p3, a, c], [p3, p0, a]])
    _valid(_poly(vertices, np.zeros((0, 4), dtype=np.int64), tri))
    boundary = np.array([False] * 4 + [True] * 4)
    _, q, t, merged = collapse_short_edges(vertices, np.zeros((0, 4), dtype=np.int64), tri, boundary, min_length=0.25)
    assert len(merged) == 0 and len(t) == len(tri)


def test_a_vertex_beyond_its_neighbours_is_brought_back_and_its_faces_unfold():
    from knitfab.geometry import SurfaceProjector

    vertices, quads = _grid(4)
    plane = TriMesh(vertices.copy(), np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]))
    folded = vertices.copy()
    folded[12] = [3.6, 2.5, 0.0]          # the middle vertex pushed past its right neighbour
    mesh = _poly(folded, quads, np.zeros((0, 3), dtype=np.int64))
    assert (mesh.area_vectors()[:, 2] < 0).sum() == 1
    up = np.tile([0.0, 0.0, 1.0], (25, 1))
    hint = np.arange(25)
    out, (before, after) = untangle_folds(mesh, SurfaceProjector(plane), _grid_boundary(), hint, up)
    assert (before, after) == (1, 0)
    assert (mesh.area_vectors(out)[:, 2] > 0).all() and np.allclose(out[:, 2], 0.0)
    assert np.linalg.norm(out[12] - [2.0, 2.0, 0.0]) < 0.5
    assert np.array_equal(out[_grid_boundary()], vertices[_grid_boundary()])
    # a mesh with nothing folded is left as it is
    same, counts = untangle_folds(_poly(vertices, quads, np.zeros((0, 3), dtype=np.int64)), SurfaceProjector(plane),
                                  _grid_boundary(), hint, up)
    assert counts == (0, 0) and np.array_equal(same, vertices)


def test_unfolding_never_uncovers_the_input():
    from knitfab.geometry import SurfaceProjector

    vertices, quads = _grid(4)
    plane = TriMesh(vertices.copy(), np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]))
    folded = vertices.copy()
    folded[12] = [3.6, 2.5, 0.0]
    mesh = _poly(folded, quads, np.zeros((0, 3), dtype=np.int64))
    up = np.tile([0.0, 0.0, 1.0], (25, 1))
    # an input point that only the folded vertex comes within 0.3 of (a ridge it holds up): it stays
    ridge = np.array([[3.6, 2.5, 0.0]])
    out, counts = untangle_folds(mesh, SurfaceProjector(plane), _grid_boundary(), np.arange(25), up,
                                 cover=(ridge, 0.3))
    assert counts == (1, 1) and np.array_equal(out, folded)
    # one that the vertex's neighbours cover too does not hold it
    out, counts = untangle_folds(mesh, SurfaceProjector(plane), _grid_boundary(), np.arange(25), up,
                                 cover=(np.array([[3.0, 2.0, 0.0]]), 0.3))
    assert counts == (1, 0)


@pytest.mark.parametrize("radius", [0.03, 0.2, 0.9])
def test_pairs_within_finds_every_pair_a_brute_force_finds(radius):
    from knitfab.geometry import pairs_within

    rng = np.random.default_rng(7)
    a, b = rng.random((200, 3)), rng.random((300, 3)) * [1.0, 1.0, 0.1]
    ia, ib, d2 = pairs_within(a, b, radius)
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    want = set(zip(*np.nonzero(d <= radius)))
    assert set(zip(ia.tolist(), ib.tolist())) == want and len(ia) == len(want)
    assert np.all(np.diff(ia) >= 0)
    assert np.allclose(np.sqrt(d2), d[ia, ib])
    empty = pairs_within(a[:0], b, radius)
    assert all(len(x) == 0 for x in empty)


def test_merging_through_a_quad_makes_no_long_edge():
    from knitfab.remesh.extract import merge_triangles_through_quads

    # a unit quad with a triangle on its left and one on its right: the hexagon's
    # splits into two quads all need a new edge at least sqrt(1.25) long
    vertices = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (-0.6, 0.5, 0), (1.6, 0.5, 0)], dtype=float)
    quads = np.array([[0, 1, 2, 3]])
    tri = np.array([[0, 3, 4], [1, 5, 2]])
    q, t = merge_triangles_through_quads(vertices, quads, tri, max_angle_deviation=60.0)
    assert len(q) == 2 and len(t) == 0
    _valid(_poly(vertices, q, t))
    q, t = merge_triangles_through_quads(vertices, quads, tri, max_angle_deviation=60.0, max_length=1.0)
    assert len(q) == 1 and len(t) == 2


def test_path_pairing_walks_a_triangle_along_a_row_to_another():
    from knitfab.remesh.extract import pair_triangles_along_paths

    for k in (1, 3, 5):
        vertices, quads, tri = _strip(k)
        before = _poly(vertices, quads, tri)
        q, t, n = pair_triangles_along_paths(vertices, quads, tri, np.ones(len(vertices), dtype=bool),
                                             max_quads=5, max_angle_deviation=70.0)
        assert n == 1 and len(t) == 0 and len(q) == k + 1
        after = _poly(vertices, q, t)
        _valid(after)
        assert topology.summarize(after) == topology.summarize(before)
        assert abs(after.area() - before.area()) < 1e-9
    vertices, quads, tri = _strip(6)
    q, t, n = pair_triangles_along_paths(vertices, quads, tri, np.ones(len(vertices), dtype=bool),
                                         max_quads=5, max_angle_deviation=70.0)
    assert n == 0 and len(t) == 2


def test_path_pairing_never_raises_the_valence_deviation_or_the_irregular_count(monkeypatch):
    import knitfab.remesh.driver as driver
    from knitfab.metrics import irregular_vertices
    from knitfab.remesh.extract import pair_triangles_along_paths

    monkeypatch.setattr(driver, "PATH_PAIRING_QUADS", 0)  # the remesh leaves its pairs for this test
    out, quads, tri = _remeshed_sphere()
    boundary = np.zeros(out.n_vertices, dtype=bool)
    before = _poly(out.vertices, quads, tri)
    q, t, n = pair_triangles_along_paths(out.vertices, quads, tri, boundary, max_quads=5)
    after = _poly(out.vertices, q, t)
    _valid(after)
    assert n > 0
    assert len(t) == len(tri) - 2 * n and after.n_faces == before.n_faces - n
    assert _deviation_sum(after) <= _deviation_sum(before)
    assert irregular_vertices(after) <= irregular_vertices(before)
    assert topology.summarize(after) == topology.summarize(before)


def test_path_pairing_turns_a_corner():
    from knitfab.remesh.extract import pair_triangles_along_paths

    # an L of three unit quads, a triangle on the free left side of the first
    # and one on the top of the last: the path turns at the middle quad
    index = {}

    def v(x, y):
        return index.setdefault((x, y), len(index))

    quads = np.array([[v(0, 0), v(1, 0), v(1, 1), v(0, 1)], [v(1, 0), v(2, 0), v(2, 1), v(1, 1)],
                      [v(1, 1), v(2, 1), v(2, 2), v(1, 2)]])
    tri = np.array([[v(0, 0), v(0, 1), v(-0.8, 0.5)], [v(1, 2), v(2, 2), v(1.5, 2.8)]])
    vertices = np.array([(x, y, 0.0) for x, y in sorted(index, key=index.get)])
    free = np.ones(len(vertices), dtype=bool)
    q, t, n = pair_triangles_along_paths(vertices, quads, tri, free, max_quads=5, max_angle_deviation=60.0)
    assert n == 1 and len(q) == 4 and len(t) == 0
    after = _poly(vertices, q, t)
    _valid(after)
    assert abs(after.area() - _poly(vertices, quads, tri).area()) < 1e-9
    # too strict a shape bound: nothing changes
    q, t, n = pair_triangles_along_paths(vertices, quads, tri, free, max_quads=5, max_angle_deviation=45.0)
    assert n == 0 and len(t) == 2


def test_a_tip_no_output_vertex_reaches_gets_one():
    from knitfab.remesh.driver import _keep_tips

    # two clusters along a spike: cluster 1's vertex sits at its middle, its tip at x = 3
    points = np.array([(0.0, 0, 0), (0.5, 0, 0), (1.5, 0, 0), (2.2, 0, 0), (3.0, 0, 0)])
    label = np.array([0, 0, 1, 1, 1])
    positions = np.array([(0.25, 0, 0), (1.8, 0, 0)])
    none = np.zeros(2, dtype=bool)
    moved, n = _keep_tips(positions, label, points, none, reach=0.9)
    assert n == 1 and np.allclose(moved[1], (3.0, 0, 0)) and np.allclose(moved[0], positions[0])
    # within reach of a vertex: nothing moves
    kept, n = _keep_tips(positions, label, points, none, reach=1.5)
    assert n == 0 and np.array_equal(kept, positions)
    # a boundary cluster keeps its projection
    kept, n = _keep_tips(positions, label, points, np.array([False, True]), reach=0.9)
    assert n == 0
