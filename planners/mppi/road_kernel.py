"""The compiled inner loop of the road MPPI planner: roll out and cost every sampled sequence.

The hot path's twin of ``pa_compare.costs.road.road_cost_terms`` (same terms, same formulas;
``tests/planners/mppi/test_road_mppi.py`` checks that they agree at points where every term is active). Each
sample's bicycle rollout is projected onto the reference path with a windowed nearest-segment
search that starts from the segment of the previous step (``follow_on_path``): the path is resampled
at a fixed spacing, so a step of ``v dt`` moves the closest point about ``ceil(v_max dt / spacing)``
segments (``window``). Not at most: on the inside of a bend of radius ``R`` at lateral offset ``d``
the closest point moves ``v dt / (1 - d / R)`` (twice as fast at ``d = R / 2``, which a 5 m turn
reaches within the lane next to it). So when the closest segment is at the window's edge the window
moves on until it is not; along any rollout on the road this equals the global projection
(``tests/core/test_roads.py``).

Samples are split into the same fixed blocks as the unicycle kernel; which thread runs a block does
not change the numbers.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from pa_compare.compiled.projection import project_window
from planners.mppi.kernel import NOISE_STREAMS, SERIES_ROTATION_MAX_ANGLE, _cos_sin_small

# Layout of the kernel's weight vector (built per call by ``RoadMPPIPlanner._kernel_arguments``).
WEIGHT_LAYOUT = (
    "progress",
    "lateral",
    "speed",
    "target_speed",
    "boundary",
    "half_width",
    "collision",
    "acceleration",
    "steer_rate",
)
PROGRESS, LATERAL, SPEED, TARGET_SPEED, BOUNDARY, HALF_WIDTH, COLLISION, ACCELERATION, STEER_RATE = range(
    len(WEIGHT_LAYOUT)
)


@numba.njit(cache=True, parallel=True)
def road_rollout_costs(
    state,  # (5,)
    controls,  # (H, 2, M) sampled sequences
    dt_s,
    parameters,  # (5,) BicycleParameters.as_array()
    vertices,  # (P, 2) reference path
    arc_lengths,  # (P,)
    room_left,  # (P,)
    room_right,  # (P,)
    start_segment,
    start_progress,
    window,
    weights,  # (9,) see the layout above
    circle_offsets,  # (C,) ego footprint circles along the body axis
    other_circles,  # (H, O, C, 2)
    collision_inverses,  # (H, O, 2, 2)
    collision_scales,  # (H, O)
    kl_step_weights,  # (H,) lambda gamma^k; all zero switches the term off
    kl_means,  # (H, 2)
    kl_precisions,  # (H, 2, 2)
    kl_offsets,  # (H,)
    costs_out,  # (M,) written
    states_out,  # (M, H, 5) written: every sample's states at steps 1..H
):
    num_samples = controls.shape[2]
    horizon = controls.shape[0]
    num_others = other_circles.shape[1]
    num_circles = circle_offsets.shape[0]
    num_other_circles = other_circles.shape[2]
    for block in numba.prange(NOISE_STREAMS):
        lo = block * num_samples // NOISE_STREAMS
        hi = (block + 1) * num_samples // NOISE_STREAMS
        for m in range(lo, hi):
            x, y, yaw, speed, steer = state[0], state[1], state[2], state[3], state[4]
            cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
            segment = start_segment
            previous_s = start_progress
            cost = 0.0
            for k in range(horizon):
                acceleration, steer_rate = controls[k, 0, m], controls[k, 1, m]
                cost += (
                    weights[ACCELERATION] * acceleration * acceleration + weights[STEER_RATE] * steer_rate * steer_rate
                )
                x, y, yaw, cos_yaw, sin_yaw, speed, steer = _bicycle_advance_carried(
                    x, y, yaw, cos_yaw, sin_yaw, speed, steer, acceleration, steer_rate, dt_s, parameters
                )
                states_out[m, k, 0], states_out[m, k, 1], states_out[m, k, 2] = x, y, yaw
                states_out[m, k, 3], states_out[m, k, 4] = speed, steer
                s, d, segment = follow_on_path(x, y, vertices, arc_lengths, segment, window)
                cost -= weights[PROGRESS] * (s - previous_s)
                previous_s = s
                cost += weights[LATERAL] * d * d
                cost += weights[SPEED] * (speed - weights[TARGET_SPEED]) ** 2
                fraction = (s - arc_lengths[segment]) / (arc_lengths[segment + 1] - arc_lengths[segment])
                fraction = min(max(fraction, 0.0), 1.0)
                left = room_left[segment] + fraction * (room_left[segment + 1] - room_left[segment])
                right = room_right[segment] + fraction * (room_right[segment + 1] - room_right[segment])
                over_left = max(d + weights[HALF_WIDTH] - left, 0.0)
                over_right = max(-d + weights[HALF_WIDTH] - right, 0.0)
                cost += weights[BOUNDARY] * (over_left * over_left + over_right * over_right)
                if num_others > 0:
                    for o in range(num_others):
                        a, b = (
                            collision_inverses[k, o, 0, 0],
                            collision_inverses[k, o, 0, 1] + collision_inverses[k, o, 1, 0],
                        )
                        c = collision_inverses[k, o, 1, 1]
                        smallest = 1e300
                        for i in range(num_circles):
                            ex, ey = x + circle_offsets[i] * cos_yaw, y + circle_offsets[i] * sin_yaw
                            for j in range(num_other_circles):
                                dx, dy = ex - other_circles[k, o, j, 0], ey - other_circles[k, o, j, 1]
                                quadratic = a * dx * dx + b * dx * dy + c * dy * dy
                                smallest = min(smallest, quadratic)
                        cost += weights[COLLISION] * collision_scales[k, o] * math.exp(-0.5 * smallest)
                if kl_step_weights[k] > 0.0:
                    dx, dy = x - kl_means[k, 0], y - kl_means[k, 1]
                    quadratic = (
                        kl_precisions[k, 0, 0] * dx * dx
                        + (kl_precisions[k, 0, 1] + kl_precisions[k, 1, 0]) * dx * dy
                        + kl_precisions[k, 1, 1] * dy * dy
                    )
                    cost += kl_step_weights[k] * (kl_offsets[k] + 0.5 * quadratic)
            costs_out[m] = cost


@numba.njit(cache=True, inline="always")
def _bicycle_advance_carried(x, y, yaw, cos_yaw, sin_yaw, speed, steer, acceleration, steer_rate, dt_s, parameters):
    """``pa_compare.core.dynamics.bicycle_advance`` with the heading's cosine and sine carried along.

    The slip angle enters only through its sine and cosine, which follow from ``tan(steer)`` by algebra
    (``beta = atan(k tan(steer))``: ``cos beta = 1 / sqrt(1 + (k tan)^2)``), and the heading is rotated by
    the step's small yaw change with the Taylor series of the unicycle kernel: one ``tan`` per step
    instead of five trigonometric calls. Equal to ``bicycle_advance`` up to rounding.
    """
    l_f, l_r, max_speed, max_steer = parameters[0], parameters[1], parameters[2], parameters[3]
    slope = l_r / (l_f + l_r) * math.tan(steer)
    cos_slip = 1.0 / math.sqrt(1.0 + slope * slope)
    sin_slip = slope * cos_slip
    x_next = x + speed * (cos_yaw * cos_slip - sin_yaw * sin_slip) * dt_s
    y_next = y + speed * (sin_yaw * cos_slip + cos_yaw * sin_slip) * dt_s
    turn = speed * sin_slip / l_r * dt_s
    if abs(turn) <= SERIES_ROTATION_MAX_ANGLE:
        c, s = _cos_sin_small(turn)
    else:
        c, s = math.cos(turn), math.sin(turn)
    cos_next, sin_next = cos_yaw * c - sin_yaw * s, sin_yaw * c + cos_yaw * s
    speed_next = min(max(speed + acceleration * dt_s, 0.0), max_speed)
    steer_next = min(max(steer + steer_rate * dt_s, -max_steer), max_steer)
    return x_next, y_next, yaw + turn, cos_next, sin_next, speed_next, steer_next


@numba.njit(cache=True, inline="always")
def follow_on_path(x, y, vertices, arc_lengths, segment, window):
    """Frenet ``(s, d, segment)`` of ``(x, y)`` by a local search from the previous ``segment``.

    Searches segments ``segment - 1 .. segment + window``; while the closest one is at the far (near)
    edge of that range and the path goes on, searches the next ``window`` segments ahead (behind).
    """
    last_segment = vertices.shape[0] - 2
    low, high = max(segment - 1, 0), min(segment + window, last_segment)
    s, d, best = project_window(x, y, vertices, arc_lengths, low, high)
    while best == high and high < last_segment:
        low, high = high, min(high + window, last_segment)
        s, d, best = project_window(x, y, vertices, arc_lengths, low, high)
    while best == low and low > 0:
        low, high = max(low - window, 0), low
        s, d, best = project_window(x, y, vertices, arc_lengths, low, high)
    return s, d, best


def search_window(max_speed_mps: float, dt_s: float, spacing_m: float) -> int:
    """Segments a rollout can move in one step, plus a margin of two."""
    return int(math.ceil(max_speed_mps * dt_s / spacing_m)) + 2


def locate_on_path(vertices: np.ndarray, arc_lengths: np.ndarray, x: float, y: float) -> tuple[int, float]:
    """The segment and arc length of ``(x, y)`` by a global search (once per planning call)."""
    s, _, segment = project_window(x, y, vertices, arc_lengths, 0, vertices.shape[0] - 2)
    return int(segment), float(s)
