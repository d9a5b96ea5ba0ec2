"""Numerical faults in the road closed loop (``pa_compare.families.road.closed_loop``).

A planner's NaN plan is never executed (the vehicle drives its shifted previous plan, rolled out with
the kinematic bicycle; the vehicle-step counts in ``planner_failures``; the planner is reset); a
prediction model whose prediction is invalid fails the episode with a ``PredictionFault`` naming the
step. Fake planners and a fake prediction model keep these tests fast and independent of MPPI.
"""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from pa_compare.core.dynamics import bicycle_step
from pa_compare.core.types import Plan, Prediction
from pa_compare.families.plan_faults import NON_FINITE_PLAN, PredictionFault
from pa_compare.families.road.closed_loop import replace_non_finite_road_plan, simulate_road
from pa_compare.families.road.metrics import road_metrics
from pa_compare.families.road.scenario import make_road_scenario
from pa_compare.prediction.road import RoadPredictions


def short_scenario():
    return replace(make_road_scenario("t-junction"), max_time_s=0.6)  # 6 steps


def rollout(scenario, state, controls):
    states = [np.asarray(state, float)]
    for control in controls:
        states.append(bicycle_step(states[-1], control, scenario.dt_s, scenario.vehicle))
    return np.stack(states)


def control_of(step, index):
    """The fake planner's control ``index`` of the plan made at ``step``: distinct per step and index."""
    return [0.1 * (step + 1), 0.001 * (step + 1) * (index + 1)]


class FakePlanner:
    """Plans ``control_of(step, i)`` rolled out from the problem's state; NaN controls (or, with
    ``nan_states``, NaN states) at ``bad_steps``."""

    def __init__(self, scenario, bad_steps=(), nan_states=False):
        self.scenario, self.bad_steps, self.nan_states = scenario, set(bad_steps), nan_states
        self.calls, self.resets = 0, 0

    def reset(self):
        self.resets += 1

    def plan(self, problem):
        step = self.calls
        self.calls += 1
        controls = np.array([control_of(step, i) for i in range(self.scenario.horizon_steps)])
        states = rollout(self.scenario, problem.state, controls)
        if step in self.bad_steps:
            if self.nan_states:
                states[3:] = np.inf
            else:
                controls = np.full_like(controls, np.nan)
        no_rollouts = np.zeros((0, self.scenario.horizon_steps + 1, 5))  # the road loop logs (R, H + 1, 5)
        return Plan(states, controls, {"progress": 1.0, "collision": 0.5}, 1e-3, rollouts=no_rollouts)


class FakePredictor:
    """Every vehicle keeps its speed along its heading; at ``bad_step`` it builds a NaN mean (which
    ``Prediction`` rejects) or, with ``bad="headings"``, predicts NaN headings."""

    def __init__(self, scenario, bad_step=None, bad="means"):
        self.horizon, self.dt_s = scenario.horizon_steps, scenario.dt_s
        self.bad_step, self.bad, self.calls = bad_step, bad, 0

    def reset(self):
        self.calls = 0

    def predict(self, joint_state):
        step = self.calls
        self.calls += 1
        times = self.dt_s * np.arange(1, self.horizon + 1)
        predictions, headings, modes = [], [], []
        for x, y, yaw, speed, _ in joint_state:
            means = np.stack((x + speed * np.cos(yaw) * times, y + speed * np.sin(yaw) * times), axis=1)
            if step == self.bad_step and self.bad == "means":
                means[4] = np.nan
            predictions.append(Prediction.gaussian(means, (0.5 + 0.5 * times)[:, None, None] ** 2 * np.eye(2)))
            headings.append(np.full(self.horizon, np.nan if step == self.bad_step and self.bad == "headings" else yaw))
            modes.append(np.stack((means, means)))
        return RoadPredictions(tuple(predictions), np.array(headings), np.ones(len(joint_state)), np.array(modes))


def run(scenario, planners, predictor=None):
    return simulate_road(
        scenario, planners, scenario.initial_states(0), prediction_model=predictor or FakePredictor(scenario)
    )


