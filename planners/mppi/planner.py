"""Model Predictive Path Integral control (docs/design.md, "The predictability term"), vectorised over samples.

One iteration:

1. sample ``M`` control sequences ``U_m = clip(U + eps_m)``, ``eps_m ~ N(0, noise_covariance)``
   at every step (white along the horizon by default; AR(1)-correlated with the same per-step
   covariance under ``noise_correlation``); sample 0 is the unperturbed nominal and sample 1 the
   zero action (``u = 0``, clipped into the bounds), so the update can never be worse than both
   "keep the plan" and "stop";
2. roll out the unicycle and cost every sample (``planners/mppi/kernel.py``, or the numpy
   evaluator for KL methods without a kernel); extra stage terms (``CostConfig.stage_terms``, e.g.
   legibility) are Python objects the kernel cannot call, so the kernel path also writes every
   sample's positions ``(M, H, 2)`` and the terms are added in vectorised numpy;
3. weights ``w_m = exp(-(J_m - min J) / temperature) / eta``, computed from shifted costs so costs
   of 1e6 neither overflow nor underflow to all-zero weights;
4. ``U <- sum_m w_m U_m``.

The first call after ``reset`` runs ``warmup_iterations`` iterations, later calls
``iterations_per_step``. After planning, the sequence is shifted by one step for the next call and
the last control is repeated (it is never wrapped around to the end).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numba
import numpy as np

from pa_compare.compiled.rollouts import _unicycle_rollout_loop, unicycle_rollout
from pa_compare.compiled.sfc64 import sfc64_state
from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.types import Plan, PlanningProblem
from pa_compare.core.validation import check_covariance, check_integer, check_positive, check_positive_int
from pa_compare.costs.predictability_modes import (
    FIXED,
    PredictabilityMode,
    adaptive_lambda,
    conflict_closeness,
    conflict_floor,
    constrained_lambda,
    lexicographic_weights,
)
from pa_compare.costs.terms import UNICYCLE_TERMS, weights_of
from pa_compare.costs.unicycle import (
    CostConfig,
    PredictabilityTables,
    check_problem_horizon,
    evaluate_cost_terms,
    stage_term_costs,
    total_cost,
)
from pa_compare.planning.interface import PlannerSpec
from planners.mppi.kernel import (
    KL_CODES,
    NOISE_STREAMS,
    UnicycleCostInputs,
    heaviest_distinct,
    importance_update,
    logged_rollouts,
    plan_cost_terms,
    rollout_costs,
    rollout_positions,
    sample_and_cost_inline,
    sample_and_cost_philox,
    sample_controls,
    sample_controls_philox,
    uses_series_rotation,
)

BACKENDS = ("auto", "numba", "numpy")
NOISES = ("numpy", "philox")


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI settings; defaults are the authors' single-agent settings (docs/design.md, "Experiment settings").

    Attributes:
        num_samples: ``M`` sampled control sequences per iteration (>= 2: nominal and zero action).
        horizon_steps: ``H``.
        dt_s: step length (s).
        temperature: softmax temperature in cost units (not the predictability weight).
        noise_covariance: ``(2, 2)`` covariance of the control perturbation on ``[v, omega]``.
        bounds: control box applied to every sample.
        warmup_iterations: iterations at the first step after ``reset``.
        iterations_per_step: iterations at every later step.
        seed: seed of the noise generator; ``reset`` restarts it.
        num_logged_rollouts: how many of the best samples the plan carries for recording.
        backend: ``numba`` (fused kernel), ``numpy`` (reference), or ``auto`` (numba when the KL
            method has a kernel).
        num_threads: threads for the compiled kernel (``None``: numba's default, all cores). Results
            do not depend on it (fixed noise blocks). One by default: two threads are ~25% faster on
            an idle 2-core machine, but when another process holds a core an OpenMP worker makes a
            step wait a whole scheduler slice, about 8 ms (docs/benchmarks.md).
        temperature_relative_to_cost_spread: if true, the softmax temperature of every iteration is
            ``temperature * (median J - min J)`` over that iteration's samples, so ``temperature`` is
            a dimensionless fraction of the cost spread. A stiff term (a large predictability weight)
            widens the spread and would otherwise concentrate all weight on a few samples, which
            makes the controls jitter (docs/design.md, "Calibration notes"). Off by default (absolute temperature).
        control_smoothing_window: if > 0, the nominal controls are smoothed along the horizon with a
            Savitzky-Golay filter of this (odd) window after every update, then clipped into the
            bounds; MPPI's sampling noise otherwise sets a floor on the executed acceleration.
            0 (default) switches smoothing off.
        control_smoothing_order: polynomial order of that filter (< the window).
        noise: where the standard normals come from. ``numpy`` (default): ``NOISE_STREAMS`` numpy
            SFC64 generators drawn in sequence, block ``c`` of the samples from generator ``c``.
            ``philox``: the counter-based Philox4x32-10 generator inside the kernel
            (``planners/mppi/kernel.py``), every number a pure function of (seed, iteration, step,
            sample); the same N(0, I) distribution, several times cheaper per number, but other
            numbers, so every sampled plan and closed-loop result differs from ``numpy``'s. Both are
            deterministic for a seed and independent of ``num_threads``.
        noise_correlation: rho in ``[0, 1)``, the AR(1) correlation of each sample's perturbation
            along the horizon, for either ``noise``: ``eps_0 = L z_0``, ``eps_k = rho eps_{k-1} +
            sqrt(1 - rho^2) L z_k`` (``L L^T = noise_covariance``). The stationary form keeps every
            step's marginal covariance at ``noise_covariance``, which the temperature and the noise
            were calibrated for, and neighbouring steps correlate by rho (rho^j at lag j), so the
            sampled sequences are smoother (less jerk). 0 (default): white noise, bit-identical to
            before the option. The cost has no perturbation term with ``noise_covariance^-1`` (the
            control effort is on the sampled control itself), so nothing else depends on it
            (docs/benchmarks.md, "Time-correlated noise").
        predictability: how the predictability term is weighted (``pa_compare.costs.predictability_modes``):
            ``fixed`` (default, the paper's ``lambda`` = ``cost.predictability_weight``, the code path
            of before issue 13, bit-identical), ``adaptive`` (lambda_t: the smallest weight at which
            the KL moves a share rho of the importance weight mass, raised by the closeness of the
            other agents) or ``lexicographic`` (the most predictable samples among those within a
            slack of the best task cost). The non-fixed modes cost every sample
            twice with the same kernel (task terms, then the KL alone), about 1.6x the step time;
            ``cost.predictability_weight`` is then not read (rho and slack live in the mode).
    """

    num_samples: int = 800
    horizon_steps: int = 20
    dt_s: float = 0.2
    temperature: float = 0.05
    noise_covariance: tuple[tuple[float, float], tuple[float, float]] = ((0.3, 0.0), (0.0, 0.3))
    bounds: ControlBounds = ControlBounds()
    warmup_iterations: int = 10
    iterations_per_step: int = 1
    seed: int = 0
    num_logged_rollouts: int = 32
    backend: str = "auto"
    num_threads: int | None = 1
    temperature_relative_to_cost_spread: bool = False
    control_smoothing_window: int = 0
    control_smoothing_order: int = 2
    noise: str = "numpy"
    noise_correlation: float = 0.0
    predictability: PredictabilityMode = FIXED

    def __post_init__(self) -> None:
        if not isinstance(self.predictability, PredictabilityMode):
            raise ValueError(f"predictability: expected a PredictabilityMode, got {self.predictability!r}")
        if check_positive_int("num_samples", self.num_samples) < 2:
            raise ValueError("num_samples: must be >= 2 (the nominal and the zero-action sample)")
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)
        check_positive("temperature", self.temperature)
        check_covariance("noise_covariance", self.noise_covariance, shape=(2, 2))
        check_positive_int("warmup_iterations", self.warmup_iterations)
        check_positive_int("iterations_per_step", self.iterations_per_step)
        check_integer("num_logged_rollouts", self.num_logged_rollouts, 0)
        check_integer("seed", self.seed, 0)
        if self.num_threads is not None:
            check_positive_int("num_threads", self.num_threads)
        check_integer("control_smoothing_window", self.control_smoothing_window, 0)
        check_integer("control_smoothing_order", self.control_smoothing_order, 0)
        if self.control_smoothing_window:
            if self.control_smoothing_window % 2 == 0:
                raise ValueError(f"control_smoothing_window: must be odd, got {self.control_smoothing_window}")
            if self.control_smoothing_window > self.horizon_steps:
                raise ValueError(
                    f"control_smoothing_window: {self.control_smoothing_window} exceeds horizon_steps "
                    f"{self.horizon_steps}"
                )
            if self.control_smoothing_order >= self.control_smoothing_window:
                raise ValueError(
                    f"control_smoothing_order: must be < control_smoothing_window "
                    f"({self.control_smoothing_window}), got {self.control_smoothing_order}"
                )
        if self.noise not in NOISES:
            raise ValueError(f"noise: unknown noise {self.noise!r}; valid: {', '.join(NOISES)}")
        correlation = self.noise_correlation
        # bool is an int; a TOML ``true`` must not pass as rho = 1 (nor 0.5 as text).
        if isinstance(correlation, bool) or not isinstance(correlation, (int, float, np.floating, np.integer)):
            raise ValueError(f"noise_correlation: must be a number in [0, 1), got {correlation!r}")
        if not 0.0 <= correlation < 1.0:  # NaN fails too
            raise ValueError(f"noise_correlation: must lie in [0, 1), got {correlation!r}")
        # One float type for the kernels (an int 0 from a TOML file would compile another specialisation).
        object.__setattr__(self, "noise_correlation", float(correlation))
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: unknown backend {self.backend!r}; valid: {', '.join(BACKENDS)}")


