"""Unicycle rollout against the one-step model iterated by hand, and against its closed form."""

import numpy as np
import pytest

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.dynamics import ControlBounds, unicycle_step


def test_batched_rollout_equals_iterated_step():
    rng = np.random.default_rng(0)
    state = np.array([1.0, -2.0, 0.3])
    controls = rng.normal(size=(5, 4, 12, 2))
    states = unicycle_rollout(state, controls, 0.2)
    assert states.shape == (5, 4, 13, 3)
    expected = np.broadcast_to(state, (5, 4, 3))
    np.testing.assert_array_equal(states[..., 0, :], expected)
    for k in range(12):
        expected = unicycle_step(expected, controls[..., k, :], 0.2)
        np.testing.assert_allclose(states[..., k + 1, :], expected, rtol=0, atol=1e-12)


def test_constant_turn_traces_the_euler_polygon_of_a_circle():
    # With v and omega constant, Euler steps are chords of length v dt between headings k omega dt.
    v, omega, dt, steps = 1.0, 0.5, 0.1, 40
    states = unicycle_rollout(np.zeros(3), np.tile([v, omega], (steps, 1)), dt)
    headings = omega * dt * np.arange(steps)
    expected_x = np.concatenate(([0.0], np.cumsum(v * dt * np.cos(headings))))
    expected_y = np.concatenate(([0.0], np.cumsum(v * dt * np.sin(headings))))
    np.testing.assert_allclose(states[:, 0], expected_x, atol=1e-12)
    np.testing.assert_allclose(states[:, 1], expected_y, atol=1e-12)
    np.testing.assert_allclose(states[:, 2], omega * dt * np.arange(steps + 1), atol=1e-12)


def test_control_bounds_clip_and_reject_inverted_boxes():
    bounds = ControlBounds()
    clipped = bounds.clip(np.array([[-1.0, 5.0], [2.0, -5.0], [0.5, 0.1]]))
    np.testing.assert_array_equal(clipped, [[0.0, 1.3], [1.6, -1.3], [0.5, 0.1]])
    with pytest.raises(ValueError, match="low"):
        ControlBounds(low=(1.0, 0.0), high=(0.0, 1.0))
