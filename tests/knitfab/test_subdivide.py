"""Stitch mesh generation by subdivision (knitfab.stitchmesh.subdivide)."""

import dataclasses

import numpy as np
import pytest

from knitfab.errors import StageError
from knitfab.knitmesh import Label, Role, Stitch
from knitfab.orient import assign_directions
from knitfab.stitchmesh.subdivide import build_stitch_mesh
from knitfab.stitchmesh.validate import PATTERNS, validate_stitchmesh
from test_orient import (ALL_BUILDERS, cylinder_band, gain_patch, labelled, strip_with_row_ends, torus_grid,
                         u_turn, wrapped_row_end)

W = int(Label.WALE)


def stitch_mesh(mesh, flip=False):
    directed = assign_directions(mesh)
    if flip:  # every row the other way up
        role = directed.halfedge_role
        directed = dataclasses.replace(directed, halfedge_role=np.where(role == W, role, 3 - role).astype(np.int8))
    return directed, build_stitch_mesh(directed)


def expected_faces(mesh) -> int:
    """4 per quad, 3 per triangle, minus one per triangle with two wale edges."""
    sizes = mesh.mesh().face_sizes()
    n_wale = np.add.reduceat((mesh.halfedge_label == W).astype(int), mesh.face_offsets[:-1])
    return int(4 * np.sum(sizes == 4) + 3 * np.sum(sizes == 3) - np.sum((sizes == 3) & (n_wale == 2)))


def check_stitch_mesh(directed, sm):
    mesh = directed.mesh
    report = validate_stitchmesh(sm)
    assert report.ok, report.violations
    counts = report.counts
    assert sm.n_faces == expected_faces(mesh)
    # roles read as their stitch type (cyclically), independently of the validator
    for f in range(sm.n_faces):
        roles = tuple(sm.halfedge_role[sm.face_offsets[f]:sm.face_offsets[f + 1]].tolist())
        rotations = {roles[k:] + roles[:k] for k in range(len(roles))}
        assert rotations & set(PATTERNS[Stitch(int(sm.stitch[f]))]), (f, roles)
    # every face on one yarn, each once
    assert sorted(sm.yarn_faces.tolist()) == list(range(sm.n_faces))
    # the new course edges are consistent: mismatches only split the old ones
    assert counts["wale_mismatches"] == 2 * directed.stats["mismatches"]
    # one pentagon of each merged pair per side of a triangle with two wale edges
    n_wale = np.add.reduceat((mesh.halfedge_label == W).astype(int), mesh.face_offsets[:-1])
    n_two = int(np.sum((mesh.mesh().face_sizes() == 3) & (n_wale == 2)))
    n_one = int(np.sum((mesh.mesh().face_sizes() == 3) & (n_wale == 1)))
    assert counts["increase"] + counts["decrease"] == 2 * n_two
    assert counts["row_end"] == n_one
    # the new vertices: one per edge midpoint and one per face centre
    assert len(sm.vertices) == len(mesh.vertices) + len(mesh.mesh().faces()) + _n_edges(mesh)
    assert np.allclose(sm.vertices[:len(mesh.vertices)], mesh.vertices)
    return counts


def _n_edges(mesh) -> int:
    faces, _ = mesh.to_lists()
    return len({frozenset(e) for f in faces for e in zip(f, f[1:] + f[:1])})


@pytest.mark.parametrize("name", sorted(ALL_BUILDERS))
@pytest.mark.parametrize("flip", [False, True])
def test_invariants(name, flip):
    check_stitch_mesh(*stitch_mesh(ALL_BUILDERS[name](), flip))


def test_torus_all_knit_all_yarns_closed():
    directed, sm = stitch_mesh(torus_grid(8, 6))
    counts = check_stitch_mesh(directed, sm)
    assert counts["knit"] == sm.n_faces == 4 * 48
    # two sub-rows per row, each a closed yarn of 2 x 8 stitches
    assert counts["yarns"] == counts["closed_yarns"] == 12
    assert all(len(y) == 16 for y in sm.yarns())


def test_helix_gives_two_closed_yarns():
    directed, sm = stitch_mesh(torus_grid(6, 4, shift=1))
    counts = check_stitch_mesh(directed, sm)
    assert counts["yarns"] == counts["closed_yarns"] == 2
    assert [len(y) for y in sm.yarns()] == [48, 48]


def test_band_with_closed_rows():
    directed, sm = stitch_mesh(cylinder_band(8, 3))
    counts = check_stitch_mesh(directed, sm)
    assert counts["closed_yarns"] == 6 and counts["open_yarns"] == 0


def test_band_with_open_rows_keeps_open_yarns_on_the_boundary():
    directed, sm = stitch_mesh(cylinder_band(8, 3, rows_around=False))
    counts = check_stitch_mesh(directed, sm)
    assert counts["open_yarns"] == 16 and counts["closed_yarns"] == 0
    assert all(len(y) == 6 for y in sm.yarns())