@dataclass
class _Iteration:
    """What one MPPI iteration produced (internal; views of the planner's reused buffers)."""

    controls: np.ndarray  # (H, 2, M) clipped sampled sequences, structure of arrays
    weights: np.ndarray  # (M,) normalised importance weights
    effective_sample_size: float


class MPPIWarmStart:
    """The warm start every MPPI planner keeps: the nominal controls and the noise generators
    (``config`` is an ``MPPIConfig``), and the sampling every MPPI planner shares.

    ``_sample_controls`` needs the subclass's ``_noise_chol`` ``(2, 2)`` (the Cholesky
    factor of ``config.noise_covariance``), ``_low``, ``_high`` ``(2,)`` (the control bounds) and the
    sample buffer ``_controls`` ``(H, 2, M)``.
    """

    config: MPPIConfig

    def reset(self) -> None:
        """Zero the nominal controls (clipped into the bounds) and restart the noise generators."""
        self._generators = noise_generators(self.config.seed)
        self._noise_key = philox_key(self.config.seed)
        self._noise_iteration = 0  # the counter-based noise's iteration counter
        self._nominal = self.config.bounds.clip(np.zeros((self.config.horizon_steps, 2)))
        self._first_step = True
        self._noise_states = (None, ())  # (the generators, views of their SFC64 state words): _sfc64_states
        self._mode_closeness = None  # the last plan call's conflict closeness (_conflict_floor)

    def _sfc64_states(self) -> tuple[np.ndarray, ...]:
        """Views of the generators' SFC64 state words (``sfc64_state``), which the compiled kernels draw
        the numpy noise from in place; rebuilt when the generators were replaced (``reset``, a copy)."""
        if self._noise_states[0] is not self._generators:
            self._noise_states = (self._generators, tuple(sfc64_state(g) for g in self._generators))
        return self._noise_states[1]

    def _conflict_floor(self, closeness: float) -> float:
        """This plan call's lower bound on lambda (``conflict_floor`` of the planner's mode, from the
        previous call's closeness and last lambda), and ``closeness`` remembered for the next call.
        ``_mode_closeness`` is ``None`` on an episode's first call (``reset``): no floor there."""
        floor = conflict_floor(self._mode, closeness, self._mode_closeness, self.predictability_lambda)
        self._mode_closeness = closeness
        return floor

    def __getstate__(self) -> dict[str, Any]:
        """Copies and pickles rebuild the views of the generators' state words (``_noise_states``, set
        on first use): a copied view would hold a copy of the words, no longer the copied generators'
        own. They also remember which array attributes were read-only (``__setstate__``)."""
        state = self.__dict__.copy()
        state["_noise_states"] = (None, ())
        state["_read_only_attributes"] = tuple(
            name for name, value in state.items() if isinstance(value, np.ndarray) and not value.flags.writeable
        )
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """The copied state, with the arrays that were read-only read-only again: a copy or an unpickled
        array is writable, and a writable array in the kernels' inputs is another numba specialisation
        (compiled again, tens of seconds for the road kernel) where the original's is cached."""
        state = dict(state)
        for name in state.pop("_read_only_attributes", ()):
            state[name].flags.writeable = False
        self.__dict__.update(state)

    @property
    def nominal_controls(self) -> np.ndarray:
        """``(H, 2)`` the warm start the next ``plan`` call will perturb (a copy)."""
        return self._nominal.copy()

    def _next_noise_iteration(self) -> int:
        """The counter-based noise's iteration number for this iteration, then advance the counter
        (every iteration must draw with a new one; ``reset`` restarts it at 0)."""
        iteration = self._noise_iteration
        self._noise_iteration += 1
        return iteration

    def _sample_controls(self) -> None:
        """Step 1 of an iteration alone: ``_controls`` ``(H, 2, M)`` <- ``clip(nominal + eps_m)``, with
        ``config.noise`` (``numpy``: the seeded generators, drawn on; ``philox``: the next iteration
        of the counter) and ``config.noise_correlation``. Sample 0 is the nominal, 1 the zero action.
        The fused sample-and-cost kernels of the unicycle planner draw the same numbers."""
        config = self.config
        if config.noise == "philox":
            sample_controls_philox(
                self._nominal,
                self._noise_chol,
                self._noise_key,
                self._next_noise_iteration(),
                self._low,
                self._high,
                self._controls,
                config.noise_correlation,
            )
        else:
            sample_controls(
                self._nominal,
                self._noise_chol,
                self._generators,
                self._low,
                self._high,
                self._controls,
                config.noise_correlation,
            )


