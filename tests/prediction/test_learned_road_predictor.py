"""The learned road predictor: training recovers a known mixture, its NLL falls, the shipped model beats
constant velocity on held-out scenes, the predictor contract, and bad weights / data files.

Oracles: a synthetic two-mode mixture with known means, weights and standard deviations; the
constant-velocity model's own errors on the same held-out scenes (the numbers in the shipped
metadata); the closed form of a moment-matched mixture.
"""

import json

import numpy as np
import pytest

from pa_compare.core.roads import Polyline
from pa_compare.costs.road import ReferencePath
from pa_compare.prediction.learned import (
    DEFAULT_WEIGHTS,
    WEIGHTS_FORMAT,
    LearnedPredictorError,
    LearnedRoadPredictor,
    LearnedSettings,
    RoadMLP,
    load_weights,
    moment_match,
)
from pa_compare.prediction.learned_data import (
    SCENES_FORMAT,
    Samples,
    Scene,
    constant_velocity_modes,
    evaluate,
    learned_modes,
    load_scenes,
    make_samples,
    save_scenes,
)
from pa_compare.prediction.learned_train import TrainConfig
from pa_compare.prediction.road import (
    ConstantVelocityRoadPredictor,
    RoadPredictorConfig,
    RuleBasedRoadPredictor,
    build_road_predictor,
)


def train(*args, **kwargs):
    """``learned_train.train`` (torch: in the dev extra, so on the README's install it is always there)."""
    from pa_compare.prediction.learned_train import train as train_with_torch

    return train_with_torch(*args, **kwargs)


SMALL = LearnedSettings(hidden=(32,), modes=2, horizon_steps=5, neighbours=1, lane_arcs_m=(0.0, 5.0))


def straight(length_m: float = 400.0, y: float = 0.0) -> Polyline:
    return Polyline(np.array([[-50.0, y], [length_m, y]]))


def mixture_samples(count: int, seed: int) -> tuple[Samples, dict]:
    """Vehicles at rest whose future is one of two known Gaussians: left (weight 0.3) or right (0.7) of straight."""
    rng = np.random.default_rng(seed)
    truth = {"weights": np.array([0.3, 0.7]), "offsets": np.array([[2.0, 1.5], [2.0, -1.5]]), "std": 0.2}
    times = np.arange(1, SMALL.horizon_steps + 1) / SMALL.horizon_steps
    mode = rng.random(count) < truth["weights"][0]
    end = np.where(mode[:, None], truth["offsets"][0], truth["offsets"][1])
    targets = times[None, :, None] * end[:, None] + truth["std"] * rng.standard_normal((count, SMALL.horizon_steps, 2))
    features = np.zeros((count, SMALL.feature_count))  # uninformative: the network fits the mixture itself
    return Samples(features, targets, np.zeros(count), np.zeros(count, dtype=int)), truth


def test_the_network_recovers_a_known_mixture_on_synthetic_data():
    samples, truth = mixture_samples(3000, 0)
    result = train(samples, TrainConfig(epochs=30, batch_size=200, learning_rate=1e-2, settings=SMALL))
    network = result.network
    weights, means, chol = network.predict_frame(np.zeros((1, SMALL.feature_count)), np.zeros(1))
    order = np.argsort(-means[0, :, -1, 1])  # left mode first
    np.testing.assert_allclose(weights[0, order], truth["weights"], atol=0.05)
    np.testing.assert_allclose(means[0, order, -1], truth["offsets"], atol=0.15)
    stds = np.sqrt(np.einsum("mij,mij->mi", chol[0, :, -1], chol[0, :, -1]))  # row norms of L: the stds
    np.testing.assert_allclose(stds, truth["std"], atol=0.06)


def test_the_nll_falls_in_training():
    samples, _ = mixture_samples(1000, 1)
    result = train(samples, TrainConfig(epochs=6, batch_size=100, settings=SMALL))
    assert result.train_loss[-1] < result.train_loss[0] - 0.5
    assert result.validation_loss[-1] < result.validation_loss[0] - 0.5


def test_numpy_inference_matches_the_torch_model_it_was_exported_from(tmp_path):
    samples, _ = mixture_samples(400, 2)
    result = train(samples, TrainConfig(epochs=1, settings=SMALL))
    path = result.network.save(tmp_path / "w.npz", {"data_version": "test"})
    loaded = load_weights(path)
    x = np.random.default_rng(3).standard_normal((7, SMALL.feature_count))
    np.testing.assert_allclose(loaded.forward(x), result.network.forward(x), atol=1e-5)
    assert json.loads(path.with_suffix(".json").read_text())["data_version"] == "test"


# ---------------------------------------------------------------------------------------------- shipped model


def test_shipped_weights_carry_their_data_version_settings_and_metrics():
    assert DEFAULT_WEIGHTS.stat().st_size <= 5 * 2**20
    network = load_weights()
    meta = network.metadata
    assert meta["format"] == WEIGHTS_FORMAT and meta["data_version"]
    assert LearnedSettings.from_json(meta["settings"]) == network.settings
    assert network.settings.horizon_steps == 20 and network.settings.dt_s == 0.1
    metrics = meta["held_out_metrics"]
    for key in ("minADE_m", "minFDE_m"):
        assert metrics["learned"][key] < metrics["constant_velocity"][key]


