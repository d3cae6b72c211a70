"""validate_stitchmesh on hand-made stitch meshes, each rule broken one at a time."""

import numpy as np
import pytest

from knitfab.knitmesh import Role, Stitch, StitchMesh
from knitfab.stitchmesh import stitchmesh_from_json, stitchmesh_to_json, validate_stitchmesh
from knitfab.stitchmesh.validate import RULES

W, B, T = Role.WALE, Role.BOTTOM, Role.TOP
KNIT_ROLES = [B, W, T, W]  # corners v00, v10, v11, v01 of a grid cell: bottom, right, top, left


# --------------------------------------------------------------------------- builders

def build(vertices, faces, roles, stitch, yarns) -> StitchMesh:
    offsets = np.r_[0, np.cumsum([len(f) for f in faces])]
    yarn_offsets = np.r_[0, np.cumsum([len(y) for y in yarns])]
    flat = [v for f in faces for v in f]
    return StitchMesh(np.asarray(vertices, dtype=float).reshape(-1, 3), offsets, np.array(flat, dtype=np.int64),
                      np.array([int(r) for rs in roles for r in rs], dtype=np.int64),
                      np.array([int(s) for s in stitch], dtype=np.int64), yarn_offsets,
                      np.array([f for y in yarns for f in y], dtype=np.int64))


def parts(sm: StitchMesh) -> dict:
    """The mesh as editable lists (keywords of :func:`build`)."""
    off, fv, role = sm.face_offsets.tolist(), sm.face_vertices.tolist(), sm.halfedge_role.tolist()
    return dict(vertices=sm.vertices.tolist(),
                faces=[fv[off[f]:off[f + 1]] for f in range(sm.n_faces)],
                roles=[role[off[f]:off[f + 1]] for f in range(sm.n_faces)],
                stitch=sm.stitch.tolist(), yarns=sm.yarns())


def flipped(face, roles):
    """The face with its corners reversed, each edge keeping its role."""
    n = len(face)
    return face[::-1], [roles[(n - 2 - k) % n] for k in range(n)]


def torus(n_cols=8, n_rows=6, major=20.0, minor=6.0) -> StitchMesh:
    """Closed torus of knit quads, normals outward; every row (around the major circle) is a closed yarn.

    Face (i, j) is index ``j * n_cols + i``.
    """
    u, v = np.meshgrid(np.arange(n_cols) / n_cols * 2 * np.pi, np.arange(n_rows) / n_rows * 2 * np.pi, indexing="ij")
    r = major + minor * np.cos(v)
    vertices = np.stack([r * np.cos(u), r * np.sin(u), minor * np.sin(v)], -1).reshape(-1, 3)

    def index(i, j):
        return (i % n_cols) * n_rows + j % n_rows
    faces = [[index(i, j), index(i + 1, j), index(i + 1, j + 1), index(i, j + 1)]
             for j in range(n_rows) for i in range(n_cols)]
    return build(vertices, faces, [KNIT_ROLES] * len(faces), [Stitch.KNIT] * len(faces),
                 [[j * n_cols + i for i in range(n_cols)] for j in range(n_rows)])


def plane(n_cols=4, n_rows=3) -> StitchMesh:
    """Flat grid of knit quads (normal +z); every row is an open yarn from the left to the right boundary."""
    def index(i, j):
        return i * (n_rows + 1) + j
    vertices = [[i, j, 0.0] for i in range(n_cols + 1) for j in range(n_rows + 1)]
    faces = [[index(i, j), index(i + 1, j), index(i + 1, j + 1), index(i, j + 1)]
             for j in range(n_rows) for i in range(n_cols)]
    return build(vertices, faces, [KNIT_ROLES] * len(faces), [Stitch.KNIT] * len(faces),
                 [[j * n_cols + i for i in range(n_cols)] for j in range(n_rows)])


def serpentine(n_cols=4) -> StitchMesh:
    """Two rows of a flat strip worked as one open yarn that turns through two row_end quads on the right.

    Row 0 runs left to right, its last face turns up (wale left and top);
    row 1 starts there (wale bottom and left) and runs back to the left
    boundary.
    """
    sm = plane(n_cols, 2)
    p = parts(sm)
    last0, last1 = n_cols - 1, 2 * n_cols - 1
    p["roles"][last0] = [B, T, W, W]  # read from the top edge: wale, wale, bottom, top
    p["roles"][last1] = [W, B, T, W]  # read from the left edge: wale, wale, bottom, top
    p["stitch"][last0] = p["stitch"][last1] = Stitch.ROW_END
    p["yarns"] = [list(range(n_cols)) + list(range(2 * n_cols - 1, n_cols - 1, -1))]
    return build(**p)


