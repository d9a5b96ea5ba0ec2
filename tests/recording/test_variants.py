"""``pa_compare.recording.variants``: the shared part of every family recorder, through a minimal recorder
whose file is read back with rerun (``rrd_reading``)."""

from __future__ import annotations

import numpy as np
import pytest
import rerun.chunk as rr_chunk
from rrd_reading import blueprint_columns, static_row

from pa_compare.recording.stream import RecordingConfig
from pa_compare.recording.variants import LoggedVariant, VariantRecorder, check_names, log_series_style, log_summary


class _Recorder(VariantRecorder):
    """Logs a summary and one series style per variant; its blueprint is the shared layout."""

    def log(self, variant: str, metrics: dict[str, float]) -> None:
        self._start_variant(variant)
        log_series_style(self._stream, f"{variant}/metrics/x", np.array([1, 2, 3], dtype=np.uint8), f"{variant} x")
        log_summary(self._stream, variant, "two steps", metrics, ["", "more"])
        self._variants.append(LoggedVariant(variant))

    def blueprint(self):
        return self._layout([], [], name="lower")


def test_a_recorder_needs_an_id_and_logs_each_entity_safe_variant_once_before_saving(tmp_path):
    with pytest.raises(ValueError, match="recording_id: must be a non-empty string"):
        _Recorder("", RecordingConfig())
    recorder = _Recorder("test", RecordingConfig(max_rollouts=3))
    assert recorder.recording_id == "test" and recorder.config.max_rollouts == 3 and recorder.variants == ()
    recorder.log("s/mppi/lambda_0", {})
    with pytest.raises(ValueError, match="variant: 's/mppi/lambda_0' is already in this recording"):
        recorder.log("s/mppi/lambda_0", {})
    with pytest.raises(ValueError, match="entity-safe"):
        recorder.log("s/mppi/lambda=2.5", {})
    recorder.log("s/mppi/lambda_2p5", {})
    assert recorder.variants == ("s/mppi/lambda_0", "s/mppi/lambda_2p5")
    recorder.save(tmp_path / "r.rrd")
    with pytest.raises(RuntimeError, match="already saved"):
        recorder.log("s/mppi/lambda_5", {})
    with pytest.raises(ValueError, match="blueprint: no variant has been logged"):
        _Recorder("empty", RecordingConfig()).blueprint()


def test_entity_names_are_checked_naming_the_field():
    check_names("goal_names", ["A", "goal_2", "b-1"])
    with pytest.raises(ValueError, match="vehicle_names: 'main car' is not entity-safe"):
        check_names("vehicle_names", ["minor", "main car"])


def test_the_summary_style_and_blueprint_read_back(tmp_path):
    recorder = _Recorder("test", RecordingConfig())
    variants = ("s/mppi/lambda_0", "s/mppi/lambda_2p5")
    for index, variant in enumerate(variants):
        recorder.log(variant, {"pe": 0.25 * (index + 1), "count": 3})
    path = recorder.save(tmp_path / "r.rrd")
    chunks = rr_chunk.RrdReader(path).stream().to_chunks()
    text = static_row(chunks, f"{variants[1]}/summary")["TextDocument:text"][0]
    assert text == "\n".join(
        [f"### {variants[1]}", "", "two steps", "", "| metric | value |", "|---|---|", "| pe | 0.5 |", "| count | 3 |"]
        + ["", "more"]
    )
    style = static_row(chunks, f"{variants[0]}/metrics/x")
    assert style["SeriesLines:names"] == [f"{variants[0]} x"] and style["SeriesLines:widths"] == [2.0]
    assert style["SeriesLines:colors"] == [(1 << 24) + (2 << 16) + (3 << 8) + 255]  # RGBA packed
    columns = blueprint_columns(
        path, ("ViewBlueprint:class_identifier", "ViewBlueprint:space_origin", "ContainerBlueprint:display_name")
    )
    views = sorted(
        (kind[0], origin[0])
        for kind, origin in zip(columns["ViewBlueprint:class_identifier"], columns["ViewBlueprint:space_origin"])
    )
    assert views == sorted(
        [("2D", f"/{v}/scene") for v in variants] + [("TextDocument", f"/{v}/summary") for v in variants]
    )
    names = {name[0] for name in columns["ContainerBlueprint:display_name"] if name}
    assert {"scenes", "lower", "final metrics"} <= names
