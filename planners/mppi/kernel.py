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

``rollout_costs`` is the hot path's twin of ``pa_compare.costs.unicycle.evaluate_cost_terms`` (the terms
declared in ``pa_compare.costs.terms.UNICYCLE_TERMS``, same formulas); ``tests/planners/mppi/test_mppi.py``
checks that the two agree, term by term, at points where every term is active. The cost's inputs
travel in one named structure, ``UnicycleCostInputs``, built once per planning call by
``MPPIPlanner._kernel_cost_inputs``.

Determinism with threads: the samples are split into ``NOISE_STREAMS`` fixed blocks, and block ``c``
always draws from generator ``c``. Which thread runs a block does not change the numbers, so the same
seed gives the same plan on any core count.

Time-correlated noise (``MPPIConfig.noise_correlation`` = rho > 0, off by default): every sample's
standard normals are filtered along the horizon by the stationary AR(1) recursion ``y_0 = z_0``,
``y_k = rho y_{k-1} + sqrt(1 - rho^2) z_k`` before ``eps_k = L y_k``, so ``eps_k = rho eps_{k-1} +
sqrt(1 - rho^2) L z_k`` and every step keeps the marginal covariance ``L L^T`` (the configured
``noise_covariance``) while neighbouring steps correlate by rho (rho^j at lag j). The ``z`` are the
same numbers, drawn in the same order, as with rho = 0; rho = 0 runs the white-noise code unchanged.

The plan's epilogue (``heaviest_distinct``, ``logged_rollouts``, ``plan_cost_terms``, at the end of the
file) replaces numpy code of ``MPPIPlanner.plan`` with compiled code that gives the same numbers to the
bit (no fast-math, numpy's summation order), so the recorded cost breakdown stays the numpy evaluator's.

Mixture-KL codes: 0 = ``weighted``, 1 = ``variational``. ``monte_carlo`` has no kernel; the
planner falls back to the numpy backend for it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from llvmlite import ir as llvm_ir
from numba.core import types
from numba.extending import intrinsic

from pa_compare.compiled.sfc64 import sfc64_standard_normals

KL_CODES = {"weighted": 0, "variational": 1}
NOISE_STREAMS = 4
SERIES_ROTATION_MAX_ANGLE = 0.5  # rad; the Taylor series below is exact to float64 up to here
# Reassociation lets LLVM vectorise the reductions; the flags that assume no NaN or infinity are
# left out on purpose, because non-finite costs must still be detected and given weight 0.
_FAST_MATH = {"reassoc", "contract", "nsz", "arcp"}


class UnicycleCostInputs(NamedTuple):
    """What the kernels need to roll out and cost the samples, fixed for one planning call.

    numba takes a ``NamedTuple`` as one argument (each field keeps its own type) and reads its
    fields by name inside compiled code. Arrays should be C-contiguous and read-only, so every call
    hits the same compiled specialisation (``MPPIPlanner._kernel_cost_inputs``).

    The weight fields carry the names of the ``CostConfig`` fields declared in
    ``pa_compare.costs.terms.UNICYCLE_TERMS``; the predictability weight lambda reaches the kernel
    folded into ``kl_step_weights``.
    """

    dt_s: float  # step length (s)
    rotation_by_series: bool  # rotate the heading by the Taylor series (``uses_series_rotation``)
    goal: np.ndarray  # (2,) m
    goal_weight: float  # 1/m
    goal_smoothing_m: float  # delta of the pseudo-Huber goal distance (m)
    control_effort_weights: np.ndarray  # (2,) (w_v, w_omega)
    kl_step_weights: np.ndarray  # (H,) lambda * gamma^k; all zero switches the term off
    kl_weights: np.ndarray  # (H, G) mode weights
    kl_means: np.ndarray  # (H, G, 2) m
    kl_precisions: np.ndarray  # (H, G, 2, 2) 1/m^2
    kl_offsets: np.ndarray  # (H, G) the mode KLs' constant parts
    kl_code: int  # KL_CODES
    obstacle_centres: np.ndarray  # (H, O, 2) m
    obstacle_radii: np.ndarray  # (O,) m
    collision_weight: float  # 1/m^2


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
    inputs,  # UnicycleCostInputs
    controls_out,  # (H, 2, M) written: the clipped sampled control sequences
    costs_out,  # (M,) written: total cost per sample
    correlation=0.0,  # AR(1) coefficient rho in [0, 1) of the noise along the horizon; 0: white
):
    """One MPPI sampling pass: draw, clip, roll out and cost every sample.

    Sample 0 is the nominal itself and sample 1 the zero action (both clipped); the others are
    ``clip(nominal + L z)`` with ``z ~ N(0, I)`` (``clip(nominal + L y)``, ``y`` the AR(1) filter of
    ``z``, when ``correlation > 0``), block ``c`` of the samples drawing from ``generators[c]``, step
    by step. The planner calls ``sample_and_cost_inline`` (the same numbers, drawn from the
    generators' state words); this one stays as its reference (``test_mppi_inline_noise.py``).
    """
    num_samples = costs_out.shape[0]
    num_blocks = len(generators)
    for block in numba.prange(num_blocks):
        lo, hi = _block_bounds(block, num_blocks, num_samples)
        x, y, cos_h, sin_h, cost, mode_kls = _start_rollouts(hi - lo, state, inputs.kl_weights.shape[1])
        y0, y1 = _ar1_state(hi - lo, correlation)
        for k in range(nominal.shape[0]):
            if correlation > 0.0:
                _correlated_sample_step(
                    k, lo, hi, nominal, noise_chol, generators[block], low, high, correlation, y0, y1, controls_out
                )
            else:
                _sample_step(k, lo, hi, nominal, noise_chol, generators[block], low, high, controls_out)
            _advance_and_cost_step(
                controls_out[k, 0, lo:hi],
                controls_out[k, 1, lo:hi],
                k,
                inputs,
                x,
                y,
                cos_h,
                sin_h,
                cost,
                mode_kls,
            )
        costs_out[lo:hi] = cost


