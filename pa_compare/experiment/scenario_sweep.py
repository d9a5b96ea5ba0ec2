"""What the experiment families share around ``pa_compare.experiment.runner.run_experiment``.

- ``SweepOptions``: where and how the runs execute, passed through every family's ``run_*_experiment``
  to ``run_experiment`` unchanged.
- ``plan_scenario_runs``: the runs of the multi-scenario families (swapping: Table 1, road: Table 2),
  with everything that can be checked before the first episode checked.
- ``variant_figure``: their figure of the kept runs, with the headline metric per variant.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol, TypedDict

from pa_compare.core.validation import check_integer
from pa_compare.costs.predictability_modes import FIXED, PredictabilityMode
from pa_compare.experiment.config import ConfigError
from pa_compare.experiment.progress import ProgressReporter
from pa_compare.experiment.results import summarise
from pa_compare.experiment.runner import Row
from pa_compare.experiment.sweep import Run, plan_runs
from pa_compare.planning.interface import ProblemKind
from pa_compare.planning.registry import check_planners_solve, uses_predictability_weight


class SweepOptions(TypedDict, total=False):
    """Keyword options of ``run_experiment`` that a family's ``run_*_experiment`` passes on unchanged.

    Attributes:
        record_all: also record every run to its own ``runs/*.rrd`` (written by its worker).
        workers, dask_address: where the runs execute (``pa_compare.experiment.sweep.run_sweep``).
        fresh: delete an existing ``results.csv`` first instead of resuming it.
        progress: the progress display (default: one line per run on stderr).
    """

    record_all: bool
    workers: int
    dask_address: str | None
    fresh: bool
    progress: ProgressReporter | None


class SweptScenario(Protocol):
    """What ``plan_scenario_runs`` reads of a scenario (``SwapScenario``, ``RoadScenario``)."""

    @property
    def name(self) -> str: ...

    @property
    def planner_options(self) -> Mapping[str, Mapping[str, Any]]: ...

    def initial_states(self, seed: int) -> Any: ...


#: ``(scenario, planner, predictability parameter, seed, mode kind) -> the scenario's planners``; it
#: raises for bad planner options or a mode the planner does not support.
MakePlanners = Callable[[Any, str, float, int, str], object]


@contextmanager
def planner_options_errors(planner: str, options: Mapping[str, Any]) -> Iterator[None]:
    """Errors about ``planner_options.<planner>`` settings, led by that dotted path.

    A planner factory names the bad field alone (``num_samples: must be ...``) or lists unknown
    options; the user wrote them under ``[planner_options.<planner>]`` in a config file, so the error
    is re-raised as a ``ConfigError`` with that path (the CLI then adds ``--config FILE``). Errors
    about anything else (a message not led by one of ``options``' keys) pass unchanged.
    """
    try:
        yield
    except ConfigError:
        raise
    except ValueError as error:
        message = str(error)
        field = message.split(":", 1)[0].split(".", 1)[0]
        if field in options:
            raise ConfigError(f"planner_options.{planner}.{message}") from error
        if message.startswith("unknown ") and " option(s) " in message:
            raise ConfigError(f"planner_options.{planner}: {message}") from error
        raise


def plan_scenario_runs(
    scenarios: Mapping[str, SweptScenario],
    planners: Sequence[str],
    lambdas: Sequence[float],
    runs: int,
    seed: int,
    kind: ProblemKind,
    make_planners: MakePlanners,
    options_label: str,
    modes: Sequence[PredictabilityMode] = (FIXED,),
) -> list[Run]:
    """Every (scenario, planner, lambda, mode, run), scenarios in the given order; run ``i`` uses seed
    ``seed + i`` (``pa_compare.experiment.sweep.plan_runs`` per scenario).

    Everything that can be checked without running is checked here, so bad input fails before the
    first episode: the seed, scenario names, planner names and options, lambdas, every mode a planner
    is run with, and every run's perturbed start.

    Args:
        scenarios: the scenarios by the name they are run as (their ``name`` must be that name).
        kind: the problem the scenarios pose; every planner must solve it.
        make_planners: builds one variant's planners (``make_agent_planners``, ``make_vehicle_planners``).
        options_label: what ``scenario.planner_options`` is called in the error for options of a planner
            that does not solve ``kind``.
    """
    check_integer("seed", seed, 0)
    for key, scenario in scenarios.items():
        if scenario.name != key:  # e.g. a config file that overrides ``name``
            raise ValueError(
                f"name: the scenario run as {key!r} is named {scenario.name!r}; names cannot be overridden"
            )
    planned = [run for name in scenarios for run in plan_runs(name, planners, lambdas, runs, seed, kind, modes)]
    for scenario in scenarios.values():
        check_planners_solve(scenario.planner_options, kind, options_label)
        for planner in planners:
            for mode in modes if uses_predictability_weight(planner) else (FIXED,):  # unsupported modes fail here
                with planner_options_errors(planner, scenario.planner_options.get(planner, {})):
                    make_planners(scenario, planner, mode.parameter, seed, mode.kind)  # bad planner options fail here
        for index in range(runs):
            scenario.initial_states(seed + index)  # perturbed starts that overlap or leave the road fail here
    return planned


#: A family's figure: ``(logs by (scenario, planner, lambda), path, title, *, headline, headline_label,
#: headline_scale) -> path`` (``swapping.figure.paths_figure``, ``road.figure.road_figure``).
VariantFigure = Callable[..., Path]


def variant_figure(
    draw: VariantFigure,
    headline_metric: tuple[str, str, float],
    logs: Mapping[Run, Any],
    rows: Sequence[Row],
    path: Path,
    title: str,
) -> Path:
    """``ExperimentParts.figure`` of a multi-scenario family: ``draw`` the kept runs.

    Args:
        draw: the family's figure function.
        headline_metric: ``(column, label, scale)``: the metric compared across planners, its label and
            the factor to the label's unit (100: a share of runs in percent).
        logs: the kept run of every variant.
        rows: the finished rows of ``results.csv``; the headline is its mean, std and count over them
            per (scenario, planner, lambda), a non-fixed mode being its own planner (``summarise``).
    """
    metric, label, scale = headline_metric
    headline = {
        (entry["scenario"], entry["planner"], entry["lambda"]): entry[metric] for entry in summarise(rows, [metric])
    }
    keyed = {(run.scenario, run.variant_planner, run.predictability_weight): log for run, log in logs.items()}
    return draw(keyed, path, title, headline=headline, headline_label=label, headline_scale=scale)
