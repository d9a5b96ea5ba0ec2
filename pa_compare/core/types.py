"""Frozen data types that flow through one closed-loop step.

One step of data: ``world -> prediction model -> Prediction -> planner.plan(...) -> Plan ->
first control -> world step -> recorder``. Everything here is plain numpy so it can be logged,
pickled to worker processes and replayed.

Conventions used throughout the package:

- positions are metres in a world frame with y up; headings are radians, counter-clockwise from +x;
- a unicycle state is ``[x, y, heading]`` and a control is ``[v (m/s), omega (rad/s)]``;
- a plan over ``H`` steps has ``H + 1`` states (``states[0]`` is the current state) and ``H`` controls;
- a prediction of an agent for a plan over ``H`` steps describes the positions at steps ``1..H``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pa_compare.core.validation import check_covariance, check_finite, check_weights

#: Largest condition number (largest / smallest eigenvalue) of a prediction covariance. Past it the
#: covariance is numerically singular: its inverse, and so every KL against it, is mostly rounding.
MAX_COVARIANCE_CONDITION = 1e12


def check_well_conditioned(name: str, covariances: np.ndarray) -> None:
    """Raise naming the first ``(step, mode)`` whose ``(2, 2)`` covariance is numerically singular.

    ``covariances`` ``(H, G, 2, 2)`` must already be symmetric positive definite (``check_covariance``).
    """
    if not covariances.size:
        return
    eigenvalues = np.linalg.eigvalsh(covariances)
    singular = eigenvalues[..., 0] * MAX_COVARIANCE_CONDITION < eigenvalues[..., -1]
    if np.any(singular):
        step, mode = (int(i) for i in np.argwhere(singular)[0])
        condition = eigenvalues[step, mode, -1] / eigenvalues[step, mode, 0]
        raise ValueError(
            f"{name}: covariance of step {step}, mode {mode} is numerically singular "
            f"(condition number {condition:.3g} > {MAX_COVARIANCE_CONDITION:.0e})"
        )


@dataclass(frozen=True)
class Prediction:
    """A Gaussian-mixture prediction of one agent's position over a horizon.

    Attributes:
        weights: ``(H, G)`` mode weights per step; each row is non-negative and sums to 1.
        means: ``(H, G, 2)`` mode means in metres.
        covariances: ``(H, G, 2, 2)`` mode covariances in m^2, symmetric positive definite with a
            condition number of at most ``MAX_COVARIANCE_CONDITION`` (a numerically singular one is rejected).

    Construction rejects NaN or infinite means, weights and covariances, so a prediction that reaches a
    planning problem is always usable; the closed loops turn the ``ValueError`` into a fault naming the step.

    A single Gaussian prediction is the case ``G = 1``. Step ``k`` (0-based row) predicts the
    position at time ``t + (k + 1) dt``.
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray

    def __post_init__(self) -> None:
        means = check_finite("means", np.asarray(self.means, dtype=float))
        if means.ndim != 3 or means.shape[-1] != 2:
            raise ValueError(f"means: expected shape (H, G, 2), got {means.shape}")
        horizon, modes = means.shape[:2]
        weights = np.asarray(self.weights, dtype=float)
        if weights.ndim == 1:
            weights = np.broadcast_to(weights, (horizon, weights.shape[0]))
        if weights.shape != (horizon, modes):
            raise ValueError(f"weights: expected shape {(horizon, modes)}, got {weights.shape}")
        check_weights("weights", weights)
        covariances = np.asarray(self.covariances, dtype=float)
        if covariances.shape != (horizon, modes, 2, 2):
            raise ValueError(f"covariances: expected shape {(horizon, modes, 2, 2)}, got {covariances.shape}")
        check_covariance("covariances", covariances)
        check_well_conditioned("covariances", covariances)
        # Accepted within a tolerance of summing to 1; renormalised so every KL sees exact weights.
        weights = weights / weights.sum(axis=-1, keepdims=True)
        for name, value in (("weights", weights), ("means", means), ("covariances", covariances)):
            value = np.array(value, dtype=float, order="C")
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @property
    def horizon_steps(self) -> int:
        return self.means.shape[0]

    @property
    def num_modes(self) -> int:
        return self.means.shape[1]

    @classmethod
    def gaussian(cls, means: np.ndarray, covariances: np.ndarray) -> Prediction:
        """A one-mode prediction from ``(H, 2)`` means and ``(H, 2, 2)`` covariances."""
        means = np.asarray(means, dtype=float)
        covariances = np.asarray(covariances, dtype=float)
        return cls(np.ones((means.shape[0], 1)), means[:, None, :], covariances[:, None, :, :])


