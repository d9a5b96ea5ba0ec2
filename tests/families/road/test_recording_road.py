"""Road recordings: what goes into the ``.rrd`` is what the ``RoadEpisodeLog`` holds (read back with rerun).

Two short real t-junction episodes (1.5 s, few MPPI samples) are recorded side by side; the file is
read back with ``rerun.chunk.RrdReader`` and checked against the log and against closed forms:
box corners from the state (edge lengths, centre, heading), ellipse axes from the covariance's
eigenvalues and the ellipse's second moment, accelerations and yaw rates from state differences.
"""

from __future__ import annotations

import pickle
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rr_chunk
from rrd_reading import blueprint_columns, rerun_rrd, rrd_contents, static_row, temporal_rows

from pa_compare.core.naming import run_recording_path  # noqa: E402
from pa_compare.core.roads import Polyline  # noqa: E402
from pa_compare.costs.road import Footprint  # noqa: E402
from pa_compare.experiment.runner import variant_entity  # noqa: E402
from pa_compare.experiment.sweep import Run  # noqa: E402
from pa_compare.families.road.episode import (
    record_road_log,
    record_road_logs,
    record_road_run,
    recorded_road_metrics,
    run_road_episode,
)  # noqa: E402
from pa_compare.families.road.experiment import run_road_experiment  # noqa: E402
from pa_compare.families.road.figure import road_figure  # noqa: E402
from pa_compare.families.road.metrics import ROAD_WALL_CLOCK_METRICS  # noqa: E402
from pa_compare.families.road.recorder import ROAD_SERIES, RoadRecorder, RoadRecordingConfig, road_view_bounds  # noqa: E402
from pa_compare.families.road.scenario import make_road_scenario  # noqa: E402
from pa_compare.recording.drawing import footprint_fill_strips, vehicle_colours  # noqa: E402

SCENARIO = "t-junction"
LAMBDAS = (0.0, 2.5)
ELLIPSE_SIGMA = 2.0


def _short_scenario():
    base = make_road_scenario(SCENARIO)
    options = {"mppi": {**base.planner_options["mppi"], "num_samples": 64, "warmup_iterations": 2}}
    return make_road_scenario(SCENARIO, max_time_s=1.5, planner_options=options)


def _episode(predictability_weight: float, seed: int = 0):
    run = Run(SCENARIO, "mppi", predictability_weight, seed, 0)
    metrics, log = run_road_episode(run, {SCENARIO: _short_scenario()})
    return run, metrics, log


@pytest.fixture(scope="module")
def episodes() -> dict[str, tuple]:
    """variant -> (run, metrics, log)."""
    out = {}
    for value in LAMBDAS:
        run, metrics, log = _episode(value)
        out[variant_entity(run)] = (run, metrics, log)
    return out


def _record(path: Path, episodes: dict[str, tuple], config: RoadRecordingConfig | None = None) -> Path:
    recorder = RoadRecorder("road-test", config)
    for variant, (_, metrics, log) in episodes.items():
        recorder.log_road_episode(variant, log, recorded_road_metrics(metrics))
    return recorder.save(path)


@pytest.fixture(scope="module")
def recording(tmp_path_factory, episodes) -> Path:
    return _record(tmp_path_factory.mktemp("rrd") / "road.rrd", episodes)


@pytest.fixture(scope="module")
def chunks(recording) -> list:
    return rr_chunk.RrdReader(recording).stream().to_chunks()


# --- pure helpers ------------------------------------------------------------------------------


def test_vehicle_colours_keep_the_hue_and_shade_per_variant():
    base = vehicle_colours(3)
    assert base.shape == (3, 3) and base.dtype == np.uint8
    assert len({tuple(c) for c in base}) == 3
    lighter, darker = vehicle_colours(3, 1), vehicle_colours(3, 2)
    assert np.all(lighter.astype(int) >= base) and np.all(lighter.astype(int).sum(1) > base.astype(int).sum(1))
    assert np.all(darker.astype(int) <= base) and np.all(darker.astype(int).sum(1) < base.astype(int).sum(1))


