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
segments, the collision constants and the KL's quadratic form are NLP parameters. A failed solve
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

    def fallback(self):
        """IPOPT on the same NLP (cold options), built on first use: the retry after a failed fatrop solve."""
        if self._fallback is None:
            self._fallback = ca.nlpsol("road_mpc_fallback", "ipopt", self._problem, self._ipopt_options)
        return self._fallback

    def bounds(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``lbx, ubx``: x_0 fixed at ``state``, the control box, the speed and steering limits."""
        horizon = self.horizon
        low = np.concatenate((np.tile(np.concatenate((self.state_low, self.control_low)), horizon), self.state_low))
        high = np.concatenate((np.tile(np.concatenate((self.state_high, self.control_high)), horizon), self.state_high))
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
            positions = bicycle_rollout(problem.state, controls, config.dt_s, vehicle)[:, :2]
            frenet = frenet_segments(problem.reference, positions)
            if segments is not None and np.array_equal(frenet, segments):
                break  # the solution lies on the segments it was solved on
            segments = frenet
            status, solution, multipliers = self._solve(nlp, problem, frenet, tables, controls, multipliers)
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

    def _solve(self, nlp: _RoadNLP, problem, frenet, tables, controls, multipliers):
        """``("ok", controls, (lam_x, lam_g))`` or ``("failed: ...", None, None)``."""
        lbx, ubx = nlp.bounds(problem.state)
        arguments = {
            "x0": nlp.pack(self._states_of(problem, controls), controls),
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
        return "ok", solved, (np.asarray(solution["lam_x"]).ravel(), np.asarray(solution["lam_g"]).ravel())

    def _states_of(self, problem: RoadPlanningProblem, controls: np.ndarray) -> np.ndarray:
        return bicycle_rollout(problem.state, controls, self.config.dt_s, self.config.vehicle)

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
