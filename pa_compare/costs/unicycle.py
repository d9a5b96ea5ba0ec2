"""Cost terms of the unicycle planning problem, with weights as data, and the numpy evaluator.

The total cost of a plan is the sum of the terms declared in ``pa_compare.costs.terms.UNICYCLE_TERMS``
(goal, control_effort, collision, predictability; their formulas and units are written there and
nowhere else), plus any extra ``StageCostTerm`` listed in ``CostConfig.stage_terms`` (e.g.
legibility), each under its own name.

``evaluate_cost_terms`` is the single numpy evaluator: every reported cost comes from it, and the
CasADi twin (``pa_compare.costs.symbolic``) and the fused MPPI kernel (``planners/mppi/kernel.py``)
are tested against it term by term.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from pa_compare.core.kl import check_mixture_kl_method, combine_mode_kls, gaussian_kl_quadratic_form, mixture_kl
from pa_compare.core.types import PlanningProblem, Prediction
from pa_compare.core.validation import (
    check_covariance,
    check_discount,
    check_non_negative,
    check_positive,
    check_positive_int,
)
from pa_compare.costs.terms import UNICYCLE_TERMS, term_names

COST_TERMS: tuple[str, ...] = term_names(UNICYCLE_TERMS)


@runtime_checkable
class StageCostTerm(Protocol):
    """An extra cost term over planned positions p_1..p_H (e.g. legibility).

    One term, two forms that must agree: ``numpy`` for the sampling planners and the evaluator,
    ``symbolic`` for gradient planners (CasADi). ``name`` is its key in cost breakdowns and must not
    clash with ``COST_TERMS``.
    """

    name: str

    def numpy(self, positions: np.ndarray) -> np.ndarray:
        """positions (..., H, 2) in m (p_1..p_H, step k = 1..H along the last-but-one axis) -> (..., H) cost per step."""
        ...

    def symbolic(self, position, step: int):
        """CasADi: position is a (2, 1) casadi SX/MX column, step k in 1..H -> scalar casadi expression.

        Written with casadi operations only (casadi.sqrt, casadi.logsumexp/log/exp...) so it expands.
        """
        ...


@dataclass(frozen=True)
class CostConfig:
    """Weights and settings of the cost terms (``pa_compare.costs.terms.UNICYCLE_TERMS`` gives the formulas).

    Attributes:
        goal_weight: weight of the summed distance to the goal (1/m).
        goal_smoothing_m: ``delta`` of the goal distance (m). The exact distance has a kink at the goal;
            once a plan's tail reaches the goal that kink makes IPOPT creep to its iteration limit
            (docs/design.md), while 1 mm removes the failures and changes no sampling plan.
        control_effort_weights: ``(w_v, w_omega)`` quadratic control weights.
        collision_weight: weight of the squared hinge on obstacle clearance (1/m^2).
        predictability_weight: lambda of the paper, >= 0.
        discount: gamma in (0, 1]; step ``k`` (1-based) is weighted ``gamma^k``.
        planned_position_std_m: ``Sigma_q = std^2 I``, the narrow Gaussian around each planned position.
        planned_position_covariance: a full ``(2, 2)`` Sigma_q (m^2) instead of ``std^2 I``; with
            an anisotropic prediction its orientation changes the KL, not only a constant.
        kl_method: mixture KL surrogate, one of ``variational``, ``weighted``, ``monte_carlo``.
        monte_carlo_samples: samples per KL evaluation for ``monte_carlo``.
        stage_terms: extra ``StageCostTerm`` objects added to every step's cost, each reported under
            its ``name``.
    """

    goal_weight: float = 1.0
    goal_smoothing_m: float = 1e-3
    control_effort_weights: tuple[float, float] = (0.0, 0.0)
    collision_weight: float = 100.0
    predictability_weight: float = 0.0
    discount: float = 0.6
    planned_position_std_m: float = 0.1
    planned_position_covariance: tuple[tuple[float, float], tuple[float, float]] | None = None
    kl_method: str = "variational"
    monte_carlo_samples: int = 64
    stage_terms: tuple[StageCostTerm, ...] = ()

    def __post_init__(self) -> None:
        check_non_negative("goal_weight", self.goal_weight)
        check_non_negative("goal_smoothing_m", self.goal_smoothing_m)
        if len(self.control_effort_weights) != 2:
            raise ValueError("control_effort_weights: expected two numbers (w_v, w_omega)")
        for weight in self.control_effort_weights:
            check_non_negative("control_effort_weights", weight)
        check_non_negative("collision_weight", self.collision_weight)
        check_non_negative("predictability_weight", self.predictability_weight)
        check_discount("discount", self.discount)
        check_positive("planned_position_std_m", self.planned_position_std_m)
        if self.planned_position_covariance is not None:
            check_covariance("planned_position_covariance", self.planned_position_covariance, shape=(2, 2))
        check_mixture_kl_method(self.kl_method)
        check_positive_int("monte_carlo_samples", self.monte_carlo_samples)
        check_stage_terms(self.stage_terms)

    @property
    def planned_covariance(self) -> np.ndarray:
        """``(2, 2)`` Sigma_q."""
        if self.planned_position_covariance is not None:
            return np.asarray(self.planned_position_covariance, dtype=float)
        return self.planned_position_std_m**2 * np.eye(2)


def check_stage_terms(terms) -> None:
    """Raise unless ``terms`` is a tuple of ``StageCostTerm`` with unique names outside ``COST_TERMS``."""
    if not isinstance(terms, tuple):
        raise ValueError(f"stage_terms: expected a tuple of StageCostTerm, got {type(terms).__name__}")
    names = []
    for term in terms:
        if not isinstance(term, StageCostTerm):
            raise ValueError(f"stage_terms: {term!r} has no name, numpy() and symbolic() (StageCostTerm)")
        if term.name in COST_TERMS or term.name in names:
            taken = ", ".join(COST_TERMS + tuple(names))
            raise ValueError(f"stage_terms: name {term.name!r} is already taken (taken: {taken})")
        names.append(term.name)


def stage_term_costs(positions: np.ndarray, config: CostConfig) -> dict[str, np.ndarray]:
    """Each stage term's cost summed over the horizon: positions ``(..., H, 2)`` -> ``{name: (...)}``.

    A term must return one cost per step, ``(..., H)``: anything else (e.g. already summed to
    ``(...)``) raises, because summing it again would silently mix the samples of a batch.
    """
    costs = {}
    for term in config.stage_terms:
        per_step = np.asarray(term.numpy(positions))
        if per_step.shape != positions.shape[:-1]:
            raise ValueError(
                f"stage_terms: term {term.name!r} returned shape {per_step.shape}; expected one cost per step, "
                f"{positions.shape[:-1]}"
            )
        costs[term.name] = np.sum(per_step, axis=-1)
    return costs


def _check_covers(name: str, covered_steps: int, horizon_steps: int) -> None:
    if covered_steps < horizon_steps:
        raise ValueError(f"{name}: covers {covered_steps} steps, the plan needs {horizon_steps}")


def check_problem_horizon(problem: PlanningProblem, horizon_steps: int) -> None:
    """Raise unless the problem's predictions cover ``horizon_steps`` planned steps."""
    if problem.ego_prediction is not None:
        _check_covers("ego_prediction", problem.ego_prediction.horizon_steps, horizon_steps)
    if problem.obstacles is not None:
        _check_covers("obstacles", problem.obstacles.centres.shape[0], horizon_steps)