def pentagons() -> StitchMesh:
    """Three open rows: 2 stitches, an increase to 3, a decrease back to 2 (flat, normal +z)."""
    names = ["a0", "a1", "a2", "b0", "b1", "bm", "b2", "c0", "c1", "cm", "c2", "d0", "d1", "d2"]
    x = {"0": 0.0, "1": 1.0, "m": 1.5, "2": 2.0}
    vertices = [[x[n[1]], "abcd".index(n[0]), 0.0] for n in names]
    i = {n: k for k, n in enumerate(names)}
    faces = [["a0", "a1", "b1", "b0"], ["a1", "a2", "b2", "bm", "b1"],
             ["b0", "b1", "c1", "c0"], ["b1", "bm", "cm", "c1"], ["bm", "b2", "c2", "cm"],
             ["c0", "c1", "d1", "d0"], ["c1", "cm", "c2", "d2", "d1"]]
    roles = [KNIT_ROLES, [B, W, T, T, W], KNIT_ROLES, KNIT_ROLES, KNIT_ROLES, KNIT_ROLES, [B, B, W, T, W]]
    stitch = [Stitch.KNIT, Stitch.INCREASE, Stitch.KNIT, Stitch.KNIT, Stitch.KNIT, Stitch.KNIT, Stitch.DECREASE]
    return build(vertices, [[i[n] for n in f] for f in faces], roles, stitch, [[0, 1], [2, 3, 4], [5, 6]])


def broken(sm: StitchMesh, edit) -> StitchMesh:
    p = parts(sm)
    edit(p)
    return build(**p)


def only(report, rule: str, count: int | None = None) -> None:
    """The report breaks exactly ``rule`` (``count`` times when given)."""
    assert not report.ok
    assert list(report.rule_counts) == [rule], report.violations
    if count is not None:
        assert report.rule_counts[rule] == count, report.violations
    assert all(v.startswith(rule + ": ") for v in report.violations)


# --------------------------------------------------------------------------- valid meshes

def test_torus_is_valid_with_closed_yarns():
    report = validate_stitchmesh(torus(8, 6))
    assert report.ok, report.violations
    assert report.violations == [] and report.n_violations == 0 and report.rule_counts == {}
    c = report.counts
    assert (c["faces"], c["knit"], c["increase"], c["decrease"], c["row_end"]) == (48, 48, 0, 0, 0)
    assert (c["yarns"], c["closed_yarns"], c["open_yarns"]) == (6, 6, 0)
    assert (c["interior_edges"], c["boundary_edges"], c["non_manifold_edges"]) == (96, 0, 0)
    assert (c["wale_edges"], c["course_edges"], c["wale_mismatches"]) == (48, 48, 0)
    assert report.summary() == ("stitch mesh ok: 48 faces (48 knit), 6 yarns (6 closed, 0 open), "
                                "0 wale-direction mismatches")


@pytest.mark.parametrize("n_cols", [1, 2, 5])
def test_plane_rows_are_open_yarns(n_cols):
    report = validate_stitchmesh(plane(n_cols, 3))
    assert report.ok, report.violations
    c = report.counts
    assert (c["yarns"], c["closed_yarns"], c["open_yarns"]) == (3, 0, 3)
    assert c["boundary_edges"] == 2 * (n_cols + 3)


def test_serpentine_strip_turns_through_row_ends():
    report = validate_stitchmesh(serpentine(4))
    assert report.ok, report.violations
    c = report.counts
    assert (c["knit"], c["row_end"], c["yarns"], c["open_yarns"]) == (6, 2, 1, 1)
    assert (c["wale_edges"], c["course_edges"]) == (7, 3)


def test_increase_and_decrease_pentagons():
    report = validate_stitchmesh(pentagons())
    assert report.ok, report.violations
    c = report.counts
    assert (c["knit"], c["increase"], c["decrease"], c["open_yarns"]) == (5, 1, 1, 3)
    assert report.summary().startswith("stitch mesh ok: 7 faces (5 knit, 1 increase, 1 decrease), 3 yarns")


