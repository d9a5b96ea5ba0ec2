"""CasADi twins of the cost terms in ``pa_compare.costs.unicycle``, for gradient-based planners.

The terms are the ones declared in ``pa_compare.costs.terms.UNICYCLE_TERMS`` (which gives the formulas),
keyed by the same names as the numpy evaluator; a parity test (``tests/costs/test_symbolic_costs.py``)
evaluates both, term by term, at points where every term, hinge and collision included, is active.
Everything is written for planar positions with the 2x2 inverse and determinant spelt out, so the
expressions stay scalar SX graphs that IPOPT differentiates exactly and cheaply (no ``casadi.inv``
or ``det`` nodes, which do not expand).

Conventions: a position is a ``(2, 1)`` casadi column; a covariance is given by its three distinct
entries ``(s_xx, s_xy, s_yy)`` so that a covariance parameter is three scalars.

The goal distance is the cost's own smoothed distance (``CostConfig.goal_smoothing_m``). Two more
smoothings, both far below any tolerance used here, keep the derivatives finite where the exact
terms have kinks: the collision clearance (and a goal distance with ``goal_smoothing_m = 0``) is
``sqrt(|d|^2 + EPS_DISTANCE_M2)`` (a difference below 1e-6 m at d = 0, below 1e-12 / |d| elsewhere),
and a zero mode weight enters the ``variational`` log-sum-exp as ``log(TINY_WEIGHT)``, which
changes the result by at most ``1e-300 exp(KL)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from pa_compare.costs.unicycle import CostConfig

EPS_DISTANCE_M2 = 1e-12
TINY_WEIGHT = 1e-300
CLOSED_FORM_METHODS = ("variational", "weighted")


def check_closed_form_method(method: str) -> None:
    """Gradient planners need a closed-form mixture KL; raise naming the valid ones otherwise."""
    if method not in CLOSED_FORM_METHODS:
        raise ValueError(
            f"kl_method: {method!r} has no closed form for a gradient planner; valid: {', '.join(CLOSED_FORM_METHODS)}"
        )


def smooth_norm(vector):
    """``sqrt(v^T v + EPS_DISTANCE_M2)`` of a casadi column (m)."""
    return ca.sqrt(ca.sumsqr(vector) + EPS_DISTANCE_M2)


def gaussian_kl_2d(mean_q, cov_q: np.ndarray, mean_p, cov_p_entries: Sequence):
    """Closed-form ``KL(N(mean_q, cov_q) || N(mean_p, cov_p))`` in the plane.

    Args:
        mean_q, mean_p: ``(2, 1)`` casadi columns (or numpy ``(2,)``).
        cov_q: ``(2, 2)`` numeric Sigma_q (a constant of the cost).
        cov_p_entries: ``(s_xx, s_xy, s_yy)`` of Sigma_p, numbers or casadi scalars.
    """
    a, b, c = cov_p_entries
    det_p = a * c - b * b
    diff = mean_q - mean_p
    dx, dy = diff[0], diff[1]
    trace_term = (c * cov_q[0, 0] - 2.0 * b * cov_q[0, 1] + a * cov_q[1, 1]) / det_p
    quadratic = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det_p
    log_det_q = float(np.log(np.linalg.det(cov_q)))
    return 0.5 * (trace_term + quadratic - 2.0 + ca.log(det_p) - log_det_q)


def mixture_kl_2d(position, cov_q: np.ndarray, weights: Sequence, means: Sequence, cov_entries: Sequence, method: str):
    """Closed-form mixture KL of ``N(position, cov_q)`` against ``sum_i w_i N(mean_i, cov_i)``.

    Args:
        position: ``(2, 1)`` casadi column.
        weights: ``G`` mode weights; means: ``G`` ``(2, 1)`` columns; cov_entries: ``G`` triples.
        method: ``variational`` (``-log sum_i w_i exp(-KL_i)``) or ``weighted`` (``sum_i w_i KL_i``).
    """
    check_closed_form_method(method)
    mode_kls = [
        gaussian_kl_2d(
            position,
            cov_q,
            mean,
            cov,
        )
        for mean, cov in zip(means, cov_entries)
    ]
    if method == "weighted":
        return sum(weight * kl for weight, kl in zip(weights, mode_kls))
    log_terms = ca.vertcat(*[ca.log(ca.fmax(weight, TINY_WEIGHT)) - kl for weight, kl in zip(weights, mode_kls)])
    # Max-subtracted log-sum-exp; the max cancels exactly, so its kink never reaches the gradient.
    peak = ca.mmax(log_terms)
    return -(peak + ca.log(ca.sum1(ca.exp(log_terms - peak))))


def symbolic_cost_terms(
    states,
    controls,
    goal,
    config: CostConfig,
    prediction: tuple | None = None,
    obstacles: tuple | None = None,
) -> dict[str, object]:
    """Every cost term of one trajectory as casadi expressions (the twin of ``evaluate_cost_terms``).

    Args:
        states: ``(H + 1, 3)`` casadi matrix (row k is ``x_k``); controls: ``(H, 2)``.
        goal: ``(2, 1)`` casadi column or numbers.
        config: weights (numbers, baked into the expression).
        prediction: ``(weights, means, cov_entries)`` indexed ``[k][i]`` for step ``k = 0..H-1``
            (predicting ``p_{k+1}``) and mode ``i``: scalars, ``(2, 1)`` columns and triples; ``None``
            turns the term off.
        obstacles: ``(centres, radii)``: ``centres[k][o]`` ``(2, 1)`` columns, ``radii[o]`` (m);
            ``None`` turns the term off.

    Returns:
        ``{term: scalar expression}`` keyed by ``pa_compare.costs.unicycle.COST_TERMS`` in that order
        (plus any stage terms of the config, under their names).
    """
    horizon = controls.shape[0]
    positions = [states[k + 1, :2].T for k in range(horizon)]
    delta = config.goal_smoothing_m
    goal_term = config.goal_weight * sum(
        ca.sqrt(ca.sumsqr(p - goal) + max(delta * delta, EPS_DISTANCE_M2)) - delta for p in positions
    )
    w_v, w_omega = config.control_effort_weights
    effort = sum(w_v * controls[k, 0] ** 2 + w_omega * controls[k, 1] ** 2 for k in range(horizon))
    collision = ca.SX(0) if isinstance(states, ca.SX) else ca.MX(0)
    if obstacles is not None:
        centres, radii = obstacles
        for k, p in enumerate(positions):
            for o, radius in enumerate(radii):
                violation = ca.fmax(radius - smooth_norm(p - centres[k][o]), 0.0)
                collision = collision + config.collision_weight * violation**2
    predictability = 0 * collision
    if prediction is not None and config.predictability_weight > 0:
        check_closed_form_method(config.kl_method)
        weights, means, cov_entries = prediction
        cov_q = config.planned_covariance
        for k, p in enumerate(positions):
            step_weight = config.predictability_weight * config.discount ** (k + 1)
            kl = mixture_kl_2d(p, cov_q, weights[k], means[k], cov_entries[k], config.kl_method)
            predictability = predictability + step_weight * kl
    terms = {"goal": goal_term, "control_effort": effort, "collision": collision, "predictability": predictability}
    for term in getattr(config, "stage_terms", ()):
        terms[term.name] = sum(term.symbolic(p, k + 1) for k, p in enumerate(positions))
    return terms