@dataclass
class MPPIPlanner(MPPIWarmStart):
    """The sampling planner; ``plan`` returns a ``Plan`` and advances the warm start."""

    config: MPPIConfig
    cost: CostConfig

    def __post_init__(self) -> None:
        self._noise_chol = np.linalg.cholesky(np.asarray(self.config.noise_covariance, dtype=float))
        self._low = np.asarray(self.config.bounds.low, dtype=float)
        self._high = np.asarray(self.config.bounds.high, dtype=float)
        # Structure of arrays, (H, 2, M): the kernels' loops over samples run over contiguous memory.
        self._controls = np.empty((self.config.horizon_steps, 2, self.config.num_samples))
        self._rotation_by_series = uses_series_rotation(self._low, self._high, self.config.dt_s)
        self._costs = np.empty(self.config.num_samples)
        # Only needed (and only filled) when the cost has stage terms.
        self._positions = np.empty((self.config.num_samples, self.config.horizon_steps, 2))
        self._weights = np.empty(self.config.num_samples)
        # Scratch of ``sample_and_cost_inline``: the raw normals of one pass, ``(2 H (M - 2),)``.
        self._normals = np.empty(2 * self.config.horizon_steps * max(self.config.num_samples - 2, 0))
        # The cost's declared weights under their config names, as the kernel takes them (fixed per
        # planner); lambda reaches the kernel folded into the per-step table lambda gamma^k.
        weights = {
            name: read_only(value) if isinstance(value, tuple) else value
            for name, value in weights_of(self.cost, UNICYCLE_TERMS).items()
        }
        del weights["predictability_weight"]
        self._kernel_weights = weights
        horizon = self.config.horizon_steps
        self._no_obstacles = (read_only(np.zeros((horizon, 0, 2))), read_only(np.zeros(0)))
        # Constant per planner, so built once: the tables of a step without the predictability term,
        # and ``discount ** k`` (k = 1..H) as ``evaluate_cost_terms`` computes it (the same numpy power,
        # so ``plan_cost_terms`` multiplies by the same numbers).
        disabled = PredictabilityTables.disabled(horizon)
        # Read-only: one instance serves every call (and no caller can change it for the next).
        self._disabled_tables = PredictabilityTables(
            *(read_only(getattr(disabled, name)) for name in PredictabilityTables.__dataclass_fields__)
        )
        self._kl_discounts = read_only(self.cost.discount ** np.arange(1, horizon + 1))
        self._backend = self.config.backend
        if self._backend == "auto":
            self._backend = "numba" if self.cost.kl_method in KL_CODES else "numpy"
        if self._backend == "numba" and self.cost.kl_method not in KL_CODES:
            raise ValueError(f"backend: the numba kernel has no {self.cost.kl_method!r} KL; use backend 'numpy'")
        self._mode = self.config.predictability
        #: the predictability weight of the last plan (adaptive: lambda_t; lexicographic: nan).
        self.predictability_lambda = float(self.cost.predictability_weight)
        if not self._mode.is_fixed:
            # The KL with lambda = 1 (``K = sum_k gamma^k KL_k``), costed apart from the task.
            self._mode_cost = replace(self.cost, predictability_weight=1.0)
            self._kl_costs = np.empty(self.config.num_samples)
        self.reset()

    def plan(self, problem: PlanningProblem) -> Plan:
        started = time.perf_counter()
        config = self.config
        check_problem_horizon(problem, config.horizon_steps)
        tables = self._predictability_tables(problem)
        iterations = config.warmup_iterations if self._first_step else config.iterations_per_step
        kernel_state = read_only(problem.state)
        if self._mode.is_fixed:
            kernel_inputs = self._kernel_cost_inputs(problem, tables)
            iterate = self._iterate
        else:
            kernel_inputs = self._mode_cost_inputs(problem, tables)
            iterate = self._iterate_mode
        failures = 0
        last = None  # the last iteration that produced an update
        with kernel_threads(config.num_threads):
            for _ in range(iterations):
                iteration = iterate(problem, tables, kernel_state, kernel_inputs)
                if iteration is None:
                    failures += 1
                else:
                    last = iteration
        # The sample buffers are reused: after a failed final iteration they no longer hold the
        # samples that ``last``'s weights belong to, so no rollouts are logged for this step.
        final_samples = iteration
        status = "ok"
        if failures:
            status = f"{failures} of {iterations} iterations had no finite sample cost; their updates were skipped"
        nominal = self._nominal
        planned_controls = nominal.copy()
        # ``unicycle_rollout``'s compiled loop, called directly (its argument checks and reshapes
        # cost more than the rollout of one sequence).
        planned_states = np.empty((config.horizon_steps + 1, 3))
        _unicycle_rollout_loop(kernel_state, planned_controls[None], config.dt_s, planned_states[None])
        rollouts, rollout_weights = self._best_rollouts(kernel_state, final_samples)
        if self._mode.is_fixed:
            breakdown = self._fixed_breakdown(planned_states, planned_controls, problem, tables, kernel_inputs)
        else:
            breakdown = self._mode_breakdown(planned_states, planned_controls, problem, tables)
        # Warm start for the next step: drop the executed control, repeat the last one
        # (``shift_one_step``'s result, without its index arrays).
        shifted = np.empty_like(nominal)
        shifted[:-1] = nominal[1:]
        shifted[-1] = nominal[-1]
        self._nominal = shifted
        self._first_step = False
        return Plan(
            states=planned_states,
            controls=planned_controls,
            cost_breakdown={name: float(value) for name, value in breakdown.items()},
            solve_time_s=time.perf_counter() - started,
            status=status,
            rollouts=rollouts,
            rollout_weights=rollout_weights,
            effective_sample_size=float("nan") if last is None else last.effective_sample_size,
        )

    def _predictability_tables(self, problem: PlanningProblem) -> PredictabilityTables:
        if not self._mode.is_fixed:
            if problem.ego_prediction is None:
                return self._disabled_tables
            return PredictabilityTables.build(problem.ego_prediction, self._mode_cost, self.config.horizon_steps)
        if problem.ego_prediction is None or self.cost.predictability_weight == 0:
            return self._disabled_tables
        return PredictabilityTables.build(problem.ego_prediction, self.cost, self.config.horizon_steps)

    def _fixed_breakdown(self, states, controls, problem, tables, inputs) -> dict[str, float]:
        """The plan's cost terms (``evaluate_cost_terms`` of ``states`` ``(H + 1, 3)``, ``controls``
        ``(H, 2)``), from the compiled ``plan_cost_terms`` where it is the evaluator bit for bit (no
        stage terms; the ``weighted`` KL or none), else from the evaluator itself. ``inputs``: this
        call's ``UnicycleCostInputs``, whose arrays are the problem's and ``tables``'s."""
        cost = self.cost
        active = problem.ego_prediction is not None and cost.predictability_weight > 0
        if cost.stage_terms or (active and cost.kl_method != "weighted"):
            return evaluate_cost_terms(states, controls, problem, cost, tables=tables)
        goal, effort, collision, predictability = plan_cost_terms(
            states,
            controls,
            inputs.goal,
            inputs.goal_weight,
            inputs.goal_smoothing_m,
            inputs.control_effort_weights,
            inputs.obstacle_centres,
            inputs.obstacle_radii,
            inputs.collision_weight,
            float(cost.predictability_weight) if active else 0.0,
            self._kl_discounts,
            inputs.kl_weights,
            inputs.kl_means,
            inputs.kl_precisions,
            inputs.kl_offsets,
        )
        return {"goal": goal, "control_effort": effort, "collision": collision, "predictability": predictability}

    # --- the non-fixed predictability modes (pa_compare.costs.predictability_modes) -----------------

    def _mode_cost_inputs(self, problem: PlanningProblem, tables: PredictabilityTables):
        """``(task inputs, KL inputs, closeness, floor)``: the kernel inputs of the task terms alone (KL
        off) and of the KL alone (every other weight 0, step weights ``gamma^k``), how close the
        nominal plan comes to the other agents' predicted discs, and this call's lower bound on lambda
        (``conflict_floor``: the previous call's last lambda while the closeness does not fall)."""
        horizon = self.config.horizon_steps
        full = self._kernel_cost_inputs(problem, tables)
        task = full._replace(kl_step_weights=read_only(np.zeros(horizon)))
        centres, radii = self._no_obstacles
        kl_only = full._replace(
            goal_weight=0.0,
            control_effort_weights=read_only(np.zeros(2)),
            collision_weight=0.0,
            obstacle_centres=centres,
            obstacle_radii=radii,
        )
        closeness = 0.0
        hysteresis = self._mode.uses_conflict_floor
        if problem.obstacles is not None and (self._mode.kind == "adaptive" or hysteresis):
            nominal_positions = unicycle_rollout(problem.state, self._nominal, self.config.dt_s)[1:, :2]
            closeness = conflict_closeness(nominal_positions, problem.obstacles.centres, problem.obstacles.radii)
        floor = self._conflict_floor(closeness) if hysteresis else 0.0
        return task, kl_only, closeness, floor

    def _iterate_mode(self, problem, tables, kernel_state, inputs) -> _Iteration | None:
        """One iteration of a non-fixed mode: the same samples as ``_iterate``, the task cost ``J``
        and the KL ``K`` apart, then the mode's weights."""
        task_inputs, kl_inputs, closeness, floor = inputs
        self._iterate(problem, tables, kernel_state, task_inputs, cost=self._mode_cost, split=True)
        if self._backend == "numba":
            rollout_costs(kernel_state, self._controls, kl_inputs, self._kl_costs)
        nominal, ess, self.predictability_lambda = mode_importance_step(
            self.config, self._mode, self._costs, self._kl_costs, self._controls, self._weights, closeness, floor
        )
        if nominal is None:
            return None
        self._nominal = nominal
        return _Iteration(self._controls, self._weights, ess)

    def _mode_breakdown(self, states, controls, problem, tables) -> dict[str, np.ndarray]:
        """The plan's cost terms, the predictability term with the weight the mode used (adaptive:
        the last lambda_t; lexicographic ``constrained``: the last lambda*; the ``ess`` and ``spread``
        rules, which have no lambda: 1)."""
        weight = self.predictability_lambda if math.isfinite(self.predictability_lambda) else 1.0
        terms = evaluate_cost_terms(states, controls, problem, self._mode_cost, tables=tables)
        terms["predictability"] = terms["predictability"] * weight
        return terms

    def _kernel_cost_inputs(self, problem: PlanningProblem, tables: PredictabilityTables) -> UnicycleCostInputs:
        """The kernels' ``UnicycleCostInputs`` for one planning call (the one place they are built).

        Every array goes in C-contiguous and read-only: numba compiles one specialisation per
        layout and writeability, so mixed inputs (e.g. the disabled tables at lambda = 0 and the
        cached read-only ones at lambda > 0) would compile the kernel twice.
        """
        frozen = read_only
        if problem.obstacles is None:
            centres, radii = self._no_obstacles
        else:
            centres = frozen(problem.obstacles.centres[: self.config.horizon_steps])
            radii = frozen(problem.obstacles.radii)
        return UnicycleCostInputs(
            dt_s=self.config.dt_s,
            rotation_by_series=self._rotation_by_series,
            goal=frozen(problem.goal),
            goal_smoothing_m=self.cost.goal_smoothing_m,
            kl_step_weights=frozen(tables.step_weights),
            kl_weights=frozen(tables.weights),
            kl_means=frozen(tables.means),
            kl_precisions=frozen(tables.precisions),
            kl_offsets=frozen(tables.offsets),
            kl_code=KL_CODES.get(self.cost.kl_method, 0),
            obstacle_centres=centres,
            obstacle_radii=radii,
            **self._kernel_weights,
        )

    def _iterate(
        self,
        problem: PlanningProblem,
        tables: PredictabilityTables,
        kernel_state: np.ndarray,
        kernel_inputs: UnicycleCostInputs,
        cost: CostConfig | None = None,
        split: bool = False,
    ) -> _Iteration | None:
        """One iteration; ``split`` (the non-fixed modes) only samples and costs: ``_costs`` gets the
        task cost and, on the numpy backend, ``_kl_costs`` the KL (``cost`` has lambda = 1)."""
        if self._backend == "numba":
            if self.config.noise == "philox":
                sample_and_cost_philox(
                    kernel_state,
                    self._nominal,
                    self._noise_chol,
                    self._noise_key,
                    self._next_noise_iteration(),
                    self._low,
                    self._high,
                    kernel_inputs,
                    self._controls,
                    self._costs,
                    self.config.noise_correlation,
                )
            else:
                # The numpy noise: drawn inside the kernel from the generators' own SFC64 state words
                # (``sfc64_state``), the same numbers as drawing through the generators, which move
                # on as if they had drawn them; the views are rebuilt when ``reset`` replaces them.
                sample_and_cost_inline(
                    kernel_state,
                    self._nominal,
                    self._noise_chol,
                    self._sfc64_states(),
                    self._normals,
                    self._low,
                    self._high,
                    kernel_inputs,
                    self._controls,
                    self._costs,
                    self.config.noise_correlation,
                )
            if self.cost.stage_terms:
                rollout_positions(
                    kernel_state, self._controls, self.config.dt_s, self._rotation_by_series, self._positions
                )
                for term_cost in stage_term_costs(self._positions, self.cost).values():
                    self._costs += term_cost
        else:
            # The same samples as the fused kernel, costed by the numpy evaluator, which also has
            # the KL methods without a kernel.
            self._sample_controls()
            controls = self._controls.transpose(2, 0, 1)  # (M, H, 2) for the evaluator
            terms = evaluate_cost_terms(
                unicycle_rollout(problem.state, controls, self.config.dt_s),
                controls,
                problem,
                self.cost if cost is None else cost,
                rng=self._generators[0],
                tables=tables,
            )
            if split:
                self._kl_costs[...] = terms.pop("predictability")
            self._costs[...] = total_cost(terms)
        if split:
            return None
        nominal, ess = importance_step(self.config, self._costs, self._controls, self._weights)
        if nominal is None:
            return None
        self._nominal = nominal
        return _Iteration(self._controls, self._weights, ess)

    def _best_rollouts(self, state: np.ndarray, last: _Iteration | None):
        """The logged rollouts ``(R, H + 1, 3)`` from ``state`` ``(3,)`` and their weights ``(R,)``."""
        count = min(self.config.num_logged_rollouts, self.config.num_samples)
        if last is None or count == 0:
            return np.zeros((0, self.config.horizon_steps + 1, 3)), np.zeros(0)
        order = np.empty(count, dtype=np.intp)
        # The compiled selection when its answer is unique, else numpy's (ties: ``heaviest_distinct``).
        if not heaviest_distinct(last.weights, order):
            order = heaviest(last.weights, count)
        states = np.empty((count, self.config.horizon_steps + 1, 3))
        logged_rollouts(state, last.controls, order, self.config.dt_s, states)
        return states, last.weights[order]


