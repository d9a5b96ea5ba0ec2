"""Game-theoretic prediction: the joint dynamic game of all agents, solved for an equilibrium.

The game (N unicycle players, horizon ``H`` steps of ``dt_s``). Player ``i`` chooses its controls
``u_i,0..H-1`` and (multiple shooting) its states ``x_i,1..H``; its cost is

    J_i = sum_{k=1..H} goal_weight sqrt(||p_i,k - g_i||^2 + eps^2)                      (goal)
        + sum_{k=0..H-1} speed_weight v^2 + turn_rate_weight omega^2                   (effort)
        + sum_{k=1..H-1} acceleration_weight ((v_k - v_k-1)/dt)^2
                         + turn_acceleration_weight ((omega_k - omega_k-1)/dt)^2       (smoothness)
        + sum_{j != i} C_ij                                                            (shared terms)

subject to its own dynamics (forward Euler unicycle, control box) and the **shared** separation
constraints of every pair, softened by a slack ``s_ij,k >= 0`` with an L1 penalty:

    ||p_i,k - p_j,k||^2 + s_ij,k >= separation_m^2,    k = 1..H.

The shared pair term ``C_ij = C_ji = slack_penalty sum_k s_ij,k - rotation_reward R_ij`` is the same
in both players' costs. Every player's cost is its own separable part plus shared terms, and the
constraints are shared, so this is a potential game with potential ``Phi = sum_i J_i^own +
sum_{i<j} C_ij``: the KKT conditions of the single NLP "minimise Phi subject to all constraints" are,
row by row, the KKT conditions of every player's problem with common multipliers on the shared
constraints. A local solution of the joint NLP is therefore a *variational* generalised Nash
equilibrium. We solve that NLP with CasADi + IPOPT (``GameConfig.solver = "ipopt"``, the reference)
or, in the stage-wise OCP form of ``pa_compare.prediction.game_stagewise``, with fatrop
(``"fatrop"``), or with the Riccati-based interior point of ``pa_compare.prediction.game_newton``
(``"newton"``, the same NLP and variables); ``tests/prediction/test_game.py`` re-derives every
player's KKT conditions independently at the returned point, for every solver.

Symmetry breaking (tie-break, documented and deterministic). In a symmetric swap "all pass left" and
"all pass right" are equally good equilibria, and which one a solver returns depends on rounding and
on small start perturbations. ``R_ij = sum_k w(|r_k|) sin(angle from r_k to r_k+1)`` rewards the
counter-clockwise rotation of the pair's relative vector ``r = p_j - p_i`` while the pair is close
(``w(d) = exp(-d^2 / (2 rotation_range_m^2))``), so the tie is always broken the same way: pairs
rotate counter-clockwise about each other, every agent passes the others on the same side (a
"roundabout"). The reward is small against the goal term: it decides ties, not routes. For the same
joint state the solver returns the same bits (IPOPT with MUMPS, fatrop and newton are deterministic).

Warm start and failure. Each solve starts from the previous solution shifted by one step (last
control repeated; IPOPT also from the shifted multipliers); the solver is capped at ``max_iterations``. If it does not converge, the model returns
the shifted previous solution and says so in ``status`` (the closed loop never waits on a solver).
``"newton"`` continues a capped solve after an episode's first (``continued_solver``) up to
``cold_start_restarts`` more times the cap before it falls back: its iterations are cheap, and at the
cap it was still converging (docs/benchmarks.md, "Newton without extra fallbacks").

Prediction: agent ``i`` is predicted as ``N(p_i,k, prediction_std_m^2 I)`` around its equilibrium
positions ``k = 1..H``. The model is queried once per step and the result shared by every agent.
"""

from __future__ import annotations

import functools
import threading
import time
from dataclasses import dataclass
from itertools import combinations

import casadi as ca
import numpy as np

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.horizon import shift_one_step
from pa_compare.core.types import Prediction
from pa_compare.core.validation import (
    check_finite,
    check_integer,
    check_non_negative,
    check_positive,
    check_positive_int,
)

