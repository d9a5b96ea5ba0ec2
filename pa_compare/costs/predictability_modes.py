"""How the predictability term is traded against the task: fixed, adaptive or lexicographic (issue 13).

The paper's planner adds ``lambda * sum_k gamma^k KL(q(x_k) || p(x_k))`` with a FIXED lambda and
names two ways out of tuning it (Sec. 6, Future Work): adjust lambda online, "increasingly
prioritizing predictability in safety-critical moments" (Bastarache et al. 2023, Dragan & Srinivasa
2014), or optimise lexicographically, "predictability prioritized subject to a performance
constraint". A ``PredictabilityMode`` selects one of the three per run; it is a planner option, not
a new planner. With ``K_m = sum_k gamma^k KL_k`` the undiscounted-by-lambda predictability cost of
sample ``m`` and ``J_m`` its task cost (every other term):

- ``fixed``: ``J_m + lambda K_m``, the paper's cost; lambda from ``--lambdas``. Bit-identical to
  the planners before this module existed (the planners do not even call it).
- ``adaptive``: ``J_m + lambda_t K_m`` with, at every MPPI iteration,
  ``lambda_t = rho * IQR_m(J) / IQR_m(K) * (1 + conflict_gain * closeness)``: the KL's spread over
  the step's samples is held at a fixed fraction ``rho`` of the task's spread, so lambda_t is
  scale-free (multiply the task cost by c and lambda_t is multiplied by c), and it is raised when
  another agent's predicted disc is close to the nominal plan (``closeness`` in [0, 1], 1 inside the
  collision radius), when a surprise costs most (Bastarache et al.'s "legibility matters when
  close", Dragan & Srinivasa's arbitration raised with the stakes). No oracle: J, K and the others'
  predictions are what the agent plans with. ``rho`` is the run's ``lambda`` column.
- ``lexicographic``: among the samples whose task cost is within a relative slack of this step's
  best, ``J_m <= min J + slack * (median J - min J)``, the most predictable: importance weights
  ``exp(-(K_m - min_F K) / T_K)`` on that feasible set ``F`` (0 outside), with the temperature
  ``T_K = temperature_fraction * (median_F K - min_F K)`` relative to the KL spread on ``F`` (so no
  magnitude is tuned). ``slack = 1`` keeps the better half of the samples (those at or below the
  median task cost); ``slack -> 0`` keeps only the best, i.e. plain task-only MPPI's argmin. When
  the KL does not vary on ``F`` (no prediction) the weights fall back to the task cost's MPPI weights
  on ``F``. ``slack`` is the run's ``lambda`` column.

One setting for all experiments (no per-task tuning): ``DEFAULT_RHO``, ``DEFAULT_CONFLICT_GAIN``,
``DEFAULT_SLACK``, ``DEFAULT_TEMPERATURE_FRACTION`` below, the same in the single-agent, swapping
and road experiments.

Everything here is plain numpy over the per-sample arrays, so every sampling planner (unicycle and
road MPPI) calls the same helpers: ``mode_sample_weights``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MODE_KINDS: tuple[str, ...] = ("fixed", "adaptive", "lexicographic")

#: adaptive: the KL's spread over the samples as a fraction of the task cost's spread.
DEFAULT_RHO = 0.5
#: adaptive: lambda_t is multiplied by up to 1 + this when another agent is within its collision radius.
DEFAULT_CONFLICT_GAIN = 1.0
#: lexicographic: relative slack on the task cost, in (0, 1].
DEFAULT_SLACK = 0.2
#: lexicographic: the KL softmax temperature as a fraction of the KL's spread on the feasible set.
DEFAULT_TEMPERATURE_FRACTION = 0.1


@dataclass(frozen=True)
class PredictabilityMode:
    """One way of weighting the predictability term (see the module docstring).

    Attributes:
        kind: ``fixed``, ``adaptive`` or ``lexicographic``.
        rho: adaptive only: the target ratio of the KL's spread to the task's spread (>= 0).
        conflict_gain: adaptive only: how much closeness to another agent raises lambda_t (>= 0).
        slack: lexicographic only: relative slack on the task cost, in (0, 1].
        temperature_fraction: lexicographic only: the KL temperature relative to its spread (> 0).
    """

    kind: str = "fixed"
    rho: float = DEFAULT_RHO
    conflict_gain: float = DEFAULT_CONFLICT_GAIN
    slack: float = DEFAULT_SLACK
    temperature_fraction: float = DEFAULT_TEMPERATURE_FRACTION

    def __post_init__(self) -> None:
        check_mode_kind(self.kind)
        if not (math.isfinite(self.rho) and self.rho >= 0):
            raise ValueError(f"predictability_rho: must be finite and >= 0, got {self.rho}")
        if not (math.isfinite(self.conflict_gain) and self.conflict_gain >= 0):
            raise ValueError(f"predictability_conflict_gain: must be finite and >= 0, got {self.conflict_gain}")
        check_slack(self.slack)
        if not (math.isfinite(self.temperature_fraction) and self.temperature_fraction > 0):
            raise ValueError(
                f"predictability_temperature_fraction: must be finite and > 0, got {self.temperature_fraction}"
            )

    @property
    def is_fixed(self) -> bool:
        return self.kind == "fixed"

    @property
    def parameter(self) -> float:
        """What a run of this mode carries in its ``lambda`` column: rho, the slack, or 0 for fixed."""
        return {"adaptive": self.rho, "lexicographic": self.slack}.get(self.kind, 0.0)

    @classmethod
    def for_run(cls, kind: str, parameter: float) -> PredictabilityMode:
        """The mode of a sweep run: ``parameter`` is the run's ``lambda`` column (lambda, rho or slack)."""
        check_mode_kind(kind)
        if kind == "adaptive":
            return cls(kind, rho=float(parameter))
        if kind == "lexicographic":
            return cls(kind, slack=float(parameter))
        return cls(kind)


