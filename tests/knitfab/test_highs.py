"""The HiGHS wrapper: warm start, and the work limit that makes bounded solves repeatable."""

import numpy as np
from scipy.sparse import csr_matrix

from knitfab.highs import solve_integer_program


def _set_cover(n_rows=150, n_cols=250, seed=4):
    """A random weighted set cover: hard enough that HiGHS works past its first few checks."""
    rng = np.random.default_rng(seed)
    dense = (rng.random((n_rows, n_cols)) < 0.08).astype(np.float64)
    dense[np.arange(n_rows), rng.integers(0, n_cols, n_rows)] = 1.0   # every row coverable
    cost = rng.integers(1, 20, n_cols).astype(np.float64)
    return cost, csr_matrix(dense), np.ones(n_rows), np.full(n_rows, np.inf), np.zeros(n_cols), np.ones(n_cols)


def test_solves_to_optimality_from_a_start():
    cost, matrix, lo, hi, col_lo, col_hi = _set_cover()
    start = np.ones(len(cost))
    values, info = solve_integer_program(cost, matrix, lo, hi, col_lo, col_hi, start=start, time_limit=30)
    assert info["optimal"] and not info["time_limit"]
    assert np.all(matrix @ values >= 1 - 1e-9)
    assert cost @ values <= cost @ start
    assert info["bound"] is not None and cost @ values <= info["bound"] + 0.5


def test_work_limit_stops_at_the_same_point_every_time():
    cost, matrix, lo, hi, col_lo, col_hi = _set_cover()
    start = np.ones(len(cost))
    full, info_full = solve_integer_program(cost, matrix, lo, hi, col_lo, col_hi, start=start, time_limit=30,
                                            work_limit=10**9)
    assert info_full["optimal"] and info_full["work"] > 3
    limit = info_full["work"] // 2
    runs = [solve_integer_program(cost, matrix, lo, hi, col_lo, col_hi, start=start, time_limit=30,
                                  work_limit=limit) for _ in range(3)]
    for values, info in runs:
        assert not info["optimal"] and not info["time_limit"]
        assert info["work"] == limit
        assert np.array_equal(values, runs[0][0])
        assert np.all(matrix @ values >= 1 - 1e-9)        # an incumbent, feasible
        assert cost @ values >= cost @ full - 1e-9


def test_solves_print_nothing_on_stdout(capfd):
    # the command line owns stdout; only the first instance of a process is created with it redirected
    cost, matrix, lo, hi, col_lo, col_hi = _set_cover(40, 60, seed=1)
    for integer in (None, np.zeros(len(cost), dtype=bool), None):
        values, info = solve_integer_program(cost, matrix, lo, hi, col_lo, col_hi, integer=integer, time_limit=10)
        assert values is not None and info["optimal"]
    out, _ = capfd.readouterr()
    assert out == ""
