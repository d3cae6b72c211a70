"""The paper's knitting-direction program over the row meta-graph (Section 6, Fig. 11), as a test oracle.

The stage solves the same problem as a T-join over the course edges
(:func:`knitfab.orient.course_row_flips`); the tests check that the two give
the same optimum. Components a 2-colouring satisfies need no solver; the
others are shrunk by exact reductions and the rest goes to HiGHS through
``scipy.optimize.milp``.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from knitfab.graph import csr
from knitfab.orient import _colour

log = logging.getLogger(__name__)


def _reduce(a: np.ndarray, b: np.ndarray, parity: np.ndarray, weight: np.ndarray):
    """Exact reductions of a parity-edge problem (no self-edges).

    Merges parallel edges (opposite parities cost the lighter weight for
    sure), peels nodes of degree one (their edge is always satisfiable) and
    replaces each node of degree two by one edge between its neighbours
    (parity the sum, weight the lighter one). Minimum costs are preserved:
    ``cost(original) = cost(core) + constant`` at the optimum.

    Returns
    -------
    core : list of (u, v, parity, weight)
        The remaining edges (every node on them has degree three or more).
    steps : list of tuples
        Eliminated nodes, in elimination order (see :func:`_expand`).
    constant : int
    """
    adj: dict[int, dict[int, list[int]]] = {}
    constant = 0

    def add(u: int, v: int, p: int, w: int) -> None:
        nonlocal constant
        old = adj.setdefault(u, {}).get(v)
        if old is None:
            adj[u][v] = [p, w]
            adj.setdefault(v, {})[u] = adj[u][v]
            return
        if old[0] == p:
            old[1] += w
            return
        constant += min(old[1], w)
        if old[1] < w:
            old[0] = p
        old[1] = abs(old[1] - w)
        if old[1] == 0:
            del adj[u][v]
            del adj[v][u]

    for u, v, p, w in zip(a.tolist(), b.tolist(), parity.tolist(), weight.tolist()):
        add(u, v, p, w)
    steps: list[tuple] = []
    stack = sorted((v for v, nb in adj.items() if len(nb) <= 2), reverse=True)
    while stack:
        v = stack.pop()
        nb = adj.get(v)
        if nb is None or len(nb) > 2:
            continue
        del adj[v]
        for u in nb:
            del adj[u][v]
        if len(nb) == 0:
            steps.append((v,))
        elif len(nb) == 1:
            (u, (p, _w)), = nb.items()
            steps.append((v, u, p))
            stack.append(u)
        else:
            (u, (p1, w1)), (z, (p2, w2)) = nb.items()
            steps.append((v, u, p1, w1, z, p2, w2))
            add(u, z, p1 ^ p2, min(w1, w2))
            stack += [z, u]
    core = [(u, v, p, w) for u, nb in adj.items() for v, (p, w) in nb.items() if u < v]
    return core, steps, constant


def _expand(x: np.ndarray, steps: list[tuple]) -> None:
    """Values of the nodes :func:`_reduce` eliminated, in place, from the core's."""
    for step in reversed(steps):
        if len(step) == 1:
            x[step[0]] = 0
        elif len(step) == 3:
            v, u, p = step
            x[v] = x[u] ^ p
        else:
            v, u, p1, w1, z, p2, w2 = step
            from_u, from_z = x[u] ^ p1, x[z] ^ p2
            x[v] = from_u if (from_u == from_z or w1 >= w2) else from_z


