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

import numpy as np

from pa_compare.costs import CostConfig
from pa_compare.dynamics import ControlBounds
from pa_compare.types import Plan, PlanningProblem
from pa_compare.validation import (
    check_finite,
    check_index,
    check_planar_points,
    check_positive,
    check_positive_int,
    check_prior,
    check_separation,
)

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
class CandidateGoals:
    """The goals an observer may attribute to the agent, for planners that reason about the observer.

    Attributes:
        positions: ``(G, 2)`` candidate goals (m).
        true_goal_index: the goal the agent is tasked with.
        prior: ``(G,)`` the observer's initial belief.
        start_position: ``(2,)`` where the observer first saw the agent (m).
        goal_tolerance_m: reaching radius; goals must be further apart than this.
    """

    positions: tuple[tuple[float, float], ...]
    true_goal_index: int
    prior: tuple[float, ...]
    start_position: tuple[float, float]
    goal_tolerance_m: float

    def __post_init__(self) -> None:
        positions = check_planar_points("goals", self.positions, minimum=2)
        check_index("true_goal_index", self.true_goal_index, positions.shape[0])
        check_prior("prior", self.prior, positions.shape[0])
        if np.asarray(self.start_position, dtype=float).shape != (2,):
            raise ValueError("start_position: expected two numbers (x, y)")
        check_finite("start_position", np.asarray(self.start_position, dtype=float))
        check_positive("goal_tolerance_m", self.goal_tolerance_m)
        check_separation("goals", positions, self.goal_tolerance_m)


@dataclass(frozen=True)
class PlannerSpec:
    """What a scenario asks of any planner: the cost, the horizon, the step and the bounds.

    Attributes:
        cost: cost weights (``pa_compare.costs``).
        horizon_steps: planning horizon ``H`` (steps).
        dt_s: step length (s).
        bounds: control box.
        seed: the planner's random seed (sampling planners).
        candidate_goals: the goals an observer may attribute to the agent, when the scenario has
            them (observer-aware planners such as the legibility baseline need them).
    """

    cost: CostConfig
    horizon_steps: int = 20
    dt_s: float = 0.2
    bounds: ControlBounds = ControlBounds()
    seed: int = 0
    candidate_goals: CandidateGoals | None = None

    def __post_init__(self) -> None:
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)


PlannerFactory = Callable[..., Planner]


def shift_one_step(sequence: np.ndarray, axis: int = 0) -> np.ndarray:
    """The warm-start shift of every planner and of the game: drop step 0 along ``axis`` and repeat
    the last step (never wrap the first step around to the end, SPEC section 1)."""
    sequence = np.asarray(sequence)
    return np.concatenate(
        (np.take(sequence, np.arange(1, sequence.shape[axis]), axis=axis), np.take(sequence, [-1], axis=axis)),
        axis=axis,
    )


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


def uses_predictability_weight(name: str) -> bool:
    """Whether planner ``name`` reads lambda; a factory that ignores it says so with the attribute
    ``uses_predictability_weight = False`` (e.g. the legibility baseline), and a sweep runs it once."""
    check_planner_names([name])
    factory = available_planners()[name].load()  # type: ignore[attr-defined]
    return bool(getattr(factory, "uses_predictability_weight", True))


def make_planner(name: str, spec: PlannerSpec, **options: Any) -> Planner:
    """Build the planner registered as ``name``; unknown names raise listing the valid ones."""
    check_planner_names([name])
    factory = available_planners()[name].load()  # type: ignore[attr-defined]
    return factory(spec, **options)
