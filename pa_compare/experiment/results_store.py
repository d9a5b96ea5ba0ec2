"""A results table on disk that survives crashes: one atomic line per finished run, resumable.

Every row is appended as one complete line in a single ``write`` (more only if the system writes
just part of it) on a file opened for appending, then fsynced, so after a crash the file holds every finished row and at most one
partial last line (a write cut short by a kill or the disk filling up; a write that fails with an
error is cut back at once, so the file then holds only complete rows). Opening an
existing table drops such a partial line, checks that its header is exactly the expected columns
(a table of another shape is an error that says what differs, never silently mixed) and hands back
the rows already there, so a sweep can skip the runs they finished.
"""

from __future__ import annotations

import csv
import errno
import io
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from pa_compare.experiment.results import format_value, parse_row


class ResultsStore:
    """An append-only CSV results table with a fixed header.

    Args:
        path: the CSV file; created (with its folder) if missing, resumed if present.
        columns: the expected header, in order.

    Attributes:
        existing_rows: rows already in the file when it was opened, parsed (``parse_row``), in file order.
        dropped_partial_line: whether a partial last line from an interrupted write was removed.
    """

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        if len(set(self.columns)) != len(self.columns):
            raise ValueError(f"columns: duplicate names in {list(self.columns)}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.dropped_partial_line = self._drop_partial_last_line()
        self.existing_rows = self._read_existing()
        # O_APPEND: every write lands at the end, even if another handle moved the offset.
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        if not self.existing_rows and self.path.stat().st_size == 0:
            try:
                self._write_line(self.columns)
            except OSError:
                self.close()
                raise

    def append(self, row: Mapping[str, object]) -> dict[str, object]:
        """Write one row (every column, nothing else) durably; returns it as it reads back from the file."""
        missing = [name for name in self.columns if name not in row]
        unexpected = [name for name in row if name not in self.columns]
        if missing or unexpected:
            raise ValueError(f"row: missing columns {missing}, unexpected columns {unexpected}")
        cells = [format_value(row[name]) for name in self.columns]
        self._write_line(cells)
        return parse_row(dict(zip(self.columns, cells)))

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def _write_line(self, cells: Sequence[str]) -> None:
        buffer = io.StringIO()
        # Line breaks inside a cell would split a row over two lines and defeat the partial-line
        # check; error messages are flattened by the sweep, this is the last guard.
        csv.writer(buffer, lineterminator="\n").writerow([cell.replace("\r", " ").replace("\n", " ") for cell in cells])
        data = buffer.getvalue().encode()
        size_before = os.fstat(self._fd).st_size
        try:
            written = os.write(self._fd, data)
            # A short write (e.g. the disk filled up in the middle of the line): write the rest, which
            # either completes the line or raises the actual error.
            while written < len(data):
                more = os.write(self._fd, data[written:])
                if more == 0:
                    raise OSError(errno.EIO, f"wrote {written} of the {len(data)} bytes of a row")
                written += more
            os.fsync(self._fd)
        except OSError as error:
            self._cut_back(size_before)
            remedy = "free some space" if error.errno in (errno.ENOSPC, errno.EDQUOT) else "fix the cause"
            raise OSError(
                error.errno,
                f"{self.path}: cannot append a row ({error.strerror or error}); every row before it is "
                f"complete in the file: {remedy} and run the same command again to resume",
            ) from error

    def _cut_back(self, size: int) -> None:
        """Remove what a failed write left after ``size`` bytes; if even that fails, the next open drops it."""
        try:
            if os.fstat(self._fd).st_size > size:
                os.ftruncate(self._fd, size)
                os.fsync(self._fd)
        except OSError:
            pass

    def _drop_partial_last_line(self) -> bool:
        """Cut the file back to its last complete line; True if something was cut."""
        if not self.path.exists():
            return False
        data = self.path.read_bytes()
        if not data or data.endswith(b"\n"):
            return False
        keep = data.rfind(b"\n") + 1  # 0 when even the header is incomplete
        os.truncate(self.path, keep)
        return True

    def _read_existing(self) -> list[dict[str, object]]:
        if not self.path.exists() or self.path.stat().st_size == 0:
            return []
        with self.path.open(newline="") as handle:
            reader = csv.reader(handle)
            header = tuple(next(reader))
            self._check_header(header)
            rows = []
            for line_number, cells in enumerate(reader, start=2):
                if len(cells) != len(self.columns):
                    raise ValueError(
                        f"{self.path}: line {line_number} has {len(cells)} cells, the header has "
                        f"{len(self.columns)}; fix or remove the file (or start afresh, the CLI's --fresh)"
                    )
                rows.append(parse_row(dict(zip(self.columns, cells))))
        return rows

    def _check_header(self, header: tuple[str, ...]) -> None:
        if header == self.columns:
            return
        missing = [name for name in self.columns if name not in header]
        unexpected = [name for name in header if name not in self.columns]
        if missing or unexpected:
            difference = f"missing columns {missing}, unexpected columns {unexpected}"
        else:
            difference = f"same columns in another order: {list(header)}, expected {list(self.columns)}"
        raise ValueError(
            f"{self.path}: its header does not match this sweep's results table ({difference}); "
            "use another output folder or start afresh (the CLI's --fresh)"
        )
