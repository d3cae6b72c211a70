"""The remesh stage on procedural surfaces: invariants, not bit patterns."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import genus2, open_cylinder, plane_patch, sphere, torus
from knitfab import InvalidInputError, topology
from knitfab.geometry import SurfaceProjector
from knitfab.mesh import TriMesh
from knitfab.metrics import edge_length_stats, face_size_counts
from knitfab.remesh import RemeshOptions, remesh
from knitfab.remesh.subdivide import split_long_edges


def _remesh(builder, n_faces, seed=0, **kw):
    mesh = TriMesh(*builder)
    h = np.sqrt(mesh.area() / n_faces)
    return mesh, h, remesh(mesh, RemeshOptions(target_edge=h, **kw), seed=seed)


def _check(mesh, h, result, n_faces):
    out = result.mesh
    sizes = out.face_sizes()
    assert set(np.unique(sizes)) <= {3, 4}
    counts = face_size_counts(out)
    assert counts["quad_fraction"] >= 0.8
    assert abs(out.n_faces - n_faces) <= 0.25 * n_faces
    topo = topology.edge_topology(out)
    assert len(topology.non_manifold_edges(out, topo)) == 0
    assert len(topology.non_manifold_vertices(out, topo)) == 0
    assert len(topology.orientation_conflicts(out, topo)) == 0
    assert topology.summarize(out) == topology.summarize(mesh.as_poly())
    stats = edge_length_stats(out)
    assert 0.8 * h < stats["mean"] < 1.25 * h
    assert stats["cv"] < 0.3
    assert stats["min"] > 1e-3 * h  # no two vertices on one point
    # every output vertex lies on the input surface
    projected, _ = SurfaceProjector(mesh, rings=2).project(out.vertices)
    assert np.abs(projected - out.vertices).max() < 1e-6 * h


@pytest.mark.parametrize("name,builder,n_faces", [
    ("sphere", sphere(4, radius=20.0), 600),
    ("torus", torus(64, 32, major=20.0, minor=7.0), 600),
    ("genus2", genus2(), 400),
    ("cylinder", open_cylinder(64, 24, radius=10.0, height=30.0), 400),
    ("plane", plane_patch(30, size=40.0), 300),
])
def test_remesh_keeps_topology_and_builds_quads(name, builder, n_faces):
    mesh, h, result = _remesh(builder, n_faces)
    _check(mesh, h, result, n_faces)


def test_orientation_follows_open_boundary():
    # on a cylinder the boundary circles are lattice lines: boundary edges have the target length
    mesh, h, result = _remesh(open_cylinder(64, 24, radius=10.0, height=30.0), 400)
    out = result.mesh
    topo = topology.edge_topology(out)
    be = topo.edges[topo.edge_count == 1]
    length = np.linalg.norm(out.vertices[be[:, 0]] - out.vertices[be[:, 1]], axis=1)
    assert abs(length.mean() / h - 1.0) < 0.2
    # boundary vertices sit on the input boundary circles (z = 0 or 30)
    z = out.vertices[np.unique(be), 2]
    assert np.all(np.minimum(np.abs(z), np.abs(z - 30.0)) < 1e-6)


def test_extrinsic_option_runs():
    mesh, h, result = _remesh(sphere(4, radius=20.0), 600, extrinsic=True)
    _check(mesh, h, result, 600)


def test_same_seed_same_mesh_other_seed_other_mesh():
    builder = torus(64, 32, major=20.0, minor=7.0)
    _, _, a = _remesh(builder, 500, seed=3)
    _, _, b = _remesh(builder, 500, seed=3)
    _, _, c = _remesh(builder, 500, seed=4)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.face_vertices, b.mesh.face_vertices)
    assert not (a.mesh.n_vertices == c.mesh.n_vertices and np.allclose(a.mesh.vertices, c.mesh.vertices))


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_target_edge(bad):
    mesh = TriMesh(*sphere(2))
    with pytest.raises(InvalidInputError, match="target edge"):
        remesh(mesh, RemeshOptions(target_edge=bad))


def test_split_long_edges_refines_without_changing_the_surface():
    mesh = TriMesh(*sphere(1, radius=10.0))
    fine = split_long_edges(mesh, 1.0)
    topo = topology.edge_topology(fine)
    length = np.linalg.norm(fine.vertices[topo.edges[:, 0]] - fine.vertices[topo.edges[:, 1]], axis=1)
    assert length.max() <= 1.0
    assert topology.summarize(fine.as_poly()) == topology.summarize(mesh.as_poly())
    assert abs(fine.area() - mesh.area()) < 1e-9 * mesh.area()
    assert len(topology.orientation_conflicts(fine)) == 0


@pytest.mark.models
@pytest.mark.parametrize("name", ["bunny.obj", "fertility.off", "hand_smpl_lowres.obj", "plane_holes.obj"])
def test_real_models_meet_the_quality_targets(models_dir, name):
    from knitfab.metrics import remesh_quality
    from pipeline.loading import load_mesh

    mesh = load_mesh(models_dir / name).mesh
    h = np.sqrt(mesh.area() / 2000)
    result = remesh(mesh, RemeshOptions(target_edge=h))
    q = remesh_quality(result.mesh, mesh, h, n_samples=20000)
    assert q["tri_quad_only"]
    assert q["quad_fraction"] >= 0.9
    assert q["edge_cv"] <= 0.2
    assert q["vertex_distance_max"] <= 0.02
    assert q["hausdorff"] <= 1.0
    assert (q["genus_out"], q["boundary_loops_out"], q["components_out"]) == \
        (q["genus_in"], q["boundary_loops_in"], q["components_in"])
    assert abs(q["faces"] - 2000) <= 0.15 * 2000
    assert q["edge_min"] > 1e-3


@pytest.mark.models
def test_no_two_vertices_on_one_point_at_sharp_corners(models_dir):
    # boot.obj at 500 faces: projections onto the apex of a sharp corner used to coincide
    from knitfab.metrics import edge_length_stats
    from pipeline.loading import load_mesh

    mesh = load_mesh(models_dir / "boot.obj").mesh
    h = np.sqrt(mesh.area() / 500)
    out = remesh(mesh, RemeshOptions(target_edge=h)).mesh
    assert edge_length_stats(out)["min"] > 1e-3 * h
    assert out.triangulate().face_areas().min() > 0.0
    assert topology.summarize(out) == topology.summarize(mesh.as_poly())


def _needles(length: float = 20.0, width: float = 1.0):
    """A flat length x width rectangle cut into two needles along its diagonal."""
    v = np.array([(0, 0, 0), (length, 0, 0), (length, width, 0), (0, width, 0)], dtype=np.float64)
    return TriMesh(v, np.array([[0, 1, 2], [0, 2, 3]]))


def test_coplanar_flips_make_a_flat_fan_delaunay_and_keep_the_surface():
    from knitfab.remesh.subdivide import flip_coplanar

    # a flat ellipse as a fan of needles from one rim point
    angles = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    v = np.c_[3.0 * np.cos(angles), np.sin(angles), np.zeros_like(angles)] * 10.0
    f = np.array([[0, i, i + 1] for i in range(1, 23)])
    faces, n = flip_coplanar(v, f)
    assert n > 0
    mesh = TriMesh(v, faces)
    assert abs(mesh.area() - TriMesh(v, f).area()) < 1e-9 * mesh.area()
    assert len(topology.orientation_conflicts(mesh)) == 0
    assert topology.summarize(mesh.as_poly()) == topology.summarize(TriMesh(v, f).as_poly())
    # Delaunay: the two angles facing every interior edge sum to at most pi
    p = v[faces]
    twins = {}
    for fi, tri in enumerate(faces.tolist()):
        for k in range(3):
            twins.setdefault(frozenset((tri[k], tri[(k + 1) % 3])), []).append((fi, tri[(k + 2) % 3]))
    for edge, sides in twins.items():
        if len(sides) == 2:
            a, b = sorted(edge)
            total = 0.0
            for _, c in sides:
                u, w = v[a] - v[c], v[b] - v[c]
                total += np.arccos(u @ w / np.linalg.norm(u) / np.linalg.norm(w))
            assert total <= np.pi + 1e-9
    assert p.shape == (22, 3, 3)


def test_coplanar_flips_leave_bent_pairs_alone():
    from knitfab.remesh.subdivide import flip_coplanar

    # a needle pair folded along its diagonal by a small angle: flipping would change the surface
    v = np.array([(0, 0, 0), (20, 0, 0.05), (20, 1, 0), (0, 1, 0.05)], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    faces, n = flip_coplanar(v, f)
    assert n == 0 and np.array_equal(faces, f)


def test_needles_are_refined_to_a_strip_not_to_more_needles():
    # bisection alone makes 3 needles of half the length every two passes (317
    # points here); with the coplanar flips it takes 173
    mesh = _needles(20.0, 1.0)
    fine = split_long_edges(mesh, 0.7)
    assert abs(fine.area() - 20.0) < 1e-9
    assert fine.n_vertices < 240
    topo = topology.edge_topology(fine)
    length = np.linalg.norm(fine.vertices[topo.edges[:, 0]] - fine.vertices[topo.edges[:, 1]], axis=1)
    assert length.max() <= 0.7
    assert len(topology.orientation_conflicts(fine)) == 0
