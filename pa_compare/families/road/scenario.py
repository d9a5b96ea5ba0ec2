"""Road scenarios (paper Sec. 5.4.2; docs/design.md, "Experiment settings"): ``t-junction`` and ``lane-merge``.

Right-hand traffic, lanes 3.5 m wide, metres in a world frame with y up.

- ``t-junction``: a two-lane main road along x (eastbound lane centre y = -1.75, westbound y = +1.75)
  and a minor road from the south (northbound lane centre x = +1.75). The ``main`` vehicle drives
  east on the main road; the ``minor`` vehicle comes up the minor road and turns left into the
  westbound lane, crossing the eastbound lane in front of ``main``. Right of way: main road.
- ``t-junction-3``: the T-junction with a third vehicle, ``oncoming``, driving west on the main road;
  the left-turning ``minor`` vehicle must cross ``main``'s lane and merge into ``oncoming``'s (two
  conflicts for ``minor``: a crossing and a merge, where the predictor's car following applies).
- ``lane-merge``: a main lane (centre y = 0) and a lane to its left (centre y = 3.5) that ends: over
  ``x in [0, 30]`` m its centre line moves onto the main lane (a cosine taper) and continues as the
  main lane. The ``main`` vehicle keeps its lane; the ``merging`` vehicle merges. Right of way: main
  lane (the merging vehicle yields).

Both start their vehicles at about the same time to the conflict point, so the raw planning
problem is ambiguous and only the prediction model's convention can break the tie. Each run
perturbs the starts (progress, lateral offset, heading, speed) with a seed (``initial_states``).

A scenario is plain data (``RoadScenario``): a ``RoadNetwork`` of lanes and one ``VehicleSpec`` per
planned vehicle (a route through the lanes, a start, a goal, a right-of-way flag), plus any number of
``ReplayedVehicle``s: non-reactive vehicles that follow a recording (CommonRoad's dynamic and static
obstacles). CommonRoad files map onto the same data (``pa_compare.families.road.commonroad``).

Replayed vehicles
-----------------
A replayed vehicle has its own footprint box and one recorded state ``(x, y, yaw, v)`` per step over its
recorded span ``first_step .. first_step + K - 1`` (a static one: one state, present at every step). Outside
its span it is *absent* (CommonRoad: an obstacle whose trajectory has ended is no longer in the scene):
``replay_table`` then parks it at ``ABSENT_POSITION_M`` (a point 10^6 m away, one per vehicle), so the
predictor and the collision term, which take finite states, see it far beyond any interaction (its
collision kernel value is exactly 0 in floating point), and the metrics skip it by its presence mask. The
prediction model predicts the dynamic replayed vehicles like the planned ones (from the current state,
along their ``route``, the lanes holding their first state, or a straight line along their heading when
they start off the lanes); static ones are known exactly and not predicted.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pa_compare.core.dynamics import BicycleParameters
from pa_compare.core.roads import Lane, Polyline, RoadError, RoadNetwork
from pa_compare.core.validation import (
    check_finite,
    check_non_negative,
    check_positive,
    check_positive_int,
    episode_steps,
)
from pa_compare.costs.road import Footprint, ReferencePath, RoadCostConfig, check_on_road
from pa_compare.prediction.road import Conflict, RoadPredictorConfig, find_conflicts

ROAD_SCENARIOS: tuple[str, ...] = ("t-junction", "lane-merge")  # paper Table 2
EXTRA_ROAD_SCENARIOS: tuple[str, ...] = ("t-junction-3",)
DEFAULT_LAMBDAS: tuple[float, ...] = (0.0, 2.5, 5.0)
LANE_WIDTH_M = 3.5
_VEHICLE_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
#: Where an absent replayed vehicle is parked (m): vehicle ``j`` at ``(x + 100 j, y)``.
ABSENT_POSITION_M: tuple[float, float] = (1.0e6, 1.0e6)


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of a road scenario.

    Attributes:
        name: unique within the scenario (``main``, ``minor``, ``merging``...).
        route: lane ids from start to goal, each a successor of the one before.
        start_progress_m: where it starts, as arc length along its route's centre line (m).
        start_speed_mps: its initial speed.
        goal_progress_m: it has arrived once its arc length passes this (m).
        has_priority: the right-of-way flag the prediction model's convention reads (main road).
        goal_window_steps: ``None`` (the default): arrival is passing ``goal_progress_m``. Else
            ``(first, last)`` episode steps: a goal without a position (CommonRoad goals with only time,
            velocity or orientation intervals): it has arrived at the first step inside the window at
            which it is on its route (its centre within the route's lane, ``|lateral| <= room``).
            ``goal_progress_m`` is then the end of the route (the deadlock metric's "short of its goal").
    """

    name: str
    route: tuple[int, ...]
    start_progress_m: float
    start_speed_mps: float
    goal_progress_m: float
    has_priority: bool
    goal_window_steps: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        # The name becomes part of entity paths in recordings: checked here, before any run.
        if not isinstance(self.name, str) or not _VEHICLE_NAME.match(self.name):
            raise ValueError(
                f"name: vehicle name {self.name!r} must be letters, digits, '_' or '-' "
                "(it names the vehicle's entities in recordings)"
            )
        object.__setattr__(self, "route", tuple(int(i) for i in self.route))
        check_non_negative(f"{self.name}.start_progress_m", self.start_progress_m)
        check_non_negative(f"{self.name}.start_speed_mps", self.start_speed_mps)
        if not self.goal_progress_m > self.start_progress_m:
            raise ValueError(
                f"{self.name}.goal_progress_m: must exceed start_progress_m "
                f"({self.start_progress_m}), got {self.goal_progress_m}"
            )
        if self.goal_window_steps is not None:
            first, last = (int(step) for step in self.goal_window_steps)
            if not 0 <= first <= last:
                raise ValueError(
                    f"{self.name}.goal_window_steps: need 0 <= first <= last, got {self.goal_window_steps}"
                )
            object.__setattr__(self, "goal_window_steps", (first, last))