@pytest.mark.parametrize("make", [torus, plane, serpentine, pentagons])
def test_json_round_trip_stays_valid(make):
    sm = make()
    back = stitchmesh_from_json(stitchmesh_to_json(sm))
    assert validate_stitchmesh(back).counts == validate_stitchmesh(sm).counts
    assert validate_stitchmesh(back).ok


def test_wale_direction_mismatch_is_counted_not_a_violation():
    # swap bottom and top of one torus face: still a knit face, but top/top below and bottom/bottom above
    sm = broken(torus(), lambda p: p["roles"].__setitem__(9, [T, W, B, W]))
    report = validate_stitchmesh(sm)
    assert report.ok, report.violations
    assert report.counts["wale_mismatches"] == 2
    assert report.summary().endswith("2 wale-direction mismatches")


# --------------------------------------------------------------------------- one rule broken at a time

def test_index_out_of_range():
    def edit(p):
        p["faces"][3][1] = 999
    report = validate_stitchmesh(broken(plane(), edit))
    only(report, "index", 1)
    assert report.violations[0] == "index: corner 13 of face 3 is vertex 999, but there are 20 vertices"

    report = validate_stitchmesh(broken(plane(), lambda p: p["yarns"][1].append(77)))
    only(report, "index", 1)
    assert "yarn 1 visits face 77, but there are 12 faces" in report.violations[0]

    report = validate_stitchmesh(broken(plane(), lambda p: p["roles"][2].__setitem__(0, 7)))
    only(report, "index", 1)
    assert "face 2 has role code 7" in report.violations[0]


def test_face_with_two_corners():
    def edit(p):
        p["faces"].append([0, 1])
        p["roles"].append([W, W])
        p["stitch"].append(Stitch.KNIT)
        p["yarns"].append([7])
    report = validate_stitchmesh(broken(pentagons(), edit))
    assert "face-size" in report.rule_counts
    assert "face-size: face 7 has 2 corners; a face needs at least 3" in report.violations


def test_face_repeating_a_corner():
    def edit(p):
        p["faces"][4][2] = p["faces"][4][0]
    report = validate_stitchmesh(broken(plane(), edit))
    assert report.rule_counts.get("face-corners") == 1
    assert any(v.startswith("face-corners: face 4 visits vertex") for v in report.violations)


def test_edge_of_three_faces():
    sm = torus()
    u, v = sm.face_vertices[1], sm.face_vertices[2]  # the right wale edge of face 0

    def edit(p):
        n = len(p["vertices"])
        p["vertices"] += [[0.0, 0.0, 50.0], [0.0, 1.0, 50.0]]
        p["faces"].append([int(u), int(v), n, n + 1])
        p["roles"].append([W, B, W, T])
        p["stitch"].append(Stitch.KNIT)
        p["yarns"].append([sm.n_faces])
    report = validate_stitchmesh(broken(sm, edit))
    assert report.rule_counts.get("non-manifold-edge") == 1
    lo, hi = sorted((int(u), int(v)))
    assert f"non-manifold-edge: edge ({lo}, {hi}) is shared by 3 faces (0, 1, {sm.n_faces}); " \
           f"at most 2 may share one" in report.violations


def test_one_face_flipped_breaks_the_orientation():
    def edit(p):
        p["faces"][10], p["roles"][10] = flipped(p["faces"][10], p["roles"][10])
    report = validate_stitchmesh(broken(torus(), edit))
    assert report.rule_counts.get("orientation") == 4
    assert any(v.startswith("orientation: faces ") and " 10" in v.split(";")[0] for v in report.violations)
    assert "inside-out" not in report.rule_counts


def test_inside_out_torus():
    def edit(p):
        for f in range(len(p["faces"])):
            p["faces"][f], p["roles"][f] = flipped(p["faces"][f], p["roles"][f])
    report = validate_stitchmesh(broken(torus(), edit))
    only(report, "inside-out", 1)
    assert report.violations[0].startswith("inside-out: the closed surface of face 0 encloses a negative volume")
    # the same flip of an open surface just looks at it from below: still valid
    assert validate_stitchmesh(broken(plane(), edit)).ok


