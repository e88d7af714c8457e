"""Where evaluations run: local worker processes or a Dask cluster, behind one Executor interface
(`submit` returning `concurrent.futures.Future`s), so the learning code has a single path."""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

from ...core.errors import SettingsError

log = logging.getLogger(__name__)


def _exit_with_parent(parent: int) -> None:
    """Worker initializer: a worker whose driver died (even by kill -9) exits instead of lingering."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


class LocalPool(Executor):
    """Worker processes that survive the death of one of them.

    A killed worker breaks a ProcessPoolExecutor and fails every pending future; here the pool is replaced
    and the affected tasks are submitted again, so a dead worker costs only its unfinished evaluations.
    Workers are fresh interpreters (spawn) with single-threaded numpy.
    """

    def __init__(self, workers: int, retries: int = 3) -> None:
        for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(variable, "1")  # read by the workers' numpy when they start
        self.workers, self.retries = workers, retries
        self._lock = threading.Lock()
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=_exit_with_parent, initargs=(os.getpid(),),
        )

    def submit(self, fn, /, *args, **kwargs) -> Future:
        outer: Future = Future()
        self._submit(outer, self.retries, fn, args, kwargs)
        return outer

    def _submit(self, outer: Future, retries: int, fn, args, kwargs) -> None:
        with self._lock:
            pool = self._pool
            inner = pool.submit(fn, *args, **kwargs)

        def done(inner: Future) -> None:
            error = inner.exception()
            if isinstance(error, BrokenProcessPool) and retries > 0:
                with self._lock:
                    if self._pool is pool:  # the first to notice replaces the broken pool
                        log.warning("a worker process died (%s); restarting the workers", error)
                        pool.shutdown(wait=False, cancel_futures=True)
                        self._pool = self._new_pool()
                self._submit(outer, retries - 1, fn, args, kwargs)
            elif error is not None:
                outer.set_exception(error)
            else:
                outer.set_result(inner.result())

        inner.add_done_callback(done)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._pool.shutdown(wait=wait, cancel_futures=cancel_futures)


class FairShare(Executor):
    """At most `slots` tasks in the underlying executor at once; `submit` waits for a free slot.

    Runs of an experiment share one executor. Its queue is first-in first-out, so a learner that submits one
    evaluation at a time (BO) would wait behind whole batches of the others; with a slot per worker, every
    run's next evaluation competes for the next free worker instead.
    """

    def __init__(self, executor: Executor, slots: int) -> None:
        self.executor = executor
        self._slots = threading.BoundedSemaphore(slots)

    def submit(self, fn, /, *args, **kwargs) -> Future:
        self._slots.acquire()
        try:
            future = self.executor.submit(fn, *args, **kwargs)
        except BaseException:
            self._slots.release()
            raise
        future.add_done_callback(lambda _: self._slots.release())
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self.executor.shutdown(wait=wait, cancel_futures=cancel_futures)


@contextmanager
def local_processes(workers: int) -> Iterator[Executor]:
    pool = LocalPool(workers)
    try:
        yield pool
    finally:
        pool.shutdown()


@contextmanager
def dask_cluster(address: str, workers: int) -> Iterator[Executor]:
    """A Dask cluster: `local` starts a LocalCluster of `workers` single-threaded processes, anything else
    is a scheduler address such as tcp://scheduler:8786."""
    from distributed import Client, LocalCluster

    if address == "local":
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, Client(cluster) as client:
            yield client.get_executor(pure=False)
    else:
        with Client(address) as client:
            yield client.get_executor(pure=False)


def executor(workers: int, cluster: str | None):
    if workers < 1:
        raise SettingsError(f"--workers must be at least 1, got {workers}")
    return dask_cluster(cluster, workers) if cluster else local_processes(workers)