def check_mode_kind(kind: str) -> str:
    if kind not in MODE_KINDS:
        raise ValueError(f"predictability: unknown mode {kind!r}; valid: {', '.join(MODE_KINDS)}")
    return kind


def check_slack(slack: float) -> float:
    if not (math.isfinite(slack) and 0 < slack <= 1):
        raise ValueError(f"predictability_slack: must be in (0, 1], got {slack}")
    return slack


FIXED = PredictabilityMode()


def mode_parameter(kind: str, rho: float | None = None, slack: float | None = None) -> float | None:
    """The one number a non-fixed mode's runs carry in the ``lambda`` column (None for fixed)."""
    if kind == "adaptive":
        return DEFAULT_RHO if rho is None else float(rho)
    if kind == "lexicographic":
        return DEFAULT_SLACK if slack is None else check_slack(float(slack))
    return None


def robust_spread(values: np.ndarray) -> float:
    """The interquartile range of the finite ``values``, or their ``median - min`` if that is 0
    (most samples tie, e.g. clipped at a bound), or 0."""
    finite = values[np.isfinite(values)]
    if finite.size < 2:
        return 0.0
    low, median, high = np.percentile(finite, (25.0, 50.0, 75.0))
    spread = float(high - low)
    if spread > 0:
        return spread
    return float(median - finite.min())


def conflict_closeness(positions: np.ndarray, centres: np.ndarray | None, radii: np.ndarray | None) -> float:
    """How close the nominal plan comes to another agent's predicted disc, in [0, 1].

    ``max_o r_o / max(min_k ||p_k - c_{k,o}||, r_o)``: 1 when the plan enters a disc, ``r / d`` at
    distance ``d``, 0 without other agents. ``positions`` ``(H, 2)``, ``centres`` ``(H, O, 2)``, ``radii`` ``(O,)``.
    """
    if centres is None or radii is None or radii.size == 0:
        return 0.0
    horizon = min(positions.shape[0], centres.shape[0])
    distances = np.linalg.norm(positions[:horizon, None, :] - centres[:horizon], axis=-1).min(axis=0)
    return float(np.max(radii / np.maximum(distances, np.maximum(radii, 1e-9))))


def adaptive_lambda(mode: PredictabilityMode, task_costs: np.ndarray, kl_costs: np.ndarray, closeness: float) -> float:
    """``lambda_t = rho * spread(J) / spread(K) * (1 + conflict_gain * closeness)``; 0 if K has no spread."""
    kl_spread = robust_spread(kl_costs)
    if kl_spread <= 0:
        return 0.0
    return mode.rho * robust_spread(task_costs) / kl_spread * (1.0 + mode.conflict_gain * closeness)


def lexicographic_feasible(task_costs: np.ndarray, slack: float) -> np.ndarray:
    """``(M,)`` bool: finite samples with ``J <= min J + slack * (median J - min J)`` (the best always is)."""
    finite = np.isfinite(task_costs)
    if not finite.any():
        return finite
    best = float(task_costs[finite].min())
    median = float(np.median(task_costs[finite]))
    return finite & (task_costs <= best + slack * (median - best))


def lexicographic_weights(
    mode: PredictabilityMode, task_costs: np.ndarray, kl_costs: np.ndarray, task_temperature: float
) -> np.ndarray:
    """Normalised ``(M,)`` importance weights of the lexicographic mode (all 0 if no cost is finite)."""
    feasible = lexicographic_feasible(task_costs, mode.slack) & np.isfinite(kl_costs)
    weights = np.zeros(task_costs.shape[0])
    if not feasible.any():
        return weights
    kl = kl_costs[feasible]
    best_kl = float(kl.min())
    spread = float(np.median(kl) - best_kl)
    if spread > 0:
        exponent = -(kl - best_kl) / (mode.temperature_fraction * spread)
    else:  # the KL does not rank the feasible samples: rank them by the task cost
        task = task_costs[feasible]
        exponent = -(task - task.min()) / task_temperature
    values = np.exp(exponent)
    weights[feasible] = values / values.sum()
    return weights


