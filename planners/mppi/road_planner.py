"""MPPI for the road scenarios: a kinematic bicycle tracking its reference path (docs/design.md, "Experiment settings").

The same iteration as the unicycle planner (``planners/mppi/planner.py``: sample around the nominal, with
sample 0 the nominal and sample 1 the zero action; cost; softmax weights; weighted mean; optional
cost-spread temperature and Savitzky-Golay smoothing; shift one step), with the controls
``[acceleration, steering rate]`` and the road cost of ``pa_compare.costs.road``, computed by the
compiled kernel ``planners/mppi/road_kernel.py``. Defaults are the authors' road settings: 400
samples, 20 steps of 0.1 s, temperature 1.7, noise ``diag(4, 0.1)``. The samples are the unicycle
planner's sampler's (``MPPIWarmStart._sample_controls``), so ``MPPIConfig.noise`` (``numpy``
generators or the counter-based ``philox``) and ``noise_correlation`` (AR(1) along the horizon) mean
the same here; with the numpy noise (the default) the road kernel draws those same numbers itself, from
the generators' own state, and costs them in the same call (``road_sample_and_cost``).

``MPPIConfig.predictability`` (issue 13, ``pa_compare.costs.predictability_modes``): ``fixed`` is the
code path above, unchanged. ``adaptive`` and ``lexicographic`` cost the same samples twice with the same
kernel, unchanged: once with the KL off (the task cost ``J``) and once with only the KL at lambda 1 (every
other weight 0 and no other vehicles: ``K = sum_k gamma^k KL_k``), then weight them as the unicycle
planner does (``planners.mppi.planner.mode_importance_step``); ``predictability_lambda`` holds the last
lambda_t (adaptive), ``nan`` (lexicographic) or the fixed lambda.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from pa_compare.compiled.rollouts import bicycle_rollout
from pa_compare.core.dynamics import BicycleParameters
from pa_compare.core.types import Plan
from pa_compare.costs.predictability_modes import conflict_closeness
from pa_compare.costs.road import (
    ROAD_COST_TERMS,
    ReferencePath,
    RoadCostConfig,
    RoadCostTables,
    RoadPlanningProblem,
    road_cost_terms,
)
from pa_compare.costs.terms import ROAD_TERMS, weights_of
from pa_compare.planning.interface import RoadPlannerSpec
from planners.mppi.planner import (
    MPPIConfig,
    MPPIWarmStart,
    check_mppi_options,
    heaviest,
    importance_step,
    kernel_threads,
    mode_importance_step,
    read_only,
)
from planners.mppi.road_kernel import (
    PLAN_TERM_NAMES,
    RoadKernelInputs,
    locate_on_path,
    road_plan_outputs,
    road_rollout_costs,
    road_sample_and_cost,
    road_step_outputs,
    search_window,
)

if PLAN_TERM_NAMES != ROAD_COST_TERMS:  # a term declared in ROAD_TERMS needs its line in road_plan_terms
    raise ImportError(f"road_plan_terms computes {PLAN_TERM_NAMES}, ROAD_TERMS declares {ROAD_COST_TERMS}")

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
        # Scratch: the numpy noise's raw normals of one sampling pass (``road_sample_and_cost``).
        self._normals = np.empty(2 * horizon * (samples - 2))
        # (0, H, 5): the kernel stores no rollouts; the few logged ones are re-rolled (``road_plan_outputs``).
        self._states = np.empty((0, horizon, 5))
        self._parameters = read_only(vehicle.as_array())
        self._path_inputs: tuple[tuple[Any, ...], dict[str, Any]] | None = None  # see _constant_inputs
        # The collision tables of this planner's recent predictions (``CollisionTables.build``).
        self._collision_cache: dict = {}
        # (the footprint, its half width, its circle offsets) of the last problem (``_kernel_inputs``).
        self._footprint_inputs: tuple[Any, float, np.ndarray] = (None, 0.0, np.zeros(0))
        self._mode = config.predictability
        #: the predictability weight of the last plan (adaptive: lambda_t; lexicographic: nan).
        self.predictability_lambda = float(cost.predictability_weight)
        if not self._mode.is_fixed:
            # The KL with lambda = 1 (``K = sum_k gamma^k KL_k``), costed apart from the task.
            self._mode_cost = replace(cost, predictability_weight=1.0)
            self._kl_costs = np.empty(samples)
        self.reset()

    def plan(self, problem: RoadPlanningProblem) -> Plan:
        started = time.perf_counter()
        config = self.config
        if not self._mode.is_fixed:
            return self._plan_mode(problem, started)
        tables = RoadCostTables.build(problem, self.cost, config.horizon_steps, self._collision_cache)
        inputs = self._kernel_inputs(problem, tables)
        iterations = config.warmup_iterations if self._first_step else config.iterations_per_step
        failures, last_ess, final_ok = 0, float("nan"), False
        with kernel_threads(config.num_threads):
            for _ in range(iterations):
                nominal, ess = self._iterate(inputs)
                final_ok = nominal is not None
                if nominal is None:
                    failures += 1
                else:
                    # The weighted mean of samples that sit on a bound can pass it by a rounding error
                    # (weights summing to 1 +- 2 ulp): clip, so the executed control is inside the box
                    # (``config.bounds.clip``'s np.clip, with the bounds as arrays already).
                    self._nominal, last_ess = np.clip(nominal, self._low, self._high, out=nominal), ess
        return self._finished_plan(
            problem, started, self.cost, tables, inputs, failures, iterations, final_ok, last_ess
        )

    def _iterate(self, inputs: RoadKernelInputs) -> tuple[np.ndarray | None, float]:
        """Sample and cost one iteration, then ``importance_step``'s ``(nominal, ess)`` (``(None, 0)``
        when no sample cost is finite)."""
        self._sample_and_cost(inputs, self._costs)
        return importance_step(self.config, self._costs, self._controls, self._weights)

    def _sample_and_cost(self, inputs: RoadKernelInputs, costs_out: np.ndarray) -> None:
        """Draw ``_controls`` ``(H, 2, M)`` as ``MPPIWarmStart._sample_controls`` does (``config.noise``,
        ``noise_correlation``) and write their costs under ``inputs`` to ``costs_out`` ``(M,)``.

        The numpy noise (the default): the compiled ``road_sample_and_cost`` draws from the generators'
        own SFC64 states (``sfc64_state``: the same numbers, and the generators move on as if they had
        drawn them), builds the samples and costs them in one call. The Philox noise samples in its own
        kernel first.
        """
        config = self.config
        if config.noise == "numpy":
            road_sample_and_cost(
                inputs,
                self._nominal,
                self._noise_chol,
                self._sfc64_states(),
                self._normals,
                self._low,
                self._high,
                config.noise_correlation,
                self._controls,
                costs_out,
            )
        else:
            self._sample_controls()  # config.noise and noise_correlation (MPPIWarmStart)
            road_rollout_costs(inputs, self._controls, costs_out, self._states)

    # --- the non-fixed predictability modes (pa_compare.costs.predictability_modes) -----------------

    def _plan_mode(self, problem: RoadPlanningProblem, started: float) -> Plan:
        """``plan`` under a non-fixed mode: the same samples costed as ``J`` (KL off) and ``K`` (KL alone)."""
        config = self.config
        tables = RoadCostTables.build(problem, self._mode_cost, config.horizon_steps, self._collision_cache)
        full_inputs = self._kernel_inputs(problem, tables)
        task_inputs, kl_inputs = self._split_mode_inputs(full_inputs)
        hysteresis = self._mode.uses_conflict_floor
        closeness = self._closeness(problem) if self._mode.kind == "adaptive" or hysteresis else 0.0
        floor = self._conflict_floor(closeness) if hysteresis else 0.0  # MPPIWarmStart._conflict_floor
        iterations = config.warmup_iterations if self._first_step else config.iterations_per_step
        failures, last_ess, final_ok = 0, float("nan"), False
        with kernel_threads(config.num_threads):
            for _ in range(iterations):
                self._sample_and_cost(task_inputs, self._costs)
                # Same samples: only the KL is summed.
                road_rollout_costs(kl_inputs, self._controls, self._kl_costs, self._states)
                nominal, ess, self.predictability_lambda = mode_importance_step(
                    config, self._mode, self._costs, self._kl_costs, self._controls, self._weights, closeness, floor
                )
                final_ok = nominal is not None
                if nominal is None:
                    failures += 1
                else:
                    self._nominal, last_ess = config.bounds.clip(nominal), ess
        # The predictability term with the weight the mode used (adaptive: the last lambda_t; lexicographic
        # constrained: the last lambda*; the ess and spread rules, which have no lambda: 1).
        scale = self.predictability_lambda if math.isfinite(self.predictability_lambda) else 1.0
        return self._finished_plan(
            problem, started, self._mode_cost, tables, full_inputs, failures, iterations, final_ok, last_ess, scale
        )

    def _finished_plan(
        self,
        problem: RoadPlanningProblem,
        started: float,
        cost: RoadCostConfig,
        tables: RoadCostTables,
        inputs: RoadKernelInputs,
        failures: int,
        iterations: int,
        final_ok: bool,
        last_ess: float,
        predictability_scale: float | None = None,
    ) -> Plan:
        """The plan of this step from the nominal sequence, then the warm-start shift (every mode).

        ``predictability_scale`` rescales the reported predictability term when ``cost`` costed it at
        lambda 1 (the non-fixed modes); ``None`` reports it as costed. ``inputs`` are the kernel inputs
        built from ``cost`` and ``tables``: the breakdown is their compiled twin of ``road_cost_terms``
        (``road_plan_terms``, equal to the evaluator up to rounding, without its dozens of small numpy
        calls), or the evaluator itself for a non-finite plan.
        """
        config = self.config
        status = (
            "ok"
            if not failures
            else (f"{failures} of {iterations} iterations had no finite sample cost; their updates were skipped")
        )
        controls = self._nominal.copy()
        # The plan's states, its cost breakdown and the logged rollouts in one compiled call.
        count = min(config.num_logged_rollouts, config.num_samples) if final_ok else 0
        order = np.empty(count, dtype=np.int64)
        states = np.empty((config.horizon_steps + 1, 5))
        terms = np.empty(len(PLAN_TERM_NAMES))
        rollouts = np.empty((count, config.horizon_steps + 1, 5))
        # The logged samples chosen in the same call when the heaviest weights are distinct.
        finite, chosen = road_step_outputs(
            inputs, controls, self._controls, self._weights, count, states, terms, rollouts, order
        )
        if not chosen:
            order = heaviest(self._weights, count) if count else np.zeros(0, dtype=np.int64)
            finite = road_plan_outputs(inputs, controls, self._controls, order, states, terms, rollouts)
        if finite:
            breakdown = dict(zip(PLAN_TERM_NAMES, terms))
        else:  # a non-finite plan: the evaluator's global projection handles non-finite points
            breakdown = road_cost_terms(states, controls, problem, cost, tables)
        if predictability_scale is not None:
            breakdown["predictability"] = breakdown["predictability"] * predictability_scale
        rollout_weights = self._weights[order]
        # shift_one_step's warm start (drop step 0, repeat the last), without its index arrays and concatenate.
        shifted = np.empty_like(self._nominal)
        shifted[:-1], shifted[-1] = self._nominal[1:], self._nominal[-1]
        self._nominal = shifted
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

    def _mode_kernel_inputs(
        self, problem: RoadPlanningProblem, tables: RoadCostTables
    ) -> tuple[RoadKernelInputs, RoadKernelInputs]:
        """The kernel inputs of the task alone (KL off) and of the KL alone at lambda 1 (every other
        weight 0, no other vehicles); ``tables`` built with ``predictability_weight = 1``. Their costs
        sum to the full cost at lambda 1 (up to rounding)."""
        return self._split_mode_inputs(self._kernel_inputs(problem, tables))

    def _split_mode_inputs(self, full: RoadKernelInputs) -> tuple[RoadKernelInputs, RoadKernelInputs]:
        """``_mode_kernel_inputs`` from the full inputs at lambda 1."""
        horizon = self.config.horizon_steps
        task_inputs = full._replace(kl_step_weights=read_only(np.zeros(horizon)))
        circles = full.other_circles
        kl_inputs = full._replace(
            progress_weight=0.0,
            lateral_weight=0.0,
            speed_weight=0.0,
            boundary_weight=0.0,
            collision_weight=0.0,
            acceleration_weight=0.0,
            steer_rate_weight=0.0,
            other_circles=read_only(np.zeros((horizon, 0, circles.shape[2], 2))),
            collision_inverses=read_only(np.zeros((horizon, 0, 2, 2))),
            collision_scales=read_only(np.zeros((horizon, 0))),
        )
        return task_inputs, kl_inputs

    def _closeness(self, problem: RoadPlanningProblem) -> float:
        """How close the nominal plan's footprint circles come to the other vehicles' predicted ones, in
        [0, 1] (``conflict_closeness`` with contact at the sum of the two circle radii)."""
        others = problem.others
        if others.count == 0:
            return 0.0
        horizon = self.config.horizon_steps
        nominal = bicycle_rollout(problem.state, self._nominal, self.config.dt_s, self.vehicle)[1:]
        ego = problem.footprint.circles(nominal[:, :2], nominal[:, 2])  # (H, C, 2)
        centres = others.circles[:horizon].reshape(horizon, -1, 2)  # (H, O * C, 2)
        radii = np.full(centres.shape[1], problem.footprint.radius_m + others.radius_m)
        return max(conflict_closeness(ego[:, c], centres, radii) for c in range(ego.shape[1]))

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
        footprint = problem.footprint
        if self._footprint_inputs[0] is not footprint:  # the closed loop passes one footprint object
            self._footprint_inputs = (footprint, float(footprint.width_m / 2), frozen(footprint.offsets_m))
        _, footprint_half_width, footprint_offsets = self._footprint_inputs
        return RoadKernelInputs(
            state=frozen(problem.state),
            dt_s=config.dt_s,
            parameters=self._parameters,
            start_segment=segment,
            start_progress=progress,
            # The problem's footprint, not the planner's vehicle: a caller may plan for another box.
            half_width_m=footprint_half_width,
            circle_offsets=footprint_offsets,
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


def make_road_mppi(spec: RoadPlannerSpec, **options: Any) -> RoadMPPIPlanner:
    """Entry-point factory: road MPPI for ``spec``; ``options`` are ``MPPIConfig`` fields (``planners.mppi.planner.MPPI_OPTIONS``)."""
    check_mppi_options(options)
    config = MPPIConfig(
        horizon_steps=spec.horizon_steps, dt_s=spec.dt_s, bounds=spec.vehicle.control_bounds, seed=spec.seed
    )
    return RoadMPPIPlanner(replace(config, **{**ROAD_MPPI_DEFAULTS, **options}), spec.cost, spec.vehicle)
