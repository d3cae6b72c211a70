"""Decimating an input far finer than the remesh needs (knitfab.remesh.decimate)."""

import numpy as np
import pytest

from knitfab import topology
from knitfab.mesh import TriMesh
from knitfab.remesh import decimate
from knitfab.remesh.decimate import decimate_for_remesh, needed_faces

pytest.importorskip("fast_simplification")


def test_a_fine_sphere_is_decimated_and_keeps_its_shape_and_topology(shapes):
    mesh = TriMesh(*shapes.sphere(6, radius=40))  # 81,920 triangles
    target_edge = 40.0
    assert mesh.n_faces > decimate.DECIMATE_OVER * needed_faces(mesh, target_edge)
    coarse, info = decimate_for_remesh(mesh, target_edge)
    assert info["kept"] and coarse is not mesh
    assert coarse.n_faces == info["faces_after"] and coarse.n_faces < 0.2 * mesh.n_faces
    assert abs(coarse.n_faces - needed_faces(mesh, target_edge)) < 0.1 * needed_faces(mesh, target_edge)
    summary = topology.summarize(coarse)
    assert (summary.n_components, summary.n_boundary_loops, summary.genus) == (1, 0, 0)
    assert len(topology.orientation_conflicts(coarse)) == 0
    radius = np.linalg.norm(coarse.vertices, axis=1)
    assert np.abs(radius - 40).max() < 0.5 and info["max_deviation_mm"] < 2.0
    assert coarse.area() == pytest.approx(mesh.area(), rel=0.01)


def test_an_open_surface_keeps_its_rims(shapes):
    mesh = TriMesh(*shapes.open_cylinder(n_around=400, n_up=120, radius=20, height=60))
    coarse, info = decimate_for_remesh(mesh, 30.0)
    assert info["kept"], info
    assert topology.count_boundary_loops(coarse) == 2
    rims = coarse.vertices[np.concatenate(topology.boundary_loops(coarse))]
    assert np.abs(np.linalg.norm(rims[:, :2], axis=1) - 20).max() < 0.1


def test_an_input_fine_enough_is_left_alone(shapes):
    mesh = TriMesh(*shapes.sphere(3, radius=40))
    coarse, info = decimate_for_remesh(mesh, 10.0)
    assert coarse is mesh and info is None


def test_a_decimation_that_changes_the_topology_is_not_used(shapes, monkeypatch):
    mesh = TriMesh(*shapes.sphere(6, radius=40))
    monkeypatch.setattr("fast_simplification.simplify",
                        lambda v, f, **kw: shapes.merge(shapes.sphere(1, radius=40), shapes.sphere(1, center=(99, 0, 0))))
    coarse, info = decimate_for_remesh(mesh, 40.0)
    assert coarse is mesh and not info["kept"] and "changed the topology" in info["reason"]


def test_the_remesh_decimates_first_and_says_so(shapes):
    from knitfab.remesh import remesh
    from knitfab.remesh.options import RemeshOptions

    result = remesh(TriMesh(*shapes.sphere(6, radius=40)), RemeshOptions(target_edge=20.0))
    assert result.stats["decimated"]["kept"] and result.stats["decimated"]["faces_before"] == 81920
    assert set(np.unique(result.mesh.face_sizes()).tolist()) <= {3, 4}
    assert np.abs(np.linalg.norm(result.mesh.vertices, axis=1) - 40).max() < 1.0
