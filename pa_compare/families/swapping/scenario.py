"""Multi-agent swapping tasks (paper Sec. 5.4.1; docs/design.md, "Experiment settings") and the ``circle-N`` scaling family.

Every agent is a unicycle with the single-agent bounds (v in [0, 1.6] m/s, omega in [-1.3, 1.3]
rad/s) that must reach its own goal while the others cross its path. Geometry (metres):

- ``swap-sym``: the corners of a 15 m square, each agent to the opposite corner;
- ``swap-unsym``: (4, 10) <-> (7, 0) and (10, 5) <-> (2, 7);
- ``double-cross``: (0, 7) -> (10, 7), (10, 3) -> (0, 3), (3, 10) -> (3, 0), (7, 0) -> (7, 10);
- ``circle-N`` (N = 2..8): N agents evenly spaced on a circle of radius ``circle_radius_m``, each to
  its antipode; the first agent starts on the +x axis.

Every agent starts facing its goal. Per-run variation: ``initial_states(seed)`` adds seeded Gaussian
perturbations (``start_position_std_m``, ``start_heading_std_rad``) to the nominal starts; the
planners' own seeds come from the run's seed too (``planner_seed``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.validation import (
    check_finite,
    check_non_negative,
    check_positive,
    check_positive_int,
    episode_steps,
)
from pa_compare.prediction.game import GameConfig

TABLE_1_SCENARIOS: tuple[str, ...] = ("swap-sym", "swap-unsym", "double-cross")
CIRCLE_AGENTS = range(2, 9)  # circle-2 .. circle-8
DEFAULT_LAMBDAS: tuple[float, ...] = (0.0, 2.5, 5.0)

_FIXED_GEOMETRY: dict[str, tuple[tuple[tuple[float, float], ...], tuple[tuple[float, float], ...]]] = {
    "swap-sym": (
        ((0.0, 0.0), (15.0, 0.0), (15.0, 15.0), (0.0, 15.0)),
        ((15.0, 15.0), (0.0, 15.0), (0.0, 0.0), (15.0, 0.0)),
    ),
    "swap-unsym": (
        ((4.0, 10.0), (7.0, 0.0), (10.0, 5.0), (2.0, 7.0)),
        ((7.0, 0.0), (4.0, 10.0), (2.0, 7.0), (10.0, 5.0)),
    ),
    "double-cross": (
        ((0.0, 7.0), (10.0, 3.0), (3.0, 10.0), (7.0, 0.0)),
        ((10.0, 7.0), (0.0, 3.0), (3.0, 0.0), (7.0, 10.0)),
    ),
}
_CIRCLE_NAME = re.compile(r"circle-([2-8])", re.ASCII)  # exactly the names swap_scenario_names() lists


def swap_scenario_names() -> tuple[str, ...]:
    """Every accepted scenario name (``circle-N`` spelled out for N = 2..8)."""
    return TABLE_1_SCENARIOS + tuple(f"circle-{n}" for n in CIRCLE_AGENTS)


def is_swap_scenario(name: str) -> bool:
    return name in swap_scenario_names()


def _default_planner_options() -> dict[str, dict[str, Any]]:
    return {
        "mppi": {
            "num_samples": 800,
            "temperature": 0.2,
            "temperature_relative_to_cost_spread": True,
            "noise_covariance": ((0.3, 0.0), (0.0, 0.3)),
            "warmup_iterations": 10,
            "iterations_per_step": 1,
            "control_smoothing_window": 9,
            "control_smoothing_order": 2,
            "num_logged_rollouts": 16,
        }
    }


@dataclass(frozen=True)
class SwapScenario:
    """Geometry, timing, costs and prediction settings of one multi-agent swapping scenario.

    Attributes:
        name: the scenario name (``swap-sym``, ``swap-unsym``, ``double-cross``, ``circle-N``).
        starts: ``N`` nominal start positions (m); goals: ``N`` goal positions (m).
        agent_radius_m: body radius of every agent; a collision is two centres closer than twice it.
        goal_tolerance_m: an agent has arrived within this distance of its goal.
        max_time_s: the episode ends after this long even if not every agent arrived.
        dt_s, horizon_steps: planning and simulation step, planning (and game) horizon.
        bounds: control box of every agent.
        start_position_std_m, start_heading_std_rad: per-run Gaussian perturbation of the starts.
        planner_collision_radius_m: the clearance each MPPI planner keeps from the others' predicted
            positions (centre to centre); smaller than the game's separation (docs/design.md, "Calibration notes").
        goal_weight, collision_weight, discount, planned_position_std_m, kl_method: the MPPI cost
            (``pa_compare.costs.unicycle.CostConfig``); lambda is set per run.
        game: the game-theoretic prediction model's settings.
        planner_options: per planner name, settings passed to its factory.
    """

    name: str
    starts: tuple[tuple[float, float], ...]
    goals: tuple[tuple[float, float], ...]
    agent_radius_m: float = 0.4
    goal_tolerance_m: float = 0.5
    max_time_s: float = 40.0
    dt_s: float = 0.2
    horizon_steps: int = 20
    bounds: ControlBounds = ControlBounds()
    start_position_std_m: float = 0.1
    start_heading_std_rad: float = 0.05
    planner_collision_radius_m: float = 1.1
    goal_weight: float = 1.0
    collision_weight: float = 100.0
    discount: float = 0.9
    planned_position_std_m: float = 0.1
    kl_method: str = "variational"
    game: GameConfig = GameConfig()
    planner_options: dict[str, dict[str, Any]] = field(default_factory=_default_planner_options)

    def __post_init__(self) -> None:
        starts = check_finite("starts", np.asarray(self.starts, dtype=float))
        goals = check_finite("goals", np.asarray(self.goals, dtype=float))
        if starts.ndim != 2 or starts.shape[1] != 2 or starts.shape[0] < 2:
            raise ValueError(f"starts: expected at least two (x, y) positions, got shape {starts.shape}")
        if goals.shape != starts.shape:
            raise ValueError(f"goals: expected one (x, y) goal per agent, shape {starts.shape}, got {goals.shape}")
        check_positive("agent_radius_m", self.agent_radius_m)
        check_positive("goal_tolerance_m", self.goal_tolerance_m)
        check_positive("max_time_s", self.max_time_s)
        check_positive("dt_s", self.dt_s)
        check_positive_int("horizon_steps", self.horizon_steps)
        check_non_negative("start_position_std_m", self.start_position_std_m)
        check_non_negative("start_heading_std_rad", self.start_heading_std_rad)
        check_positive("planner_collision_radius_m", self.planner_collision_radius_m)
        episode_steps(self.max_time_s, self.dt_s)
        check_agent_layout(starts, goals, self.agent_radius_m)

    @property
    def num_agents(self) -> int:
        return len(self.starts)

    @property
    def max_steps(self) -> int:
        return episode_steps(self.max_time_s, self.dt_s)

    @property
    def start_positions(self) -> np.ndarray:
        """``(N, 2)`` nominal start positions (m)."""
        return np.asarray(self.starts, dtype=float)

    @property
    def goal_positions(self) -> np.ndarray:
        """``(N, 2)`` goal positions (m)."""
        return np.asarray(self.goals, dtype=float)

    def nominal_states(self) -> np.ndarray:
        """``(N, 3)`` unperturbed start states, each agent facing its goal."""
        offsets = self.goal_positions - self.start_positions
        headings = np.arctan2(offsets[:, 1], offsets[:, 0])
        return np.column_stack((self.start_positions, headings))

    def initial_states(self, seed: int) -> np.ndarray:
        """``(N, 3)`` start states of run ``seed``: the nominal ones plus seeded perturbations.

        The perturbed starts are validated like the nominal ones, so a perturbation can never put two
        agents on top of each other unnoticed.
        """
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5A4D]))
        states = self.nominal_states()
        states[:, :2] += self.start_position_std_m * rng.standard_normal((self.num_agents, 2))
        states[:, 2] += self.start_heading_std_rad * rng.standard_normal(self.num_agents)
        check_agent_layout(states[:, :2], self.goal_positions, self.agent_radius_m, where=f"seed {seed}: ")
        return states

    def planner_seed(self, run_seed: int, agent: int) -> int:
        """The MPPI seed of ``agent`` in run ``run_seed``: distinct per agent and per run."""
        return int(np.random.SeedSequence([run_seed, agent]).generate_state(1)[0])


def check_agent_layout(starts: np.ndarray, goals: np.ndarray, agent_radius_m: float, where: str = "") -> None:
    """Raise ``ValueError`` for a layout that cannot be run or can never succeed.

    In a swap every goal *is* another agent's start, and that is the task: the other agent leaves.
    What cannot work, and is rejected here before any run starts:

    - two start discs overlap (the agents collide at t = 0);
    - a goal lies inside the start disc of another agent that never leaves it (that agent's own goal
      is within its start disc, so it is parked on the goal for the whole episode);
    - two goals overlap (at most one of the two agents can ever be there).

    Args:
        starts, goals: ``(N, 2)`` positions (m).
        agent_radius_m: body radius; two bodies overlap when their centres are closer than twice it.
        where: prefix for the message (e.g. which seed's perturbed starts).
    """
    starts = np.asarray(starts, dtype=float)
    goals = np.asarray(goals, dtype=float)
    body = 2.0 * agent_radius_m
    count = starts.shape[0]
    parked = np.linalg.norm(goals - starts, axis=-1) < body
    for i in range(count):
        for j in range(i + 1, count):
            gap = float(np.linalg.norm(starts[i] - starts[j]))
            if gap < body:
                raise ValueError(
                    f"{where}starts: agents {i} and {j} overlap (centres {gap:.3f} m apart, bodies need {body:.3f} m)"
                )
            gap = float(np.linalg.norm(goals[i] - goals[j]))
            if gap < body:
                raise ValueError(
                    f"{where}goals: agents {i} and {j} have overlapping goals ({gap:.3f} m apart, bodies "
                    f"need {body:.3f} m)"
                )
    for i in range(count):
        for j in range(count):
            gap = float(np.linalg.norm(goals[i] - starts[j]))
            if i != j and parked[j] and gap < body:
                raise ValueError(
                    f"{where}goals: agent {i}'s goal {tuple(goals[i].tolist())} lies inside agent {j}'s "
                    f"start disc ({gap:.3f} m from it, bodies need {body:.3f} m), and agent {j} never "
                    f"leaves it (its own goal is at its start)"
                )


def circle_geometry(num_agents: int, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Starts ``(N, 2)`` evenly spaced on a circle around ``(radius, radius)`` and their antipodes."""
    angles = 2.0 * math.pi * np.arange(num_agents) / num_agents
    unit = np.column_stack((np.cos(angles), np.sin(angles)))
    centre = np.array([radius_m, radius_m])
    return centre + radius_m * unit, centre - radius_m * unit


def make_swap_scenario(name: str, circle_radius_m: float = 7.5, **overrides: Any) -> SwapScenario:
    """The scenario called ``name``; unknown names raise ``KeyError`` listing the valid ones.

    Args:
        name: ``swap-sym``, ``swap-unsym``, ``double-cross`` or ``circle-N`` with N = 2..8.
        circle_radius_m: radius of the ``circle-N`` layout.
        overrides: any other ``SwapScenario`` field.
    """
    if name in _FIXED_GEOMETRY:
        starts, goals = _FIXED_GEOMETRY[name]
        return SwapScenario(name=name, starts=starts, goals=goals, **overrides)
    match = _CIRCLE_NAME.fullmatch(name)
    if match and int(match.group(1)) in CIRCLE_AGENTS:
        check_positive("circle_radius_m", circle_radius_m)
        starts, goals = circle_geometry(int(match.group(1)), circle_radius_m)
        return SwapScenario(
            name=name,
            starts=tuple(map(tuple, starts.tolist())),
            goals=tuple(map(tuple, goals.tolist())),
            **overrides,
        )
    raise KeyError(
        f"unknown multi-agent scenario {name!r}; valid: {', '.join(TABLE_1_SCENARIOS)}, "
        f"circle-N with N = {CIRCLE_AGENTS.start}..{CIRCLE_AGENTS.stop - 1}"
    )
