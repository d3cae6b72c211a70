"""Integer programs through highspy (HiGHS), quiet and warm-started.

scipy's ``milp`` wraps the same solver but takes no starting solution and
offers no bound when stopped early in every version; the stages that need
an exact integer program (labelling, knitting direction) come here.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np


_banner_silenced = False


def quiet_highs():
    """A Highs instance with output off.

    The first instance of a process may print a banner on file descriptor 1
    (some highspy versions do), which a stage must not (stdout belongs to the
    command line); it is created with fd 1 pointed at the null device. Later
    instances are created directly: redirecting for each of the repair's
    hundreds of small programs cost 0.3 ms a program.
    """
    import highspy

    global _banner_silenced
    if _banner_silenced:
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        return h
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            h = highspy.Highs()
            h.setOptionValue("output_flag", False)
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    _banner_silenced = True
    return h


def solve_integer_program(cost, matrix, row_lo, row_hi, col_lo, col_hi, *, start=None, time_limit=10.0,
                          abs_gap=0.5, integer=None, feasibility_jump=True, work_limit=None):
    """Minimise ``cost @ v`` subject to ``row_lo <= matrix @ v <= row_hi``, ``col_lo <= v <= col_hi``.

    Parameters
    ----------
    cost : (n,) float
    matrix : scipy.sparse matrix (r, n)
    row_lo, row_hi : (r,) float
    col_lo, col_hi : (n,) float
    start : (n,) float, optional
        A feasible point (HiGHS keeps it as its first incumbent).
    time_limit : float
        Seconds.
    abs_gap : float
        Absolute gap at which HiGHS may stop and call the incumbent optimal:
        below the smallest difference between two objective values.
    integer : (n,) bool, optional
        Integer columns; all of them by default.
    work_limit : int, optional
        Work after which HiGHS stops with its incumbent, counted in its
        interrupt checks (one every few milliseconds of root cuts,
        heuristics and node processing). Unlike the time limit it stops at
        the same point on every run and machine, so a stage that bounds its
        programs by work (keeping the time limit only as a safety net far
        above what the work takes) gives the same result each time. A node
        limit alone does not do: most of these programs spend their time in
        the root node.
    feasibility_jump : bool
        Whether HiGHS runs its feasibility-jump heuristic at the root node. It
        runs even when ``start`` is given; on small programs that start from a
        good incumbent it was half of each solve (the direction repair's
        windows: 11 -> 5 ms, same optima), while the larger labelling
        programs needed it (bunny at 4,000 faces: 4 -> 30 s without).

    Returns
    -------
    values : (n,) float or None
        The incumbent (``start`` when HiGHS returned nothing usable; None
        without either).
    info : dict
        ``status`` (HiGHS's model status text; "Work limit reached" where
        ``work_limit`` stopped it), ``optimal``, ``bound`` (the
        dual bound, None when not finite), ``seconds``, ``nodes`` (branch-
        and-bound nodes explored), ``work`` (interrupt checks, counted when
        ``work_limit`` is given), ``time_limit`` (whether the time limit
        stopped it: the one outcome that may differ between runs).

    Notes
    -----
    One thread: these machines have two cores and the stages' timings are
    meant to be reproducible; the gap is absolute so that a proven optimum
    means the true optimum of an integer objective.
    """
    import highspy

    matrix = matrix.tocsc()
    n = matrix.shape[1]
    h = quiet_highs()
    h.setOptionValue("time_limit", float(max(time_limit, 0.01)))
    h.setOptionValue("mip_rel_gap", 0.0)
    h.setOptionValue("mip_abs_gap", float(abs_gap))
    h.setOptionValue("threads", 1)
    if not feasibility_jump:
        h.setOptionValue("mip_heuristic_run_feasibility_jump", False)
    lp = highspy.HighsLp()
    lp.num_col_ = n
    lp.num_row_ = matrix.shape[0]
    lp.col_cost_ = np.asarray(cost, dtype=np.float64)
    lp.col_lower_ = np.asarray(col_lo, dtype=np.float64)
    lp.col_upper_ = np.asarray(col_hi, dtype=np.float64)
    lp.row_lower_ = np.asarray(row_lo, dtype=np.float64)
    lp.row_upper_ = np.asarray(row_hi, dtype=np.float64)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = matrix.indptr
    lp.a_matrix_.index_ = matrix.indices
    lp.a_matrix_.value_ = matrix.data
    kinds = np.ones(n, dtype=bool) if integer is None else np.asarray(integer, dtype=bool)
    lp.integrality_ = [highspy.HighsVarType.kInteger if k else highspy.HighsVarType.kContinuous
                       for k in kinds.tolist()]
    h.passModel(lp)
    if start is not None:
        sol = highspy.HighsSolution()
        sol.col_value = list(np.asarray(start, dtype=np.float64))
        sol.value_valid = True
        h.setSolution(sol)
    work = [0]
    if work_limit is not None:
        def count(_kind, _message, _out, data_in, _user):
            work[0] += 1
            if work[0] >= work_limit:
                data_in.user_interrupt = True

        h.setCallback(count, None)
        h.startCallback(highspy.cb.HighsCallbackType.kCallbackMipInterrupt)
    t0 = time.perf_counter()
    h.run()
    seconds = time.perf_counter() - t0
    status = h.getModelStatus()
    info = h.getInfo()
    values = np.asarray(h.getSolution().col_value, dtype=np.float64)
    if len(values) != n or not np.all(np.isfinite(values)):
        values = None if start is None else np.asarray(start, dtype=np.float64)
    bound = info.mip_dual_bound if np.isfinite(info.mip_dual_bound) else None
    stopped_by_work = work_limit is not None and work[0] >= work_limit \
        and status == highspy.HighsModelStatus.kInterrupt
    return values, {"status": "Work limit reached" if stopped_by_work else h.modelStatusToString(status),
                    "optimal": bool(status == highspy.HighsModelStatus.kOptimal),
                    "bound": bound, "seconds": seconds, "nodes": int(info.mip_node_count), "work": work[0],
                    "time_limit": bool(status == highspy.HighsModelStatus.kTimeLimit)}
