"""The compiled MPPI inner loops: sample perturbed controls, and roll out and cost every sample.

``rollout_costs`` is the hot path's twin of ``pa_compare.costs.evaluate_cost_terms`` (same terms,
same formulas); ``tests/test_mppi.py`` checks that the two agree at points where every term is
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


@numba.njit(cache=True, parallel=True)
def sample_and_cost(
    state,  # (3,)
    nominal,  # (H, 2)
    noise_chol,  # (2, 2) lower-triangular factor of the noise covariance
    generators,  # tuple of NOISE_STREAMS numpy Generators
    low,  # (2,)
    high,  # (2,)
    dt_s,
    goal,  # (2,)
    goal_weight,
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
    controls_out,  # (M, H, 2) written: the clipped sampled control sequences
    costs_out,  # (M,) written: total cost per sample
):
    """One MPPI sampling pass fused: draw, clip, roll out and cost every sample.

    Sample 0 is the nominal itself and sample 1 the zero action (both clipped); the others are
    ``clip(nominal + L z)`` with ``z ~ N(0, I)``, block ``c`` of the samples drawing from
    ``generators[c]``.
    """
    num_samples = controls_out.shape[0]
    num_blocks = len(generators)
    for block in numba.prange(num_blocks):
        generator = generators[block]
        for m in range(block * num_samples // num_blocks, (block + 1) * num_samples // num_blocks):
            _sample_one(m, nominal, noise_chol, generator, low, high, controls_out)
            costs_out[m] = _cost_one(
                controls_out[m], state, dt_s, goal, goal_weight, effort_weights, kl_step_weights,
                kl_weights, kl_means, kl_precisions, kl_offsets, kl_code, obstacle_centres,
                obstacle_radii, collision_weight,
            )


@numba.njit(cache=True, parallel=True)
def sample_controls(nominal, noise_chol, generators, low, high, controls_out):
    """The sampling half of ``sample_and_cost`` alone (same numbers for the same generators)."""
    num_samples = controls_out.shape[0]
    num_blocks = len(generators)
    for block in numba.prange(num_blocks):
        for m in range(block * num_samples // num_blocks, (block + 1) * num_samples // num_blocks):
            _sample_one(m, nominal, noise_chol, generators[block], low, high, controls_out)


@numba.njit(cache=True, parallel=True)
def rollout_costs(
    state, controls, dt_s, goal, goal_weight, effort_weights, kl_step_weights, kl_weights, kl_means,
    kl_precisions, kl_offsets, kl_code, obstacle_centres, obstacle_radii, collision_weight, costs_out,
):
    """The cost half of ``sample_and_cost`` for given ``controls`` ``(M, H, 2)`` (same arguments)."""
    for m in numba.prange(controls.shape[0]):
        costs_out[m] = _cost_one(
            controls[m], state, dt_s, goal, goal_weight, effort_weights, kl_step_weights, kl_weights,
            kl_means, kl_precisions, kl_offsets, kl_code, obstacle_centres, obstacle_radii,
            collision_weight,
        )


@numba.njit(cache=True, inline="always")
def _sample_one(m, nominal, noise_chol, generator, low, high, controls_out):
    for k in range(nominal.shape[0]):
        if m == 0:
            v, w = nominal[k, 0], nominal[k, 1]
        elif m == 1:
            v, w = 0.0, 0.0
        else:
            z0 = generator.standard_normal()
            z1 = generator.standard_normal()
            v = nominal[k, 0] + noise_chol[0, 0] * z0
            w = nominal[k, 1] + noise_chol[1, 0] * z0 + noise_chol[1, 1] * z1
        controls_out[m, k, 0] = min(max(v, low[0]), high[0])
        controls_out[m, k, 1] = min(max(w, low[1]), high[1])


@numba.njit(cache=True, inline="always")
def _cost_one(
    controls, state, dt_s, goal, goal_weight, effort_weights, kl_step_weights, kl_weights, kl_means,
    kl_precisions, kl_offsets, kl_code, obstacle_centres, obstacle_radii, collision_weight,
):
    """Total cost of one control sequence ``(H, 2)`` rolled out from ``state``."""
    num_modes = kl_weights.shape[1]
    x, y, heading = state[0], state[1], state[2]
    cost = 0.0
    for k in range(controls.shape[0]):
        v, w = controls[k, 0], controls[k, 1]
        cost += effort_weights[0] * v * v + effort_weights[1] * w * w
        x += v * math.cos(heading) * dt_s
        y += v * math.sin(heading) * dt_s
        heading += w * dt_s
        cost += goal_weight * math.sqrt((x - goal[0]) ** 2 + (y - goal[1]) ** 2)
        for o in range(obstacle_radii.shape[0]):
            gap = obstacle_radii[o] - math.sqrt(
                (x - obstacle_centres[k, o, 0]) ** 2 + (y - obstacle_centres[k, o, 1]) ** 2
            )
            if gap > 0.0:
                cost += collision_weight * gap * gap
        if kl_step_weights[k] > 0.0:
            cost += kl_step_weights[k] * _mixture_kl(
                x, y, k, kl_weights, kl_means, kl_precisions, kl_offsets, kl_code, num_modes
            )
    return cost


@numba.njit(cache=True)
def importance_update(costs, controls, temperature, weights_out, nominal_out):
    """MPPI weights from costs ``(M,)`` and the weighted mean of ``controls`` ``(M, H, 2)``.

    Non-finite costs get weight 0. Returns the effective sample size ``1 / sum w^2``, or 0 when no
    cost is finite (then ``weights_out`` and ``nominal_out`` are left untouched).
    """
    best = np.inf
    for m in range(costs.shape[0]):
        if math.isfinite(costs[m]) and costs[m] < best:
            best = costs[m]
    if not math.isfinite(best):
        return 0.0
    total = 0.0
    for m in range(costs.shape[0]):
        weight = math.exp(-(costs[m] - best) / temperature) if math.isfinite(costs[m]) else 0.0
        weights_out[m] = weight
        total += weight
    nominal_out[:, :] = 0.0
    squares = 0.0
    for m in range(costs.shape[0]):
        weight = weights_out[m] / total
        weights_out[m] = weight
        squares += weight * weight
        if weight > 0.0:
            for k in range(controls.shape[1]):
                nominal_out[k, 0] += weight * controls[m, k, 0]
                nominal_out[k, 1] += weight * controls[m, k, 1]
    return 1.0 / squares


@numba.njit(cache=True, inline="always")
def _mixture_kl(x, y, k, weights, means, precisions, offsets, kl_code, num_modes):
    if kl_code == 0:
        total = 0.0
        for g in range(num_modes):
            total += weights[k, g] * _mode_kl(x, y, k, g, means, precisions, offsets)
        return total
    # variational: -log sum_g w_g exp(-KL_g), shifted by the smallest KL for stability.
    smallest = np.inf
    for g in range(num_modes):
        if weights[k, g] > 0.0:
            smallest = min(smallest, _mode_kl(x, y, k, g, means, precisions, offsets))
    acc = 0.0
    for g in range(num_modes):
        if weights[k, g] > 0.0:
            acc += weights[k, g] * math.exp(smallest - _mode_kl(x, y, k, g, means, precisions, offsets))
    return smallest - math.log(acc)


@numba.njit(cache=True, inline="always")
def _mode_kl(x, y, k, g, means, precisions, offsets):
    dx = x - means[k, g, 0]
    dy = y - means[k, g, 1]
    p = precisions[k, g]
    return offsets[k, g] + 0.5 * (p[0, 0] * dx * dx + (p[0, 1] + p[1, 0]) * dx * dy + p[1, 1] * dy * dy)