@dataclass(frozen=True)
class Obstacles:
    """Predicted discs that the ego must keep clear of, over the planning horizon.

    Attributes:
        centres: ``(H, O, 2)`` predicted centres in metres for steps ``1..H``.
        radii: ``(O,)`` combined clearance radius (ego radius + obstacle radius) in metres.
    """

    centres: np.ndarray
    radii: np.ndarray

    def __post_init__(self) -> None:
        centres = check_finite("centres", np.asarray(self.centres, dtype=float))
        radii = check_finite("radii", np.asarray(self.radii, dtype=float))
        if centres.ndim != 3 or centres.shape[-1] != 2:
            raise ValueError(f"centres: expected shape (H, O, 2), got {centres.shape}")
        if radii.shape != (centres.shape[1],):
            raise ValueError(f"radii: expected shape ({centres.shape[1]},), got {radii.shape}")
        if np.any(radii <= 0):
            raise ValueError("radii: every clearance radius must be positive")
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "radii", radii)


@dataclass(frozen=True)
class PlanningProblem:
    """Everything a planner needs at one time step, besides its own warm start.

    Attributes:
        state: ``(3,)`` current ego state ``[x, y, heading]``.
        goal: ``(2,)`` goal position in metres.
        ego_prediction: what the shared prediction model predicts for the ego (the ``p`` of the
            predictability term), or ``None`` when no prediction is available.
        obstacles: predicted discs to avoid, or ``None``.
    """

    state: np.ndarray
    goal: np.ndarray
    ego_prediction: Prediction | None = None
    obstacles: Obstacles | None = None

    def __post_init__(self) -> None:
        state = check_finite("state", np.asarray(self.state, dtype=float))
        goal = check_finite("goal", np.asarray(self.goal, dtype=float))
        if state.shape != (3,):
            raise ValueError(f"state: expected shape (3,), got {state.shape}")
        if goal.shape != (2,):
            raise ValueError(f"goal: expected shape (2,), got {goal.shape}")
        object.__setattr__(self, "state", state)
        object.__setattr__(self, "goal", goal)


@dataclass(frozen=True)
class Plan:
    """What every planner returns.

    Attributes:
        states: ``(H + 1, n)`` planned states; ``states[0]`` is the state planned from (``n = 3`` for
            the unicycle, 5 for the road scenarios' bicycle).
        controls: ``(H, 2)`` planned controls.
        cost_breakdown: total cost of the planned trajectory per cost term (the numpy evaluator).
        solve_time_s: wall-clock time spent in ``plan`` (never written to recordings).
        status: ``"ok"`` or a short description of what went wrong.
        rollouts: ``(R, H + 1, n)`` the best sampled rollouts (sampling planners), best first.
        rollout_weights: ``(R,)`` their normalised importance weights.
        effective_sample_size: ``1 / sum(w^2)`` of the last update (sampling planners).
    """

    states: np.ndarray
    controls: np.ndarray
    cost_breakdown: dict[str, float]
    solve_time_s: float
    status: str = "ok"
    rollouts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    rollout_weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    effective_sample_size: float = float("nan")

    @property
    def total_cost(self) -> float:
        return float(sum(self.cost_breakdown.values()))


@dataclass(frozen=True)
class EpisodeLog:
    """Everything one closed-loop episode of one agent produced, as arrays over time steps.

    ``T`` executed steps, planning horizon ``H``, ``G`` goals (prediction modes), ``R`` logged rollouts.

    Attributes:
        dt_s: step length (s).
        goals: ``(G, 2)`` candidate goals; ``goal_names``: their names; ``true_goal_index``: the
            goal the agent is tasked with.
        states: ``(T + 1, 3)`` executed states; controls: ``(T, 2)`` executed controls.
        plan_states: ``(T, H + 1, 3)`` the plan made at each step.
        plan_costs: ``(T,)`` the total planned cost at each step (numpy evaluator).
        plan_statuses: ``T`` planner status strings (``"ok"`` when the solve succeeded).
        solve_times_s: ``(T,)`` wall-clock planning time per step (kept out of recordings).
        rollouts: ``(T, R, H + 1, 3)`` best sampled rollouts; rollout_weights: ``(T, R)``.
        prediction_weights: ``(T, H, G)``; prediction_means: ``(T, H, G, 2)``;
        prediction_covariances: ``(T, H, G, 2, 2)``: the observer's prediction at each step.
        beliefs: ``(T + 1, G)`` the observer's belief before the first and after every step.
        reached_goal: whether the agent ended within tolerance of the true goal.
        predictability_lambdas: ``(T,)`` the predictability weight of each step's plan (the fixed
            lambda, the adaptive mode's lambda_t, the lexicographic ``constrained`` rule's lambda*; nan for the
            lexicographic ``ess`` and ``spread`` rules); empty if not logged.
    """

    dt_s: float
    goals: np.ndarray
    goal_names: tuple[str, ...]
    true_goal_index: int
    states: np.ndarray
    controls: np.ndarray
    plan_states: np.ndarray
    plan_costs: np.ndarray
    plan_statuses: tuple[str, ...]
    solve_times_s: np.ndarray
    rollouts: np.ndarray
    rollout_weights: np.ndarray
    prediction_weights: np.ndarray
    prediction_means: np.ndarray
    prediction_covariances: np.ndarray
    beliefs: np.ndarray
    reached_goal: bool
    predictability_lambdas: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def num_steps(self) -> int:
        return self.controls.shape[0]

    @property
    def times_s(self) -> np.ndarray:
        """``(T + 1,)`` simulation time of each state (s), rounded to 1 ns so 126 * 0.2 prints 25.2."""
        return np.round(self.dt_s * np.arange(self.num_steps + 1), 9)


