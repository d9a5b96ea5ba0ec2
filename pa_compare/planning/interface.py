"""What a planner is: ``plan(problem) -> Plan`` and ``reset()``, and the specs that build one.

A planner is a function of its inputs plus its own warm start, so it can be tested and replayed
from a log. The problem it is handed depends on its problem kind (``ProblemKind``): a unicycle
``PlanningProblem`` (alone, or among others whose predictions come from the game), or a bicycle
``RoadPlanningProblem`` on a road. The spec a factory receives is ``PlannerSpec`` (unicycle kinds)
or ``RoadPlannerSpec`` (roads).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np

from pa_compare.core.dynamics import BicycleParameters, ControlBounds
from pa_compare.core.types import Plan, PlanningProblem
from pa_compare.core.validation import (
    check_finite,
    check_index,
    check_integer,
    check_planar_points,
    check_positive,
    check_positive_int,
    check_prior,
    check_separation,
)
from pa_compare.costs.road import RoadCostConfig, RoadPlanningProblem
from pa_compare.costs.unicycle import CostConfig


class ProblemKind(StrEnum):
    """The planning problems a planner may solve; each experiment family poses one of them.

    - ``unicycle_single``: one unicycle (``PlanningProblem``) and an observer's prediction of it
      (a Gaussian mixture, one mode per candidate goal); the single-agent family.
    - ``unicycle_game``: a unicycle among other agents: the game's Gaussian prediction of the ego
      and of every other agent (``PlanningProblem.obstacles``); the swapping family.
    - ``bicycle_road``: a kinematic bicycle on a road (``RoadPlanningProblem``) among predicted
      vehicles; the road family.
    """

    UNICYCLE_SINGLE = "unicycle_single"
    UNICYCLE_GAME = "unicycle_game"
    BICYCLE_ROAD = "bicycle_road"


class Planner(Protocol):
    """What the closed loop needs from a planner, whatever its problem kind."""

    def plan(self, problem: PlanningProblem | RoadPlanningProblem) -> Plan:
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
        cost: cost weights (``pa_compare.costs.unicycle``).
        horizon_steps: planning horizon ``H`` (steps).
        dt_s: step length (s).
        bounds: control box.
        seed: the planner's random seed (sampling planners).
        candidate_goals: the goals an observer may attribute to the agent, when the scenario has
            them (observer-aware planners such as the legibility baseline need them).
        kind: the problem the planner will be handed: ``unicycle_single`` (alone with an
            observer) or ``unicycle_game`` (among others predicted by the game).
    """

    cost: CostConfig
    horizon_steps: int = 20
    dt_s: float = 0.2
    bounds: ControlBounds = ControlBounds()
    seed: int = 0
    candidate_goals: CandidateGoals | None = None
    kind: ProblemKind = ProblemKind.UNICYCLE_SINGLE

    def __post_init__(self) -> None:
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)
        if self.kind not in (ProblemKind.UNICYCLE_SINGLE, ProblemKind.UNICYCLE_GAME):
            raise ValueError(f"kind: a unicycle spec is unicycle_single or unicycle_game, got {self.kind!r}")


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

    @property
    def kind(self) -> ProblemKind:
        return ProblemKind.BICYCLE_ROAD

    def __post_init__(self) -> None:
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)
        check_integer("seed", self.seed, 0)
