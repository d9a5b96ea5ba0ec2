"""The legible planner: the MPPI planner with the legibility term in place of the predictability term.

``make_legible_mppi`` is registered as the ``legibility`` entry point (group ``pa_compare.planners``).
Everything but the objective is the scenario's MPPI set-up: the same sampler, bounds, horizon, seed
and goal term (``goal_weight = alpha``); ``predictability_weight`` is forced to 0 and the legibility
``StageCostTerm`` is appended to the cost. The planner ignores lambda, so a lambda sweep runs it once
(``uses_predictability_weight = False``).

Options (a scenario's ``planner_options["legibility"]`` or ``[planner_options.legibility]`` in a
config TOML): every ``LegibilityConfig`` field (``alpha``, ``legibility_weight``, ``schedule``,
``schedule_decay``, ``beta``, ``form``) and every MPPI option.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from legibility.objective import LegibilityConfig, LegibilityTerm, goal_legibility_term
from pa_compare.planning import PlannerSpec
from pa_compare.types import Plan, PlanningProblem
from planners.mppi import MPPI_OPTIONS, MPPIPlanner, mppi_config

LEGIBILITY_OPTIONS: frozenset[str] = frozenset(LegibilityConfig.__dataclass_fields__)


@dataclass
class LegibleMPPIPlanner(MPPIPlanner):
    """MPPI whose cost carries a goal-legibility term; refuses a problem aimed at another goal."""

    legibility: LegibilityTerm | None = None

    def plan(self, problem: PlanningProblem) -> Plan:
        true_goal = np.asarray(self.legibility.observer.via_points[self.legibility.true_index])
        if not np.allclose(problem.goal, true_goal):
            raise ValueError(
                f"goal: the problem's goal {problem.goal.tolist()} is not the legibility term's true goal "
                f"{true_goal.tolist()}"
            )
        return super().plan(problem)


def make_legible_mppi(spec: PlannerSpec, **options: Any) -> LegibleMPPIPlanner:
    """Entry-point factory: the legible MPPI planner for ``spec`` (needs ``spec.candidate_goals``)."""
    unknown = sorted(set(options) - LEGIBILITY_OPTIONS - MPPI_OPTIONS)
    if unknown:
        valid = ", ".join(sorted(LEGIBILITY_OPTIONS | MPPI_OPTIONS))
        raise ValueError(f"unknown legibility planner option(s) {', '.join(unknown)}; valid: {valid}")
    if spec.candidate_goals is None:
        raise ValueError("candidate_goals: the legibility planner needs the scenario's goals, prior and start")
    legibility_config = LegibilityConfig(**{k: v for k, v in options.items() if k in LEGIBILITY_OPTIONS})
    term = goal_legibility_term(spec.candidate_goals, legibility_config)
    cost = replace(
        spec.cost,
        predictability_weight=0.0,
        goal_weight=legibility_config.alpha,
        stage_terms=spec.cost.stage_terms + (term,),
    )
    config = mppi_config(spec, **{k: v for k, v in options.items() if k in MPPI_OPTIONS})
    return LegibleMPPIPlanner(config, cost, legibility=term)


# Read by pa_compare.planning.uses_predictability_weight: a lambda sweep runs this planner once.
make_legible_mppi.uses_predictability_weight = False  # type: ignore[attr-defined]
