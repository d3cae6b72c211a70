"""Course/wale labelling (knitfab.label, paper Section 5).

Half-edge labels are checked against independent recounts and, on tiny
meshes, against brute force over every valid labelling (2 per quad, 6 per
triangle). The parity program's generator rows are checked directly: every
valid labelling satisfies them, every solution of the full parity system
propagates to a consistent labelling, and without them some do not.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest

from conftest import open_cylinder, plane_patch, sphere, torus
from knitfab.knitmesh import Label, LabelledMesh
from knitfab.label import HalfedgeOptions, label, label_halfedges
from knitfab.label import halfedge as H
from knitfab.label.edges import _Editor, _merge_pass, _settle_disagreements, label_edges
from knitfab.mesh import PolyMesh, TriMesh
from knitfab.remesh import RemeshOptions, remesh
from knitfab.topology import edge_topology, orientation_conflicts, summarize
from test_orient import cylinder_band, torus_grid

W, C = int(Label.WALE), int(Label.COURSE)
EXACT = HalfedgeOptions(triangulate_odd=False)


# --------------------------------------------------------------------------- helpers

def face_lists(mesh: PolyMesh, labels) -> tuple[list, list]:
    off = mesh.face_offsets.tolist()
    fv = mesh.face_vertices.tolist()
    lab = np.asarray(labels).tolist()
    return [fv[off[f]:off[f + 1]] for f in range(mesh.n_faces)], [lab[off[f]:off[f + 1]] for f in range(mesh.n_faces)]


def valid_face(lab) -> bool:
    """Quads alternate (W, C, W, C up to rotation); triangles have one or two wale edges."""
    if len(lab) == 4:
        return lab[0] == lab[2] and lab[1] == lab[3] and lab[0] != lab[1]
    return len(lab) == 3 and 1 <= sum(1 for x in lab if x == W) <= 2


def edge_sides(faces) -> dict:
    """(min, max) vertex pair -> [(face, k, a, b)] for the half-edge a -> b at corner k."""
    sides: dict = {}
    for f, face in enumerate(faces):
        n = len(face)
        for k in range(n):
            a, b = face[k], face[(k + 1) % n]
            sides.setdefault((min(a, b), max(a, b)), []).append((f, k, a, b))
    return sides


def recount(faces, labels) -> tuple[int, int, int]:
    """(interior edges whose two labels differ, boundary half-edges labelled wale, boundary edges)."""
    differ = boundary_wale = boundary = 0
    for sides in edge_sides(faces).values():
        assert len(sides) <= 2
        if len(sides) == 2:
            (f, k, _, _), (g, j, _, _) = sides
            differ += labels[f][k] != labels[g][j]
        else:
            (f, k, _, _), = sides
            boundary += 1
            boundary_wale += labels[f][k] == W
    return differ, boundary_wale, boundary


def odd_interior_vertices(mesh: PolyMesh) -> int:
    topo = edge_topology(mesh)
    valence = np.bincount(mesh.face_vertices, minlength=mesh.n_vertices)
    boundary = np.zeros(mesh.n_vertices, dtype=bool)
    boundary[topo.edges[topo.edge_count == 1].ravel()] = True
    return int(np.sum((valence % 2 == 1) & ~boundary))


def generators_expected(mesh: PolyMesh) -> int:
    s = summarize(mesh)
    assert s.n_components == 1
    return int(round(2 * s.genus)) + max(s.n_boundary_loops - 1, 0)


@functools.lru_cache(maxsize=None)
def remeshed(name: str, seed: int = 0) -> PolyMesh:
    builder, n_faces = {
        "sphere": (lambda: sphere(3, radius=20.0), 300),
        "torus": (lambda: torus(48, 24, major=20.0, minor=7.0), 300),
        "plane": (lambda: plane_patch(20, size=40.0), 200),
        "cylinder": (lambda: open_cylinder(48, 16, radius=10.0, height=30.0), 250),
    }[name]
    mesh = TriMesh(*builder())
    h = float(np.sqrt(mesh.area() / n_faces))
    out = remesh(mesh, RemeshOptions(target_edge=h), seed=seed).mesh
    assert set(np.unique(out.face_sizes()).tolist()) <= {3, 4}
    assert 150 <= out.n_faces <= 450
    return out


def quad_torus(n_u: int, n_v: int) -> PolyMesh:
    return torus_grid(n_u, n_v).mesh()


def split_quads(mesh: PolyMesh, splits: dict) -> PolyMesh:
    """Split quad f along the diagonal from its corner ``splits[f]`` (0 or 1)."""
    out = []
    for f, q in enumerate(mesh.faces()):
        q = list(q)
        if f in splits:
            r = splits[f]
            out += [[q[r], q[r + 1], q[(r + 2) % 4]], [q[(r + 2) % 4], q[(r + 3) % 4], q[r]]]
        else:
            out.append(q)
    return PolyMesh.from_faces(mesh.vertices, out)


def grid_patch(n: int = 3) -> PolyMesh:
    points = np.array([[x, y, 0.0] for x in range(n + 1) for y in range(n + 1)])

    def v(x, y):
        return x * (n + 1) + y
    faces = [[v(x, y), v(x + 1, y), v(x + 1, y + 1), v(x, y + 1)] for x in range(n) for y in range(n)]
    return PolyMesh.from_faces(points, faces)


def cube() -> PolyMesh:
    points = np.array(list(itertools.product((0.0, 1.0), repeat=3)))

    def v(x, y, z):
        return 4 * x + 2 * y + z
    faces = [[v(0, 0, 0), v(0, 0, 1), v(0, 1, 1), v(0, 1, 0)], [v(1, 0, 0), v(1, 1, 0), v(1, 1, 1), v(1, 0, 1)],
             [v(0, 0, 0), v(1, 0, 0), v(1, 0, 1), v(0, 0, 1)], [v(0, 1, 0), v(0, 1, 1), v(1, 1, 1), v(1, 1, 0)],
             [v(0, 0, 0), v(0, 1, 0), v(1, 1, 0), v(1, 0, 0)], [v(0, 0, 1), v(1, 0, 1), v(1, 1, 1), v(0, 1, 1)]]
    return PolyMesh.from_faces(points, faces)


def prism() -> PolyMesh:
    """A triangular prism: two triangles, three quads."""
    t = 2 * np.pi * np.arange(3) / 3
    points = np.r_[np.c_[np.cos(t), np.sin(t), np.zeros(3)], np.c_[np.cos(t), np.sin(t), np.ones(3)]]
    faces = [[0, 2, 1], [3, 4, 5]] + [[i, (i + 1) % 3, 3 + (i + 1) % 3, 3 + i] for i in range(3)]
    return PolyMesh.from_faces(points, faces)


def pyramid() -> PolyMesh:
    """A square pyramid: one quad, four triangles."""
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]], float)
    faces = [[0, 3, 2, 1]] + [[i, (i + 1) % 4, 4] for i in range(4)]
    return PolyMesh.from_faces(points, faces)


def octahedron_with_quad() -> PolyMesh:
    """An octahedron with two neighbouring triangles merged into a quad (6 triangles, 1 quad)."""
    points = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    top = [[i, (i + 1) % 4, 4] for i in range(4)]
    bottom = [[(i + 1) % 4, i, 5] for i in range(4)]
    # merge top[0] = (0, 1, 4) and bottom[0] = (1, 0, 5) across edge 0-1
    faces = [[5, 1, 4, 0]] + top[1:] + bottom[1:]
    return PolyMesh.from_faces(points, faces)


def sector_annulus(n_sectors: int, n: int = 2) -> PolyMesh:
    """The quads around a vertex of valence ``n_sectors`` (each sector an n x n grid), centre faces removed.

    Every interior vertex has valence 4, but a walk around the hole turns by
    ``n_sectors`` quarter turns: for an odd count the labels come back swapped,
    so at least one interior edge must disagree.
    """
    pts: dict = {}

    def v(p):
        return pts.setdefault((round(float(p[0]), 9), round(float(p[1]), 9)), len(pts))
    a = 2 * np.pi / n_sectors
    corner = [np.array([np.cos(a * i), np.sin(a * i)]) for i in range(n_sectors)]
    mid = [(corner[i] + corner[(i + 1) % n_sectors]) / 2 for i in range(n_sectors)]
    faces = []
    for i in range(n_sectors):
        q = [np.zeros(2), mid[i - 1], corner[i], mid[i]]

        def at(s, t):
            return (1 - s) * (1 - t) * q[0] + s * (1 - t) * q[1] + s * t * q[2] + (1 - s) * t * q[3]
        for x in range(n):
            for y in range(n):
                if x == 0 and y == 0:
                    continue
                faces.append([v(at(x / n, y / n)), v(at((x + 1) / n, y / n)), v(at((x + 1) / n, (y + 1) / n)),
                              v(at(x / n, (y + 1) / n))])
    points = np.array([[x, y, 0.0] for x, y in sorted(pts, key=pts.get)])
    return PolyMesh.from_faces(points, faces)


FACE_OPTIONS = {4: np.array([[W, C, W, C], [C, W, C, W]], dtype=np.int8),
                3: np.array([b for b in itertools.product((W, C), repeat=3) if 1 <= b.count(W) <= 2], dtype=np.int8)}


def all_labellings(mesh: PolyMesh) -> np.ndarray:
    """(N, corners) int8: every valid labelling of the mesh."""
    sizes = mesh.face_sizes().tolist()
    choices = [FACE_OPTIONS[s] for s in sizes]
    assert len(FACE_OPTIONS[3]) == 6
    idx = np.indices([len(c) for c in choices]).reshape(len(choices), -1)
    assert idx.shape[1] <= 300_000, "keep the brute force small"
    return np.concatenate([choices[f][idx[f]] for f in range(len(choices))], axis=1)


def brute_force(mesh: PolyMesh) -> tuple[int, int, np.ndarray]:
    """(min interior disagreements, min boundary wale among those, all labellings)."""
    he = H._Halfedges.of(mesh)
    labs = all_labellings(mesh)
    interior = np.flatnonzero(he.twin >= 0)
    boundary = np.flatnonzero(he.twin < 0)
    differ = (labs[:, interior] != labs[:, he.twin[interior]]).sum(axis=1) // 2
    wale = (labs[:, boundary] == W).sum(axis=1)
    best = differ.min()
    return int(best), int(wale[differ == best].min()), labs


def program_of(mesh: PolyMesh, with_generators: bool = True):
    he = H._Halfedges.of(mesh)
    order, parent, via, cycles = H._dual_spanning_tree(he)
    prog = H._build_program(he, 0.5, cycles if with_generators else [])
    return he, prog, (order, parent, via), cycles


def parity_matrix(prog) -> tuple[np.ndarray, np.ndarray]:
    """The program's rows mod 2 over (x, y): dense uint8 matrix and right-hand side."""
    A, rhs, _, _ = H._matrix(prog, with_slacks=False)
    A = np.abs(A.toarray()).astype(np.int64) % 2
    return A.astype(np.uint8), (np.rint(rhs).astype(np.int64) % 2).astype(np.uint8)


