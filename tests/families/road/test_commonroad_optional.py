"""The CommonRoad module without its extra: the core package imports, and using it says what to install.

Runs in a subprocess in which ``import commonroad`` fails, so it checks the same thing with or without
commonroad-io installed.
"""

import subprocess
import sys

SCRIPT = """
import sys
sys.modules["commonroad"] = None  # any 'import commonroad...' now raises ImportError
import pa_compare.families.road.commonroad as module
from pa_compare.families.road.scenario import make_road_scenario
assert "rerun" not in sys.modules, "the CommonRoad module must not import rerun"
try:
    module.export_commonroad(make_road_scenario("t-junction"), "never-written.xml")
except ImportError as error:
    print("ImportError:", error)
else:
    raise SystemExit("export_commonroad ran without commonroad-io")
"""


def test_module_imports_without_the_extra_and_names_the_install_line(tmp_path):
    result = subprocess.run([sys.executable, "-c", SCRIPT], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "pip install -e '.[commonroad]'" in result.stdout
    assert not (tmp_path / "never-written.xml").exists()