def test_strip_rows_close_through_row_ends():
    directed, sm = stitch_mesh(strip_with_row_ends(4, 3))
    counts = check_stitch_mesh(directed, sm)
    assert counts["row_end"] == 6
    # each labelled row (open, ending in two triangles) becomes one closed yarn
    assert counts["yarns"] == counts["closed_yarns"] == 3
    for yarn in sm.yarns():
        assert len(yarn) == 4 * 4 + 2 * 3
        assert sum(sm.stitch[f] == int(Stitch.ROW_END) for f in yarn) == 2


def test_gain_patch_gives_a_pentagon_pair():
    kinds = set()
    for flip in (False, True):
        directed, sm = stitch_mesh(gain_patch(), flip)
        counts = check_stitch_mesh(directed, sm)
        mesh = directed.mesh
        tri = int(np.flatnonzero(mesh.mesh().face_sizes() == 3)[0])
        lo = mesh.face_offsets[tri]
        course = directed.halfedge_role[lo:lo + 3][mesh.halfedge_label[lo:lo + 3] != W]
        # two bottoms (the triangle's course edge is its bottom): the row narrows, a decrease
        kind = "decrease" if course[0] == int(Role.BOTTOM) else "increase"
        assert counts[kind] == 2 and counts["knit"] == 40
        kinds.add(kind)
        # the two pentagons share the wale diagonal and follow each other on one yarn
        pent = np.flatnonzero(np.diff(sm.face_offsets) == 5).tolist()
        yarn = next(y for y in sm.yarns() if pent[0] in y)
        assert abs(yarn.index(pent[0]) - yarn.index(pent[1])) == 1
    assert kinds == {"increase", "decrease"}


def test_u_turn_pentagons_and_mismatches():
    directed, sm = stitch_mesh(u_turn(3))
    counts = check_stitch_mesh(directed, sm)
    assert counts["wale_mismatches"] == 6
    assert counts["increase"] + counts["decrease"] == 2
    assert counts["open_yarns"] == 2


def test_wrapped_row_end():
    directed, sm = stitch_mesh(wrapped_row_end(3))
    counts = check_stitch_mesh(directed, sm)
    assert counts["row_end"] == 1 and counts["wale_mismatches"] == 8


def test_same_input_same_output():
    a = stitch_mesh(gain_patch())[1]
    b = stitch_mesh(gain_patch())[1]
    for name in ("vertices", "face_offsets", "face_vertices", "halfedge_role", "stitch", "yarn_offsets",
                 "yarn_faces"):
        assert np.array_equal(getattr(a, name), getattr(b, name))


def test_faces_stay_counter_clockwise():
    directed, sm = stitch_mesh(strip_with_row_ends(3, 2))
    v = sm.vertices
    for face in sm.mesh().faces():
        p = v[face, :2]
        area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
        assert area > 0


def test_yarns_start_with_bottom_on_the_right():
    """On closed rows the yarn enters each stitch through the wale edge followed by its bottom edge."""
    directed, sm = stitch_mesh(torus_grid(6, 4))
    _, twin_of = _twin_map(sm)
    for yarn in sm.yarns():
        for f, g in zip(yarn, yarn[1:] + yarn[:1]):
            lo, hi = sm.face_offsets[g], sm.face_offsets[g + 1]
            roles = sm.halfedge_role[lo:hi].tolist()
            entry = [k for k in range(hi - lo) if roles[k] == W and twin_of.get(lo + k, -1) in
                     range(sm.face_offsets[f], sm.face_offsets[f + 1])]
            assert len(entry) >= 1
            assert any(roles[(k + 1) % 4] == int(Role.BOTTOM) for k in entry)


def _twin_map(sm):
    corners = {}
    faces = sm.mesh().faces()
    for f, face in enumerate(faces):
        for k in range(len(face)):
            corners[(face[k], face[(k + 1) % len(face)])] = sm.face_offsets[f] + k
    return corners, {c: corners.get((b, a), -1) for (a, b), c in corners.items()}


@pytest.mark.parametrize("faces, labels", [
    # a triangle with two wale edges, both on the boundary
    ([[0, 1, 2]], ["CWW"]),
    # two triangles with two wale edges sharing one
    ([[0, 1, 2], [0, 2, 3]], ["CWW", "WCW"]),
])
def test_two_wale_triangle_without_knit_neighbours(faces, labels):
    mesh = labelled([(0, 0), (1, 0), (1, 1), (0, 1)], faces, labels)
    with pytest.raises(StageError, match="two wale edges"):
        build_stitch_mesh(assign_directions(mesh))


def test_json_round_trip():
    from knitfab.stitchmesh import stitchmesh_from_json, stitchmesh_to_json

    sm = stitch_mesh(gain_patch())[1]
    back = stitchmesh_from_json(stitchmesh_to_json(sm))
    for name in ("vertices", "face_offsets", "face_vertices", "halfedge_role", "stitch", "yarn_offsets",
                 "yarn_faces"):
        assert np.array_equal(getattr(back, name), getattr(sm, name))