def test_fill_strip_spans_the_box_between_its_round_caps():
    states = np.array([[1.0, -2.0, 0.7, 3.0, 0.1], [0.0, 0.0, -2.5, 0.0, 0.0]])
    strips, radius = footprint_fill_strips(states, length_m=4.5, width_m=1.8)
    assert radius == pytest.approx(0.9)
    heading = np.stack([np.cos(states[:, 2]), np.sin(states[:, 2])], axis=-1)
    # Caps of radius w/2 at both ends: the strip plus its caps is exactly the car's length.
    np.testing.assert_allclose(strips[:, 1] - strips[:, 0], (4.5 - 1.8) * heading, atol=1e-6)
    np.testing.assert_allclose(strips.mean(axis=1), states[:, :2], atol=1e-6)


def test_view_frames_every_start_goal_and_conflict(episodes):
    _, _, log = next(iter(episodes.values()))
    (x0, x1), (y0, y1) = road_view_bounds(log)
    goals = [Polyline(p).pose_at(np.array(s))[0] for p, s in zip(log.reference_paths, log.goal_progress_m)]
    conflicts = [Polyline(log.reference_paths[a]).pose_at(np.array(sa))[0] for a, _, sa, _ in log.conflicts]
    assert conflicts, "the t-junction has a conflict point"
    for x, y in [*log.states[0, :, :2], *goals, *conflicts]:
        assert x0 < x < x1 and y0 < y < y1


# --- what the file holds -----------------------------------------------------------------------


def test_every_vehicle_has_its_entities(chunks, episodes):
    paths = {chunk.entity_path for chunk in chunks}
    for variant, (_, _, log) in episodes.items():
        world = f"/{variant}/scene/world"
        expected = [
            f"{world}",
            f"{world}/road/boundaries",
            f"{world}/road/centre_lines",
            f"{world}/road/conflicts",
            f"/{variant}/summary",
        ]
        for name in log.vehicle_names:
            expected += [
                f"{world}/vehicles/{name}/{part}"
                for part in ("reference", "goal", "footprint", "body", "heading", "executed", "plan", "rollouts")
            ]
            expected += [f"{world}/prediction/{name}/{part}" for part in ("mean", "ellipses", "go", "yield")]
            expected += [f"/{variant}/metrics/{series}/{name}" for series in ROAD_SERIES]
        missing = [path for path in expected if path not in paths]
        assert not missing, f"{variant}: missing {missing}"


def test_lanes_and_reference_paths_are_static_and_logged_once(chunks, episodes):
    for variant, (_, _, log) in episodes.items():
        world = f"{variant}/scene/world"
        lanes = log.network.lanes
        boundaries = static_row(chunks, f"{world}/road/boundaries")["LineStrips2D:strips"]
        assert len(boundaries) == 2 * len(lanes)
        for index, lane in enumerate(lanes):
            np.testing.assert_allclose(boundaries[2 * index], lane.left, rtol=1e-6)
            np.testing.assert_allclose(boundaries[2 * index + 1], lane.right, rtol=1e-6)
        centres = static_row(chunks, f"{world}/road/centre_lines")
        for lane, strip in zip(lanes, centres["LineStrips2D:strips"], strict=True):
            np.testing.assert_allclose(strip, 0.5 * (lane.left + lane.right), rtol=1e-6, atol=1e-6)
        assert centres["LineStrips2D:labels"] == [f"lane {lane.lane_id}" for lane in lanes]
        for vehicle, name in enumerate(log.vehicle_names):
            reference = static_row(chunks, f"{world}/vehicles/{name}/reference")["LineStrips2D:strips"]
            np.testing.assert_allclose(reference[0], log.reference_paths[vehicle], rtol=1e-6, atol=1e-5)
            goal = np.array(static_row(chunks, f"{world}/vehicles/{name}/goal")["Points2D:positions"][0])
            s, d = Polyline(log.reference_paths[vehicle]).project(goal)
            assert s == pytest.approx(log.goal_progress_m[vehicle], abs=1e-4) and d == pytest.approx(0.0, abs=1e-4)
        # Each conflict point lies on both vehicles' paths, at the arc lengths the log gives.
        conflicts = static_row(chunks, f"{world}/road/conflicts")["Points2D:positions"]
        for point, (first, second, first_s, second_s) in zip(conflicts, log.conflicts, strict=True):
            for vehicle, arc in ((first, first_s), (second, second_s)):
                s, d = Polyline(log.reference_paths[vehicle]).project(np.array(point))
                assert s == pytest.approx(arc, abs=0.5) and abs(d) < 0.5
        transform = static_row(chunks, world)
        np.testing.assert_allclose(transform["Transform3D:scale"], [[1.0, -1.0, 1.0]])


