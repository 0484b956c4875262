"""One search's independent pieces run on several cores, in threads of this process.

NumPy and OpenCV release the GIL in their loops, so the pieces of one pose search (chunks
of hypotheses to match, the two pools' refinements, the poses refined against the image)
run side by side in threads: no copies, no start-up, one OpenGL context (the renderer stays
on the calling thread). Each piece writes only its own results and they are gathered in
order, so the outcome does not depend on the number of threads.

A piece that asks for threads itself (a match inside a pool's refinement) runs its own
pieces in its thread, one after another: the pool is never waited on from inside it.
"""

from __future__ import annotations

import itertools
import os
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

from cornet.errors import CornetError

Item = TypeVar("Item")
Result = TypeVar("Result")

_MOST_DEFAULT = 4  # beyond a few threads the pieces of one search are too small to gain

_cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
_count = max(1, min(_MOST_DEFAULT, _cores))
_executor: ThreadPoolExecutor | None = None
_inside = threading.local()


def set_threads(count: int) -> None:
    """Use ``count`` threads for one search's pieces from now on (1: none besides the caller);
    e.g. the cores / the processes sharing them, in an evaluation that runs several."""
    global _count, _executor
    if count < 1:
        raise CornetError(f"threads must be at least 1, got {count}")
    if count != _count and _executor is not None:
        _executor.shutdown(wait=True)
        _executor = None
    _count = count


def share_cores(processes: int) -> None:
    """:func:`set_threads` to this machine's cores / ``processes``, at least 1: for one of
    ``processes`` processes that search side by side (an evaluation's, a benchmark's)."""
    set_threads(max(1, _cores // max(1, processes)))


def get_threads() -> int:
    """The threads a search's pieces are spread over (:func:`set_threads`)."""
    return _count


def _run_marked(function: Callable[..., Result], *args) -> Result:
    was = getattr(_inside, "active", False)
    _inside.active = True
    try:
        return function(*args)
    finally:
        _inside.active = was


def _pool() -> ThreadPoolExecutor | None:
    """The pool's threads, or None where pieces run in the caller's (one thread, or inside a piece)."""
    global _executor
    if _count == 1 or getattr(_inside, "active", False):
        return None
    if _executor is None:
        _executor = ThreadPoolExecutor(max_workers=_count - 1, thread_name_prefix="cornet")
    return _executor


def thread_map(function: Callable[[Item], Result], items: Iterable[Item]) -> list[Result]:
    """``[function(item) for item in items]``, the items shared among the caller and
    :func:`get_threads` − 1 threads of the pool, each taking the next item left; a pool thread
    busy elsewhere (:func:`run_beside`) leaves the items to the others."""
    items = list(items)
    pool = _pool() if len(items) > 1 else None
    if pool is None:
        return [function(item) for item in items]
    results: list = [None] * len(items)
    left = iter(range(len(items)))
    lock = threading.Lock()

    def take_turns() -> None:
        while True:
            with lock:
                k = next(left, None)
            if k is None:
                return
            results[k] = function(items[k])

    helpers = [pool.submit(_run_marked, take_turns) for _ in range(min(_count, len(items)) - 1)]
    try:
        _run_marked(take_turns)
    finally:
        for helper in helpers:  # one that has not started would find nothing left
            if not helper.cancel():
                helper.result()
    return results


def run_beside(function: Callable[[], Result]) -> Future:
    """Start ``function()`` in a thread of the pool and return its future, while the caller
    goes on (e.g. with the renderer, which stays on its thread); with one thread, or from
    inside a piece, it runs here and now."""
    pool = _pool()
    if pool is not None:
        return pool.submit(_run_marked, function)
    done: Future = Future()
    try:
        done.set_result(function())
    except Exception as error:  # the caller meets it at .result(), as from a thread
        done.set_exception(error)
    return done


def split(count: int, parts: int | None = None) -> list[slice]:
    """``count`` items as at most ``parts`` (default :func:`get_threads`) contiguous slices of
    near-equal length, none empty."""
    parts = min(get_threads() if parts is None else parts, count)
    if parts <= 1:
        return [slice(0, count)] if count else []
    bounds = [round(k * count / parts) for k in range(parts + 1)]
    return [slice(a, b) for a, b in itertools.pairwise(bounds)]
