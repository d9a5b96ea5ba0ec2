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

from pa_compare.compiled.projection import project_points_pruned, project_window
from pa_compare.compiled.rollouts import bicycle_advance
from planners.mppi.kernel import (
    NOISE_STREAMS,
    SERIES_ROTATION_MAX_ANGLE,
    _block_bounds,
    _controls_from_normals,
    _cos_sin_small,
    _draw_block_normals,
)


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


@numba.njit(cache=True, parallel=True, error_model="numpy")
def road_rollout_costs(inputs, controls, costs_out, states_out):
    """Roll out and cost every sample.

    Args:
        inputs: the ``RoadKernelInputs`` of the planning call.
        controls: ``(H, 2, M)`` sampled ``[acceleration, steering rate]`` sequences.
        costs_out: ``(M,)`` written: total cost per sample.
        states_out: ``(M, H, 5)`` written: every sample's states at steps ``1..H``; or ``(0, H, 5)``,
            then no states are written (the planner re-rolls the few it logs: ``road_logged_rollouts``).

    ``error_model="numpy"``: numba's default checks every division by a variable for zero, a branch
    that stops the loops vectorising. No divisor here can be zero (``sqrt(1 + slope^2) >= 1``, the
    rear axle and the path's segments have positive length), so the numbers are the same.
    """
    num_samples = controls.shape[2]
    segments = _segment_tables(inputs.vertices, inputs.arc_lengths)
    for block in numba.prange(NOISE_STREAMS):
        lo, hi = _block_bounds(block, NOISE_STREAMS, num_samples)
        rollout = _start_road_rollouts(hi - lo, inputs)
        for k in range(controls.shape[0]):
            _road_step(k, lo, controls, inputs, segments, rollout, states_out)
        costs_out[lo:hi] = rollout[9]


@numba.njit(cache=True, parallel=True, error_model="numpy")
def road_sample_and_cost(
    inputs,
    nominal,
    noise_chol,
    noise_states,
    normals,
    low,
    high,
    correlation,
    controls_out,
    costs_out,
):
    """``MPPIWarmStart._sample_controls`` (numpy noise) and ``road_rollout_costs`` in one call: the same
    draws, samples and costs, to the bit.

    Args:
        inputs: the ``RoadKernelInputs`` of the planning call.
        nominal: ``(H, 2)`` the warm start; noise_chol: ``(2, 2)`` the noise's Cholesky factor ``L``;
            low, high: ``(2,)`` the control bounds; correlation: the AR(1) coefficient rho (0: white).
        noise_states: the ``NOISE_STREAMS`` generators' SFC64 state words (``sfc64_state``, ``(4,)``
            ``uint64`` each), advanced by the draws: block ``c`` draws from generator ``c``.
        normals: ``(2 H (M - 2),)`` scratch, written: the raw normals: block
            ``c``'s samples ``max(lo, 2) .. hi`` as ``(H, n_c, 2)`` in C order, the order in which
            ``planners.mppi.kernel.sample_controls`` draws them from the same generators.
        controls_out: ``(H, 2, M)`` written: ``clip(nominal + L z)`` (``L y``, ``y`` the AR(1) filter of
            ``z``, for rho > 0), sample 0 the nominal, sample 1 the zero action.
        costs_out: ``(M,)`` written: total cost per sample.

    Why: the sampling kernel takes the tuple of generators, whose unboxing costs numba some 50 us per
    call, and draws each number through the bit generator's function pointer; ``sfc64_standard_normals``
    draws the same numbers inline at about 1.7x numpy's own speed, and one call here instead of two
    saves a dispatch and a thread-pool round. The importance update stays a call of its own: compiled
    into this function, ``importance_update``'s reassociated sums came out differently for some sample
    counts (401: the weights by 1 ulp), so it would not be the same numbers.
    """
    num_samples = controls_out.shape[2]
    horizon = controls_out.shape[0]
    segments = _segment_tables(inputs.vertices, inputs.arc_lengths)
    no_states = np.empty((0, horizon, 5))
    for block in numba.prange(NOISE_STREAMS):
        lo, hi, first, start, drawn = _draw_block_normals(block, num_samples, horizon, noise_states, normals)
        y0, y1 = np.empty(drawn), np.empty(drawn)  # the AR(1) filter's state (rho > 0)
        rollout = _start_road_rollouts(hi - lo, inputs)
        for k in range(horizon):
            _controls_from_normals(
                k, lo, hi, first, nominal, noise_chol, normals[start + 2 * drawn * k :], low, high, correlation, y0,
                y1, controls_out,
            )  # fmt: skip
            _road_step(k, lo, controls_out, inputs, segments, rollout, no_states)
        costs_out[lo:hi] = rollout[9]


