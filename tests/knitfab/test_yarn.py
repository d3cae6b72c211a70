"""Yarn curves (knitfab.yarn): files, curve tools, clearance, and the generator on flat knits."""

import numpy as np
import pytest

from knitfab.errors import InvalidInputError
from knitfab.knitmesh import Role, StitchMesh
from knitfab.yarn import generate_yarns, min_separation, polylines_obj, read_bcc, write_bcc
from knitfab.yarn.check import segment_distances
from knitfab.yarn.curves import arc_lengths, catmull_rom, resample

W, B, T = int(Role.WALE), int(Role.BOTTOM), int(Role.TOP)
#: yarn diameter / stitch width of the default printer profile (2.0 / (4 x 2.4))
D = 2.0 / 9.6


def knit_grid(n_wide: int, n_high: int, *, closed_rows: bool = False, size: float = 1.0) -> StitchMesh:
    """Knit quads in rows along x, wale direction +y; with ``closed_rows`` the rows run around a
    cylinder of circumference n_wide."""
    cols = n_wide if closed_rows else n_wide + 1

    def vid(i, j):
        return j * cols + (i % n_wide if closed_rows else i)
    if closed_rows:
        r = n_wide * size / (2 * np.pi)
        V = np.array([[r * np.cos(2 * np.pi * i / n_wide), r * np.sin(2 * np.pi * i / n_wide), j * size]
                      for j in range(n_high + 1) for i in range(cols)])
    else:
        V = np.array([[i * size, j * size, 0.0] for j in range(n_high + 1) for i in range(cols)])
    faces = []
    for j in range(n_high):
        for i in range(n_wide):
            # counter-clockwise from outside: top-left, bottom-left, bottom-right, top-right
            faces.append([vid(i, j + 1), vid(i, j), vid(i + 1, j), vid(i + 1, j + 1)])
    if closed_rows:  # outside is away from the axis: reverse so the normals point out
        faces = [[f[0], f[3], f[2], f[1]] for f in faces]
        roles = [[T, W, B, W]] * len(faces)
    else:
        roles = [[W, B, W, T]] * len(faces)
    m = len(faces)
    return StitchMesh(V, np.arange(0, 4 * m + 1, 4), np.array(faces).ravel(), np.array(roles).ravel(),
                      np.zeros(m), np.arange(0, m + 1, n_wide), np.arange(m))


def fan(n0: int = 8, rows: int = 4, kind: str = "inc") -> StitchMesh:
    """Flat rows on concentric arcs, one stitch wide per unit; each row has one increase in the middle
    (``kind="inc"``: rows grow outward) or one decrease (``"dec"``: rows shrink outward)."""
    counts = [n0 + j for j in range(rows + 1)] if kind == "inc" else [n0 + rows - j for j in range(rows + 1)]
    theta = 1.0
    V, ids = [], []
    for j in range(rows + 1):
        n = counts[j]
        row = []
        for i in range(n + 1):
            a = theta * i / n - theta / 2
            row.append(len(V))
            V.append([counts[j] / theta * np.sin(a), counts[j] / theta * np.cos(a), 0.0])
        ids.append(row)
    faces, roles, stitch, per_row = [], [], [], []
    for j in range(rows):
        bot, top = ids[j], ids[j + 1]
        m = min(counts[j], counts[j + 1])
        k = max(counts[j], counts[j + 1]) // 2
        for i in range(m):
            if i < k:
                faces.append([top[i], bot[i], bot[i + 1], top[i + 1]]); roles.append([W, B, W, T]); stitch.append(0)
            elif i == k and kind == "inc":
                faces.append([top[i], bot[i], bot[i + 1], top[i + 2], top[i + 1]])
                roles.append([W, B, W, T, T]); stitch.append(1)
            elif i == k:
                faces.append([top[i], bot[i], bot[i + 1], bot[i + 2], top[i + 1]])
                roles.append([W, B, B, W, T]); stitch.append(2)
            elif kind == "inc":
                faces.append([top[i + 1], bot[i], bot[i + 1], top[i + 2]]); roles.append([W, B, W, T]); stitch.append(0)
            else:
                faces.append([top[i], bot[i + 1], bot[i + 2], top[i + 1]]); roles.append([W, B, W, T]); stitch.append(0)
        per_row.append(m)
    off = np.r_[0, np.cumsum([len(f) for f in faces])]
    return StitchMesh(np.array(V), off, np.concatenate(faces), np.concatenate(roles), np.array(stitch),
                      np.r_[0, np.cumsum(per_row)], np.arange(len(faces)))


# ---------------------------------------------------------------- files

def test_bcc_round_trip():
    rng = np.random.default_rng(1)
    curves = [rng.normal(size=(k, 3)) for k in (3, 10, 1)]
    closed = [True, False, False]
    data = write_bcc(curves, closed, text="knitfab test")
    assert data[:3] == b"BCC" and data[3] == 0x44 and data[4:6] == b"C0"
    back, back_closed, text = read_bcc(data)
    assert text == "knitfab test" and back_closed.tolist() == closed
    for a, b in zip(curves, back):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    assert len(data) == 64 + sum(4 + 12 * len(c) for c in curves)


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d[:40], "too short"),
    (lambda d: b"XYZ" + d[3:], "not a BCC"),
    (lambda d: d[:3] + b"\x48" + d[4:], "value size"),
    (lambda d: d[:-4], "ends first"),
    (lambda d: d + b"\0\0", "bytes after"),
])
def test_bcc_bad_files(mutate, match):
    data = write_bcc([np.zeros((4, 3))], [False])
    with pytest.raises(InvalidInputError, match=match):
        read_bcc(mutate(data), source="x.bcc")


def test_polylines_obj_closes_closed_curves():
    text = polylines_obj([np.zeros((3, 3)), np.ones((2, 3))], [True, False], ["hello"])
    lines = text.splitlines()
    assert lines[0] == "# hello"
    assert "l 1 2 3 1" in lines and "l 4 5" in lines


# ---------------------------------------------------------------- curve tools

