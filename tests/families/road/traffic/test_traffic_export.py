"""Scenes as CommonRoad XML: commonroad-io reads them back, with the recording's states."""

import json

import numpy as np
import pytest
from commonroad.common.file_reader import CommonRoadFileReader

from pa_compare.families.road.commonroad import load_commonroad
from pa_compare.families.road.traffic.export import (
    lanelet_ids,
    scene_entering,
    scene_obstacles,
    scene_window,
    sidecar_path,
    write_scene,
)
from pa_compare.families.road.traffic.record import record_scene

ATOL = 1e-6  # the XML has 6 decimals


@pytest.fixture(scope="module", params=["intersection", "lane-merge"])
def scene(request, tmp_path_factory):
    recording = record_scene(request.param, seed=0, duration_s=25.0)  # 4 and 3 obstacles
    path, sidecar = write_scene(recording, tmp_path_factory.mktemp("scene") / "scene_000.xml")
    return recording, path, sidecar


def test_the_file_has_one_planning_problem_and_the_other_vehicles_as_obstacles(scene):
    recording, path, _ = scene
    cr_scenario, problems = CommonRoadFileReader(str(path)).open()
    first, last = scene_window(recording)
    present = [t for t in recording.tracks if t.vehicle_id != recording.ego and t.first_step <= first < t.last_step]
    assert len(problems.planning_problem_dict) == 1
    assert len(cr_scenario.dynamic_obstacles) == len(present) == len(scene_obstacles(recording)) >= 1
    assert len(cr_scenario.lanelet_network.lanelets) == len(recording.lanes)
    by_id = {obstacle.obstacle_id: obstacle for obstacle in cr_scenario.dynamic_obstacles}
    sidecar = json.loads(sidecar_path(path).read_text())
    for obstacle_id, about in sidecar["obstacles"].items():
        track = recording.track(about["sumo_id"])
        obstacle = by_id[int(obstacle_id)]
        states = [obstacle.initial_state] + list(obstacle.prediction.trajectory.state_list)
        inside = (track.steps >= first) & (track.steps <= last)
        assert [s.time_step for s in states] == list(track.steps[inside] - first)
        np.testing.assert_allclose([s.position for s in states], track.xy[inside], atol=ATOL)
        np.testing.assert_allclose([s.orientation for s in states], track.yaw[inside], atol=ATOL)
        np.testing.assert_allclose([s.velocity for s in states], track.speed[inside], atol=ATOL)
    # every vehicle in the network during the scene is the ego, an obstacle or listed as entering it
    during = {t.vehicle_id for t in recording.tracks if t.first_step <= last and t.last_step >= first}
    named = {about["sumo_id"] for about in sidecar["obstacles"].values()} | set(sidecar["entering"])
    assert during == named | {recording.ego}
    assert set(sidecar["entering"]) == {t.vehicle_id for t in scene_entering(recording)}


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
