"""Convex baseline: sequential convex programming with one QP per iteration (cvxpy + OSQP).

For a Gaussian prediction with fixed covariances the predictability term is exactly quadratic in
the planned positions, ``KL_i(p) = offset_i + 0.5 (p - mu_i)^T P_i (p - mu_i)``, and so is the
``weighted`` mixture KL. Everything else is made convex about a reference trajectory (the shifted
previous plan, then each accepted iterate). In position space every convexified term is a convex
*upper bound* of the exact term that touches it at the reference (a majoriser), so the model has the
exact value and gradient there:

- ``weighted`` KL: exact (quadratic);
- ``variational`` KL: ``-log sum_i w_i e^{-KL_i} <= sum_i r_i KL_i(p) + const`` with the
  responsibilities ``r_i`` of the modes at the reference position (Jensen; tight at the reference);
- goal distance ``s = sqrt(||p - g||^2 + delta^2) <= (||p - g||^2 + delta^2 + s_ref^2) / (2 s_ref)``,
  tight at the reference (the iteratively-reweighted least-squares bound);
- collision hinge ``max(0, r - ||p - c||)^2``: the clearance ``||p - c||`` is replaced by its
  tangent plane ``n^T (p - c)`` with ``n`` the unit vector from ``c`` to the reference position;
  since the clearance is convex the tangent under-estimates it, so the half-space constraint
  ``n^T (p - c) >= r - s`` with slack cost ``w s^2`` over-estimates the hinge.

The positions are then substituted through the unicycle linearised about the reference, and the
model in the controls gets the curvature that the linearisation leaves out
(``sum_k r_k . d^2 p_k / du^2`` with ``r_k`` the gradient in ``p_k``), shifted by the smallest multiple
of the identity that makes it convex, plus a proximal term ``rho ||u - u_ref||^2`` (strict convexity,
OSQP conditioning; zero at a fixed point). Each step is checked on the exact cost: a step that does
not lower it is rejected and retried in half the trust region; the iteration stops when the model
predicts no useful decrease.

A fixed point of the iteration is therefore a stationary point of the exact problem; with linear
dynamics and the ``weighted`` KL the problem is convex and that point is its optimum
(``tests/planners/test_planner_oracles.py`` checks it against IPOPT). The reported plan is the nonlinear rollout
of the QP's controls, costed by the numpy evaluator, and never costs more than the shifted previous
plan. The QP is written with ``cvxpy.Parameter`` only (DPP), so cvxpy compiles it once per number of
obstacles and re-solves it warm.

Predictability modes (issue 13, ``ConvexQPConfig.predictability``; ``pa_compare.costs.predictability_modes``):
``fixed`` is the programme above, unchanged. ``adaptive``: at every call lambda_t is chosen first, by
the gradient MPC's rule (the ``spread`` rule ``rho * IQR(J) / IQR(K) * (1 + conflict_gain *
closeness)`` over the same probe cloud around the warm start, ``probe_cloud_costs``), and the call is
then the fixed programme at lambda = lambda_t (lambda enters only the numeric parameters, so no QP is
recompiled). ``lexicographic`` is refused: per SCP iteration the epsilon-constraint ``min K`` s.t.
``J_model <= J*_model + slack`` is a convex QCQP (the convexified ``J`` is convex in the controls and
the weighted KL a convex quadratic), but it would be a second solver stage (a quadratic constraint,
not OSQP's QP) and it bounds the model about the reference, not the exact task cost
(docs/design.md, "Predictability modes").
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.linalg

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.types import Plan, PlanningProblem
from pa_compare.core.validation import check_integer, check_non_negative, check_positive, check_positive_int
from pa_compare.costs.predictability_modes import (
    FIXED,
    PROBE_SEED,
    PredictabilityMode,
    adaptive_lambda,
    conflict_closeness,
    probe_cloud_costs,
)
from pa_compare.costs.symbolic import check_closed_form_method
from pa_compare.costs.unicycle import (
    CostConfig,
    PredictabilityTables,
    check_problem_horizon,
    evaluate_cost_terms,
    total_cost,
)
from pa_compare.planning.interface import PlannerSpec
from planners.warm_start import config_for_spec, initial_guess

MIN_REFERENCE_DISTANCE_M = 1e-3  # floor of d_ref in the goal bound (its curvature is 1 / d_ref)


@dataclass(frozen=True)
class ConvexQPConfig:
    """Settings of the sequential convex programme.

    Attributes:
        horizon_steps, dt_s, bounds: as the scenario's ``PlannerSpec``.
        first_step_iterations: accepted QP iterations at the first call after ``reset`` (cold).
        iterations_per_step: accepted QP iterations at later calls (warm).
        max_rejections: per call, how many QP steps may be rejected (the exact cost did not fall);
            each rejection halves the trust region for the next try.
        convergence_tolerance: stop early once no control moves more than this between iterates.
        model_decrease_tolerance: stop once the convex model predicts a decrease below this fraction
            of the current cost (at least 1): the reference is then stationary to that tolerance.
        trust_region_speed, trust_region_turn_rate, trust_region_heading: half-widths of the box
            around the reference controls (m/s, rad/s) and headings (rad).
        proximal_weight: ``rho`` of the proximal term ``rho ||u - u_ref||^2`` on the controls.
        osqp_tolerance: OSQP's ``eps_abs`` and ``eps_rel``; solutions are polished.
        osqp_max_iterations: OSQP's iteration cap per QP.
        predictability: ``fixed`` (default: lambda is ``cost.predictability_weight``, the programme of
            before issue 13) or ``adaptive`` (lambda_t per call, the module docstring); not
            ``lexicographic``.
    """

    horizon_steps: int = 20
    dt_s: float = 0.2
    bounds: ControlBounds = ControlBounds()
    first_step_iterations: int = 15
    iterations_per_step: int = 1
    max_rejections: int = 4
    convergence_tolerance: float = 1e-6
    model_decrease_tolerance: float = 1e-5
    trust_region_speed: float = 0.5
    trust_region_turn_rate: float = 0.2
    trust_region_heading: float = 0.1
    proximal_weight: float = 0.05
    osqp_tolerance: float = 1e-4
    osqp_max_iterations: int = 10_000
    predictability: PredictabilityMode = FIXED

    def __post_init__(self) -> None:
        if not isinstance(self.predictability, PredictabilityMode):
            raise ValueError(f"predictability: expected a PredictabilityMode, got {self.predictability!r}")
        if self.predictability.kind == "lexicographic":
            raise ValueError(
                "predictability: the convex QP has no lexicographic mode (its epsilon-constraint is a QCQP, "
                "not a QP; docs/design.md); use fixed or adaptive, or mppi / casadi_mpc"
            )
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)
        check_positive_int("first_step_iterations", self.first_step_iterations)
        check_positive_int("iterations_per_step", self.iterations_per_step)
        check_integer("max_rejections", self.max_rejections, 0)
        check_non_negative("convergence_tolerance", self.convergence_tolerance)
        check_non_negative("model_decrease_tolerance", self.model_decrease_tolerance)
        for name in ("trust_region_speed", "trust_region_turn_rate", "trust_region_heading", "proximal_weight"):
            check_positive(name, getattr(self, name))
        check_positive("osqp_tolerance", self.osqp_tolerance)
        check_positive_int("osqp_max_iterations", self.osqp_max_iterations)


class _QP:
    """The parametrised QP for one number of obstacles ``O`` (built and compiled once).

    Condensed: the only decision variables are the control deviations ``du = u - u_ref``, stacked
    ``[dv_0..dv_{H-1}, domega_0..domega_{H-1}]``, and the collision slacks. The linearised positions
    ``p = p_ref + G du`` are substituted, so OSQP sees a small dense QP instead of a long chain of
    dynamics equalities (on which ADMM needed thousands of iterations).
    """

    def __init__(self, obstacles: int, config: ConvexQPConfig, cost: CostConfig) -> None:
        horizon = config.horizon_steps
        size = 2 * horizon
        self.obstacles = obstacles
        self.deviation = cp.Variable(size, name="du")
        self.parameters = p = {
            "cost_root": cp.Parameter((size, size), name="cost_root"),  # L^T with H_u = L L^T
            "cost_offset": cp.Parameter(size, name="cost_offset"),
            "lower": cp.Parameter(size, name="lower"),  # bounds - u_ref
            "upper": cp.Parameter(size, name="upper"),
            # The trust region's half-widths, halved after a rejected step (``trust_scale``).
            "control_trust": cp.Parameter(size, nonneg=True, name="control_trust"),
            "heading_trust": cp.Parameter(horizon, nonneg=True, name="heading_trust"),
        }
        self.control_trust = np.concatenate(
            (np.full(horizon, config.trust_region_speed), np.full(horizon, config.trust_region_turn_rate))
        )
        self.heading_trust = np.full(horizon, config.trust_region_heading)
        turn = self.deviation[horizon:]
        constraints = [
            self.deviation >= p["lower"],
            self.deviation <= p["upper"],
            cp.abs(self.deviation) <= p["control_trust"],
            # heading deviation at steps 1..H: dt * cumulative sum of the turn-rate deviations
            cp.abs(config.dt_s * np.tril(np.ones((horizon, horizon))) @ turn) <= p["heading_trust"],
        ]
        objective = 0.5 * cp.sum_squares(p["cost_root"] @ self.deviation + p["cost_offset"])
        if obstacles:
            p["clearance_rows"] = cp.Parameter((horizon * obstacles, size), name="clearance_rows")
            p["clearance_needed"] = cp.Parameter(horizon * obstacles, name="clearance_needed")
            self.slack = cp.Variable(horizon * obstacles, nonneg=True, name="slack")
            constraints.append(p["clearance_rows"] @ self.deviation >= p["clearance_needed"] - self.slack)
            objective += cost.collision_weight * cp.sum_squares(self.slack)
        self.problem = cp.Problem(cp.Minimize(objective), constraints)
        assert self.problem.is_dpp(), "the QP must be DPP so that cvxpy compiles it once"

    def model_at_reference(self, collision_weight: float) -> float:
        """The QP's objective at ``du = 0`` (with the least slack there), from the current parameters."""
        value = 0.5 * float(np.sum(self.parameters["cost_offset"].value ** 2))
        if self.obstacles:
            value += collision_weight * float(np.sum(np.maximum(self.parameters["clearance_needed"].value, 0.0) ** 2))
        return value

    def controls(self, reference: np.ndarray) -> np.ndarray:
        horizon = reference.shape[0]
        return reference + np.stack((self.deviation.value[:horizon], self.deviation.value[horizon:]), axis=-1)


