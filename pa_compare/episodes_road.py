"""One road run as a sweep episode ``run -> (metrics, episode log)``.

Everything is built inside the process that runs the episode (planners, the prediction model), so
``functools.partial(run_road_episode, scenarios=...)`` pickles into spawn and Dask workers.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Mapping

from pa_compare.road_planning import RoadPlannerSpec, make_road_planner
from pa_compare.scenarios.road import RoadScenario, make_road_scenario
from pa_compare.simulate_road import simulate_road
from pa_compare.sweep import Run
from pa_compare.types import RoadEpisodeLog


def make_vehicle_planners(scenario: RoadScenario, planner: str, predictability_weight: float, run_seed: int) -> list:
    """One road planner per vehicle, each seeded from the run's seed."""
    cost = replace(scenario.cost, predictability_weight=predictability_weight)
    return [
        make_road_planner(planner, RoadPlannerSpec(cost=cost, vehicle=scenario.vehicle, horizon_steps=scenario.horizon_steps,
                                                   dt_s=scenario.dt_s, seed=scenario.planner_seed(run_seed, index)),
                          **scenario.planner_options.get(planner, {}))
        for index in range(scenario.num_vehicles)
    ]


def run_road_episode(run: Run, scenarios: Mapping[str, RoadScenario] | None = None) -> tuple[dict[str, object], RoadEpisodeLog]:
    """Simulate ``run``; returns its metrics (``ROAD_METRICS``) and its log."""
    from pa_compare.metrics_road import road_metrics

    scenario = (scenarios or {}).get(run.scenario) or make_road_scenario(run.scenario)
    if scenario.name != run.scenario:
        raise ValueError(f"scenarios: {run.scenario!r} maps to a scenario named {scenario.name!r}")
    planners = make_vehicle_planners(scenario, run.planner, run.predictability_weight, run.seed)
    log = simulate_road(scenario, planners, scenario.initial_states(run.seed))
    return road_metrics(log), log
