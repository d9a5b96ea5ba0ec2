"""Puts this folder on ``sys.path`` so that ``sweep_fakes`` imports in the tests and in spawn workers,
and makes a skipped test fail the session.

Spawned processes (process pool, Dask nanny workers) start with the parent's ``sys.path``, so the
fake episode functions pickle by reference and import there as well.

On the README's install (``pip install -e '.[dev]'``) every dependency of every test is present, so a
skip means a broken install or a broken test: the session fails and lists the skip reasons.
"""

import os
import sys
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
