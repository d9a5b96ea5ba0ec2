"""The road closed loop: one shared prediction per step -> every vehicle plans -> all step together.

Sequential predict-and-plan (docs/design.md, "The predictability term") for ``N`` vehicles:

1. the shared prediction model (rule-based by default, any ``RoadPredictionModel``) predicts every
   vehicle from the observed joint state; all vehicles hold the same predictions;
2. vehicle ``i`` plans on ``RoadPlanningProblem(state_i, its reference path, ego_prediction = the
   model's prediction of i, others = the other vehicles' predicted footprints)``;
3. every vehicle executes the first control of its plan at the same time (kinematic bicycle).

The episode lasts ``max_time_s``; a vehicle that passes its goal keeps driving along its extended
path, so the distance travelled is comparable across runs (deadlocked vehicles travel less).

Replayed vehicles (``RoadScenario.replayed``, e.g. CommonRoad obstacles) are non-reactive: each step they
take their recorded state (``RoadScenario.replay_table``) instead of planning. The dynamic ones are part of
the joint state the prediction model sees (rows ``N..N+D-1``, after the planned vehicles), so it predicts
them and the planned vehicles alike; every planner sees them, and the static ones at their fixed place,
through ``PredictedVehicles``. An absent one (outside its recorded span) is parked far away, where its
collision term is exactly 0.

Numerical faults (``pa_compare.families.plan_faults``): a plan with a NaN or infinite state or control
is never executed; that vehicle-step is a failed plan (status ``"failed: non-finite plan (...)"``,
counted in ``planner_failures``), the vehicle executes its shifted previous plan (a zero control,
i.e. keep speed and steering angle, if there is none), rolled out with the kinematic bicycle
(``replace_non_finite_road_plan``), and its planner is reset. A prediction model that rejects its own
prediction (``Prediction`` refuses NaN means and singular covariances), NaN or infinite predicted
headings, or predicted footprints ``PredictedVehicles`` rejects fail the episode with a
``PredictionFault`` naming the step.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial

import numpy as np

from pa_compare.core.dynamics import BicycleParameters, bicycle_step
from pa_compare.core.types import Plan, RoadEpisodeLog
from pa_compare.costs.predictability_modes import planner_lambda
from pa_compare.costs.road import Footprint, PredictedVehicles, RoadPlanningProblem
from pa_compare.families.joint_episode import joint_start, reset_for_episode
from pa_compare.families.plan_faults import Motion, executable_plan, prediction_fault, replacement_plan
from pa_compare.families.road.scenario import ABSENT_POSITION_M, RoadScenario
from pa_compare.planning.interface import Planner
from pa_compare.prediction.road import RoadPredictionModel, RoadPredictions, build_road_predictor

RoadStepCallback = Callable[[int, np.ndarray, RoadPredictions, Sequence[Plan]], None]


def make_road_predictor(scenario: RoadScenario) -> RoadPredictionModel:
    """The scenario's shared prediction model, chosen by ``scenario.predictor.model`` (over the planned and the dynamic replayed vehicles)."""
    return build_road_predictor(
        scenario.predicted_references,
        scenario.predicted_priorities,
        scenario.vehicle.length_m,
        scenario.horizon_steps,
        scenario.dt_s,
        scenario.predictor,
        None,
        scenario.predicted_conflicts,
    )


def circle_count(scenario: RoadScenario) -> int:
    """Circles per vehicle in ``PredictedVehicles``: the planned footprint's count, or more so that the
    longest replayed vehicle is covered by circles of the planned footprint's radius (one radius for all)."""
    footprint = scenario.footprint
    slice_m = footprint.length_m / footprint.count
    longest = max((other.length_m for other in scenario.replayed), default=0.0)
    return max(footprint.count, int(np.ceil(longest / slice_m - 1e-9)))


def _circles_of(length_m: float, width_m: float, count: int, slice_m: float, positions, headings) -> np.ndarray:
    """``(..., count, 2)`` circles of a box: ``ceil(length / slice)`` along its axis, the rest parked far away."""
    own = max(int(np.ceil(length_m / slice_m - 1e-9)), 1)
    circles = Footprint(length_m, width_m, own).circles(positions, headings)
    if own < count:
        far = np.broadcast_to(np.array(ABSENT_POSITION_M) + [0.0, -1.0e5], circles.shape[:-2] + (count - own, 2))
        circles = np.concatenate((circles, far), axis=-2)
    return circles


