"""The scene recorder against SUMO's own output, and its determinism.

Each test simulates a few seconds of traffic with a handful of vehicles (SUMO runs in-process).
"""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from pa_compare.families.road.traffic import require_sumo
from pa_compare.families.road.traffic.demand import VEHICLE_LENGTH_M
from pa_compare.families.road.traffic.record import DT_S, prepare_scene, record_scene, sumo_yaw

DURATION_S = 12.0


def _states(recording):
    """{(vehicle id, step): (x, y, angle-free yaw, speed, lane)} of a recording."""
    return {
        (track.vehicle_id, int(step)): (*track.front_xy[i], track.speed[i], track.lane[i])
        for track in recording.tracks
        for i, step in enumerate(track.steps)
    }


@pytest.mark.parametrize("name", ["t-junction", "lane-merge"])
def test_recording_matches_sumos_fcd_output_of_the_same_run(tmp_path, name):
    fcd = tmp_path / "fcd.xml"
    recording = record_scene(name, seed=4, duration_s=DURATION_S, fcd_output=fcd)
    expected = {}
    for timestep in ET.parse(fcd).getroot().iter("timestep"):
        step = round(float(timestep.get("time")) / DT_S)
        for vehicle in timestep.iter("vehicle"):
            expected[(vehicle.get("id"), step)] = (
                float(vehicle.get("x")),
                float(vehicle.get("y")),
                float(vehicle.get("speed")),
                vehicle.get("lane"),
                float(vehicle.get("angle")),
            )
    recorded = _states(recording)
    assert len(recording.tracks) >= 2 and set(recorded) == set(expected)
    for key, (x, y, speed, lane) in recorded.items():
        ex, ey, espeed, elane, _ = expected[key]
        assert abs(x - ex) <= 1e-6 and abs(y - ey) <= 1e-6 and abs(speed - espeed) <= 1e-6, key
        assert lane == elane, key
    for track in recording.tracks:  # the middle of the car: half a length behind the front bumper
        angles = np.array([expected[(track.vehicle_id, int(step))][4] for step in track.steps])
        yaw = sumo_yaw(angles)
        np.testing.assert_allclose(track.yaw, yaw, atol=1e-6)
        heading = np.stack((np.cos(yaw), np.sin(yaw)), axis=1)
        np.testing.assert_allclose(track.xy, track.front_xy - VEHICLE_LENGTH_M / 2 * heading, atol=1e-6)
        assert np.all(np.abs(track.yaw) <= math.pi + 1e-12)


def test_recording_matches_a_separate_direct_libsumo_run(tmp_path):
    recording = record_scene("intersection", seed=2, duration_s=DURATION_S)
    arguments, _, _, _ = prepare_scene("intersection", 2, 0, tmp_path, DURATION_S)
    _, libsumo = require_sumo()
    direct = {}
    libsumo.start(arguments)
    try:
        for step in range(round(DURATION_S / DT_S)):
            libsumo.simulationStep()
            for vehicle in libsumo.vehicle.getIDList():
                x, y = libsumo.vehicle.getPosition(vehicle)
                direct[(vehicle, step)] = (x, y, libsumo.vehicle.getSpeed(vehicle), libsumo.vehicle.getLaneID(vehicle))
    finally:
        libsumo.close()
    recorded = _states(recording)
    assert len(recording.tracks) >= 3 and set(recorded) == set(direct)
    for key, value in recorded.items():
        assert value[3] == direct[key][3]
        np.testing.assert_allclose(value[:3], direct[key][:3], rtol=0, atol=1e-6)


def test_same_seed_same_recording_and_another_seed_another():
    first = record_scene("t-junction", seed=7, duration_s=DURATION_S)
    again = record_scene("t-junction", seed=7, duration_s=DURATION_S)
    other = record_scene("t-junction", seed=8, duration_s=DURATION_S)
    assert first.ego == again.ego and first.sumo_seed == again.sumo_seed
    assert [t.vehicle_id for t in first.tracks] == [t.vehicle_id for t in again.tracks]
    for a, b in zip(first.tracks, again.tracks):
        assert a.departure == b.departure and a.first_step == b.first_step and a.lane == b.lane
        for field in ("front_xy", "xy", "yaw", "speed", "lane_pos"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert _states(first) != _states(other)
    # scenes of one seed differ too (scene i is drawn from (seed, i))
    assert _states(record_scene("t-junction", seed=7, scene=1, duration_s=DURATION_S)) != _states(first)


def test_the_ego_comes_from_the_yielding_approach_when_one_drove_its_whole_route():
    recording = record_scene("t-junction", seed=0, duration_s=40.0)
    ego = recording.track(recording.ego)
    assert ego.departure.origin == "S" and ego.arrived
