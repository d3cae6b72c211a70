"""Knitting direction assignment (knitfab.orient) on hand-made labelled meshes.

The builders here are shared with test_subdivide.py. Labels per face are
given as strings: ``"CWCW"`` is course, wale, course, wale from the first
corner on.
"""

import itertools

import numpy as np
import pytest

from knitfab.errors import InvalidInputError
from knitfab.knitmesh import Label, LabelledMesh, Role
from knitfab.orient import OrientOptions, OrientResult, assign_directions
from meta_graph import best_row_flips

W, C = int(Label.WALE), int(Label.COURSE)


def labelled(points, faces, labels) -> LabelledMesh:
    """A LabelledMesh from 2D or 3D points, corner lists and label strings."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[1] == 2:
        points = np.c_[points, np.zeros(len(points))]
    return LabelledMesh.from_lists(points, faces, [[W if ch == "W" else C for ch in text] for text in labels])


# --------------------------------------------------------------------------- builders

def torus_grid(n_u: int = 8, n_v: int = 6, shift: int = 0) -> LabelledMesh:
    """A closed torus of n_u x n_v quads whose rows run around the u direction (all closed).

    ``shift`` glues the u seam ``shift`` quads up: with 1 the rows join into
    one helix whose top side faces its own bottom side.
    """
    i, j = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
    i, j = i.ravel(), j.ravel()
    t, p = 2 * np.pi * i / n_u, 2 * np.pi * j / n_v
    r = 10 + 3 * np.cos(p)
    points = np.stack([r * np.cos(t), r * np.sin(t), 3 * np.sin(p)], 1)

    def v(a, b):
        return (a % n_u) * n_v + (b + shift * (a // n_u)) % n_v
    faces = np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)], 1).tolist()
    return labelled(points, faces, ["CWCW"] * len(faces))


def cylinder_band(n_around: int = 8, n_up: int = 3, *, rows_around: bool = True) -> LabelledMesh:
    """An open tube of quads. ``rows_around``: closed rows around the tube, course
    edges on both rims; otherwise rows run up the tube and end at wale rim edges."""
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_up + 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    t = 2 * np.pi * i / n_around
    points = np.stack([5 * np.cos(t), 5 * np.sin(t), 2.0 * j], 1)
    fi, fj = np.meshgrid(np.arange(n_around), np.arange(n_up), indexing="ij")
    fi, fj = fi.ravel(), fj.ravel()

    def v(a, b):
        return (a % n_around) * (n_up + 1) + b
    faces = np.stack([v(fi, fj), v(fi + 1, fj), v(fi + 1, fj + 1), v(fi, fj + 1)], 1).tolist()
    return labelled(points, faces, ["CWCW" if rows_around else "WCWC"] * len(faces))


def strip_with_row_ends(length: int = 4, n_rows: int = 3) -> LabelledMesh:
    """A flat strip: rows of ``length`` quads, each closed at both ends by a
    row-end triangle (course, course, wale)."""
    points, index = [], {}

    def v(x, y):
        return index.setdefault((x, y), len(index))
    faces, labels = [], []
    for j in range(n_rows):
        for x in range(length):
            faces.append([v(x, j), v(x + 1, j), v(x + 1, j + 1), v(x, j + 1)])
            labels.append("CWCW")
        faces.append([v(length, j), v(length + 0.5, j + 0.5), v(length, j + 1)])
        labels.append("CCW")
        faces.append([v(0, j), v(0, j + 1), v(-0.5, j + 0.5)])
        labels.append("WCC")
    points = sorted(index, key=index.get)
    return labelled(points, faces, labels)


def gain_patch() -> LabelledMesh:
    """Three open rows; the middle one has a triangle with two wale edges
    between two quads: four course edges below it, three above."""
    pts = {}

    def v(x, y):
        return pts.setdefault((x, y), len(pts))
    faces = [[v(x, 0), v(x + 1, 0), v(x + 1, 1), v(x, 1)] for x in range(4)]
    labels = ["CWCW"] * 4
    faces += [[v(0, 1), v(1, 1), v(1, 2), v(0, 2)], [v(1, 1), v(2, 1), v(1, 2)],
              [v(2, 1), v(3, 1), v(3, 2), v(1, 2)], [v(3, 1), v(4, 1), v(4, 2), v(3, 2)]]
    labels += ["CWCW", "CWW", "CWCW", "CWCW"]
    faces += [[v(0, 2), v(1, 2), v(1, 3), v(0, 3)], [v(1, 2), v(3, 2), v(3, 3), v(1, 3)],
              [v(3, 2), v(4, 2), v(4, 3), v(3, 3)]]
    labels += ["CWCW"] * 3
    return labelled(sorted(pts, key=pts.get), faces, labels)


def wrapped_row_end(n: int = 3) -> LabelledMesh:
    """A row A of n quads ending in a row-end triangle, and a row B wrapping
    around that end: B's inner side faces both sides of A (a half-index
    singularity), so n + 1 of the 2n + 2 course edges between them mismatch."""
    pts = {}

    def v(x, y):
        return pts.setdefault((x, y), len(pts))
    t, r = v(n + 1, 0.5), v(n + 2, 0.5)
    faces, labels = [], []
    for x in range(n):  # row A
        faces.append([v(x, 0), v(x + 1, 0), v(x + 1, 1), v(x, 1)])
        labels.append("CWCW")
    faces.append([v(n, 0), t, v(n, 1)])
    labels.append("CCW")
    for x in range(n - 1):  # row B above and below A
        faces.append([v(x, 1), v(x + 1, 1), v(x + 1, 2), v(x, 2)])
        faces.append([v(x, -1), v(x + 1, -1), v(x + 1, 0), v(x, 0)])
        labels += ["CWCW", "CWCW"]
    faces.append([v(n - 1, 1), v(n, 1), v(n + 1, 2), v(n - 1, 2)])
    faces.append([v(n - 1, -1), v(n + 1, -1), v(n, 0), v(n - 1, 0)])
    faces.append([v(n, 1), t, r, v(n + 1, 2)])
    faces.append([v(n, 0), v(n + 1, -1), r, t])
    labels += ["CWCW", "CWCW", "CWCW", "WCWC"]
    return labelled(sorted(pts, key=pts.get), faces, labels)


def u_turn(n: int = 3) -> LabelledMesh:
    """One row that runs right below y = 0, turns through a triangle with two
    wale edges and runs back left above it: its inner side faces itself, so
    all n course edges along y = 0 mismatch whatever the direction."""
    pts = {}

    def v(x, y):
        return pts.setdefault((x, y), len(pts))
    faces, labels = [], []
    for x in range(n - 1):
        faces.append([v(x, -1), v(x + 1, -1), v(x + 1, 0), v(x, 0)])
        faces.append([v(x, 0), v(x + 1, 0), v(x + 1, 1), v(x, 1)])
        labels += ["CWCW", "CWCW"]
    faces.append([v(n - 1, -1), v(n + 0.5, -1), v(n, 0), v(n - 1, 0)])
    faces.append([v(n - 1, 0), v(n, 0), v(n + 0.5, 1), v(n - 1, 1)])
    faces.append([v(n, 0), v(n + 0.5, -1), v(n + 0.5, 1)])
    labels += ["CWCW", "CWCW", "WCW"]
    return labelled(sorted(pts, key=pts.get), faces, labels)


ALL_BUILDERS = {"torus": torus_grid, "helix": lambda: torus_grid(6, 4, shift=1), "band_closed_rows": cylinder_band,
                "band_open_rows": lambda: cylinder_band(rows_around=False), "strip": strip_with_row_ends,
                "gain": gain_patch, "wrap": wrapped_row_end, "u_turn": u_turn}


# --------------------------------------------------------------------------- helpers

def interior_course_pairs(mesh: LabelledMesh) -> tuple[np.ndarray, np.ndarray]:
    """(a, b): the two half-edges of every interior course edge."""
    faces, _ = mesh.to_lists()
    where = {}
    for f, face in enumerate(faces):
        for k in range(len(face)):
            where[(face[k], face[(k + 1) % len(face)])] = mesh.face_offsets[f] + k
    a, b = [], []
    for (u, w), c in where.items():
        if u < w and (w, u) in where and mesh.halfedge_label[c] == C:
            a.append(c)
            b.append(where[(w, u)])
    return np.array(a, dtype=np.int64), np.array(b, dtype=np.int64)


def mismatches(mesh: LabelledMesh, role: np.ndarray) -> int:
    a, b = interior_course_pairs(mesh)
    return int(np.sum(role[a] == role[b]))


def check_result(res: OrientResult) -> None:
    """Invariants of any direction assignment."""
    mesh = res.mesh
    label = mesh.halfedge_label
    assert np.all((res.halfedge_role == int(Role.WALE)) == (label == W))
    # every face in one row; rows chain through shared wale edges
    assert sorted(res.row_faces.tolist()) == list(range(mesh.n_faces))
    assert np.all(res.face_row[res.row_faces] == np.repeat(np.arange(res.n_rows), np.diff(res.row_offsets)))
    faces, _ = mesh.to_lists()
    for row, closed in zip(res.rows(), res.row_closed.tolist()):
        pairs = list(zip(row, row[1:] + ([row[0]] if closed and len(row) > 1 else [])))
        for f, g in pairs:
            shared = {frozenset(e) for e in zip(faces[f], faces[f][1:] + faces[f][:1])} & \
                     {frozenset(e) for e in zip(faces[g], faces[g][1:] + faces[g][:1])}
            assert shared, (f, g)
    # within a face one course side is bottom, the other top, except on
    # triangles with two wale edges (one course edge)
    for f in range(mesh.n_faces):
        lo, hi = mesh.face_offsets[f], mesh.face_offsets[f + 1]
        course = res.halfedge_role[lo:hi][label[lo:hi] == C]
        if len(course) == 2:
            assert sorted(course.tolist()) == [int(Role.BOTTOM), int(Role.TOP)], f
    assert res.stats["mismatches"] == mismatches(mesh, res.halfedge_role)
    assert res.stats["course_edges"] == len(interior_course_pairs(mesh)[0])


def brute_force_mismatches(res: OrientResult) -> int:
    """Fewest mismatches over all 2^rows choices of bottom/top per row."""
    course = res.mesh.halfedge_label == C
    row_of_corner = res.face_row[res.mesh.mesh().corner_face()]
    best = None
    for flips in itertools.product([0, 1], repeat=res.n_rows):
        flip = np.asarray(flips)[row_of_corner].astype(bool) & course
        role = np.where(flip, 3 - res.halfedge_role, res.halfedge_role)
        value = mismatches(res.mesh, role)
        best = value if best is None else min(best, value)
    return best


# --------------------------------------------------------------------------- tests

@pytest.mark.parametrize("name", sorted(ALL_BUILDERS))
def test_invariants(name):
    res = assign_directions(ALL_BUILDERS[name]())
    check_result(res)


def test_torus_rows_closed_no_mismatch():
    res = assign_directions(torus_grid(8, 6))
    assert res.n_rows == 6 and res.row_closed.all()
    assert res.stats["mismatches"] == 0 and res.stats["solver"]["status"] == "none"
    assert res.stats["meta_nodes"] == 6 and res.stats["meta_edges"] == 6
    assert res.stats["components"] == 1


def test_helix_row_faces_itself_consistently():
    res = assign_directions(torus_grid(6, 4, shift=1))
    assert res.n_rows == 1 and res.row_closed[0] and len(res.row_faces) == 24
    # its top side faces its bottom side: a self-connection that never mismatches
    assert res.stats["meta_edges"] == 1 and res.stats["mismatches"] == 0


def test_cylinder_band_closed_and_open_rows():
    closed = assign_directions(cylinder_band(8, 3))
    assert closed.n_rows == 3 and closed.row_closed.all() and closed.stats["mismatches"] == 0
    opened = assign_directions(cylinder_band(8, 3, rows_around=False))
    assert opened.n_rows == 8 and not opened.row_closed.any() and opened.stats["mismatches"] == 0
    # each open row starts at its face on the bottom rim, entered through the rim edge
    for row, entry in zip(opened.rows(), np.split(opened.row_entry, opened.row_offsets[1:-1])):
        assert len(row) == 3 and entry[0] >= 0


def test_strip_rows_end_in_triangles():
    mesh = strip_with_row_ends(4, 3)
    res = assign_directions(mesh)
    assert res.n_rows == 3 and not res.row_closed.any()
    assert all(len(row) == 6 for row in res.rows())
    assert res.stats["mismatches"] == 0
    sizes = mesh.mesh().face_sizes()
    for row in res.rows():
        assert sizes[row[0]] == 3 and sizes[row[-1]] == 3


def test_wrapped_row_end_is_a_forced_half_mismatch():
    res = assign_directions(wrapped_row_end(3))
    assert res.n_rows == 2
    assert res.stats["course_edges"] == 8
    assert res.stats["mismatches"] == 4 == brute_force_mismatches(res)
    assert res.stats["mismatch_percent"] == 50.0


def test_u_turn_faces_itself():
    res = assign_directions(u_turn(3))
    assert res.n_rows == 1 and not res.row_closed[0]
    assert res.stats["mismatches"] == res.stats["forced_mismatches"] == 3
    assert brute_force_mismatches(res) == 3


def test_several_components_are_independent():
    parts = [torus_grid(6, 4), wrapped_row_end(2), strip_with_row_ends(3, 2)]
    points, faces, labels, start = [], [], [], 0
    for mesh in parts:
        f, lab = mesh.to_lists()
        points.append(mesh.vertices)
        faces += [[v + start for v in face] for face in f]
        labels += lab
        start += len(mesh.vertices)
    merged = LabelledMesh.from_lists(np.concatenate(points), faces, labels)
    res = assign_directions(merged)
    check_result(res)
    assert res.stats["components"] == 3
    assert res.stats["mismatches"] == 3  # only the wrap: n + 1 with n = 2


def test_same_input_same_output():
    a = assign_directions(wrapped_row_end(4))
    b = assign_directions(wrapped_row_end(4))
    for name in ("halfedge_role", "row_offsets", "row_faces", "row_entry", "row_closed", "face_row"):
        assert np.array_equal(getattr(a, name), getattr(b, name))


def test_default_direction_bottom_on_the_right():
    """Unforced rows have their right side (walking from the first face) at the bottom."""
    res = assign_directions(strip_with_row_ends(3, 1))
    mesh = res.mesh
    first = res.rows()[0][0]
    lo = mesh.face_offsets[first]
    # the first face is a row-end triangle, left through its only wale edge
    assert res.row_entry[0] == -1 and mesh.mesh().face_sizes()[first] == 3
    # counter-clockwise after the exit comes the left course edge, then the right one
    k = int(np.flatnonzero(mesh.halfedge_label[lo:lo + 3] == W)[0])
    assert res.halfedge_role[lo + (k + 2) % 3] == int(Role.BOTTOM)
    assert res.halfedge_role[lo + (k + 1) % 3] == int(Role.TOP)


def _random_problem(rng, n, k):
    a, b = rng.integers(0, n, k), rng.integers(0, n, k)
    return a, b, rng.integers(0, 2, k), rng.integers(1, 5, k)


def test_best_row_flips_matches_brute_force():
    rng = np.random.default_rng(7)
    statuses = set()
    for _ in range(40):
        n = int(rng.integers(1, 10))
        a, b, parity, weight = _random_problem(rng, n, int(rng.integers(0, 22)))
        x, info = best_row_flips(n, a, b, parity, weight)
        best = min(int(weight[(np.asarray(xs)[a] ^ np.asarray(xs)[b]) != parity].sum())
                   for xs in itertools.product([0, 1], repeat=n))
        assert info["mismatches"] == best == int(weight[(x[a] ^ x[b]) != parity].sum())
        statuses.add(info["solver"]["status"])
    # the colouring, the reductions and the integer program all took part
    assert {"none", "reduced", "optimal"} <= statuses


def test_best_row_flips_time_limit_keeps_a_solution():
    rng = np.random.default_rng(3)
    n = 250
    a, b, parity, weight = _random_problem(rng, n, 3 * n)
    x, info = best_row_flips(n, a, b, parity, weight, time_limit=0.2)
    solver = info["solver"]
    assert solver["status"] == "time_limit"
    assert solver["bound"] is None or solver["bound"] <= solver["objective"]
    assert info["mismatches"] == int(weight[(x[a] ^ x[b]) != parity].sum())


def test_time_limit_option_reaches_the_stats():
    res = assign_directions(wrapped_row_end(2), OrientOptions(time_limit=1.0))
    assert res.stats["solver"]["status"] in ("none", "reduced", "optimal")


@pytest.mark.parametrize("faces, labels, match", [
    ([[0, 1, 2, 3, 4]], ["CWCWC"], "not triangles or quads"),
    ([[0, 1, 2, 3]], ["WWCC"], "labelling rules"),
    ([[0, 1, 2]], ["CCC"], "labelling rules"),
    ([[0, 1, 2]], ["WWW"], "labelling rules"),
    ([[0, 1, 2, 3], [1, 5, 6, 2]], ["CWCW", "CCWC"], "labelling rules"),
    ([[0, 1, 2, 3], [1, 5, 6, 2]], ["CWCW", "CWCW"], None),
    ([[0, 1, 2, 3], [1, 5, 6, 2]], ["CWCW", "WCWC"], "wale on one side and course"),
    ([[0, 1, 2, 3], [2, 6, 5, 1]], ["CWCW", "CWCW"], "not oriented"),
])
def test_bad_labelled_meshes(faces, labels, match):
    points = [(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 2), (2, 0), (2, 1)]
    mesh = labelled(points, faces, labels)
    if match is None:
        assign_directions(mesh)
        return
    with pytest.raises(InvalidInputError, match=match):
        assign_directions(mesh)


# --------------------------------------------------------------------------- the T-join on real labellings

def meta_graph_optimum(res: OrientResult) -> int:
    """Fewest mismatches by the independent meta-graph program (best_row_flips) from res's rows."""
    a, b = interior_course_pairs(res.mesh)
    corner_face = res.mesh.mesh().corner_face()
    ra, rb = res.face_row[corner_face[a]], res.face_row[corner_face[b]]
    # x = 0 (keep res's choice) satisfies an edge exactly when it is matched now
    parity = (res.halfedge_role[a] == res.halfedge_role[b]).astype(np.int64)
    _, info = best_row_flips(res.n_rows, ra, rb, parity, np.ones(len(a), dtype=np.int64))
    return info["mismatches"]


