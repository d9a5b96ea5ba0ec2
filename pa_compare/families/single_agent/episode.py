"""One run of the single-agent experiment as a sweep episode, and its per-run recording.

Both functions are module-level so that ``functools.partial(single_agent_episode, scenario)`` and
``functools.partial(record_single_agent_run, runs_dir)`` pickle into spawn and Dask workers.
"""

from __future__ import annotations

from pathlib import Path

from pa_compare.core.types import EpisodeLog
from pa_compare.costs.predictability_modes import mode_cost_weight, mode_planner_options
from pa_compare.experiment.sweep import Run
from pa_compare.families.single_agent.closed_loop import simulate_single_agent
from pa_compare.families.single_agent.metrics import SINGLE_AGENT_METRICS, WALL_CLOCK_METRICS, single_agent_metrics
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.registry import make_planner

SCENARIO_NAME = "single-agent"
METRIC_COLUMNS: tuple[str, ...] = tuple(SINGLE_AGENT_METRICS)


def single_agent_episode(scenario: SingleAgentScenario, run: Run) -> tuple[dict[str, object], EpisodeLog]:
    """Simulate one run; returns its metrics (``METRIC_COLUMNS``) and its log."""
    options = mode_planner_options(
        scenario.planner_options.get(run.planner, {}), run.predictability, run.predictability_weight
    )
    weight = mode_cost_weight(run.predictability, run.predictability_weight)
    planner = make_planner(run.planner, scenario.planner_spec(weight, run.seed), **options)
    log = simulate_single_agent(scenario, planner)
    return dict(single_agent_metrics(log)), log


def recorded_metrics(metrics: dict[str, object]) -> dict[str, float]:
    """The metrics shown in a recording: every one but the wall-clock ones, which differ between runs."""
    return {name: float(metrics[name]) for name in METRIC_COLUMNS if name not in WALL_CLOCK_METRICS}


def record_single_agent_run(runs_dir: Path, run: Run, metrics: dict[str, object], log: EpisodeLog) -> Path:
    """Write one run to its own ``.rrd`` in ``runs_dir`` (inside the worker that simulated it).

    The recording id is the file's name, fixed by the run, so the same run gives the same file.
    """
    # Imported here: rerun is loaded only by workers that record.
    from pa_compare.core.naming import run_recording_path, variant_path
    from pa_compare.families.single_agent.recorder import EpisodeRecorder

    path = run_recording_path(runs_dir, run.scenario, run.variant_planner, run.predictability_weight, run.seed)
    recorder = EpisodeRecorder(recording_id=path.stem)
    recorder.log_single_agent_episode(
        variant_path(run.variant_planner, run.predictability_weight), log, recorded_metrics(metrics)
    )
    return recorder.save(path)
