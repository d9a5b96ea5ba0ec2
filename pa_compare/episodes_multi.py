"""One multi-agent run as a picklable episode function: ``run -> (metrics row, episode log)``.

The function builds everything it needs (the scenario, one planner per agent, the game model) inside
the process that runs it, so it can be shipped to a process pool or a Dask worker as a module-level
function or a ``functools.partial`` that binds a (frozen, picklable) scenario.
"""

from __future__ import annotations

from dataclasses import dataclass

from pa_compare.costs import CostConfig
from pa_compare.metrics import multi_agent_metrics
from pa_compare.planning import PlannerSpec, make_planner
from pa_compare.scenarios.swapping import SwapScenario, make_swap_scenario
from pa_compare.simulate_multi import simulate_multi_agent
from pa_compare.types import MultiAgentEpisodeLog


@dataclass(frozen=True)
class Run:
    """One episode: the sweep runner's ``Run`` (same fields), until that lands on ``main``."""

    scenario: str
    planner: str
    predictability_weight: float
    seed: int
    run_index: int


def planner_spec(scenario: SwapScenario, predictability_weight: float, seed: int) -> PlannerSpec:
    """An agent's planner view of ``scenario`` for one (lambda, seed)."""
    cost = CostConfig(
        goal_weight=scenario.goal_weight,
        collision_weight=scenario.collision_weight,
        predictability_weight=predictability_weight,
        discount=scenario.discount,
        planned_position_std_m=scenario.planned_position_std_m,
        kl_method=scenario.kl_method,
    )
    return PlannerSpec(cost=cost, horizon_steps=scenario.horizon_steps, dt_s=scenario.dt_s,
                       bounds=scenario.bounds, seed=seed)


def make_agent_planners(scenario: SwapScenario, planner: str, predictability_weight: float, run_seed: int) -> list:
    """One planner per agent, each with its own seed derived from the run's seed."""
    options = scenario.planner_options.get(planner, {})
    return [
        make_planner(planner, planner_spec(scenario, predictability_weight, scenario.planner_seed(run_seed, agent)), **options)
        for agent in range(scenario.num_agents)
    ]


def run_multi_agent_episode(run: Run, scenario: SwapScenario | None = None) -> tuple[dict[str, object], MultiAgentEpisodeLog]:
    """Simulate ``run``; returns its metrics row (without the key columns) and its log.

    Args:
        run: which scenario, planner, lambda and seed (the seed perturbs the starts and seeds the planners).
        scenario: the scenario to use instead of the named default (e.g. with config overrides);
            its name must match ``run.scenario``.
    """
    if scenario is None:
        scenario = make_swap_scenario(run.scenario)
    elif scenario.name != run.scenario:
        raise ValueError(f"scenario: got {scenario.name!r} for a run of {run.scenario!r}")
    planners = make_agent_planners(scenario, run.planner, run.predictability_weight, run.seed)
    log = simulate_multi_agent(scenario, planners, scenario.initial_states(run.seed))
    return multi_agent_metrics(log), log
