"""CommonRoad XML import and export of road scenarios, through ``commonroad-io`` (the optional extra
``commonroad``: ``pip install -e '.[commonroad]'``). commonroad-io is imported inside the functions, so
``pa_compare`` imports without it.

Files are CommonRoad XML: the exporter writes 2020a (commonroad-io's writer defaults to protobuf, so it asks
for ``FileFormat.XML`` explicitly); the loader reads 2020a and 2018b XML only (a protobuf file is reported as
"not XML"). 2020a files are checked against the XSD that commonroad-io ships; it ships none for 2018b, so a
2018b file is checked by commonroad-io's reader alone.

Two kinds of files
------------------
- Several planning problems: one planned vehicle each (the mapping below); obstacles are ignored.
- One planning problem: a benchmark scenario, an ego among recorded obstacles. The ego is planned (mapping
  below; its steps count from its initial time step). Every dynamic obstacle becomes a ``ReplayedVehicle``
  (non-reactive: its recorded initial state and trajectory, ``(position, orientation, velocity)``, a missing
  velocity read as 0; present from its initial state's time step, which may be after the ego's first one
  (a vehicle entering the recorded scene late: ``ReplayedVehicle.first_step``), to its last state's, absent
  before and after, as CommonRoad defines; states before the ego's initial time step dropped; a trajectory
  whose time steps are not consecutive is refused), every static obstacle a
  static one. Shapes: rectangles (an ``origin_x_shift`` moves the box centre) and circles (a box of the
  diameter); other shapes are refused naming the obstacle. Obstacles are named ``obstacle_<id>`` and
  predicted along the lanes holding their first state (each lane's first successor), or straight along
  their heading off the lanes. The goal may lack a position (only time, velocity or orientation
  intervals): the route then runs from the start's lanelet along each lanelet's first successor (file
  order; up to ``ROUTE_ALONG_SUCCESSORS_M``), and the ego has arrived at the first step inside the goal's
  time window at which it is on that route (``VehicleSpec.goal_window_steps``); velocity and orientation
  intervals are not checked. An ego that cannot be placed (its start on no lanelet or against the
  lanelets' direction, its footprint off the road or overlapping an obstacle present at the first step)
  raises ``EgoPlacementError`` (a ``CommonRoadError``) naming the file and the planning problem: the file is
  sound but the scene cannot be run, so ``pa-compare run FILE.xml`` and ``table-3`` skip it with that reason.

Mapping (pa-compare -> CommonRoad -> pa-compare)
------------------------------------------------
``Lane`` <-> ``<lanelet>`` with the same id. ``left``/``right`` are ``leftBound``/``rightBound`` (vertex for
    vertex), the centre line is written as their midpoint, ``successors``/``predecessors`` are the
    ``successor``/``predecessor`` refs, and every lanelet is typed ``urban``. On load the centre line is
    recomputed as the boundaries' midpoint (as ``Lane`` defines it); adjacency, line markings, stop lines and
    lanelet types are ignored.
``VehicleSpec`` <-> ``<planningProblem>``, in file order:
    - initial state: the nominal start (on the route's centre line at ``start_progress_m``, heading along
      it) as position and orientation, ``velocity = start_speed_mps``, time step 0, yaw rate 0, slip angle 0.
    - goal state: a rectangle ``GOAL_LENGTH_M`` long along the route and as wide as the lane, centred on the
      centre line at ``goal_progress_m``, with the time interval ``[0, episode steps]``.
    - ``route``: a CommonRoad file holds no route, so the loader searches one: the chain of successors with
      the fewest lanelets from a lanelet that holds the initial position (and whose driving direction there
      is within 90 degrees of the initial orientation) to a lanelet of the goal (the lanelets of a
      lanelet-referenced goal position, else the lanelets holding the goal shape's centre).
    - ``start_progress_m`` / ``goal_progress_m``: the arc length of the initial position / of the goal
      shape's centre projected on the route's centre line. A start off the centre line is moved onto it
      (``RoadScenario`` starts vehicles on the centre line; the seeded perturbations add the offsets).
    - ``has_priority``: traffic signs, CommonRoad's own way of stating right of way. The exporter puts a
      "priority road" sign (``PRIORITY``, 306 in the German catalogue that CommonRoad's default country
      ``ZAM`` uses) or a "yield" sign (``YIELD``, 205) on the first lanelet of each vehicle's route. The loader
      takes the first such sign met along the route (signs are read by kind, so other countries' catalogues
      work): ``YIELD`` or ``STOP`` gives ``False``, ``PRIORITY`` or ``RIGHT_OF_WAY`` gives ``True`` (both on one
      lanelet: ``False``). A vehicle whose route carries no sign yields to signed priority and takes
      priority over signed yielding: ``False`` if the other vehicles' signs are all priority signs,
      ``True`` if they are all yield signs, and ``default_priority`` (``True``: equal right of way) when
      there are no signs or both kinds.
    - ``name``: CommonRoad has no name for a planning problem, so the exporter writes the XML comment
      ``<!-- pa-compare vehicle: NAME -->`` first inside each ``<planningProblem>`` (commonroad-io and the
      schema ignore comments). Without it a vehicle is named ``vehicle_<id>``.
``RoadScenario``: ``name`` is the file's stem, ``dt_s`` the file's ``timeStepSize``, ``max_time_s`` the latest
    goal time step times ``dt_s``. CommonRoad has no place for the rest (vehicle geometry, cost, predictor,
    planner, perturbations): those are ``RoadScenario``'s defaults or ``**scenario_overrides``. So a
    built-in's own settings are not in its file (``lane-merge`` sets ``predictor.stop_line_m``): pass them,
    e.g. ``load_commonroad(path, predictor=make_road_scenario("lane-merge").predictor)``.
To run a file: ``scenario = load_commonroad(path)``, then the road experiment with ``{scenario.name: scenario}``
    as its scenarios (the name is the file's stem, so ``pa-compare run FILE.xml`` runs as ``FILE``).
Ids: CommonRoad wants ids unique over lanelets, traffic signs and planning problems: lanelets keep the lane
    ids, signs and planning problems are numbered after the largest lane id.
Numbers are written with ``DECIMALS`` decimals; the exporter rounds every value first (commonroad-io truncates),
    so export -> load -> export writes the same file (except its ``date``).

The exporter refuses (``ValueError``) a scenario that would not load back as itself: a route that does not
start on the lanelet of the vehicle's start or end on the lanelet of its goal, or that is not the shortest
chain between them, and vehicles of different priority whose routes start on the same lanelet.

Errors
------
Everything ``load_commonroad`` rejects raises ``CommonRoadError`` (a ``RoadError``, so a ``ValueError``) whose
message starts with the file name and names the element: a file that is not XML, broken XML, a document
that does not follow the CommonRoad 2020a schema (with the line; one deviation is accepted: a dynamic
obstacle's initial state at a time step after 0, which CommonRoad's dataset converters write and
commonroad-io reads, though the XSD it ships fixes that time at 0), a lanelet whose geometry ``Lane`` rejects
(``lanelet ID``), a planning problem whose start is on no lanelet, whose goal cannot be reached along
successors, whose reference path leaves the road or whose vehicle is spawned off-road (``planning problem
ID``), a lanelet longer than ``MAX_LANELET_LENGTH_M``; and, at the boundary, whatever numpy or commonroad-io
raise on content the checks did not foresee (``cannot use it: TypeError: ...``), naming the planning problem or
lanelet where known. A missing file raises ``FileNotFoundError``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tempfile
from collections import deque
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from pa_compare.core.dynamics import BicycleParameters
from pa_compare.core.roads import Lane, RoadError, RoadNetwork
from pa_compare.costs.road import Footprint, ReferencePath, check_on_road
from pa_compare.families.road.scenario import ReplayedVehicle, RoadScenario, VehicleSpec

DECIMALS = 6  # decimals of every number written
GOAL_LENGTH_M = 2.0  # length of the goal rectangle along the route
NAME_COMMENT = "pa-compare vehicle:"
_NAME_PATTERN = re.compile(r"^\s*pa-compare vehicle:\s*(?P<name>\S(?:.*\S)?)\s*$")
YIELD_SIGNS = ("YIELD", "STOP")  # traffic sign kinds (enum member names, the same in every country)
PRIORITY_SIGNS = ("PRIORITY", "RIGHT_OF_WAY")
_PROGRESS_TOLERANCE_M = 1e-3  # the exporter's check that a scenario loads back as itself
_RESERVED_OVERRIDES = ("network", "vehicles")
#: Longest lanelet accepted (m): routes are resampled every 0.5 m, so a lanelet thousands of km long (a
#: mistyped coordinate) would exhaust memory instead of failing.
MAX_LANELET_LENGTH_M = 100_000.0
#: What numpy, shapely or commonroad-io may raise on content that passed the schema; the reader turns
#: each into a ``CommonRoadError`` naming the file and, where known, the element.
_CONTENT_ERRORS = (ValueError, TypeError, ArithmeticError, LookupError, AttributeError)


class CommonRoadError(RoadError):
    """A CommonRoad file that cannot be used; the message starts with the file name and names the element."""


class EgoPlacementError(CommonRoadError):
    """A benchmark scenario (one planning problem) whose ego cannot be placed: its start is on no lanelet,
    against every lanelet's direction there, its footprint leaves the road, or it overlaps an obstacle
    present at the first step. The file itself is sound: ``pa-compare run FILE.xml`` and ``table-3`` skip
    such a scene with this message as the reason, where a broken file is a usage error."""


# --- public API -------------------------------------------------------------------------------------


def export_commonroad(scenario: RoadScenario, path: str | os.PathLike) -> Path:
    """Write ``scenario`` to ``path`` as CommonRoad 2020a XML (see the module docstring for the mapping).

    Returns the path written. Raises ``ValueError`` if the scenario cannot be written so that
    ``load_commonroad`` gives it back (routes, starts, goals, priorities), naming the vehicle.
    """
    cr = _commonroad()
    path = Path(path)
    cr_scenario, problems, names = _to_commonroad(scenario)
    _check_loads_back(scenario, cr_scenario, problems, names)
    writer = cr.CommonRoadFileWriter(
        cr_scenario,
        problems,
        author="pa-compare",
        affiliation="pa-compare",
        source=f"pa-compare road scenario {scenario.name!r}",
        tags=set(),
        decimal_precision=DECIMALS,
        file_format=cr.FileFormat.XML,
    )
    with tempfile.TemporaryDirectory() as folder:
        # A fresh file: commonroad-io would otherwise ask on stdin (or print) before overwriting one.
        written = Path(folder) / "scenario.xml"
        writer.write_to_file(str(written), cr.OverwriteExistingFile.ALWAYS)
        document = _annotate_names(written.read_bytes(), names)
    _schema_errors(document, path)  # what we write must follow the schema: a failure here is our bug
    partial = path.with_name(path.name + ".partial")
    partial.write_bytes(document)
    os.replace(partial, path)
    return path


def load_commonroad(
    path: str | os.PathLike,
    *,
    default_priority: bool = True,
    extra_replayed: Iterable[ReplayedVehicle] = (),
    **scenario_overrides: Any,
) -> RoadScenario:
    """Read a CommonRoad 2020a or 2018b XML file (lanelets, planning problems, obstacles) as a ``RoadScenario``.

    Args:
        path: the ``.xml`` file.
        default_priority: ``has_priority`` of vehicles whose right of way no traffic sign settles.
        extra_replayed: replayed vehicles the file does not hold, added after its obstacles (one planning
            problem only): e.g. those of a recorded scene kept in its sidecar (``table3`` reads them: the
            vehicles recorded at one step of a SUMO scene, or, in scenes recorded before the exporter wrote
            late obstacles into the XML, the vehicles entering after step 0). Steps count from the ego's
            initial step; one without a ``route`` is predicted along the lanes holding its first state, like
            an obstacle.
        scenario_overrides: ``RoadScenario`` fields to set (``name``, ``dt_s``, ``max_time_s``, ``vehicle``,
            ``cost``...); ``network`` and ``vehicles`` come from the file.

    Raises ``CommonRoadError`` naming the file and the element (see the module docstring),
    ``FileNotFoundError`` for a missing file, ``TypeError`` for an unknown override (listing the valid ones).
    """
    path = Path(path)
    _check_overrides(scenario_overrides)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such CommonRoad file")
    document = path.read_bytes()
    names = _read_names(document, path)
    cr = _commonroad()
    try:
        cr_scenario, problems = cr.CommonRoadFileReader(str(path)).open()
    except Exception as error:  # commonroad-io signals bad content with asserts and bare Exceptions
        raise CommonRoadError(f"{path}: commonroad-io cannot read it: {type(error).__name__}: {error}") from error
    settings = {"name": path.stem, "source": str(path), **scenario_overrides}
    try:
        return _from_commonroad(cr_scenario, problems, names, settings, default_priority, tuple(extra_replayed))
    except CommonRoadError:
        raise
    except _CONTENT_ERRORS as error:  # the boundary: whatever the checks below missed still names the file
        raise CommonRoadError(f"{path}: cannot use it: {type(error).__name__}: {error}") from error


# --- pa-compare -> CommonRoad -----------------------------------------------------------------------


def _to_commonroad(scenario: RoadScenario):
    """``(Scenario, PlanningProblemSet, {planning problem id: vehicle name})`` for ``scenario``."""
    cr = _commonroad()
    map_name = "".join(part.capitalize() for part in re.split(r"[^A-Za-z0-9]+", scenario.name)) or "Road"
    cr_scenario = cr.Scenario(dt=scenario.dt_s, scenario_id=cr.ScenarioID(map_name=map_name))
    network = cr_scenario.lanelet_network
    for lane in scenario.network.lanes:
        left, right = _rounded(lane.left), _rounded(lane.right)
        network.add_lanelet(
            cr.Lanelet(
                left,
                _rounded(0.5 * (left + right)),
                right,
                int(lane.lane_id),
                predecessor=list(lane.predecessors),
                successor=list(lane.successors),
                lanelet_type={cr.LaneletType.URBAN},
            )
        )
    next_id = max(scenario.network.lane_ids) + 1
    for lane_id, kind in _sign_per_lane(scenario).items():
        element = cr.TrafficSignElement(getattr(cr.TrafficSignIDZamunda, kind))
        right = scenario.network.lane(lane_id).right
        sign = cr.TrafficSign(next_id, [element], {lane_id}, _rounded(right[-1]))
        network.add_traffic_sign(sign, {lane_id})
        next_id += 1
    problems = cr.PlanningProblemSet()
    names = {}
    steps = scenario.num_steps
    for index, (vehicle, state) in enumerate(zip(scenario.vehicles, scenario.nominal_states())):
        initial = cr.InitialState(
            position=_rounded(state[:2]),
            orientation=_round(state[2]),
            velocity=_round(state[3]),
            time_step=0,
            yaw_rate=0.0,
            slip_angle=0.0,
        )
        reference = scenario.references[index]
        centre, heading = reference.path.pose_at(np.array(vehicle.goal_progress_m))
        room_left, room_right = reference.room_at(np.array(vehicle.goal_progress_m))
        shape = cr.RectOccupancy(
            rect_center=cr.shapely.Point(*_rounded(centre)),
            width=_round(room_left + room_right),
            length=GOAL_LENGTH_M,
            orientation=_round(heading),
        )
        goal = cr.GoalRegion([cr.CustomState(position=shape, time_step=cr.Interval(0, steps))])
        problems.add_planning_problem(cr.PlanningProblem(next_id, initial, goal))
        names[next_id] = vehicle.name
        next_id += 1
    return cr_scenario, problems, names


def _sign_per_lane(scenario: RoadScenario) -> dict[int, str]:
    """``{lane id: "PRIORITY" | "YIELD"}``: each vehicle's right of way as a sign on its route's first lane."""
    signs: dict[int, tuple[str, str]] = {}
    for vehicle in scenario.vehicles:
        kind = "PRIORITY" if vehicle.has_priority else "YIELD"
        lane_id = vehicle.route[0]
        if lane_id in signs and signs[lane_id][0] != kind:
            raise ValueError(
                f"vehicles {signs[lane_id][1]!r} and {vehicle.name!r}: their routes start on lane "
                f"{lane_id} but only one has priority; CommonRoad states right of way per lanelet "
                f"(a traffic sign), so this scenario cannot be written"
            )
        signs.setdefault(lane_id, (kind, vehicle.name))
    return {lane_id: kind for lane_id, (kind, _) in signs.items()}


def _check_loads_back(scenario: RoadScenario, cr_scenario, problems, names: dict[int, str]) -> None:
    """Raise ``ValueError`` unless the CommonRoad objects convert back into ``scenario``'s vehicles."""
    settings = {"name": scenario.name, "source": f"export of {scenario.name!r}", "vehicle": scenario.vehicle}
    try:
        loaded = _from_commonroad(cr_scenario, problems, names, settings, default_priority=True)
    except RoadError as error:
        raise ValueError(f"{scenario.name}: cannot be written as CommonRoad: {error}") from error
    for original, back in zip(scenario.vehicles, loaded.vehicles):
        element = f"{scenario.name}: vehicle {original.name!r}"
        if back.route != original.route:
            raise ValueError(
                f"{element}: route {list(original.route)} would load as {list(back.route)}: a CommonRoad file "
                f"holds no route, and the loader takes the shortest chain of successors from the lane of the "
                f"start to the lane of the goal; start the vehicle on its route's first lane and put its goal "
                f"on the last one"
            )
        for field_name in ("start_progress_m", "goal_progress_m"):
            if abs(getattr(back, field_name) - getattr(original, field_name)) > _PROGRESS_TOLERANCE_M:
                raise ValueError(
                    f"{element}: {field_name} {getattr(original, field_name):.3f} would load as "
                    f"{getattr(back, field_name):.3f}"
                )
        if back.has_priority != original.has_priority:
            raise ValueError(f"{element}: has_priority {original.has_priority} would load as {back.has_priority}")


