"""The garbage collector, told to run less often inside allocation-heavy Python loops.

The labelling's repairs build and drop hundreds of thousands of small lists
and tuples (triangles, labels, edge maps); none of them forms a reference
cycle, yet each 700 allocations start a collection of the youngest
generation, and every tenth of those the next one, which walks all the
objects the process holds. Building the repair's triangle table on the
bunny at 4,000 faces took 0.17 s with the default thresholds and 0.09 s
with the collector off, and the whole labelling took 11 % and 18 % less
with the first threshold at 100,000 (two alternating pairs of runs, same
labels).
"""

from __future__ import annotations

import gc
from contextlib import contextmanager

#: allocations between two collections of the youngest generation inside :func:`fewer_collections`
THRESHOLD = 100_000


@contextmanager
def fewer_collections(threshold: int = THRESHOLD):
    """Raise the collector's first threshold for the duration of the block (restored after)."""
    old = gc.get_threshold()
    gc.set_threshold(max(threshold, old[0]), *old[1:])
    try:
        yield
    finally:
        gc.set_threshold(*old)