@pytest.mark.parametrize("nan_states", [False, True])
def test_a_non_finite_plan_of_one_vehicle_is_replaced_and_counted_and_the_other_is_untouched(nan_states):
    scenario = short_scenario()
    planners = [FakePlanner(scenario), FakePlanner(scenario, bad_steps=(2, 3), nan_states=nan_states)]
    log = run(scenario, planners)
    assert np.all(np.isfinite(log.states)) and np.all(np.isfinite(log.plan_states))
    assert road_metrics(log)["planner_failures"] == 2
    for step in (2, 3):
        status = log.plan_statuses[step][1]
        assert status.startswith(f"{NON_FINITE_PLAN} (planner status: ok)") and "shifted previous plan" in status
        assert np.isnan(log.plan_costs[step, 1])
    # Vehicle 1 executes its step-1 plan's second and then third control...
    np.testing.assert_array_equal(log.controls[2, 1], control_of(1, 1))
    np.testing.assert_array_equal(log.controls[3, 1], control_of(1, 2))
    # ...the logged plan is that shifted plan rolled out with the bicycle from the state it planned from...
    shifted = np.concatenate(([control_of(1, i) for i in range(2, scenario.horizon_steps)], np.zeros((2, 2))))
    np.testing.assert_allclose(log.plan_states[3, 1], rollout(scenario, log.states[3, 1], shifted), rtol=0, atol=1e-12)
    # ...and its state follows the bicycle under what it executed; afterwards its (reset) planner is back.
    for step in range(log.num_steps):
        expected = bicycle_step(log.states[step], log.controls[step], scenario.dt_s, scenario.vehicle)
        np.testing.assert_array_equal(log.states[step + 1], expected)
        np.testing.assert_array_equal(log.controls[step, 0], control_of(step, 0))
        assert log.plan_statuses[step][0] == "ok"
    np.testing.assert_array_equal(log.controls[4, 1], control_of(4, 0))
    assert planners[1].resets == 3 and planners[0].resets == 1


def test_a_non_finite_first_plan_executes_a_zero_control_that_keeps_speed_and_steering():
    scenario = short_scenario()
    planners = [FakePlanner(scenario, bad_steps=(0,)) for _ in range(scenario.num_vehicles)]
    log = run(scenario, planners)
    np.testing.assert_array_equal(log.controls[0], 0.0)
    np.testing.assert_array_equal(log.states[1, :, 3:], log.states[0, :, 3:])
    assert all("zero control" in status for status in log.plan_statuses[0])
    assert road_metrics(log)["planner_failures"] == scenario.num_vehicles


def test_the_replacement_of_a_replacement_keeps_shifting():
    scenario = short_scenario()
    state = scenario.initial_states(0)[0]
    horizon = scenario.horizon_steps
    previous = FakePlanner(scenario).plan(SimpleNamespace(state=state))
    bad = Plan(np.full((horizon + 1, 5), np.nan), np.full((horizon, 2), np.nan), {"progress": np.nan}, 0.0, "ok")
    first = replace_non_finite_road_plan(bad, state, previous, scenario.dt_s, scenario.vehicle)
    second = replace_non_finite_road_plan(bad, first.states[1], first, scenario.dt_s, scenario.vehicle)
    np.testing.assert_array_equal(second.controls[: horizon - 2], previous.controls[2:])
    np.testing.assert_array_equal(second.controls[horizon - 2 :], 0.0)
    assert second.states.shape == (horizon + 1, 5) and second.rollouts.shape == (0, horizon + 1, 5)
    assert np.isnan(second.total_cost) and second.status.startswith(NON_FINITE_PLAN)


def test_an_invalid_prediction_fails_the_episode_naming_the_step():
    scenario = short_scenario()
    planners = [FakePlanner(scenario) for _ in range(scenario.num_vehicles)]
    with pytest.raises(PredictionFault, match=r"step 3: the road prediction model's prediction is invalid \(means"):
        run(scenario, planners, FakePredictor(scenario, bad_step=3))


def test_non_finite_predicted_headings_fail_the_episode_naming_the_step():
    scenario = short_scenario()
    planners = [FakePlanner(scenario) for _ in range(scenario.num_vehicles)]
    with pytest.raises(PredictionFault, match=r"step 2: the road prediction model's prediction is invalid \(headings"):
        run(scenario, planners, FakePredictor(scenario, bad_step=2, bad="headings"))
    # The planners never saw a step-2 problem.
    assert [planner.calls for planner in planners] == [2, 2]