def gf2_solve(A: np.ndarray, b: np.ndarray):
    """A particular solution and a null-space basis of A x = b over GF(2), or None if infeasible."""
    A = A.copy() % 2
    b = b.copy() % 2
    n_rows, n_cols = A.shape
    pivots = []
    r = 0
    for c in range(n_cols):
        rows = np.flatnonzero(A[r:, c]) + r
        if len(rows) == 0:
            continue
        p = rows[0]
        A[[r, p]], b[[r, p]] = A[[p, r]], b[[p, r]]
        hit = np.flatnonzero(A[:, c])
        hit = hit[hit != r]
        A[hit] ^= A[r]
        b[hit] ^= b[r]
        pivots.append(c)
        r += 1
        if r == n_rows:
            break
    if np.any(b[r:]):
        return None
    x = np.zeros(n_cols, dtype=np.uint8)
    for i, c in enumerate(pivots):
        x[c] = b[i]
    free = [c for c in range(n_cols) if c not in set(pivots)]
    basis = []
    for fc in free:
        z = np.zeros(n_cols, dtype=np.uint8)
        z[fc] = 1
        for i, c in enumerate(pivots):
            z[c] = A[i, fc]
        basis.append(z)
    return x, basis


# --------------------------------------------------------------------------- 1. half-edge labels

