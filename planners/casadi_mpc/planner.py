"""Gradient MPC: the planning problem as a multiple-shooting NLP, solved by IPOPT through CasADi.

The NLP has the same unicycle dynamics and the same cost terms as MPPI, written symbolically in
``pa_compare.costs.symbolic`` with the predictability term in closed form (Gaussian KL, and the
``variational`` or ``weighted`` mixture KL):

    min_{U, X}  J(X, U)   s.t.  x_0 = state,  x_{k+1} = f(x_k, u_k),  low <= u_k <= high.

It is built once per problem structure (number of prediction modes and obstacles) and kept; the
state, goal, prediction (weights, means, covariance entries) and obstacles are NLP parameters set at
every step. The first call solves cold from a constant mid-range control; later calls warm start
from the previous solution shifted by one step (primal and multipliers). A failed solve (IPOPT
status other than success, or an evaluation error) is reported in ``Plan.status`` and the planner
executes the shifted previous plan instead; the closed loop goes on and counts the failure.

Predictability modes (issue 13, ``CasadiMPCConfig.predictability``; ``pa_compare.costs.predictability_modes``).
``fixed`` is the NLP above, unchanged. With ``J`` every term but the KL and ``K = sum_k gamma^k KL_k``
(lambda = 1), and a *probe cloud* (``pa_compare.costs.predictability_modes.probe_cloud_costs``, shared
with the convex QP): ``PROBE_SAMPLES`` control sequences around a reference plan (the
plan itself and perturbations ``N(0, PROBE_COVARIANCE)``, clipped into the bounds; the unicycle MPPI's
noise), costed with the numpy evaluator, so the scale-free rules of the MPPI modes apply unchanged:

- ``adaptive``: one solve of ``J + lambda_t K`` with ``lambda_t = adaptive_lambda(mode, J, K, closeness)``
  over the cloud around the warm start (the shifted previous plan), ``closeness`` of that plan to the
  other agents' predicted discs, the same function as MPPI's, always with the ``spread`` rule
  (``rho * IQR(J) / IQR(K)``): MPPI's default ``weight_shift`` rule measures how far the KL moves
  importance weights, and a gradient planner has none (docs/design.md, "Predictability modes").
- ``lexicographic`` (the epsilon-constraint): two solves. First ``J* = min J``; then ``min K`` subject
  to ``J <= J* + slack * (median J - min J)``, the spread over the cloud around the task optimum
  ``U*`` (which is in the cloud): MPPI's feasible set ``J_m <= min J + slack (median J - min J)``
  with the cloud for the samples. The second solve starts from ``U*`` (feasible); if it fails, ``U*``
  is executed (status ``ok (lexicographic: task optimum, KL solve failed: ...)``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.horizon import shift_one_step
from pa_compare.core.types import Plan, PlanningProblem
from pa_compare.core.validation import check_positive, check_positive_int
from pa_compare.costs.predictability_modes import (
    FIXED,
    PROBE_SEED,
    PredictabilityMode,
    adaptive_lambda,
    conflict_closeness,
    probe_cloud_costs,
)
from pa_compare.costs.symbolic import check_closed_form_method, symbolic_cost_terms
from pa_compare.costs.unicycle import CostConfig, check_problem_horizon, evaluate_cost_terms
from pa_compare.planning.interface import PlannerSpec
from planners.warm_start import SPEC_FIELDS, config_for_spec, initial_guess


def ipopt_settings(config) -> tuple[dict, dict]:
    """IPOPT's options for a cold and for a warm-started solve, from ``config``'s iteration limit and
    tolerances (shared by the unicycle and the road MPC). The warm set starts near the previous
    solution's barrier: pushing the shifted primal and multipliers back into the interior would undo it."""
    cold = {
        "print_level": 0,
        "sb": "yes",
        "max_iter": config.max_iterations,
        "tol": config.tolerance,
        "acceptable_tol": config.acceptable_tolerance,
        "acceptable_iter": config.acceptable_iterations,
    }
    warm = {
        **cold,
        "warm_start_init_point": "yes",
        "warm_start_bound_push": 1e-9,
        "warm_start_mult_bound_push": 1e-9,
        "mu_init": 1e-6,
    }
    return cold, warm


