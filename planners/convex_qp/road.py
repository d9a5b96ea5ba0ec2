"""Convex baseline on roads: sequential convex programming, one OSQP QP per iteration.

Registered as ``convex_qp`` for ``bicycle_road`` (docs/design.md, "Gradient and convex planners on
roads"). Each iteration linearises about a reference control sequence ``u_ref`` (the shifted
previous plan, then each accepted iterate), made clip-consistent (its unclipped rollout is its
clipped one) so that speed and steering angle are linear in the controls. The QP's variables are
the control deviations ``du`` (``[da_0..da_{H-1}, dr_0..dr_{H-1}]``) and slacks; the states are
``z_k = z_ref_k + S_k du`` with ``S_k`` the Jacobian of the bicycle rollout (exact for speed and
steering, first order for position and yaw). In the positions ``p_k`` every term is modelled on the
per-step Frenet segment of the reference (``pa_compare.costs.road_symbolic``):

- progress ``-w (s_H - s_0)``: linear, exact on the segment;
- lateral ``w d_k^2``: ``d`` is linear on the segment, so the term is exactly quadratic;
- speed, effort: exactly quadratic in ``du``;
- boundary: soft linear constraints ``d_k + w/2 - room_left(s_k) <= sigma_k``, ``sigma_k >= 0``
  (and the right side) with cost ``boundary_weight sigma^2``: the squared hinge, exactly, on the segment;
- predictability: the Gaussian KL is exactly quadratic in ``p_k``;
- collision (the Gaussian contact kernel, not convex): its gradient at the reference plus the
  positive-semidefinite part of its Hessian in the ego circle centre, for the circle pair that attains
  the ``max`` at the reference (a convex second-order model, Gauss-Newton in the heading); and, as
  hard-ish constraints, half-planes: per step and other vehicle, for the closest (ego circle ``e_a``,
  predicted circle centre ``mu_b``) pair at the reference, ``n^T (e_a - mu_b) >= r_a + r_b - sigma``,
  ``sigma >= 0``, cost ``clearance_weight sigma^2``, with ``n`` the unit vector from ``mu_b`` to ``e_a``
  at the reference (the tangent of the convex clearance, so the half-plane is a conservative
  linearisation of ``|e_a - mu_b| >= r_a + r_b``). They bite only where footprint circles overlap a
  predicted circle's centre region (``r_a + r_b`` = 2.3 m for the default car), where the kernel
  already costs about 20 per step; the merit function therefore adds the exact squared clearance
  hinge ``clearance_weight max(0, r_a + r_b - min_ab |e_a - mu_b|)^2``, whose linearisation they are.

A proximal term ``rho ||du||^2`` and a box trust region on ``du`` (halved after a rejected step)
make each QP strictly convex and keep the linearisation honest. A step is accepted when it lowers
the exact merit (the numpy road cost plus the clearance hinge) of the nonlinear (clipped) rollout;
the iteration stops after ``iterations_per_step`` accepted steps (``first_step_iterations`` after
``reset``), when no control moves more than ``convergence_tolerance``, or when the model predicts no
useful decrease. The plan never costs more (in the merit) than the shifted previous plan. On a
straight lane without conflicts the linearisation of the straight-driving reference is exact in
everything but the heading (zero at steering 0), and the fixed point is the NLP's optimum (``tests/planners/test_road_gradient.py``).

The QP is set up once per problem structure (other vehicles, circles) with a fixed sparsity pattern
and updated in place (``osqp`` directly, no modelling layer per solve). A QP that OSQP does not
solve at the first iteration of a call is a failed step: reported in ``Plan.status``, the shifted
previous plan is executed and the closed loop goes on (a later iteration's failure keeps the plan
accepted so far).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sparse

from pa_compare.compiled.rollouts import bicycle_rollout
from pa_compare.core.dynamics import BicycleParameters, ControlBounds
from pa_compare.core.horizon import shift_one_step
from pa_compare.core.types import Plan
from pa_compare.core.validation import check_integer, check_non_negative, check_positive, check_positive_int
from pa_compare.costs.road import RoadCostConfig, RoadCostTables, RoadPlanningProblem, road_cost_terms
from pa_compare.costs.road_symbolic import frenet_segments
from pa_compare.planning.interface import RoadPlannerSpec
from planners.casadi_mpc.road import clip_consistent, road_spec_config

MIN_DISTANCE_M = 1e-6


@dataclass(frozen=True)
class RoadConvexQPConfig:
    """Settings of the road sequential convex programme.

    Attributes:
        horizon_steps, dt_s, bounds, vehicle: as the scenario's ``RoadPlannerSpec``.
        first_step_iterations, iterations_per_step: accepted QP steps per call (after ``reset`` / later).
        max_rejections: rejected steps per call before giving up (each halves the trust region).
        convergence_tolerance: stop once no control moves more than this.
        model_decrease_tolerance: stop once the model predicts a decrease below this fraction of the merit (>= 1).
        trust_region_acceleration, trust_region_steer_rate: half-widths of the box on ``du``.
        proximal_weight: ``rho`` of ``rho ||du||^2``.
        clearance_weight: weight of the half-plane slacks and of the clearance hinge in the merit
            (``None``: the cost's ``collision_weight``).
        osqp_tolerance, osqp_max_iterations: OSQP's ``eps_abs = eps_rel`` and iteration cap.
        osqp_polishing: polish OSQP's solutions (an extra active-set solve; off: the exact-merit test
            guards each step, and OSQP prints a line whenever polishing finds nothing to do).
    """

    horizon_steps: int = 20
    dt_s: float = 0.1
    bounds: ControlBounds = BicycleParameters().control_bounds
    vehicle: BicycleParameters = BicycleParameters()
    first_step_iterations: int = 15
    iterations_per_step: int = 1
    max_rejections: int = 3
    convergence_tolerance: float = 1e-7
    model_decrease_tolerance: float = 1e-6
    trust_region_acceleration: float = 2.0
    trust_region_steer_rate: float = 0.2
    proximal_weight: float = 1e-3
    clearance_weight: float | None = None
    osqp_tolerance: float = 1e-4
    osqp_max_iterations: int = 4000
    osqp_polishing: bool = False

    def __post_init__(self) -> None:
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)
        check_positive_int("first_step_iterations", self.first_step_iterations)
        check_positive_int("iterations_per_step", self.iterations_per_step)
        check_integer("max_rejections", self.max_rejections, 0)
        check_non_negative("convergence_tolerance", self.convergence_tolerance)
        check_non_negative("model_decrease_tolerance", self.model_decrease_tolerance)
        for name in ("trust_region_acceleration", "trust_region_steer_rate", "proximal_weight"):
            check_positive(name, getattr(self, name))
        if self.clearance_weight is not None:
            check_non_negative("clearance_weight", self.clearance_weight)
        check_positive("osqp_tolerance", self.osqp_tolerance)
        check_positive_int("osqp_max_iterations", self.osqp_max_iterations)


def bicycle_jacobians(states: np.ndarray, dt_s: float, vehicle: BicycleParameters) -> np.ndarray:
    """``(H + 1, 5, 2H)``: ``d z_k / d du`` of the unclipped bicycle about ``states`` ``(H + 1, 5)``.

    Columns ``[da_0..da_{H-1}, dr_0..dr_{H-1}]``. Speed and steering are exact integrators
    (``dv_k = dt sum_{j<k} da_j``); yaw and position accumulate their first-order increments,
    ``dyaw_{k+1} = dyaw_k + dt / l_r (sin b_k dv_k + v_k cos b_k b'_k dsteer_k)`` and
    ``dp_{k+1} = dp_k + dt (dv_k t_k + v_k n_k (dyaw_k + b'_k dsteer_k))`` with ``b`` the slip angle,
    ``t_k`` the unit course vector and ``n_k`` its normal: cumulative sums, no loop.
    """
    horizon = states.shape[0] - 1
    l_f, l_r = vehicle.front_axle_m, vehicle.rear_axle_m
    ratio = l_r / (l_f + l_r)
    yaw, speed, steer = states[:-1, 2], states[:-1, 3], states[:-1, 4]
    tan = np.tan(steer)
    slip = np.arctan(ratio * tan)
    slip_rate = ratio / np.cos(steer) ** 2 / (1.0 + (ratio * tan) ** 2)  # d slip / d steer
    course = yaw + slip
    integrator = dt_s * np.tril(np.ones((horizon, horizon)), -1)  # d(v_k or steer_k) / d(a_j or r_j), k = 0..H-1
    zeros = np.zeros((horizon, horizon))
    dv = np.hstack((integrator, zeros))  # (H, 2H): speeds at steps 0..H-1
    dsteer = np.hstack((zeros, integrator))
    yaw_increment = dt_s / l_r * (np.sin(slip)[:, None] * dv + (speed * np.cos(slip) * slip_rate)[:, None] * dsteer)
    dyaw = np.vstack((np.zeros((1, 2 * horizon)), np.cumsum(yaw_increment, axis=0)))  # steps 0..H
    turning = dyaw[:-1] + slip_rate[:, None] * dsteer  # d course_k
    cos, sin = np.cos(course)[:, None], np.sin(course)[:, None]
    vx = dt_s * (cos * dv - speed[:, None] * sin * turning)
    vy = dt_s * (sin * dv + speed[:, None] * cos * turning)
    jacobians = np.zeros((horizon + 1, 5, 2 * horizon))
    jacobians[1:, 0] = np.cumsum(vx, axis=0)
    jacobians[1:, 1] = np.cumsum(vy, axis=0)
    jacobians[:, 2] = dyaw
    lower = dt_s * np.tril(np.ones((horizon, horizon)))
    jacobians[1:, 3, :horizon] = lower
    jacobians[1:, 4, horizon:] = lower
    return jacobians


class _RoadQP:
    """One OSQP problem with a fixed sparsity pattern: ``du`` (2H), boundary slacks (2H), clearance slacks (H O)."""

    def __init__(self, horizon: int, pairs: int, config: RoadConvexQPConfig, clearance_weight: float, boundary_weight):
        self.horizon, self.pairs = horizon, pairs
        size = 2 * horizon
        self.size = size
        self.count = size + 2 * horizon + pairs
        # Objective pattern: dense du block (upper triangle), diagonal on the slacks.
        p_mask = np.zeros((self.count, self.count), dtype=bool)
        p_mask[:size, :size] = np.triu(np.ones((size, size), dtype=bool))
        p_mask[np.diag_indices(self.count)] = True
        self._p_pattern = sparse.csc_matrix(p_mask.astype(float))
        self._p_rows, self._p_cols = _pattern_indices(self._p_pattern)
        self.slack_diagonal = np.concatenate(
            (np.full(2 * horizon, 2.0 * boundary_weight), np.full(pairs, 2.0 * clearance_weight))
        )
        # Constraint rows: du box (2H), speeds (H), steering angles (H), boundaries (2H), boundary slacks >= 0 (2H),
        # clearances (H O), clearance slacks >= 0 (H O).
        rows = size + 2 * horizon + 2 * horizon + 2 * horizon + 2 * pairs
        a_mask = np.zeros((rows, self.count), dtype=bool)
        r = 0
        a_mask[r : r + size, :size] = np.eye(size, dtype=bool)
        r += size
        lower = np.tril(np.ones((horizon, horizon), dtype=bool))
        a_mask[r : r + horizon, :horizon] = lower
        a_mask[r + horizon : r + 2 * horizon, horizon:size] = lower
        r += 2 * horizon
        a_mask[r : r + 2 * horizon, :size] = True
        a_mask[r : r + 2 * horizon, size : size + 2 * horizon] = np.eye(2 * horizon, dtype=bool)
        r += 2 * horizon
        a_mask[r : r + 2 * horizon, size : size + 2 * horizon] = np.eye(2 * horizon, dtype=bool)
        r += 2 * horizon
        if pairs:
            a_mask[r : r + pairs, :size] = True
            a_mask[r : r + pairs, size + 2 * horizon :] = np.eye(pairs, dtype=bool)
            r += pairs
            a_mask[r : r + pairs, size + 2 * horizon :] = np.eye(pairs, dtype=bool)
        self.rows = rows
        self._a_pattern = sparse.csc_matrix(a_mask.astype(float))
        self._a_rows, self._a_cols = _pattern_indices(self._a_pattern)
        self.solver: osqp.OSQP | None = None
        self.config = config

    def solve(self, hessian: np.ndarray, gradient: np.ndarray, matrix: np.ndarray, low: np.ndarray, high: np.ndarray):
        """Solve ``min 0.5 z^T P z + q^T z, low <= A z <= high`` from dense ``P`` (du block only: slacks are
        added) and ``A``; returns ``(z, objective, status)``."""
        full = np.zeros((self.count, self.count))
        full[: self.size, : self.size] = hessian
        full[np.arange(self.size, self.count), np.arange(self.size, self.count)] = self.slack_diagonal
        p_values = full[self._p_rows, self._p_cols]
        a_values = matrix[self._a_rows, self._a_cols]
        if self.solver is None:
            self.solver = osqp.OSQP()
            p = self._p_pattern.copy()
            p.data = p_values
            a = self._a_pattern.copy()
            a.data = a_values
            self.solver.setup(
                p,
                gradient,
                a,
                low,
                high,
                verbose=False,
                eps_abs=self.config.osqp_tolerance,
                eps_rel=self.config.osqp_tolerance,
                max_iter=self.config.osqp_max_iterations,
                polishing=self.config.osqp_polishing,
                check_termination=5,  # these QPs take tens of ADMM iterations: check often
            )
        else:
            self.solver.update(q=gradient, l=low, u=high, Px=p_values, Ax=a_values)
            # Each QP is about the latest accepted plan, so its solution is near du = 0 (and the slacks
            # near their values at du = 0); the previous QP's multipliers are kept.
            self.solver.warm_start(x=np.zeros(self.count))
        result = self.solver.solve(raise_error=False)
        status = result.info.status
        if status not in ("solved", "solved inaccurate") or result.x is None or not np.all(np.isfinite(result.x)):
            return None, float("nan"), status
        return np.asarray(result.x), float(result.info.obj_val), status


def _pattern_indices(pattern: sparse.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
    """Row and column of every stored entry of ``pattern``, in CSC order."""
    columns = np.repeat(np.arange(pattern.shape[1]), np.diff(pattern.indptr))
    return pattern.indices.copy(), columns


@dataclass
class RoadConvexQPPlanner:
    """Sequential convex programming on roads; ``plan`` returns a ``Plan`` and advances the warm start."""

    config: RoadConvexQPConfig
    cost: RoadCostConfig

    def __post_init__(self) -> None:
        self._qps: dict[tuple, _RoadQP] = {}
        self.clearance_weight = (
            self.cost.collision_weight if self.config.clearance_weight is None else self.config.clearance_weight
        )
        self.reset()

    def reset(self) -> None:
        self._previous_controls: np.ndarray | None = None

    def plan(self, problem: RoadPlanningProblem) -> Plan:
        started = time.perf_counter()
        config, vehicle = self.config, self.config.vehicle
        horizon = config.horizon_steps
        tables = RoadCostTables.build(problem, self.cost, horizon)
        pairs = horizon * problem.others.count
        key = (pairs,)
        if key not in self._qps:
            self._qps[key] = _RoadQP(horizon, pairs, config, self.clearance_weight, self.cost.boundary_weight)
        qp = self._qps[key]
        iterations = config.first_step_iterations if self._previous_controls is None else config.iterations_per_step
        guess = np.zeros((horizon, 2)) if self._previous_controls is None else shift_one_step(self._previous_controls)
        controls = clip_consistent(problem.state, guess, config.dt_s, vehicle)
        best = self._merit(problem, controls, tables)
        status, accepted, rejected, trust = "ok", 0, 0, 1.0
        while accepted < iterations:
            candidate, solve_status, predicted = self._step(qp, problem, controls, tables, trust)
            if candidate is None:
                if accepted == 0:
                    status = f"failed: OSQP {solve_status}"
                break
            if predicted <= config.model_decrease_tolerance * max(1.0, abs(best)):
                break
            candidate = clip_consistent(problem.state, candidate, config.dt_s, vehicle)
            merit = self._merit(problem, candidate, tables)
            if merit < best or not np.isfinite(best):
                step = float(np.max(np.abs(candidate - controls)))
                controls, best = candidate, merit
                accepted += 1
                trust = 1.0
                if step <= config.convergence_tolerance:
                    break
            else:
                rejected += 1
                trust *= 0.5
                if rejected > config.max_rejections:
                    break
        states = bicycle_rollout(problem.state, controls, config.dt_s, vehicle)
        breakdown = road_cost_terms(states, controls, problem, self.cost, tables)
        self._previous_controls = controls
        return Plan(
            states=states,
            controls=controls,
            cost_breakdown={name: float(value) for name, value in breakdown.items()},
            solve_time_s=time.perf_counter() - started,
            status=status,
            rollouts=np.zeros((0, horizon + 1, 5)),
            rollout_weights=np.zeros(0),
        )

    def _merit(self, problem: RoadPlanningProblem, controls: np.ndarray, tables: RoadCostTables) -> float:
        """The exact road cost of the clipped rollout plus the squared clearance hinge."""
        states = bicycle_rollout(problem.state, controls, self.config.dt_s, self.config.vehicle)
        cost = float(sum(road_cost_terms(states, controls, problem, self.cost, tables).values()))
        if problem.others.count and self.clearance_weight > 0:
            gaps, needed = self._closest_pairs(problem, states)
            cost += self.clearance_weight * float(np.sum(np.maximum(needed - np.linalg.norm(gaps, axis=-1), 0.0) ** 2))
        return cost

    def _closest_pairs(self, problem: RoadPlanningProblem, states: np.ndarray):
        """Per (step, other vehicle) the closest (ego circle, predicted circle centre) pair at ``states``:
        its index ``(H, O)`` into ``Ca x Cb``, the gap ``(H, O, 2)`` (ego circle minus centre), and the
        needed distance ``r_a + r_b``."""
        horizon = self.config.horizon_steps
        others = problem.others
        ego = problem.footprint.circles(states[1:, :2], states[1:, 2])  # (H, Ca, 2)
        gaps = (ego[:, None, :, None, :] - others.circles[:horizon, :, None, :, :]).reshape(
            horizon, others.count, -1, 2
        )
        closest = np.argmin(np.sum(gaps**2, axis=-1), axis=-1)  # (H, O)
        gap = np.take_along_axis(gaps, closest[..., None, None], axis=2)[:, :, 0]
        self._closest = closest
        return gap, problem.footprint.radius_m + others.radius_m

    def _step(self, qp: _RoadQP, problem: RoadPlanningProblem, reference: np.ndarray, tables, trust: float):
        """One QP about ``reference``; returns ``(controls, status, predicted decrease)`` or ``(None, status, 0)``."""
        config, cost = self.config, self.cost
        horizon, size = config.horizon_steps, 2 * config.horizon_steps
        vehicle = config.vehicle
        states = bicycle_rollout(problem.state, reference, config.dt_s, vehicle)
        jac = bicycle_jacobians(states, config.dt_s, vehicle)  # (H + 1, 5, 2H)
        frenet = frenet_segments(problem.reference, states[:, :2])
        tangent = frenet[:, 2:4]
        normal = np.column_stack((-tangent[:, 1], tangent[:, 0]))  # d = normal . (p - a)
        offset = states[:, :2] - frenet[:, :2]
        d = np.sum(normal * offset, axis=1)
        along = np.sum(tangent * offset, axis=1)
        pos_jac = jac[:, :2]  # (H + 1, 2, 2H)
        d_rows = np.einsum("ki,kia->ka", normal, pos_jac)  # dd_k / ddu
        s_rows = np.einsum("ki,kia->ka", tangent, pos_jac)
        # Model 0.5 du^T H du + g^T du in du.
        hessian = np.zeros((size, size))
        gradient = np.zeros(size)
        gradient -= cost.progress_weight * s_rows[-1]
        lat = d_rows[1:]
        hessian += 2.0 * cost.lateral_weight * lat.T @ lat
        gradient += 2.0 * cost.lateral_weight * lat.T @ d[1:]
        speed_rows = jac[1:, 3]
        hessian += 2.0 * cost.speed_weight * speed_rows.T @ speed_rows
        gradient += 2.0 * cost.speed_weight * speed_rows.T @ (states[1:, 3] - cost.target_speed_mps)
        effort = np.repeat([cost.acceleration_weight, cost.steer_rate_weight], horizon)
        hessian[np.diag_indices(size)] += 2.0 * effort + 2.0 * config.proximal_weight
        gradient += 2.0 * effort * reference.T.ravel()
        if np.any(tables.kl_step_weights > 0):
            weighted = tables.kl_step_weights[:, None, None] * tables.kl_precisions  # (H, 2, 2)
            pj = pos_jac[1:]
            rows = (weighted @ pj).reshape(-1, size)  # W_k J_k, stacked
            hessian += pj.reshape(-1, size).T @ rows
            gradient += rows.T @ (states[1:, :2] - tables.kl_means).ravel()
        if problem.others.count and cost.collision_weight > 0:
            collision_h, collision_g = self._collision_model(problem, states, jac, tables)
            hessian += collision_h
            gradient += collision_g
        hessian = 0.5 * (hessian + hessian.T)
        # Constraints.
        lower_tri = config.dt_s * np.tril(np.ones((horizon, horizon)))
        low_bound = np.repeat(np.asarray(config.bounds.low, float), horizon) - reference.T.ravel()
        high_bound = np.repeat(np.asarray(config.bounds.high, float), horizon) - reference.T.ravel()
        box = trust * np.repeat([config.trust_region_acceleration, config.trust_region_steer_rate], horizon)
        matrix = np.zeros((qp.rows, qp.count))
        low, high = np.full(qp.rows, -np.inf), np.full(qp.rows, np.inf)
        r = 0
        matrix[r : r + size, :size] = np.eye(size)
        low[r : r + size], high[r : r + size] = np.maximum(low_bound, -box), np.minimum(high_bound, box)
        r += size
        matrix[r : r + horizon, :horizon] = lower_tri
        low[r : r + horizon], high[r : r + horizon] = -states[1:, 3], vehicle.max_speed_mps - states[1:, 3]
        r += horizon
        matrix[r : r + horizon, horizon:size] = lower_tri
        low[r : r + horizon] = -vehicle.max_steer_rad - states[1:, 4]
        high[r : r + horizon] = vehicle.max_steer_rad - states[1:, 4]
        r += horizon
        half = problem.footprint.width_m / 2
        room_left = frenet[1:, 5] + frenet[1:, 6] * along[1:]
        room_right = frenet[1:, 7] + frenet[1:, 8] * along[1:]
        # d + w/2 - room_left(s) - sigma <= 0 and -d + w/2 - room_right(s) - sigma <= 0, linear on the segment.
        matrix[r : r + horizon, :size] = d_rows[1:] - frenet[1:, 6, None] * s_rows[1:]
        matrix[r + horizon : r + 2 * horizon, :size] = -d_rows[1:] - frenet[1:, 8, None] * s_rows[1:]
        matrix[r : r + 2 * horizon, size : size + 2 * horizon] = -np.eye(2 * horizon)
        high[r : r + horizon] = -(d[1:] + half - room_left)
        high[r + horizon : r + 2 * horizon] = -(-d[1:] + half - room_right)
        r += 2 * horizon
        matrix[r : r + 2 * horizon, size : size + 2 * horizon] = np.eye(2 * horizon)
        low[r : r + 2 * horizon] = 0.0
        r += 2 * horizon
        if qp.pairs:
            gap, needed = self._closest_pairs(problem, states)  # (H, O, 2)
            ego_index = self._closest // problem.others.circles.shape[2]  # (H, O)
            distance = np.linalg.norm(gap, axis=-1)
            normals = gap / np.maximum(distance, MIN_DISTANCE_M)[..., None]
            circle_jac = self._circle_jacobians(problem, states, jac)  # (H, Ca, 2, 2H)
            chosen = circle_jac[np.arange(horizon)[:, None], ego_index]  # (H, O, 2, 2H)
            rows = np.einsum("hoi,hoil->hol", normals, chosen).reshape(qp.pairs, size)
            pairs = qp.pairs
            matrix[r : r + pairs, :size] = rows
            matrix[r : r + pairs, size + 2 * horizon :] = np.eye(pairs)
            low[r : r + pairs] = (needed - distance).ravel()  # n^T (e_ref + J du - mu) + sigma >= r_a + r_b
            r += pairs
            matrix[r : r + pairs, size + 2 * horizon :] = np.eye(pairs)
            low[r : r + pairs] = 0.0
        q = np.concatenate((gradient, np.zeros(qp.count - size)))
        solution, objective, status = qp.solve(hessian, q, matrix, low, high)
        if solution is None:
            return None, status, 0.0
        du = solution[:size]
        # The model's value at du = 0 (least slacks there) minus at the solution.
        boundary0 = np.maximum(-high[size + 2 * horizon : size + 4 * horizon], 0.0)
        at_zero = cost.boundary_weight * float(np.sum(boundary0**2))
        if qp.pairs:
            at_zero += self.clearance_weight * float(np.sum(np.maximum(low[r - pairs : r], 0.0) ** 2))
        predicted = at_zero - objective
        candidate = config.bounds.clip(reference + np.column_stack((du[:horizon], du[horizon:])))
        return candidate, "ok", predicted

    def _circle_jacobians(self, problem: RoadPlanningProblem, states: np.ndarray, jac: np.ndarray) -> np.ndarray:
        """``(H, Ca, 2, 2H)``: d e_a / d du of the ego circles ``e_a = p + o_a (cos yaw, sin yaw)``."""
        offsets = problem.footprint.offsets_m
        yaw = states[1:, 2]
        rotation = np.stack((-np.sin(yaw), np.cos(yaw)), axis=-1)  # (H, 2): d(cos, sin)/d yaw
        return jac[1:, None, :2] + offsets[None, :, None, None] * rotation[:, None, :, None] * jac[1:, None, None, 2]

    def _collision_model(self, problem: RoadPlanningProblem, states: np.ndarray, jac: np.ndarray, tables):
        """The kernel's gradient and the PSD part of its Hessian in the ego circle centre, mapped to ``du``."""
        horizon = self.config.horizon_steps
        others = problem.others
        ego = problem.footprint.circles(states[1:, :2], states[1:, 2])  # (H, Ca, 2)
        gap = ego[:, None, :, None, :] - others.circles[:horizon, :, None, :, :]  # (H, O, Ca, Cb, 2)
        inverse = tables.collision.inverses[:horizon]  # (H, O, 2, 2)
        quadratic = np.einsum("hoabi,hoij,hoabj->hoab", gap, inverse, gap)
        overlap = tables.collision.scales[:horizon, :, None, None] * np.exp(-0.5 * quadratic)
        flat = overlap.reshape(horizon, others.count, -1)
        best = np.argmax(flat, axis=-1)  # the max pair of each (step, vehicle)
        circles_b = others.circles.shape[2]
        a_index, b_index = np.divmod(best, circles_b)
        h_index, o_index = np.meshgrid(np.arange(horizon), np.arange(others.count), indexing="ij")
        value = flat[h_index, o_index, best]  # (H, O)
        g = gap[h_index, o_index, a_index, b_index]  # (H, O, 2)
        sg = np.einsum("hoij,hoj->hoi", inverse, g)
        weight = self.cost.collision_weight
        grad_e = -weight * value[..., None] * sg  # (H, O, 2)
        hess_e = weight * value[..., None, None] * (sg[..., :, None] * sg[..., None, :] - inverse)
        eigenvalues, vectors = np.linalg.eigh(hess_e)
        # The PSD part V diag(max(lambda, 0)) V^T = R^T R with R = diag(sqrt(max(lambda, 0))) V^T.
        root = np.sqrt(np.maximum(eigenvalues, 0.0))[..., :, None] * np.swapaxes(vectors, -1, -2)
        circle_jac = self._circle_jacobians(problem, states, jac)  # (H, Ca, 2, 2H)
        chosen = circle_jac[h_index, a_index]  # (H, O, 2, 2H)
        size = chosen.shape[-1]
        rows = (root @ chosen).reshape(-1, size)
        hessian = rows.T @ rows
        gradient = chosen.reshape(-1, size).T @ grad_e.ravel()
        return hessian, gradient


def make_road_convex_qp(spec: RoadPlannerSpec, **options: Any) -> RoadConvexQPPlanner:
    """Entry-point factory (``bicycle_road``): options are ``RoadConvexQPConfig`` fields (unknown ones raise)."""
    return RoadConvexQPPlanner(road_spec_config(RoadConvexQPConfig, spec, "convex_qp", **options), spec.cost)