def heaviest(weights: np.ndarray, count: int) -> np.ndarray:
    """Indices of the ``count`` largest of ``(M,)`` weights, heaviest first (ties in index order).

    Partial selection, then an ordered sort of the few kept: O(M) instead of O(M log M).
    """
    kept = np.argpartition(-weights, count - 1)[:count]
    return kept[np.argsort(-weights[kept], kind="stable")]


def noise_generators(seed: int) -> tuple[np.random.Generator, ...]:
    """The ``NOISE_STREAMS`` generators of the sampling kernels, block ``c`` drawing from generator ``c``."""
    return tuple(np.random.Generator(np.random.SFC64(s)) for s in np.random.SeedSequence(seed).spawn(NOISE_STREAMS))


def philox_key(seed: int) -> np.ndarray:
    """The 64-bit Philox key of ``seed`` as two ``uint32`` words (read-only)."""
    key = np.random.SeedSequence(seed).generate_state(2, np.uint32)
    key.flags.writeable = False
    return key


def softmax_temperature(config: MPPIConfig, costs: np.ndarray) -> float:
    """The softmax temperature of one iteration (absolute, or relative to the cost spread)."""
    if not config.temperature_relative_to_cost_spread:
        return config.temperature
    finite = costs[np.isfinite(costs)]
    spread = float(np.median(finite) - np.min(finite)) if finite.size else 0.0
    # At least half the samples tie at the minimum (or none is finite): no spread to scale by,
    # so the configured temperature is used as it is.
    return config.temperature * spread if spread > 0.0 else config.temperature