@numba.njit(cache=True)
def road_plan_outputs(inputs, controls, samples, order, states_out, terms_out, logged_out):
    """What a planning step returns besides its controls, in one compiled call (each call with the
    27-field ``inputs`` costs numba tens of microseconds of argument typing).

    Args:
        inputs: the ``RoadKernelInputs`` of the breakdown's cost and tables.
        controls: ``(H, 2)`` the plan's controls; samples: ``(H, 2, M)`` the last iteration's samples.
        order: ``(R,)`` the samples to log.
        states_out: ``(H + 1, 5)`` written: the plan's states, ``bicycle_rollout``'s numbers (its
            ``bicycle_advance``).
        terms_out: ``(7,)`` written: ``road_plan_terms`` of the plan, if its states are finite.
        logged_out: ``(R, H + 1, 5)`` written: ``road_logged_rollouts`` of ``order``.

    Returns:
        Whether the plan's states are finite (else ``terms_out`` is untouched: the caller falls back to
        the numpy evaluator, whose projection handles non-finite points).
    """
    state = inputs.state
    x, y, yaw, speed, steer = state[0], state[1], state[2], state[3], state[4]
    states_out[0, :] = state
    finite = True
    for k in range(controls.shape[0]):
        x, y, yaw, speed, steer = bicycle_advance(
            x, y, yaw, speed, steer, controls[k, 0], controls[k, 1], inputs.dt_s, inputs.parameters
        )
        states_out[k + 1, 0], states_out[k + 1, 1], states_out[k + 1, 2] = x, y, yaw
        states_out[k + 1, 3], states_out[k + 1, 4] = speed, steer
    for k in range(states_out.shape[0]):
        for c in range(5):
            finite = finite and math.isfinite(states_out[k, c])
    for k in range(controls.shape[0]):
        finite = finite and math.isfinite(controls[k, 0]) and math.isfinite(controls[k, 1])
    if finite:
        road_plan_terms(inputs, states_out, controls, terms_out)
    road_logged_rollouts(state, inputs.dt_s, inputs.parameters, samples, order, logged_out)
    return finite


@numba.njit(cache=True)
def road_step_outputs(inputs, controls, samples, weights, count, states_out, terms_out, logged_out, order_out):
    """``road_plan_outputs`` with the ``count`` samples to log chosen here: ``order_out`` ``(count,)``
    written with ``planners.mppi.planner.heaviest(weights, count)``, which is unique (so equal to
    numpy's ``argpartition``) when the ``count + 1`` largest weights are distinct.

    Returns:
        ``(finite, chosen)``: ``road_plan_outputs``' flag, and whether the order was chosen here; when
        not (a tie among the largest weights, or ``count >= M``), nothing is written and the caller
        runs ``heaviest`` and ``road_plan_outputs`` itself.
    """
    if not _heaviest_distinct(weights, count, order_out):
        return False, False
    return road_plan_outputs(inputs, controls, samples, order_out, states_out, terms_out, logged_out), True


@numba.njit(cache=True)
def _heaviest_distinct(weights, count, order_out):
    """``order_out`` ``(count,)``: the indices of the ``count`` largest of ``weights`` ``(M,)``, heaviest
    first, if the ``count + 1`` largest (with multiplicity) are all distinct, so that the set and its
    order are unique (else False: which of tied indices numpy's selection keeps, and in which order, is
    its own business). Insertion into a sorted list of ``count + 1``: O(M) for the typical weights,
    most of which fall below the list's smallest at once."""
    kept = count + 1
    if count <= 0 or kept > weights.shape[0]:
        return count <= 0
    values, indices = np.empty(kept), np.empty(kept, dtype=np.int64)
    size = 0
    for m in range(weights.shape[0]):
        w = weights[m]
        if not w == w:  # NaN: numpy's order is its own
            return False
        if size == kept and not w > values[kept - 1]:
            continue  # at most the (count + 1)-th largest: neither the kept set nor its order depends on it
        position = size if size < kept else kept - 1
        while position > 0 and not values[position - 1] >= w:
            if position < kept:
                values[position], indices[position] = values[position - 1], indices[position - 1]
            position -= 1
        values[position], indices[position] = w, m
        size = min(size + 1, kept)
    for i in range(kept - 1):
        if not values[i] > values[i + 1]:  # a tie within the kept or at the cut
            return False
    order_out[:] = indices[:count]
    return True