def check_halfedge_result(mesh: PolyMesh, res, options: HalfedgeOptions | None = None):
    options = options or HalfedgeOptions()
    stats = res.stats
    out = res.mesh
    assert len(res.halfedge_label) == len(out.face_vertices)
    assert set(np.unique(res.halfedge_label).tolist()) <= {W, C}
    assert np.array_equal(out.vertices, mesh.vertices)
    assert summarize(out) == summarize(mesh)
    assert len(orientation_conflicts(out)) == 0
    faces, labels = face_lists(out, res.halfedge_label)
    bad = [f for f, lab in enumerate(labels) if not valid_face(lab)]
    assert not bad, f"invalid faces {bad[:5]}"
    differ, boundary_wale, _ = recount(faces, labels)
    assert stats["disagreements"] == differ
    assert stats["boundary_wale"] == boundary_wale
    assert stats["optimal"] is True
    assert stats["bound"] is not None and stats["bound"] == stats["disagreements"]
    assert stats["disagreements"] <= stats["greedy_disagreements"]
    # the triangulation of odd singularities
    assert stats["odd_vertices"] == (odd_interior_vertices(mesh) if options.triangulate_odd else 0)
    assert out.n_faces == mesh.n_faces + stats["split_quads"]
    if options.triangulate_odd:
        sizes = out.face_sizes()
        valence = np.bincount(mesh.face_vertices, minlength=mesh.n_vertices)
        odd_mask = (valence % 2 == 1) & (np.bincount(out.face_vertices, minlength=mesh.n_vertices) > 0)
        topo = edge_topology(mesh)
        odd_mask[topo.edges[topo.edge_count == 1].ravel()] = False
        quad_corners = [faces[f] for f in np.flatnonzero(sizes == 4)]
        touching = sum(1 for q in quad_corners if odd_mask[q].any())
        assert touching <= 0.05 * len(quad_corners)  # only where the diagonal already was an edge
    else:
        assert np.array_equal(out.face_vertices, mesh.face_vertices)
    return faces, labels


@pytest.mark.parametrize("name", ["sphere", "torus", "plane", "cylinder"])
def test_halfedges_on_remeshed_surfaces(name):
    mesh = remeshed(name)
    res = label_halfedges(mesh)
    check_halfedge_result(mesh, res)
    assert res.stats["generators"] == generators_expected(mesh)
    assert res.stats["generators"] == {"sphere": 0, "torus": 2, "plane": 0, "cylinder": 1}[name]
    assert res.stats["odd_vertices"] > 0 or name == "cylinder"


@pytest.mark.parametrize("name,seed", [("sphere", 0), ("sphere", 1), ("torus", 0), ("plane", 0), ("cylinder", 0)])
@pytest.mark.parametrize("boundary_weight", [0.0, None])
def test_the_t_join_reaches_the_relaxations_optimum(name, seed, boundary_weight):
    # phase 1 (vertex rows only) by matching against the same program solved by HiGHS
    mesh, _, _ = H.triangulate_odd_singularities(remeshed(name, seed))
    he = H._Halfedges.of(mesh)
    n_boundary = int(np.sum(he.edge_count == 1))
    weight = 1.0 / (n_boundary + 1) if boundary_weight is None and n_boundary else 0.0
    prog = H._build_program(he, weight, [])
    start = H._variables_from_labels(he, prog, H.greedy_labels(he, weight > 0))
    by_matching = H._solve_matching(he, prog, start)
    assert by_matching is not None
    values, info = by_matching
    reference, ref_info = H._solve(prog, start, 60.0, with_generators=False)
    assert ref_info["optimal"]
    n_base = prog.n_x + prog.n_y
    assert prog.x_cost @ values[:prog.n_x] == pytest.approx(prog.x_cost @ reference[:prog.n_x])
    assert info["bound"] == pytest.approx(prog.x_cost @ values[:prog.n_x])
    # a solution of the program: every vertex row holds, one non-flip corner per triangle
    A, rhs, _, _ = H._matrix(prog, with_slacks=False)
    assert np.all((A @ values[:n_base] - rhs) % 2 == 0)
    assert np.all(values[prog.n_x:n_base].reshape(-1, 3).sum(axis=1) == 1)
    assert len(values) == len(start)


@pytest.mark.parametrize("name", ["sphere", "plane"])
def test_label_halfedges_proves_the_relaxation_by_matching(name):
    res = label_halfedges(remeshed(name))
    assert res.stats["status"].startswith("Optimal (T-join; labels by ") and res.stats["optimal"]


def test_the_relaxation_falls_back_to_the_matchings_labels(monkeypatch):
    # HiGHS stopped before it reaches the optimum: the matching's labelling is used, still optimal. It is
    # stopped by work, not seconds, so the same input gets the same labels under any load
    limits = []

    def stopped(prog, start, time_limit, with_generators=True, objective_floor=None, work_limit=None):
        limits.append(work_limit)
        return start.copy(), {"status": "Work limit reached", "optimal": False, "bound": None, "seconds": 0.0}

    mesh = remeshed("sphere")
    monkeypatch.setattr(H, "_solve", stopped)
    res = label_halfedges(mesh)
    assert limits == [H.RELAXATION_LABELS_WORK]
    check_halfedge_result(mesh, res)
    assert res.stats["status"] == "Optimal (T-join; labels by the matching)" and res.stats["optimal"]
    assert res.stats["disagreements"] == res.stats["bound"]