def _polish(x: np.ndarray, a: np.ndarray, b: np.ndarray, parity: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Flip single nodes while that lowers the unsatisfied weight (a local optimum; for the fallback)."""
    x = x.copy()
    n = len(x)
    indptr, other, (par, w) = csr(n, np.r_[a, b], np.r_[b, a], np.r_[parity, parity], np.r_[weight, weight])
    ptr, nb, par, w, xs = indptr.tolist(), other.tolist(), par.tolist(), w.tolist(), x.tolist()
    changed = True
    while changed:
        changed = False
        for v in range(n):
            gain = 0
            for i in range(ptr[v], ptr[v + 1]):
                gain += w[i] if (xs[v] ^ xs[nb[i]]) != par[i] else -w[i]
            if gain > 0:
                xs[v] ^= 1
                changed = True
    return np.asarray(xs, dtype=np.int64)


def _solve(n: int, a: np.ndarray, b: np.ndarray, parity: np.ndarray, weight: np.ndarray,
           fixed: np.ndarray, time_limit: float):
    """Minimise the weight of edges with ``x[a] ^ x[b] != parity`` exactly (HiGHS via scipy).

    Variables: a binary x per node (``fixed`` nodes at 0) and a mismatch
    indicator m per edge (continuous in [0, 1], integral at an optimum):
    ``m >= x_a + x_b - 1`` and ``m >= 1 - x_a - x_b`` for parity 1,
    ``m >= |x_a - x_b|`` for parity 0. Returns (x or None, info).
    """
    from scipy.optimize import Bounds, LinearConstraint, milp
    from scipy.sparse import csc_matrix

    k = len(a)
    e = np.arange(k)
    one = parity == 1
    # two rows per edge, c_a * x_a + c_b * x_b + m >= lo:
    # parity 1:  x_a + x_b + m >= 1  and  -x_a - x_b + m >= -1
    # parity 0: -x_a + x_b + m >= 0  and   x_a - x_b + m >= 0
    c_a = np.where(one, 1.0, -1.0)
    rows = np.r_[2 * e, 2 * e, 2 * e, 2 * e + 1, 2 * e + 1, 2 * e + 1]
    cols = np.r_[a, b, n + e, a, b, n + e]
    vals = np.r_[c_a, np.ones(k), np.ones(k), -c_a, -np.ones(k), np.ones(k)]
    row_lo = np.stack([np.where(one, 1.0, 0.0), np.where(one, -1.0, 0.0)], axis=1).ravel()
    matrix = csc_matrix((vals, (rows, cols)), shape=(2 * k, n + k))
    upper = np.ones(n + k)
    upper[fixed] = 0.0
    t0 = time.perf_counter()
    res = milp(np.r_[np.zeros(n), weight.astype(np.float64)],
               constraints=LinearConstraint(matrix, row_lo, np.inf),
               integrality=np.r_[np.ones(n), np.zeros(k)], bounds=Bounds(0.0, upper),
               options={"disp": False, "time_limit": float(time_limit), "mip_rel_gap": 0.0})
    seconds = time.perf_counter() - t0
    x = None if res.x is None else np.rint(res.x[:n]).astype(np.int64)
    bound = getattr(res, "mip_dual_bound", None)
    bound = float(bound) if bound is not None and np.isfinite(bound) else None
    status = {0: "optimal", 1: "time_limit"}.get(res.status, f"failed ({res.message})")
    return x, {"status": status, "optimal": res.status == 0, "bound": bound, "seconds": seconds}


def best_row_flips(n_rows: int, a: np.ndarray, b: np.ndarray, parity: np.ndarray, weight: np.ndarray,
                   time_limit: float = 10.0):
    """Choose one binary per row minimising the weight of unsatisfied parity edges.

    Parameters
    ----------
    n_rows : int
    a, b : (k,) int
        Meta-graph edges (rows; ``a == b`` allowed).
    parity : (k,) int
        Edge k is satisfied when ``x[a] ^ x[b] == parity``.
    weight : (k,) int
        Number of course edges behind each meta-edge.
    time_limit : float
        Seconds for the integer program.

    Returns
    -------
    x : (n_rows,) int64
        0 or 1 per row; the smallest row of each meta-graph component has 0.
    info : dict
        ``components``, ``solved_components``, ``mismatches`` (weight of
        unsatisfied edges), ``forced`` (of those, self-edges with parity 1),
        ``solver``: ``status`` (``"none"`` when every component was
        2-coloured without a mismatch, ``"reduced"`` when the exact
        reductions left nothing to solve, else the solver's ``"optimal"``,
        ``"time_limit"``, ...), ``objective`` and ``bound`` (mismatches over
        the solved components), ``core_rows``, ``core_edges`` (the program's
        size), ``seconds``.

    Notes
    -----
    Paper, Section 6: the meta-graph program. Components a breadth-first
    2-colouring satisfies need no solver; the others are shrunk by exact
    reductions (:func:`_reduce`) and the rest goes to HiGHS with one row per
    component fixed against the top/bottom symmetry.
    """
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    parity = np.asarray(parity, dtype=np.int64)
    weight = np.asarray(weight, dtype=np.int64)
    loop = a == b
    forced = int(weight[loop & (parity == 1)].sum())
    a, b, parity, weight = a[~loop], b[~loop], parity[~loop], weight[~loop]
    x, root = _colour(n_rows, a, b, parity)
    n_components = len(np.unique(root)) if n_rows else 0
    violated = (x[a] ^ x[b]) != parity
    solver = {"status": "none", "objective": None, "bound": None, "core_rows": 0, "core_edges": 0,
              "seconds": 0.0}
    bad_roots = np.unique(root[a[violated]])
    if len(bad_roots):
        sel = np.isin(root[a], bad_roots)
        core, steps, constant = _reduce(a[sel], b[sel], parity[sel], weight[sel])
        status, bound, seconds = "reduced", constant, 0.0
        core_nodes = np.zeros(0, dtype=np.int64)
        if core:
            ca, cb, cp, cw = (np.array(c, dtype=np.int64) for c in zip(*core))
            core_nodes, inverse = np.unique(np.r_[ca, cb], return_inverse=True)
            la, lb = inverse[:len(ca)], inverse[len(ca):]
            xc, core_root = _colour(len(core_nodes), la, lb, cp)
            if np.any((xc[la] ^ xc[lb]) != cp):
                xs, info = _solve(len(core_nodes), la, lb, cp, cw, np.unique(core_root), time_limit)
                status, seconds = info["status"], info["seconds"]
                bound = None if info["bound"] is None else constant + int(np.ceil(info["bound"] - 1e-6))
                if info["optimal"]:
                    xc = xs
                else:
                    # stopped early: the better of its incumbent and a local optimum
                    candidates = [_polish(c, la, lb, cp, cw) for c in (xc, xs) if c is not None]
                    xc = min(candidates, key=lambda c: int(cw[(c[la] ^ c[lb]) != cp].sum()))
                    log.warning("knitting directions: solver %s after %.1f s; using the best solution found",
                                status, seconds)
            else:
                bound = constant
            x[core_nodes] = xc
        _expand(x, steps)
        objective = int(weight[sel][(x[a[sel]] ^ x[b[sel]]) != parity[sel]].sum())
        solver = {"status": status, "objective": objective, "bound": bound, "core_rows": len(core_nodes),
                  "core_edges": len(core), "seconds": round(seconds, 4)}
    x = x ^ x[root]
    mismatches = int(weight[(x[a] ^ x[b]) != parity].sum()) + forced
    return x, {"components": n_components, "solved_components": len(bad_roots), "mismatches": mismatches,
               "forced": forced, "solver": solver}
