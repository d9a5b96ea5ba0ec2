"""Synthetic road episode logs for the road metric tests.

``road_log`` fills every field of a ``RoadEpisodeLog`` from the executed states alone: progress is
the distance driven along x unless given, plans repeat the executed state, and the other arrays are
zeros of the documented shapes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pa_compare.core.types import RoadEpisodeLog

HORIZON = 5


def states_from(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """``(T + 1, N, 5)`` states from ``(T + 1, N)`` coordinates, headings and speeds (steering 0)."""
    return np.stack((x, y, yaw, speed, np.zeros_like(x)), axis=-1)


def road_log(
    states: np.ndarray,
    dt_s: float = 0.1,
    progress_m: np.ndarray | None = None,
    goal_progress_m: Sequence[float] | None = None,
    has_priority: Sequence[bool] = (True, False),
    conflicts: tuple[tuple[int, int, float, float], ...] = (),
    length_m: float = 4.5,
    width_m: float = 1.8,
    deadlock_speed_mps: float = 0.5,
    deadlock_time_s: float = 3.0,
) -> RoadEpisodeLog:
    """A ``RoadEpisodeLog`` of ``(T + 1, N, 5)`` executed ``states``."""
    states = np.asarray(states, dtype=float)
    steps, count = states.shape[0] - 1, states.shape[1]
    if progress_m is None:
        progress_m = states[:, :, 0] - states[0, :, 0]
    progress_m = np.asarray(progress_m, dtype=float)
    goal = np.asarray(goal_progress_m if goal_progress_m is not None else [1e6] * count, dtype=float)
    passed = progress_m >= goal
    arrival = np.where(passed.any(axis=0), passed.argmax(axis=0), -1)
    plans = np.repeat(states[:-1, :, None, :], HORIZON + 1, axis=2)
    return RoadEpisodeLog(
        scenario="synthetic",
        dt_s=dt_s,
        vehicle_names=tuple(f"v{i}" for i in range(count)),
        has_priority=np.asarray(has_priority[:count], dtype=bool),
        vehicle_length_m=length_m,
        vehicle_width_m=width_m,
        network=None,
        reference_paths=tuple(np.zeros((2, 2)) for _ in range(count)),
        goal_progress_m=goal,
        conflicts=conflicts,
        states=states,
        controls=np.zeros((steps, count, 2)),
        progress_m=progress_m,
        lateral_m=np.zeros_like(progress_m),
        plan_states=plans,
        plan_costs=np.zeros((steps, count)),
        plan_statuses=tuple(("ok",) * count for _ in range(steps)),
        solve_times_s=np.full((steps, count), 1e-3),
        prediction_times_s=np.full(steps, 1e-3),
        rollouts=np.zeros((steps, count, 0, HORIZON + 1, 5), np.float32),
        rollout_weights=np.zeros((steps, count, 0)),
        prediction_means=np.zeros((steps, count, HORIZON, 2)),
        prediction_covariances=np.tile(np.eye(2), (steps, count, HORIZON, 1, 1)),
        prediction_headings=np.zeros((steps, count, HORIZON)),
        go_weights=np.ones((steps, count)),
        mode_means=np.zeros((steps, count, 2, HORIZON, 2)),
        arrival_steps=arrival,
        deadlock_speed_mps=deadlock_speed_mps,
        deadlock_time_s=deadlock_time_s,
    )


def straight_drives(speeds: np.ndarray, dt_s: float = 0.1, lanes_y: Sequence[float] = (0.0, 20.0)) -> np.ndarray:
    """``(T + 1, N, 5)`` vehicles driving along +x in separate lanes with ``(T + 1, N)`` speeds
    (positions integrate the speed at the start of each step, as the bicycle does)."""
    speeds = np.asarray(speeds, dtype=float)
    x = np.concatenate((np.zeros((1, speeds.shape[1])), np.cumsum(speeds[:-1] * dt_s, axis=0)))
    y = np.broadcast_to(np.asarray(lanes_y[: speeds.shape[1]]), x.shape)
    return states_from(x, y, np.zeros_like(x), speeds)
