"""Numerical faults in the single-agent closed loop (``pa_compare.families.plan_faults``).

A planner's NaN plan is never executed: the step is a failed plan, the agent coasts on its shifted
previous plan (a zero control if none), ``planner_failures`` counts it and the planner is reset. An
invalid prediction fails the episode with a message naming the step, which the sweep records as a
``failed`` row.
"""

from dataclasses import replace

import numpy as np
import pytest

from pa_compare.core.dynamics import unicycle_step
from pa_compare.core.types import Plan, Prediction
from pa_compare.experiment.results import ERROR_COLUMN, STATUS_COLUMN, STATUS_FAILED, STATUS_OK
from pa_compare.experiment.sweep import Run, run_sweep
from pa_compare.families import single_agent
from pa_compare.families.plan_faults import NON_FINITE_PLAN, PredictionFault
from pa_compare.families.single_agent.closed_loop import simulate_single_agent
from pa_compare.families.single_agent.metrics import single_agent_metrics
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.prediction.observer import GoalObserver

HORIZON = 5


class FakePlanner:
    """Drives straight at 1 m/s, turning a little more each step; NaN plans at ``bad_steps``.

    ``bad`` is what goes NaN: ``"controls"`` or ``"states"``. The turn rate depends on the step, so a
    shifted plan's controls differ from the plan of the step (the test can tell which was executed).
    """

    def __init__(self, bad_steps=(), bad="controls"):
        self.bad_steps, self.bad = set(bad_steps), bad
        self.calls, self.resets = 0, 0

    def reset(self):
        self.resets += 1

    def plan(self, problem):
        step = self.calls
        self.calls += 1
        controls = np.stack([[1.0, 0.01 * (step + 1) * (i + 1)] for i in range(HORIZON)])
        states = [problem.state]
        for control in controls:
            states.append(unicycle_step(states[-1], control, 0.2))
        states = np.stack(states)
        if step in self.bad_steps:
            if self.bad == "controls":
                controls = np.full_like(controls, np.nan)
            else:
                states = states.copy()
                states[2:, :2] = np.inf
        return Plan(states, controls, {"goal": 1.0, "predictability": 0.5}, 1e-3, status="ok")


def short_scenario(**kwargs) -> SingleAgentScenario:
    return replace(SingleAgentScenario(), max_time_s=2.0, horizon_steps=HORIZON, **kwargs)


def test_a_nan_plan_is_replaced_by_the_shifted_previous_plan_and_counted():
    planner = FakePlanner(bad_steps=(3, 4))
    healthy = simulate_single_agent(short_scenario(), FakePlanner())
    log = simulate_single_agent(short_scenario(), planner)
    assert np.all(np.isfinite(log.states)) and np.all(np.isfinite(log.controls))
    assert np.all(np.isfinite(log.plan_states))
    assert single_agent_metrics(log)["planner_failures"] == 2
    for step in (3, 4):
        assert log.plan_statuses[step].startswith(NON_FINITE_PLAN)
        assert "planner status: ok" in log.plan_statuses[step]
        assert "shifted previous plan" in log.plan_statuses[step]
        assert np.isnan(log.plan_costs[step])  # the replacement was never scored: NaN with a status saying so
    assert [s for i, s in enumerate(log.plan_statuses) if i not in (3, 4)] == ["ok"] * (log.num_steps - 2)
    # Step 3 executes step 2's plan's second control, step 4 its third (the shift of the shift).
    np.testing.assert_array_equal(log.controls[3], [1.0, 0.01 * 3 * 2])
    np.testing.assert_array_equal(log.controls[4], [1.0, 0.01 * 3 * 3])
    # The replacement is its controls rolled out from the current state.
    np.testing.assert_allclose(log.plan_states[3, 0], log.states[3])
    np.testing.assert_allclose(log.plan_states[3, 1], log.states[4])
    # Before the fault, the episode is the healthy one.
    np.testing.assert_array_equal(log.states[:4], healthy.states[:4])
    assert planner.resets == 1 + 2  # once before the episode, once after each non-finite plan