def _annotate_names(document: bytes, names: dict[int, str]) -> bytes:
    """The XML ``document`` with a name comment first inside every ``<planningProblem>``."""
    from lxml import etree

    root = etree.fromstring(document, _parser())
    for problem in root.iterfind("planningProblem"):
        name = names[int(problem.get("id"))]
        if "--" in name or name.endswith("-") or "\n" in name:
            raise ValueError(
                f"vehicle {name!r}: a name written to an XML comment cannot hold '--', a line break or end with '-'"
            )
        problem.insert(0, etree.Comment(f" {NAME_COMMENT} {name} "))
    return etree.tostring(root.getroottree(), pretty_print=True, xml_declaration=True, encoding="UTF-8")


# --- CommonRoad -> pa-compare -----------------------------------------------------------------------


def _from_commonroad(
    cr_scenario,
    problems,
    names: dict[int, str],
    settings: dict[str, Any],
    default_priority: bool,
    extra_replayed: tuple[ReplayedVehicle, ...] = (),
) -> RoadScenario:
    """The ``RoadScenario`` of commonroad-io objects; ``settings`` holds ``name``, ``source`` and overrides."""
    source = settings["source"]
    network = _network_from(cr_scenario.lanelet_network, source)
    signs = _signs_per_lane(cr_scenario.lanelet_network)
    parameters = settings.get("vehicle", BicycleParameters())
    if not problems.planning_problem_dict:
        raise CommonRoadError(f"{source}: no planning problem (pa-compare needs one per vehicle)")
    # One planning problem: a benchmark scenario (an ego among recorded obstacles); several: one per vehicle.
    ego_mode = len(problems.planning_problem_dict) == 1
    vehicles, sign_kinds, last_goal_step = [], [], 0
    start_step = 0
    for problem_id, problem in problems.planning_problem_dict.items():
        name = names.get(problem_id, f"vehicle_{problem_id}")
        element = f"{source}: planning problem {problem_id} (vehicle {name!r})"
        try:
            if ego_mode:
                start_step = int(problem.initial_state.time_step)
            vehicle, kind, goal_step = _vehicle_from(
                problem,
                network,
                name,
                element,
                parameters,
                signs,
                positionless=ego_mode,
                start_step=start_step,
                placement=EgoPlacementError if ego_mode else CommonRoadError,
            )
        except CommonRoadError:
            raise
        except _CONTENT_ERRORS as error:
            raise CommonRoadError(f"{element}: cannot use it: {type(error).__name__}: {error}") from error
        vehicles.append(vehicle)
        sign_kinds.append(kind)
        last_goal_step = max(last_goal_step, goal_step - start_step)
    replayed = ()
    if extra_replayed and not ego_mode:
        raise CommonRoadError(f"{source}: extra replayed vehicles need a file with one planning problem (an ego)")
    if ego_mode:
        replayed = _obstacles_from(cr_scenario, network, source, start_step) + tuple(
            other
            if other.route or other.static
            else dataclasses.replace(other, route=_obstacle_route(network, other.states[0, :2], other.states[0, 2]))
            for other in extra_replayed
        )
        _check_ego_clear(vehicles[0], network, parameters, replayed, element)
    priorities = _priorities(sign_kinds, default_priority)
    vehicles = [dataclasses.replace(vehicle, has_priority=flag) for vehicle, flag in zip(vehicles, priorities)]
    dt_s = float(cr_scenario.dt)
    arguments = {"dt_s": dt_s, **settings}
    if "max_time_s" not in settings:
        if last_goal_step < 1:
            raise CommonRoadError(f"{source}: every goal time interval ends at step 0; pass max_time_s")
        arguments["max_time_s"] = round(last_goal_step * dt_s, 9)
    try:
        return RoadScenario(network=network, vehicles=tuple(vehicles), replayed=replayed, **arguments)
    except RoadError as error:  # RoadScenario names the source (the file) and the vehicle already
        raise CommonRoadError(str(error)) from error
    except ValueError as error:
        raise CommonRoadError(f"{source}: {error}") from error


