"""The learned predictor's batched step (every vehicle at once) against the per-vehicle implementation it
replaced, kept here as the oracle (``_reference_*``: the loop over vehicles, ``Polyline.project`` /
``pose_at`` per lane, one matmul per vehicle, one checked ``Prediction`` per vehicle), on a recorded SUMO scene
and on random inputs; and ``gaussians`` against ``Prediction.gaussian``, errors included.

The comparisons are exact: the batched step does the same floating-point operations (the compiled projection
is ``Polyline.project`` to the bit, the rotations are the same matmuls, batched by row count). Float-level
differences would not stay small in the closed loop: a 1e-14 m change of the predictions turned a recorded
lane-merge run (learned model, lambda 0.3, seed 3) from a deadlock into none.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pa_compare.core.roads import Polyline
from pa_compare.core.types import Prediction
from pa_compare.prediction.learned import (
    LearnedRoadPredictor,
    RouteBatch,
    encode,
    gaussians,
    moment_match,
    pad_history,
)
from pa_compare.prediction.learned_data import history_at, read_commonroad_scene

# ---------------------------------------------------------------------------------------------- the oracle


def _reference_pad_history(positions, speeds, headings, valid):
    positions, speeds = positions.copy(), speeds.copy()
    count, length = valid.shape
    first = length - np.sum(valid, axis=1)
    for i in np.nonzero(first > 0)[0]:
        k0 = first[i]
        v, h = speeds[i, k0], headings[i, k0]
        back = (k0 - np.arange(k0))[:, None] * v * 0.1
        positions[i, :k0] = positions[i, k0] - back * np.array([math.cos(h), math.sin(h)])
        speeds[i, :k0] = v
    return positions, speeds


def _reference_encode(settings, positions, speeds, headings, routes, present=None):
    count = len(positions)
    present = np.ones(count, dtype=bool) if present is None else np.asarray(present, dtype=bool)
    scale = settings.position_scale_m
    origin = positions[:, -1]
    c, s = np.cos(headings), np.sin(headings)
    rotation = np.stack((np.stack((c, s), -1), np.stack((-s, c), -1)), -2)
    history = np.einsum("nij,nlj->nli", rotation, positions[:, :-1] - origin[:, None]) / scale
    lanes = np.empty((count, len(settings.lane_arcs_m), 2))
    lateral = np.empty(count)
    neighbour_features = np.zeros((count, settings.neighbours, 9))
    velocity = speeds[:, -1, None] * np.stack((c, s), -1)
    arcs = np.asarray(settings.lane_arcs_m)
    for i, route in enumerate(routes):
        along, offsets = route.project(origin)
        lateral[i] = offsets[i]
        points, _ = route.pose_at(along[i] + arcs)
        lanes[i] = (points - origin[i]) @ rotation[i].T / scale
        distance = np.linalg.norm(origin - origin[i], axis=1)
        candidates = np.nonzero(present & (distance < settings.neighbour_radius_m) & (np.arange(count) != i))[0]
        nearest = candidates[np.argsort(distance[candidates], kind="stable")][: settings.neighbours]
        if len(nearest):
            slots = neighbour_features[i, : len(nearest)]
            slots[:, 0:2] = (origin[nearest] - origin[i]) @ rotation[i].T / scale
            slots[:, 2:4] = (velocity[nearest] - velocity[i]) @ rotation[i].T / scale
            dh = headings[nearest] - headings[i]
            slots[:, 4], slots[:, 5] = np.cos(dh), np.sin(dh)
            slots[:, 6] = np.minimum(np.maximum((along[nearest] - along[i]) / scale, -5.0), 5.0)
            slots[:, 7] = np.minimum(np.maximum(offsets[nearest] / 5.0, -2.0), 2.0)
            slots[:, 8] = 1.0
    return np.concatenate(
        (
            history.reshape(count, -1),
            speeds / scale,
            lanes.reshape(count, -1),
            np.clip(lateral / 5.0, -2.0, 2.0)[:, None],
            neighbour_features.reshape(count, -1),
        ),
        axis=1,
    )


def _reference_to_world(means, chol, origin, headings):
    c, s = np.cos(headings), np.sin(headings)
    rotation = np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), -2)
    world_means = np.einsum("nij,nmhj->nmhi", rotation, means) + origin[:, None, None]
    factor = np.einsum("nij,nmhjk->nmhik", rotation, chol)
    return world_means, factor @ np.swapaxes(factor, -1, -2)


def _reference_predict(model: LearnedRoadPredictor, positions, speeds, headings, present=None):
    """``predict_from_history``'s numbers the per-vehicle way: merged means and covariances, the modes."""
    settings, horizon = model.network.settings, model.horizon_steps
    features = _reference_encode(settings, positions, speeds, headings, model.routes, present)
    weights, means, chol = model.network.predict_frame(features, speeds[:, -1])
    world_means, covariances = _reference_to_world(
        means[:, :, :horizon], chol[:, :, :horizon], positions[:, -1], headings
    )
    mean, covariance = moment_match(weights, world_means, covariances)
    predictions = tuple(Prediction.gaussian(mean[i], covariance[i]) for i in range(len(mean)))
    return features, predictions, weights, world_means, covariances


