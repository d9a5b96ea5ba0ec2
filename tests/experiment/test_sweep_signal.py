"""A real Ctrl-C: SIGINT to the whole process group of a CLI sweep on a process pool."""

import os
import signal
import subprocess
import sys
import time

from pa_compare.experiment.results import read_results


def test_ctrl_c_on_a_pool_sweep_keeps_finished_rows_and_stops_every_process(tmp_path):
    out = tmp_path / "out"
    command = [
        sys.executable,
        "-m",
        "pa_compare.cli",
        "run",
        "single-agent",
        "--lambdas",
        "0,2,5,10,15,20,40",
        "--runs",
        "4",
        "--workers",
        "2",
        "--out",
        str(out),
        "--no-record",
    ]
    # A session of its own, so that the signal reaches the CLI and its workers as a terminal's Ctrl-C would,
    # and SIGINT's default disposition, as a shell gives a foreground job: an ignored SIGINT is inherited
    # across exec, and the test process may have inherited or been left one (seen under pytest-xdist in
    # CI: the sweep then never saw the Ctrl-C and ran to its end).
    parent_disposition = signal.getsignal(signal.SIGINT)
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_default_sigint,
    )
    results = out / "results.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and process.poll() is None:
        if results.exists() and len(results.read_text().splitlines()) >= 3:  # header + 2 rows
            break
        time.sleep(0.1)
    assert process.poll() is None, "the sweep ended before it could be interrupted"
    os.killpg(process.pid, signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, f"test process SIGINT disposition {parent_disposition!r}\n{stderr}"
    assert "interrupted" in stderr and "Traceback" not in stderr
    rows = read_results(results)
    assert 2 <= len(rows) < 28 and all(row["status"] == "ok" for row in rows)
    # No live process of the sweep's group is left (a zombie is dead: it only awaits a reaper, and
    # orphans reparented to a container's init may never get one). The CLI joins its workers before
    # it exits; multiprocessing's resource tracker ends when it sees the CLI gone, a moment later.
    deadline = time.monotonic() + 30
    while (alive := live_processes_of_group(process.pid)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert alive == []


def _default_sigint() -> None:
    """In the child, before exec: SIGINT back to its default (a handler would be reset by exec anyway)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def live_processes_of_group(group):
    listing = subprocess.run(["ps", "-o", "stat=,args=", "-g", str(group)], capture_output=True, text=True)
    return [line for line in listing.stdout.splitlines() if line.strip() and not line.lstrip().startswith("Z")]