def _network_from(cr_network, source: str) -> RoadNetwork:
    lanes = []
    for lanelet in cr_network.lanelets:
        element = f"{source}: lanelet {lanelet.lanelet_id}"
        try:
            lane = Lane(
                int(lanelet.lanelet_id),
                np.asarray(lanelet.left_vertices, dtype=float),
                np.asarray(lanelet.right_vertices, dtype=float),
                tuple(lanelet.successor),
                tuple(lanelet.predecessor),
            )
            length = lane.centre.length_m
        except RoadError as error:
            raise CommonRoadError(f"{element}: {error}") from error
        except _CONTENT_ERRORS as error:
            raise CommonRoadError(f"{element}: cannot use it: {type(error).__name__}: {error}") from error
        if not length <= MAX_LANELET_LENGTH_M:
            raise CommonRoadError(
                f"{element}: its centre line is {length:.3g} m long, more than {MAX_LANELET_LENGTH_M:.0f} m "
                "(a mistyped coordinate?)"
            )
        lanes.append(lane)
    try:
        return RoadNetwork(tuple(lanes))
    except RoadError as error:
        raise CommonRoadError(f"{source}: {error}") from error


def _signs_per_lane(cr_network) -> dict[int, str]:
    """``{lanelet id: "yield" | "priority"}`` for lanelets that reference a right-of-way sign."""
    kind_of_sign = {}
    for sign in cr_network.traffic_signs:
        kinds = {element.traffic_sign_element_id.name for element in sign.traffic_sign_elements}
        if kinds & set(YIELD_SIGNS):
            kind_of_sign[sign.traffic_sign_id] = "yield"
        elif kinds & set(PRIORITY_SIGNS):
            kind_of_sign[sign.traffic_sign_id] = "priority"
    signs = {}
    for lanelet in cr_network.lanelets:
        kinds = {kind_of_sign[i] for i in lanelet.traffic_signs if i in kind_of_sign}
        if kinds:
            signs[lanelet.lanelet_id] = "yield" if "yield" in kinds else "priority"
    return signs


