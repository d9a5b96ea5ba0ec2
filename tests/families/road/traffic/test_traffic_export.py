"""Scenes as CommonRoad XML: commonroad-io reads them back, with the recording's states."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from commonroad.common.file_reader import CommonRoadFileReader

from pa_compare.families.road.commonroad import load_commonroad
from pa_compare.families.road.traffic.demand import VEHICLE_LENGTH_M
from pa_compare.families.road.traffic.export import (
    SIDECAR_FORMAT,
    lanelet_ids,
    scene_not_in_xml,
    scene_obstacles,
    scene_window,
    sidecar_path,
    write_scene,
)
from pa_compare.families.road.traffic.record import DT_S, record_scene

ATOL = 1e-6  # the XML has 6 decimals


# Seeds whose scenes have few obstacles, among them vehicles entering and leaving during the scene, and in
# the intersection one vehicle recorded at one step only (the sidecar's "not_in_xml"): 6 and 4 obstacles.
# Seed 0 had 11 and 12 (none at one step), and importing it (a conflict search over every pair of
# vehicles) took most of the ego-route test's time.
SEEDS = {"intersection": 8, "lane-merge": 13}


@pytest.fixture(scope="module", params=["intersection", "lane-merge"])
def scene(request, tmp_path_factory):
    recording = record_scene(request.param, seed=SEEDS[request.param], duration_s=25.0)
    path, sidecar = write_scene(recording, tmp_path_factory.mktemp("scene") / "scene_000.xml")
    return recording, path, sidecar


def test_the_file_has_one_planning_problem_and_every_other_vehicle_as_an_obstacle(scene):
    recording, path, _ = scene
    cr_scenario, problems = CommonRoadFileReader(str(path)).open()
    first, last = scene_window(recording)

    def steps_in_scene(track):
        return int(np.sum((track.steps >= first) & (track.steps <= last)))

    others = [t for t in recording.tracks if t.vehicle_id != recording.ego and steps_in_scene(t) >= 1]
    held = [t for t in others if steps_in_scene(t) >= 2]  # a CommonRoad trajectory needs a second state
    assert len(problems.planning_problem_dict) == 1
    assert len(cr_scenario.dynamic_obstacles) == len(held) == len(scene_obstacles(recording)) >= 1
    assert any(t.first_step > first for t in held) and any(t.last_step < last for t in held)  # entering, leaving
    assert len(cr_scenario.lanelet_network.lanelets) == len(recording.lanes)
    by_id = {obstacle.obstacle_id: obstacle for obstacle in cr_scenario.dynamic_obstacles}
    sidecar = json.loads(sidecar_path(path).read_text())
    assert sidecar["format"] == SIDECAR_FORMAT
    for obstacle_id, about in sidecar["obstacles"].items():
        track = recording.track(about["sumo_id"])
        obstacle = by_id[int(obstacle_id)]
        states = [obstacle.initial_state] + list(obstacle.prediction.trajectory.state_list)
        inside = (track.steps >= first) & (track.steps <= last)
        assert [s.time_step for s in states] == list(track.steps[inside] - first)
        np.testing.assert_allclose([s.position for s in states], track.xy[inside], atol=ATOL)
        np.testing.assert_allclose([s.orientation for s in states], track.yaw[inside], atol=ATOL)
        np.testing.assert_allclose([s.velocity for s in states], track.speed[inside], atol=ATOL)
    # every vehicle in the network during the scene is the ego, an obstacle or, at one step only, in the sidecar
    named = {about["sumo_id"] for about in sidecar["obstacles"].values()}
    assert named == {t.vehicle_id for t in held}
    assert set(sidecar["not_in_xml"]) == {t.vehicle_id for t in others if steps_in_scene(t) == 1}
    assert set(sidecar["not_in_xml"]) == {t.vehicle_id for t in scene_not_in_xml(recording)}


def test_the_planning_problem_is_the_egos_start_and_end_and_the_sidecar_its_trajectory(scene):
    recording, path, sidecar_file = scene
    _, problems = CommonRoadFileReader(str(path)).open()
    (problem,) = problems.planning_problem_dict.values()
    ego = recording.track(recording.ego)
    start = problem.initial_state
    assert start.time_step == 0
    np.testing.assert_allclose(start.position, ego.xy[0], atol=ATOL)
    np.testing.assert_allclose([start.orientation, start.velocity], [ego.yaw[0], ego.speed[0]], atol=ATOL)
    (goal,) = problem.goal.state_list
    np.testing.assert_allclose([goal.position.rect_center.x, goal.position.rect_center.y], ego.xy[-1], atol=ATOL)
    assert goal.time_step.start == 0 and goal.time_step.end >= len(ego.speed) - 1
    sidecar = json.loads(sidecar_file.read_text())
    assert sidecar["planning_problem_id"] == problem.planning_problem_id
    human = sidecar["ego"]
    assert human["sumo_id"] == recording.ego and human["time_step"] == list(range(len(ego.speed)))
    np.testing.assert_array_equal(np.stack((human["x"], human["y"]), axis=1), ego.xy)
    np.testing.assert_array_equal(human["v"], ego.speed)
    assert human["lane"] == list(ego.lane)
    lanelets = lanelet_ids(recording)
    assert human["lanelet"] == [lanelets[lane] for lane in ego.lane]
    assert {sidecar["lanelets"][str(i)] for i in human["lanelet"]} == set(ego.lane)


def test_the_road_family_loads_the_scene_with_the_egos_route(scene):
    recording, path, _ = scene
    loaded = load_commonroad(path)
    (vehicle,) = loaded.vehicles
    lanelets = lanelet_ids(recording)
    ego = recording.track(recording.ego)
    assert lanelets[ego.lane[0]] == vehicle.route[0] and lanelets[ego.lane[-1]] == vehicle.route[-1]


def _fcd_tracks(fcd):
    """SUMO's own fcd output: ``{vehicle id: (steps, front x, front y, angle, speed)}``, the oracle."""
    rows = {}
    for timestep in ET.parse(fcd).getroot().iter("timestep"):
        step = round(float(timestep.get("time")) / DT_S)
        for vehicle in timestep.iter("vehicle"):
            rows.setdefault(vehicle.get("id"), []).append(
                (step, *(float(vehicle.get(key)) for key in ("x", "y", "angle", "speed")))
            )
    return {vehicle: np.array(values) for vehicle, values in rows.items()}