@dataclass
class ConvexQPPlanner:
    """Sequential convex programming planner; ``plan`` returns a ``Plan`` and advances the warm start."""

    config: ConvexQPConfig
    cost: CostConfig
    _qps: dict[int, _QP] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self._mode = self.config.predictability
        #: the predictability weight of the last plan (adaptive: lambda_t).
        self.predictability_lambda = float(self.cost.predictability_weight)
        self._check_cost()
        self.reset()

    def _check_cost(self) -> None:
        """Validate the cost and drop QPs compiled for another one (the collision weight is baked in)."""
        # adaptive: the KL at lambda = 1 (K), the mode weighting it per call.
        self._mode_cost = self.cost if self._mode.is_fixed else replace(self.cost, predictability_weight=1.0)
        if self._mode_cost.predictability_weight > 0:
            check_closed_form_method(self.cost.kl_method)
        if self.cost.stage_terms:
            names = ", ".join(term.name for term in self.cost.stage_terms)
            raise ValueError(
                f"stage_terms: the convex QP has no convex model of the extra stage terms ({names}); "
                "use mppi or casadi_mpc"
            )
        self._qps.clear()
        self._qp_cost = self.cost

    def reset(self) -> None:
        self._previous_controls: np.ndarray | None = None
        self._probe_rng = np.random.default_rng(PROBE_SEED)

    def plan(self, problem: PlanningProblem) -> Plan:
        started = time.perf_counter()
        config = self.config
        check_problem_horizon(problem, config.horizon_steps)
        if self.cost is not self._qp_cost:
            self._check_cost()
        qp = self._qp(0 if problem.obstacles is None else int(problem.obstacles.radii.size))
        iterations = config.first_step_iterations if self._previous_controls is None else config.iterations_per_step
        controls = self._guess_controls()
        cost = self.cost
        if not self._mode.is_fixed:  # adaptive: this call is the fixed programme at lambda_t
            self.predictability_lambda = self._adaptive_lambda(problem, controls)
            cost = replace(self._mode_cost, predictability_weight=self.predictability_lambda)
        tables = self._tables(problem, cost)
        best_cost = self._true_cost(problem, controls, tables, cost)
        status, accepted, rejected, trust_scale = "ok", 0, 0, 1.0
        while accepted < iterations:
            candidate, solve_status, predicted_decrease = self._solve(qp, problem, controls, tables, trust_scale, cost)
            if candidate is None:
                if accepted == 0:  # nothing improved: report it; the shifted previous plan is executed
                    status = solve_status
                break
            if predicted_decrease <= config.model_decrease_tolerance * max(1.0, abs(best_cost)):
                # The convex model sees no useful descent. Near a stationary point its predictions
                # are below the error of the linearised dynamics (second order in the heading
                # change), and the exact cost would reject step after step.
                break
            candidate_cost = self._true_cost(problem, candidate, tables, cost)
            step = np.max(np.abs(candidate - controls))
            if candidate_cost < best_cost or not np.isfinite(best_cost):
                controls, best_cost = candidate, candidate_cost
                accepted += 1
                trust_scale = 1.0
                if step <= config.convergence_tolerance:
                    break
            else:
                # The linearisation was wrong over this step: retry in half the trust region, so the
                # same rejected QP is never solved twice.
                rejected += 1
                trust_scale *= 0.5
                if rejected > config.max_rejections:
                    break
        states = unicycle_rollout(problem.state, controls, config.dt_s)
        breakdown = evaluate_cost_terms(states, controls, problem, cost, tables=tables)
        self._previous_controls = controls
        return Plan(
            states=states,
            controls=controls,
            cost_breakdown={name: float(value) for name, value in breakdown.items()},
            solve_time_s=time.perf_counter() - started,
            status=status,
            # A gradient planner samples nothing: no rollouts, shaped (0, H + 1, 3) like a sampler's.
            rollouts=np.zeros((0, states.shape[0], states.shape[1])),
            rollout_weights=np.zeros(0),
        )

    def _solve(
        self,
        qp: _QP,
        problem: PlanningProblem,
        reference: np.ndarray,
        tables: PredictabilityTables | None,
        trust_scale: float,
        cost: CostConfig,
    ):
        """One QP about ``reference`` controls, for ``cost`` (``self.cost``, or adaptive's at lambda_t).

        Returns ``(controls, "ok", predicted_decrease)`` (the model's value at ``du = 0`` minus at the
        solution, >= 0) or ``(None, "failed: ...", 0.0)``.
        """
        self._set_parameters(qp, problem, reference, tables, cost)
        qp.parameters["control_trust"].value = trust_scale * qp.control_trust
        qp.parameters["heading_trust"].value = trust_scale * qp.heading_trust
        try:
            with warnings.catch_warnings():
                # cvxpy warns on OSQP's "optimal_inaccurate"; the status below decides what it means.
                warnings.simplefilter("ignore", UserWarning)
                qp.problem.solve(
                    solver=cp.OSQP,
                    # A retry changes only the trust region, i.e. only OSQP's upper bounds; OSQP 1.1
                    # rejects such an update ("Problem data validation") and would silently re-solve
                    # the old QP, so a retry sets OSQP up afresh.
                    warm_start=trust_scale == 1.0,
                    eps_abs=self.config.osqp_tolerance,
                    eps_rel=self.config.osqp_tolerance,
                    max_iter=self.config.osqp_max_iterations,
                    polishing=True,
                )
        except cp.error.SolverError as error:
            return None, f"failed: {error}".splitlines()[0], 0.0
        if qp.problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return None, f"failed: OSQP {qp.problem.status}", 0.0
        predicted_decrease = qp.model_at_reference(cost.collision_weight) - float(qp.problem.value)
        return self.config.bounds.clip(qp.controls(reference)), "ok", predicted_decrease

    def _set_parameters(
        self, qp: _QP, problem: PlanningProblem, reference: np.ndarray, tables, cost: CostConfig | None = None
    ) -> None:
        config, cost = self.config, self.cost if cost is None else cost
        horizon = config.horizon_steps
        states = unicycle_rollout(problem.state, reference, config.dt_s)
        positions = states[1:, :2]
        jacobian = _position_jacobian(states, reference, config.dt_s)  # (H, 2, 2H)
        hessians, gradients = self._position_quadratics(problem, positions, tables, cost)
        # The model in du: 0.5 du^T H_u du + g_u^T du (+ const).
        position_gradient = np.einsum("hij,hj->hi", hessians, positions) + gradients
        effort = np.repeat(np.asarray(cost.control_effort_weights, float), horizon)
        hessian_u = np.einsum("hia,hij,hjb->ab", jacobian, hessians, jacobian)
        hessian_u += _dynamics_curvature(states, reference, position_gradient, config.dt_s)
        hessian_u[np.diag_indices(2 * horizon)] += 2.0 * effort + 2.0 * config.proximal_weight
        gradient_u = np.einsum("hia,hi->a", jacobian, position_gradient) + 2.0 * effort * reference.T.ravel()
        root = _convexified_cholesky(hessian_u)  # H_u = L L^T; 0.5 ||L^T du + L^-1 g||^2 = model + const
        p = qp.parameters
        p["cost_root"].value = root.T
        p["cost_offset"].value = scipy.linalg.solve_triangular(root, gradient_u, lower=True)
        low = np.repeat(np.asarray(config.bounds.low, float), horizon)
        high = np.repeat(np.asarray(config.bounds.high, float), horizon)
        p["lower"].value = low - reference.T.ravel()
        p["upper"].value = high - reference.T.ravel()
        if qp.obstacles:
            centres = problem.obstacles.centres[:horizon]  # (H, O, 2)
            away = positions[:, None, :] - centres
            distance = np.linalg.norm(away, axis=-1)
            normals = away / np.maximum(distance, MIN_REFERENCE_DISTANCE_M)[..., None]
            normals[distance < MIN_REFERENCE_DISTANCE_M] = (1.0, 0.0)  # any unit vector will do
            # n^T (p_ref + G du - c) >= r - s
            p["clearance_rows"].value = np.einsum("hoi,hia->hoa", normals, jacobian).reshape(-1, 2 * horizon)
            p["clearance_needed"].value = (problem.obstacles.radii - np.sum(normals * away, axis=-1)).ravel()

    def _position_quadratics(
        self, problem: PlanningProblem, positions: np.ndarray, tables, cost: CostConfig | None = None
    ):
        """The convex model of the position terms of ``cost`` (default ``self.cost``) about
        ``positions`` ``(H, 2)``.

        Returns per step ``(H, 2, 2)`` Hessians ``Q_k`` and ``(H, 2)`` linear terms ``q_k`` of
        ``0.5 p^T Q_k p + q_k^T p``.
        """
        cost = self.cost if cost is None else cost
        horizon = positions.shape[0]
        hessians = np.zeros((horizon, 2, 2))
        gradients = np.zeros((horizon, 2))
        if cost.goal_weight > 0:
            # sqrt(d^2 + delta^2) <= (d^2 + delta^2 + s_ref^2) / (2 s_ref), s_ref = sqrt(d_ref^2 + delta^2)
            squared = np.sum((positions - problem.goal) ** 2, axis=-1) + cost.goal_smoothing_m**2
            distance = np.maximum(np.sqrt(squared), MIN_REFERENCE_DISTANCE_M)
            curvature = cost.goal_weight / distance  # of (w / 2 s_ref) ||p - g||^2
            hessians += curvature[:, None, None] * np.eye(2)
            gradients -= curvature[:, None] * problem.goal
        if tables is not None:
            mode_weights = tables.weights
            if cost.kl_method == "variational":
                # Responsibilities of the modes at the reference (the Jensen bound's weights).
                offsets = positions[:, None] - tables.means
                mode_kls = tables.offsets + 0.5 * np.einsum("hgi,hgij,hgj->hg", offsets, tables.precisions, offsets)
                with np.errstate(divide="ignore"):
                    log_terms = np.log(mode_weights) - mode_kls
                log_terms -= log_terms.max(axis=-1, keepdims=True)
                mode_weights = np.exp(log_terms) / np.exp(log_terms).sum(axis=-1, keepdims=True)
            scaled = (tables.step_weights[:, None] * mode_weights)[..., None, None] * tables.precisions  # (H, G, 2, 2)
            hessians += scaled.sum(axis=1)
            gradients -= np.einsum("hgij,hgj->hi", scaled, tables.means)
        return hessians, gradients

    def _tables(self, problem: PlanningProblem, cost: CostConfig) -> PredictabilityTables | None:
        if problem.ego_prediction is None or cost.predictability_weight == 0:
            return None
        return PredictabilityTables.build(problem.ego_prediction, cost, self.config.horizon_steps)

    def _true_cost(self, problem: PlanningProblem, controls: np.ndarray, tables, cost: CostConfig) -> float:
        states = unicycle_rollout(problem.state, controls, self.config.dt_s)
        return float(total_cost(evaluate_cost_terms(states, controls, problem, cost, tables=tables)))

    def _adaptive_lambda(self, problem: PlanningProblem, guess: np.ndarray) -> float:
        """lambda_t by the spread rule over the probe cloud around ``guess`` (as the gradient MPC's):
        0 without a prediction."""
        if problem.ego_prediction is None:
            return 0.0
        config = self.config
        task, kl = probe_cloud_costs(problem, guess, self._mode_cost, config.bounds, config.dt_s, self._probe_rng)
        closeness = 0.0
        if problem.obstacles is not None:
            positions = unicycle_rollout(problem.state, guess, config.dt_s)[1:, :2]
            closeness = conflict_closeness(positions, problem.obstacles.centres, problem.obstacles.radii)
        return adaptive_lambda(replace(self._mode, adaptive_rule="spread"), task, kl, closeness)

    def _guess_controls(self) -> np.ndarray:
        return initial_guess(self._previous_controls, self.config.bounds, self.config.horizon_steps)

    def _qp(self, obstacles: int) -> _QP:
        if obstacles not in self._qps:
            self._qps[obstacles] = _QP(obstacles, self.config, self.cost)
        return self._qps[obstacles]


