"""Metrics of SPEC section 3, one function per metric over an ``EpisodeLog``.

Planning effort, two variants (both in m^2, averaged over consecutive plan pairs):

- ``planning_effort``: the paper's formula, index-aligned, ``sum_{k=0..H} ||x_k^t - x_k^{t+1}||^2``.
  Plan ``t+1`` starts one step later than plan ``t``, so even a plan that never changes scores about
  ``(H + 1) (v dt)^2`` at cruise speed: a floor that depends on speed, not on replanning.
- ``planning_effort_aligned``: the same sum over the overlapping absolute times,
  ``sum_{k=0..H-1} ||x_{k+1}^t - x_k^{t+1}||^2``. It is zero for a plan that is simply executed and
  measures only how much the plan changed.

Legibility metrics, scored with the episode's own observer beliefs (the same observer for every
planner, whatever it optimised):

- ``max_lateral_swing_m``: how far the path moves away from the distractor goal, measured
  perpendicular to the straight line start -> true goal (0 if it never leaves the distractor's side).
- ``dragan_legibility_score``: Dragan & Srinivasa's ``int P(true | path to t) f(t) dt / int f(t) dt``
  with ``f(t) = T - t`` (early belief counts most), in [0, 1].
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from pa_compare.types import EpisodeLog, MultiAgentEpisodeLog


def plan_changes(plan_positions: np.ndarray) -> np.ndarray:
    """Index-aligned change between consecutive plans, ``sum_{k=0..H} ||x_k^t - x_k^{t+1}||^2``.

    Args:
        plan_positions: ``(T, H + 1, 2)`` planned positions per step (m).

    Returns:
        ``(T - 1,)`` in m^2; entry ``t`` compares plan ``t + 1`` with plan ``t``.
    """
    return np.sum((plan_positions[:-1] - plan_positions[1:]) ** 2, axis=(-1, -2))


def plan_changes_aligned(plan_positions: np.ndarray) -> np.ndarray:
    """Time-aligned change between consecutive plans, ``sum_{k=0..H-1} ||x_{k+1}^t - x_k^{t+1}||^2``.

    The same as ``plan_changes`` but over the overlapping absolute times: ``(T, H + 1, 2)`` ->
    ``(T - 1,)`` in m^2, zero for a plan that is simply executed.
    """
    return np.sum((plan_positions[:-1, 1:] - plan_positions[1:, :-1]) ** 2, axis=(-1, -2))


def planning_effort(log: EpisodeLog) -> float:
    """Index-aligned planning effort (m^2), the paper's formula."""
    if log.num_steps < 2:
        return float("nan")
    return float(np.mean(plan_changes(log.plan_states[..., :2])))


def planning_effort_aligned(log: EpisodeLog) -> float:
    """Time-aligned planning effort (m^2): zero for a plan that never changes."""
    if log.num_steps < 2:
        return float("nan")
    return float(np.mean(plan_changes_aligned(log.plan_states[..., :2])))


def mean_abs_speed_change(speeds: np.ndarray, dt_s: float) -> float:
    """Mean |dv/dt| (m/s^2) of a ``(T,)`` sequence of executed speeds; NaN for fewer than two."""
    if speeds.shape[0] < 2:
        return float("nan")
    return float(np.mean(np.abs(np.diff(speeds))) / dt_s)


def mean_abs_acc(log: EpisodeLog) -> float:
    """Mean |dv/dt| of the executed speeds (m/s^2)."""
    return mean_abs_speed_change(log.controls[:, 0], log.dt_s)


def mean_abs_ang_vel(log: EpisodeLog) -> float:
    """Mean |omega| of the executed controls (rad/s)."""
    return float(np.mean(np.abs(log.controls[:, 1])))


def path_length_m(log: EpisodeLog) -> float:
    """Length of the executed path (m)."""
    return float(np.sum(np.linalg.norm(np.diff(log.states[:, :2], axis=0), axis=-1)))


def time_to_goal_s(log: EpisodeLog) -> float:
    """Time at which the true goal was reached (s); NaN if it was not."""
    return float(log.times_s[-1]) if log.reached_goal else float("nan")


def reached_goal(log: EpisodeLog) -> bool:
    return bool(log.reached_goal)