@dataclass(frozen=True, eq=False)
class ReplayedVehicle:
    """A non-reactive vehicle that follows its recording (see the module docs, "Replayed vehicles").

    Attributes:
        name: unique among all vehicles of the scenario.
        length_m, width_m: its footprint box, centred on the recorded position.
        states: ``(K, 4)`` recorded ``(x, y, yaw, v)``, one per step from ``first_step``.
        first_step: the episode step of ``states[0]`` (>= 0).
        static: a static obstacle: one state, present at every step, not predicted.
        route: lane ids the prediction model predicts it along (each a successor of the one before);
            empty: a straight line along its first heading.
        has_priority: its right-of-way flag for the prediction model (recorded traffic does not yield).
    """

    name: str
    length_m: float
    width_m: float
    states: np.ndarray
    first_step: int = 0
    static: bool = False
    route: tuple[int, ...] = ()
    has_priority: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _VEHICLE_NAME.match(self.name):
            raise ValueError(f"name: vehicle name {self.name!r} must be letters, digits, '_' or '-'")
        check_positive(f"{self.name}.length_m", self.length_m)
        check_positive(f"{self.name}.width_m", self.width_m)
        states = check_finite(f"{self.name}.states", np.array(self.states, dtype=float))
        if states.ndim != 2 or states.shape[1] != 4 or len(states) < 1:
            raise ValueError(f"{self.name}.states: expected shape (K >= 1, 4), got {states.shape}")
        if self.static and len(states) != 1:
            raise ValueError(f"{self.name}.states: a static vehicle has one state, got {len(states)}")
        if int(self.first_step) < 0:
            raise ValueError(f"{self.name}.first_step: must be >= 0, got {self.first_step}")
        states.flags.writeable = False
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "first_step", int(self.first_step))
        object.__setattr__(self, "route", tuple(int(i) for i in self.route))

    @property
    def last_step(self) -> int:
        """The episode step of its last recorded state (a static vehicle: unbounded)."""
        return math.inf if self.static else self.first_step + len(self.states) - 1  # type: ignore[return-value]

    def present(self, steps: np.ndarray) -> np.ndarray:
        """Whether it is in the scene at episode ``steps``."""
        steps = np.asarray(steps)
        if self.static:
            return np.ones(steps.shape, dtype=bool)
        return (steps >= self.first_step) & (steps <= self.last_step)

    @property
    def footprint(self) -> Footprint:
        return Footprint(self.length_m, self.width_m)


