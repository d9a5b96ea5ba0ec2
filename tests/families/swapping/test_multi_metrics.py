"""Multi-agent metrics on hand-built logs whose values are known in closed form."""

import numpy as np
import pytest

from pa_compare.core.types import MultiAgentEpisodeLog
from pa_compare.families.swapping.metrics import (
    ccw_pass_fraction,
    collision_pairs,
    min_separation_m,
    multi_agent_metrics,
    pair_windings,
)

DT, H = 0.2, 4


def make_log(states, controls=None, arrival=None, radius=0.4):
    """A log whose plans are the executed trajectory's next H + 1 states (held at the end)."""
    states = np.asarray(states, dtype=float)
    steps, count = states.shape[0] - 1, states.shape[1]
    controls = np.zeros((steps, count, 2)) if controls is None else np.asarray(controls, dtype=float)
    index = np.minimum(np.arange(steps)[:, None] + np.arange(H + 1)[None, :], steps)  # (T, H + 1)
    plan_states = states[index].transpose(0, 2, 1, 3)  # (T, N, H + 1, 3)
    return MultiAgentEpisodeLog(
        scenario="test",
        dt_s=DT,
        goals=states[-1, :, :2],
        agent_radius_m=radius,
        goal_tolerance_m=0.5,
        states=states,
        controls=controls,
        plan_states=plan_states,
        plan_costs=np.zeros((steps, count)),
        plan_statuses=tuple(("ok",) * count for _ in range(steps)),
        solve_times_s=np.zeros((steps, count)),
        rollouts=np.zeros((steps, count, 0, H + 1, 3), np.float32),
        rollout_weights=np.zeros((steps, count, 0), np.float32),
        game_states=plan_states,
        game_prediction_std_m=0.2,
        game_statuses=("ok",) * steps,
        game_iterations=np.zeros(steps),
        game_solve_times_s=np.zeros(steps),
        arrival_steps=np.full(count, steps) if arrival is None else np.asarray(arrival),
    )


def circling_pair(turn_rad, steps=40, radius=2.0):
    """Two agents on opposite ends of a diameter, rotating about the origin by ``turn_rad`` in total."""
    angles = np.linspace(0.0, turn_rad, steps + 1)
    first = np.stack([radius * np.cos(angles), radius * np.sin(angles), angles], axis=-1)
    return np.stack([first, -first * np.array([1, 1, 0]) + np.array([0, 0, 1]) * angles[:, None]], axis=1)


@pytest.mark.parametrize("turn", [np.pi, -np.pi, 0.7])
def test_winding_of_a_rotating_pair_is_its_rotation(turn):
    log = make_log(circling_pair(turn))
    assert pair_windings(log)[0] == pytest.approx(turn)


def test_passing_side_fraction_counts_only_pairs_that_passed():
    assert ccw_pass_fraction(make_log(circling_pair(np.pi))) == 1.0
    assert ccw_pass_fraction(make_log(circling_pair(-np.pi))) == 0.0
    assert np.isnan(ccw_pass_fraction(make_log(circling_pair(0.7))))


def test_separation_and_collisions_from_the_pair_distances():
    straight = np.zeros((11, 3, 3))
    straight[:, 0, 0] = np.linspace(0, 10, 11)
    straight[:, 1, 0] = np.linspace(10, 0, 11)  # meets agent 0 head-on at x = 5, t = 5
    straight[:, 1, 1] = 0.5  # offset 0.5 m sideways
    straight[:, 2, 1] = 20.0  # far away
    log = make_log(straight)
    assert min_separation_m(log) == pytest.approx(0.5)
    assert collision_pairs(log) == 1  # 0.5 m < 2 * 0.4 m
    assert collision_pairs(make_log(straight, radius=0.2)) == 0


def test_executed_constant_velocity_plans_have_zero_aligned_effort_and_the_speed_floor():
    steps, speed = 30, 1.5
    states = np.zeros((steps + 1, 2, 3))
    states[:, 0, 0] = speed * DT * np.arange(steps + 1)
    states[:, 1, 1] = 10.0 + speed * DT * np.arange(steps + 1)
    states[:, 1, 2] = np.pi / 2
    controls = np.zeros((steps, 2, 2))
    controls[:, :, 0] = speed
    # Only the steps before arrival count: stop the comparison where the held plan end would show.
    log = make_log(states, controls, arrival=[steps - H, steps - H])
    metrics = multi_agent_metrics(log)
    assert metrics["planning_effort_aligned"] == pytest.approx(0.0, abs=1e-12)
    # Index-aligned: every plan point shifts by v dt, (H + 1) (v dt)^2 per pair of plans.
    assert metrics["planning_effort"] == pytest.approx((H + 1) * (speed * DT) ** 2)
    assert metrics["mean_abs_acc"] == 0.0 and metrics["mean_abs_ang_vel"] == 0.0
    assert metrics["path_length_m"] == pytest.approx(speed * DT * steps)
    assert metrics["time_to_goal_s"] == pytest.approx(DT * (steps - H)) and metrics["success"]


