"""The cost-term declarations (``pa_compare.costs.terms``): names, weights, kinds, helpers.

The twins are checked against the declarations where they live, every one driven by the declared
names: numpy against CasADi in ``tests/costs/test_symbolic_costs.py``, numpy against the MPPI kernels
in ``tests/planners/mppi/test_mppi.py`` and ``tests/planners/mppi/test_road_mppi.py`` (the road cost
has no CasADi twin: no gradient planner solves the road problem).
"""

from dataclasses import fields

import pytest

from pa_compare.costs.road import ROAD_COST_TERMS, RoadCostConfig
from pa_compare.costs.terms import ROAD_TERMS, UNICYCLE_TERMS, term_named, term_names, weights_of, with_only
from pa_compare.costs.unicycle import COST_TERMS, CostConfig
from pa_compare.planning.interface import ProblemKind

DECLARATIONS = [(UNICYCLE_TERMS, CostConfig), (ROAD_TERMS, RoadCostConfig)]


def test_the_result_names_are_the_declared_names_and_do_not_change():
    # Results tables and recordings are keyed by these names: a rename must be deliberate.
    assert COST_TERMS == term_names(UNICYCLE_TERMS) == ("goal", "control_effort", "collision", "predictability")
    assert ROAD_COST_TERMS == term_names(ROAD_TERMS)
    assert ROAD_COST_TERMS == ("progress", "lateral", "speed", "boundary", "collision", "predictability", "effort")


@pytest.mark.parametrize(("terms", "config_type"), DECLARATIONS)
def test_every_weight_of_the_config_is_declared_by_exactly_one_term(terms, config_type):
    declared = [field for term in terms for field in term.weights]
    assert len(declared) == len(set(declared)), declared
    weights = {f.name for f in fields(config_type) if f.name.endswith(("_weight", "_weights"))}
    assert set(declared) == weights
    assert len(set(term_names(terms))) == len(terms)


@pytest.mark.parametrize(("terms", "config_type"), DECLARATIONS)
def test_each_term_has_a_formula_and_valid_problem_kinds(terms, config_type):
    kinds = {kind.value for kind in ProblemKind}
    for term in terms:
        assert term.formula.strip() and term.weights, term.name
        assert term.kinds and set(term.kinds) <= kinds, term.name


def test_weights_of_lists_the_declared_weights_in_order():
    config = CostConfig(goal_weight=0.7, control_effort_weights=(0.3, 0.2), collision_weight=5.0)
    assert weights_of(config, UNICYCLE_TERMS) == {
        "goal_weight": 0.7,
        "control_effort_weights": (0.3, 0.2),
        "collision_weight": 5.0,
        "predictability_weight": 0.0,
    }
    assert list(weights_of(RoadCostConfig(), ROAD_TERMS))[-2:] == ["acceleration_weight", "steer_rate_weight"]


def test_with_only_zeroes_every_other_declared_weight_and_keeps_the_settings():
    config = CostConfig(
        goal_weight=0.7, control_effort_weights=(0.3, 0.2), predictability_weight=4.0, goal_smoothing_m=0.2
    )
    alone = with_only(config, UNICYCLE_TERMS, "control_effort")
    assert weights_of(alone, UNICYCLE_TERMS) == {
        "goal_weight": 0.0,
        "control_effort_weights": (0.3, 0.2),
        "collision_weight": 0.0,
        "predictability_weight": 0.0,
    }
    assert alone.goal_smoothing_m == 0.2 and alone.discount == config.discount
    road = with_only(RoadCostConfig(acceleration_weight=0.1), ROAD_TERMS, "effort")
    assert road.acceleration_weight == 0.1 and road.progress_weight == 0.0
    assert road.target_speed_mps == RoadCostConfig().target_speed_mps


def test_an_unknown_term_is_rejected_naming_the_declared_ones():
    with pytest.raises(ValueError, match="no cost term 'goals'; declared: goal, control_effort"):
        with_only(CostConfig(), UNICYCLE_TERMS, "goals")
    assert term_named(ROAD_TERMS, "boundary").weights == ("boundary_weight",)
