"""The multi-agent closed loop: one game prediction per step -> every agent plans -> all step together.

Sequential predict-and-plan (docs/design.md, "The predictability term") for ``N`` agents:

1. the shared game-theoretic model solves the joint game once from the observed joint state; every
   agent receives the *same* ``GameSolution`` (it would compute the same one itself);
2. agent ``i`` plans with its own MPPI planner on ``PlanningProblem(state_i, goal_i,
   ego_prediction = the game's prediction of i, obstacles = the others' predicted positions)``;
   an agent that has arrived is parked, and the others avoid its actual position;
3. every agent executes the first control of its plan at the same time.

The episode ends when every agent has arrived or after ``max_time_s``.

Numerical faults (``pa_compare.families.plan_faults``): a game that does not converge returns a
fallback solution and says so in its status (``pa_compare.prediction.game``; counted in
``game_failures``); a game solution with NaN or infinite states, or an agent's invalid prediction,
fails the episode with a ``PredictionFault`` naming the step. A plan with a NaN or infinite state or
control is never executed: that agent-step is a failed plan (status ``"failed: non-finite plan
(...)"``, counted in ``planner_failures``), the agent executes its shifted previous plan (a zero
control if there is none) and its planner is reset.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from pa_compare.core.dynamics import unicycle_step
from pa_compare.core.types import MultiAgentEpisodeLog, Obstacles, Plan, PlanningProblem
from pa_compare.costs.predictability_modes import planner_lambda
from pa_compare.families.joint_episode import joint_start, reset_for_episode
from pa_compare.families.plan_faults import executable_plan, prediction_fault, unicycle_motion
from pa_compare.families.swapping.scenario import SwapScenario
from pa_compare.planning.interface import Planner
from pa_compare.prediction.game import GamePredictionModel, GameSolution

MultiStepCallback = Callable[[int, np.ndarray, GameSolution, Sequence[Plan | None]], None]
PARKED = "parked"


def make_game_model(scenario: SwapScenario) -> GamePredictionModel:
    """The scenario's shared prediction model."""
    return GamePredictionModel(
        scenario.game, scenario.goal_positions, scenario.horizon_steps, scenario.dt_s, scenario.bounds
    )


def obstacles_for(
    agent: int, solution: GameSolution, joint_state: np.ndarray, parked: np.ndarray, clearance_m: float
) -> Obstacles:
    """The discs agent ``agent`` keeps clear of: the others' predicted positions ``(H, N - 1, 2)``.

    A parked agent is not going anywhere, whatever the game predicts: its actual position is used.
    """
    others = [j for j in range(solution.num_agents) if j != agent]
    centres = solution.means[others].copy()  # (N - 1, H, 2)
    for row, j in enumerate(others):
        if parked[j]:
            centres[row] = joint_state[j, :2]
    return Obstacles(np.ascontiguousarray(centres.transpose(1, 0, 2)), np.full(len(others), clearance_m))