def _priorities(kinds: list[str | None], default: bool) -> list[bool]:
    """``has_priority`` per vehicle from the first sign kind on its route (``None``: unsigned)."""
    present = {kind for kind in kinds if kind is not None}
    if present == {"priority"}:
        unsigned = False
    elif present == {"yield"}:
        unsigned = True
    else:
        unsigned = default
    return [unsigned if kind is None else kind == "priority" for kind in kinds]


def _vehicle_from(
    problem,
    network: RoadNetwork,
    name: str,
    element: str,
    parameters: BicycleParameters,
    signs: dict[int, str],
    positionless: bool = False,
    start_step: int = 0,
    placement: type[CommonRoadError] = CommonRoadError,
) -> tuple[VehicleSpec, str | None, int]:
    """``(VehicleSpec with has_priority unset, first sign kind on the route, last goal time step)``.

    With ``positionless`` a goal without a position is taken (the route runs along successors from the
    start, success is being on it inside the goal's time window, relative to ``start_step``). A start
    that cannot be placed (on no lanelet, against the lanelets, off the road) raises ``placement``."""
    initial = problem.initial_state
    start = np.asarray(initial.position, dtype=float).reshape(-1)
    if start.shape != (2,) or not np.all(np.isfinite(start)):
        raise CommonRoadError(f"{element}: the initial position must be a point, got {initial.position!r}")
    window = None
    if positionless and not _has_goal_position(problem):
        state = problem.goal.state_list[0]
        starts = _start_lanes(network, start, float(initial.orientation), element, placement)
        route = _route_along_successors(network, starts)
        reference = _reference_path(network, route, element)
        start_progress = float(reference.path.project(start)[0])
        goal_progress = float(network.route_centre(route).length_m)
        time_step = getattr(state, "time_step", None)
        first = int(time_step.start) if hasattr(time_step, "start") else int(time_step) if time_step is not None else 0
        last = _last_step(time_step) if time_step is not None else first
        window = (max(first - start_step, 0), max(last - start_step, 0))
        goal_step = last
    else:
        goal_state, goal_lanes = _goal_position(problem, element)
        goal = np.array(goal_state.position.center.coords[0], dtype=float)
        route = _find_route(network, start, float(initial.orientation), goal, goal_lanes, element, placement)
        reference = _reference_path(network, route, element)
        # Progress is arc length on the reference path (the resampled centre line), as RoadScenario uses it.
        start_progress, goal_progress = (float(s) for s in reference.path.project(np.stack((start, goal)))[0])
        goal_step = _last_step(goal_state.time_step)
    if start_progress < 0.0:
        start_progress = 0.0  # a start just behind the route's first vertex: the path is continued there
    if not goal_progress > start_progress:
        raise CommonRoadError(
            f"{element}: the goal (centre at ({goal[0]:.2f}, {goal[1]:.2f}) m, {goal_progress:.2f} m "
            f"along route {list(route)}) does not lie ahead of the start ({start_progress:.2f} m)"
        )
    speed = float(initial.velocity)
    if not (math.isfinite(speed) and speed >= 0.0):
        raise CommonRoadError(f"{element}: the initial velocity must be a finite number >= 0, got {speed}")
    _check_spawn(network, reference, start_progress, parameters, element, placement)
    kind = next((signs[lane_id] for lane_id in route if lane_id in signs), None)
    try:
        vehicle = VehicleSpec(
            name,
            route,
            start_progress_m=start_progress,
            start_speed_mps=speed,
            goal_progress_m=goal_progress,
            has_priority=False,
            goal_window_steps=window,
        )
    except ValueError as error:
        raise CommonRoadError(f"{element}: {error}") from error
    return vehicle, kind, goal_step


