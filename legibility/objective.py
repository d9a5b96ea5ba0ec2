"""The legibility objective (McPherson & Sastry, IROS 2021) as a stage-cost term, plus Dragan's variant.

Stage cost at planned step ``k`` (1..H), position ``x``, true choice ``*`` (docs/design.md derives it):

    log_odds (McPherson):  alpha V_*(x) + w_leg f_k [ V_*(x) - softmin_{c != *} V_c(x) ]
    dragan (posterior):    alpha V_*(x) + w_leg f_k [ 1 - P(* | x) ]

- ``softmin_{c != *} V_c = -(1/beta) log sum_{c != *} w_c exp(-beta V_c)``, with weights
  ``w_c ∝ prior_c exp(beta V_c(start))`` normalised over the other choices. With these weights
  ``V_* - softmin`` is exactly ``-(1/beta)`` times the Boltzmann observer's log-odds of ``*`` against
  all the others, plus a constant; with one other goal it is ``V_B - V_A``.
- ``f_k``: ``constant`` (1) or ``geometric`` (``decay^(k-1)``), how strongly step ``k`` counts.
- ``alpha > 0`` is required: at ``alpha = 0`` the log-odds cost is minimised by the whole ray beyond
  the true goal (away from the others), so it would never stop at the goal.

The term object (``LegibilityTerm``) evaluates the bracketed legibility part only; ``alpha V_*`` is the
planner's ordinary goal term with ``goal_weight = alpha`` (``legibility/planner.py``), so the legible
planner and the predictability-aware planner share every other cost. ``stage_cost`` gives the sum for
analysis and tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi
import numpy as np

from legibility.observer import BoltzmannObserver
from pa_compare.core.validation import check_discount, check_index, check_non_negative, check_positive
from pa_compare.costs.symbolic import EPS_DISTANCE_M2
from pa_compare.planning.interface import CandidateGoals

FORMS = ("log_odds", "dragan")
SCHEDULES = ("constant", "geometric")


@dataclass(frozen=True)
class LegibilityConfig:
    """Weights of the legibility objective (module docstring gives the formulas).

    Attributes:
        alpha: weight of the task cost-to-go ``V_*`` (1/m), > 0.
        legibility_weight: ``w_leg`` (1/m for ``log_odds``, unitless for ``dragan``), >= 0.
        schedule: ``f_k`` over the horizon, ``constant`` or ``geometric``.
        schedule_decay: ratio of ``geometric``, in (0, 1].
        beta: the observer model's rationality (1/m); the default matches the single-agent Bayes
            observer (``v_obs dt / sigma^2 = 1.0 * 0.2 / 0.8^2``).
        form: ``log_odds`` (McPherson) or ``dragan`` (posterior of the true goal).
    """

    alpha: float = 1.0
    legibility_weight: float = 0.6
    schedule: str = "constant"
    schedule_decay: float = 0.9
    beta: float = 0.3125
    form: str = "log_odds"

    def __post_init__(self) -> None:
        check_positive("alpha", self.alpha)
        check_non_negative("legibility_weight", self.legibility_weight)
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule: unknown schedule {self.schedule!r}; valid: {', '.join(SCHEDULES)}")
        check_discount("schedule_decay", self.schedule_decay)
        check_positive("beta", self.beta)
        if self.form not in FORMS:
            raise ValueError(f"form: unknown form {self.form!r}; valid: {', '.join(FORMS)}")

    def step_factor(self, step: int) -> float:
        """``f_k`` for step ``k`` (1-based)."""
        return 1.0 if self.schedule == "constant" else self.schedule_decay ** (step - 1)


@dataclass(frozen=True)
class LegibilityTerm:
    """The legibility part of the stage cost, as a ``pa_compare.costs.unicycle.StageCostTerm``.

    Attributes:
        observer: the Boltzmann observer whose inference the agent shapes.
        true_index: the choice the agent actually makes.
        config: weights, schedule and form.
        name: key in cost breakdowns.
    """

    observer: BoltzmannObserver
    true_index: int
    config: LegibilityConfig = LegibilityConfig()
    name: str = "legibility"

    def __post_init__(self) -> None:
        check_index("true_goal_index", self.true_index, self.observer.num_choices)
        if self.observer.beta != self.config.beta:
            raise ValueError(f"beta: the observer has {self.observer.beta}, the config {self.config.beta}")
        if not np.any(np.delete(np.asarray(self.observer.prior), self.true_index) > 0):
            raise ValueError("prior: every other choice has prior 0, so there is nothing to be legible against")

    # --- the pieces of the formula -------------------------------------------------------------

    def _other_log_weights(self) -> np.ndarray:
        """``(C - 1,)`` log of the softmin weights over the other choices (normalised, -inf allowed)."""
        offsets = np.delete(self.observer.log_odds_offsets(), self.true_index)
        finite = offsets[np.isfinite(offsets)]
        return offsets - (finite.max() + np.log(np.sum(np.exp(finite - finite.max()))))

    def step_factors(self, horizon_steps: int) -> np.ndarray:
        """``(H,)`` ``f_k`` for ``k = 1..H``."""
        return np.array([self.config.step_factor(k) for k in range(1, horizon_steps + 1)])

    def legibility_cost(self, positions: np.ndarray) -> np.ndarray:
        """The bracket of the module docstring without ``w_leg f_k``: ``(..., 2)`` -> ``(...)``."""
        values = self.observer.cost_to_go(positions)
        if self.config.form == "dragan":
            return 1.0 - np.exp(self.observer.log_posterior(positions)[..., self.true_index])
        log_weights = self._other_log_weights()
        others = np.delete(values, self.true_index, axis=-1)
        with np.errstate(invalid="ignore"):  # -inf weights (zero prior) drop out of the sum
            exponents = log_weights - self.observer.beta * others
        top = np.max(exponents, axis=-1, keepdims=True)
        softmin = -(top[..., 0] + np.log(np.sum(np.exp(exponents - top), axis=-1))) / self.observer.beta
        return values[..., self.true_index] - softmin

    # --- the StageCostTerm interface -----------------------------------------------------------

    def numpy(self, positions: np.ndarray) -> np.ndarray:
        """positions ``(..., H, 2)`` (m) -> ``(..., H)`` ``w_leg f_k legibility_cost(p_k)``."""
        positions = np.asarray(positions, dtype=float)
        factors = self.config.legibility_weight * self.step_factors(positions.shape[-2])
        return factors * self.legibility_cost(positions)

    def symbolic(self, position, step: int):
        """CasADi twin of ``numpy`` for one step: ``position`` a ``(2, 1)`` column, ``step`` in 1..H."""
        beta = self.observer.beta
        values = [
            # EPS_DISTANCE_M2 keeps the derivative finite on a via point (a change below 1e-6 m).
            casadi.sqrt(casadi.sumsqr(position - casadi.DM(via)) + EPS_DISTANCE_M2) + remaining
            for via, remaining in zip(self.observer.via_points, self.observer.remaining_m)
        ]
        if self.config.form == "dragan":
            offsets = self.observer.log_odds_offsets()
            kept = [c for c in range(len(values)) if np.isfinite(offsets[c])]
            logits = casadi.vertcat(*[offsets[c] - beta * values[c] for c in kept])
            true_logit = offsets[self.true_index] - beta * values[self.true_index]
            bracket = 1.0 - casadi.exp(true_logit - casadi.logsumexp(logits))
        else:
            log_weights = self._other_log_weights()
            others = [values[c] for c in range(len(values)) if c != self.true_index]
            exponents = [w - beta * v for w, v in zip(log_weights, others) if np.isfinite(w)]
            softmin = -casadi.logsumexp(casadi.vertcat(*exponents)) / beta
            bracket = values[self.true_index] - softmin
        return self.config.legibility_weight * self.config.step_factor(step) * bracket

    # --- analysis ------------------------------------------------------------------------------

    def stage_cost(self, positions: np.ndarray) -> np.ndarray:
        """The full stage cost ``alpha V_* + w_leg f_k (...)``: ``(..., H, 2)`` -> ``(..., H)``."""
        true_value = self.observer.cost_to_go(positions)[..., self.true_index]
        return self.config.alpha * true_value + self.numpy(positions)


def goal_legibility_term(goals: CandidateGoals, config: LegibilityConfig = LegibilityConfig()) -> LegibilityTerm:
    """Legibility about the goal: the observer infers which of ``goals`` the agent heads for."""
    observer = BoltzmannObserver.for_goals(goals.positions, goals.prior, goals.start_position, config.beta)
    return LegibilityTerm(observer, goals.true_goal_index, config)


PASSING_SIDES = ("left", "right")


def passing_side_legibility_term(
    start_position,
    goal,
    neighbour_position,
    clearance_m: float,
    passing_side: str,
    config: LegibilityConfig = LegibilityConfig(),
    prior: tuple[float, float] = (0.5, 0.5),
) -> LegibilityTerm:
    """Legibility about a latent choice other than the goal: the side on which the ego passes a neighbour.

    The two choices are detours through a point ``clearance_m`` to the left or right of the
    neighbour (seen from the start looking at the goal): ``V_side(x) = ||x - via_side|| + ||via_side -
    goal||``. Minimising the term makes the observer infer ``passing_side`` early. For a moving
    neighbour, build the term anew each step from the neighbour's current position (the term is
    frozen; ``dataclasses.replace(planner.cost, stage_terms=...)``).

    Args:
        start_position, goal, neighbour_position: ``(2,)`` each (m).
        clearance_m: how far beside the neighbour the via points lie (m), > 0.
        passing_side: ``left`` or ``right``.
        config: weights (the ``beta`` of the observer model too).
        prior: the observer's prior over (left, right).
    """
    check_positive("clearance_m", clearance_m)
    if passing_side not in PASSING_SIDES:
        raise ValueError(f"passing_side: unknown side {passing_side!r}; valid: {', '.join(PASSING_SIDES)}")
    start, goal, neighbour = (np.asarray(p, dtype=float) for p in (start_position, goal, neighbour_position))
    direction = goal - start
    if np.linalg.norm(direction) == 0:
        raise ValueError("goal: coincides with start_position, so left and right are undefined")
    direction /= np.linalg.norm(direction)
    left_normal = np.array([-direction[1], direction[0]])
    via = np.stack([neighbour + clearance_m * left_normal, neighbour - clearance_m * left_normal])
    observer = BoltzmannObserver(
        via_points=tuple(map(tuple, via)),
        remaining_m=tuple(np.linalg.norm(via - goal, axis=-1)),
        prior=tuple(prior),
        start_position=tuple(start),
        beta=config.beta,
    )
    return LegibilityTerm(observer, PASSING_SIDES.index(passing_side), config, name="passing_legibility")