@pytest.mark.parametrize("name", ["sphere", "torus", "plane", "cylinder"])
def test_tjoin_matches_the_meta_graph_program(name):
    from test_label import remeshed

    from knitfab.label import label

    res = assign_directions(label(remeshed(name)).mesh)
    check_result(res)
    stats = res.stats
    assert stats["solver"]["status"] in ("none", "optimal")
    assert stats["mismatches"] == meta_graph_optimum(res)
    # the vertex rows go to the matching (HiGHS only for the cycle rows of later rounds)
    assert stats["solver"]["status"] == "none" or stats["solver"]["first_round"] == "matching"
    if stats["solver"]["status"] == "optimal":
        assert stats["solver"]["bound"] == stats["solver"]["objective"]
    # every vertex where an odd number of mismatches must meet has one
    assert stats["odd_vertices"] <= 2 * stats["mismatches"]


def test_tjoin_on_a_torus_needs_cycle_rows():
    """A torus whose rows wind so that the relaxed T-join is in the wrong homology class."""
    from knitfab.orient import course_row_flips

    # rows: a ring of 4 rows around a torus; every course edge between row i and i+1 must match
    # with parity 1 except one ring edge with parity 0: an odd cycle of the meta-graph, so one
    # mismatch is forced, and it is never at a vertex (every vertex sees an even number)
    n = 4
    a = np.array([0, 1, 2, 3] * 2)
    b = np.array([1, 2, 3, 0] * 2)
    parity = np.array([1, 1, 1, 0] * 2)
    # two parallel course edges between each pair of rows, forming closed loops of course edges
    # around the torus: loop i has edges i and i + 4, meeting at vertices 2i and 2i + 1
    u = np.r_[np.arange(0, 8, 2), np.arange(0, 8, 2)]
    v = np.r_[np.arange(1, 8, 2), np.arange(1, 8, 2)]
    u, v = np.r_[u[:4], v[4:]], np.r_[v[:4], u[4:]]
    free = np.zeros(8, dtype=bool)
    x, info = course_row_flips(n, a, b, parity, u, v, free)
    assert info["mismatches"] == int(np.sum((x[a] ^ x[b]) != parity)) == 2
    assert info["odd_vertices"] == 0
    assert info["solver"]["status"] == "optimal" and info["solver"]["cuts"] >= 1


