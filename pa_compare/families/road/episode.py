"""One road run as a sweep episode ``run -> (metrics, episode log)``, and its per-run recording.

Everything is built inside the process that runs the episode (planners, the prediction model), so
``functools.partial(run_road_episode, scenarios=...)`` and ``functools.partial(record_road_run, runs_dir)``
pickle into spawn and Dask workers.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path

from pa_compare.core.types import RoadEpisodeLog
from pa_compare.experiment.runner import scenario_for_run, variant_entity
from pa_compare.experiment.sweep import Run
from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.families.road.scenario import RoadScenario, make_road_scenario
from pa_compare.planning.interface import RoadPlannerSpec
from pa_compare.planning.registry import make_planner


def make_vehicle_planners(
    scenario: RoadScenario, planner: str, predictability_weight: float, run_seed: int, predictability: str = "fixed"
) -> list:
    """One road planner per vehicle, each seeded from the run's seed; ``predictability`` the mode
    (``predictability_weight`` is then its parameter, rho or slack)."""
    from pa_compare.costs.predictability_modes import mode_cost_weight, mode_planner_options

    cost = replace(scenario.cost, predictability_weight=mode_cost_weight(predictability, predictability_weight))
    options = mode_planner_options(scenario.planner_options.get(planner, {}), predictability, predictability_weight)
    return [
        make_planner(
            planner,
            RoadPlannerSpec(
                cost=cost,
                vehicle=scenario.vehicle,
                horizon_steps=scenario.horizon_steps,
                dt_s=scenario.dt_s,
                seed=scenario.planner_seed(run_seed, index),
            ),
            **options,
        )
        for index in range(scenario.num_vehicles)
    ]


def run_road_episode(
    run: Run, scenarios: Mapping[str, RoadScenario] | None = None
) -> tuple[dict[str, object], RoadEpisodeLog]:
    """Simulate ``run``; returns its metrics (``ROAD_METRICS``) and its log."""
    from pa_compare.families.road.metrics import road_metrics

    scenario = scenario_for_run(run, scenarios, make_road_scenario)
    planners = make_vehicle_planners(scenario, run.planner, run.predictability_weight, run.seed, run.predictability)
    log = simulate_road(scenario, planners, scenario.initial_states(run.seed))
    return road_metrics(log), log


def recorded_road_metrics(metrics: Mapping[str, object]) -> dict[str, float]:
    """The metrics shown in a recording, in ``ROAD_METRICS`` order: every road metric ``metrics`` holds
    but the wall-clock ones, which differ between runs. Other keys (a results row's run columns) are
    left out, so a metrics dict, a results row or an already filtered dict all give the same table."""
    from pa_compare.families.road.metrics import ROAD_METRICS, ROAD_WALL_CLOCK_METRICS

    return {
        name: float(metrics[name]) for name in ROAD_METRICS if name in metrics and name not in ROAD_WALL_CLOCK_METRICS
    }


def record_road_log(path: Path, run: Run, log: RoadEpisodeLog, metrics: Mapping[str, object]) -> Path:
    """Write one run's episode to ``path`` (``.rrd``) under its variant; the file's stem is the recording id."""
    return record_road_logs(path, [(run, log, metrics)])


def record_road_logs(path: Path, variants: Sequence[tuple[Run, RoadEpisodeLog, Mapping[str, object]]]) -> Path:
    """Write ``(run, log, metrics)`` episodes to one ``.rrd`` at ``path``, each under its variant
    (``scenario/planner/lambda_L``), in the given order; the file's stem is the recording id."""
    # Imported here: rerun is loaded only by processes that record.
    from pa_compare.families.road.recorder import RoadRecorder

    path = Path(path)
    recorder = RoadRecorder(recording_id=path.stem)
    for run, log, metrics in variants:
        recorder.log_road_episode(variant_entity(run), log, recorded_road_metrics(metrics))
    return recorder.save(path)


def record_road_run(runs_dir: Path, run: Run, metrics: Mapping[str, object], log: RoadEpisodeLog) -> Path:
    """Write one run to its own ``.rrd`` in ``runs_dir`` (inside the worker that simulated it).

    The recording id is the file's name, fixed by the run, so the same run gives the same recording.
    """
    from pa_compare.core.naming import run_recording_path

    path = run_recording_path(runs_dir, run.scenario, run.variant_planner, run.predictability_weight, run.seed)
    return record_road_log(path, run, log, metrics)