def test_footprints_are_the_boxes_of_the_logged_states(chunks, episodes):
    for variant, (_, _, log) in episodes.items():
        footprint = Footprint(log.vehicle_length_m, log.vehicle_width_m)
        for vehicle, name in enumerate(log.vehicle_names):
            rows = temporal_rows(chunks, f"{variant}/scene/world/vehicles/{name}/footprint")
            assert rows["step"] == list(range(log.num_steps + 1))
            outlines = np.array([strips[0] for strips in rows["LineStrips2D:strips"]])  # (T + 1, 5, 2)
            states = log.states[:, vehicle]
            corners = footprint.corners(states[:, :2], states[:, 2])
            np.testing.assert_allclose(outlines[:, :4], corners, atol=1e-5)
            np.testing.assert_array_equal(outlines[:, 4], outlines[:, 0])  # closed
            # Independently of Footprint.corners: a length x width rectangle centred on the state,
            # its rear-right -> front-right edge along the heading.
            edges = np.linalg.norm(np.diff(outlines, axis=1), axis=-1)
            np.testing.assert_allclose(
                edges, np.tile([log.vehicle_length_m, log.vehicle_width_m], 2)[None].repeat(len(states), 0), atol=1e-5
            )
            np.testing.assert_allclose(outlines[:, :4].mean(axis=1), states[:, :2], atol=1e-5)
            side = outlines[:, 1] - outlines[:, 0]
            np.testing.assert_allclose(
                np.arctan2(side[:, 1], side[:, 0]), np.angle(np.exp(1j * states[:, 2])), atol=1e-5
            )
            assert static_row(chunks, f"{variant}/scene/world/vehicles/{name}/footprint", only=False)[
                "LineStrips2D:labels"
            ] == [name]
            # The fill: a strip through the body axis, as wide as the car, ending w/2 inside each bumper.
            body = f"{variant}/scene/world/vehicles/{name}/body"
            fill = np.array([strips[0] for strips in temporal_rows(chunks, body)["LineStrips2D:strips"]])
            half_width = log.vehicle_width_m / 2
            assert static_row(chunks, body, only=False)["LineStrips2D:radii"] == [pytest.approx(half_width)]
            np.testing.assert_allclose(fill.mean(axis=1), states[:, :2], atol=1e-5)
            np.testing.assert_allclose(
                np.linalg.norm(fill[:, 1] - fill[:, 0], axis=-1), log.vehicle_length_m - 2 * half_width, atol=1e-5
            )


