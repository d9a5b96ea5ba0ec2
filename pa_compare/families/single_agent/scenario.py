"""The single-agent experiment with a wrong-belief observer (paper Sec. 5.3; docs/design.md, "Experiment settings").

A unicycle starts at the origin heading +x and must reach goal B = (20, -10); the observer first
believes it heads for A = (20, 10) (prior 0.7 / 0.3). The planner's cost is the distance to B plus
``lambda * gamma^k * KL(q(x_k) || p(x_k))`` against the observer's belief-weighted mixture.

Calibration (docs/design.md, "Calibration notes"; verified by ``tests/families/single_agent/test_single_agent_closed_loop.py``): the ``weighted``
mixture KL, prediction std 0.3 m, likelihood std 0.8 m, predicted speed 1.0 m/s and MPPI temperature
3 reproduce the paper's mapping from lambda to behaviour. With the ``variational`` surrogate (like the
true KL) the KL has one minimum per mode and the robot commits to a mode early, picked by sampling
noise; see ``docs/design.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.validation import check_finite, check_positive, episode_steps
from pa_compare.costs.unicycle import CostConfig
from pa_compare.planning.interface import CandidateGoals, PlannerSpec
from pa_compare.prediction.observer import GoalObserverConfig

DEFAULT_LAMBDAS: tuple[float, ...] = (0.0, 2.0, 5.0, 10.0, 15.0, 20.0, 40.0)


def _default_planner_options() -> dict[str, dict[str, Any]]:
    mppi = {"num_samples": 800, "temperature": 3.0, "warmup_iterations": 10}
    return {
        "mppi": mppi,
        # The same sampler; the legibility settings are the calibrated defaults of
        # legibility/objective.py (docs/design.md, "The legibility baseline").
        "legibility": dict(mppi),
    }


@dataclass(frozen=True)
class SingleAgentScenario:
    """Geometry, observer, cost and timing of the single-agent experiment.

    Attributes:
        start_state: ``[x, y, heading]`` at t = 0.
        goals: candidate goals (m); goal_names: their labels; true_goal_index: the task's goal.
        prior: the observer's initial belief per goal.
        goal_tolerance_m: the episode ends within this distance of the true goal.
        max_time_s: give up after this long.
        dt_s, horizon_steps: planning and simulation step, planning horizon.
        bounds: control box.
        prediction_std_m, likelihood_std_m, predicted_speed_mps: observer settings.
        cost: cost weights; ``predictability_weight`` is overridden per run by the sweep.
        planner_options: per planner name, settings passed to its factory.
    """

    start_state: tuple[float, float, float] = (0.0, 0.0, 0.0)
    goals: tuple[tuple[float, float], ...] = ((20.0, 10.0), (20.0, -10.0))
    goal_names: tuple[str, ...] = ("A", "B")
    true_goal_index: int = 1
    prior: tuple[float, ...] = (0.7, 0.3)
    goal_tolerance_m: float = 0.7
    max_time_s: float = 60.0
    dt_s: float = 0.2
    horizon_steps: int = 20
    bounds: ControlBounds = ControlBounds()
    prediction_std_m: float = 0.3
    likelihood_std_m: float = 0.8
    predicted_speed_mps: float = 1.0
    cost: CostConfig = CostConfig(discount=0.6, planned_position_std_m=0.1, kl_method="weighted")
    planner_options: dict[str, dict[str, Any]] = field(default_factory=_default_planner_options)

    def __post_init__(self) -> None:
        check_finite("start_state", np.asarray(self.start_state, dtype=float))
        if len(self.goal_names) != len(self.goals):
            raise ValueError(f"goal_names: expected {len(self.goals)} names, got {len(self.goal_names)}")
        if not 0 <= self.true_goal_index < len(self.goals):
            raise ValueError(f"true_goal_index: must be in [0, {len(self.goals) - 1}], got {self.true_goal_index}")
        check_positive("goal_tolerance_m", self.goal_tolerance_m)
        check_positive("max_time_s", self.max_time_s)
        episode_steps(self.max_time_s, self.dt_s)
        self.observer_config()  # validates goals, prior and the observer numbers
        self.candidate_goals()  # goals further apart than the goal tolerance

    @property
    def max_steps(self) -> int:
        return episode_steps(self.max_time_s, self.dt_s)

    @property
    def true_goal_name(self) -> str:
        return self.goal_names[self.true_goal_index]

    def observer_config(self) -> GoalObserverConfig:
        return GoalObserverConfig(
            goals=self.goals,
            prior=self.prior,
            prediction_std_m=self.prediction_std_m,
            likelihood_std_m=self.likelihood_std_m,
            predicted_speed_mps=self.predicted_speed_mps,
            horizon_steps=self.horizon_steps,
            dt_s=self.dt_s,
        )

    def candidate_goals(self) -> CandidateGoals:
        """The goals, prior and start as an observer-aware planner sees them."""
        return CandidateGoals(
            positions=self.goals,
            true_goal_index=self.true_goal_index,
            prior=self.prior,
            start_position=tuple(self.start_state[:2]),
            goal_tolerance_m=self.goal_tolerance_m,
        )

    def planner_spec(self, predictability_weight: float, seed: int) -> PlannerSpec:
        """The planner's view of this scenario for one (lambda, seed) run."""
        return PlannerSpec(
            cost=replace(self.cost, predictability_weight=predictability_weight),
            horizon_steps=self.horizon_steps,
            dt_s=self.dt_s,
            bounds=self.bounds,
            seed=seed,
            candidate_goals=self.candidate_goals(),
        )
