"""The Rerun stream every recorder writes through: naming, timelines, saving, determinism.

One recorder wraps one explicit ``rerun.RecordingStream`` (never the global ``rr.init`` stream, so
parallel runs never interleave) and holds any number of *variants*, e.g. one per ``(planner,
lambda)``, each under its own entity prefix (``variant_path``), so one ``.rrd`` file shows the
variants side by side: one 2-D view per variant plus shared time-series views. The 2-D view's
origin is ``V/scene`` rather than the flipped ``V/scene/world`` itself because a view ignores the
transform logged on its own origin entity (rerun-io/rerun#8440): the flip sits on a child.

Every entity is on two timelines: ``step`` (sequence) and ``sim_time`` (duration).

Determinism: the same inputs give recordings that ``rerun rrd compare`` reports equal. Wall-clock
``log_time`` stamping is disabled; the automatic recording properties (their start time is the
wall clock) are not sent; the chunk batcher cuts chunks by size and at an explicit flush after
each variant, never on its wall-clock tick; times are whole nanoseconds computed here. The bytes
still differ between runs: every row and chunk id is a time-based TUID, and the blueprint gets a
random store id and random view ids; ``rerun rrd compare`` ignores those (and blueprints).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pa_compare.core.validation import check_positive, check_positive_int

APPLICATION_ID = "pa-compare"


@dataclass(frozen=True)
class RecordingConfig:
    """How much of an episode goes into a recording.

    Attributes:
        max_rollouts: at most this many rollouts per step, the highest weights (docs/design.md, "Recording": 32-64
            keep files small; the episode log holds what the planner kept).
        ellipse_sigma: covariance ellipses are drawn at this many standard deviations
            (2 sigma holds ~86% of a 2-D Gaussian's mass).
        ellipse_every_steps: draw ellipses at prediction steps ``k = every - 1, 2 every - 1, ...``
            (0-based rows, i.e. every ``every * dt_s`` seconds ahead), not at all ``H``.
        ellipse_points: vertices per ellipse (the strip is closed with one more).
        heading_arrow_m: length of the heading arrow (m).
    """

    max_rollouts: int = 32
    ellipse_sigma: float = 2.0
    ellipse_every_steps: int = 5
    ellipse_points: int = 32
    heading_arrow_m: float = 0.8

    def __post_init__(self) -> None:
        if self.max_rollouts < 0:
            raise ValueError(f"max_rollouts: must be >= 0, got {self.max_rollouts}")
        check_positive("ellipse_sigma", self.ellipse_sigma)
        check_positive_int("ellipse_every_steps", self.ellipse_every_steps)
        check_positive_int("ellipse_points", self.ellipse_points)
        check_positive("heading_arrow_m", self.heading_arrow_m)


def duration_ns(times_s: np.ndarray) -> np.ndarray:
    """Simulation times as whole nanoseconds, ``timedelta64[ns]``.

    Rerun turns float seconds into nanoseconds by rounding in ``set_time`` but by truncation in
    ``TimeColumn`` (0.7 s could become 699999999 ns), so the two APIs would disagree about the
    same step. Rounding once here keeps rows and columns on the same instants.
    """
    return np.round(np.asarray(times_s, dtype=float) * 1e9).astype(np.int64).astype("timedelta64[ns]")


class SavingRecorder:
    """What every recorder shares: ``save`` once (subclasses own ``_stream``, ``_saved_to``, ``blueprint``)."""

    _stream: rr.RecordingStream
    _saved_to: Path | None

    def blueprint(self) -> rrb.Blueprint:
        raise NotImplementedError

    def save(self, path: str | Path) -> Path:
        """Write everything logged so far, with the default blueprint, to ``path`` (``.rrd``).

        The file is complete when this returns; the recorder is closed afterwards (the stream's
        buffer has moved into the file, a second save would write nothing).
        """
        self._check_open()
        self._saved_to = save_stream(self._stream, path, self.blueprint())
        return self._saved_to

    def _check_open(self) -> None:
        if self._saved_to is not None:
            raise RuntimeError(f"recorder: already saved to {self._saved_to}; create a new recorder")


def save_stream(stream: rr.RecordingStream, path: str | Path, blueprint: rrb.Blueprint) -> Path:
    """Write ``stream``'s buffer with ``blueprint`` to ``path`` and close the file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Written beside the target and renamed once complete, so an interrupted save never leaves
    # a truncated .rrd under the final name (a resumed sweep trusts the files it finds).
    partial = path.with_name(path.stem + ".partial.rrd")
    stream.save(partial, default_blueprint=blueprint)
    stream.flush()
    # Dropping the file sink writes the footer and closes the file.
    stream.disconnect()
    os.replace(partial, path)
    return path


def new_stream(recording_id: str) -> rr.RecordingStream:
    """A stream whose content depends only on what is logged, never on the wall clock."""
    stream = rr.RecordingStream(
        application_id=APPLICATION_ID,
        recording_id=recording_id,
        # The automatic properties carry the wall-clock start time.
        send_properties=False,
        batcher_config=deterministic_batching(),
    )
    stream.set_log_time_enabled(False)
    stream.set_log_tick_enabled(False)
    stream.send_recording_name(recording_id)
    return stream


def deterministic_batching() -> rr.ChunkBatcherConfig:
    """Chunk boundaries that depend on the data only.

    The default batcher also flushes on a 200 ms wall-clock tick, so two identical runs cut their
    chunks at different rows and ``rerun rrd compare`` reports different chunk counts. Without
    the tick, chunks are cut by size (deterministic) and by the explicit flush after each variant.
    """
    config = rr.ChunkBatcherConfig.NEVER()
    config.flush_num_bytes = 2 * 1024 * 1024  # the default size threshold keeps chunks bounded
    return config


def world_entity(variant: str) -> str:
    return f"{variant}/scene/world"


def ui_points(points: float) -> np.ndarray:
    """A line radius in UI points: it stays readable at any zoom of a 20 m scene."""
    return rr.components.Radius.ui_points(points)


def set_step(stream: rr.RecordingStream, step: int, time_ns: np.timedelta64) -> None:
    stream.set_time("step", sequence=step)
    stream.set_time("sim_time", duration=time_ns)


def with_alpha(rgb: np.ndarray, alpha: float) -> np.ndarray:
    """``(3,)`` uint8 colour with opacity ``alpha`` in [0, 1] -> ``(4,)`` uint8."""
    return np.append(rgb, np.uint8(round(255 * alpha))).astype(np.uint8)


def send_columns(stream: rr.RecordingStream, variant: str, series: list, times_ns: np.ndarray) -> None:
    """Send ``(name, steps, values)`` series column-wise under ``variant``: one chunk each instead
    of one log call per step, on both timelines (``times_ns`` indexed by step)."""
    for name, series_steps, values in series:
        if series_steps.size == 0:
            continue
        stream.send_columns(
            f"{variant}/{name}",
            indexes=[
                rr.TimeColumn("step", sequence=series_steps),
                rr.TimeColumn("sim_time", duration=times_ns[series_steps]),
            ],
            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
        )
