"""The observer of the single-agent experiment: a goal-directed constant-velocity mixture.

The observer (and prediction model) holds a belief ``b^g`` over the candidate goals. It predicts
the agent as a Gaussian mixture with one mode per goal, weighted by the belief: mode ``g`` moves
from the current position straight toward goal ``g`` at ``predicted_speed_mps`` (stopping at the
goal), with a fixed covariance ``prediction_std_m^2 I`` at every step.

Belief update (paper eq. 9): after each step the belief is multiplied by the likelihood of the newly
observed position under each mode's one-step-ahead prediction made at the previous step,
``N(x_t; mu^g_{t-1,1}, likelihood_std_m^2 I)``, and renormalised. The update runs in log space with
the maximum subtracted, so a belief that starts above zero never underflows to exactly zero and can
always recover (a zero prior stays zero: the goal is ruled out).

Two standard deviations, on purpose: ``prediction_std_m`` is the width of the prediction ``p`` that
the planner's KL sees, ``likelihood_std_m`` the observer's tolerance when scoring an observation.
The paper uses one Sigma for both; docs/design.md, "Calibration notes", gives the calibrated pair.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pa_compare.core.types import Prediction
from pa_compare.core.validation import check_finite, check_positive, check_positive_int, check_weights


@dataclass(frozen=True)
class GoalObserverConfig:
    """Settings of the goal-inference observer.

    Attributes:
        goals: ``(G, 2)`` candidate goal positions (m).
        prior: ``(G,)`` initial belief, non-negative, summing to 1.
        prediction_std_m: std of every prediction mode (m).
        likelihood_std_m: std of the observation likelihood in the belief update (m).
        predicted_speed_mps: constant speed of every mode (m/s).
        horizon_steps: number of predicted steps.
        dt_s: step length (s).
    """

    goals: tuple[tuple[float, float], ...] = ((20.0, 10.0), (20.0, -10.0))
    prior: tuple[float, ...] = (0.7, 0.3)
    prediction_std_m: float = 0.3
    likelihood_std_m: float = 0.8
    predicted_speed_mps: float = 1.0
    horizon_steps: int = 20
    dt_s: float = 0.2

    def __post_init__(self) -> None:
        goals = check_finite("goals", np.asarray(self.goals, dtype=float))
        if goals.ndim != 2 or goals.shape[1] != 2 or goals.shape[0] < 1:
            raise ValueError(f"goals: expected shape (G, 2) with G >= 1, got {goals.shape}")
        prior = check_weights("prior", np.asarray(self.prior, dtype=float))
        if prior.shape != (goals.shape[0],):
            raise ValueError(f"prior: expected {goals.shape[0]} entries (one per goal), got {prior.shape}")
        check_positive("prediction_std_m", self.prediction_std_m)
        check_positive("likelihood_std_m", self.likelihood_std_m)
        check_positive("predicted_speed_mps", self.predicted_speed_mps)
        check_positive_int("horizon_steps", self.horizon_steps)
        check_positive("dt_s", self.dt_s)


def constant_velocity_means(
    position: np.ndarray, goals: np.ndarray, speed_mps: float, dt_s: float, horizon_steps: int
) -> np.ndarray:
    """Goal-directed constant-velocity positions for steps ``1..H``.

    Args:
        position: ``(2,)`` current position; goals: ``(G, 2)``.

    Returns:
        ``(H, G, 2)``: ``position + min(speed k dt, ||g - position||) * unit(g - position)``.
    """
    offsets = goals - position
    distances = np.linalg.norm(offsets, axis=-1)
    directions = np.divide(offsets, distances[:, None], out=np.zeros_like(offsets), where=distances[:, None] > 0)
    travelled = np.minimum(speed_mps * dt_s * np.arange(1, horizon_steps + 1)[:, None], distances)
    return position + travelled[..., None] * directions


class GoalObserver:
    """Belief over goals plus the mixture prediction it implies (module docstring)."""

    def __init__(self, config: GoalObserverConfig) -> None:
        self.config = config
        self._goals = np.asarray(config.goals, dtype=float)
        self.reset()

    def reset(self) -> None:
        """Back to the prior."""
        with np.errstate(divide="ignore"):
            self._log_beliefs = np.log(np.asarray(self.config.prior, dtype=float))

    @property
    def goals(self) -> np.ndarray:
        return self._goals.copy()

    @property
    def beliefs(self) -> np.ndarray:
        """``(G,)`` the current belief, summing to 1."""
        shifted = np.exp(self._log_beliefs - np.max(self._log_beliefs))
        return shifted / shifted.sum()

    def predict(self, position: np.ndarray) -> Prediction:
        """The mixture prediction ``(H, G)`` of the agent observed at ``position`` ``(2,)``."""
        config = self.config
        position = check_finite("position", np.asarray(position, dtype=float))
        means = constant_velocity_means(
            position, self._goals, config.predicted_speed_mps, config.dt_s, config.horizon_steps
        )
        covariance = config.prediction_std_m**2 * np.eye(2)
        covariances = np.broadcast_to(covariance, means.shape[:2] + (2, 2))
        return Prediction(np.broadcast_to(self.beliefs, means.shape[:2]), means, covariances)

    def update(self, previous_prediction: Prediction, observed_position: np.ndarray) -> np.ndarray:
        """Bayes update with the newly observed position; returns the new belief ``(G,)``.

        Args:
            previous_prediction: the prediction made one step earlier (its first step's mode means
                are the likelihood means).
            observed_position: ``(2,)`` the position observed now.
        """
        observed_position = check_finite("observed_position", np.asarray(observed_position, dtype=float))
        squared = np.sum((observed_position - previous_prediction.means[0]) ** 2, axis=-1)
        # The Gaussian's normalising constant is the same for every goal and cancels.
        self._log_beliefs = self._log_beliefs - 0.5 * squared / self.config.likelihood_std_m**2
        self._log_beliefs -= np.max(self._log_beliefs)
        return self.beliefs
