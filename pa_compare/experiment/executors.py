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
from collections import Counter, deque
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


class DaskRunLost(RuntimeError):
    """The Dask cluster can neither finish a run nor return its result (no workers, a lost key)."""


class DaskWorkerLost(RuntimeError):
    """The Dask worker a run was pinned to left the cluster (died or was removed) while running it."""


class DaskSweepExecutor:
    """Runs on a Dask ``distributed`` cluster, connected to before any run starts.

    The workers must be able to import ``pa_compare``, its planners (installed so that their entry
    points are found) and the episode function's module.

    Args:
        address: the scheduler, e.g. ``tcp://10.0.0.5:8786``.
        connect_timeout_s: give up connecting (and waiting for a first worker) after this long.
        lost_run_timeout_s: a run becomes a failed row (``DaskRunLost``) once the cluster has had
            no worker for this long, or could not return the run's finished result within it (s).
        poll_s: how often a wait for the next finished run wakes up to check the cluster (s).
    """

    def __init__(
        self, address: str, connect_timeout_s: float = 5.0, lost_run_timeout_s: float = 120.0, poll_s: float = 1.0
    ) -> None:
        check_positive("connect_timeout_s", connect_timeout_s)
        check_positive("lost_run_timeout_s", lost_run_timeout_s)
        check_positive("poll_s", poll_s)
        try:
            import distributed
        except ImportError as error:
            raise ImportError(f"dask_address: Dask distributed is not installed ({DASK_EXTRA_HINT})") from error
        self.address = address
        self.lost_run_timeout_s = lost_run_timeout_s
        self.poll_s = poll_s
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
        """Runs each job on a worker thread of its own, and releases each result at once.

        Why: Dask keeps a finished run's result on its worker until the client releases it, and
        recomputes it if that worker dies first; and it queues a second run on a busy single-thread
        worker (``worker-saturation``), whose death then blames both. So each job is pinned to a
        worker thread that runs none of our other jobs, and a thread gets its next job only after
        this process has fetched and released the previous result: a death takes only the runs
        executing on that worker, and no finished run is lost or computed again. A run whose worker
        died under it (``KilledWorker``, or its pinned worker left the cluster) is re-run alone; if
        it kills its worker again it becomes ``task.crashed(run, error)``. No wait is unbounded: a
        run becomes ``task.crashed(run, DaskRunLost(...))`` when the scheduler forgets it, when its
        finished result cannot be fetched within ``lost_run_timeout_s``, or when the cluster has
        had no worker that long.
        """
        crashed = getattr(task, "crashed", None)
        suspects: list[Job] = []
        try:
            yield from self._run_bounded(task, list(jobs), crashed, suspects)
            for job in suspects:
                yield from self._run_bounded(task, [job], crashed, None)
        finally:
            self.close()

    def _run_bounded(
        self, task: Task, jobs: list[Job], crashed: Callable[..., Any] | None, suspects: list[Job] | None
    ) -> Iterator[Any]:
        """Outcomes of ``jobs``, each pinned to a free worker thread, none waiting behind another.

        ``suspects`` collects the jobs whose worker died under them (``KilledWorker``, or their
        worker left the cluster); without it (the re-runs of suspects, one at a time) such a job
        becomes ``crashed(run, error)``.
        """
        distributed = self._distributed
        queue: deque[Job] = deque(jobs)
        in_flight: dict[Any, tuple[Job, str]] = {}  # future -> (job, address of the worker it is pinned to)
        completed = distributed.as_completed([], loop=self._client.loop)
        no_worker_since: float | None = None
        try:
            while queue or in_flight:
                threads = self._client.nthreads()  # workers join, die and restart during a sweep
                now = time.monotonic()
                no_worker_since = (no_worker_since or now) if not threads else None
                for future, (job, address) in list(in_flight.items()):
                    if address not in threads and not future.done():
                        # Pinned to a worker that is gone: Dask would wait for it forever (or retry
                        # the run elsewhere, behind another run). Suspect it and run it again alone.
                        del in_flight[future]
                        self._client.cancel([future])
                        future.release()
                        error = DaskWorkerLost(f"the Dask worker {address} running this run left the cluster")
                        if suspects is not None and crashed is not None:
                            suspects.append(job)
                        else:
                            yield self._lost(crashed, job, error)
                # Pinned (allow_other_workers=False) to a thread that runs none of our jobs: the
                # scheduler would otherwise queue a second run on a busy worker (worker-saturation).
                busy = Counter(address for _, address in in_flight.values())
                free = sorted((count - busy[address], address) for address, count in threads.items())
                while queue and free and free[-1][0] > 0:
                    count, address = free.pop()
                    run, ship_log = job = queue.popleft()
                    # pure=False: two jobs with equal arguments are still two runs, never deduplicated.
                    future = self._client.submit(
                        task, run, ship_log, pure=False, workers=[address], allow_other_workers=False
                    )
                    in_flight[future] = (job, address)
                    completed.add(future)
                    free.append((count - 1, address))
                    free.sort()
                if no_worker_since is not None and now - no_worker_since > self.lost_run_timeout_s:
                    reason = (
                        f"the Dask cluster at {self.address!r} has had no workers for more than "
                        f"{self.lost_run_timeout_s:g} s"
                    )
                    lost = [job for job, _ in in_flight.values()] + list(queue)
                    self._client.cancel(list(in_flight))
                    for future in in_flight:
                        future.release()
                    in_flight.clear()
                    queue.clear()
                    for job in lost:
                        yield self._lost(crashed, job, DaskRunLost(reason))
                    return
                for future in self._next_done(completed):
                    if future not in in_flight:  # cancelled above, its worker gone
                        continue
                    job, _ = in_flight[future]
                    outcome = self._outcome(future, job, crashed, suspects)
                    if outcome is _NOT_YET:
                        completed.add(future)  # lost on its way here: Dask recomputes it; wait again
                        continue
                    del in_flight[future]
                    future.release()  # its result leaves the worker: a later death cannot lose it
                    if outcome is not _SUSPECT:
                        yield outcome
        finally:
            if in_flight:
                self._client.cancel(list(in_flight))
                for future in in_flight:
                    future.release()

    def _next_done(self, completed: Any) -> list[Any]:
        """The futures that completed, waiting at most ``poll_s`` for one (empty list: none yet)."""
        deadline = time.monotonic() + self.poll_s
        while not completed.has_ready() and time.monotonic() < deadline:
            time.sleep(min(0.02, self.poll_s))
        return completed.next_batch(block=False)

    def _outcome(self, future: Any, job: Job, crashed: Callable[..., Any] | None, suspects: list[Job] | None) -> Any:
        """The outcome of a completed future, ``_SUSPECT``, or ``_NOT_YET`` if Dask is computing it again."""
        distributed = self._distributed
        run = job[0]
        try:
            return future.result(timeout=self.lost_run_timeout_s)
        except distributed.KilledWorker as error:
            # Dask gave up after its retries; runs that were on the same worker are blamed too, so
            # each is re-run alone to find the one that really kills its worker.
            if crashed is None:
                raise
            if suspects is None:
                return crashed(run, error)
            suspects.append(job)
            return _SUSPECT
        except distributed.CancelledError as error:  # the scheduler forgot the run (e.g. it restarted)
            return self._lost(
                crashed, job, DaskRunLost(f"the Dask scheduler forgot this run ({type(error).__name__}: {error})")
            )
        except TimeoutError:
            if future.status != "finished":
                # Its worker died before the result reached us and Dask is computing it again:
                # keep waiting (the no-worker check bounds a wait for a worker that never comes).
                return _NOT_YET
            future.cancel()
            return self._lost(
                crashed,
                job,
                DaskRunLost(
                    f"the Dask cluster could not return this run's result within {self.lost_run_timeout_s:g} s"
                ),
            )

    @staticmethod
    def _lost(crashed: Callable[..., Any] | None, job: Job, error: Exception) -> Any:
        if crashed is None:
            raise error
        return crashed(job[0], error)

    def close(self) -> None:
        if self._client is not None:
            client, self._client = self._client, None
            client.close()


#: Sentinels of ``DaskSweepExecutor._outcome``: a run to re-run alone, a result not fetched yet.
_SUSPECT = object()
_NOT_YET = object()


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
