import numpy as np
import pytest

from knitfab import topology
from knitfab.errors import InvalidInputError
from knitfab.mesh import PolyMesh, TriMesh
from knitfab.validate import clean_and_validate, fill_holes, split_components, triangulate_polygons


def signed_volume(mesh: TriMesh) -> float:
    p = mesh.vertices[mesh.faces]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6)


def assert_valid(mesh: TriMesh):
    assert len(topology.non_manifold_edges(mesh)) == 0
    assert len(topology.non_manifold_vertices(mesh)) == 0
    assert len(topology.orientation_conflicts(mesh)) == 0


@pytest.mark.parametrize("name", ["sphere", "torus", "open_cylinder", "plane_patch", "genus2"])
def test_clean_mesh_passes_unchanged(shapes, name):
    vertices, faces = getattr(shapes, name)()
    mesh, warnings = clean_and_validate(vertices, faces, source="m.obj")
    assert warnings == []
    np.testing.assert_array_equal(mesh.vertices, vertices)
    np.testing.assert_array_equal(mesh.faces, faces)


def test_no_faces():
    with pytest.raises(InvalidInputError, match=r"^m\.obj: no faces \(read 3 vertices and no face\)$"):
        clean_and_validate(np.zeros((3, 3)), np.zeros((0, 3), int), source="m.obj")


def test_missing_vertex_index(shapes):
    vertices, faces = shapes.sphere(1)
    faces = faces.copy()
    faces[5, 1] = len(vertices) + 7
    with pytest.raises(InvalidInputError, match=r"m\.obj: 1 face refers to missing vertices, e\.g\. triangle 6 "
                                                r"uses vertex index 49, but there are 42 vertices"):
        clean_and_validate(vertices, faces, source="m.obj")


def test_nan_coordinates_name_count_and_index(shapes):
    vertices, faces = shapes.sphere(1)
    vertices = vertices.copy()
    vertices[[4, 9], 2] = [np.nan, np.inf]
    with pytest.raises(InvalidInputError, match=r"^m\.obj: 2 vertices have NaN or infinite coordinates, "
                                                r"e\.g\. vertex 5 \(counting from 1"):
        clean_and_validate(vertices, faces, source="m.obj")


def test_unused_nan_vertex_is_dropped_with_a_warning(shapes):
    vertices, faces = shapes.sphere(1)
    vertices = np.vstack([vertices, [np.nan, 0, 0]])
    mesh, warnings = clean_and_validate(vertices, faces, source="m.obj")
    assert mesh.n_vertices == len(vertices) - 1
    assert warnings == ["dropped 1 vertex that no face uses"]


def test_zero_area():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float)
    faces = np.array([[0, 1, 2], [1, 2, 3]])
    with pytest.raises(InvalidInputError, match=r"^m\.obj: the surface has zero area \(all 2 faces are degenerate\)$"):
        clean_and_validate(vertices, faces, source="m.obj")


def test_all_vertices_in_one_point():
    with pytest.raises(InvalidInputError, match="zero area"):
        clean_and_validate(np.ones((3, 3)), np.array([[0, 1, 2]]), source="m.obj")


def test_triangle_soup_is_welded_silently(shapes):
    vertices, faces = shapes.sphere(2)
    soup = vertices[faces].reshape(-1, 3)
    mesh, warnings = clean_and_validate(soup, np.arange(len(soup)).reshape(-1, 3), source="m.stl")
    assert warnings == []
    assert (mesh.n_vertices, mesh.n_faces) == (len(vertices), len(faces))
    assert topology.summarize(mesh).genus == 0 and topology.summarize(mesh).n_boundary_loops == 0


def test_near_duplicates_are_welded_with_a_warning(shapes):
    vertices, faces = shapes.open_cylinder()
    # duplicate the seam column (as an exporter with UV seams does), off by far less than the tolerance
    seam = np.flatnonzero(np.abs(np.arctan2(vertices[:, 1], vertices[:, 0])) < 1e-9)
    copies = vertices[seam] + 1e-12
    new_index = np.arange(len(vertices))
    new_index[seam] = len(vertices) + np.arange(len(seam))
    corner_x = vertices[faces][..., 1]
    # faces on the negative-y side of the seam use the copies
    use_copy = (corner_x.mean(axis=1) < 0)[:, None] & np.isin(faces, seam)
    faces = np.where(use_copy, new_index[faces], faces)
    mesh, warnings = clean_and_validate(np.vstack([vertices, copies]), faces, source="m.obj")
    assert warnings == [f"merged {len(seam)} duplicate vertices (coincident within 1e-09 of the model size)"]
    assert mesh.n_vertices == len(vertices)
    assert topology.summarize(mesh).n_boundary_loops == 2


