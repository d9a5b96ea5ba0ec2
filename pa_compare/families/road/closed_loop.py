"""The road closed loop: one shared prediction per step -> every vehicle plans -> all step together.

Sequential predict-and-plan (docs/design.md, "The predictability term") for ``N`` vehicles:

1. the shared prediction model (rule-based by default, any ``RoadPredictionModel``) predicts every
   vehicle from the observed joint state; all vehicles hold the same predictions;
2. vehicle ``i`` plans on ``RoadPlanningProblem(state_i, its reference path, ego_prediction = the
   model's prediction of i, others = the other vehicles' predicted footprints)``;
3. every vehicle executes the first control of its plan at the same time (kinematic bicycle).

The episode lasts ``max_time_s``; a vehicle that passes its goal keeps driving along its extended
path, so the distance travelled is comparable across runs (deadlocked vehicles travel less).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from pa_compare.core.dynamics import bicycle_step
from pa_compare.core.types import Plan, RoadEpisodeLog
from pa_compare.costs.road import PredictedVehicles, RoadPlanningProblem
from pa_compare.families.road.scenario import RoadScenario
from pa_compare.planning.interface import Planner
from pa_compare.prediction.road import RoadPredictionModel, RoadPredictions, RuleBasedRoadPredictor

RoadStepCallback = Callable[[int, np.ndarray, RoadPredictions, Sequence[Plan]], None]


def make_road_predictor(scenario: RoadScenario) -> RuleBasedRoadPredictor:
    """The scenario's shared rule-based prediction model."""
    return RuleBasedRoadPredictor(
        scenario.references,
        [vehicle.has_priority for vehicle in scenario.vehicles],
        scenario.vehicle.length_m,
        scenario.horizon_steps,
        scenario.dt_s,
        scenario.predictor,
        scenario.goal_progress_m,
        scenario.conflicts,
    )


def others_for(vehicle: int, predictions: RoadPredictions, scenario: RoadScenario) -> PredictedVehicles:
    """The other vehicles' predicted footprints, as vehicle ``vehicle``'s collision term sees them."""
    others = [j for j in range(scenario.num_vehicles) if j != vehicle]
    footprint = scenario.footprint
    circles = footprint.circles(predictions.means[others], predictions.headings[others])  # (O, H, C, 2)
    return PredictedVehicles(
        np.ascontiguousarray(circles.transpose(1, 0, 2, 3)),
        np.ascontiguousarray(predictions.covariances[others].transpose(1, 0, 2, 3)),
        footprint.radius_m,
    )