def final_belief_true_goal(log: EpisodeLog) -> float:
    """The observer's belief in the true goal at the end of the episode."""
    return float(log.beliefs[-1, log.true_goal_index])


def time_to_belief(log: EpisodeLog, threshold: float) -> float:
    """First time (s) the observer's belief in the true goal reaches ``threshold``; NaN if never."""
    above = np.nonzero(log.beliefs[:, log.true_goal_index] >= threshold)[0]
    return float(log.times_s[above[0]]) if above.size else float("nan")


def t_belief_0p5_s(log: EpisodeLog) -> float:
    return time_to_belief(log, 0.5)


def t_belief_0p8_s(log: EpisodeLog) -> float:
    return time_to_belief(log, 0.8)


def distractor_index(log: EpisodeLog) -> int:
    """The wrong goal the observer believed most at the start (ties: the lowest index)."""
    initial = np.array(log.beliefs[0], dtype=float)
    initial[log.true_goal_index] = -np.inf
    return int(np.argmax(initial))


def lateral_offsets_m(log: EpisodeLog) -> np.ndarray:
    """``(T + 1,)`` signed distance (m) of each executed position from the line start -> true goal,
    positive on the side away from the distractor goal (``distractor_index``).

    All NaN when no side is "away": the start is on the true goal, or the distractor lies on the
    line (a legal layout, so the metric is undefined rather than an error after the episode ran).
    """
    start = log.states[0, :2]
    along = log.goals[log.true_goal_index] - start
    length = np.linalg.norm(along)
    undefined = np.full(log.states.shape[0], np.nan)
    if length == 0:
        return undefined
    normal = np.array([-along[1], along[0]]) / length
    distractor_side = np.sign(np.dot(log.goals[distractor_index(log)] - start, normal))
    if distractor_side == 0:
        return undefined
    return -distractor_side * ((log.states[:, :2] - start) @ normal)


def max_lateral_swing_m(log: EpisodeLog) -> float:
    """Largest distance (m) the path moved away from the distractor, across the line start -> true goal
    (0 if it never crossed to that side; NaN when the side is undefined or the path is not finite)."""
    offsets = lateral_offsets_m(log)
    if not np.all(np.isfinite(offsets)):
        return float("nan")
    return float(max(0.0, np.max(offsets)))


def dragan_legibility_score(log: EpisodeLog) -> float:
    """Dragan's legibility: the belief in the true goal averaged over time with weight ``f(t) = T - t``.

    Trapezoidal in time over the executed steps; 1 for an observer certain from the start, the
    initial belief for one that never changes its mind.
    """
    times = log.times_s
    if times[-1] == 0:
        return float("nan")
    weights = times[-1] - times
    weighted = log.beliefs[:, log.true_goal_index] * weights
    return float(np.trapezoid(weighted, times) / np.trapezoid(weights, times))


def planner_failures(log: EpisodeLog) -> int:
    """Number of steps whose planner status was not ``ok``."""
    return sum(status != "ok" for status in log.plan_statuses)


def median_solve_time_ms(log: EpisodeLog) -> float:
    """Median wall-clock planning time per step (ms); machine-dependent, never recorded.

    The median, because the first step also runs the warm-up iterations (and, in a fresh process,
    loads the compiled kernels).
    """
    return float(1e3 * np.median(log.solve_times_s))


def p90_solve_time_ms(log: EpisodeLog) -> float:
    """90th percentile of the wall-clock planning time per step (ms): the slow steps a controller must budget for."""
    return float(1e3 * np.percentile(log.solve_times_s, 90))


SINGLE_AGENT_METRICS: dict[str, Callable[[EpisodeLog], float]] = {
    "planning_effort": planning_effort,
    "planning_effort_aligned": planning_effort_aligned,
    "mean_abs_acc": mean_abs_acc,
    "mean_abs_ang_vel": mean_abs_ang_vel,
    "path_length_m": path_length_m,
    "time_to_goal_s": time_to_goal_s,
    "reached_goal": reached_goal,
    "final_belief_true_goal": final_belief_true_goal,
    "t_belief_0p5_s": t_belief_0p5_s,
    "t_belief_0p8_s": t_belief_0p8_s,
    "max_lateral_swing_m": max_lateral_swing_m,
    "dragan_legibility_score": dragan_legibility_score,
    "planner_failures": planner_failures,
    "median_solve_time_ms": median_solve_time_ms,
    "p90_solve_time_ms": p90_solve_time_ms,
}


