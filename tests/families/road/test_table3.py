"""Table 3 (issue 15, deliverable 4): the ego among replayed recorded traffic, human L2, jerk, skipped scenes.

Fixture: ``tests/data/commonroad/ego-obstacles-2020a.xml`` (an ego at x = 20 m, y = -W/2, 8 m/s among
recorded obstacles) with a hand-written ``.human.json`` sidecar beside a copy of it. Oracles: hand-computed
distances and jerks; the sidecar's own first step.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from pa_compare.families.road.table3 import (
    entering_vehicles,
    human_l2_m,
    human_positions,
    mean_abs_jerk,
)

DATA = Path(__file__).resolve().parents[2] / "data" / "commonroad"
FIXTURE = DATA / "ego-obstacles-2020a.xml"
W = 3.5
TINY = {
    "planner_options": {
        "mppi": {"num_samples": 32, "warmup_iterations": 1, "iterations_per_step": 1, "num_logged_rollouts": 2}
    }
}


def test_human_l2_is_the_mean_distance_at_the_same_steps() -> None:
    executed = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    human = np.array([[0.0, 0.0], [1.0, 3.0], [np.nan, np.nan], [3.0, 4.0], [9.0, 9.0]])
    # Steps 0, 1, 3 (step 2 not recorded, step 4 past the episode): distances 0, 3, 4.
    assert human_l2_m(executed, human) == pytest.approx(7.0 / 3.0)
    assert np.isnan(human_l2_m(executed, None))


def test_mean_abs_jerk_of_a_hand_built_speed_profile() -> None:
    dt = 0.1
    speeds = np.array([0.0, 0.1, 0.3, 0.6, 0.6])  # acc 1, 2, 3, 0 m/s^2 -> jerk 10, 10, -30 m/s^3
    states = np.zeros((len(speeds), 1, 5))
    states[:, 0, 3] = speeds
    log = SimpleNamespace(states=states, dt_s=dt)
    assert mean_abs_jerk(log) == pytest.approx(50.0 / 3.0)


def _sidecar(entering_step: int, entering_xy=(80.0, W / 2), yaw: float = 0.0) -> dict:
    steps = list(range(0, 40))
    return {
        "ego": {
            "time_step": steps,
            "x": [20.0 + 0.8 * k for k in steps],
            "y": [-W / 2] * len(steps),
            "yaw": [0.0] * len(steps),
            "v": [8.0] * len(steps),
        },
        "entering": {
            "veh.late": {
                "time_step": list(range(entering_step, entering_step + 20)),
                "x": [entering_xy[0] + np.cos(yaw) * 0.5 * k for k in range(20)],
                "y": [entering_xy[1]] * 20,
                "yaw": [yaw] * 20,
                "v": [5.0] * 20,
            }
        },
    }


def _scene_dir(tmp_path: Path, sidecar: dict, name: str = "scene") -> Path:
    folder = tmp_path / "scenes"
    folder.mkdir(exist_ok=True)
    shutil.copy(FIXTURE, folder / f"{name}.xml")
    (folder / f"{name}.human.json").write_text(json.dumps(sidecar))
    return folder


def test_entering_vehicle_is_absent_until_its_first_recorded_step() -> None:
    (late,) = entering_vehicles(_sidecar(entering_step=7))
    assert late.name == "entering_veh_late" and late.first_step == 7
    present = late.present(np.arange(12))
    assert not present[:7].any() and present[7:].all()
    human = human_positions(_sidecar(7), 5)
    assert human.shape == (6, 2) and human[5, 0] == pytest.approx(24.0)


def test_entering_vehicle_is_replayed_from_its_first_step(tmp_path: Path) -> None:
    from pa_compare.families.road.table3 import load_scene

    folder = _scene_dir(tmp_path, _sidecar(entering_step=4))
    scene = load_scene(folder / "scene.xml", "scene", TINY, max_time_s=1.0)
    names = [other.name for other in scene.scenario.replayed]
    j = names.index("entering_veh_late")
    assert scene.scenario.replayed[j].route  # predicted along the lane holding its first state
    table, present = scene.scenario.replay_table()
    assert not present[:4, j].any() and present[4:, j].all()
    np.testing.assert_allclose(table[4, j, :2], (80.0, W / 2))


def test_table_3_on_a_tiny_scene_writes_the_paper_layout_and_skips_a_bad_scene(tmp_path: Path) -> None:
    from pa_compare.families.road.table3 import load_scenes, run_table_3

    folder = _scene_dir(tmp_path, _sidecar(entering_step=3))
    # A scene whose ego cannot be placed: a vehicle recorded on the ego's start at step 0.
    _scene_dir(tmp_path, _sidecar(entering_step=0, entering_xy=(20.0, -W / 2), yaw=0.0), name="blocked")
    scenes, skipped = load_scenes(folder, TINY, max_time_s=0.5)
    assert list(scenes) == ["scene"]
    assert [s.name for s in skipped] == ["blocked"]
    assert "cannot be placed" in skipped[0].reason and "entering_veh_late" in skipped[0].reason
    out = tmp_path / "out"
    outcome = run_table_3(scenes, skipped, lambdas=(0.0, 0.05), runs=1, seed=0, out_dir=out, record=True)
    assert outcome is not None
    summary = (out / "summary.md").read_text()
    assert "## All scenes, mppi (Table 3 layout)" in summary
    assert "| L2 (m) |" in summary and "| Jerk (m/s^3) |" in summary and "| Col (%) |" in summary
    assert "The paper's Table 3" in summary and "Crossing1" in summary
    assert "## Skipped scenes" in summary and "| blocked |" in summary and "cannot be placed" in summary
    assert (out / "table-3.png").is_file()
    assert (out / "scene.rrd").is_file()
    import csv

    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 2 and all(np.isfinite(float(row["human_l2_m"])) for row in rows)


def test_learned_predictor_ignores_the_parked_history_of_a_vehicle_that_just_entered(tmp_path: Path) -> None:
    """Before its first step an entering vehicle is parked 10^6 m away; the learned model's history must not
    take those states as its past (it predicted 10^6 m jumps for a second before the fix)."""
    from pa_compare.families.road.closed_loop import make_road_predictor
    from pa_compare.families.road.table3 import load_scene

    folder = _scene_dir(tmp_path, _sidecar(entering_step=4))
    scenario = load_scene(folder / "scene.xml", "scene", TINY, max_time_s=1.0).scenario
    assert scenario.predictor.model == "learned"
    replay, present = scenario.replay_table()
    dynamic = list(scenario.predicted_replayed)
    j = [other.name for other in scenario.replayed].index("entering_veh_late")
    row = scenario.num_vehicles + dynamic.index(j)
    model = make_road_predictor(scenario)
    model.reset()
    for step in range(6):
        predictions = model.predict(np.concatenate((scenario.nominal_states(), replay[step, dynamic])))
        if present[step, j]:
            travelled = np.linalg.norm(predictions.means[row, -1] - replay[step, j, :2])
            assert travelled < 30.0  # 5 m/s for 2 s is 10 m


def test_scenes_option_is_only_for_table_3(tmp_path: Path, capsys) -> None:
    from pa_compare import cli

    assert cli.main(["run", "t-junction", "--scenes", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "--scenes" in capsys.readouterr().err
    assert cli.main(["run", "table-3", "--scenes", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "no such folder" in capsys.readouterr().err
