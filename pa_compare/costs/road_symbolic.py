"""CasADi twin of the road cost ``pa_compare.costs.road.road_cost_terms``, for the road gradient planners.

The terms are the ones declared in ``pa_compare.costs.terms.ROAD_TERMS``, keyed by the same names;
``tests/costs/test_road_symbolic.py`` evaluates both, term by term, at points where every term is
active (a boundary hinge, a collision overlap, the KL).

The one approximation is the Frenet frame. The evaluator projects every position onto the whole
polyline (the closest segment wins); that is a minimum over segments, not a smooth function. Here
each step ``k = 0..H`` is given one segment ``j_k``, chosen outside the expression
(``frenet_segments``: the segment of the exact projection of a reference trajectory, e.g. the
previous plan) and fixed for the solve. On segment ``j`` with start ``a_j``, unit tangent ``u_j``
and arc length ``S_j``:

    s = S_j + u_j . (p - a_j),    d = u_j x (p - a_j) = u_x (p_y - a_y) - u_y (p_x - a_x),
    room_left(s) = L_j + (s - S_j) (L_{j+1} - L_j) / |segment j|  (the same for the right),

the segment's line continued past its ends. These equal the evaluator's ``(s, d)`` and its
interpolated room exactly wherever the closest segment of ``p`` is ``j_k`` and ``p`` projects inside
it (``0 <= t <= 1``; before the first and past the last vertex the evaluator continues the path
straight too). Away from that segment the formulas are the tangent frame of ``j_k``: on a path of
curvature ``kappa`` a position ``delta`` metres along the path from the segment has an error of
``O(kappa delta^2)`` in ``d`` (about 0.01 m for ``delta = 1`` m on a 20 m bend radius), which is why
the planners re-choose the segments from each new plan. A point in the wedge outside a bend vertex
(projecting onto the vertex itself) is the one place where no segment's line is exact; the error
there is ``O(d theta^2)`` with ``theta`` the bend at the vertex (0.5 m spacing: negligible). Before the
path's start the room is the first segment's line rather than held (no state gets there).

The collision term is exact, ``max`` over circle pairs included (``casadi.mmax``: piecewise smooth,
kinked where two pairs tie); the KL is exact (a quadratic in the position for one Gaussian). The kink
matters to a solver: two cars side by side (the lane merge's start) have tied pairs, and IPOPT ran
1000 iterations without converging on such a step. ``collision_smoothing = tau > 0`` replaces the
max by the smooth maximum ``tau log sum_i exp(o_i / tau)``, which exceeds it by at most
``tau log(Ca Cb)`` per step and vehicle (0.011 for tau = 0.005 and 3 x 3 circles; times the collision
weight 20: 0.22 at an exact tie of all nine pairs, exponentially less when one pair dominates).

Parameters are passed as plain rows of numbers (or casadi scalars), so the planners can make them NLP
parameters: ``frenet`` rows of ``FRENET_COLUMNS``; the collision constants and the KL as the shared
tables (``pa_compare.costs.road.RoadCostTables``) packed by ``collision_rows`` and ``kl_rows``.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from pa_compare.costs.road import ReferencePath, RoadCostConfig, RoadCostTables, RoadPlanningProblem

#: ``[a_x, a_y, u_x, u_y, S_j, room_left_j, room_left slope, room_right_j, room_right slope]`` per step.
FRENET_COLUMNS = 9


def closest_segments(reference: ReferencePath, positions: np.ndarray) -> np.ndarray:
    """``(N,)`` the segment index of the exact projection (``Polyline.project``) of ``(N, 2)`` positions."""
    path = reference.path
    flat = np.asarray(positions, dtype=float).reshape(-1, 2)
    vertices, arc = path.vertices, path.arc_lengths
    x, y = flat[:, :1], flat[:, 1:]
    ax, ay = vertices[:-1, 0], vertices[:-1, 1]
    ex, ey = vertices[1:, 0] - ax, vertices[1:, 1] - ay
    length = arc[1:] - arc[:-1]
    t = ((x - ax) * ex + (y - ay) * ey) / (length * length)
    interior = np.arange(len(length))
    t = np.where((t < 0.0) & (interior > 0), 0.0, t)
    t = np.where((t > 1.0) & (interior < len(length) - 1), 1.0, t)
    px, py = x - ax - t * ex, y - ay - t * ey
    return np.argmin(px * px + py * py, axis=1)  # the first segment on ties, as ``project``


def frenet_segments(reference: ReferencePath, positions: np.ndarray) -> np.ndarray:
    """``(N, FRENET_COLUMNS)``: for each of ``(N, 2)`` positions, its closest segment's frame (module docstring)."""
    segment = closest_segments(reference, positions)
    vertices, arc = reference.path.vertices, reference.path.arc_lengths
    start, end = vertices[segment], vertices[segment + 1]
    length = arc[segment + 1] - arc[segment]
    tangent = (end - start) / length[:, None]
    left, right = reference.room_left_m, reference.room_right_m
    return np.column_stack(
        (
            start,
            tangent,
            arc[segment],
            left[segment],
            (left[segment + 1] - left[segment]) / length,
            right[segment],
            (right[segment + 1] - right[segment]) / length,
        )
    )


def frenet_of(position, row: Sequence):
    """``(s, d, room_left, room_right)`` of a ``(2, 1)`` position on the segment ``row`` (closed form above)."""
    ax, ay, ux, uy, arc, left, left_slope, right, right_slope = (row[i] for i in range(FRENET_COLUMNS))
    dx, dy = position[0] - ax, position[1] - ay
    along = ux * dx + uy * dy
    return arc + along, ux * dy - uy * dx, left + left_slope * along, right + right_slope * along


