"""Write the CommonRoad benchmark-style fixtures (one ego planning problem among recorded obstacles).

Run from the repository root (needs the ``commonroad`` extra)::

    python tests/data/commonroad/make_benchmark_fixtures.py

- ``ego-obstacles-2020a.xml``: a straight two-lane road (eastbound, lanelets 1 -> 2 on the right, 3 -> 4 on
  the left, x in [0, 200] m); the ego starts on lanelet 1 at x = 20 m, 8 m/s, and has a goal rectangle on
  lanelet 2 at x = 180 m. Dynamic obstacles: 100 ahead in the ego's lane (x = 45 m, 5 m/s, 60 steps), 101
  in the left lane (x = 10 m, 9 m/s, 60 steps), 102 in the left lane ahead (x = 60 m, 6 m/s) whose
  trajectory ends early, at step 15. Static obstacle 200: parked in the ego's lane at x = 150 m.
- ``ego-time-goal-2020a.xml``: the same road and obstacles, the goal only a time interval [30, 60] and a
  velocity interval [0, 20] m/s (no position).
- ``ego-obstacles-2018b.xml``: the first file's content in the 2018b format, written as text here
  (commonroad-io writes 2020a only).
- ``ego-late-obstacle-2020a.xml``: the first file plus obstacle 103 (``LATE``), which enters the left lane at
  x = 0 at time step 12 (its initial state's time step) at 10 m/s and is recorded for 30 steps (to step 41):
  a vehicle entering and leaving a recorded scene, as CommonRoad's dataset converters write one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely
from commonroad.common.common_lanelet import LaneletType
from commonroad.common.file_writer import CommonRoadFileWriter
from commonroad.common.util import FileFormat, Interval
from commonroad.common.writer.file_writer_interface import OverwriteExistingFile
from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
from commonroad.geometry.occupancy.rect_occupancy import RectOccupancy
from commonroad.planning.goal import GoalRegion
from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
from commonroad.prediction.prediction import TrajectoryPrediction
from commonroad.scenario.lanelet import Lanelet
from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle
from commonroad.scenario.scenario import Scenario, ScenarioID
from commonroad.scenario.state import CustomState, InitialState
from commonroad.scenario.trajectory import Trajectory

HERE = Path(__file__).parent
DT = 0.1
W = 3.5
LANELETS = (  # id, x0, x1, y right bound, successor, predecessor
    (1, 0.0, 100.0, -W, 2, None),
    (2, 100.0, 200.0, -W, None, 1),
    (3, 0.0, 100.0, 0.0, 4, None),
    (4, 100.0, 200.0, 0.0, None, 3),
)
#: id, x, y, speed (m/s), number of recorded states (initial state included)
DYNAMIC = ((100, 45.0, -W / 2, 5.0, 61), (101, 10.0, W / 2, 9.0, 61), (102, 60.0, W / 2, 6.0, 16))
STATIC = ((200, 150.0, -W / 2),)
#: id, x, y, speed (m/s), first time step, number of recorded states (initial state included)
LATE = (103, 0.0, W / 2, 10.0, 12, 30)
EGO = (20.0, -W / 2, 8.0)
GOAL_X = 180.0


def _states(x: float, y: float, v: float, count: int) -> list[tuple[int, float, float, float]]:
    return [(k, round(x + v * DT * k, 6), y, v) for k in range(count)]


def late_states() -> list[tuple[int, float, float, float]]:
    """``LATE``'s recorded states: ``(time step, x, y, speed)``."""
    _, x, y, v, first, count = LATE
    return [(first + k, sx, sy, sv) for k, sx, sy, sv in _states(x, y, v, count)]


def _scenario(time_goal: bool, late: bool = False) -> tuple[Scenario, PlanningProblemSet]:
    scenario = Scenario(dt=DT, scenario_id=ScenarioID(map_name="EgoObstacles", map_id=1))
    for lane_id, x0, x1, y, succ, pred in LANELETS:
        left = np.array([[x0, y + W], [x1, y + W]])
        right = np.array([[x0, y], [x1, y]])
        scenario.lanelet_network.add_lanelet(
            Lanelet(
                left,
                0.5 * (left + right),
                right,
                lane_id,
                predecessor=[pred] if pred else [],
                successor=[succ] if succ else [],
                lanelet_type={LaneletType.HIGHWAY},
            )
        )
    for obstacle_id, x, y, v, count in DYNAMIC:
        states = _states(x, y, v, count)
        initial = InitialState(
            position=np.array(states[0][1:3]), orientation=0.0, velocity=v, time_step=0, yaw_rate=0.0, slip_angle=0.0
        )
        trajectory = Trajectory(
            1,
            [
                CustomState(position=np.array([sx, sy]), orientation=0.0, velocity=sv, time_step=k)
                for k, sx, sy, sv in states[1:]
            ],
        )
        shape = RectObstacleShape(width=1.8, length=4.5)
        scenario.add_objects(
            DynamicObstacle(obstacle_id, ObstacleType.CAR, shape, initial, TrajectoryPrediction(trajectory, shape))
        )
    if late:
        (k0, x0, y0, v0), *rest = late_states()
        shape = RectObstacleShape(width=1.8, length=4.5)
        initial = InitialState(
            position=np.array([x0, y0]), orientation=0.0, velocity=v0, time_step=k0, yaw_rate=0.0, slip_angle=0.0
        )
        trajectory = Trajectory(
            rest[0][0],
            [
                CustomState(position=np.array([sx, sy]), orientation=0.0, velocity=sv, time_step=k)
                for k, sx, sy, sv in rest
            ],
        )
        scenario.add_objects(
            DynamicObstacle(LATE[0], ObstacleType.CAR, shape, initial, TrajectoryPrediction(trajectory, shape))
        )
    for obstacle_id, x, y in STATIC:
        initial = InitialState(
            position=np.array([x, y]), orientation=0.0, velocity=0.0, time_step=0, yaw_rate=0.0, slip_angle=0.0
        )
        scenario.add_objects(
            StaticObstacle(obstacle_id, ObstacleType.PARKED_VEHICLE, RectObstacleShape(width=1.8, length=4.5), initial)
        )
    ego = InitialState(
        position=np.array(EGO[:2]), orientation=0.0, velocity=EGO[2], time_step=0, yaw_rate=0.0, slip_angle=0.0
    )
    if time_goal:
        goal = GoalRegion([CustomState(time_step=Interval(30, 60), velocity=Interval(0.0, 20.0))])
    else:
        shape = RectOccupancy(rect_center=shapely.Point(GOAL_X, -W / 2), width=W, length=4.0, orientation=0.0)
        goal = GoalRegion([CustomState(position=shape, time_step=Interval(0, 60))])
    problems = PlanningProblemSet([PlanningProblem(300, ego, goal)])
    return scenario, problems


