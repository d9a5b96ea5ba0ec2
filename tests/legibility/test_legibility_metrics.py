"""The legibility metrics on hand-built episodes with closed-form values."""

import numpy as np
import pytest
from single_agent_fakes import make_log

from pa_compare.families.single_agent import metrics


def episode(path_xy, belief_in_b, dt=0.2):
    steps = len(path_xy) - 1
    states = np.column_stack((path_xy, np.zeros(steps + 1)))
    beliefs = np.column_stack((1 - belief_in_b, belief_in_b))
    return make_log(states, np.zeros((steps, 2)), np.zeros((steps, 3, 3)), beliefs, dt=dt)


def test_the_swing_is_the_largest_distance_beyond_the_line_to_b_on_the_side_away_from_a():
    # Line start -> B = (20, -10) has unit normal n = (1, 2)/sqrt(5) on A's side (A . n > 0).
    # A point at -d n from the line is d metres away from A's side.
    along = np.linspace(0, 1, 11)[:, None] * [20.0, -10.0]
    bulge = np.sin(np.linspace(0, np.pi, 11))[:, None] * 3.0 * -np.array([1.0, 2.0]) / np.sqrt(5)
    log = episode(along + bulge, np.full(11, 0.3))
    assert metrics.max_lateral_swing_m(log) == pytest.approx(3.0)
    np.testing.assert_allclose(metrics.lateral_offsets_m(log), 3.0 * np.sin(np.linspace(0, np.pi, 11)), atol=1e-12)
    # A path that bulges toward A has no swing away from it.
    assert metrics.max_lateral_swing_m(episode(along - bulge, np.full(11, 0.3))) == pytest.approx(0.0, abs=1e-12)


def test_dragans_score_of_a_constant_belief_is_that_belief():
    log = episode(np.zeros((31, 2)), np.full(31, 0.42))
    assert metrics.dragan_legibility_score(log) == pytest.approx(0.42)


def test_dragans_score_of_a_linear_belief_matches_the_integral():
    # b(t) = b0 + (1 - b0) t / T with f(t) = T - t: score = b0 + (1 - b0) / 3.
    belief = np.linspace(0.3, 1.0, 2001)
    log = episode(np.zeros((2001, 2)), belief, dt=0.01)
    assert metrics.dragan_legibility_score(log) == pytest.approx(0.3 + 0.7 / 3, rel=1e-6)


def test_the_new_metrics_are_table_columns():
    assert {"max_lateral_swing_m", "dragan_legibility_score"} <= set(metrics.SINGLE_AGENT_METRICS)