@dataclass(frozen=True)
class CasadiMPCConfig:
    """Settings of the gradient MPC.

    Attributes:
        horizon_steps, dt_s, bounds: as the scenario's ``PlannerSpec``.
        max_iterations: IPOPT iteration cap per solve.
        tolerance: IPOPT's convergence tolerance (``tol``).
        acceptable_tolerance, acceptable_iterations: IPOPT also stops, successfully, after this many
            consecutive iterates within this looser tolerance (``acceptable_tol``, ``acceptable_iter``),
            which ends slow tails of iterations near a nonsmooth point with a usable plan.
        warm_start: warm start from the shifted previous solution (primal and multipliers).
        initial_speed_fraction: the cold-start guess drives at ``low + fraction (high - low)`` m/s.
        ipopt_options: extra IPOPT options (``{"linear_solver": "mumps"}``...), applied last.
        predictability: ``fixed`` (default, the NLP of before issue 13), ``adaptive`` or
            ``lexicographic`` (see the module docstring); ``cost.predictability_weight`` is then not read.
    """

    horizon_steps: int = 20
    dt_s: float = 0.2
    bounds: ControlBounds = ControlBounds()
    max_iterations: int = 200
    tolerance: float = 1e-6
    acceptable_tolerance: float = 1e-4
    acceptable_iterations: int = 5
    warm_start: bool = True
    initial_speed_fraction: float = 0.5
    ipopt_options: dict[str, Any] = field(default_factory=dict)
    predictability: PredictabilityMode = FIXED

    def __post_init__(self) -> None:
        if not isinstance(self.predictability, PredictabilityMode):
            raise ValueError(f"predictability: expected a PredictabilityMode, got {self.predictability!r}")
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)
        check_positive_int("max_iterations", self.max_iterations)
        check_positive("tolerance", self.tolerance)
        check_positive("acceptable_tolerance", self.acceptable_tolerance)
        check_positive_int("acceptable_iterations", self.acceptable_iterations)
        if not 0.0 <= self.initial_speed_fraction <= 1.0:
            raise ValueError(f"initial_speed_fraction: must be in [0, 1], got {self.initial_speed_fraction}")


@dataclass(frozen=True)
class _Structure:
    """What fixes the NLP's shape: the number of prediction modes (0: no term) and obstacles."""

    modes: int
    obstacles: int