def others_for(
    vehicle: int, predictions: RoadPredictions, scenario: RoadScenario, static_states: np.ndarray | None = None
) -> PredictedVehicles:
    """The other vehicles' predicted footprints, as vehicle ``vehicle``'s collision term sees them.

    ``predictions`` holds every predicted vehicle (the planned ones, then the dynamic replayed ones);
    the static replayed vehicles are added at ``static_states`` (``(S, 5)``, default: their recorded state),
    with the prediction model's initial position variance.
    """
    footprint = scenario.footprint
    count = circle_count(scenario)
    if count == footprint.count and not scenario.replayed:  # planned vehicles only: as always
        others = [j for j in range(scenario.num_vehicles) if j != vehicle]
        circles = footprint.circles(predictions.means[others], predictions.headings[others])  # (O, H, C, 2)
        return PredictedVehicles(
            np.ascontiguousarray(circles.transpose(1, 0, 2, 3)),
            np.ascontiguousarray(predictions.covariances[others].transpose(1, 0, 2, 3)),
            footprint.radius_m,
        )
    slice_m = footprint.length_m / footprint.count
    sizes = [(footprint.length_m, footprint.width_m)] * scenario.num_vehicles + [
        (scenario.replayed[j].length_m, scenario.replayed[j].width_m) for j in scenario.predicted_replayed
    ]
    rows = [j for j in range(len(predictions.predictions)) if j != vehicle]
    circles = [
        _circles_of(*sizes[j], count, slice_m, predictions.means[j], predictions.headings[j]) for j in rows
    ]  # each (H, C, 2)
    covariances = [predictions.covariances[j] for j in rows]
    horizon = predictions.headings.shape[1]
    statics = [j for j, other in enumerate(scenario.replayed) if other.static]
    if statics:
        if static_states is None:
            static_states = np.array([np.append(scenario.replayed[j].states[0], 0.0) for j in statics])
        variance = scenario.predictor.across_std_m**2 * np.eye(2)
        for row, j in enumerate(statics):
            other = scenario.replayed[j]
            fixed = _circles_of(
                other.length_m, other.width_m, count, slice_m, static_states[row, :2], static_states[row, 2]
            )
            circles.append(np.broadcast_to(fixed, (horizon,) + fixed.shape))
            covariances.append(np.broadcast_to(variance, (horizon, 2, 2)))
    if not circles:
        return PredictedVehicles.none(horizon, count)
    return PredictedVehicles(
        np.ascontiguousarray(np.stack(circles, axis=1)),
        np.ascontiguousarray(np.stack(covariances, axis=1)),
        footprint.radius_m,
    )


def replace_non_finite_road_plan(
    plan: Plan, state: np.ndarray, previous: Plan | None, dt_s: float, vehicle: BicycleParameters
) -> Plan:
    """The plan a vehicle executes instead of a non-finite ``plan`` made from ``state``.

    ``pa_compare.families.plan_faults.replacement_plan`` with the kinematic bicycle: the shifted
    ``previous`` plan (its first control dropped, a zero control appended), or zero controls (keep speed
    and steering angle) if there is none, rolled out from ``state`` with ``bicycle_step``; NaN cost
    breakdown (never scored), no rollouts, status ``"failed: non-finite plan (planner status: ...); ..."``.

    Args:
        plan: the planner's non-finite plan (its horizon, status and solve time are kept).
        state: ``(5,)`` the bicycle state planned from.
        previous: the plan executed one step earlier (itself possibly a replacement), or ``None``.
        dt_s: step length (s); vehicle: the bicycle's parameters.
    """
    return replacement_plan(plan, state, previous, bicycle_motion(dt_s, vehicle))


def bicycle_motion(dt_s: float, vehicle: BicycleParameters) -> Motion:
    """One step of ``dt_s`` seconds of the kinematic bicycle ``vehicle``: ``(state (5,), control (2,)) -> (5,)``."""
    return partial(bicycle_step, dt_s=dt_s, parameters=vehicle)