# ---------------------------------------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def recorded_scene(tmp_path_factory):
    from pa_compare.families.road.traffic.export import write_scene
    from pa_compare.families.road.traffic.record import record_scene

    path, _ = write_scene(
        record_scene("intersection", seed=3, duration_s=30.0), tmp_path_factory.mktemp("scene") / "scene_000.xml"
    )
    return read_commonroad_scene(path)


def test_every_vehicle_at_once_equals_the_per_vehicle_step_on_a_recorded_scene(recorded_scene):
    scene = recorded_scene
    model = LearnedRoadPredictor(scene.routes, 20, scene.dt_s)
    settings = model.network.settings
    assert scene.num_vehicles >= 6
    compared = 0
    for step in range(0, scene.num_steps, 3):
        present = scene.present[step]
        if present.sum() < 2:
            continue
        positions, speeds, heading = history_at(scene, step, settings)
        features, predictions, weights, world_means, covariances = _reference_predict(
            model, positions, speeds, heading, present
        )
        fast = encode(settings, positions, speeds, heading, RouteBatch.of(scene.routes), present)
        np.testing.assert_array_equal(fast, features)
        out = model.predict_from_history(positions, speeds, heading, present)
        for got, expected in zip(out.predictions, predictions):
            assert type(got) is Prediction
            np.testing.assert_array_equal(got.means, expected.means)
            np.testing.assert_array_equal(got.covariances, expected.covariances)
            np.testing.assert_array_equal(got.weights, expected.weights)
        np.testing.assert_array_equal(out.mode_weights, weights)
        np.testing.assert_array_equal(out.all_mode_means, world_means)
        np.testing.assert_array_equal(out.all_mode_covariances, covariances)
        compared += int(present.sum())
    assert compared > 100


def test_the_closed_loop_step_with_its_memory_equals_the_per_vehicle_one(recorded_scene):
    """``predict`` (the remembered second of joint states, absent vehicles far away) step after step."""
    scene = recorded_scene
    model = LearnedRoadPredictor(scene.routes, 20, scene.dt_s)
    length = model.network.settings.history_steps + 1
    remembered = []
    for step in range(min(scene.num_steps, 120)):
        joint = scene.joint_state(step)
        out = model.predict(joint)
        # The same history, built the way predict documents it, then padded and encoded per vehicle.
        remembered = [*remembered[-(length - 1) :], joint]
        history = np.stack(remembered, axis=1)
        known = history.shape[1]
        positions, speeds, headings = (
            np.zeros((len(joint), length, 2)),
            np.zeros((len(joint), length)),
            np.zeros((len(joint), length)),
        )
        positions[:, -known:], speeds[:, -known:], headings[:, -known:] = (
            history[..., :2],
            history[..., 3],
            history[..., 2],
        )
        valid = np.zeros((len(joint), length), dtype=bool)
        near = np.linalg.norm(history[..., :2] - joint[:, None, :2], axis=-1) <= 200.0
        valid[:, -known:] = np.cumprod(near[:, ::-1], axis=1)[:, ::-1].astype(bool)
        positions, speeds = _reference_pad_history(positions, speeds, headings, valid)
        _, predictions, _, _, _ = _reference_predict(model, positions, speeds, joint[:, 2])
        for got, expected in zip(out.predictions, predictions):
            np.testing.assert_array_equal(got.means, expected.means)
            np.testing.assert_array_equal(got.covariances, expected.covariances)


