"""Tests of knitfab.metrics: known values on procedural meshes, brute-force
comparisons of the distance queries, and trimesh on the built-in model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from knitfab.mesh import PolyMesh, TriMesh
from knitfab.metrics import (
    edge_length_stats,
    face_size_counts,
    hausdorff_distance,
    irregular_vertices,
    point_to_surface_distance,
    remesh_quality,
    sample_surface,
)

SPOT = Path(__file__).resolve().parents[2] / "knitfab" / "data" / "spot.obj"


# ---------------------------------------------------------------- procedural meshes

def grid(n: int, spacing: float = 1.0, offset=(0.0, 0.0, 0.0)) -> PolyMesh:
    """An n x n grid of square quads in the plane z = 0 (plus offset)."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    vertices = np.stack([i.ravel() * spacing, j.ravel() * spacing, np.zeros(i.size)], axis=1) + offset
    idx = (i * (n + 1) + j)[:-1, :-1].ravel()
    quads = np.stack([idx, idx + n + 1, idx + n + 2, idx + 1], axis=1)
    return PolyMesh.from_faces(vertices, quads)


def cube(k: int) -> PolyMesh:
    """The surface of the unit cube, each side split into k x k quads, welded."""
    t = np.linspace(0.0, 1.0, k + 1)
    u, v = np.meshgrid(t, t, indexing="ij")
    u, v = u.ravel(), v.ravel()
    idx = (np.arange((k + 1) ** 2).reshape(k + 1, k + 1))[:-1, :-1].ravel()
    quad = np.stack([idx, idx + k + 1, idx + k + 2, idx + 1], axis=1)
    points, faces = [], []
    for axis in range(3):
        for side in (0.0, 1.0):
            p = np.zeros((len(u), 3))
            p[:, axis] = side
            p[:, (axis + 1) % 3] = u
            p[:, (axis + 2) % 3] = v
            f = quad if side == 1.0 else quad[:, ::-1]
            faces.append(f + sum(len(q) for q in points))
            points.append(p)
    points = np.concatenate(points)
    faces = np.concatenate(faces)
    unique, inverse = np.unique(np.round(points * k).astype(np.int64), axis=0, return_inverse=True)
    return PolyMesh.from_faces(unique / k, inverse.ravel()[faces])


def load_obj_triangles(path: Path) -> TriMesh:
    vertices, faces = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            vertices.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    return TriMesh(np.array(vertices), np.array(faces))


# ---------------------------------------------------------------- brute force

def brute_force_distance(points: np.ndarray, mesh: TriMesh) -> np.ndarray:
    """Distance to every triangle, by a different method: the plane when the
    projection falls inside, else the nearest of the three edges."""

    def segment(p, a, b):
        ab = b - a
        t = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-300), 0.0, 1.0)
        return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)

    best = np.full(len(points), np.inf)
    for a, b, c in mesh.vertices[mesh.faces]:
        d = np.minimum(np.minimum(segment(points, a, b), segment(points, b, c)), segment(points, c, a))
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) > 1e-12 * np.linalg.norm(b - a) * np.linalg.norm(c - a):
            n = n / np.linalg.norm(n)
            h = (points - a) @ n
            q = points - h[:, None] * n
            inside = ((np.cross(b - a, q - a) @ n >= 0) & (np.cross(c - b, q - b) @ n >= 0)
                      & (np.cross(a - c, q - c) @ n >= 0))
            d = np.where(inside, np.minimum(d, np.abs(h)), d)
        best = np.minimum(best, d)
    return best


# ---------------------------------------------------------------- edge lengths, valence, faces

def test_edge_length_stats_regular_grid():
    stats = edge_length_stats(grid(6, spacing=2.5))
    assert stats["n_edges"] == 2 * 6 * 7
    assert stats["mean"] == pytest.approx(2.5)
    assert stats["cv"] == pytest.approx(0.0, abs=1e-12)
    assert stats["min"] == pytest.approx(2.5) and stats["max"] == pytest.approx(2.5)


def test_edge_length_stats_known_mix():
    # one unit right triangle: edges 1, 1, sqrt(2)
    mesh = PolyMesh.from_faces(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), [[0, 1, 2]])
    stats = edge_length_stats(mesh)
    lengths = np.array([1.0, 1.0, np.sqrt(2.0)])
    assert stats["mean"] == pytest.approx(lengths.mean())
    assert stats["cv"] == pytest.approx(lengths.std() / lengths.mean())
    assert stats["max"] == pytest.approx(np.sqrt(2.0))


