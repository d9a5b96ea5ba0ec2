"""The compiled MPPI inner loops: sample perturbed controls, roll out and cost every sample.

Layout: control samples are stored structure-of-arrays, ``controls[k, channel, m]`` with shape
``(H, 2, M)``, and every loop over samples is the innermost loop. That makes the rollout and the
cost terms plain arithmetic over contiguous arrays, which LLVM vectorises (about 7x faster at
4000 x 30 than a loop over samples with the horizon inside).

Heading without trigonometry: the heading's cosine and sine are carried along the rollout and
rotated by ``omega dt`` each step, with ``cos`` and ``sin`` of that small angle from their Taylor
series to degree 13 (error below 1e-15 for ``|omega dt| <= 0.5``, far below the float64 rounding of
the rollout itself). The bounds guarantee the angle range: ``rotation_by_series`` is only set when
``max |omega| dt <= 0.5``; otherwise the exact ``cos``/``sin`` are used.

``rollout_costs`` is the hot path's twin of ``pa_compare.costs.unicycle.evaluate_cost_terms`` (same terms,
same formulas); ``tests/planners/mppi/test_mppi.py`` checks that the two agree at points where every term is
active.

Determinism with threads: the samples are split into ``NOISE_STREAMS`` fixed blocks, and block ``c``
always draws from generator ``c``. Which thread runs a block does not change the numbers, so the same
seed gives the same plan on any core count.

Mixture-KL codes: 0 = ``weighted``, 1 = ``variational``. ``monte_carlo`` has no kernel; the
planner falls back to the numpy backend for it.
"""

from __future__ import annotations

import math

import numba
import numpy as np

KL_CODES = {"weighted": 0, "variational": 1}
NOISE_STREAMS = 4
SERIES_ROTATION_MAX_ANGLE = 0.5  # rad; the Taylor series below is exact to float64 up to here
# Reassociation lets LLVM vectorise the reductions; the flags that assume no NaN or infinity are
# left out on purpose, because non-finite costs must still be detected and given weight 0.
_FAST_MATH = {"reassoc", "contract", "nsz", "arcp"}


def uses_series_rotation(low, high, dt_s: float) -> bool:
    """Whether every clipped ``omega dt`` is small enough for the series rotation."""
    return max(abs(low[1]), abs(high[1])) * dt_s <= SERIES_ROTATION_MAX_ANGLE


@numba.njit(cache=True, parallel=True, fastmath=_FAST_MATH)
def sample_and_cost(
    state,  # (3,)
    nominal,  # (H, 2)
    noise_chol,  # (2, 2) lower-triangular factor of the noise covariance
    generators,  # tuple of NOISE_STREAMS numpy Generators
    low,  # (2,)
    high,  # (2,)
    dt_s,
    rotation_by_series,
    goal,  # (2,)
    goal_weight,
    goal_smoothing_m,
    effort_weights,  # (2,)
    kl_step_weights,  # (H,) lambda * gamma^k; all zero switches the term off
    kl_weights,  # (H, G)
    kl_means,  # (H, G, 2)
    kl_precisions,  # (H, G, 2, 2)
    kl_offsets,  # (H, G)
    kl_code,
    obstacle_centres,  # (H, O, 2)
    obstacle_radii,  # (O,)
    collision_weight,
    controls_out,  # (H, 2, M) written: the clipped sampled control sequences
    costs_out,  # (M,) written: total cost per sample
):
    """One MPPI sampling pass: draw, clip, roll out and cost every sample.

    Sample 0 is the nominal itself and sample 1 the zero action (both clipped); the others are
    ``clip(nominal + L z)`` with ``z ~ N(0, I)``, block ``c`` of the samples drawing from
    ``generators[c]``, step by step.
    """
    num_samples = costs_out.shape[0]
    num_blocks = len(generators)
    for block in numba.prange(num_blocks):
        lo, hi = _block_bounds(block, num_blocks, num_samples)
        x, y, cos_h, sin_h, cost, mode_kls = _start_rollouts(hi - lo, state, kl_weights.shape[1])
        for k in range(nominal.shape[0]):
            _sample_step(k, lo, hi, nominal, noise_chol, generators[block], low, high, controls_out)
            _advance_and_cost_step(
                controls_out[k, 0, lo:hi],
                controls_out[k, 1, lo:hi],
                k,
                dt_s,
                rotation_by_series,
                goal,
                goal_weight,
                goal_smoothing_m,
                effort_weights,
                kl_step_weights,
                kl_weights,
                kl_means,
                kl_precisions,
                kl_offsets,
                kl_code,
                obstacle_centres,
                obstacle_radii,
                collision_weight,
                x,
                y,
                cos_h,
                sin_h,
                cost,
                mode_kls,
            )
        costs_out[lo:hi] = cost