@pytest.mark.parametrize("closed", [False, True])
@pytest.mark.parametrize("alpha", [0.0, 0.5])
def test_catmull_rom_interpolates_its_points(closed, alpha):
    rng = np.random.default_rng(2)
    p = rng.normal(size=(7, 3))
    c = catmull_rom(p, closed, samples=5, alpha=alpha)
    np.testing.assert_allclose(c[::5][:len(p)], p, atol=1e-12)
    assert len(c) == (7 * 5 if closed else 6 * 5 + 1)


def test_resample_spacing():
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    circle = np.c_[np.cos(t), np.sin(t), np.zeros_like(t)]
    r = resample(circle, True, 0.1)
    gaps = np.linalg.norm(np.diff(np.r_[r, r[:1]], axis=0), axis=1)
    assert abs(len(r) - 2 * np.pi / 0.1) <= 1 and gaps.std() < 1e-3
    line = resample(np.array([[0.0, 0, 0], [1, 0, 0]]), False, 0.3)
    assert line[0].tolist() == [0, 0, 0] and line[-1].tolist() == [1, 0, 0]
    assert arc_lengths(line, False)[-1] == pytest.approx(1.0)


def test_segment_distances_match_sampling():
    rng = np.random.default_rng(3)
    p0, p1, q0, q1 = (rng.normal(size=(200, 3)) for _ in range(4))
    dist, cp, cq = segment_distances(p0, p1, q0, q1)
    s = np.linspace(0, 1, 201)
    for k in range(0, 200, 17):
        a = p0[k] + s[:, None] * (p1[k] - p0[k])
        b = q0[k] + s[:, None] * (q1[k] - q0[k])
        brute = np.min(np.linalg.norm(a[:, None] - b[None], axis=2))
        assert dist[k] <= brute + 1e-12 and dist[k] >= brute - 0.02
        assert np.linalg.norm(cp[k] - cq[k]) == pytest.approx(dist[k])


def test_min_separation_between_curves_and_along_one():
    x = np.linspace(0, 10, 21)
    a = np.c_[x, np.zeros_like(x), np.zeros_like(x)]
    b = a + [0, 0.7, 0]
    sep = min_separation([a, b], [False, False], 1.0)
    assert sep.ratio == pytest.approx(0.7, abs=1e-9) and sep.fraction_below == pytest.approx(1.0)
    # a hairpin: its two arms are 0.5 apart, but far apart along the curve, so they count
    t = np.linspace(0, np.pi, 15)
    hairpin = np.r_[np.c_[x, np.zeros_like(x), 0 * x], np.c_[10 + 0.25 * np.sin(t), 0.25 - 0.25 * np.cos(t), 0 * t],
                    np.c_[x[::-1], np.full_like(x, 0.5), 0 * x]]
    sep = min_separation([hairpin], [False], 1.0)
    assert sep.ratio == pytest.approx(0.5, abs=0.02)
    # a straight yarn alone has no non-neighbouring parts
    assert min_separation([a], [False], 1.0).ratio == np.inf


# ---------------------------------------------------------------- the generator on flat knits

def projected_crossings(p, q):
    """(x, y, z_p - z_q) of the xy crossings of polylines p and q."""
    out = []
    for i in range(len(p) - 1):
        a, b = p[i, :2], p[i + 1, :2]
        c, d = q[:-1, :2], q[1:, :2]
        r, s = b - a, d - c
        den = r[0] * s[:, 1] - r[1] * s[:, 0]
        ok = np.abs(den) > 1e-15
        t = np.where(ok, ((c[:, 0] - a[0]) * s[:, 1] - (c[:, 1] - a[1]) * s[:, 0]) / np.where(ok, den, 1), -1)
        u = np.where(ok, ((c[:, 0] - a[0]) * r[1] - (c[:, 1] - a[1]) * r[0]) / np.where(ok, den, 1), -1)
        for j in np.flatnonzero((t >= 0) & (t < 1) & (u >= 0) & (u < 1)):
            zp = p[i, 2] + t[j] * (p[i + 1, 2] - p[i, 2])
            zq = q[j, 2] + u[j] * (q[j + 1, 2] - q[j, 2])
            out.append((a[0] + t[j] * r[0], a[1] + t[j] * r[1], zp - zq))
    return out


def test_flat_knit_one_open_yarn_per_row_through_shared_crossings():
    sm = knit_grid(5, 4)
    y = generate_yarns(sm, D)
    assert y.n_curves == 4 and not y.closed.any()
    for j, c in enumerate(y.curves):
        # each row starts and ends on the boundary wale edges, low in the row, in front
        assert c[0][0] == pytest.approx(0.0) and c[-1][0] == pytest.approx(5.0)
        assert c[0][1] == pytest.approx(j + 0.098) and c[0][2] > 0
        gaps = np.linalg.norm(np.diff(c, axis=0), axis=1)
        assert np.all(gaps < 0.55 * D) and np.median(gaps) == pytest.approx(0.5 * D, rel=0.05)


def test_flat_knit_rows_interlock():
    """Each loop head is crossed four times by the row above: its lower sides under the row's
    yarn, its upper sides over the legs, so the new loops pass through the old ones."""
    y = generate_yarns(knit_grid(6, 4), D)
    lower, upper = y.curves[1], y.curves[2]
    dense = [catmull_rom(c, False, samples=4) for c in (lower, upper)]
    for i in range(1, 5):  # stitches away from the side edges
        cross = sorted((x, yy, dz) for x, yy, dz in projected_crossings(*dense) if i <= x < i + 1)
        assert len(cross) == 4
        ys = np.array([c[1] for c in cross])
        dz = np.array([c[2] for c in cross])
        low, high = ys < np.median(ys), ys > np.median(ys)
        assert low.sum() == 2 and high.sum() == 2
        # positive dz: the lower row's yarn (the old head) is in front
        assert np.all(dz[low] < -D) and np.all(dz[high] > D)
    # rows two apart never cross
    assert not projected_crossings(catmull_rom(y.curves[0], False, 4), catmull_rom(y.curves[2], False, 4))