#: Metrics that measure the machine, not the behaviour: they differ between identical runs, so
#: they are kept out of recordings (which must be reproducible) and out of determinism checks.
WALL_CLOCK_METRICS: tuple[str, ...] = ("median_solve_time_ms", "p90_solve_time_ms")


def single_agent_metrics(log: EpisodeLog) -> dict[str, float]:
    """Every single-agent metric of ``log`` by name (the results-table columns)."""
    return {name: metric(log) for name, metric in SINGLE_AGENT_METRICS.items()}


# --- multi-agent metrics (swapping tasks, paper Table 1) ---------------------------------------
#
# Per-agent metrics use only the agent's steps before it arrived (a parked agent neither plans nor
# moves) and are averaged over the agents; the pairwise ones look at every pair over the whole
# episode.


def _per_agent_mean(log: MultiAgentEpisodeLog, metric: Callable[[MultiAgentEpisodeLog, int], float]) -> float:
    values = np.array([metric(log, agent) for agent in range(log.num_agents)], dtype=float)
    finite = values[np.isfinite(values)]
    return float(np.mean(finite)) if finite.size else float("nan")


def _agent_plan_positions(log: MultiAgentEpisodeLog, agent: int) -> np.ndarray:
    """``(T_i, H + 1, 2)`` the plans of ``agent`` before it arrived."""
    return log.plan_states[: log.active_steps(agent), agent, :, :2]


def _agent_planning_effort(log: MultiAgentEpisodeLog, agent: int) -> float:
    plans = _agent_plan_positions(log, agent)
    return float(np.mean(plan_changes(plans))) if plans.shape[0] >= 2 else float("nan")


def _agent_planning_effort_aligned(log: MultiAgentEpisodeLog, agent: int) -> float:
    plans = _agent_plan_positions(log, agent)
    return float(np.mean(plan_changes_aligned(plans))) if plans.shape[0] >= 2 else float("nan")


def _agent_abs_acc(log: MultiAgentEpisodeLog, agent: int) -> float:
    return mean_abs_speed_change(log.controls[: log.active_steps(agent), agent, 0], log.dt_s)


def _agent_abs_ang_vel(log: MultiAgentEpisodeLog, agent: int) -> float:
    active = log.active_steps(agent)
    return float(np.mean(np.abs(log.controls[:active, agent, 1]))) if active else float("nan")


def _agent_path_length(log: MultiAgentEpisodeLog, agent: int) -> float:
    return float(np.sum(np.linalg.norm(np.diff(log.states[:, agent, :2], axis=0), axis=-1)))


def pair_distances(log: MultiAgentEpisodeLog) -> np.ndarray:
    """``(T + 1, P)`` centre distances of every pair ``i < j`` at every executed state (m)."""
    first, second = np.triu_indices(log.num_agents, k=1)
    return np.linalg.norm(log.states[:, first, :2] - log.states[:, second, :2], axis=-1)


def pair_windings(log: MultiAgentEpisodeLog) -> np.ndarray:
    """``(P,)`` total signed rotation (rad) of each pair's relative vector over the episode.

    Positive: counter-clockwise. Two agents that pass each other turn their relative vector by about
    ``+-pi``; the sign says on which side they passed.
    """
    first, second = np.triu_indices(log.num_agents, k=1)
    relative = log.states[:, second, :2] - log.states[:, first, :2]  # (T + 1, P, 2)
    return total_turn(relative.transpose(1, 0, 2))


def total_turn(vectors: np.ndarray) -> np.ndarray:
    """Signed rotation (rad, counter-clockwise positive) of a vector sampled over time.

    Args:
        vectors: ``(..., T, 2)``; consecutive samples must differ by less than pi in direction.

    Returns:
        ``(...)`` the sum of the angles between consecutive samples.
    """
    before, after = vectors[..., :-1, :], vectors[..., 1:, :]
    cross = before[..., 0] * after[..., 1] - before[..., 1] * after[..., 0]
    return np.sum(np.arctan2(cross, np.sum(before * after, axis=-1)), axis=-1)


