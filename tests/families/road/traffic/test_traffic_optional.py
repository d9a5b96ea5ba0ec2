"""The traffic command without its extra says which extra to install; with it, it writes the scenes."""

import subprocess
import sys

from pa_compare.cli import main

SCRIPT = """
import sys
sys.modules["libsumo"] = None  # any 'import libsumo' now raises ImportError
from pa_compare.cli import main
import pa_compare.families.road.traffic.export, pa_compare.families.road.traffic.record  # import without SUMO
status = main(["record-traffic", "t-junction", "--out", "never-made"])
print("status", status)
"""


def test_without_sumo_the_command_names_the_extra_and_writes_nothing(tmp_path):
    result = subprocess.run([sys.executable, "-c", SCRIPT], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert "status 2" in result.stdout, result.stderr
    assert "install the traffic extra: pip install -e '.[traffic]'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "never-made").exists()


def test_the_command_writes_one_xml_and_one_sidecar_per_scene(tmp_path, capsys):
    out = tmp_path / "scenes"
    assert (
        main(["record-traffic", "lane-merge", "--scenes", "2", "--seed", "1", "--duration", "15", "--out", str(out)])
        == 0
    )
    assert sorted(p.name for p in out.iterdir()) == [
        "scene_000.human.json",
        "scene_000.xml",
        "scene_001.human.json",
        "scene_001.xml",
    ]
    assert "wrote" in capsys.readouterr().out
    assert main(["record-traffic", "roundabout"]) == 2  # argparse names the valid scenarios
    assert "intersection" in capsys.readouterr().err
