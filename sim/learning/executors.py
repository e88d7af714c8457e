"""Where evaluations run: local worker processes or a Dask cluster, behind one Executor interface
(`submit` returning `concurrent.futures.Future`s), so the learning code has a single path.

Ctrl-C belongs to the driver: a terminal sends SIGINT to the whole process group, and local workers ignore
it. A run that ends by an exception (Ctrl-C or an error) stops its executor at once with `shutdown(wait=False)`
(every unfinished future cancelled, local workers terminated): nobody will store what is still running.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import AbstractContextManager, contextmanager
from multiprocessing import resource_tracker

from ...core.errors import SettingsError

log = logging.getLogger(__name__)


def _worker_init(parent: int) -> None:
    """Worker initializer: Ctrl-C is the driver's to handle (a worker that died of it would be restarted, and
    print a traceback), and a worker whose driver died (even by kill -9) exits instead of lingering. A worker
    starts with SIGINT blocked (`_sigint_blocked`), so a Ctrl-C before this point is discarded, not fatal."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


@contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread and the threads it starts: processes spawned meanwhile inherit the mask
    through fork and exec (the stdlib starts its resource tracker the same way). A Ctrl-C meanwhile stays
    pending and is delivered when the mask is restored."""
    resource_tracker.ensure_running()  # starting, it would unblock SIGINT (SIG_UNBLOCK, not a restore)
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class LocalPool(Executor):
    """Worker processes that survive the death of one of them.

    A killed worker breaks a ProcessPoolExecutor and fails every pending future; here the pool is replaced
    and the affected tasks are submitted again, so a dead worker costs only its unfinished evaluations.
    Workers are fresh interpreters (spawn) with single-threaded numpy that ignore SIGINT.
    """

    def __init__(self, workers: int, retries: int = 3) -> None:
        for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(variable, "1")  # read by the workers' numpy when they start
        self.workers, self.retries = workers, retries
        self._lock = threading.Lock()  # guards the pool, the unfinished futures and their outcomes
        self._unfinished: set[Future] = set()
        self._stopped = False
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )

    def submit(self, fn, /, *args, **kwargs) -> Future:
        outer: Future = Future()
        with self._lock:
            if self._stopped:
                raise RuntimeError("cannot schedule new futures after shutdown")
            self._unfinished.add(outer)
        self._submit(outer, self.retries, fn, args, kwargs)
        return outer

    def _submit(self, outer: Future, retries: int, fn, args, kwargs) -> None:
        with self._lock, _sigint_blocked():  # workers are spawned here
            if self._stopped:  # a retry after shutdown(wait=False): outer is cancelled already
                return
            pool = self._pool
            inner = pool.submit(fn, *args, **kwargs)

        def done(inner: Future) -> None:
            error = None if inner.cancelled() else inner.exception()
            with self._lock:
                if self._stopped:
                    return
                retry = isinstance(error, BrokenProcessPool) and retries > 0
                if retry and self._pool is pool:  # the first to notice replaces the broken pool
                    log.warning("a worker process died (%s); restarting the workers", error)
                    pool.shutdown(wait=False, cancel_futures=True)
                    self._pool = self._new_pool()
                elif not retry:
                    self._unfinished.discard(outer)
                    if error is not None:
                        outer.set_exception(error)
                    else:
                        outer.set_result(inner.result())
            if retry:
                self._submit(outer, retries - 1, fn, args, kwargs)

        inner.add_done_callback(done)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """`wait=False` stops at once, as Dask's ClientExecutor does: every unfinished future is cancelled and
        the workers are terminated (an evaluation in flight is lost, not waited for)."""
        if wait:
            self._pool.shutdown(cancel_futures=cancel_futures)
            return
        with self._lock:
            self._stopped = True
            pool, unfinished, self._unfinished = self._pool, self._unfinished, set()
            for outer in unfinished:
                outer.cancel()
                outer.set_running_or_notify_cancel()  # wakes wait() and as_completed(), which cancel() does not
        processes = list((pool._processes or {}).values())  # ProcessPoolExecutor cannot terminate its workers
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()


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

    def shutdown(self, wait: bool = True, **options) -> None:
        """Options as the underlying executor takes them (Dask's ClientExecutor has no `cancel_futures`)."""
        self.executor.shutdown(wait, **options)


@contextmanager
def _stopped_on_exception(executor: Executor) -> Iterator[Executor]:
    """The executor, stopped at once if the run ends by an exception (Ctrl-C, an error): its unfinished
    evaluations would not be stored. A normal end shuts it down, waiting for whatever still runs."""
    try:
        yield executor
    except BaseException:
        executor.shutdown(wait=False)
        raise
    executor.shutdown()


@contextmanager
def dask_cluster(address: str, workers: int) -> Iterator[Executor]:
    """A Dask cluster: `local` starts a LocalCluster of `workers` single-threaded processes, anything else
    is a scheduler address such as tcp://scheduler:8786. The LocalCluster's threads, and so its worker
    processes, keep SIGINT blocked: Ctrl-C is the driver's."""
    from distributed import Client, LocalCluster

    if address == "local":
        with _sigint_blocked():
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        with (
            cluster,
            Client(cluster) as client,
            _stopped_on_exception(client.get_executor(pure=False)) as pool,
            _workers_quiet_on_exception(client),
        ):
            yield pool
    else:
        with Client(address) as client, _stopped_on_exception(client.get_executor(pure=False)) as pool:
            yield pool


@contextmanager
def _workers_quiet_on_exception(client) -> Iterator[None]:
    """A run that ends early (Ctrl-C, an error) closes the LocalCluster under its workers: their cancelled
    tasks and failed heartbeats are logged by Dask, with tracebacks, though nothing is wrong. Before the
    tasks are cancelled, the workers' Dask loggers are turned down to CRITICAL."""
    try:
        yield
    except BaseException:
        try:
            client.run(_quiet_dask_logs)
        except Exception:  # a worker already gone: nothing left to silence
            pass
        raise


def _quiet_dask_logs() -> None:
    import logging

    for name in list(logging.root.manager.loggerDict):
        if name.split(".")[0] == "distributed":
            logging.getLogger(name).setLevel(logging.CRITICAL)


def executor(workers: int, cluster: str | None) -> AbstractContextManager[Executor]:
    if workers < 1:
        raise SettingsError(f"--workers must be at least 1, got {workers}")
    return dask_cluster(cluster, workers) if cluster else _stopped_on_exception(LocalPool(workers))


def one_blas_thread() -> AbstractContextManager[object]:
    """The driver's BLAS on one thread: the cores belong to the workers (a threaded BLAS beside them made
    BO's proposals several times slower)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)