@numba.njit(cache=True, parallel=True, fastmath=_FAST_MATH)
def sample_controls(nominal, noise_chol, generators, low, high, controls_out):
    """The sampling half of ``sample_and_cost`` alone (the same numbers for the same generators)."""
    num_samples = controls_out.shape[2]
    num_blocks = len(generators)
    for block in numba.prange(num_blocks):
        lo, hi = _block_bounds(block, num_blocks, num_samples)
        for k in range(nominal.shape[0]):
            _sample_step(k, lo, hi, nominal, noise_chol, generators[block], low, high, controls_out)


@numba.njit(cache=True, parallel=True, fastmath=_FAST_MATH)
def rollout_costs(
    state,
    controls,
    dt_s,
    rotation_by_series,
    goal,
    goal_weight,
    goal_smoothing_m,
    effort_weights,
    kl_step_weights,
    kl_weights,
    kl_means,
    kl_precisions,
    kl_offsets,
    kl_code,
    obstacle_centres,
    obstacle_radii,
    collision_weight,
    costs_out,
):
    """The cost half of ``sample_and_cost`` for given ``controls`` ``(H, 2, M)`` (same arguments)."""
    num_samples = costs_out.shape[0]
    for block in numba.prange(NOISE_STREAMS):
        lo, hi = _block_bounds(block, NOISE_STREAMS, num_samples)
        x, y, cos_h, sin_h, cost, mode_kls = _start_rollouts(hi - lo, state, kl_weights.shape[1])
        for k in range(controls.shape[0]):
            _advance_and_cost_step(
                controls[k, 0, lo:hi],
                controls[k, 1, lo:hi],
                k,
                dt_s,
                rotation_by_series,
                goal,
                goal_weight,
                goal_smoothing_m,
                effort_weights,
                kl_step_weights,
                kl_weights,
                kl_means,
                kl_precisions,
                kl_offsets,
                kl_code,
                obstacle_centres,
                obstacle_radii,
                collision_weight,
                x,
                y,
                cos_h,
                sin_h,
                cost,
                mode_kls,
            )
        costs_out[lo:hi] = cost


@numba.njit(cache=True, fastmath=_FAST_MATH)
def importance_update(costs, controls, temperature, weights_out, nominal_out):
    """MPPI weights from costs ``(M,)`` and the weighted mean of ``controls`` ``(H, 2, M)``.

    Non-finite costs get weight 0. Returns the effective sample size ``1 / sum w^2``, or 0 when no
    cost is finite (then ``nominal_out`` is left untouched).
    """
    num_samples = costs.shape[0]
    best = np.inf
    for m in range(num_samples):
        if math.isfinite(costs[m]) and costs[m] < best:
            best = costs[m]
    if not math.isfinite(best):
        return 0.0
    total = 0.0
    for m in range(num_samples):
        weight = math.exp(-(costs[m] - best) / temperature) if math.isfinite(costs[m]) else 0.0
        weights_out[m] = weight
        total += weight
    squares = 0.0
    for m in range(num_samples):
        weights_out[m] /= total
        squares += weights_out[m] * weights_out[m]
    for k in range(controls.shape[0]):
        for channel in range(2):
            acc = 0.0
            for m in range(num_samples):
                acc += weights_out[m] * controls[k, channel, m]
            nominal_out[k, channel] = acc
    return 1.0 / squares