def test_acceleration_uses_only_the_steps_before_arrival():
    steps = 10
    states = np.zeros((steps + 1, 2, 3))
    states[:, 1, 1] = 5.0
    controls = np.zeros((steps, 2, 2))
    controls[:, :, 0] = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0])[:, None]
    log = make_log(states, controls, arrival=[5, steps])
    # Agent 0: |dv| = 0.2 for 4 changes over its 5 active steps -> 1 m/s^2; agent 1 also sees the drop to 0.
    expected_1 = (4 * 0.2 + 0.8) / 9 / DT
    assert multi_agent_metrics(log)["mean_abs_acc"] == pytest.approx((1.0 + expected_1) / 2)


def solve_log():
    """Three agents, four steps: agent 1 arrives at step 2 and agent 2 at step 1 (parked after), agent 0 never.

    Solve times (ms) per step and agent; the parked entries are 900 ms so that counting them would show.
    """
    states = np.zeros((5, 3, 3))
    states[:, 1, 1] = 5.0
    states[:, 2, 1] = 10.0
    log = make_log(states, arrival=[-1, 2, 1])
    statuses = (
        ("ok", "ok", "ok"),
        ("max_iterations", "ok", "parked"),
        ("ok", "parked", "parked"),
        ("infeasible", "parked", "parked"),
    )
    solve_ms = np.array([[4.0, 1.0, 7.0], [2.0, 3.0, 900.0], [5.0, 900.0, 900.0], [6.0, 900.0, 900.0]])
    return type(log)(
        **{
            **log.__dict__,
            "plan_statuses": statuses,
            "solve_times_s": solve_ms / 1e3,
            "game_statuses": ("ok", "Maximum_Iterations_Exceeded (fallback)", "ok", "Infeasible_Problem_Detected"),
            "game_solve_times_s": np.array([30.0, 10.0, 20.0, 50.0]) / 1e3,
        }
    )


def test_agent_solve_median_leaves_out_parked_agents():
    # Planning entries: 4, 1, 7 | 2, 3 | 5 | 6 -> sorted 1 2 3 4 5 6 7, median 4 ms (900 ms never counted).
    assert multi_agent_metrics(solve_log())["median_solve_time_ms"] == pytest.approx(4.0, rel=1e-12)


def test_agent_solve_median_of_an_all_parked_log_is_nan():
    log = solve_log()
    parked = type(log)(**{**log.__dict__, "plan_statuses": tuple(("parked",) * 3 for _ in range(4))})
    assert np.isnan(multi_agent_metrics(parked)["median_solve_time_ms"])


def test_game_solve_median_by_hand():
    # 30, 10, 20, 50 ms -> sorted 10 20 30 50, median (20 + 30) / 2 = 25 ms.
    assert multi_agent_metrics(solve_log())["median_game_solve_ms"] == pytest.approx(25.0, rel=1e-12)


def test_game_and_planner_failures_count_by_hand():
    metrics = multi_agent_metrics(solve_log())
    assert metrics["game_failures"] == 2  # steps 1 and 3 are not "ok"
    assert metrics["planner_failures"] == 2  # agent 0 at steps 1 and 3; "parked" is not a failure


def test_arrival_metrics_by_hand():
    log = solve_log()  # agent 0 never arrives
    metrics = multi_agent_metrics(log)
    assert metrics["reached_fraction"] == pytest.approx(2 / 3)
    assert np.isnan(metrics["time_to_goal_s"]) and not metrics["success"]
    arrived = type(log)(**{**log.__dict__, "arrival_steps": np.array([3, 2, 1])})
    assert multi_agent_metrics(arrived)["time_to_goal_s"] == pytest.approx(3 * DT)  # the last arrival
    assert multi_agent_metrics(arrived)["reached_fraction"] == 1.0
