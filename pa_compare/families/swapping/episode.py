"""One multi-agent run as a sweep episode ``run -> (metrics, episode log)``, and its per-run recording.

The episode builds everything it needs (one planner per agent, the game model) inside the process
that runs it, so ``functools.partial(run_multi_agent_episode, scenarios=...)`` and
``functools.partial(record_multi_agent_run, runs_dir)`` pickle into spawn and Dask workers. The game's
compiled solver is cached per worker process, so only a worker's first episode pays for building it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from pa_compare.core.types import MultiAgentEpisodeLog
from pa_compare.costs.predictability_modes import mode_cost_weight, mode_planner_options
from pa_compare.costs.unicycle import CostConfig
from pa_compare.experiment.runner import scenario_for_run, variant_entity
from pa_compare.experiment.sweep import Run
from pa_compare.families.swapping.closed_loop import simulate_multi_agent
from pa_compare.families.swapping.metrics import (
    MULTI_AGENT_METRICS,
    MULTI_AGENT_WALL_CLOCK_METRICS,
    multi_agent_metrics,
)
from pa_compare.families.swapping.scenario import SwapScenario, make_swap_scenario
from pa_compare.planning.interface import PlannerSpec, ProblemKind
from pa_compare.planning.registry import make_planner

METRIC_COLUMNS: tuple[str, ...] = tuple(MULTI_AGENT_METRICS)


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
    return PlannerSpec(
        cost=cost,
        horizon_steps=scenario.horizon_steps,
        dt_s=scenario.dt_s,
        bounds=scenario.bounds,
        seed=seed,
        kind=ProblemKind.UNICYCLE_GAME,
    )


def make_agent_planners(
    scenario: SwapScenario, planner: str, predictability_weight: float, run_seed: int, predictability: str = "fixed"
) -> list:
    """One planner per agent, each with its own seed derived from the run's seed; ``predictability``
    the mode (``predictability_weight`` is then its parameter, rho or slack)."""
    options = mode_planner_options(scenario.planner_options.get(planner, {}), predictability, predictability_weight)
    weight = mode_cost_weight(predictability, predictability_weight)
    return [
        make_planner(planner, planner_spec(scenario, weight, scenario.planner_seed(run_seed, agent)), **options)
        for agent in range(scenario.num_agents)
    ]


def run_multi_agent_episode(
    run: Run, scenarios: Mapping[str, SwapScenario] | None = None
) -> tuple[dict[str, object], MultiAgentEpisodeLog]:
    """Simulate ``run``; returns its metrics (``METRIC_COLUMNS``) and its log.

    Args:
        run: which scenario, planner, lambda and seed (the seed perturbs the starts and seeds the planners).
        scenarios: the scenarios to use by name (e.g. with config overrides); a name missing from
            it, or ``None``, uses the default scenario of that name.
    """
    scenario = scenario_for_run(run, scenarios, make_swap_scenario)
    planners = make_agent_planners(scenario, run.planner, run.predictability_weight, run.seed, run.predictability)
    log = simulate_multi_agent(scenario, planners, scenario.initial_states(run.seed))
    return multi_agent_metrics(log), log


def recorded_metrics(metrics: Mapping[str, object]) -> dict[str, float]:
    """The metrics shown in a recording: all but the wall-clock ones, which differ between runs."""
    return {name: float(metrics[name]) for name in METRIC_COLUMNS if name not in MULTI_AGENT_WALL_CLOCK_METRICS}


def record_multi_agent_run(runs_dir: Path, run: Run, metrics: Mapping[str, object], log: MultiAgentEpisodeLog) -> Path:
    """Write one run to its own ``.rrd`` in ``runs_dir`` (inside the worker that simulated it)."""
    # Imported here: rerun is loaded only by workers that record.
    from pa_compare.core.naming import run_recording_path
    from pa_compare.families.swapping.recorder import MultiAgentRecorder

    path = run_recording_path(runs_dir, run.scenario, run.variant_planner, run.predictability_weight, run.seed)
    recorder = MultiAgentRecorder(recording_id=path.stem)
    recorder.log_multi_agent_episode(variant_entity(run), log, recorded_metrics(metrics))
    return recorder.save(path)