@numba.njit(cache=True, parallel=True, fastmath=_FAST_MATH)
def sample_and_cost_inline(
    state,  # (3,)
    nominal,  # (H, 2)
    noise_chol,  # (2, 2) lower-triangular factor of the noise covariance
    noise_states,  # tuple of NOISE_STREAMS (4,) uint64 SFC64 state words (sfc64_state), advanced
    normals,  # (2 H (M - 2),) scratch, written: the raw normals (see below)
    low,  # (2,)
    high,  # (2,)
    inputs,  # UnicycleCostInputs
    controls_out,  # (H, 2, M) written: the clipped sampled control sequences
    costs_out,  # (M,) written: total cost per sample
    correlation=0.0,  # AR(1) coefficient rho in [0, 1) of the noise along the horizon; 0: white
):
    """``sample_and_cost`` with the draws made inline from the generators' own SFC64 state words: the
    same normals, samples and costs to the bit, and the generators end in the same state.

    Block ``c`` draws its samples' normals from ``noise_states[c]`` in one pass
    (``sfc64_standard_normals``) into ``normals``: samples ``max(lo, 2) .. hi`` as ``(H, n_c, 2)`` in
    C order, starting at ``2 H (max(lo, 2) - 2)``; that is the order in which ``_sample_step`` draws
    them step by step (per step, per sample, ``z0`` then ``z1``).

    Why: ``sample_and_cost`` takes the tuple of ``numpy.random.Generator`` objects, whose unboxing
    costs numba tens of microseconds per call, and draws each number through the bit generator's
    function pointer; ``sfc64_standard_normals`` draws the same numbers inline (the road planner's
    ``road_sample_and_cost`` does the same).
    """
    num_samples = costs_out.shape[0]
    horizon = nominal.shape[0]
    for block in numba.prange(NOISE_STREAMS):
        lo, hi, first, start, drawn = _draw_block_normals(block, num_samples, horizon, noise_states, normals)
        x, y, cos_h, sin_h, cost, mode_kls = _start_rollouts(hi - lo, state, inputs.kl_weights.shape[1])
        y0, y1 = np.empty(drawn), np.empty(drawn)  # the AR(1) filter's state (rho > 0)
        for k in range(horizon):
            _controls_from_normals(
                k, lo, hi, first, nominal, noise_chol, normals[start + 2 * drawn * k :], low, high, correlation, y0,
                y1, controls_out,
            )  # fmt: skip
            _advance_and_cost_step(
                controls_out[k, 0, lo:hi],
                controls_out[k, 1, lo:hi],
                k,
                inputs,
                x,
                y,
                cos_h,
                sin_h,
                cost,
                mode_kls,
            )
        costs_out[lo:hi] = cost


@numba.njit(cache=True, inline="always")
def _draw_block_normals(block, num_samples, horizon, noise_states, normals):
    """Block ``block``'s draw of the inline-noise kernels (``sample_and_cost_inline``,
    ``road_sample_and_cost``): samples ``[lo, hi)``, of which ``first = max(lo, 2) .. hi`` are drawn
    (0 and 1 are the nominal and the zero action), their ``drawn`` normals pairs per step written to
    ``normals[start : start + 2 H drawn]`` from ``noise_states[block]`` in one pass, in the order
    ``_controls_from_normals`` reads them. Returns ``(lo, hi, first, start, drawn)``."""
    lo, hi = _block_bounds(block, NOISE_STREAMS, num_samples)
    first = max(lo, 2)
    start = 2 * horizon * (first - 2)  # the normals of the samples 2 .. first - 1 come before
    drawn = max(hi - first, 0)
    sfc64_standard_normals(noise_states[block], normals[start : start + 2 * horizon * drawn])
    return lo, hi, first, start, drawn