GOAL_DISTANCE_SMOOTHING_M = 0.1  # eps of the smoothed distance: differentiable at the goal
_ROTATION_NORM_EPS_M2 = 1e-6  # keeps the rotation term finite if two positions coincide
GAME_SOLVERS: tuple[str, ...] = ("ipopt", "fatrop", "newton")  # GameConfig.solver; "ipopt" is the reference


@dataclass(frozen=True)
class GameConfig:
    """Weights and solver settings of the game (module docstring gives the formulas).

    Attributes:
        separation_m: required distance between any two agents' centres at every predicted step (m).
        goal_weight: weight of the smoothed distance to the goal (1/m).
        speed_weight, turn_rate_weight: quadratic effort on v (s^2/m^2) and omega (s^2/rad^2).
        acceleration_weight, turn_acceleration_weight: quadratic weight on the control changes per
            second, which keeps the predicted trajectories smooth.
        slack_penalty: L1 penalty per m^2 of separation slack (soft constraints stay feasible from
            any state the closed loop produces).
        rotation_reward: weight of the counter-clockwise pair rotation reward (the tie-break).
        rotation_range_m: distance scale of the rotation reward's closeness weight (m).
        prediction_std_m: std of every predicted position (m); the prediction covariance is
            ``prediction_std_m^2 I`` at every step.
        max_iterations: the solver's iteration cap per solve.
        cold_start_restarts: a cold solve (the first after ``reset``, with no warm start) that hits
            the cap is continued from its last iterate up to this many times, because the straight-line
            guess can be far from any equilibrium; IPOPT's and fatrop's later solves are never restarted.
            ``"newton"`` continues every later solve (warm, or cold after a fallback) that hits the cap
            from its whole primal-dual iterate, up to this many times the cap more (``continued_solver``):
            a solve that converged within the cap is unchanged, one that did not may now converge.
        tolerance: the solver's convergence tolerance (IPOPT ``tol``, fatrop ``tol``, newton's scaled
            NLP error, IPOPT's definition).
        solver: ``"ipopt"`` (default and reference: the agent-major NLP solved by IPOPT + MUMPS with
            a primal-dual warm start) or ``"fatrop"`` (the stage-wise formulation of
            ``pa_compare.prediction.game_stagewise`` solved by fatrop's Riccati-based interior point).
            or ``"newton"`` (``pa_compare.prediction.game_newton``: this module's NLP solved by a
            compiled primal-dual interior point with a stage-wise Riccati factorisation, warm-started
            primal-dual like the reference). All return equilibria in the same layout, with
            multipliers that satisfy the reference KKT conditions; fatrop is not the default because
            it measured slower and fell back more often, newton because from far-off states it can
            reach a different local equilibrium than IPOPT, which changes closed loops
            (docs/benchmarks.md, "Game solvers").
    """

    separation_m: float = 1.4
    goal_weight: float = 1.0
    speed_weight: float = 0.05
    turn_rate_weight: float = 0.5
    acceleration_weight: float = 1.0
    turn_acceleration_weight: float = 0.5
    slack_penalty: float = 200.0
    rotation_reward: float = 2.0
    rotation_range_m: float = 3.0
    prediction_std_m: float = 0.2
    max_iterations: int = 60
    cold_start_restarts: int = 4
    tolerance: float = 1e-6
    solver: str = "ipopt"

    def __post_init__(self) -> None:
        if self.solver not in GAME_SOLVERS:
            raise ValueError(f"solver: unknown game solver {self.solver!r}; valid: {', '.join(GAME_SOLVERS)}")
        check_positive("separation_m", self.separation_m)
        for name in (
            "goal_weight",
            "speed_weight",
            "turn_rate_weight",
            "acceleration_weight",
            "turn_acceleration_weight",
            "rotation_reward",
        ):
            check_non_negative(name, getattr(self, name))
        check_positive("slack_penalty", self.slack_penalty)
        check_positive("rotation_range_m", self.rotation_range_m)
        check_positive("prediction_std_m", self.prediction_std_m)
        check_positive_int("max_iterations", self.max_iterations)
        check_integer("cold_start_restarts", self.cold_start_restarts, 0)
        check_positive("tolerance", self.tolerance)


