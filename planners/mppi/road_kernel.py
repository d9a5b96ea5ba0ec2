"""The compiled inner loop of the road MPPI planner: roll out and cost every sampled sequence.

The hot path's twin of ``pa_compare.costs.road.road_cost_terms`` (the terms declared in
``pa_compare.costs.terms.ROAD_TERMS``, same formulas; ``tests/planners/mppi/test_road_mppi.py`` checks
that they agree, term by term, at points where every term is active). Its inputs travel in one
named structure, ``RoadKernelInputs``, built once per planning call by
``RoadMPPIPlanner._kernel_inputs``.

Each sample's bicycle rollout is projected onto the reference path with a windowed nearest-segment
search that starts from the segment of the previous step (``follow_on_path``): the path is resampled
at a fixed spacing, so a step of ``v dt`` moves the closest point about ``ceil(v_max dt / spacing)``
segments (``window``). Not at most: on the inside of a bend of radius ``R`` at lateral offset ``d``
the closest point moves ``v dt / (1 - d / R)`` (twice as fast at ``d = R / 2``, which a 5 m turn
reaches within the lane next to it). So when the closest segment is at the window's edge the window
moves on until it is not; along any rollout on the road this equals the global projection
(``tests/core/test_roads.py``).

Layout, as in the unicycle kernel (``planners/mppi/kernel.py``): the samples are split into the same
``NOISE_STREAMS`` fixed blocks (``prange`` over blocks), each block keeps its rollout state and scratch
in arrays of its own (structure of arrays), and every loop over the block's samples is innermost.
Which thread runs a block does not change the numbers. Each sample sees the arithmetic of the former
samples-outermost scalar loop in the same order, so costs and states are bit-identical to it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from pa_compare.compiled.projection import project_window
from planners.mppi.kernel import NOISE_STREAMS, SERIES_ROTATION_MAX_ANGLE, _block_bounds, _cos_sin_small


class RoadKernelInputs(NamedTuple):
    """What ``road_rollout_costs`` needs besides the samples, fixed for one planning call.

    numba takes a ``NamedTuple`` as one argument (each field keeps its own type) and reads its
    fields by name inside compiled code. Arrays should be C-contiguous and read-only, so every call
    hits the same compiled specialisation.

    The weight fields carry the names of the ``RoadCostConfig`` fields declared in
    ``pa_compare.costs.terms.ROAD_TERMS``; the predictability weight lambda reaches the kernel
    folded into ``kl_step_weights``.
    """

    state: np.ndarray  # (5,) the current bicycle state
    dt_s: float  # step length (s)
    parameters: np.ndarray  # (5,) BicycleParameters.as_array()
    vertices: np.ndarray  # (P, 2) reference path (m)
    arc_lengths: np.ndarray  # (P,) m
    room_left: np.ndarray  # (P,) room to the left edge (m)
    room_right: np.ndarray  # (P,) room to the right edge (m)
    start_segment: int  # the state's segment of the path (``locate_on_path``)
    start_progress: float  # the state's arc length (m)
    window: int  # segments searched per step (``search_window``)
    progress_weight: float
    lateral_weight: float
    speed_weight: float
    target_speed_mps: float
    boundary_weight: float
    half_width_m: float  # the ego footprint's half width (m)
    collision_weight: float
    acceleration_weight: float
    steer_rate_weight: float
    circle_offsets: np.ndarray  # (C,) ego footprint circles along the body axis (m)
    other_circles: np.ndarray  # (H, O, C, 2) m
    collision_inverses: np.ndarray  # (H, O, 2, 2) S^-1
    collision_scales: np.ndarray  # (H, O) l^2 / sqrt(det S)
    kl_step_weights: np.ndarray  # (H,) lambda gamma^k; all zero switches the term off
    kl_means: np.ndarray  # (H, 2) m
    kl_precisions: np.ndarray  # (H, 2, 2) 1/m^2
    kl_offsets: np.ndarray  # (H,)


@numba.njit(cache=True, parallel=True)
def road_rollout_costs(inputs, controls, costs_out, states_out):
    """Roll out and cost every sample.

    Args:
        inputs: the ``RoadKernelInputs`` of the planning call.
        controls: ``(H, 2, M)`` sampled ``[acceleration, steering rate]`` sequences.
        costs_out: ``(M,)`` written: total cost per sample.
        states_out: ``(M, H, 5)`` written: every sample's states at steps ``1..H``.
    """
    num_samples = controls.shape[2]
    segments = _segment_tables(inputs.vertices, inputs.arc_lengths)
    for block in numba.prange(NOISE_STREAMS):
        lo, hi = _block_bounds(block, NOISE_STREAMS, num_samples)
        rollout = _start_road_rollouts(hi - lo, inputs)
        for k in range(controls.shape[0]):
            _road_step(k, lo, controls, inputs, segments, rollout, states_out)
        costs_out[lo:hi] = rollout[9]


@numba.njit(cache=True, inline="always")
def _segment_tables(vertices, arc_lengths):
    """Per segment ``j``: its direction ``(ex, ey)`` and squared length, as ``project_window`` computes them."""
    count = vertices.shape[0] - 1
    ex, ey, length_sq = np.empty(count), np.empty(count), np.empty(count)
    for j in range(count):
        ex[j], ey[j] = vertices[j + 1, 0] - vertices[j, 0], vertices[j + 1, 1] - vertices[j, 1]
        length = arc_lengths[j + 1] - arc_lengths[j]
        length_sq[j] = length * length
    return ex, ey, length_sq


@numba.njit(cache=True, inline="always")
def _start_road_rollouts(count, inputs):
    """Per-block rollout state and scratch, one array each (so LLVM can tell that they do not overlap).

    ``(x, y, yaw, cos_yaw, sin_yaw, speed, steer, segment, previous_s, cost, s, d, scratch, best_t)``.
    """
    state = inputs.state
    x = np.full(count, state[0])
    y = np.full(count, state[1])
    yaw = np.full(count, state[2])
    cos_yaw = np.full(count, math.cos(state[2]))
    sin_yaw = np.full(count, math.sin(state[2]))
    speed = np.full(count, state[3])
    steer = np.full(count, state[4])
    segment = np.full(count, inputs.start_segment)
    previous_s = np.full(count, inputs.start_progress)
    cost = np.zeros(count)
    s = np.empty(count)
    d = np.empty(count)
    scratch = np.empty(count)
    best_t = np.empty(count)
    return x, y, yaw, cos_yaw, sin_yaw, speed, steer, segment, previous_s, cost, s, d, scratch, best_t


@numba.njit(cache=True, inline="always")
def _road_step(k, lo, controls, inputs, segments, rollout, states_out):
    """Step ``k`` of one block (samples ``lo ..``): advance every sample, project it, add its step cost.

    Each sample sees the arithmetic of the scalar loop it replaces, in the same order (the cost terms
    are added in the order of ``ROAD_TERMS``' formulas), so costs and states are bit-identical to it;
    only the loops run over the block's samples innermost.
    """
    x, y, yaw, cos_yaw, sin_yaw, speed, steer, segment, previous_s, cost, s, d, scratch, best_t = rollout
    dt_s, parameters = inputs.dt_s, inputs.parameters
    acceleration_weight, steer_rate_weight = inputs.acceleration_weight, inputs.steer_rate_weight
    count = x.shape[0]
    for m in range(count):
        acceleration, steer_rate = controls[k, 0, lo + m], controls[k, 1, lo + m]
        cost[m] += acceleration_weight * acceleration * acceleration + steer_rate_weight * steer_rate * steer_rate
        x[m], y[m], yaw[m], cos_yaw[m], sin_yaw[m], speed[m], steer[m] = _bicycle_advance_carried(
            x[m], y[m], yaw[m], cos_yaw[m], sin_yaw[m], speed[m], steer[m], acceleration, steer_rate, dt_s, parameters
        )
        states_out[lo + m, k, 0], states_out[lo + m, k, 1], states_out[lo + m, k, 2] = x[m], y[m], yaw[m]
        states_out[lo + m, k, 3], states_out[lo + m, k, 4] = speed[m], steer[m]
    _follow_on_path_block(
        x, y, inputs.vertices, inputs.arc_lengths, segments, inputs.window, segment, s, d, scratch, best_t
    )
    _add_path_terms(inputs, speed, segment, s, d, previous_s, cost)
    if inputs.other_circles.shape[1] > 0:
        _add_collisions(k, inputs, x, y, cos_yaw, sin_yaw, scratch, cost)
    kl_weight = inputs.kl_step_weights[k]
    if kl_weight > 0.0:
        means, precisions, offset = inputs.kl_means, inputs.kl_precisions, inputs.kl_offsets[k]
        mx, my = means[k, 0], means[k, 1]
        pxx, pxy, pyy = precisions[k, 0, 0], precisions[k, 0, 1] + precisions[k, 1, 0], precisions[k, 1, 1]
        for m in range(count):
            dx, dy = x[m] - mx, y[m] - my
            cost[m] += kl_weight * (offset + 0.5 * (pxx * dx * dx + pxy * dx * dy + pyy * dy * dy))


@numba.njit(cache=True, inline="always")
def _follow_on_path_block(x, y, vertices, arc_lengths, segments, window, segment, s_out, d_out, best_gap, best_t):
    """``follow_on_path`` for a block of samples: ``segment`` ``(count,)`` is updated in place.

    The first window (segments ``segment - 1 .. segment + window``, ``window + 2`` of them) is searched
    for all samples at once, segment offset outermost; a window clamped at the path's end repeats its
    last segment, which never wins a second time (ties keep the first). The few samples whose closest
    segment is at the window's edge then redo the whole search with ``follow_on_path``. Same numbers,
    same tie-breaking as ``project_window``.
    """
    count = x.shape[0]
    segment_ex, segment_ey, segment_length_sq = segments
    num_segments = vertices.shape[0] - 1
    last_segment = num_segments - 1
    best_segment = np.empty(count, dtype=np.int64)
    for m in range(count):
        best_gap[m] = 1e300
        best_segment[m] = max(segment[m] - 1, 0)
    for offset in range(window + 2):
        for m in range(count):
            j = min(max(segment[m] - 1, 0) + offset, min(segment[m] + window, last_segment))
            ax, ay, ex, ey = vertices[j, 0], vertices[j, 1], segment_ex[j], segment_ey[j]
            t = ((x[m] - ax) * ex + (y[m] - ay) * ey) / segment_length_sq[j]
            t = 0.0 if (t < 0.0) & (j > 0) else t
            t = 1.0 if (t > 1.0) & (j < last_segment) else t
            px, py = x[m] - ax - t * ex, y[m] - ay - t * ey
            gap = px * px + py * py
            # Selects, not a branch: the loop then vectorises.
            better = gap < best_gap[m]
            best_gap[m] = gap if better else best_gap[m]
            best_t[m] = t if better else best_t[m]
            best_segment[m] = j if better else best_segment[m]
    for m in range(count):
        low, high, j = max(segment[m] - 1, 0), min(segment[m] + window, last_segment), best_segment[m]
        if (j == high and high < last_segment) or (j == low and low > 0):
            s_out[m], d_out[m], segment[m] = follow_on_path(x[m], y[m], vertices, arc_lengths, segment[m], window)
        elif best_gap[m] < 1e300:
            ax, ay = vertices[j, 0], vertices[j, 1]
            ex, ey = vertices[j + 1, 0] - ax, vertices[j + 1, 1] - ay
            gap = best_gap[m]
            s_out[m] = arc_lengths[j] + best_t[m] * (arc_lengths[j + 1] - arc_lengths[j])
            side = ex * (y[m] - ay) - ey * (x[m] - ax)
            d_out[m] = math.sqrt(gap) if side >= 0.0 else -math.sqrt(gap)
            segment[m] = j
        else:  # no finite gap (a non-finite state): as project_window
            s_out[m], d_out[m], segment[m] = 0.0, 0.0, low


@numba.njit(cache=True, inline="always")
def _add_path_terms(inputs, speed, segment, s, d, previous_s, cost):
    """Progress, lateral offset, speed and lane-boundary terms of one step, for a block."""
    arc_lengths, room_left, room_right = inputs.arc_lengths, inputs.room_left, inputs.room_right
    progress_weight, lateral_weight, speed_weight = inputs.progress_weight, inputs.lateral_weight, inputs.speed_weight
    target_speed, boundary_weight, half_width = inputs.target_speed_mps, inputs.boundary_weight, inputs.half_width_m
    for m in range(speed.shape[0]):
        j = segment[m]
        cost[m] -= progress_weight * (s[m] - previous_s[m])
        previous_s[m] = s[m]
        cost[m] += lateral_weight * d[m] * d[m]
        cost[m] += speed_weight * (speed[m] - target_speed) ** 2
        fraction = (s[m] - arc_lengths[j]) / (arc_lengths[j + 1] - arc_lengths[j])
        fraction = min(max(fraction, 0.0), 1.0)
        left = room_left[j] + fraction * (room_left[j + 1] - room_left[j])
        right = room_right[j] + fraction * (room_right[j + 1] - room_right[j])
        over_left = max(d[m] + half_width - left, 0.0)
        over_right = max(-d[m] + half_width - right, 0.0)
        cost[m] += boundary_weight * (over_left * over_left + over_right * over_right)


@numba.njit(cache=True, inline="always")
def _add_collisions(k, inputs, x, y, cos_yaw, sin_yaw, smallest, cost):
    """The footprint collision term of step ``k`` against every other vehicle, for a block."""
    circle_offsets, other_circles = inputs.circle_offsets, inputs.other_circles
    inverses, scales, collision_weight = inputs.collision_inverses, inputs.collision_scales, inputs.collision_weight
    count = x.shape[0]
    for o in range(other_circles.shape[1]):
        a, b, c = inverses[k, o, 0, 0], inverses[k, o, 0, 1] + inverses[k, o, 1, 0], inverses[k, o, 1, 1]
        for m in range(count):
            smallest[m] = 1e300
        for i in range(circle_offsets.shape[0]):
            offset = circle_offsets[i]
            for j in range(other_circles.shape[2]):
                ox, oy = other_circles[k, o, j, 0], other_circles[k, o, j, 1]
                for m in range(count):
                    dx, dy = x[m] + offset * cos_yaw[m] - ox, y[m] + offset * sin_yaw[m] - oy
                    smallest[m] = min(smallest[m], a * dx * dx + b * dx * dy + c * dy * dy)
        scale = collision_weight * scales[k, o]
        for m in range(count):
            cost[m] += scale * math.exp(-0.5 * smallest[m])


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