def test_collapsed_edge_is_welded_and_its_faces_dropped(shapes):
    # like block.obj: two coincident vertices joined by an edge, its two faces of zero area
    vertices, faces = shapes.sphere(2)
    edge = faces[0, :2]
    vertices = vertices.copy()
    vertices[edge[1]] = vertices[edge[0]]
    mesh, warnings = clean_and_validate(vertices, faces, source="m.obj")
    assert (mesh.n_vertices, mesh.n_faces) == (len(vertices) - 1, len(faces) - 2)
    assert warnings[0].startswith("merged 1 duplicate vertex")
    assert warnings[1].startswith("dropped 2 degenerate faces")
    assert_valid(mesh)
    assert topology.summarize(mesh).genus == 0


def test_coincident_corners_of_closed_parts_are_kept_apart(shapes):
    # two closed cubes touching at a corner, each with its own vertex there: a valid two-part model
    a = shapes.voxel_surface([(0, 0, 0)])
    b = shapes.voxel_surface([(1, 1, 1)])
    vertices, faces = shapes.merge(a, b)
    mesh, warnings = clean_and_validate(vertices, faces, source="m.obj")
    assert mesh.n_vertices == 16
    assert len(warnings) == 1 and warnings[0].startswith("kept 1 set of coincident vertices apart, e.g. at (10, 10, 10)")
    assert len(split_components(mesh)) == 2


def test_shared_corner_vertex_is_split_one_copy_per_part(shapes):
    vertices, faces = shapes.hourglass()
    mesh, warnings = clean_and_validate(vertices, faces, source="m.obj")
    assert len(topology.non_manifold_vertices(mesh)) == 0
    assert mesh.n_vertices == len(vertices) + 1 and mesh.n_faces == len(faces)
    assert [w for w in warnings if w.startswith("split 1 non-manifold vertex where parts of the surface touch "
                                                "only at a point, e.g. at (10, 10, 10)")]
    parts = split_components(mesh)
    assert len(parts) == 2 and all(topology.summarize(p).n_boundary_loops == 0 for p in parts)


