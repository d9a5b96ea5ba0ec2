"""Puts this folder on ``sys.path`` so that ``sweep_fakes`` imports in the tests and in spawn workers,
makes a skipped test fail the session, and lets the pytest-xdist workers compile each cached numba
function once between them.

Spawned processes (process pool, Dask nanny workers) start with the parent's ``sys.path``, so the
fake episode functions pickle by reference and import there as well.

On the README's install (``pip install -e '.[dev]'``) every dependency of every test is present, so a
skip means a broken install or a broken test: the session fails and lists the skip reasons.
"""

import fcntl
import hashlib
import os
import sys
import tempfile
from pathlib import Path

import pytest

TESTS = str(Path(__file__).resolve().parent)
if TESTS not in sys.path:
    sys.path.insert(0, TESTS)

# The thread-count test of MPPI compares 1 and 2 numba threads; numba refuses more threads than
# NUMBA_NUM_THREADS, which defaults to the cores this process may use (numba.core.config), so give a
# one-core machine two (set before any test imports numba).
_CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
if "NUMBA_NUM_THREADS" not in os.environ and _CORES < 2:
    os.environ["NUMBA_NUM_THREADS"] = "2"

SKIPS_FAIL = "skipped tests fail the session: on the README's install (pip install -e '.[dev]') nothing may skip"


def _compile_once_across_workers() -> None:
    """A ``cache=True`` numba function is compiled by one xdist worker; the other waits and loads it.

    On a fresh clone the on-disk cache is empty and both workers reach the same kernels at about the
    same time (tests of one file are spread over both): each compiled them, the same CPU twice (28 s
    each for the newton game solver, measured in issue 14). numba's cache writes are atomic (a
    temporary file and ``os.replace``), so two writers corrupt nothing; this only saves the second
    compilation. ``Dispatcher.compile`` first looks in the cache, so the worker that waited for the lock
    of a function finds it there. Deadlock-free: every process takes numba's own (reentrant) compiler
    lock before any file lock, so one thread per process holds file locks, and nested compilations
    take them along the call graph, which has no cycles; ``held`` lets a function's compilation
    recompile itself. A worker that dies releases its locks with its file descriptors.
    """
    from numba.core import dispatcher
    from numba.core.caching import NullCache
    from numba.core.compiler_lock import global_compiler_lock

    original = dispatcher.Dispatcher.compile
    lock_dir = Path(tempfile.gettempdir()) / f"numba-compile-locks-{os.getuid()}"
    lock_dir.mkdir(exist_ok=True)
    held = set()

    def compile_once(self, sig):
        if isinstance(self._cache, NullCache):  # not cached on disk: nothing to share
            return original(self, sig)
        function = f"{self.py_func.__code__.co_filename}:{self.py_func.__qualname__}"
        if function in held:
            return original(self, sig)
        with global_compiler_lock:
            lock_path = lock_dir / (hashlib.sha1(function.encode()).hexdigest() + ".lock")
            with open(lock_path, "a") as handle:
                fcntl.flock(handle, fcntl.LOCK_EX)
                held.add(function)
                try:
                    return original(self, sig)
                finally:
                    held.discard(function)

    dispatcher.Dispatcher.compile = compile_once


def pytest_configure(config):
    # in the workers only (the controller runs no test), after NUMBA_NUM_THREADS above
    if os.environ.get("PYTEST_XDIST_WORKER"):
        _compile_once_across_workers()


def _skips(config) -> list[str]:
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    reports = reporter.stats.get("skipped", []) if reporter is not None else []
    lines = []
    for report in reports:
        longrepr = report.longrepr
        reason = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
        lines.append(f"{report.nodeid}: {reason}")
    return lines


def pytest_sessionfinish(session, exitstatus):
    # "no tests collected" too: a module-level importorskip of every test module collects none
    if _skips(session.config) and session.exitstatus in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    skips = _skips(config)
    if skips:
        terminalreporter.section(SKIPS_FAIL, sep="=", red=True, bold=True)
        for line in skips:
            terminalreporter.line(line, red=True)
