"""Threads of the simulator's array work: the synthesis NUFFTs and exponentials, the hardware chain,
the range-Doppler FFTs, the truth's window kernels, the truth and thermal noise computed beside the
synthesis, a store's digests and the camera's sRGB encoding.

One setting, :func:`synthesis_threads`, and one pool per process. Every use splits work whose
elements do not depend on each other (disjoint blocks of one output, or whole computations that share
nothing), so no array depends on the thread count; with one thread (a campaign's Ray task) nothing
runs on another thread. Below every other radar module, so each may ask for it without an import circle.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

__all__ = ["THREADS_ENV", "beside", "in_blocks", "synthesis_threads"]

T = TypeVar("T")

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


_POOL: tuple[int, int, ThreadPoolExecutor] | None = None  # (pid, workers, pool): one pool per process
_LOCAL = threading.local()  # .worker: True on the pool's own threads


def _mark_worker() -> None:
    _LOCAL.worker = True


def _pool(workers: int) -> ThreadPoolExecutor:
    """A thread pool of ``workers`` threads, made again in a forked child (its parent's threads are not there)."""
    global _POOL
    if _POOL is None or _POOL[0] != os.getpid() or _POOL[1] != workers:
        if _POOL is not None and _POOL[0] == os.getpid():
            _POOL[2].shutdown(wait=False)
        _POOL = (os.getpid(), workers, ThreadPoolExecutor(max_workers=workers, thread_name_prefix="simtest-radar",
                                                          initializer=_mark_worker))
    return _POOL[2]


def _threads(threads: int | None) -> int:
    """``threads``, or :func:`synthesis_threads`."""
    return synthesis_threads() if threads is None else max(1, int(threads))


def in_blocks(fn: Callable[[int, int], object], n: int, block: int, threads: int | None = None) -> None:
    """Call ``fn(start, stop)`` for the blocks [0, block), [block, 2 block), ... of ``range(n)``.

    On up to ``threads`` threads (default :func:`synthesis_threads`), this one included, which take the
    blocks in turn; in this thread alone with one thread or one block. For work that numpy does without
    the GIL, block by block into disjoint parts of one output: each block's arithmetic is the same
    whoever runs it, so the result does not depend on the thread count. Pool threads busy with other
    work (a :func:`beside` task, or another caller's blocks) are not waited for: this thread takes the
    blocks they do not start, so a call from a pool thread cannot deadlock. The first exception of a
    block is raised here, after every started block ended.
    """
    if n <= 0:
        return
    block = max(1, int(block))
    starts = range(0, n, block)
    threads = _threads(threads)
    if threads == 1 or len(starts) == 1:
        for s in starts:
            fn(s, min(s + block, n))
        return
    queue = iter(starts)
    lock = threading.Lock()

    def drain() -> None:
        while True:
            with lock:
                s = next(queue, None)
            if s is None:
                return
            fn(s, min(s + block, n))

    helpers = [_pool(threads).submit(drain) for _ in range(min(threads, len(starts)) - 1)]
    error = None
    try:
        drain()
    except BaseException as e:  # noqa: BLE001 - re-raised below, once the helpers are done
        error = e
        with lock:  # the helpers take no new block
            for _ in queue:
                pass
    for f in helpers:
        if f.cancel():  # a helper that had not started (its thread busy with other work) has nothing left
            continue
        e = f.exception()
        error = error or e
    if error is not None:
        raise error


def beside(fn: Callable[[], T], threads: int | None = None) -> Callable[[], T]:
    """Start ``fn()`` on a pool thread when ``threads`` (default :func:`synthesis_threads`) is above 1, else
    run it now; returns a function that waits for ``fn``'s result and returns it (or raises its exception).

    For a computation that shares nothing with what this thread does meanwhile: its result is the
    same either way. Called on a pool thread it runs ``fn`` there and then (a pool thread that waited
    for another could wait for ever).
    """
    if _threads(threads) == 1 or getattr(_LOCAL, "worker", False):
        value = fn()
        return lambda: value
    future = _pool(_threads(threads)).submit(fn)
    return future.result
