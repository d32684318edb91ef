"""Timing helpers shared by the bench scripts (imported as ``bench.timing``, the repository
root on ``sys.path``)."""

from __future__ import annotations

import time


def best_of(fn, repeat=3, clock=time.perf_counter):
    """Least time of ``repeat`` calls of ``fn()``, in seconds of ``clock``.

    Parameters
    ----------
    fn : callable
        Called with no arguments; its result is discarded.
    repeat : int
        Number of calls (at least 1).
    clock : callable
        Returns a time in seconds: ``time.perf_counter`` (wall, the default) or
        ``time.process_time`` (CPU of this process, for a shared machine).

    Returns
    -------
    float
        The shortest of the ``repeat`` durations, s.
    """
    times = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return min(times)
