"""Spreading a search's pieces over threads: the order, the nesting, the errors, the count."""

from __future__ import annotations

import threading

import pytest

from cornet.errors import CornetError
from cornet.threads import get_threads, run_beside, set_threads, share_cores, split, thread_map


@pytest.fixture
def threads():
    """Restores the thread count a test changes."""
    before = get_threads()
    yield set_threads
    set_threads(before)


@pytest.mark.parametrize("count", [1, 2, 3])
def test_thread_map_gives_each_items_result_in_the_items_order(threads, count):
    threads(count)
    assert thread_map(lambda x: x * x, range(20)) == [x * x for x in range(20)]
    assert thread_map(lambda x: x, []) == []


def test_the_pieces_run_in_more_than_one_thread_when_two_are_asked_for(threads):
    threads(2)
    seen, both_started = set(), threading.Barrier(2, timeout=10)

    def piece(_):
        seen.add(threading.get_ident())
        both_started.wait()  # would time out (BrokenBarrierError) if the pieces ran one after another

    thread_map(piece, range(2))
    assert len(seen) == 2


def test_a_piece_that_maps_again_runs_its_own_pieces_without_waiting_on_the_pool(threads):
    threads(2)
    nested = thread_map(lambda x: sum(thread_map(lambda y: x * y, range(5))), range(6))
    assert nested == [x * 10 for x in range(6)]


def test_an_error_in_a_piece_reaches_the_caller(threads):
    threads(2)

    def piece(x):
        if x == 3:
            raise ValueError("piece 3")
        return x

    with pytest.raises(ValueError, match="piece 3"):
        thread_map(piece, range(8))
    assert thread_map(lambda x: x, range(4)) == [0, 1, 2, 3]  # the pool still works


@pytest.mark.parametrize("count", [1, 2])
def test_work_started_beside_the_caller_gives_its_result_or_its_error(threads, count):
    threads(count)
    assert run_beside(lambda: 41 + 1).result() == 42
    failing = run_beside(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        failing.result()


def test_a_map_goes_on_in_the_callers_thread_while_the_pools_is_busy_beside_it(threads):
    threads(2)
    release = threading.Event()
    beside = run_beside(lambda: release.wait(10))
    caller = threading.get_ident()
    ran_in = thread_map(lambda _: threading.get_ident(), range(5))  # would wait 10 s for the pool's thread
    release.set()
    assert ran_in == [caller] * 5 and beside.result() is True


@pytest.mark.parametrize(("count", "parts"), [(10, 3), (2, 4), (7, 1), (0, 2), (100, 4)])
def test_split_covers_every_index_once_in_near_equal_runs(count, parts):
    slices = split(count, parts)
    covered = [k for s in slices for k in range(count)[s]]
    assert covered == list(range(count))
    lengths = [s.stop - s.start for s in slices]
    assert all(length > 0 for length in lengths) and (not lengths or max(lengths) - min(lengths) <= 1)
    assert len(slices) == min(count, parts)


def test_a_thread_count_below_one_is_refused_and_processes_share_the_cores(threads):
    with pytest.raises(CornetError, match="at least 1"):
        set_threads(0)
    share_cores(10_000)
    assert get_threads() == 1
