"""``pa_compare.families.plan_faults``: the plan executed instead of a non-finite one, for the unicycle and
the kinematic bicycle, against a step-by-step roll-out and the closed forms of a shifted plan."""

from __future__ import annotations

import numpy as np
import pytest

from pa_compare.core.dynamics import BicycleParameters, bicycle_step, unicycle_step
from pa_compare.core.types import Plan
from pa_compare.families.plan_faults import (
    NON_FINITE_PLAN,
    executable_plan,
    replace_non_finite_plan,
    replacement_plan,
    unicycle_motion,
)
from pa_compare.families.road.closed_loop import bicycle_motion, replace_non_finite_road_plan

HORIZON = 6
DT_S = 0.2


def _plan(states: np.ndarray, controls: np.ndarray, status: str = "ok") -> Plan:
    return Plan(
        states=states,
        controls=controls,
        cost_breakdown={"task": 1.0, "kl": 2.0},
        solve_time_s=0.125,
        status=status,
    )


def _non_finite(size: int) -> Plan:
    states = np.zeros((HORIZON + 1, size))
    states[3, 0] = np.nan
    return _plan(states, np.zeros((HORIZON, 2)), status="diverged")


class _CountingPlanner:
    """Stands in for a planner: counts its resets."""

    def __init__(self) -> None:
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1


@pytest.fixture
def previous() -> Plan:
    rng = np.random.default_rng(4)
    controls = rng.uniform(-1.0, 1.0, (HORIZON, 2))
    return _plan(rng.normal(size=(HORIZON + 1, 3)), controls)


def test_the_unicycle_replacement_is_the_shifted_previous_plan_rolled_out_step_by_step(previous):
    state = np.array([1.0, -2.0, 0.3])
    replaced = replacement_plan(_non_finite(3), state, previous, unicycle_motion(DT_S))
    np.testing.assert_array_equal(replaced.controls[:-1], previous.controls[1:])
    np.testing.assert_array_equal(replaced.controls[-1], [0.0, 0.0])
    expected = [state]
    for control in replaced.controls:
        expected.append(unicycle_step(expected[-1], control, DT_S))
    np.testing.assert_array_equal(replaced.states, np.stack(expected))
    assert replaced.rollouts.shape == (0, HORIZON + 1, 3) and replaced.rollout_weights.shape == (0,)
    assert set(replaced.cost_breakdown) == {"task", "kl"} and all(np.isnan(list(replaced.cost_breakdown.values())))
    assert replaced.solve_time_s == 0.125
    assert replaced.status == f"{NON_FINITE_PLAN} (planner status: diverged); executed the shifted previous plan"
    # The unicycle shorthand is the same plan.
    again = replace_non_finite_plan(_non_finite(3), state, previous, DT_S)
    np.testing.assert_array_equal(again.states, replaced.states)
    assert again.status == replaced.status


def test_without_a_previous_plan_of_the_horizon_a_zero_control_is_executed(previous):
    state = np.array([0.5, 0.5, 1.0])
    short = _plan(previous.states[:3], previous.controls[:2])
    for earlier in (None, short):
        replaced = replacement_plan(_non_finite(3), state, earlier, unicycle_motion(DT_S))
        np.testing.assert_array_equal(replaced.controls, np.zeros((HORIZON, 2)))
        # A unicycle at zero speed and turn rate stays where it is.
        np.testing.assert_array_equal(replaced.states, np.broadcast_to(state, (HORIZON + 1, 3)))
        assert replaced.status.endswith("executed a zero control")


def test_the_bicycle_replacement_keeps_speed_and_steering_and_matches_the_road_loop_helper():
    vehicle = BicycleParameters()
    state = np.array([0.0, 1.0, 0.2, 5.0, 0.05])  # x, y, yaw, speed, steering angle
    replaced = replacement_plan(_non_finite(5), state, None, bicycle_motion(DT_S, vehicle))
    # Zero acceleration and steering rate: speed and steering angle stay, the car drives its arc.
    np.testing.assert_array_equal(replaced.states[:, 3], np.full(HORIZON + 1, 5.0))
    np.testing.assert_array_equal(replaced.states[:, 4], np.full(HORIZON + 1, 0.05))
    expected = [state]
    for _ in range(HORIZON):
        expected.append(bicycle_step(expected[-1], np.zeros(2), DT_S, vehicle))
    np.testing.assert_array_equal(replaced.states, np.stack(expected))
    assert replaced.rollouts.shape == (0, HORIZON + 1, 5)
    road = replace_non_finite_road_plan(_non_finite(5), state, None, DT_S, vehicle)
    np.testing.assert_array_equal(road.states, replaced.states)
    assert road.status == replaced.status


def test_executable_plan_keeps_a_finite_plan_and_resets_the_planner_only_for_a_replacement(previous):
    planner = _CountingPlanner()
    finite = _plan(previous.states, previous.controls)
    assert executable_plan(finite, planner, previous.states[0], None, unicycle_motion(DT_S)) is finite
    assert planner.resets == 0
    state = np.array([1.0, 2.0, 0.0])
    executed = executable_plan(_non_finite(3), planner, state, previous, unicycle_motion(DT_S))
    assert planner.resets == 1 and executed.status.startswith(NON_FINITE_PLAN)
    np.testing.assert_array_equal(executed.states[0], state)
    infinite = _plan(previous.states, np.full((HORIZON, 2), np.inf))
    assert executable_plan(infinite, planner, state, None, unicycle_motion(DT_S)).status.endswith("a zero control")
    assert planner.resets == 2
