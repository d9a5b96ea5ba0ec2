"""Metrics every experiment family computes the same way: how much plans change, and speed changes.

Planning effort, two variants (both in m^2, averaged over consecutive plan pairs):

- ``plan_changes``: the paper's formula, index-aligned, ``sum_{k=0..H} ||x_k^t - x_k^{t+1}||^2``.
  Plan ``t+1`` starts one step later than plan ``t``, so even a plan that never changes scores about
  ``(H + 1) (v dt)^2`` at cruise speed: a floor that depends on speed, not on replanning.
- ``plan_changes_aligned``: the same sum over the overlapping absolute times,
  ``sum_{k=0..H-1} ||x_{k+1}^t - x_k^{t+1}||^2``. It is zero for a plan that is simply executed and
  measures only how much the plan changed.
"""

from __future__ import annotations

import numpy as np


def plan_changes(plan_positions: np.ndarray) -> np.ndarray:
    """Index-aligned change between consecutive plans, ``sum_{k=0..H} ||x_k^t - x_k^{t+1}||^2``.

    Args:
        plan_positions: ``(T, H + 1, 2)`` planned positions per step (m).

    Returns:
        ``(T - 1,)`` in m^2; entry ``t`` compares plan ``t + 1`` with plan ``t``.
    """
    return np.sum((plan_positions[:-1] - plan_positions[1:]) ** 2, axis=(-1, -2))


def plan_changes_aligned(plan_positions: np.ndarray) -> np.ndarray:
    """Time-aligned change between consecutive plans, ``sum_{k=0..H-1} ||x_{k+1}^t - x_k^{t+1}||^2``.

    The same as ``plan_changes`` but over the overlapping absolute times: ``(T, H + 1, 2)`` ->
    ``(T - 1,)`` in m^2, zero for a plan that is simply executed.
    """
    return np.sum((plan_positions[:-1, 1:] - plan_positions[1:, :-1]) ** 2, axis=(-1, -2))


def mean_abs_speed_change(speeds: np.ndarray, dt_s: float) -> float:
    """Mean |dv/dt| (m/s^2) of a ``(T,)`` sequence of executed speeds; NaN for fewer than two."""
    if speeds.shape[0] < 2:
        return float("nan")
    return float(np.mean(np.abs(np.diff(speeds))) / dt_s)