def mode_sample_weights(
    mode: PredictabilityMode,
    task_costs: np.ndarray,
    kl_costs: np.ndarray,
    temperature: float,
    closeness: float = 0.0,
) -> tuple[np.ndarray, float]:
    """The importance weights of one sampling iteration under a non-fixed ``mode``, and the lambda used.

    For a planner whose kernel returns the task cost ``J`` ``(M,)`` and the predictability cost
    ``K`` ``(M,)`` (``sum_k gamma^k KL_k``, lambda = 1) separately. ``temperature`` is the MPPI
    softmax temperature of the task (adaptive: of ``J + lambda_t K``). Returns normalised weights
    (all zero when no sample is finite) and lambda_t (adaptive), or ``nan`` (lexicographic).
    """
    if mode.kind == "adaptive":
        weight = adaptive_lambda(mode, task_costs, kl_costs, closeness)
        costs = task_costs + weight * kl_costs if weight > 0 else task_costs
        return softmax_weights(costs, temperature), weight
    if mode.kind == "lexicographic":
        return lexicographic_weights(mode, task_costs, kl_costs, temperature), float("nan")
    raise ValueError("mode_sample_weights: the fixed mode is the planner's own weighting")


def softmax_weights(costs: np.ndarray, temperature: float) -> np.ndarray:
    """``exp(-(J - min J) / T)`` normalised, 0 for non-finite costs (all 0 if none is finite)."""
    finite = np.isfinite(costs)
    weights = np.zeros(costs.shape[0])
    if not finite.any():
        return weights
    shifted = costs[finite] - costs[finite].min()
    values = np.exp(-shifted / temperature)
    weights[finite] = values / values.sum()
    return weights


def gaussian_kl_2d(mean_q: np.ndarray, cov_q: np.ndarray, mean_p: np.ndarray, cov_p: np.ndarray) -> np.ndarray:
    """``KL(N(mean_q, cov_q) || N(mean_p, cov_p))`` of 2-D Gaussians, broadcast over leading axes."""
    precision = np.linalg.inv(cov_p)
    diff = mean_p - mean_q
    trace = np.einsum("...ij,...ji->...", precision, cov_q)
    quadratic = np.einsum("...i,...ij,...j->...", diff, precision, diff)
    log_det = np.log(np.linalg.det(cov_p)) - np.log(np.linalg.det(cov_q))
    return 0.5 * (trace - 2.0 + quadratic + log_det)


#: The planned-position covariance of the ``mean_prediction_kl`` metric: ``(0.1 m)^2 I``, the
#: planners' ``planned_position_std_m`` in every family, fixed so the metric compares planners.
METRIC_PLANNED_STD_M = 0.1


def mixture_prediction_kl(
    positions: np.ndarray, weights: np.ndarray, means: np.ndarray, covariances: np.ndarray
) -> np.ndarray:
    """Per step, ``KL(N(x, (0.1 m)^2 I) || sum_g w_g N(mu_g, S_g))`` by the variational surrogate
    (``-log sum_g w_g exp(-KL_g)``; exact for one mode). ``positions`` ``(T, 2)``, ``weights``
    ``(T, G)``, ``means`` ``(T, G, 2)``, ``covariances`` ``(T, G, 2, 2)`` -> ``(T,)``."""
    cov_q = METRIC_PLANNED_STD_M**2 * np.eye(2)
    mode_kls = gaussian_kl_2d(positions[:, None, :], cov_q, means, covariances)  # (T, G)
    smallest = np.min(np.where(weights > 0, mode_kls, np.inf), axis=1)
    total = np.sum(np.where(weights > 0, weights * np.exp(smallest[:, None] - mode_kls), 0.0), axis=1)
    return smallest - np.log(total)


def mode_planner_options(options: dict, kind: str, parameter: float) -> dict:
    """A planner's options for a run of mode ``kind``: unchanged for fixed (the code path of before
    issue 13), plus ``predictability=PredictabilityMode`` otherwise (a planner that has no such
    option refuses it: the mode is not supported there)."""
    if kind == "fixed":
        return options
    return {**options, "predictability": PredictabilityMode.for_run(kind, parameter)}


def mode_cost_weight(kind: str, parameter: float) -> float:
    """The cost's ``predictability_weight`` for a run: lambda for fixed; 1 otherwise (the term is on;
    the mode, not the weight, sets how much it counts)."""
    return float(parameter) if kind == "fixed" else 1.0


def planner_lambda(planner: object) -> float:
    """The predictability weight ``planner`` used in its last plan (for the episode logs): its
    ``predictability_lambda`` if it has one (the MPPI planners: lambda_t in the adaptive mode, nan in
    the lexicographic one), else its cost's fixed ``predictability_weight``, else nan."""
    value = getattr(planner, "predictability_lambda", None)
    if value is None:
        value = getattr(getattr(planner, "cost", None), "predictability_weight", float("nan"))
    return float(value)