def _has_goal_position(problem) -> bool:
    return any(getattr(state, "position", None) is not None for state in problem.goal.state_list)


def _start_lanes(
    network: RoadNetwork,
    start: np.ndarray,
    orientation: float,
    element: str,
    placement: type[CommonRoadError] = CommonRoadError,
) -> list[int]:
    """The lanes holding ``start`` whose driving direction is within 90 degrees of ``orientation`` (else
    ``placement`` is raised)."""
    holding = [lane.lane_id for lane in network.lanes if lane.contains(start, margin_m=1e-3)]
    if not holding:
        raise placement(
            f"{element}: spawned off-road: the initial position ({start[0]:.2f}, {start[1]:.2f}) m is on no lanelet"
        )
    starts = [lane_id for lane_id in holding if _along(network.lane(lane_id), start, orientation)]
    if not starts:
        raise placement(
            f"{element}: the initial orientation {orientation:.3f} rad opposes the driving "
            f"direction of every lanelet at the start ({sorted(holding)})"
        )
    return starts


#: A route along successors (a goal without a position, an obstacle's predicted path) stops after this long.
ROUTE_ALONG_SUCCESSORS_M = 500.0


def _route_along_successors(network: RoadNetwork, starts: list[int]) -> tuple[int, ...]:
    """From the first of ``starts``, each lane's first successor (file order) until none is left, the next
    is already on the route, or the route is ``ROUTE_ALONG_SUCCESSORS_M`` long."""
    route = [starts[0]]
    length = network.lane(starts[0]).centre.length_m
    while length < ROUTE_ALONG_SUCCESSORS_M:
        successors = [i for i in network.lane(route[-1]).successors if i not in route and i in network.lane_ids]
        if not successors:
            break
        route.append(successors[0])
        length += network.lane(successors[0]).centre.length_m
    return tuple(route)