def write_2020a(path: Path, time_goal: bool, late: bool = False) -> None:
    scenario, problems = _scenario(time_goal, late)
    writer = CommonRoadFileWriter(
        scenario,
        problems,
        "pa-compare",
        "pa-compare tests",
        "make_benchmark_fixtures.py",
        set(),
        file_format=FileFormat.XML,
    )
    writer.write_to_file(str(path), OverwriteExistingFile.ALWAYS)


def _point(x: float, y: float) -> str:
    return f"<point><x>{x}</x><y>{y}</y></point>"


def _state_2018b(tag: str, k: int, x: float, y: float, v: float) -> str:
    return (
        f"<{tag}><position>{_point(x, y)}</position><orientation><exact>0.0</exact></orientation>"
        f"<time><exact>{k}</exact></time><velocity><exact>{v}</exact></velocity>"
        f"<acceleration><exact>0.0</exact></acceleration></{tag}>"
    )


def write_2018b(path: Path) -> None:
    rect = "<shape><rectangle><length>4.5</length><width>1.8</width></rectangle></shape>"
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<commonRoad commonRoadVersion="2018b" benchmarkID="ZAM_EgoObstacles-1_1_T-1" date="2026-01-15" '
        'author="pa-compare" affiliation="pa-compare tests" source="make_benchmark_fixtures.py" tags="highway" timeStepSize="0.1">',
    ]
    for lane_id, x0, x1, y, succ, pred in LANELETS:
        parts.append(f'<lanelet id="{lane_id}">')
        parts.append(f"<leftBound>{_point(x0, y + W)}{_point(x1, y + W)}</leftBound>")
        parts.append(f"<rightBound>{_point(x0, y)}{_point(x1, y)}</rightBound>")
        if pred:
            parts.append(f'<predecessor ref="{pred}"/>')
        if succ:
            parts.append(f'<successor ref="{succ}"/>')
        parts.append("</lanelet>")
    for obstacle_id, x, y in STATIC:
        parts.append(f'<obstacle id="{obstacle_id}"><role>static</role><type>parkedVehicle</type>{rect}')
        parts.append(_state_2018b("initialState", 0, x, y, 0.0) + "</obstacle>")
    for obstacle_id, x, y, v, count in DYNAMIC:
        states = _states(x, y, v, count)
        parts.append(f'<obstacle id="{obstacle_id}"><role>dynamic</role><type>car</type>{rect}')
        parts.append(_state_2018b("initialState", *states[0]))
        parts.append("<trajectory>" + "".join(_state_2018b("state", *s) for s in states[1:]) + "</trajectory>")
        parts.append("</obstacle>")
    parts.append('<planningProblem id="300">')
    parts.append(
        _state_2018b("initialState", 0, EGO[0], EGO[1], EGO[2]).replace(
            "</initialState>",
            "<yawRate><exact>0.0</exact></yawRate><slipAngle><exact>0.0</exact></slipAngle></initialState>",
        )
    )
    parts.append(
        "<goalState><position><rectangle><length>4.0</length><width>3.5</width><orientation>0.0</orientation>"
        f"<center><x>{GOAL_X}</x><y>{-W / 2}</y></center></rectangle></position>"
        "<time><intervalStart>0</intervalStart><intervalEnd>60</intervalEnd></time></goalState>"
    )
    parts.append("</planningProblem></commonRoad>")
    path.write_text("\n".join(parts) + "\n")


if __name__ == "__main__":
    write_2020a(HERE / "ego-obstacles-2020a.xml", time_goal=False)
    write_2020a(HERE / "ego-time-goal-2020a.xml", time_goal=True)
    write_2018b(HERE / "ego-obstacles-2018b.xml")
    write_2020a(HERE / "ego-late-obstacle-2020a.xml", time_goal=False, late=True)
