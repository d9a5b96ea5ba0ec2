"""Swapping scenario geometry and validation (oracles: the coordinates read from the paper's figures and closed-form circles)."""

import math

import numpy as np
import pytest

from pa_compare.families.swapping.scenario import check_agent_layout, make_swap_scenario, swap_scenario_names


def test_fixed_geometries_match_the_spec():
    sym = make_swap_scenario("swap-sym")
    # Each agent goes to the opposite corner: goal = (15, 15) - start.
    np.testing.assert_allclose(sym.goal_positions, 15.0 - sym.start_positions)
    unsym = make_swap_scenario("swap-unsym")
    pairs = {tuple(s): tuple(g) for s, g in zip(unsym.starts, unsym.goals)}
    assert pairs[(4.0, 10.0)] == (7.0, 0.0) and pairs[(7.0, 0.0)] == (4.0, 10.0)
    assert pairs[(10.0, 5.0)] == (2.0, 7.0) and pairs[(2.0, 7.0)] == (10.0, 5.0)
    cross = make_swap_scenario("double-cross")
    assert dict(zip(cross.starts, cross.goals)) == {
        (0.0, 7.0): (10.0, 7.0),
        (10.0, 3.0): (0.0, 3.0),
        (3.0, 10.0): (3.0, 0.0),
        (7.0, 0.0): (7.0, 10.0),
    }


@pytest.mark.parametrize("count", range(2, 9))
def test_circle_agents_swap_with_their_antipode(count):
    scenario = make_swap_scenario(f"circle-{count}", circle_radius_m=6.0)
    centre = np.array([6.0, 6.0])
    assert scenario.num_agents == count
    np.testing.assert_allclose(np.linalg.norm(scenario.start_positions - centre, axis=1), 6.0)
    np.testing.assert_allclose(scenario.goal_positions - centre, -(scenario.start_positions - centre), atol=1e-12)
    # Neighbours on the circle are 2 R sin(pi / N) apart.
    gap = np.linalg.norm(scenario.start_positions[0] - scenario.start_positions[1])
    assert gap == pytest.approx(2 * 6.0 * math.sin(math.pi / count))


def test_every_agent_starts_facing_its_goal():
    scenario = make_swap_scenario("swap-unsym")
    states = scenario.nominal_states()
    to_goal = scenario.goal_positions - states[:, :2]
    facing = np.column_stack((np.cos(states[:, 2]), np.sin(states[:, 2])))
    cosine = np.sum(facing * to_goal, axis=1) / np.linalg.norm(to_goal, axis=1)
    np.testing.assert_allclose(cosine, 1.0)


def test_perturbed_starts_are_seeded_small_and_distinct_per_seed():
    scenario = make_swap_scenario("swap-sym")
    first, again, other = scenario.initial_states(3), scenario.initial_states(3), scenario.initial_states(4)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    offsets = first[:, :2] - scenario.start_positions
    assert 0 < np.max(np.abs(offsets)) < 6 * scenario.start_position_std_m
    unperturbed = make_swap_scenario("swap-sym", start_position_std_m=0.0, start_heading_std_rad=0.0)
    np.testing.assert_array_equal(unperturbed.initial_states(3), unperturbed.nominal_states())


def test_planner_seeds_differ_between_agents_and_runs():
    scenario = make_swap_scenario("swap-sym")
    seeds = {scenario.planner_seed(run, agent) for run in range(5) for agent in range(4)}
    assert len(seeds) == 20


def test_unknown_name_lists_the_valid_ones():
    with pytest.raises(KeyError, match="swap-sym, swap-unsym, double-cross, circle-N with N = 2..8"):
        make_swap_scenario("swap-diagonal")
    with pytest.raises(KeyError, match="circle-N"):
        make_swap_scenario("circle-9")
    assert "circle-8" in swap_scenario_names() and "circle-1" not in swap_scenario_names()


def test_overlapping_starts_are_rejected_naming_the_agents():
    with pytest.raises(ValueError, match=r"starts: agents 0 and 1 overlap \(centres 0.500 m apart"):
        make_swap_scenario("swap-sym", agent_radius_m=0.4).__class__(
            name="bad", starts=((0.0, 0.0), (0.5, 0.0)), goals=((10.0, 0.0), (-10.0, 0.0))
        )


def test_goal_on_a_parked_agent_is_rejected_but_a_swap_is_not():
    starts = np.array([[0.0, 0.0], [10.0, 0.0]])
    check_agent_layout(starts, starts[::-1], 0.4)  # a plain swap: each goal is the other's start
    with pytest.raises(ValueError, match="agent 0's goal .* inside agent 1's start disc .* never leaves"):
        check_agent_layout(starts, np.array([[9.4, 0.0], [10.7, 0.0]]), 0.4)


def test_overlapping_goals_are_rejected():
    with pytest.raises(ValueError, match="goals: agents 0 and 1 have overlapping goals"):
        check_agent_layout(np.array([[0.0, 0.0], [0.0, 5.0]]), np.array([[9.0, 2.0], [9.3, 2.2]]), 0.4)


def test_bad_fields_name_themselves():
    with pytest.raises(ValueError, match="goals: expected one"):
        make_swap_scenario("swap-sym").__class__(name="x", starts=((0, 0), (5, 0)), goals=((1, 1),))
    with pytest.raises(ValueError, match="agent_radius_m"):
        make_swap_scenario("swap-sym", agent_radius_m=0.0)
    with pytest.raises(ValueError, match="starts: contains NaN"):
        make_swap_scenario("swap-sym").__class__(name="x", starts=((0, float("nan")), (5, 0)), goals=((5, 0), (0, 0)))