@dataclass(frozen=True)
class PredictabilityTables:
    """The predictability term's per-step constants, computed once per planning call.

    With fixed covariances each mode's KL is ``offset + 0.5 (p - mu)^T P (p - mu)``, so a sampling
    planner only evaluates the quadratic part per sample.

    Attributes:
        step_weights: ``(H,)`` ``lambda * gamma^k`` for ``k = 1..H``.
        weights: ``(H, G)`` mode weights; means ``(H, G, 2)``; precisions ``(H, G, 2, 2)``;
        offsets: ``(H, G)``.
    """

    step_weights: np.ndarray
    weights: np.ndarray
    means: np.ndarray
    precisions: np.ndarray
    offsets: np.ndarray

    @classmethod
    def build(cls, prediction: Prediction, config: CostConfig, horizon_steps: int) -> PredictabilityTables:
        _check_covers("ego_prediction", prediction.horizon_steps, horizon_steps)
        steps = np.arange(1, horizon_steps + 1)
        precisions, offsets = _cached_quadratic_form(
            config.planned_covariance, np.ascontiguousarray(prediction.covariances[:horizon_steps])
        )
        return cls(
            step_weights=config.predictability_weight * config.discount**steps,
            weights=prediction.weights[:horizon_steps],
            means=prediction.means[:horizon_steps],
            precisions=precisions,
            offsets=offsets,
        )

    @classmethod
    def disabled(cls, horizon_steps: int) -> PredictabilityTables:
        """Tables whose step weights are all zero: the term contributes nothing."""
        return cls(
            step_weights=np.zeros(horizon_steps),
            weights=np.ones((horizon_steps, 1)),
            means=np.zeros((horizon_steps, 1, 2)),
            precisions=np.broadcast_to(np.eye(2), (horizon_steps, 1, 2, 2)).copy(),
            offsets=np.zeros((horizon_steps, 1)),
        )

    def per_step_kl(self, positions: np.ndarray, method: str) -> np.ndarray:
        """Undiscounted mixture KL per step: positions ``(..., H, 2)`` -> ``(..., H)``."""
        diff = positions[..., None, :] - self.means
        quadratic = np.einsum("...i,...ij,...j->...", diff, self.precisions, diff)
        return combine_mode_kls(self.offsets + 0.5 * quadratic, self.weights, method)


