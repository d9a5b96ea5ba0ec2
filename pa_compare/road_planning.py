"""The road planner interface and its registry (entry-point group ``pa_compare.road_planners``).

A road planner has ``plan(RoadPlanningProblem) -> Plan`` (bicycle states ``(H + 1, 5)``, controls
``[acceleration, steering rate]``) and ``reset()``. Planners are found through entry points, as the
unicycle planners are (``pa_compare.planning``); a researcher's package registers its own with::

    [project.entry-points."pa_compare.road_planners"]
    my_road_planner = "my_package.module:make_my_road_planner"

where ``make_my_road_planner(spec: RoadPlannerSpec, **options)`` returns the planner.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Protocol

from pa_compare.dynamics import BicycleParameters
from pa_compare.road_costs import RoadCostConfig, RoadPlanningProblem
from pa_compare.types import Plan
from pa_compare.validation import check_integer, check_positive, check_positive_int

ROAD_ENTRY_POINT_GROUP = "pa_compare.road_planners"


class RoadPlanner(Protocol):
    def plan(self, problem: RoadPlanningProblem) -> Plan: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class RoadPlannerSpec:
    """What a road scenario asks of any road planner.

    Attributes:
        cost: the road cost (lambda included).
        vehicle: the bicycle's geometry and limits (its control box bounds the planner).
        horizon_steps, dt_s: the planning horizon and step.
        seed: the planner's random seed.
    """

    cost: RoadCostConfig
    vehicle: BicycleParameters = BicycleParameters()
    horizon_steps: int = 20
    dt_s: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)
        check_integer("seed", self.seed, 0)


def available_road_planners() -> dict[str, Any]:
    return {entry.name: entry for entry in entry_points(group=ROAD_ENTRY_POINT_GROUP)}


def make_road_planner(name: str, spec: RoadPlannerSpec, **options: Any) -> RoadPlanner:
    """Build the road planner registered as ``name``; unknown names raise listing the valid ones."""
    registry = available_road_planners()
    if name not in registry:
        raise KeyError(f"unknown road planner {name!r}; valid road planners: {', '.join(sorted(registry)) or '(none installed)'}")
    return registry[name].load()(spec, **options)
