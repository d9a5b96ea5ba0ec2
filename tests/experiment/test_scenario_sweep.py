"""``pa_compare.experiment.scenario_sweep``: planning the runs of several scenarios (against ``plan_runs``
per scenario, the oracle) with every check before the first episode, and the figure's inputs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from pa_compare.costs.predictability_modes import FIXED, PredictabilityMode
from pa_compare.experiment.scenario_sweep import plan_scenario_runs, variant_figure
from pa_compare.experiment.sweep import Run, plan_runs
from pa_compare.planning.interface import ProblemKind
from pa_compare.planning.registry import UnsupportedPlannerError

KIND = ProblemKind.UNICYCLE_SINGLE  # mppi reads lambda, legibility does not: both kinds of planner


@dataclass
class _Scenario:
    """What ``plan_scenario_runs`` reads of a scenario; it records the seeds it was asked to start."""

    name: str
    planner_options: dict = field(default_factory=dict)
    started: list[int] = field(default_factory=list)
    bad_seed: int | None = None

    def initial_states(self, seed: int) -> np.ndarray:
        self.started.append(seed)
        if seed == self.bad_seed:
            raise ValueError(f"initial_states: agents overlap for seed {seed}")
        return np.zeros((1, 3))


def _plan(scenarios, planners=("mppi", "legibility"), modes=(FIXED,), make=None, kind=KIND, **changes):
    calls = []

    def make_planners(scenario, planner, parameter, seed, kind):
        calls.append((scenario.name, planner, parameter, seed, kind))
        if make is not None:
            make(scenario, planner, parameter, seed, kind)

    arguments = {"lambdas": (0.0, 2.5), "runs": 2, "seed": 7, **changes}
    planned = plan_scenario_runs(
        scenarios,
        list(planners),
        arguments["lambdas"],
        arguments["runs"],
        arguments["seed"],
        kind,
        make_planners,
        "planner_options of a test scenario",
        modes,
    )
    return planned, calls


def test_the_runs_are_plan_runs_of_every_scenario_in_order_and_every_variant_is_built_once():
    adaptive = PredictabilityMode.for_run("adaptive", 0.5)
    scenarios = {"b": _Scenario("b"), "a": _Scenario("a")}
    planned, calls = _plan(scenarios, modes=(FIXED, adaptive))
    expected = [
        run
        for name in ("b", "a")
        for run in plan_runs(name, ["mppi", "legibility"], (0.0, 2.5), 2, 7, KIND, (FIXED, adaptive))
    ]
    assert planned == expected
    # mppi with every mode, legibility (no lambda) with the fixed one only; the base seed each time.
    assert calls == [
        (name, planner, mode.parameter, 7, mode.kind)
        for name in ("b", "a")
        for planner, modes in (("mppi", (FIXED, adaptive)), ("legibility", (FIXED,)))
        for mode in modes
    ]
    assert scenarios["a"].started == [7, 8] and scenarios["b"].started == [7, 8]


def test_bad_input_fails_before_any_episode_naming_what_is_wrong():
    with pytest.raises(ValueError, match="seed"):
        _plan({"a": _Scenario("a")}, seed=-1)
    with pytest.raises(ValueError, match=r"name: the scenario run as 'a' is named 'b'"):
        _plan({"a": _Scenario("b")})
    with pytest.raises(ValueError, match="runs"):
        _plan({"a": _Scenario("a")}, runs=0)
    # Options of a planner that cannot solve the scenarios' problem (legibility plays no games) are a mistake.
    with pytest.raises(UnsupportedPlannerError, match="legibility cannot solve planner_options of a test scenario"):
        _plan({"a": _Scenario("a", planner_options={"legibility": {}})}, ("mppi",), kind=ProblemKind.UNICYCLE_GAME)
    with pytest.raises(KeyError, match="no-such-planner"):
        _plan({"a": _Scenario("a", planner_options={"no-such-planner": {}})})
    with pytest.raises(ValueError, match="agents overlap for seed 8"):
        _plan({"a": _Scenario("a", bad_seed=8)})

    def refuse(scenario, planner, parameter, seed, kind):
        if planner == "legibility":
            raise ValueError("planner_options: legibility has no option 'x'")

    with pytest.raises(ValueError, match="no option 'x'"):
        _plan({"a": _Scenario("a")}, make=refuse)


def test_the_figure_gets_the_kept_logs_per_variant_and_the_headline_over_every_finished_row(tmp_path):
    runs = [Run("s", "mppi", 0.0, 0, 0), Run("s", "mppi", 2.5, 0, 0), Run("s", "mppi", 0.5, 0, 0, "adaptive")]
    logs = {run: f"log {index}" for index, run in enumerate(runs)}
    rows = [
        {"scenario": "s", "planner": "mppi", "lambda": 0.0, "predictability": "fixed", "pe": 1.0},
        {"scenario": "s", "planner": "mppi", "lambda": 0.0, "predictability": "fixed", "pe": 3.0},
        {"scenario": "s", "planner": "mppi", "lambda": 2.5, "predictability": "fixed", "pe": 5.0},
        {"scenario": "s", "planner": "mppi", "lambda": 0.5, "predictability": "adaptive", "pe": 2.0},
    ]
    seen = {}

    def draw(keyed, path, title, **headline):
        seen.update(keyed=keyed, path=path, title=title, **headline)
        return path

    assert variant_figure(draw, ("pe", "PE (m^2)", 100.0), logs, rows, tmp_path / "f.png", "t") == tmp_path / "f.png"
    assert seen["keyed"] == {
        ("s", "mppi", 0.0): "log 0",
        ("s", "mppi", 2.5): "log 1",
        ("s", "mppi-adaptive", 0.5): "log 2",
    }
    assert seen["title"] == "t" and seen["headline_label"] == "PE (m^2)" and seen["headline_scale"] == 100.0
    headline = seen["headline"]
    assert set(headline) == {("s", "mppi", 0.0), ("s", "mppi", 2.5), ("s", "mppi-adaptive", 0.5)}
    mean, std, count = headline[("s", "mppi", 0.0)]
    assert (mean, std, count) == (2.0, 1.0, 2)  # population std of 1 and 3
    assert headline[("s", "mppi", 2.5)][0] == 5.0 and headline[("s", "mppi", 2.5)][2] == 1
