"""Where a sweep's runs execute: in this process, on a local process pool, or on a Dask cluster.

Every executor takes one picklable task and a list of jobs and yields each job's outcome as it
completes (completion order). Closing the iterator early (an interrupt, an error in the caller)
cancels the jobs that have not started and releases the workers. The task itself never raises for
a failed run: it returns the error in its outcome, so one bad run never stops the others. A run
whose worker process dies (a crash in native code, an out-of-memory kill) becomes the outcome
``task.crashed(run, error)`` instead of ending the sweep. Pool workers end as soon as the sweep
process dies (even by SIGKILL), so none outlives it to write next to a resumed sweep.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from pa_compare.core.validation import check_positive, check_positive_int

#: A job: the run to execute and whether its episode log is shipped back to the parent.
Job = tuple[Any, bool]
Task = Callable[[Any, bool], Any]

DASK_EXTRA_HINT = "install the Dask extra: pip install -e '.[dask]'"


class Executor(Protocol):
    """Runs jobs somewhere and yields their outcomes as they complete."""

    #: How many runs execute at the same time (for the time-left estimate).
    worker_count: int

    def outcomes(self, task: Task, jobs: Sequence[Job]) -> Iterator[Any]: ...

    def close(self) -> None: ...


class InProcessExecutor:
    """One run after the other in this process: no pickling, breakpoints and tracebacks work."""

    worker_count = 1

    def outcomes(self, task: Task, jobs: Sequence[Job]) -> Iterator[Any]:
        for run, ship_log in jobs:
            yield task(run, ship_log)

    def close(self) -> None:
        pass


class ProcessPoolSweepExecutor:
    """A ``concurrent.futures`` process pool with the ``spawn`` start method.

    ``spawn`` (not ``fork``): each worker starts a clean interpreter, so no numba thread pool,
    Rerun stream or open file of the parent is duplicated into it (docs/design.md, "Recording").
    """

    def __init__(self, workers: int) -> None:
        check_positive_int("workers", workers)
        self.worker_count = workers
        self._pool: ProcessPoolExecutor | None = None

    def outcomes(self, task: Task, jobs: Sequence[Job]) -> Iterator[Any]:
        """Keeps at most two jobs per worker in flight, so that a worker that dies takes few with it.

        A dead worker breaks the whole pool and every job in flight. Those jobs are then re-run one
        at a time in a fresh pool: the one that breaks it alone is the culprit and becomes
        ``task.crashed(run, error)``; the others give their normal outcomes; then the sweep goes on.
        """
        queue: deque[Job] = deque(jobs)
        in_flight: dict[Future, Job] = {}
        finished = False
        self._pool = self._new_pool()
        try:
            while queue or in_flight:
                broken = False
                while queue and len(in_flight) < 2 * self.worker_count:
                    run, ship_log = job = queue.popleft()
                    try:
                        in_flight[self._pool.submit(task, run, ship_log)] = job
                    except BrokenProcessPool:  # a worker died since the last wait
                        queue.appendleft(job)
                        broken = True
                        break
                if not broken:
                    done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                    for future in done:
                        if isinstance(future.exception(), BrokenProcessPool):
                            broken = True  # stays in flight: re-run with the other suspects below
                            continue
                        del in_flight[future]
                        yield future.result()
                if broken:
                    # A broken pool fails every future in flight; wait until it has, keep what had
                    # finished, and re-run the rest one at a time.
                    wait(in_flight)
                    suspects = []
                    for future, job in in_flight.items():
                        if isinstance(future.exception(), BrokenProcessPool):
                            suspects.append(job)
                        else:
                            yield future.result()
                    in_flight.clear()
                    yield from self._isolate(task, suspects)
            finished = True
        finally:
            for future in in_flight:
                future.cancel()
            self._shut_down(stop_running=not finished)

    def _isolate(self, task: Task, suspects: list[Job]) -> Iterator[Any]:
        """Run each suspect of a broken pool alone, in a fresh pool, and name the one that kills it."""
        for run, ship_log in suspects:
            self._shut_down(stop_running=True)
            self._pool = self._new_pool()
            future = self._pool.submit(task, run, ship_log)
            try:
                yield future.result()
            except BrokenProcessPool as error:
                crashed = getattr(task, "crashed", None)
                if crashed is None:
                    raise
                yield crashed(run, error)
        self._shut_down(stop_running=True)
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            self.worker_count, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker
        )

    def close(self) -> None:
        self._shut_down(stop_running=True)

    def _shut_down(self, stop_running: bool) -> None:
        """Release the pool; ``stop_running`` terminates episodes still running instead of waiting."""
        if self._pool is None:
            return
        pool, self._pool = self._pool, None
        # shutdown() forgets the processes, so take them first; the private attribute is the only
        # handle on them before Python 3.14's terminate_workers().
        processes = list((pool._processes or {}).values())
        pool.shutdown(wait=not stop_running, cancel_futures=True)
        if stop_running:
            for process in processes:
                if process.is_alive():
                    process.terminate()
            for process in processes:
                process.join(timeout=5.0)
                if process.is_alive():  # SIGTERM not honoured in time (e.g. still starting up)
                    process.kill()
                    process.join(timeout=5.0)


#: The exit status of a pool worker that ends because its sweep process died.
ORPHANED_WORKER_EXIT = 70


def _init_worker() -> None:
    """Set up a pool worker: leave Ctrl-C to the parent, and die with the parent.

    Ctrl-C: the parent cancels the sweep and stops the workers; otherwise the terminal's SIGINT also
    reaches every idle worker, which dies with a traceback.

    Dying with the parent: a sweep process killed outright (SIGKILL, the out-of-memory killer) cannot
    stop its workers, which would go on running their episodes and writing their recordings next to
    those of a resumed sweep. Each worker watches its parent's sentinel (a pipe that closes when the
    parent dies) on a daemon thread and exits at once when it fires.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = multiprocessing.parent_process()
    if parent is not None and parent.sentinel is not None:
        threading.Thread(
            target=_exit_when_parent_dies, args=(parent.sentinel,), name="exit-when-parent-dies", daemon=True
        ).start()


