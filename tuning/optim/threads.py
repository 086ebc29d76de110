"""Independent compiled programs, a thread each.

A scan over a small batch runs on one thread of a CPU (its steps are sequential), so a 2-core
machine sits half idle while one estimator of ``lae-tune compare`` is tuned.  Compiling and
running release the GIL: programs started from separate threads run at once, with the same
results as one after another (each is the same pure function of its inputs).  Large batches
(the tuning's searches and Ka grid) already keep every core busy: threads do not speed them up
(measured: the default ``lae-tune tune`` 72-75 s either way).
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor


def thread_count(workers: int | None = None) -> int:
    """Threads to use: ``workers``, or one per CPU core.

    Parameters
    ----------
    workers : int, optional
        Requested count, an integer >= 1.

    Returns
    -------
    int
    """
    if workers is None:
        return os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    return workers


def thread_map(fn, items, workers: int | None = None) -> list:
    """``[fn(x) for x in items]``, computed ``thread_count(workers)`` at a time, in order.

    Parameters
    ----------
    fn : callable
        Function of one item.
    items : iterable
    workers : int, optional
        Threads (default: one per core).

    Returns
    -------
    list
    """
    items = list(items)
    if not items:
        return []
    count = min(thread_count(workers), len(items))
    if count == 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=count) as pool:
        return list(pool.map(fn, items))

