"""Vehicle models: one step and a batched rollout.

Two models: the unicycle of the single-agent and swapping tasks, and the kinematic bicycle of the
road scenarios.

The unicycle (docs/design.md, "Experiment settings") has state ``[x (m), y (m), heading (rad)]`` and control
``[v (m/s), omega (rad/s)]``, integrated with forward Euler over ``dt``:

    x' = x + v cos(heading) dt,   y' = y + v sin(heading) dt,   heading' = heading + omega dt.

The kinematic bicycle (docs/design.md, "Experiment settings"; reference point the centre of gravity) has
state ``[x (m), y (m), yaw (rad), v (m/s), steer (rad)]`` and control ``[acceleration (m/s^2),
steering rate (rad/s)]``. With the slip angle ``beta = atan(l_r / (l_f + l_r) tan(steer))``:

    x' = x + v cos(yaw + beta) dt,   y' = y + v sin(yaw + beta) dt,   yaw' = yaw + v sin(beta) / l_r dt,
    v' = clip(v + acceleration dt, 0, v_max),   steer' = clip(steer + steering_rate dt, -steer_max, steer_max).

Speed and steering angle are states, so their limits are enforced by clipping the state (a vehicle
does not reverse); the controls' own box is the planner's business.

Headings are never wrapped: a plan that turns through ``pi`` stays continuous, and nothing here
compares two headings directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pa_compare.core.validation import check_finite, check_positive


@dataclass(frozen=True)
class ControlBounds:
    """Box bounds on the controls ``[v, omega]`` (docs/design.md, "Experiment settings": v in [0, 1.6] m/s, omega in [-1.3, 1.3] rad/s)."""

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


@dataclass(frozen=True)
class BicycleParameters:
    """Kinematic bicycle geometry and limits; defaults from the authors' road code (docs/design.md, "Experiment settings").

    Attributes:
        front_axle_m, rear_axle_m: ``l_f``, ``l_r``: distances from the centre of gravity to the axles.
        length_m, width_m: the footprint box, centred on the centre of gravity (collision and drawing).
        max_speed_mps: the speed state is clipped into ``[0, max_speed_mps]``.
        max_steer_rad: the steering angle state is clipped into ``[-max_steer_rad, max_steer_rad]``.
        max_acceleration_mps2, max_steer_rate_radps: the control box (symmetric).
    """

    front_axle_m: float = 1.12
    rear_axle_m: float = 1.91
    length_m: float = 4.5
    width_m: float = 1.8
    max_speed_mps: float = 15.0
    max_steer_rad: float = 0.6
    max_acceleration_mps2: float = 11.5
    max_steer_rate_radps: float = 0.4

    def __post_init__(self) -> None:
        for name in (
            "front_axle_m",
            "rear_axle_m",
            "length_m",
            "width_m",
            "max_speed_mps",
            "max_steer_rad",
            "max_acceleration_mps2",
            "max_steer_rate_radps",
        ):
            check_positive(name, getattr(self, name))
        if self.max_steer_rad >= math.pi / 2:
            raise ValueError(f"max_steer_rad: must be below pi/2, got {self.max_steer_rad}")

    @property
    def control_bounds(self) -> ControlBounds:
        """The box on ``[acceleration, steering rate]``."""
        return ControlBounds(
            low=(-self.max_acceleration_mps2, -self.max_steer_rate_radps),
            high=(self.max_acceleration_mps2, self.max_steer_rate_radps),
        )

    def as_array(self) -> np.ndarray:
        """``(5,)`` ``[l_f, l_r, max_speed, max_steer, unused]`` in the order the compiled loops read."""
        return np.array([self.front_axle_m, self.rear_axle_m, self.max_speed_mps, self.max_steer_rad, 0.0])


def bicycle_step(state: np.ndarray, control: np.ndarray, dt_s: float, parameters: BicycleParameters) -> np.ndarray:
    """Advance ``(..., 5)`` bicycle states by ``(..., 2)`` controls over ``dt_s`` seconds."""
    state = np.asarray(state, dtype=float)
    control = np.asarray(control, dtype=float)
    x, y, yaw, speed, steer = (state[..., i] for i in range(5))
    l_f, l_r = parameters.front_axle_m, parameters.rear_axle_m
    slip = np.arctan(l_r / (l_f + l_r) * np.tan(steer))
    return np.stack(
        (
            x + speed * np.cos(yaw + slip) * dt_s,
            y + speed * np.sin(yaw + slip) * dt_s,
            yaw + speed * np.sin(slip) / l_r * dt_s,
            np.clip(speed + control[..., 0] * dt_s, 0.0, parameters.max_speed_mps),
            np.clip(steer + control[..., 1] * dt_s, -parameters.max_steer_rad, parameters.max_steer_rad),
        ),
        axis=-1,
    )