@numba.njit(cache=True, error_model="numpy")
def road_logged_rollouts(state, dt_s, parameters, controls, order, states_out):
    """States ``(R, H + 1, 5)`` of the samples ``order`` ``(R,)`` of ``controls`` ``(H, 2, M)`` from ``state``
    ``(5,)`` (row 0), ``parameters`` ``BicycleParameters.as_array()``: the numbers ``road_rollout_costs``
    computes for them, to the bit (the same inline bicycle step, one sample at a time), without the
    kernel storing all ``M`` rollouts."""
    l_f, l_r, max_speed, max_steer = parameters[0], parameters[1], parameters[2], parameters[3]
    ratio = l_r / (l_f + l_r)
    for r in range(order.shape[0]):
        m = order[r]
        x, y, yaw, speed, steer = state[0], state[1], state[2], state[3], state[4]
        cos_yaw, sin_yaw = math.cos(state[2]), math.sin(state[2])
        for c in range(5):
            states_out[r, 0, c] = state[c]
        for k in range(controls.shape[0]):
            x, y, yaw, turn, speed, steer = _slip_advance(
                x,
                y,
                yaw,
                cos_yaw,
                sin_yaw,
                speed,
                steer,
                math.tan(steer),
                controls[k, 0, m],
                controls[k, 1, m],
                dt_s,
                ratio,
                l_r,
                max_speed,
                max_steer,
            )
            if abs(turn) <= SERIES_ROTATION_MAX_ANGLE:
                c, s = _cos_sin_small(turn)
            else:
                c, s = math.cos(turn), math.sin(turn)
            cos_yaw, sin_yaw = cos_yaw * c - sin_yaw * s, sin_yaw * c + cos_yaw * s
            states_out[r, k + 1, 0], states_out[r, k + 1, 1], states_out[r, k + 1, 2] = x, y, yaw
            states_out[r, k + 1, 3], states_out[r, k + 1, 4] = speed, steer


#: The order of ``road_plan_terms``' outputs: ``pa_compare.costs.road.ROAD_COST_TERMS``.
PLAN_TERM_NAMES = ("progress", "lateral", "speed", "boundary", "collision", "predictability", "effort")