def test_handle_walk_puts_the_torus_class_right():
    """The same torus, with its generator loop given: the shortest closed walk of course edges that
    crosses it once (one of the course loops, two edges) is the optimum."""
    from knitfab.orient import course_row_flips

    a = np.array([0, 1, 2, 3] * 2)
    b = np.array([1, 2, 3, 0] * 2)
    parity = np.array([1, 1, 1, 0] * 2)
    u = np.r_[np.arange(0, 8, 2), np.arange(1, 8, 2)]
    v = np.r_[np.arange(1, 8, 2), np.arange(0, 8, 2)]
    free = np.zeros(8, dtype=bool)
    # the loop round the ring of rows crosses one edge of each course loop; the other generator
    # runs along the course loops and crosses none
    x, info = course_row_flips(4, a, b, parity, u, v, free, crossings=[np.array([0, 1, 2, 3]), np.array([], int)])
    assert info["solver"]["handle_walk"] == 2
    assert info["mismatches"] == int(np.sum((x[a] ^ x[b]) != parity)) == 2


def test_homology_crossings_two_loops_per_handle():
    from knitfab.orient import _halfedges, homology_crossings

    def crossings(mesh):
        he = _halfedges(mesh)
        poly = mesh.mesh()
        off = poly.face_offsets.astype(np.int64)
        nxt = off[he.corner_face] + (he.local + 1) % he.size[he.corner_face]
        ca = np.flatnonzero((he.label == int(Label.COURSE)) & (he.twin >= 0))
        ca = ca[ca < he.twin[ca]]
        return homology_crossings(he, poly.face_vertices.astype(np.int64), nxt, ca), ca, poly.face_vertices

    n_u, n_v = 8, 6
    loops, ca, fv = crossings(torus_grid(n_u, n_v))
    assert len(loops) == 2
    # the course edges run round u in n_v closed loops; each goes round the handle (crosses some
    # generator an odd number of times) and any two of them bound an annulus (cross each the same)
    ring = fv[ca] % n_v      # the course edge from vertex (i, j) to (i + 1, j) lies on loop j
    vectors = {tuple(int(np.isin(np.flatnonzero(ring == j), g).sum() % 2) for g in loops) for j in range(n_v)}
    assert len(vectors) == 1 and vectors != {(0, 0)}
    assert crossings(cylinder_band())[0] is None            # a boundary: not handled here
    from test_label import remeshed
    from knitfab.label import label
    assert crossings(label(remeshed("sphere")).mesh)[0] == []


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_handle_walk_is_a_valid_colouring_on_remeshed_tori(seed):
    from test_label import remeshed
    from knitfab.label import label

    stats = assign_directions(label(remeshed("torus", seed), direction_repair=False).mesh).stats["solver"]
    if stats["cuts"]:
        assert stats["handle_walk"] is not None
        assert stats["handle_walk"] >= stats["objective"]
        if stats["status"] == "optimal":
            assert stats["bound"] == stats["objective"]


