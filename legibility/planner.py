"""The legible planner: the MPPI planner with the legibility term in place of the predictability term.

``make_legible_mppi`` is registered as the ``legibility`` entry point (group ``pa_compare.planners``).
Everything but the objective is the scenario's MPPI set-up: the same sampler, bounds, horizon, seed
and goal term (``goal_weight = alpha``); ``predictability_weight`` is forced to 0 and the legibility
``StageCostTerm`` is appended to the cost. The planner ignores lambda, so a lambda sweep runs it once
(``uses_predictability_weight=False`` in ``legibility.LEGIBILITY``).

Options (a scenario's ``planner_options["legibility"]`` or ``[planner_options.legibility]`` in a
config TOML): every ``LegibilityConfig`` field (``alpha``, ``legibility_weight``, ``schedule``,
``schedule_decay``, ``beta``, ``form``) and every MPPI option.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from legibility.objective import LegibilityConfig, LegibilityTerm, goal_legibility_term
from pa_compare.core.types import Plan, PlanningProblem
from pa_compare.costs.unicycle import CostConfig
from pa_compare.planning.interface import PlannerSpec
from planners.casadi_mpc.planner import CASADI_MPC_OPTIONS, CasadiMPCPlanner, casadi_mpc_config
from planners.mppi.planner import MPPI_OPTIONS, MPPIPlanner, mppi_config

LEGIBILITY_OPTIONS: frozenset[str] = frozenset(LegibilityConfig.__dataclass_fields__)


class _AimsAtTheTrueGoal:
    """Mixin: refuse a problem aimed at another goal than the legibility term's true goal."""

    legibility: LegibilityTerm | None

    def plan(self, problem: PlanningProblem) -> Plan:
        true_goal = np.asarray(self.legibility.observer.via_points[self.legibility.true_index])
        if not np.allclose(problem.goal, true_goal):
            raise ValueError(
                f"goal: the problem's goal {problem.goal.tolist()} is not the legibility term's true goal "
                f"{true_goal.tolist()}"
            )
        return super().plan(problem)  # type: ignore[misc]


@dataclass
class LegibleMPPIPlanner(_AimsAtTheTrueGoal, MPPIPlanner):
    """MPPI whose cost carries a goal-legibility term."""

    legibility: LegibilityTerm | None = None


@dataclass
class LegibleCasadiMPCPlanner(_AimsAtTheTrueGoal, CasadiMPCPlanner):
    """The CasADi MPC whose cost carries a goal-legibility term (in closed form, ``term.symbolic``)."""

    legibility: LegibilityTerm | None = None


def legible_cost(spec: PlannerSpec, options: dict[str, Any]) -> tuple[CostConfig, LegibilityTerm]:
    """The scenario's cost with the legibility objective in place of the predictability term.

    ``options`` holds ``LegibilityConfig`` fields; ``goal_weight`` becomes ``alpha``, which defaults to
    the scenario's ``goal_weight``.
    """
    if spec.candidate_goals is None:
        raise ValueError("candidate_goals: the legibility planner needs the scenario's goals, prior and start")
    # alpha is the goal weight: unless set, it is the scenario's, so only the objective differs.
    legibility_config = LegibilityConfig(**{"alpha": spec.cost.goal_weight, **options})
    term = goal_legibility_term(spec.candidate_goals, legibility_config)
    cost = replace(
        spec.cost,
        predictability_weight=0.0,
        goal_weight=legibility_config.alpha,
        stage_terms=spec.cost.stage_terms + (term,),
    )
    return cost, term


def _split_options(options: dict[str, Any], planner_options: frozenset[str], kind: str) -> tuple[dict, dict]:
    unknown = sorted(set(options) - LEGIBILITY_OPTIONS - planner_options)
    if unknown:
        valid = ", ".join(sorted(LEGIBILITY_OPTIONS | planner_options))
        raise ValueError(f"unknown {kind} option(s) {', '.join(unknown)}; valid: {valid}")
    return (
        {k: v for k, v in options.items() if k in LEGIBILITY_OPTIONS},
        {k: v for k, v in options.items() if k in planner_options},
    )


def make_legible_mppi(spec: PlannerSpec, **options: Any) -> LegibleMPPIPlanner:
    """Entry-point factory: the legible MPPI planner for ``spec`` (needs ``spec.candidate_goals``)."""
    legibility_options, mppi_options = _split_options(options, MPPI_OPTIONS, "legibility planner")
    cost, term = legible_cost(spec, legibility_options)
    return LegibleMPPIPlanner(mppi_config(spec, **mppi_options), cost, legibility=term)


def make_legible_casadi_mpc(spec: PlannerSpec, **options: Any) -> LegibleCasadiMPCPlanner:
    """Entry-point factory: the gradient MPC with the same legibility objective as ``make_legible_mppi``."""
    legibility_options, mpc_options = _split_options(options, CASADI_MPC_OPTIONS, "legibility_mpc planner")
    cost, term = legible_cost(spec, legibility_options)
    return LegibleCasadiMPCPlanner(casadi_mpc_config(spec, **mpc_options), cost, legibility=term)