@numba.njit(cache=True, fastmath=_FAST_MATH)
def _controls_from_normals(
    k, lo, hi, first, nominal, noise_chol, normals, low, high, correlation, y0, y1, controls_out
):  # fmt: skip
    """Step ``k`` of samples ``[lo, hi)``: ``_sample_step`` / ``_correlated_sample_step`` with the draws
    read from ``normals`` (step ``k``'s ``(hi - first, 2)`` pairs of samples ``first .. hi``), ``y0``,
    ``y1`` ``(hi - first,)`` the AR(1) filter's state. Compiled on its own (not inlined) with the
    sampling kernels' ``fastmath`` flags: the same expressions as ``_sample_step`` then contract into
    the same fused multiply-adds, which is what keeps the bits."""
    v0, w0 = nominal[k, 0], nominal[k, 1]
    if lo <= 0 < hi:
        controls_out[k, 0, 0] = min(max(v0, low[0]), high[0])
        controls_out[k, 1, 0] = min(max(w0, low[1]), high[1])
    if lo <= 1 < hi:
        controls_out[k, 0, 1] = min(max(0.0, low[0]), high[0])
        controls_out[k, 1, 1] = min(max(0.0, low[1]), high[1])
    l00, l10, l11 = noise_chol[0, 0], noise_chol[1, 0], noise_chol[1, 1]
    if correlation > 0.0:
        innovation = math.sqrt(1.0 - correlation * correlation)
        for j in range(hi - first):
            z0, z1 = normals[2 * j], normals[2 * j + 1]
            if k == 0:
                y0[j], y1[j] = z0, z1
            else:
                y0[j] = correlation * y0[j] + innovation * z0
                y1[j] = correlation * y1[j] + innovation * z1
            v = v0 + l00 * y0[j]
            w = w0 + l10 * y0[j] + l11 * y1[j]
            controls_out[k, 0, first + j] = min(max(v, low[0]), high[0])
            controls_out[k, 1, first + j] = min(max(w, low[1]), high[1])
    else:
        for j in range(hi - first):
            z0, z1 = normals[2 * j], normals[2 * j + 1]
            v = v0 + l00 * z0
            w = w0 + l10 * z0 + l11 * z1
            controls_out[k, 0, first + j] = min(max(v, low[0]), high[0])
            controls_out[k, 1, first + j] = min(max(w, low[1]), high[1])


@numba.njit(cache=True, parallel=True, fastmath=_FAST_MATH)
def sample_controls(nominal, noise_chol, generators, low, high, controls_out, correlation=0.0):
    """The sampling half of ``sample_and_cost`` alone (the same numbers for the same generators)."""
    num_samples = controls_out.shape[2]
    num_blocks = len(generators)
    for block in numba.prange(num_blocks):
        lo, hi = _block_bounds(block, num_blocks, num_samples)
        y0, y1 = _ar1_state(hi - lo, correlation)
        for k in range(nominal.shape[0]):
            if correlation > 0.0:
                _correlated_sample_step(
                    k, lo, hi, nominal, noise_chol, generators[block], low, high, correlation, y0, y1, controls_out
                )
            else:
                _sample_step(k, lo, hi, nominal, noise_chol, generators[block], low, high, controls_out)