def test_flat_knit_clearance_away_from_the_edges():
    sm = knit_grid(8, 8)
    y = generate_yarns(sm, D)
    inner = []
    for c in y.curves[2:6]:
        keep = (c[:, 0] > 2) & (c[:, 0] < 6)
        inner.append(c[keep])
    sep = min_separation(inner, [False] * len(inner), D, reach=2 * D)
    assert sep.ratio > 1.1


def test_knit_cylinder_rows_are_closed_and_clear():
    y = generate_yarns(knit_grid(12, 5, closed_rows=True, size=1.0), D)
    assert y.n_curves == 5 and y.closed.all()
    sep = min_separation(y.curves[1:4], [True] * 3, D, reach=2 * D)
    assert sep.ratio > 1.0


def test_yarns_on_a_remeshed_sphere_follow_the_stitch_mesh():
    from test_label import remeshed

    from knitfab.stitchmesh.stage import stitch_mesh

    sm = stitch_mesh(remeshed("sphere")).stitch_mesh
    edges = sm.mesh().halfedges()
    stitch = float(np.median(np.linalg.norm(sm.vertices[edges[:, 1]] - sm.vertices[edges[:, 0]], axis=1)))
    y = generate_yarns(sm, D * stitch)
    assert y.n_curves == sm.n_yarns and y.closed.all()   # a closed surface: every row closes
    from knitfab.yarn.check import check_topology
    top = check_topology(y)
    assert top.ok, top.summary()
    assert all(np.all(np.isfinite(c)) and len(c) >= 3 for c in y.curves)
    # every curve stays within a stitch of the surface it was built on
    from scipy.spatial import cKDTree
    tree = cKDTree(sm.vertices)
    dist, _ = tree.query(np.concatenate(y.curves))
    assert dist.max() < 1.5 * stitch
    # about half a diameter between control points
    gaps = np.concatenate([np.linalg.norm(np.diff(np.r_[c, c[:1]], axis=0), axis=1) for c in y.curves])
    assert np.median(gaps) == pytest.approx(0.5 * D * stitch, rel=0.1)


def test_topology_check_passes_on_knits_and_fails_without_interlock():
    from dataclasses import replace

    from knitfab.yarn.check import check_topology

    y = generate_yarns(knit_grid(5, 4), D)
    top = check_topology(y)
    # rows 1..3 receive 5 loops each
    assert top.ok and top.loops == 15 and top.caught == 15
    # flatten the depth: nothing passes through anything any more
    flat = replace(y, curves=[np.c_[c[:, :2], np.zeros(len(c))] for c in y.curves])
    bad = check_topology(flat)
    assert not bad.ok and bad.caught == 0 and "not caught" in bad.summary()



def _one_loop_model(path):
    """A loop (a half circle of radius 1 in the plane z = 0, from (1, 0) over (0, 1) to (-1, 0); its
    disk is closed along y = 0) received by knit 0, whose own yarn is the polyline ``path``: both as
    open curves of evenly spaced points, with their provenance."""
    from knitfab.yarn.generate import Provenance, YarnModel

    def even(points, step=0.02):
        points = np.asarray(points, dtype=float)
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
        t = np.linspace(0.0, s[-1], int(round(s[-1] / step)) + 1)
        return np.stack([np.interp(t, s, points[:, k]) for k in range(3)], axis=1), t[1]

    a = np.linspace(0.0, np.pi, 60)
    rim, rim_step = even(np.c_[np.cos(a), np.sin(a), np.zeros_like(a)])
    own, own_step = even(path)
    prov = Provenance(loops=np.array([[0.0, 0.0, rim_step * (len(rim) - 1), 0.0, 0.0]]),
                      own=np.array([[1.0, 0.0, own_step * (len(own) - 1)]]),
                      spacing=np.array([rim_step, own_step]), stitch=np.array([0], dtype=np.int8))
    return YarnModel([rim, own], np.array([False, False]), D, {}, prov)


def test_topology_check_wants_a_leg_through_the_loop_not_a_dip_into_it():
    from knitfab.yarn.check import check_topology

    # both legs up through the loop's disk and down again: caught, well formed
    both = check_topology(_one_loop_model([(-0.4, 0.4, -1), (-0.4, 0.4, 1), (0.4, 0.4, 1), (0.4, 0.4, -1)]))
    assert both.ok and both.caught == 1 and both.one_leg == []
    # the first leg passes through and the yarn goes on above: caught, by one leg
    one = check_topology(_one_loop_model([(-0.4, 0.4, -1), (-0.4, 0.4, 1), (0.4, 0.4, 1), (2.0, 0.4, 1)]))
    assert one.ok and one.one_leg == [0]
    # the first leg dips into the disk and out on the side it came from, the rest stays below: the yarn
    # pierces the disk twice, but nothing passes through the loop
    dip = check_topology(_one_loop_model([(-0.6, 0.4, -1), (-0.4, 0.4, 0.5), (-0.2, 0.4, -1), (3.0, 0.4, -1)]))
    assert not dip.ok and dip.caught == 0 and dip.not_caught == [0]
    # nowhere near it
    away = check_topology(_one_loop_model([(-0.4, 3, -1), (-0.4, 3, 1), (0.4, 3, 1), (0.4, 3, -1)]))
    assert not away.ok and away.caught == 0

def test_topology_on_fans_with_increases_and_decreases():
    from knitfab.yarn.check import check_topology

    from knitfab.stitchmesh.validate import validate_stitchmesh

    for sm in (fan(kind="inc"), fan(kind="dec")):
        assert validate_stitchmesh(sm).ok
        top = check_topology(generate_yarns(sm, D))
        assert top.ok, top.summary()


# ---------------------------------------------------------------- mesh-based relaxation

