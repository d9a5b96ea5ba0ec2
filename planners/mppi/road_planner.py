"""MPPI for the road scenarios: a kinematic bicycle tracking its reference path (docs/design.md, "Experiment settings").

The same iteration as the unicycle planner (``planners/mppi/planner.py``: sample around the nominal, with
sample 0 the nominal and sample 1 the zero action; cost; softmax weights; weighted mean; optional
cost-spread temperature and Savitzky-Golay smoothing; shift one step), with the controls
``[acceleration, steering rate]`` and the road cost of ``pa_compare.costs.road``, computed by the
compiled kernel ``planners/mppi/road_kernel.py``. Defaults are the authors' road settings: 400
samples, 20 steps of 0.1 s, temperature 1.7, noise ``diag(4, 0.1)``.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from pa_compare.compiled.rollouts import bicycle_rollout
from pa_compare.core.dynamics import BicycleParameters
from pa_compare.core.horizon import shift_one_step
from pa_compare.core.types import Plan
from pa_compare.costs.road import (
    ReferencePath,
    RoadCostConfig,
    RoadCostTables,
    RoadPlanningProblem,
    road_cost_terms,
)
from pa_compare.costs.terms import ROAD_TERMS, weights_of
from pa_compare.planning.interface import RoadPlannerSpec
from planners.mppi.kernel import sample_controls
from planners.mppi.planner import (
    MPPIConfig,
    MPPIWarmStart,
    check_mppi_options,
    heaviest,
    importance_step,
    kernel_threads,
    read_only,
)
from planners.mppi.road_kernel import RoadKernelInputs, locate_on_path, road_rollout_costs, search_window

ROAD_MPPI_DEFAULTS: dict[str, Any] = {
    "num_samples": 400,
    "temperature": 1.7,
    "noise_covariance": ((4.0, 0.0), (0.0, 0.1)),
    "num_logged_rollouts": 16,
}


class RoadMPPIPlanner(MPPIWarmStart):
    """The road sampling planner; ``plan`` returns a ``Plan`` of bicycle states and advances the warm start."""

    def __init__(self, config: MPPIConfig, cost: RoadCostConfig, vehicle: BicycleParameters) -> None:
        self.config, self.cost, self.vehicle = config, cost, vehicle
        self._noise_chol = np.linalg.cholesky(np.asarray(config.noise_covariance, dtype=float))
        self._low = np.asarray(config.bounds.low, dtype=float)
        self._high = np.asarray(config.bounds.high, dtype=float)
        horizon, samples = config.horizon_steps, config.num_samples
        self._controls = np.empty((horizon, 2, samples))
        self._costs = np.empty(samples)
        self._weights = np.empty(samples)
        self._states = np.empty((samples, horizon, 5))
        self._parameters = read_only(vehicle.as_array())
        self._path_inputs: tuple[tuple[Any, ...], dict[str, Any]] | None = None  # see _constant_inputs
        self.reset()

    def plan(self, problem: RoadPlanningProblem) -> Plan:
        started = time.perf_counter()
        config = self.config
        tables = RoadCostTables.build(problem, self.cost, config.horizon_steps)
        inputs = self._kernel_inputs(problem, tables)
        iterations = config.warmup_iterations if self._first_step else config.iterations_per_step
        failures, last_ess, final_ok = 0, float("nan"), False
        with kernel_threads(config.num_threads):
            for _ in range(iterations):
                sample_controls(
                    self._nominal, self._noise_chol, self._generators, self._low, self._high, self._controls
                )
                road_rollout_costs(inputs, self._controls, self._costs, self._states)
                nominal, ess = importance_step(config, self._costs, self._controls, self._weights)
                final_ok = nominal is not None
                if nominal is None:
                    failures += 1
                else:
                    # The weighted mean of samples that sit on a bound can pass it by a rounding error
                    # (weights summing to 1 +- 2 ulp): clip, so the executed control is inside the box.
                    self._nominal, last_ess = config.bounds.clip(nominal), ess
        status = (
            "ok"
            if not failures
            else (f"{failures} of {iterations} iterations had no finite sample cost; their updates were skipped")
        )
        controls = self._nominal.copy()
        states = bicycle_rollout(problem.state, controls, config.dt_s, self.vehicle)
        breakdown = road_cost_terms(states, controls, problem, self.cost, tables)
        rollouts, rollout_weights = (
            self._best_rollouts(problem.state)
            if final_ok
            else (np.zeros((0, config.horizon_steps + 1, 5)), np.zeros(0))
        )
        self._nominal = shift_one_step(self._nominal)
        self._first_step = False
        return Plan(
            states=states,
            controls=controls,
            cost_breakdown={name: float(value) for name, value in breakdown.items()},
            solve_time_s=time.perf_counter() - started,
            status=status,
            rollouts=rollouts,
            rollout_weights=rollout_weights,
            effective_sample_size=last_ess,
        )

    def _kernel_inputs(self, problem: RoadPlanningProblem, tables: RoadCostTables | None = None) -> RoadKernelInputs:
        """The kernel's ``RoadKernelInputs`` for one planning call (the one place they are built).

        Arrays go in read-only and contiguous, and every weight as a float: one compiled specialisation.
        """
        config = self.config
        if tables is None:
            tables = RoadCostTables.build(problem, self.cost, config.horizon_steps)
        horizon = config.horizon_steps
        constant = self._constant_inputs(problem.reference)
        segment, progress = locate_on_path(
            constant["vertices"], constant["arc_lengths"], float(problem.state[0]), float(problem.state[1])
        )
        frozen = read_only
        return RoadKernelInputs(
            state=frozen(problem.state),
            dt_s=config.dt_s,
            parameters=self._parameters,
            start_segment=segment,
            start_progress=progress,
            # The problem's footprint, not the planner's vehicle: a caller may plan for another box.
            half_width_m=float(problem.footprint.width_m / 2),
            circle_offsets=frozen(problem.footprint.offsets_m),
            other_circles=frozen(problem.others.circles[:horizon]),
            collision_inverses=frozen(tables.collision.inverses[:horizon]),
            collision_scales=frozen(tables.collision.scales[:horizon]),
            kl_step_weights=frozen(tables.kl_step_weights),
            kl_means=frozen(tables.kl_means),
            kl_precisions=frozen(tables.kl_precisions),
            kl_offsets=frozen(tables.kl_offsets),
            **constant,
        )

    def _constant_inputs(self, reference: ReferencePath) -> dict[str, Any]:
        """The kernel inputs that change with neither the state nor the predictions: the path's arrays,
        the search window and the weights. Built when the reference path or the cost config changes (the
        closed loop plans one vehicle's whole episode on one path), so a step builds only the rest."""
        key = (reference, self.cost, self.vehicle, self.config)
        cached = self._path_inputs
        if cached is not None and all(held is current for held, current in zip(cached[0], key)):
            return cached[1]
        path = reference.path
        # The declared weights under their config names.
        weights = {name: float(value) for name, value in weights_of(self.cost, ROAD_TERMS).items()}
        # lambda reaches the kernel folded into the per-step table lambda gamma^k.
        del weights["predictability_weight"]
        fields = {
            "vertices": read_only(path.vertices),
            "arc_lengths": read_only(path.arc_lengths),
            "room_left": read_only(reference.room_left_m),
            "room_right": read_only(reference.room_right_m),
            "window": search_window(self.vehicle.max_speed_mps, self.config.dt_s, reference.spacing_m),
            "target_speed_mps": float(self.cost.target_speed_mps),
            **weights,
        }
        # The key's objects are kept, so their identities cannot be reused while cached.
        self._path_inputs = (key, fields)
        return fields

    def _best_rollouts(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        count = min(self.config.num_logged_rollouts, self.config.num_samples)
        if count == 0:
            return np.zeros((0, self.config.horizon_steps + 1, 5)), np.zeros(0)
        order = heaviest(self._weights, count)
        starts = np.broadcast_to(state, (count, 1, 5))
        return np.concatenate((starts, self._states[order]), axis=1), self._weights[order].copy()


def make_road_mppi(spec: RoadPlannerSpec, **options: Any) -> RoadMPPIPlanner:
    """Entry-point factory: road MPPI for ``spec``; ``options`` are ``MPPIConfig`` fields (``planners.mppi.planner.MPPI_OPTIONS``)."""
    check_mppi_options(options)
    config = MPPIConfig(
        horizon_steps=spec.horizon_steps, dt_s=spec.dt_s, bounds=spec.vehicle.control_bounds, seed=spec.seed
    )
    return RoadMPPIPlanner(replace(config, **{**ROAD_MPPI_DEFAULTS, **options}), spec.cost, spec.vehicle)