def test_split_non_manifold_vertices_one_copy_per_fan():
    # three triangles meeting only at vertex 0 (three fans): two copies; a pinched strip stays manifold after
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, 1, 0], [0, 0, 1], [0, 1, 1]], float)
    faces = np.array([[0, 1, 2], [0, 3, 4], [0, 5, 6]])
    new_vertices, new_faces, split = topology.split_non_manifold_vertices(TriMesh(vertices, faces))
    np.testing.assert_array_equal(split, [0])
    assert len(new_vertices) == 9 and sorted(new_faces[:, 0].tolist()) == [0, 7, 8]
    np.testing.assert_array_equal(new_vertices[7:], [[0, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(new_faces[:, 1:], faces[:, 1:])
    assert len(topology.non_manifold_vertices(TriMesh(new_vertices, new_faces))) == 0


def test_non_manifold_edge(shapes):
    vertices, faces = shapes.fins()
    with pytest.raises(InvalidInputError, match=r"^m\.obj: 1 non-manifold edge \(shared by 3 or more faces\), "
                                                r"e\.g\. the edge from \(0, 0, 0\) to \(0, 0, 10\)"):
        clean_and_validate(vertices, faces, source="m.obj")


def test_non_manifold_edge_of_cubes_touching_along_an_edge(shapes):
    vertices, faces = shapes.voxel_surface([(0, 0, 0), (1, 1, 0)])
    with pytest.raises(InvalidInputError, match=r"1 non-manifold edge "):
        clean_and_validate(vertices, faces, source="m.obj")


def test_welding_does_not_hide_a_non_manifold_edge_of_a_soup(shapes):
    vertices, faces = shapes.fins()
    soup = vertices[faces].reshape(-1, 3)
    with pytest.raises(InvalidInputError, match="non-manifold edge"):
        clean_and_validate(soup, np.arange(len(soup)).reshape(-1, 3), source="m.stl")


def test_moebius_strip_is_not_orientable(shapes):
    vertices, faces = shapes.moebius()
    with pytest.raises(InvalidInputError, match=r"^m\.obj: the surface is not orientable \(like a Moebius strip\)"
                                                r".*e\.g\. around the edge from .*two-sided surface$"):
        clean_and_validate(vertices, faces, source="m.obj")


def test_degenerate_and_duplicate_faces_are_dropped(shapes):
    vertices, faces = shapes.plane_patch()
    extra = np.array([[0, 0, 5], [3, 4, 3], faces[7][[1, 2, 0]]])
    mesh, warnings = clean_and_validate(vertices, np.vstack([faces, extra]), source="m.obj")
    np.testing.assert_array_equal(mesh.faces, faces)
    assert warnings[0].startswith("dropped 2 degenerate faces (a repeated vertex or zero area)")
    assert warnings[1].startswith("dropped 1 duplicate face (the same three vertices as another face)")


def test_inconsistent_orientation_is_fixed_keeping_the_majority(shapes):
    vertices, faces = shapes.open_cylinder()
    faces = faces.copy()
    faces[[3, 50, 51]] = faces[[3, 50, 51]][:, ::-1]
    mesh, warnings = clean_and_validate(vertices, faces, source="m.obj")
    assert warnings == ["made face orientation consistent: flipped 3 faces in the surface"]
    np.testing.assert_array_equal(mesh.faces, shapes.open_cylinder()[1])


def test_inside_out_closed_surface_is_turned(shapes):
    vertices, faces = shapes.torus()
    mesh, warnings = clean_and_validate(vertices, faces[:, ::-1], source="m.obj")
    assert warnings == ["turned the surface outside-out (closed, normals pointed inward)"]
    assert signed_volume(mesh) > 0
    np.testing.assert_array_equal(mesh.faces, faces[:, ::-1][:, ::-1])


def test_orientation_per_component(shapes):
    a = shapes.sphere(1, center=(0, 0, 0))
    b = shapes.sphere(1, center=(50, 0, 0))
    c = shapes.open_cylinder()
    vertices, faces = shapes.merge(a, (b[0], b[1][:, ::-1]), c)
    mesh, warnings = clean_and_validate(vertices, faces, source="m.obj")
    assert warnings == ["turned component 2 of 3 outside-out (closed, normals pointed inward)"]
    parts = split_components(mesh)
    assert [p.n_faces for p in parts] == [len(a[1]), len(b[1]), len(c[1])]
    assert signed_volume(parts[0]) > 0 and signed_volume(parts[1]) > 0
    assert_valid(mesh)


def test_split_components_keeps_order_and_geometry(shapes):
    a = shapes.sphere(1, center=(0, 0, 0))
    b = shapes.torus()
    vertices, faces = shapes.merge(b, a)
    parts = split_components(TriMesh(vertices, faces))
    assert len(parts) == 2
    np.testing.assert_array_equal(parts[0].vertices, b[0])
    np.testing.assert_array_equal(parts[0].faces, b[1])
    np.testing.assert_array_equal(parts[1].vertices, a[0])
    np.testing.assert_array_equal(parts[1].faces, a[1])


def test_split_components_single(shapes):
    mesh = TriMesh(*shapes.sphere(1))
    assert split_components(mesh) == [mesh]


def test_wrong_shapes():
    with pytest.raises(InvalidInputError, match="m.obj: faces must be triangles"):
        clean_and_validate(np.zeros((4, 3)), np.zeros((2, 4), int), source="m.obj")
    with pytest.raises(InvalidInputError, match="m.obj: vertices must be 3D points"):
        clean_and_validate(np.zeros((4, 2)), np.zeros((2, 3), int), source="m.obj")


@pytest.mark.models
def test_block_loads_with_its_collapsed_edges(models_dir):
    import trimesh

    raw = trimesh.load_mesh(models_dir / "block.obj", process=False)
    mesh, warnings = clean_and_validate(raw.vertices, raw.faces, source="block.obj")
    summary = topology.summarize(mesh)
    assert (summary.n_components, summary.n_boundary_loops, summary.genus) == (1, 0, 3.0)
    assert_valid(mesh)
    assert any(w.startswith("merged 2 duplicate vertices") for w in warnings)


def lune_sphere():
    """Four quads around a sphere, all with the poles as opposite corners."""
    vertices = np.array([[0, 0, 10], [0, 0, -10], [10, 0, 0], [0, 10, 0], [-10, 0, 0], [0, -10, 0]], float)
    quads = [[0, 2 + i, 1, 2 + (i + 1) % 4] for i in range(4)]
    return PolyMesh.from_faces(vertices, quads)


def test_quads_sharing_a_diagonal_are_split_without_a_non_manifold_edge():
    mesh = lune_sphere()
    fan = mesh.triangulate()
    assert len(topology.non_manifold_edges(fan)) == 1  # the pole-to-pole edge, in all four quads
    triangles = triangulate_polygons(mesh)
    split = TriMesh(mesh.vertices, triangles)
    assert_valid(split)
    assert topology.summarize(split).genus == 0
    np.testing.assert_array_equal(triangles[:2], fan.faces[:2])  # the first quad keeps its 0-2 diagonal
    np.testing.assert_array_equal(triangles[2:4], [[3, 1, 4], [3, 4, 0]])


def test_triangulate_polygons_keeps_triangles_and_fans_larger_faces():
    vertices = np.zeros((7, 3))
    mesh = PolyMesh.from_faces(vertices, [[0, 1, 2], [0, 2, 3, 4, 5], [1, 6, 2, 0]])
    np.testing.assert_array_equal(triangulate_polygons(mesh),
                                  [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [6, 2, 0], [6, 0, 1]])


def test_fill_holes_caps_each_loop_facing_the_same_way(shapes):
    mesh, _ = clean_and_validate(*shapes.open_cylinder(), source="c.obj")
    assert topology.count_boundary_loops(mesh) == 2
    closed, loops = fill_holes(mesh)
    assert len(loops) == 2 and closed.n_vertices == mesh.n_vertices + 2
    summary = topology.summarize(closed)
    assert (summary.n_boundary_loops, summary.genus) == (0, 0)
    assert len(topology.orientation_conflicts(closed)) == 0
    one, loops = fill_holes(mesh, topology.boundary_loops(mesh)[:1])
    assert len(loops) == 1 and topology.count_boundary_loops(one) == 1
    assert fill_holes(closed)[0] is closed