@numba.njit(cache=True)
def road_plan_terms(inputs, states, controls, terms_out):
    """The plan's cost breakdown: ``road_cost_terms`` of one plan, compiled (a second implementation
    of the numpy evaluator, equal to it up to rounding; ``tests/planners/mppi/test_road_mppi.py``).

    Args:
        inputs: the planning call's ``RoadKernelInputs`` (built with the breakdown's cost and tables).
        states: ``(H + 1, 5)`` finite bicycle states, row 0 the current state; controls: ``(H, 2)``.
        terms_out: ``(7,)`` written: the terms in ``PLAN_TERM_NAMES`` order.

    As the evaluator: the Frenet coordinates by the global projection (``project_points_pruned``, the
    evaluator's own compiled projection, so ``s`` and ``d`` are its numbers to the bit), the room to the
    edges interpolated at ``s``, the footprint circles from ``cos``/``sin`` of the heading, the
    collision overlap as the largest over circle pairs (``scale exp(-q / 2)`` is monotone in ``q``, so
    it is the one at the smallest ``q``). Only the order of the sums and the library's ``cos``, ``sin``
    and ``exp`` may differ from numpy's, by rounding.
    """
    horizon = controls.shape[0]
    s, d = np.empty(horizon + 1), np.empty(horizon + 1)
    # The positions copied into a C-contiguous array: ``states[:, :2]`` is a strided ('A') view, which
    # compiled ``project_points_pruned`` a second time besides the evaluator's C-contiguous points.
    positions = np.empty((horizon + 1, 2))
    for k in range(horizon + 1):
        positions[k, 0], positions[k, 1] = states[k, 0], states[k, 1]
    project_points_pruned(positions, inputs.vertices, inputs.arc_lengths, s, d)
    left = np.interp(s[1:], inputs.arc_lengths, inputs.room_left)
    right = np.interp(s[1:], inputs.arc_lengths, inputs.room_right)
    half_width, target_speed = inputs.half_width_m, inputs.target_speed_mps
    lateral = speed = boundary = collision = predictability = effort = 0.0
    circle_offsets, other_circles = inputs.circle_offsets, inputs.other_circles
    inverses, scales = inputs.collision_inverses, inputs.collision_scales
    kl_weights, kl_means, kl_precisions, kl_offsets = (
        inputs.kl_step_weights,
        inputs.kl_means,
        inputs.kl_precisions,
        inputs.kl_offsets,
    )
    for k in range(horizon):
        x, y, yaw, v = states[k + 1, 0], states[k + 1, 1], states[k + 1, 2], states[k + 1, 3]
        lateral += d[k + 1] * d[k + 1]
        speed += (v - target_speed) ** 2
        over_left = max(d[k + 1] + half_width - left[k], 0.0)
        over_right = max(-d[k + 1] + half_width - right[k], 0.0)
        boundary += over_left * over_left + over_right * over_right
        cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
        for o in range(other_circles.shape[1]):
            smallest = np.inf
            for i in range(circle_offsets.shape[0]):
                px, py = x + circle_offsets[i] * cos_yaw, y + circle_offsets[i] * sin_yaw
                for j in range(other_circles.shape[2]):
                    dx, dy = px - other_circles[k, o, j, 0], py - other_circles[k, o, j, 1]
                    quadratic = dx * (inverses[k, o, 0, 0] * dx + inverses[k, o, 0, 1] * dy) + dy * (
                        inverses[k, o, 1, 0] * dx + inverses[k, o, 1, 1] * dy
                    )
                    smallest = min(smallest, quadratic)
            collision += scales[k, o] * math.exp(-0.5 * smallest)
        dx, dy = x - kl_means[k, 0], y - kl_means[k, 1]
        quadratic = dx * (kl_precisions[k, 0, 0] * dx + kl_precisions[k, 0, 1] * dy) + dy * (
            kl_precisions[k, 1, 0] * dx + kl_precisions[k, 1, 1] * dy
        )
        predictability += kl_weights[k] * (kl_offsets[k] + 0.5 * quadratic)
        acceleration, steer_rate = controls[k, 0], controls[k, 1]
        effort += inputs.acceleration_weight * acceleration**2 + inputs.steer_rate_weight * steer_rate**2
    terms_out[0] = -inputs.progress_weight * (s[horizon] - s[0])
    terms_out[1] = inputs.lateral_weight * lateral
    terms_out[2] = inputs.speed_weight * speed
    terms_out[3] = inputs.boundary_weight * boundary
    terms_out[4] = inputs.collision_weight * collision
    terms_out[5] = predictability
    terms_out[6] = effort


@numba.njit(cache=True, inline="always")
def _segment_tables(vertices, arc_lengths):
    """Per segment ``j``: its start ``(ax, ay)`` (the vertex, copied into arrays of their own so that
    consecutive segments are consecutive numbers), direction ``(ex, ey)`` and squared length, as
    ``project_window`` computes them."""
    count = vertices.shape[0] - 1
    ax, ay = np.empty(count), np.empty(count)
    ex, ey, length_sq = np.empty(count), np.empty(count), np.empty(count)
    for j in range(count):
        ax[j], ay[j] = vertices[j, 0], vertices[j, 1]
        ex[j], ey[j] = vertices[j + 1, 0] - vertices[j, 0], vertices[j + 1, 1] - vertices[j, 1]
        length = arc_lengths[j + 1] - arc_lengths[j]
        length_sq[j] = length * length
    return ax, ay, ex, ey, length_sq


#: Segments the projection's first window reads at once (``_follow_on_path_block``): the window of the
#: default road settings is 7 segments (``search_window`` 5 plus the one behind and the start).
_WINDOW_LANES = 8


