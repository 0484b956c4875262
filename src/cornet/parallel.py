"""Long work as independent tasks: here, in a process pool, or on a Ray cluster.

Synthesis and evaluation are each a list of independent tasks (scenes; images) run by
workers that first load what every task needs (models, renderer, detector). :func:`run_tasks`
runs them in this process, in a pool of spawned processes (``--workers``), or in Ray actors,
one CPU each, anywhere in a cluster (``--ray``), and yields the results as they come. The
tasks, their seeds and what the caller writes do not change, so the outputs are the same.

Every node must see the paths the tasks name (the models and output folder of ``synth``,
the dataset of ``eval``): one machine, or a shared filesystem. Ray is an optional extra
(``pip install 'cornet[ray]'``).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import socket
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from cornet.errors import CornetError
from cornet.threads import set_threads, share_cores


def _ray():
    try:
        import ray
    except ImportError:
        raise CornetError("--ray needs the optional extra: pip install 'cornet[ray]'") from None
    return ray


def connect(address: str) -> int:
    """Join the Ray cluster at ``address`` ("auto": the one this machine belongs to; "local":
    start one here), unless this process has already; returns the cluster's CPU count."""
    ray = _ray()
    if not ray.is_initialized():
        if address not in ("auto", "local"):
            _check_reachable(address)
        try:
            if address == "local":
                ray.init(include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        except ConnectionError as error:
            raise CornetError(f"--ray {address}: no Ray cluster to join ({error}); start one with `ray start --head`, "
                              "or pass --ray local") from None  # fmt: skip
    return int(ray.cluster_resources().get("CPU", 1))


def _check_reachable(address: str, seconds: float = 5.0) -> None:
    """Ray retries an address that nobody answers for minutes; a plain TCP connection tells at once."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=seconds).close()
    except ValueError:
        raise CornetError(f"--ray {address}: not an address; give HOST:PORT, auto or local") from None
    except OSError as error:
        raise CornetError(f"--ray {address}: nothing answers there ({error}); is the Ray head running?") from None


class _Worker:
    """A Ray actor that runs ``initializer(*initargs)`` once, then tasks, as a pool process does."""

    def __init__(self, initializer: Callable, initargs: tuple) -> None:
        set_threads(1)  # an actor holds one CPU
        initializer(*initargs)

    def run(self, function: Callable, task: Any) -> Any:
        return function(task)


def map_unordered(
    address: str,
    initializer: Callable,
    initargs: tuple,
    function: Callable,
    tasks: Iterable,
    workers: int | None = None,
) -> Iterator:
    """``multiprocessing.Pool(workers, initializer, initargs).imap_unordered(function, tasks)``
    on Ray: ``workers`` actors (default: one per CPU of the cluster). The functions must be
    importable on every node (module-level functions of an installed cornet)."""
    ray = _ray()
    from ray.util import ActorPool

    cpus = connect(address)
    tasks = list(tasks)
    count = max(1, min(workers or cpus, len(tasks) or 1))
    actor = ray.remote(num_cpus=1)(_Worker)
    pool = ActorPool([actor.remote(initializer, initargs) for _ in range(count)])
    yield from pool.map_unordered(lambda worker, task: worker.run.remote(function, task), tasks)


def run_tasks(
    function: Callable,
    tasks: Iterable,
    initializer: Callable,
    initargs: tuple,
    workers: int | None = 2,
    ray: str | None = None,
) -> Iterator:
    """``function(task)`` for every task, in the order they finish, each worker having run
    ``initializer(*initargs)`` first: on the Ray cluster ``ray`` (``workers`` actors, default
    one per CPU), else in ``workers`` spawned processes (a GL context must not cross a fork),
    else (``workers`` ≤ 1) here."""
    if ray:
        yield from map_unordered(ray, initializer, initargs, function, tasks, workers)
        return
    workers = 2 if workers is None else workers
    if workers <= 1:
        initializer(*initargs)
        for task in tasks:
            yield function(task)
        return
    with spawn_pool(workers, initializer, initargs) as pool:
        yield from pool.imap_unordered(function, tasks)


@contextlib.contextmanager
def _stopped_by_sigterm() -> Iterator[None]:
    """SIGTERM, while inside, raises SystemExit(143) as Ctrl-C raises KeyboardInterrupt: the
    pool's ``with`` then terminates its workers. Left to the default action, SIGTERM ends this
    process alone and the workers search on at full CPU until they next report. Each result
    already recorded stays, so the run resumes."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers belong to the main thread
        return

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def spawn_pool(workers: int, initializer: Callable | None = None, initargs: tuple = ()):
    """``with multiprocessing.Pool(workers, initializer, initargs) as pool`` of spawned
    processes (a GL context must not cross a fork), each searching poses with its share of the
    cores' threads (``cornet.threads.share_cores``): ``workers`` processes of two threads each
    on two cores would contend. A SIGTERM while it is open terminates the workers too."""
    context = multiprocessing.get_context("spawn")
    with _stopped_by_sigterm(), context.Pool(
        workers, initializer=_init_sharing_cores, initargs=(workers, initializer, *initargs)
    ) as pool:
        yield pool


def _init_sharing_cores(processes: int, initializer: Callable | None, *initargs) -> None:
    share_cores(processes)
    if initializer is not None:
        initializer(*initargs)
