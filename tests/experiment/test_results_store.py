"""The results store on its own: a header written once, partial lines dropped, malformed files named."""

import errno
import os

import pytest

from pa_compare.experiment.results_store import ResultsStore

COLUMNS = ("scenario", "value", "error")


def test_rows_round_trip_and_a_reopened_store_hands_them_back(tmp_path):
    path = tmp_path / "r.csv"
    with ResultsStore(path, COLUMNS) as store:
        assert store.existing_rows == []
        back = store.append({"scenario": "s", "value": 0.1 + 0.2, "error": 'a, "quoted" message'})
    assert back == {"scenario": "s", "value": 0.1 + 0.2, "error": 'a, "quoted" message'}  # exact float
    with ResultsStore(path, COLUMNS) as store:
        assert store.existing_rows == [back] and not store.dropped_partial_line
        store.append({"scenario": "t", "value": float("nan"), "error": "line\nbreak"})
    lines = path.read_text().splitlines()
    assert lines[0] == "scenario,value,error" and len(lines) == 3
    assert lines[2] == "t,nan,line break"


def test_a_partial_header_is_dropped_and_rewritten(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("scenario,val")
    with ResultsStore(path, COLUMNS) as store:
        assert store.dropped_partial_line and store.existing_rows == []
    assert path.read_text() == "scenario,value,error\n"


def test_a_row_with_the_wrong_columns_is_refused(tmp_path):
    with ResultsStore(tmp_path / "r.csv", COLUMNS) as store:
        with pytest.raises(ValueError, match=r"missing columns \['error'\], unexpected columns \['other'\]"):
            store.append({"scenario": "s", "value": 1.0, "other": 2})


def test_a_complete_line_with_too_few_cells_names_its_line(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("scenario,value,error\ns,1.0,\ns,2.0\n")
    with pytest.raises(ValueError, match="line 3 has 2 cells, the header has 3"):
        ResultsStore(path, COLUMNS)


@pytest.mark.parametrize("short_write", [False, True], ids=["write fails", "write cut short then fails"])
def test_a_failed_write_is_cut_back_so_the_file_holds_only_complete_rows(tmp_path, monkeypatch, short_write):
    path = tmp_path / "r.csv"
    real_write = os.write
    with ResultsStore(path, COLUMNS) as store:
        first = store.append({"scenario": "s", "value": 1.0, "error": ""})
        before = path.read_bytes()
        attempts = []

        def full_disk(fd, data):
            if fd != store._fd:
                return real_write(fd, data)
            attempts.append(len(data))
            if short_write and len(attempts) == 1:
                return real_write(fd, bytes(data)[:3])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        monkeypatch.setattr(os, "write", full_disk)
        with pytest.raises(
            OSError, match="cannot append a row \\(No space left on device\\).*free some space"
        ) as raised:
            store.append({"scenario": "t", "value": 2.0, "error": ""})
        monkeypatch.undo()
        assert raised.value.errno == errno.ENOSPC and str(path) in str(raised.value)
        assert len(attempts) == (2 if short_write else 1)
        assert path.read_bytes() == before
        # Space is back: the store goes on appending after the last complete row.
        second = store.append({"scenario": "u", "value": 3.0, "error": ""})
    with ResultsStore(path, COLUMNS) as store:
        assert store.existing_rows == [first, second] and not store.dropped_partial_line