@dataclass(frozen=True)
class GameSolution:
    """One solve of the game at one joint state.

    Attributes:
        states: ``(N, H + 1, 3)`` equilibrium states; ``states[:, 0]`` is the observed joint state.
        controls: ``(N, H, 2)`` equilibrium controls.
        slacks: ``(P, H)`` separation slack (m^2) per pair (``pairs`` order) and step ``1..H``.
        pairs: the ``P`` agent pairs ``(i, j)``, ``i < j``, in lexicographic order.
        prediction_std_m: the std of every predicted position (m).
        status: ``"ok"``, or what went wrong and what was returned instead.
        iterations: solver iterations of this solve.
        solve_time_s: wall-clock time of this solve (never written to recordings).
        primal: the solver's flat variable vector; constraint_multipliers, bound_multipliers: its
            multipliers (CasADi sign convention). ``None`` when the solution is a fallback.
    """

    states: np.ndarray
    controls: np.ndarray
    slacks: np.ndarray
    pairs: tuple[tuple[int, int], ...]
    prediction_std_m: float
    status: str
    iterations: int
    solve_time_s: float
    primal: np.ndarray | None = None
    constraint_multipliers: np.ndarray | None = None
    bound_multipliers: np.ndarray | None = None

    @property
    def num_agents(self) -> int:
        return self.states.shape[0]

    @property
    def means(self) -> np.ndarray:
        """``(N, H, 2)`` predicted positions at steps ``1..H`` (m)."""
        return self.states[:, 1:, :2]

    @property
    def covariances(self) -> np.ndarray:
        """``(N, H, 2, 2)`` the fixed prediction covariance of every agent and step (m^2)."""
        num_agents, horizon = self.means.shape[:2]
        return np.broadcast_to(self.prediction_std_m**2 * np.eye(2), (num_agents, horizon, 2, 2)).copy()

    def prediction_of(self, agent: int) -> Prediction:
        """The Gaussian prediction of ``agent``: ``N(p_agent,k, prediction_std_m^2 I)``, ``k = 1..H``."""
        return Prediction.gaussian(self.means[agent], self.covariances[agent])


@dataclass(frozen=True)
class VariableLayout:
    """Where each block sits in the flat NLP vectors (documented so tests can rebuild the KKT system).

    Variables: for agent ``i`` the block ``agent_slices[i]`` holds ``[x_1..x_H (3 each, step-major),
    u_0..u_H-1 (2 each, step-major)]``; then all slacks, pair-major (``pairs`` order), step-minor.
    Constraints: agent ``i``'s dynamics ``x_k+1 - f(x_k, u_k)`` (3 each, step-major), agents in order;
    then one separation row ``||p_i,k - p_j,k||^2 + s_ij,k`` per pair and step ``k = 1..H``.
    Parameters: the joint state ``(N, 3)`` then the goals ``(N, 2)``, each flattened row-major.
    """

    num_agents: int
    horizon_steps: int
    pairs: tuple[tuple[int, int], ...]

    @property
    def agent_size(self) -> int:
        return 5 * self.horizon_steps

    def agent_slice(self, agent: int) -> slice:
        return slice(agent * self.agent_size, (agent + 1) * self.agent_size)

    @property
    def slack_slice(self) -> slice:
        start = self.num_agents * self.agent_size
        return slice(start, start + len(self.pairs) * self.horizon_steps)

    def pair_slack_slice(self, pair_index: int) -> slice:
        start = self.slack_slice.start + pair_index * self.horizon_steps
        return slice(start, start + self.horizon_steps)

    @property
    def num_variables(self) -> int:
        return self.slack_slice.stop

    def dynamics_rows(self, agent: int) -> slice:
        return slice(agent * 3 * self.horizon_steps, (agent + 1) * 3 * self.horizon_steps)

    def separation_rows(self, pair_index: int) -> slice:
        start = self.num_agents * 3 * self.horizon_steps + pair_index * self.horizon_steps
        return slice(start, start + self.horizon_steps)

    @property
    def num_constraints(self) -> int:
        return self.num_agents * 3 * self.horizon_steps + len(self.pairs) * self.horizon_steps


