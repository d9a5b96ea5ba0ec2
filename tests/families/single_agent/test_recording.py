"""Tests of ``pa_compare.recording``: what goes into the ``.rrd`` is what the episode log holds.

Recordings are read back with rerun's own reader (``rerun.chunk.RrdReader``) and checked with the
``rerun`` CLI (``rrd compare``, ``rrd verify``) next to the running interpreter.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rr_chunk
from rrd_reading import blueprint_columns, rerun_rrd, static_row, temporal_rows

from pa_compare.core.naming import variant_path
from pa_compare.core.types import EpisodeLog  # noqa: E402
from pa_compare.families.single_agent import metrics  # noqa: E402
from pa_compare.families.single_agent.closed_loop import simulate_single_agent  # noqa: E402
from pa_compare.families.single_agent.recorder import EpisodeRecorder  # noqa: E402
from pa_compare.families.single_agent.scenario import SingleAgentScenario  # noqa: E402
from pa_compare.planning.registry import make_planner  # noqa: E402
from pa_compare.recording.drawing import covariance_ellipse_points, weight_colours  # noqa: E402
from pa_compare.recording.stream import RecordingConfig  # noqa: E402

LAMBDAS = (0.0, 10.0)
SCENE_ENTITIES = (
    "scene/world",
    "scene/world/goals",
    "scene/world/executed",
    "scene/world/position",
    "scene/world/heading",
    "scene/world/plan",
    "scene/world/rollouts",
    "scene/world/prediction/A/mean",
    "scene/world/prediction/A/ellipses",
    "scene/world/prediction/B/mean",
    "scene/world/prediction/B/ellipses",
    "belief/A",
    "belief/B",
    "metrics/speed_mps",
    "metrics/abs_omega_radps",
    "metrics/distance_to_true_goal_m",
    "metrics/plan_cost",
    "metrics/plan_change_m2",
    "summary",
)


# --- fixtures: short real episodes -----------------------------------------------------------


def _episode(predictability_weight: float, seed: int) -> EpisodeLog:
    scenario = SingleAgentScenario(max_time_s=3.0)
    options = {**scenario.planner_options["mppi"], "num_samples": 64}
    planner = make_planner("mppi", scenario.planner_spec(predictability_weight, seed), **options)
    return simulate_single_agent(scenario, planner)


def _metrics(log: EpisodeLog) -> dict[str, float]:
    return {
        "path_length_m": metrics.path_length_m(log),
        "planning_effort_aligned": metrics.planning_effort_aligned(log),
        "final_belief_true_goal": metrics.final_belief_true_goal(log),
    }


@pytest.fixture(scope="module")
def episodes() -> dict[str, EpisodeLog]:
    return {variant_path("mppi", value): _episode(value, seed=0) for value in LAMBDAS}


def _record(path: Path, episodes: dict[str, EpisodeLog], config: RecordingConfig | None = None) -> Path:
    recorder = EpisodeRecorder("single-agent", config)
    for variant, log in episodes.items():
        recorder.log_single_agent_episode(variant, log, _metrics(log))
    return recorder.save(path)


@pytest.fixture(scope="module")
def recording(tmp_path_factory, episodes) -> Path:
    return _record(tmp_path_factory.mktemp("rrd") / "single_agent.rrd", episodes)


@pytest.fixture(scope="module")
def chunks(recording) -> list:
    return rr_chunk.RrdReader(recording).stream().to_chunks()


# --- names and pure helpers ------------------------------------------------------------------


def test_variant_path_spells_numbers_without_dots_or_signs():
    assert variant_path("mppi", 2.5) == "mppi/lambda_2p5"
    assert variant_path("mppi", 10.0) == "mppi/lambda_10"
    assert variant_path("mppi", 0) == "mppi/lambda_0"
    assert variant_path("casadi_mpc", -0.25) == "casadi_mpc/lambda_m0p25"
    with pytest.raises(ValueError, match="finite"):
        variant_path("mppi", float("nan"))
    with pytest.raises(ValueError, match="entity-safe"):
        variant_path("my planner", 1.0)


def test_covariance_ellipse_points_lie_on_the_n_sigma_contour():
    rng = np.random.default_rng(3)
    angles = rng.uniform(0.0, np.pi, size=5)
    rotations = np.stack([[[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]] for a in angles])
    variances = rng.uniform(0.05, 2.0, size=(5, 2))
    covariances = rotations @ (variances[:, :, None] * np.transpose(rotations, (0, 2, 1)))
    means = rng.normal(size=(5, 2))
    points = covariance_ellipse_points(means, covariances, n_sigma=2.0, num_points=32)

    assert points.shape == (5, 33, 2) and points.dtype == np.float32
    np.testing.assert_array_equal(points[:, 0], points[:, -1])  # closed strip
    offsets = points.astype(float) - means[:, None, :]
    mahalanobis = np.einsum("eni,eij,enj->en", offsets, np.linalg.inv(covariances), offsets)
    np.testing.assert_allclose(mahalanobis, 4.0, rtol=1e-5)
    # The contour reaches the semi-axes 2 sqrt(l) exactly (angles 0, pi/2, ... are vertices).
    distances = np.linalg.norm(offsets, axis=-1)
    np.testing.assert_allclose(distances.max(axis=1), 2.0 * np.sqrt(variances.max(axis=1)), rtol=1e-5)
    np.testing.assert_allclose(distances.min(axis=1), 2.0 * np.sqrt(variances.min(axis=1)), rtol=1e-5)


def test_weight_colours_rank_rollouts_on_the_ramp():
    colours = weight_colours(np.array([0.0, 0.1, 0.5, 2.0]))
    assert colours.shape == (4, 4) and colours.dtype == np.uint8
    np.testing.assert_array_equal(colours[-1], [253, 231, 37, 255])  # the best is viridis yellow
    np.testing.assert_array_equal(colours[0], [68, 1, 84, 60])  # zero weight: dark and faint
    assert np.all(np.diff(colours[:, 3].astype(int)) > 0)  # opacity grows with weight
    assert weight_colours(np.zeros(3)).shape == (3, 4)


# --- what the file holds ---------------------------------------------------------------------


def test_every_variant_has_its_entities(chunks, episodes):
    paths = {chunk.entity_path for chunk in chunks}
    for variant in episodes:
        missing = [entity for entity in SCENE_ENTITIES if f"/{variant}/{entity}" not in paths]
        assert not missing, f"{variant}: missing {missing}"


def test_belief_series_equal_the_log(chunks, episodes):
    for variant, log in episodes.items():
        for index, name in enumerate(log.goal_names):
            rows = temporal_rows(chunks, f"{variant}/belief/{name}")
            assert rows["step"] == list(range(log.num_steps + 1))
            values = np.array([row[0] for row in rows["Scalars:scalars"]])
            np.testing.assert_allclose(values, log.beliefs[:, index], rtol=1e-6, atol=1e-7)


def test_step_metrics_equal_the_log(chunks, episodes):
    for variant, log in episodes.items():
        speed = temporal_rows(chunks, f"{variant}/metrics/speed_mps")
        assert speed["step"] == list(range(log.num_steps))
        np.testing.assert_allclose([v[0] for v in speed["Scalars:scalars"]], log.controls[:, 0], rtol=1e-6)
        change = temporal_rows(chunks, f"{variant}/metrics/plan_change_m2")
        assert change["step"] == list(range(1, log.num_steps))
        assert np.mean([v[0] for v in change["Scalars:scalars"]]) == pytest.approx(
            metrics.planning_effort_aligned(log), rel=1e-6
        )
        distance = temporal_rows(chunks, f"{variant}/metrics/distance_to_true_goal_m")
        goal = log.goals[log.true_goal_index]
        assert distance["Scalars:scalars"][-1][0] == pytest.approx(np.linalg.norm(log.states[-1, :2] - goal))


def test_positions_and_plans_follow_the_log(chunks, episodes):
    for variant, log in episodes.items():
        position = temporal_rows(chunks, f"{variant}/scene/world/position")
        executed = temporal_rows(chunks, f"{variant}/scene/world/executed")
        plan = temporal_rows(chunks, f"{variant}/scene/world/plan")
        # Plans exist for the T planning steps; states also for the final step T.
        assert plan["step"] == list(range(log.num_steps))
        assert position["step"] == list(range(log.num_steps + 1))
        np.testing.assert_allclose(position["Points2D:positions"][-1][0], log.states[-1, :2], rtol=1e-6)
        final_path = np.array(executed["LineStrips2D:strips"][-1][0])
        np.testing.assert_allclose(final_path, log.states[:, :2], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(
            np.array(plan["LineStrips2D:strips"][3][0]), log.plan_states[3, :, :2], rtol=1e-6, atol=1e-6
        )
        # sim_time is step * dt_s on every row.
        times_s = [t.total_seconds() for t in position["sim_time"]]
        np.testing.assert_allclose(times_s, log.times_s, atol=1e-9)


def test_rollouts_are_the_heaviest_and_capped(tmp_path, episodes):
    variant, log = next(iter(episodes.items()))
    path = _record(tmp_path / "few.rrd", {variant: log}, RecordingConfig(max_rollouts=5))
    rows = temporal_rows(rr_chunk.RrdReader(path).stream().to_chunks(), f"{variant}/scene/world/rollouts")
    assert rows["step"] == list(range(log.num_steps))
    for step in (0, log.num_steps - 1):
        strips = np.array(rows["LineStrips2D:strips"][step])
        assert strips.shape == (5, log.plan_states.shape[1], 2)
        heaviest = np.argsort(-log.rollout_weights[step], kind="stable")[:5][::-1]  # best drawn last
        np.testing.assert_allclose(strips, log.rollouts[step, heaviest, :, :2], rtol=1e-6)


def test_goals_are_static_labelled_and_the_true_goal_stands_out(chunks, episodes):
    for variant, log in episodes.items():
        goals = static_row(chunks, f"{variant}/scene/world/goals")
        np.testing.assert_allclose(goals["Points2D:positions"], log.goals)
        assert goals["Points2D:labels"] == ["A", "B (true goal)"]
        radii = goals["Points2D:radii"]
        assert radii[log.true_goal_index] > max(r for i, r in enumerate(radii) if i != log.true_goal_index)


def test_world_is_flipped_to_y_up(chunks, episodes):
    for variant in episodes:
        transform = static_row(chunks, f"{variant}/scene/world")
        np.testing.assert_allclose(transform["Transform3D:scale"], [[1.0, -1.0, 1.0]])


def test_summary_lists_the_final_metrics(chunks, episodes):
    for variant, log in episodes.items():
        text = static_row(chunks, f"{variant}/summary")["TextDocument:text"][0]
        for name, value in _metrics(log).items():
            assert f"| {name} | {value:.6g} |" in text


def test_no_wall_clock_data(chunks):
    for chunk in chunks:
        assert not {"log_time", "log_tick"} & set(chunk.timeline_names), chunk.entity_path
    properties = [c.to_record_batch().schema.names for c in chunks if c.entity_path == "/__properties"]
    assert all("RecordingInfo:start_time" not in names for names in properties)


def test_blueprint_has_one_2d_view_per_variant_in_one_top_container(recording, episodes):
    wanted = (
        "ViewBlueprint:class_identifier",
        "ViewBlueprint:space_origin",
        "ViewportBlueprint:root_container",
    )
    columns = blueprint_columns(recording, wanted)
    views = list(zip(columns["ViewBlueprint:class_identifier"], columns["ViewBlueprint:space_origin"]))
    origins_2d = sorted(origin[0] for kind, origin in views if kind == ["2D"])
    assert origins_2d == sorted(f"/{variant}/scene" for variant in episodes)
    assert len(columns["ViewportBlueprint:root_container"]) == 1


# --- recorder contract -----------------------------------------------------------------------


def test_duplicate_variant_and_logging_after_save_are_errors(tmp_path, episodes):
    variant, log = next(iter(episodes.items()))
    recorder = EpisodeRecorder("single-agent")
    recorder.log_single_agent_episode(variant, log, {})
    with pytest.raises(ValueError, match="already"):
        recorder.log_single_agent_episode(variant, log, {})
    with pytest.raises(ValueError, match="entity-safe"):
        recorder.log_single_agent_episode("mppi/lambda=2.5", log, {})
    recorder.save(tmp_path / "one.rrd")
    with pytest.raises(RuntimeError, match="already saved"):
        recorder.log_single_agent_episode(variant_path("mppi", 99.0), log, {})


# --- the rerun CLI: verify and determinism ---------------------------------------------------


def test_rrd_verify_accepts_the_file(recording):
    result = rerun_rrd("verify", recording)
    assert result.returncode == 0, result.stderr


def test_same_episodes_give_equal_recordings(tmp_path, recording, episodes):
    again = _record(tmp_path / "again.rrd", episodes)
    result = rerun_rrd("compare", recording, again)
    assert result.returncode == 0, result.stderr[-2000:]


def test_a_different_episode_gives_a_different_recording(tmp_path, episodes):
    other = dict(episodes)
    last = list(other)[-1]
    other[last] = _episode(LAMBDAS[-1], seed=1)
    assert not np.allclose(other[last].states[-1], episodes[last].states[-1])
    result = rerun_rrd("compare", _record(tmp_path / "base.rrd", episodes), _record(tmp_path / "other.rrd", other))
    assert result.returncode != 0


def test_recording_does_not_depend_on_logging_speed(tmp_path, monkeypatch, episodes):
    """Chunk boundaries must come from the data: a slow run gives the same recording.

    Rerun's default batcher also cuts chunks on a 200 ms wall-clock tick; slowing every log call
    makes one variant take longer than a tick, so a time-based cut would show up as a different
    chunk count in ``rrd compare``.
    """
    import time

    import rerun as rr

    variant, log = next(iter(episodes.items()))
    fast = _record(tmp_path / "fast.rrd", {variant: log})
    original_log = rr.RecordingStream.log

    def slow_log(self, *args, **kwargs):
        time.sleep(0.003)
        return original_log(self, *args, **kwargs)

    monkeypatch.setattr(rr.RecordingStream, "log", slow_log)
    slow = _record(tmp_path / "slow.rrd", {variant: log})
    result = rerun_rrd("compare", fast, slow)
    assert result.returncode == 0, result.stderr[-2000:]