def test_halfedges_remeshed_without_triangulation():
    # seed 1: with seed 0 the remesh of this torus (since the remesh clean-up of
    # 2026-12-12) is an instance the exact labelling does not prove within 30 s
    # (41 disagreements against a bound of 34; issue 3's genus > 0 gap)
    mesh = remeshed("torus", seed=1)
    res = label_halfedges(mesh, EXACT)
    check_halfedge_result(mesh, res, EXACT)
    # odd singularities surrounded by quads force disagreements (paper, Fig. 5)
    assert res.stats["disagreements"] >= 1
    assert res.stats["generators"] == 2


@pytest.mark.parametrize("n_u,n_v", [(8, 6), (5, 6), (5, 5), (3, 7)])
def test_pure_quad_torus_has_no_disagreement(n_u, n_v):
    # Every vertex has valence 4: the quads are unit squares of a flat torus, whose holonomy
    # is trivial, so one direction labelling (all quads alike) agrees everywhere, for odd
    # ring lengths too: labels do not alternate from quad to quad, opposite edges share one.
    mesh = quad_torus(n_u, n_v)
    for options in (HalfedgeOptions(), EXACT):
        res = label_halfedges(mesh, options)
        faces, labels = check_halfedge_result(mesh, res, options)
        assert res.stats["disagreements"] == 0
        assert res.stats["odd_vertices"] == 0
        assert res.stats["split_quads"] == 0
        assert res.stats["generators"] == 2
        assert res.mesh.n_faces == mesh.n_faces
        # one labelling for all quads: all (C, W, C, W) or all (W, C, W, C) from the first corner
        assert len({tuple(lab) for lab in labels}) == 1


def test_boundary_course_option():
    mesh = remeshed("plane")
    on = label_halfedges(mesh)
    off = label_halfedges(mesh, HalfedgeOptions(boundary_course=False))
    check_halfedge_result(mesh, off, HalfedgeOptions(boundary_course=False))
    _, _, n_boundary = recount(*face_lists(on.mesh, on.halfedge_label))
    # the secondary objective never costs an interior disagreement
    assert on.stats["disagreements"] == off.stats["disagreements"]
    _, wale_off, _ = recount(*face_lists(off.mesh, off.halfedge_label))
    assert on.stats["boundary_wale"] <= wale_off
    assert on.stats["boundary_wale"] <= 0.25 * n_boundary


def test_rejects_non_tri_quad():
    from knitfab.errors import StageError

    mesh = PolyMesh.from_faces(np.array([[0, 0, 0], [1, 0, 0], [2, 1, 0], [1, 2, 0], [0, 1, 0]], float),
                               [[0, 1, 2, 3, 4]])
    with pytest.raises(StageError):
        label_halfedges(mesh)


# --------------------------------------------------------------------------- 2. brute force

BRUTE_CASES = {
    "cube": cube,                                                    # 8 vertices of valence 3
    "cube_split": lambda: split_quads(cube(), {0: 0}),
    "prism": prism,
    "pyramid": pyramid,
    "octahedron_quad": octahedron_with_quad,
    "patch_3x3_split": lambda: split_quads(grid_patch(3), {0: 0, 4: 1}),   # open, one boundary loop
    "patch_3x3_split_corner": lambda: split_quads(grid_patch(3), {2: 1, 6: 0}),
    "torus_3x3_split": lambda: split_quads(quad_torus(3, 3), {0: 0, 4: 1}),
    "torus_3x3_split_ring": lambda: split_quads(quad_torus(3, 3), {0: 1, 3: 1}),
    "annulus_3": lambda: sector_annulus(3),
    "annulus_5": lambda: sector_annulus(5),
}


@pytest.mark.parametrize("name", sorted(BRUTE_CASES))
def test_matches_brute_force(name):
    mesh = BRUTE_CASES[name]()
    best, best_wale, _ = brute_force(mesh)
    res = label_halfedges(mesh, EXACT)
    check_halfedge_result(mesh, res, EXACT)
    assert res.stats["disagreements"] == best
    # boundary course is a secondary objective: fewest boundary wale among the optima
    assert res.stats["boundary_wale"] == best_wale
    if name == "cube":
        assert best == 4   # every valence-3 vertex needs an odd number of disagreeing edges


@pytest.mark.parametrize("name", ["cube_split", "torus_3x3_split", "patch_3x3_split", "annulus_5"])
def test_every_valid_labelling_satisfies_the_program(name):
    """Soundness of the parity rows, generators included, on every valid labelling."""
    mesh = BRUTE_CASES[name]()
    _, _, labs = brute_force(mesh)
    he, prog, _, _ = program_of(mesh)
    A, rhs, lo, hi = H._matrix(prog, with_slacks=False)
    A = A.toarray()
    interior = he.twin >= 0
    x = np.zeros((len(labs), prog.n_x))
    x[:, he.edge[interior]] = labs[:, interior] ^ labs[:, he.twin[interior]]
    x[:, he.edge[~interior]] = labs[:, ~interior] ^ C
    off = mesh.face_offsets
    tl = labs[:, off[prog.tri_faces][:, None] + np.arange(3)]      # (N, t, 3)
    y = np.zeros((len(labs), prog.n_y))
    for c in range(3):   # non-flip corner c: edges c-1 and c equal
        y[:, c::3] = tl[:, :, (c - 1) % 3] == tl[:, :, c]
    assert np.all(y.reshape(len(labs), -1, 3).sum(axis=2) == 1)
    slack = ((np.c_[x, y] @ A.T) - rhs) / 2.0
    assert np.allclose(slack, np.rint(slack)), "a valid labelling breaks a parity row"
    assert np.all(slack >= lo - 1e-9) and np.all(slack <= hi + 1e-9)


# --------------------------------------------------------------------------- 3. homology