@numba.njit(cache=True, inline="always")
def _block_bounds(block, num_blocks, num_samples):
    """Samples ``[lo, hi)`` of block ``block``: fixed by the counts alone, never by the threads."""
    return block * num_samples // num_blocks, (block + 1) * num_samples // num_blocks


@numba.njit(cache=True, inline="always")
def _start_rollouts(count, state, num_modes):
    """Per-block rollout state: x, y, cos and sin of the heading, cost, and per-mode KL scratch.

    Each block gets arrays of its own (not views into one shared buffer): LLVM only vectorises the
    loops below when it can tell that these arrays do not overlap.
    """
    x = np.full(count, state[0])
    y = np.full(count, state[1])
    cos_heading = np.full(count, math.cos(state[2]))
    sin_heading = np.full(count, math.sin(state[2]))
    cost = np.zeros(count)
    mode_kls = np.empty((num_modes, count))
    return x, y, cos_heading, sin_heading, cost, mode_kls


@numba.njit(cache=True, inline="always")
def _sample_step(k, lo, hi, nominal, noise_chol, generator, low, high, controls_out):
    for m in range(lo, hi):
        if m == 0:
            v, w = nominal[k, 0], nominal[k, 1]
        elif m == 1:
            v, w = 0.0, 0.0
        else:
            z0 = generator.standard_normal()
            z1 = generator.standard_normal()
            v = nominal[k, 0] + noise_chol[0, 0] * z0
            w = nominal[k, 1] + noise_chol[1, 0] * z0 + noise_chol[1, 1] * z1
        controls_out[k, 0, m] = min(max(v, low[0]), high[0])
        controls_out[k, 1, m] = min(max(w, low[1]), high[1])


@numba.njit(cache=True, inline="always")
def _advance_and_cost_step(
    speed,
    turn,
    k,
    dt_s,
    rotation_by_series,
    goal,
    goal_weight,
    goal_smoothing_m,
    effort_weights,
    kl_step_weights,
    kl_weights,
    kl_means,
    kl_precisions,
    kl_offsets,
    kl_code,
    obstacle_centres,
    obstacle_radii,
    collision_weight,
    x,
    y,
    cos_h,
    sin_h,
    cost,
    mode_kls,
):
    """Apply step ``k``'s controls ``speed``, ``turn`` (one block) and add the cost of the new states."""
    count = speed.shape[0]
    for m in range(count):
        v, w = speed[m], turn[m]
        cost[m] += effort_weights[0] * v * v + effort_weights[1] * w * w
        x[m] += v * cos_h[m] * dt_s
        y[m] += v * sin_h[m] * dt_s
    if rotation_by_series:
        for m in range(count):
            c, s = _cos_sin_small(turn[m] * dt_s)
            cos_h[m], sin_h[m] = cos_h[m] * c - sin_h[m] * s, sin_h[m] * c + cos_h[m] * s
    else:
        for m in range(count):
            c, s = math.cos(turn[m] * dt_s), math.sin(turn[m] * dt_s)
            cos_h[m], sin_h[m] = cos_h[m] * c - sin_h[m] * s, sin_h[m] * c + cos_h[m] * s
    gx, gy, smoothing_sq = goal[0], goal[1], goal_smoothing_m * goal_smoothing_m
    for m in range(count):
        distance = math.sqrt((x[m] - gx) ** 2 + (y[m] - gy) ** 2 + smoothing_sq) - goal_smoothing_m
        cost[m] += goal_weight * distance
    for o in range(obstacle_radii.shape[0]):
        cx, cy, radius = obstacle_centres[k, o, 0], obstacle_centres[k, o, 1], obstacle_radii[o]
        for m in range(count):
            gap = max(radius - math.sqrt((x[m] - cx) ** 2 + (y[m] - cy) ** 2), 0.0)
            cost[m] += collision_weight * gap * gap
    if kl_step_weights[k] > 0.0:
        _add_mixture_kl(
            k, x, y, kl_step_weights[k], kl_weights, kl_means, kl_precisions, kl_offsets, kl_code, cost, mode_kls
        )