@numba.njit(cache=True, inline="always")
def _start_road_rollouts(count, inputs):
    """Per-block rollout state and scratch, one array each (so LLVM can tell that they do not overlap).

    ``(x, y, yaw, cos_yaw, sin_yaw, speed, steer, segment, previous_s, cost, s, d, scratch, tan_steer,
    turn, turn_cos, turn_sin, limits)``.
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
    tan_steer = np.empty(count)
    turn = np.empty(count)
    turn_cos = np.empty(count)
    turn_sin = np.empty(count)
    limits = np.empty(count)
    return (
        x, y, yaw, cos_yaw, sin_yaw, speed, steer, segment, previous_s, cost, s, d, scratch, tan_steer, turn,
        turn_cos, turn_sin, limits,
    )  # fmt: skip


@numba.njit(cache=True, inline="always")
def _road_step(k, lo, controls, inputs, segments, rollout, states_out):
    """Step ``k`` of one block (samples ``lo ..``): advance every sample, project it, add its step cost.

    Each sample sees the arithmetic of the scalar loop it replaces, in the same order (the cost terms
    are added in the order of ``ROAD_TERMS``' formulas), so costs and states are bit-identical to it.
    Only the loops are arranged for speed: the library calls that LLVM cannot vectorise without SVML
    (``tan``, the rare exact ``cos``/``sin`` of a large turn) run in loops of their own, so the rest of
    the bicycle step runs four samples at a time; the projection runs sample by sample (its window's
    segments are gathers, which LLVM declines, and the scalar loop keeps the best segment in registers).
    """
    x, y, yaw, cos_yaw, sin_yaw, speed, steer, segment, previous_s, cost, s, d, scratch = rollout[:13]
    tan_steer, turn, turn_cos, turn_sin, limits = rollout[13:]
    dt_s, parameters = inputs.dt_s, inputs.parameters
    acceleration_weight, steer_rate_weight = inputs.acceleration_weight, inputs.steer_rate_weight
    l_f, l_r, max_speed, max_steer = parameters[0], parameters[1], parameters[2], parameters[3]
    ratio = l_r / (l_f + l_r)
    count = x.shape[0]
    for m in range(count):
        tan_steer[m] = math.tan(steer[m])
    for m in range(count):  # vectorised
        acceleration, steer_rate = controls[k, 0, lo + m], controls[k, 1, lo + m]
        cost[m] += acceleration_weight * acceleration * acceleration + steer_rate_weight * steer_rate * steer_rate
        x[m], y[m], yaw[m], turn[m], speed[m], steer[m] = _slip_advance(
            x[m],
            y[m],
            yaw[m],
            cos_yaw[m],
            sin_yaw[m],
            speed[m],
            steer[m],
            tan_steer[m],
            acceleration,
            steer_rate,
            dt_s,
            ratio,
            l_r,
            max_speed,
            max_steer,
        )
        turn_cos[m], turn_sin[m] = _cos_sin_small(turn[m])
    for m in range(count):  # the series holds up to SERIES_ROTATION_MAX_ANGLE; beyond, the exact rotation
        if not abs(turn[m]) <= SERIES_ROTATION_MAX_ANGLE:
            turn_cos[m], turn_sin[m] = math.cos(turn[m]), math.sin(turn[m])
    for m in range(count):  # vectorised
        c, sn = turn_cos[m], turn_sin[m]
        cos_yaw[m], sin_yaw[m] = cos_yaw[m] * c - sin_yaw[m] * sn, sin_yaw[m] * c + cos_yaw[m] * sn
    if states_out.shape[0] > 0:
        for m in range(count):
            states_out[lo + m, k, 0], states_out[lo + m, k, 1], states_out[lo + m, k, 2] = x[m], y[m], yaw[m]
            states_out[lo + m, k, 3], states_out[lo + m, k, 4] = speed[m], steer[m]
    _follow_on_path_block(x, y, inputs.vertices, inputs.arc_lengths, segments, inputs.window, segment, s, d)
    _add_path_terms(inputs, speed, segment, s, d, previous_s, cost)
    if inputs.other_circles.shape[1] > 0:
        _add_collisions(k, inputs, x, y, cos_yaw, sin_yaw, scratch, limits, cost)
    kl_weight = inputs.kl_step_weights[k]
    if kl_weight > 0.0:
        means, precisions, offset = inputs.kl_means, inputs.kl_precisions, inputs.kl_offsets[k]
        mx, my = means[k, 0], means[k, 1]
        pxx, pxy, pyy = precisions[k, 0, 0], precisions[k, 0, 1] + precisions[k, 1, 0], precisions[k, 1, 1]
        for m in range(count):
            dx, dy = x[m] - mx, y[m] - my
            cost[m] += kl_weight * (offset + 0.5 * (pxx * dx * dx + pxy * dx * dy + pyy * dy * dy))


@numba.njit(cache=True, inline="always")
def _follow_on_path_block(x, y, vertices, arc_lengths, segments, window, segment, s_out, d_out):
    """``follow_on_path`` for a block of samples: ``segment`` ``(count,)`` is updated in place.

    Per sample, the first window (segments ``segment - 1 .. segment + window``, ``window + 2`` of them)
    is searched with the best segment kept in registers; a window clamped at the path's end repeats
    its last segment, which never wins a second time (ties keep the first). A sample whose closest
    segment is at the window's edge redoes the whole search with ``follow_on_path``. Same numbers,
    same tie-breaking as ``project_window``.
    """
    segment_ax, segment_ay, segment_ex, segment_ey, segment_length_sq = segments
    last_segment = vertices.shape[0] - 2
    lanes_fit = window + 2 <= _WINDOW_LANES
    gaps, ts = np.empty(_WINDOW_LANES), np.empty(_WINDOW_LANES)
    for m in range(x.shape[0]):
        xm, ym, start = x[m], y[m], segment[m]
        low, high = max(start - 1, 0), min(start + window, last_segment)
        best_gap, best_t, best = 1e300, 0.0, low
        if lanes_fit and low + _WINDOW_LANES - 1 <= last_segment:
            # The window's segments are consecutive: the candidates of 8 of them at once (one vector
            # division, contiguous loads), each with the scalar loop's arithmetic; then the scalar
            # loop's selection over the window's entries, ``min(offset, high - low)`` reproducing its
            # clamp at the path's end (the 8th candidate is beyond the window and never read).
            for lane in range(_WINDOW_LANES):
                j = low + lane
                ax, ay, ex, ey = segment_ax[j], segment_ay[j], segment_ex[j], segment_ey[j]
                t = ((xm - ax) * ex + (ym - ay) * ey) / segment_length_sq[j]
                t = 0.0 if (t < 0.0) & (j > 0) else t
                t = 1.0 if (t > 1.0) & (j < last_segment) else t
                px, py = xm - ax - t * ex, ym - ay - t * ey
                gaps[lane], ts[lane] = px * px + py * py, t
            span = high - low
            for offset in range(window + 2):
                lane = min(offset, span)
                gap = gaps[lane]
                better = gap < best_gap
                best_gap = gap if better else best_gap
                best_t = ts[lane] if better else best_t
                best = low + lane if better else best
        else:
            for offset in range(window + 2):
                j = min(low + offset, high)
                ax, ay, ex, ey = segment_ax[j], segment_ay[j], segment_ex[j], segment_ey[j]
                t = ((xm - ax) * ex + (ym - ay) * ey) / segment_length_sq[j]
                t = 0.0 if (t < 0.0) & (j > 0) else t
                t = 1.0 if (t > 1.0) & (j < last_segment) else t
                px, py = xm - ax - t * ex, ym - ay - t * ey
                gap = px * px + py * py
                # Selects, not a branch (which segment wins is unpredictable).
                better = gap < best_gap
                best_gap = gap if better else best_gap
                best_t = t if better else best_t
                best = j if better else best
        if (best == high and high < last_segment) or (best == low and low > 0):
            s_out[m], d_out[m], segment[m] = follow_on_path(xm, ym, vertices, arc_lengths, start, window)
        elif best_gap < 1e300:
            ax, ay = vertices[best, 0], vertices[best, 1]
            ex, ey = vertices[best + 1, 0] - ax, vertices[best + 1, 1] - ay
            s_out[m] = arc_lengths[best] + best_t * (arc_lengths[best + 1] - arc_lengths[best])
            side = ex * (ym - ay) - ey * (xm - ax)
            d_out[m] = math.sqrt(best_gap) if side >= 0.0 else -math.sqrt(best_gap)
            segment[m] = best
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
def _add_collisions(k, inputs, x, y, cos_yaw, sin_yaw, smallest, limits, cost):
    """The footprint collision term of step ``k`` against every other vehicle, for a block.

    Three circles on either footprint (the default ``Footprint``) take a loop of their own that keeps a
    sample's nine pairs in registers and writes one array, which LLVM vectorises (the general loop
    updates ``smallest`` once per pair, and the aliasing checks of its six arrays keep it scalar).
    Both take the minimum over the same pairs in the same order.
    """
    circle_offsets, other_circles = inputs.circle_offsets, inputs.other_circles
    inverses, scales, collision_weight = inputs.collision_inverses, inputs.collision_scales, inputs.collision_weight
    count = x.shape[0]
    three = circle_offsets.shape[0] == 3 and other_circles.shape[2] == 3
    for o in range(other_circles.shape[1]):
        a, b, c = inverses[k, o, 0, 0], inverses[k, o, 0, 1] + inverses[k, o, 1, 0], inverses[k, o, 1, 1]
        if three:
            _smallest_quadratic_3x3(k, o, a, b, c, circle_offsets, other_circles, x, y, cos_yaw, sin_yaw, smallest)
        else:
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
        if math.isfinite(scale):
            # Beyond the underflow of exp (e^x is exactly +0 for x < -745.2), the sample adds exactly
            # 0 and exp is not called: a far vehicle costs no library call (a cost is never -0, so
            # ``cost + 0`` is ``cost``). In the replayed t-junction-3 turn a fifth of the logged
            # rollouts' (step, vehicle) pairs are that far, in t-junction nearly half.
            # Likewise where the term is too small to change the sample's cost so far (``cost + t`` rounds
            # back to ``cost`` exactly: ``_exp_skip_limit``): on the replayed 2-others problems the
            # kernel then takes 8.5% less CPU, the same costs to the bit.
            limit_base = _exp_skip_base(scale)
            bits = cost.view(np.int64)
            for m in range(count):  # vectorised: the bound of every sample, then one test each
                limits[m] = _exp_skip_limit(bits[m], limit_base)
            for m in range(count):
                if not smallest[m] > limits[m]:
                    cost[m] += scale * math.exp(-0.5 * smallest[m])
        else:
            for m in range(count):
                cost[m] += scale * math.exp(-0.5 * smallest[m])


#: A quadratic form beyond which ``exp(-q / 2)`` is exactly +0 (``e^-746`` is below half the smallest
#: subnormal, 2.47e-324 = e^-745.13).
_EXP_ZERO_QUADRATIC = 1492.0
#: ``2 ln 2``, and the margin (in units of the quadratic form) of ``_exp_skip_limit`` (the bound's own
#: rounding is about 1e-12 at quadratic forms of 1e3).
_TWO_LN2 = 2.0 * math.log(2.0)
_SKIP_MARGIN = 1e-3
#: ``_exp_skip_limit``'s range: quadratic forms whose ``e^(-q/2)`` is a normal float (e^-700 = 1e-304),
#: and the smallest biased exponent of a cost whose ``2^(E-54)`` is at least ``2^-1021``.
_SKIP_MAX_QUADRATIC = 1400.0
_SKIP_MIN_BIASED = 1023 - 1021 + 54


@numba.njit(cache=True, inline="always")
def _exp_skip_base(scale):
    """The part of ``_exp_skip_limit`` that depends only on the term's ``scale`` (> 0, finite; 0 gives
    -inf: every finite ``q`` skips, and ``cost + 0 * e^(-q/2)`` is ``cost``, never -0)."""
    return 2.0 * math.log(scale) + _TWO_LN2 * (54 + 1023) + _SKIP_MARGIN


@numba.njit(cache=True, inline="always")
def _exp_skip_limit(cost_bits, base):
    """The quadratic form beyond which ``cost + scale * exp(-q / 2)`` is exactly ``cost``, from the
    ``int64`` bits of ``cost`` and ``base = _exp_skip_base(scale)``; at most ``_EXP_ZERO_QUADRATIC``.

    With ``|cost|`` in ``[2^E, 2^(E+1))`` (a normal float, biased exponent ``E + 1023``), the floats
    next to ``cost`` are at least ``2^(E-53)`` away (the smaller spacing of the binade below, on the side
    towards zero), so adding ``0 <= t < 2^(E-54)`` rounds back to ``cost``; and
    ``t = scale e^(-q/2) < 2^(E-54)`` when ``q > 2 ln(scale) + 2 (54 - E) ln 2``, here with a margin of
    ``_SKIP_MARGIN`` (far beyond the relative rounding of ``t`` and of this bound). That rounding is
    relative only for normal numbers, so the bound is used only where ``e^(-q/2)`` is normal (a bound of
    at most ``_SKIP_MAX_QUADRATIC``) and ``2^(E-54)`` is at least ``2^-1021`` (a subnormal ``t``, whose
    rounding is absolute, is then below half of it). Else, and for a zero, subnormal, infinite or NaN
    cost, the result is ``_EXP_ZERO_QUADRATIC``, the bound that holds for every cost.
    """
    biased = (cost_bits >> 52) & 0x7FF
    bound = base - _TWO_LN2 * biased
    usable = (bound <= _SKIP_MAX_QUADRATIC) & (biased >= _SKIP_MIN_BIASED) & (biased != 0x7FF)
    return bound if usable else _EXP_ZERO_QUADRATIC


@numba.njit(cache=True, inline="always")
def _pair_min(smallest, px, py, ox, oy, a, b, c):
    """``min(smallest, q)`` with ``q`` the overlap's quadratic form of one circle pair."""
    dx, dy = px - ox, py - oy
    return min(smallest, a * dx * dx + b * dx * dy + c * dy * dy)


