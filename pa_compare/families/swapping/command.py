"""``pa-compare run swap-sym|swap-unsym|double-cross|circle-N|table-1``."""

from __future__ import annotations

from dataclasses import replace

from pa_compare.experiment.config import apply_overrides, load_overrides
from pa_compare.experiment.request import RunRequest
from pa_compare.experiment.runner import ExperimentOutcome
from pa_compare.families.swapping.experiment import run_multi_agent_experiment
from pa_compare.families.swapping.scenario import DEFAULT_LAMBDAS, TABLE_1_SCENARIOS, make_swap_scenario


def run_command(request: RunRequest) -> ExperimentOutcome:
    names = TABLE_1_SCENARIOS if request.scenario == "table-1" else (request.scenario,)
    scenarios = {}
    for name in names:
        scenario = make_swap_scenario(name)
        if request.config is not None:
            scenario = apply_overrides(scenario, load_overrides(request.config))
        if request.kl_method is not None:
            scenario = replace(scenario, kl_method=request.kl_method)
        if request.game_solver is not None:  # --game-solver wins over the config file's [game] solver
            scenario = replace(scenario, game=replace(scenario.game, solver=request.game_solver))
        scenarios[name] = scenario
    return run_multi_agent_experiment(scenarios, **request.sweep_options(DEFAULT_LAMBDAS))
