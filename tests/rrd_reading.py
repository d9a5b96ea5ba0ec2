"""Reading ``.rrd`` recordings back in the recorder tests of every family: rows of an entity, the
blueprint's columns, the decoded contents, and the ``rerun rrd`` CLI next to the interpreter
(importable from every test folder: ``tests/conftest.py`` puts this folder on ``sys.path``)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rr_chunk


def temporal_rows(chunks: list, entity: str) -> dict[str, list]:
    """Every temporal row of ``entity`` (all its chunks), sorted by ``step``: column -> values."""
    batches = [c.to_record_batch() for c in chunks if c.entity_path == f"/{entity}" and not c.is_static]
    assert batches, f"no temporal data at /{entity}"
    names = batches[0].schema.names
    rows = {name: [v for b in batches for v in b.column(name).to_pylist()] for name in names}
    order = np.argsort(rows["step"], kind="stable")
    return {name: [values[i] for i in order] for name, values in rows.items()}


def static_row(chunks: list, entity: str, only: bool = True) -> dict[str, list]:
    """The one static row of ``entity``; with ``only``, fails if the entity also has rows per step."""
    static = [c.to_record_batch() for c in chunks if c.entity_path == f"/{entity}" and c.is_static]
    temporal = [c for c in chunks if c.entity_path == f"/{entity}" and not c.is_static]
    assert len(static) == 1 and static[0].num_rows == 1, f"expected one static row at /{entity}"
    assert not (only and temporal), f"/{entity} also has temporal rows"
    return {name: static[0].column(name).to_pylist()[0] for name in static[0].schema.names}


def column(rows: dict[str, list], suffix: str) -> list:
    """The first column of ``rows`` whose name ends with ``suffix`` (e.g. ``LineStrips2D:strips``)."""
    return rows[next(name for name in rows if name.endswith(suffix))]


def blueprint_columns(path: Path, wanted: Sequence[str]) -> dict[str, list]:
    """The ``wanted`` columns of the recording's one blueprint store, concatenated over its chunks.

    Not every column: the blueprint's own ``log_time`` stamps do not convert to ``datetime``.
    """
    reader = rr_chunk.RrdReader(path)
    (store,) = reader.blueprints()
    columns: dict[str, list] = {name: [] for name in wanted}
    for batch in (c.to_record_batch() for c in reader.stream(store=store).to_chunks()):
        for name in set(wanted) & set(batch.schema.names):
            columns[name].extend(batch.column(name).to_pylist())
    return columns


def rrd_contents(path: Path) -> list[tuple]:
    """The decoded data of a recording, without what rerun randomises or stamps from the clock.

    Row and chunk ids are time-based TUIDs, so two recordings of the same data never match byte for
    byte; everything else (entity, static flag, every time and component column) must.
    """
    out = []
    for chunk in rr_chunk.RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        keep = [name for name in batch.schema.names if name != "rerun.controls.RowId"]
        columns = tuple((name, batch.column(name).to_pylist()) for name in keep)
        out.append((chunk.entity_path, chunk.is_static, columns))
    return sorted(out, key=lambda item: (item[0], item[1], repr(item[2])[:200]))


def rerun_cli() -> Path:
    """The ``rerun`` CLI installed next to the running interpreter (rerun-sdk installs it)."""
    cli = Path(sys.executable).parent / "rerun"
    if not cli.exists():
        pytest.fail(f"the rerun CLI is not installed next to {sys.executable} (rerun-sdk installs it)")
    return cli


def rerun_rrd(*arguments: str | Path) -> subprocess.CompletedProcess:
    """``rerun rrd ARGUMENTS...`` (e.g. ``"verify", path`` or ``"compare", a, b``), text output captured."""
    return subprocess.run([str(rerun_cli()), "rrd", *map(str, arguments)], capture_output=True, text=True, timeout=60)