def test_a_vehicle_entering_and_leaving_late_is_an_obstacle_with_its_own_time_window(tmp_path):
    """Against SUMO's fcd output of the same run: a vehicle that enters after the ego and leaves before the
    scene ends is a dynamic obstacle from its first to its last recorded step (positions of the middle of the
    car, speeds), and the road family replays it present exactly then."""
    fcd = tmp_path / "fcd.xml"
    # Seed 36: five other vehicles, one of them entering at step 21 and leaving at 159 of 171 (seed 0: ten,
    # two such); the import's conflict search over every pair of vehicles was most of the test's time.
    recording = record_scene("t-junction", seed=36, duration_s=25.0, fcd_output=fcd)
    path, _ = write_scene(recording, tmp_path / "scene_000.xml")
    sumo = _fcd_tracks(fcd)
    ego_first = int(sumo[recording.ego][0, 0])
    ego_last = int(sumo[recording.ego][-1, 0])
    late = [
        vehicle
        for vehicle, rows in sumo.items()
        if vehicle != recording.ego and ego_first < rows[0, 0] and rows[-1, 0] < ego_last
    ]
    assert late, "the scene should have a vehicle entering after the ego and leaving before it"
    sidecar = json.loads(sidecar_path(path).read_text())
    obstacle_of = {about["sumo_id"]: int(obstacle_id) for obstacle_id, about in sidecar["obstacles"].items()}
    cr_scenario, _ = CommonRoadFileReader(str(path)).open()
    loaded = load_commonroad(path)
    replayed = {other.name: other for other in loaded.replayed}
    for vehicle in late:
        rows = sumo[vehicle]
        steps = rows[:, 0].astype(int) - ego_first
        obstacle = cr_scenario.obstacle_by_id(obstacle_of[vehicle])
        states = [obstacle.initial_state] + list(obstacle.prediction.trajectory.state_list)
        assert [s.time_step for s in states] == steps.tolist()
        assert obstacle.initial_state.time_step == steps[0] > 0
        yaw = np.radians(90.0 - rows[:, 3])  # SUMO: degrees clockwise from north
        middle = rows[:, 1:3] - 0.5 * VEHICLE_LENGTH_M * np.stack((np.cos(yaw), np.sin(yaw)), axis=1)
        np.testing.assert_allclose([s.position for s in states], middle, atol=ATOL)
        np.testing.assert_allclose([s.velocity for s in states], rows[:, 4], atol=ATOL)
        np.testing.assert_allclose(np.cos([s.orientation for s in states]), np.cos(yaw), atol=ATOL)
        # the import: present from its first to its last step, with those states
        other = replayed[f"obstacle_{obstacle_of[vehicle]}"]
        assert (other.first_step, other.last_step) == (steps[0], steps[-1])
        window = np.arange(steps[0] - 3, steps[-1] + 4)
        np.testing.assert_array_equal(other.present(window), (window >= steps[0]) & (window <= steps[-1]))
        np.testing.assert_allclose(other.states[:, :2], middle, atol=ATOL)
        np.testing.assert_allclose(other.states[:, 3], rows[:, 4], atol=ATOL)
        table, present = loaded.replay_table()
        j = list(replayed).index(other.name)
        assert not present[steps[0] - 1, j] and present[steps[0] : steps[-1] + 1, j].all()
        if steps[-1] + 1 < len(present):
            assert not present[steps[-1] + 1 :, j].any()
