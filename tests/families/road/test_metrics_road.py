"""Road metrics against brute force and closed forms on synthetic logs (``tests/road_fakes.py``).

Oracles: dense point sampling inside boxes for ``box_overlap``; hand-built logs whose deadlock,
collision and crossing order are known by construction; a circle driven at constant speed
(yaw rate ``v / R``, lateral acceleration ``v^2 / R``, chords ``2 R sin(v dt / 2R)``) and a constant
acceleration ramp for the motion metrics.
"""

import math

import numpy as np
import pytest
from road_fakes import road_log, states_from, straight_drives

from pa_compare.costs.road import Footprint
from pa_compare.families.road.metrics import (
    ROAD_METRICS,
    box_overlap,
    collision,
    collision_steps,
    deadlock,
    distance_m,
    planning_effort_aligned,
    priority_first,
    road_metrics,
)

# m, the brute force's sampling step (0.01 until issue 14); near-touching pairs, within 3 steps, are skipped.
GRID = 0.02


def inside_convex(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """``(P,)`` whether points lie in (or on) a counter-clockwise convex polygon ``(4, 2)``."""
    edges = np.roll(corners, -1, axis=0) - corners
    rel = points[:, None, :] - corners[None]
    return np.all(edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0] >= 0.0, axis=1)


def box_samples(footprint: Footprint, position, heading) -> np.ndarray:
    """Points every ``GRID`` over the whole box, its boundary included."""
    u = np.linspace(-footprint.length_m / 2, footprint.length_m / 2, int(footprint.length_m / GRID) + 1)
    v = np.linspace(-footprint.width_m / 2, footprint.width_m / 2, int(footprint.width_m / GRID) + 1)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    c, s = math.cos(heading), math.sin(heading)
    return position + np.stack((uu.ravel() * c - vv.ravel() * s, uu.ravel() * s + vv.ravel() * c), axis=1)


def brute_force_overlap(box_a, box_b) -> bool:
    (fa, pa, ha), (fb, pb, hb) = box_a, box_b
    return bool(
        np.any(inside_convex(box_samples(fa, pa, ha), fb.corners(pb, hb)))
        or np.any(inside_convex(box_samples(fb, pb, hb), fa.corners(pa, ha)))
    )


def test_box_overlap_matches_dense_sampling_on_random_boxes():
    rng = np.random.default_rng(0)
    outcomes, checked = [], 0
    while checked < 150:
        sizes = rng.uniform([1.0, 0.5], [5.0, 2.0], (2, 2))
        a = (Footprint(*sizes[0]), rng.uniform(-1.0, 1.0, 2), rng.uniform(-math.pi, math.pi))
        b = (Footprint(*sizes[1]), rng.uniform(-4.0, 4.0, 2), rng.uniform(-math.pi, math.pi))
        # Skip near-touching pairs, where a finite grid cannot decide: growing or shrinking b by
        # 3 grid steps on every side must not change the brute force's answer.
        grown = (Footprint(sizes[1, 0] + 6 * GRID, sizes[1, 1] + 6 * GRID), b[1], b[2])
        shrunk = (Footprint(sizes[1, 0] - 6 * GRID, sizes[1, 1] - 6 * GRID), b[1], b[2])
        expected = brute_force_overlap(a, b)
        if brute_force_overlap(a, grown) != brute_force_overlap(a, shrunk):
            continue
        got = box_overlap(a[0].corners(a[1], a[2]), b[0].corners(b[1], b[2]))
        assert bool(got) == expected
        outcomes.append(expected)
        checked += 1
    assert 30 < sum(outcomes) < 120  # both answers occur often


def test_box_overlap_of_a_cross_with_no_corner_inside_the_other():
    long_thin = Footprint(6.0, 0.5)
    corners_a = long_thin.corners(np.zeros(2), 0.0)
    corners_b = long_thin.corners(np.zeros(2), math.pi / 2)
    assert not np.any(inside_convex(corners_a, corners_b)) and not np.any(inside_convex(corners_b, corners_a))
    assert bool(box_overlap(corners_a, corners_b))
    assert not bool(box_overlap(corners_a, long_thin.corners(np.array([0.0, 0.51]), 0.0)))
    # Batched over leading axes like the episode's (T + 1,) steps.
    batch = box_overlap(np.stack((corners_a, corners_a)), np.stack((corners_b, corners_a + [0.0, 0.6])))
    assert batch.tolist() == [True, False]