def test_irregular_vertices_grid_and_cube():
    assert irregular_vertices(grid(5)) == 0  # interior all valence 4; boundary ignored
    assert irregular_vertices(cube(3)) == 8  # the corners, valence 3
    assert irregular_vertices(cube(1)) == 8


def test_irregular_vertices_triangulated_grid():
    # fan-split quads: interior vertices of a regular triangulated grid have valence 6
    assert irregular_vertices(grid(4).triangulate()) == 3 * 3


def test_face_size_counts():
    vertices = np.random.default_rng(0).random((8, 3))
    mesh = PolyMesh.from_faces(vertices, [[0, 1, 2], [0, 2, 3, 4], [4, 5, 6, 7], [1, 2, 5, 6, 7]])
    counts = face_size_counts(mesh)
    assert counts == {"faces": 4, "triangles": 1, "quads": 2, "other": 1, "quad_fraction": 0.5}
    assert face_size_counts(cube(2))["quad_fraction"] == 1.0


# ---------------------------------------------------------------- point to surface

@pytest.mark.parametrize("seed", range(5))
def test_point_to_surface_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    vertices = rng.normal(size=(30, 3))
    faces = rng.integers(0, 30, size=(40, 3))
    faces[:3, 2] = faces[:3, 1]  # triangles with two coincident corners
    vertices[faces[3, 2]] = 0.5 * (vertices[faces[3, 0]] + vertices[faces[3, 1]])  # collinear corners
    mesh = TriMesh(vertices, faces)
    points = np.concatenate([rng.normal(size=(500, 3)) * 2.0, vertices])
    got = point_to_surface_distance(points, mesh)
    assert got.shape == (len(points),)
    np.testing.assert_allclose(got, brute_force_distance(points, mesh), rtol=1e-9, atol=1e-12)