def importance_step(
    config: MPPIConfig, costs: np.ndarray, controls: np.ndarray, weights_out: np.ndarray
) -> tuple[np.ndarray | None, float]:
    """Steps 3 and 4 of an iteration: the new ``(H, 2)`` nominal (smoothed and clipped if configured)
    and the effective sample size, or ``(None, 0)`` when no sample cost is finite.

    Args:
        costs: ``(M,)`` sample costs; controls: ``(H, 2, M)`` the samples; weights_out: ``(M,)`` written.
    """
    nominal = np.empty((controls.shape[0], 2))
    ess = importance_update(costs, controls, softmax_temperature(config, costs), weights_out, nominal)
    if ess == 0.0:
        return None, 0.0
    if config.control_smoothing_window:
        nominal = config.bounds.clip(smoothed(config, nominal))
    return nominal, ess


def smoothed(config: MPPIConfig, nominal: np.ndarray) -> np.ndarray:
    """The ``(H, 2)`` nominal through the configured Savitzky-Golay filter along the horizon."""
    # Imported on first use: scipy.signal (and the scipy.stats it loads) costs about 0.8 s of CPU per
    # process, and smoothing is off by default (every pool worker and CLI run would pay it for nothing).
    from scipy.signal import savgol_filter

    return savgol_filter(
        nominal, config.control_smoothing_window, config.control_smoothing_order, axis=0, mode="interp"
    )


