"""Scenes as CommonRoad 2020a XML, with the ego's human trajectory beside each in a JSON sidecar.

A scene covers the ego's time in the network: CommonRoad time step 0 is the SUMO step at which the ego
was first recorded (``time_offset_step`` in the sidecar) and the scene ends at its last recorded step.

- lanelets: one per SUMO lane (junction-internal lanes included), ids 1.. in the order of the SUMO lane
  ids; the centre line is the lane's shape, the left and right boundaries are it offset by half the lane's
  width along the vertex normals; successors / predecessors are SUMO's connections; typed ``urban``.
- the ego: the one planning problem, id after the obstacles'. Initial state: the ego's first recorded
  state (centre position, orientation, velocity, yaw rate and slip angle 0) at time step 0. Goal: a
  rectangle ``GOAL_LENGTH_M`` long along the ego's final heading and as wide as its final lane, centred
  on its final recorded position, within time steps ``[0, last + GOAL_SLACK_STEPS]``.
- every other vehicle recorded during the scene, for at least two of its steps: a dynamic obstacle
  (``car``, 4.5 m x 1.8 m) with ids after the lanelets' (in the order of first recorded step, then SUMO
  id), with its own time window: its initial state at its first step in the scene (0 for the vehicles
  already in the network, later for those entering it at a boundary) and the rest of its time in the scene
  as a ``TrajectoryPrediction`` (positions of the middle of the car, orientation, velocity) up to its last
  step there (earlier than the scene's end for the vehicles leaving). CommonRoad defines a dynamic obstacle
  as present from its initial state's time step to its trajectory's last one; commonroad-io writes and
  reads later initial time steps, and CommonRoad's own dataset converters write them (their
  ``obstacle_start_at_zero`` option, off by default). The 2020a XSD that commonroad-io ships fixes an
  initial state's time at 0, so the file follows that schema but for those initial times, which
  ``commonroad.load_commonroad`` accepts (docs/design.md, "Human-model traffic (SUMO)").
- ``FILE.human.json`` (format ``SIDECAR_FORMAT``): what CommonRoad has no place for: the ego's recorded
  trajectory (time step, x, y, yaw, v, SUMO lane, lanelet id: the human reference), the SUMO id / driver
  type / route of the ego and of every obstacle, the vehicles recorded at only one step of the scene
  (``not_in_xml``, with that state: a CommonRoad trajectory needs a state after the initial one), the
  lanelet -> SUMO lane map, the seeds and SUMO's version, and the collisions SUMO reported. Format 1
  sidecars (scenes recorded before) held the vehicles entering after time 0 in ``entering`` instead, their
  XML only the vehicles present at time 0; the readers take both.

Numbers in the XML have ``DECIMALS`` decimals; the sidecar keeps full precision.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from pa_compare.families.road.traffic import INSTALL_HINT, MissingTrafficExtra
from pa_compare.families.road.traffic.demand import COMMON_TYPE, DRIVER_TYPES, VEHICLE_LENGTH_M, VEHICLE_WIDTH_M
from pa_compare.families.road.traffic.record import Recording, SumoLane, Track

DECIMALS = 6
#: The sidecar's format; 1: the XML held only the vehicles present at time 0, the others were in ``entering``.
SIDECAR_FORMAT = "pa-compare human reference 2"
GOAL_LENGTH_M = 4.0
GOAL_SLACK_STEPS = 20
SIDECAR_SUFFIX = ".human.json"


def _commonroad():
    try:
        from commonroad.common.common_lanelet import LaneletType  # noqa: F401
        from commonroad.common.file_writer import CommonRoadFileWriter  # noqa: F401
        from commonroad.common.util import FileFormat, Interval  # noqa: F401
        from commonroad.common.writer.file_writer_interface import OverwriteExistingFile  # noqa: F401
        from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape  # noqa: F401
        from commonroad.geometry.occupancy.rect_occupancy import RectOccupancy  # noqa: F401
        from commonroad.planning.goal import GoalRegion  # noqa: F401
        from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet  # noqa: F401
        from commonroad.prediction.prediction import TrajectoryPrediction  # noqa: F401
        from commonroad.scenario.lanelet import Lanelet  # noqa: F401
        from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType  # noqa: F401
        from commonroad.scenario.scenario import Scenario, ScenarioID  # noqa: F401
        from commonroad.scenario.state import CustomState, InitialState  # noqa: F401
        from commonroad.scenario.trajectory import Trajectory  # noqa: F401
        from shapely import Point  # noqa: F401
    except ImportError as error:
        raise MissingTrafficExtra(f"writing scenes needs commonroad-io ({error}); {INSTALL_HINT}") from error
    return locals()


def sidecar_path(xml_path: str | os.PathLike) -> Path:
    """``scene_000.xml`` -> ``scene_000.human.json``."""
    path = Path(xml_path)
    return path.with_name(path.stem + SIDECAR_SUFFIX)


def lanelet_ids(recording: Recording) -> dict[str, int]:
    """SUMO lane id -> lanelet id (1.. in the order of the SUMO ids)."""
    return {lane_id: index + 1 for index, lane_id in enumerate(sorted(recording.lanes))}


def lane_boundaries(lane: SumoLane) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(left, centre, right)`` vertices of a SUMO lane: its shape offset by half its width along the
    normals at the vertices (the mean of the adjoining segments' normals, scaled to keep the width)."""
    centre = np.asarray(lane.shape, dtype=float)
    keep = np.ones(len(centre), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(centre, axis=0), axis=1) > 1e-6
    centre = centre[keep]
    direction = np.diff(centre, axis=0)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    normal = np.stack((-direction[:, 1], direction[:, 0]), axis=1)  # left of each segment
    vertex_normal = np.vstack((normal[:1], normal[:-1] + normal[1:], normal[-1:]))
    vertex_normal /= np.linalg.norm(vertex_normal, axis=1, keepdims=True)
    # a miter: at a bend the offset grows by 1 / cos(half the bend) so both sides stay a width apart
    cosine = np.ones(len(centre))
    cosine[1:-1] = np.clip(np.sum(vertex_normal[1:-1] * normal[:-1], axis=1), 0.5, 1.0)
    offset = (0.5 * lane.width_m / cosine)[:, None] * vertex_normal
    return centre + offset, centre, centre - offset