def _obstacles_from(cr_scenario, network: RoadNetwork, source: str, start_step: int) -> tuple[ReplayedVehicle, ...]:
    """The file's dynamic and static obstacles as replayed vehicles (steps relative to ``start_step``)."""
    replayed = []
    for obstacle, static in [(o, False) for o in cr_scenario.dynamic_obstacles] + [
        (o, True) for o in cr_scenario.static_obstacles
    ]:
        element = f"{source}: obstacle {obstacle.obstacle_id}"
        try:
            vehicle = _replayed_from(obstacle, static, network, element, start_step)
        except CommonRoadError:
            raise
        except _CONTENT_ERRORS as error:
            raise CommonRoadError(f"{element}: cannot use it: {type(error).__name__}: {error}") from error
        if vehicle is not None:
            replayed.append(vehicle)
    return tuple(replayed)


def _replayed_from(obstacle, static: bool, network: RoadNetwork, element: str, start_step: int):
    """One obstacle as a ``ReplayedVehicle`` (``None`` if its recording ends before the episode starts)."""
    shape = obstacle.obstacle_shape
    if hasattr(shape, "length") and hasattr(shape, "width"):
        length, width = float(shape.length), float(shape.width)
    elif hasattr(shape, "radius"):
        length = width = 2.0 * float(shape.radius)
    else:
        raise CommonRoadError(
            f"{element}: its shape is a {type(shape).__name__}; pa-compare takes rectangles and circles"
        )
    states = [obstacle.initial_state]
    prediction = getattr(obstacle, "prediction", None)
    trajectory = getattr(prediction, "trajectory", None)
    if not static and trajectory is not None:
        states += [state for state in trajectory.state_list if state.time_step > obstacle.initial_state.time_step]
    steps = np.array([int(state.time_step) for state in states])
    if np.any(np.diff(steps) != 1):
        raise CommonRoadError(f"{element}: its trajectory's time steps are not consecutive ({steps.tolist()})")
    positions = np.array([np.asarray(state.position, dtype=float).reshape(2) for state in states])
    yaws = np.array([float(state.orientation) for state in states])
    # The footprint's centre: the recorded position is the shape's origin, ``origin_x_shift`` from the centre.
    shift = float(getattr(shape, "origin_x_shift", 0.0) or 0.0)
    positions = positions - shift * np.column_stack((np.cos(yaws), np.sin(yaws)))
    speeds = np.array([float(getattr(state, "velocity", None) or 0.0) for state in states])
    if static:
        return ReplayedVehicle(
            f"obstacle_{obstacle.obstacle_id}",
            length,
            width,
            np.array([[*positions[0], yaws[0], 0.0]]),
            static=True,
            route=_obstacle_route(network, positions[0], yaws[0]),
        )
    keep = steps >= start_step
    if not keep.any():
        return None
    table = np.column_stack((positions, yaws, speeds))[keep]
    return ReplayedVehicle(
        f"obstacle_{obstacle.obstacle_id}",
        length,
        width,
        table,
        first_step=int(steps[keep][0] - start_step),
        route=_obstacle_route(network, table[0, :2], table[0, 2]),
    )


def _obstacle_route(network: RoadNetwork, position: np.ndarray, yaw: float) -> tuple[int, ...]:
    """The route an obstacle is predicted along: from a lane holding it, along successors; ``()`` off the lanes."""
    starts = [
        lane.lane_id for lane in network.lanes if lane.contains(position, margin_m=1e-3) and _along(lane, position, yaw)
    ]
    return _route_along_successors(network, starts) if starts else ()