@numba.njit(cache=True, inline="always")
def _smallest_quadratic_3x3(k, o, a, b, c, circle_offsets, other_circles, x, y, cos_yaw, sin_yaw, smallest_out):
    """``smallest_out[m]``: the smallest quadratic form over the 3 x 3 circle pairs of sample ``m`` and
    vehicle ``o`` at step ``k`` (ego circle outer, the other's inner, as the general loop)."""
    f0, f1, f2 = circle_offsets[0], circle_offsets[1], circle_offsets[2]
    o0x, o0y = other_circles[k, o, 0, 0], other_circles[k, o, 0, 1]
    o1x, o1y = other_circles[k, o, 1, 0], other_circles[k, o, 1, 1]
    o2x, o2y = other_circles[k, o, 2, 0], other_circles[k, o, 2, 1]
    for m in range(x.shape[0]):
        xm, ym, cm, sm = x[m], y[m], cos_yaw[m], sin_yaw[m]
        smallest = 1e300
        for offset in (f0, f1, f2):
            px, py = xm + offset * cm, ym + offset * sm
            smallest = _pair_min(smallest, px, py, o0x, o0y, a, b, c)
            smallest = _pair_min(smallest, px, py, o1x, o1y, a, b, c)
            smallest = _pair_min(smallest, px, py, o2x, o2y, a, b, c)
        smallest_out[m] = smallest