def collision_rows(problem: RoadPlanningProblem, tables: RoadCostTables, horizon_steps: int) -> np.ndarray:
    """``(H, O, 2 Cb + 4)`` per step and other vehicle: ``[circle centres (Cb x 2), S^-1_xx, S^-1_xy, S^-1_yy, scale]``."""
    others = problem.others
    circles = others.circles[:horizon_steps].reshape(horizon_steps, others.count, -1)
    inverses = tables.collision.inverses[:horizon_steps]
    return np.concatenate(
        (
            circles,
            inverses[..., 0, 0, None],
            inverses[..., 0, 1, None],
            inverses[..., 1, 1, None],
            tables.collision.scales[:horizon_steps, :, None],
        ),
        axis=-1,
    )


def kl_rows(tables: RoadCostTables) -> np.ndarray:
    """``(H, 7)`` per step: ``[lambda gamma^k, mean_x, mean_y, P_xx, P_xy, P_yy, offset]`` (the KL's quadratic form)."""
    precisions = tables.kl_precisions
    return np.column_stack(
        (
            tables.kl_step_weights,
            tables.kl_means,
            precisions[:, 0, 0],
            precisions[:, 0, 1],
            precisions[:, 1, 1],
            tables.kl_offsets,
        )
    )


def smooth_max(values, tau: float):
    """``max(values)`` (``tau = 0``) or ``tau log sum exp(values / tau)``, written max-subtracted so the
    ``max``'s kink cancels exactly from value and gradient; it exceeds the max by at most ``tau log n``."""
    peak = ca.mmax(values)
    if tau == 0:
        return peak
    return peak + tau * ca.log(ca.sum1(ca.exp((values - peak) / tau)))


def symbolic_road_cost_terms(
    states,
    controls,
    config: RoadCostConfig,
    frenet,
    half_width_m: float,
    circle_offsets_m: Sequence[float],
    collision=None,
    kl=None,
    collision_smoothing: float = 0.0,
) -> dict[str, object]:
    """Every road cost term of one trajectory as casadi expressions (the twin of ``road_cost_terms``).

    Args:
        states: ``(H + 1, 5)`` casadi matrix (row ``k`` is ``x_k``); controls: ``(H, 2)``.
        config: the weights (numbers, baked into the expressions); lambda enters through ``kl``.
        frenet: ``H + 1`` rows of ``FRENET_COLUMNS`` (numbers or casadi scalars): step ``k``'s segment.
        half_width_m: half the ego footprint's width; circle_offsets_m: its circles along the body axis.
        collision: ``[k][o]`` rows as ``collision_rows`` (``2 Cb + 4`` entries), or ``None`` (no others).
        kl: ``[k]`` rows as ``kl_rows``, or ``None`` (term off).
        collision_smoothing: ``tau``; 0 (default) is the exact ``max`` over circle pairs, ``tau > 0`` the
            smooth maximum ``tau log sum_i exp(o_i / tau)`` (module docstring), for solvers.

    Returns:
        ``{term: scalar expression}`` keyed by ``pa_compare.costs.road.ROAD_COST_TERMS`` in that order.
    """
    horizon = controls.shape[0]
    zero = ca.SX(0) if isinstance(states, ca.SX) else ca.MX(0)
    s_start, _, _, _ = frenet_of(states[0, :2].T, frenet[0])
    lateral = speed = boundary = collision_total = predictability = zero
    s_end = s_start
    for k in range(1, horizon + 1):
        x = states[k, :]
        position = x[:2].T
        s, d, room_left, room_right = frenet_of(position, frenet[k])
        s_end = s
        lateral = lateral + d * d
        speed = speed + (x[3] - config.target_speed_mps) ** 2
        boundary = (
            boundary
            + ca.fmax(d + half_width_m - room_left, 0.0) ** 2
            + ca.fmax(-d + half_width_m - room_right, 0.0) ** 2
        )
        if collision is not None and len(collision[k - 1]):
            cos, sin = ca.cos(x[2]), ca.sin(x[2])
            ego = [(x[0] + offset * cos, x[1] + offset * sin) for offset in circle_offsets_m]
            for row in collision[k - 1]:
                count = (len(row) - 4) // 2
                i_xx, i_xy, i_yy, scale = row[2 * count], row[2 * count + 1], row[2 * count + 2], row[2 * count + 3]
                overlaps = []
                for ex, ey in ego:
                    for b in range(count):
                        gx, gy = ex - row[2 * b], ey - row[2 * b + 1]
                        quadratic = i_xx * gx * gx + 2.0 * i_xy * gx * gy + i_yy * gy * gy
                        overlaps.append(scale * ca.exp(-0.5 * quadratic))
                collision_total = collision_total + smooth_max(ca.vertcat(*overlaps), collision_smoothing)
        if kl is not None:
            weight, mean_x, mean_y, p_xx, p_xy, p_yy, offset = (kl[k - 1][i] for i in range(7))
            dx, dy = x[0] - mean_x, x[1] - mean_y
            step_kl = offset + 0.5 * (p_xx * dx * dx + 2.0 * p_xy * dx * dy + p_yy * dy * dy)
            predictability = predictability + weight * step_kl
    effort = zero
    for k in range(horizon):
        effort = (
            effort + config.acceleration_weight * controls[k, 0] ** 2 + config.steer_rate_weight * controls[k, 1] ** 2
        )
    return {
        "progress": -config.progress_weight * (s_end - s_start),
        "lateral": config.lateral_weight * lateral,
        "speed": config.speed_weight * speed,
        "boundary": config.boundary_weight * boundary,
        "collision": config.collision_weight * collision_total,
        "predictability": predictability,
        "effort": effort,
    }