@pytest.mark.parametrize("seed", range(5))
def test_batched_features_equal_the_per_vehicle_ones_on_random_inputs(seed):
    """Any states, absent vehicles, fewer vehicles than neighbour slots, points past the lanes' ends."""
    from pa_compare.prediction.learned import LearnedSettings

    rng = np.random.default_rng(seed)
    settings = LearnedSettings()
    count = [1, 3, 6, 9, 2][seed]
    routes = []
    for _ in range(count):  # bent lanes of different lengths and vertex counts
        size = int(rng.integers(2, 200))
        angles = np.cumsum(rng.normal(0.0, 0.05, size))
        steps = rng.uniform(0.2, 2.0, size)[:, None] * np.stack((np.cos(angles), np.sin(angles)), -1)
        routes.append(Polyline(rng.normal(0.0, 20.0, 2) + np.cumsum(steps, axis=0)))
    positions = rng.normal(0.0, 40.0, (count, settings.history_steps + 1, 2))
    speeds = rng.uniform(0.0, 15.0, (count, settings.history_steps + 1))
    headings = rng.uniform(-math.pi, math.pi, count)
    present = rng.random(count) > 0.3
    expected = _reference_encode(settings, positions, speeds, headings, routes, present)
    np.testing.assert_array_equal(encode(settings, positions, speeds, headings, routes, present), expected)
    valid = np.arange(settings.history_steps + 1)[None] >= rng.integers(0, settings.history_steps + 1, count)[:, None]
    many_headings = rng.uniform(-math.pi, math.pi, valid.shape)
    got = pad_history(positions, speeds, many_headings, valid)
    for a, b in zip(got, _reference_pad_history(positions, speeds, many_headings, valid)):
        np.testing.assert_array_equal(a, b)


def test_route_batch_projects_and_samples_as_each_polyline():
    rng = np.random.default_rng(11)
    routes = [Polyline(np.cumsum(rng.uniform(-1.0, 3.0, (size, 2)), axis=0)) for size in (2, 5, 300)]
    batch = RouteBatch.of(routes)
    points = np.concatenate((rng.normal(0.0, 100.0, (40, 2)), [[1e6, 1e6], [-3.0, 0.0]]))
    s, d = batch.project(points)
    arcs = rng.uniform(-50.0, 900.0, (len(routes), 16))
    sampled = batch.points_at(arcs)
    for r, route in enumerate(routes):
        expected_s, expected_d = route.project(points)
        np.testing.assert_array_equal(s[r], expected_s)  # the compiled projection: to the bit
        np.testing.assert_array_equal(d[r], expected_d)
        np.testing.assert_array_equal(sampled[r], route.pose_at(arcs[r])[0])
    with_nan = points.copy()
    with_nan[3] = np.nan  # numpy's projection for non-finite points, as Polyline.project gives
    s, _ = batch.project(with_nan)
    np.testing.assert_array_equal(s[2], routes[2].project(with_nan)[0])


def test_gaussians_are_prediction_gaussian_and_fail_as_it_does():
    rng = np.random.default_rng(2)
    means = rng.normal(0.0, 10.0, (4, 20, 2))
    factor = rng.normal(0.0, 1.0, (4, 20, 2, 2))
    covariances = factor @ np.swapaxes(factor, -1, -2) + 0.01 * np.eye(2)
    for got, mean, covariance in zip(gaussians(means, covariances), means, covariances):
        expected = Prediction.gaussian(mean, covariance)
        assert type(got) is Prediction
        for name in ("weights", "means", "covariances"):
            a, b = getattr(got, name), getattr(expected, name)
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype and a.flags.c_contiguous and not a.flags.writeable
    bad_cases = {
        "NaN mean": (lambda m, c: m.__setitem__((1, 3, 0), np.nan)),
        "not positive definite": (lambda m, c: c.__setitem__((2, 5), [[1.0, 2.0], [2.0, 1.0]])),
        "numerically singular": (lambda m, c: c.__setitem__((0, 0), [[1.0, 0.0], [0.0, 1e-13]])),
        "not symmetric": (lambda m, c: c.__setitem__((3, 1), [[1.0, 0.5], [0.0, 1.0]])),
    }
    for case, spoil in bad_cases.items():
        m, c = means.copy(), covariances.copy()
        spoil(m, c)
        with pytest.raises(ValueError) as expected:
            for mean, covariance in zip(m, c):
                Prediction.gaussian(mean, covariance)
        with pytest.raises(ValueError) as got:
            gaussians(m, c)
        assert str(got.value) == str(expected.value), case
    # Near the constructor's limit the constructor decides (condition 5e11 < 1e12: accepted by both).
    m, c = means.copy(), covariances.copy()
    c[0, 0] = [[1.0, 0.0], [0.0, 2e-12]]
    np.testing.assert_array_equal(gaussians(m, c)[0].covariances, Prediction.gaussian(m[0], c[0]).covariances)
