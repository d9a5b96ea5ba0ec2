"""Swapping-task metrics (paper Table 1), one function per metric over a ``MultiAgentEpisodeLog``.

Per-agent metrics use only the agent's steps before it arrived (a parked agent neither plans nor
moves) and are averaged over the agents; the pairwise ones look at every pair over the whole
episode.

NaN rules (docs/design.md, "Metrics"): a per-agent mean leaves out the agents whose value is
undefined (fewer than two active steps to difference, none active) and is NaN only when no agent has
a value; ``time_to_goal_s`` is NaN unless every agent arrived; ``ccw_pass_fraction`` when no pair
passed; ``median_solve_time_ms`` when no agent planned. A run whose episode raised (e.g. a
non-finite game solution, ``pa_compare.families.plan_faults.PredictionFault``) is a ``failed`` row
with every metric NaN and the error named.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pa_compare.core.types import MultiAgentEpisodeLog
from pa_compare.costs.predictability_modes import mixture_prediction_kl
from pa_compare.families.shared_metrics import mean_abs_speed_change, plan_changes, plan_changes_aligned


def _per_agent_mean(log: MultiAgentEpisodeLog, metric: Callable[[MultiAgentEpisodeLog, int], float]) -> float:
    values = np.array([metric(log, agent) for agent in range(log.num_agents)], dtype=float)
    finite = values[np.isfinite(values)]
    return float(np.mean(finite)) if finite.size else float("nan")


def _agent_plan_positions(log: MultiAgentEpisodeLog, agent: int) -> np.ndarray:
    """``(T_i, H + 1, 2)`` the plans of ``agent`` before it arrived."""
    return log.plan_states[: log.active_steps(agent), agent, :, :2]


def _agent_prediction_kl(log: MultiAgentEpisodeLog, agent: int) -> float:
    """Mean over the steps before ``agent`` arrived of ``KL(N(x_{t+1}, (0.1 m)^2 I) || N(g_{t,1},
    s^2 I))``: the executed next position against the game's one-step prediction of it (``g`` the
    game's equilibrium position at step 1, ``s`` its ``prediction_std_m``) (issue 13)."""
    steps = log.active_steps(agent)
    if steps < 1:
        return float("nan")
    std = log.game_prediction_std_m
    count = steps
    cov_p = np.broadcast_to(std**2 * np.eye(2), (count, 1, 2, 2))
    means = log.game_states[:count, agent, 1, None, :2]
    kls = mixture_prediction_kl(log.states[1 : count + 1, agent, :2], np.ones((count, 1)), means, cov_p)
    return float(np.mean(kls))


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
    """When the last agent arrived (s); NaN unless every agent did (``reached_fraction < 1``)."""
    return float(log.times_s[np.max(log.arrival_steps)]) if np.all(log.reached_goal) else float("nan")


def multi_reached_fraction(log: MultiAgentEpisodeLog) -> float:
    """Fraction of agents that arrived."""
    return float(np.mean(log.reached_goal))


def multi_success(log: MultiAgentEpisodeLog) -> bool:
    """Every agent arrived and no pair collided."""
    return bool(np.all(log.reached_goal)) and not multi_collision(log)


def game_failures(log: MultiAgentEpisodeLog) -> int:
    """Steps whose game solve did not converge (a fallback prediction was used: the status says which)."""
    return sum(status != "ok" for status in log.game_statuses)


def multi_planner_failures(log: MultiAgentEpisodeLog) -> int:
    """Agent-steps whose planner status was neither ``ok`` nor ``parked``, including non-finite plans that
    the closed loop replaced (status ``"failed: non-finite plan (...)"``, ``pa_compare.families.plan_faults``)."""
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
    "mean_prediction_kl": lambda log: _per_agent_mean(log, _agent_prediction_kl),
}


MULTI_AGENT_WALL_CLOCK_METRICS: tuple[str, ...] = ("median_game_solve_ms", "median_solve_time_ms")


def multi_agent_metrics(log: MultiAgentEpisodeLog) -> dict[str, float]:
    """Every multi-agent metric of ``log`` by name (the Table 1 columns)."""
    return {name: metric(log) for name, metric in MULTI_AGENT_METRICS.items()}