def test_ellipses_have_the_axes_and_moments_of_the_prediction_covariance(chunks, episodes):
    every = RoadRecordingConfig().ellipse_every_steps
    for variant, (_, _, log) in episodes.items():
        horizon = log.prediction_means.shape[2]
        rows_k = np.arange(every - 1, horizon, every)
        for vehicle, name in enumerate(log.vehicle_names):
            rows = temporal_rows(chunks, f"{variant}/scene/world/prediction/{name}/ellipses")
            assert rows["step"] == list(range(log.num_steps))
            for step in (0, log.num_steps // 2, log.num_steps - 1):
                strips = np.array(rows["LineStrips2D:strips"][step], dtype=float)  # (E, P + 1, 2)
                assert strips.shape[0] == rows_k.size
                means = log.prediction_means[step, vehicle, rows_k]
                covariances = log.prediction_covariances[step, vehicle, rows_k]
                points = strips[:, :-1]  # the closing vertex repeats the first
                offsets = points - means[:, None]
                eigenvalues = np.linalg.eigvalsh(covariances)  # (E, 2), ascending
                distances = np.linalg.norm(offsets, axis=-1)
                # Vertices at angles 0, pi/2, pi, 3pi/2 lie on the semi-axes n sqrt(eigenvalue).
                np.testing.assert_allclose(distances.max(axis=1), ELLIPSE_SIGMA * np.sqrt(eigenvalues[:, 1]), rtol=1e-4)
                np.testing.assert_allclose(distances.min(axis=1), ELLIPSE_SIGMA * np.sqrt(eigenvalues[:, 0]), rtol=1e-4)
                # Equally spaced angles: the points' mean is the centre and their second moment
                # is n^2 / 2 * covariance, orientation included.
                np.testing.assert_allclose(points.mean(axis=1), means, atol=1e-4)
                moments = np.einsum("epi,epj->eij", offsets, offsets) / points.shape[1]
                np.testing.assert_allclose(moments, ELLIPSE_SIGMA**2 / 2 * covariances, rtol=1e-4, atol=1e-6)


def test_prediction_means_modes_and_plans_equal_the_log(chunks, episodes):
    for variant, (_, _, log) in episodes.items():
        world = f"{variant}/scene/world"
        for vehicle, name in enumerate(log.vehicle_names):
            mean = temporal_rows(chunks, f"{world}/prediction/{name}/mean")
            go = temporal_rows(chunks, f"{world}/prediction/{name}/go")
            yielding = temporal_rows(chunks, f"{world}/prediction/{name}/yield")
            plan = temporal_rows(chunks, f"{world}/vehicles/{name}/plan")
            for step in range(log.num_steps):
                np.testing.assert_allclose(
                    mean["LineStrips2D:strips"][step][0], log.prediction_means[step, vehicle], rtol=1e-6, atol=1e-5
                )
                np.testing.assert_allclose(
                    go["LineStrips2D:strips"][step][0], log.mode_means[step, vehicle, 0], rtol=1e-6, atol=1e-5
                )
                np.testing.assert_allclose(
                    yielding["LineStrips2D:strips"][step][0], log.mode_means[step, vehicle, 1], rtol=1e-6, atol=1e-5
                )
                np.testing.assert_allclose(
                    plan["LineStrips2D:strips"][step][0], log.plan_states[step, vehicle, :, :2], rtol=1e-6, atol=1e-5
                )
            # The more likely mode is drawn more opaque.
            for step in range(log.num_steps):
                go_alpha = go["LineStrips2D:colors"][step][0] & 0xFF
                yield_alpha = yielding["LineStrips2D:colors"][step][0] & 0xFF
                weight = log.go_weights[step, vehicle]
                if abs(weight - 0.5) > 0.05:
                    assert (go_alpha > yield_alpha) == (weight > 0.5)


def test_rollouts_are_the_heaviest_and_capped(tmp_path, episodes):
    variant, (_, metrics, log) = next(iter(episodes.items()))
    assert log.rollouts.shape[2] > 3
    path = _record(tmp_path / "few.rrd", {variant: (None, metrics, log)}, RoadRecordingConfig(max_rollouts=3))
    chunks = rr_chunk.RrdReader(path).stream().to_chunks()
    for vehicle, name in enumerate(log.vehicle_names):
        rows = temporal_rows(chunks, f"{variant}/scene/world/vehicles/{name}/rollouts")
        for step in (0, log.num_steps - 1):
            strips = np.array(rows["LineStrips2D:strips"][step])
            heaviest = np.argsort(-log.rollout_weights[step, vehicle], kind="stable")[:3][::-1]  # best drawn last
            np.testing.assert_allclose(strips, log.rollouts[step, vehicle, heaviest, :, :2], rtol=1e-6)


def test_series_equal_the_log_and_its_differences(chunks, episodes):
    for variant, (_, _, log) in episodes.items():
        dt = log.dt_s
        for vehicle, name in enumerate(log.vehicle_names):

            def series(metric):
                rows = temporal_rows(chunks, f"{variant}/metrics/{metric}/{name}")
                return rows["step"], np.array([value[0] for value in rows["Scalars:scalars"]])

            steps, speed = series("speed_mps")
            assert steps == list(range(log.num_steps + 1))
            np.testing.assert_allclose(speed, log.states[:, vehicle, 3])
            for metric, expected in (
                ("go_weight", log.go_weights[:, vehicle]),
                ("acceleration_mps2", (log.states[1:, vehicle, 3] - log.states[:-1, vehicle, 3]) / dt),
                ("yaw_rate_radps", (log.states[1:, vehicle, 2] - log.states[:-1, vehicle, 2]) / dt),
                ("plan_cost", log.plan_costs[:, vehicle]),
            ):
                steps, values = series(metric)
                assert steps == list(range(log.num_steps)), metric
                np.testing.assert_allclose(values, expected, rtol=1e-9, atol=1e-9, err_msg=metric)
            rows = temporal_rows(chunks, f"{variant}/metrics/speed_mps/{name}")
            np.testing.assert_allclose([t.total_seconds() for t in rows["sim_time"]], log.times_s, atol=1e-9)


def test_summary_lists_the_metrics_but_no_wall_clock_ones(chunks, episodes):
    for variant, (_, metrics, log) in episodes.items():
        text = static_row(chunks, f"{variant}/summary")["TextDocument:text"][0]
        shown = recorded_road_metrics(metrics)
        assert set(shown) == set(metrics) - set(ROAD_WALL_CLOCK_METRICS)
        for name, value in shown.items():
            assert f"| {name} | {value:.6g} |" in text
        for name in ROAD_WALL_CLOCK_METRICS:
            assert name not in text
        assert variant in text and "right of way: main" in text


def test_no_wall_clock_data(chunks):
    for chunk in chunks:
        assert not {"log_time", "log_tick"} & set(chunk.timeline_names), chunk.entity_path


def test_blueprint_has_one_2d_view_per_variant_side_by_side(recording, episodes):
    wanted = (
        "ViewBlueprint:class_identifier",
        "ViewBlueprint:space_origin",
        "ViewportBlueprint:root_container",
        "VisualBounds2D:range",
    )
    columns = blueprint_columns(recording, wanted)
    views = list(zip(columns["ViewBlueprint:class_identifier"], columns["ViewBlueprint:space_origin"]))
    assert sorted(origin[0] for kind, origin in views if kind == ["2D"]) == sorted(f"/{v}/scene" for v in episodes)
    assert sum(kind == ["TimeSeries"] for kind, _ in views) == len(ROAD_SERIES)
    assert len(columns["ViewportBlueprint:root_container"]) == 1
    # Variants of one scenario share one frame, so they compare at the same scale.
    bounds = [value for value in columns["VisualBounds2D:range"] if value is not None]
    assert len(bounds) == len(episodes) and all(b == bounds[0] for b in bounds)


# --- the rerun CLI: verify and determinism -----------------------------------------------------


def test_rrd_verify_accepts_the_file(recording):
    result = rerun_rrd("verify", recording)
    assert result.returncode == 0, result.stderr


def test_same_episodes_give_the_same_recording(tmp_path, recording, episodes):
    again = _record(tmp_path / "again.rrd", episodes)
    assert rrd_contents(again) == rrd_contents(recording)
    result = rerun_rrd("compare", recording, again)
    assert result.returncode == 0, result.stderr[-2000:]


def test_a_different_episode_gives_a_different_recording(tmp_path, episodes):
    other = dict(episodes)
    last = list(other)[-1]
    run, metrics, log = _episode(LAMBDAS[-1], seed=1)
    assert not np.allclose(log.states[0], episodes[last][2].states[0])
    other[last] = (run, metrics, log)
    assert rrd_contents(_record(tmp_path / "base.rrd", episodes)) != rrd_contents(
        _record(tmp_path / "other.rrd", other)
    )


# --- the per-run recording and the recorder contract ------------------------------------------


def test_record_road_run_writes_the_run_file_under_its_variant(tmp_path, episodes):
    variant, (run, metrics, log) = next(iter(episodes.items()))
    assert variant == "t-junction/mppi/lambda_0" and variant_entity(replace(run, predictability_weight=2.5)) == (
        "t-junction/mppi/lambda_2p5"
    )
    record = pickle.loads(pickle.dumps(partial(record_road_run, tmp_path / "runs")))  # ships to workers
    path = record(run, metrics, log)
    assert path == run_recording_path(tmp_path / "runs", run.scenario, run.planner, run.predictability_weight, run.seed)
    paths = {chunk.entity_path for chunk in rr_chunk.RrdReader(path).stream().to_chunks()}
    assert f"/{variant}/summary" in paths and f"/{variant}/scene/world/road/boundaries" in paths
    assert not list((tmp_path / "runs").glob("*.partial.rrd"))
    # A results row (run columns, every metric) and the already filtered metrics give the same summary.
    row = {**run.key_row(), "status": "ok", **metrics}
    texts = []
    for name, given in (("row", row), ("filtered", recorded_road_metrics(metrics))):
        written = record_road_log(tmp_path / f"{name}.rrd", run, log, given)
        chunks = rr_chunk.RrdReader(written).stream().to_chunks()
        texts.append(static_row(chunks, f"{variant}/summary")["TextDocument:text"][0])
    assert texts[0] == texts[1] and "median_solve_time_ms" not in texts[0]


def test_bad_names_a_variant_twice_and_logging_after_save_are_errors(tmp_path, episodes):
    variant, (_, metrics, log) = next(iter(episodes.items()))
    recorder = RoadRecorder("x")
    with pytest.raises(ValueError, match="vehicle_names: 'main car' is not entity-safe"):
        recorder.log_road_episode(variant, replace(log, vehicle_names=("main car", "minor")), {})
    with pytest.raises(ValueError, match="entity-safe"):
        recorder.log_road_episode("t-junction/lambda=2.5", log, {})
    recorder.log_road_episode(variant, log, {})
    with pytest.raises(ValueError, match="already in this recording"):
        recorder.log_road_episode(variant, log, {})
    recorder.save(tmp_path / "x.rrd")
    with pytest.raises(RuntimeError, match="already saved"):
        recorder.log_road_episode("t-junction/mppi/lambda_5", log, {})
    with pytest.raises(ValueError, match="no variant"):
        RoadRecorder("empty").blueprint()


# --- one recording per scenario, from the experiment, and the planner-comparison figure --------


def test_the_experiment_writes_one_recording_per_scenario_with_every_variant(tmp_path):
    outcome = run_road_experiment({SCENARIO: _short_scenario()}, list(LAMBDAS), runs=1, seed=0, out_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.glob("*.rrd")) == [f"{SCENARIO}.rrd"]
    path = outcome.files[f"recording {SCENARIO}"]
    paths = {str(chunk.entity_path) for chunk in rr_chunk.RrdReader(path).stream().to_chunks()}
    for name in ("0", "2p5"):
        variant = f"{SCENARIO}/mppi/lambda_{name}"
        assert f"/{variant}/scene/world/road/boundaries" in paths and f"/{variant}/summary" in paths
        assert any(p.startswith(f"/{variant}/metrics/speed_mps/") for p in paths)
    result = rerun_rrd("verify", path)
    assert result.returncode == 0, result.stderr[-2000:]


def test_the_scenario_file_of_the_same_episodes_is_the_same(tmp_path, episodes):
    variants = [(run, log, metrics) for run, metrics, log in episodes.values()]
    first = record_road_logs(tmp_path / "a" / f"{SCENARIO}.rrd", variants)
    second = record_road_logs(tmp_path / "b" / f"{SCENARIO}.rrd", variants)
    result = rerun_rrd("compare", first, second)
    assert result.returncode == 0, result.stderr[-2000:]
    paths = {str(chunk.entity_path) for chunk in rr_chunk.RrdReader(first).stream().to_chunks()}
    assert all(f"/{variant}/summary" in paths for variant in episodes)


def test_the_figure_compares_planners_with_a_deadlock_rate_column(tmp_path, episodes):
    logs = {
        (SCENARIO, planner, run.predictability_weight): log
        for planner in ("mppi", "other")
        for run, _, log in episodes.values()
    }
    headline = {(SCENARIO, "mppi", 0.0): (0.5, 0.5, 2), (SCENARIO, "other", 0.0): (1.0, 0.0, 2)}
    path = road_figure(logs, tmp_path / "paths.png", "two planners", headline=headline)
    assert path.stat().st_size > 10_000
