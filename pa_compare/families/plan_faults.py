"""Numerical faults in the closed loops (single-agent, swapping, road), and what replaces them.

A planner that returns a plan with a NaN or infinite state or control has failed numerically; its
plan is never executed. Instead (``executable_plan``, ``replacement_plan``):

- the step is a failed plan: its status is ``"failed: non-finite plan (...)"`` (so the family's
  ``planner_failures`` metric counts it), with the planner's own status and what was executed;
- the agent executes the shifted previous plan (the plan used one step earlier minus its first
  control, a zero control appended), or a zero control if there is no previous plan; the replacement's
  states are that control sequence rolled out from the current state with the loop's own dynamics
  (unicycle, or the road's kinematic bicycle, where a zero control keeps speed and steering angle);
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

from collections.abc import Callable
from functools import partial

import numpy as np

from pa_compare.core.dynamics import unicycle_step
from pa_compare.core.types import Plan
from pa_compare.planning.interface import Planner

NON_FINITE_PLAN = "failed: non-finite plan"

#: One step of a closed loop's dynamics: ``(state (S,), control (2,)) -> next state (S,)``.
Motion = Callable[[np.ndarray, np.ndarray], np.ndarray]


def plan_is_finite(plan: Plan) -> bool:
    """Whether every planned state and control is a finite number."""
    return bool(np.all(np.isfinite(plan.states)) and np.all(np.isfinite(plan.controls)))


def shifted_controls(controls: np.ndarray) -> np.ndarray:
    """``(H, 2)`` controls without the first one, a zero control appended."""
    return np.concatenate((controls[1:], np.zeros((1, controls.shape[1]))))


def replacement_plan(plan: Plan, state: np.ndarray, previous: Plan | None, step: Motion) -> Plan:
    """The plan executed instead of a non-finite ``plan`` made from ``state`` (module docstring), for
    any dynamics: the unicycle loops pass ``unicycle_step``, the road loop ``bicycle_step``.

    Args:
        plan: the planner's non-finite plan (its horizon, status and solve time are kept).
        state: ``(S,)`` the state planned from (``S`` = 3 for a unicycle, 5 for a bicycle).
        previous: the plan executed one step earlier (itself possibly a replacement), or ``None``.
        step: ``(state (S,), control (2,)) -> next state (S,)`` over one step of the loop.

    Returns:
        A plan of ``H + 1`` states ``(H + 1, S)`` and ``H`` controls ``(H, 2)``, NaN costs, no rollouts
        (``(0, H + 1, S)``).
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
        states.append(step(states[-1], control))
    return Plan(
        states=np.stack(states),
        controls=controls,
        cost_breakdown={name: float("nan") for name in plan.cost_breakdown},
        solve_time_s=plan.solve_time_s,
        status=f"{NON_FINITE_PLAN} (planner status: {plan.status}); {executed}",
        rollouts=np.zeros((0, horizon + 1, states[0].shape[-1])),
        rollout_weights=np.zeros(0),
    )


def unicycle_motion(dt_s: float) -> Motion:
    """One step of ``dt_s`` seconds of the unicycle: ``(state (3,), control (2,)) -> (3,)``."""
    return partial(unicycle_step, dt_s=dt_s)


def replace_non_finite_plan(plan: Plan, state: np.ndarray, previous: Plan | None, dt_s: float) -> Plan:
    """``replacement_plan`` for a unicycle: ``state`` is ``(3,)``, ``dt_s`` the step length (s)."""
    return replacement_plan(plan, state, previous, unicycle_motion(dt_s))


def executable_plan(plan: Plan, planner: Planner, state: np.ndarray, previous: Plan | None, step: Motion) -> Plan:
    """What the closed loop executes for ``plan``: ``plan`` itself if it is finite, else its
    ``replacement_plan`` (same arguments), and then ``planner`` is reset: its warm start holds the
    non-finite plan and would carry it into every later solve."""
    if plan_is_finite(plan):
        return plan
    replacement = replacement_plan(plan, state, previous, step)
    planner.reset()
    return replacement


class PredictionFault(ValueError):
    """A prediction model produced a prediction that cannot enter a planning problem."""


def prediction_fault(step: int, source: str, error: ValueError) -> PredictionFault:
    """``PredictionFault`` naming the step and the prediction (``source``) that ``error`` rejected."""
    return PredictionFault(f"step {step}: {source} is invalid ({error})")