class _NLP:
    """One built NLP: its solvers (cold and warm) and how to pack its parameters."""

    def __init__(self, structure: _Structure, config: CasadiMPCConfig, cost: CostConfig) -> None:
        horizon = config.horizon_steps
        mode = config.predictability.kind
        self.structure = structure
        controls = ca.SX.sym("u", horizon, 2)
        states_free = ca.SX.sym("x", horizon, 3)
        state0 = ca.SX.sym("x0", 1, 3)
        goal = ca.SX.sym("goal", 2, 1)
        parameters = [state0.T, goal]
        prediction = None
        if structure.modes:
            weights = ca.SX.sym("w", horizon, structure.modes)
            means = ca.SX.sym("mu", horizon, 2 * structure.modes)
            covs = ca.SX.sym("cov", horizon, 3 * structure.modes)
            parameters += [ca.vec(weights), ca.vec(means), ca.vec(covs)]
            prediction = (
                [[weights[k, i] for i in range(structure.modes)] for k in range(horizon)],
                [[means[k, 2 * i : 2 * i + 2].T for i in range(structure.modes)] for k in range(horizon)],
                [[tuple(covs[k, 3 * i + j] for j in range(3)) for i in range(structure.modes)] for k in range(horizon)],
            )
        obstacles = None
        if structure.obstacles:
            centres = ca.SX.sym("c", horizon, 2 * structure.obstacles)
            radii = ca.SX.sym("r", structure.obstacles)
            parameters += [ca.vec(centres), radii]
            obstacles = (
                [[centres[k, 2 * o : 2 * o + 2].T for o in range(structure.obstacles)] for k in range(horizon)],
                [radii[o] for o in range(structure.obstacles)],
            )
        states = ca.vertcat(state0, states_free)
        terms = symbolic_cost_terms(states, controls, goal, cost, prediction, obstacles)
        if mode != "fixed":
            # [lambda_t, the task bound]: set per solve (adaptive reads the first, lexicographic the second).
            mode_values = ca.SX.sym("mode", 2)
            parameters.append(mode_values)
        defects = []
        for k in range(horizon):
            x, u = states[k, :], controls[k, :]
            step = ca.horzcat(
                x[0] + u[0] * ca.cos(x[2]) * config.dt_s,
                x[1] + u[0] * ca.sin(x[2]) * config.dt_s,
                x[2] + u[1] * config.dt_s,
            )
            defects.append((states[k + 1, :] - step).T)
        self.num_controls = 2 * horizon
        self.num_constraints = 3 * horizon
        # Kept for tests and for users who want the NLP's pieces (e.g. its derivatives).
        self.decision = ca.vertcat(ca.vec(controls), ca.vec(states_free))
        self.parameter_vector = ca.vertcat(*parameters)
        self.objective = sum(terms.values())
        if mode != "fixed":
            task = sum(value for name, value in terms.items() if name != "predictability")
            kl = terms["predictability"]
            self.objective = task + mode_values[0] * kl if mode == "adaptive" else task
        problem = {"x": self.decision, "p": self.parameter_vector, "f": self.objective, "g": ca.vertcat(*defects)}
        base, warm = ipopt_settings(config)
        options = {"print_time": False, "error_on_fail": False}
        self.cold = ca.nlpsol(
            "casadi_mpc_cold", "ipopt", problem, {**options, "ipopt": {**base, **config.ipopt_options}}
        )
        self.warm = ca.nlpsol(
            "casadi_mpc_warm", "ipopt", problem, {**options, "ipopt": {**warm, **config.ipopt_options}}
        )
        self.kl_solver = None
        if mode == "lexicographic" and structure.modes:
            # The epsilon-constraint solve: min K s.t. the dynamics and J <= bound.
            constrained = {**problem, "f": kl, "g": ca.vertcat(*defects, task - mode_values[1])}
            self.kl_solver = ca.nlpsol(
                "casadi_mpc_lexicographic", "ipopt", constrained, {**options, "ipopt": {**base, **config.ipopt_options}}
            )
            self.kl_lbg = np.concatenate((np.zeros(3 * horizon), [-np.inf]))
            self.kl_ubg = np.zeros(3 * horizon + 1)
        low = np.tile(np.asarray(config.bounds.low, float), (horizon, 1))
        high = np.tile(np.asarray(config.bounds.high, float), (horizon, 1))
        self.lbx = np.concatenate((low.T.ravel(), np.full(3 * horizon, -np.inf)))
        self.ubx = np.concatenate((high.T.ravel(), np.full(3 * horizon, np.inf)))

    def parameters(
        self, problem: PlanningProblem, horizon: int, mode_values: tuple[float, float] | None = None
    ) -> np.ndarray:
        """The parameter vector for ``problem`` (column-major, as ``casadi.vec``); ``mode_values``
        ``(lambda_t, task bound)`` for a non-fixed predictability mode."""
        pieces = [problem.state, problem.goal]
        if self.structure.modes:
            prediction = problem.ego_prediction
            covs = prediction.covariances[:horizon]
            entries = np.stack((covs[..., 0, 0], covs[..., 0, 1], covs[..., 1, 1]), axis=-1)  # (H, G, 3)
            pieces += [
                prediction.weights[:horizon].ravel(order="F"),
                prediction.means[:horizon].reshape(horizon, -1).ravel(order="F"),
                entries.reshape(horizon, -1).ravel(order="F"),
            ]
        if self.structure.obstacles:
            pieces += [
                problem.obstacles.centres[:horizon].reshape(horizon, -1).ravel(order="F"),
                problem.obstacles.radii,
            ]
        if mode_values is not None:
            pieces.append(np.asarray(mode_values, float))
        return np.concatenate([np.asarray(piece, float).ravel() for piece in pieces])

    def pack(self, controls: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Decision vector from ``(H, 2)`` controls and ``(H + 1, 3)`` states."""
        return np.concatenate((controls.ravel(order="F"), states[1:].ravel(order="F")))

    def unpack_controls(self, decision: np.ndarray, horizon: int) -> np.ndarray:
        return decision[: self.num_controls].reshape((horizon, 2), order="F")


@dataclass
class CasadiMPCPlanner:
    """Receding-horizon NLP planner; ``plan`` returns a ``Plan`` and advances the warm start."""

    config: CasadiMPCConfig
    cost: CostConfig
    _nlps: dict[_Structure, _NLP] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self._check_cost()
        self.reset()

    def _check_cost(self) -> None:
        """Validate the cost and drop NLPs built for another one (their weights and terms are baked in)."""
        self._mode = self.config.predictability
        #: the predictability weight of the last plan (adaptive: lambda_t; lexicographic: nan).
        self.predictability_lambda = float(self.cost.predictability_weight)
        # A non-fixed mode builds its NLPs with the KL at lambda = 1 (K), the mode weighting it.
        self._build_cost = self.cost if self._mode.is_fixed else replace(self.cost, predictability_weight=1.0)
        if self._build_cost.predictability_weight > 0:
            check_closed_form_method(self.cost.kl_method)
        self._nlps.clear()
        self._nlp_cost = self.cost

    def reset(self) -> None:
        """Forget the warm start: the next call solves cold."""
        self._previous_controls: np.ndarray | None = None
        self._previous_multipliers: tuple[np.ndarray, np.ndarray] | None = None
        self._previous_structure: _Structure | None = None
        self._probe_rng = np.random.default_rng(PROBE_SEED)

    def plan(self, problem: PlanningProblem) -> Plan:
        started = time.perf_counter()
        horizon = self.config.horizon_steps
        check_problem_horizon(problem, horizon)
        if self.cost is not self._nlp_cost:  # e.g. a stage term rebuilt for a moving neighbour
            self._check_cost()
        structure = self._structure(problem)
        nlp = self._nlp(structure)
        guess_controls = self._guess_controls()
        guess_states = unicycle_rollout(problem.state, guess_controls, self.config.dt_s)
        mode_values, lexicographic = None, self._mode.kind == "lexicographic"
        if self._mode.kind == "adaptive":
            self.predictability_lambda = self._adaptive_lambda(problem, guess_controls, structure)
            mode_values = (self.predictability_lambda, 0.0)
        elif lexicographic:
            self.predictability_lambda = float("nan")
            mode_values = (0.0, 0.0)
        arguments = {
            "x0": nlp.pack(guess_controls, guess_states),
            "p": nlp.parameters(problem, horizon, mode_values),
            "lbx": nlp.lbx,
            "ubx": nlp.ubx,
            "lbg": 0.0,
            "ubg": 0.0,
        }
        warm = (
            self.config.warm_start and self._previous_multipliers is not None and structure == self._previous_structure
        )
        solver = nlp.warm if warm else nlp.cold
        if warm:
            lam_x, lam_g = self._previous_multipliers
            arguments.update(lam_x0=lam_x, lam_g0=lam_g)
        status, controls = self._solve(solver, arguments, nlp, horizon)
        if controls is None:
            controls = guess_controls  # the shifted previous plan (or the cold guess)
            self._previous_multipliers = None
        elif lexicographic and nlp.kl_solver is not None:
            status, controls = self._solve_lexicographic(problem, nlp, arguments, controls, horizon)
        states = unicycle_rollout(problem.state, controls, self.config.dt_s)
        if self._mode.is_fixed:
            breakdown = evaluate_cost_terms(states, controls, problem, self.cost)
        else:  # the KL with the weight the mode used (adaptive: lambda_t; lexicographic: 1)
            breakdown = evaluate_cost_terms(states, controls, problem, self._build_cost)
            weight = self.predictability_lambda if self._mode.kind == "adaptive" else 1.0
            breakdown["predictability"] = breakdown["predictability"] * weight
        self._previous_controls = controls
        self._previous_structure = structure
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

    def _solve(self, solver, arguments: dict, nlp: _NLP, horizon: int) -> tuple[str, np.ndarray | None]:
        """``("ok", controls)``, or ``("failed: ...", None)``."""
        try:
            solution = solver(**arguments)
        except RuntimeError as error:  # an evaluation error inside IPOPT
            return f"failed: {error}".splitlines()[0], None
        stats = solver.stats()
        if not stats.get("success", False):
            return f"failed: IPOPT {stats.get('return_status', 'unknown status')}", None
        decision = np.asarray(solution["x"]).ravel()
        controls = self.config.bounds.clip(nlp.unpack_controls(decision, horizon))
        self._previous_multipliers = (
            shift_bound_multipliers(np.asarray(solution["lam_x"]).ravel(), horizon),
            shift_defect_multipliers(np.asarray(solution["lam_g"]).ravel(), horizon),
        )
        return "ok", controls

    # --- the non-fixed predictability modes -------------------------------------------------------

    def _probe_costs(self, problem: PlanningProblem, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(J, K)`` ``(PROBE_SAMPLES,)`` over the probe cloud around ``controls`` (the first sample is
        ``controls`` itself), by the numpy evaluator with the KL at lambda = 1."""
        return probe_cloud_costs(
            problem, controls, self._build_cost, self.config.bounds, self.config.dt_s, self._probe_rng
        )

    def _adaptive_lambda(self, problem: PlanningProblem, guess: np.ndarray, structure: _Structure) -> float:
        if not structure.modes:
            return 0.0
        task, kl = self._probe_costs(problem, guess)
        closeness = 0.0
        if problem.obstacles is not None:
            positions = unicycle_rollout(problem.state, guess, self.config.dt_s)[1:, :2]
            closeness = conflict_closeness(positions, problem.obstacles.centres, problem.obstacles.radii)
        # The spread rule, whatever the mode's adaptive_rule: a gradient planner has no importance
        # weights for the weight_shift rule to shift (over the probe cloud with a borrowed relative
        # softmax temperature the single agent never reached B; docs/design.md).
        return adaptive_lambda(replace(self._mode, adaptive_rule="spread"), task, kl, closeness)

    def _solve_lexicographic(
        self, problem: PlanningProblem, nlp: _NLP, arguments: dict, task_optimum: np.ndarray, horizon: int
    ) -> tuple[str, np.ndarray]:
        """The epsilon-constraint solve from the task optimum ``U*``: ``min K`` s.t. ``J <= J* + slack * spread``."""
        task, _ = self._probe_costs(problem, task_optimum)
        best = float(task[0])  # J(U*): the cloud's first sample
        # lexicographic_feasible's threshold, min J + slack (median J - min J), with J* for min J.
        spread = float(np.median(task) - task.min()) if np.isfinite(task).all() else 0.0
        bound = best + self._mode.slack * max(spread, 0.0)
        states = unicycle_rollout(problem.state, task_optimum, self.config.dt_s)
        constrained = {
            **{key: arguments[key] for key in ("lbx", "ubx")},
            "x0": nlp.pack(task_optimum, states),
            "p": nlp.parameters(problem, horizon, (0.0, bound)),
            "lbg": nlp.kl_lbg,
            "ubg": nlp.kl_ubg,
        }
        try:
            solution = nlp.kl_solver(**constrained)
        except RuntimeError as error:
            return f"ok (lexicographic: task optimum, KL solve failed: {error})".splitlines()[0], task_optimum
        stats = nlp.kl_solver.stats()
        if not stats.get("success", False):
            reason = stats.get("return_status", "unknown status")
            return f"ok (lexicographic: task optimum, KL solve failed: IPOPT {reason})", task_optimum
        decision = np.asarray(solution["x"]).ravel()
        return "ok", self.config.bounds.clip(nlp.unpack_controls(decision, horizon))

    def _guess_controls(self) -> np.ndarray:
        return initial_guess(
            self._previous_controls, self.config.bounds, self.config.horizon_steps, self.config.initial_speed_fraction
        )

    def _structure(self, problem: PlanningProblem) -> _Structure:
        modes = 0
        if problem.ego_prediction is not None and self._build_cost.predictability_weight > 0:
            modes = problem.ego_prediction.num_modes
        obstacles = 0 if problem.obstacles is None else int(problem.obstacles.radii.size)
        return _Structure(modes, obstacles)

    def _nlp(self, structure: _Structure) -> _NLP:
        if structure not in self._nlps:
            self._nlps[structure] = _NLP(structure, self.config, self._build_cost)
        return self._nlps[structure]


def shift_bound_multipliers(values: np.ndarray, horizon: int) -> np.ndarray:
    """Bound multipliers of the next step: each block shifted by one step, the last step repeated.

    The decision vector is ``[vec(U) (H x 2), vec(X_1..H) (H x 3)]``, ``vec`` column-major, so both
    blocks are column-major ``(H, n)`` matrices.
    """
    controls = values[: 2 * horizon].reshape((horizon, 2), order="F")
    states = values[2 * horizon :].reshape((horizon, 3), order="F")
    return np.concatenate([shift_one_step(block).ravel(order="F") for block in (controls, states)])


def shift_defect_multipliers(values: np.ndarray, horizon: int) -> np.ndarray:
    """Dynamics multipliers of the next step; the defects are stacked step by step (row-major ``(H, 3)``)."""
    return shift_one_step(values.reshape((horizon, 3))).ravel()


CASADI_MPC_OPTIONS: frozenset[str] = frozenset(CasadiMPCConfig.__dataclass_fields__) - SPEC_FIELDS


def casadi_mpc_config(spec: PlannerSpec, **options: Any) -> CasadiMPCConfig:
    """``CasadiMPCConfig`` for ``spec`` with ``options`` (``CASADI_MPC_OPTIONS``; unknown ones raise)."""
    return config_for_spec(CasadiMPCConfig, spec, "casadi_mpc", **options)


def make_casadi_mpc(spec: PlannerSpec, **options: Any) -> CasadiMPCPlanner:
    """Entry-point factory: options are ``CasadiMPCConfig`` fields (unknown ones raise)."""
    return CasadiMPCPlanner(casadi_mpc_config(spec, **options), spec.cost)
