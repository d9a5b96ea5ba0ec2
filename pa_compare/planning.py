"""The planner interface and the planner registry.

A planner is anything with ``plan(problem) -> Plan`` and ``reset()``: a function of its inputs
plus its own warm start, so it can be tested and replayed from a log.

``pa_compare`` never imports ``planners/`` or ``legibility/``: planners are found through the
``pa_compare.planners`` entry-point group. A researcher adds a planner from their own package by
declaring, in its ``pyproject.toml``::

    [project.entry-points."pa_compare.planners"]
    my_planner = "my_package.module:make_my_planner"

where ``make_my_planner(spec: PlannerSpec, **options) -> Planner``.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Callable, Iterable, Protocol

from pa_compare.costs import CostConfig
from pa_compare.dynamics import ControlBounds
from pa_compare.types import Plan, PlanningProblem
from pa_compare.validation import check_positive, check_positive_int

ENTRY_POINT_GROUP = "pa_compare.planners"


class Planner(Protocol):
    """What the closed loop needs from a planner."""

    def plan(self, problem: PlanningProblem) -> Plan:
        """Plan from ``problem.state``; advances the planner's warm start by one step."""
        ...

    def reset(self) -> None:
        """Forget the warm start and reseed, as before the first step of an episode."""
        ...


@dataclass(frozen=True)
class PlannerSpec:
    """What a scenario asks of any planner: the cost, the horizon, the step and the bounds.

    Attributes:
        cost: cost weights (``pa_compare.costs``).
        horizon_steps: planning horizon ``H`` (steps).
        dt_s: step length (s).
        bounds: control box.
        seed: the planner's random seed (sampling planners).
    """

    cost: CostConfig
    horizon_steps: int = 20
    dt_s: float = 0.2
    bounds: ControlBounds = ControlBounds()
    seed: int = 0

    def __post_init__(self) -> None:
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)


PlannerFactory = Callable[..., Planner]


def available_planners() -> dict[str, PlannerFactory]:
    """Registered planner factories by name (loaded lazily from entry points)."""
    return {entry.name: entry for entry in entry_points(group=ENTRY_POINT_GROUP)}  # type: ignore[misc]


def check_planner_names(names: Iterable[str]) -> None:
    """Raise ``KeyError`` naming the unknown ones and listing the valid planners."""
    registry = available_planners()
    unknown = sorted(set(names) - set(registry))
    if unknown:
        valid = ", ".join(sorted(registry)) or "(none installed)"
        raise KeyError(f"unknown planner(s) {', '.join(unknown)}; valid planners: {valid}")


def make_planner(name: str, spec: PlannerSpec, **options: Any) -> Planner:
    """Build the planner registered as ``name``; unknown names raise listing the valid ones."""
    check_planner_names([name])
    factory = available_planners()[name].load()  # type: ignore[attr-defined]
    return factory(spec, **options)
