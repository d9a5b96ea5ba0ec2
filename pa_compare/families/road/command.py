"""``pa-compare run t-junction|lane-merge|t-junction-3|table-2|table-3|FILE.xml``."""

from __future__ import annotations

from pa_compare.experiment.config import apply_overrides, load_overrides
from pa_compare.experiment.request import RunRequest
from pa_compare.experiment.runner import ExperimentOutcome
from pa_compare.families.road.experiment import run_road_experiment
from pa_compare.families.road.scenario import DEFAULT_LAMBDAS, ROAD_SCENARIOS, make_road_scenario


def run_command(request: RunRequest) -> ExperimentOutcome:
    if request.scenario == "table-3":
        from pa_compare.families.road.table3 import run_table_3_command

        return run_table_3_command(request)
    if request.scenes is not None:
        raise ValueError(f"--scenes: only table-3 runs on a folder of scenes, not {request.scenario!r}")
    if request.kl_method is not None:
        raise ValueError("--kl-method: the road predictions are single Gaussians; there is no mixture KL to choose")
    names = ROAD_SCENARIOS if request.scenario == "table-2" else (request.scenario,)
    scenarios = {}
    default_out = None
    for name in names:
        if name.endswith(".xml"):
            from pa_compare.families.road.commonroad import load_commonroad  # the commonroad extra

            scenario = load_commonroad(name)
            default_out = scenario.name  # recordings/<scenario name>, not recordings/<path>
        else:
            scenario = make_road_scenario(name)
        if request.config is not None:
            overrides = load_overrides(request.config)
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