@numba.njit(cache=True, inline="always")
def _add_mixture_kl(k, x, y, step_weight, weights, means, precisions, offsets, kl_code, cost, mode_kls):
    count, num_modes = x.shape[0], weights.shape[1]
    if kl_code == 0:  # weighted: sum_g w_g KL_g
        for g in range(num_modes):
            scale = step_weight * weights[k, g]
            if scale == 0.0:
                continue
            mx, my, offset = means[k, g, 0], means[k, g, 1], offsets[k, g]
            pxx, pxy, pyy = (
                precisions[k, g, 0, 0],
                precisions[k, g, 0, 1] + precisions[k, g, 1, 0],
                precisions[k, g, 1, 1],
            )
            for m in range(count):
                dx, dy = x[m] - mx, y[m] - my
                cost[m] += scale * (offset + 0.5 * (pxx * dx * dx + pxy * dx * dy + pyy * dy * dy))
        return
    # variational: -log sum_g w_g exp(-KL_g), shifted by the smallest KL for stability.
    for g in range(num_modes):
        mx, my, offset = means[k, g, 0], means[k, g, 1], offsets[k, g]
        pxx, pxy, pyy = precisions[k, g, 0, 0], precisions[k, g, 0, 1] + precisions[k, g, 1, 0], precisions[k, g, 1, 1]
        for m in range(count):
            dx, dy = x[m] - mx, y[m] - my
            mode_kls[g, m] = offset + 0.5 * (pxx * dx * dx + pxy * dx * dy + pyy * dy * dy)
    for m in range(count):
        smallest = np.inf
        for g in range(num_modes):
            if weights[k, g] > 0.0:
                smallest = min(smallest, mode_kls[g, m])
        acc = 0.0
        for g in range(num_modes):
            if weights[k, g] > 0.0:
                acc += weights[k, g] * math.exp(smallest - mode_kls[g, m])
        cost[m] += step_weight * (smallest - math.log(acc))


@numba.njit(cache=True, inline="always")
def _cos_sin_small(angle):
    """``(cos a, sin a)`` from Taylor series to degree 12 / 13, in Horner form (|a| <= 0.5)."""
    a2 = angle * angle
    cosine = 1.0 - a2 / 2.0 * (
        1.0 - a2 / 12.0 * (1.0 - a2 / 30.0 * (1.0 - a2 / 56.0 * (1.0 - a2 / 90.0 * (1.0 - a2 / 132.0))))
    )
    sine = angle * (
        1.0
        - a2 / 6.0 * (1.0 - a2 / 20.0 * (1.0 - a2 / 42.0 * (1.0 - a2 / 72.0 * (1.0 - a2 / 110.0 * (1.0 - a2 / 156.0)))))
    )
    return cosine, sine


@numba.njit(cache=True, parallel=True, fastmath=_FAST_MATH)
def rollout_positions(state, controls, dt_s, rotation_by_series, positions_out):
    """Positions ``p_1..p_H`` of every sample, exactly as ``sample_and_cost`` rolls them out.

    Args:
        state: ``(3,)``; controls: ``(H, 2, M)`` the sampled sequences.
        positions_out: ``(M, H, 2)`` written, the layout the numpy stage terms take.
    """
    num_samples = controls.shape[2]
    for block in numba.prange(NOISE_STREAMS):
        lo, hi = _block_bounds(block, NOISE_STREAMS, num_samples)
        for m in range(lo, hi):
            x, y = state[0], state[1]
            cos_h, sin_h = math.cos(state[2]), math.sin(state[2])
            for k in range(controls.shape[0]):
                v, w = controls[k, 0, m], controls[k, 1, m]
                # The same operation order as ``_advance_and_cost_step``: position first, then heading.
                x += v * cos_h * dt_s
                y += v * sin_h * dt_s
                if rotation_by_series:
                    c, s = _cos_sin_small(w * dt_s)
                else:
                    c, s = math.cos(w * dt_s), math.sin(w * dt_s)
                cos_h, sin_h = cos_h * c - sin_h * s, sin_h * c + cos_h * s
                positions_out[m, k, 0] = x
                positions_out[m, k, 1] = y