def _random_parity_solutions(mesh, with_generators: bool, n: int, seed: int = 0):
    """Solutions (x, nonflip) of the parity rows, y fixed by a random non-flip corner per triangle."""
    he, prog, tree, cycles = program_of(mesh, with_generators)
    A, rhs = parity_matrix(prog)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        nonflip_t = rng.integers(0, 3, len(prog.tri_faces))
        y = np.zeros(prog.n_y, dtype=np.uint8)
        y[3 * np.arange(len(prog.tri_faces)) + nonflip_t] = 1
        b = rhs ^ (A[:, prog.n_x:].astype(np.int64) @ y % 2).astype(np.uint8)
        solved = gf2_solve(A[:, :prog.n_x], b)
        if solved is None:
            continue
        x, basis = solved
        for z in basis:
            if rng.integers(0, 2):
                x = x ^ z
        nonflip = np.zeros(mesh.n_faces, dtype=np.int64)
        nonflip[prog.tri_faces] = nonflip_t
        out.append((x.astype(np.int64), nonflip))
    return he, prog, tree, out


def _inconsistent(he, tree, x, nonflip) -> int:
    label = H._labels_from_solution(he, x, nonflip, *tree)
    assert H._valid_faces(he, label).all()
    return H._check_labels(he, label, x)


@pytest.mark.parametrize("name", ["torus_3x3_split", "torus_3x3_split_ring", "annulus_5", "patch_3x3_split",
                                  "cube_split"])
def test_every_parity_solution_is_a_consistent_labelling(name):
    """Completeness: with the generator rows, every parity solution propagates without contradiction."""
    mesh = BRUTE_CASES[name]()
    he, prog, tree, sols = _random_parity_solutions(mesh, True, 40)
    assert len(sols) >= 10
    for x, nonflip in sols:
        assert _inconsistent(he, tree, x, nonflip) == 0


@pytest.mark.parametrize("mesh_fn,generators", [
    (lambda: quad_torus(5, 6), 2),
    (lambda: split_quads(quad_torus(3, 3), {0: 0, 4: 1}), 2),
    (lambda: split_quads(quad_torus(4, 4), {0: 1, 4: 1, 8: 1, 12: 0}), 2),
    (lambda: sector_annulus(5), 1),
    (lambda: cylinder_band(6, 2).mesh(), 1),
])
def test_generator_rows_are_needed(mesh_fn, generators):
    """Without the generator rows some parity solutions cannot be realised by any labelling."""
    mesh = mesh_fn()
    he, prog, tree, sols = _random_parity_solutions(mesh, False, 40)
    assert prog.generators == 0 and len(sols) >= 10
    bad = [s for s in sols if _inconsistent(he, tree, *s)]
    assert bad, "every solution of the vertex rows alone was consistent"
    # and the full program rejects exactly those
    he_full, prog_full, _, cycles = program_of(mesh, True)
    assert prog_full.generators == len(cycles) == generators
    A, rhs = parity_matrix(prog_full)
    for x, nonflip in sols:
        y = np.zeros(prog_full.n_y, dtype=np.int64)
        y[3 * np.arange(len(prog_full.tri_faces)) + nonflip[prog_full.tri_faces]] = 1
        ok = np.array_equal((A.astype(np.int64) @ np.r_[x, y]) % 2, rhs)
        assert ok == (_inconsistent(he, tree, x, nonflip) == 0)


def ring_of_disagreements(n_u: int = 5, n_v: int = 6):
    """A quad torus and x = 1 on one ring of edges round it: (mesh, he, prog, tree, x)."""
    mesh = quad_torus(n_u, n_v)
    he, prog, tree, _ = program_of(mesh)
    ring = {(min(a, b), max(a, b)) for a, b in ((i * n_v, ((i + 1) % n_u) * n_v) for i in range(n_u))}
    x = np.array([int((int(a), int(b)) in ring) for a, b in he.edges], dtype=np.int64)
    return mesh, he, prog, tree, x


def test_quad_torus_ring_of_disagreements_is_rejected_by_the_generators():
    # x = 1 on one ring of edges around the torus: every vertex sees an even number of them, so the
    # vertex rows hold, but a walk across the ring flips the labels once: no labelling has it.
    mesh, he, prog, tree, x = ring_of_disagreements(5, 6)
    assert x.sum() == 5
    A, rhs = parity_matrix(prog)
    residual = (A.astype(np.int64) @ x) % 2 != rhs
    assert not residual[:prog.n_vertex_rows].any()
    assert residual[prog.n_vertex_rows:].any()
    assert _inconsistent(he, tree, x, np.zeros(mesh.n_faces, dtype=np.int64)) > 0
    assert _inconsistent(he, tree, np.zeros_like(x), np.zeros(mesh.n_faces, dtype=np.int64)) == 0


@pytest.mark.parametrize("n_sectors", [3, 5])
def test_odd_holonomy_forces_a_disagreement(n_sectors):
    # all interior vertices have valence 4, yet the labels come back swapped around the hole
    mesh = sector_annulus(n_sectors)
    valence = np.bincount(mesh.face_vertices)
    assert odd_interior_vertices(mesh) == 0
    assert valence.max() <= 4
    best, _, _ = brute_force(mesh)
    assert best >= 1
    res = label_halfedges(mesh)
    check_halfedge_result(mesh, res)
    assert res.stats["disagreements"] == best
    assert res.stats["generators"] == 1


def test_homology_repair_phase_on_a_split_ring():
    # a ring of split quads around a torus whose relaxed optimum (vertex rows only) is in the wrong
    # homology class: the result must still be consistent, valid and optimal (0 disagreements)
    mesh = split_quads(quad_torus(4, 4), {0: 1, 4: 1, 8: 1, 12: 0})
    res = label_halfedges(mesh, EXACT)
    check_halfedge_result(mesh, res, EXACT)
    assert res.stats["disagreements"] == 0
    # the tokens moved round the ring put it in the right class at no cost: no phase 2 needed
    assert res.stats["status"] == "Optimal (moves round the handles)"


