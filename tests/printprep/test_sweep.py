import math

import numpy as np
import pytest

from knitfab.yarn.curves import catmull_rom
from printprep.solids import watertight
from printprep.sweep import (JOINT, SEGMENT, SELF_MARGIN, SweepOptions, centreline, interval_samples, sides_for,
                             sweep, tube_mesh)
from tests.printprep.yarns import hairpin, ring


@pytest.mark.parametrize("diameter, chord", [(2.0, 0.1), (1.5, 0.1), (2.0, 0.02), (3.0, 0.5)])
def test_sides_are_the_fewest_that_keep_the_polygon_within_half_the_chord_error(diameter, chord):
    n = sides_for(diameter, chord)
    r = diameter / 2
    assert r * (1 - math.cos(math.pi / n)) <= chord / 2 + 1e-12
    if n > 6:
        assert r * (1 - math.cos(math.pi / (n - 1))) > chord / 2
    assert sides_for(diameter, chord / 4) > n     # a finer printer, more sides


def test_centreline_is_the_catmull_rom_curve_and_refines_where_it_bends():
    rng = np.random.default_rng(1)
    P = np.cumsum(rng.normal(size=(30, 3)), axis=0)
    for closed in (True, False):
        coarse, u = centreline(P, closed, chord_error=1e9)
        assert np.allclose(coarse, catmull_rom(P, closed, samples=1)) and np.allclose(u, np.arange(len(u)))
        fine, u = centreline(P, closed, chord_error=1e-9)
        assert np.allclose(fine, catmull_rom(P, closed, samples=8))
    # a circle of radius 5 in 1 mm steps deviates h^2 / 8R = 0.025 mm: one sample per interval at
    # 0.1 mm, more at 0.02 mm
    circle = ring(5.0, n=31)
    assert (interval_samples(circle, True, 0.1) == 1).all()
    assert (interval_samples(circle, True, 0.02) >= 2).all()


def test_frames_are_orthonormal_turn_little_and_close_a_loop_without_a_seam():
    # a closed curve with torsion: a (2, 3) torus knot
    t = 2 * np.pi * np.arange(240) / 240
    knot = np.stack([(8 + 3 * np.cos(3 * t)) * np.cos(2 * t), (8 + 3 * np.cos(3 * t)) * np.sin(2 * t),
                     3 * np.sin(3 * t)], 1)
    sw = sweep([knot], [True], SweepOptions(2.0, 0.1))
    T, N = sw.tangents, sw.normals
    assert np.allclose(np.linalg.norm(N, axis=1), 1, atol=1e-5) and np.abs((N * T).sum(1)).max() < 1e-5
    B = np.cross(T, N)
    # twist: how far each normal turns about the tangent to the next, seam included
    twist = np.abs(np.einsum("ij,ij->i", np.roll(N, -1, axis=0), B))
    assert twist.max() < 3 * np.median(twist) + 1e-3
    assert twist[-1] < 3 * np.median(twist) + 1e-3            # the seam is no worse than the rest
    # a planar circle: the rotation-minimising frame does not twist at all
    flat = sweep([ring(10.0)], [True], SweepOptions(2.0, 0.1))
    assert np.abs(flat.normals[:, 2] - flat.normals[0, 2]).max() < 1e-4


def test_tube_mesh_is_closed_outward_and_inscribed():
    P = np.stack([np.zeros(5), np.zeros(5), np.arange(5.0)], 1)
    T = np.tile([0.0, 0.0, 1.0], (5, 1))
    N = np.tile([1.0, 0.0, 0.0], (5, 1))
    V, F, owner = tube_mesh(P, T, N, 1.0, 8)
    assert watertight(F) and len(owner) == len(F)
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    volume = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(e1, e2)).sum() / 6
    assert volume == pytest.approx(4 * 0.5 * 8 * math.sin(2 * math.pi / 8))   # octagon area x length
    assert np.allclose(np.linalg.norm(V[:40, :2], axis=1), 1.0)               # corners on the circle


def test_pieces_never_hold_two_parts_closer_than_the_diameter():
    # legs 1.025 diameters apart (under the margin): a piece may not run down one leg and up the other
    curve = hairpin(2.05, length=30.0)
    sw = sweep([curve], [False], SweepOptions(2.0, 0.1))
    assert sw.n_pieces >= 2
    P = sw.points
    s = np.r_[0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
    for a, b in sw.piece_range:
        idx = np.arange(a, b + 1)
        d = np.linalg.norm(P[idx, None] - P[None, idx], axis=2)
        far = np.abs(s[idx, None] - s[None, idx]) > math.pi * 1.0
        assert d[far].min(initial=np.inf) >= 2.0 * (1 + SELF_MARGIN)
    # consecutive pieces share their end sample, and together cover the curve
    assert sw.piece_range[0, 0] == 0 and sw.piece_range[-1, 1] == len(P) - 1
    assert (sw.piece_range[1:, 0] == sw.piece_range[:-1, 1]).all()


def test_a_bend_sharper_than_the_radius_becomes_a_straight_segment_with_joints():
    # a V with a 100 degree turn between 1 mm steps: the rings of a 3 mm tube would fold there
    a = np.stack([np.arange(-10.0, 0.0), np.zeros(10), np.zeros(10)], 1)
    angle = math.radians(100)
    b = np.stack([np.arange(0.0, 10.0) * math.cos(angle), np.arange(0.0, 10.0) * math.sin(angle), np.zeros(10)], 1)
    sw = sweep([np.vstack([a, b])], [False], SweepOptions(3.0, 0.5))
    assert (sw.piece_kind == SEGMENT).any() and (sw.piece_kind == JOINT).any()
    for q in range(sw.n_pieces):
        V, F, _ = sw.piece_mesh(q)
        assert watertight(F)
