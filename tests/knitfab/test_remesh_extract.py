"""The extraction pieces of the remesh stage on small hand-made meshes."""

from __future__ import annotations

import numpy as np

from conftest import sphere, torus
from knitfab import topology
from knitfab.mesh import PolyMesh, TriMesh
from knitfab.remesh import RemeshOptions, remesh
from knitfab.remesh.extract import (cluster_vertices, collapse_quad_diagonals, improve_valence,
                                    output_triangles, pair_triangles_along_rows)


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