def _check_ego_clear(
    vehicle: VehicleSpec,
    network: RoadNetwork,
    parameters: BicycleParameters,
    replayed: tuple[ReplayedVehicle, ...],
    element: str,
) -> None:
    """Raise if the ego's start footprint overlaps an obstacle present at the first step."""
    from pa_compare.families.road.scenario import box_overlap

    reference = ReferencePath.from_route(network, vehicle.route, element)
    position, heading = reference.path.pose_at(np.array(vehicle.start_progress_m))
    corners = Footprint.of(parameters).corners(position, heading)
    for other in replayed:
        if not other.present(np.array(0)):
            continue
        x, y, yaw, _ = other.states[0]
        if bool(box_overlap(corners, other.footprint.corners(np.array([x, y]), yaw))):
            raise EgoPlacementError(
                f"{element}: the ego cannot be placed: its start overlaps {other.name} "
                f"(at ({x:.2f}, {y:.2f}) m at the first step)"
            )


def _goal_position(problem, element: str):
    """The first goal state that has a position, and the lanelet ids of that position (or ``None``)."""
    region = problem.goal
    for index, state in enumerate(region.state_list):
        if getattr(state, "position", None) is not None:
            lanes = (region.lanelets_of_goal_position or {}).get(index)
            return state, (tuple(int(i) for i in lanes) if lanes else None)
    raise CommonRoadError(
        f"{element}: no goal state has a position (pa-compare needs a goal position: a shape or lanelets)"
    )


def _last_step(time_step) -> int:
    return int(time_step.end) if hasattr(time_step, "end") else int(time_step)


def _find_route(
    network: RoadNetwork,
    start: np.ndarray,
    orientation: float,
    goal: np.ndarray,
    goal_lanes: tuple[int, ...] | None,
    element: str,
    placement: type[CommonRoadError] = CommonRoadError,
) -> tuple[int, ...]:
    """The chain of successors with the fewest lanes from a lane holding ``start`` (driving direction
    within 90 degrees of ``orientation``; else ``placement`` is raised) to a goal lane; ties go to the
    file's lanelet order."""
    starts = _start_lanes(network, start, orientation, element, placement)
    if goal_lanes is None:
        goal_lanes = tuple(lane.lane_id for lane in network.lanes if lane.contains(goal, margin_m=1e-3))
        if not goal_lanes:
            raise CommonRoadError(f"{element}: the goal's centre ({goal[0]:.2f}, {goal[1]:.2f}) m is on no lanelet")
    missing = sorted(set(goal_lanes) - set(network.lane_ids))
    if missing:
        raise CommonRoadError(f"{element}: goal lanelet(s) {missing} are not lanelets of the file")
    route = _shortest_chain(network, starts, set(goal_lanes))
    if route is None:
        raise CommonRoadError(
            f"{element}: no chain of successors leads from the start's lanelet(s) {starts} to the "
            f"goal's lanelet(s) {sorted(goal_lanes)}"
        )
    return route


def _along(lane: Lane, point: np.ndarray, orientation: float) -> bool:
    """Whether ``orientation`` is within 90 degrees of ``lane``'s driving direction at ``point``."""
    centre = lane.centre
    s, _ = centre.project(point)
    _, heading = centre.pose_at(np.clip(s, 0.0, centre.length_m))
    return math.cos(float(heading) - orientation) > 0.0


def _shortest_chain(network: RoadNetwork, starts: Iterable[int], goals: set[int]) -> tuple[int, ...] | None:
    """Breadth-first search over successors: the shortest lane chain from any start to any goal."""
    queue = deque((lane_id,) for lane_id in starts)
    seen = set(starts)
    while queue:
        chain = queue.popleft()
        if chain[-1] in goals:
            return chain
        for successor in network.lane(chain[-1]).successors:
            if successor not in seen:
                seen.add(successor)
                queue.append(chain + (successor,))
    return None


def _reference_path(network: RoadNetwork, route: tuple[int, ...], element: str) -> ReferencePath:
    """The route's reference path, as ``RoadScenario`` builds it (raises if it leaves the road)."""
    try:
        return ReferencePath.from_route(network, route, element)
    except RoadError as error:
        raise CommonRoadError(str(error)) from error


def _check_spawn(
    network: RoadNetwork,
    reference: ReferencePath,
    start_progress: float,
    parameters: BicycleParameters,
    element: str,
    placement: type[CommonRoadError] = CommonRoadError,
) -> None:
    """``RoadScenario``'s spawn check, run here so that the message names the planning problem (raises
    ``placement``)."""
    position, heading = reference.path.pose_at(np.array(start_progress))
    try:
        check_on_road(network, Footprint.of(parameters).corners(position, heading), element)
    except RoadError as error:
        raise placement(str(error)) from error


# --- files ------------------------------------------------------------------------------------------


def _read_names(document: bytes, path: Path) -> dict[int, str]:
    """Check that ``document`` is CommonRoad 2020a XML that commonroad-io can take; return the vehicle
    names of its comments (``{planning problem id: name}``)."""
    from lxml import etree

    if not document.lstrip().startswith(b"<"):
        raise CommonRoadError(f"{path}: not an XML file (pa-compare reads CommonRoad XML, not protobuf)")
    try:
        root = etree.fromstring(document, _parser())
    except etree.XMLSyntaxError as error:
        raise CommonRoadError(f"{path}: broken XML at line {error.lineno}: {error.msg}") from error
    if root.tag != "commonRoad":
        raise CommonRoadError(f"{path}: the root element is <{root.tag}>, not <commonRoad>: not a CommonRoad file")
    if root.get("commonRoadVersion") != "2018b":
        # commonroad-io ships the 2020a XSD only: a 2018b file is checked by its reader alone.
        _schema_errors(document, path)
    # The schema lets boundaries of different lengths through; commonroad-io would assert without an id.
    for lanelet in root.iterfind("lanelet"):
        counts = [len(lanelet.findall(f"{side}/point")) for side in ("leftBound", "rightBound")]
        if counts[0] != counts[1]:
            raise CommonRoadError(
                f"{path}: lanelet {lanelet.get('id')} (line {lanelet.sourceline}): its left and "
                f"right bounds have {counts[0]} and {counts[1]} points; CommonRoad needs the same "
                f"number"
            )
    names = {}
    for problem in root.iterfind("planningProblem"):
        for node in problem:
            match = _NAME_PATTERN.match(node.text or "") if node.tag is etree.Comment else None
            if match:
                names[int(problem.get("id"))] = match.group("name")
                break
    return names