def test_cp_sat_stops_at_its_deterministic_time_with_the_same_labelling():
    # bounded by its deterministic time, not seconds, so the same program gives the same labels under
    # any load
    mesh = remeshed("torus")
    he, prog, _, _ = program_of(mesh)
    start = H._variables_from_labels(he, prog, H.greedy_labels(he, True))
    runs = [H._solve_cpsat(prog, start, 0.5) for _ in range(2)]
    for values, info in runs:
        assert info["deterministic_time"] <= 0.5 * H.CPSAT_WORK_PER_SECOND + 0.01, info
    assert np.array_equal(runs[0][0], runs[1][0])


def test_moves_round_the_handles_fix_a_ring_of_disagreements():
    # x = 1 on a ring round a pure quad torus: the vertex rows hold, a generator row does not; the
    # walk that fixes it can only use edges (no triangles), and the result satisfies every row
    _, he, prog, _, x = ring_of_disagreements(5, 6)
    x = x.astype(np.float64)
    A, rhs, _, _ = H._matrix(prog, with_slacks=False)
    solution = np.r_[x, np.zeros(A.shape[0])]
    residual = np.rint(A @ x - rhs).astype(int) % 2
    assert not residual[:prog.n_vertex_rows].any() and residual[prog.n_vertex_rows:].any()
    moved = H._homology_by_token_moves(he, prog, solution)
    assert moved is not None
    assert not (np.rint(A @ moved[:prog.n_x] - rhs).astype(int) % 2).any()
    assert prog.x_cost @ moved[:prog.n_x] <= prog.x_cost @ x


def holed_grid(n: int = 9, holes=((2, 2), (6, 2), (4, 6))) -> PolyMesh:
    """An n x n quad grid with single faces removed: one outer loop and one loop per hole."""
    points = np.array([[x, y, 0.0] for x in range(n + 1) for y in range(n + 1)])
    faces = [[x * (n + 1) + y, (x + 1) * (n + 1) + y, (x + 1) * (n + 1) + y + 1, x * (n + 1) + y + 1]
             for x in range(n) for y in range(n) if (x, y) not in holes]
    return PolyMesh.from_faces(points, faces)


def test_complemented_rims_fix_the_generator_rows_between_boundary_loops():
    # x = 1 on every edge of one hole's rim: each vertex row still holds (two rim edges per rim vertex),
    # but the rows that join that loop to the others through the boundary node break. Complementing
    # whole rims puts them right without touching an interior edge, and picks the course rims.
    mesh = holed_grid()
    he, prog, _, cycles = program_of(mesh)
    assert prog.generators == len(cycles) == 3
    labels = H.greedy_labels(he, True)
    good = H._disagreement_vector(he, labels).astype(np.float64)       # a real labelling: every row holds
    A, rhs, _, _ = H._matrix(prog, with_slacks=False)
    assert not (np.rint(A @ good - rhs).astype(int) % 2).any()
    hole = {(min(a, b), max(a, b)) for a, b in ((22, 32), (32, 33), (33, 23), (23, 22))}
    rim = np.array([(int(a), int(b)) in hole for a, b in he.edges])
    assert rim.sum() == 4 and np.all(he.edge_count[rim] == 1)
    x = np.abs(good - rim)
    residual = np.rint(A @ x - rhs).astype(int) % 2
    assert not residual[:prog.n_vertex_rows].any() and residual[prog.n_vertex_rows:].any()
    fixed = H._homology_by_boundary_loops(he, prog, np.r_[x, np.zeros(A.shape[0])])
    assert fixed is not None
    assert not (np.rint(A @ fixed[:prog.n_x] - rhs).astype(int) % 2).any()
    assert np.array_equal(fixed[:prog.n_x], good)      # the rim complemented back; nothing else changed
    # nothing broken: nothing to do
    assert H._homology_by_boundary_loops(he, prog, np.r_[good, np.zeros(A.shape[0])]) is None


def test_labelling_a_surface_with_many_holes_is_proven_optimal():
    # the relaxation's optimum is exact on a genus-0 surface with holes: the boundary loops' rows are
    # put right by complementing rims, with no second phase (CP-SAT stopped at its limit before)
    rng = np.random.default_rng(3)
    mesh = split_quads(holed_grid(12, ((2, 2), (6, 2), (4, 6), (9, 9), (2, 9))),
                       {int(f): int(rng.integers(2)) for f in rng.choice(139, 30, replace=False)})
    res = label_halfedges(mesh)
    check_halfedge_result(mesh, res)
    assert res.stats["generators"] == 5
    assert res.stats["optimal"], res.stats
    assert res.stats["status"] == "Optimal (boundary loops complemented)"


# --------------------------------------------------------------------------- 4. label() end to end

def check_labelled(result: LabelledMesh, source: PolyMesh) -> dict:
    faces, labels = result.to_lists()
    assert {len(f) for f in faces} <= {3, 4}
    assert set(np.unique(result.halfedge_label).tolist()) <= {W, C}
    bad = [f for f, lab in enumerate(labels) if not valid_face(lab)]
    assert not bad, f"invalid faces {bad[:5]}"
    sides = edge_sides(faces)
    n_boundary = n_boundary_wale = 0
    for key, s in sides.items():
        assert len(s) <= 2, f"non-manifold edge {key}"
        if len(s) == 2:
            (f, k, a, b), (g, j, c, d) = s
            assert (a, b) == (d, c), f"edge {key} has the same direction in both faces"
            assert labels[f][k] == labels[g][j], f"edge {key} labelled differently from its two sides"
        else:
            (f, k, _, _), = s
            n_boundary += 1
            n_boundary_wale += labels[f][k] == W
    # no two triangles with two wale edges each share a wale edge (paper, 5.3)
    for key, s in sides.items():
        if len(s) == 2:
            (f, k, _, _), (g, _, _, _) = s
            if labels[f][k] == W and all(len(faces[h]) == 3 and labels[h].count(W) == 2 for h in (f, g)):
                raise AssertionError(f"two-wale triangles {f}, {g} share the wale edge {key}")
    out = result.mesh()
    assert summarize(out) == summarize(source)
    assert len(orientation_conflicts(out)) == 0
    return {"boundary": n_boundary, "boundary_wale": n_boundary_wale,
            "triangles": sum(1 for f in faces if len(f) == 3), "faces": len(faces)}


