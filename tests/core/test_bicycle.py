"""Kinematic bicycle: the compiled rollout against the numpy step, and closed forms of its motion.

Oracles: ``bicycle_step`` iterated by hand (a second implementation of the same equations); the
straight line of constant speed; the circle of a constant steering angle (forward Euler puts the
states on a regular polygon whose vertices lie on a circle of radius ``v dt / (2 sin(dyaw / 2))``,
which tends to ``l_r / sin(beta)`` as ``dt -> 0``); the state clips of speed and steering angle.
"""

import math

import numpy as np
import pytest

from pa_compare.compiled.rollouts import bicycle_advance, bicycle_rollout
from pa_compare.core.dynamics import BicycleParameters, bicycle_step

VEHICLE = BicycleParameters()


def slip_angle(steer: float, parameters: BicycleParameters = VEHICLE) -> float:
    l_f, l_r = parameters.front_axle_m, parameters.rear_axle_m
    return math.atan(l_r / (l_f + l_r) * math.tan(steer))


def test_rollout_equals_iterated_step_on_batches_and_beyond_the_limits():
    rng = np.random.default_rng(0)
    for trial in range(5):
        state = np.array(
            [*rng.normal(0.0, 20.0, 2), rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 15.0), rng.uniform(-0.6, 0.6)]
        )
        # Controls well outside the control box: the rollout must clip the states exactly as the step does.
        controls = rng.normal(0.0, [15.0, 1.0], size=(3, 4, 25, 2))
        states = bicycle_rollout(state, controls, 0.1, VEHICLE)
        assert states.shape == (3, 4, 26, 5)
        expected = np.broadcast_to(state, (3, 4, 5))
        np.testing.assert_array_equal(states[..., 0, :], expected)
        for k in range(25):
            expected = bicycle_step(expected, controls[..., k, :], 0.1, VEHICLE)
            np.testing.assert_allclose(states[..., k + 1, :], expected, rtol=0, atol=1e-10)


def test_scalar_advance_equals_the_numpy_step():
    rng = np.random.default_rng(1)
    parameters = VEHICLE.as_array()
    parameters.flags.writeable = False  # as the rollouts pass it: one compiled specialisation, not two
    for _ in range(50):
        state = np.array([*rng.normal(0, 5, 2), rng.uniform(-3, 3), rng.uniform(0, 15), rng.uniform(-0.6, 0.6)])
        control = rng.normal(0, [10, 1])
        got = bicycle_advance(*state, *control, 0.1, parameters)
        np.testing.assert_allclose(got, bicycle_step(state, control, 0.1, VEHICLE), rtol=0, atol=1e-12)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_straight_line_at_constant_speed(yaw):
    start = np.array([3.0, -1.0, yaw, 6.0, 0.0])
    states = bicycle_rollout(start, np.zeros((40, 2)), 0.1, VEHICLE)
    t = 0.1 * np.arange(41)
    np.testing.assert_allclose(states[:, 0], 3.0 + 6.0 * t * math.cos(yaw), atol=1e-12)
    np.testing.assert_allclose(states[:, 1], -1.0 + 6.0 * t * math.sin(yaw), atol=1e-12)
    np.testing.assert_array_equal(states[:, 2:], np.tile(start[2:], (41, 1)))


@pytest.mark.parametrize("steer", [0.3, -0.45, 0.05])
def test_constant_steer_drives_a_circle_about_a_fixed_centre(steer):
    speed, dt, yaw0 = 5.0, 0.05, 0.4
    beta = slip_angle(steer)
    start = np.array([1.0, 2.0, yaw0, speed, steer])
    states = bicycle_rollout(start, np.zeros((200, 2)), dt, VEHICLE)
    turn = speed * dt * math.sin(beta) / VEHICLE.rear_axle_m  # yaw change per step
    np.testing.assert_allclose(states[:, 2], yaw0 + turn * np.arange(201), atol=1e-10)
    # Regular polygon of side v dt and exterior angle `turn`: circumradius and centre in closed form.
    radius = speed * dt / (2.0 * math.sin(abs(turn) / 2.0))
    towards_centre = yaw0 + beta + math.copysign(math.pi / 2 - abs(turn) / 2, turn)
    centre = start[:2] + radius * np.array([math.cos(towards_centre), math.sin(towards_centre)])
    distances = np.linalg.norm(states[:, :2] - centre, axis=1)
    np.testing.assert_allclose(distances, radius, rtol=1e-10)
    # The continuous-time circle: radius l_r / |sin(beta)| about the point left (or right) of the velocity.
    continuous = VEHICLE.rear_axle_m / abs(math.sin(beta))
    assert abs(radius - continuous) / continuous < (turn**2) / 20  # (1 - x^2/24)^-1 - 1 for x = turn
    normal = yaw0 + beta + math.copysign(math.pi / 2, steer)
    continuous_centre = start[:2] + continuous * np.array([math.cos(normal), math.sin(normal)])
    assert np.linalg.norm(centre - continuous_centre) < abs(turn) * continuous


