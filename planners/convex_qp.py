"""Convex baseline: sequential convex programming with one QP per iteration (cvxpy + OSQP).

For a Gaussian prediction with fixed covariances the predictability term is exactly quadratic in
the planned positions, ``KL_i(p) = offset_i + 0.5 (p - mu_i)^T P_i (p - mu_i)``, and so is the
``weighted`` mixture KL. Everything else is made convex about a reference trajectory (the shifted
previous plan, then each iterate), and every convexified term is a convex *upper bound* of the exact
term that touches it at the reference (a majoriser), so each QP improves a model that is exact where
it matters:

- dynamics: the unicycle linearised about the reference states and controls (exact when the
  heading stays at the reference heading; bounded by a trust region on heading and controls);
- ``weighted`` KL: exact (quadratic);
- ``variational`` KL: ``-log sum_i w_i e^{-KL_i} <= sum_i r_i KL_i(p) + const`` with the
  responsibilities ``r_i`` of the modes at the reference position (Jensen; tight at the reference);
- goal distance ``s = sqrt(||p - g||^2 + delta^2) <= (||p - g||^2 + delta^2 + s_ref^2) / (2 s_ref)``,
  tight at the reference (the iteratively-reweighted least-squares bound);
- collision hinge ``max(0, r - ||p - c||)^2``: the clearance ``||p - c||`` is replaced by its
  tangent plane ``n^T (p - c)`` with ``n`` the unit vector from ``c`` to the reference position;
  since the clearance is convex the tangent under-estimates it, so the half-space constraint
  ``n^T (p - c) >= r - s`` with slack cost ``w s^2`` over-estimates the hinge;
- a proximal term ``rho ||u - u_ref||^2`` keeps each QP strictly convex (and well conditioned for
  OSQP); it vanishes at a fixed point.

A fixed point of the iteration is therefore a stationary point of the exact problem; with linear
dynamics and the ``weighted`` KL the problem is convex and that point is its optimum
(``tests/test_planner_oracles.py`` checks it against IPOPT). The reported plan is the nonlinear rollout
of the QP's controls, costed by the numpy evaluator. The QP is written with ``cvxpy.Parameter`` only
(DPP), so cvxpy compiles it once per number of obstacles and re-solves it warm.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.linalg

from pa_compare.costs import CostConfig, PredictabilityTables, check_problem_horizon, evaluate_cost_terms, total_cost
from pa_compare.dynamics import ControlBounds, unicycle_rollout
from pa_compare.planning import PlannerSpec
from pa_compare.symbolic_costs import check_closed_form_method
from pa_compare.types import Plan, PlanningProblem
from pa_compare.validation import check_non_negative, check_positive, check_positive_int
from planners.warm_start import config_for_spec, initial_guess

MIN_REFERENCE_DISTANCE_M = 1e-3  # floor of d_ref in the goal bound (its curvature is 1 / d_ref)


@dataclass(frozen=True)
class ConvexQPConfig:
    """Settings of the sequential convex programme.

    Attributes:
        horizon_steps, dt_s, bounds: as the scenario's ``PlannerSpec``.
        first_step_iterations: QP iterations at the first call after ``reset`` (cold).
        iterations_per_step: QP iterations at later calls (warm).
        convergence_tolerance: stop early once no control moves more than this between iterates.
        trust_region_speed, trust_region_turn_rate, trust_region_heading: half-widths of the box
            around the reference controls (m/s, rad/s) and headings (rad).
        proximal_weight: ``rho`` of the proximal term ``rho ||u - u_ref||^2`` on the controls.
        osqp_tolerance: OSQP's ``eps_abs`` and ``eps_rel``; solutions are polished.
        osqp_max_iterations: OSQP's iteration cap per QP.
    """

    horizon_steps: int = 20
    dt_s: float = 0.2
    bounds: ControlBounds = ControlBounds()
    first_step_iterations: int = 15
    iterations_per_step: int = 1
    convergence_tolerance: float = 1e-6
    trust_region_speed: float = 0.5
    trust_region_turn_rate: float = 0.2
    trust_region_heading: float = 0.1
    proximal_weight: float = 0.05
    osqp_tolerance: float = 1e-4
    osqp_max_iterations: int = 10_000

    def __post_init__(self) -> None:
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)
        check_positive_int("first_step_iterations", self.first_step_iterations)
        check_positive_int("iterations_per_step", self.iterations_per_step)
        check_non_negative("convergence_tolerance", self.convergence_tolerance)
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
        }
        trust = np.concatenate(
            (np.full(horizon, config.trust_region_speed), np.full(horizon, config.trust_region_turn_rate))
        )
        turn = self.deviation[horizon:]
        constraints = [
            self.deviation >= p["lower"],
            self.deviation <= p["upper"],
            cp.abs(self.deviation) <= trust,
            # heading deviation at steps 1..H: dt * cumulative sum of the turn-rate deviations
            cp.abs(config.dt_s * np.tril(np.ones((horizon, horizon))) @ turn) <= config.trust_region_heading,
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
        if self.cost.predictability_weight > 0:
            check_closed_form_method(self.cost.kl_method)
        if self.cost.stage_terms:
            names = ", ".join(term.name for term in self.cost.stage_terms)
            raise ValueError(
                f"stage_terms: the convex QP has no convex model of the extra stage terms ({names}); "
                "use mppi or casadi_mpc"
            )
        self.reset()

    def reset(self) -> None:
        self._previous_controls: np.ndarray | None = None

    def plan(self, problem: PlanningProblem) -> Plan:
        started = time.perf_counter()
        config = self.config
        check_problem_horizon(problem, config.horizon_steps)
        tables = self._tables(problem)
        qp = self._qp(0 if problem.obstacles is None else int(problem.obstacles.radii.size))
        iterations = config.first_step_iterations if self._previous_controls is None else config.iterations_per_step
        controls = self._guess_controls()
        best_cost = self._true_cost(problem, controls, tables)
        status = "ok"
        for _ in range(iterations):
            candidate, status = self._solve(qp, problem, controls, tables)
            if candidate is None:
                break
            candidate_cost = self._true_cost(problem, candidate, tables)
            step = np.max(np.abs(candidate - controls))
            if candidate_cost <= best_cost or not np.isfinite(best_cost):
                controls, best_cost = candidate, candidate_cost
            if step <= config.convergence_tolerance:
                break
        states = unicycle_rollout(problem.state, controls, config.dt_s)
        breakdown = evaluate_cost_terms(states, controls, problem, self.cost, tables=tables)
        self._previous_controls = controls
        return Plan(
            states=states,
            controls=controls,
            cost_breakdown={name: float(value) for name, value in breakdown.items()},
            solve_time_s=time.perf_counter() - started,
            status=status,
        )

    def _solve(self, qp: _QP, problem: PlanningProblem, reference: np.ndarray, tables: PredictabilityTables | None):
        """One QP about ``reference`` controls: ``(controls, "ok")`` or ``(None, "failed: ...")``."""
        self._set_parameters(qp, problem, reference, tables)
        try:
            with warnings.catch_warnings():
                # cvxpy warns on OSQP's "optimal_inaccurate"; the status below decides what it means.
                warnings.simplefilter("ignore", UserWarning)
                qp.problem.solve(
                    solver=cp.OSQP,
                    warm_start=True,
                    eps_abs=self.config.osqp_tolerance,
                    eps_rel=self.config.osqp_tolerance,
                    max_iter=self.config.osqp_max_iterations,
                    polishing=True,
                )
        except cp.error.SolverError as error:
            return None, f"failed: {error}".splitlines()[0]
        if qp.problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return None, f"failed: OSQP {qp.problem.status}"
        return self.config.bounds.clip(qp.controls(reference)), "ok"

    def _set_parameters(self, qp: _QP, problem: PlanningProblem, reference: np.ndarray, tables) -> None:
        config, cost = self.config, self.cost
        horizon = config.horizon_steps
        states = unicycle_rollout(problem.state, reference, config.dt_s)
        positions = states[1:, :2]
        jacobian = _position_jacobian(states, reference, config.dt_s)  # (H, 2, 2H)
        hessians, gradients = self._position_quadratics(problem, positions, tables)
        # The model in du: 0.5 du^T H_u du + g_u^T du (+ const).
        position_gradient = np.einsum("hij,hj->hi", hessians, positions) + gradients
        effort = np.repeat(np.asarray(cost.control_effort_weights, float), horizon)
        hessian_u = np.einsum("hia,hij,hjb->ab", jacobian, hessians, jacobian)
        hessian_u[np.diag_indices(2 * horizon)] += 2.0 * effort + 2.0 * config.proximal_weight
        gradient_u = np.einsum("hia,hi->a", jacobian, position_gradient) + 2.0 * effort * reference.T.ravel()
        root = np.linalg.cholesky(hessian_u)  # H_u = L L^T; 0.5 ||L^T du + L^-1 g||^2 = model + const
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

    def _position_quadratics(self, problem: PlanningProblem, positions: np.ndarray, tables):
        """The convex model of the position terms about ``positions`` ``(H, 2)``.

        Returns per step ``(H, 2, 2)`` Hessians ``Q_k`` and ``(H, 2)`` linear terms ``q_k`` of
        ``0.5 p^T Q_k p + q_k^T p``.
        """
        cost = self.cost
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

    def _tables(self, problem: PlanningProblem) -> PredictabilityTables | None:
        if problem.ego_prediction is None or self.cost.predictability_weight == 0:
            return None
        return PredictabilityTables.build(problem.ego_prediction, self.cost, self.config.horizon_steps)

    def _true_cost(self, problem: PlanningProblem, controls: np.ndarray, tables) -> float:
        states = unicycle_rollout(problem.state, controls, self.config.dt_s)
        return float(total_cost(evaluate_cost_terms(states, controls, problem, self.cost, tables=tables)))

    def _guess_controls(self) -> np.ndarray:
        return initial_guess(self._previous_controls, self.config.bounds, self.config.horizon_steps)

    def _qp(self, obstacles: int) -> _QP:
        if obstacles not in self._qps:
            self._qps[obstacles] = _QP(obstacles, self.config, self.cost)
        return self._qps[obstacles]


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