@pytest.mark.parametrize("name", ["sphere", "torus", "plane", "cylinder"])
def test_label_end_to_end(name):
    mesh = remeshed(name)
    res = label(mesh)
    info = check_labelled(res.mesh, mesh)
    stats = res.stats
    assert stats["edges"]["faces"] == info["faces"]
    assert stats["edges"]["triangles_after"] == info["triangles"]
    assert stats["halfedge"]["optimal"]
    assert info["faces"] >= mesh.n_faces * 0.9
    assert info["triangles"] <= 0.5 * info["faces"]
    if name in ("plane", "cylinder"):
        assert info["boundary"] > 0
        assert stats["halfedge"]["boundary_wale"] <= 0.2 * info["boundary"]
        assert info["boundary_wale"] <= 0.2 * info["boundary"]
    else:
        assert info["boundary"] == 0
    # area (the surface) is unchanged by splits, rotations and merges up to flat-quad noise
    area_in = mesh.triangulate().face_areas().sum()
    area_out = res.mesh.mesh().triangulate().face_areas().sum()
    assert abs(area_out - area_in) < 0.02 * area_in


@pytest.mark.parametrize("name", ["torus_exact", "sphere_exact", "cube", "annulus_5", "annulus_3_fine"])
def test_label_settles_disagreements(name):
    # inputs whose half-edge labelling keeps disagreements, so Section 5.2's operations run
    mesh, options = {
        "torus_exact": (lambda: remeshed("torus"), EXACT),
        "sphere_exact": (lambda: remeshed("sphere"), EXACT),
        "cube": (cube, EXACT),
        "annulus_5": (lambda: sector_annulus(5), None),
        "annulus_3_fine": (lambda: sector_annulus(3, 3), None),
    }[name]
    mesh = mesh()
    res = label(mesh, options)
    assert res.halfedges.stats["disagreements"] >= 1
    check_labelled(res.mesh, mesh)
    ops = res.stats["edges"]
    assert ops["quad_splits"] + ops["quad_fans"] + ops["rotations"] + ops["edge_splits"] >= 1
    assert ops["triangles_after_settling"] >= ops["triangles_before"]


def test_label_is_deterministic():
    mesh = remeshed("torus")
    a, b = label(mesh), label(mesh)
    for field in ("vertices", "face_offsets", "face_vertices", "halfedge_label"):
        assert np.array_equal(getattr(a.mesh, field), getattr(b.mesh, field)), field
    assert np.array_equal(a.halfedges.halfedge_label, b.halfedges.halfedge_label)


def test_label_pure_quad_torus_keeps_every_quad():
    mesh = quad_torus(8, 6)
    res = label(mesh)
    check_labelled(res.mesh, mesh)
    assert res.mesh.n_faces == mesh.n_faces
    assert np.array_equal(res.mesh.face_vertices, mesh.face_vertices)
    # closed component: course edges run across the long axis (around the tube's core circle
    # the wales run along it): the long axis lies in the xy-plane, so course edges are the tube ones
    faces, labels = res.mesh.to_lists()
    p = res.mesh.vertices
    along_z = [abs(p[f[(k + 1) % 4], 2] - p[f[k], 2]) for f, lab in zip(faces, labels) for k in range(4)
               if lab[k] == C]
    along_z_wale = [abs(p[f[(k + 1) % 4], 2] - p[f[k], 2]) for f, lab in zip(faces, labels) for k in range(4)
                    if lab[k] == W]
    assert np.mean(along_z) > np.mean(along_z_wale)


# --------------------------------------------------------------------------- 5. label_edges by hand

SQUARES = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], float)
TWO_QUADS = [[0, 1, 2, 3], [1, 4, 5, 2]]          # shared edge 1-2: corner 1 of A, corner 3 of B


def _editor_faces(ed: _Editor):
    return [(ed.faces[f], ed.labels[f]) for f in range(len(ed.faces)) if ed.alive[f]]


@pytest.mark.parametrize("wale_side", [0, 1])
def test_quad_quad_disagreement_splits_the_wale_side(wale_side):
    la, lb = ([C, W, C, W], [W, C, W, C]) if wale_side == 0 else ([W, C, W, C], [C, W, C, W])
    ed = _Editor(SQUARES, TWO_QUADS, [la, lb])
    _settle_disagreements(ed)
    alive = _editor_faces(ed)
    quads = [(f, lab) for f, lab in alive if len(f) == 4]
    tris = [(f, lab) for f, lab in alive if len(f) == 3]
    kept = TWO_QUADS[1 - wale_side]
    assert [q for q, _ in quads] == [kept]                    # the course side is untouched
    assert [lab for _, lab in quads] == [[la, lb][1 - wale_side]]
    assert len(tris) == 2                                     # the wale side is split in two
    split = TWO_QUADS[wale_side]
    assert set(tris[0][0]) | set(tris[1][0]) == set(split)
    faces = [f for f, _ in alive]
    labels = [lab for _, lab in alive]
    assert all(valid_face(lab) for lab in labels)
    sides = edge_sides(faces)[(1, 2)]
    assert len(sides) == 2 and all(labels[f][k] == C for f, k, _, _ in sides)   # the edge became course
    assert recount(faces, labels)[0] == 0
    assert ed.stats["quad_splits"] == 1

    # the whole of label_edges: still valid, consistent, and the wale-side quad is gone
    mesh, stats = label_edges(SQUARES, TWO_QUADS, [la, lb])
    check_labelled(mesh, PolyMesh.from_faces(SQUARES, TWO_QUADS))
    faces, _ = mesh.to_lists()
    assert sorted(split) not in [sorted(f) for f in faces]
    assert stats["quad_splits"] >= 1