@numba.njit(cache=True, inline="always")
def _slip_advance(
    x, y, yaw, cos_yaw, sin_yaw, speed, steer, tan_steer, acceleration, steer_rate, dt_s, ratio, l_r, max_speed,
    max_steer,
):  # fmt: skip
    """``pa_compare.core.dynamics.bicycle_advance`` with the heading's cosine and sine carried along:
    returns ``(x, y, yaw, turn, speed, steer)`` of the next state; the caller rotates the heading's
    cosine and sine by ``turn`` (``_cos_sin_small`` up to ``SERIES_ROTATION_MAX_ANGLE``, else exact).

    The slip angle enters only through its sine and cosine, which follow from ``tan(steer)``
    (``tan_steer``, computed by the caller) by algebra (``beta = atan(ratio tan(steer))``,
    ``ratio = l_r / (l_f + l_r)``: ``cos beta = 1 / sqrt(1 + (ratio tan)^2)``): one ``tan`` per step instead
    of five trigonometric calls. Equal to ``bicycle_advance`` up to rounding.
    """
    slope = ratio * tan_steer
    cos_slip = 1.0 / math.sqrt(1.0 + slope * slope)
    sin_slip = slope * cos_slip
    x_next = x + speed * (cos_yaw * cos_slip - sin_yaw * sin_slip) * dt_s
    y_next = y + speed * (sin_yaw * cos_slip + cos_yaw * sin_slip) * dt_s
    turn = speed * sin_slip / l_r * dt_s
    speed_next = min(max(speed + acceleration * dt_s, 0.0), max_speed)
    steer_next = min(max(steer + steer_rate * dt_s, -max_steer), max_steer)
    return x_next, y_next, yaw + turn, turn, speed_next, steer_next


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