def _round(value) -> float:
    return round(float(value), DECIMALS)


def _point(xy) -> np.ndarray:
    return np.array([_round(xy[0]), _round(xy[1])])


def scene_window(recording: Recording) -> tuple[int, int]:
    """``(first, last)`` SUMO steps of the scene: the ego's first and last recorded steps."""
    ego = recording.track(recording.ego)
    return ego.first_step, ego.last_step


def _inside(recording: Recording, track: Track) -> np.ndarray:
    """The indices of ``track``'s states inside the scene's window."""
    first, last = scene_window(recording)
    return np.flatnonzero((track.steps >= first) & (track.steps <= last))


def scene_obstacles(recording: Recording) -> list[tuple[Track, np.ndarray]]:
    """The dynamic obstacles of the scene, with the indices of their states inside it: every other vehicle
    recorded at two or more of the scene's steps (a CommonRoad trajectory needs a state after the initial
    one), in the recording's order (first step, then id)."""
    obstacles = []
    for track in recording.tracks:
        inside = _inside(recording, track)
        if track.vehicle_id != recording.ego and len(inside) >= 2:
            obstacles.append((track, inside))
    return obstacles


def scene_not_in_xml(recording: Recording) -> list[Track]:
    """The other vehicles recorded at exactly one step of the scene (its first, leaving, or its last,
    entering): no CommonRoad dynamic obstacle, kept in the sidecar."""
    return [
        track for track in recording.tracks if track.vehicle_id != recording.ego and len(_inside(recording, track)) == 1
    ]