def _dynamics_curvature(
    states: np.ndarray, controls: np.ndarray, position_gradient: np.ndarray, dt_s: float
) -> np.ndarray:
    """``(2H, 2H)``: ``sum_k r_k . d^2 p_k / du^2``, the curvature the linearised dynamics leave out.

    ``r_k`` ``(H, 2)`` is the cost's gradient in ``p_k`` at the reference. Position ``p_k`` moves with
    ``v_j (cos th_j, sin th_j) dt`` for ``j < k``, so its only second derivatives are
    ``d^2 p / dv_j dth_j = dt (-sin th_j, cos th_j)`` and ``d^2 p / dth_j^2 = -dt v_j (cos th_j, sin th_j)``;
    with ``th = th_0 + T omega`` they map to ``[[0, diag(a) T], [T^T diag(a), T^T diag(b) T]]``.
    Without it the model misses how turning bends the path, and near a stationary point it predicts
    descents that the exact cost refuses.
    """
    horizon = controls.shape[0]
    headings, speeds = states[:-1, 2], controls[:, 0]
    # later[j] = sum of r_k over the positions p_{j+1}..p_H that the heading of step j moves
    later = np.cumsum(position_gradient[::-1], axis=0)[::-1]
    cos, sin = np.cos(headings), np.sin(headings)
    mixed = dt_s * (-later[:, 0] * sin + later[:, 1] * cos)  # a_j
    heading = -dt_s * speeds * (later[:, 0] * cos + later[:, 1] * sin)  # b_j
    heading_from_turn = dt_s * np.tril(np.ones((horizon, horizon)), -1)
    curvature = np.zeros((2 * horizon, 2 * horizon))
    curvature[:horizon, horizon:] = mixed[:, None] * heading_from_turn
    curvature[horizon:, :horizon] = curvature[:horizon, horizon:].T
    curvature[horizon:, horizon:] = heading_from_turn.T @ (heading[:, None] * heading_from_turn)
    return curvature