def mode_importance_step(
    config: MPPIConfig,
    mode: PredictabilityMode,
    task: np.ndarray,
    kl: np.ndarray,
    controls: np.ndarray,
    weights_out: np.ndarray,
    closeness: float = 0.0,
    floor: float = 0.0,
) -> tuple[np.ndarray | None, float, float]:
    """``importance_step`` under a non-fixed predictability ``mode`` (every MPPI planner's one copy):
    from the task cost ``task`` ``(M,)`` and the KL ``kl`` ``(M,)`` (lambda = 1) of the same samples,
    the new nominal, the effective sample size and the lambda used (adaptive: lambda_t;
    lexicographic ``constrained``: lambda*; lexicographic ``ess`` / ``spread``: nan). ``weights_out``
    ``(M,)`` is written. The adaptive and the constrained rules measure the KL's effect on the weights
    with this planner's own temperature rule (``softmax_temperature``), and then take this planner's
    own importance step at their lambda (at lambda 0: the step of ``task`` alone). ``floor``: the plan
    call's ``conflict_floor`` (adaptive and ``constrained``: lambda is at least it; 0: the rule alone)."""

    def temperature_of(costs: np.ndarray) -> float:
        return softmax_temperature(config, costs)

    if mode.kind == "adaptive" or mode.lexicographic_rule == "constrained":
        if mode.kind == "adaptive":
            weight = adaptive_lambda(mode, task, kl, closeness, temperature_of, floor)
        else:
            weight = constrained_lambda(mode.slack, task, kl, temperature_of, saturation=mode.saturation)
            weight = max(weight, floor) if floor > 0.0 else weight
        costs = task + weight * kl if weight > 0 else task.copy()
        nominal, ess = importance_step(config, costs, controls, weights_out)
        return nominal, ess, weight
    weights_out[...] = lexicographic_weights(mode, task, kl, softmax_temperature(config, task))
    nominal, ess = weighted_step(config, weights_out, controls)
    return nominal, ess, float("nan")


