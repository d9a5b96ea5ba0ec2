"""``pa-compare run t-junction|lane-merge|t-junction-3|table-2|table-3|FILE.xml``.

A CommonRoad file whose ego cannot be placed (``commonroad.EgoPlacementError``: its start on no lane,
against the lanes, off the road, or overlapping an obstacle at the first step) is not run: its reason goes
to ``DIR/summary.md`` ("Skipped scenes", as ``table-3`` lists its skipped scenes) and the command returns a
``SkippedOutcome``, on which the CLI prints one line and exits with ``EXIT_SKIPPED`` (docs/cli.md). A
missing or broken file stays a usage error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pa_compare.experiment.config import apply_overrides, load_overrides
from pa_compare.experiment.request import RunRequest
from pa_compare.experiment.runner import ExperimentOutcome
from pa_compare.families.road.experiment import run_road_experiment
from pa_compare.families.road.scenario import DEFAULT_LAMBDAS, ROAD_SCENARIOS, make_road_scenario


@dataclass(frozen=True)
class SkippedOutcome(ExperimentOutcome):
    """An experiment that ran nothing because its scenes were skipped: ``skipped`` holds
    ``table3.SkippedScene``s (name and reason); ``files["summary"]`` lists them."""

    skipped: tuple = ()


def run_command(request: RunRequest) -> ExperimentOutcome:
    if request.scenario == "table-3":
        from pa_compare.families.road.table3 import run_table_3_command

        return run_table_3_command(request)
    if request.scenes is not None:
        raise ValueError(f"--scenes: only table-3 runs on a folder of scenes, not {request.scenario!r}")
    if request.kl_method is not None:
        raise ValueError("--kl-method: the road predictions are single Gaussians; there is no mixture KL to choose")
    names = ROAD_SCENARIOS if request.scenario == "table-2" else (request.scenario,)
    # A bad config file is a usage error even when the scene is then skipped.
    overrides = load_overrides(request.config) if request.config is not None else None
    scenarios = {}
    default_out = None
    for name in names:
        if name.endswith(".xml"):
            from pa_compare.families.road.commonroad import EgoPlacementError, load_commonroad  # the commonroad extra

            default_out = Path(name).stem  # recordings/<scenario name>, not recordings/<path>
            try:
                scenario = load_commonroad(name)
            except EgoPlacementError as error:
                return skip_file(Path(name), error, request.sweep_options(DEFAULT_LAMBDAS, default_out)["out_dir"])
        else:
            scenario = make_road_scenario(name)
        if overrides is not None:
            fixed = sorted({"network", "vehicles", "source"} & set(overrides))
            if fixed:
                raise ValueError(
                    f"{', '.join(fixed)}: the roads and vehicles come from the scenario (or a "
                    "CommonRoad file: pa-compare export SCENARIO FILE.xml, edit, run FILE.xml); "
                    "a config file cannot set them"
                )
            scenario = apply_overrides(scenario, overrides)
        scenarios[scenario.name] = scenario
    return run_road_experiment(scenarios, **request.sweep_options(DEFAULT_LAMBDAS, default_out))


def skip_file(path: Path, error: Exception, out_dir: Path) -> SkippedOutcome:
    """Write ``out_dir/summary.md`` naming the skipped scene ``path`` and why (``error``'s message without the
    file name it starts with); nothing else is written or changed there."""
    from pa_compare.families.road.table3 import SkippedScene, skipped_markdown

    reason = " ".join(str(error).removeprefix(f"{path}: ").split())
    skipped = (SkippedScene(path.stem, reason),)
    summary = (
        f"# {path.stem}: skipped, nothing was run\n\n"
        f"`{path}` loads, but its scene cannot be run (docs/cli.md, `pa-compare run FILE.xml`).\n\n"
        f"{skipped_markdown(skipped)}\n"
    )
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary_path = out_dir / "summary.md"
    summary_path.write_text(summary)
    return SkippedOutcome(summary, {"summary": summary_path}, False, [], skipped)