def test_discrete_circle_radius_converges_to_l_r_over_sin_beta():
    steer, speed = 0.3, 5.0
    expected = VEHICLE.rear_axle_m / math.sin(slip_angle(steer))
    errors = []
    for dt in (0.1, 0.05, 0.025):
        states = bicycle_rollout(np.array([0.0, 0.0, 0.0, speed, steer]), np.zeros((400, 2)), dt, VEHICLE)
        # Circle through three far-apart vertices (no closed form used): its radius.
        a, b, c = states[0, :2], states[37, :2], states[91, :2]
        ab, bc, ca = np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c)
        area = 0.5 * abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
        errors.append(ab * bc * ca / (4.0 * area) - expected)
    assert all(e > 0 for e in errors)  # a polygon's circumradius exceeds the continuous radius
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.02)  # second order in dt
    assert errors[1] / errors[2] == pytest.approx(4.0, rel=0.02)


def test_speed_and_steer_clip_at_their_limits_and_the_vehicle_never_reverses():
    dt = 0.1
    full = np.tile([100.0, 10.0], (60, 1))  # far beyond the control box
    states = bicycle_rollout(np.array([0.0, 0.0, 0.0, 14.0, 0.5]), full, dt, VEHICLE)
    assert np.all(states[1:, 3] == VEHICLE.max_speed_mps)
    assert np.all(states[1:, 4] == VEHICLE.max_steer_rad)
    brake = np.tile([-100.0, -10.0], (60, 1))
    states = bicycle_rollout(np.array([0.0, 0.0, 1.0, 3.0, 0.0]), brake, dt, VEHICLE)
    assert np.all(states[1:, 3] == 0.0)
    assert np.all(states[1:, 4] == -VEHICLE.max_steer_rad)
    np.testing.assert_array_equal(states[2:, :3], np.tile(states[1, :3], (59, 1)))  # stands still, no reversing

    rng = np.random.default_rng(2)
    controls = rng.normal(0.0, [20.0, 2.0], size=(200, 30, 2))
    states = bicycle_rollout(np.array([0.0, 0.0, 0.0, 2.0, 0.0]), controls, dt, VEHICLE)
    assert np.all((states[..., 3] >= 0.0) & (states[..., 3] <= VEHICLE.max_speed_mps))
    assert np.all(np.abs(states[..., 4]) <= VEHICLE.max_steer_rad)
    # Every displacement points forward of the body axis (|slip| < pi/2 and v >= 0).
    step = np.diff(states[..., :2], axis=-2)
    axis = np.stack((np.cos(states[..., :-1, 2]), np.sin(states[..., :-1, 2])), axis=-1)
    assert np.all(np.sum(step * axis, axis=-1) >= 0.0)
    assert np.any(states[..., 3] == 0.0) and np.any(states[..., 3] == VEHICLE.max_speed_mps)  # both clips were hit


@pytest.mark.parametrize(
    "state, message",
    [
        (np.array([np.nan, 0, 0, 1, 0]), "state"),
        (np.zeros(4), r"state: expected a bicycle state of shape \(5,\)"),
    ],
)
def test_rollout_rejects_bad_states(state, message):
    with pytest.raises(ValueError, match=message):
        bicycle_rollout(state, np.zeros((5, 2)), 0.1, VEHICLE)


@pytest.mark.parametrize(
    "field, value", [("rear_axle_m", 0.0), ("max_speed_mps", -1.0), ("max_steer_rad", 1.6), ("width_m", float("nan"))]
)
def test_parameters_reject_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        BicycleParameters(**{field: value})
