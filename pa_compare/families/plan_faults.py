"""Numerical faults in the unicycle closed loops (single-agent and swapping), and what replaces them.

A planner that returns a plan with a NaN or infinite state or control has failed numerically; its
plan is never executed. Instead (``replace_non_finite_plan``):

- the step is a failed plan: its status is ``"failed: non-finite plan (...)"`` (so the family's
  ``planner_failures`` metric counts it), with the planner's own status and what was executed;
- the agent executes the shifted previous plan (the plan used one step earlier minus its first
  control, a zero control appended), or a zero control if there is no previous plan; the replacement's
  states are that control sequence rolled out from the current state;
- its cost breakdown is NaN (the closed loop has no cost model: the replacement was never scored)
  and it carries no rollouts;
- the closed loop then resets the planner: its warm start holds the non-finite plan and would carry
  it into every later solve.

Prediction faults (NaN means, covariances that are not symmetric positive definite or are
numerically singular) are rejected by ``pa_compare.core.types.Prediction`` where the prediction is
built; ``prediction_fault`` adds the step and the agent so the episode fails with a message saying
which prediction was bad, and the sweep records a ``failed`` row with it and goes on.
"""

from __future__ import annotations

import numpy as np

from pa_compare.core.dynamics import unicycle_step
from pa_compare.core.types import Plan

NON_FINITE_PLAN = "failed: non-finite plan"


def plan_is_finite(plan: Plan) -> bool:
    """Whether every planned state and control is a finite number."""
    return bool(np.all(np.isfinite(plan.states)) and np.all(np.isfinite(plan.controls)))


def shifted_controls(controls: np.ndarray) -> np.ndarray:
    """``(H, 2)`` controls without the first one, a zero control appended."""
    return np.concatenate((controls[1:], np.zeros((1, controls.shape[1]))))


def replace_non_finite_plan(plan: Plan, state: np.ndarray, previous: Plan | None, dt_s: float) -> Plan:
    """The plan executed instead of a non-finite ``plan`` made from ``state`` (module docstring).

    Args:
        plan: the planner's non-finite plan (its horizon, status and solve time are kept).
        state: ``(3,)`` the state planned from.
        previous: the plan executed one step earlier (itself possibly a replacement), or ``None``.
        dt_s: step length (s).
    """
    horizon = plan.controls.shape[0]
    if previous is not None and previous.controls.shape[0] == horizon:
        controls = shifted_controls(previous.controls)
        executed = "executed the shifted previous plan"
    else:
        controls = np.zeros((horizon, 2))
        executed = "executed a zero control"
    states = [np.asarray(state, dtype=float)]
    for control in controls:
        states.append(unicycle_step(states[-1], control, dt_s))
    return Plan(
        states=np.stack(states),
        controls=controls,
        cost_breakdown={name: float("nan") for name in plan.cost_breakdown},
        solve_time_s=plan.solve_time_s,
        status=f"{NON_FINITE_PLAN} (planner status: {plan.status}); {executed}",
        rollouts=np.zeros((0, horizon + 1, 3)),
        rollout_weights=np.zeros(0),
    )


class PredictionFault(ValueError):
    """A prediction model produced a prediction that cannot enter a planning problem."""


def prediction_fault(step: int, source: str, error: ValueError) -> PredictionFault:
    """``PredictionFault`` naming the step and the prediction (``source``) that ``error`` rejected."""
    return PredictionFault(f"step {step}: {source} is invalid ({error})")