def scene_of_two(seed: int, steps: int = 60) -> Scene:
    """A follower behind a leader that brakes on a straight road (recorded, not from any model)."""
    rng = np.random.default_rng(seed)
    dt = 0.1
    speeds = np.empty((steps, 2))
    s = np.empty((steps, 2))
    v, pos = np.array([10.0, 9.0]), np.array([20.0, 0.0])
    brake_at = int(rng.integers(10, 30))
    for k in range(steps):
        accel = np.array([-3.0 if k >= brake_at else 0.0, 0.0])
        gap = pos[0] - pos[1]
        accel[1] = np.clip(0.5 * (gap - 8.0 - 1.0 * v[1]) + 0.8 * (v[0] - v[1]), -6.0, 2.0)
        v = np.maximum(v + accel * dt, 0.0)
        pos = pos + v * dt
        s[k], speeds[k] = pos, v
    positions = np.stack((s, np.zeros_like(s)), axis=-1)
    return Scene(
        f"brake-{seed}",
        "test",
        dt,
        positions,
        np.zeros((steps, 2)),
        speeds,
        np.ones((steps, 2), dtype=bool),
        (straight(), straight()),
        np.zeros(2, dtype=bool),
        np.full(2, 4.5),
    )


def test_a_trained_model_beats_constant_velocity_on_held_out_scenes():
    settings = LearnedSettings(hidden=(64, 64), horizon_steps=20)
    training = [scene_of_two(seed) for seed in range(12)]
    held_out = [scene_of_two(seed) for seed in range(100, 104)]
    result = train(make_samples(training, settings), TrainConfig(epochs=25, settings=settings))
    learned = evaluate(held_out, learned_modes(result.network, 20), 20)
    constant = evaluate(held_out, constant_velocity_modes(20), 20)
    assert learned["minADE_m"] < 0.8 * constant["minADE_m"]
    assert learned["minFDE_m"] < 0.8 * constant["minFDE_m"]


# ---------------------------------------------------------------------------------------------- contract


def joint_states(rng, count: int, steps: int) -> np.ndarray:
    """A few vehicles driving along parallel straight lanes."""
    start = np.column_stack((rng.uniform(0, 50, count), 3.5 * np.arange(count)))
    speed = rng.uniform(0, 12, count)
    out = np.zeros((steps, count, 5))
    for k in range(steps):
        out[k, :, 0] = start[:, 0] + speed * 0.1 * k
        out[k, :, 1] = start[:, 1]
        out[k, :, 3] = speed
    return out


@pytest.mark.parametrize("count", [1, 2, 4])
def test_the_predictor_contract_shapes_covariances_determinism(count):
    routes = [straight(y=3.5 * i) for i in range(count)]
    predictor = LearnedRoadPredictor(routes, 20, 0.1)
    states = joint_states(np.random.default_rng(count), count, 15)
    runs = []
    for _ in range(2):
        predictor.reset()
        runs.append([predictor.predict(state) for state in states])
    for first, second in zip(*runs):
        assert first.means.shape == (count, 20, 2) and first.covariances.shape == (count, 20, 2, 2)
        assert first.headings.shape == (count, 20) and first.go_weights.shape == (count,)
        assert first.mode_means.shape == (count, 2, 20, 2)
        assert first.all_mode_means.shape == (count, 3, 20, 2) and first.mode_weights.shape == (count, 3)
        np.testing.assert_allclose(first.mode_weights.sum(axis=1), 1.0)
        assert np.all(np.linalg.eigvalsh(first.covariances) > 0)
        assert np.all(np.linalg.eigvalsh(first.all_mode_covariances) > 0)
        np.testing.assert_array_equal(first.means, second.means)  # deterministic after reset
        np.testing.assert_array_equal(first.covariances, second.covariances)
        mean, cov = moment_match(first.mode_weights, first.all_mode_means, first.all_mode_covariances)
        np.testing.assert_allclose(first.means, mean)
        np.testing.assert_allclose(first.covariances, cov, atol=1e-12)
        assert len(first.predictions) == count and first.predictions[0].means.shape == (20, 1, 2)


def test_a_shorter_horizon_is_the_prefix_and_other_time_steps_are_refused():
    routes = [straight(), straight(y=3.5)]
    state = joint_states(np.random.default_rng(0), 2, 1)[0]
    full = LearnedRoadPredictor(routes, 20, 0.1).predict(state)
    short = LearnedRoadPredictor(routes, 8, 0.1).predict(state)
    np.testing.assert_allclose(short.all_mode_means, full.all_mode_means[:, :, :8])
    with pytest.raises(ValueError, match="dt_s"):
        LearnedRoadPredictor(routes, 20, 0.2)
    with pytest.raises(ValueError, match="horizon_steps"):
        LearnedRoadPredictor(routes, 25, 0.1)