@pytest.mark.parametrize("seed", [5, 9, 11])
def test_handle_fix_finds_the_shortest_walk_over_all_starts(seed):
    """The handle walk is the shortest closed walk of the wanted class through any of its starts: each
    start's search is cut at the best walk so far, which must not lose a shorter one further on (with
    these seeds the first start's walk is longer than the shortest)."""
    from scipy.sparse.csgraph import dijkstra

    from knitfab.orient import HOMOLOGY_MISMATCH_STEP, _handle_cover, _handle_fix

    rng = np.random.default_rng(seed)
    n = 7                                   # a 7 x 7 grid of course edges on a torus
    vid = np.arange(n * n).reshape(n, n)
    eu = np.r_[vid.ravel(), vid.ravel()]
    ev = np.r_[np.roll(vid, -1, axis=1).ravel(), np.roll(vid, -1, axis=0).ravel()]
    z = (rng.random(len(eu)) < 0.3).astype(np.int64)
    ep = rng.integers(0, 2, len(eu))
    # the generators: a cut across the edges leaving column 0 rightwards, one across those leaving row 0
    crossed = [np.arange(0, n * n, n), n * n + np.arange(n)]
    fixed = _handle_fix(z, ep, eu, ev, crossed, n * n)
    want = [int(np.sum(ep[c] ^ z[c])) % 2 for c in crossed]
    assert any(want) and fixed is not None
    # every generator's condition holds after the walk
    assert all(int(np.sum(ep[c] ^ fixed[c])) % 2 == 0 for c in crossed)
    # and the walk costs what the shortest over all starts costs (the oracle: every start searched in full)
    graph, copies, cls, _, starts = _handle_cover(z, ep, eu, ev, crossed, n * n)
    assert cls == want[0] | want[1] << 1
    shortest = min(dijkstra(graph, indices=s * copies)[s * copies + cls] for s in starts.tolist())
    walked = fixed ^ z
    assert np.isclose(np.where(z > 0, HOMOLOGY_MISMATCH_STEP, 1.0)[walked > 0].sum(), shortest)