@dataclass(frozen=True)
class MultiAgentEpisodeLog:
    """Everything one multi-agent closed-loop episode produced, as arrays over time steps.

    ``T`` executed steps, ``N`` agents, planning and game horizon ``H``, ``R`` logged rollouts.
    An agent that has arrived is parked: it keeps its position, its controls are zero, and its
    "plan" repeats its state; per-agent metrics use only the steps before its arrival.

    Attributes:
        scenario: the scenario's name.
        dt_s: step length (s).
        goals: ``(N, 2)`` goals (m); agent_radius_m: body radius (m); goal_tolerance_m: arrival radius.
        states: ``(T + 1, N, 3)`` executed joint states; controls: ``(T, N, 2)`` executed controls.
        plan_states: ``(T, N, H + 1, 3)`` each agent's plan at each step.
        plan_costs: ``(T, N)`` total planned cost (NaN for parked agents).
        plan_statuses: ``T`` tuples of ``N`` planner statuses (``"ok"``, or ``"parked"``).
        solve_times_s: ``(T, N)`` wall-clock planning time (kept out of recordings).
        rollouts: ``(T, N, R, H + 1, 3)`` float32 best rollouts; rollout_weights: ``(T, N, R)``.
        game_states: ``(T, N, H + 1, 3)`` the game's equilibrium at each step (shared by all agents).
        game_prediction_std_m: std of every game prediction (m); covariance ``std^2 I``.
        game_statuses: ``T`` game solver statuses; game_iterations: ``(T,)``; game_solve_times_s: ``(T,)``.
        arrival_steps: ``(N,)`` the step whose state first lies within tolerance of the goal, -1 if never.
        predictability_lambdas: ``(T, N)`` the predictability weight of each plan (fixed lambda, or
            the adaptive mode's lambda_t, the lexicographic ``constrained`` rule's lambda*; nan for the lexicographic
            ``ess`` and ``spread`` rules and for parked agents); empty if not logged.
    """

    scenario: str
    dt_s: float
    goals: np.ndarray
    agent_radius_m: float
    goal_tolerance_m: float
    states: np.ndarray
    controls: np.ndarray
    plan_states: np.ndarray
    plan_costs: np.ndarray
    plan_statuses: tuple[tuple[str, ...], ...]
    solve_times_s: np.ndarray
    rollouts: np.ndarray
    rollout_weights: np.ndarray
    game_states: np.ndarray
    game_prediction_std_m: float
    game_statuses: tuple[str, ...]
    game_iterations: np.ndarray
    game_solve_times_s: np.ndarray
    arrival_steps: np.ndarray
    predictability_lambdas: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def num_steps(self) -> int:
        return self.controls.shape[0]

    @property
    def num_agents(self) -> int:
        return self.goals.shape[0]

    @property
    def times_s(self) -> np.ndarray:
        """``(T + 1,)`` simulation time of each state (s), rounded to 1 ns."""
        return np.round(self.dt_s * np.arange(self.num_steps + 1), 9)

    @property
    def reached_goal(self) -> np.ndarray:
        """``(N,)`` whether each agent arrived."""
        return self.arrival_steps >= 0

    def active_steps(self, agent: int) -> int:
        """How many steps ``agent`` planned and moved before it arrived (all of them if it never did)."""
        arrival = int(self.arrival_steps[agent])
        return self.num_steps if arrival < 0 else min(arrival, self.num_steps)