PASSING_WINDING_RAD = np.pi / 2  # a pair whose relative vector turned further than this has passed


def ccw_pass_fraction(log: MultiAgentEpisodeLog) -> float:
    """Among the pairs that passed each other, the fraction that passed counter-clockwise (NaN if none).

    1 or 0 means every pair chose the same side: the group settled on one coordination strategy.
    """
    windings = pair_windings(log)
    passed = np.abs(windings) > PASSING_WINDING_RAD
    return float(np.mean(windings[passed] > 0)) if np.any(passed) else float("nan")


def min_separation_m(log: MultiAgentEpisodeLog) -> float:
    """Smallest centre distance between any two agents over the episode (m)."""
    return float(np.min(pair_distances(log)))


def collision_pairs(log: MultiAgentEpisodeLog) -> int:
    """How many pairs came closer than the sum of their radii at some executed state."""
    return int(np.sum(np.any(pair_distances(log) < 2.0 * log.agent_radius_m, axis=0)))


def multi_collision(log: MultiAgentEpisodeLog) -> bool:
    """Whether any pair collided."""
    return collision_pairs(log) > 0


def multi_time_to_goal_s(log: MultiAgentEpisodeLog) -> float:
    """When the last agent arrived (s); NaN unless every agent did."""
    return float(log.times_s[np.max(log.arrival_steps)]) if np.all(log.reached_goal) else float("nan")


def multi_reached_fraction(log: MultiAgentEpisodeLog) -> float:
    """Fraction of agents that arrived."""
    return float(np.mean(log.reached_goal))


def multi_success(log: MultiAgentEpisodeLog) -> bool:
    """Every agent arrived and no pair collided."""
    return bool(np.all(log.reached_goal)) and not multi_collision(log)


def game_failures(log: MultiAgentEpisodeLog) -> int:
    """Steps whose game solve did not converge (a fallback prediction was used)."""
    return sum(status != "ok" for status in log.game_statuses)


def multi_planner_failures(log: MultiAgentEpisodeLog) -> int:
    """Agent-steps whose planner status was neither ``ok`` nor ``parked``."""
    return sum(status not in ("ok", "parked") for row in log.plan_statuses for status in row)


def median_game_solve_ms(log: MultiAgentEpisodeLog) -> float:
    """Median wall-clock time of the game solve per step (ms); machine-dependent."""
    return float(1e3 * np.median(log.game_solve_times_s))


def median_agent_solve_ms(log: MultiAgentEpisodeLog) -> float:
    """Median wall-clock MPPI time per planning agent and step (ms); machine-dependent."""
    planned = np.array([[status != "parked" for status in row] for row in log.plan_statuses])
    return float(1e3 * np.median(log.solve_times_s[planned])) if planned.any() else float("nan")


MULTI_AGENT_METRICS: dict[str, Callable[[MultiAgentEpisodeLog], float]] = {
    "planning_effort": lambda log: _per_agent_mean(log, _agent_planning_effort),
    "planning_effort_aligned": lambda log: _per_agent_mean(log, _agent_planning_effort_aligned),
    "mean_abs_acc": lambda log: _per_agent_mean(log, _agent_abs_acc),
    "mean_abs_ang_vel": lambda log: _per_agent_mean(log, _agent_abs_ang_vel),
    "path_length_m": lambda log: _per_agent_mean(log, _agent_path_length),
    "collision": multi_collision,
    "collision_pairs": collision_pairs,
    "min_separation_m": min_separation_m,
    "time_to_goal_s": multi_time_to_goal_s,
    "reached_fraction": multi_reached_fraction,
    "success": multi_success,
    "ccw_pass_fraction": ccw_pass_fraction,
    "game_failures": game_failures,
    "planner_failures": multi_planner_failures,
    "median_game_solve_ms": median_game_solve_ms,
    "median_solve_time_ms": median_agent_solve_ms,
}

MULTI_AGENT_WALL_CLOCK_METRICS: tuple[str, ...] = ("median_game_solve_ms", "median_solve_time_ms")


def multi_agent_metrics(log: MultiAgentEpisodeLog) -> dict[str, float]:
    """Every multi-agent metric of ``log`` by name (the Table 1 columns)."""
    return {name: metric(log) for name, metric in MULTI_AGENT_METRICS.items()}