class GamePredictionModel:
    """The shared game-theoretic prediction model of ``N`` agents; ``solve(joint_state)`` per step.

    Built once per episode (the symbolic NLP is compiled here); ``reset`` forgets the warm start.
    """

    def __init__(
        self,
        config: GameConfig,
        goals: np.ndarray,
        horizon_steps: int = 20,
        dt_s: float = 0.2,
        bounds: ControlBounds = ControlBounds(),
    ) -> None:
        """Args:
        config: weights and solver settings.
        goals: ``(N, 2)`` every agent's goal (m), N >= 2.
        horizon_steps, dt_s: the game's horizon and step.
        bounds: every agent's control box.
        """
        goals = check_finite("goals", np.asarray(goals, dtype=float))
        if goals.ndim != 2 or goals.shape[1] != 2 or goals.shape[0] < 2:
            raise ValueError(f"goals: expected shape (N, 2) with N >= 2, got {goals.shape}")
        self.config = config
        self.goals = goals
        self.horizon_steps = check_positive_int("horizon_steps", horizon_steps)
        self.dt_s = check_positive("dt_s", dt_s)
        self.bounds = bounds
        num_agents = goals.shape[0]
        self.layout = VariableLayout(num_agents, self.horizon_steps, tuple(combinations(range(num_agents), 2)))
        # One solver per thread: IPOPT's function objects keep per-call memory and statistics, and
        # two threads sharing one (a Dask worker with several threads) corrupt each other.
        self._solvers = _cached_solvers(
            config, num_agents, self.horizon_steps, self.dt_s, bounds, threading.get_ident()
        )
        self.reset()

    @property
    def num_agents(self) -> int:
        return self.layout.num_agents

    def reset(self) -> None:
        self._previous: GameSolution | None = None

    def solve(self, joint_state: np.ndarray) -> GameSolution:
        """The equilibrium from ``joint_state`` ``(N, 3)``; advances the warm start by one step."""
        started = time.perf_counter()
        joint_state = check_finite("joint_state", np.asarray(joint_state, dtype=float))
        if joint_state.shape != (self.num_agents, 3):
            raise ValueError(f"joint_state: expected shape ({self.num_agents}, 3), got {joint_state.shape}")
        guess = self._initial_guess(joint_state)
        parameters = np.concatenate((joint_state.ravel(), self.goals.ravel()))
        previous = self._previous
        warm = previous is not None and previous.primal is not None
        restarts = self.config.cold_start_restarts if previous is None else 0
        # newton continues a later solve that hits the cap from its whole primal-dual iterate instead
        # of falling back (docs/benchmarks.md, "Newton without extra fallbacks"); the first solve keeps
        # the restart loop below, so every solve that converged within the cap is unchanged
        extra = {"continuations": self.config.cold_start_restarts} if continued_solver(self.config, previous) else {}
        iterations = 0
        for _ in range(restarts + 1):
            outcome = self._solvers.solve(guess, parameters, previous if warm else None, **extra)
            iterations += outcome.iterations
            converged = outcome.success and bool(np.all(np.isfinite(outcome.primal)))
            if converged or not outcome.hit_iteration_cap:
                break
            guess = outcome.primal  # continue where the capped solve stopped
        if converged:
            solution = self._unpack(
                joint_state,
                outcome.primal,
                "ok",
                iterations,
                started,
                outcome.constraint_multipliers,
                outcome.bound_multipliers,
            )
        else:
            solution = self._fallback(joint_state, outcome.return_status, iterations, started)
        self._previous = solution
        return solution

    # --- internals -------------------------------------------------------------------------

    def _initial_guess(self, joint_state: np.ndarray) -> np.ndarray:
        """The shifted previous solution (re-rolled from the new state), or a straight run to each goal."""
        if self._previous is not None:
            controls = _shifted(self._previous.controls)
        else:
            controls = self._straight_controls(joint_state)
        return self._pack(joint_state, controls)

    def _straight_controls(self, joint_state: np.ndarray) -> np.ndarray:
        """``(N, H, 2)`` drive straight at 3/4 of top speed (no turning), stopping near the goal."""
        distance = np.linalg.norm(self.goals - joint_state[:, :2], axis=-1)
        top = 0.75 * self.bounds.high[0]
        speed = np.clip(distance / (self.horizon_steps * self.dt_s), self.bounds.low[0], top)
        controls = np.zeros((self.num_agents, self.horizon_steps, 2))
        controls[:, :, 0] = speed[:, None]
        return self.bounds.clip(controls)

    def _pack(self, joint_state: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Flat variable vector from controls ``(N, H, 2)``: states rolled out, slacks that fit them."""
        layout = self.layout
        packed = np.zeros(layout.num_variables)
        states = np.stack([unicycle_rollout(joint_state[i], controls[i], self.dt_s) for i in range(self.num_agents)])
        for agent in range(self.num_agents):
            packed[layout.agent_slice(agent)] = np.concatenate((states[agent, 1:].ravel(), controls[agent].ravel()))
        for index, (i, j) in enumerate(layout.pairs):
            gaps = np.sum((states[i, 1:, :2] - states[j, 1:, :2]) ** 2, axis=-1)
            packed[layout.pair_slack_slice(index)] = np.maximum(self.config.separation_m**2 - gaps, 0.0)
        return packed

    def _unpack(self, joint_state, primal, status, iterations, started, lam_g=None, lam_x=None) -> GameSolution:
        layout, horizon = self.layout, self.horizon_steps
        states = np.empty((self.num_agents, horizon + 1, 3))
        controls = np.empty((self.num_agents, horizon, 2))
        for agent in range(self.num_agents):
            block = primal[layout.agent_slice(agent)]
            states[agent, 0] = joint_state[agent]
            states[agent, 1:] = block[: 3 * horizon].reshape(horizon, 3)
            controls[agent] = block[3 * horizon :].reshape(horizon, 2)
        slacks = primal[layout.slack_slice].reshape(len(layout.pairs), horizon)
        return GameSolution(
            states=states,
            controls=controls,
            slacks=slacks,
            pairs=layout.pairs,
            prediction_std_m=self.config.prediction_std_m,
            status=status,
            iterations=iterations,
            solve_time_s=time.perf_counter() - started,
            primal=primal,
            constraint_multipliers=lam_g,
            bound_multipliers=lam_x,
        )

    def _fallback(self, joint_state, reason, iterations, started) -> GameSolution:
        """The shifted previous solution re-rolled from the new state (or the straight run at first)."""
        guess = self._initial_guess(joint_state)
        source = "shifted previous solution" if self._previous is not None else "straight-line guess"
        solution = self._unpack(
            joint_state, guess, f"solver failed ({reason}); returned the {source}", iterations, started
        )
        return GameSolution(**{**solution.__dict__, "primal": None})


def continued_solver(config: GameConfig, previous: GameSolution | None) -> bool:
    """Whether this solve may run past ``max_iterations``: newton, after the first solve of an episode.

    A newton iteration costs 7-18x less than an IPOPT iteration, and in the closed loop at lambda 0
    most of newton's extra fallbacks were solves still converging at the cap (then the next solve,
    cold, hit it again); continuing them ``cold_start_restarts`` more times the cap from the whole
    primal-dual iterate converged in every captured case (docs/benchmarks.md).
    """
    return config.solver == "newton" and previous is not None


def shift_variables(values: np.ndarray, layout: VariableLayout) -> np.ndarray:
    """A flat variable-shaped vector (primal or bound multipliers) shifted one step earlier.

    Every per-step block (states, controls, slacks) drops its first step and repeats its last.
    """
    horizon = layout.horizon_steps
    shifted = np.empty_like(values)
    for agent in range(layout.num_agents):
        block = values[layout.agent_slice(agent)]
        states, controls = block[: 3 * horizon], block[3 * horizon :]
        shifted[layout.agent_slice(agent)] = np.concatenate(
            (shift_one_step(states.reshape(horizon, 3)).ravel(), shift_one_step(controls.reshape(horizon, 2)).ravel())
        )
    for pair in range(len(layout.pairs)):
        slacks = values[layout.pair_slack_slice(pair)]
        shifted[layout.pair_slack_slice(pair)] = shift_one_step(slacks)
    return shifted


def shift_constraints(values: np.ndarray, layout: VariableLayout) -> np.ndarray:
    """A flat constraint-shaped vector (constraint multipliers) shifted one step earlier."""
    shifted = np.empty_like(values)
    for agent in range(layout.num_agents):
        rows = values[layout.dynamics_rows(agent)]
        shifted[layout.dynamics_rows(agent)] = shift_one_step(rows.reshape(-1, 3)).ravel()
    for pair in range(len(layout.pairs)):
        rows = values[layout.separation_rows(pair)]
        shifted[layout.separation_rows(pair)] = shift_one_step(rows)
    return shifted


def _shifted(controls: np.ndarray) -> np.ndarray:
    """``(N, H, 2)`` controls shifted one step earlier, the last one repeated."""
    return shift_one_step(controls, axis=1)


@dataclass(frozen=True)
class _Outcome:
    """One call of a compiled solver, in the reference layout (``VariableLayout``, CasADi signs)."""

    primal: np.ndarray
    constraint_multipliers: np.ndarray
    bound_multipliers: np.ndarray
    iterations: int
    success: bool
    return_status: str
    hit_iteration_cap: bool


@dataclass(frozen=True)
class _IpoptSolvers:
    """The reference: the agent-major NLP as a cold-start and a primal-dual warm-start IPOPT, and its bounds."""

    cold: ca.Function
    warm: ca.Function
    lower_x: np.ndarray
    upper_x: np.ndarray
    lower_g: np.ndarray
    upper_g: np.ndarray
    layout: VariableLayout

    def solve(self, guess: np.ndarray, parameters: np.ndarray, previous: GameSolution | None) -> _Outcome:
        """Solve from ``guess``; with ``previous`` (a converged solution), warm-start its shifted multipliers."""
        arguments = dict(p=parameters, lbx=self.lower_x, ubx=self.upper_x, lbg=self.lower_g, ubg=self.upper_g)
        solver = self.cold
        if previous is not None:
            # Primal-dual warm start: the shifted multipliers let IPOPT start near the central path.
            solver = self.warm
            arguments.update(
                lam_x0=shift_variables(previous.bound_multipliers, self.layout),
                lam_g0=shift_constraints(previous.constraint_multipliers, self.layout),
            )
        result = solver(x0=guess, **arguments)
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        return _Outcome(
            primal=np.asarray(result["x"]).ravel(),
            constraint_multipliers=np.asarray(result["lam_g"]).ravel(),
            bound_multipliers=np.asarray(result["lam_x"]).ravel(),
            iterations=int(stats.get("iter_count", 0)),
            success=bool(stats.get("success", False)),
            return_status=status,
            hit_iteration_cap=status == "Maximum_Iterations_Exceeded",
        )


@functools.lru_cache(maxsize=16)
def _cached_solvers(
    config: GameConfig, num_agents: int, horizon_steps: int, dt_s: float, bounds: ControlBounds, thread_id: int
):
    """Build once per thread and problem shape (~0.3 s): every episode of a sweep reuses it.

    The goals and the joint state are NLP parameters, so one compiled problem serves every start.
    CasADi functions are stateless between calls apart from their statistics, read right after each call.
    """
    layout = VariableLayout(num_agents, horizon_steps, tuple(combinations(range(num_agents), 2)))
    with _BUILD_LOCK:  # building (plugin loading, IPOPT set-up) is not safe in two threads at once
        if config.solver == "fatrop":
            from pa_compare.prediction.game_stagewise import build_fatrop_solvers

            return build_fatrop_solvers(config, layout, dt_s, bounds)
        if config.solver == "newton":
            from pa_compare.prediction.game_newton import build_newton_solvers

            return build_newton_solvers(config, layout, dt_s, bounds)
        return _build_ipopt_solvers(config, layout, dt_s, bounds)


_BUILD_LOCK = threading.Lock()


# IPOPT settings of a warm solve: start from the given multipliers, close to the previous barrier
# parameter, and barely pushed off the bounds (measured: half the iterations of a primal-only warm start).
_WARM_START_OPTIONS = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
    "mu_init": 1e-4,
}


def reference_problem(config: GameConfig, layout: VariableLayout, dt_s: float) -> dict:
    """The joint NLP ``{"x", "p", "f", "g"}`` in the reference (``VariableLayout``) order."""
    num_agents, horizon = layout.num_agents, layout.horizon_steps
    variables = ca.SX.sym("z", layout.num_variables)
    parameters = ca.SX.sym("p", 5 * num_agents)
    initial = ca.reshape(parameters[: 3 * num_agents], 3, num_agents).T  # (N, 3)
    goals = ca.reshape(parameters[3 * num_agents :], 2, num_agents).T  # (N, 2)
    states, controls = [], []
    for agent in range(num_agents):
        block = variables[layout.agent_slice(agent)]
        states.append([initial[agent, :].T] + [block[3 * k : 3 * k + 3] for k in range(horizon)])
        controls.append([block[3 * horizon + 2 * k : 3 * horizon + 2 * k + 2] for k in range(horizon)])
    slacks = [variables[layout.pair_slack_slice(index)] for index in range(len(layout.pairs))]
    objective = 0
    for agent in range(num_agents):
        objective += own_cost(config, states[agent], controls[agent], goals[agent, :].T, dt_s)
    for index, (i, j) in enumerate(layout.pairs):
        objective += pair_cost(config, states[i], states[j], slacks[index])
    constraints = []
    for agent in range(num_agents):
        for k in range(horizon):
            constraints.append(
                states[agent][k + 1] - unicycle_step_symbolic(states[agent][k], controls[agent][k], dt_s)
            )
    for index, (i, j) in enumerate(layout.pairs):
        for k in range(horizon):
            gap = states[i][k + 1][:2] - states[j][k + 1][:2]
            constraints.append(ca.dot(gap, gap) + slacks[index][k])
    return {"x": variables, "p": parameters, "f": objective, "g": ca.vertcat(*constraints)}


def reference_bounds(config: GameConfig, layout: VariableLayout, bounds: ControlBounds):
    """``lower_x, upper_x, lower_g, upper_g`` of the reference formulation (read-only arrays)."""
    num_agents, horizon = layout.num_agents, layout.horizon_steps
    lower_x = np.full(layout.num_variables, -np.inf)
    upper_x = np.full(layout.num_variables, np.inf)
    for agent in range(num_agents):
        start = layout.agent_slice(agent).start + 3 * horizon
        for k in range(horizon):
            lower_x[start + 2 * k : start + 2 * k + 2] = bounds.low
            upper_x[start + 2 * k : start + 2 * k + 2] = bounds.high
    lower_x[layout.slack_slice] = 0.0
    lower_g = np.zeros(layout.num_constraints)
    upper_g = np.zeros(layout.num_constraints)
    separation_rows = slice(num_agents * 3 * horizon, layout.num_constraints)
    lower_g[separation_rows] = config.separation_m**2
    upper_g[separation_rows] = np.inf
    for bound in (lower_x, upper_x, lower_g, upper_g):
        bound.flags.writeable = False
    return lower_x, upper_x, lower_g, upper_g


def _build_ipopt_solvers(
    config: GameConfig, layout: VariableLayout, dt_s: float, bounds: ControlBounds
) -> _IpoptSolvers:
    """The joint NLP as two IPOPT solvers (cold and warm start), with its variable and constraint bounds."""
    problem = reference_problem(config, layout, dt_s)
    options = {
        "expand": True,
        "print_time": False,
        "ipopt": {
            "print_level": 0,
            "sb": "yes",
            "max_iter": config.max_iterations,
            "tol": config.tolerance,
            "acceptable_tol": 1e-4,
            "acceptable_iter": 5,
            "mu_strategy": "adaptive",
        },
    }
    cold = ca.nlpsol("swap_game_cold", "ipopt", problem, options)
    warm = ca.nlpsol(
        "swap_game_warm", "ipopt", problem, {**options, "ipopt": {**options["ipopt"], **_WARM_START_OPTIONS}}
    )
    return _IpoptSolvers(cold, warm, *reference_bounds(config, layout, bounds), layout)


def unicycle_step_symbolic(state, control, dt_s: float):
    """The forward-Euler unicycle of ``pa_compare.core.dynamics`` on CasADi column vectors."""
    return ca.vertcat(
        state[0] + control[0] * ca.cos(state[2]) * dt_s,
        state[1] + control[0] * ca.sin(state[2]) * dt_s,
        state[2] + control[1] * dt_s,
    )


def own_cost(config: GameConfig, states, controls, goal, dt_s: float):
    """A player's separable cost: goal distance, effort and smoothness (states ``x_0..x_H``)."""
    cost = 0
    for k in range(1, len(states)):
        cost += goal_term(config, states[k][:2], goal)
    for k, control in enumerate(controls):
        cost += effort_term(config, control)
        if k > 0:
            cost += smoothness_term(config, control, controls[k - 1], dt_s)
    return cost