def stop_and_wait(seconds_stopped: float, dt: float = 0.1, total_s: float = 10.0, drive_on: bool = True) -> np.ndarray:
    """Speeds ``(T + 1, 2)``: both drive at 5 m/s for 2 s, both stand for ``seconds_stopped``, then
    (if ``drive_on``) both drive again."""
    steps = int(round(total_s / dt))
    t = dt * np.arange(steps + 1)
    stopped = (t >= 2.0 - 1e-9) & (t <= 2.0 + seconds_stopped + 1e-9)
    speeds = np.where(stopped, 0.0, 5.0)
    if not drive_on:
        speeds[t > 2.0] = 0.0
    return np.stack((speeds, speeds), axis=1)


def test_both_vehicles_standing_for_the_deadlock_time_is_a_deadlock():
    assert deadlock(road_log(straight_drives(stop_and_wait(3.0))))
    assert deadlock(road_log(straight_drives(stop_and_wait(4.0, drive_on=False))))
    # A deadlock that dissolves still counts; a shorter stand does not.
    assert not deadlock(road_log(straight_drives(stop_and_wait(2.9))))
    assert not deadlock(road_log(straight_drives(stop_and_wait(2.0))))
    # Creeping below the threshold speed is standing; above it is driving.
    speeds = stop_and_wait(4.0)
    assert deadlock(road_log(straight_drives(np.where(speeds == 0.0, 0.4, speeds))))
    assert not deadlock(road_log(straight_drives(np.where(speeds == 0.0, 0.6, speeds))))


def test_one_vehicle_waiting_while_the_other_drives_is_not_a_deadlock():
    speeds = stop_and_wait(6.0)
    speeds[:, 0] = 5.0  # vehicle 0 never stops
    assert not deadlock(road_log(straight_drives(speeds)))


def test_a_vehicle_standing_short_of_its_goal_after_the_other_arrived_is_a_deadlock():
    # Vehicle 0 reaches its goal (20 m) and stops there; vehicle 1 stands for 4 s short of its goal.
    speeds = stop_and_wait(4.0, drive_on=False)
    states = straight_drives(speeds)
    log = road_log(states, goal_progress_m=[states[-1, 0, 0] - 1.0, 1e3])
    assert log.arrival_steps[0] >= 0 and log.arrival_steps[1] == -1
    assert deadlock(log)
    # Both at their goals when they stop: not a deadlock.
    assert not deadlock(road_log(states, goal_progress_m=[states[-1, 0, 0] - 1.0] * 2))


def test_a_collision_is_not_a_deadlock():
    # Both drive into the same spot along x and stand there, boxes overlapping.
    states = straight_drives(stop_and_wait(5.0, drive_on=False), lanes_y=(0.0, 1.0))
    log = road_log(states)
    assert collision(log) and not deadlock(log)
    assert deadlock(road_log(straight_drives(stop_and_wait(5.0, drive_on=False), lanes_y=(0.0, 1.81))))


def test_collision_steps_flag_the_overlapping_states_only():
    speeds = np.stack((np.full(31, 5.0), np.zeros(31)), axis=1)
    states = straight_drives(speeds, lanes_y=(0.0, 0.0))
    states[:, 1, 0] = 12.0  # vehicle 1 stands 12 m ahead; vehicle 0's front reaches its rear at x = 7.5
    hits = collision_steps(road_log(states))
    expected = np.abs(states[:, 0, 0] - 12.0) <= 4.5
    np.testing.assert_array_equal(hits, expected)
    assert hits.any() and not hits.all()


