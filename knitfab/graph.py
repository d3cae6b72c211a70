"""Graph kernels in plain numpy.

scipy.sparse.csgraph costs about 0.3 s to import (it pulls in scipy's
sparse linear algebra); the command line starts a remesh in well under a
second, so the few graph algorithms the stages need live here.
"""

from __future__ import annotations

import numpy as np


def connected_components(n: int, i: np.ndarray, j: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of an undirected graph.

    Parameters
    ----------
    n : int
        Number of nodes.
    i, j : (k,) int
        Edge endpoints.

    Returns
    -------
    count : int
    label : (n,) int64
        Component of each node, numbered 0..count-1 in order of their smallest node.

    Notes
    -----
    Min-label hooking with pointer jumping (Shiloach-Vishkin): each round
    hooks every root onto the smallest neighbouring label, then compresses
    paths; O(log n) rounds on typical meshes.
    """
    label = np.arange(n, dtype=np.int64)
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    if len(i) == 0:
        return n, label
    while True:
        li, lj = label[i], label[j]
        differ = li != lj
        if not differ.any():
            break
        li, lj = li[differ], lj[differ]
        lo, hi = np.minimum(li, lj), np.maximum(li, lj)
        np.minimum.at(label, hi, lo)
        while True:
            nxt = label[label]
            if np.array_equal(nxt, label):
                break
            label = nxt
        i, j = i[differ], j[differ]
    uniq, compact = np.unique(label, return_inverse=True)
    return len(uniq), compact.astype(np.int64)


def csr(n: int, rows: np.ndarray, cols: np.ndarray, *data: np.ndarray):
    """Compressed rows of a directed edge list.

    Returns
    -------
    indptr : (n + 1,) int64
    indices : (k,) int64
        Column of each entry, grouped by row (stable order within a row).
    data : tuple of (k,) arrays
        ``data`` reordered the same way.
    """
    rows = np.asarray(rows, dtype=np.int64)
    order = np.argsort(rows, kind="stable")
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return indptr, np.asarray(cols, dtype=np.int64)[order], tuple(np.asarray(d)[order] for d in data)


def gather_rows(indptr: np.ndarray, indices: np.ndarray, rows: np.ndarray):
    """All entries of the given rows: (owner position in ``rows``, column, entry index)."""
    start = indptr[rows]
    count = indptr[rows + 1] - start
    owner = np.repeat(np.arange(len(rows)), count)
    entry = np.repeat(start - np.cumsum(count) + count, count) + np.arange(count.sum())
    return owner, indices[entry], entry


def bfs_forest(n: int, indptr: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Breadth-first spanning forest, frontier by frontier.

    Returns
    -------
    parent : (n,) int64
        Parent of each node (a root is its own parent).
    parent_entry : (n,) int64
        Index into ``indices`` of the edge parent -> node (-1 at roots).
    """
    parent = np.full(n, -1, dtype=np.int64)
    parent_entry = np.full(n, -1, dtype=np.int64)
    for root in range(n):
        if parent[root] >= 0:
            continue
        parent[root] = root
        frontier = np.array([root], dtype=np.int64)
        while len(frontier):
            owner, nb, entry = gather_rows(indptr, indices, frontier)
            fresh = parent[nb] < 0
            nb, entry, src = nb[fresh], entry[fresh], frontier[owner[fresh]]
            nb, first = np.unique(nb, return_index=True)
            parent[nb] = src[first]
            parent_entry[nb] = entry[first]
            frontier = nb
    return parent, parent_entry


def cycle_closing_edges(n: int, i, j) -> list[int]:
    """Edges that close a cycle with the edges before them (union-find, in the given order).

    The other edges form a spanning forest of the ``n`` nodes; each returned
    edge closes one independent cycle with it.
    """
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    closing = []
    for e, (u, v) in enumerate(zip(np.asarray(i).tolist(), np.asarray(j).tolist())):
        a, b = find(u), find(v)
        if a == b:
            closing.append(e)
        else:
            parent[a] = b
    return closing
