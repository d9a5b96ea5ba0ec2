"""Multi-agent recordings: what goes into the ``.rrd`` is what the episode log holds (read back with rerun)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rr_chunk
from rrd_reading import blueprint_columns, column, rerun_rrd, temporal_rows

from pa_compare.experiment.sweep import Run  # noqa: E402
from pa_compare.families.swapping.episode import run_multi_agent_episode  # noqa: E402
from pa_compare.families.swapping.experiment import run_multi_agent_experiment  # noqa: E402
from pa_compare.families.swapping.figure import paths_figure  # noqa: E402
from pa_compare.families.swapping.recorder import MULTI_AGENT_SERIES, MultiAgentRecorder, predicted_pair_turns  # noqa: E402
from pa_compare.families.swapping.scenario import make_swap_scenario  # noqa: E402

VARIANT = "circle-3/mppi/lambda_2p5"


@pytest.fixture(scope="module")
def episode():
    scenario = make_swap_scenario("circle-3", circle_radius_m=3.0, max_time_s=1.0)
    return run_multi_agent_episode(Run("circle-3", "mppi", 2.5, 0, 0), {"circle-3": scenario})


def _save(path: Path, episode) -> Path:
    row, log = episode
    recorder = MultiAgentRecorder("circle-3-test")
    recorder.log_multi_agent_episode(VARIANT, log, {"min_separation_m": row["min_separation_m"]})
    return recorder.save(path)


@pytest.fixture(scope="module")
def chunks(tmp_path_factory, episode):
    return rr_chunk.RrdReader(_save(tmp_path_factory.mktemp("rrd") / "multi.rrd", episode)).stream().to_chunks()


def test_every_agent_and_its_game_prediction_are_recorded(chunks, episode):
    _, log = episode
    paths = {chunk.entity_path for chunk in chunks}
    world = f"/{VARIANT}/scene/world"
    for agent in range(3):
        for part in ("executed", "body", "heading", "plan", "rollouts"):
            assert f"{world}/agents/{agent}/{part}" in paths
        assert f"{world}/game/{agent}/mean" in paths and f"{world}/game/{agent}/ellipses" in paths
    assert f"{world}/passing" in paths and f"/{VARIANT}/summary" in paths
    rows = temporal_rows(chunks, f"{VARIANT}/scene/world/game/1/mean")
    assert rows["step"] == list(range(log.num_steps))
    for step, strips in enumerate(column(rows, "LineStrips2D:strips")):
        np.testing.assert_array_equal(np.array(strips[0]), log.game_states[step, 1, 1:, :2].astype(np.float32))


def test_predicted_turn_of_a_pair_is_its_rotation_in_closed_form():
    angles = np.linspace(0.0, 0.9, 21)
    first = np.stack([np.cos(angles), np.sin(angles), angles], axis=-1)
    states = np.stack([first, -first])  # (2, H + 1, 3): a diameter turning by 0.9 rad
    assert predicted_pair_turns(states)[0] == pytest.approx(0.9)
    assert predicted_pair_turns(states[:, ::-1])[0] == pytest.approx(-0.9)


def test_same_log_gives_recordings_that_rerun_calls_equal(tmp_path, episode):
    first, second = _save(tmp_path / "a.rrd", episode), _save(tmp_path / "b.rrd", episode)
    result = rerun_rrd("compare", first, second)
    assert result.returncode == 0, result.stderr


def test_a_variant_twice_or_after_saving_is_an_error(tmp_path, episode):
    row, log = episode
    recorder = MultiAgentRecorder("x")
    recorder.log_multi_agent_episode(VARIANT, log, {})
    with pytest.raises(ValueError, match="already in this recording"):
        recorder.log_multi_agent_episode(VARIANT, log, {})
    recorder.save(tmp_path / "x.rrd")
    with pytest.raises(RuntimeError, match="already saved"):
        recorder.log_multi_agent_episode("other", log, {})


# --- one recording per scenario, from the experiment ----------------------------------------------

LAMBDAS = (0.0, 2.5)


def _experiment(out_dir: Path):
    scenarios = {
        "circle-2": make_swap_scenario("circle-2", max_time_s=1.0),
        "circle-3": make_swap_scenario("circle-3", circle_radius_m=3.0, max_time_s=1.0),
    }
    return run_multi_agent_experiment(scenarios, list(LAMBDAS), runs=1, seed=0, out_dir=out_dir)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    return _experiment(tmp_path_factory.mktemp("experiment"))


def _blueprint_views(path: Path) -> list[tuple]:
    columns = blueprint_columns(path, ("ViewBlueprint:class_identifier", "ViewBlueprint:space_origin"))
    views = zip(columns["ViewBlueprint:class_identifier"], columns["ViewBlueprint:space_origin"], strict=True)
    return [(kind[0], origin[0] if origin else None) for kind, origin in views]


def test_the_experiment_writes_one_recording_per_scenario_with_every_variant(experiment):
    out = experiment.files["results"].parent
    assert sorted(p.name for p in out.glob("*.rrd")) == ["circle-2.rrd", "circle-3.rrd"]
    for scenario, agents in (("circle-2", 2), ("circle-3", 3)):
        path = experiment.files[f"recording {scenario}"]
        assert path == out / f"{scenario}.rrd"
        paths = {str(chunk.entity_path) for chunk in rr_chunk.RrdReader(path).stream().to_chunks()}
        variants = [f"{scenario}/mppi/lambda_{name}" for name in ("0", "2p5")]
        for variant in variants:
            for agent in range(agents):
                assert f"/{variant}/scene/world/agents/{agent}/plan" in paths
                assert f"/{variant}/metrics/speed/{agent}" in paths
            assert f"/{variant}/metrics/min_separation_m" in paths and f"/{variant}/summary" in paths
        other = "circle-3" if scenario == "circle-2" else "circle-2"
        assert not any(p.startswith(f"/{other}/") for p in paths)
        views = _blueprint_views(path)
        assert sorted(origin for kind, origin in views if kind == "2D") == sorted(f"/{v}/scene" for v in variants)
        assert sum(kind == "TimeSeries" for kind, _ in views) == len(MULTI_AGENT_SERIES)


def test_the_scenario_recordings_pass_rrd_verify(experiment):
    for scenario in ("circle-2", "circle-3"):
        result = rerun_rrd("verify", experiment.files[f"recording {scenario}"])
        assert result.returncode == 0, result.stderr[-2000:]


def test_the_same_experiment_gives_equal_scenario_recordings(tmp_path, experiment):
    again = _experiment(tmp_path)
    for scenario in ("circle-2", "circle-3"):
        first, second = experiment.files[f"recording {scenario}"], again.files[f"recording {scenario}"]
        result = rerun_rrd("compare", first, second)
        assert result.returncode == 0, result.stderr[-2000:]


def test_the_figure_compares_planners_with_a_headline_column(tmp_path, episode):
    _, log = episode
    logs = {("circle-3", planner, value): log for planner in ("mppi", "convex_qp") for value in LAMBDAS}
    headline = {
        ("circle-3", "mppi", 0.0): (0.8, 0.1, 2),
        ("circle-3", "mppi", 2.5): (0.3, 0.05, 2),
        ("circle-3", "convex_qp", 0.0): (0.5, 0.0, 1),
    }
    one = paths_figure({key: log for key, log in logs.items() if key[1] == "mppi"}, tmp_path / "one.png", "one")
    both = paths_figure(logs, tmp_path / "both.png", "two planners", headline=headline)
    assert one.stat().st_size > 10_000 and both.stat().st_size > one.stat().st_size
