"""Road metrics (paper Table 2; docs/design.md, "Metrics"), one function per metric over a ``RoadEpisodeLog``.

Per-vehicle quantities are averaged over the vehicles of a run, and over the whole episode (every
vehicle drives for the full ``max_time_s``).

- ``deadlock``: the run has a deadlock if, for ``deadlock_time_s`` on end, every vehicle that has not
  yet reached its goal (at least one) drives slower than ``deadlock_speed_mps``, and no collision
  happened. A vehicle waiting at its stop line while the other drives through is not a deadlock;
  both standing in front of the conflict point is. A deadlock that later dissolves still counts:
  the vehicles stood still together for that long.
- ``distance_m``: distance driven in the episode.
- ``planning_effort`` / ``planning_effort_aligned``: as for the other experiments (``pa_compare.families.single_agent.metrics``).
- ``mean_acc`` (signed, as the paper reports it) and ``mean_abs_acc``: of the executed speed change (m/s^2).
- ``mean_abs_yaw_rate`` (rad/s) and ``mean_abs_lat_acc`` (``v * yaw rate``, m/s^2).
- ``collision``: two footprint boxes overlapped at some step (separating-axis test): two planned
  vehicles, or a planned vehicle and a replayed one (a recorded obstacle) present at that step
  (replayed vehicles among themselves are the recording's business and are not scored).
- ``min_gap_m``: the smallest centre-to-centre distance of such a pair over the steps both are present.
- ``priority_first``: 1 if the vehicle with right of way passed the first conflict point first, 0 if
  the other one did, 0.5 for the same step, NaN if neither passed it or both have the same priority
  (only the first conflicting pair is scored). In the lane merge, 1 means the merging vehicle yielded.
- ``mean_prediction_kl`` (issue 13): predictability itself, the mean over the episode and the vehicles of
  ``KL(N(x_{t+1}, (0.1 m)^2 I) || N(mu_{t,1}, S_{t,1}))``, the executed next position against the shared
  prediction model's one-step prediction of it made at step ``t`` (what the others held for it), as
  ``mean_prediction_kl`` of the single-agent and swapping experiments.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pa_compare.core.types import RoadEpisodeLog
from pa_compare.costs.predictability_modes import mixture_prediction_kl
from pa_compare.families.shared_metrics import plan_changes, plan_changes_aligned


def _per_vehicle_mean(log: RoadEpisodeLog, values: Callable[[int], float]) -> float:
    return float(np.mean([values(i) for i in range(log.num_vehicles)]))


def speeds(log: RoadEpisodeLog) -> np.ndarray:
    """``(T + 1, N)`` speed of every vehicle (m/s)."""
    return log.states[:, :, 3]


def yaw_rates(log: RoadEpisodeLog) -> np.ndarray:
    """``(T, N)`` executed yaw rate (rad/s)."""
    return np.diff(log.states[:, :, 2], axis=0) / log.dt_s


def accelerations(log: RoadEpisodeLog) -> np.ndarray:
    """``(T, N)`` executed speed change per second (m/s^2); differs from the command at the speed limits."""
    return np.diff(speeds(log), axis=0) / log.dt_s


def lateral_accelerations(log: RoadEpisodeLog) -> np.ndarray:
    """``(T, N)`` ``v * yaw rate`` (m/s^2), with the speed at the start of each step."""
    return speeds(log)[:-1] * yaw_rates(log)


def distance_m(log: RoadEpisodeLog) -> float:
    steps = np.linalg.norm(np.diff(log.states[:, :, :2], axis=0), axis=-1)
    return float(np.mean(np.sum(steps, axis=0)))


def planning_effort(log: RoadEpisodeLog) -> float:
    if log.num_steps < 2:
        return float("nan")
    return _per_vehicle_mean(log, lambda i: float(np.mean(plan_changes(log.plan_states[:, i, :, :2]))))


def planning_effort_aligned(log: RoadEpisodeLog) -> float:
    if log.num_steps < 2:
        return float("nan")
    return _per_vehicle_mean(log, lambda i: float(np.mean(plan_changes_aligned(log.plan_states[:, i, :, :2]))))


def prediction_kls(log: RoadEpisodeLog) -> np.ndarray:
    """``(T, N)`` per step and vehicle, ``KL(N(x_{t+1}, (0.1 m)^2 I) || N(mu_{t,1}, S_{t,1}))`` (one Gaussian:
    ``mixture_prediction_kl`` is then the exact KL)."""
    steps, count = log.num_steps, log.num_vehicles
    positions = log.states[1 : steps + 1, :, :2].reshape(steps * count, 2)
    means = log.prediction_means[:steps, :, 0].reshape(steps * count, 1, 2)
    covariances = log.prediction_covariances[:steps, :, 0].reshape(steps * count, 1, 2, 2)
    kls = mixture_prediction_kl(positions, np.ones((steps * count, 1)), means, covariances)
    return kls.reshape(steps, count)


def mean_prediction_kl(log: RoadEpisodeLog) -> float:
    if log.num_steps < 1:
        return float("nan")
    return float(np.mean(prediction_kls(log)))


def box_overlap(corners_a: np.ndarray, corners_b: np.ndarray) -> np.ndarray:
    """``(...)`` whether two ``(..., 4, 2)`` convex quadrilaterals overlap (separating-axis test)."""
    separated = np.zeros(corners_a.shape[:-2], dtype=bool)
    for corners in (corners_a, corners_b):
        edges = np.roll(corners, -1, axis=-2) - corners
        normals = np.stack((-edges[..., 1], edges[..., 0]), axis=-1)  # (..., 4, 2)
        project_a = np.einsum("...ek,...ck->...ec", normals, corners_a)
        project_b = np.einsum("...ek,...ck->...ec", normals, corners_b)
        gap = (project_a.max(-1) < project_b.min(-1)) | (project_b.max(-1) < project_a.min(-1))
        separated |= np.any(gap, axis=-1)
    return ~separated


def vehicle_corners(log: RoadEpisodeLog) -> np.ndarray:
    """``(T + 1, N, 4, 2)`` footprint corners of every vehicle."""
    from pa_compare.costs.road import Footprint

    footprint = Footprint(log.vehicle_length_m, log.vehicle_width_m)
    return footprint.corners(log.states[:, :, :2], log.states[:, :, 2])


def replayed_corners(log: RoadEpisodeLog) -> np.ndarray:
    """``(T + 1, M, 4, 2)`` footprint corners of every replayed vehicle (NaN while absent)."""
    from pa_compare.costs.road import Footprint

    corners = np.full((log.num_steps + 1, log.num_replayed, 4, 2), np.nan)
    for j in range(log.num_replayed):
        length, width = log.replayed_sizes_m[j]
        states = log.replayed_states[:, j]
        corners[:, j] = Footprint(float(length), float(width)).corners(states[:, :2], states[:, 2])
    return corners


def collision_steps(log: RoadEpisodeLog) -> np.ndarray:
    """``(T + 1,)`` whether any two footprints overlap at each state (pairs with a planned vehicle)."""
    corners = vehicle_corners(log)
    hit = np.zeros(log.num_steps + 1, dtype=bool)
    for i in range(log.num_vehicles):
        for j in range(i + 1, log.num_vehicles):
            hit |= box_overlap(corners[:, i], corners[:, j])
    if log.num_replayed:
        others = replayed_corners(log)
        for j in range(log.num_replayed):
            present = log.replayed_present[:, j]
            safe = np.where(present[:, None, None], others[:, j], 0.0)  # no NaN into the test
            for i in range(log.num_vehicles):
                hit |= present & box_overlap(corners[:, i], safe)
    return hit


def collision(log: RoadEpisodeLog) -> bool:
    return bool(np.any(collision_steps(log)))


def min_gap_m(log: RoadEpisodeLog) -> float:
    """Smallest centre-to-centre distance between two vehicles (m)."""
    positions = log.states[:, :, :2]
    gaps = [
        np.linalg.norm(positions[:, i] - positions[:, j], axis=-1)
        for i in range(log.num_vehicles)
        for j in range(i + 1, log.num_vehicles)
    ]
    for j in range(log.num_replayed):
        present = log.replayed_present[:, j]
        if present.any():
            other = log.replayed_states[present, j, :2]
            gaps.extend(np.linalg.norm(positions[present, i] - other, axis=-1) for i in range(log.num_vehicles))
    return float(np.min(np.concatenate(gaps))) if gaps else float("inf")


def deadlock_window_steps(log: RoadEpisodeLog) -> int:
    """The deadlock duration in whole steps (at least one)."""
    return max(int(round(log.deadlock_time_s / log.dt_s)), 1)


def stalled_states(log: RoadEpisodeLog) -> np.ndarray:
    """``(T + 1,)`` states where at least one vehicle short of its goal exists and all such vehicles are slow."""
    short = log.progress_m < log.goal_progress_m
    slow = speeds(log) < log.deadlock_speed_mps
    return np.any(short, axis=1) & np.all(slow | ~short, axis=1)


def deadlock(log: RoadEpisodeLog) -> bool:
    if collision(log):
        return False
    window = deadlock_window_steps(log)
    run = 0
    for stalled in stalled_states(log):
        run = run + 1 if stalled else 0
        if run > window:  # window + 1 stalled states in a row span window steps, deadlock_time_s
            return True
    return False


def priority_first(log: RoadEpisodeLog) -> float:
    """1 if the vehicle with right of way crossed the first conflict point first, 0 if the other one
    did, 0.5 if both crossed at the same step, NaN if neither crossed or both have the same priority.

    Only the scenario's first conflicting pair is scored (in ``t-junction-3``: main and minor).
    """
    if not log.conflicts:
        return float("nan")
    first, second, first_s, second_s = log.conflicts[0]
    if log.has_priority[first] == log.has_priority[second]:
        return float("nan")
    crossed = []
    for vehicle, conflict_s in ((first, first_s), (second, second_s)):
        beyond = log.progress_m[:, vehicle] >= conflict_s
        crossed.append(int(np.argmax(beyond)) if beyond.any() else np.inf)
    if np.isinf(crossed[0]) and np.isinf(crossed[1]):
        return float("nan")
    if crossed[0] == crossed[1]:
        return 0.5
    leader = first if crossed[0] < crossed[1] else second
    return float(bool(log.has_priority[leader]))


def describe_priority_first(value: float) -> str:
    """Words for a ``priority_first`` value (progress lines and figure titles)."""
    if not np.isfinite(value):
        return "nobody crossed"
    return {1.0: "right of way first", 0.0: "yielding vehicle first", 0.5: "crossed together"}.get(
        float(value), f"{value:g}"
    )


def reached_fraction(log: RoadEpisodeLog) -> float:
    return float(np.mean(log.arrival_steps >= 0))


def time_to_goal_s(log: RoadEpisodeLog) -> float:
    """Mean arrival time over the vehicles that arrived (NaN if none did)."""
    arrived = log.arrival_steps[log.arrival_steps >= 0]
    return float(np.mean(arrived) * log.dt_s) if arrived.size else float("nan")


def planner_failures(log: RoadEpisodeLog) -> int:
    return int(sum(status != "ok" for row in log.plan_statuses for status in row))


def median_solve_time_ms(log: RoadEpisodeLog) -> float:
    return float(1e3 * np.median(log.solve_times_s))


ROAD_METRICS: dict[str, Callable[[RoadEpisodeLog], float]] = {
    "deadlock": deadlock,
    "distance_m": distance_m,
    "planning_effort": planning_effort,
    "planning_effort_aligned": planning_effort_aligned,
    "mean_acc": lambda log: float(np.mean(accelerations(log))),
    "mean_abs_acc": lambda log: float(np.mean(np.abs(accelerations(log)))),
    "mean_abs_yaw_rate": lambda log: float(np.mean(np.abs(yaw_rates(log)))),
    "mean_abs_lat_acc": lambda log: float(np.mean(np.abs(lateral_accelerations(log)))),
    "collision": collision,
    "min_gap_m": min_gap_m,
    "priority_first": priority_first,
    "reached_fraction": reached_fraction,
    "time_to_goal_s": time_to_goal_s,
    "planner_failures": planner_failures,
    "median_solve_time_ms": median_solve_time_ms,
    "mean_prediction_kl": mean_prediction_kl,
}

ROAD_WALL_CLOCK_METRICS: tuple[str, ...] = ("median_solve_time_ms",)


def road_metrics(log: RoadEpisodeLog) -> dict[str, float]:
    """Every road metric of ``log`` by name (the Table 2 columns)."""
    return {name: float(metric(log)) for name, metric in ROAD_METRICS.items()}
