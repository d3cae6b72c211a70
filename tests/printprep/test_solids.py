import math

import numpy as np
import pytest

from printprep.solids import build_solids, fused_components, watertight
from printprep.sweep import SweepOptions, sweep
from tests.printprep.yarns import hairpin, hopf_link, ring


def solids_of(curves, closed, diameter=2.0, chord=0.1):
    sw = sweep(curves, closed, SweepOptions(diameter, chord))
    solids, manifolds = build_solids(sw)
    return sw, solids, manifolds


def test_a_ring_is_one_watertight_solid_of_genus_one_with_the_tubes_volume():
    sw, (solid,), _ = solids_of([ring(10.0)], [True])
    assert solid.ok and solid.genus == 1 and solid.components == 1 and solid.watertight
    # a polygon of n sides inscribed in the yarn's circle, swept round a circle of radius 10
    n = sw.sides
    area = 0.5 * n * math.sin(2 * math.pi / n)
    assert solid.volume == pytest.approx(area * 2 * math.pi * 10.0, rel=0.01)
    # every triangle knows the centreline sample it was swept from
    assert solid.samples.min() >= 0 and solid.samples.max() < len(sw.points)


def test_an_open_yarn_that_comes_back_close_to_itself_is_one_solid_of_genus_zero():
    sw, (solid,), _ = solids_of([hairpin(2.05, length=30.0)], [False])
    assert sw.n_pieces >= 2
    assert solid.ok and solid.genus == 0 and solid.components == 1


def test_the_union_of_interlocked_yarns_keeps_them_apart_and_overlapping_yarns_fuse():
    _, solids, manifolds = solids_of(hopf_link(6.0), [True, True])
    assert all(s.ok for s in solids) and fused_components(manifolds) == (2, [])
    # two parallel rings 1.5 mm apart with a 2 mm yarn overlap: one body
    _, solids, manifolds = solids_of([ring(10.0), ring(10.0, centre=(0, 0, 1.5))], [True, True])
    assert all(s.ok for s in solids) and fused_components(manifolds)[0] == 1
    sw = sweep([ring(10.0), ring(10.0, centre=(0, 0, 1.5)), ring(10.0, centre=(0, 0, 9.0))], [True] * 3,
               SweepOptions(2.0, 0.1))
    _, manifolds = build_solids(sw)
    # which yarns fused: from the face ids (centreline samples) every triangle of the union keeps
    assert fused_components(manifolds, lambda f: np.searchsorted(sw.curve_offsets, f, side="right") - 1) == (2, [[0, 1]])


def test_a_yarn_crossing_itself_is_not_a_good_solid():
    # a figure eight in one plane: the yarn runs through itself at the crossing
    t = 2 * np.pi * np.arange(80) / 80
    eight = np.stack([10 * np.sin(t), 10 * np.sin(t) * np.cos(t), np.zeros_like(t)], 1)
    _, (solid,), _ = solids_of([eight], [True])
    assert solid.watertight and not solid.ok      # one body, but of genus 2, not 1


def test_watertight_needs_every_edge_twice_in_opposite_directions():
    tetra = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    assert watertight(tetra)
    assert not watertight(tetra[:3])                       # a hole
    flipped = tetra.copy()
    flipped[0] = flipped[0][::-1]
    assert not watertight(flipped)                         # one face inside out