def test_the_model_choice_builds_each_model():
    references = [ReferencePath(straight(y=3.5 * i), np.full(2, 2.0), np.full(2, 2.0), 0.5) for i in range(2)]
    kinds = {
        "rule_based": RuleBasedRoadPredictor,
        "learned": LearnedRoadPredictor,
        "constant_velocity": ConstantVelocityRoadPredictor,
    }
    state = joint_states(np.random.default_rng(0), 2, 1)[0]
    for model, kind in kinds.items():
        predictor = build_road_predictor(references, [True, False], 4.5, 20, 0.1, RoadPredictorConfig(model=model))
        assert isinstance(predictor, kind)
        out = predictor.predict(state)
        assert out.means.shape == (2, 20, 2) and np.all(np.linalg.eigvalsh(out.covariances) > 0)
    with pytest.raises(ValueError, match="model: unknown road prediction model 'wale_net'; valid: rule_based"):
        RoadPredictorConfig(model="wale_net")


# ---------------------------------------------------------------------------------------------- bad files


def test_a_missing_or_corrupt_weights_file_names_the_file_and_the_expected_version(tmp_path):
    missing = tmp_path / "absent.npz"
    with pytest.raises(LearnedPredictorError, match=f"{missing}: weights file not found.*{WEIGHTS_FORMAT}"):
        load_weights(missing)
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"not a zip file")
    with pytest.raises(LearnedPredictorError, match=f"{corrupt}: corrupt weights file.*{WEIGHTS_FORMAT}"):
        load_weights(corrupt)
    other = tmp_path / "other.npz"
    np.savez(other, format=np.array("road-mlp-v0"))
    with pytest.raises(LearnedPredictorError, match=f"{other}: weights file of format 'road-mlp-v0', expected.*"):
        load_weights(other)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(DEFAULT_WEIGHTS.read_bytes()[:2000])
    with pytest.raises(LearnedPredictorError, match=f"{truncated}: corrupt weights file"):
        load_weights(truncated)
    with pytest.raises(LearnedPredictorError, match=str(missing)):
        build_road_predictor([], [], 4.5, 20, 0.1, RoadPredictorConfig(model="learned", weights=str(missing)))


def test_a_missing_or_corrupt_scene_file_names_the_file_and_the_expected_version(tmp_path):
    scenes = [scene_of_two(0, steps=30)]
    path = save_scenes(tmp_path / "scenes.npz", scenes, "test-v1")
    loaded, version = load_scenes(path)
    assert version == "test-v1" and np.array_equal(loaded[0].positions, scenes[0].positions)
    with pytest.raises(
        LearnedPredictorError, match=f"{tmp_path / 'none.npz'}: scene data file not found.*{SCENES_FORMAT}"
    ):
        load_scenes(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(path.read_bytes()[:100])
    with pytest.raises(LearnedPredictorError, match=f"{bad}: corrupt scene data file.*{SCENES_FORMAT}"):
        load_scenes(bad)


def test_a_corrupt_commonroad_scene_names_the_file(tmp_path):
    from pa_compare.prediction.learned_data import read_commonroad_folder

    bad = tmp_path / "scene_000.xml"
    bad.write_text("<commonRoad><broken")
    with pytest.raises(LearnedPredictorError, match=f"{bad}: cannot read it as a CommonRoad 2020a scene"):
        read_commonroad_folder(tmp_path)
    with pytest.raises(LearnedPredictorError, match="no such scene folder"):
        read_commonroad_folder(tmp_path / "absent")


def test_network_of_settings_round_trips(tmp_path):
    settings = LearnedSettings(hidden=(8,), modes=2, horizon_steps=3, neighbours=1, lane_arcs_m=(0.0,))
    rng = np.random.default_rng(0)
    sizes = [settings.feature_count, 8, settings.output_count]
    layers = tuple((rng.standard_normal((a, b)), rng.standard_normal(b)) for a, b in zip(sizes[:-1], sizes[1:]))
    network = RoadMLP(settings, layers, np.zeros(sizes[0]), np.ones(sizes[0]))
    loaded = load_weights(network.save(tmp_path / "n.npz"))
    assert loaded.settings == settings
    x = rng.standard_normal((3, sizes[0]))
    np.testing.assert_allclose(loaded.forward(x), network.forward(x), rtol=1e-5, atol=1e-4)


def test_covariances_stay_well_conditioned_far_outside_the_training_data():
    routes = [straight(), straight(y=3.5)]
    predictor = LearnedRoadPredictor(routes, 20, 0.1)
    state = np.array([[1.0e4, 1.0e4, 2.0, 60.0, 0.0], [-3.0e3, 5.0, -1.0, 0.0, 0.0]])
    out = predictor.predict(state)
    eigenvalues = np.linalg.eigvalsh(out.all_mode_covariances)
    assert np.all(eigenvalues > 0) and np.all(eigenvalues[..., 1] / eigenvalues[..., 0] < 1e12)