def _convexified_cholesky(hessian: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of ``hessian + tau I`` with the smallest ``tau`` in ``{0, 1e-6 s, 1e-5 s, ...}``
    (``s`` the largest diagonal entry) that is positive definite.

    The dynamics' curvature can make the second-order model indefinite; shifting it by a multiple
    of the identity is the classic cheap convexification (an eigenvalue decomposition cost up to
    4 ms on a busy 2-core machine, against microseconds for a few Cholesky attempts).
    """
    scale = max(float(np.max(np.abs(np.diag(hessian)))), 1e-12)
    shift = 0.0
    while True:
        try:
            return np.linalg.cholesky(hessian + shift * np.eye(hessian.shape[0]))
        except np.linalg.LinAlgError:
            shift = 1e-6 * scale if shift == 0.0 else 10.0 * shift


def _position_jacobian(states: np.ndarray, controls: np.ndarray, dt_s: float) -> np.ndarray:
    """``(H, 2, 2H)``: d p_k / d du of the unicycle linearised about ``states`` ``(H + 1, 3)``, ``controls`` ``(H, 2)``.

    ``dp_{k+1} = dp_k + dt [cos th_k dv_k - v_k sin th_k dth_k, sin th_k dv_k + v_k cos th_k dth_k]`` and
    ``dth_k = dt sum_{i<k} domega_i``; columns are ``[dv_0..dv_{H-1}, domega_0..domega_{H-1}]``.
    """
    horizon = controls.shape[0]
    headings, speeds = states[:-1, 2], controls[:, 0]
    cos, sin = np.cos(headings), np.sin(headings)
    reach = np.tril(np.ones((horizon, horizon)))  # reach[k, j] = 1 if control j moves p_{k+1}
    heading_from_turn = dt_s * np.tril(np.ones((horizon, horizon)), -1)  # dth_j / domega_i
    jacobian = np.empty((horizon, 2, 2 * horizon))
    jacobian[:, 0, :horizon] = dt_s * reach * cos
    jacobian[:, 1, :horizon] = dt_s * reach * sin
    jacobian[:, 0, horizon:] = -dt_s * (reach * (speeds * sin)) @ heading_from_turn
    jacobian[:, 1, horizon:] = dt_s * (reach * (speeds * cos)) @ heading_from_turn
    return jacobian


def make_convex_qp(spec: PlannerSpec, **options: Any) -> ConvexQPPlanner:
    """Entry-point factory: options are ``ConvexQPConfig`` fields (unknown ones raise)."""
    return ConvexQPPlanner(config_for_spec(ConvexQPConfig, spec, "convex_qp", **options), spec.cost)