@numba.njit(cache=True, parallel=True, fastmath=_FAST_MATH)
def rollout_costs(state, controls, inputs, costs_out):
    """The cost half of ``sample_and_cost``: ``state`` ``(3,)``, given ``controls`` ``(H, 2, M)``,
    ``inputs`` a ``UnicycleCostInputs``; writes ``costs_out`` ``(M,)``."""
    num_samples = costs_out.shape[0]
    for block in numba.prange(NOISE_STREAMS):
        lo, hi = _block_bounds(block, NOISE_STREAMS, num_samples)
        x, y, cos_h, sin_h, cost, mode_kls = _start_rollouts(hi - lo, state, inputs.kl_weights.shape[1])
        for k in range(controls.shape[0]):
            _advance_and_cost_step(
                controls[k, 0, lo:hi],
                controls[k, 1, lo:hi],
                k,
                inputs,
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
def _ar1_state(count, correlation):
    """The AR(1) filter's state ``y`` per channel, ``(count,)`` each; empty for white noise (rho = 0)."""
    size = count if correlation > 0.0 else 0
    return np.empty(size), np.empty(size)


@numba.njit(cache=True, inline="always")
def _correlated_sample_step(k, lo, hi, nominal, noise_chol, generator, low, high, correlation, y0, y1, controls_out):
    """``_sample_step`` with AR(1) noise along the horizon: the same draws of ``z``, filtered as
    ``y_0 = z_0``, ``y_k = rho y_{k-1} + sqrt(1 - rho^2) z_k`` (``y0``, ``y1`` ``(hi - lo,)``, the
    block's filter state per channel, carried from step to step), then ``clip(nominal + L y)``."""
    innovation = math.sqrt(1.0 - correlation * correlation)
    for m in range(lo, hi):
        if m == 0:
            v, w = nominal[k, 0], nominal[k, 1]
        elif m == 1:
            v, w = 0.0, 0.0
        else:
            j = m - lo
            z0 = generator.standard_normal()
            z1 = generator.standard_normal()
            if k == 0:
                y0[j], y1[j] = z0, z1
            else:
                y0[j] = correlation * y0[j] + innovation * z0
                y1[j] = correlation * y1[j] + innovation * z1
            v = nominal[k, 0] + noise_chol[0, 0] * y0[j]
            w = nominal[k, 1] + noise_chol[1, 0] * y0[j] + noise_chol[1, 1] * y1[j]
        controls_out[k, 0, m] = min(max(v, low[0]), high[0])
        controls_out[k, 1, m] = min(max(w, low[1]), high[1])


@numba.njit(cache=True, inline="always")
def _advance_and_cost_step(speed, turn, k, inputs, x, y, cos_h, sin_h, cost, mode_kls):
    """Apply step ``k``'s controls ``speed``, ``turn`` (one block) and add the cost of the new states.

    ``inputs`` is the ``UnicycleCostInputs``; ``x, y, cos_h, sin_h`` ``(count,)`` are the block's
    rollout state, advanced in place; ``cost`` ``(count,)`` accumulates; ``mode_kls`` is scratch.
    """
    # Plain locals, so the loops below read exactly as before the inputs were bundled.
    dt_s, rotation_by_series = inputs.dt_s, inputs.rotation_by_series
    goal, goal_weight, goal_smoothing_m = inputs.goal, inputs.goal_weight, inputs.goal_smoothing_m
    effort_weights, kl_step_weights = inputs.control_effort_weights, inputs.kl_step_weights
    obstacle_centres, obstacle_radii = inputs.obstacle_centres, inputs.obstacle_radii
    collision_weight = inputs.collision_weight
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
            k,
            x,
            y,
            kl_step_weights[k],
            inputs.kl_weights,
            inputs.kl_means,
            inputs.kl_precisions,
            inputs.kl_offsets,
            inputs.kl_code,
            cost,
            mode_kls,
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


# --- counter-based noise (MPPIConfig.noise = "philox") ------------------------------------------
#
# Philox4x32-10 (Salmon et al., "Parallel random numbers: as easy as 1, 2, 3", SC 2011; the Random123
# reference, whose known-answer vectors tests/planners/mppi/test_mppi_options.py checks) maps a
# 128-bit counter and a 64-bit key to 128 random bits with no state carried from draw to draw. The
# counter of sample m, step k, iteration i is (m, k, i mod 2^32, i div 2^32) and the key comes from
# the seed, so every number is a pure function of (seed, i, k, m): independent of the blocks and the
# threads by construction, and the loop over samples has no loop-carried dependency, so LLVM
# vectorises it (the numpy generators' draws are sequential, about 4 ns a number).
#
# The two normals of (m, k) are one Box-Muller pair: R = sqrt(-2 ln u) with u uniform on (0, 1] on a
# 2^-52 grid (52 bits of r0, r1; the largest |z| is 8.5), and an angle uniform on a 2^-32 grid of the
# circle (r2: 2 bits pick the quadrant, 30 the angle inside it); r3 is unused. ln and cos / sin are
# polynomials written here (numba has no vectorised libm without SVML): ln from the exponent and a
# degree-17 atanh series of the mantissa (relative error below 1e-15), cos / sin from Taylor series
# to degree 16 / 17 on |a| <= pi / 4 (error below 1e-15). So z is N(0, I) up to float64 rounding and
# the 8.5-sigma truncation of the radius (probability 2^-52). The kernels that draw them use numba's
# ``error_model="numpy"``: the default inserts a zero-division check before the series' division,
# a branch that stops the loop vectorising (the divisor is at least 1.7).

_PHILOX_M0 = np.uint64(0xD2511F53)
_PHILOX_M1 = np.uint64(0xCD9E8D57)
_PHILOX_W0 = np.uint64(0x9E3779B9)
_PHILOX_W1 = np.uint64(0xBB67AE85)
_LOW32 = np.uint64(0xFFFFFFFF)
_MANTISSA = np.uint64(0x000FFFFFFFFFFFFF)
_ONE_BITS = np.uint64(0x3FF0000000000000)
_TWO52_BITS = np.uint64(0x4330000000000000)  # the float 2^52
_HALF_STEP = np.uint64(1 << 21)  # half of the 2^-30 grid step, as a mantissa bit
_LN2 = math.log(2.0)
_SQRT2 = math.sqrt(2.0)


@intrinsic
def _float_from_bits(typingctx, bits):
    """Reinterpret a ``uint64`` as the ``float64`` with the same bits (vectorises: one bitcast)."""
    sig = types.float64(types.uint64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.DoubleType())

    return sig, codegen


@intrinsic
def _bits_from_float(typingctx, value):
    """Reinterpret a ``float64`` as the ``uint64`` with the same bits."""
    sig = types.uint64(types.float64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.IntType(64))

    return sig, codegen


@numba.njit(cache=True, inline="always")
def philox4x32(c0, c1, c2, c3, k0, k1):
    """Philox4x32-10 of the counter ``(c0..c3)`` under the key ``(k0, k1)``; every value is a ``uint64``
    holding 32 bits. Returns the four 32-bit output words (as ``uint64``)."""
    for _ in range(10):
        p0 = _PHILOX_M0 * c0
        p1 = _PHILOX_M1 * c2
        c0, c1, c2, c3 = (p1 >> np.uint64(32)) ^ c1 ^ k0, p1 & _LOW32, (p0 >> np.uint64(32)) ^ c3 ^ k1, p0 & _LOW32
        k0 = (k0 + _PHILOX_W0) & _LOW32
        k1 = (k1 + _PHILOX_W1) & _LOW32
    return c0, c1, c2, c3


@numba.njit(cache=True, inline="always")
def _small_to_float(bits):
    """``float(bits)`` for a ``uint64`` below 2^52, by the 2^52 bit trick (AVX2 has no vector
    integer-to-float conversion of 64-bit lanes, so ``float()`` would stop the loop vectorising)."""
    return _float_from_bits(bits | _TWO52_BITS) - 4503599627370496.0


@numba.njit(cache=True, inline="always")
def _log_unit(u):
    """``ln u`` for ``0 < u <= 1`` (normal numbers): exponent and an atanh series of the mantissa.

    Branch-free (selects only), so the loops that call it vectorise.
    """
    bits = _bits_from_float(u)
    exponent = _small_to_float(bits >> np.uint64(52)) - 1023.0
    mantissa = _float_from_bits((bits & _MANTISSA) | _ONE_BITS)  # [1, 2)
    high = mantissa > _SQRT2  # centre the mantissa on 1: [sqrt(2)/2, sqrt(2)]
    mantissa = mantissa * 0.5 if high else mantissa
    exponent = exponent + 1.0 if high else exponent
    s = (mantissa - 1.0) / (mantissa + 1.0)  # |s| <= 0.172
    s2 = s * s
    series = 1.0 + s2 * (
        1.0 / 3
        + s2
        * (1.0 / 5 + s2 * (1.0 / 7 + s2 * (1.0 / 9 + s2 * (1.0 / 11 + s2 * (1.0 / 13 + s2 * (1.0 / 15 + s2 / 17))))))
    )
    return exponent * _LN2 + 2.0 * s * series


@numba.njit(cache=True, inline="always")
def _cos_sin_quarter(angle):
    """``(cos a, sin a)`` for ``|a| <= pi / 4``: Taylor series to degree 16 / 17 (Horner form)."""
    a2 = angle * angle
    cosine = 1.0 - a2 / 2.0 * (
        1.0
        - a2
        / 12.0
        * (
            1.0
            - a2
            / 30.0
            * (1.0 - a2 / 56.0 * (1.0 - a2 / 90.0 * (1.0 - a2 / 132.0 * (1.0 - a2 / 182.0 * (1.0 - a2 / 240.0)))))
        )
    )
    sine = angle * (
        1.0
        - a2
        / 6.0
        * (
            1.0
            - a2
            / 20.0
            * (
                1.0
                - a2
                / 42.0
                * (1.0 - a2 / 72.0 * (1.0 - a2 / 110.0 * (1.0 - a2 / 156.0 * (1.0 - a2 / 210.0 * (1.0 - a2 / 272.0)))))
            )
        )
    )
    return cosine, sine


@numba.njit(cache=True, inline="always")
def philox_normal_pair(sample, step, iteration_low, iteration_high, k0, k1):
    """The two standard normals of ``(sample, step)`` at one iteration (all ``uint64``)."""
    r0, r1, r2, _ = philox4x32(sample, step, iteration_low, iteration_high, k0, k1)
    # u uniform on (0, 1]: 2 - [1, 2) from 52 random bits.
    u = 2.0 - _float_from_bits((((r0 << np.uint64(32)) | r1) >> np.uint64(12)) | _ONE_BITS)
    radius = math.sqrt(-2.0 * _log_unit(u))
    # (x + 1/2) 2^-30 for the low 30 bits x of r2, built from the bits (exact under fast-math).
    fraction = _float_from_bits(_ONE_BITS | ((r2 & np.uint64(0x3FFFFFFF)) << np.uint64(22)) | _HALF_STEP) - 1.0
    c, s = _cos_sin_quarter((fraction - 0.5) * (0.5 * math.pi))
    # Rotate by quadrant * pi / 2 (the top 2 bits of r2); the angle is then uniform on the circle.
    odd = (r2 & np.uint64(0x40000000)) != np.uint64(0)
    c, s = (-s if odd else c), (c if odd else s)
    half_turn = (r2 & np.uint64(0x80000000)) != np.uint64(0)
    c, s = (-c if half_turn else c), (-s if half_turn else s)
    return radius * c, radius * s


@numba.njit(cache=True, inline="always")
def _philox_sample_step(
    k, lo, hi, nominal, noise_chol, key, iteration, low, high, z0, z1, controls_out, correlation, y0, y1
):
    """Step ``k`` of samples ``[lo, hi)`` from the counter-based noise (``z0``, ``z1`` scratch).

    With ``correlation`` rho > 0, ``z0``, ``z1`` are replaced by the AR(1) filter of the normals
    (``y0``, ``y1`` ``(hi - lo,)`` its state, carried from step to step, see ``_correlated_sample_step``);
    with rho = 0 the filter is skipped and the white-noise arithmetic is unchanged.
    """
    k0, k1 = np.uint64(key[0]), np.uint64(key[1])
    iteration_low, iteration_high = np.uint64(iteration) & _LOW32, np.uint64(iteration) >> np.uint64(32)
    step = np.uint64(k)
    for j in range(hi - lo):
        z0[j], z1[j] = philox_normal_pair(np.uint64(lo + j), step, iteration_low, iteration_high, k0, k1)
    if correlation > 0.0:
        if k > 0:
            innovation = math.sqrt(1.0 - correlation * correlation)
            for j in range(hi - lo):
                z0[j] = correlation * y0[j] + innovation * z0[j]
                z1[j] = correlation * y1[j] + innovation * z1[j]
        y0[:] = z0
        y1[:] = z1
    v0, w0 = nominal[k, 0], nominal[k, 1]
    l00, l10, l11 = noise_chol[0, 0], noise_chol[1, 0], noise_chol[1, 1]
    for j in range(hi - lo):
        controls_out[k, 0, lo + j] = min(max(v0 + l00 * z0[j], low[0]), high[0])
        controls_out[k, 1, lo + j] = min(max(w0 + l10 * z0[j] + l11 * z1[j], low[1]), high[1])
    if lo <= 0 < hi:
        controls_out[k, 0, 0] = min(max(v0, low[0]), high[0])
        controls_out[k, 1, 0] = min(max(w0, low[1]), high[1])
    if lo <= 1 < hi:
        controls_out[k, 0, 1] = min(max(0.0, low[0]), high[0])
        controls_out[k, 1, 1] = min(max(0.0, low[1]), high[1])


@numba.njit(cache=True, parallel=True, fastmath=_FAST_MATH, error_model="numpy")
def sample_and_cost_philox(
    state, nominal, noise_chol, key, iteration, low, high, inputs, controls_out, costs_out, correlation=0.0
):
    """``sample_and_cost`` with the counter-based noise: ``key`` ``(2,)`` uint32 words from the seed,
    ``iteration`` the planner's iteration counter (every iteration must use a new one), ``correlation``
    the AR(1) coefficient along the horizon (0: white)."""
    num_samples = costs_out.shape[0]
    for block in numba.prange(NOISE_STREAMS):
        lo, hi = _block_bounds(block, NOISE_STREAMS, num_samples)
        x, y, cos_h, sin_h, cost, mode_kls = _start_rollouts(hi - lo, state, inputs.kl_weights.shape[1])
        z0, z1 = np.empty(hi - lo), np.empty(hi - lo)
        y0, y1 = _ar1_state(hi - lo, correlation)
        for k in range(nominal.shape[0]):
            _philox_sample_step(
                k, lo, hi, nominal, noise_chol, key, iteration, low, high, z0, z1, controls_out, correlation, y0, y1
            )
            _advance_and_cost_step(
                controls_out[k, 0, lo:hi],
                controls_out[k, 1, lo:hi],
                k,
                inputs,
                x,
                y,
                cos_h,
                sin_h,
                cost,
                mode_kls,
            )
        costs_out[lo:hi] = cost


@numba.njit(cache=True, parallel=True, fastmath=_FAST_MATH, error_model="numpy")
def sample_controls_philox(nominal, noise_chol, key, iteration, low, high, controls_out, correlation=0.0):
    """The sampling half of ``sample_and_cost_philox`` alone (the same numbers)."""
    num_samples = controls_out.shape[2]
    for block in numba.prange(NOISE_STREAMS):
        lo, hi = _block_bounds(block, NOISE_STREAMS, num_samples)
        z0, z1 = np.empty(hi - lo), np.empty(hi - lo)
        y0, y1 = _ar1_state(hi - lo, correlation)
        for k in range(nominal.shape[0]):
            _philox_sample_step(
                k, lo, hi, nominal, noise_chol, key, iteration, low, high, z0, z1, controls_out, correlation, y0, y1
            )


@numba.njit(cache=True, fastmath=_FAST_MATH, error_model="numpy")
def philox_normals(key, iteration, num_samples, horizon_steps, out):
    """The raw ``z`` the planner's counter-based noise uses: ``out`` ``(H, 2, M)`` (for tests)."""
    k0, k1 = np.uint64(key[0]), np.uint64(key[1])
    iteration_low, iteration_high = np.uint64(iteration) & _LOW32, np.uint64(iteration) >> np.uint64(32)
    for k in range(horizon_steps):
        for m in range(num_samples):
            out[k, 0, m], out[k, 1, m] = philox_normal_pair(
                np.uint64(m), np.uint64(k), iteration_low, iteration_high, k0, k1
            )


@numba.njit(cache=True)
def logged_rollouts(state, controls, order, dt_s, states_out):
    """States ``(R, H + 1, 3)`` of the samples ``order`` ``(R,)`` of ``controls`` ``(H, 2, M)``.

    The same arithmetic, in the same order and without fast-math, as
    ``pa_compare.compiled.rollouts.unicycle_rollout`` (so the logged rollouts are bit-identical to
    it), minus its gather, transpose and copy of the chosen samples.
    """
    for r in range(order.shape[0]):
        m = order[r]
        x, y, heading = state[0], state[1], state[2]
        states_out[r, 0, 0], states_out[r, 0, 1], states_out[r, 0, 2] = x, y, heading
        for k in range(controls.shape[0]):
            v, w = controls[k, 0, m], controls[k, 1, m]
            x += v * math.cos(heading) * dt_s
            y += v * math.sin(heading) * dt_s
            heading += w * dt_s
            states_out[r, k + 1, 0], states_out[r, k + 1, 1], states_out[r, k + 1, 2] = x, y, heading


# --- the plan's epilogue (MPPIPlanner.plan): one compiled call, bit-identical to the numpy code ---
#
# After the iterations, ``plan`` rolls out the planned controls, picks the heaviest samples and rolls
# them out for the log, costs the plan term by term and shifts the warm start. In numpy that is some
# thirty small calls (about 0.1 ms at 800 x 20, a fifth of the step); ``finish_plan`` does it in one.
# Every number must equal the numpy code's to the bit (the cost breakdown is recorded, and the numpy
# evaluator ``pa_compare.costs.unicycle.evaluate_cost_terms`` is the reference), so nothing here is
# compiled with fast-math, and every sum adds in numpy's order: ``np.sum`` of a contiguous run of
# ``n`` numbers is numpy's pairwise summation (``_pairwise_sum``), and the einsum of the KL's quadratic
# form adds ``d_i P_ij d_j`` with ``i`` outer, ``j`` inner, from 0. ``tests/planners/mppi/
# test_mppi_epilogue.py`` checks all of it against the numpy code on random inputs.


@numba.njit(cache=True, inline="always")
def _pairwise_block(values, lo, n):
    """``numpy``'s pairwise sum of ``values[lo : lo + n]`` for ``n <= 128`` (no split)."""
    if n < 8:
        total = 0.0
        for i in range(n):
            total += values[lo + i]
        return total
    r0, r1, r2, r3 = values[lo], values[lo + 1], values[lo + 2], values[lo + 3]
    r4, r5, r6, r7 = values[lo + 4], values[lo + 5], values[lo + 6], values[lo + 7]
    i = 8
    while i < n - n % 8:
        r0 += values[lo + i]
        r1 += values[lo + i + 1]
        r2 += values[lo + i + 2]
        r3 += values[lo + i + 3]
        r4 += values[lo + i + 4]
        r5 += values[lo + i + 5]
        r6 += values[lo + i + 6]
        r7 += values[lo + i + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        total += values[lo + i]
        i += 1
    return total


@numba.njit(cache=True)
def _pairwise_sum(values, lo, n):
    """``np.sum`` of the contiguous ``values[lo : lo + n]``, in numpy's order (``pairwise_sum`` of
    ``numpy/_core/src/umath/loops_utils.h.src``: sequential from 0 below 8 numbers, eight running
    sums up to 128, above that the sum of the two halves, split on a multiple of 8).

    numpy's recursion runs here on an explicit stack: numba's cache reloads a recursive function
    into a crash (a segmentation fault on the second process)."""
    if n <= 128:
        return _pairwise_block(values, lo, n)
    starts = np.empty(64, dtype=np.int64)  # frame d: the run values[starts[d] : starts[d] + sizes[d]]
    sizes = np.empty(64, dtype=np.int64)
    halves = np.empty(64, dtype=np.int64)
    lefts = np.empty(64)  # the left half's sum, once known
    left_done = np.zeros(64, dtype=np.bool_)
    depth = 0
    starts[0], sizes[0], left_done[0] = lo, n, False
    while True:
        if sizes[depth] > 128:
            half = sizes[depth] // 2
            half -= half % 8
            halves[depth] = half
            starts[depth + 1], sizes[depth + 1], left_done[depth + 1] = starts[depth], half, False
            depth += 1
            continue
        value = _pairwise_block(values, starts[depth], sizes[depth])
        while True:  # hand the finished sum to its parent
            depth -= 1
            if depth < 0:
                return value
            if not left_done[depth]:  # the left half: go on with the right half
                lefts[depth], left_done[depth] = value, True
                start, size = starts[depth] + halves[depth], sizes[depth] - halves[depth]
                starts[depth + 1], sizes[depth + 1], left_done[depth + 1] = start, size, False
                depth += 1
                break
            value = lefts[depth] + value  # both halves: this frame's sum


@numba.njit(cache=True)
def plan_cost_terms(
    states, controls, goal, goal_weight, goal_smoothing_m, effort_weights, obstacle_centres, obstacle_radii,
    collision_weight, predictability_weight, kl_discounts, kl_weights, kl_means, kl_precisions, kl_offsets,
):  # fmt: skip
    """``evaluate_cost_terms`` of one trajectory with the ``weighted`` KL, bit for bit:
    ``(goal, control_effort, collision, predictability)``.

    Args:
        states: ``(H + 1, 3)``; controls: ``(H, 2)``; goal: ``(2,)`` m; effort_weights: ``(2,)``.
        obstacle_centres: ``(H, O, 2)`` m, obstacle_radii: ``(O,)`` m (``O = 0``: no obstacles, the
            term is 0).
        predictability_weight: lambda; 0 (or no prediction) switches the term off (it is then 0).
        kl_discounts: ``(H,)`` ``discount ** k`` for ``k = 1..H``, computed by numpy as the evaluator
            does (a power here could round differently).
        kl_weights ``(H, G)``, kl_means ``(H, G, 2)``, kl_precisions ``(H, G, 2, 2)``, kl_offsets
            ``(H, G)``: the ``PredictabilityTables``.
    """
    horizon = controls.shape[0]
    gx, gy = goal[0], goal[1]
    smoothing_sq = goal_smoothing_m * goal_smoothing_m
    scratch = np.empty(max(2 * horizon, horizon * obstacle_radii.shape[0], kl_weights.shape[1]))
    for k in range(horizon):
        dx, dy = states[k + 1, 0] - gx, states[k + 1, 1] - gy
        scratch[k] = math.sqrt((dx * dx + dy * dy) + smoothing_sq) - goal_smoothing_m
    goal_term = goal_weight * _pairwise_sum(scratch, 0, horizon)
    for k in range(horizon):
        for c in range(2):
            scratch[2 * k + c] = controls[k, c] * controls[k, c] * effort_weights[c]
    effort_term = _pairwise_sum(scratch, 0, 2 * horizon)
    collision_term = 0.0
    num_obstacles = obstacle_radii.shape[0]
    if num_obstacles:
        for k in range(horizon):
            for o in range(num_obstacles):
                dx, dy = states[k + 1, 0] - obstacle_centres[k, o, 0], states[k + 1, 1] - obstacle_centres[k, o, 1]
                gap = obstacle_radii[o] - math.sqrt(dx * dx + dy * dy)
                gap = 0.0 if gap < 0.0 else gap  # np.maximum(gap, 0): NaN stays NaN
                scratch[k * num_obstacles + o] = gap * gap
        collision_term = collision_weight * _pairwise_sum(scratch, 0, horizon * num_obstacles)
    predictability_term = 0.0
    if predictability_weight > 0.0:
        num_modes = kl_weights.shape[1]
        per_step = np.empty(horizon)
        for k in range(horizon):
            for g in range(num_modes):
                d0, d1 = states[k + 1, 0] - kl_means[k, g, 0], states[k + 1, 1] - kl_means[k, g, 1]
                precision = kl_precisions[k, g]
                quadratic = 0.0
                quadratic += d0 * precision[0, 0] * d0
                quadratic += d0 * precision[0, 1] * d1
                quadratic += d1 * precision[1, 0] * d0
                quadratic += d1 * precision[1, 1] * d1
                scratch[g] = kl_weights[k, g] * (kl_offsets[k, g] + 0.5 * quadratic)
            per_step[k] = kl_discounts[k] * _pairwise_sum(scratch, 0, num_modes)
        predictability_term = predictability_weight * _pairwise_sum(per_step, 0, horizon)
    return goal_term, effort_term, collision_term, predictability_term


@numba.njit(cache=True)
def heaviest_distinct(weights, order_out):
    """The ``R = order_out.shape[0]`` largest of ``weights`` ``(M,)`` into ``order_out``, heaviest
    first, if that answer is unique: returns False (``order_out`` then undefined) when two of the
    ``R + 1`` largest weights tie (or one is NaN), where numpy's ``argpartition`` picks and orders
    among equals in its own way; the caller then asks numpy (``planner.heaviest``).

    An insertion into a sorted list of the ``R + 1`` largest seen so far: O(M) for random order."""
    count = order_out.shape[0]
    keep = min(count + 1, weights.shape[0])
    top_index = np.empty(keep, dtype=np.int64)
    top_value = np.empty(keep)
    filled = 0
    for m in range(weights.shape[0]):
        value = weights[m]
        if value != value:
            return False
        if filled == keep and not value > top_value[keep - 1]:
            continue
        position = filled if filled < keep else keep - 1
        while position > 0 and value > top_value[position - 1]:
            top_value[position], top_index[position] = top_value[position - 1], top_index[position - 1]
            position -= 1
        top_value[position], top_index[position] = value, m
        if filled < keep:
            filled += 1
    for r in range(1, keep):
        if top_value[r] == top_value[r - 1]:
            return False
    order_out[:] = top_index[:count]
    return True