def _cached_quadratic_form(cov_q: np.ndarray, covs_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``gaussian_kl_quadratic_form`` memoised on the covariances' values.

    Predictions usually keep the same covariances from step to step (fixed or with a fixed growth
    schedule), so a closed loop rebuilds the same precisions every step; the key is the exact bytes.
    """
    return _quadratic_form_from_bytes(cov_q.tobytes(), cov_q.shape, covs_p.tobytes(), covs_p.shape)


@functools.lru_cache(maxsize=128)
def _quadratic_form_from_bytes(cov_q_bytes, cov_q_shape, covs_bytes, covs_shape):
    cov_q = np.frombuffer(cov_q_bytes).reshape(cov_q_shape)
    covs_p = np.frombuffer(covs_bytes).reshape(covs_shape)
    precisions, offsets = gaussian_kl_quadratic_form(cov_q, covs_p)
    precisions, offsets = np.ascontiguousarray(precisions), np.ascontiguousarray(offsets)
    # Shared between calls: read-only, so no caller can change another's tables.
    precisions.flags.writeable = False
    offsets.flags.writeable = False
    return precisions, offsets


def predictability_per_step(
    positions: np.ndarray,
    prediction: Prediction,
    config: CostConfig,
    rng: np.random.Generator | None = None,
    tables: PredictabilityTables | None = None,
) -> np.ndarray:
    """Undiscounted ``KL(N(p_k, Sigma_q) || p_k)`` per step: ``(..., H, 2)`` -> ``(..., H)``."""
    horizon = positions.shape[-2]
    if config.kl_method == "monte_carlo":
        return mixture_kl(
            positions,
            config.planned_covariance,
            prediction.weights[:horizon],
            prediction.means[:horizon],
            prediction.covariances[:horizon],
            method="monte_carlo",
            num_samples=config.monte_carlo_samples,
            rng=rng if rng is not None else 0,
        )
    if tables is None:
        tables = PredictabilityTables.build(prediction, config, horizon)
    return tables.per_step_kl(positions, config.kl_method)


def smoothed_distance(offsets: np.ndarray, smoothing_m: float) -> np.ndarray:
    """``sqrt(|d|^2 + delta^2) - delta`` of offsets ``(..., 2)`` -> ``(...)`` (m)."""
    return np.sqrt(np.sum(offsets**2, axis=-1) + smoothing_m**2) - smoothing_m


def evaluate_cost_terms(
    states: np.ndarray,
    controls: np.ndarray,
    problem: PlanningProblem,
    config: CostConfig,
    rng: np.random.Generator | None = None,
    tables: PredictabilityTables | None = None,
) -> dict[str, np.ndarray]:
    """Every cost term of a batch of trajectories.

    Args:
        states: ``(..., H + 1, 3)``; controls: ``(..., H, 2)``.
        problem: goal, ego prediction and obstacles (``None`` turns a term off).
        config: weights.
        rng: only used by the ``monte_carlo`` KL.
        tables: the predictability constants for ``problem`` if already built (saves rebuilding).

    Returns:
        ``{term: (...)}`` for each name in ``COST_TERMS``, then one entry per stage term.
    """
    positions = states[..., 1:, :2]
    batch = positions.shape[:-2]
    check_problem_horizon(problem, positions.shape[-2])
    goal = config.goal_weight * np.sum(smoothed_distance(positions - problem.goal, config.goal_smoothing_m), axis=-1)
    effort = np.sum(controls**2 * np.asarray(config.control_effort_weights), axis=(-1, -2))
    collision = np.zeros(batch)
    if problem.obstacles is not None and problem.obstacles.radii.size:
        centres = problem.obstacles.centres[: positions.shape[-2]]
        distances = np.linalg.norm(positions[..., :, None, :] - centres, axis=-1)
        violation = np.maximum(problem.obstacles.radii - distances, 0.0)
        collision = config.collision_weight * np.sum(violation**2, axis=(-1, -2))
    predictability = np.zeros(batch)
    if problem.ego_prediction is not None and config.predictability_weight > 0:
        steps = np.arange(1, positions.shape[-2] + 1)
        per_step = predictability_per_step(positions, problem.ego_prediction, config, rng, tables)
        predictability = config.predictability_weight * np.sum(config.discount**steps * per_step, axis=-1)
    terms = {"goal": goal, "control_effort": effort, "collision": collision, "predictability": predictability}
    terms.update(stage_term_costs(positions, config))
    return terms


def total_cost(terms: dict[str, np.ndarray]) -> np.ndarray:
    """Sum of the terms returned by ``evaluate_cost_terms`` (the built-in ones and every stage term)."""
    return sum(terms.values())
