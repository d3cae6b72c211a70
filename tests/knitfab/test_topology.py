import numpy as np
import pytest

from knitfab import topology
from knitfab.mesh import PolyMesh, TriMesh


@pytest.mark.parametrize("name, components, loops, genus", [
    ("sphere", 1, 0, 0.0),
    ("torus", 1, 0, 1.0),
    ("open_cylinder", 1, 2, 0.0),
    ("plane_patch", 1, 1, 0.0),
    ("genus2", 1, 0, 2.0),
])
def test_summarize(shapes, name, components, loops, genus):
    summary = topology.summarize(TriMesh(*getattr(shapes, name)()))
    assert (summary.n_components, summary.n_boundary_loops, summary.genus) == (components, loops, genus)


def test_summarize_sums_over_components(shapes):
    mesh = TriMesh(*shapes.merge(shapes.torus(), shapes.genus2(), shapes.plane_patch()))
    summary = topology.summarize(mesh)
    assert (summary.n_components, summary.n_boundary_loops, summary.genus) == (3, 1, 3.0)


def test_edge_topology_counts(shapes):
    vertices, faces = shapes.plane_patch(4)
    topo = topology.edge_topology(TriMesh(vertices, faces))
    # a 4 x 4 grid of split squares: 40 grid edges + 16 diagonals, 16 on the boundary
    assert len(topo.edges) == 56
    assert np.sum(topo.edge_count == 1) == 16 and np.sum(topo.edge_count == 2) == 40
    assert np.all(topo.edges[:, 0] < topo.edges[:, 1])


def test_boundary_loops_follow_the_boundary(shapes):
    vertices, faces = shapes.open_cylinder(n_around=12, n_up=3)
    loops = topology.boundary_loops(TriMesh(vertices, faces))
    assert sorted(len(loop) for loop in loops) == [12, 12]
    for loop in loops:
        z = vertices[loop, 2]
        assert np.ptp(z) == 0  # each loop is one rim


def test_non_manifold_edge_and_vertex(shapes):
    fins = TriMesh(*shapes.fins())
    bad = topology.non_manifold_edges(fins)
    assert len(bad) == 1
    np.testing.assert_array_equal(topology.edge_topology(fins).edges[bad[0]], [0, 1])
    hourglass = TriMesh(*shapes.hourglass())
    bad_vertex = topology.non_manifold_vertices(hourglass)
    np.testing.assert_array_equal(hourglass.vertices[bad_vertex], [[10, 10, 10]])
    assert len(topology.non_manifold_vertices(TriMesh(*shapes.torus()))) == 0


def test_orient_faces_repairs_flips(shapes):
    vertices, faces = shapes.sphere(2)
    flipped = faces.copy()
    flipped[::7] = flipped[::7, ::-1]
    mesh = TriMesh(vertices, flipped)
    assert len(topology.orientation_conflicts(mesh)) > 0
    flip, orientable = topology.orient_faces(mesh)
    assert orientable
    repaired = np.where(flip[:, None], flipped[:, ::-1], flipped)
    assert len(topology.orientation_conflicts(TriMesh(vertices, repaired))) == 0


def test_moebius_is_not_orientable(shapes):
    _, orientable = topology.orient_faces(TriMesh(*shapes.moebius()))
    assert not orientable


def test_face_components_of_poly_mesh():
    vertices = np.zeros((8, 3))
    mesh = PolyMesh.from_faces(vertices, [[0, 1, 2, 3], [2, 3, 4], [5, 6, 7]])
    n, label = topology.face_components(mesh)
    assert n == 2
    np.testing.assert_array_equal(label, [0, 0, 1])
