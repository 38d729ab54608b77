"""Threads of the radar's batched transforms (the synthesis NUFFTs, the hardware chain's FFTs).

Below every other radar module, so each may ask for it without an import circle.
"""

from __future__ import annotations

import os

__all__ = ["THREADS_ENV", "synthesis_threads"]

THREADS_ENV = "SIMTEST_THREADS"  # threads of the synthesis NUFFTs (:func:`synthesis_threads`)


def synthesis_threads() -> int:
    """Threads of the synthesis NUFFTs: ``$SIMTEST_THREADS``, else ``$OMP_NUM_THREADS`` (which Ray sets to a
    task's CPUs, 1 in a campaign worker), else the cores this process may run on.

    The cube does not depend on it: FINUFFT spreads every transform of a batch on one thread and the
    threads share out the C channels, so 1, 2 or more threads give the same bits
    (``tests/test_synthesis.py``).
    """
    for name in (THREADS_ENV, "OMP_NUM_THREADS"):
        v = os.environ.get(name, "").strip()
        if v.isdigit() and int(v) >= 1:
            return int(v)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