def crossing_log(cross_steps, has_priority=(True, False), conflict_order=(0, 1)):
    """Two vehicles whose progress passes their conflict point (at 30 m) at the given steps (None: never)."""
    steps = 60
    progress = np.zeros((steps + 1, 2))
    for vehicle, step in enumerate(cross_steps):
        if step is None:
            progress[:, vehicle] = np.linspace(0.0, 29.0, steps + 1)
        else:
            progress[:, vehicle] = 30.0 + (np.arange(steps + 1) - step) * 0.5
    states = straight_drives(np.full((steps + 1, 2), 5.0))
    first, second = conflict_order
    return road_log(states, progress_m=progress, has_priority=has_priority, conflicts=((first, second, 30.0, 30.0),))


def test_priority_first_names_who_crossed_the_conflict_point_first():
    assert priority_first(crossing_log((10, 20))) == 1.0
    assert priority_first(crossing_log((20, 10))) == 0.0
    assert priority_first(crossing_log((20, 10), conflict_order=(1, 0))) == 0.0  # the pair's order does not matter
    assert priority_first(crossing_log((20, 10), has_priority=(False, True))) == 1.0
    assert priority_first(crossing_log((15, 15))) == 0.5
    assert priority_first(crossing_log((12, None))) == 1.0  # only one crossed
    assert math.isnan(priority_first(crossing_log((None, None))))
    assert math.isnan(priority_first(crossing_log((10, 20), has_priority=(True, True))))
    # Equal priority has no "right of way first", even when both cross at the same step.
    assert math.isnan(priority_first(crossing_log((15, 15), has_priority=(False, False))))
    log = crossing_log((10, 20))
    assert math.isnan(priority_first(road_log(log.states, progress_m=log.progress_m)))  # no conflict at all


def test_motion_metrics_on_a_circle_driven_at_constant_speed():
    radius, speed, dt, steps = 15.0, 6.0, 0.1, 120
    t = dt * np.arange(steps + 1)
    angle = speed * t / radius
    # Vehicle 0 drives counter-clockwise, vehicle 1 clockwise on a circle far away.
    x = np.stack((radius * np.sin(angle), 100.0 + radius * np.sin(angle)), axis=1)
    y = np.stack((radius * (1 - np.cos(angle)), -radius * (1 - np.cos(angle))), axis=1)
    yaw = np.stack((angle, -angle), axis=1)
    log = road_log(states_from(x, y, yaw, np.full_like(x, speed)), dt_s=dt)
    metrics = road_metrics(log)
    assert metrics["mean_abs_yaw_rate"] == pytest.approx(speed / radius, rel=1e-12)
    assert metrics["mean_abs_lat_acc"] == pytest.approx(speed**2 / radius, rel=1e-12)
    assert metrics["mean_acc"] == 0.0 and metrics["mean_abs_acc"] == 0.0
    assert metrics["distance_m"] == pytest.approx(steps * 2 * radius * math.sin(speed * dt / (2 * radius)), rel=1e-12)
    assert metrics["collision"] == 0.0 and metrics["deadlock"] == 0.0
    assert set(metrics) == set(ROAD_METRICS)


def test_signed_and_absolute_acceleration_on_a_ramp():
    # Vehicle 0 speeds up at 1.5 m/s^2, vehicle 1 slows down at 0.5 m/s^2 (speeds stay positive).
    dt, steps = 0.1, 50
    t = dt * np.arange(steps + 1)
    speeds = np.stack((2.0 + 1.5 * t, 8.0 - 0.5 * t), axis=1)
    log = road_log(straight_drives(speeds, dt_s=dt), dt_s=dt)
    assert ROAD_METRICS["mean_acc"](log) == pytest.approx((1.5 - 0.5) / 2, rel=1e-12)
    assert ROAD_METRICS["mean_abs_acc"](log) == pytest.approx((1.5 + 0.5) / 2, rel=1e-12)
    assert distance_m(log) == pytest.approx(np.mean(np.sum(speeds[:-1] * dt, axis=0)), rel=1e-12)