def test_relaxation_evens_out_a_jittered_knit_and_stays_on_the_surface():
    from dataclasses import replace

    from knitfab.mesh import TriMesh
    from knitfab.stitchmesh.validate import validate_stitchmesh
    from knitfab.yarn.relax import edge_length_stats, relax_stitch_mesh

    sm = knit_grid(8, 8)
    rng = np.random.default_rng(5)
    jitter = rng.uniform(-0.2, 0.2, size=sm.vertices.shape) * [1, 1, 0]
    inner = (sm.vertices[:, 0] > 0) & (sm.vertices[:, 0] < 8) & (sm.vertices[:, 1] > 0) & (sm.vertices[:, 1] < 8)
    jittered = replace(sm, vertices=sm.vertices + jitter * inner[:, None])
    plane = TriMesh(np.array([[0.0, 0, 0], [8, 0, 0], [8, 8, 0], [0, 8, 0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    relaxed, stats = relax_stitch_mesh(jittered, plane)
    assert stats["after"]["cv"] < 0.6 * stats["before"]["cv"]
    assert np.allclose(relaxed.vertices[:, 2], 0.0)
    assert validate_stitchmesh(relaxed).ok
    assert np.array_equal(relaxed.face_vertices, sm.face_vertices) and np.array_equal(relaxed.yarn_faces, sm.yarn_faces)
    # the rim stays on the rim of the surface it is given (here the stitch mesh itself)
    rim, _ = relax_stitch_mesh(jittered)
    assert sum(edge_length_stats(rim)["histogram"]["counts"]) == edge_length_stats(rim)["edges"]


def test_relaxation_keeps_a_regular_knit():
    from knitfab.yarn.relax import relax_stitch_mesh

    sm = knit_grid(6, 6)
    relaxed, stats = relax_stitch_mesh(sm)
    np.testing.assert_allclose(relaxed.vertices, sm.vertices, atol=1e-9)
    assert stats["after"]["cv"] == pytest.approx(0.0, abs=1e-9) and stats["reverted"] == 0


def test_relaxation_unfolds_a_face_that_faces_against_the_surface():
    # a vertex pulled across its neighbour turns faces over (their normals point down, the plane's up).
    # Shape matching fits each face unfolded; the guard against folding takes back only moves that turn
    # a face against the surface, so these faces may turn back (the guard took back every move that
    # turned a face over, and the fold stayed)
    from dataclasses import replace

    from knitfab.mesh import TriMesh
    from knitfab.yarn.relax import relax_stitch_mesh

    sm = knit_grid(6, 6)
    V = sm.vertices.copy()
    V[3 * 7 + 3] = [5.6, 3.3, 0.0]                   # vertex (3, 3), across (4, 3)
    plane = TriMesh(np.array([[0.0, 0, 0], [6, 0, 0], [6, 6, 0], [0, 6, 0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    folded = replace(sm, vertices=V)
    assert np.sum(folded.mesh().area_vectors(V)[:, 2] <= 0) > 0
    relaxed, stats = relax_stitch_mesh(folded, plane)
    assert stats["folded"]["before"] > 0 and stats["folded"]["after"] == 0
    assert np.all(relaxed.mesh().area_vectors(relaxed.vertices)[:, 2] > 0)


def test_relaxation_puts_the_stitch_mesh_on_the_sheet_that_faces_its_side():
    # the subdivision's midpoints and centres lie off the surface: one that lies inside a plate thinner
    # than a stitch, nearer its far side, has its closest point there, which folds the faces round it.
    # The first projection carries it along its side (the stitch mesh's own normal, +z) onto the top
    from dataclasses import replace

    from knitfab.yarn.relax import RelaxOptions, relax_stitch_mesh

    sm = knit_grid(6, 6)
    V = sm.vertices + [-3.0, -3.0, 0.15]
    v = 3 * 7 + 3
    V[v, 2] = -0.1                                   # 0.05 above the bottom, 0.25 below the top
    relaxed, stats = relax_stitch_mesh(replace(sm, vertices=V), _box(40, 40, 0.3), RelaxOptions(iterations=0))
    assert relaxed.vertices[v, 2] == pytest.approx(0.15, abs=1e-5)
    assert np.allclose(relaxed.vertices[:, 2], 0.15, atol=1e-5)
    assert stats["folded"]["after"] == 0


def _two_walls(radius: float, wall: float, height: float, around: int = 64, up: int = 8):
    """Two coaxial open cylinders ``wall`` apart, triangulated, facing away from each other (the
    outer one outward): the two sides of a part thinner than a stitch."""
    from knitfab.mesh import TriMesh

    a = 2 * np.pi * np.arange(around) / around
    rings = [(r, z) for r in (radius, radius - wall) for z in np.linspace(0, height, up + 1)]
    V = np.array([[r * np.cos(t), r * np.sin(t), z] for r, z in rings for t in a])

    def v(wall_index, level, k):
        return (wall_index * (up + 1) + level) * around + k % around
    F = []
    for w in (0, 1):
        for j in range(up):
            for k in range(around):
                q = [v(w, j, k), v(w, j, k + 1), v(w, j + 1, k + 1), v(w, j + 1, k)]
                q = q[::-1] if w else q
                F += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
    return TriMesh(V, np.array(F))


@pytest.mark.parametrize("wall", [0.04, 0.002])
def test_relaxation_on_a_thin_model_takes_each_faces_side_at_its_corners(wall):
    # a knit tube on the outer wall of a tube whose wall is thinner than a face sags: each face's centre
    # lies closer to the inner wall, whose normal points the other way. Its side comes from the corners
    # (on the outer wall), so no face is fitted mirrored and crushed; and a vertex whose move takes it
    # nearer the inner wall (the thinner wall) goes back onto the outer one
    from knitfab.yarn.relax import relax_stitch_mesh

    from dataclasses import replace

    grid = knit_grid(8, 4, closed_rows=True)
    sm = replace(grid, vertices=grid.vertices * [1, -1, 1])   # mirrored: its faces face away from the axis
    r = 8 / (2 * np.pi)
    tube = _two_walls(r, wall, 4.0)
    relaxed, stats = relax_stitch_mesh(sm, tube)
    poly = relaxed.mesh()
    area = poly.area_vectors(relaxed.vertices)
    centre = np.array([relaxed.vertices[relaxed.face_vertices[4 * f:4 * f + 4]].mean(axis=0) for f in range(32)])
    outward = np.einsum("ij,ij->i", area, centre * [1, 1, 0]) / np.linalg.norm(area, axis=1) / np.linalg.norm(
        centre[:, :2], axis=1)
    assert outward.min() > 0.9
    assert stats["after"]["min"] > 0.8 * stats["after"]["mean"]
    # inside, on the outer wall (a 64-gon round the circle of radius r), not the inner one (the two
    # rims go to the nearest rim of the model's)
    inner = (relaxed.vertices[:, 2] > 0.5) & (relaxed.vertices[:, 2] < 3.5)
    assert inner.sum() == 24
    assert np.linalg.norm(relaxed.vertices[inner, :2], axis=1).min() > r * np.cos(np.pi / 64) - 1e-6


def test_projection_stays_on_the_sheet_that_faces_the_points_side():
    from knitfab.mesh import TriMesh
    from knitfab.yarn.relax import _Closest

    # the two sides of a plate 0.1 thick: the top facing +z, the bottom -z
    top = [[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]]
    plate = TriMesh(np.array(top + [[x, y, -0.1] for x, y, _ in top], dtype=float),
                    np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]]))
    closest = _Closest(plate)
    points = np.array([[0.0, 0, -0.06], [1.0, 0, 0.2], [2.0, 0, -0.3]])
    up = np.tile([0.0, 0, 1], (3, 1))
    # closest points: the bottom for the first (0.04 away) and the third; the top for the second
    np.testing.assert_allclose(closest.project(points)[:, 2], [-0.1, 0.0, -0.1], atol=1e-6)
    # on the top's side, each is carried along its side onto the top; a point with no such sheet on
    # its line stays where it was
    on_top = closest.project_on_side(points, up, fallback=points - 1)
    np.testing.assert_allclose(on_top, [[0, 0, 0], [1, 0, 0], [2, 0, 0]], atol=1e-6)
    outside = np.array([[9.0, 0, -0.06]])
    np.testing.assert_allclose(closest.project_on_side(outside, up[:1], fallback=outside + 1), outside + 1)


def test_choose_per_region_combines_what_no_one_layout_does():
    # two places that miss their loop, one caught only by the stitch mesh's own normals (share 0), the
    # other only by an even mix (share 0.5): no one share for the whole mesh catches both, the choice
    # per place catches both and leaves the rest of the mesh as it was
    from knitfab.yarn.check import Topology
    from knitfab.yarn.stage import choose_per_region

    sm = knit_grid(12, 8)
    off, fv = sm.face_offsets, sm.face_vertices
    wants = {14: 0.0, 69: 0.5}          # stitch -> the share at its corners that catches its loop
    calls = []

    def topology(share):
        missed = [f for f, w in wants.items() if not np.allclose(share[fv[off[f]:off[f + 1]]], w)]
        return Topology(not missed, sm.n_faces, sm.n_faces - len(missed), missed, 0, 0)

    def evaluate(vertices, share):
        calls.append(share.copy())
        return sm, None, None, topology(share)

    for uniform in (0.0, 0.5, 1.0):
        assert not topology(np.full(len(sm.vertices), uniform)).ok
    start = np.ones(len(sm.vertices))
    out = choose_per_region(sm, start, (None, topology(start)), None, evaluate, rounds=3)
    assert out["top"].ok and out["regions_changed"] == 2
    share = calls[-1]
    for f, w in wants.items():
        assert np.allclose(share[fv[off[f]:off[f + 1]]], w)
    far = fv[off[5]:off[6]]                     # a stitch away from both places keeps its share
    assert np.allclose(share[far], 1.0)
    # a place that no candidate helps: the search stops and says nothing changed
    wants[14] = 0.3
    out = choose_per_region(sm, start, (None, topology(start)), None, evaluate, rounds=3)
    assert not out["top"].ok and out["top"].not_caught == [14]


def test_untangle_unfolds_a_folded_stitch_and_keeps_the_rim():
    from dataclasses import replace

    from knitfab.mesh import TriMesh
    from knitfab.yarn.relax import untangle

    sm = knit_grid(6, 6)
    V = sm.vertices.copy()
    v = 3 * 7 + 3                                    # an interior vertex, pulled across its neighbour
    V[v] = [4.6, 3.0, 0.0]
    folded = replace(sm, vertices=V)
    poly = folded.mesh()

    def flipped(m):
        """Corners turning the wrong way (clockwise seen from +z): reflex or folded."""
        off, fv, P = m.face_offsets, m.face_vertices, m.vertices
        bad = 0
        for f in range(m.n_faces):
            q = P[fv[off[f]:off[f + 1]]]
            e_in, e_out = q - np.roll(q, 1, axis=0), np.roll(q, -1, axis=0) - q
            bad += int(np.sum(np.cross(e_in, e_out)[:, 2] < 0))
        return bad
    assert flipped(folded) > 0
    plane = TriMesh(np.array([[0.0, 0, 0], [6, 0, 0], [6, 6, 0], [0, 6, 0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    faces = np.unique(poly.corner_face()[poly.face_vertices == v])
    fixed = untangle(folded, plane, faces)
    assert flipped(fixed) == 0
    rim = (sm.vertices[:, 0] % 6 == 0) | (sm.vertices[:, 1] % 6 == 0)
    np.testing.assert_array_equal(fixed.vertices[rim], V[rim])
    assert np.allclose(fixed.vertices[:, 2], 0.0)
    # far from the faces named, nothing moves
    far = np.linalg.norm(sm.vertices - sm.vertices[v], axis=1) > 2.5
    np.testing.assert_array_equal(fixed.vertices[far], V[far])


def test_respaced_resamples_stretched_yarn_and_keeps_its_loops():
    from dataclasses import replace

    from knitfab.yarn.check import check_topology
    from knitfab.yarn.generate import respaced

    y = generate_yarns(knit_grid(12, 5, closed_rows=True, size=1.0), D)
    spacing = 0.5 * D
    same, done = respaced(y, spacing)
    assert same is y and done == []
    # stretch one row's yarn out radially by 60 %, as a separation pass might push a crowded yarn
    curves = list(y.curves)
    curves[2] = curves[2] * [1.6, 1.6, 1.0]
    stretched = replace(y, curves=curves)
    out, done = respaced(stretched, spacing)
    assert done == [2]
    gaps = np.linalg.norm(np.diff(np.r_[out.curves[2], out.curves[2][:1]], axis=0), axis=1)
    assert gaps.max() <= 1.05 * spacing and np.median(gaps) == pytest.approx(spacing, rel=0.05)
    for k in (0, 1, 3, 4):
        assert out.curves[k] is y.curves[k]
    assert out.stats["control_points"] == sum(len(c) for c in out.curves)

    # every loop end is where it was on the curve: same point before and after, at its parameter
    def at(curve, s, per):
        dense = catmull_rom(curve, True, samples=64)
        return dense[np.rint(64 * s / per).astype(int) % len(dense)]

    before, after = stretched.provenance, out.provenance
    rows = before.loops[:, 0] == 2
    assert rows.any()
    for col in (1, 2):
        p = at(stretched.curves[2], before.loops[rows, col], before.spacing[2])
        q = at(out.curves[2], after.loops[rows, col], after.spacing[2])
        assert np.abs(p - q).max() < 0.1 * spacing
    assert check_topology(out).caught == check_topology(stretched).caught


def _box(x: float, y: float, z: float):
    import trimesh

    from knitfab.mesh import TriMesh

    b = trimesh.creation.box(extents=[x, y, z])
    return TriMesh(np.asarray(b.vertices, dtype=float), np.asarray(b.faces))


def _tube(radius: float, length: float, edge: float = 2.0):
    import trimesh

    from knitfab.mesh import TriMesh

    c = trimesh.creation.cylinder(radius=radius, height=length, sections=64)
    v, f = trimesh.remesh.subdivide_to_size(c.vertices, c.faces, edge)
    c = trimesh.Trimesh(v, f)
    c.merge_vertices()
    return TriMesh(np.asarray(c.vertices, dtype=float), np.asarray(c.faces))


def test_girth_is_how_far_round_the_part_is():
    from knitfab.geometry import SectionGirth

    # a tube's circumference (a 64-gon of radius 10), at any point of its side
    tube = SectionGirth(_tube(10.0, 200.0))
    g = tube.around([[10.0, 0.0, 0.0], [0.0, -10.0, 30.0]], [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], reach=40.0)
    assert g == pytest.approx(2 * 64 * 10 * np.sin(np.pi / 64), rel=1e-6)
    # a loop that leaves the reach is not seen
    assert tube.around([[10.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], reach=15.0)[0] == np.inf
    # a post of a CAD model, two triangles a side, each far longer than the reach: its perimeter
    post = SectionGirth(_box(15.0, 15.0, 200.0))
    assert post.around([[7.5, 2.0, 10.0]], [[1.0, 0.0, 0.0]], reach=40.0)[0] == pytest.approx(60.0)
    # broad: a plate's edge-to-edge loop is longer than twice the reach
    assert SectionGirth(_box(200.0, 200.0, 30.0)).around([[0.0, 0.0, 15.0]], [[0.0, 0.0, 1.0]], 40.0)[0] == np.inf


def test_narrow_places_are_parts_too_few_stitches_round():
    from knitfab.yarn.stage import MIN_STITCHES_AROUND, narrow_advice, narrow_places, stitch_length

    assert stitch_length(knit_grid(5, 4, size=9.6)) == pytest.approx(9.6)
    model = _tube(10.0, 200.0)
    places = [[11.0, 0.0, 0.0], [0.0, 10.5, 40.0], [0.0, 0.0, 101.0]]   # two off its side, one off its end
    narrow = narrow_places(model, places, 9.6)
    assert narrow["girth_mm"] == pytest.approx(62.8, abs=0.1) and narrow["stitches_around"] == pytest.approx(6.54)
    assert narrow["needed_mm"] == pytest.approx(MIN_STITCHES_AROUND * 9.6)
    assert (narrow["places"], narrow["narrow_places"]) == (3, 2)
    # the longest side (200 mm) grown as much as the girth must grow: 200 x 76.8 / 62.8
    assert narrow["scale_to_mm"] == 250
    advice = narrow_advice(narrow)
    assert "only 62.8 mm round there (6.5 stitches of 9.6 mm)" in advice and "at least 8 stitches" in advice
    assert "--scale-to 250 or more" in advice
    # stitches from --stitches 4000: scaling alone keeps 6.5 round; (76.8 / 62.8)^2 x 4000 = 5,982 stitches
    # of 9.6 x sqrt(4000 / 6000) = 7.84 mm do it, on a model grown to fit a 2 mm yarn's 8 mm stitch
    advice = narrow_advice(narrow, stitches=4000, diameter=2.0)
    assert advice.endswith("larger stitches, so knit more, smaller ones: --stitches 6000 or more, with --scale-to 210 "
                           "or more so that the 2 mm yarn fits their 7.84 mm (or a thinner --yarn-diameter)"), advice
    assert "--stitches 6000 or more (or a" in narrow_advice(narrow, stitches=4000, diameter=1.0)
    # smaller stitches fit; a broad part, or no surface: nothing to say
    # a whisker among the places (a tube 0.3 mm across) is the narrowest, but does not set the advice
    import trimesh

    from knitfab.mesh import TriMesh
    whisker = _tube(0.3, 20.0, edge=0.2)
    both = trimesh.util.concatenate([trimesh.Trimesh(model.vertices, model.faces),
                                     trimesh.Trimesh(whisker.vertices + [40.0, 0.0, 0.0], whisker.faces)])
    with_whisker = narrow_places(TriMesh(np.asarray(both.vertices), np.asarray(both.faces)),
                                 [*places, [0.0, -10.5, -40.0], [40.4, 0.0, 0.0]], 9.6)
    assert with_whisker["narrow_places"] == 4 and with_whisker["narrowest_mm"] < 2.0
    assert with_whisker["girth_mm"] == pytest.approx(62.8, abs=0.1) and with_whisker["scale_to_mm"] == 250
    assert "only 62.8 mm round there at the median (6.5 stitches of 9.6 mm; 1.8" in narrow_advice(with_whisker)
    # ... but is named on its own: a run at --scale-to 250 would stop again at the whisker
    assert with_whisker["scale_to_narrowest_mm"] > 30 * with_whisker["scale_to_mm"]
    assert (f"--scale-to 250 or more (the narrowest part needs --scale-to {with_whisker['scale_to_narrowest_mm']}: "
            f"thicken it, or leave it out of the model)") in narrow_advice(with_whisker)
    assert "the narrowest part needs --stitches" in narrow_advice(with_whisker, stitches=4000, diameter=2.0)
    assert "narrowest part" not in narrow_advice(narrow) + narrow_advice(narrow, stitches=4000, diameter=2.0)
    assert narrow_places(model, places, 7.5) is None
    assert narrow_places(_box(200.0, 200.0, 30.0), [[0.0, 0.0, 16.0]], 9.6) is None
    assert narrow_places(None, places, 9.6) is None


def test_a_layout_that_does_not_knit_is_put_down_to_a_thin_part_only_where_most_of_its_misses_are():
    from dataclasses import replace

    from knitfab.yarn.check import Topology
    from knitfab.yarn.stage import YarnOptions, _failure

    # a 0.2 mm yarn needs a part 0.48 mm thick; the knit lies on the top of a 0.3 mm plate
    sm = knit_grid(8, 8)
    on_top = replace(sm, vertices=sm.vertices - [4.0, 4.0, -0.15])
    options = YarnOptions(diameter=0.2)

    def missed(faces):
        return Topology(False, 64, 64 - len(faces), list(faces), 0, 0)
    message, another_seed, found = _failure(missed([3, 10, 27]), on_top, on_top, _box(40, 40, 0.3), options)
    assert found["cause"] == "thin" and found["thin"]["thin_places"] == 3 and not another_seed
    assert "3 of 64 loops are not caught (first at stitch 3)" in message and "mm thick" in message
    # on a thick block nothing is thin or narrow: the stitch mesh is to blame, and another one may do
    block = replace(sm, vertices=sm.vertices - [4.0, 4.0, -10.0])
    message, another_seed, found = _failure(missed([3, 10, 27]), block, block, _box(40, 40, 20), options)
    assert found["cause"] == "distorted" and another_seed and "too distorted" in message
    assert found["thin"] is None and found["narrow"] is None
    # one miss of three on a thin part (the faces at x < -2 lie over a plate, the others over the
    # block): not the part's fault
    import trimesh

    from knitfab.mesh import TriMesh

    step = trimesh.util.concatenate([trimesh.creation.box(extents=[20, 40, 20]).apply_translation([8, 0, 0]),
                                     trimesh.creation.box(extents=[20, 40, 0.3]).apply_translation([-12, 0, 9.85])])
    model = TriMesh(np.asarray(step.vertices, dtype=float), np.asarray(step.faces))
    x = on_top.vertices[on_top.face_vertices].reshape(-1, 4, 3).mean(axis=1)[:, 0]
    over_plate, over_block = np.flatnonzero(x < -2), np.flatnonzero(x > 0)
    _, _, found = _failure(missed([over_plate[0], *over_block[:2]]), block, block, model, options)
    assert found["cause"] == "distorted" and found["thin"]["thin_places"] == 1
    _, _, found = _failure(missed([*over_plate[:2], over_block[0]]), block, block, model, options)
    assert found["cause"] == "thin"


def test_thin_places_are_where_the_model_is_thinner_than_the_knit():
    from knitfab.yarn.stage import thin_advice, thin_places

    # a 2 mm yarn reaches (0.697 + 0.5) x 2 mm to either side of the surface: a part needs 4.79 mm
    places = [[0.0, 0.0, 0.25], [5.0, 5.0, -0.1], [15.0, -10.0, 0.0]]
    thin = thin_places(_box(40, 40, 0.5), places, 2.0)
    assert thin["thickness_mm"] == pytest.approx(0.5, abs=1e-4)
    assert thin["needed_mm"] == pytest.approx(4.788, abs=1e-3) and thin["side_mm"] == pytest.approx(2.394)
    assert (thin["places"], thin["thin_places"]) == (3, 3)
    advice = thin_advice(thin)
    assert "only 0.5 mm thick there" in advice and "needs 4.8 mm" in advice and "about 10 times" in advice
    assert "thicken that part" in advice and "--stitch-size or --seed does not help" in advice
    # a thick part, an open sheet, no surface: nothing to say
    assert thin_places(_box(40, 40, 20), places, 2.0) is None
    assert thin_places(None, places, 2.0) is None
    half = _box(40, 40, 0.5)
    top = half.faces[np.all(half.vertices[half.faces][:, :, 2] > 0, axis=1)]
    from knitfab.mesh import TriMesh

    assert thin_places(TriMesh(half.vertices, top), places, 2.0) is None
    # just over what the knit needs is enough; a thinner yarn fits a thinner part
    assert thin_places(_box(40, 40, 5.0), places, 2.0) is None
    assert thin_places(_box(40, 40, 4.0), places, 2.0)["thickness_mm"] == pytest.approx(4.0, abs=1e-4)
    assert thin_places(_box(40, 40, 4.0), places, 1.5) is None
    # laid out for a thicker yarn (a wide gap), the knit reaches further: 1.5 mm yarn laid out as 1.75 mm
    laid = thin_places(_box(40, 40, 4.0), places, 1.5, laid=1.75)
    assert laid["needed_mm"] == pytest.approx(2 * 1.197 * 1.75, abs=1e-3) and laid["diameter_mm"] == 1.5


def test_a_gap_wider_than_a_fifth_of_the_yarn_is_laid_out_as_a_thicker_yarn():
    from knitfab.yarn.stage import YarnOptions, layout_diameter, yarn_curves

    # fdm-pla's proportions (and anything narrower) lay the yarn itself out; sls-pa12's as 2.1 / 1.2 mm
    assert layout_diameter(2.0, 0.4, 9.6) == 2.0 and layout_diameter(2.0, 0.0, 9.6) == 2.0
    assert layout_diameter(2.0 / 9.6, 0.4 / 9.6, 1.0) == 2.0 / 9.6
    assert layout_diameter(1.5, 0.6, 8.4) == pytest.approx(1.75)
    assert layout_diameter(2.4, 0.6, 12.0) == pytest.approx(2.5)
    # never more than the stitch holds, never less than the yarn
    assert layout_diameter(1.5, 0.6, 6.4) == pytest.approx(1.6) and layout_diameter(1.5, 0.6, 5.0) == 1.5
    # on a closed knit, the yarn laid out for a 0.2 mm gap keeps its parts nearly 0.25 mm apart (what a
    # stitch of 1 holds); laid out for the yarn alone, they are left closer than 0.9 of that
    sm = knit_grid(8, 6, closed_rows=True)
    wide = yarn_curves(sm, None, YarnOptions(diameter=0.2, gap=0.2), strict=False)
    plain = yarn_curves(sm, None, YarnOptions(diameter=0.2), strict=False)
    d = wide.stats["layout_diameter_mm"]
    assert 0.24 < d <= 0.25 and plain.stats["layout_diameter_mm"] == 0.2
    assert wide.stats["topology"]["ok"] and wide.model.diameter == 0.2
    assert min_separation(wide.model.curves, wide.model.closed, d, reach=2 * d).ratio > 0.97
    assert min_separation(plain.model.curves, plain.model.closed, d, reach=2 * d).ratio < 0.9


def _cylinder_surface(radius: float, height: float, sections: int = 96, inward: bool = False):
    """A fine open cylinder about z from 0 to ``height`` (normals outward, or ``inward``), as a TriMesh."""
    from knitfab.mesh import TriMesh

    a = 2 * np.pi * np.arange(sections) / sections
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    V = np.concatenate([np.c_[ring, np.full(sections, z)] for z in (-0.5, height + 0.5)])
    i = np.arange(sections)
    j = (i + 1) % sections
    F = np.concatenate([np.stack([i, j, j + sections], axis=1), np.stack([i, j + sections, i + sections], axis=1)])
    return TriMesh(V, F[:, ::-1] if inward else F)


def test_yarn_laid_over_the_surface_keeps_its_depth_where_faces_cut_across_a_curved_part():
    # six stitches round: each flat face's middle lies 0.13 stitches inside the cylinder through its
    # corners, more than the yarn's depth; laid over the surface, the yarn keeps its depth from it
    sm = knit_grid(6, 4, closed_rows=True, size=1.0)
    r = 6 / (2 * np.pi)
    # the surface faces the way the stitch mesh does, as the model a stitch mesh comes from does
    inward = float(np.sum(sm.mesh().vertex_normals()[:, :2] * sm.vertices[:, :2])) < 0
    surface = _cylinder_surface(r, 4.0, inward=inward)
    depth = 0.697 * D

    def farthest(y):
        points = np.concatenate(y.curves[1:3])           # rows away from the open ends
        return float(np.abs(np.hypot(points[:, 0], points[:, 1]) - r).max())

    flat = generate_yarns(sm, D)
    lifted = generate_yarns(sm, D, surface=surface)
    assert farthest(flat) > depth + 0.1
    assert farthest(lifted) < 1.25 * depth
    from knitfab.yarn.check import check_topology

    assert check_topology(lifted).ok
    # the two faces of an edge still meet at the same crossing: the curves stay closed and smooth
    gaps = np.concatenate([np.linalg.norm(np.diff(np.r_[c, c[:1]], axis=0), axis=1) for c in lifted.curves])
    assert gaps.max() < 1.5 * 0.5 * D * 1.25


def test_lifted_layout_is_unchanged_on_a_flat_knit_over_its_own_plane():
    from knitfab.mesh import TriMesh

    sm = knit_grid(6, 4)
    plane = TriMesh(np.array([[-1.0, -1.0, 0.0], [8.0, -1.0, 0.0], [8.0, 6.0, 0.0], [-1.0, 6.0, 0.0]]),
                    np.array([[0, 1, 2], [0, 2, 3]]))
    flat, lifted = generate_yarns(sm, D), generate_yarns(sm, D, surface=plane)
    for a, b in zip(flat.curves, lifted.curves):
        assert np.allclose(a, b, atol=1e-5)


def test_surface_lift_fades_out_where_the_ray_meets_the_surface_obliquely():
    # a chord across a sharp edge of the model meets one of the edge's faces at a slant: the layout is not
    # lifted onto it in full (SurfaceLift.TILT)
    from knitfab.mesh import TriMesh
    from knitfab.yarn.generate import SurfaceLift

    full, none = SurfaceLift.TILT
    for tilt, share in ((0.0, 1.0), (full - 5, 1.0), (0.5 * (full + none), 0.5), (none + 5, 0.0)):
        t = np.radians(tilt)
        n = np.array([np.sin(t), 0.0, np.cos(t)])   # the plane's normal, tilted from the ray (+z)
        u = np.cross(n, [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        centre = np.array([0.0, 0.0, 0.3])
        corners = centre + 10 * np.array([-u - v, u - v, u + v, -u + v])
        plane = TriMesh(corners, np.array([[0, 1, 2], [0, 2, 3]]))
        if np.dot(plane.face_normals()[0], n) < 0:
            plane = TriMesh(corners, np.array([[0, 2, 1], [0, 3, 2]]))
        h = SurfaceLift(plane).heights(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.array([1.0]))
        assert h[0] == pytest.approx(0.3 * share, abs=1e-6), tilt
