"""Multi-agent recordings: what goes into the ``.rrd`` is what the episode log holds (read back with rerun)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rr_chunk

from pa_compare.experiment.sweep import Run  # noqa: E402
from pa_compare.families.swapping.episode import run_multi_agent_episode  # noqa: E402
from pa_compare.families.swapping.recorder import MultiAgentRecorder, predicted_pair_turns  # noqa: E402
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


def _rows(chunks, entity):
    batches = [c.to_record_batch() for c in chunks if c.entity_path == f"/{entity}" and not c.is_static]
    assert batches, f"no temporal data at /{entity}"
    names = batches[0].schema.names
    rows = {name: [v for b in batches for v in b.column(name).to_pylist()] for name in names}
    order = np.argsort(rows["step"], kind="stable")
    return {name: [values[i] for i in order] for name, values in rows.items()}


def test_every_agent_and_its_game_prediction_are_recorded(chunks, episode):
    _, log = episode
    paths = {chunk.entity_path for chunk in chunks}
    world = f"/{VARIANT}/scene/world"
    for agent in range(3):
        for part in ("executed", "body", "heading", "plan", "rollouts"):
            assert f"{world}/agents/{agent}/{part}" in paths
        assert f"{world}/game/{agent}/mean" in paths and f"{world}/game/{agent}/ellipses" in paths
    assert f"{world}/passing" in paths and f"/{VARIANT}/summary" in paths
    rows = _rows(chunks, f"{VARIANT}/scene/world/game/1/mean")
    column = next(name for name in rows if name.endswith("LineStrips2D:strips"))
    assert rows["step"] == list(range(log.num_steps))
    for step, strips in enumerate(rows[column]):
        np.testing.assert_array_equal(np.array(strips[0]), log.game_states[step, 1, 1:, :2].astype(np.float32))


def test_predicted_turn_of_a_pair_is_its_rotation_in_closed_form():
    angles = np.linspace(0.0, 0.9, 21)
    first = np.stack([np.cos(angles), np.sin(angles), angles], axis=-1)
    states = np.stack([first, -first])  # (2, H + 1, 3): a diameter turning by 0.9 rad
    assert predicted_pair_turns(states)[0] == pytest.approx(0.9)
    assert predicted_pair_turns(states[:, ::-1])[0] == pytest.approx(-0.9)


def test_same_log_gives_recordings_that_rerun_calls_equal(tmp_path, episode):
    cli = Path(sys.executable).parent / "rerun"
    if not cli.exists():
        pytest.fail("the rerun CLI is not installed next to the interpreter (rerun-sdk installs it)")
    first, second = _save(tmp_path / "a.rrd", episode), _save(tmp_path / "b.rrd", episode)
    result = subprocess.run([str(cli), "rrd", "compare", str(first), str(second)], capture_output=True, timeout=60)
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