@pytest.mark.parametrize("squash, inside_out", [(1e-3, False), (0.2, True)])
def test_a_flat_closed_surface_has_no_inside(squash, inside_out):
    """Two sheets lying on each other (a blade thinner than a stitch) enclose ~0 volume of either sign.

    A torus flattened to a thousandth of its height and flipped is not called inside-out; one
    flattened to a fifth and flipped still is.
    """
    def edit(p):
        p["vertices"] = [[x, y, z * squash] for x, y, z in p["vertices"]]
        for f in range(len(p["faces"])):
            p["faces"][f], p["roles"][f] = flipped(p["faces"][f], p["roles"][f])
    report = validate_stitchmesh(broken(torus(), edit))
    if inside_out:
        only(report, "inside-out", 1)
    else:
        assert report.ok, report.violations


def test_two_quads_touching_at_one_vertex():
    vertices = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 1, 0], [2, 2, 0], [1, 2, 0]]
    sm = build(vertices, [[0, 1, 2, 3], [2, 4, 5, 6]], [KNIT_ROLES] * 2, [Stitch.KNIT] * 2, [[0], [1]])
    report = validate_stitchmesh(sm)
    only(report, "non-manifold-vertex", 1)
    assert report.violations == ["non-manifold-vertex: vertex 2: its faces form more than one fan around it"]


def test_pentagon_labelled_knit():
    report = validate_stitchmesh(broken(pentagons(), lambda p: p["stitch"].__setitem__(1, Stitch.KNIT)))
    only(report, "stitch-shape", 1)
    assert report.violations == ["stitch-shape: face 1 is knit but has 5 corners; knit faces have 4 "
                                 "(wale, bottom, wale, top)"]


def test_increase_labelled_decrease():
    report = validate_stitchmesh(broken(pentagons(), lambda p: p["stitch"].__setitem__(1, Stitch.DECREASE)))
    only(report, "stitch-roles", 1)
    assert report.violations == ["stitch-roles: face 1 is decrease but its edge roles read bottom, wale, top, "
                                 "top, wale; decrease reads wale, bottom, bottom, wale, top, cyclically"]


def test_knit_labelled_row_end():
    report = validate_stitchmesh(broken(torus(), lambda p: p["stitch"].__setitem__(3, Stitch.ROW_END)))
    only(report, "stitch-roles", 1)
    assert "row_end reads wale, wale, top, bottom or wale, wale, bottom, top" in report.violations[0]


def test_row_end_labelled_knit():
    report = validate_stitchmesh(broken(serpentine(), lambda p: p["stitch"].__setitem__(3, Stitch.KNIT)))
    only(report, "stitch-roles", 1)
    assert report.violations[0].startswith("stitch-roles: face 3 is knit but its edge roles read bottom, top, "
                                           "wale, wale")


def test_knit_face_with_two_bottoms():
    report = validate_stitchmesh(broken(torus(), lambda p: p["roles"].__setitem__(9, [B, W, B, W])))
    only(report, "stitch-roles", 1)
    assert report.counts["wale_mismatches"] == 1  # its top edge, now bottom/bottom


def test_wale_meets_course():
    # turn one torus face by a quarter: a valid knit face on its own, but across all four edges the
    # neighbours disagree (and the yarn through it loses its wale links)
    report = validate_stitchmesh(broken(torus(), lambda p: p["roles"].__setitem__(9, [W, T, W, B])))
    assert report.rule_counts["edge-roles"] == 4
    assert "stitch-roles" not in report.rule_counts
    edge = [v for v in report.violations if v.startswith("edge-roles:")][0]
    assert " in face 9" in edge and edge.endswith("an interior edge is wale on both sides or course "
                                                  "(top/bottom) on both")


def test_empty_yarn():
    report = validate_stitchmesh(broken(torus(), lambda p: p["yarns"].append([])))
    only(report, "yarn-empty", 1)
    assert report.violations == ["yarn-empty: yarn 6 has no faces"]


def test_face_on_no_yarn():
    def edit(p):
        p["yarns"][0] = p["yarns"][0][1:]  # the ring loses its first face: open, ends off the boundary
    report = validate_stitchmesh(broken(torus(), edit))
    assert report.rule_counts["yarn-cover"] == 1
    assert "yarn-cover: face 0 is on no yarn; every face is on exactly one yarn" in report.violations
    assert report.counts["open_yarns"] == 1


