"""A function mapped over items on forked worker processes, the results in the items' order.

The analysis of a study (one run's tables, one figure) is independent from item to item, so
`vibro study --jobs N` spreads it over N processes. They are forked: the function may be a closure
over the study's tables (a figure's builder), which a spawned process could not be sent. Without
fork (or with one job, or one item) the map runs here, in order, with the same results."""
from __future__ import annotations

import multiprocessing as mp

_FN = None
_ITEMS: list = []


def _call(i):
    return _FN(_ITEMS[i])      # the forked process has the function and the items already


def forked_map(fn, items, jobs: int = 1) -> list:
    """[fn(x) for x in items], on min(jobs, len(items)) forked processes when jobs > 1. An
    exception in fn is raised here, as in the loop."""
    global _FN, _ITEMS
    items = list(items)
    if jobs <= 1 or len(items) < 2 or "fork" not in mp.get_all_start_methods():
        return [fn(x) for x in items]
    _FN, _ITEMS = fn, items
    try:
        with mp.get_context("fork").Pool(min(jobs, len(items))) as pool:
            return pool.map(_call, range(len(items)), chunksize=1)
    finally:
        _FN, _ITEMS = None, []
