"""Single-agent metrics (docs/design.md, "Metrics"), one function per metric over an ``EpisodeLog``.

Planning effort is ``pa_compare.families.shared_metrics``'s two variants over the episode's plans.

Legibility metrics, scored with the episode's own observer beliefs (the same observer for every
planner, whatever it optimised):

- ``max_lateral_swing_m``: how far the path moves away from the distractor goal, measured
  perpendicular to the straight line start -> true goal (0 if it never leaves the distractor's side).
- ``dragan_legibility_score``: Dragan & Srinivasa's ``int P(true | path to t) f(t) dt / int f(t) dt``
  with ``f(t) = T - t`` (early belief counts most), in [0, 1].

NaN rules (docs/design.md, "Metrics"): a metric is NaN only when it is undefined for the episode, for
the reason its docstring gives (goal or belief threshold never reached, fewer than two steps, no
"away" side); a run whose episode raised is a ``failed`` row with every metric NaN and the error
named. A planner's non-finite plan is never executed (``pa_compare.families.plan_faults``): it is
counted in ``planner_failures`` and the executed states stay finite.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pa_compare.core.types import EpisodeLog
from pa_compare.costs.predictability_modes import mixture_prediction_kl
from pa_compare.families.shared_metrics import mean_abs_speed_change, plan_changes, plan_changes_aligned


def planning_effort(log: EpisodeLog) -> float:
    """Index-aligned planning effort (m^2), the paper's formula; NaN for an episode of fewer than two steps."""
    if log.num_steps < 2:
        return float("nan")
    return float(np.mean(plan_changes(log.plan_states[..., :2])))


def planning_effort_aligned(log: EpisodeLog) -> float:
    """Time-aligned planning effort (m^2): zero for a plan that never changes; NaN for fewer than two steps."""
    if log.num_steps < 2:
        return float("nan")
    return float(np.mean(plan_changes_aligned(log.plan_states[..., :2])))


def mean_abs_acc(log: EpisodeLog) -> float:
    """Mean |dv/dt| of the executed speeds (m/s^2); NaN for fewer than two steps."""
    return mean_abs_speed_change(log.controls[:, 0], log.dt_s)


def mean_abs_ang_vel(log: EpisodeLog) -> float:
    """Mean |omega| of the executed controls (rad/s)."""
    return float(np.mean(np.abs(log.controls[:, 1])))


def path_length_m(log: EpisodeLog) -> float:
    """Length of the executed path (m)."""
    return float(np.sum(np.linalg.norm(np.diff(log.states[:, :2], axis=0), axis=-1)))


def time_to_goal_s(log: EpisodeLog) -> float:
    """Time at which the true goal was reached (s); NaN if it was not (``reached_goal`` is then 0)."""
    return float(log.times_s[-1]) if log.reached_goal else float("nan")


def reached_goal(log: EpisodeLog) -> bool:
    return bool(log.reached_goal)


def final_belief_true_goal(log: EpisodeLog) -> float:
    """The observer's belief in the true goal at the end of the episode."""
    return float(log.beliefs[-1, log.true_goal_index])


def time_to_belief(log: EpisodeLog, threshold: float) -> float:
    """First time (s) the observer's belief in the true goal reaches ``threshold``; NaN if it never does
    (the beliefs stay below ``threshold``, ``final_belief_true_goal`` included)."""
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


def mean_prediction_kl(log: EpisodeLog) -> float:
    """Predictability itself (issue 13): the mean over the episode of ``KL(N(x_{t+1}, (0.1 m)^2 I) ||
    P_{t,1})``, the executed next position against the observer's one-step prediction of it made at
    step ``t`` (its belief-weighted mixture; variational mixture KL)."""
    if log.num_steps < 1:
        return float("nan")
    steps = log.num_steps
    kls = mixture_prediction_kl(
        log.states[1 : steps + 1, :2],
        log.prediction_weights[:steps, 0],
        log.prediction_means[:steps, 0],
        log.prediction_covariances[:steps, 0],
    )
    return float(np.mean(kls))


def planner_failures(log: EpisodeLog) -> int:
    """Number of steps whose planner status was not ``ok``, including non-finite plans that the closed
    loop replaced (status ``"failed: non-finite plan (...)"``, ``pa_compare.families.plan_faults``)."""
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
    "mean_prediction_kl": mean_prediction_kl,
}


#: Metrics that measure the machine, not the behaviour: they differ between identical runs, so
#: they are kept out of recordings (which must be reproducible) and out of determinism checks.
WALL_CLOCK_METRICS: tuple[str, ...] = ("median_solve_time_ms", "p90_solve_time_ms")


def single_agent_metrics(log: EpisodeLog) -> dict[str, float]:
    """Every single-agent metric of ``log`` by name (the results-table columns)."""
    return {name: metric(log) for name, metric in SINGLE_AGENT_METRICS.items()}
