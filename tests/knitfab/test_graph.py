"""knitfab.graph against brute force on random graphs."""

from __future__ import annotations

import numpy as np
import pytest

from knitfab.graph import bfs_forest, connected_components, csr, gather_rows


def _components_by_search(n, i, j):
    neighbours = [[] for _ in range(n)]
    for a, b in zip(i.tolist(), j.tolist()):
        neighbours[a].append(b)
        neighbours[b].append(a)
    label = [-1] * n
    count = 0
    for start in range(n):
        if label[start] >= 0:
            continue
        stack = [start]
        label[start] = count
        while stack:
            v = stack.pop()
            for w in neighbours[v]:
                if label[w] < 0:
                    label[w] = count
                    stack.append(w)
        count += 1
    return count, np.array(label)


@pytest.mark.parametrize("seed", range(5))
def test_connected_components_match_a_search(seed):
    rng = np.random.default_rng(seed)
    n = 300
    m = rng.integers(50, 400)
    i, j = rng.integers(0, n, m), rng.integers(0, n, m)
    count, label = connected_components(n, i, j)
    ref_count, ref = _components_by_search(n, i, j)
    assert count == ref_count
    # same partition, numbered by smallest member
    assert np.array_equal(label[i], label[j])
    for c in range(count):
        assert len(np.unique(ref[label == c])) == 1
    firsts = [np.flatnonzero(label == c)[0] for c in range(count)]
    assert firsts == sorted(firsts)


def test_connected_components_without_edges():
    count, label = connected_components(4, np.zeros(0, int), np.zeros(0, int))
    assert count == 4 and label.tolist() == [0, 1, 2, 3]


def test_csr_and_gather_rows():
    rows = np.array([2, 0, 2, 1, 0])
    cols = np.array([5, 6, 7, 8, 9])
    indptr, indices, (data,) = csr(3, rows, cols, np.arange(5))
    assert indptr.tolist() == [0, 2, 3, 5]
    assert indices.tolist() == [6, 9, 8, 5, 7]
    assert data.tolist() == [1, 4, 3, 0, 2]
    owner, col, entry = gather_rows(indptr, indices, np.array([2, 0]))
    assert owner.tolist() == [0, 0, 1, 1] and col.tolist() == [5, 7, 6, 9]
    assert indices[entry].tolist() == col.tolist()


def test_bfs_forest_spans_each_component_with_tree_edges():
    rng = np.random.default_rng(7)
    n, m = 200, 260
    i, j = rng.integers(0, n, m), rng.integers(0, n, m)
    indptr, indices, _ = csr(n, np.r_[i, j], np.r_[j, i])
    parent, entry = bfs_forest(n, indptr, indices)
    _, label = connected_components(n, i, j)
    roots = np.flatnonzero(parent == np.arange(n))
    assert len(roots) == len(np.unique(label))  # one root per component
    child = np.flatnonzero(parent != np.arange(n))
    assert np.array_equal(indices[entry[child]], child)  # the entry is the edge parent -> child
    assert np.array_equal(label[parent], label)
    # following parents reaches the root without cycles
    anc = parent.copy()
    for _ in range(n):
        anc = parent[anc]
    assert np.all(parent[anc] == anc)


def test_cycle_closing_edges_leave_a_spanning_forest():
    from knitfab.graph import cycle_closing_edges

    # a square with a diagonal, plus a separate triangle and an isolated node: two independent cycles
    # in the square, one in the triangle
    i = np.array([0, 1, 2, 3, 0, 4, 5, 6])
    j = np.array([1, 2, 3, 0, 2, 5, 6, 4])
    closing = cycle_closing_edges(8, i, j)
    assert closing == [3, 4, 7]
    keep = np.setdiff1d(np.arange(len(i)), closing)
    n, _ = connected_components(8, i[keep], j[keep])
    assert n == 8 - len(keep)            # the edges kept are a forest: each joins two components
    assert cycle_closing_edges(3, [], []) == []