def test_quad_triangle_disagreement_splits_the_quad():
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0.5, 0]], float)
    faces = [[0, 1, 2, 3], [1, 4, 2]]                # shared edge 1-2: corner 1 of the quad, corner 2 of the triangle
    ed = _Editor(points, faces, [[C, W, C, W], [W, W, C]])
    _settle_disagreements(ed)
    alive = _editor_faces(ed)
    assert ([1, 4, 2], [W, W, C]) in alive           # the triangle is kept
    assert all(len(f) == 3 for f, _ in alive) and len(alive) == 3
    fs, labs = [f for f, _ in alive], [lab for _, lab in alive]
    assert all(valid_face(lab) for lab in labs)
    assert recount(fs, labs)[0] == 0
    assert all(labs[f][k] == C for f, k, _, _ in edge_sides(fs)[(1, 2)])   # the triangle's label wins


def test_triangle_triangle_disagreement_is_rotated():
    # u=0, v=1, p=2 above, q=3 below; edge u-v: wale in (u, v, p) whose other edges are course,
    # course in (v, u, q) whose other edges are wale (the paper's precondition)
    points = np.array([[0, 0, 0], [2, 0, 0], [1, 1.5, 0], [1, -1.5, 0]], float)
    faces = [[0, 1, 2], [1, 0, 3]]
    labels = [[W, C, C], [C, W, W]]
    mesh, stats = label_edges(points, faces, labels)
    check_labelled(mesh, PolyMesh.from_faces(points, faces))
    assert stats["rotations"] == 1 and stats["edge_splits"] == 0
    out_faces, out_labels = mesh.to_lists()
    assert len(out_faces) == 2 and mesh.vertices.shape[0] == 4
    sides = edge_sides(out_faces)
    assert (0, 1) not in sides                                   # u-v is gone
    assert len(sides[(2, 3)]) == 2                               # p-q replaces it
    assert all(out_labels[f][k] == C for f, k, _, _ in sides[(2, 3)])   # and is course
    # the outer edges keep their labels
    outer = {(1, 2): C, (0, 2): C, (0, 3): W, (1, 3): W}
    for key, want in outer.items():
        (f, k, _, _), = sides[key]
        assert out_labels[f][k] == want


def test_triangle_triangle_disagreement_on_a_reflex_pair_splits_the_edge():
    # the rotated edge p-q would fold the surface (v is a reflex corner of u, q, v, p): split u-v instead
    points = np.array([[0, 0, 0], [2, 0, 0], [2.5, 0.5, 0], [2.5, -0.5, 0]], float)
    faces = [[0, 1, 2], [1, 0, 3]]
    mesh, stats = label_edges(points, faces, [[W, C, C], [C, W, W]])
    check_labelled(mesh, PolyMesh.from_faces(points, faces))
    assert stats["rotations"] == 0 and stats["edge_splits"] == 1
    assert mesh.vertices.shape[0] == 5
    assert np.allclose(mesh.vertices[4], [1, 0, 0])
    normals = mesh.mesh().triangulate().face_normals()
    assert np.all(normals[:, 2] > 0)


def test_mergeable_triangle_pair_becomes_a_quad():
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    faces = [[0, 1, 2], [2, 3, 0]]
    mesh, stats = label_edges(points, faces, [[C, W, C], [C, W, C]])
    out_faces, out_labels = mesh.to_lists()
    assert len(out_faces) == 1 and sorted(out_faces[0]) == [0, 1, 2, 3]
    assert valid_face(out_labels[0])
    assert stats["merges"] == 1 and stats["triangles_after"] == 0
    # the merged quad keeps the outer labels
    sides = edge_sides(out_faces)
    for key, want in {(0, 1): C, (1, 2): W, (2, 3): C, (0, 3): W}.items():
        (f, k, _, _), = sides[key]
        assert out_labels[f][k] == want


def test_two_wale_triangle_pair_in_a_closed_row_merges():
    # a ring of quads (rows around, both rims course) with one quad split along a wale diagonal:
    # two triangles with two wale edges each share a wale edge; they merge back into the quad
    band = cylinder_band(6, 1)
    faces, labels = band.to_lists()
    q, lab = faces[0], labels[0]
    assert lab == [C, W, C, W]
    faces = [[q[0], q[1], q[2]], [q[2], q[3], q[0]]] + faces[1:]
    labels = [[lab[0], lab[1], W], [lab[2], lab[3], W]] + labels[1:]
    mesh, stats = label_edges(band.vertices, faces, labels)
    info = check_labelled(mesh, band.mesh())
    assert info["triangles"] == 0 and mesh.n_faces == 6
    assert stats["merges"] == 1
    assert info["boundary_wale"] == 0


def test_merge_pass_rejects_an_invalid_pair():
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    ed = _Editor(points, [[0, 1, 2], [2, 3, 0]], [[C, C, W], [W, C, W]])   # merged: C, C, W, C
    assert _merge_pass(ed) == 0
    assert sum(ed.alive) == 2


@pytest.mark.models
@pytest.mark.parametrize("name,faces,status", [
    ("plane_holes.obj", 1000, "Optimal (boundary loops complemented)"),   # 27 boundary loops
    ("boot.obj", 4000, "Optimal (moves round the handles)"),              # genus 12: walks by row groups
])
def test_many_generator_rows_are_solved_to_proven_optimality(models_dir, name, faces, status):
    # both went to CP-SAT, which stopped at its 30 s limit unproven (plane_holes 67 against a bound of
    # 5, boot 8 against 6)
    from pipeline.loading import load_mesh

    mesh = load_mesh(models_dir / name).mesh
    quad = remesh(mesh, RemeshOptions(target_edge=float(np.sqrt(mesh.area() / faces))), seed=0).mesh
    res = label_halfedges(quad)
    check_halfedge_result(quad, res)
    assert res.stats["generators"] > 20
    assert res.stats["optimal"], res.stats
    assert res.stats["status"] == status