def weighted_step(config: MPPIConfig, weights: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray | None, float]:
    """``importance_step`` for weights computed elsewhere (the lexicographic mode): the weighted
    mean of ``controls`` ``(H, 2, M)``, smoothed and clipped as configured, and the effective sample
    size; ``(None, 0)`` when every weight is 0."""
    squares = float(np.dot(weights, weights))
    if squares == 0.0:
        return None, 0.0
    nominal = np.einsum("hcm,m->hc", controls, weights)
    if config.control_smoothing_window:
        nominal = smoothed(config, nominal)
    return config.bounds.clip(nominal), 1.0 / squares


def read_only(values) -> np.ndarray:
    """A C-contiguous float64 read-only view (the caller's array keeps its own flags)."""
    array = np.ascontiguousarray(values, dtype=float).view()
    array.flags.writeable = False
    return array


def kernel_threads(count: int | None):
    """A context that runs the kernels on ``count`` threads (capped at numba's pool), then restores the
    setting; nothing to do when ``count`` is ``None`` or numba already runs that many (the planners'
    usual case, once per plan call: one check instead of setting the count and back, some 12 us)."""
    if count is None:
        return contextlib.nullcontext()
    count = min(count, numba.config.NUMBA_NUM_THREADS)
    if numba.get_num_threads() == count:
        return contextlib.nullcontext()
    return _threads_set_to(count)


