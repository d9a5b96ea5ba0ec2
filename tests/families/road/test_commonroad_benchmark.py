"""CommonRoad benchmark scenarios: one ego planning problem among recorded obstacles (issue 15, deliverable 1).

Fixtures: ``tests/data/commonroad/ego-*.xml`` from ``make_benchmark_fixtures.py`` (the README says how).
Oracles: the generator's own numbers (``DYNAMIC``, ``STATIC``, ``EGO``), imported here, not re-derived from
the loader; CommonRoad's definition that an obstacle is absent after its last state.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad", reason="the CommonRoad tests need the extra: pip install -e '.[dev,commonroad]'")

from pa_compare.core.dynamics import BicycleParameters  # noqa: E402
from pa_compare.costs.road import RoadCostConfig, RoadPlanningProblem, road_cost_terms  # noqa: E402
from pa_compare.families.road.closed_loop import (  # noqa: E402
    arrival_steps,
    make_road_predictor,
    others_for,
    simulate_road,
)
from pa_compare.families.road.commonroad import CommonRoadError, EgoPlacementError, load_commonroad  # noqa: E402
from pa_compare.families.road.episode import make_vehicle_planners  # noqa: E402
from pa_compare.families.road.metrics import collision, collision_steps, min_gap_m  # noqa: E402
from pa_compare.families.road.scenario import ABSENT_POSITION_M  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "data" / "commonroad"
OBSTACLES_2020A = DATA / "ego-obstacles-2020a.xml"
TIME_GOAL_2020A = DATA / "ego-time-goal-2020a.xml"
OBSTACLES_2018B = DATA / "ego-obstacles-2018b.xml"
LATE_2020A = DATA / "ego-late-obstacle-2020a.xml"
_spec = importlib.util.spec_from_file_location("make_benchmark_fixtures", DATA / "make_benchmark_fixtures.py")
FIXTURE = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(FIXTURE)

TINY_MPPI = {
    "mppi": {
        "num_samples": 32,
        "temperature": 1.7,
        "noise_covariance": ((4.0, 0.0), (0.0, 0.1)),
        "warmup_iterations": 1,
        "iterations_per_step": 1,
        "num_logged_rollouts": 2,
    }
}


def _run(path: Path, max_time_s: float = 2.0, **overrides):
    scenario = load_commonroad(path, max_time_s=max_time_s, planner_options=TINY_MPPI, **overrides)
    log = simulate_road(scenario, make_vehicle_planners(scenario, "mppi", 0.0, 0), scenario.initial_states(0))
    return scenario, log


@pytest.mark.parametrize("path", [OBSTACLES_2020A, OBSTACLES_2018B], ids=["2020a", "2018b"])
def test_ego_and_recorded_obstacles_load(path: Path) -> None:
    scenario = load_commonroad(path)
    assert scenario.num_vehicles == 1
    (ego,) = scenario.vehicles
    assert ego.route == (1, 2)
    assert ego.start_progress_m == pytest.approx(FIXTURE.EGO[0])
    assert ego.goal_progress_m == pytest.approx(FIXTURE.GOAL_X)
    assert ego.goal_window_steps is None
    assert scenario.max_time_s == pytest.approx(6.0)
    by_name = {other.name: other for other in scenario.replayed}
    assert set(by_name) == {f"obstacle_{row[0]}" for row in FIXTURE.DYNAMIC + FIXTURE.STATIC}
    for obstacle_id, x, y, v, count in FIXTURE.DYNAMIC:
        other = by_name[f"obstacle_{obstacle_id}"]
        assert not other.static and other.first_step == 0 and len(other.states) == count
        expected = np.array([(sx, sy, 0.0, sv) for _, sx, sy, sv in FIXTURE._states(x, y, v, count)])
        np.testing.assert_allclose(other.states, expected, atol=1e-9)
        assert (other.length_m, other.width_m) == (4.5, 1.8)
    ((static_id, sx, sy),) = FIXTURE.STATIC
    parked = by_name[f"obstacle_{static_id}"]
    assert parked.static and parked.present(np.arange(1000)).all()
    np.testing.assert_allclose(parked.states, [[sx, sy, 0.0, 0.0]])
    # The dynamic obstacles are predicted along their lanes (the right lane 1 -> 2, the left 3 -> 4).
    assert by_name["obstacle_100"].route == (1, 2) and by_name["obstacle_101"].route == (3, 4)
    assert len(scenario.predicted_references) == 1 + 3


def test_2018b_and_2020a_load_the_same() -> None:
    new, old = load_commonroad(OBSTACLES_2020A), load_commonroad(OBSTACLES_2018B)
    assert new.vehicles[0] == dataclasses.replace(old.vehicles[0], name=new.vehicles[0].name)
    for a, b in zip(sorted(new.replayed, key=lambda o: o.name), sorted(old.replayed, key=lambda o: o.name)):
        assert a.name == b.name and a.static == b.static and a.route == b.route
        np.testing.assert_allclose(a.states, b.states)


def test_time_only_goal_routes_along_successors_and_scores_the_window() -> None:
    scenario = load_commonroad(TIME_GOAL_2020A)
    (ego,) = scenario.vehicles
    assert ego.route == (1, 2)  # along lanelet 1's successors
    assert ego.goal_window_steps == (30, 60)
    assert ego.goal_progress_m == pytest.approx(200.0)  # the end of the route
    steps = 61
    progress = np.full((steps, 1), 50.0)
    on_route = np.zeros((steps, 1))
    assert arrival_steps(scenario, progress, on_route)[0] == 30  # on the route: arrives when the window opens
    off_route = on_route.copy()
    off_route[:35] = 5.0  # 5 m left of the centre line: off lane 1 (room 1.75 m)
    assert arrival_steps(scenario, progress, off_route)[0] == 35
    assert arrival_steps(scenario, progress[:30], on_route[:30])[0] == -1  # the episode ends before the window


@pytest.mark.parametrize("path", [OBSTACLES_2020A, TIME_GOAL_2020A, OBSTACLES_2018B], ids=["2020a", "time", "2018b"])
def test_closed_loop_replays_obstacles_exactly(path: Path) -> None:
    scenario, log = _run(path)
    steps = log.num_steps
    assert log.replayed_names == tuple(other.name for other in scenario.replayed)
    for j, other in enumerate(scenario.replayed):
        present = log.replayed_present[:, j]
        if other.static:
            assert present.all()
            np.testing.assert_array_equal(log.replayed_states[:, j, :4], np.repeat(other.states, steps + 1, axis=0))
            continue
        last = min(other.last_step, steps)
        assert present[: last + 1].all() and not present[last + 1 :].any()
        np.testing.assert_array_equal(log.replayed_states[: last + 1, j, :4], other.states[: last + 1])
        assert np.isnan(log.replayed_states[last + 1 :, j]).all()
    assert log.states.shape == (steps + 1, 1, 5) and np.all(np.isfinite(log.states))
    assert not collision(log)


def test_an_ended_obstacle_is_gone_from_the_collision_term_and_metrics() -> None:
    scenario, log = _run(OBSTACLES_2020A)
    j = [other.name for other in scenario.replayed].index("obstacle_102")
    assert scenario.replayed[j].last_step == 15
    assert log.replayed_present[15, j] and not log.replayed_present[16:, j].any()
    assert np.isnan(log.replayed_prediction_means[16:, j]).all()
    assert np.isfinite(log.replayed_prediction_means[:16, j]).all()
    # What the ego's collision term sees of it after step 15: parked 10^6 m away.
    table, present = scenario.replay_table()
    assert not present[16, j]
    np.testing.assert_allclose(table[16, j, :2], [ABSENT_POSITION_M[0] + 100.0 * j, ABSENT_POSITION_M[1]])
    model = make_road_predictor(scenario)
    dynamic = list(scenario.predicted_replayed)
    joint = np.concatenate((scenario.initial_states(0), table[16, dynamic]))
    others = others_for(0, model.predict(joint), scenario)
    row = dynamic.index(j)  # its row among the ego's others (the dynamic ones first, then the static one)
    assert np.all(np.linalg.norm(others.circles[:, row], axis=-1) > 1e5)
    # The metrics skip it once absent: moving its parked state onto the ego changes nothing.
    moved = log.replayed_states.copy()
    moved[20, j] = log.states[20, 0]
    assert not collision_steps(dataclasses.replace(log, replayed_states=moved))[20]


def test_obstacles_count_in_collision_and_min_gap() -> None:
    scenario, log = _run(OBSTACLES_2020A, max_time_s=0.5)
    j = [other.name for other in scenario.replayed].index("obstacle_101")
    moved = log.replayed_states.copy()
    moved[3, j] = log.states[3, 0]
    hit = dataclasses.replace(log, replayed_states=moved)
    assert collision(hit) and min_gap_m(hit) == 0.0
    gap = min(
        np.min(np.linalg.norm(log.states[:, 0, :2] - log.replayed_states[:, k, :2], axis=-1))
        for k in range(log.num_replayed)
    )
    assert min_gap_m(log) == pytest.approx(gap)


def test_the_collision_term_sees_a_parked_obstacle_in_the_ego_lane() -> None:
    scenario = load_commonroad(OBSTACLES_2020A)
    model = make_road_predictor(scenario)
    table, _ = scenario.replay_table()
    joint = np.concatenate((scenario.nominal_states(), table[0, list(scenario.predicted_replayed)]))
    predictions = model.predict(joint)
    static_row = len(scenario.predicted_replayed)  # after the dynamic ones
    problem = RoadPlanningProblem(
        scenario.nominal_states()[0],
        scenario.references[0],
        predictions.predictions[0],
        others_for(0, predictions, scenario),
        scenario.footprint,
    )
    assert problem.others.count == 4
    ((_, sx, sy),) = FIXTURE.STATIC
    np.testing.assert_allclose(problem.others.circles[:, static_row].mean(axis=1), np.tile([sx, sy], (20, 1)))
    # A plan standing on the parked car's spot pays the collision term; one 30 m short of it does not.
    horizon = scenario.horizon_steps
    on = np.tile([sx, sy, 0.0, 0.0, 0.0], (horizon + 1, 1))
    short = np.tile([sx - 30.0, sy, 0.0, 0.0, 0.0], (horizon + 1, 1))
    controls = np.zeros((horizon, 2))
    cost = RoadCostConfig()
    assert road_cost_terms(on, controls, problem, cost)["collision"] > 1.0
    assert road_cost_terms(short, controls, problem, cost)["collision"] < 1e-6


def _edited(tmp_path: Path, source: Path, old: str, new: str) -> Path:
    text = source.read_text()
    assert old in text
    path = tmp_path / source.name
    path.write_text(text.replace(old, new, 1))
    return path


def _ego_position(x: float, y: float) -> str:
    return f"<position>\n        <point>\n          <x>{x}</x>\n          <y>{y}</y>"


def test_an_ego_overlapping_an_obstacle_is_a_clear_error(tmp_path: Path) -> None:
    source = OBSTACLES_2020A.read_text()
    start = source.index("<planningProblem")
    head, tail = source[:start], source[start:]
    x0 = f"<x>{FIXTURE.EGO[0]}</x>"
    assert x0 in tail
    path = tmp_path / "overlap.xml"
    path.write_text(head + tail.replace(x0, "<x>46.0</x>", 1))  # on obstacle 100 (x = 45 m)
    with pytest.raises(EgoPlacementError, match=r"overlap\.xml: planning problem 300.*overlaps obstacle_100"):
        load_commonroad(path)


def test_an_ego_on_no_lane_is_a_clear_error(tmp_path: Path) -> None:
    source = OBSTACLES_2018B.read_text()
    start = source.index("<planningProblem")
    head, tail = source[:start], source[start:]
    y0 = f"<y>{FIXTURE.EGO[1]}</y>"
    assert y0 in tail
    path = tmp_path / "offroad.xml"
    path.write_text(head + tail.replace(y0, "<y>30.0</y>", 1))
    with pytest.raises(EgoPlacementError, match=r"offroad\.xml: planning problem 300.*on no lanelet"):
        load_commonroad(path)


def test_a_trajectory_with_a_gap_is_refused(tmp_path: Path) -> None:
    text = OBSTACLES_2018B.read_text()
    # A trajectory with a hole (steps 1 -> 3) is refused naming the obstacle.
    broken = text.replace("<time><exact>2</exact></time>", "<time><exact>3</exact></time>", 1)
    path = tmp_path / "hole.xml"
    path.write_text(broken)
    with pytest.raises(CommonRoadError, match=r"hole\.xml: obstacle \d+: its trajectory's time steps"):
        load_commonroad(path)


def test_what_cannot_place_the_ego_and_what_is_a_broken_scene(tmp_path: Path) -> None:
    """Placement (skipped by ``run FILE.xml`` and ``table-3``) against other content errors (usage errors)."""
    source = OBSTACLES_2020A.read_text()
    start = source.index("<planningProblem")
    head, tail = source[:start], source[start:]

    def edited(name: str, old: str, new: str) -> Path:
        assert old in tail
        path = tmp_path / name
        path.write_text(head + tail.replace(old, new, 1))
        return path

    turned = edited(
        "turned.xml", "<orientation>\n        <exact>0.0</exact>", "<orientation>\n        <exact>3.14159</exact>"
    )
    with pytest.raises(EgoPlacementError, match=r"turned\.xml: planning problem 300.*opposes the driving direction"):
        load_commonroad(turned)
    # A car 4 m wide on the 3.5 m right lane's centre line overhangs the road's right edge (y = -3.5 m).
    with pytest.raises(EgoPlacementError, match=r"planning problem 300.*spawned off-road: footprint"):
        load_commonroad(OBSTACLES_2020A, vehicle=BicycleParameters(width_m=4.0))
    # A goal on the left lane is unreachable from the right one: the scene is broken, not unplaceable.
    goal = edited(
        "goal.xml",
        f"<x>{FIXTURE.GOAL_X}</x>\n            <y>{-1.75}</y>",
        f"<x>{FIXTURE.GOAL_X}</x>\n            <y>1.75</y>",
    )
    with pytest.raises(CommonRoadError, match="no chain of successors") as caught:
        load_commonroad(goal)
    assert not isinstance(caught.value, EgoPlacementError)


def test_an_obstacle_entering_late_is_absent_before_its_initial_time_step() -> None:
    """CommonRoad's definition, through commonroad-io (the oracle): an obstacle occupies space from its initial
    state's time step to its last state's; the loader and the closed loop honour both ends."""
    from commonroad.common.file_reader import CommonRoadFileReader

    obstacle_id, _, _, _, first, count = FIXTURE.LATE
    cr_scenario, _ = CommonRoadFileReader(str(LATE_2020A)).open()
    recorded = cr_scenario.obstacle_by_id(obstacle_id)
    assert recorded.initial_state.time_step == first
    occupied = [k for k in range(80) if recorded.occupancy_at_time(k) is not None]
    assert occupied == list(range(first, first + count))
    scenario, log = _run(LATE_2020A, max_time_s=5.0)
    j = [other.name for other in scenario.replayed].index(f"obstacle_{obstacle_id}")
    late = scenario.replayed[j]
    assert (late.first_step, late.last_step) == (first, first + count - 1)
    expected = np.array([(x, y, 0.0, v) for _, x, y, v in FIXTURE.late_states()])
    np.testing.assert_allclose(late.states, expected, atol=1e-9)
    steps = np.arange(log.num_steps + 1)
    np.testing.assert_array_equal(np.flatnonzero(late.present(steps)), occupied)
    np.testing.assert_array_equal(log.replayed_present[:, j], late.present(steps))
    np.testing.assert_array_equal(log.replayed_states[first : first + count, j, :4], expected)
    assert np.isnan(log.replayed_states[:first, j]).all() and np.isnan(log.replayed_states[first + count :, j]).all()
    # Before it enters, the ego's collision term sees it parked far away, not at its first recorded state.
    table, present = scenario.replay_table()
    assert not present[first - 1, j] and present[first, j]
    assert np.linalg.norm(table[first - 1, j, :2] - expected[0, :2]) > 1e5
    # The other obstacles are unchanged by the late one.
    base = load_commonroad(OBSTACLES_2020A)
    for a, b in zip(base.replayed, [other for other in scenario.replayed if other.name != late.name]):
        assert a.name == b.name and a.first_step == b.first_step
        np.testing.assert_array_equal(a.states, b.states)


def test_an_obstacle_initial_time_step_that_is_no_whole_number_is_refused(tmp_path: Path) -> None:
    text = LATE_2020A.read_text()
    obstacle = text.index(f'<dynamicObstacle id="{FIXTURE.LATE[0]}">')
    first = f"<exact>{FIXTURE.LATE[4]}</exact>"
    assert first in text[obstacle:]
    for bad in ("-3", "2.5", "x"):
        path = tmp_path / "bad-start.xml"
        path.write_text(text[:obstacle] + text[obstacle:].replace(first, f"<exact>{bad}</exact>", 1))
        with pytest.raises(CommonRoadError, match=r"bad-start\.xml: .*line \d+ \(in dynamicObstacle 103\)") as caught:
            load_commonroad(path)
        assert repr(bad) in str(caught.value), caught.value
