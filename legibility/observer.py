"""Boltzmann-rational inference of a latent choice (a goal, a passing side) from a position.

The observer assumes the agent is noisily optimal for its choice ``c``: the probability of a path
``xi`` from the start ``s`` to ``x`` is ``exp(-beta C(xi)) exp(-beta V_c(x)) / exp(-beta V_c(s))``, with
``V_c`` the cost-to-go of choice ``c``. When the running cost ``C`` does not depend on the choice (here:
path length), it cancels in the normalisation over choices and the posterior depends on ``x`` alone:

    P(c | xi_{s->x}) = softmax_c[ log prior_c + beta (V_c(s) - V_c(x)) ]

Each choice's cost-to-go is the distance to a via point plus a fixed remainder,
``V_c(x) = ||x - via_c|| + remaining_c`` (m): a goal is a via point with remainder 0; passing a
neighbour on one side is the detour through a point beside it, remainder the distance on to the goal.

``beta`` (1/m) is the observer's rationality. The single-agent experiment's Bayes observer (constant-
velocity modes at ``v_obs``, likelihood std ``sigma``) has, to first order in the step, the same
log-odds increments as this model with ``beta = v_obs dt / sigma^2`` (docs/design.md derives it;
``tests/legibility/test_legibility_observer.py`` checks it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pa_compare.core.validation import check_finite, check_planar_points, check_positive, check_prior


def observer_equivalent_beta(predicted_speed_mps: float, dt_s: float, likelihood_std_m: float) -> float:
    """``beta = v_obs dt / sigma^2`` (1/m): the Boltzmann rationality matching the Bayes observer."""
    return predicted_speed_mps * dt_s / likelihood_std_m**2


@dataclass(frozen=True)
class BoltzmannObserver:
    """Goal (or choice) posterior from cost-to-go, prior and rationality ``beta``.

    Attributes:
        via_points: ``(C, 2)`` via point of each choice (m); the goals themselves for goal inference.
        remaining_m: ``(C,)`` cost-to-go after the via point (m); zeros for goals.
        prior: ``(C,)`` the observer's initial belief (non-negative, sums to 1).
        start_position: ``(2,)`` where the observer first saw the agent (m).
        beta: rationality (1/m), > 0.
    """

    via_points: tuple[tuple[float, float], ...]
    remaining_m: tuple[float, ...]
    prior: tuple[float, ...]
    start_position: tuple[float, float]
    beta: float

    def __post_init__(self) -> None:
        via = check_planar_points("via_points", self.via_points, minimum=2)
        remaining = check_finite("remaining_m", np.asarray(self.remaining_m, dtype=float))
        if remaining.shape != (via.shape[0],):
            raise ValueError(f"remaining_m: expected {via.shape[0]} entries, got {remaining.shape}")
        if np.any(remaining < 0):
            raise ValueError("remaining_m: cost-to-go remainders must be >= 0")
        check_prior("prior", self.prior, via.shape[0])
        start = check_finite("start_position", np.asarray(self.start_position, dtype=float))
        if start.shape != (2,):
            raise ValueError(f"start_position: expected two numbers (x, y), got shape {start.shape}")
        check_positive("beta", self.beta)

    @classmethod
    def for_goals(cls, goals, prior, start_position, beta: float) -> BoltzmannObserver:
        """Goal inference: one choice per goal, ``V_g(x) = ||x - g||``."""
        goals = np.asarray(goals, dtype=float)
        return cls(
            via_points=tuple(map(tuple, goals)),
            remaining_m=(0.0,) * goals.shape[0],
            prior=tuple(prior),
            start_position=tuple(start_position),
            beta=beta,
        )

    @property
    def num_choices(self) -> int:
        return len(self.via_points)

    def cost_to_go(self, positions: np.ndarray) -> np.ndarray:
        """``V_c(x)``: positions ``(..., 2)`` -> ``(..., C)`` in m."""
        positions = np.asarray(positions, dtype=float)
        via = np.asarray(self.via_points)
        # Per coordinate rather than np.linalg.norm over a length-2 axis: about 10x faster on the
        # (M, H, C) batches of a sampling planner.
        dx = positions[..., 0, None] - via[:, 0]
        dy = positions[..., 1, None] - via[:, 1]
        return np.sqrt(dx * dx + dy * dy) + np.asarray(self.remaining_m)

    def log_odds_offsets(self) -> np.ndarray:
        """``(C,)`` ``log prior_c + beta V_c(start)``: the logits' position-independent part."""
        with np.errstate(divide="ignore"):  # a zero prior rules a choice out: log 0 = -inf
            log_prior = np.log(np.asarray(self.prior, dtype=float))
        return log_prior + self.beta * self.cost_to_go(np.asarray(self.start_position))

    def log_posterior(self, positions: np.ndarray) -> np.ndarray:
        """``log P(c | x)``: positions ``(..., 2)`` -> ``(..., C)``, normalised with the max subtracted."""
        logits = self.log_odds_offsets() - self.beta * self.cost_to_go(positions)
        top = np.max(logits, axis=-1, keepdims=True)
        return logits - top - np.log(np.sum(np.exp(logits - top), axis=-1, keepdims=True))

    def posterior(self, positions: np.ndarray) -> np.ndarray:
        """``P(c | x)``: positions ``(..., 2)`` -> ``(..., C)``, each row summing to 1."""
        return np.exp(self.log_posterior(positions))
