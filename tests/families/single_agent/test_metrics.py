"""Metrics on hand-built episodes whose values are known in closed form."""

import numpy as np
import pytest
from single_agent_fakes import make_log

from pa_compare.families.single_agent import metrics


def straight_line_log(speed=1.5, steps=30, horizon=10, dt=0.2):
    """Driving along +x at constant speed, each plan the continuation of the same straight line."""
    x = speed * dt * np.arange(steps + 1 + horizon)
    states = np.stack((x[: steps + 1], np.zeros(steps + 1), np.zeros(steps + 1)), axis=1)
    plans = np.stack(
        [np.stack((x[t : t + horizon + 1], np.zeros(horizon + 1), np.zeros(horizon + 1)), 1) for t in range(steps)]
    )
    beliefs = np.stack((1 - np.linspace(0.3, 1.0, steps + 1), np.linspace(0.3, 1.0, steps + 1)), 1)
    return make_log(states, np.tile([speed, 0.0], (steps, 1)), plans, beliefs, dt=dt)


def test_planning_effort_of_an_unchanging_plan():
    log = straight_line_log(speed=1.5, horizon=10)
    assert metrics.planning_effort_aligned(log) == pytest.approx(0.0, abs=1e-24)
    # Index-aligned: every one of the H + 1 points is one step (v dt) ahead of its partner.
    assert metrics.planning_effort(log) == pytest.approx(11 * (1.5 * 0.2) ** 2)


def test_planning_effort_sees_a_replanned_step():
    log = straight_line_log(speed=1.0, horizon=4)
    plans = log.plan_states.copy()
    plans[5, 1:, 1] += 0.5  # one plan swerves by 0.5 m at every future point
    swerved = make_log(log.states, log.controls, plans, log.beliefs)
    pairs = log.num_steps - 1
    # Time-aligned: plan 4 vs 5 compares plan 5's points 0..3 (3 of them swerved) with plan 4's
    # points 1..4, and plan 5 vs 6 compares plan 5's points 1..4 (all 4 swerved) with plan 6's 0..3.
    assert metrics.planning_effort_aligned(swerved) == pytest.approx((3 * 0.25 + 4 * 0.25) / pairs)
    # Index-aligned: the unchanged plans still differ by one step (1 m * 0.2 s) at each of the
    # 5 points; the swerve adds 0.25 m^2 at 4 points in both pairs that involve plan 5.
    assert metrics.planning_effort(log) == pytest.approx(5 * 0.2**2)
    assert metrics.planning_effort(swerved) == pytest.approx(5 * 0.2**2 + 2 * 4 * 0.25 / pairs)


def test_kinematic_metrics_and_path_length():
    log = straight_line_log(speed=1.5, steps=30)
    assert metrics.path_length_m(log) == pytest.approx(30 * 0.3)
    assert metrics.mean_abs_acc(log) == 0.0
    controls = log.controls.copy()
    controls[::2, 0] = 1.0  # speeds alternate 1.0, 1.5: |dv| = 0.5 every step
    controls[:, 1] = np.where(np.arange(30) % 3 == 0, -0.6, 0.3)
    wobbly = make_log(log.states, controls, log.plan_states, log.beliefs)
    assert metrics.mean_abs_acc(wobbly) == pytest.approx(0.5 / 0.2)
    assert metrics.mean_abs_ang_vel(wobbly) == pytest.approx((10 * 0.6 + 20 * 0.3) / 30)


def test_belief_times_and_goal_time():
    log = straight_line_log(steps=30)  # belief in B goes linearly from 0.3 to 1.0 over 6 s
    # b_t = 0.3 + 0.7 t / 30 reaches 0.5 at t = 8.57 (first step 9, 1.8 s) and 0.8 at t = 21.4 (4.4 s).
    assert metrics.t_belief_0p5_s(log) == pytest.approx(1.8)
    assert metrics.t_belief_0p8_s(log) == pytest.approx(4.4)
    assert metrics.time_to_goal_s(log) == pytest.approx(6.0)
    assert metrics.final_belief_true_goal(log) == pytest.approx(1.0)
    never = make_log(log.states, log.controls, log.plan_states, log.beliefs[:, ::-1], reached=False)
    assert np.isnan(metrics.t_belief_0p8_s(never)) and np.isnan(metrics.time_to_goal_s(never))


def timed_log(solve_times_s, statuses=None):
    """The straight-line episode with the given per-step solve times (s) and planner statuses."""
    log = straight_line_log(steps=len(solve_times_s))
    statuses = ("ok",) * len(solve_times_s) if statuses is None else tuple(statuses)
    return type(log)(**{**log.__dict__, "solve_times_s": np.asarray(solve_times_s, float), "plan_statuses": statuses})


def test_solve_time_median_and_p90_by_hand():
    # Sorted: 1, 2, 3, 4, 10 ms. Median: the middle one, 3 ms. p90 (linear between order statistics):
    # rank 0.9 * (5 - 1) = 3.6, so 4 + 0.6 * (10 - 4) = 7.6 ms.
    log = timed_log([0.004, 0.001, 0.003, 0.010, 0.002])
    assert metrics.median_solve_time_ms(log) == pytest.approx(3.0, rel=1e-12)
    assert metrics.p90_solve_time_ms(log) == pytest.approx(7.6, rel=1e-12)


def test_solve_time_median_of_an_even_count_is_the_mean_of_the_middle_two():
    # Sorted 1, 2, 6, 8 ms: median (2 + 6) / 2 = 4 ms; p90 rank 0.9 * 3 = 2.7: 6 + 0.7 * (8 - 6) = 7.4 ms.
    log = timed_log([0.008, 0.002, 0.006, 0.001])
    assert metrics.median_solve_time_ms(log) == pytest.approx(4.0, rel=1e-12)
    assert metrics.p90_solve_time_ms(log) == pytest.approx(7.4, rel=1e-12)


def test_planner_failures_count_every_status_but_ok():
    log = timed_log([1e-3] * 5, statuses=["ok", "max_iterations", "ok", "infeasible", "ok"])
    assert metrics.planner_failures(log) == 2
    assert metrics.single_agent_metrics(log)["planner_failures"] == 2