def _schema_errors(document: bytes, path: Path) -> None:
    """Raise ``CommonRoadError`` with the first violation of the CommonRoad 2020a XML schema, naming the
    line and the top-level element (``lanelet 3``, ``planningProblem 12``) that holds it.

    One deviation is accepted: a dynamic obstacle's initial state at a time step after 0 (a whole number).
    The XSD commonroad-io ships fixes that time at 0, but CommonRoad defines an obstacle as present from its
    initial state's time step on, commonroad-io reads and writes later ones, and CommonRoad's own dataset
    converters write them for vehicles that enter a recorded scene late (their default)."""
    from lxml import etree

    schema = _schema()
    root = etree.fromstring(document, _parser())
    _zero_late_obstacle_starts(root, path)
    if schema.validate(root.getroottree()):
        return
    error = next(iter(schema.error_log))
    holders = [node for node in root if isinstance(node.tag, str) and node.sourceline <= error.line]
    where = f" (in {holders[-1].tag} {holders[-1].get('id')})" if holders and holders[-1].get("id") else ""
    raise CommonRoadError(
        f"{path}: does not follow the CommonRoad 2020a XML schema: line {error.line}{where}: {error.message}"
    )


def _zero_late_obstacle_starts(root, path: Path) -> None:
    """Set every dynamic obstacle's initial time step to 0 in the parsed ``root`` (in place, for the schema
    check only) if it is a whole number >= 0; anything else is refused naming the obstacle and the line."""
    for time in root.iterfind("dynamicObstacle/initialState/time/exact"):
        text = (time.text or "").strip()
        if text == "0":
            continue
        if not re.fullmatch(r"\+?[0-9]+", text):  # xs:nonNegativeInteger's lexical form
            obstacle = time.getparent().getparent().getparent()
            raise CommonRoadError(
                f"{path}: does not follow the CommonRoad 2020a XML schema: line {time.sourceline} (in "
                f"dynamicObstacle {obstacle.get('id')}): its initial time step {text!r} is not a whole number >= 0"
            )
        time.text = "0"


_SCHEMA = None


def _schema():
    """The XSD that commonroad-io ships (parsed once)."""
    global _SCHEMA
    if _SCHEMA is None:
        import commonroad
        from lxml import etree

        xsd = Path(commonroad.__file__).parent / "common" / "xml_definition_files" / "XML_commonRoad_XSD.xsd"
        _SCHEMA = etree.XMLSchema(etree.parse(str(xsd)))
    return _SCHEMA


def _parser():
    from lxml import etree

    # No entities, no network: a scenario file has no business loading anything else.
    return etree.XMLParser(resolve_entities=False, no_network=True, remove_blank_text=True)


def _check_overrides(overrides: dict[str, Any]) -> None:
    valid = sorted(field.name for field in dataclasses.fields(RoadScenario) if field.name not in _RESERVED_OVERRIDES)
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise TypeError(f"scenario_overrides: unknown RoadScenario field(s) {unknown}; valid: {', '.join(valid)}")


# --- helpers ----------------------------------------------------------------------------------------


def _round(value) -> float:
    return float(np.round(float(value), DECIMALS)) + 0.0  # + 0.0 turns -0.0 into 0.0


def _rounded(values) -> np.ndarray:
    return np.round(np.asarray(values, dtype=float), DECIMALS) + 0.0


class _CommonRoad:
    """The commonroad-io names used here, imported on first use (the extra is optional)."""

    def __init__(self) -> None:
        try:
            import shapely  # noqa: F401
            from commonroad.common.common_lanelet import LaneletType  # noqa: F401
            from commonroad.common.file_reader import CommonRoadFileReader  # noqa: F401
            from commonroad.common.file_writer import CommonRoadFileWriter  # noqa: F401
            from commonroad.common.util import FileFormat, Interval  # noqa: F401
            from commonroad.common.writer.file_writer_interface import OverwriteExistingFile  # noqa: F401
            from commonroad.geometry.occupancy.rect_occupancy import RectOccupancy  # noqa: F401
            from commonroad.planning.goal import GoalRegion  # noqa: F401
            from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet  # noqa: F401
            from commonroad.scenario.lanelet import Lanelet  # noqa: F401
            from commonroad.scenario.scenario import Scenario, ScenarioID  # noqa: F401
            from commonroad.scenario.state import CustomState, InitialState  # noqa: F401
            from commonroad.scenario.traffic_sign import TrafficSign, TrafficSignElement, TrafficSignIDZamunda  # noqa: F401
        except ImportError as error:
            raise ImportError(
                "CommonRoad files need the optional extra: pip install -e '.[commonroad]' "
                f"(commonroad-io==2026.1): {error}"
            ) from error
        self.__dict__.update({name: value for name, value in locals().items() if name not in ("self", "error")})


_MODULE = None


def _commonroad() -> _CommonRoad:
    global _MODULE
    if _MODULE is None:
        _MODULE = _CommonRoad()
    return _MODULE