def simulate_multi_agent(
    scenario: SwapScenario,
    planners: Sequence[Planner],
    initial_states: np.ndarray,
    game_model: GamePredictionModel | None = None,
    on_step: MultiStepCallback | None = None,
) -> MultiAgentEpisodeLog:
    """Run one episode.

    Args:
        scenario: geometry, timing, costs and game settings.
        planners: one ``Planner`` per agent (each is reset first).
        initial_states: ``(N, 3)`` start states (e.g. ``scenario.initial_states(seed)``).
        game_model: the shared prediction model (built from the scenario if ``None``); it is reset.
        on_step: optional ``(step, joint_state, game_solution, plans)`` callback (``None`` = parked).
    """
    count = scenario.num_agents
    joint = joint_start(count, planners, initial_states, 3, "agent")
    model = game_model if game_model is not None else make_game_model(scenario)
    reset_for_episode(model, planners)
    motion = unicycle_motion(scenario.dt_s)
    goals = scenario.goal_positions
    horizon = scenario.horizon_steps
    arrival = np.full(count, -1)
    arrival[np.linalg.norm(joint[:, :2] - goals, axis=-1) <= scenario.goal_tolerance_m] = 0
    states, controls, solutions, step_plans, lambdas = [joint.copy()], [], [], [], []
    previous_plans: list[Plan | None] = [None] * count
    for step in range(scenario.max_steps):
        parked = arrival >= 0
        solution = model.solve(joint)
        if not np.all(np.isfinite(solution.states)):
            error = ValueError(f"states: contains NaN or infinite values (game status: {solution.status})")
            raise prediction_fault(step, "the game's solution", error)
        plans: list[Plan | None] = []
        control = np.zeros((count, 2))
        step_lambdas = np.full(count, np.nan)  # nan: parked
        for agent in range(count):
            if parked[agent]:
                plans.append(None)
                continue
            try:
                ego_prediction = solution.prediction_of(agent)
                obstacles = obstacles_for(agent, solution, joint, parked, scenario.planner_collision_radius_m)
            except ValueError as error:  # Prediction and Obstacles reject NaN and singular covariances
                raise prediction_fault(step, f"the game's prediction for agent {agent}", error) from error
            problem = PlanningProblem(
                state=joint[agent], goal=goals[agent], ego_prediction=ego_prediction, obstacles=obstacles
            )
            plan = planners[agent].plan(problem)
            step_lambdas[agent] = planner_lambda(planners[agent])
            plan = executable_plan(plan, planners[agent], joint[agent], previous_plans[agent], motion)
            previous_plans[agent] = plan
            plans.append(plan)
            control[agent] = plan.controls[0]
        joint = np.where(parked[:, None], joint, unicycle_step(joint, control, scenario.dt_s))
        states.append(joint.copy())
        controls.append(control)
        solutions.append(solution)
        step_plans.append(plans)
        lambdas.append(step_lambdas)
        if on_step is not None:
            on_step(step, joint, solution, plans)
        arrived_now = (arrival < 0) & (np.linalg.norm(joint[:, :2] - goals, axis=-1) <= scenario.goal_tolerance_m)
        arrival[arrived_now] = step + 1
        if np.all(arrival >= 0):
            break
    log = _episode_log(scenario, np.asarray(states), np.asarray(controls), solutions, step_plans, arrival, horizon)
    return replace(log, predictability_lambdas=np.array(lambdas, dtype=float).reshape(len(step_plans), count))


def _episode_log(scenario, states, controls, solutions, step_plans, arrival, horizon) -> MultiAgentEpisodeLog:
    steps, count = controls.shape[:2]
    logged = max((plan.rollouts.shape[0] for plans in step_plans for plan in plans if plan is not None), default=0)
    plan_states = np.empty((steps, count, horizon + 1, 3))
    plan_costs = np.full((steps, count), np.nan)
    solve_times = np.zeros((steps, count))
    rollouts = np.full((steps, count, logged, horizon + 1, 3), np.nan, dtype=np.float32)
    rollout_weights = np.zeros((steps, count, logged), dtype=np.float32)
    statuses = []
    for t, plans in enumerate(step_plans):
        row = []
        for agent, plan in enumerate(plans):
            if plan is None:
                plan_states[t, agent] = states[t, agent]
                row.append(PARKED)
                continue
            plan_states[t, agent] = plan.states
            plan_costs[t, agent] = plan.total_cost
            solve_times[t, agent] = plan.solve_time_s
            kept = plan.rollouts.shape[0]
            if kept:  # gradient planners log none (the Plan default is (0, 0, 3), as in the single-agent loop)
                rollouts[t, agent, :kept] = plan.rollouts
                rollout_weights[t, agent, :kept] = plan.rollout_weights
            row.append(plan.status)
        statuses.append(tuple(row))
    return MultiAgentEpisodeLog(
        scenario=scenario.name,
        dt_s=scenario.dt_s,
        goals=scenario.goal_positions,
        agent_radius_m=scenario.agent_radius_m,
        goal_tolerance_m=scenario.goal_tolerance_m,
        states=states,
        controls=controls,
        plan_states=plan_states,
        plan_costs=plan_costs,
        plan_statuses=tuple(statuses),
        solve_times_s=solve_times,
        rollouts=rollouts,
        rollout_weights=rollout_weights,
        game_states=np.stack([solution.states for solution in solutions]),
        game_prediction_std_m=scenario.game.prediction_std_m,
        game_statuses=tuple(solution.status for solution in solutions),
        game_iterations=np.array([solution.iterations for solution in solutions]),
        game_solve_times_s=np.array([solution.solve_time_s for solution in solutions]),
        arrival_steps=arrival.copy(),
    )
