"""The training data reader and Table 3 read SUMO scenes of both sidecar formats alike.

Format 2 (today's exporter) writes every vehicle but the ego into the XML, each with its own time window;
format 1 (scenes recorded before) kept the vehicles entering after time 0 in the sidecar's ``entering``.
The oracle: a format-1 scene made from the same recording (the late obstacles moved from the XML into
``entering``, at the sidecar's full precision) gives the same vehicles, presence and states, up to the
XML's 6 decimals.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pa_compare.families.road.table3 import load_scenes
from pa_compare.families.road.traffic.export import SIDECAR_FORMAT, scene_window, sidecar_path, write_scene
from pa_compare.families.road.traffic.record import record_scene
from pa_compare.prediction.learned_data import read_commonroad_scene

ATOL = 1e-6  # the XML has 6 decimals


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """A t-junction scene in format 2, and the same recording as a format-1 scene."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import CommonRoadFileWriter
    from commonroad.common.util import FileFormat
    from commonroad.common.writer.file_writer_interface import OverwriteExistingFile

    # Seed 36 (25 s): five other vehicles, one there from the first step, four entering later and one of
    # those leaving before the end, so format 1 mixes XML and sidecar vehicles and has an entering window
    # that ends early. Seed 0 had ten (also one from the first step leaving early), and Table 3's loader,
    # finding every pair's conflict point, took about 3 s of CPU per format there, 1 s here.
    recording = record_scene("t-junction", seed=36, duration_s=25.0)
    folder = tmp_path_factory.mktemp("scenes")
    (folder / "v2").mkdir()
    new, _ = write_scene(recording, folder / "v2" / "scene_000.xml")
    # Format 1: the late vehicles' tracks in the sidecar (full precision), not in the XML.
    old = folder / "v1" / "scene_000.xml"
    old.parent.mkdir()
    cr_scenario, problems = CommonRoadFileReader(str(new)).open()
    sidecar = json.loads(sidecar_path(new).read_text())
    first, last = scene_window(recording)
    entering = {}
    for obstacle in list(cr_scenario.dynamic_obstacles):
        if obstacle.initial_state.time_step > 0:
            track = recording.track(sidecar["obstacles"][str(obstacle.obstacle_id)]["sumo_id"])
            inside = (track.steps >= first) & (track.steps <= last)
            entering[track.vehicle_id] = {
                "time_step": (track.steps[inside] - first).tolist(),
                "x": track.xy[inside, 0].tolist(),
                "y": track.xy[inside, 1].tolist(),
                "yaw": track.yaw[inside].tolist(),
                "v": track.speed[inside].tolist(),
            }
            cr_scenario.remove_obstacle(obstacle)
            del sidecar["obstacles"][str(obstacle.obstacle_id)]
    assert entering, "the scene should have vehicles entering after time 0"
    assert any(recording.track(name).last_step < last for name in entering), "and one leaving before the end"
    writer = CommonRoadFileWriter(
        cr_scenario, problems, "a", "b", "c", set(), decimal_precision=6, file_format=FileFormat.XML
    )
    writer.write_to_file(str(old), OverwriteExistingFile.ALWAYS)
    sidecar_old = sidecar | {"format": "pa-compare human reference 1", "entering": entering}
    del sidecar_old["not_in_xml"]
    sidecar_path(old).write_text(json.dumps(sidecar_old))
    return recording, new, old


def _by_first_position(scene):
    """Vehicle order differs between the formats: index vehicles by (first step, first position)."""
    keys = {}
    for i in range(scene.num_vehicles):
        k = int(np.argmax(scene.present[:, i]))
        keys[(k, *np.round(scene.positions[k, i], 3))] = i
    return keys


def test_the_training_reader_reads_both_formats_alike(scenes):
    recording, new, old = scenes
    assert json.loads(sidecar_path(new).read_text())["format"] == SIDECAR_FORMAT
    a, b = read_commonroad_scene(new), read_commonroad_scene(old)
    first, last = scene_window(recording)
    in_scene = [t for t in recording.tracks if np.sum((t.steps >= first) & (t.steps <= last)) >= 2]
    assert a.num_vehicles == b.num_vehicles == len(in_scene)  # the ego and every other vehicle, once
    keys_a, keys_b = _by_first_position(a), _by_first_position(b)
    assert set(keys_a) == set(keys_b)
    steps = min(a.num_steps, b.num_steps)
    for key, i in keys_a.items():
        j = keys_b[key]
        np.testing.assert_array_equal(a.present[:steps, i], b.present[:steps, j])
        mask = a.present[:steps, i]
        np.testing.assert_allclose(a.positions[:steps, i][mask], b.positions[:steps, j][mask], atol=ATOL)
        np.testing.assert_allclose(a.speeds[:steps, i][mask], b.speeds[:steps, j][mask], atol=ATOL)
        np.testing.assert_allclose(a.routes[i].vertices, b.routes[j].vertices, atol=1e-9)
    # the presence windows are the recording's (each vehicle from its first to its last step in the scene)
    for track in in_scene:
        inside = (track.steps >= first) & (track.steps <= last)
        k = int(track.steps[inside][0] - first)
        x0, y0 = track.xy[inside][0]
        matches = [i for (step, x, y), i in keys_a.items() if step == k and np.hypot(x - x0, y - y0) < 1e-2]
        assert len(matches) == 1, track.vehicle_id
        present = np.flatnonzero(a.present[:, matches[0]])
        assert (present[0], present[-1]) == (k, int(track.steps[inside][-1] - first))


def test_table_3_reads_both_formats_alike(scenes):
    _, new, old = scenes
    loaded_a, skipped_a = load_scenes(new.parent)
    loaded_b, skipped_b = load_scenes(old.parent)
    assert skipped_a == skipped_b == []
    (a,), (b,) = loaded_a.values(), loaded_b.values()
    replayed_a = {(o.first_step, o.last_step, *np.round(o.states[0, :2], 3)): o for o in a.scenario.replayed}
    replayed_b = {(o.first_step, o.last_step, *np.round(o.states[0, :2], 3)): o for o in b.scenario.replayed}
    assert set(replayed_a) == set(replayed_b)
    assert not any(o.name.startswith("entering_") for o in a.scenario.replayed)  # format 2: all in the XML
    assert any(o.name.startswith("entering_") for o in b.scenario.replayed)
    for key, o in replayed_a.items():
        np.testing.assert_allclose(o.states, replayed_b[key].states, atol=ATOL)
        assert o.route == replayed_b[key].route
    np.testing.assert_array_equal(a.human, b.human)