def _default_planner_options() -> dict[str, dict[str, Any]]:
    return {
        "mppi": {
            "num_samples": 400,
            "temperature": 1.7,
            "noise_covariance": ((4.0, 0.0), (0.0, 0.1)),
            "warmup_iterations": 10,
            "iterations_per_step": 1,
            "num_logged_rollouts": 16,
        }
    }


@dataclass(frozen=True)
class RoadScenario:
    """Roads, vehicles, timing, cost and prediction settings of one road scenario.

    Attributes:
        name: the scenario's name.
        network: the lanes.
        vehicles: one ``VehicleSpec`` per planned vehicle (1 or more).
        replayed: the non-reactive vehicles replayed from a recording (``ReplayedVehicle``); planned plus
            replayed vehicles are 2 or more.
        vehicle: the bicycle parameters of every vehicle.
        dt_s, horizon_steps: simulation and planning step, planning and prediction horizon.
        max_time_s: the episode ends after this long even if not every vehicle arrived.
        start_progress_std_m, start_lateral_std_m, start_heading_std_rad, start_speed_std_mps: the
            per-run Gaussian perturbations of the starts.
        deadlock_speed_mps, deadlock_time_s: a deadlock is every vehicle that has not arrived moving
            slower than ``deadlock_speed_mps`` for ``deadlock_time_s`` on end, with no collision.
        cost: the road cost (lambda is set per run).
        predictor: the rule-based prediction model's settings.
        planner_options: per road planner name, settings passed to its factory (for ``mppi``:
            ``planners.mppi.planner.MPPIConfig`` fields).
        source: where the scenario came from (a file name for imported ones), used in error messages.
    """

    name: str
    network: RoadNetwork
    vehicles: tuple[VehicleSpec, ...]
    replayed: tuple[ReplayedVehicle, ...] = ()
    vehicle: BicycleParameters = BicycleParameters()
    dt_s: float = 0.1
    horizon_steps: int = 20
    max_time_s: float = 15.0
    start_progress_std_m: float = 1.0
    start_lateral_std_m: float = 0.1
    start_heading_std_rad: float = 0.02
    start_speed_std_mps: float = 0.5
    deadlock_speed_mps: float = 0.5
    deadlock_time_s: float = 3.0
    cost: RoadCostConfig = RoadCostConfig()
    predictor: RoadPredictorConfig = RoadPredictorConfig()
    planner_options: dict[str, dict[str, Any]] = field(default_factory=_default_planner_options)
    source: str = "built-in"

    def __post_init__(self) -> None:
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        object.__setattr__(self, "replayed", tuple(self.replayed))
        if len(self.vehicles) < 1:
            raise ValueError("vehicles: a road scenario needs at least one planned vehicle, got 0")
        if len(self.vehicles) + len(self.replayed) < 2:
            raise ValueError(
                f"vehicles: a road scenario needs at least two vehicles (planned or replayed), got "
                f"{len(self.vehicles) + len(self.replayed)}"
            )
        names = [vehicle.name for vehicle in self.vehicles] + [other.name for other in self.replayed]
        if len(set(names)) != len(names):
            raise ValueError(f"vehicles: names must be unique, got {names}")
        check_positive("dt_s", self.dt_s)
        check_positive_int("horizon_steps", self.horizon_steps)
        episode_steps(self.max_time_s, self.dt_s)
        for name in ("start_progress_std_m", "start_lateral_std_m", "start_heading_std_rad", "start_speed_std_mps"):
            check_non_negative(name, getattr(self, name))
        check_positive("deadlock_speed_mps", self.deadlock_speed_mps)
        check_positive("deadlock_time_s", self.deadlock_time_s)
        # Routes and nominal starts are checked now, so a bad scenario fails before any run.
        references = tuple(
            ReferencePath.from_route(self.network, vehicle.route, self._element(vehicle)) for vehicle in self.vehicles
        )
        object.__setattr__(self, "_references", references)
        object.__setattr__(
            self, "_replayed_references", tuple(self._replayed_reference(other) for other in self.replayed)
        )
        nominal = self.nominal_states()
        for index, vehicle in enumerate(self.vehicles):
            route_length = self.network.route_centre(vehicle.route).length_m
            if vehicle.goal_progress_m > route_length + 1e-6:
                raise RoadError(
                    f"{self._element(vehicle)}: goal_progress_m {vehicle.goal_progress_m:.1f} lies "
                    f"beyond the end of its route ({route_length:.1f} m)"
                )
            self._check_spawn(index, nominal[index])
        # A property of the roads, found once: the predictor and the "who went first" metric both use it.
        # Pairs are independent, so the planned-only pairs are those of the planned vehicles alone.
        horizons = np.concatenate(
            (self.goal_progress_m, [self._replayed_references[j].path.length_m for j in self.predicted_replayed])
        )
        predicted = find_conflicts(self.predicted_references, self.predictor.conflict_distance_m, horizons)
        object.__setattr__(self, "_predicted_conflicts", predicted)
        count = self.num_vehicles
        object.__setattr__(self, "_conflicts", tuple(c for c in predicted if c.second < count))

    def _replayed_reference(self, other: ReplayedVehicle) -> ReferencePath:
        """The path the prediction model predicts ``other`` along: its route, else straight along its heading."""
        element = f"{self.source}: replayed vehicle {other.name!r}"
        if other.route:
            return ReferencePath.from_route(self.network, other.route, element)
        x, y, yaw, _ = other.states[0]
        spacing = 0.5
        travelled = float(np.sum(np.linalg.norm(np.diff(other.states[:, :2], axis=0), axis=1)))
        count = int(math.ceil((travelled + 60.0) / spacing)) + 1
        distances = spacing * np.arange(count)
        vertices = np.array([x, y]) + distances[:, None] * np.array([math.cos(yaw), math.sin(yaw)])
        half = np.full(count, LANE_WIDTH_M / 2)
        return ReferencePath(Polyline(vertices), half, half, spacing)

    def _element(self, vehicle: VehicleSpec) -> str:
        return f"{self.source}: vehicle {vehicle.name!r}"

    @property
    def num_vehicles(self) -> int:
        return len(self.vehicles)

    @property
    def vehicle_names(self) -> tuple[str, ...]:
        return tuple(vehicle.name for vehicle in self.vehicles)

    @property
    def references(self) -> tuple[ReferencePath, ...]:
        """Each vehicle's reference path (built and checked once)."""
        return self._references  # type: ignore[attr-defined]

    @property
    def conflicts(self) -> tuple[Conflict, ...]:
        """Every conflicting pair of the planned vehicles' reference paths (``find_conflicts``)."""
        return self._conflicts  # type: ignore[attr-defined]

    @property
    def num_replayed(self) -> int:
        return len(self.replayed)

    @property
    def predicted_replayed(self) -> tuple[int, ...]:
        """Indices (into ``replayed``) of the replayed vehicles the prediction model predicts (the dynamic ones)."""
        return tuple(j for j, other in enumerate(self.replayed) if not other.static)

    @property
    def replayed_references(self) -> tuple[ReferencePath, ...]:
        """Each replayed vehicle's path for the prediction model."""
        return self._replayed_references  # type: ignore[attr-defined]

    @property
    def predicted_references(self) -> tuple[ReferencePath, ...]:
        """The reference paths of the predicted vehicles: the planned ones, then the dynamic replayed ones."""
        return self.references + tuple(self.replayed_references[j] for j in self.predicted_replayed)

    @property
    def predicted_priorities(self) -> tuple[bool, ...]:
        return tuple(vehicle.has_priority for vehicle in self.vehicles) + tuple(
            self.replayed[j].has_priority for j in self.predicted_replayed
        )

    @property
    def predicted_conflicts(self) -> tuple[Conflict, ...]:
        """Every conflicting pair among the predicted vehicles (``predicted_references`` order)."""
        return self._predicted_conflicts  # type: ignore[attr-defined]

    def replay_table(self, steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(T + 1, M, 5)`` bicycle states (steering 0) of the replayed vehicles at steps ``0..T`` (default
        ``num_steps``) and ``(T + 1, M)`` their presence; an absent one is parked at ``ABSENT_POSITION_M``."""
        steps = self.num_steps if steps is None else int(steps)
        indices = np.arange(steps + 1)
        table = np.zeros((steps + 1, self.num_replayed, 5))
        present = np.zeros((steps + 1, self.num_replayed), dtype=bool)
        for j, other in enumerate(self.replayed):
            present[:, j] = other.present(indices)
            table[:, j, 0] = ABSENT_POSITION_M[0] + 100.0 * j
            table[:, j, 1] = ABSENT_POSITION_M[1]
            rows = indices[present[:, j]]
            recorded = other.states[np.zeros(len(rows), dtype=int) if other.static else rows - other.first_step]
            table[rows, j, :4] = recorded
        return table, present

    @property
    def footprint(self) -> Footprint:
        return Footprint.of(self.vehicle)

    @property
    def goal_progress_m(self) -> np.ndarray:
        return np.array([vehicle.goal_progress_m for vehicle in self.vehicles])

    @property
    def num_steps(self) -> int:
        return episode_steps(self.max_time_s, self.dt_s)

    def nominal_states(self) -> np.ndarray:
        """``(N, 5)`` unperturbed starts: on the centre line, along it, at the start speed, wheels straight."""
        return np.array(
            [
                self._state_at(index, vehicle.start_progress_m, 0.0, 0.0, vehicle.start_speed_mps)
                for index, vehicle in enumerate(self.vehicles)
            ]
        )

    def initial_states(self, seed: int) -> np.ndarray:
        """``(N, 5)`` starts of run ``seed``: the nominal ones with seeded Gaussian perturbations."""
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x20AD]))
        states = []
        for index, vehicle in enumerate(self.vehicles):
            ds, dd, dh, dv = rng.standard_normal(4)
            state = self._state_at(
                index,
                max(vehicle.start_progress_m + self.start_progress_std_m * ds, 0.0),
                self.start_lateral_std_m * dd,
                self.start_heading_std_rad * dh,
                max(vehicle.start_speed_mps + self.start_speed_std_mps * dv, 0.0),
            )
            self._check_spawn(index, state, f" (run seed {seed})")
            states.append(state)
        return np.array(states)

    def planner_seed(self, run_seed: int, vehicle: int) -> int:
        """Vehicle ``vehicle``'s MPPI seed in run ``run_seed`` (distinct per vehicle and run)."""
        return int(np.random.SeedSequence([int(run_seed), vehicle, 0x5EED]).generate_state(1)[0])

    def _state_at(
        self, index: int, progress_m: float, lateral_m: float, heading_offset_rad: float, speed_mps: float
    ) -> np.ndarray:
        path = self.references[index].path
        position, heading = path.pose_at(np.array(progress_m))
        normal = np.array([-math.sin(heading), math.cos(heading)])
        x, y = position + lateral_m * normal
        return np.array([x, y, float(heading) + heading_offset_rad, speed_mps, 0.0])

    def _check_spawn(self, index: int, state: np.ndarray, context: str = "") -> None:
        vehicle = self.vehicles[index]
        check_finite(f"{vehicle.name}.start", state)
        corners = self.footprint.corners(state[:2], state[2])
        check_on_road(self.network, corners, self._element(vehicle) + context)
        for other in self.replayed:
            if not other.present(np.array(0)):
                continue
            x, y, yaw, _ = other.states[0]
            if bool(box_overlap(corners, other.footprint.corners(np.array([x, y]), yaw))):
                raise RoadError(
                    f"{self._element(vehicle)}{context}: its start overlaps replayed vehicle {other.name!r} "
                    f"at ({x:.2f}, {y:.2f}) m at step 0"
                )


# --- the built-in geometry -------------------------------------------------------------------------


def _straight_lane(
    lane_id: int,
    start: tuple[float, float],
    end: tuple[float, float],
    successors=(),
    predecessors=(),
    vertices: int = 2,
) -> Lane:
    """A straight lane of ``LANE_WIDTH_M`` whose centre runs from ``start`` to ``end``."""
    centre = np.linspace(start, end, vertices)
    return _lane_around(lane_id, centre, successors, predecessors)


def _lane_around(
    lane_id: int, centre: np.ndarray, successors=(), predecessors=(), headings: np.ndarray | None = None
) -> Lane:
    """A lane of ``LANE_WIDTH_M`` around a centre polyline, boundaries offset along its normals.

    ``headings`` (rad, one per vertex) are the curve's exact directions; without them they are
    estimated from the vertices, which is exact only for straight lanes (at a curve's ends a one-sided
    estimate would leave the boundaries a few centimetres off their neighbours' ends).
    """
    if headings is None:
        tangent = np.gradient(centre, axis=0)
        headings = np.arctan2(tangent[:, 1], tangent[:, 0])
    normal = np.stack((-np.sin(headings), np.cos(headings)), axis=1)
    half = LANE_WIDTH_M / 2
    return Lane(lane_id, centre + half * normal, centre - half * normal, tuple(successors), tuple(predecessors))


def t_junction_network() -> RoadNetwork:
    """Main road along x in [-120, 120] m (eastbound below y = 0, westbound above), minor road from the
    south (northbound lane x in [0, 3.5]) ending at y = -3.5, and the left-turn lane joining them."""
    w = LANE_WIDTH_M
    half = w / 2
    angles = np.linspace(0.0, math.pi / 2, 25)
    radius = w + half  # centre of the turn at (-w, -w)
    turn = np.stack((-w + radius * np.cos(angles), -w + radius * np.sin(angles)), axis=1)
    lanes = (
        _straight_lane(1, (-120.0, -half), (-w, -half), successors=(2,)),
        _straight_lane(2, (-w, -half), (w, -half), successors=(3,), predecessors=(1,)),
        _straight_lane(3, (w, -half), (120.0, -half), predecessors=(2,)),
        _straight_lane(4, (120.0, half), (w, half), successors=(5,)),
        _straight_lane(5, (w, half), (-w, half), successors=(6,), predecessors=(4,)),
        _straight_lane(6, (-w, half), (-120.0, half), predecessors=(5, 8)),
        _straight_lane(7, (half, -60.0), (half, -w), successors=(8,)),
        _lane_around(8, turn, successors=(6,), predecessors=(7,), headings=angles + math.pi / 2),
    )
    return RoadNetwork(lanes)


def lane_merge_network() -> RoadNetwork:
    """A main lane along y = 0 for x in [-80, 150] m and a lane on its left (y = 3.5) that tapers onto
    it over x in [0, 30] m and continues as the main lane (long enough for 15 s at 8 m/s)."""
    w = LANE_WIDTH_M
    taper_x = np.linspace(0.0, 30.0, 31)
    taper = np.stack((taper_x, w * 0.5 * (1.0 + np.cos(math.pi * taper_x / 30.0))), axis=1)
    taper_slope = -w * 0.5 * math.pi / 30.0 * np.sin(math.pi * taper_x / 30.0)
    lanes = (
        _straight_lane(1, (-80.0, 0.0), (0.0, 0.0), successors=(2,)),
        _straight_lane(2, (0.0, 0.0), (30.0, 0.0), successors=(3,), predecessors=(1,)),
        _straight_lane(3, (30.0, 0.0), (150.0, 0.0), predecessors=(2, 5)),
        _straight_lane(4, (-80.0, w), (0.0, w), successors=(5,)),
        _lane_around(5, taper, successors=(3,), predecessors=(4,), headings=np.arctan(taper_slope)),
    )
    return RoadNetwork(lanes)


def t_junction(**overrides: Any) -> RoadScenario:
    """``main`` 25 m before the crossing point at 6 m/s; ``minor`` 25 m before it at 5 m/s."""
    vehicles = (
        VehicleSpec(
            "main", (1, 2, 3), start_progress_m=95.0, start_speed_mps=6.0, goal_progress_m=145.0, has_priority=True
        ),
        VehicleSpec(
            "minor", (7, 8, 6), start_progress_m=31.0, start_speed_mps=5.0, goal_progress_m=80.0, has_priority=False
        ),
    )
    return RoadScenario(name="t-junction", network=t_junction_network(), vehicles=vehicles, **overrides)


def t_junction_3(**overrides: Any) -> RoadScenario:
    """``t-junction`` plus ``oncoming``, 30 m east of the junction driving west at 6 m/s."""
    base = t_junction()
    oncoming = VehicleSpec(
        "oncoming", (4, 5, 6), start_progress_m=87.0, start_speed_mps=6.0, goal_progress_m=145.0, has_priority=True
    )
    return RoadScenario(name="t-junction-3", network=base.network, vehicles=base.vehicles + (oncoming,), **overrides)


def lane_merge(**overrides: Any) -> RoadScenario:
    """``main`` and ``merging`` side by side, about 40 m before the merge point, both at 6 m/s."""
    vehicles = (
        VehicleSpec(
            "main", (1, 2, 3), start_progress_m=60.0, start_speed_mps=6.0, goal_progress_m=140.0, has_priority=True
        ),
        VehicleSpec(
            "merging", (4, 5, 3), start_progress_m=60.0, start_speed_mps=6.0, goal_progress_m=140.0, has_priority=False
        ),
    )
    # The merge's stop line sits further back (docs/design.md, "Calibration notes": ~14 m; one nearer blocks every lambda).
    overrides.setdefault("predictor", RoadPredictorConfig(stop_line_m=14.0))
    return RoadScenario(name="lane-merge", network=lane_merge_network(), vehicles=vehicles, **overrides)


_BUILDERS = {"t-junction": t_junction, "lane-merge": lane_merge, "t-junction-3": t_junction_3}


def road_scenario_names() -> tuple[str, ...]:
    return ROAD_SCENARIOS + EXTRA_ROAD_SCENARIOS


def is_road_scenario(name: str) -> bool:
    return name in _BUILDERS


def make_road_scenario(name: str, **overrides: Any) -> RoadScenario:
    """The built-in road scenario ``name``; unknown names raise listing the valid ones."""
    if name not in _BUILDERS:
        raise KeyError(f"unknown road scenario {name!r}; valid: {', '.join(road_scenario_names())}")
    return _BUILDERS[name](**overrides)


def box_overlap(corners_a: np.ndarray, corners_b: np.ndarray) -> np.ndarray:
    """``(...)`` whether two ``(..., 4, 2)`` convex quadrilaterals overlap (separating-axis test)."""
    separated = np.zeros(np.broadcast_shapes(corners_a.shape[:-2], corners_b.shape[:-2]), dtype=bool)
    for corners in (corners_a, corners_b):
        edges = np.roll(corners, -1, axis=-2) - corners
        normals = np.stack((-edges[..., 1], edges[..., 0]), axis=-1)  # (..., 4, 2)
        project_a = np.einsum("...ek,...ck->...ec", normals, corners_a)
        project_b = np.einsum("...ek,...ck->...ec", normals, corners_b)
        gap = (project_a.max(-1) < project_b.min(-1)) | (project_b.max(-1) < project_a.min(-1))
        separated |= np.any(gap, axis=-1)
    return ~separated
