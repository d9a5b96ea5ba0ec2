"""``pa_compare.families.joint_episode``: the start checks and resets of the joint closed loops."""

from __future__ import annotations

import numpy as np
import pytest

from pa_compare.families.joint_episode import joint_start, reset_for_episode


class _Resets:
    def __init__(self, name: str, calls: list[str]) -> None:
        self.name, self.calls = name, calls

    def reset(self) -> None:
        self.calls.append(self.name)


def test_the_start_is_a_float_copy_of_the_initial_states():
    given = np.arange(6).reshape(2, 3)
    joint = joint_start(2, [object(), object()], given, 3, "agent")
    assert joint.dtype == float and joint.shape == (2, 3)
    np.testing.assert_array_equal(joint, given)
    joint[0, 0] = 99.0
    assert given[0, 0] == 0  # a copy: the loop never writes into the caller's array


@pytest.mark.parametrize(
    ("planners", "states", "message"),
    [
        (1, np.zeros((2, 5)), r"planners: expected one per vehicle \(2\), got 1"),
        (3, np.zeros((2, 5)), r"planners: expected one per vehicle \(2\), got 3"),
        (2, np.zeros((2, 3)), r"initial_states: expected shape \(2, 5\), got \(2, 3\)"),
        (2, np.zeros(10), r"initial_states: expected shape \(2, 5\), got \(10,\)"),
    ],
)
def test_bad_starts_name_the_field(planners, states, message):
    with pytest.raises(ValueError, match=message):
        joint_start(2, [object()] * planners, states, 5, "vehicle")


def test_the_model_is_reset_first_then_every_planner_once():
    calls: list[str] = []
    reset_for_episode(_Resets("model", calls), [_Resets("a", calls), _Resets("b", calls)])
    assert calls == ["model", "a", "b"]