def test_point_to_surface_uneven_triangles():
    # one huge triangle among small ones: the huge one is split into samples
    small = grid(10, spacing=0.1).triangulate()
    big = np.array([[-50.0, -50.0, 1.0], [50.0, -50.0, 1.0], [0.0, 80.0, 1.0]])
    vertices = np.concatenate([small.vertices, big])
    n = small.n_vertices
    mesh = TriMesh(vertices, np.concatenate([small.faces, [[n, n + 1, n + 2]]]))
    rng = np.random.default_rng(1)
    points = rng.uniform(-60, 60, size=(400, 3)) * [1, 1, 0.1]
    np.testing.assert_allclose(point_to_surface_distance(points, mesh), brute_force_distance(points, mesh),
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("chunk", [64, None])
def test_point_to_surface_near_and_far_points(monkeypatch, chunk):
    # near points are settled by their nearest samples, far ones by ball queries;
    # a small chunk makes both go through many batches
    import knitfab.metrics

    if chunk is not None:
        monkeypatch.setattr(knitfab.metrics, "_KERNEL_CHUNK", chunk)
        monkeypatch.setattr(knitfab.metrics, "_BALL_BATCH", chunk)
    mesh = TriMesh(cube(6).vertices, cube(6).triangulate().faces)
    rng = np.random.default_rng(9)
    near = sample_surface(mesh, 300, seed=2) + rng.normal(scale=0.01, size=(300, 3))
    far = rng.normal(size=(100, 3)) * 10.0
    centre = np.full((1, 3), 0.5)  # equidistant from a whole side
    points = np.concatenate([near, far, centre])
    np.testing.assert_allclose(point_to_surface_distance(points, mesh), brute_force_distance(points, mesh),
                               rtol=1e-9, atol=1e-12)


def test_point_to_surface_points_on_surface_are_zero():
    mesh = grid(4).triangulate()
    points = sample_surface(mesh, 200, seed=3)
    np.testing.assert_allclose(point_to_surface_distance(points, mesh), 0.0, atol=1e-12)
    above = points + [0.0, 0.0, 0.3]
    np.testing.assert_allclose(point_to_surface_distance(above, mesh), 0.3, rtol=1e-12)


def test_point_to_surface_matches_trimesh_on_spot():
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("rtree")
    mesh = load_obj_triangles(SPOT)
    rng = np.random.default_rng(2)
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    points = np.concatenate([lo + rng.random((1000, 3)) * (hi - lo),
                             sample_surface(mesh, 1000, seed=4) + rng.normal(scale=0.01, size=(1000, 3))])
    got = point_to_surface_distance(points, mesh)
    np.testing.assert_allclose(got, brute_force_distance(points, mesh), rtol=1e-12, atol=1e-15)
    assert_close_to_trimesh(got, trimesh, mesh, points)


def assert_close_to_trimesh(got, trimesh, mesh, points):
    # trimesh's closest points are off by up to ~1e-7 relative on a few
    # points (always farther): ours may only be closer
    reference = trimesh.proximity.closest_point(trimesh.Trimesh(mesh.vertices, mesh.faces, process=False),
                                                points)[1]
    np.testing.assert_allclose(got, reference, rtol=1e-5, atol=1e-9)
    assert np.all(got <= reference + 1e-12)


def test_point_to_surface_empty_inputs():
    mesh = grid(2).triangulate()
    assert point_to_surface_distance(np.zeros((0, 3)), mesh).shape == (0,)
    with pytest.raises(ValueError):
        point_to_surface_distance(np.zeros((1, 3)), TriMesh(np.zeros((0, 3)), np.zeros((0, 3))))


# ---------------------------------------------------------------- sampling and Hausdorff

def test_sample_surface_is_on_surface_and_seeded():
    mesh = cube(2).triangulate()
    points = sample_surface(mesh, 3000, seed=7)
    assert points.shape == (3000, 3)
    np.testing.assert_array_equal(points, sample_surface(mesh, 3000, seed=7))
    assert not np.array_equal(points, sample_surface(mesh, 3000, seed=8))
    to_side = np.minimum(np.abs(points), np.abs(points - 1.0))
    assert np.all(to_side.min(axis=1) < 1e-12)
    # area-weighted: the two sides across each axis get about a third
    counts = np.bincount(np.argmin(to_side, axis=1), minlength=3)
    np.testing.assert_allclose(counts / 3000, 1 / 3, atol=0.04)


def test_hausdorff_plane_shifted_along_normal():
    a = grid(8, spacing=0.125).triangulate()
    b = grid(8, spacing=0.125, offset=(0.0, 0.0, 0.2)).triangulate()
    ab, ba = hausdorff_distance(a, b, n_samples=2000, seed=0)
    assert ab == pytest.approx(0.2) and ba == pytest.approx(0.2)


def test_hausdorff_plane_shifted_in_plane():
    # [0,1]^2 against [0.3,1.3] x [0,1]: the far edges are 0.3 from the other patch
    a = grid(4, spacing=0.25).triangulate()
    b = grid(4, spacing=0.25, offset=(0.3, 0.0, 0.0)).triangulate()
    ab, ba = hausdorff_distance(a, b, n_samples=5000, seed=1)
    assert ab == pytest.approx(0.3) and ba == pytest.approx(0.3)


def test_hausdorff_is_a_converging_lower_bound():
    # a flat patch against a bump: the true a->b distance is the bump height 0.1 at (0.5, 0.5),
    # which is not a vertex of a
    a = grid(2, spacing=0.5).triangulate()
    b = grid(20, spacing=0.05)
    v = b.vertices.copy()
    v[:, 2] = 0.1 * np.exp(-((v[:, 0] - 0.5) ** 2 + (v[:, 1] - 0.45) ** 2) / 0.02)
    b = TriMesh(v, b.triangulate().faces)
    true = point_to_surface_distance(b.vertices, a).max()
    coarse = hausdorff_distance(a, b, n_samples=50, seed=0)[1]
    fine = hausdorff_distance(a, b, n_samples=20000, seed=0)[1]
    assert coarse <= fine + 1e-12 <= true + 1e-12
    assert fine == pytest.approx(true, rel=1e-6)  # b's vertices are among b's points


def test_hausdorff_samples_per_area_and_seed():
    a = grid(4, spacing=0.25).triangulate()
    b = grid(4, spacing=0.25, offset=(0.0, 0.0, 0.05)).triangulate()
    first = hausdorff_distance(a, b, samples_per_area=2000.0, seed=3)
    assert first == hausdorff_distance(a, b, samples_per_area=2000.0, seed=3)
    assert first[0] == pytest.approx(0.05)


# ---------------------------------------------------------------- remesh_quality

def test_remesh_quality_of_a_mesh_against_itself():
    mesh = cube(4)
    quality = remesh_quality(mesh, mesh.triangulate(), target_edge=0.25, n_samples=5000)
    assert quality["faces"] == 96 and quality["quads"] == 96 and quality["tri_quad_only"]
    assert quality["quad_fraction"] == 1.0
    assert quality["edge_mean"] == pytest.approx(1.0) and quality["edge_cv"] == pytest.approx(0.0, abs=1e-12)
    assert quality["irregular_vertices"] == 8
    assert quality["vertex_distance_max"] == pytest.approx(0.0, abs=1e-12)
    assert quality["hausdorff"] == pytest.approx(0.0, abs=1e-9)
    assert quality["genus_in"] == quality["genus_out"] == 0
    assert quality["boundary_loops_in"] == quality["boundary_loops_out"] == 0


def test_remesh_quality_fractions_of_target_edge():
    out = grid(4, spacing=0.25, offset=(0.0, 0.0, 0.1))
    quality = remesh_quality(out, grid(8, spacing=0.125).triangulate(), target_edge=0.5, n_samples=2000)
    assert quality["vertex_distance_max"] == pytest.approx(0.2)
    assert quality["hausdorff"] == pytest.approx(0.2)
    assert quality["edge_mean"] == pytest.approx(0.5)
    assert quality["boundary_loops_out"] == 1


def test_remesh_quality_agrees_with_hausdorff_distance():
    out = cube(3)
    sphere_like = cube(6).vertices - 0.5
    sphere_like = sphere_like / np.linalg.norm(sphere_like, axis=1, keepdims=True) * 0.6 + 0.5
    surface = TriMesh(sphere_like, cube(6).triangulate().faces)
    quality = remesh_quality(out, surface, target_edge=2.0, n_samples=3000, seed=4)
    ab, ba = hausdorff_distance(out.triangulate(), surface, n_samples=3000, seed=4)
    assert quality["hausdorff_out_to_in"] == pytest.approx(ab / 2.0)
    assert quality["hausdorff_in_to_out"] == pytest.approx(ba / 2.0)
    assert quality["vertex_distance_max"] == pytest.approx(point_to_surface_distance(out.vertices, surface).max() / 2.0)
    assert quality["vertex_distance_max"] <= quality["hausdorff_out_to_in"]


@pytest.mark.parametrize("name, genus, loops", [("torus", 1, 0), ("open_cylinder", 0, 2)])
def test_remesh_quality_closed_and_open_surfaces(shapes, name, genus, loops):
    vertices, faces = getattr(shapes, name)()
    surface = TriMesh(vertices, faces)
    shifted = PolyMesh.from_faces(vertices + [0.0, 0.0, 0.01], faces)
    quality = remesh_quality(shifted, surface, target_edge=0.1, n_samples=4000, seed=1)
    assert (quality["genus_in"], quality["genus_out"]) == (genus, genus)
    assert (quality["boundary_loops_in"], quality["boundary_loops_out"]) == (loops, loops)
    assert quality["triangles"] == len(faces) and quality["quad_fraction"] == 0.0
    assert 0.0 < quality["vertex_distance_max"] <= 0.1 + 1e-12  # moved 0.01 = 0.1 target edges
    assert quality["hausdorff"] <= 0.1 + 1e-12
    assert quality == remesh_quality(shifted, surface, target_edge=0.1, n_samples=4000, seed=1)


def test_remesh_quality_rejects_bad_arguments():
    mesh = grid(2)
    with pytest.raises(ValueError):
        remesh_quality(mesh, mesh.triangulate(), target_edge=0.0)
    with pytest.raises(ValueError):
        remesh_quality(PolyMesh(np.zeros((0, 3)), [0], []), mesh.triangulate(), target_edge=1.0)


# ---------------------------------------------------------------- a real model

@pytest.mark.models
def test_point_to_surface_matches_trimesh_on_a_shared_model(models_dir):
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("rtree")
    mesh = load_obj_triangles(models_dir / "fandisk.obj")
    rng = np.random.default_rng(5)
    points = sample_surface(mesh, 2000, seed=6) + rng.normal(scale=0.05, size=(2000, 3))
    assert_close_to_trimesh(point_to_surface_distance(points, mesh), trimesh, mesh, points)