def write_scene(recording: Recording, path: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``recording`` as CommonRoad XML at ``path`` and its human reference beside it; returns both paths."""
    cr = _commonroad()
    path = Path(path)
    first, last = scene_window(recording)
    lanelet_of = lanelet_ids(recording)
    map_name = "".join(part.capitalize() for part in recording.scenario.split("-"))
    scenario = cr["Scenario"](
        dt=recording.dt_s,
        scenario_id=cr["ScenarioID"](map_name=map_name, map_id=1, configuration_id=recording.scene + 1),
    )
    predecessors: dict[str, list[int]] = {lane_id: [] for lane_id in recording.lanes}
    for lane in recording.lanes.values():
        for successor in lane.successors:
            predecessors[successor].append(lanelet_of[lane.lane_id])
    for lane_id, lane in recording.lanes.items():
        left, centre, right = (np.round(vertices, DECIMALS) for vertices in lane_boundaries(lane))
        scenario.lanelet_network.add_lanelet(
            cr["Lanelet"](
                left,
                centre,
                right,
                lanelet_of[lane_id],
                predecessor=sorted(predecessors[lane_id]),
                successor=sorted(lanelet_of[s] for s in lane.successors),
                lanelet_type={cr["LaneletType"].URBAN},
            )
        )
    next_id = len(lanelet_of) + 1
    shape = cr["RectObstacleShape"](width=VEHICLE_WIDTH_M, length=VEHICLE_LENGTH_M)
    obstacles = {}
    for track, inside in scene_obstacles(recording):
        states = [
            dict(
                position=_point(track.xy[i]),
                orientation=_round(track.yaw[i]),
                velocity=_round(track.speed[i]),
                time_step=int(track.steps[i] - first),
            )
            for i in inside
        ]
        initial = cr["InitialState"](**states[0], acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)
        trajectory = cr["Trajectory"](states[1]["time_step"], [cr["CustomState"](**state) for state in states[1:]])
        scenario.add_objects(
            cr["DynamicObstacle"](
                next_id,
                cr["ObstacleType"].CAR,
                shape,
                initial,
                cr["TrajectoryPrediction"](trajectory, shape),
            )
        )
        obstacles[next_id] = track
        next_id += 1
    ego = recording.track(recording.ego)
    initial = cr["InitialState"](
        position=_point(ego.xy[0]),
        orientation=_round(ego.yaw[0]),
        velocity=_round(ego.speed[0]),
        time_step=0,
        yaw_rate=0.0,
        slip_angle=0.0,
    )
    goal_shape = cr["RectOccupancy"](
        rect_center=cr["Point"](*_point(ego.xy[-1])),
        width=_round(recording.lanes[ego.lane[-1]].width_m),
        length=GOAL_LENGTH_M,
        orientation=_round(ego.yaw[-1]),
    )
    goal = cr["GoalRegion"](
        [cr["CustomState"](position=goal_shape, time_step=cr["Interval"](0, last - first + GOAL_SLACK_STEPS))]
    )
    problems = cr["PlanningProblemSet"]()
    problem_id = next_id
    problems.add_planning_problem(cr["PlanningProblem"](problem_id, initial, goal))
    writer = cr["CommonRoadFileWriter"](
        scenario,
        problems,
        author="pa-compare",
        affiliation="pa-compare",
        source=f"SUMO human-model traffic: {recording.scenario}, seed {recording.seed}, scene {recording.scene}",
        tags=set(),
        decimal_precision=DECIMALS,
        file_format=cr["FileFormat"].XML,
    )
    with tempfile.TemporaryDirectory() as folder:  # a fresh file: commonroad-io prints when it replaces one
        written = Path(folder) / "scene.xml"
        writer.write_to_file(str(written), cr["OverwriteExistingFile"].ALWAYS)
        shutil.move(written, path)
    sidecar = sidecar_path(path)
    sidecar.write_text(json.dumps(_sidecar(recording, problem_id, obstacles, lanelet_of), indent=1) + "\n")
    return path, sidecar


def _sidecar(recording: Recording, problem_id: int, obstacles: dict[int, Track], lanelet_of: dict[str, int]) -> dict:
    from pa_compare.families.road.traffic import require_sumo

    first, last = scene_window(recording)
    ego = recording.track(recording.ego)
    sumo, _ = require_sumo()

    def about(track: Track) -> dict:
        departure = track.departure
        return {
            "sumo_id": track.vehicle_id,
            "driver": departure.driver,
            "origin": departure.origin,
            "route": list(departure.route),
            "depart_s": departure.time_s,
            "arrived": track.arrived,
        }

    def trajectory(track: Track) -> dict:
        inside = (track.steps >= first) & (track.steps <= last)
        return {
            "time_step": [int(step - first) for step in track.steps[inside]],
            "x": track.xy[inside, 0].tolist(),
            "y": track.xy[inside, 1].tolist(),
            "yaw": track.yaw[inside].tolist(),
            "v": track.speed[inside].tolist(),
            "lane": [lane for lane, keep in zip(track.lane, inside) if keep],
            "lanelet": [lanelet_of[lane] for lane, keep in zip(track.lane, inside) if keep],
        }

    return {
        "format": SIDECAR_FORMAT,
        "scenario": recording.scenario,
        "seed": recording.seed,
        "scene": recording.scene,
        "sumo_seed": recording.sumo_seed,
        "sumo_version": getattr(sumo, "__version__", "unknown"),
        "dt_s": recording.dt_s,
        "time_offset_step": first,
        "num_time_steps": last - first + 1,
        "planning_problem_id": problem_id,
        "ego": about(ego) | trajectory(ego),
        "obstacles": {str(obstacle_id): about(track) for obstacle_id, track in obstacles.items()},
        "not_in_xml": {track.vehicle_id: about(track) | trajectory(track) for track in scene_not_in_xml(recording)},
        "lanelets": {str(lanelet_id): lane_id for lane_id, lanelet_id in lanelet_of.items()},
        "driver_types": {name: COMMON_TYPE | attributes for name, (_, attributes) in DRIVER_TYPES.items()},
        "collisions": [
            {"time_step": step - first, "collider": collider, "victim": victim}
            for step, collider, victim in recording.collisions
            if first <= step <= last
        ],
    }


def record_scenes(
    name: str,
    scenes: int,
    seed: int,
    out: str | os.PathLike,
    duration_s: float | None = None,
    rates_vph: dict[str, float] | None = None,
) -> list[Path]:
    """Record ``scenes`` scenes (scene ``i`` from ``(seed, i)``) into ``out/scene_III.xml`` (+ sidecars)."""
    from pa_compare.families.road.traffic.record import DEFAULT_DURATION_S, record_scene

    _commonroad()  # fail before any simulation if commonroad-io is missing
    if scenes < 1:
        raise ValueError(f"scenes: expected a whole number >= 1, got {scenes}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for scene in range(scenes):
        recording = record_scene(name, seed, scene, DEFAULT_DURATION_S if duration_s is None else duration_s, rates_vph)
        xml, _ = write_scene(recording, out / f"scene_{scene:03d}.xml")
        written.append(xml)
    return written