def simulate_road(
    scenario: RoadScenario,
    planners: Sequence[Planner],
    initial_states: np.ndarray,
    prediction_model: RoadPredictionModel | None = None,
    on_step: RoadStepCallback | None = None,
) -> RoadEpisodeLog:
    """Run one road episode.

    Args:
        scenario: roads, vehicles, timing and costs.
        planners: one road planner per vehicle (each is reset first).
        initial_states: ``(N, 5)`` start states (e.g. ``scenario.initial_states(seed)``).
        prediction_model: the shared model (default: ``make_road_predictor(scenario)``); it is reset.
        on_step: optional ``(step, joint_state, predictions, plans)`` callback.
    """
    count = scenario.num_vehicles
    if len(planners) != count:
        raise ValueError(f"planners: expected one per vehicle ({count}), got {len(planners)}")
    joint = np.array(initial_states, dtype=float)
    if joint.shape != (count, 5):
        raise ValueError(f"initial_states: expected shape ({count}, 5), got {joint.shape}")
    model = prediction_model if prediction_model is not None else make_road_predictor(scenario)
    model.reset()
    for planner in planners:
        planner.reset()
    footprint = scenario.footprint
    steps, horizon = scenario.num_steps, scenario.horizon_steps
    states, controls, plan_states, plan_costs, statuses, solve_times, prediction_times = (
        [joint.copy()],
        [],
        [],
        [],
        [],
        [],
        [],
    )
    rollouts, rollout_weights, means, covariances, headings, go_weights, mode_means = [], [], [], [], [], [], []
    for step in range(steps):
        started = time.perf_counter()
        predictions = model.predict(joint)
        prediction_times.append(time.perf_counter() - started)
        plans = [
            planners[i].plan(
                RoadPlanningProblem(
                    joint[i],
                    scenario.references[i],
                    predictions.predictions[i],
                    others_for(i, predictions, scenario),
                    footprint,
                )
            )
            for i in range(count)
        ]
        if on_step is not None:
            on_step(step, joint.copy(), predictions, plans)
        applied = np.array([plan.controls[0] for plan in plans])
        joint = bicycle_step(joint, applied, scenario.dt_s, scenario.vehicle)
        states.append(joint.copy())
        controls.append(applied)
        plan_states.append(np.stack([plan.states for plan in plans]))
        plan_costs.append([plan.total_cost for plan in plans])
        statuses.append(tuple(plan.status for plan in plans))
        solve_times.append([plan.solve_time_s for plan in plans])
        padded_rollouts, padded_weights = _padded_rollouts(plans, scenario.horizon_steps)
        rollouts.append(padded_rollouts)
        rollout_weights.append(padded_weights)
        means.append(predictions.means)
        covariances.append(predictions.covariances)
        headings.append(predictions.headings)
        go_weights.append(predictions.go_weights)
        mode_means.append(predictions.mode_means)
    states_array = np.array(states)
    progress, lateral = _frenet(states_array, scenario)
    passed = progress >= scenario.goal_progress_m
    arrival = np.where(passed.any(axis=0), passed.argmax(axis=0), -1)
    # From the roads, not from the model: "who went first" means the same whatever model predicted.
    conflicts = scenario.conflicts
    return RoadEpisodeLog(
        scenario=scenario.name,
        dt_s=scenario.dt_s,
        vehicle_names=scenario.vehicle_names,
        has_priority=np.array([vehicle.has_priority for vehicle in scenario.vehicles]),
        vehicle_length_m=footprint.length_m,
        vehicle_width_m=footprint.width_m,
        network=scenario.network,
        reference_paths=tuple(reference.path.vertices for reference in scenario.references),
        goal_progress_m=scenario.goal_progress_m,
        conflicts=tuple((c.first, c.second, c.first_s_m, c.second_s_m) for c in conflicts),
        states=states_array,
        controls=np.array(controls).reshape(steps, count, 2),
        progress_m=progress,
        lateral_m=lateral,
        plan_states=np.array(plan_states).reshape(steps, count, horizon + 1, 5),
        plan_costs=np.array(plan_costs),
        plan_statuses=tuple(statuses),
        solve_times_s=np.array(solve_times),
        prediction_times_s=np.array(prediction_times),
        rollouts=np.array(rollouts, dtype=np.float32),
        rollout_weights=np.array(rollout_weights),
        prediction_means=np.array(means),
        prediction_covariances=np.array(covariances),
        prediction_headings=np.array(headings),
        go_weights=np.array(go_weights),
        mode_means=np.array(mode_means),
        arrival_steps=arrival,
        deadlock_speed_mps=scenario.deadlock_speed_mps,
        deadlock_time_s=scenario.deadlock_time_s,
    )


def _frenet(states: np.ndarray, scenario: RoadScenario) -> tuple[np.ndarray, np.ndarray]:
    """``(T + 1, N)`` progress and lateral offset of every vehicle on its own reference path."""
    progress, lateral = np.empty(states.shape[:2]), np.empty(states.shape[:2])
    for i, reference in enumerate(scenario.references):
        progress[:, i], lateral[:, i] = reference.path.project(states[:, i, :2])
    return progress, lateral


def _padded_rollouts(plans: Sequence[Plan], horizon_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Every vehicle's logged rollouts ``(N, R, H + 1, 5)`` (NaN-padded to the longest count) and their
    weights ``(N, R)`` (zero-padded)."""
    count = max((len(plan.rollouts) for plan in plans), default=0)
    rollouts = np.full((len(plans), count, horizon_steps + 1, 5), np.nan, dtype=np.float32)
    weights = np.zeros((len(plans), count))
    for i, plan in enumerate(plans):
        rollouts[i, : len(plan.rollouts)] = plan.rollouts
        weights[i, : len(plan.rollout_weights)] = plan.rollout_weights
    return rollouts, weights