def test_plans_that_follow_the_executed_path_have_zero_aligned_planning_effort():
    # Each plan is the executed trajectory from that step on: consecutive plans agree on shared times.
    dt, steps, horizon = 0.1, 30, 5
    states = straight_drives(np.full((steps + horizon + 1, 2), 4.0), dt_s=dt)
    log = road_log(states[: steps + 1], dt_s=dt)
    plans = np.stack([states[t : t + horizon + 1] for t in range(steps)]).transpose(0, 2, 1, 3)
    log = type(log)(**{**log.__dict__, "plan_states": plans})
    assert planning_effort_aligned(log) == pytest.approx(0.0, abs=1e-24)
    # The index-aligned form sees every step's shift: horizon + 1 positions, each (v dt)^2 apart.
    assert ROAD_METRICS["planning_effort"](log) == pytest.approx((horizon + 1) * (4.0 * dt) ** 2, rel=1e-9)


def three_vehicle_log():
    """Three vehicles standing still at hand-picked places, with hand-picked arrivals and solve times.

    Pairwise centre distances: |v0 v1| = 5 (a 3-4-5 triangle), |v0 v2| = 10, |v1 v2| = hypot(3, 4 - 10).
    """
    steps, dt = 40, 0.1
    x = np.tile([0.0, 3.0, 0.0], (steps + 1, 1))
    y = np.tile([0.0, 4.0, 10.0], (steps + 1, 1))
    # v1 moves 1 m closer to v0 along the line between them at one step only: gap 4 m there.
    x[17, 1], y[17, 1] = 3.0 * 0.8, 4.0 * 0.8
    states = states_from(x, y, np.zeros_like(x), np.zeros_like(x))
    progress = np.zeros((steps + 1, 3))
    progress[12:, 0] = 50.0  # v0 passes its goal (50 m) at step 12
    progress[30:, 2] = 50.0  # v2 at step 30, v1 never
    log = road_log(states, dt_s=dt, progress_m=progress, goal_progress_m=[50.0] * 3, has_priority=(True, False, False))
    solve_ms = np.tile([2.0, 8.0, 5.0], (steps, 1))
    solve_ms[0] = [90.0, 91.0, 92.0]  # the warm-up step
    statuses = [("ok",) * 3 for _ in range(steps)]
    statuses[3] = ("ok", "max_iterations", "ok")
    statuses[9] = ("failed", "failed", "ok")
    return type(log)(**{**log.__dict__, "solve_times_s": solve_ms / 1e3, "plan_statuses": tuple(statuses)})


def test_min_gap_is_the_closest_pair_at_the_closest_step():
    log = three_vehicle_log()
    assert ROAD_METRICS["min_gap_m"](log) == pytest.approx(4.0, rel=1e-12)
    # Without the close step, the 3-4-5 pair at 5 m is the closest.
    far = type(log)(**{**log.__dict__, "states": np.delete(log.states, 17, axis=0)})
    assert ROAD_METRICS["min_gap_m"](far) == pytest.approx(5.0, rel=1e-12)


def test_time_to_goal_averages_the_vehicles_that_arrived():
    metrics = road_metrics(three_vehicle_log())
    assert metrics["time_to_goal_s"] == pytest.approx((12 + 30) / 2 * 0.1, rel=1e-12)
    assert metrics["reached_fraction"] == pytest.approx(2 / 3, rel=1e-12)


def test_time_to_goal_is_nan_when_nobody_arrived():
    log = three_vehicle_log()
    nobody = type(log)(**{**log.__dict__, "arrival_steps": np.full(3, -1)})
    assert np.isnan(road_metrics(nobody)["time_to_goal_s"])
    assert road_metrics(nobody)["reached_fraction"] == 0.0


def test_solve_time_median_and_planner_failures_by_hand():
    metrics = road_metrics(three_vehicle_log())
    # 120 entries: 39 each of 2, 5, 8 ms and one each of 90, 91, 92: the 60th and 61st sorted are both 5 ms.
    assert metrics["median_solve_time_ms"] == pytest.approx(5.0, rel=1e-12)
    assert metrics["planner_failures"] == 3  # one at step 3, two at step 9
