"""Vehicle models: one step and a batched rollout.

The unicycle (SPEC section 2) has state ``[x (m), y (m), heading (rad)]`` and control
``[v (m/s), omega (rad/s)]``, integrated with forward Euler over ``dt``:

    x' = x + v cos(heading) dt,   y' = y + v sin(heading) dt,   heading' = heading + omega dt.

Headings are never wrapped: a plan that turns through ``pi`` stays continuous, and nothing here
compares two headings directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numba
import numpy as np

from pa_compare.validation import check_finite


@dataclass(frozen=True)
class ControlBounds:
    """Box bounds on the controls ``[v, omega]`` (SPEC: v in [0, 1.6] m/s, omega in [-1.3, 1.3] rad/s)."""

    low: tuple[float, float] = (0.0, -1.3)
    high: tuple[float, float] = (1.6, 1.3)

    def __post_init__(self) -> None:
        low, high = np.asarray(self.low, float), np.asarray(self.high, float)
        check_finite("low", low)
        check_finite("high", high)
        if low.shape != (2,) or high.shape != (2,):
            raise ValueError("low, high: expected two numbers each, [v, omega]")
        if np.any(low > high):
            raise ValueError(f"low: must not exceed high, got low={self.low}, high={self.high}")

    def clip(self, controls: np.ndarray) -> np.ndarray:
        """Clip ``(..., 2)`` controls into the box."""
        return np.clip(controls, np.asarray(self.low), np.asarray(self.high))


def unicycle_step(state: np.ndarray, control: np.ndarray, dt_s: float) -> np.ndarray:
    """Advance ``(..., 3)`` states by ``(..., 2)`` controls over ``dt_s`` seconds."""
    x, y, heading = state[..., 0], state[..., 1], state[..., 2]
    speed, turn_rate = control[..., 0], control[..., 1]
    return np.stack(
        (
            x + speed * np.cos(heading) * dt_s,
            y + speed * np.sin(heading) * dt_s,
            heading + turn_rate * dt_s,
        ),
        axis=-1,
    )


def unicycle_rollout(state: np.ndarray, controls: np.ndarray, dt_s: float) -> np.ndarray:
    """Roll out control sequences from one start state.

    Args:
        state: ``(3,)`` start state, shared by every sequence.
        controls: ``(..., H, 2)`` control sequences (e.g. ``(M, H, 2)`` MPPI samples).
        dt_s: step length in seconds.

    Returns:
        ``(..., H + 1, 3)`` float64 states; index 0 is ``state``. Equal to iterating
        ``unicycle_step`` (a compiled loop: on the small batches of one planning step, numpy's
        per-call overhead would dominate).
    """
    state = np.asarray(state, dtype=float)
    controls = np.asarray(controls, dtype=float)
    batch, horizon = controls.shape[:-2], controls.shape[-2]
    flat = np.ascontiguousarray(controls.reshape((-1, horizon, 2)))
    states = np.empty((flat.shape[0], horizon + 1, 3))
    _unicycle_rollout_loop(state, flat, dt_s, states)
    return states.reshape(batch + (horizon + 1, 3))


@numba.njit(cache=True)
def _unicycle_rollout_loop(state, controls, dt_s, states_out):
    for m in range(controls.shape[0]):
        x, y, heading = state[0], state[1], state[2]
        states_out[m, 0, 0], states_out[m, 0, 1], states_out[m, 0, 2] = x, y, heading
        for k in range(controls.shape[1]):
            v, w = controls[m, k, 0], controls[m, k, 1]
            x += v * math.cos(heading) * dt_s
            y += v * math.sin(heading) * dt_s
            heading += w * dt_s
            states_out[m, k + 1, 0], states_out[m, k + 1, 1], states_out[m, k + 1, 2] = x, y, heading
