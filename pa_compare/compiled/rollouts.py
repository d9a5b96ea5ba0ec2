"""Batched rollouts of the vehicle models of ``pa_compare.core.dynamics``, compiled.

``unicycle_rollout`` and ``bicycle_rollout`` iterate ``unicycle_step`` / ``bicycle_step`` over a
control sequence for many sequences at once; on the small batches of one planning step numpy's
per-call overhead would dominate, so the loop is compiled. ``bicycle_advance`` is the scalar bicycle
step that the road MPPI kernel inlines.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from pa_compare.core.dynamics import BicycleParameters
from pa_compare.core.validation import check_finite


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


def bicycle_rollout(state: np.ndarray, controls: np.ndarray, dt_s: float, parameters: BicycleParameters) -> np.ndarray:
    """Roll out ``(..., H, 2)`` control sequences from one ``(5,)`` state.

    Returns:
        ``(..., H + 1, 5)`` float64 states; index 0 is ``state``. Equal to iterating ``bicycle_step``.
    """
    state = check_finite("state", np.asarray(state, dtype=float))
    if state.shape != (5,):
        raise ValueError(f"state: expected a bicycle state of shape (5,), got {state.shape}")
    controls = np.asarray(controls, dtype=float)
    batch, horizon = controls.shape[:-2], controls.shape[-2]
    flat = np.ascontiguousarray(controls.reshape((-1, horizon, 2)))
    states = np.empty((flat.shape[0], horizon + 1, 5))
    # Read-only, as the road planner's parameters: one compiled ``bicycle_advance`` for both callers
    # (numba specialises on the writeable flag; a writeable array here compiled it a second time).
    frozen = parameters.as_array()
    frozen.flags.writeable = False
    _bicycle_rollout_loop(state, flat, dt_s, frozen, states)
    return states.reshape(batch + (horizon + 1, 5))


@numba.njit(cache=True)
def bicycle_advance(x, y, yaw, speed, steer, acceleration, steer_rate, dt_s, parameters):
    """One bicycle step on scalars (shared by the rollout below and the road MPPI kernel)."""
    l_f, l_r, max_speed, max_steer = parameters[0], parameters[1], parameters[2], parameters[3]
    slip = math.atan(l_r / (l_f + l_r) * math.tan(steer))
    heading = yaw + slip
    x_next = x + speed * math.cos(heading) * dt_s
    y_next = y + speed * math.sin(heading) * dt_s
    yaw_next = yaw + speed * math.sin(slip) / l_r * dt_s
    speed_next = min(max(speed + acceleration * dt_s, 0.0), max_speed)
    steer_next = min(max(steer + steer_rate * dt_s, -max_steer), max_steer)
    return x_next, y_next, yaw_next, speed_next, steer_next


@numba.njit(cache=True)
def _bicycle_rollout_loop(state, controls, dt_s, parameters, states_out):
    for m in range(controls.shape[0]):
        x, y, yaw, speed, steer = state[0], state[1], state[2], state[3], state[4]
        states_out[m, 0, :] = state
        for k in range(controls.shape[1]):
            x, y, yaw, speed, steer = bicycle_advance(
                x, y, yaw, speed, steer, controls[m, k, 0], controls[m, k, 1], dt_s, parameters
            )
            states_out[m, k + 1, 0], states_out[m, k + 1, 1], states_out[m, k + 1, 2] = x, y, yaw
            states_out[m, k + 1, 3], states_out[m, k + 1, 4] = speed, steer