@dataclass(frozen=True)
class RoadEpisodeLog:
    """Everything one road episode produced, as arrays over time steps.

    ``T`` executed steps, ``N`` vehicles, horizon ``H``, ``R`` logged rollouts. Every vehicle drives
    (and plans) for the whole episode, also after passing its goal, so distances compare across runs.

    Attributes:
        scenario: the scenario's name; dt_s: step (s).
        vehicle_names: ``N`` names; has_priority: ``(N,)`` right-of-way flags.
        vehicle_length_m, vehicle_width_m: the footprint box.
        network: the road (``pa_compare.core.roads.RoadNetwork``), for drawing.
        reference_paths: ``N`` ``(P, 2)`` reference path vertices.
        goal_progress_m: ``(N,)`` arc length of each goal on its path.
        conflicts: ``(first, second, first_s_m, second_s_m)`` per conflicting pair.
        states: ``(T + 1, N, 5)`` bicycle states; controls: ``(T, N, 2)`` executed controls.
        progress_m, lateral_m: ``(T + 1, N)`` Frenet coordinates on each vehicle's own path.
        plan_states: ``(T, N, H + 1, 5)``; plan_costs: ``(T, N)``; plan_statuses: ``T`` tuples of ``N``.
        solve_times_s: ``(T, N)`` planning wall-clock time; prediction_times_s: ``(T,)`` (kept out of recordings).
        rollouts: ``(T, N, R, H + 1, 5)`` float32; rollout_weights: ``(T, N, R)``.
        prediction_means: ``(T, N, H, 2)``; prediction_covariances: ``(T, N, H, 2, 2)``;
        prediction_headings: ``(T, N, H)``; go_weights: ``(T, N)``; mode_means: ``(T, N, 2, H, 2)``.
        arrival_steps: ``(N,)`` first step whose progress passes the goal, -1 if never.
        deadlock_speed_mps, deadlock_time_s: the scenario's deadlock definition (``pa_compare.families.road.metrics``).
        replayed_names: ``M`` names of the replayed (non-reactive, recorded) vehicles, e.g. CommonRoad obstacles;
            replayed_sizes_m: ``(M, 2)`` their footprint length and width; replayed_static: ``(M,)``.
        replayed_states: ``(T + 1, M, 5)`` their states, NaN while absent; replayed_present: ``(T + 1, M)``.
        replayed_prediction_means: ``(T, M, H, 2)`` the prediction model's means of the dynamic ones (NaN
            for static or absent ones). All empty (``M = 0``) for scenarios without replayed vehicles.
        predictability_lambdas: ``(T, N)`` the predictability weight of each plan (fixed lambda, or the
            adaptive mode's lambda_t, the lexicographic ``constrained`` rule's lambda*; nan for the lexicographic
            ``ess`` and ``spread`` rules); empty if not logged.
    """

    scenario: str
    dt_s: float
    vehicle_names: tuple[str, ...]
    has_priority: np.ndarray
    vehicle_length_m: float
    vehicle_width_m: float
    network: object
    reference_paths: tuple[np.ndarray, ...]
    goal_progress_m: np.ndarray
    conflicts: tuple[tuple[int, int, float, float], ...]
    states: np.ndarray
    controls: np.ndarray
    progress_m: np.ndarray
    lateral_m: np.ndarray
    plan_states: np.ndarray
    plan_costs: np.ndarray
    plan_statuses: tuple[tuple[str, ...], ...]
    solve_times_s: np.ndarray
    prediction_times_s: np.ndarray
    rollouts: np.ndarray
    rollout_weights: np.ndarray
    prediction_means: np.ndarray
    prediction_covariances: np.ndarray
    prediction_headings: np.ndarray
    go_weights: np.ndarray
    mode_means: np.ndarray
    arrival_steps: np.ndarray
    deadlock_speed_mps: float
    deadlock_time_s: float
    replayed_names: tuple[str, ...] = ()
    replayed_sizes_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    replayed_static: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    replayed_states: np.ndarray | None = None
    replayed_present: np.ndarray | None = None
    replayed_prediction_means: np.ndarray | None = None
    predictability_lambdas: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def num_steps(self) -> int:
        return self.controls.shape[0]

    @property
    def num_replayed(self) -> int:
        return len(self.replayed_names)

    @property
    def num_vehicles(self) -> int:
        return len(self.vehicle_names)

    @property
    def times_s(self) -> np.ndarray:
        """``(T + 1,)`` simulation time of each state (s), rounded to 1 ns."""
        return np.round(self.dt_s * np.arange(self.num_steps + 1), 9)