def pair_cost(config: GameConfig, states_i, states_j, slacks):
    """The shared term of a pair: slack penalty minus the counter-clockwise rotation reward."""
    cost = config.slack_penalty * ca.sum1(slacks)
    if config.rotation_reward > 0:
        for k in range(len(states_i) - 1):
            before = states_j[k][:2] - states_i[k][:2]
            after = states_j[k + 1][:2] - states_i[k + 1][:2]
            cost -= rotation_term(config, before, after)
    return cost


def goal_term(config: GameConfig, position, goal):
    """The smoothed distance of one predicted position to the goal, weighted."""
    offset = position - goal
    return config.goal_weight * ca.sqrt(ca.dot(offset, offset) + GOAL_DISTANCE_SMOOTHING_M**2)


def effort_term(config: GameConfig, control):
    """The quadratic effort of one control ``[v, omega]``."""
    return config.speed_weight * control[0] ** 2 + config.turn_rate_weight * control[1] ** 2


def smoothness_term(config: GameConfig, control, previous, dt_s: float):
    """The quadratic weight on one control change per second."""
    change = (control - previous) / dt_s
    return config.acceleration_weight * change[0] ** 2 + config.turn_acceleration_weight * change[1] ** 2


def rotation_term(config: GameConfig, before, after):
    """The weighted counter-clockwise rotation reward of a pair's relative vector over one step."""
    cross = before[0] * after[1] - before[1] * after[0]
    norms = ca.sqrt((ca.dot(before, before) + _ROTATION_NORM_EPS_M2) * (ca.dot(after, after) + _ROTATION_NORM_EPS_M2))
    closeness = ca.exp(-ca.dot(before, before) / (2.0 * config.rotation_range_m**2))
    return config.rotation_reward * closeness * cross / norms