def _predict(model: RoadPredictionModel, observed: np.ndarray, step: int) -> RoadPredictions:
    """The model's predictions at ``step``, or a ``PredictionFault`` naming the step."""
    source = "the road prediction model's prediction"
    try:
        predictions = model.predict(observed)
    except ValueError as error:  # Prediction rejects NaN means and singular covariances
        raise prediction_fault(step, source, error) from error
    if not np.all(np.isfinite(predictions.headings)):
        raise prediction_fault(step, source, ValueError("headings: contains NaN or infinite values"))
    return predictions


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
    joint = joint_start(count, planners, initial_states, 5, "vehicle")
    model = prediction_model if prediction_model is not None else make_road_predictor(scenario)
    reset_for_episode(model, planners)
    motion = bicycle_motion(scenario.dt_s, scenario.vehicle)
    footprint = scenario.footprint
    steps, horizon = scenario.num_steps, scenario.horizon_steps
    replay, present = scenario.replay_table(steps)
    dynamic = list(scenario.predicted_replayed)
    statics = [j for j, other in enumerate(scenario.replayed) if other.static]
    replayed_means = np.full((steps, scenario.num_replayed, horizon, 2), np.nan)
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
    previous_plans: list[Plan | None] = [None] * count
    lambdas = []  # (T, N) each plan's predictability weight (issue 13)
    for step in range(steps):
        started = time.perf_counter()
        predictions = _predict(model, np.concatenate((joint, replay[step, dynamic])) if dynamic else joint, step)
        prediction_times.append(time.perf_counter() - started)
        plans = []
        for i in range(count):
            try:
                others = others_for(i, predictions, scenario, replay[step, statics])
            except ValueError as error:  # PredictedVehicles rejects NaN circles and singular covariances
                source = f"the prediction of the other vehicles for vehicle {i}"
                raise prediction_fault(step, source, error) from error
            plan = planners[i].plan(
                RoadPlanningProblem(joint[i], scenario.references[i], predictions.predictions[i], others, footprint)
            )
            plan = executable_plan(plan, planners[i], joint[i], previous_plans[i], motion)
            previous_plans[i] = plan
            plans.append(plan)
        if on_step is not None:
            on_step(step, joint.copy(), predictions, plans)
        applied = np.array([plan.controls[0] for plan in plans])
        joint = bicycle_step(joint, applied, scenario.dt_s, scenario.vehicle)
        states.append(joint.copy())
        controls.append(applied)
        plan_states.append(np.stack([plan.states for plan in plans]))
        plan_costs.append([plan.total_cost for plan in plans])
        lambdas.append([planner_lambda(planner) for planner in planners])
        statuses.append(tuple(plan.status for plan in plans))
        solve_times.append([plan.solve_time_s for plan in plans])
        padded_rollouts, padded_weights = _padded_rollouts(plans, scenario.horizon_steps)
        rollouts.append(padded_rollouts)
        rollout_weights.append(padded_weights)
        if dynamic:
            replayed_means[step, dynamic] = np.where(
                present[step, dynamic, None, None], predictions.means[count:], np.nan
            )
        means.append(predictions.means[:count])
        covariances.append(predictions.covariances[:count])
        headings.append(predictions.headings[:count])
        go_weights.append(predictions.go_weights[:count])
        mode_means.append(predictions.mode_means[:count])
    states_array = np.array(states)
    progress, lateral = _frenet(states_array, scenario)
    arrival = arrival_steps(scenario, progress, lateral)
    replayed_states = np.where(present[..., None], replay, np.nan)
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
        replayed_names=tuple(other.name for other in scenario.replayed),
        replayed_sizes_m=np.array([(other.length_m, other.width_m) for other in scenario.replayed]).reshape(-1, 2),
        replayed_static=np.array([other.static for other in scenario.replayed], dtype=bool),
        replayed_states=replayed_states,
        replayed_present=present,
        replayed_prediction_means=replayed_means,
        predictability_lambdas=np.array(lambdas, dtype=float).reshape(steps, count),
    )


def arrival_steps(scenario: RoadScenario, progress: np.ndarray, lateral: np.ndarray) -> np.ndarray:
    """``(N,)`` each vehicle's arrival step (-1: never): the first state whose progress passes its goal, or,
    for a goal with a time window (``VehicleSpec.goal_window_steps``), the first state inside the window
    with its centre on its route (``|lateral|`` within the route's room at its progress)."""
    passed = progress >= scenario.goal_progress_m
    for i, vehicle in enumerate(scenario.vehicles):
        if vehicle.goal_window_steps is None:
            continue
        first, last = vehicle.goal_window_steps
        left, right = scenario.references[i].room_at(progress[:, i])
        on_route = (lateral[:, i] <= left) & (-lateral[:, i] <= right)
        steps = np.arange(len(progress))
        passed[:, i] = on_route & (steps >= first) & (steps <= last)
    return np.where(passed.any(axis=0), passed.argmax(axis=0), -1)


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
