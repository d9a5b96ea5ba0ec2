"""``pa-compare run single-agent``: the request's settings applied to the scenario, then the sweep."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

from pa_compare.experiment.config import apply_overrides, load_overrides
from pa_compare.experiment.request import RunRequest
from pa_compare.experiment.runner import ExperimentOutcome
from pa_compare.families.single_agent.experiment import run_single_agent_experiment
from pa_compare.families.single_agent.scenario import DEFAULT_LAMBDAS, SingleAgentScenario


def run_command(request: RunRequest) -> ExperimentOutcome:
    scenario = SingleAgentScenario()
    if request.config is not None:
        overrides = load_overrides(request.config)
        cost = overrides.get("cost")
        if isinstance(cost, Mapping) and "predictability_weight" in cost:
            raise ValueError("cost.predictability_weight: set by --lambdas, not by the config file")
        scenario = apply_overrides(scenario, overrides)
    if request.kl_method is not None:
        scenario = replace(scenario, cost=replace(scenario.cost, kl_method=request.kl_method))
    return run_single_agent_experiment(scenario, **request.sweep_options(DEFAULT_LAMBDAS))
