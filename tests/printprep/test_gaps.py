import numpy as np
import pytest

from knitfab.kernels.meshgap import mesh_gaps as triangle_gaps
from printprep.gaps import centreline_gaps, mesh_gaps
from printprep.solids import build_solids
from printprep.sweep import SweepOptions, sweep
from tests.printprep.yarns import hairpin, line

D, CHORD = 2.0, 0.1


def checks(curves, closed, required=0.4, exclude=4.8):
    sw = sweep(curves, closed, SweepOptions(D, CHORD))
    solids, manifolds = build_solids(sw)
    c = centreline_gaps(curves, sw.closed, D, required, exclude)
    m = mesh_gaps(solids, sw, curves, required - CHORD, exclude, search=1.0, manifolds=manifolds)
    return c, m


@pytest.mark.parametrize("gap", [0.6, 0.3])
def test_two_parallel_yarns_the_measures_agree_within_the_chord_error(gap):
    a = line((0, 0, 0), (40, 0, 0))
    b = line((0, D + gap, 0), (40, D + gap, 0))
    c, m = checks([a, b], [False, False])
    assert c.min_gap == pytest.approx(gap, abs=1e-4)
    # the mesh is inscribed in the exact tubes: its gap is a little larger, by less than the chord error
    assert gap - 1e-5 <= m.min_gap <= gap + CHORD
    assert m.extra["manifold_min_gap"] == pytest.approx(m.min_gap, abs=1e-3)
    assert m.extra["manifold_pairs"] == 1 and m.extra["manifold_differs_mm"] < 1e-3
    assert c.per_yarn == pytest.approx([gap, gap], abs=1e-4)
    if gap >= 0.4:
        assert c.ok and m.ok and c.n_places == 0
    else:
        # one long contact is one place, between yarns 0 and 1, on the line between them
        assert not c.ok and c.n_places == 1 and c.violations[0].yarns in ((0, 1), (1, 0))
        assert c.violations[0].gap == pytest.approx(gap, abs=1e-4)
        assert abs(c.violations[0].position[1] - 0.5 * (D + gap)) < 1e-3
        assert not m.ok and m.violations[0].yarns in ((0, 1), (1, 0))


def test_two_parts_of_one_yarn_are_contacts_only_beyond_the_exclusion_along_it():
    # the legs of a hairpin are 2.2 mm apart centre to centre: a 0.2 mm gap, far apart along the yarn
    c, m = checks([hairpin(2.2, length=30.0)], [False])
    assert c.min_gap == pytest.approx(0.2, abs=0.01) and c.yarns == (0, 0) and not c.ok
    assert 0.2 - 1e-6 <= m.min_gap <= 0.2 + CHORD and not m.ok
    # a straight yarn alone has no contacts at all
    c, m = checks([line((0, 0, 0), (40, 0, 0))], [False])
    assert c.ok and m.ok and np.isinf(c.min_gap) and np.isinf(m.min_gap)


def test_the_triangle_distance_kernel_is_exact():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0],            # a triangle in z = 0
                  [0.2, 0.2, 0.3], [1.2, 0.2, 0.3], [0.2, 1.2, 0.3],   # one 0.3 above it
                  [2, 2, -1], [2, 3, 1], [2, 2, 1]], float)   # one upright in x = 2
    F = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    nearest, a, b, d, pairs_by_yarn = triangle_gaps(V, F, np.array([0, 1, 2]), np.zeros(3), np.zeros(3), exclude=0.0,
                                                    search=5.0, report=5.0)
    assert nearest[0] == pytest.approx(0.3, abs=1e-6)
    assert pairs_by_yarn[0, 1] == pytest.approx(0.3, abs=1e-6) and pairs_by_yarn[1, 0] == np.inf
    # every triangle within the report distance comes back with its nearest partner
    assert {(int(i), int(j)) for i, j in zip(a, b)} >= {(0, 1), (1, 0)}
    # from the middle of the edge (1,0,0)-(0,1,0) to the edge x = 2, y = 2 of the third
    assert pairs_by_yarn[0, 2] == pytest.approx(np.hypot(1.5, 1.5), abs=1e-6)
    # crossing triangles touch: distance 0
    W = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, 0.5, 0.0]], float)
    nearest, *_ = triangle_gaps(W, np.array([[0, 1, 2], [3, 4, 5]]), np.array([0, 1]), np.zeros(2), np.zeros(2),
                                exclude=0.0, search=1.0, report=1.0)
    assert nearest[0] == 0.0