def _exit_when_parent_dies(sentinel: int) -> None:
    multiprocessing.connection.wait([sentinel])
    os._exit(ORPHANED_WORKER_EXIT)


class DaskSweepExecutor:
    """Runs on a Dask ``distributed`` cluster, connected to before any run starts.

    The workers must be able to import ``pa_compare``, its planners (installed so that their entry
    points are found) and the episode function's module.

    Args:
        address: the scheduler, e.g. ``tcp://10.0.0.5:8786``.
        connect_timeout_s: give up connecting (and waiting for a first worker) after this long.
    """

    def __init__(self, address: str, connect_timeout_s: float = 5.0) -> None:
        check_positive("connect_timeout_s", connect_timeout_s)
        try:
            import distributed
        except ImportError as error:
            raise ImportError(f"dask_address: Dask distributed is not installed ({DASK_EXTRA_HINT})") from error
        self.address = address
        self._distributed = distributed
        started = time.monotonic()
        try:
            self._client = distributed.Client(address, timeout=connect_timeout_s, set_as_default=False)
        except Exception as error:  # OSError, TimeoutError, ValueError for a malformed address
            raise ConnectionError(
                f"dask_address: cannot connect to the Dask scheduler at {address!r} within "
                f"{connect_timeout_s:g} s ({type(error).__name__}: {error})"
            ) from None
        try:
            # A scheduler without workers would accept the runs and never finish them.
            remaining_s = max(connect_timeout_s - (time.monotonic() - started), 1.0)
            self._client.wait_for_workers(1, timeout=remaining_s)
        except Exception:
            self._client.close()
            raise ConnectionError(
                f"dask_address: the Dask scheduler at {address!r} has no workers (waited {connect_timeout_s:g} s)"
            ) from None
        self.worker_count = max(sum(self._client.nthreads().values()), 1)

    def outcomes(self, task: Task, jobs: Sequence[Job]) -> Iterator[Any]:
        # pure=False: two jobs with equal arguments are still two runs, never deduplicated.
        futures = [self._client.submit(task, run, ship_log, pure=False) for run, ship_log in jobs]
        try:
            job_of = {future.key: job for future, job in zip(futures, jobs)}
            suspects: list[Job] = []
            for future in self._distributed.as_completed(futures, loop=self._client.loop):
                try:
                    yield future.result()
                except self._distributed.KilledWorker:
                    # Dask gave up after its retries; the runs queued on the same worker are blamed
                    # too, so each is re-run alone to find the one that really kills its worker.
                    if getattr(task, "crashed", None) is None:
                        raise
                    suspects.append(job_of[future.key])
            for run, ship_log in suspects:
                future = self._client.submit(task, run, ship_log, pure=False)
                futures.append(future)
                try:
                    yield future.result()
                except self._distributed.KilledWorker as error:
                    yield task.crashed(run, error)
        finally:
            self._client.cancel([future for future in futures if not future.done()])
            self.close()

    def close(self) -> None:
        if self._client is not None:
            client, self._client = self._client, None
            client.close()


def make_executor(workers: int = 1, dask_address: str | None = None, connect_timeout_s: float = 5.0) -> Executor:
    """The executor for these settings: Dask if an address is given, else a pool if ``workers > 1``."""
    check_positive_int("workers", workers)
    if dask_address is not None:
        if workers != 1:
            raise ValueError("workers: a Dask sweep uses the cluster's workers; leave workers at 1")
        if not dask_address.strip():
            raise ValueError("dask_address: must be a scheduler address such as tcp://HOST:8786")
        return DaskSweepExecutor(dask_address, connect_timeout_s)
    if workers == 1:
        return InProcessExecutor()
    return ProcessPoolSweepExecutor(workers)
