"""The cost terms, declared once: each term's name, the config fields that weight it, and its math.

This is the one place the formulas are written down. The implementations are twins of these
declarations and are tested against them, term by term, at points where every hinge and collision
term is active:

- unicycle (``UNICYCLE_TERMS``, config ``pa_compare.costs.unicycle.CostConfig``): the numpy
  evaluator ``evaluate_cost_terms``, the CasADi expressions ``pa_compare.costs.symbolic.symbolic_cost_terms``
  (``tests/costs/test_symbolic_costs.py``) and the MPPI kernel ``planners/mppi/kernel.py``
  (``tests/planners/mppi/test_mppi.py``);
- road (``ROAD_TERMS``, config ``pa_compare.costs.road.RoadCostConfig``): the numpy evaluator
  ``road_cost_terms`` and the road MPPI kernel ``planners/mppi/road_kernel.py``
  (``tests/planners/mppi/test_road_mppi.py``).

The evaluators return ``{name: cost}`` keyed exactly by the declared names, in the declared order
(``COST_TERMS``, ``ROAD_COST_TERMS``); results tables and recordings use these names.

Notation: a plan has ``H`` steps, states ``x_0..x_H`` (``x_0`` the current state) and controls
``u_0..u_{H-1}``; ``p_k`` is the planned position (m) at step ``k``; every sum over ``k`` is over
``k = 1..H`` unless it is over controls (``k = 0..H-1``). Costs are dimensionless: each weight's unit
is the inverse of what it multiplies.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

UNICYCLE_KINDS = ("unicycle_single", "unicycle_game")
ROAD_KINDS = ("bicycle_road",)


@dataclass(frozen=True)
class CostTerm:
    """One cost term of one problem family.

    Attributes:
        name: the term's key in cost breakdowns, results tables and recordings.
        weights: the config fields that scale the term (each a number, or a tuple of numbers for a
            per-channel weight); all zero switches the term off.
        formula: the term summed over the plan, with the units of its inputs.
        kinds: the ``pa_compare.planning.interface.ProblemKind`` values whose cost has this term.
    """

    name: str
    weights: tuple[str, ...]
    formula: str
    kinds: tuple[str, ...]


UNICYCLE_TERMS: tuple[CostTerm, ...] = (
    CostTerm(
        "goal",
        ("goal_weight",),
        "goal_weight [1/m] * sum_k (sqrt(||p_k - goal||^2 + delta^2) - delta), delta = goal_smoothing_m [m]: "
        "the distance to the goal, rounded off within delta of it (pseudo-Huber; delta = 0 is the exact distance)",
        UNICYCLE_KINDS,
    ),
    CostTerm(
        "control_effort",
        ("control_effort_weights",),
        "sum_{k=0..H-1} (w_v v_k^2 + w_omega omega_k^2), (w_v, w_omega) = control_effort_weights "
        "[s^2/m^2, s^2/rad^2], v [m/s], omega [rad/s]",
        UNICYCLE_KINDS,
    ),
    CostTerm(
        "collision",
        ("collision_weight",),
        "collision_weight [1/m^2] * sum_k sum_o max(0, r_o - ||p_k - c_{k,o}||)^2: a smooth (C^1) squared hinge "
        "on the clearance to the predicted obstacle discs (centre c_{k,o} [m], radius r_o [m])",
        UNICYCLE_KINDS,
    ),
    CostTerm(
        "predictability",
        ("predictability_weight",),
        "lambda * sum_k gamma^k KL(N(p_k, Sigma_q) || P_k), lambda = predictability_weight, gamma = discount, "
        "Sigma_q = planned_covariance [m^2], P_k the shared prediction model's Gaussian mixture for the ego at "
        "step k (paper eq. 5); the mixture KL is kl_method's surrogate",
        UNICYCLE_KINDS,
    ),
)

ROAD_TERMS: tuple[CostTerm, ...] = (
    CostTerm(
        "progress",
        ("progress_weight",),
        "-progress_weight [1/m] * sum_k (s_k - s_{k-1}) = -progress_weight (s_H - s_0), s_k [m] the arc length "
        "of the centre of gravity on the reference path",
        ROAD_KINDS,
    ),
    CostTerm(
        "lateral",
        ("lateral_weight",),
        "lateral_weight [1/m^2] * sum_k d_k^2, d_k [m] the signed lateral offset from the reference path (left +)",
        ROAD_KINDS,
    ),
    CostTerm(
        "speed",
        ("speed_weight",),
        "speed_weight [s^2/m^2] * sum_k (v_k - target_speed_mps)^2, v_k [m/s]",
        ROAD_KINDS,
    ),
    CostTerm(
        "boundary",
        ("boundary_weight",),
        "boundary_weight [1/m^2] * sum_k (max(0, d_k + w/2 - room_left(s_k))^2 + max(0, -d_k + w/2 - "
        "room_right(s_k))^2): squared hinges past the lane's edges, w [m] the footprint's width, room [m] from "
        "the reference path to each edge",
        ROAD_KINDS,
    ),
    CostTerm(
        "collision",
        ("collision_weight",),
        "collision_weight * sum_k sum_o max_{a,b} l^2 / sqrt(det S) exp(-0.5 (e_{k,a} - mu_{k,o,b})^T S^-1 "
        "(e_{k,a} - mu_{k,o,b})): for ego footprint circle a (centre e [m]) and circle b of other vehicle o "
        "(predicted centre mu [m], covariance Sigma_{k,o} [m^2]), the expected contact kernel "
        "E[exp(-|e - c|^2 / (2 l^2))], c ~ N(mu, Sigma); S = Sigma_{k,o} + Sigma_q + l^2 I, "
        "l = collision_length_fraction * (r_a + r_b) [m]; each overlap lies in [0, 1]",
        ROAD_KINDS,
    ),
    CostTerm(
        "predictability",
        ("predictability_weight",),
        "lambda * sum_k gamma^k KL(N(p_k, Sigma_q) || N(mu_k, Sigma_k)), lambda = predictability_weight, "
        "gamma = discount, Sigma_q = planned_position_std_m^2 I [m^2], N(mu_k, Sigma_k) the shared "
        "prediction of the ego at step k (one Gaussian), p_k [m] the centre of gravity",
        ROAD_KINDS,
    ),
    CostTerm(
        "effort",
        ("acceleration_weight", "steer_rate_weight"),
        "sum_{k=0..H-1} (acceleration_weight a_k^2 + steer_rate_weight steer_rate_k^2), a [m/s^2], "
        "steer_rate [rad/s]; weights [s^4/m^2, s^2/rad^2], 0 by default (the authors' road cost has none)",
        ROAD_KINDS,
    ),
)


def term_names(terms: tuple[CostTerm, ...]) -> tuple[str, ...]:
    """The declared names, in order."""
    return tuple(term.name for term in terms)


def term_named(terms: tuple[CostTerm, ...], name: str) -> CostTerm:
    """The declared term ``name``; raises naming the declared ones otherwise."""
    for term in terms:
        if term.name == name:
            return term
    raise ValueError(f"no cost term {name!r}; declared: {', '.join(term_names(terms))}")


def weights_of(config, terms: tuple[CostTerm, ...]) -> dict[str, float | tuple[float, ...]]:
    """``{config field: value}`` of every weight the ``terms`` declare, in declaration order."""
    return {field: getattr(config, field) for term in terms for field in term.weights}


def with_only(config, terms: tuple[CostTerm, ...], keep: str):
    """A copy of ``config`` with the weights of every declared term but ``keep`` set to zero.

    A per-channel weight (a tuple) becomes a tuple of zeros; settings that are not weights (the
    discount, smoothing, target speed...) are kept.
    """
    term_named(terms, keep)  # raises on a typo
    zeros = {
        field: tuple(0.0 for _ in value) if isinstance(value, tuple) else 0.0
        for term in terms
        if term.name != keep
        for field, value in weights_of(config, (term,)).items()
    }
    return replace(config, **zeros)
