"""The closed loop: predict -> plan -> execute the first control -> observe -> record.

The simulator never imports a planner: it takes anything with the ``Planner`` interface.

Numerical faults (``pa_compare.families.plan_faults``): a plan with a NaN or infinite state or
control is never executed; the step is a failed plan (status ``"failed: non-finite plan (...)"``,
counted in ``planner_failures``), the agent executes its shifted previous plan (a zero control if
there is none) and the planner is reset. An invalid prediction (NaN means, a singular covariance)
fails the episode with a ``PredictionFault`` naming the step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pa_compare.core.dynamics import unicycle_step
from pa_compare.core.types import EpisodeLog, Plan, PlanningProblem, Prediction
from pa_compare.costs.predictability_modes import planner_lambda
from pa_compare.families.plan_faults import executable_plan, prediction_fault, unicycle_motion
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.planning.interface import Planner
from pa_compare.prediction.observer import GoalObserver

StepCallback = Callable[[int, np.ndarray, Plan, Prediction, np.ndarray], None]


def simulate_single_agent(
    scenario: SingleAgentScenario, planner: Planner, on_step: StepCallback | None = None
) -> EpisodeLog:
    """Run one episode of the single-agent experiment.

    Each step the observer predicts the agent (a belief-weighted mixture), the planner plans
    against that prediction, the first control is executed, and the observer updates its belief
    from the new position. The episode ends when the agent is within ``goal_tolerance_m`` of the
    true goal or after ``max_time_s``.

    Args:
        scenario: geometry, observer and timing.
        planner: any ``Planner``; it is reset first.
        on_step: optional ``(step, state, plan, prediction, beliefs)`` callback, e.g. a progress bar.
    """
    observer = GoalObserver(scenario.observer_config())
    planner.reset()
    goal = np.asarray(scenario.goals[scenario.true_goal_index], dtype=float)
    state = np.asarray(scenario.start_state, dtype=float)
    states, controls, plans, predictions, lambdas = [state], [], [], [], []
    beliefs = [observer.beliefs]
    reached = False
    motion = unicycle_motion(scenario.dt_s)
    for step in range(scenario.max_steps):
        try:
            prediction = observer.predict(state[:2])
        except ValueError as error:  # Prediction rejects NaN means and singular covariances
            raise prediction_fault(step, "the observer's prediction", error) from error
        plan = planner.plan(PlanningProblem(state=state, goal=goal, ego_prediction=prediction))
        lambdas.append(planner_lambda(planner))
        plan = executable_plan(plan, planner, state, plans[-1] if plans else None, motion)
        control = plan.controls[0]
        state = unicycle_step(state, control, scenario.dt_s)
        belief = observer.update(prediction, state[:2])
        states.append(state)
        controls.append(control)
        plans.append(plan)
        predictions.append(prediction)
        beliefs.append(belief)
        if on_step is not None:
            on_step(step, state, plan, prediction, belief)
        if np.linalg.norm(state[:2] - goal) <= scenario.goal_tolerance_m:
            reached = True
            break
    return EpisodeLog(
        dt_s=scenario.dt_s,
        goals=np.asarray(scenario.goals, dtype=float),
        goal_names=tuple(scenario.goal_names),
        true_goal_index=scenario.true_goal_index,
        states=np.asarray(states),
        controls=np.asarray(controls),
        plan_states=np.stack([plan.states for plan in plans]),
        plan_costs=np.array([plan.total_cost for plan in plans]),
        plan_statuses=tuple(plan.status for plan in plans),
        solve_times_s=np.array([plan.solve_time_s for plan in plans]),
        rollouts=_stack_rollouts(plans),
        rollout_weights=_stack_rollout_weights(plans),
        prediction_weights=np.stack([p.weights for p in predictions]),
        prediction_means=np.stack([p.means for p in predictions]),
        prediction_covariances=np.stack([p.covariances for p in predictions]),
        beliefs=np.asarray(beliefs),
        reached_goal=reached,
        predictability_lambdas=np.array(lambdas, dtype=float),
    )


def _stack_rollouts(plans: list[Plan]) -> np.ndarray:
    """``(T, R, H + 1, 3)``; steps that logged fewer rollouts are padded with NaN."""
    count = max(plan.rollouts.shape[0] for plan in plans)
    states_per_rollout = plans[0].states.shape[0]  # H + 1
    out = np.full((len(plans), count, states_per_rollout, 3), np.nan, dtype=np.float32)
    for t, plan in enumerate(plans):
        if plan.rollouts.shape[0]:  # gradient planners log none (their default is (0, 0, 3))
            out[t, : plan.rollouts.shape[0]] = plan.rollouts
    return out


def _stack_rollout_weights(plans: list[Plan]) -> np.ndarray:
    count = max(plan.rollout_weights.shape[0] for plan in plans)
    out = np.zeros((len(plans), count), dtype=np.float32)
    for t, plan in enumerate(plans):
        out[t, : plan.rollout_weights.shape[0]] = plan.rollout_weights
    return out