def test_face_visited_twice():
    report = validate_stitchmesh(broken(plane(), lambda p: p["yarns"][2].append(7)))
    assert report.rule_counts["yarn-cover"] == 1
    assert "yarn-cover: face 7 is visited 2 times (by yarns 1, 2); once is the rule" in report.violations


def test_consecutive_faces_without_a_shared_wale_edge():
    def edit(p):
        row = p["yarns"][1]
        row[2], row[5] = row[5], row[2]
    report = validate_stitchmesh(broken(torus(), edit))
    only(report, "yarn-link", 4)
    assert "yarn-link: yarn 1 goes from face 9 to face 13 (positions 1 and 2), which share no wale edge" \
        in report.violations


def test_yarn_across_a_course_edge():
    # rows 0 and 1 of the plane as one yarn: the step up from face 3 to face 7 crosses a course edge
    def edit(p):
        p["yarns"][0:2] = [p["yarns"][0] + p["yarns"][1][::-1]]
    report = validate_stitchmesh(broken(plane(), edit))
    only(report, "yarn-link", 1)
    assert report.violations == ["yarn-link: yarn 0 goes from face 3 to face 7 (positions 3 and 4), "
                                 "which share no wale edge"]


def test_open_yarn_ending_inside():
    def edit(p):
        p["yarns"][0:1] = [[0, 1], [2, 3]]
    report = validate_stitchmesh(broken(plane(4, 3), edit))
    assert set(report.rule_counts) == {"yarn-open-end", "yarn-stops-early"}
    assert report.rule_counts["yarn-open-end"] == 2
    assert ("yarn-open-end: yarn 0 is open but ends at face 1, which has no wale edge on the boundary; "
            "an open yarn starts and ends at the boundary") in report.violations
    assert "yarn-open-end: yarn 1 is open but starts at face 2, which has no wale edge on the boundary; " \
           "an open yarn starts and ends at the boundary" in report.violations
    assert ("yarn-stops-early: yarn 0 stops early at its last face 1, but that face's wale neighbour 2 is "
            "not on the yarn") in report.violations


def test_open_yarn_cut_out_of_a_ring():
    def edit(p):
        p["yarns"][0:1] = [p["yarns"][0][:-1], p["yarns"][0][-1:]]
    report = validate_stitchmesh(broken(torus(8, 6), edit))
    assert report.counts["open_yarns"] == 2 and report.counts["closed_yarns"] == 5
    assert report.rule_counts["yarn-open-end"] == 3
    assert report.rule_counts["yarn-stops-early"] == 4


def test_one_face_yarns_stop_early():
    # each face of a two-face row on its own yarn: both ends touch the boundary, yet each yarn stops
    # before its wale neighbour
    def edit(p):
        p["yarns"] = [[0], [1]]
    report = validate_stitchmesh(broken(plane(2, 1), edit))
    only(report, "yarn-stops-early", 2)
    assert report.violations == [
        "yarn-stops-early: yarn 0 stops early at its last face 0, but that face's wale neighbour 1 is not on the yarn",
        "yarn-stops-early: yarn 1 stops early at its last face 1, but that face's wale neighbour 0 is not on the yarn"]


# --------------------------------------------------------------------------- the report

def test_violations_are_capped_but_counted():
    report = validate_stitchmesh(broken(torus(8, 8), lambda p: p.__setitem__("yarns", [])))
    only(report, "yarn-cover", 64)
    assert len(report.violations) == 50 and report.n_violations == 64
    assert report.summary().startswith("stitch mesh invalid: 64 violations (yarn-cover 64); first: "
                                       "yarn-cover: face 0 is on no yarn")
    assert len(validate_stitchmesh(broken(torus(8, 8), lambda p: p.__setitem__("yarns", [])),
                                   max_violations=3).violations) == 3


def test_rule_counts_follow_the_rule_order():
    def edit(p):
        p["yarns"].append([])
        p["stitch"][0] = Stitch.ROW_END
    report = validate_stitchmesh(broken(torus(), edit))
    assert list(report.rule_counts) == ["stitch-roles", "yarn-empty"]
    assert list(report.rule_counts) == [r for r in RULES if r in report.rule_counts]
    assert report.summary() == ("stitch mesh invalid: 2 violations (stitch-roles 1, yarn-empty 1); first: "
                                + report.violations[0])