@contextlib.contextmanager
def _threads_set_to(count: int):
    previous = numba.get_num_threads()
    numba.set_num_threads(count)
    try:
        yield
    finally:
        numba.set_num_threads(previous)


#: ``MPPIConfig`` fields a scenario's planner options may set (the rest come from the ``PlannerSpec``).
MPPI_OPTIONS: frozenset[str] = frozenset(MPPIConfig.__dataclass_fields__) - {"horizon_steps", "dt_s", "bounds", "seed"}


def check_mppi_options(options: dict[str, Any]) -> None:
    """Raise naming the unknown ones and listing ``MPPI_OPTIONS``."""
    unknown = sorted(set(options) - MPPI_OPTIONS)
    if unknown:
        raise ValueError(f"unknown MPPI option(s) {', '.join(unknown)}; valid: {', '.join(sorted(MPPI_OPTIONS))}")


def mppi_config(spec: PlannerSpec, **options: Any) -> MPPIConfig:
    """The ``MPPIConfig`` for ``spec`` with ``options`` (``MPPI_OPTIONS``) applied."""
    check_mppi_options(options)
    config = MPPIConfig(horizon_steps=spec.horizon_steps, dt_s=spec.dt_s, bounds=spec.bounds, seed=spec.seed)
    return replace(config, **options)


def make_mppi(spec: PlannerSpec, **options: Any) -> MPPIPlanner:
    """Entry-point factory: an MPPI planner for ``spec``; ``options`` are ``MPPIConfig`` fields."""
    return MPPIPlanner(mppi_config(spec, **options), spec.cost)
