"""What the benchmarks record about the machine they ran on (shared by the benchmark scripts)."""

from __future__ import annotations

import json
import os
import platform
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def package_version(name: str) -> str | None:
    """The installed version of a distribution, or ``None`` when it is not installed."""
    try:
        return version(name)
    except PackageNotFoundError:
        return None


def describe(packages: tuple[str, ...]) -> dict[str, object]:
    """CPU, core count, Python and the versions of ``packages``."""
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        **{name: package_version(name) for name in packages},
    }


def load_average() -> list[float] | None:
    """The 1-, 5- and 15-minute load averages (Unix), ``None`` where the platform has none.

    Recorded at the start and the end of a timing run: on these shared 2-core machines another
    job's load explains a slow tail better than anything in the code.
    """
    try:
        return [round(value, 2) for value in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def write_report(path: Path, report: dict) -> None:
    """Write a benchmark's ``report`` as indented JSON at ``path`` (folders created) and say so.

    NaN (e.g. a run that did not arrive) is written as JSON's NaN token, as ``json.dumps`` does.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"\nwrote {path}")