def test_a_nan_first_plan_executes_a_zero_control():
    log = simulate_single_agent(short_scenario(), FakePlanner(bad_steps=(0,)))
    np.testing.assert_array_equal(log.controls[0], [0.0, 0.0])
    np.testing.assert_array_equal(log.states[1], log.states[0])
    assert "zero control" in log.plan_statuses[0]
    assert single_agent_metrics(log)["planner_failures"] == 1


def test_infinite_planned_states_with_finite_controls_are_a_failed_plan_too():
    log = simulate_single_agent(short_scenario(), FakePlanner(bad_steps=(2,), bad="states"))
    assert log.plan_statuses[2].startswith(NON_FINITE_PLAN)
    assert np.all(np.isfinite(log.plan_states))
    assert single_agent_metrics(log)["planner_failures"] == 1


class FaultyObserver(GoalObserver):
    """Predicts like the observer, but from step ``bad_step`` on hands over bad means or covariances."""

    bad_step, fault = 2, "nan_means"

    def __init__(self, config):
        super().__init__(config)
        self.calls = 0

    def predict(self, position):
        good = super().predict(position)
        self.calls += 1
        if self.calls - 1 < self.bad_step:
            return good
        means, covariances = np.array(good.means), np.array(good.covariances)
        if self.fault == "nan_means":
            means[1, 0, 0] = np.nan
        else:  # numerically singular: eigenvalues 2 and 5.6e-16
            covariances[0, 1] = [[1.0, 1.0], [1.0, 1.0 + 1e-15]]
        return Prediction(good.weights, means, covariances)


@pytest.mark.parametrize(
    ("fault", "message"), [("nan_means", "means: contains NaN"), ("singular", "numerically singular")]
)
def test_an_invalid_prediction_fails_the_episode_naming_the_step(monkeypatch, fault, message):
    monkeypatch.setattr(FaultyObserver, "fault", fault)
    monkeypatch.setattr(single_agent.closed_loop, "GoalObserver", FaultyObserver)
    with pytest.raises(PredictionFault, match=rf"step 2: the observer's prediction is invalid \(.*{message}"):
        simulate_single_agent(short_scenario(), FakePlanner())


def test_an_exactly_singular_covariance_is_rejected_by_prediction():
    with pytest.raises(ValueError, match="covariances: covariance is not positive definite"):
        Prediction.gaussian(np.zeros((1, 2)), np.array([[[1.0, 1.0], [1.0, 1.0]]]))
    # Ill-conditioned but usable (condition number 1e8) is accepted.
    Prediction.gaussian(np.zeros((1, 2)), np.array([np.diag([1e-8, 1.0])]))


def faulty_episode(run: Run):
    """A sweep episode whose seed-1 run hits an invalid prediction (module-level: it must pickle)."""
    scenario = short_scenario()
    if run.seed == 1:
        FaultyObserver.fault = "nan_means"
        single_agent.closed_loop.GoalObserver = FaultyObserver
    try:
        log = simulate_single_agent(scenario, FakePlanner())
    finally:
        single_agent.closed_loop.GoalObserver = GoalObserver
    return {"planner_failures": single_agent_metrics(log)["planner_failures"]}, None


def test_the_sweep_records_the_prediction_fault_and_goes_on(tmp_path):
    runs = [Run("single-agent", "fake", 0.0, seed=seed, run_index=seed) for seed in (0, 1, 2)]
    result = run_sweep(faulty_episode, runs, tmp_path / "results.csv", ("planner_failures",))
    rows = {int(row["seed"]): row for row in result.rows}
    assert [rows[seed][STATUS_COLUMN] for seed in (0, 1, 2)] == [STATUS_OK, STATUS_FAILED, STATUS_OK]
    assert "PredictionFault: step 2: the observer's prediction is invalid" in rows[1][ERROR_COLUMN]
    assert np.isnan(rows[1]["planner_failures"])  # NaN, and the error says why
