"""Gradient MPC on roads: the kinematic bicycle and the road cost as an NLP, solved through CasADi.

Registered as ``casadi_mpc`` for ``bicycle_road`` (docs/design.md, "Gradient and convex planners on
roads"). The NLP, multiple shooting with the stage-ordered decision ``[x_0, u_0, x_1, ..., x_H]``:

    min  J(X, U)   s.t.  x_0 = state,  x_{k+1} = f(x_k, u_k),  0 <= v_k <= v_max,  |steer_k| <= steer_max,
                         |u_k| <= box   (k = 1..H),

with ``f`` the bicycle of ``pa_compare.core.dynamics`` *without* the clipping of speed and steering
angle: the clipping is replaced by the state bounds. Any clipped rollout is also the unclipped
rollout of the controls that stop exactly at the limit (``clip_consistent``), so nothing is lost;
the executed plan is rolled out by ``bicycle_rollout`` (clipped) and costed by the numpy evaluator.

``J`` is the road cost's CasADi twin (``pa_compare.costs.road_symbolic``): every term in closed form
and exact but for the collision term's max over circle pairs, smoothed (``collision_smoothing``,
tau = 0.005: at most 0.011 per step and vehicle above the exact overlap; without it, two cars side
by side made IPOPT and fatrop fail at every step of the merge's first 1.5 s); lane tracking and boundaries on a per-step Frenet segment that is fixed per solve and
chosen from the exact projection of the warm start (the shifted previous plan, clip-consistent).
When the solution's positions project onto other segments the solve is repeated from it with the
new segments, up to ``first_step_frenet_rounds`` solves on the first call and ``frenet_rounds`` later
(one: the shifted previous plan's segments, which the receding horizon moves by one step).

The solver is fatrop by default (an interior-point method exploiting the OCP's stage structure,
detected from the decision's layout; about twice as fast as IPOPT on these problems, same optimum:
the oracle tests run both), or IPOPT (``solver="ipopt"``), which is also warm-started with the
shifted multipliers. fatrop fails on some hard steps (stop-and-go in the merge, a third vehicle);
such a step is retried with IPOPT from the same guess (``ipopt_fallback``) before it counts as failed. The NLP is built once per (other vehicles, circles) and kept; the Frenet
segments, the collision constants and the KL's quadratic form are NLP parameters.

The collision term's derivatives are in closed form (``analytic_collision_derivatives``, default on;
``collision_derivatives``): the solver's objective is the same twin expression, but its gradient and
Hessian in the ego poses are written out (the overlaps' Gaussian derivatives chained through the ego
circles and the smooth maximum's softmax) and handed to CasADi as ``custom_jacobian`` instead of its AD.
AD of the smooth maximum over 3 x 3 circle pairs was 96% of the Lagrangian Hessian (83k instructions
with two other vehicles, against 10k + 17k for the closed-form gradient and Hessian functions); the
derivatives agree with AD to rounding (tested), so the iterates and plans are the same to ~1e-8. A failed solve
(solver status other than success, an evaluation error, or a non-finite solution) is reported in
``Plan.status`` and the planner executes the shifted previous plan instead (the cold guess, holding
speed and steering, if there is none); the closed loop goes on and ``planner_failures`` counts it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from pa_compare.compiled.rollouts import bicycle_rollout
from pa_compare.core.dynamics import BicycleParameters, ControlBounds
from pa_compare.core.horizon import shift_one_step
from pa_compare.core.types import Plan
from pa_compare.core.validation import check_positive, check_positive_int
from pa_compare.costs.road import RoadCostConfig, RoadCostTables, RoadPlanningProblem, road_cost_terms
from pa_compare.costs.road_symbolic import (
    FRENET_COLUMNS,
    collision_rows,
    frenet_segments,
    kl_rows,
    symbolic_road_cost_terms,
)
from pa_compare.planning.interface import RoadPlannerSpec
from planners.casadi_mpc.planner import ipopt_settings

ROAD_NLP_SOLVERS = ("fatrop", "ipopt")
ROAD_SPEC_FIELDS = frozenset({"horizon_steps", "dt_s", "bounds", "vehicle"})


@dataclass(frozen=True)
class RoadCasadiMPCConfig:
    """Settings of the road gradient MPC.

    Attributes:
        horizon_steps, dt_s: as the scenario's ``RoadPlannerSpec``; bounds: the vehicle's control box.
        vehicle: the bicycle (its speed and steering limits become state constraints).
        max_iterations: the solver's iteration cap per solve.
        tolerance: the solver's convergence tolerance (``tol``).
        acceptable_tolerance, acceptable_iterations: IPOPT's ``acceptable_tol``, ``acceptable_iter``
            (fatrop has none).
        first_step_frenet_rounds, frenet_rounds: at most this many solves per call (first call after
            ``reset`` / later), each on the Frenet segments of the previous one's solution; a round
            whose segments did not change ends the call.
        warm_start: warm start from the shifted previous solution (primal; IPOPT also multipliers).
        solver: ``fatrop`` (default: an interior-point method that exploits the stage structure of the
            OCP, about twice as fast here) or ``ipopt`` (warm-started with the shifted multipliers too).
        collision_smoothing: ``tau`` of the smooth maximum over circle pairs in the collision term
            (``pa_compare.costs.road_symbolic``; 0: the exact, kinked max).
        ipopt_fallback: with fatrop, retry a failed solve with IPOPT (cold, same guess) before
            reporting a failure.
        analytic_collision_derivatives: give the solver the collision term's gradient and Hessian in
            closed form (``collision_derivatives``; the same NLP, the same values to rounding, about
            2.5x fewer Hessian instructions) instead of CasADi's AD of it; only with other vehicles and
            ``collision_smoothing > 0`` (the exact max is left to AD).
        ipopt_options: extra options of the chosen solver, applied last.
    """

    horizon_steps: int = 20
    dt_s: float = 0.1
    bounds: ControlBounds = BicycleParameters().control_bounds
    vehicle: BicycleParameters = BicycleParameters()
    max_iterations: int = 100
    tolerance: float = 1e-6
    acceptable_tolerance: float = 1e-4
    acceptable_iterations: int = 3
    first_step_frenet_rounds: int = 4
    frenet_rounds: int = 1
    warm_start: bool = True
    solver: str = "fatrop"
    ipopt_fallback: bool = True
    collision_smoothing: float = 0.005
    analytic_collision_derivatives: bool = True
    ipopt_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)
        check_positive_int("max_iterations", self.max_iterations)
        check_positive("tolerance", self.tolerance)
        check_positive("acceptable_tolerance", self.acceptable_tolerance)
        check_positive_int("acceptable_iterations", self.acceptable_iterations)
        check_positive_int("first_step_frenet_rounds", self.first_step_frenet_rounds)
        check_positive_int("frenet_rounds", self.frenet_rounds)
        if not self.collision_smoothing >= 0:
            raise ValueError(f"collision_smoothing: must be >= 0, got {self.collision_smoothing}")
        if self.solver not in ROAD_NLP_SOLVERS:
            raise ValueError(f"solver: expected one of {', '.join(ROAD_NLP_SOLVERS)}, got {self.solver!r}")


def clip_consistent(state: np.ndarray, controls: np.ndarray, dt_s: float, vehicle: BicycleParameters) -> np.ndarray:
    """``(H, 2)`` controls whose *unclipped* rollout from ``state`` is the clipped rollout of ``controls``.

    Speed and steering integrate their controls and are clipped as states: where a limit clips, the
    control is replaced by the one that reaches the limit exactly (then clipped into the box).
    """
    states = bicycle_rollout(state, controls, dt_s, vehicle)
    reached = np.diff(states[:, 3:5], axis=0) / dt_s
    return vehicle.control_bounds.clip(reached)


def bicycle_symbolic_step(x, u, dt_s: float, vehicle: BicycleParameters):
    """One unclipped bicycle step of a ``(1, 5)`` casadi row state by a ``(1, 2)`` control row."""
    l_f, l_r = vehicle.front_axle_m, vehicle.rear_axle_m
    slip = ca.atan(l_r / (l_f + l_r) * ca.tan(x[4]))
    return ca.horzcat(
        x[0] + x[3] * ca.cos(x[2] + slip) * dt_s,
        x[1] + x[3] * ca.sin(x[2] + slip) * dt_s,
        x[2] + x[3] * ca.sin(slip) / l_r * dt_s,
        x[3] + u[0] * dt_s,
        x[4] + u[1] * dt_s,
    )


def collision_derivatives(position_yaw, row, offsets_m, tau: float):
    """Gradient ``[3]`` and Hessian ``[3][3]`` in ``(p_x, p_y, yaw)`` of one (step, other vehicle) block of
    the twin's collision term (unweighted), in closed form.

    ``position_yaw``: the step's ``(p_x, p_y, yaw)`` (casadi); ``row``: its ``collision_rows`` row
    (``[c_1x, c_1y, ..., S^-1_xx, S^-1_xy, S^-1_yy, scale]``, casadi); ``offsets_m``: the ego circles
    along the body axis; ``tau > 0``: the smooth maximum's temperature. The block
    (``pa_compare.costs.road_symbolic``) is ``m = peak + tau log sum_i exp((o_i - peak) / tau)`` over the
    circle pairs ``i = (a, b)``, ``o_i = scale exp(-q_i / 2)``, ``q_i = g_i' S^-1 g_i``, ``g_i = e_a - c_b``,
    with the ego circle ``e_a = (p_x + r_a cos yaw, p_y + r_a sin yaw)``. With ``v_i = S^-1 g_i``:

        grad_e o_i = -o_i v_i,    hess_e o_i = o_i (v_i v_i' - S^-1),
        d e_a / d(p_x, p_y, yaw) = J_a' with J_a = [I; t_a'],  t_a = r_a (-sin, cos),  d2e_a/dyaw2 = -r_a (cos, sin),

    and with the softmax weights ``w_i = exp((o_i - peak) / tau) / sum_j exp((o_j - peak) / tau)`` (the
    peak keeps the exponentials finite; it cancels from the derivatives):

        grad m = sum_i w_i grad o_i = gbar,
        hess m = sum_i w_i hess o_i + (sum_i w_i grad o_i grad o_i' - gbar gbar') / tau.

    Both sums are gathered per ego circle in the circle's frame first (``U_a = sum_b w o v``,
    ``P_ab = w o v v'``, ``N_a = sum_b P_ab (1 + o / tau) - (sum_b w o) S^-1``) and mapped once by ``J_a``:
    the pairs of one circle share ``t_a``, so this is about 60% of the instructions per pair.
    """
    cos, sin = ca.cos(position_yaw[2]), ca.sin(position_yaw[2])
    count = (row.numel() - 4) // 2
    i_xx, i_xy, i_yy, scale = row[2 * count], row[2 * count + 1], row[2 * count + 2], row[2 * count + 3]
    circles, overlaps = [], []
    for offset in offsets_m:
        ex, ey = position_yaw[0] + offset * cos, position_yaw[1] + offset * sin
        pairs = []
        for b in range(count):
            gx, gy = ex - row[2 * b], ey - row[2 * b + 1]
            vx, vy = i_xx * gx + i_xy * gy, i_xy * gx + i_yy * gy
            overlap = scale * ca.exp(-0.5 * (gx * vx + gy * vy))
            overlaps.append(overlap)
            pairs.append((overlap, vx, vy))
        circles.append((offset, pairs))
    values = ca.vertcat(*overlaps)
    exponentials = ca.exp((values - ca.mmax(values)) / tau)
    weights = exponentials / ca.sum1(exponentials)
    gradient = [0.0, 0.0, 0.0]
    hessian = [0.0] * 6  # xx, xy, xt, yy, yt, tt
    index = 0
    for offset, pairs in circles:
        ux = uy = wo_sum = nxx = nxy = nyy = 0.0
        for overlap, vx, vy in pairs:
            wo = weights[index] * overlap
            index += 1
            wx, wy = wo * vx, wo * vy  # -w grad_e o
            factor = 1.0 + overlap / tau  # hess_e part (v v') and the outer product (o v)(o v)' / tau
            ux, uy, wo_sum = ux + wx, uy + wy, wo_sum + wo
            nxx, nxy, nyy = nxx + factor * wx * vx, nxy + factor * wx * vy, nyy + factor * wy * vy
        nxx, nxy, nyy = nxx - wo_sum * i_xx, nxy - wo_sum * i_xy, nyy - wo_sum * i_yy
        tx, ty = -offset * sin, offset * cos
        nxt, nyt = nxx * tx + nxy * ty, nxy * tx + nyy * ty
        gradient = [gradient[0] - ux, gradient[1] - uy, gradient[2] - (ux * tx + uy * ty)]
        curvature = offset * (ux * cos + uy * sin)  # (sum_b w grad_e o) . d2e/dyaw2
        entries = (nxx, nxy, nxt, nyy, nyt, nxt * tx + nyt * ty + curvature)
        hessian = [h + n for h, n in zip(hessian, entries)]
    gx, gy, gt = gradient
    hessian = [
        h - a * b / tau for h, (a, b) in zip(hessian, ((gx, gx), (gx, gy), (gx, gt), (gy, gy), (gy, gt), (gt, gt)))
    ]
    xx, xy, xt, yy, yt, tt = hessian
    return gradient, [[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]]


def collision_function(value, position_yaw, rows, others: int, offsets_m, weight: float, tau: float) -> ca.Function:
    """``collision(position_yaw[3 H], rows[H O R]) -> value``, whose first and second derivatives in
    ``position_yaw`` are the closed form of ``collision_derivatives`` (``custom_jacobian``) instead of AD.

    ``value``: the twin's (weighted) collision term, an SX expression in ``position_yaw`` (the symbols
    ``(p_x, p_y, yaw)`` of ``x_1..x_H``) and ``rows`` (the ``collision_rows`` parameters, step-major,
    ``R = 2 Cb + 4`` per other vehicle), which are not differentiated. Called in an expression, the
    function stays one call node (``never_inline``).
    """
    horizon, row_size = position_yaw.numel() // 3, rows.numel() // (position_yaw.numel() // 3 * others)
    block_state, block_row = ca.SX.sym("position_yaw", 3), ca.SX.sym("row", row_size)
    block_gradient, block_hessian = collision_derivatives(block_state, block_row, offsets_m, tau)
    # One (step, vehicle) block, inlined below at every block (cheaper to build than 40 Python-level copies).
    block = ca.Function(
        "collision_block_derivatives",
        [block_state, block_row],
        [ca.vertcat(*block_gradient), ca.blockcat(block_hessian)],
    )
    gradient, hessian = [], []
    for k in range(horizon):
        step_gradient, step_hessian = 0, 0
        for o in range(others):
            start = (k * others + o) * row_size
            row_gradient, row_hessian = block(position_yaw[3 * k : 3 * k + 3], rows[start : start + row_size])
            step_gradient, step_hessian = step_gradient + row_gradient, step_hessian + row_hessian
        gradient.append(weight * step_gradient)
        hessian.append(weight * step_hessian)
    size, parameters = 3 * horizon, rows.numel()
    custom = {"jac_penalty": 0, "never_inline": True, "enable_forward": False, "enable_reverse": False}
    # Derivative functions take the nominal outputs as inputs: declared structurally empty (they are not
    # read), so the solver's derivative functions never evaluate the value or the gradient to pass them.
    value_out, gradient_out, rows_out = (
        ca.SX.sym("value", ca.Sparsity(1, 1)),
        ca.SX.sym("gradient", ca.Sparsity(1, size)),
        ca.SX.sym("zero", ca.Sparsity(1, parameters)),
    )
    # The Jacobian of ``jac_collision``'s outputs (the gradient row, the rows' zero row) by its inputs.
    hessian_function = ca.Function(
        "jac_jac_collision",
        [position_yaw, rows, value_out, gradient_out, rows_out],
        [ca.diagcat(*hessian), ca.SX(size, parameters), ca.SX(size, 1)]
        + [ca.SX(parameters, size), ca.SX(parameters, parameters), ca.SX(parameters, 1)],
        {"is_diff_in": [True, False, False, False, False]},
    )
    jacobian_function = ca.Function(
        "jac_collision",
        [position_yaw, rows, value_out],
        [ca.vertcat(*gradient).T, ca.SX(1, parameters)],
        {**custom, "is_diff_in": [True, False, False], "custom_jacobian": hessian_function},
    )
    return ca.Function(
        "collision",
        [position_yaw, rows],
        [value],
        {**custom, "is_diff_in": [True, False], "custom_jacobian": jacobian_function},
    )


@dataclass(frozen=True)
class _Structure:
    others: int  # O
    circles: int  # circles per other vehicle (Cb)
    ego_circles: int  # circles of the ego footprint (Ca)


class _RoadNLP:
    """One built NLP (cold and warm solvers) and the layout of its parameter vector."""

    def __init__(self, structure: _Structure, config: RoadCasadiMPCConfig, cost: RoadCostConfig, footprint) -> None:
        horizon = config.horizon_steps
        self.structure = structure
        # Stage-ordered decision [x_0, u_0, x_1, u_1, ..., x_H] (x_0 fixed by its bounds), the layout
        # fatrop's structure detection reads; IPOPT does not mind.
        stage_states = [ca.SX.sym(f"x{k}", 5) for k in range(horizon + 1)]
        stage_controls = [ca.SX.sym(f"u{k}", 2) for k in range(horizon)]
        frenet = ca.SX.sym("frenet", (horizon + 1) * FRENET_COLUMNS)
        row = 2 * structure.circles + 4
        collision = ca.SX.sym("collision", horizon * structure.others * row)
        kl = ca.SX.sym("kl", horizon * 7)
        self.parameter_vector = ca.vertcat(frenet, collision, kl)
        self.collision_parameters, self.horizon = collision, horizon
        states = ca.horzcat(*stage_states).T
        controls = ca.horzcat(*stage_controls).T
        defects = [
            stage_states[k + 1]
            - bicycle_symbolic_step(stage_states[k].T, stage_controls[k].T, config.dt_s, config.vehicle).T
            for k in range(horizon)
        ]
        frenet_rows = [[frenet[k * FRENET_COLUMNS + i] for i in range(FRENET_COLUMNS)] for k in range(horizon + 1)]
        collision_table = None
        if structure.others:
            collision_table = [
                [[collision[(k * structure.others + o) * row + i] for i in range(row)] for o in range(structure.others)]
                for k in range(horizon)
            ]
        kl_table = [[kl[k * 7 + i] for i in range(7)] for k in range(horizon)]
        terms = symbolic_road_cost_terms(
            states,
            controls,
            cost,
            frenet_rows,
            footprint.width_m / 2,
            list(footprint.offsets_m),
            collision_table,
            kl_table if cost.predictability_weight > 0 else None,
            config.collision_smoothing,
        )
        self.objective = sum(terms.values())
        pieces = []
        for k in range(horizon):
            pieces += [stage_states[k], stage_controls[k]]
        self.decision = ca.vertcat(*pieces, stage_states[horizon])
        self.analytic = bool(
            config.analytic_collision_derivatives and collision_table is not None and config.collision_smoothing > 0
        )
        if self.analytic:
            problem = self._problem_with_collision_derivatives(terms, stage_states, defects, footprint, cost, config)
        else:
            problem = {"x": self.decision, "p": self.parameter_vector, "f": self.objective, "g": ca.vertcat(*defects)}
        base, warm = ipopt_settings(config)
        # calc_lam_p off: the multipliers of the parameters would cost a Jacobian in ~700 parameters per solve.
        options = {"print_time": False, "error_on_fail": False, "calc_lam_p": False}
        if config.solver == "fatrop":
            fatrop = {
                "print_level": 0,
                "tol": config.tolerance,
                "max_iter": config.max_iterations,
                **config.ipopt_options,
            }
            self.cold = self.warm = ca.nlpsol(
                "road_mpc",
                "fatrop",
                problem,
                {**options, "structure_detection": "auto", "equality": [True] * (5 * horizon), "fatrop": fatrop},
            )
        else:
            ipopt = {**base, **config.ipopt_options}
            self.cold = ca.nlpsol("road_mpc_cold", "ipopt", problem, {**options, "ipopt": ipopt})
            self.warm = ca.nlpsol(
                "road_mpc_warm", "ipopt", problem, {**options, "ipopt": {**warm, **config.ipopt_options}}
            )
        self.warm_multipliers = config.solver == "ipopt"
        self._problem, self._ipopt_options, self._fallback = problem, {**options, "ipopt": base}, None
        vehicle = config.vehicle
        # Speed and steering angle: the dynamics' clipping as bounds on the states x_1..x_H.
        self.state_low = np.array([-np.inf, -np.inf, -np.inf, 0.0, -vehicle.max_steer_rad])
        self.state_high = np.array([np.inf, np.inf, np.inf, vehicle.max_speed_mps, vehicle.max_steer_rad])
        self.control_low = np.asarray(config.bounds.low, float)
        self.control_high = np.asarray(config.bounds.high, float)
        self.horizon = horizon
        # The bounds but x_0's, the same at every call (copied and completed by ``bounds``).
        self._bounds_low = np.concatenate(
            (np.tile(np.concatenate((self.state_low, self.control_low)), horizon), self.state_low)
        )
        self._bounds_high = np.concatenate(
            (np.tile(np.concatenate((self.state_high, self.control_high)), horizon), self.state_high)
        )

    def _problem_with_collision_derivatives(self, terms, stage_states, defects, footprint, cost, config) -> dict:
        """The same NLP (``terms``: the twin's terms), as an MX oracle whose collision term is a call of
        ``collision_function``: its value is the twin's expression, its gradient and Hessian the closed
        form (``collision_derivatives``); every other term and the dynamics are differentiated by AD.

        Why: AD of the collision term's smooth maximum was 96% of the Lagrangian Hessian's instructions
        (nlp_hess_l: 83.0k instructions with two other vehicles, 79.5k of them the collision term's); the
        closed form's gradient and Hessian functions have 10.3k and 17.3k.
        """
        horizon = self.horizon
        position_yaw = ca.vertcat(*(stage_states[k][i] for k in range(1, horizon + 1) for i in range(3)))
        collision = collision_function(
            terms["collision"],
            position_yaw,
            self.collision_parameters,
            self.structure.others,
            list(footprint.offsets_m),
            cost.collision_weight,
            config.collision_smoothing,
        )
        rest = sum(value for name, value in terms.items() if name != "collision")
        rest_function = ca.Function("road_rest", [self.decision, self.parameter_vector], [rest])
        dynamics = ca.Function("road_dynamics", [self.decision], [ca.vertcat(*defects)])
        w, p = ca.MX.sym("w", self.decision.numel()), ca.MX.sym("p", self.parameter_vector.numel())
        # (p_x, p_y, yaw) of x_1..x_H in the stage-ordered decision; the collision rows follow the frenet rows.
        start = (horizon + 1) * FRENET_COLUMNS
        rows = p[start : start + self.collision_parameters.numel()]
        objective = rest_function(w, p) + collision(
            w[[7 * k + i for k in range(1, horizon + 1) for i in range(3)]], rows
        )
        return {"x": w, "p": p, "f": objective, "g": dynamics(w)}

    def fallback(self):
        """IPOPT on the same NLP (cold options), built on first use: the retry after a failed fatrop solve."""
        if self._fallback is None:
            self._fallback = ca.nlpsol("road_mpc_fallback", "ipopt", self._problem, self._ipopt_options)
        return self._fallback

    def bounds(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``lbx, ubx``: x_0 fixed at ``state``, the control box, the speed and steering limits."""
        low, high = self._bounds_low.copy(), self._bounds_high.copy()
        low[:5] = high[:5] = state
        return low, high

    def pack(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """The decision vector from ``(H + 1, 5)`` states and ``(H, 2)`` controls."""
        return np.concatenate((np.hstack((states[:-1], controls)).ravel(), states[-1]))

    def unpack_controls(self, decision: np.ndarray) -> np.ndarray:
        return decision[: 7 * self.horizon].reshape(self.horizon, 7)[:, 5:]

    def parameters(self, problem: RoadPlanningProblem, frenet: np.ndarray, tables: RoadCostTables, horizon: int):
        pieces = [frenet.ravel()]
        if self.structure.others:
            pieces.append(collision_rows(problem, tables, horizon).ravel())
        pieces.append(kl_rows(tables).ravel())
        return np.concatenate(pieces)


@dataclass
class RoadCasadiMPCPlanner:
    """Receding-horizon road NLP planner; ``plan`` returns a ``Plan`` of bicycle states and advances the warm start."""

    config: RoadCasadiMPCConfig
    cost: RoadCostConfig
    _nlps: dict[tuple, _RoadNLP] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the warm start: the next call solves cold."""
        self._previous_controls: np.ndarray | None = None
        self._previous_multipliers: tuple[np.ndarray, np.ndarray] | None = None
        self._previous_structure: _Structure | None = None

    def plan(self, problem: RoadPlanningProblem) -> Plan:
        started = time.perf_counter()
        config = self.config
        horizon, vehicle = config.horizon_steps, config.vehicle
        tables = RoadCostTables.build(problem, self.cost, horizon)
        structure = _Structure(problem.others.count, problem.others.circles.shape[2], problem.footprint.count)
        nlp = self._nlp(structure, problem.footprint)
        first = self._previous_controls is None
        guess = self._guess_controls()
        controls = clip_consistent(problem.state, guess, config.dt_s, vehicle)
        warm = config.warm_start and self._previous_multipliers is not None and structure == self._previous_structure
        multipliers = self._previous_multipliers if warm else None
        rounds = config.first_step_frenet_rounds if first else config.frenet_rounds
        status, solved = "ok", False
        segments = None
        for _ in range(rounds):
            rollout = bicycle_rollout(problem.state, controls, config.dt_s, vehicle)
            frenet = frenet_segments(problem.reference, rollout[:, :2])
            if segments is not None and np.array_equal(frenet, segments):
                break  # the solution lies on the segments it was solved on
            segments = frenet
            status, solution, multipliers = self._solve(nlp, problem, frenet, tables, rollout, controls, multipliers)
            if solution is None:
                break
            controls, solved = solution, True
        if not solved:
            controls = clip_consistent(problem.state, guess, config.dt_s, vehicle)  # the shifted previous plan
            multipliers = None
        elif status != "ok":  # a later round failed: keep the last solved plan
            status = "ok"
        states = bicycle_rollout(problem.state, controls, config.dt_s, vehicle)
        breakdown = road_cost_terms(states, controls, problem, self.cost, tables)
        self._previous_controls = controls
        self._previous_multipliers = None if multipliers is None else _shift_multipliers(multipliers, horizon)
        self._previous_structure = structure
        return Plan(
            states=states,
            controls=controls,
            cost_breakdown={name: float(value) for name, value in breakdown.items()},
            solve_time_s=time.perf_counter() - started,
            status=status,
            rollouts=np.zeros((0, horizon + 1, 5)),
            rollout_weights=np.zeros(0),
        )

    def _solve(self, nlp: _RoadNLP, problem, frenet, tables, states, controls, multipliers):
        """``("ok", controls, (lam_x, lam_g) or None)`` or ``("failed: ...", None, None)``, from the guess
        ``controls`` and their rollout ``states``."""
        lbx, ubx = nlp.bounds(problem.state)
        arguments = {
            "x0": nlp.pack(states, controls),
            "p": nlp.parameters(problem, frenet, tables, self.config.horizon_steps),
            "lbx": lbx,
            "ubx": ubx,
            "lbg": 0.0,
            "ubg": 0.0,
        }
        solver = nlp.cold
        if multipliers is not None and nlp.warm_multipliers:
            solver = nlp.warm
            arguments.update(lam_x0=multipliers[0], lam_g0=multipliers[1])
        status, solved, found = self._run(solver, arguments, nlp, self.config.solver)
        if solved is None and self.config.solver == "fatrop" and self.config.ipopt_fallback:
            # fatrop is fast but less robust on hard steps (a stop-and-go merge); IPOPT retries from the same guess.
            retry, solved, found = self._run(nlp.fallback(), arguments, nlp, "ipopt")
            status = "ok" if solved is not None else f"{status}; {retry.removeprefix('failed: ')}"
        return status, solved, found

    def _run(self, solver, arguments: dict, nlp: _RoadNLP, name: str):
        try:
            solution = solver(**arguments)
        except RuntimeError as error:  # an evaluation error inside the solver
            return f"failed: {error}".splitlines()[0], None, None
        stats = solver.stats()
        label = "fatrop" if name == "fatrop" else "IPOPT"
        if not stats.get("success", False):
            outcome = stats.get("return_status", "unknown status")
            return f"failed: {label} {'return code ' if name == 'fatrop' else ''}{outcome}", None, None
        decision = np.asarray(solution["x"]).ravel()
        if not np.all(np.isfinite(decision)):
            return f"failed: {label} returned a non-finite solution", None, None
        solved = self.config.bounds.clip(nlp.unpack_controls(decision))
        if not nlp.warm_multipliers:
            return "ok", solved, None  # fatrop is warm-started from the primal guess only
        return "ok", solved, (np.asarray(solution["lam_x"]).ravel(), np.asarray(solution["lam_g"]).ravel())

    def _guess_controls(self) -> np.ndarray:
        if self._previous_controls is not None:
            return shift_one_step(self._previous_controls)
        return np.zeros((self.config.horizon_steps, 2))  # hold speed and steering

    def _nlp(self, structure: _Structure, footprint) -> _RoadNLP:
        key = (structure, footprint.width_m, tuple(footprint.offsets_m))
        if key not in self._nlps:
            self._nlps[key] = _RoadNLP(structure, self.config, self.cost, footprint)
        return self._nlps[key]


def _shift_multipliers(multipliers: tuple[np.ndarray, np.ndarray], horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """The next step's multipliers, shifted by one stage: the bounds of ``[x_k, u_k]`` (the last stage's
    control repeated; x_0's, of a fixed variable, are unused) and the dynamics defects ``(H, 5)``."""
    lam_x, lam_g = multipliers
    stages, last = lam_x[: 7 * horizon].reshape(horizon, 7), lam_x[7 * horizon :]
    shifted = np.vstack((stages[1:], np.concatenate((last, stages[-1, 5:]))))
    return np.concatenate((shifted.ravel(), last)), shift_one_step(lam_g.reshape(horizon, 5)).ravel()


def road_spec_config(config_type, spec: RoadPlannerSpec, planner_name: str, **options: Any):
    """``config_type`` with the road spec's horizon, step, vehicle and control box, and ``options`` (unknown ones raise)."""
    valid = sorted(set(config_type.__dataclass_fields__) - ROAD_SPEC_FIELDS)
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(f"unknown {planner_name} option(s) {', '.join(unknown)}; valid: {', '.join(valid)}")
    config = config_type(
        horizon_steps=spec.horizon_steps, dt_s=spec.dt_s, bounds=spec.vehicle.control_bounds, vehicle=spec.vehicle
    )
    return replace(config, **options)


def make_road_casadi_mpc(spec: RoadPlannerSpec, **options: Any) -> RoadCasadiMPCPlanner:
    """Entry-point factory (``bicycle_road``): options are ``RoadCasadiMPCConfig`` fields (unknown ones raise)."""
    return RoadCasadiMPCPlanner(road_spec_config(RoadCasadiMPCConfig, spec, "casadi_mpc", **options), spec.cost)
